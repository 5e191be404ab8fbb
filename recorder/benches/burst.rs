//! Recorder throughput on a synthetic burst: the messages of a paper-circle run (five per
//! step, real postcard envelopes) written through `McapRecorder::record` without the network.
//! Prints messages/s, MB/s in and out, the compressed size and the peak RSS of this process.
//! `cargo bench -p recorder --bench burst`.

#![allow(clippy::unwrap_used)]

use protocol::{Command, Envelope, Estimate, Guidance, Measurement, Truth, WIRE_VERSION};
use recorder::{McapRecorder, RunInfo};
use scenario::Scenario;
use std::time::Instant;

fn env<T>(run: &str, seq: u64, t: f64, body: T) -> Envelope<T> {
    Envelope {
        wire_version: WIRE_VERSION,
        run_id: run.into(),
        seq,
        step: seq,
        t,
        wall_ns: 1_700_000_000_000_000_000 + seq,
        sender: 1,
        body,
    }
}

fn peak_rss_kib() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmHWM:")).map(|l| {
                l.split_whitespace()
                    .nth(1)
                    .unwrap_or("0")
                    .parse()
                    .unwrap_or(0)
            })
        })
        .unwrap_or(0)
}

fn main() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/paper-circle.toml"
    );
    let text = std::fs::read_to_string(path).expect("scenario");
    let scenario = Scenario::from_toml(&text, path).expect("parses");
    let run = "bench";
    // Build the burst first (not timed): five topics per step.
    let steps = 16_001u64;
    let mut burst: Vec<(String, Vec<u8>)> = Vec::with_capacity(5 * steps as usize);
    for k in 0..steps {
        let t = k as f64 * 0.05;
        let (x, y, psi) = (
            400.0 * (t / 80.0).cos(),
            400.0 * (t / 80.0).sin() + 800.0,
            t / 80.0 + 1.57,
        );
        let m = Measurement {
            x,
            y,
            psi,
            u_r: 5.0 + 1e-3 * t.sin(),
            v_r: 0.1 * t.cos(),
            r: 0.0125,
        };
        burst.push((
            format!("cosim/{run}/plant/truth"),
            env(
                run,
                k,
                t,
                Truth {
                    x,
                    y,
                    psi,
                    u_r: m.u_r,
                    v_r: m.v_r,
                    r: m.r,
                    current_x: -1.0,
                    current_y: 1.2,
                    thrust: 20.0,
                    rudder: 0.01,
                    ..Truth::default()
                },
            )
            .to_bytes()
            .unwrap(),
        ));
        burst.push((
            format!("cosim/{run}/plant/measurement"),
            env(run, k, t, m).to_bytes().unwrap(),
        ));
        burst.push((
            format!("cosim/{run}/observer/estimate"),
            env(
                run,
                k,
                t,
                Estimate {
                    x_hat: x,
                    y_hat: y,
                    vx_hat: -1.0,
                    vy_hat: 1.2,
                    ..Estimate::default()
                },
            )
            .to_bytes()
            .unwrap(),
        ));
        burst.push((
            format!("cosim/{run}/controller/guidance"),
            env(
                run,
                k,
                t,
                Guidance {
                    s: 5.0 * t,
                    x_bf: 0.01,
                    y_bf: -0.02,
                    psi_d: psi,
                    ..Guidance::default()
                },
            )
            .to_bytes()
            .unwrap(),
        ));
        burst.push((
            format!("cosim/{run}/controller/command"),
            env(
                run,
                k,
                t,
                Command {
                    thrust: 20.0,
                    rudder: 0.01,
                    ..Command::default()
                },
            )
            .to_bytes()
            .unwrap(),
        ));
    }
    let bytes_in: usize = burst.iter().map(|(_, p)| p.len()).sum();
    let out = std::env::temp_dir().join(format!("cosim-burst-{}.mcap", std::process::id()));
    let info = RunInfo {
        run_id: run.into(),
        scenario,
        scenario_text: text,
        scenario_origin: path.into(),
    };
    let polyline: Vec<[f64; 2]> = (0..500)
        .map(|i| {
            let a = i as f64 / 80.0;
            [400.0 * a.cos(), 400.0 * a.sin() + 800.0]
        })
        .collect();
    let start = Instant::now();
    let mut rec = McapRecorder::create(&out, &info, &polyline, None).expect("create");
    for (key, payload) in &burst {
        rec.record(key, payload, 0).expect("record");
    }
    let (written, _) = rec.totals();
    rec.finish().expect("finish");
    let wall = start.elapsed().as_secs_f64();
    let size = std::fs::metadata(&out).map(|m| m.len()).unwrap_or(0);
    let _ = std::fs::remove_file(&out);
    println!("| measurement | value |");
    println!("|---|---:|");
    println!(
        "| raw messages in | {} ({:.1} MB of postcard) |",
        burst.len(),
        bytes_in as f64 / 1e6
    );
    println!("| MCAP messages written (raw + JSON mirror + /tf + /scene) | {written} |");
    println!("| time | {wall:.3} s |");
    println!(
        "| throughput | {:.0} raw messages/s, {:.1} MB/s of postcard in |",
        burst.len() as f64 / wall,
        bytes_in as f64 / 1e6 / wall
    );
    println!(
        "| file size (zstd chunks) | {:.2} MB ({:.1} MB/s written) |",
        size as f64 / 1e6,
        size as f64 / 1e6 / wall
    );
    println!(
        "| peak RSS of the bench process | {:.1} MiB |",
        peak_rss_kib() as f64 / 1024.0
    );
}

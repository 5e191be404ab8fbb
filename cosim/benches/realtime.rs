//! Real time at RTF 20 on the paper circle (2.5 ms of wall time a step), with the recorder and
//! one live Foxglove viewer: the deadline misses of three consecutive runs, and for each miss
//! the part of its step that took the time (from the nodes' receipts: `analysis::latency`).
//! Beside each run a probe thread sleeps 200 µs again and again (cyclictest's measure, at the
//! nodes' own priority): a missed step whose window holds a probe wake-up 500 µs or more late
//! was one in which this machine did not wake a sleeping thread on time. The plant's pacing is
//! measured too: a measurement that goes out late leaves less of its step for the round trip.
//!
//! `cargo bench --profile release -p cosim --bench realtime [-- RTF [RUNS]]`. Prints a table.

use anyhow::{Context, Result};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The probe's sleep.
const PROBE_PERIOD: Duration = Duration::from_micros(200);
/// A probe wake-up this much past its time is kept (a fifth of RTF 20's 2.5 ms step).
const PROBE_LATE_NS: u64 = 500_000;

/// Late wake-ups of a sleeping thread while the run lasts: (when it should have woken, when it
/// did), wall ns since the Unix epoch (the envelopes' clock), and the wake-ups counted.
struct Probe {
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<(Vec<(u64, u64)>, u64)>,
}

impl Probe {
    fn start() -> Probe {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            let mut late = Vec::new();
            let mut wakes = 0;
            while !flag.load(Ordering::Relaxed) {
                let due = protocol::wall_ns() + PROBE_PERIOD.as_nanos() as u64;
                std::thread::sleep(PROBE_PERIOD);
                let woke = protocol::wall_ns();
                wakes += 1;
                if woke >= due + PROBE_LATE_NS {
                    late.push((due, woke));
                }
            }
            (late, wakes)
        });
        Probe { stop, thread }
    }

    fn finish(self) -> Result<(Vec<(u64, u64)>, u64)> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread
            .join()
            .map_err(|_| anyhow::anyhow!("the probe thread panicked"))
    }
}

const CIRCLE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../scenarios/paper-circle.toml"
);

fn bin_dir() -> PathBuf {
    // target/release/deps/realtime-… → target/release
    let exe = std::env::current_exe().expect("the bench knows its own path");
    exe.parent()
        .and_then(|p| p.parent())
        .map(PathBuf::from)
        .expect("bench lives in target/<profile>/deps")
}

/// A Foxglove WebSocket viewer on `port`: subscribes to every channel advertised and reads
/// until the server closes or `limit` passes; the messages it got.
fn viewer(port: u16, limit: Duration) -> Result<u64> {
    use tungstenite::client::IntoClientRequest;
    use tungstenite::Message;
    let deadline = Instant::now() + limit;
    let stream = loop {
        match std::net::TcpStream::connect(("127.0.0.1", port)) {
            Ok(s) => break s,
            Err(_) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(50)),
            Err(e) => return Err(e).context("connect to the live view"),
        }
    };
    stream.set_read_timeout(Some(Duration::from_secs(5)))?;
    let mut req = format!("ws://127.0.0.1:{port}/").into_client_request()?;
    req.headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.websocket.v1".parse()?);
    let (mut ws, _) = tungstenite::client(req, stream).context("websocket handshake")?;
    let mut got = 0;
    while Instant::now() < deadline {
        let Ok(msg) = ws.read() else { break };
        match msg {
            Message::Text(t) => {
                let v: serde_json::Value = serde_json::from_str(t.as_str())?;
                if v["op"] == "advertise" {
                    let subs: Vec<serde_json::Value> = v["channels"]
                        .as_array()
                        .into_iter()
                        .flatten()
                        .filter_map(|c| c["id"].as_u64())
                        .map(|id| serde_json::json!({"id": id, "channelId": id}))
                        .collect();
                    let sub = serde_json::json!({"op": "subscribe", "subscriptions": subs});
                    if ws.send(Message::Text(sub.to_string().into())).is_err() {
                        break;
                    }
                }
            }
            Message::Binary(_) => got += 1,
            Message::Close(_) => break,
            _ => {}
        }
    }
    Ok(got)
}

/// What one run gave.
struct RunResult {
    misses: u64,
    viewer_messages: u64,
    /// Per missed step k (the plant held at k + 1): its parts, µs.
    missed: Vec<(u64, [f64; 7])>,
    /// p50 and p99 of each part over the run, µs.
    p50: [f64; 7],
    p99: [f64; 7],
    /// The probe's wake-ups, its late ones, the latest (µs past its time), and the missed
    /// steps whose window (measurement k published → its deadline) overlaps a late one.
    probe_wakes: u64,
    probe_late: usize,
    probe_worst_us: f64,
    missed_in_stall: usize,
    /// The plant's pacing: how late measurement k went out against its wall time (the run's
    /// earliest k·h/RTF offset taken as on time), p99 and max µs, and the missed steps whose
    /// measurement went out 500 µs or more late (less of the step left for the round trip).
    pace_p99_us: f64,
    pace_max_us: f64,
    missed_paced_late: usize,
}

/// A missed step none of whose parts was over its p99.
const NO_PART: &str = "no part over its p99";

fn run_once(rtf: f64, dir: &Path, i: usize) -> Result<RunResult> {
    let port = bus::free_loopback_port()?;
    let mcap = dir.join(format!("rt{i}.mcap"));
    let mut child = std::process::Command::new(bin_dir().join("cosim"))
        .args(["run", CIRCLE, "--quiet", "--realtime", &rtf.to_string()])
        .args(["--live", &port.to_string(), "--out"])
        .arg(&mcap)
        .stdout(std::process::Stdio::null())
        .spawn()
        .context("start cosim run")?;
    let probe = Probe::start();
    // 800 s of run at RTF: its wall time, and a margin for the start and the end.
    let limit = Duration::from_secs_f64(800.0 / rtf + 60.0);
    let seen = std::thread::spawn(move || viewer(port, limit));
    let status = child.wait()?;
    let (late, probe_wakes) = probe.finish()?;
    anyhow::ensure!(status.success(), "cosim run exited with {status}");
    let viewer_messages = seen
        .join()
        .map_err(|_| anyhow::anyhow!("the viewer panicked"))??;
    anyhow::ensure!(
        viewer_messages > 0,
        "the live viewer got no message (it connects within the run's first seconds)"
    );
    let rec = analysis::report::open(&mcap)?;
    let misses = rec.log.end.as_ref().map_or(0, |e| e.deadline_misses);
    let parts = analysis::latency::step_parts(&rec.log, 0.0);
    let held: Vec<u64> = rec
        .log
        .truths
        .iter()
        .filter(|t| t.body.command_held)
        .map(|t| t.step)
        .collect();
    let missed = held
        .iter()
        .filter_map(|&k| {
            let late = k.checked_sub(1)?;
            Some((late, *parts.get(&late)?))
        })
        .collect();
    // Step k's window: its measurement's publication to its deadline, one step of wall time.
    let budget_ns = (rec.scenario.h / rtf * 1e9) as u64;
    let published: BTreeMap<u64, u64> = rec
        .log
        .measurements
        .iter()
        .map(|m| (m.step, m.wall_ns))
        .collect();
    let missed_in_stall = held
        .iter()
        .filter_map(|&k| published.get(&k.checked_sub(1)?))
        .filter(|&&from| {
            let to = from + budget_ns;
            late.iter().any(|&(due, woke)| due < to && woke > from)
        })
        .count();
    let t0 = published
        .iter()
        .map(|(&k, &w)| w as i128 - (k * budget_ns) as i128)
        .min()
        .unwrap_or(0);
    let pace_ns = |k: u64| -> Option<u64> {
        let w = *published.get(&k)? as i128;
        Some((w - (k * budget_ns) as i128 - t0).max(0) as u64)
    };
    let mut pace: Vec<u64> = published.keys().filter_map(|&k| pace_ns(k)).collect();
    pace.sort_unstable();
    let at = |q: usize| pace.get((pace.len() * q / 100).min(pace.len().saturating_sub(1)));
    let pace_p99_us = at(99).map_or(0.0, |&n| n as f64 / 1e3);
    let pace_max_us = pace.last().map_or(0.0, |&n| n as f64 / 1e3);
    let missed_paced_late = held
        .iter()
        .filter_map(|&k| pace_ns(k.checked_sub(1)?))
        .filter(|&n| n >= PROBE_LATE_NS)
        .count();
    let probe_worst_us = late
        .iter()
        .map(|&(due, woke)| (woke - due) as f64 / 1e3)
        .fold(0.0, f64::max);
    let mut p50 = [0.0; 7];
    let mut p99 = [0.0; 7];
    for j in 0..7 {
        let mut v: Vec<f64> = parts.values().map(|p| p[j]).collect();
        v.sort_by(f64::total_cmp);
        if !v.is_empty() {
            p50[j] = v[v.len() / 2];
            p99[j] = v[(v.len() * 99 / 100).min(v.len() - 1)];
        }
    }
    let _ = std::fs::remove_file(&mcap);
    Ok(RunResult {
        misses,
        viewer_messages,
        missed,
        p50,
        p99,
        probe_wakes,
        probe_late: late.len(),
        probe_worst_us,
        missed_in_stall,
        pace_p99_us,
        pace_max_us,
        missed_paced_late,
    })
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    let rtf: f64 = args.first().map(|a| a.parse()).transpose()?.unwrap_or(20.0);
    let runs: usize = args.get(1).map(|a| a.parse()).transpose()?.unwrap_or(3);
    let dir = std::env::temp_dir().join(format!("cosim-bench-rt-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    println!("| run (paper circle, RTF {rtf}, recorder and one live viewer) | deadline misses | in a late wake-up (probe) | measurement ≥ 500 µs late (pacing) | pacing p99/max µs | probe: wake-ups ≥ 500 µs late of all, latest µs | viewer messages | causes: missed steps by the part of the step furthest over its p99, and the 5 worst (step, part, µs over) |");
    println!("|---|---:|---:|---:|---:|---:|---:|---|");
    let mut total = 0;
    let mut in_stall = 0;
    let mut paced = 0;
    let mut causes: BTreeMap<&str, u64> = BTreeMap::new();
    for i in 1..=runs {
        let r = run_once(rtf, &dir, i)?;
        total += r.misses;
        in_stall += r.missed_in_stall;
        paced += r.missed_paced_late;
        // Per missed step, the part furthest over its own p99 (none over it: the lateness is
        // spread over the parts, or outside them, in the pacing sleep).
        let mut worst: Vec<(f64, u64, &str)> = Vec::new();
        let mut tally: BTreeMap<&str, u64> = BTreeMap::new();
        for (k, p) in &r.missed {
            let (j, over) = (0..7)
                .map(|j| (j, p[j] - r.p99[j]))
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap_or((0, 0.0));
            let name = if over > 0.0 {
                analysis::latency::PARTS[j]
            } else {
                NO_PART
            };
            *tally.entry(name).or_insert(0) += 1;
            *causes.entry(name).or_insert(0) += 1;
            worst.push((over, *k, name));
        }
        worst.sort_by(|a, b| b.0.total_cmp(&a.0));
        let mut said: Vec<String> = tally.iter().map(|(k, n)| format!("{k} {n}")).collect();
        if !worst.is_empty() {
            let top: Vec<String> = worst
                .iter()
                .take(5)
                .map(|(over, k, name)| format!("{k} {name} +{over:.0}"))
                .collect();
            said.push(format!("worst steps: {}", top.join(", ")));
        }
        println!(
            "| {i} | {} | {} | {} | {:.0}/{:.0} | {} of {}, {:.0} | {} | {} |",
            r.misses,
            r.missed_in_stall,
            r.missed_paced_late,
            r.pace_p99_us,
            r.pace_max_us,
            r.probe_late,
            r.probe_wakes,
            r.probe_worst_us,
            r.viewer_messages,
            if said.is_empty() {
                "—".to_string()
            } else {
                said.join("; ")
            }
        );
        if i == 1 {
            let parts: Vec<String> = (0..7)
                .map(|j| {
                    format!(
                        "{} {:.0}/{:.0}",
                        analysis::latency::PARTS[j],
                        r.p50[j],
                        r.p99[j]
                    )
                })
                .collect();
            println!(
                "| run 1's parts, p50/p99 µs | | | | | | | {} |",
                parts.join("; ")
            );
        }
    }
    let causes: Vec<String> = causes.iter().map(|(k, n)| format!("{k} {n}")).collect();
    println!(
        "| all {runs} runs | {total} | {in_stall} | {paced} | | | | {} |",
        if causes.is_empty() {
            "—".to_string()
        } else {
            causes.join(", ")
        }
    );
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

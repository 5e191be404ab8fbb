//! `recorder`: subscribes to all of a run's traffic (`cosim/<run>/**`) and writes it into one
//! MCAP file, optionally serving the Foxglove channels live over WebSocket.
//!
//! Stops after the plant's end of run (and the last messages behind it), on SIGINT/SIGTERM
//! (finishing the file properly), or when the run goes quiet.

use anyhow::{Context, Result};
use bus::{Incoming, NodeArgs};
use clap::Parser;
use protocol::{EventKind, Node, Topic};
use recorder::live::LiveServer;
use recorder::{McapRecorder, RunInfo};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

struct Shared {
    rec: Option<McapRecorder>,
    error: Option<recorder::RecordError>,
    last_message: Instant,
    end_seen: Option<Instant>,
}

#[derive(Parser)]
#[command(
    name = "recorder",
    version,
    about = "Records every message of a run into MCAP"
)]
struct Args {
    #[command(flatten)]
    node: NodeArgs,
    /// Output file.
    #[arg(long, value_name = "FILE.mcap")]
    out: PathBuf,
    /// Serve the Foxglove channels live over WebSocket on this port (0: any free port).
    #[arg(long, value_name = "PORT")]
    live: Option<u16>,
    /// Address the live server binds to.
    #[arg(long, default_value = "127.0.0.1", value_name = "HOST")]
    live_host: String,
}

fn main() -> ExitCode {
    bus::exit_code("recorder", run(Args::parse()))
}

fn run(args: Args) -> Result<ExitCode> {
    let stop = bus::stop_flag();
    let mut bus = args.node.open(Node::Recorder)?;
    let run_id = bus.run_id().clone();
    bus.watch_liveliness()?;
    let text = args.node.scenario_text(&bus)?;
    let scenario = NodeArgs::parse(&text)?;
    let path = controller::Path::new(&scenario.path)?;
    let s_span = scenario.u_rd.max(1.0) * scenario.duration * 1.2;
    let polyline = match path.length() {
        Some(len) => path.polyline(-200.0, len + 500.0, 5.0),
        None => path.polyline(scenario.s0 - 200.0, scenario.s0 + s_span.min(20_000.0), 5.0),
    };
    let live = match args.live {
        Some(port) => {
            let l = LiveServer::start(&args.live_host, port, "cosim")?;
            eprintln!("recorder: live view on ws://{}:{} (Foxglove: open connection → Foxglove WebSocket)", args.live_host, l.port());
            Some(l)
        }
        None => None,
    };
    let info = RunInfo {
        run_id: run_id.to_string(),
        scenario: scenario.clone(),
        scenario_text: text.toml.clone(),
        scenario_origin: text.origin.clone(),
    };
    let rec = McapRecorder::create(&args.out, &info, &polyline, live)?;
    // Samples are recorded in zenoh's receive thread; this thread flushes, watches
    // liveliness and decides when to stop.
    let shared = Arc::new(Mutex::new(Shared {
        rec: Some(rec),
        error: None,
        last_message: Instant::now(),
        end_seen: None,
    }));
    let end_key = Topic::End.key(&run_id);
    {
        let shared = shared.clone();
        bus.subscribe_raw_with(&run_id.all(), move |key, payload| {
            let mut g = shared.lock().unwrap_or_else(|e| e.into_inner());
            let now = Instant::now();
            g.last_message = now;
            if key == end_key {
                g.end_seen = Some(now);
            }
            if let Some(rec) = g.rec.as_mut() {
                if let Err(e) = rec.record(key, payload, bus::wall_ns()) {
                    g.error.get_or_insert(e);
                }
            }
        })?;
    }
    bus.declare_alive()?;

    let quiet_limit = Duration::from_secs_f64(scenario.peer_timeout + scenario.step_timeout);
    let mut outcome = Ok(ExitCode::SUCCESS);
    loop {
        if stop.load(Ordering::SeqCst) {
            eprintln!(
                "recorder: stopped by signal; finishing {}",
                args.out.display()
            );
            break;
        }
        {
            let mut g = shared.lock().unwrap_or_else(|e| e.into_inner());
            if let Some(e) = g.error.take() {
                outcome = Err(anyhow::Error::new(e));
                break;
            }
            if let Some(t) = g.end_seen {
                // The last guidance and command may trail the end of run.
                if g.last_message.elapsed() > Duration::from_millis(500)
                    || t.elapsed() > Duration::from_secs(5)
                {
                    break;
                }
            }
            if g.last_message.elapsed() > quiet_limit {
                outcome = Err(anyhow::anyhow!(
                    "no traffic on {} for {:.0} s; finished {} with what arrived",
                    run_id.all(),
                    quiet_limit.as_secs_f64(),
                    args.out.display()
                ));
                break;
            }
            if let Some(rec) = g.rec.as_mut() {
                rec.maybe_flush()?;
            }
        }
        let Some(item) = bus.recv_timeout(Duration::from_millis(50)) else {
            continue;
        };
        if let Incoming::Liveliness { key, alive } = item {
            if let Some((node, alive)) = bus.note_liveliness(&key, alive)? {
                if node != Node::Recorder {
                    let (kind, what) = if alive {
                        (EventKind::NodeJoined, "joined")
                    } else {
                        (EventKind::NodeLeft, "left")
                    };
                    let mut g = shared.lock().unwrap_or_else(|e| e.into_inner());
                    if let Some(rec) = g.rec.as_mut() {
                        rec.note_event(kind, node.name(), &format!("{node} {what} ({key})"))?;
                    }
                }
            }
        }
    }
    let rec = shared
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .rec
        .take()
        .context("the recorder was already finished")?;
    let stats = rec
        .finish()
        .with_context(|| format!("finish {}", args.out.display()))?;
    bus.close();
    let missing: u64 = stats.values().map(|s| s.missing).sum();
    let dups: u64 = stats.values().map(|s| s.duplicates).sum();
    let received: u64 = stats.values().map(|s| s.received).sum();
    let peak_rss_kib = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmHWM:")).and_then(|l| {
                l.split_whitespace()
                    .nth(1)
                    .and_then(|v| v.parse::<u64>().ok())
            })
        });
    eprintln!(
        "recorder: {} messages on {} key expressions into {} ({missing} missing, {dups} duplicates){}",
        received,
        stats.len(),
        args.out.display(),
        peak_rss_kib.map(|k| format!("; peak RSS {:.1} MiB", k as f64 / 1024.0)).unwrap_or_default()
    );
    outcome
}

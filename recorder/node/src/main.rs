//! `recorder`: subscribes to all of a run's traffic (`cosim/<run>/**`) and writes it into one
//! MCAP file, optionally serving the Foxglove channels live over WebSocket. Parses the
//! command line, opens zenoh, fetches the scenario and runs [`recorder_node::run`].
//!
//! Stops once the plant ended the run and every node's last message is in, on
//! SIGINT/SIGTERM (finishing the file properly), or when the run goes quiet.

use anyhow::Result;
use bus::NodeArgs;
use clap::Parser;
use protocol::Node;
use recorder_node::live::LiveServer;
use std::path::PathBuf;
use std::process::ExitCode;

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
    recorder_node::subscribe(&mut bus)?;
    let (text, scenario) = args.node.scenario(&mut bus)?;
    let live = match args.live {
        Some(port) => {
            let l = LiveServer::start(&args.live_host, port, "cosim")?;
            bus::eline!("recorder: live view on ws://{}:{} (Foxglove: open connection → Foxglove WebSocket)", args.live_host, l.port());
            Some(Box::new(l) as Box<dyn recorder::LiveSink>)
        }
        None => None,
    };
    // A restarted recorder writes the next segment and goes on from what the earlier ones
    // hold (the gap is filled from the publishers' caches).
    let rejoined = args.node.rejoin || args.node.rejoin_step.is_some();
    let (out, earlier) = match recorder::next_segment(&args.out) {
        Some(out) if rejoined => {
            let earlier = recorder::RecordedRun::open(&args.out)?;
            bus::eline!(
                "recorder: restarted: {} segment(s) so far; writing {}",
                earlier.segments.len(),
                out.display()
            );
            (out, earlier.seqs)
        }
        _ => {
            // A new recording at this path replaces the old one, segments included.
            for old in recorder::segments(&args.out).iter().skip(1) {
                std::fs::remove_file(old)?;
            }
            (args.out.clone(), Default::default())
        }
    };
    let mut opts = recorder_node::Options::of(&scenario, &text, bus.run_id(), out.clone(), live)?;
    opts.earlier = earlier;
    let recorded = recorder_node::run(bus, opts, stop)?;
    if recorded.stopped {
        bus::eline!("recorder: stopped by signal; finished {}", out.display());
    }
    let stats = &recorded.stats;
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
    let without: Vec<&str> = recorded.without_done.iter().map(|n| n.name()).collect();
    bus::eline!(
        "recorder: {} messages on {} key expressions into {} ({missing} missing, {dups} duplicates, {} recovered from the publishers' caches){}{}",
        received,
        stats.len(),
        out.display(),
        recorded.recovered,
        if without.is_empty() { String::new() } else { format!("; no final tally from {}", without.join(", ")) },
        peak_rss_kib.map(|k| format!("; peak RSS {:.1} MiB", k as f64 / 1024.0)).unwrap_or_default()
    );
    Ok(ExitCode::SUCCESS)
}

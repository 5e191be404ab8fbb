//! `plant`: the simulated ship as its own process, and the clock of the run. Parses the
//! command line, opens zenoh, fetches the scenario and runs [`plant_node::run`].

use anyhow::{bail, Result};
use bus::NodeArgs;
use clap::Parser;
use plant::Plant;
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser)]
#[command(
    name = "plant",
    version,
    about = "3-DOF vessel plant node (Moe et al. 2014, eqs. 2-3)"
)]
struct Args {
    #[command(flatten)]
    node: NodeArgs,
    /// Nodes that must be up before the run starts, besides observer and controller
    /// (e.g. `trace`, `recorder`). Repeatable or comma-separated.
    #[arg(long, value_delimiter = ',', value_name = "NODE")]
    require: Vec<String>,
    /// Override the scenario's peer timeout, s.
    #[arg(long, value_name = "SECONDS")]
    peer_timeout: Option<f64>,
}

fn main() -> ExitCode {
    bus::exit_code("plant", run(Args::parse()))
}

fn run(args: Args) -> Result<ExitCode> {
    let required = plant_node::required_nodes(&args.require).map_err(anyhow::Error::msg)?;
    if let Some(rtf) = args.node.realtime {
        if !(rtf.is_finite() && rtf > 0.0) {
            bail!("--realtime {rtf}: the real-time factor must be > 0");
        }
    }
    let (bus, _text, scenario) = plant_node::join(&args.node)?;
    let mut opts = plant_node::Options::of(&scenario, required, args.node.realtime);
    opts.resume = match (args.node.rejoin_step, args.node.rejoin) {
        (Some(k), _) => plant_node::Resume::At(k),
        (None, true) => plant_node::Resume::AfterFailure,
        (None, false) => plant_node::Resume::Fresh,
    };
    opts.crash_at = args
        .node
        .debug_crash_at_step
        .filter(|_| opts.resume == plant_node::Resume::Fresh);
    if opts.resume != plant_node::Resume::Fresh && opts.checkpoint_every == 0 {
        bail!("--rejoin: this scenario publishes no plant checkpoints to go on from; set `[runtime] checkpoint_every` (or plan the restart: `[[faults]] kind = \"restart\", node = \"plant\"`)");
    }
    if let Some(secs) = args.peer_timeout {
        opts.peer_timeout = Duration::from_secs_f64(secs);
    }
    let end = plant_node::run(bus, Plant::new(&scenario.plant()), &opts)?;
    let waited = if end.recorder_wait_ms > 0 {
        format!(
            ", waited {:.1} s for a lagging sink",
            end.recorder_wait_ms as f64 / 1000.0
        )
    } else {
        String::new()
    };
    bus::eline!(
        "plant: {} measurements, {} deadline misses{waited}, {:?}",
        end.steps,
        end.deadline_misses,
        end.reason
    );
    Ok(ExitCode::SUCCESS)
}

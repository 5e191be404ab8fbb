//! `cosim replay`: a node's logged inputs into today's library.

use super::write_out;
use anyhow::Result;
use cosim::replay::{Feed, ReplayNode};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct ReplayArgs {
    /// The recorded run (MCAP).
    file: PathBuf,
    /// The node to replay.
    #[arg(long, value_parser = ["controller", "observer"])]
    node: String,
    /// Largest difference allowed per output, in its unit (0: bit for bit).
    #[arg(long, default_value_t = 0.0)]
    tolerance: f64,
    /// Replay with a changed gain, e.g. `--set k_psi=0.05` (repeatable): where does today's
    /// choice depart from the recorded run?
    #[arg(long, value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Print the result as JSON.
    #[arg(long)]
    json: bool,
    /// Feed the node what was sent (the logged messages into the library as they are)
    /// instead of what it received through the recorded scenario's fault plan.
    #[arg(long)]
    no_faults: bool,
}

pub fn run(args: &ReplayArgs) -> Result<ExitCode> {
    let mut rec = cosim::report::open(&args.file)?;
    cosim::replay::apply_overrides(&mut rec.scenario, &args.set)?;
    let node = if args.node == "observer" {
        ReplayNode::Observer
    } else {
        ReplayNode::Controller
    };
    let feed = if args.no_faults {
        Feed::Sent
    } else {
        Feed::Received
    };
    let r = cosim::replay::replay(&rec.log, &rec.scenario, node, args.tolerance, feed)?;
    if args.json {
        say!("{}", serde_json::to_string_pretty(&r)?)?;
    } else {
        write_out(&cosim::replay::table(&r))?;
    }
    Ok(if r.first_divergent_step.is_none() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

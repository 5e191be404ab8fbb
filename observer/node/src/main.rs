//! `observer`: the current observer (6) as its own process. Parses the command line, opens
//! zenoh, fetches the scenario and runs [`observer_node::run`]. Exits 0 when the plant ends
//! the run (1 if it failed).

use anyhow::Result;
use bus::NodeArgs;
use clap::Parser;
use protocol::Node;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "observer",
    version,
    about = "Ocean current observer node (Moe et al. 2014, eq. 6)"
)]
struct Args {
    #[command(flatten)]
    node: NodeArgs,
}

fn main() -> ExitCode {
    bus::exit_code("observer", run(Args::parse()))
}

fn run(args: Args) -> Result<ExitCode> {
    let mut bus = args.node.open(Node::Observer)?;
    observer_node::subscribe(&mut bus)?;
    let (_, scenario) = args.node.scenario(&mut bus)?;
    bus.install_faults(&scenario.faults, scenario.h);
    let follow = bus::Follow::of(&scenario).with_args(&args.node);
    let end = observer_node::run(bus, scenario.observer(), &follow)?;
    Ok(bus::end_exit_code(&end))
}

//! `controller`: guidance, update law and the surge/yaw controllers as their own process.
//! Parses the command line, opens zenoh, fetches the scenario, checks the paper's
//! assumptions, and runs [`controller_node::run`] on the controller's own configuration
//! (which has no current). Exits 0 when the plant ends the run (1 if it failed).

use anyhow::Result;
use bus::NodeArgs;
use clap::Parser;
use controller::Controller;
use protocol::Node;
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser)]
#[command(
    name = "controller",
    version,
    about = "Path-following controller node (Moe et al. 2014, eqs. 8-14)"
)]
struct Args {
    #[command(flatten)]
    node: NodeArgs,
    /// Debug: sleep this long before publishing a command (to provoke deadline misses).
    #[arg(long, default_value_t = 0.0, value_name = "MS")]
    debug_delay_ms: f64,
    /// Debug: apply --debug-delay-ms to every N-th step only.
    #[arg(long, default_value_t = 1, value_name = "N")]
    debug_delay_every: u64,
}

fn main() -> ExitCode {
    bus::exit_code("controller", run(Args::parse()))
}

fn run(args: Args) -> Result<ExitCode> {
    let mut bus = args.node.open(Node::Controller)?;
    controller_node::subscribe(&mut bus)?;
    let (_, scenario) = args.node.scenario(&mut bus)?;
    bus.install_faults(&scenario.faults, scenario.h);
    scenario::assumptions::require(&scenario)?;
    let controller = Controller::new(&scenario.controller())?;
    let opts = controller_node::Options {
        follow: bus::Follow::of(&scenario).with_args(&args.node),
        debug_delay: Duration::from_secs_f64(if args.debug_delay_ms.is_finite() {
            args.debug_delay_ms.clamp(0.0, 1e6) / 1000.0
        } else {
            0.0
        }),
        debug_delay_every: args.debug_delay_every,
        outages: scenario.faults.outages(),
    };
    let end = controller_node::run(bus, controller, &opts)?;
    Ok(bus::end_exit_code(&end))
}

//! `fmu-node`: a foreign FMU in a node role, as its own process. Parses the command line,
//! opens zenoh, fetches the scenario, opens the FMU (checked against the mapping) and runs our
//! node's loop over it. An FMU's crash ends this process only; the launcher's supervisor
//! rules then apply.

use anyhow::{bail, Result};
use bus::NodeArgs;
use clap::Parser;
use cosim_fmu::mapping::{self, parse_pair, Mapping};
use cosim_fmu::Role;
use cosim_fmu_import::Fmu;
use protocol::Node;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser)]
#[command(
    name = "fmu-node",
    version,
    about = "A foreign FMU as a node (docs/fmi.md)"
)]
struct Args {
    #[command(flatten)]
    node: NodeArgs,
    /// The FMU (FMI 2.0 co-simulation); default: the scenario's `[nodes.<role>] fmu`,
    /// relative to the scenario file.
    #[arg(long)]
    fmu: Option<PathBuf>,
    /// The node role it takes: plant, observer or controller.
    #[arg(long, default_value = "controller")]
    role: String,
    /// An FMU input and the field it reads (repeatable); none: by name.
    #[arg(long, value_name = "VAR=FIELD")]
    input: Vec<String>,
    /// An FMU output and the field it writes (repeatable); none: by name.
    #[arg(long, value_name = "VAR=FIELD")]
    output: Vec<String>,
    /// An FMU parameter and its value, set before initialisation (repeatable). Any of
    /// --input, --output, --parameter replaces the scenario's `[nodes.<role>]` tables.
    #[arg(long, value_name = "NAME=VALUE")]
    parameter: Vec<String>,
    /// As the plant: the nodes besides the plant, observer and controller it waits for.
    #[arg(long, value_delimiter = ',', value_name = "NODE")]
    require: Vec<String>,
}

fn main() -> ExitCode {
    bus::exit_code("fmu-node", run(Args::parse()))
}

fn run(args: Args) -> Result<ExitCode> {
    let Some(role) = Role::parse(&args.role) else {
        bail!("--role {}: plant, observer or controller", args.role);
    };
    match role {
        Role::Plant => return run_plant(&args),
        Role::Observer => return run_observer(&args),
        Role::Controller => {}
    }
    let mut bus = args.node.open(Node::Controller)?;
    controller_node::subscribe(&mut bus)?;
    let (text, scenario) = args.node.scenario(&mut bus)?;
    bus.install_faults(&scenario.faults, scenario.h);
    let (path, mapping) = binding(&args, Node::Controller, &text, &scenario)?;
    let fmu = Fmu::open(&path, Role::Controller, &mapping, scenario.h, "controller")?;
    let model = fmu_node::FmuController::new(fmu, scenario.h);
    let opts = controller_node::Options {
        follow: bus::Follow::of(&scenario).with_args(&args.node),
        debug_delay: Duration::ZERO,
        debug_delay_every: 1,
        outages: scenario.faults.outages(),
    };
    let end = controller_node::run(bus, model, &opts)?;
    Ok(bus::end_exit_code(&end))
}

/// The FMU as the plant: the clock of the run, as the `plant` binary runs our library.
fn run_plant(args: &Args) -> Result<ExitCode> {
    if args.node.rejoin || args.node.rejoin_step.is_some() {
        bail!(
            "--rejoin: an FMU plant cannot go on from a checkpoint; run it without plant restarts"
        );
    }
    let required = plant_node::required_nodes(&args.require).map_err(anyhow::Error::msg)?;
    let (bus, text, scenario) = plant_node::join(&args.node)?;
    let opts = plant_node::Options::of(&scenario, required, args.node.realtime);
    let (path, mapping) = binding(args, Node::Plant, &text, &scenario)?;
    let fmu = Fmu::open(&path, Role::Plant, &mapping, scenario.h, "plant")?;
    let model = fmu_node::FmuPlant::new(fmu, scenario.h)?;
    let end = plant_node::run(bus, model, &opts)?;
    bus::eline!(
        "fmu-node (plant): {} measurements, {:?}",
        end.steps,
        end.reason
    );
    Ok(ExitCode::SUCCESS)
}

/// The FMU as the observer.
fn run_observer(args: &Args) -> Result<ExitCode> {
    let mut bus = args.node.open(Node::Observer)?;
    observer_node::subscribe(&mut bus)?;
    let (text, scenario) = args.node.scenario(&mut bus)?;
    bus.install_faults(&scenario.faults, scenario.h);
    let (path, mapping) = binding(args, Node::Observer, &text, &scenario)?;
    let fmu = Fmu::open(&path, Role::Observer, &mapping, scenario.h, "observer")?;
    let follow = bus::Follow::of(&scenario).with_args(&args.node);
    let end = observer_node::run(
        bus,
        fmu_node::FmuObserverStart::new(fmu, scenario.h),
        &follow,
    )?;
    Ok(bus::end_exit_code(&end))
}

/// The FMU to open and its mapping: the flags' (`--fmu`, `--input`, `--output`,
/// `--parameter`) where given, else the scenario's `[nodes.<role>]` (its `fmu` relative to the
/// scenario file), else by name.
fn binding(
    args: &Args,
    node: Node,
    text: &protocol::ScenarioText,
    scenario: &scenario::Scenario,
) -> Result<(PathBuf, Mapping)> {
    let section = scenario.nodes.get(node);
    let pairs = |list: &[String]| -> Result<Vec<(String, String)>> {
        list.iter()
            .map(|p| parse_pair(p).map_err(anyhow::Error::msg))
            .collect()
    };
    let flags = !args.input.is_empty() || !args.output.is_empty() || !args.parameter.is_empty();
    let mapping = match section {
        Some(s) if !flags => mapping::from_scenario(s)
            .map_err(|e| anyhow::anyhow!("{}: [nodes.{node}]: {e}", text.origin))?,
        _ => Mapping {
            inputs: pairs(&args.input)?,
            outputs: pairs(&args.output)?,
            parameters: args
                .parameter
                .iter()
                .map(|p| mapping::parse_parameter(p).map_err(anyhow::Error::msg))
                .collect::<Result<_>>()?,
        },
    };
    let path = match (&args.fmu, section) {
        (Some(p), _) => p.clone(),
        (None, Some(s)) => Path::new(&text.origin)
            .parent()
            .unwrap_or(Path::new("."))
            .join(&s.fmu),
        (None, None) => bail!(
            "no FMU for the {node}: give --fmu F.fmu, or write [nodes.{node}] fmu = \"F.fmu\" in the scenario"
        ),
    };
    Ok((path, mapping))
}

//! The distributed run: plant, observer and controller (and the recorder) as child processes
//! over zenoh, and this process as the run's trace sink (node `trace`), assembling the trace
//! from what crossed the network. The run's state machine is [`crate::run`].

use crate::children::{node_binary, Processes};
use crate::run::{collect, Outcome};
use anyhow::{Context, Result};
use bus::{Bus, ZenohArgs};
use protocol::{Node, RunId, ScenarioText, Topic};
use scenario::Scenario;
use std::path::PathBuf;

/// Options of a distributed run.
#[derive(Debug, Clone)]
pub struct Options {
    /// Folder with the `plant`, `observer` and `controller` binaries.
    pub bin_dir: PathBuf,
    pub run_id: RunId,
    /// Real-time factor (None: lockstep).
    pub realtime: Option<f64>,
    /// zenoh options of the launcher's own session; children connect to it.
    pub zenoh: ZenohArgs,
    /// Extra arguments per node (debug options).
    pub controller_args: Vec<String>,
    pub observer_args: Vec<String>,
    /// Extra arguments of the plant (debug crash).
    pub plant_args: Vec<String>,
    /// Record the run into this MCAP file (starts the `recorder` node).
    pub record: Option<PathBuf>,
    /// Serve the Foxglove channels live on this port (needs `record`).
    pub live: Option<u16>,
    pub quiet: bool,
    /// Keep the trace sink's rows when recording (default: the recording's, which proves
    /// it holds every row).
    pub trace_from_sink: bool,
    /// Roles taken by a foreign FMU (`[nodes.<role>]`), with the FMU's absolute path: their
    /// process is `fmu-node --role <role> --fmu <path>`, which reads the mapping from the
    /// scenario it fetches.
    pub fmus: Vec<(Node, PathBuf)>,
}

impl Options {
    /// The FMU taking `node`'s role, if one does.
    pub fn fmu(&self, node: Node) -> Option<&PathBuf> {
        self.fmus.iter().find(|(n, _)| *n == node).map(|(_, p)| p)
    }
}

/// Run a scenario as separate processes; blocks until every child has exited.
pub fn run(scenario: &Scenario, text: &ScenarioText, opts: &Options) -> Result<Outcome> {
    let mut nodes = Vec::new();
    if opts.record.is_some() {
        // First, so that it is up while the others start.
        nodes.push(Node::Recorder);
    }
    nodes.extend([Node::Plant, Node::Observer, Node::Controller]);
    let binaries: Vec<(Node, PathBuf)> = nodes
        .into_iter()
        .map(|n| {
            let name = if opts.fmu(n).is_some() {
                "fmu-node"
            } else {
                n.name()
            };
            node_binary(&opts.bin_dir, name).map(|p| (n, p))
        })
        .collect::<Result<_>>()?;
    let stop = bus::stop_flag();

    // The launcher's session: listens on loopback, children connect to it and find each
    // other by gossip.
    let full = opts.record.is_none() || opts.trace_from_sink;
    let (mut bus, connect_to) = open_sink(&opts.run_id, &opts.zenoh, full)?;
    bus.serve_scenario(text)?;
    bus.declare_alive()?;

    let child_zenoh = ZenohArgs {
        connect: connect_to,
        listen: Vec::new(),
        tls_identity: None,
        ..opts.zenoh.clone()
    };
    let mut common: Vec<String> = ["--run-id".to_string(), opts.run_id.to_string()]
        .into_iter()
        .chain(child_zenoh.to_args())
        .collect();
    // Every node knows the pace (a restarted one rejoins differently in real time).
    if let Some(rtf) = opts.realtime {
        common.extend(["--realtime".into(), rtf.to_string()]);
    }
    let mut children = Processes::default();
    for (node, binary) in &binaries {
        let mut args = common.clone();
        if let Some(fmu) = opts.fmu(*node) {
            args.extend([
                "--role".to_string(),
                node.name().to_string(),
                "--fmu".to_string(),
                fmu.display().to_string(),
            ]);
        }
        match node {
            Node::Plant => {
                let mut require = vec!["trace".to_string()];
                if opts.record.is_some() {
                    require.push("recorder".into());
                }
                args.extend(["--require".into(), require.join(",")]);
                args.extend(opts.plant_args.iter().cloned());
            }
            Node::Controller => args.extend(opts.controller_args.iter().cloned()),
            Node::Observer => args.extend(opts.observer_args.iter().cloned()),
            Node::Recorder => {
                if let Some(out) = &opts.record {
                    args.extend(["--out".into(), out.display().to_string()]);
                }
                if let Some(port) = opts.live {
                    args.extend(["--live".into(), port.to_string()]);
                }
            }
            _ => {}
        }
        children.spawn(*node, binary, &args)?;
    }

    let mut outcome = collect(bus, scenario, &mut children, &stop, opts.quiet, full)?;
    if let Some(path) = &opts.record {
        crate::recorded::take_log(
            &mut outcome,
            path,
            &scenario.faults.outages(),
            opts.trace_from_sink,
        )?;
    }
    Ok(outcome)
}

/// Open the launcher's trace sink session and subscriptions (not yet declared alive): a peer
/// listens on a loopback port for the children it starts (a client has the router). Returns
/// the bus and the endpoints the children connect to.
pub fn open_sink(run_id: &RunId, zenoh: &ZenohArgs, full: bool) -> Result<(Bus, Vec<String>)> {
    let mut zenoh = zenoh.clone();
    let mut connect_to = zenoh.connect.clone();
    if zenoh.listen.is_empty() && zenoh.mode.as_deref() != Some("client") {
        let proto = zenoh.link_protocol();
        let port = bus::free_loopback_port_for(proto).context("no free loopback port")?;
        zenoh.listen = vec![format!("{proto}/127.0.0.1:{port}")];
    }
    connect_to.extend(zenoh.listen.iter().cloned());
    let mut bus = Bus::open(&zenoh, run_id.clone(), Node::Trace)?;
    subscribe_sink(&mut bus, full)?;
    Ok((bus, connect_to))
}

/// The trace sink's subscriptions ([`crate::run::sink_topics`]), liveliness and its stop
/// publisher.
pub fn subscribe_sink(bus: &mut Bus, full: bool) -> Result<()> {
    for &t in crate::run::sink_topics(full) {
        bus.subscribe(t)?;
    }
    bus.watch_liveliness()?;
    bus.advertise(Topic::Stop)?;
    // The launcher keeps the newest plant checkpoint for a plant it starts again.
    bus.serve_checkpoints()?;
    Ok(())
}

/// A trace sink only (`cosim trace`): joins run `run_id` as node `trace` and collects the
/// run's records until the plant ends it. The plant must be started with `--require trace`.
/// Without a scenario it is fetched from the run's queryable.
pub fn sink_only(
    scenario: Option<&Scenario>,
    run_id: &RunId,
    zenoh: &ZenohArgs,
    quiet: bool,
) -> Result<(Scenario, Outcome)> {
    let stop = bus::stop_flag();
    // Joins nodes started elsewhere: the listen default of the options (every interface
    // when --connect names another host), not a loopback port of its own.
    let mut bus = Bus::open(zenoh, run_id.clone(), Node::Trace)?;
    subscribe_sink(&mut bus, true)?;
    let scenario = match scenario {
        Some(s) => s.clone(),
        None => {
            let text = bus.fetch_scenario(crate::run::SCENARIO_TIMEOUT)?;
            Scenario::from_toml(&text.toml, &text.origin)?
        }
    };
    bus.declare_alive()?;
    let outcome = collect(
        bus,
        &scenario,
        &mut Processes::default(),
        &stop,
        quiet,
        true,
    )?;
    Ok((scenario, outcome))
}

//! `cosim run`: one scenario, in one of the four run modes.

use super::{add_records, finish_outputs, open_trace};
use anyhow::{Context, Result};
use cosim::progress::Progress;
use cosim::record::TraceWriter;
use cosim::summary::SummaryBuilder;
use cosim::{children, distributed};
use protocol::Node;
use scenario::{assumptions, Scenario};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(clap::Args)]
pub struct RunArgs {
    /// Scenario file (TOML).
    scenario: PathBuf,
    /// Run plant, observer and controller in one loop in this process instead of as
    /// separate processes.
    #[arg(long, conflicts_with = "in_memory")]
    in_process: bool,
    /// Run the node loops over the in-memory transport, taking turns on one thread of this
    /// process (the same code as the separate processes, without zenoh).
    #[arg(long)]
    in_memory: bool,
    #[command(flatten)]
    outputs: super::Outputs,
    /// Run id (default: derived from the scenario name, process id and time).
    #[arg(long)]
    run_id: Option<String>,
    /// Pace the run to wall time × RTF (default 1.0) instead of lockstep.
    #[arg(long, value_name = "RTF", num_args = 0..=1, default_missing_value = "1.0")]
    realtime: Option<f64>,
    /// Folder with the plant, observer and controller binaries (default: next to cosim).
    #[arg(long, value_name = "DIR")]
    bin_dir: Option<PathBuf>,
    /// Record every message into this MCAP file (default: runs/<scenario>-<time>.mcap).
    #[arg(long, value_name = "FILE.mcap")]
    out: Option<PathBuf>,
    /// Do not start the recorder.
    #[arg(long, conflicts_with = "out")]
    no_record: bool,
    /// With a recording, write the trace sink's rows instead of the recording's (what
    /// `cosim campaign` compares; the recording can miss the in-flight tail of a process
    /// killed while the recorder lagged).
    #[arg(long, hide = true)]
    trace_from_sink: bool,
    /// Serve the Foxglove channels live over WebSocket while recording (default port 8765).
    #[arg(long, value_name = "PORT", num_args = 0..=1, default_missing_value = "8765")]
    live: Option<u16>,
    /// Debug: the controller sleeps this long before each command (provokes deadline misses).
    #[arg(long, value_name = "MS", hide = true)]
    debug_controller_delay_ms: Option<f64>,
    /// Debug: apply the controller delay to every N-th step only.
    #[arg(long, value_name = "N", hide = true)]
    debug_controller_delay_every: Option<u64>,
    /// Debug: NODE (observer or controller) fails at step K, e.g. `controller@6000` (to
    /// exercise `[supervisor]`). Repeatable.
    #[arg(long, value_name = "NODE@K", hide = true)]
    debug_crash: Vec<String>,
    #[command(flatten)]
    zenoh: bus::ZenohArgs,
}

fn default_run_id(s: &Scenario) -> String {
    let name: String = s
        .name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' {
                c
            } else {
                '_'
            }
        })
        .take(32)
        .collect();
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    format!("{name}-{secs}-{}", std::process::id())
}

/// How a scenario runs, parsed once from the flags.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RunMode {
    /// Plant, observer and controller in one loop of this process (`--in-process`).
    InProcess,
    /// The node loops taking turns on one thread of this process over the in-memory transport
    /// (`--in-memory`), in lockstep.
    InMemory,
    /// Separate processes over zenoh, in lockstep (the default).
    Lockstep,
    /// Separate processes over zenoh, paced to wall time × `rtf` (`--realtime RTF`).
    RealTime { rtf: f64 },
}

impl RunMode {
    /// The mode the flags ask for, or why they do not fit together or with scenario `s`.
    pub fn of(args: &RunArgs, s: &Scenario) -> Result<RunMode> {
        let scenario = args.scenario.display();
        if let Some((node, _)) = s.nodes.iter().next() {
            let flag = if args.in_process {
                Some("--in-process")
            } else if args.in_memory {
                Some("--in-memory")
            } else {
                None
            };
            if let Some(flag) = flag {
                anyhow::bail!(
                    "{scenario}: its {node} is an FMU ([nodes.{node}]), whose code runs in a process of its own (fmu-node): drop {flag}"
                );
            }
            let debug = match node {
                Node::Controller => {
                    args.debug_controller_delay_ms.is_some()
                        || args.debug_controller_delay_every.is_some()
                }
                _ => false,
            } || args
                .debug_crash
                .iter()
                .any(|c| c.starts_with(&format!("{node}@")));
            if debug {
                anyhow::bail!(
                    "{scenario}: the --debug-… flags act on our own {node}, and the scenario's {node} is an FMU ([nodes.{node}]): drop them"
                );
            }
        }
        if args.in_process {
            if args.realtime.is_some() {
                anyhow::bail!(
                    "--realtime paces the distributed run; drop --in-process or --realtime"
                );
            }
            if !s.faults.is_empty() {
                anyhow::bail!(
                    "{scenario}: its [[faults]] act between the nodes, and --in-process has none (one loop, no messages): drop --in-process (separate processes) or use --in-memory (threads)"
                );
            }
            return Ok(RunMode::InProcess);
        }
        if args.in_memory {
            if args.realtime.is_some() {
                anyhow::bail!(
                    "--realtime paces the distributed run; drop --in-memory or --realtime"
                );
            }
            if !s.faults.process_faults().is_empty() {
                anyhow::bail!(
                    "{scenario}: its kill and pause faults act on processes, and --in-memory runs the nodes as threads: drop --in-memory"
                );
            }
            if args.live.is_some() {
                anyhow::bail!(
                    "--live serves a recorder process's channels: drop --in-memory or --live"
                );
            }
            return Ok(RunMode::InMemory);
        }
        match args.realtime {
            None => Ok(RunMode::Lockstep),
            Some(rtf) if rtf.is_finite() && rtf > 0.0 => Ok(RunMode::RealTime { rtf }),
            Some(rtf) => anyhow::bail!("--realtime {rtf}: the real-time factor must be > 0"),
        }
    }

    /// The summary's name of the mode.
    pub fn name(self) -> &'static str {
        match self {
            RunMode::InProcess => "in-process",
            RunMode::InMemory => "in-memory-lockstep",
            RunMode::Lockstep => "distributed-lockstep",
            RunMode::RealTime { .. } => "distributed-realtime",
        }
    }
}

pub fn run(args: &RunArgs) -> Result<ExitCode> {
    // Read once: the scenario checked here is the text the nodes get.
    let source = scenario::Source::read(&args.scenario)?;
    let s = source.parse()?;
    assumptions::require(&s)?;
    let mode = RunMode::of(args, &s)?;
    let fmus = fmu_nodes(&source, &s, &args.scenario)?;
    match mode {
        RunMode::InProcess => in_process(args, &s),
        mode => nodes(args, &s, source.into(), mode, fmus),
    }
}

/// The FMUs of the scenario's `[nodes.<role>]` (`fmu` relative to the scenario file), each
/// checked against its mapping before anything starts, without loading its code (that runs
/// in the fmu-node process only): per role, the FMU's absolute path.
fn fmu_nodes(
    source: &scenario::Source,
    s: &Scenario,
    file: &std::path::Path,
) -> Result<Vec<(Node, PathBuf)>> {
    let dir = file.parent().unwrap_or(std::path::Path::new("."));
    s.nodes
        .iter()
        .map(|(node, f)| {
            let key = format!("nodes.{node}.fmu");
            let role = cosim_fmu::Role::parse(node.name())
                .ok_or_else(|| source.error_at(&key, format!("{node}: not an FMU role")))?;
            let mapping = cosim_fmu::mapping::from_scenario(f)
                .map_err(|e| source.error_at(&format!("nodes.{node}.parameters"), e))?;
            let path = dir.join(&f.fmu);
            cosim_fmu_import::inspect(&path, role, &mapping, s.h)
                .map_err(|e| source.error_at(&key, e.to_string()))?;
            let path = std::fs::canonicalize(&path)
                .map_err(|e| source.error_at(&key, format!("{}: {e}", path.display())))?;
            Ok((node, path))
        })
        .collect()
}

fn in_process(args: &RunArgs, s: &Scenario) -> Result<ExitCode> {
    let start = Instant::now();
    let mut trace = open_trace(args.outputs.trace.as_deref())?;
    let mut summary = SummaryBuilder::new(s, RunMode::InProcess.name());
    let mut progress = Progress::new(s.duration, args.outputs.quiet);
    let mut io_error = None;
    cosim::inprocess::run(s, |rec, truth| {
        summary.add(rec);
        summary.true_current(Some((truth.current_x, truth.current_y)));
        progress.update(rec.t, rec.step + 1);
        if let Some(t) = trace.as_mut() {
            if let Err(e) = t.write(rec) {
                io_error = Some(e);
                return false;
            }
        }
        true
    })?;
    progress.finish();
    if let Some(e) = io_error {
        if let Some(t) = trace {
            t.abandon();
        }
        return Err(e).context("cannot write the trace");
    }
    let summary = summary.finish(start.elapsed().as_secs_f64(), 0);
    finish_outputs(args.outputs.summary_json.as_deref(), trace, &summary)?;
    Ok(ExitCode::SUCCESS)
}

/// The extra arguments of the plant's, the observer's and the controller's processes (the
/// hidden debug flags).
struct NodeArgs {
    plant: Vec<String>,
    observer: Vec<String>,
    controller: Vec<String>,
}

impl NodeArgs {
    fn of(args: &RunArgs) -> Result<NodeArgs> {
        let mut n = NodeArgs {
            plant: Vec::new(),
            observer: Vec::new(),
            controller: Vec::new(),
        };
        if let Some(ms) = args.debug_controller_delay_ms {
            n.controller
                .extend(["--debug-delay-ms".to_string(), ms.to_string()]);
        }
        if let Some(every) = args.debug_controller_delay_every {
            n.controller
                .extend(["--debug-delay-every".to_string(), every.to_string()]);
        }
        for spec in &args.debug_crash {
            let (node, step) = spec
                .split_once('@')
                .and_then(|(n, k)| Some((n, k.parse::<u64>().ok()?)))
                .ok_or_else(|| {
                    anyhow::anyhow!("--debug-crash {spec}: use NODE@STEP, e.g. controller@6000")
                })?;
            let crash = ["--debug-crash-at-step".to_string(), step.to_string()];
            match node {
                "controller" => n.controller.extend(crash),
                "observer" => n.observer.extend(crash),
                "plant" => n.plant.extend(crash),
                other => anyhow::bail!(
                    "--debug-crash {spec}: {other:?} is not plant, observer or controller"
                ),
            }
        }
        Ok(n)
    }
}

/// Where the recording goes (`None`: `--no-record`).
fn record_path(args: &RunArgs, s: &Scenario) -> Result<Option<PathBuf>> {
    if args.no_record {
        if args.live.is_some() {
            anyhow::bail!("--live serves the recorder's channels: drop --no-record");
        }
        return Ok(None);
    }
    if let Some(p) = &args.out {
        return Ok(Some(p.clone()));
    }
    std::fs::create_dir_all("runs").context("cannot create the folder runs/")?;
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    Ok(Some(PathBuf::from(format!("runs/{}-{secs}.mcap", s.name))))
}

/// The node loops as processes (lockstep or real time) or as threads in memory.
/// `text`: the scenario resolved (`extends`), what the nodes fetch and the recorder keeps.
fn nodes(
    args: &RunArgs,
    s: &Scenario,
    text: protocol::ScenarioText,
    mode: RunMode,
    fmus: Vec<(Node, PathBuf)>,
) -> Result<ExitCode> {
    let run_id = protocol::RunId::new(&args.run_id.clone().unwrap_or_else(|| default_run_id(s)))?;
    let node_args = NodeArgs::of(args)?;
    let record = record_path(args, s)?;
    let opts = distributed::Options {
        bin_dir: args
            .bin_dir
            .clone()
            .unwrap_or_else(children::default_bin_dir),
        run_id,
        realtime: match mode {
            RunMode::RealTime { rtf } => Some(rtf),
            _ => None,
        },
        zenoh: args.zenoh.clone(),
        controller_args: node_args.controller,
        observer_args: node_args.observer,
        plant_args: node_args.plant,
        record: record.clone(),
        live: args.live,
        quiet: args.outputs.quiet,
        trace_from_sink: args.trace_from_sink,
        fmus,
    };
    if mode != RunMode::InMemory {
        // Fail before anything starts if a binary is missing.
        let recorder: &[&str] = if record.is_some() { &["recorder"] } else { &[] };
        let fmu: &[&str] = if opts.fmus.is_empty() {
            &[]
        } else {
            &["fmu-node"]
        };
        for n in ["plant", "observer", "controller"]
            .iter()
            .chain(recorder)
            .chain(fmu)
        {
            children::node_binary(&opts.bin_dir, n)?;
        }
    }
    let trace = open_trace(args.outputs.trace.as_deref())?;
    let start = Instant::now();
    let result = if mode == RunMode::InMemory {
        let mopts = cosim::memory::Options {
            run_id: opts.run_id.clone(),
            record: record.clone(),
            quiet: args.outputs.quiet,
        };
        cosim::memory::run(s, &text, &mopts)
    } else {
        distributed::run(s, &text, &opts)
    };
    let outcome = match result {
        Ok(o) => o,
        Err(e) => {
            if let Some(t) = trace {
                t.abandon();
            }
            return Err(e);
        }
    };
    let wall = start.elapsed().as_secs_f64();
    conclude(args, s, mode, &opts, &outcome, trace, wall)
}

/// What a run of the node loops prints and writes once it is over, and its exit code.
fn conclude(
    args: &RunArgs,
    s: &Scenario,
    mode: RunMode,
    opts: &distributed::Options,
    outcome: &cosim::run::Outcome,
    mut trace: Option<TraceWriter>,
    wall: f64,
) -> Result<ExitCode> {
    let mut summary = SummaryBuilder::new(s, mode.name());
    let misses = outcome.end.as_ref().map(|e| e.deadline_misses).unwrap_or(0);
    summary.true_current(outcome.final_current);
    let summary = add_records(summary, &outcome.records, &mut trace, wall, misses)?;
    bus::eline!(
        "run {}: {}",
        opts.run_id,
        children::status_report(&outcome.children)
    );
    super::report_repair(outcome);
    if !outcome.events.is_empty() {
        let ev: Vec<String> = outcome
            .events
            .iter()
            .map(|(k, n)| format!("{} {n}", k.name()))
            .collect();
        bus::eline!("events: {}", ev.join(", "));
    }
    finish_outputs(args.outputs.summary_json.as_deref(), trace, &summary)?;
    if let Some(r) = &opts.record {
        say!(
            "  recorded to {} (open it in Foxglove; `cosim report {}` summarises it)",
            r.display(),
            r.display()
        )?;
    }
    if !outcome.without_done.is_empty() {
        let names: Vec<&str> = outcome.without_done.iter().map(|n| n.name()).collect();
        bus::eline!(
            "warning: no final tally (Done) from {}: their last messages may be missing",
            names.join(", ")
        );
    }
    let all_ok = outcome
        .children
        .iter()
        .all(|(_, s)| s.as_ref().is_some_and(|s| s.success));
    Ok(if outcome.interrupted {
        ExitCode::from(130)
    } else if all_ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

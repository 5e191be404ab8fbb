//! The distributed run: plant, observer and controller as child processes over zenoh, and
//! this process as the run's trace sink (node `trace`), assembling the trace from what
//! crossed the network.

use crate::progress::Progress;
use crate::record::StepRecord;
use anyhow::{bail, Context, Result};
use bus::{Bus, Incoming, ZenohArgs};
use protocol::{
    Command, EndOfRun, EndReason, Estimate, Event, EventKind, Guidance, Measurement, Node, RunId,
    Scenario, ScenarioText, StopRequest, Topic, Truth,
};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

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
    /// Record the run into this MCAP file (starts the `recorder` node).
    pub record: Option<PathBuf>,
    /// Serve the Foxglove channels live on this port (needs `record`).
    pub live: Option<u16>,
    pub quiet: bool,
}

/// What a distributed run produced.
#[derive(Debug)]
pub struct Outcome {
    /// Complete rows (steps with measurement, estimate, guidance and command), in order.
    pub records: Vec<StepRecord>,
    pub end: Option<EndOfRun>,
    /// Exit status per child, in start order.
    pub children: Vec<(Node, Option<ExitStatus>)>,
    /// Events received, by kind.
    pub events: BTreeMap<EventKind, u64>,
    /// Steps whose plant truth shows a clipped actuator.
    pub plant_saturated_steps: u64,
    /// The user asked for a stop.
    pub interrupted: bool,
    /// Wall time from the first measurement to the end of run as seen by the sink, s.
    pub stepping_wall_s: f64,
}

/// Find a node binary next to the launcher (or in `bin_dir`).
pub fn node_binary(bin_dir: &Path, name: &str) -> Result<PathBuf> {
    let path = bin_dir.join(format!("{name}{}", std::env::consts::EXE_SUFFIX));
    if path.is_file() {
        Ok(path)
    } else {
        bail!(
            "node binary `{name}` not found in {}: build the workspace first (`cargo build --release`) or pass --bin-dir",
            bin_dir.display()
        )
    }
}

/// Default folder of the node binaries: the launcher's own.
pub fn default_bin_dir() -> PathBuf {
    std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf))
        .unwrap_or_else(|| PathBuf::from("."))
}

/// `plant: exit status: 0, …` for an error message.
pub fn status_report(statuses: &[(Node, Option<ExitStatus>)]) -> String {
    statuses
        .iter()
        .map(|(n, s)| {
            format!(
                "{n}: {}",
                s.map(|s| s.to_string()).unwrap_or_else(|| "killed".into())
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// Is a program on the PATH?
fn which(program: &str) -> bool {
    std::env::var_os("PATH")
        .is_some_and(|paths| std::env::split_paths(&paths).any(|d| d.join(program).is_file()))
}

struct Children {
    list: Vec<(Node, Child, Option<ExitStatus>)>,
}

impl Children {
    fn spawn(&mut self, node: Node, binary: &Path, args: &[String]) -> Result<()> {
        // The recorder is off the critical path of the lockstep loop and loses nothing when it
        // runs late (publishers block rather than drop): give it a lower CPU priority so that
        // on a small machine it takes the idle time rather than the loop's.
        let mut cmd = if node == Node::Recorder && which("nice") {
            let mut c = std::process::Command::new("nice");
            c.arg("-n").arg("19").arg(binary);
            c
        } else {
            std::process::Command::new(binary)
        };
        cmd.args(args).stdin(Stdio::null());
        #[cfg(unix)]
        {
            // Own process group: a terminal's Ctrl-C reaches the launcher only, which stops
            // the children cleanly.
            use std::os::unix::process::CommandExt;
            cmd.process_group(0);
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("cannot start {}", binary.display()))?;
        self.list.push((node, child, None));
        Ok(())
    }

    /// Poll; returns the first child that failed (non-zero) since the last poll.
    fn poll(&mut self) -> Option<(Node, ExitStatus)> {
        let mut failed = None;
        for (node, child, status) in &mut self.list {
            if status.is_none() {
                if let Ok(Some(s)) = child.try_wait() {
                    *status = Some(s);
                    if !s.success() && failed.is_none() {
                        failed = Some((*node, s));
                    }
                }
            }
        }
        failed
    }

    fn all_exited(&self) -> bool {
        self.list.iter().all(|(_, _, s)| s.is_some())
    }

    fn kill_all(&mut self) {
        for (_, child, status) in &mut self.list {
            if status.is_none() {
                let _ = child.kill();
                *status = child.wait().ok();
            }
        }
    }

    fn statuses(&self) -> Vec<(Node, Option<ExitStatus>)> {
        self.list.iter().map(|(n, _, s)| (*n, *s)).collect()
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        // Never leave orphans, whatever path led here.
        self.kill_all();
    }
}

/// Per-step buffers of the trace sink.
struct Sink {
    measurements: Vec<Option<(f64, Measurement)>>,
    estimates: Vec<Option<Estimate>>,
    guidance: Vec<Option<Guidance>>,
    commands: Vec<Option<Command>>,
    plant_saturated_steps: u64,
    events: BTreeMap<EventKind, u64>,
    last_measurement: Option<u64>,
    end: Option<EndOfRun>,
    decode_errors: u64,
    first_measurement_at: Option<Instant>,
    end_received_at: Option<Instant>,
}

impl Sink {
    fn new(rows: usize) -> Sink {
        Sink {
            measurements: vec![None; rows],
            estimates: vec![None; rows],
            guidance: vec![None; rows],
            commands: vec![None; rows],
            plant_saturated_steps: 0,
            events: BTreeMap::new(),
            last_measurement: None,
            end: None,
            decode_errors: 0,
            first_measurement_at: None,
            end_received_at: None,
        }
    }

    fn put<T>(slots: &mut [Option<T>], step: u64, value: T) {
        if let Some(slot) = slots.get_mut(step as usize) {
            *slot = Some(value);
        }
    }

    fn take(&mut self, bus: &mut Bus, topic: Topic, payload: &[u8]) {
        match topic {
            Topic::Measurement => {
                if let Some(e) = bus.decode::<Measurement>(topic, payload) {
                    self.last_measurement = Some(e.step);
                    self.first_measurement_at.get_or_insert_with(Instant::now);
                    Sink::put(&mut self.measurements, e.step, (e.t, e.body));
                }
            }
            Topic::Truth => {
                if let Some(e) = bus.decode::<Truth>(topic, payload) {
                    if e.body.thrust_saturated || e.body.rudder_saturated {
                        self.plant_saturated_steps += 1;
                    }
                }
            }
            Topic::Estimate => {
                if let Some(e) = bus.decode::<Estimate>(topic, payload) {
                    Sink::put(&mut self.estimates, e.step, e.body);
                }
            }
            Topic::Guidance => {
                if let Some(e) = bus.decode::<Guidance>(topic, payload) {
                    Sink::put(&mut self.guidance, e.step, e.body);
                }
            }
            Topic::Command => {
                if let Some(e) = bus.decode::<Command>(topic, payload) {
                    Sink::put(&mut self.commands, e.step, e.body);
                }
            }
            Topic::End => {
                if let Some(e) = bus.decode::<EndOfRun>(topic, payload) {
                    self.end = Some(e.body);
                    self.end_received_at = Some(Instant::now());
                }
            }
            Topic::Stop => {}
        }
    }

    fn take_event(&mut self, payload: &[u8]) {
        match protocol::decode_envelope::<Event>(payload) {
            Ok(e) => *self.events.entry(e.body.kind).or_insert(0) += 1,
            Err(_) => self.decode_errors += 1,
        }
    }

    /// All rows of steps 0..steps are complete.
    fn complete(&self, steps: u64) -> bool {
        (0..steps as usize).all(|k| {
            self.measurements[k].is_some()
                && self.estimates[k].is_some()
                && self.guidance[k].is_some()
                && self.commands[k].is_some()
        })
    }

    fn records(&self) -> Vec<StepRecord> {
        (0..self.measurements.len())
            .filter_map(|k| {
                let (t, measurement) = self.measurements[k]?;
                Some(StepRecord {
                    step: k as u64,
                    t,
                    measurement,
                    estimate: self.estimates[k]?,
                    guidance: self.guidance[k]?,
                    command: self.commands[k]?,
                })
            })
            .collect()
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
        .map(|n| node_binary(&opts.bin_dir, n.name()).map(|p| (n, p)))
        .collect::<Result<_>>()?;
    let stop = bus::stop_flag();

    // The launcher's session: listens on loopback, children connect to it and find each
    // other by gossip.
    let full = opts.record.is_none();
    let (mut bus, connect_to) = open_sink(&opts.run_id, &opts.zenoh, full)?;
    bus.serve_scenario(text)?;
    bus.declare_alive()?;

    let child_zenoh = ZenohArgs {
        connect: connect_to,
        listen: Vec::new(),
        zenoh_config: opts.zenoh.zenoh_config.clone(),
        multicast_scouting: opts.zenoh.multicast_scouting,
        low_latency: opts.zenoh.low_latency,
    };
    let common: Vec<String> = ["--run-id".to_string(), opts.run_id.to_string()]
        .into_iter()
        .chain(child_zenoh.to_args())
        .collect();
    let mut children = Children { list: Vec::new() };
    for (node, binary) in &binaries {
        let mut args = common.clone();
        match node {
            Node::Plant => {
                let mut require = vec!["trace".to_string()];
                if opts.record.is_some() {
                    require.push("recorder".into());
                }
                args.extend(["--require".into(), require.join(",")]);
                if let Some(rtf) = opts.realtime {
                    args.extend(["--realtime".into(), rtf.to_string()]);
                }
            }
            Node::Controller => args.extend(opts.controller_args.iter().cloned()),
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

    let mut outcome = collect(
        bus,
        scenario,
        children,
        stop,
        opts.quiet,
        &opts.run_id,
        full,
    )?;
    if let Some(path) = &opts.record {
        // The recorder subscribed like any other node: its file is what crossed the network.
        let recorded = recorder::RecordedRun::open(path)?;
        if !recorded.finished {
            bail!(
                "the recorder did not finish {}: the run failed ({}); `cosim report` reads what it wrote",
                path.display(),
                status_report(&outcome.children)
            );
        }
        outcome.records = crate::record::records_from_log(&recorded);
        outcome.plant_saturated_steps = recorded
            .truths
            .iter()
            .filter(|t| t.body.thrust_saturated || t.body.rudder_saturated)
            .count() as u64;
    }
    Ok(outcome)
}

/// Open the trace sink's session and subscriptions (not yet declared alive). Returns the
/// bus and the endpoints other nodes should connect to.
///
/// With `full` the sink subscribes to every data topic (it assembles the trace); without,
/// only to measurements (progress) and the end of run: the recorder then holds the data.
fn open_sink(run_id: &RunId, zenoh: &ZenohArgs, full: bool) -> Result<(Bus, Vec<String>)> {
    let mut zenoh = zenoh.clone();
    let mut connect_to = zenoh.connect.clone();
    if zenoh.listen.is_empty() {
        let port = Bus::free_loopback_port().context("no free loopback port")?;
        zenoh.listen = vec![format!("tcp/127.0.0.1:{port}")];
    }
    connect_to.extend(zenoh.listen.iter().cloned());
    let mut bus = Bus::open(&zenoh, run_id.clone(), Node::Trace)?;
    let topics: &[Topic] = if full {
        &[
            Topic::Measurement,
            Topic::Truth,
            Topic::Estimate,
            Topic::Guidance,
            Topic::Command,
            Topic::End,
        ]
    } else {
        &[Topic::Measurement, Topic::End]
    };
    for &t in topics {
        bus.subscribe(t)?;
    }
    bus.subscribe_raw(&run_id.all_events())?;
    bus.watch_liveliness()?;
    bus.advertise(Topic::Stop)?;
    Ok((bus, connect_to))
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
    let (mut bus, _) = open_sink(run_id, zenoh, true)?;
    let scenario = match scenario {
        Some(s) => s.clone(),
        None => {
            let text = bus.fetch_scenario(Duration::from_secs(10))?;
            Scenario::from_toml(&text.toml, &text.origin)?
        }
    };
    bus.declare_alive()?;
    let outcome = collect(
        bus,
        &scenario,
        Children { list: Vec::new() },
        stop,
        quiet,
        run_id,
        true,
    )?;
    Ok((scenario, outcome))
}

fn collect(
    mut bus: Bus,
    scenario: &Scenario,
    mut children: Children,
    stop: Arc<AtomicBool>,
    quiet: bool,
    run_id: &RunId,
    full: bool,
) -> Result<Outcome> {
    let rows = scenario.steps() as usize + 1;
    let mut sink = Sink::new(rows);
    let mut progress = Progress::new(scenario.duration, quiet);
    let mut stop_sent: Option<Instant> = None;
    let mut last_activity = Instant::now();
    let quiet_limit = Duration::from_secs_f64(scenario.peer_timeout + scenario.step_timeout + 5.0);
    let mut end_at: Option<Instant> = None;
    let mut failure: Option<String> = None;
    loop {
        if stop.load(Ordering::SeqCst) && stop_sent.is_none() {
            let _ = bus.publish(Topic::Stop, 0, 0.0, &StopRequest);
            stop_sent = Some(Instant::now());
        }
        if let Some((node, status)) = children.poll() {
            if sink.end.is_none() && failure.is_none() {
                failure = Some(format!("{node} exited with {status} before the run ended"));
            }
        }
        if failure.is_some() {
            // Ask the others to stop, give them a moment, then make sure.
            let _ = bus.publish(Topic::Stop, 0, 0.0, &StopRequest);
            let t = Instant::now();
            while !children.all_exited() && t.elapsed() < Duration::from_secs(2) {
                children.poll();
                std::thread::sleep(Duration::from_millis(20));
            }
            children.kill_all();
            break;
        }
        if let Some(t) = stop_sent {
            if t.elapsed() > Duration::from_secs(5) {
                children.kill_all();
                break;
            }
        }
        if let Some(end) = &sink.end {
            let t = *end_at.get_or_insert_with(Instant::now);
            let rows_done = !full || sink.complete(end.steps);
            if children.all_exited() && (rows_done || t.elapsed() > Duration::from_secs(2)) {
                break;
            }
            if t.elapsed() > Duration::from_secs(10) {
                children.kill_all();
                break;
            }
        } else if !children.list.is_empty() && children.all_exited() {
            failure = Some("every node exited but the plant published no end of run".into());
            break;
        }
        if last_activity.elapsed() > quiet_limit {
            failure = Some(format!(
                "no traffic for {:.0} s on {}",
                quiet_limit.as_secs_f64(),
                run_id.all()
            ));
            continue;
        }
        let Some(item) = bus.recv_timeout(Duration::from_millis(50)) else {
            continue;
        };
        last_activity = Instant::now();
        match item {
            Incoming::Data { topic, payload } => {
                sink.take(&mut bus, topic, &payload);
                if topic == Topic::Measurement {
                    if let Some(k) = sink.last_measurement {
                        progress.update(k as f64 * scenario.h, k + 1);
                    }
                }
            }
            Incoming::Raw { payload, .. } => sink.take_event(&payload),
            Incoming::Liveliness { key, alive } => {
                bus.note_liveliness(&key, alive)?;
            }
        }
        // Drain what is queued without waiting.
        while let Some(item) = bus.recv_timeout(Duration::ZERO) {
            match item {
                Incoming::Data { topic, payload } => sink.take(&mut bus, topic, &payload),
                Incoming::Raw { payload, .. } => sink.take_event(&payload),
                Incoming::Liveliness { key, alive } => {
                    bus.note_liveliness(&key, alive)?;
                }
            }
        }
    }
    progress.finish();
    children.poll();
    let statuses = children.statuses();
    bus.close();
    if let Some(f) = failure {
        bail!("{f} ({})", status_report(&statuses));
    }
    let interrupted = stop_sent.is_some()
        || sink
            .end
            .as_ref()
            .is_some_and(|e| e.reason == EndReason::Stopped);
    Ok(Outcome {
        records: sink.records(),
        end: sink.end.clone(),
        children: statuses,
        events: sink.events.clone(),
        plant_saturated_steps: sink.plant_saturated_steps,
        interrupted,
        stepping_wall_s: match (sink.first_measurement_at, sink.end_received_at) {
            (Some(a), Some(b)) => (b - a).as_secs_f64(),
            _ => 0.0,
        },
    })
}

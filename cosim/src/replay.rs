//! `cosim replay FILE.mcap --node controller|observer`: regression-test a node library against
//! a recorded run. The node's logged inputs are fed, step by step, into today's library (built
//! from the scenario attached to the log, optionally with changed gains), and its outputs are
//! compared with the logged ones: the first divergent step and the largest difference per field.
//!
//! The log holds what each node *sent*; the fault layer acts on the receiving side, after the
//! recorder. Its decisions are functions of the plan's seed, the fault, the link and the step,
//! so what a node *received* follows again from the log and the recorded scenario: by
//! default the replay runs the node's own loop (`controller_node::run`, `observer_node::run`)
//! over the in-memory transport with the fault layer on its links, and feeds it the logged
//! messages in the order of a lockstep step (estimate k, measurement k, then the node's
//! output of step k). Drops, delays, duplicates, reorders, corruption, freezes, value faults,
//! the lost notices and holds, a killed or restarted observer's silence (its token withdrawn
//! over the outage), and a planned restart of the replayed node (a second process from its
//! rejoin step) come out as they did. What cannot be derived (a delay in milliseconds, a node
//! that left unplanned, a real-time controller that skipped steps: [`exact_until`]) ends the
//! comparison at its first step, and the result says so. `--no-faults` feeds the library
//! what was sent.

use analysis::record::{newest_by_step, newest_by_step_env};
use anyhow::{bail, Context, Result};
use bus::{Arrival, Bus, Deliver, MemoryNetwork, Transport};
use protocol::{Command, Data, Envelope, Estimate, EventKind, Guidance, Measurement, Node};
use protocol::{RunId, Topic};
use recorder::RecordedRun;
use scenario::Scenario;
use std::collections::{BTreeMap, BTreeSet};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

/// Which node to replay.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReplayNode {
    Controller,
    Observer,
}

/// One output field's comparison.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FieldDiff {
    pub field: String,
    /// Largest |replayed − logged|.
    pub max_abs: f64,
    /// The step of that largest difference.
    pub at_step: u64,
}

/// The result of a replay.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Replay {
    pub node: String,
    pub steps: u64,
    /// The first step whose output differs by more than the tolerance (`None`: none).
    pub first_divergent_step: Option<u64>,
    /// Per output field, in a fixed order.
    pub fields: Vec<FieldDiff>,
    /// What the node was fed.
    pub feed: Feed,
    /// Inputs the fault plan changed on the way to the node.
    pub reconstructed: Reconstructed,
    /// Compared up to (not including) this step: from there the inputs cannot be derived.
    pub exact_until: Option<u64>,
    /// Why not.
    pub inexact_because: Option<String>,
}

/// `k_psi=0.05` style overrides of the controller's or observer's gains.
pub fn apply_overrides(s: &mut Scenario, sets: &[String]) -> Result<()> {
    for set in sets {
        let (key, value) = set
            .split_once('=')
            .with_context(|| format!("--set {set}: expected KEY=VALUE, e.g. k_psi=0.05"))?;
        let v: f64 = value
            .trim()
            .parse()
            .with_context(|| format!("--set {set}: {value} is not a number"))?;
        let slot = match key.trim() {
            "k_ur" => &mut s.k_ur,
            "k_psi" => &mut s.k_psi,
            "k_r" => &mut s.k_r,
            "delta" => &mut s.delta,
            "k_x1" => &mut s.k_x1,
            "k_y1" => &mut s.k_y1,
            "k_x2" => &mut s.k_x2,
            "k_y2" => &mut s.k_y2,
            other => bail!(
                "--set {other}: not a gain this replay can change (k_ur, k_psi, k_r, delta, k_x1, k_y1, k_x2, k_y2)"
            ),
        };
        *slot = v;
    }
    Ok(())
}

struct Tally {
    names: Vec<&'static str>,
    max: Vec<(f64, u64)>,
    first: Option<u64>,
    tolerance: f64,
}

impl Tally {
    fn new(names: Vec<&'static str>, tolerance: f64) -> Tally {
        let max = vec![(0.0, 0); names.len()];
        Tally {
            names,
            max,
            first: None,
            tolerance,
        }
    }

    /// Compare one step's outputs. Tolerance 0: bit for bit (NaN equals NaN).
    fn add(&mut self, step: u64, got: &[f64], want: &[f64]) {
        let mut diverged = false;
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            let same_bits = g.to_bits() == w.to_bits();
            let d = if same_bits { 0.0 } else { (g - w).abs() };
            let d = if d.is_nan() { f64::INFINITY } else { d };
            if d > self.max[i].0 {
                self.max[i] = (d, step);
            }
            diverged |= if self.tolerance == 0.0 {
                !same_bits
            } else {
                d > self.tolerance
            };
        }
        if diverged && self.first.is_none() {
            self.first = Some(step);
        }
    }

    fn finish(self, node: &str, steps: u64) -> Replay {
        Replay {
            node: node.to_string(),
            steps,
            first_divergent_step: self.first,
            feed: Feed::Received,
            reconstructed: Reconstructed::default(),
            exact_until: None,
            inexact_because: None,
            fields: self
                .names
                .iter()
                .zip(self.max)
                .map(|(n, (d, at))| FieldDiff {
                    field: n.to_string(),
                    max_abs: d,
                    at_step: at,
                })
                .collect(),
        }
    }
}

/// What the replayed node is fed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Feed {
    /// What it received: the logged messages through the recorded scenario's fault plan
    /// (the node's own loop over the in-memory transport, with the fault layer on its links).
    Received,
    /// What was sent (`--no-faults`): the logged messages as they are, into the library.
    Sent,
}

/// How many of the replayed node's inputs the fault plan changed on the way (the node's
/// `fault` events, by kind).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Reconstructed {
    /// Dropped, burst-dropped or partitioned.
    pub lost: u64,
    /// Held back by a delay or a reorder.
    pub delayed: u64,
    /// Duplicated, corrupted, frozen, or a value fault (bias, stuck, spikes, dropout).
    pub changed: u64,
}

impl Reconstructed {
    fn count(&mut self, kind: &str) {
        match kind {
            "drop" | "burst_drop" | "partition" => self.lost += 1,
            "delay" | "reorder" => self.delayed += 1,
            _ => self.changed += 1,
        }
    }
}

/// What a replay compares: the replayed node's outputs per step.
#[derive(Default)]
struct Outputs {
    commands: BTreeMap<u64, Command>,
    guidance: BTreeMap<u64, Guidance>,
    estimates: BTreeMap<u64, Estimate>,
    reconstructed: Reconstructed,
}

impl Outputs {
    /// One frame the replayed node published (decoded by its key; events counted).
    fn take(&mut self, run: &RunId, frame: &bus::Frame) {
        let Some((topic, _)) = Topic::parse(run, &frame.key) else {
            return;
        };
        let Ok(data) = Data::decode(topic, &frame.payload) else {
            return;
        };
        match data {
            Data::Command(e) => {
                self.commands.insert(e.step, e.body);
            }
            Data::Guidance(e) => {
                self.guidance.insert(e.step, e.body);
            }
            Data::Estimate(e) => {
                self.estimates.insert(e.step, e.body);
            }
            Data::Event(e) if e.body.kind == EventKind::Fault => {
                if let Some(note) = &e.body.fault {
                    self.reconstructed.count(&note.kind);
                }
            }
            _ => {}
        }
    }
}

/// The first step from which the node's inputs cannot be derived from the log and the
/// plan, and why (`None`: all of them can).
pub fn exact_until(log: &RecordedRun, s: &Scenario, node: ReplayNode) -> Option<(u64, String)> {
    let me = node.node();
    // What the log says happened that no plan decided: a node the replayed one depends on
    // (itself, or the observer for the controller) left unplanned, and a real-time
    // controller skipped steps to catch up (both depend on wall time).
    let feeds_me = |n: &str| n == me.name() || (me == Node::Controller && n == "observer");
    // A process of the node killed by the plan goes on until the signal lands, and what it
    // says from its kill step on is nobody's input: the replay feeds it up to the kill (a
    // killed controller that fell behind the plant, no longer waiting for it, skipped steps
    // 4001..4007 of a restart at step 4000 with one core busy).
    let outages = s.faults.outages();
    let logged = log.node_events.iter().filter_map(|e| {
        let d = &e.body.detail;
        if e.body.node == me && scenario::Outage::any(&outages, me, e.step) {
            return None;
        }
        match e.body.kind {
            EventKind::NodeLeft if e.body.about.is_some_and(|n| feeds_me(n.name())) => Some((
                e.step,
                format!("the log says: {d} (a failure: no plan decided it)"),
            )),
            EventKind::StaleMessage if e.body.node == me && d.contains("skipped steps") => {
                Some((e.step, format!("the log says: {d} (real time)")))
            }
            _ => None,
        }
    });
    let planned = s.faults.faults.iter().filter_map(|f| match f.kind {
        scenario::FaultKind::DelayMs { .. }
            if Topic::ALL
                .iter()
                .any(|&t| t.publisher().is_some_and(|from| f.on_link(t, from, me))) =>
        {
            Some((
                f.first_step,
                format!(
                    "{}: a delay in milliseconds depends on wall time",
                    f.label()
                ),
            ))
        }
        _ => None,
    });
    planned.chain(logged).min_by_key(|(k, _)| *k)
}

impl ReplayNode {
    fn node(self) -> Node {
        match self {
            ReplayNode::Controller => Node::Controller,
            ReplayNode::Observer => Node::Observer,
        }
    }
}

/// How long the replay waits for one output of the node before it calls it missing.
const OUTPUT_WAIT: Duration = Duration::from_secs(5);

/// Feed the logged messages, step by step in the order of a lockstep run, to the node's own
/// loop (`controller_node::run` or `observer_node::run`) over the in-memory transport, its
/// links through the scenario's fault layer; collect what it publishes. A planned restart of
/// the node is a new process: the one before it is fed up to the kill, the new one (started
/// as the launcher starts it, `--rejoin-step`) from its rejoin step on.
fn through_faults(log: &RecordedRun, s: &Scenario, node: ReplayNode) -> Result<Outputs> {
    let mut restarts: Vec<(u64, u64)> = s
        .faults
        .faults
        .iter()
        .filter(|f| {
            matches!(f.kind, scenario::FaultKind::Restart { .. }) && f.node == Some(node.node())
        })
        .map(|f| (f.first_step, f.end_step))
        .collect();
    restarts.sort_unstable();
    let inputs = Logged {
        measurements: newest_by_step_env(&log.measurements),
        estimates: newest_by_step_env(&log.estimates),
        commands_due: log.commands.iter().map(|e| e.step).collect(),
        end: log.end.clone(),
    };
    let mut out = Outputs::default();
    let mut from = 0;
    for (kill, rejoin) in restarts {
        incarnation(&inputs, s, node, from, Some(kill), &mut out)?;
        from = rejoin;
    }
    incarnation(&inputs, s, node, from, None, &mut out)?;
    Ok(out)
}

/// What a replay feeds and expects, from the log, per step.
struct Logged<'a> {
    measurements: BTreeMap<u64, &'a Envelope<Measurement>>,
    estimates: BTreeMap<u64, &'a Envelope<Estimate>>,
    /// The steps with a logged command (the controller answered them).
    commands_due: BTreeSet<u64>,
    end: Option<protocol::EndOfRun>,
}

/// An end of run after `steps` steps, completed.
fn completed_at(steps: u64) -> protocol::EndOfRun {
    protocol::EndOfRun {
        steps,
        deadline_misses: 0,
        recorder_wait_ms: 0,
        reason: protocol::EndReason::Completed,
    }
}

/// What node `me` publishes on the memory network, handed over from the transport's thread;
/// the transport holds the subscriptions, and must be kept for as long as they are needed
/// (dropping it removes them).
fn watch_outputs(
    net: &MemoryNetwork,
    run: &RunId,
    me: Node,
) -> Result<(bus::MemoryTransport, mpsc::Receiver<bus::Frame>)> {
    let (tx, rx) = mpsc::channel::<bus::Frame>();
    let tx = Mutex::new(tx);
    let mut watch = net.transport();
    let deliver: Deliver = Arc::new(move |a| {
        if let Arrival::Frame(f) = a {
            let _ = tx.lock().map(|t| t.send(f));
        }
    });
    for topic in [
        Topic::Command,
        Topic::Guidance,
        Topic::Estimate,
        Topic::Event,
    ] {
        watch.subscribe(&topic.key(run, me), deliver.clone())?;
    }
    Ok((watch, rx))
}

/// The replayed node's own loop on a thread, over the memory network with its fault layer,
/// following the plant from step `from`.
fn start_node(
    net: &MemoryNetwork,
    run: &RunId,
    s: &Scenario,
    node: ReplayNode,
    from: u64,
) -> Result<std::thread::JoinHandle<std::result::Result<(), String>>> {
    let mut bus = Bus::new(Box::new(net.transport()), run.clone(), node.node());
    bus.install_faults(&s.faults, s.h);
    let follow = bus::Follow {
        start_step: from,
        ..bus::Follow::of(s)
    };
    Ok(match node {
        ReplayNode::Controller => {
            controller_node::subscribe(&mut bus)?;
            let controller = controller::Controller::new(&s.controller())?;
            let opts = controller_node::Options {
                follow,
                debug_delay: Duration::ZERO,
                debug_delay_every: 1,
                outages: s.faults.outages(),
            };
            std::thread::spawn(move || {
                controller_node::run(bus, controller, &opts)
                    .map(|_| ())
                    .map_err(|e| e.to_string())
            })
        }
        ReplayNode::Observer => {
            observer_node::subscribe(&mut bus)?;
            let config = s.observer();
            std::thread::spawn(move || {
                observer_node::run(bus, config, &follow)
                    .map(|_| ())
                    .map_err(|e| e.to_string())
            })
        }
    })
}

/// One process of the replayed node, fed steps `from` … (`to` − 1, or the last logged one).
fn incarnation(
    log: &Logged,
    s: &Scenario,
    node: ReplayNode,
    from: u64,
    to: Option<u64>,
    out: &mut Outputs,
) -> Result<()> {
    let run = RunId::new("replay")?;
    let net = MemoryNetwork::new();
    let me = node.node();
    let (_watch, rx) = watch_outputs(&net, &run, me)?;
    let handle = start_node(&net, &run, s, node, from)?;
    let mut plant = Bus::without_fault_layer(Box::new(net.transport()), run.clone(), Node::Plant);
    plant.declare_alive()?;
    let peer = |net: &MemoryNetwork| -> Result<Bus> {
        let mut b =
            Bus::without_fault_layer(Box::new(net.transport()), run.clone(), Node::Observer);
        b.declare_alive()?;
        Ok(b)
    };
    // The observer, for the controller: gone (its token withdrawn) over its outages, as the
    // killed process was.
    let outages: Vec<scenario::Outage> = s
        .faults
        .outages()
        .into_iter()
        .filter(|o| o.node == Node::Observer)
        .collect();
    let mut observer = (node == ReplayNode::Controller)
        .then(|| peer(&net))
        .transpose()?;
    let (measurements, estimates) = (&log.measurements, &log.estimates);
    let take_until = |out: &mut Outputs, done: &dyn Fn(&Outputs) -> bool| {
        let until = Instant::now() + OUTPUT_WAIT;
        while !done(out) {
            let now = Instant::now();
            if now >= until {
                return false;
            }
            if let Ok(f) = rx.recv_timeout(until - now) {
                out.take(&run, &f);
            }
        }
        true
    };
    let logged_last = measurements.keys().copied().max().unwrap_or(0);
    let last = to.map_or(logged_last, |to| to.saturating_sub(1).min(logged_last));
    for k in from..=last {
        if node == ReplayNode::Controller {
            let down = scenario::Outage::any(&outages, Node::Observer, k);
            match (&mut observer, down) {
                (Some(_), true) => observer = None,
                (None, false) => observer = Some(peer(&net)?),
                _ => {}
            }
            if let (Some(o), Some(e)) = (&mut observer, estimates.get(&k)) {
                o.publish(k, e.t, &e.body)?;
            }
        }
        if let Some(m) = measurements.get(&k) {
            plant.publish(k, m.t, &m.body)?;
        }
        // Lockstep: the step's output is in before the next step's inputs go out.
        let answered = match node {
            ReplayNode::Controller if log.commands_due.contains(&k) => {
                take_until(out, &|o: &Outputs| o.commands.contains_key(&k))
            }
            ReplayNode::Observer if estimates.contains_key(&(k + 1)) => {
                take_until(out, &|o: &Outputs| o.estimates.contains_key(&(k + 1)))
            }
            _ => true,
        };
        if !answered {
            // Missing from here on: the comparison reports the first such step.
            break;
        }
    }
    // The end of run (the logged one), or for a process killed at `to` an end there: it
    // leaves as the killed one could not.
    let end = match (to, log.end.clone()) {
        (None, Some(end)) => end,
        _ => completed_at(last + 1),
    };
    plant.publish(end.steps, end.steps as f64 * s.h, &end)?;
    let ended = handle
        .join()
        .map_err(|_| anyhow::anyhow!("the replayed {me} panicked"))?;
    while let Ok(f) = rx.try_recv() {
        out.take(&run, &f);
    }
    if let Err(e) = ended {
        bail!("the replayed {me} failed: {e}");
    }
    Ok(())
}

/// The outputs of `node` computed by the library from the logged inputs as sent.
fn from_sent(log: &RecordedRun, s: &Scenario, node: ReplayNode) -> Result<Outputs> {
    let measurements: BTreeMap<u64, Measurement> = newest_by_step(&log.measurements);
    let estimates: BTreeMap<u64, Estimate> = newest_by_step(&log.estimates);
    let mut out = Outputs::default();
    match node {
        ReplayNode::Controller => {
            let mut c = controller::Controller::new(&s.controller())?;
            let logged: BTreeSet<u64> = log.commands.iter().map(|e| e.step).collect();
            for (&k, m) in &measurements {
                let Some(e) = estimates.get(&k) else {
                    continue;
                };
                if !logged.contains(&k) {
                    continue;
                }
                let (g, cmd) = c.step(m, e);
                out.guidance.insert(k, g);
                out.commands.insert(k, cmd);
            }
        }
        ReplayNode::Observer => {
            let first = measurements.values().next().copied().unwrap_or_default();
            let mut o = observer::Observer::start(&s.observer(), &first);
            for (&k, m) in &measurements {
                // Estimate k was computed from measurements up to k − 1.
                out.estimates.insert(k, o.estimate());
                o.update(m);
            }
        }
    }
    Ok(out)
}

/// The controller's compared fields, in the order of [`controller_fields`].
const CONTROLLER_FIELDS: [&str; 10] = [
    "command.thrust",
    "command.rudder",
    "command.tau_u",
    "command.tau_r",
    "guidance.s",
    "guidance.s_dot",
    "guidance.y_bf",
    "guidance.psi_d",
    "guidance.psi_d_dot",
    "guidance.psi_d_ddot",
];

fn controller_fields(g: &Guidance, c: &Command) -> Vec<f64> {
    vec![
        c.thrust,
        c.rudder,
        c.tau_u,
        c.tau_r,
        g.s,
        g.s_dot,
        g.y_bf,
        g.psi_d,
        g.psi_d_dot,
        g.psi_d_ddot,
    ]
}

/// The observer's compared fields, in the order of [`observer_fields`].
const OBSERVER_FIELDS: [&str; 6] = [
    "estimate.x_hat",
    "estimate.y_hat",
    "estimate.vx_hat",
    "estimate.vy_hat",
    "estimate.vx_hat_dot",
    "estimate.vy_hat_dot",
];

fn observer_fields(e: &Estimate) -> Vec<f64> {
    vec![
        e.x_hat,
        e.y_hat,
        e.vx_hat,
        e.vy_hat,
        e.vx_hat_dot,
        e.vy_hat_dot,
    ]
}

/// The controller's outputs per step as compared fields (steps with both a command and its
/// guidance).
fn controller_steps(
    commands: &BTreeMap<u64, Command>,
    guidance: &BTreeMap<u64, Guidance>,
) -> BTreeMap<u64, Vec<f64>> {
    commands
        .iter()
        .filter_map(|(k, c)| guidance.get(k).map(|g| (*k, controller_fields(g, c))))
        .collect()
}

/// Replay `node` of the run in `log` against scenario `s` (the log's, possibly with changed
/// gains), fed as `feed` says.
pub fn replay(
    log: &RecordedRun,
    s: &Scenario,
    node: ReplayNode,
    tolerance: f64,
    feed: Feed,
) -> Result<Replay> {
    if log.measurements.is_empty() {
        bail!("the log has no measurements to replay");
    }
    let (exact, out) = match feed {
        Feed::Received => (exact_until(log, s, node), through_faults(log, s, node)?),
        Feed::Sent => (None, from_sent(log, s, node)?),
    };
    // Per step, the logged outputs and the replayed ones, as compared fields.
    let (name, names, logged, got) = match node {
        ReplayNode::Controller => (
            "controller",
            CONTROLLER_FIELDS.to_vec(),
            controller_steps(
                &newest_by_step(&log.commands),
                &newest_by_step(&log.guidance),
            ),
            controller_steps(&out.commands, &out.guidance),
        ),
        ReplayNode::Observer => {
            let fields = |m: &BTreeMap<u64, Estimate>| -> BTreeMap<u64, Vec<f64>> {
                m.iter().map(|(k, e)| (*k, observer_fields(e))).collect()
            };
            (
                "observer",
                OBSERVER_FIELDS.to_vec(),
                fields(&newest_by_step(&log.estimates)),
                fields(&out.estimates),
            )
        }
    };
    // Past its exact end; and over the node's own outages (what a killed process still sent
    // before it died is not its output: nobody takes it, and it depends on when it died).
    let outages = s.faults.outages();
    let mut t = Tally::new(names, tolerance);
    let mut steps = 0;
    for (&k, want) in &logged {
        if exact.as_ref().is_some_and(|(until, _)| k >= *until) {
            break;
        }
        if scenario::Outage::any(&outages, node.node(), k) {
            continue;
        }
        // Not published by the replayed node: a divergence at this step.
        let missing = vec![f64::NAN; want.len()];
        t.add(k, got.get(&k).unwrap_or(&missing), want);
        steps += 1;
    }
    let mut r = t.finish(name, steps);
    r.feed = feed;
    r.reconstructed = out.reconstructed;
    if let Some((k, why)) = exact {
        r.exact_until = Some(k);
        r.inexact_because = Some(why);
    }
    Ok(r)
}

/// The replay as a table.
pub fn table(r: &Replay) -> String {
    let mut out = format!(
        "replay of the {} over {} steps: {}\n| field | max |replayed − logged| | at step |\n|---|---:|---:|\n",
        r.node,
        r.steps,
        match r.first_divergent_step {
            None => "no divergence".to_string(),
            Some(k) => format!("first divergent step {k}"),
        }
    );
    for f in &r.fields {
        out.push_str(&format!(
            "| {} | {:.3e} | {} |\n",
            f.field, f.max_abs, f.at_step
        ));
    }
    let c = &r.reconstructed;
    out.push_str(&format!(
        "fed what it {}; inputs the fault plan changed: {} lost, {} delayed, {} changed\n",
        match r.feed {
            Feed::Sent => "was sent",
            Feed::Received => "received",
        },
        c.lost,
        c.delayed,
        c.changed
    ));
    if let (Some(k), Some(why)) = (r.exact_until, &r.inexact_because) {
        out.push_str(&format!(
            "compared up to step {k} only: from there the inputs cannot be derived ({why})\n"
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn skipped(step: u64) -> Envelope<protocol::Event> {
        Envelope {
            wire_version: protocol::WIRE_VERSION,
            run_id: "r".into(),
            seq: 0,
            step,
            t: step as f64 * 0.05,
            wall_ns: 0,
            sender: 1,
            body: protocol::Event {
                kind: EventKind::StaleMessage,
                node: Node::Controller,
                detail: format!("controller skipped steps {}..{step} to catch up", step - 6),
                fault: None,
                about: None,
            },
        }
    }

    /// The controller killed at step 4000 (t = 200 s) and rejoining at step 4100: what its
    /// old process says in between is left out of exactness, the same words after the
    /// rejoin are not.
    #[test]
    fn a_killed_process_s_words_after_its_kill_do_not_make_the_replay_inexact() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../scenarios/faults/restart-controller.toml");
        let s = Scenario::from_file(&path).unwrap();
        let f = &s.faults.faults[0];
        assert_eq!((f.first_step, f.end_step), (4000, 4100));
        let mut log = RecordedRun::default();
        log.node_events.push(skipped(4007));
        log.node_events.push(skipped(4099));
        assert_eq!(exact_until(&log, &s, ReplayNode::Controller), None);
        assert_eq!(exact_until(&log, &s, ReplayNode::Observer), None);
        log.node_events.push(skipped(5000));
        assert_eq!(
            exact_until(&log, &s, ReplayNode::Controller),
            Some((
                5000,
                "the log says: controller skipped steps 4994..5000 to catch up (real time)"
                    .to_string()
            ))
        );
        // Before the kill the old process's words count.
        log.node_events.insert(0, skipped(3990));
        assert_eq!(
            exact_until(&log, &s, ReplayNode::Controller).map(|(k, _)| k),
            Some(3990)
        );
    }
}

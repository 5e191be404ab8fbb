//! The run itself, seen from the launcher's trace sink: a state machine over the sink's bus
//! and the children's supervisor, the same for processes over zenoh and threads in memory.
//!
//! ```text
//!   Running ──stop flag──▶ Stopping ──end of run──▶ Draining ──all due in──▶ Leaving ──▶ done
//!      │                      │ STOP_GRACE              │ DRAIN_TIMEOUT         │ EXIT_GRACE
//!      │ child failed,        ▼ (kill)                  ▼                       ▼ (kill)
//!      │ silence, …  ──▶  Failing ──FAIL_GRACE──▶ done (error)
//! ```

use crate::children::{status_report, ChildStatus, ProcessSignal, Supervisor};
use crate::progress::Progress;
use crate::record::StepRecord;
use crate::sink::TraceSink;
use anyhow::Result;
use bus::{lock, Bus, Incoming};
use protocol::{EndOfRun, EndReason, EventKind, Node, StopRequest, Topic};
use scenario::Scenario;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// After a stop request (Ctrl-C), how long the nodes have to end the run before they are
/// killed.
pub const STOP_GRACE: Duration = Duration::from_secs(5);
/// After a node failed, how long the others have to stop before they are killed (the sink
/// leaves once it heard the last words, [`LAST_WORDS`]: nodes that end wait for it).
/// It covers the recorder's waits for nodes that left without their `Done` (up to two
/// `PlantWatch::GRACE` of 2 s one after the other: the plant, then the nodes that follow it)
/// and the finishing of its file, so a failed run's recording is finished, not killed.
pub const FAIL_GRACE: Duration = Duration::from_secs(8);
/// After a failure, how long the launcher still listens for the nodes' last words.
pub const LAST_WORDS: Duration = Duration::from_millis(500);
/// How long a failing run still listens after the recorder's exit ([`LAST_WORDS`]).
pub const LAST_WORDS_AFTER_EXIT: Duration = Duration::from_millis(300);
/// After the end of run, how long the sink waits at most for every node's `Done` and for the
/// rows still due (the recorder waits as long: `recorder_node::DRAIN_TIMEOUT`).
pub const DRAIN_TIMEOUT: Duration = Duration::from_secs(10);
/// After the sink left, how long the children have to exit (they wait for the recorder to
/// leave, which itself drains at most `DRAIN_TIMEOUT`) before they are killed.
pub const EXIT_GRACE: Duration = Duration::from_secs(15);
/// How long `cosim trace` waits for the run's scenario from the network.
pub const SCENARIO_TIMEOUT: Duration = Duration::from_secs(10);
/// How long the sink waits for one message before it looks at its children again.
pub const POLL: Duration = Duration::from_millis(50);
/// Extra silence allowed beyond the scenario's peer and step timeouts before the run is
/// declared dead.
pub const QUIET_MARGIN: Duration = Duration::from_secs(5);

/// The run started and failed: a node died or went silent before the end, or the plant ended
/// the run as failed. `cosim run` exits 1 on it (2 on an error before the run).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct RunFailed(pub String);

/// The trace sink's topics: with `full` every data topic (it assembles the trace); without,
/// only what it follows while the recorder holds the data (measurements for the progress
/// line, the end of run, events and the nodes' tallies).
pub fn sink_topics(full: bool) -> &'static [Topic] {
    if full {
        &[
            Topic::Measurement,
            Topic::Truth,
            Topic::Estimate,
            Topic::Guidance,
            Topic::Command,
            Topic::End,
            Topic::Event,
            Topic::Done,
        ]
    } else {
        &[Topic::Measurement, Topic::End, Topic::Event, Topic::Done]
    }
}

/// What a run produced.
#[derive(Debug)]
pub struct Outcome {
    /// Complete rows (steps with measurement, estimate, guidance and command), in order.
    pub records: Vec<StepRecord>,
    pub end: Option<EndOfRun>,
    /// Status per child, in start order.
    pub children: Vec<(Node, Option<ChildStatus>)>,
    /// Events received, by kind.
    pub events: BTreeMap<EventKind, u64>,
    /// Steps whose plant truth shows a clipped actuator.
    pub plant_saturated_steps: u64,
    /// The true current at the end (from the plant's truth), if the sink saw it.
    pub final_current: Option<(f64, f64)>,
    /// The plant's true position per step (x, y), m, where the sink saw the truth.
    pub truth_positions: BTreeMap<u64, (f64, f64)>,
    /// The user asked for a stop.
    pub interrupted: bool,
    /// Wall time from the first measurement to the end of run as seen by the sink, s.
    pub stepping_wall_s: f64,
    /// Nodes that did not send their `Done` before the sink left.
    pub without_done: Vec<Node>,
    /// Messages of the loop that did not reach the sink live and were fetched from the
    /// publishers' caches ([`Run::repair`]).
    pub recovered: u64,
    /// Holes left in the loop's messages the sink received (given up, or never answered):
    /// per key suffix, how many.
    pub holes: BTreeMap<String, u64>,
}

/// The phases of a run.
#[derive(Debug, Clone)]
enum Phase {
    /// Before the plant's end of run.
    Running,
    /// A stop was requested at `since`.
    Stopping { since: Instant },
    /// The end of run arrived at `since`: waiting for every node's `Done` and the rows due.
    Draining { since: Instant },
    /// The sink has left at `since`: waiting for the children to exit.
    Leaving { since: Instant },
    /// Something failed at `since`: the others were asked to stop.
    Failing { reason: String, since: Instant },
    /// Over (`Some`: the run failed).
    Over(Option<String>),
}

/// How a tolerated node's failure shows in its status (`[supervisor] on_node_loss`).
const TOLERATED: &str = "the run went on without it: [supervisor]";

/// A node's failure as the run's error: `{node} exited with {status} {when} the run ended`.
fn exited(node: Node, status: &ChildStatus, when: &str) -> String {
    format!("{node} exited with {} {when} the run ended", status.text)
}

/// Longest wait of a planned plant restart for the recorder ([`Run::recorder_has_the_plant`]);
/// at most half the scenario's `peer_timeout` (the waiting plant's own limit).
const HANDOVER_WAIT: Duration = Duration::from_secs(5);
/// One question to the recorder.
const HANDOVER_ASK: Duration = Duration::from_millis(500);
/// Longest wait of a process fault for the sink to hold the node's last outputs before it.
const KILL_WAIT: Duration = Duration::from_secs(2);
/// The sink repairs its holes this often while the run goes on ([`Run::repair`]): a cache
/// holds the last 300 s of run, a lockstep run goes through that in a few seconds.
const REPAIR_EVERY: Duration = Duration::from_secs(1);
/// Rounds of the sink's repair once everything due is in, at least (more while a round
/// brings something back).
const REPAIR_ROUNDS: u32 = 5;
/// Sequence numbers asked for per key and round: a whole cache.
const REPAIR_BATCH: usize = bus::cache::CACHE_DEPTH;
/// How long one cache query may take.
const REPAIR_TIMEOUT: Duration = Duration::from_millis(500);

struct Run<'a> {
    bus: Bus,
    children: &'a mut dyn Supervisor,
    /// Shared with the bus's answer to the plant's flow control ([`TraceSink::lag`]).
    sink: Arc<Mutex<TraceSink>>,
    progress: Progress,
    h: f64,
    quiet_limit: Duration,
    last_activity: Instant,
    stop_sent: bool,
    /// When the stop request went out: after a stop, draining and leaving take at most
    /// STOP_GRACE each (a node that never heard the end of run is not waited for).
    stop_at: Option<Instant>,
    /// The scenario's process faults not issued yet, in the order of their start.
    process_faults: Vec<scenario::Fault>,
    /// Paused nodes and when they are continued.
    paused: Vec<(Node, Instant)>,
    /// `[supervisor]`: what a node's failure does to the run.
    supervision: scenario::faults::Supervision,
    /// Restarts after failures so far, per node.
    restarts: BTreeMap<Node, u32>,
    /// The first node failure seen once the plant's end of run was in (the end and the
    /// failure race to the launcher): a failed end names it, whichever came first.
    late_failure: Option<String>,
    /// A planned plant restart waits for the recorder to hold everything the plant published
    /// up to its checkpoint, at most this long (then the restart goes on and the recording's
    /// counts say what it lacks).
    handover_wait: Duration,
    /// The next process fault waits to be issued (one is issued at a time): for the recorder
    /// ([`Run::recorder_has_the_plant`]) or for the trace sink and the recorder
    /// ([`Run::outputs_before_outage_in`]).
    fault_wait: Option<FaultWait>,
    /// When the launcher saw the recorder's process fail, once the run was failing or its end
    /// was in ([`Run::listens_for_last_words`]).
    recorder_exit_seen: Option<Instant>,
    /// When the sink last repaired ([`Run::repair`]).
    last_repair: Option<Instant>,
    /// Repair rounds done once everything due was in, and what the last one fetched.
    final_repairs: u32,
    last_round_got: u64,
}

/// A process fault waiting to be issued ([`Run::fault_wait`]).
struct FaultWait {
    since: Instant,
    /// What the sink held of the node a planned kill waits for, taken when its outputs
    /// before the outage were in: (its numbering, messages per key).
    kill_counts: Option<(u64, Vec<protocol::KeyCount>)>,
}

impl FaultWait {
    fn now() -> FaultWait {
        FaultWait {
            since: Instant::now(),
            kill_counts: None,
        }
    }
}

impl Run<'_> {
    fn request_stop(&mut self) {
        if !self.stop_sent {
            let _ = self.bus.publish(0, 0.0, &StopRequest {});
            self.stop_sent = true;
            self.stop_at = Some(Instant::now());
        }
    }

    /// Take every message that arrives within `wait`.
    fn receive(&mut self, wait: Duration) -> Result<()> {
        let mut next = self.bus.recv_timeout(wait)?;
        if next.is_some() {
            self.last_activity = Instant::now();
        }
        // Each item into the sink as it is taken (no list of them: moving decoded messages
        // around was a tenth of an in-memory step). The sink is not held while the bus is
        // looked at: a decode error is published as an event on the way.
        while let Some(item) = next {
            match item {
                Incoming::Data { from, data } => lock(&self.sink).take(from, data),
                // The bus notes who left and when.
                // (a sink gets no faults, so no lost notices either).
                Incoming::Node { .. } | Incoming::Token { .. } | Incoming::Lost { .. } => {}
            }
            next = self.bus.recv_timeout(Duration::ZERO)?;
        }
        let last = lock(&self.sink).last_measurement;
        if let Some(k) = last {
            self.progress.update(k as f64 * self.h, k.saturating_add(1));
        }
        Ok(())
    }

    /// Every node's `Done` is in and every message it says it published on a subscribed key.
    /// (Not "every row complete": a real-time controller that skipped steps never sends them.)
    fn all_due_in(&self) -> bool {
        let sink = lock(&self.sink);
        self.bus.dones_due(&sink.done_from).is_empty() && sink.has_all_due()
    }

    /// Ask the live publishers' caches for the holes in the loop's messages the sink
    /// received: a copy towards the sink is dropped when its queue stayed full (one core
    /// busy, a sink that stalled), and a lockstep trace built around the hole would hold the
    /// previous estimate there. The nodes wait for the sink before they close, so their
    /// caches are there. What a cache of the right numbering does not give back is given up
    /// (its process restarted, or the message is older than the cache); a query that got no
    /// answer is asked again in the next round.
    /// Returns how many it fetched.
    fn repair(&mut self) -> u64 {
        self.last_repair = Some(Instant::now());
        let before = lock(&self.sink).recovered;
        let run = self.bus.run_id().as_str().to_string();
        // The sink is not locked while a cache is asked: the plant's flow-control question
        // waits for it.
        let holes = lock(&self.sink).holes(REPAIR_BATCH);
        for hole in holes {
            if hole.node == self.bus.node() || !self.bus.is_alive(hole.node) {
                lock(&self.sink).give_up(&hole, None);
                continue;
            }
            // A process this launcher stopped (SIGSTOP) answers once it goes on: not waited
            // for now.
            if self.paused.iter().any(|(n, _)| *n == hole.node) {
                continue;
            }
            let req = protocol::CacheRequest {
                key: hole.topic.key_suffix(hole.node),
                seqs: hole.seqs.clone(),
                from_step: None,
            };
            let Ok(Some(reply)) = self.bus.query_cache(hole.node, &req, REPAIR_TIMEOUT) else {
                continue;
            };
            // Only the cache of the same numbering holds them (a process restarted since
            // numbers from 0 again).
            if reply.incarnation != hole.sender {
                lock(&self.sink).give_up(&hole, None);
                continue;
            }
            for frame in &reply.frames {
                match protocol::Data::decode(hole.topic, frame) {
                    Ok(data) if data.header().0 == run => {
                        lock(&self.sink).take_recovered(hole.node, data);
                    }
                    _ => {}
                }
            }
            lock(&self.sink).give_up(&hole, reply.oldest);
        }
        lock(&self.sink).recovered - before
    }

    /// Issue the process faults whose time has come (sim time of the newest measurement) and
    /// continue the paused nodes whose pause is over. A fault that cannot be issued fails the
    /// run.
    fn process_faults(&mut self) -> Result<(), String> {
        let t = lock(&self.sink).last_measurement.map(|k| k as f64 * self.h);
        while let Some(f) = self.process_faults.first().cloned() {
            // A planned plant restart is due once the plant published its checkpoint of that
            // step (it waits there to be replaced); the others at their simulated time.
            let due = if f.node == Some(Node::Plant) {
                self.bus
                    .newest_checkpoint()
                    .is_some_and(|k| k >= f.first_step)
                    && self.recorder_has_the_plant()
            } else {
                t.is_some_and(|t| t + 1e-9 >= f.start) && self.outputs_before_outage_in(&f)
            };
            if !due {
                break;
            }
            let f = self.process_faults.remove(0);
            let Some(node) = f.node else { continue };
            let (signal, what) = match f.kind {
                scenario::FaultKind::Pause { seconds } => {
                    self.paused.push((node, Instant::now() + Duration::from_secs_f64(seconds)));
                    (ProcessSignal::Stop, format!("{node} paused (SIGSTOP) for {seconds} s"))
                }
                scenario::FaultKind::Restart { .. } if node == Node::Plant => (
                    ProcessSignal::Restart {
                        rejoin_step: Some(f.first_step),
                    },
                    format!("plant killed (SIGKILL) at its checkpoint of step {} and started again from it", f.first_step),
                ),
                scenario::FaultKind::Restart { .. } if node == Node::Recorder => (
                    ProcessSignal::Restart { rejoin_step: None },
                    "recorder killed (SIGKILL) and started again: it writes the next segment".to_string(),
                ),
                scenario::FaultKind::Restart { seconds } => (
                    ProcessSignal::Restart {
                        rejoin_step: Some(f.end_step),
                    },
                    format!("{node} killed (SIGKILL) and started again, to rejoin at step {} (t = {} s)", f.end_step, f.start + seconds),
                ),
                _ => (ProcessSignal::Kill, format!("{node} killed (SIGKILL)")),
            };
            self.children.signal(node, signal)?;
            let k = f.first_step;
            let note = protocol::FaultNote {
                index: f.index as u32,
                kind: f.kind.name().to_string(),
                topic: None,
                from: None,
                to: node,
            };
            let detail = format!("{}: {what} at t = {} s", f.label(), f.start);
            let _ = self.bus.fault_event(k, k as f64 * self.h, note, detail);
        }
        self.continue_paused(false)
    }

    /// Before the launcher stops or kills a node by the scenario (its outage from step K): does
    /// the trace sink hold that node's outputs of step K − 1? The trace shows them for the
    /// whole outage, and a killed process's messages still in its queues die with it (with
    /// one core busy the sink missed a killed observer's last 7 estimates in 1 of 60 runs).
    /// Waited for at most [`KILL_WAIT`]. Then does the recorder hold everything of that
    /// process that the sink has (its repair fetches the rest from the process's cache while
    /// it lives: a recording lacked a killed observer's last 11 estimates, which a replay of
    /// the controller then missed), for at most `handover_wait`.
    fn outputs_before_outage_in(&mut self, f: &scenario::Fault) -> bool {
        let (Some(node), Some(k)) = (f.node, f.first_step.checked_sub(1)) else {
            return true;
        };
        let wait = self.fault_wait.get_or_insert_with(FaultWait::now);
        let since = wait.since;
        if !lock(&self.sink).has_outputs(node, k) && since.elapsed() < KILL_WAIT {
            return false;
        }
        if matches!(f.kind, scenario::FaultKind::Pause { .. }) {
            // A paused process keeps its cache: the repair gets the rest after it continues.
            self.fault_wait = None;
            return true;
        }
        // What the sink holds of it now: the process goes on publishing until it is killed,
        // and what it publishes from step K on is nobody's input.
        if wait.kill_counts.is_none() {
            wait.kill_counts = lock(&self.sink).published_by(node);
        }
        let Some((numbering, counts)) = wait.kill_counts.clone() else {
            self.fault_wait = None;
            return true;
        };
        let req = protocol::RecordedRequest {
            numbering,
            counts,
            want: protocol::RecordedWant::AtLeast,
        };
        let what = format!(
            "planned {} of the {node} at step {}",
            f.kind.name(),
            f.first_step
        );
        self.recorder_holds(&req, since, f.first_step, &what)
    }

    /// Before a planned plant restart (the plant waits at its newest checkpoint): does the
    /// recorder, if there is one, hold every message the plant published up to and including
    /// that checkpoint? Asked until it does (its repair fetches what it lacks from the
    /// waiting plant's cache, which dies with the process), or for `handover_wait`: then the
    /// restart goes on, with an event naming what the recording lacks.
    fn recorder_has_the_plant(&mut self) -> bool {
        let Some(env) = self.bus.newest_checkpoint_envelope() else {
            return !self.bus.is_alive(Node::Recorder);
        };
        let since = self.fault_wait.get_or_insert_with(FaultWait::now).since;
        // The checkpoint's tally leaves the checkpoint itself out.
        let own = Topic::Checkpoint.key_suffix(Node::Plant);
        let mut counts: Vec<protocol::KeyCount> = env
            .body
            .sent
            .iter()
            .filter(|c| c.key != own)
            .cloned()
            .collect();
        counts.push(protocol::KeyCount {
            key: own,
            messages: env.seq + 1,
        });
        let req = protocol::RecordedRequest {
            numbering: env.sender,
            counts,
            want: protocol::RecordedWant::Due,
        };
        let what = format!("planned plant restart at step {}", env.step);
        self.recorder_holds(&req, since, env.step, &what)
    }

    /// Does the recorder, if there is one, hold all of `req` (the counts made due, so its
    /// repair fetches what it lacks from the still-running process)? Asked once per call;
    /// after `handover_wait` since `since` the answer is yes anyway, with an event naming
    /// what the recording lacks before `what` goes ahead.
    fn recorder_holds(
        &mut self,
        req: &protocol::RecordedRequest,
        since: Instant,
        step: u64,
        what: &str,
    ) -> bool {
        if !self.bus.is_alive(Node::Recorder) {
            self.fault_wait = None;
            return true;
        }
        let missing = match self.bus.ask_recorded(req, HANDOVER_ASK) {
            Ok(Some(r)) => Some(r.missing),
            _ => None,
        };
        if missing != Some(0) && since.elapsed() < self.handover_wait {
            return false;
        }
        self.fault_wait = None;
        if missing != Some(0) {
            let lacks = missing.map_or("did not answer".to_string(), |n| {
                format!("still lacks {n} of its messages")
            });
            let _ = self.bus.event(
                EventKind::Degraded,
                step,
                step as f64 * self.h,
                format!(
                    "{what}: the recorder {lacks} after {:.1} s; going ahead anyway (the recording counts them missing)",
                    self.handover_wait.as_secs_f64()
                ),
            );
        }
        true
    }

    /// SIGCONT to the paused nodes whose pause is over (`all`: to every paused node). Runs in
    /// every phase: a run that ends during a pause still continues the node, so it can finish.
    fn continue_paused(&mut self, all: bool) -> Result<(), String> {
        let now = Instant::now();
        let due: Vec<Node> = self
            .paused
            .iter()
            .filter(|(_, at)| all || *at <= now)
            .map(|(n, _)| *n)
            .collect();
        self.paused.retain(|(_, at)| !all && *at > now);
        for node in due {
            self.children.signal(node, ProcessSignal::Continue)?;
        }
        Ok(())
    }

    /// A child failure or the children's end before the run's, if any.
    fn child_trouble(&mut self) -> Option<String> {
        if let Some((node, status)) = self.children.poll() {
            let step = lock(&self.sink).last_measurement.unwrap_or(0);
            let t = step as f64 * self.h;
            let done = self.restarts.get(&node).copied().unwrap_or(0);
            if self.supervision.restart_on_failure.contains(&node)
                && done < self.supervision.max_restarts
            {
                self.restarts.insert(node, done + 1);
                let restarted = self
                    .children
                    .signal(node, ProcessSignal::Restart { rejoin_step: None });
                let what = format!(
                    "{node} exited with {} at about step {step}; restart {} of at most {} ([supervisor] restart = on-failure){}",
                    status.text,
                    done + 1,
                    self.supervision.max_restarts,
                    restarted.as_ref().err().map(|e| format!(": {e}")).unwrap_or_default()
                );
                let _ = self
                    .bus
                    .event_about(EventKind::NodeLeft, node, step, t, what.clone());
                bus::eline!("cosim: {what}");
                return restarted.err();
            }
            if self.supervision.tolerates(node) {
                self.children.excuse(node, TOLERATED);
                let what = format!("{node} exited with {} at about step {step}; the run goes on without it ([supervisor])", status.text);
                let _ = self
                    .bus
                    .event_about(EventKind::NodeLeft, node, step, t, what);
                return None;
            }
            return Some(exited(node, &status, "before"));
        }
        if !self.children.is_empty() && self.children.all_exited() {
            return Some("every node exited but the plant published no end of run".into());
        }
        None
    }

    /// A node that fails once the end of run is in: kept for [`Run::failed_end`] (a
    /// tolerated node is excused as before the end).
    fn note_late_failure(&mut self) {
        if let Some((node, status)) = self.children.poll() {
            if node == Node::Recorder {
                self.recorder_exit_seen = Some(Instant::now());
            }
            if self.supervision.tolerates(node) {
                self.children.excuse(node, TOLERATED);
                return;
            }
            let completed = lock(&self.sink)
                .end
                .as_ref()
                .is_some_and(|e| e.reason == EndReason::Completed);
            let when = if completed { "after" } else { "before" };
            self.late_failure.get_or_insert(exited(node, &status, when));
        }
    }

    /// The plant's end of run is in and says the run failed.
    fn end_failed(&self) -> bool {
        lock(&self.sink)
            .end
            .as_ref()
            .is_some_and(|e| e.reason == EndReason::Failed)
    }

    /// The plant ended the run as failed: why, as the launcher saw it (the node that failed
    /// first, else the plant's word).
    fn failed_end(&self) -> Option<String> {
        let steps = lock(&self.sink).end.as_ref()?.steps;
        self.end_failed().then(|| {
            self.late_failure.clone().unwrap_or_else(|| {
                format!(
                    "the plant ended the run as failed after {} steps (its error and the run's events say why)",
                    steps
                )
            })
        })
    }

    fn step(&mut self, phase: Phase, stop: &AtomicBool) -> Result<Phase> {
        if !matches!(phase, Phase::Running | Phase::Stopping { .. }) {
            // A stopped process cannot end its run: continue it (at once when failing).
            let _ = self.continue_paused(matches!(phase, Phase::Failing { .. }));
        }
        match phase {
            Phase::Running | Phase::Stopping { .. } => self.running(phase, stop),
            Phase::Draining { since } => self.draining(phase, since),
            Phase::Leaving { since } => Ok(self.leaving(phase, since)),
            Phase::Failing { reason, since } => Ok(self.failing(reason, since)),
            Phase::Over(f) => Ok(Phase::Over(f)),
        }
    }

    /// Running (or stopping on a signal): faults, the children, the traffic, the repair,
    /// until the end of run.
    fn running(&mut self, phase: Phase, stop: &AtomicBool) -> Result<Phase> {
        if let Phase::Stopping { since } = phase {
            if since.elapsed() > STOP_GRACE {
                self.children.kill_all();
                return Ok(Phase::Over(None));
            }
        }
        let phase = if stop.load(Ordering::SeqCst) && matches!(phase, Phase::Running) {
            self.request_stop();
            Phase::Stopping {
                since: Instant::now(),
            }
        } else {
            phase
        };
        if let Err(reason) = self.process_faults() {
            return Ok(Phase::Failing {
                reason,
                since: Instant::now(),
            });
        }
        if let Some(reason) = self.child_trouble() {
            self.receive(Duration::ZERO)?;
            if lock(&self.sink).end.is_none() {
                return Ok(Phase::Failing {
                    reason,
                    since: Instant::now(),
                });
            }
            self.late_failure.get_or_insert(reason);
        }
        if self.last_activity.elapsed() > self.quiet_limit {
            return Ok(Phase::Failing {
                reason: format!(
                    "no traffic for {:.0} s on {}",
                    self.quiet_limit.as_secs_f64(),
                    self.bus.run_id().all()
                ),
                since: Instant::now(),
            });
        }
        self.receive(POLL)?;
        // A round that brought something back goes on at once (as the recorder's does): a
        // lockstep run goes through a cache in seconds, so the holes of a stalled sink must
        // be fetched before the caches roll over them.
        if self.last_round_got > 0 || self.last_repair.is_none_or(|t| t.elapsed() >= REPAIR_EVERY) {
            self.last_round_got = self.repair();
        }
        let ended = lock(&self.sink).end.is_some();
        Ok(if ended {
            Phase::Draining {
                since: Instant::now(),
            }
        } else {
            phase
        })
    }

    /// The end of run is in: repair the sink's holes, then leave once everything due is in.
    fn draining(&mut self, phase: Phase, since: Instant) -> Result<Phase> {
        self.note_late_failure();
        let ended = lock(&self.sink).end.is_some();
        let done = ended && self.all_due_in();
        // Rounds go on while they bring something back (a busy machine's replies can
        // come late), at least REPAIR_ROUNDS, never past the drain's timeout.
        let another = self.final_repairs < REPAIR_ROUNDS || self.last_round_got > 0;
        if done
            && another
            && since.elapsed() < DRAIN_TIMEOUT
            && !lock(&self.sink).holes(1).is_empty()
        {
            self.final_repairs += 1;
            self.last_round_got = self.repair();
            return Ok(phase);
        }
        let stopped_long_ago = self.stop_at.is_some_and(|t| t.elapsed() > STOP_GRACE);
        // A failed end (the plant on a recorder that left with a full disk): the
        // recorder's last words, which name the cause, may still be on their way.
        let words = self.end_failed() && self.listens_for_last_words(since);
        if (done || since.elapsed() > DRAIN_TIMEOUT || stopped_long_ago) && !words {
            // Leave: the nodes, which wait for the sinks, may close now.
            self.bus.close();
            Ok(Phase::Leaving {
                since: Instant::now(),
            })
        } else {
            self.receive(POLL)?;
            Ok(phase)
        }
    }

    /// The sinks left: wait for the children to exit (kill them past the grace).
    fn leaving(&mut self, phase: Phase, since: Instant) -> Phase {
        self.note_late_failure();
        if self.children.all_exited() {
            Phase::Over(None)
        } else if since.elapsed() > EXIT_GRACE
            || (self.stop_at.is_some() && since.elapsed() > STOP_GRACE)
        {
            self.children.kill_all();
            Phase::Over(None)
        } else {
            bus::coop::pause(Duration::from_millis(20));
            phase
        }
    }

    /// The run failed: ask the others to stop, hear the last words, and leave.
    fn failing(&mut self, reason: String, since: Instant) -> Phase {
        // Ask the others to stop, then leave: nodes that end wait for the sinks.
        self.request_stop();
        if !self.bus.is_closed() && self.listens_for_last_words(since) {
            // The failed node's last words (an event: a recorder's full disk) may be
            // behind the exit that got here first.
            let _ = self.receive(Duration::from_millis(20));
            return Phase::Failing { reason, since };
        }
        self.bus.close();
        self.children.poll();
        if self.children.all_exited() || since.elapsed() > FAIL_GRACE {
            self.children.kill_all();
            Phase::Over(Some(reason))
        } else {
            bus::coop::pause(Duration::from_millis(20));
            Phase::Failing { reason, since }
        }
    }

    /// Whether a failing run still listens for last words, `since` it failed: for
    /// [`LAST_WORDS`], and, never past [`FAIL_GRACE`], for the recorder's until they are in
    /// while the recorder it started is still finishing its file (under load that may be
    /// seconds after another node's exit made the run fail) or once it ended on an error after
    /// it had joined the run (it says why just before it exits; its event may still be behind
    /// the rest of the traffic of a busy machine). A recorder that never joined, or died of a
    /// signal, says nothing: then until [`LAST_WORDS_AFTER_EXIT`] after its exit.
    fn listens_for_last_words(&mut self, since: Instant) -> bool {
        let now = Instant::now();
        // Through the one place that keeps what a poll says (a failure seen while draining
        // is the failed end's cause).
        self.note_late_failure();
        if since.elapsed() < LAST_WORDS {
            return true;
        }
        if since.elapsed() >= FAIL_GRACE
            || lock(&self.sink).last_words.contains_key(&Node::Recorder)
        {
            return false;
        }
        let recorder = self
            .children
            .statuses()
            .into_iter()
            .find_map(|(n, s)| (n == Node::Recorder).then_some(s));
        match recorder {
            // Not started by this launcher.
            None => false,
            Some(None) => true,
            Some(Some(status)) => {
                (status.ended_on_error && self.bus.nodes_seen().any(|n| n == Node::Recorder))
                    || self
                        .recorder_exit_seen
                        .is_some_and(|at| now.duration_since(at) < LAST_WORDS_AFTER_EXIT)
            }
        }
    }
}

/// Follow a run as its trace sink until it is over; `bus` is the sink's (subscribed and
/// declared alive), `children` the nodes it started (none for nodes started by hand).
pub fn collect(
    bus: Bus,
    scenario: &Scenario,
    children: &mut dyn Supervisor,
    stop: &AtomicBool,
    quiet: bool,
    full: bool,
) -> Result<Outcome> {
    let mut run = Run {
        bus,
        children,
        sink: Arc::new(Mutex::new(TraceSink::new(
            scenario.steps() as usize + 1,
            sink_topics(full),
        ))),
        progress: Progress::new(scenario.duration, quiet),
        h: scenario.h,
        quiet_limit: Duration::from_secs_f64(
            scenario.peer_timeout + scenario.step_timeout + scenario.reconnect_timeout,
        ) + QUIET_MARGIN,
        last_activity: Instant::now(),
        stop_sent: false,
        stop_at: None,
        process_faults: scenario.faults.process_faults(),
        paused: Vec::new(),
        supervision: scenario.faults.supervision.clone(),
        restarts: BTreeMap::new(),
        late_failure: None,
        handover_wait: Duration::from_secs_f64(scenario.peer_timeout / 2.0).min(HANDOVER_WAIT),
        fault_wait: None,
        recorder_exit_seen: None,
        last_repair: None,
        final_repairs: 0,
        last_round_got: 0,
    };
    lock(&run.sink).outages = scenario.faults.outages();
    // The plant's flow control asks how far this sink lags (`cosim/<run>/traced`).
    let shared = run.sink.clone();
    run.bus.serve_recorded(move |req| protocol::RecordedReply {
        missing: lock(&shared).lag(req.numbering, &req.counts),
    })?;
    let mut phase = Phase::Running;
    let failure = loop {
        phase = run.step(phase, stop)?;
        if let Phase::Over(f) = &phase {
            break f.clone();
        }
    };
    run.progress.finish();
    run.note_late_failure();
    let failure = failure.or_else(|| run.failed_end());
    let without_done = run.bus.without_done(&lock(&run.sink).done_from);
    run.bus.close();
    let statuses = run.children.statuses();
    if let Some(f) = failure {
        // What the failed nodes said last (a recorder's full disk, …).
        let words: String = lock(&run.sink)
            .last_words
            .values()
            .map(|w| format!("; {w}"))
            .collect();
        return Err(RunFailed(format!("{f} ({}){words}", status_report(&statuses))).into());
    }
    let sink = std::mem::replace(&mut *lock(&run.sink), TraceSink::new(0, &[]));
    let interrupted = run.stop_sent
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
        final_current: sink.final_current,
        truth_positions: sink.truth_positions(),
        interrupted,
        stepping_wall_s: match (sink.first_measurement_at, sink.end_received_at) {
            (Some(a), Some(b)) => (b - a).as_secs_f64(),
            _ => 0.0,
        },
        without_done,
        recovered: sink.recovered,
        holes: sink.holes_left(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use bus::MemoryNetwork;
    use protocol::RunId;
    use std::sync::Arc;

    /// One child, the recorder, that exits with the status the test says, and only once the
    /// sink has had the plant's end of run for a while: the order that raced in CI (the end
    /// before the failure).
    struct LateExit {
        /// Set by the test once the end of run is published.
        end_sent: Arc<AtomicBool>,
        polls_after_end: u32,
        recorder: ChildStatus,
        exited: bool,
    }

    impl Supervisor for LateExit {
        fn poll(&mut self) -> Option<(Node, ChildStatus)> {
            if !self.end_sent.load(Ordering::SeqCst) {
                return None;
            }
            self.polls_after_end += 1;
            // Three polls: the sink has taken the end by then (each Running poll is followed
            // by a receive).
            if self.polls_after_end < 3 || self.exited {
                return None;
            }
            self.exited = true;
            // Like the real supervisors: only a failure is reported.
            (!self.recorder.success).then(|| (Node::Recorder, self.recorder.clone()))
        }
        fn all_exited(&self) -> bool {
            self.exited
        }
        fn is_empty(&self) -> bool {
            false
        }
        fn kill_all(&mut self) {}
        fn statuses(&self) -> Vec<(Node, Option<ChildStatus>)> {
            vec![(Node::Recorder, self.exited.then(|| self.recorder.clone()))]
        }
        fn signal(&mut self, _: Node, _: ProcessSignal) -> Result<(), String> {
            Ok(())
        }
        fn excuse(&mut self, _: Node, _: &str) {}
    }

    /// The paper line, a network, run `name` on it and a trace sink subscribed and alive.
    fn paper_line_sink(name: &str) -> (Scenario, MemoryNetwork, RunId, Bus) {
        let text = std::fs::read_to_string(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper-line.toml"),
        )
        .unwrap();
        let scenario = Scenario::from_toml(&text, "paper-line.toml").unwrap();
        let net = MemoryNetwork::new();
        let run = RunId::new(name).unwrap();
        let mut sink = Bus::new(Box::new(net.transport()), run.clone(), Node::Trace);
        crate::distributed::subscribe_sink(&mut sink, true).unwrap();
        sink.declare_alive().unwrap();
        (scenario, net, run, sink)
    }

    /// A sink collecting a run in which the plant publishes `reason` as its end of run and
    /// its tally, and the recorder then exits with `recorder`.
    fn collect_with(reason: EndReason, recorder: ChildStatus) -> Result<Outcome> {
        let (scenario, net, run, sink) = paper_line_sink("late-failure");
        let mut plant = Bus::new(Box::new(net.transport()), run, Node::Plant);
        let end_sent = Arc::new(AtomicBool::new(false));
        let flag = end_sent.clone();
        let publisher = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(200));
            let end = EndOfRun {
                steps: 7,
                deadline_misses: 0,
                recorder_wait_ms: 0,
                reason,
            };
            plant.publish(7, 0.7, &end).unwrap();
            let done = plant.tally();
            plant.publish(7, 0.7, &done).unwrap();
            flag.store(true, Ordering::SeqCst);
            plant
        });
        let mut children = LateExit {
            end_sent,
            polls_after_end: 0,
            recorder,
            exited: false,
        };
        let stop = AtomicBool::new(false);
        let outcome = collect(sink, &scenario, &mut children, &stop, true, true);
        let _plant = publisher.join().unwrap();
        assert!(children.exited, "the recorder's exit was never polled");
        outcome
    }

    fn killed() -> ChildStatus {
        ChildStatus {
            success: false,
            text: "signal: 9 (SIGKILL)".into(),
            ended_on_error: false,
        }
    }

    fn clean() -> ChildStatus {
        ChildStatus {
            success: true,
            text: "exit status: 0".into(),
            ended_on_error: false,
        }
    }

    #[test]
    fn a_failure_polled_after_a_failed_end_names_the_node() {
        let err = collect_with(EndReason::Failed, killed())
            .unwrap_err()
            .to_string();
        assert_eq!(
            err,
            "recorder exited with signal: 9 (SIGKILL) before the run ended (recorder: signal: 9 (SIGKILL))"
        );
    }

    #[test]
    fn a_failed_end_without_a_failed_child_is_an_error() {
        let err = collect_with(EndReason::Failed, clean())
            .unwrap_err()
            .to_string();
        assert!(
            err.starts_with("the plant ended the run as failed after 7 steps"),
            "{err}"
        );
    }

    #[test]
    fn a_completed_run_with_a_late_failure_still_returns_its_outcome() {
        // The run's data is complete: the caller prints it and exits 1 on the status.
        let outcome = collect_with(EndReason::Completed, killed()).unwrap();
        assert_eq!(outcome.end.unwrap().reason, EndReason::Completed);
        assert_eq!(
            status_report(&outcome.children),
            "recorder: signal: 9 (SIGKILL)"
        );
    }

    /// Children that exit at given times (only failures are reported, like the real ones).
    struct Timed {
        list: Vec<(Node, Instant, ChildStatus, bool)>,
    }

    impl Supervisor for Timed {
        fn poll(&mut self) -> Option<(Node, ChildStatus)> {
            let now = Instant::now();
            for (node, at, status, seen) in &mut self.list {
                if !*seen && now >= *at {
                    *seen = true;
                    if !status.success {
                        return Some((*node, status.clone()));
                    }
                }
            }
            None
        }
        fn all_exited(&self) -> bool {
            self.list.iter().all(|(_, at, _, _)| Instant::now() >= *at)
        }
        fn is_empty(&self) -> bool {
            false
        }
        fn kill_all(&mut self) {}
        fn statuses(&self) -> Vec<(Node, Option<ChildStatus>)> {
            self.list
                .iter()
                .map(|(n, at, s, _)| (*n, (Instant::now() >= *at).then(|| s.clone())))
                .collect()
        }
        fn signal(&mut self, _: Node, _: ProcessSignal) -> Result<(), String> {
            Ok(())
        }
        fn excuse(&mut self, _: Node, _: &str) {}
    }

    /// A failing run (the plant exits on an error at 100 ms, after it published a failed end
    /// of run if `failed_end`) whose recorder, alive in the run, exits on an error at
    /// `recorder_exit` and whose last words arrive at `words`: the launcher's error names the
    /// plant and ends with the recorder's words, and the run ends well inside FAIL_GRACE (it
    /// did not wait for nothing).
    fn assert_last_words_heard(recorder_exit: Duration, words: Duration, failed_end: bool) {
        let (scenario, net, run, sink) = paper_line_sink("last-words");
        let mut recorder = Bus::new(Box::new(net.transport()), run.clone(), Node::Recorder);
        recorder.declare_alive().unwrap();
        let mut plant = Bus::new(Box::new(net.transport()), run, Node::Plant);
        let start = Instant::now();
        let speaker = std::thread::spawn(move || {
            if failed_end {
                std::thread::sleep(Duration::from_millis(50));
                let end = EndOfRun {
                    steps: 3,
                    deadline_misses: 0,
                    recorder_wait_ms: 0,
                    reason: EndReason::Failed,
                };
                plant.publish(3, 0.3, &end).unwrap();
                let done = plant.tally();
                plant.publish(3, 0.3, &done).unwrap();
            }
            std::thread::sleep(words.saturating_sub(start.elapsed()));
            recorder
                .event(
                    EventKind::Degraded,
                    3,
                    0.3,
                    "recorder: disk full writing x.mcap",
                )
                .unwrap();
            recorder
        });
        let failed = ChildStatus {
            success: false,
            text: "exit status: 1".into(),
            ended_on_error: true,
        };
        let mut children = Timed {
            list: vec![
                (
                    Node::Plant,
                    start + Duration::from_millis(100),
                    failed.clone(),
                    false,
                ),
                (Node::Recorder, start + recorder_exit, failed, false),
            ],
        };
        let stop = AtomicBool::new(false);
        let err = collect(sink, &scenario, &mut children, &stop, true, true)
            .unwrap_err()
            .to_string();
        let took = start.elapsed();
        let _recorder = speaker.join().unwrap();
        assert!(
            err.starts_with("plant exited with exit status: 1 before the run ended"),
            "{err}"
        );
        assert!(
            err.ends_with("; recorder: disk full writing x.mcap"),
            "{err}"
        );
        assert!(took < FAIL_GRACE, "{took:?}");
    }

    #[test]
    fn a_failing_run_waits_for_the_last_words_of_a_recorder_still_finishing_its_file() {
        // The recorder says why it failed 1.5 s after the plant's exit (three times
        // LAST_WORDS) and exits just after.
        assert_last_words_heard(
            LAST_WORDS * 3 + Duration::from_millis(50),
            LAST_WORDS * 3,
            false,
        );
    }

    #[test]
    fn a_failing_run_waits_for_the_late_last_words_of_a_recorder_that_ended_on_an_error() {
        // The recorder exited with the plant, but its words are behind the traffic of a busy
        // machine (they arrive 1.5 s later).
        assert_last_words_heard(Duration::from_millis(100), LAST_WORDS * 3, false);
    }

    #[test]
    fn a_failed_end_waits_for_the_last_words_of_a_recorder_still_finishing_its_file() {
        // The plant ended the run as failed (the recorder it requires left) before it exited:
        // the launcher drains, and does not leave before the recorder's words are in.
        assert_last_words_heard(
            LAST_WORDS * 3 + Duration::from_millis(50),
            LAST_WORDS * 3,
            true,
        );
    }
}

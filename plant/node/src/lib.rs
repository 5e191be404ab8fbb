//! The plant node: the run's clock, as a function over a [`Bus`].
//!
//! [`subscribe`] declares what the plant listens to; [`run`] waits until every required node
//! is up and they all see each other, then steps: it publishes measurement k, applies command
//! k over [t_k, t_k+1] and publishes measurement k+1 (the step protocol of the `protocol`
//! crate). In real-time mode it paces steps to the wall clock and holds the last command when
//! a new one misses its deadline. At the end it publishes `EndOfRun` and finishes
//! ([`Bus::finish`]). The `plant` binary only parses arguments and opens zenoh; tests run
//! this loop over the in-memory transport.

use bus::{Bus, BusError, Incoming};
use plant::hold::{Hold, Late};
use plant::peers::{Leaving, Left, Peers, Tolerated};
use plant::Plant;
use protocol::{
    Checkpoint, Command, Data, EndOfRun, EndReason, EventKind, Measurement, Node, ShipState, Topic,
    Truth,
};
use std::convert::Infallible;
use std::time::{Duration, Instant};

/// Flow control in lockstep: every this many steps the plant asks each sink (the recorder, the
/// trace sink) how many of its messages have not reached it yet ([`Bus::sink_lag`]; the trace
/// sink adds the holes it is still repairing in the observer's and the controller's).
pub const RECORDER_CHECK_EVERY: u64 = 250;
/// If more than this many are missing (measurement and truth: two a step), the plant waits
/// until at most half of it is, for at most [`RECORDER_WAIT`]. A sixth of a publication cache
/// ([`bus::cache::CACHE_DEPTH`] per key): what a recorder starved of CPU misses on the wire
/// is still in every publisher's cache when its repair asks (the others publish in step
/// with the plant).
pub const RECORDER_LAG_LIMIT: u64 = 2000;
/// The longest the plant waits for a sink at one check; then it goes on (an event
/// says so) and asks again [`RECORDER_BACKOFF_CHECKS`] checks later.
pub const RECORDER_WAIT: Duration = Duration::from_secs(5);
/// After a wait that hit [`RECORDER_WAIT`], or while a sink has never answered, the plant
/// asks it again this many checks later (a sink that cannot keep up at all must not stall the
/// run).
const RECORDER_BACKOFF_CHECKS: u64 = 10;
/// How long one flow-control question waits for its answer (none: asked again, within
/// [`RECORDER_WAIT`]).
pub const RECORDER_ASK: Duration = Duration::from_millis(200);

/// The lockstep plant's flow control towards one sink ([`Stepper::keep_sinks_close`]).
struct SinkFlow {
    node: Node,
    /// The next step at which the plant asks how far it lags.
    check_at: u64,
    /// It answered a question at least once.
    answered: bool,
}

impl SinkFlow {
    fn new(node: Node) -> SinkFlow {
        SinkFlow {
            node,
            check_at: RECORDER_CHECK_EVERY,
            answered: false,
        }
    }
}

/// How the plant runs.
#[derive(Debug, Clone)]
pub struct Options {
    /// Nodes that must be up (and see each other) before step 0; the plant itself included.
    pub required: Vec<Node>,
    /// Real-time factor; `None`: lockstep.
    pub realtime: Option<f64>,
    /// How long to wait for the required nodes, s.
    pub peer_timeout: Duration,
    /// How long to wait for one command in lockstep.
    pub step_timeout: Duration,
    /// N: the run has steps k = 0 … N.
    pub steps: u64,
    /// Control sample time h, s.
    pub h: f64,
    /// How long the plant waits for the sinks after its last message.
    pub linger: Duration,
    /// Steps the plant holds the last command when commands are lost, before it applies
    /// the safe command (zero thrust, rudder amidships).
    pub hold_steps: u64,
    /// Nodes the scenario kills or restarts: while one is down its messages count as lost
    /// (its departure is expected, not an error); at a restart's end step the plant waits
    /// for the new process to rejoin before it publishes that step's measurement.
    pub outages: Vec<scenario::Outage>,
    /// Nodes whose unplanned loss does not end the run (`[supervisor]`): a lost controller's
    /// commands count as lost until it is back and sees every node again.
    pub tolerated: Vec<Node>,
    /// Of those, the ones the launcher restarts on failure: in lockstep the plant holds the
    /// step after the loss until the new process is there (simulated time stands still).
    pub restarting: Vec<Node>,
    /// How long a node whose liveliness vanished (a network partition, a lost link) may take
    /// to come back before its loss ends the run (`[runtime] reconnect_timeout`); zero: at once.
    pub reconnect: Duration,
    /// Publish a checkpoint every this many steps (`[runtime] checkpoint_every`; 0: never).
    pub checkpoint_every: u64,
    /// Steps of the planned plant restarts: the plant checkpoints there and waits to be
    /// replaced.
    pub restart_at: Vec<u64>,
    /// A fresh plant, or one that takes over from a plant process before it.
    pub resume: Resume,
    /// Debug: die at this step as a crash would (no end of run), to exercise the restart
    /// policy (`--debug-crash-at-step`).
    pub crash_at: Option<u64>,
}

/// How a plant process starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Resume {
    /// At step 0.
    Fresh,
    /// A planned restart (`--rejoin-step K`): from the checkpoint of step K, which the plant
    /// before it published and then waited at; the run goes on exactly as without the restart.
    At(u64),
    /// After a failure (`--rejoin`): from the newest checkpoint, replaying the commands the
    /// controller published since (from its publication cache).
    AfterFailure,
}

impl Options {
    /// The options of a scenario's run: its steps, h and timeouts, waiting for `required`,
    /// paced at `realtime` (None: lockstep).
    pub fn of(s: &scenario::Scenario, required: Vec<Node>, realtime: Option<f64>) -> Options {
        Options {
            required,
            realtime,
            peer_timeout: Duration::from_secs_f64(s.peer_timeout),
            step_timeout: Duration::from_secs_f64(s.step_timeout),
            steps: s.steps(),
            h: s.h,
            linger: Bus::SINK_LINGER,
            hold_steps: s.faults.hold_steps,
            outages: s.faults.outages(),
            // A recorder that restarts (planned or on failure) is waited for like a restarted
            // node: it writes a new segment and fills its gap from the caches.
            tolerated: [Node::Observer, Node::Controller, Node::Recorder]
                .into_iter()
                .filter(|&n| {
                    s.faults.supervision.tolerates(n)
                        || (n == Node::Recorder && s.faults.recorder_may_restart())
                })
                .collect(),
            restarting: {
                let mut r = s.faults.supervision.restart_on_failure.clone();
                if s.faults.recorder_may_restart() && !r.contains(&Node::Recorder) {
                    r.push(Node::Recorder);
                }
                r
            },
            reconnect: Duration::from_secs_f64(s.reconnect_timeout),
            checkpoint_every: s.checkpoint_every,
            restart_at: s.faults.plant_restarts(),
            resume: Resume::Fresh,
            crash_at: None,
        }
    }

    /// Whether the loss of `node` lets the run go on (for good, `[supervisor]`, or for
    /// `reconnect` while it may come back).
    fn tolerates(&self, node: Node) -> bool {
        node != Node::Plant && (self.tolerated.contains(&node) || !self.reconnect.is_zero())
    }
}

/// Why the plant's run failed.
#[derive(Debug, thiserror::Error)]
pub enum PlantError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("the plant model: {0}")]
    Model(Box<dyn std::error::Error + Send + Sync>),
    #[error("no command for step {step} within {secs:.1} s on {key}: is the controller running with run id `{run}`?")]
    NoCommand {
        step: u64,
        secs: f64,
        key: String,
        run: String,
    },
    #[error("{nodes} did not rejoin at step {step} within {secs:.1} s ({missing}): {hint}")]
    NoRejoin {
        nodes: String,
        step: u64,
        secs: f64,
        /// What was still missing: nodes not alive, new processes not seen, links.
        missing: String,
        hint: &'static str,
    },
    #[error("{node} left the run at step {step} (its liveliness token {key} disappeared)")]
    NodeLeft { node: Node, step: u64, key: String },
    #[error("the scenario restarts the plant at step {step}, but no new plant took over within {secs:.1} s of its checkpoint: is the launcher running this run (it replaces the plant)?")]
    NotReplaced { step: u64, secs: f64 },
    #[error("the checkpoint served is of step {got}, but this plant was started to go on from step {want} (--rejoin-step): another run on the same run id?")]
    WrongCheckpoint { got: u64, want: u64 },
    #[error("debug crash at step {0} (--debug-crash-at-step)")]
    DebugCrash(u64),
    #[error("{run_error}; the end of run could not be published either: {end_error}")]
    AndNoEnd {
        run_error: Box<PlantError>,
        end_error: BusError,
    },
}

/// The start of every plant process (ours and an FMU's): its bus, subscribed; the scenario
/// (its file, or the launcher's) with its faults installed, and served on to the others when
/// it came from a file.
pub fn join(
    args: &bus::NodeArgs,
) -> Result<(Bus, protocol::ScenarioText, scenario::Scenario), bus::StartError> {
    let mut bus = args.open(Node::Plant)?;
    subscribe(&mut bus)?;
    let (text, scenario) = args.scenario(&mut bus)?;
    bus.install_faults(&scenario.faults, scenario.h);
    if args.scenario.is_some() {
        bus.serve_scenario(&text)?;
    }
    Ok((bus, text, scenario))
}

/// Subscribe to what the plant listens to (commands, stop requests, liveliness) and declare
/// its publishers. Call before the plant is declared alive (that is [`run`]'s first step).
pub fn subscribe(bus: &mut Bus) -> Result<(), BusError> {
    bus.subscribe(Topic::Command)?;
    bus.subscribe(Topic::Stop)?;
    bus.watch_liveliness()?;
    for t in [
        Topic::Measurement,
        Topic::Truth,
        Topic::End,
        Topic::Checkpoint,
    ] {
        bus.advertise(t)?;
    }
    Ok(())
}

/// What ended the wait for a command.
enum Wait {
    Command(Command),
    Deadline,
    /// The fault layer lost command k: it will not come.
    Lost,
    Stop,
}

/// The phases of a plant run.
enum Phase {
    /// Waiting for the required nodes to see each other.
    Joining,
    /// A new plant process: waiting until every required node sees it, then on at step k.
    Rejoining { k: u64 },
    /// Publishing measurement k and waiting for command k.
    Stepping { k: u64 },
    /// The run is over; the end of run goes out.
    Ending {
        reason: EndReason,
        error: Option<PlantError>,
    },
}

/// What simulates the ship: our library ([`Plant`]), or a foreign model (an FMU in the
/// `fmu-node` process). The loop calls it in the order of the step protocol; the library's
/// implementation delegates, so the loop over it is the loop as before.
pub trait PlantModel {
    type Error: std::error::Error + Send + Sync + 'static;
    /// What the sensors read at the current step.
    fn measurement(&self) -> Measurement;
    /// The truth at the current step.
    fn truth(&self) -> Truth;
    /// Apply `command` over one step (`held`: repeated from an earlier step).
    fn advance(&mut self, command: &Command, held: bool) -> Result<(), Self::Error>;
    /// The ship's state, for a checkpoint.
    fn snapshot(&self) -> ShipState;
    /// Go on from a checkpoint's state at `step`.
    fn restore(&mut self, step: u64, s: &ShipState) -> Result<(), Self::Error>;
}

impl PlantModel for Plant {
    type Error = Infallible;
    #[inline]
    fn measurement(&self) -> Measurement {
        Plant::measurement(self)
    }
    #[inline]
    fn truth(&self) -> Truth {
        Plant::truth(self)
    }
    #[inline]
    fn advance(&mut self, command: &Command, held: bool) -> Result<(), Infallible> {
        Plant::advance(self, command, held);
        Ok(())
    }
    fn snapshot(&self) -> ShipState {
        Plant::snapshot(self)
    }
    fn restore(&mut self, step: u64, s: &ShipState) -> Result<(), Infallible> {
        Plant::restore(self, step, s);
        Ok(())
    }
}

impl PlantError {
    fn model(e: impl std::error::Error + Send + Sync + 'static) -> PlantError {
        PlantError::Model(Box::new(e))
    }
}

struct Stepper<'a, P: PlantModel> {
    bus: Bus,
    opts: &'a Options,
    plant: P,
    /// What to apply at a step without its command (`plant::hold`).
    hold: Hold,
    /// Who left, who may reconnect, who came back (`plant::peers`).
    peers: Peers,
    misses: u64,
    published: u64,
    start: Instant,
    /// The step of the checkpoint this process went on from (it does not publish that one
    /// again).
    resumed_at: Option<u64>,
    /// Flow control: when to ask each sink how far it lags, and whether it ever answered.
    sinks: [SinkFlow; 2],
    /// Flow control: how long the plant waited for the sinks so far.
    recorder_wait: Duration,
}

impl<P: PlantModel> Stepper<'_, P> {
    /// Wait for command k until `deadline` (real time) or the step timeout (lockstep).
    fn wait_command(&mut self, k: u64, deadline: Option<Instant>) -> Result<Wait, PlantError> {
        if let Some(node) = self.peers.overdue(Instant::now(), self.opts.reconnect) {
            return Err(PlantError::NodeLeft {
                node,
                step: k,
                key: self.bus.run_id().alive(node),
            });
        }
        if scenario::Outage::any(&self.opts.outages, Node::Controller, k) {
            // The scenario killed the controller: command k is lost, whatever is queued.
            return Ok(Wait::Lost);
        }
        if self.peers.is_lost(Node::Controller) {
            // Gone unplanned (and tolerated): is it back? Look without waiting.
            for item in self.bus.drain()? {
                if let Some(w) = self.note(item, k)? {
                    return Ok(w);
                }
            }
            if self.peers.is_away(Node::Controller) {
                return Ok(Wait::Lost);
            }
        }
        let timeout_at = deadline.unwrap_or_else(|| Instant::now() + self.opts.step_timeout);
        loop {
            let now = Instant::now();
            if now >= timeout_at {
                if deadline.is_some() {
                    return Ok(Wait::Deadline);
                }
                let run = self.bus.run_id().clone();
                return Err(PlantError::NoCommand {
                    step: k,
                    secs: self.opts.step_timeout.as_secs_f64(),
                    key: Topic::Command.pattern(&run),
                    run: run.to_string(),
                });
            }
            match self.bus.recv_timeout(timeout_at - now)? {
                Some(Incoming::Data {
                    data: Data::Command(env),
                    ..
                }) => {
                    if env.step == k {
                        return Ok(Wait::Command(env.body));
                    }
                    if env.step < k {
                        self.late_command(k, env.step, env.t, env.body)?;
                    }
                }
                Some(Incoming::Lost {
                    topic: Topic::Command,
                    step,
                    ..
                }) if step == k => return Ok(Wait::Lost),
                Some(Incoming::Data {
                    data: Data::Stop(_),
                    ..
                }) => return Ok(Wait::Stop),
                Some(Incoming::Node { node, alive: false })
                    if self.opts.outages.iter().any(|o| o.node == node)
                        || self.opts.tolerates(node) =>
                {
                    let _ = self.note(Incoming::Node { node, alive: false }, k)?;
                    if self.peers.is_lost(Node::Controller) {
                        return Ok(Wait::Lost);
                    }
                }
                Some(Incoming::Node { node, alive: true }) => {
                    let _ = self.note(Incoming::Node { node, alive: true }, k)?;
                }
                Some(Incoming::Node { node, alive: false })
                    if self.opts.required.contains(&node) =>
                {
                    let t = k as f64 * self.opts.h;
                    let _ = self.bus.event_about(
                        EventKind::NodeLeft,
                        node,
                        k,
                        t,
                        format!("{node} left"),
                    );
                    return Err(PlantError::NodeLeft {
                        node,
                        step: k,
                        key: self.bus.run_id().alive(node),
                    });
                }
                _ => {}
            }
        }
    }

    /// Command `step` (at t) arrived late, during step k (a delay): newer than the command
    /// held, it is held instead.
    fn late_command(&mut self, k: u64, step: u64, t: f64, c: Command) -> Result<(), PlantError> {
        let what = match self.hold.late(step, c) {
            Late::Held => "is held from now on",
            Late::Discarded => "was discarded",
        };
        self.bus.event(
            EventKind::StaleMessage,
            k,
            t,
            format!("command {step} arrived during step {k} and {what}"),
        )?;
        Ok(())
    }

    /// Note a liveliness change or a stop request seen outside the wait for a command.
    fn note(&mut self, item: Incoming, k: u64) -> Result<Option<Wait>, PlantError> {
        match item {
            Incoming::Node { node, alive: false } => {
                let how = Leaving {
                    planned: self.opts.outages.iter().any(|o| o.node == node),
                    restarted: self.opts.restarting.contains(&node) && self.opts.realtime.is_none(),
                    tolerated: if !self.opts.tolerates(node) {
                        Tolerated::No
                    } else if self.opts.tolerated.contains(&node) {
                        Tolerated::ForGood
                    } else {
                        Tolerated::Reconnect
                    },
                };
                let detail = match self.peers.left(node, how, Instant::now()) {
                    Left::Quiet => None,
                    Left::ForGood => Some(format!(
                        "{node} left at step {k}: the run goes on without it ([supervisor])"
                    )),
                    Left::Reconnecting => Some(format!(
                        "{node} left at step {k}: the run goes on, waiting up to {:.1} s for it to reconnect ([runtime] reconnect_timeout)",
                        self.opts.reconnect.as_secs_f64()
                    )),
                };
                if let Some(detail) = detail {
                    let t = k as f64 * self.opts.h;
                    self.bus
                        .event_about(EventKind::NodeLeft, node, k, t, detail)?;
                }
            }
            Incoming::Node { node, alive: true } => self.peers.came(node),
            Incoming::Data {
                data: Data::Stop(_),
                ..
            } => return Ok(Some(Wait::Stop)),
            _ => {}
        }
        Ok(None)
    }

    /// Step k is where a restarted node is due back: wait until its old process has left
    /// and the new one sees every required node (the start barrier again), so it gets
    /// measurement k. Deterministic: the step is the scenario's, not the launcher's timing.
    fn wait_rejoin(&mut self, k: u64) -> Result<bool, PlantError> {
        let due: Vec<Node> = self
            .opts
            .outages
            .iter()
            .filter(|o| o.until == Some(k))
            .map(|o| o.node)
            .collect();
        let returned = self.peers.returned();
        if due.is_empty() && returned.is_empty() {
            return Ok(true);
        }
        let deadline = Instant::now() + self.opts.peer_timeout;
        loop {
            let missing = self.rejoin_missing(&due, &returned);
            if missing.is_empty() {
                self.peers.rejoined(&due, &returned);
                for n in &returned {
                    let t = k as f64 * self.opts.h;
                    self.bus.event_about(
                        EventKind::NodeJoined,
                        *n,
                        k,
                        t,
                        format!("{n} is back at step {k}"),
                    )?;
                }
                return Ok(true);
            }
            let now = Instant::now();
            if now >= deadline {
                let names: Vec<&str> = due.iter().chain(&returned).map(|n| n.name()).collect();
                return Err(PlantError::NoRejoin {
                    nodes: names.join(", "),
                    step: k,
                    secs: self.opts.peer_timeout.as_secs_f64(),
                    missing: missing.join("; "),
                    hint: if due.is_empty() {
                        "it came back after its link was lost, but the peers did not all reconnect to each other; check that every host reaches the others' listen endpoints"
                    } else {
                        "the scenario restarts it there; is the launcher starting it again?"
                    },
                });
            }
            if let Some(item) = self.bus.recv_timeout(deadline - now)? {
                if let Some(Wait::Stop) = self.note(item, k)? {
                    return Ok(false);
                }
            }
        }
    }

    /// What keeps the nodes `due` back from a scheduled restart and the nodes `returned` after
    /// a lost link from rejoining; empty once they may. Each is back (a restarted node's old
    /// process has left and the new one is alive), every node there has seen the new process
    /// itself (so it holds its subscriptions), not only the one before it, and the mesh among
    /// the nodes that are there (a node killed for good is not) is complete.
    fn rejoin_missing(&self, due: &[Node], returned: &[Node]) -> Vec<String> {
        let rejoining = || due.iter().chain(returned).copied();
        let present: Vec<Node> = self
            .opts
            .required
            .iter()
            .copied()
            .filter(|&n| n == Node::Plant || self.bus.is_alive(n))
            .collect();
        let mut missing = Vec::new();
        let gone: Vec<&str> = rejoining()
            .filter(|&n| !self.bus.is_alive(n) || (due.contains(&n) && !self.peers.has_departed(n)))
            .map(|n| n.name())
            .collect();
        if !gone.is_empty() {
            missing.push(format!("not back: {}", gone.join(", ")));
        }
        for n in rejoining() {
            for &x in &present {
                if x != n && !self.bus.sees_incarnation(x, n) {
                    missing.push(format!("{x} has not seen the new {n}"));
                }
            }
        }
        let links: Vec<String> = self
            .bus
            .missing_links(&present)
            .iter()
            .map(|(a, b)| format!("{a} → {b}"))
            .collect();
        if !links.is_empty() {
            missing.push(format!("links missing: {}", links.join(", ")));
        }
        missing
    }

    /// One step: measurement k out, then command k in and applied. Returns the next phase.
    fn step(&mut self, k: u64) -> Result<Phase, PlantError> {
        let t = k as f64 * self.opts.h;
        if !self.wait_rejoin(k)? {
            return Ok(Phase::Ending {
                reason: EndReason::Stopped,
                error: None,
            });
        }
        if self.opts.crash_at == Some(k) {
            return Err(PlantError::DebugCrash(k));
        }
        if self.opts.realtime.is_none() {
            self.keep_sinks_close(k, t)?;
        }
        let restart_here = self.opts.restart_at.contains(&k) && self.opts.resume != Resume::At(k);
        let every = self.opts.checkpoint_every;
        if restart_here || (every > 0 && k.is_multiple_of(every) && self.resumed_at != Some(k)) {
            // Receipts first: the checkpoint's tally counts them.
            self.bus.publish_receipts()?;
            self.bus.publish(k, t, &self.checkpoint())?;
        }
        if restart_here {
            return self.await_replacement(k);
        }
        // Measurement first: it is on the critical path of the step.
        self.bus.publish(k, t, &self.plant.measurement())?;
        self.bus.publish(k, t, &self.plant.truth())?;
        self.published += 1;
        if k == self.opts.steps {
            return Ok(Phase::Ending {
                reason: EndReason::Completed,
                error: None,
            });
        }
        let deadline = self
            .opts
            .realtime
            .map(|rtf| self.start + Duration::from_secs_f64((k + 1) as f64 * self.opts.h / rtf));
        let (command, held) = match self.wait_command(k, deadline)? {
            Wait::Command(c) => (c, false),
            Wait::Deadline => {
                self.misses += 1;
                self.bus.event(
                    EventKind::DeadlineMiss,
                    k,
                    t,
                    format!("command {k} missed its deadline; holding command of an earlier step"),
                )?;
                (self.without_command(k, t)?, true)
            }
            Wait::Lost => (self.without_command(k, t)?, true),
            Wait::Stop => {
                return Ok(Phase::Ending {
                    reason: EndReason::Stopped,
                    error: None,
                })
            }
        };
        if !held {
            let without = self.hold.fresh(k, command);
            if without > 0 {
                self.bus.event(
                    EventKind::Recovered,
                    k,
                    t,
                    format!("command {k} arrived after {without} steps without one"),
                )?;
            }
        }
        self.plant
            .advance(&command, held)
            .map_err(PlantError::model)?;
        if let Some(d) = deadline {
            // Pace: measurement k+1 goes out at its wall time.
            let now = Instant::now();
            if d > now {
                bus::coop::pause(d - now);
            }
        }
        Ok(Phase::Stepping { k: k + 1 })
    }
}

impl<P: PlantModel> Stepper<'_, P> {
    /// Lockstep flow control: a sink (the recorder, the trace sink) that lags more than
    /// [`RECORDER_LAG_LIMIT`] messages behind (starved of CPU, or stopped: nothing else slows
    /// the loop for it) is waited for, so that what it misses on the wire stays within the
    /// publishers' caches. Waiting changes no value of the run, only its pace.
    fn keep_sinks_close(&mut self, k: u64, t: f64) -> Result<(), PlantError> {
        for i in 0..self.sinks.len() {
            if k < self.sinks[i].check_at {
                continue;
            }
            self.sinks[i].check_at = k + RECORDER_CHECK_EVERY;
            let sink = self.sinks[i].node;
            if !self.bus.is_alive(sink) {
                continue;
            }
            // No answer is no all-clear: the question queues behind the data towards a lagging
            // sink, and is dropped with it when that queue is full. But a sink that never
            // answered (access rules without `cosim/*/recorded`, an older recorder) is not
            // waited for.
            let lag = self.bus.sink_lag(sink, RECORDER_ASK);
            self.sinks[i].answered |= lag.is_some();
            if lag.is_some_and(|l| l <= RECORDER_LAG_LIMIT) {
                continue;
            }
            if !self.sinks[i].answered {
                self.sinks[i].check_at = k + RECORDER_BACKOFF_CHECKS * RECORDER_CHECK_EVERY;
                continue;
            }
            let since = Instant::now();
            let waited = self.wait_for_sink(i, k, t, lag, since);
            self.recorder_wait += since.elapsed();
            waited?;
        }
        Ok(())
    }

    /// [`Stepper::keep_sinks_close`]'s wait for sink `i`, from `since`, while it lags by `lag`
    /// (`None`: it did not answer).
    fn wait_for_sink(
        &mut self,
        i: usize,
        k: u64,
        t: f64,
        mut lag: Option<u64>,
        since: Instant,
    ) -> Result<(), PlantError> {
        let sink = self.sinks[i].node;
        while lag.is_none_or(|l| l > RECORDER_LAG_LIMIT / 2) {
            if !self.bus.is_alive(sink) {
                return Ok(());
            }
            if since.elapsed() >= RECORDER_WAIT {
                let what = lag.map_or("has not answered".to_string(), |l| {
                    format!("still lacks {l} messages")
                });
                let who = match sink {
                    Node::Trace => "trace sink",
                    _ => "recorder",
                };
                self.bus.event(
                    EventKind::Degraded,
                    k,
                    t,
                    format!(
                        "the {who} {what} after the plant waited {:.0} s for it at step {k}; going on (what the publishers' caches no longer hold when it repairs stays missing)",
                        RECORDER_WAIT.as_secs_f64()
                    ),
                )?;
                self.sinks[i].check_at = k + RECORDER_BACKOFF_CHECKS * RECORDER_CHECK_EVERY;
                return Ok(());
            }
            bus::coop::pause(Duration::from_millis(5));
            lag = self.bus.sink_lag(sink, RECORDER_ASK);
        }
        Ok(())
    }

    /// The plant's whole state before measurement k (to be published next).
    fn checkpoint(&self) -> Checkpoint {
        let mut sent = self.bus.tally().published;
        // This checkpoint takes the next number of its key.
        let key = Topic::Checkpoint.suffix();
        match sent.iter_mut().find(|c| c.key == key) {
            Some(c) => c.messages += 1,
            None => sent.push(protocol::KeyCount {
                key: key.to_string(),
                messages: 1,
            }),
        }
        let (last_command, last_command_step, holding, safe) = self.hold.state();
        Checkpoint {
            ship: Box::new(self.plant.snapshot()),
            last_command,
            last_command_step,
            holding,
            safe,
            deadline_misses: self.misses,
            published: self.published,
            sent,
            faults_applied: self.bus.tally().faults,
        }
    }

    /// Go on from checkpoint `c` of step k.
    fn restore(&mut self, k: u64, c: &Checkpoint) -> Result<(), PlantError> {
        self.plant.restore(k, &c.ship).map_err(PlantError::model)?;
        self.hold
            .restore(c.last_command, c.last_command_step, c.holding, c.safe);
        self.misses = c.deadline_misses;
        self.published = c.published;
        self.bus.continue_numbering(&c.sent);
        Ok(())
    }

    /// A planned restart at step k: the checkpoint of step k is out; wait for the launcher to
    /// replace this process (SIGKILL). Deterministic: the new plant goes on from exactly
    /// here, whenever the kill comes.
    fn await_replacement(&mut self, k: u64) -> Result<Phase, PlantError> {
        let wait = self.opts.peer_timeout;
        let deadline = Instant::now() + wait;
        while let Some(left) = deadline.checked_duration_since(Instant::now()) {
            if let Some(item) = self.bus.recv_timeout(left)? {
                if let Some(Wait::Stop) = self.note(item, k)? {
                    return Ok(Phase::Ending {
                        reason: EndReason::Stopped,
                        error: None,
                    });
                }
            }
        }
        Err(PlantError::NotReplaced {
            step: k,
            secs: wait.as_secs_f64(),
        })
    }

    /// A new plant process: fetch the checkpoint to go on from (and, after a failure, replay
    /// the commands the controller published since). Returns the step to go on at.
    fn resume(&mut self, resume: Resume) -> Result<u64, PlantError> {
        let at_least = match resume {
            Resume::Fresh => return Ok(0),
            Resume::At(k) => k,
            Resume::AfterFailure => 0,
        };
        let (env, bytes) = self
            .bus
            .fetch_checkpoint(at_least, self.opts.peer_timeout)?;
        if let Resume::At(want) = resume {
            if env.step != want {
                return Err(PlantError::WrongCheckpoint {
                    got: env.step,
                    want,
                });
            }
        }
        self.restore(env.step, &env.body)?;
        // The new process goes on with the old one's numbering (one sender for the
        // recorder), and holds the checkpoint, the old one's last message, for a recorder
        // that missed it.
        self.bus.take_over(
            env.sender,
            env.body.faults_applied,
            Topic::Checkpoint,
            env.seq,
            env.step,
            &bytes,
        );
        self.resumed_at = Some(env.step);
        Ok(env.step)
    }

    /// A new plant process at step `c` of its checkpoint: wait until the mesh is whole and
    /// every required node has seen this process (so it holds their subscriptions and they
    /// hold its), replay the commands since the checkpoint after a failure, and go on.
    fn rejoin(&mut self, c: u64) -> Result<Phase, PlantError> {
        let wait = self.opts.peer_timeout;
        let deadline = Instant::now() + wait;
        loop {
            let mut missing: Vec<String> = self
                .opts
                .required
                .iter()
                .filter(|&&x| x != Node::Plant && !self.bus.sees_incarnation(x, Node::Plant))
                .map(|x| format!("{x} has not seen the new plant"))
                .collect();
            missing.extend(
                self.bus
                    .missing_links(&self.opts.required)
                    .iter()
                    .map(|(a, b)| format!("link {a} → {b} missing")),
            );
            if missing.is_empty() {
                break;
            }
            let Some(left) = deadline.checked_duration_since(Instant::now()) else {
                return Err(PlantError::NoRejoin {
                    nodes: "plant".into(),
                    step: c,
                    secs: wait.as_secs_f64(),
                    missing: missing.join("; "),
                    hint: "a new plant process took over; are the other nodes still running and reachable?",
                });
            };
            if let Some(item) = self.bus.recv_timeout(left)? {
                if let Some(Wait::Stop) = self.note(item, c)? {
                    return Ok(Phase::Ending {
                        reason: EndReason::Stopped,
                        error: None,
                    });
                }
            }
        }
        let k = if self.opts.resume == Resume::AfterFailure {
            self.replay_commands(c)?
        } else {
            c
        };
        if let Some(rtf) = self.opts.realtime {
            // The clock goes on from step k now.
            let behind = Duration::from_secs_f64(k as f64 * self.opts.h / rtf);
            self.start = Instant::now()
                .checked_sub(behind)
                .unwrap_or_else(Instant::now);
        }
        self.bus.event(
            EventKind::NodeJoined,
            k,
            k as f64 * self.opts.h,
            format!("a new plant process took over at step {k}, from the checkpoint of step {c}"),
        )?;
        Ok(Phase::Stepping { k })
    }

    /// After a failure, once the controller is reachable: apply the commands it published
    /// for steps `c` and later (the old plant had published their measurements), in step
    /// order while they are consecutive. Returns the step to go on at.
    fn replay_commands(&mut self, c: u64) -> Result<u64, PlantError> {
        let req = protocol::CacheRequest {
            key: Topic::Command.key_suffix(Node::Controller),
            seqs: Vec::new(),
            from_step: Some(c),
        };
        let reply = self
            .bus
            .query_cache(Node::Controller, &req, self.opts.peer_timeout)?;
        let mut commands = std::collections::BTreeMap::new();
        for frame in reply.map(|r| r.frames).unwrap_or_default() {
            if let Ok(env) = protocol::decode_envelope::<Command>(&frame) {
                commands.insert(env.step, env.body);
            }
        }
        let mut k = c;
        let mut sent = self.bus.tally().published;
        while let Some(command) = commands.get(&k) {
            self.hold.fresh(k, *command);
            self.plant
                .advance(command, false)
                .map_err(PlantError::model)?;
            self.published = k + 1;
            k += 1;
        }
        // The old plant published measurement and truth of the replayed steps: their numbers
        // are taken (what else it published since the checkpoint is not known here).
        for count in &mut sent {
            if count.key == Topic::Measurement.suffix() || count.key == Topic::Truth.suffix() {
                count.messages += k - c;
            }
        }
        self.bus.continue_numbering(&sent);
        let t = k as f64 * self.opts.h;
        self.bus.event(
            EventKind::Recovered,
            k,
            t,
            format!(
                "plant restarted from its checkpoint of step {c}; {} commands replayed from the controller's cache; going on at step {k}",
                k - c
            ),
        )?;
        Ok(k)
    }

    /// Command k was lost or missed its deadline: what the hold applies (`plant::hold`: the
    /// newest command while it is at most `hold_steps` old, then the safe command), its
    /// changes reported as `degraded` events.
    fn without_command(&mut self, k: u64, t: f64) -> Result<Command, PlantError> {
        let (command, note) = self.hold.missing(k);
        if let Some(held) = note.began {
            let what = match held {
                Some(j) => format!("holding command {j}"),
                None => "no command yet: safe command".into(),
            };
            self.bus
                .event(EventKind::Degraded, k, t, format!("no command {k}: {what}"))?;
        }
        if note.went_safe {
            self.bus.event(
                EventKind::Degraded,
                k,
                t,
                format!(
                    "no command newer than {} steps: safe command (zero thrust, rudder amidships)",
                    self.hold.hold_steps()
                ),
            )?;
        }
        Ok(command)
    }
}

/// How long a crashing plant waits for the recorder to hold what it published.
const SETTLE_TIMEOUT: Duration = Duration::from_secs(5);

/// Run the plant until the end of the scenario, a stop request or a failure. Returns the end
/// of run it published; a failed run returns its error (the end of run, reason `failed`, was
/// published if it could be).
pub fn run<P: PlantModel>(mut bus: Bus, plant: P, opts: &Options) -> Result<EndOfRun, PlantError> {
    if opts.checkpoint_every > 0 || !opts.restart_at.is_empty() {
        // A plant that may be replaced publishes its receipts with each checkpoint only, so
        // that the checkpoint's tally holds every receipt batch its process published: a
        // successor that goes on from it never reuses a batch's number.
        bus.receipts_at_checkpoints();
    }
    bus.declare_alive()?;
    let mut stepper = Stepper {
        bus,
        opts,
        plant,
        hold: Hold::new(opts.hold_steps),
        peers: Peers::default(),
        misses: 0,
        published: 0,
        start: Instant::now(),
        resumed_at: None,
        sinks: [Node::Recorder, Node::Trace].map(SinkFlow::new),
        recorder_wait: Duration::ZERO,
    };
    let mut phase = match stepper.resume(opts.resume)? {
        0 if opts.resume == Resume::Fresh => Phase::Joining,
        k => Phase::Rejoining { k },
    };
    let (reason, error) = loop {
        phase = match phase {
            Phase::Joining => {
                // A stop request while the nodes join ends the run before step 0.
                let not_stop = |i: Incoming| {
                    !matches!(
                        i,
                        Incoming::Data {
                            data: Data::Stop(_),
                            ..
                        }
                    )
                };
                let joined =
                    stepper
                        .bus
                        .wait_for_mesh(&opts.required, opts.peer_timeout, not_stop)?;
                stepper.start = Instant::now();
                if joined {
                    Phase::Stepping { k: 0 }
                } else {
                    Phase::Ending {
                        reason: EndReason::Stopped,
                        error: None,
                    }
                }
            }
            Phase::Rejoining { k } => stepper.rejoin(k).unwrap_or_else(|e| Phase::Ending {
                reason: EndReason::Failed,
                error: Some(e),
            }),
            Phase::Stepping { k } => stepper.step(k).unwrap_or_else(|e| Phase::Ending {
                reason: EndReason::Failed,
                error: Some(e),
            }),
            // A crash publishes nothing more, but first lets the recorder take what it lacks
            // of this process from its cache (which dies with it).
            Phase::Ending {
                error: Some(e @ PlantError::DebugCrash(_)),
                ..
            } => {
                stepper.bus.settle_with_recorder(SETTLE_TIMEOUT);
                return Err(e);
            }
            Phase::Ending { reason, error } => break (reason, error),
        };
    };
    let end = EndOfRun {
        steps: stepper.published,
        deadline_misses: stepper.misses,
        recorder_wait_ms: stepper.recorder_wait.as_millis() as u64,
        reason,
    };
    let last_step = stepper.published.saturating_sub(1);
    let t_last = last_step as f64 * opts.h;
    let mut bus = stepper.bus;
    let ended = bus.publish(stepper.published, t_last, &end).and_then(|()| {
        bus.finish(stepper.published, t_last, opts.linger)
            .map(|left| bus::warn_sinks_left(Node::Plant, &left))
    });
    match (error, ended) {
        (None, Ok(())) => Ok(end),
        (None, Err(e)) => Err(e.into()),
        (Some(run_error), Ok(())) => Err(run_error),
        // The run's own error comes first; the failed end of run is said after it.
        (Some(run_error), Err(end_error)) => Err(PlantError::AndNoEnd {
            run_error: Box::new(run_error),
            end_error,
        }),
    }
}

/// The nodes a plant waits for: plant, observer and controller, and the sinks named in
/// `--require` (`trace`, `recorder`).
pub fn required_nodes(names: &[String]) -> Result<Vec<Node>, String> {
    let mut required = vec![Node::Plant, Node::Observer, Node::Controller];
    for name in names {
        let node = Node::from_name(name)
            .ok_or_else(|| format!("--require {name}: unknown node (use trace or recorder)"))?;
        if !required.contains(&node) {
            required.push(node);
        }
    }
    Ok(required)
}

#[cfg(test)]
mod tests {
    use super::*;
    use bus::{Arrival, Deliver, Frame, Intercept, MemoryNetwork, Transport, TransportError};
    use protocol::{Current, Event, InitialState, PlantConfig, RunId, VesselParams};
    use std::sync::{mpsc, Arc};
    use std::thread::JoinHandle;

    const H: f64 = 0.05;

    fn plant() -> Plant {
        Plant::new(&PlantConfig {
            vessel: VesselParams::moe2014(),
            current: Current {
                v_x: -1.0,
                v_y: 1.2,
                variation: protocol::CurrentVariation::Constant,
            },
            initial: InitialState::default(),
            h: H,
            substeps: 5,
            sensors: protocol::Sensors::default(),
            disturbance: None,
        })
    }

    fn options(required: &[Node], steps: u64) -> Options {
        Options {
            required: required.to_vec(),
            realtime: None,
            peer_timeout: Duration::from_secs(5),
            step_timeout: Duration::from_millis(400),
            steps,
            h: H,
            linger: Duration::from_secs(1),
            hold_steps: 20,
            outages: Vec::new(),
            tolerated: Vec::new(),
            restarting: Vec::new(),
            reconnect: Duration::ZERO,
            checkpoint_every: 0,
            restart_at: Vec::new(),
            resume: Resume::Fresh,
            crash_at: None,
        }
    }

    /// A controller that answers measurements 0 … last, then leaves (`leave`) or goes silent.
    fn fake_controller(net: &MemoryNetwork, run: &RunId, last: u64, leave: bool) -> JoinHandle<()> {
        let mut bus = Bus::new(Box::new(net.transport()), run.clone(), Node::Controller);
        bus.subscribe(Topic::Measurement).unwrap();
        bus.watch_liveliness().unwrap();
        bus.declare_alive().unwrap();
        std::thread::spawn(move || {
            let until = Instant::now() + Duration::from_secs(5);
            while Instant::now() < until {
                if let Some(Incoming::Data {
                    data: Data::Measurement(m),
                    ..
                }) = bus.recv_timeout(Duration::from_millis(20)).unwrap()
                {
                    if m.step > last {
                        continue;
                    }
                    bus.publish(m.step, m.t, &Command::default()).unwrap();
                    if m.step == last && leave {
                        bus.close();
                        return;
                    }
                }
            }
        })
    }

    /// Every frame published on `pattern` (keep the transport while listening).
    fn spy(net: &MemoryNetwork, pattern: &str) -> (Box<dyn Transport>, mpsc::Receiver<Frame>) {
        let (tx, rx) = mpsc::channel();
        let mut t = net.transport();
        let deliver: Deliver = Arc::new(move |a| {
            if let Arrival::Frame(f) = a {
                let _ = tx.send(f);
            }
        });
        t.subscribe(pattern, deliver).unwrap();
        (Box::new(t), rx)
    }

    /// Every event published on the run.
    fn spy_events(net: &MemoryNetwork, run: &RunId) -> (Box<dyn Transport>, mpsc::Receiver<Frame>) {
        spy(net, &Topic::Event.pattern(run))
    }

    #[test]
    fn a_node_leaving_is_an_event_at_t_k_not_at_k() {
        let net = MemoryNetwork::new();
        let run = RunId::new("left").unwrap();
        let (_spy, events) = spy_events(&net, &run);
        let ctrl = fake_controller(&net, &run, 3, true);
        let mut bus = Bus::new(Box::new(net.transport()), run.clone(), Node::Plant);
        subscribe(&mut bus).unwrap();
        let err = run_plant(bus, &[Node::Plant, Node::Controller]);
        ctrl.join().unwrap();
        assert!(
            matches!(
                err,
                Err(PlantError::NodeLeft {
                    node: Node::Controller,
                    step: 4,
                    ..
                })
            ),
            "{err:?}"
        );
        let left: Vec<(u64, f64, Event)> = events
            .try_iter()
            .filter_map(|f| match Data::decode(Topic::Event, &f.payload).unwrap() {
                Data::Event(e) => Some((e.step, e.t, e.body)),
                _ => None,
            })
            .filter(|(_, _, e)| e.kind == EventKind::NodeLeft)
            .collect();
        assert_eq!(left.len(), 1, "{left:?}");
        let (step, t, ev) = &left[0];
        assert_eq!((*step, ev.detail.as_str()), (4, "controller left"));
        assert!(
            (t - 4.0 * H).abs() < 1e-12,
            "t = {t}, expected k·h = {}",
            4.0 * H
        );
    }

    fn run_plant(bus: Bus, required: &[Node]) -> Result<EndOfRun, PlantError> {
        run(bus, plant(), &options(required, 100))
    }

    /// A transport whose publications on `suffix` fail (an end of run that cannot go out).
    fn fail_on(inner: Box<dyn Transport>, suffix: &'static str) -> Intercept {
        Intercept {
            inner,
            on_put: Box::new(move |frame: Frame| {
                if frame.key.ends_with(suffix) {
                    return Err(TransportError {
                        transport: "test",
                        what: format!("publish on {}", frame.key),
                        reason: "link down".into(),
                    });
                }
                Ok(Some(frame))
            }),
        }
    }

    #[test]
    fn a_failed_end_of_run_does_not_hide_the_runs_own_error() {
        let net = MemoryNetwork::new();
        let run = RunId::new("noend").unwrap();
        let ctrl = fake_controller(&net, &run, 1, false);
        let transport = fail_on(Box::new(net.transport()), "plant/end");
        let mut bus = Bus::new(Box::new(transport), run.clone(), Node::Plant);
        subscribe(&mut bus).unwrap();
        let err = run_plant(bus, &[Node::Plant, Node::Controller]).unwrap_err();
        let text = err.to_string();
        assert!(
            text.starts_with(
                "no command for step 2 within 0.4 s on cosim/noend/controller/command"
            ),
            "{text}"
        );
        assert!(
            text.ends_with("the end of run could not be published either: test: publish on cosim/noend/plant/end: link down"),
            "{text}"
        );
        ctrl.join().unwrap();
    }

    #[test]
    fn a_stop_while_the_nodes_join_ends_the_run_before_step_0() {
        let net = MemoryNetwork::new();
        let run = RunId::new("stop-join").unwrap();
        let mut bus = Bus::new(Box::new(net.transport()), run.clone(), Node::Plant);
        subscribe(&mut bus).unwrap();
        let mut launcher = Bus::new(Box::new(net.transport()), run.clone(), Node::Trace);
        // Without the stop the join would fail after the peer timeout (MissingPeers).
        let plant = std::thread::spawn(move || run_plant(bus, &[Node::Plant, Node::Controller]));
        std::thread::sleep(Duration::from_millis(200));
        launcher.publish(0, 0.0, &protocol::StopRequest {}).unwrap();
        let end = plant.join().unwrap().unwrap();
        assert_eq!((end.steps, end.reason), (0, EndReason::Stopped));
    }

    /// A controller that comes back after its link was lost but never hears the others (its
    /// inbox is not read, so it declares no links): the plant names what is missing.
    #[test]
    fn a_node_back_without_its_links_is_named_with_what_is_missing() {
        let net = MemoryNetwork::new();
        let run_id = RunId::new("noback").unwrap();
        let ctrl = fake_controller(&net, &run_id, 3, true);
        let net2 = net.clone();
        let run2 = run_id.clone();
        let back = std::thread::spawn(move || {
            ctrl.join().unwrap();
            let mut bus = Bus::new(Box::new(net2.transport()), run2, Node::Controller);
            bus.subscribe(Topic::Measurement).unwrap();
            bus.declare_alive().unwrap();
            std::thread::sleep(Duration::from_secs(3));
        });
        let mut bus = Bus::new(Box::new(net.transport()), run_id, Node::Plant);
        subscribe(&mut bus).unwrap();
        let opts = Options {
            peer_timeout: Duration::from_secs(1),
            reconnect: Duration::from_secs(5),
            ..options(&[Node::Plant, Node::Controller], 10_000_000)
        };
        let err = run(bus, plant(), &opts).unwrap_err().to_string();
        back.join().unwrap();
        let (head, tail) = err.split_once(" at step ").unwrap();
        assert_eq!(head, "controller did not rejoin", "{err}");
        assert!(
            tail.ends_with(
                " within 1.0 s (links missing: controller → plant): it came back after its link was lost, but the peers did not all reconnect to each other; check that every host reaches the others' listen endpoints"
            ),
            "{err}"
        );
    }

    #[test]
    fn a_completed_run_ends_with_its_tally() {
        let net = MemoryNetwork::new();
        let run = RunId::new("tally").unwrap();
        let (_spy, rx) = spy(&net, &Topic::Done.pattern(&run));
        let ctrl = fake_controller(&net, &run, 9, false);
        let mut bus = Bus::new(Box::new(net.transport()), run.clone(), Node::Plant);
        subscribe(&mut bus).unwrap();
        let end = super::run(bus, plant(), &options(&[Node::Plant, Node::Controller], 9)).unwrap();
        assert_eq!((end.steps, end.reason), (10, EndReason::Completed));
        let done = rx.recv_timeout(Duration::from_secs(1)).unwrap();
        let Data::Done(d) = Data::decode(Topic::Done, &done.payload).unwrap() else {
            panic!("not a Done")
        };
        let counts: Vec<(String, u64)> = d
            .body
            .published
            .iter()
            .map(|k| (k.key.clone(), k.messages))
            .collect();
        // 10 measurements and truths (k = 0 … 9), one end of run.
        assert_eq!(
            counts,
            vec![
                ("plant/measurement".to_string(), 10),
                ("plant/truth".to_string(), 10),
                ("plant/end".to_string(), 1),
                // The commands it received, in one batch at the end.
                ("receipts/plant".to_string(), 1)
            ]
        );
        ctrl.join().unwrap();
    }

    /// Lockstep flow control: a recorder that says it lacks more than [`RECORDER_LAG_LIMIT`]
    /// of the plant's messages holds the plant at its next check, until it lacks at most half
    /// of that; the plant asks with its own tally (counted independently here: two messages
    /// a step), without making anything due.
    #[test]
    fn a_lagging_recorder_holds_the_lockstep_plant_back() {
        a_lagging_sink_holds_the_lockstep_plant_back(Node::Recorder);
    }

    /// The same for a trace sink (asked on its own key, `cosim/<run>/traced`).
    #[test]
    fn a_lagging_trace_sink_holds_the_lockstep_plant_back() {
        a_lagging_sink_holds_the_lockstep_plant_back(Node::Trace);
    }

    fn a_lagging_sink_holds_the_lockstep_plant_back(sink: Node) {
        use protocol::RecordedWant;
        use std::sync::atomic::{AtomicU64, Ordering};
        use std::sync::Mutex;
        let net = MemoryNetwork::new();
        let run = RunId::new(&format!("flow-{sink}")).unwrap();
        let lag = Arc::new(AtomicU64::new(RECORDER_LAG_LIMIT + 1));
        let asked = Arc::new(Mutex::new(Vec::<(RecordedWant, u64)>::new()));
        let mut rec = Bus::new(Box::new(net.transport()), run.clone(), sink);
        rec.watch_liveliness().unwrap();
        {
            let (lag, asked) = (lag.clone(), asked.clone());
            rec.serve_recorded(move |req| {
                // Measurements and truths (a batch of receipts goes out per 256 commands
                // received: not what this test is about).
                let sum = req
                    .counts
                    .iter()
                    .filter(|c| c.key == "plant/measurement" || c.key == "plant/truth")
                    .map(|c| c.messages)
                    .sum();
                asked.lock().unwrap().push((req.want, sum));
                protocol::RecordedReply {
                    missing: lag.load(Ordering::SeqCst),
                }
            })
            .unwrap();
        }
        rec.declare_alive().unwrap();
        let (_spy, measurements) = spy(&net, &Topic::Measurement.pattern(&run));
        // The step of the next measurement published, if one comes within `wait`.
        let seen = |wait: Duration| -> Option<u64> {
            let f = measurements.recv_timeout(wait).ok()?;
            Some(f.header().map(|h| h.step).unwrap_or(0))
        };
        let last = 2 * RECORDER_CHECK_EVERY + 10;
        let ctrl = fake_controller(&net, &run, last, true);
        let mut bus = Bus::new(Box::new(net.transport()), run.clone(), Node::Plant);
        subscribe(&mut bus).unwrap();
        let opts = options(&[Node::Plant, Node::Controller], last);
        let plant = std::thread::spawn(move || super::run(bus, plant(), &opts));
        // Held before measurement 250: 0 … 249 are out, and nothing more for a while.
        let mut newest = 0;
        while newest + 1 < RECORDER_CHECK_EVERY {
            newest = seen(Duration::from_secs(5)).unwrap();
        }
        assert!(
            seen(Duration::from_millis(300)).is_none(),
            "the plant went on past step {newest} while the recorder lagged"
        );
        {
            let asked = asked.lock().unwrap();
            // Measurement and truth of steps 0 … 249, not due: only counted.
            assert_eq!(
                asked.first(),
                Some(&(RecordedWant::Count, 2 * RECORDER_CHECK_EVERY))
            );
            assert!(
                asked.iter().all(|&(want, _)| want == RecordedWant::Count),
                "{asked:?}"
            );
        }
        // Half the limit is not enough; at most half of it lets the plant go on.
        lag.store(RECORDER_LAG_LIMIT / 2 + 1, Ordering::SeqCst);
        assert!(seen(Duration::from_millis(200)).is_none());
        lag.store(RECORDER_LAG_LIMIT / 2, Ordering::SeqCst);
        assert_eq!(seen(Duration::from_secs(2)), Some(RECORDER_CHECK_EVERY));
        // Below the limit at the next check (step 500): no wait there.
        lag.store(RECORDER_LAG_LIMIT, Ordering::SeqCst);
        while newest < last {
            newest = seen(Duration::from_secs(2)).unwrap();
        }
        rec.close();
        let end = plant.join().unwrap().unwrap();
        assert_eq!((end.steps, end.reason), (last + 1, EndReason::Completed));
        // Held at least the 300 + 200 ms the test waited above, well under the bound.
        assert!(
            (500..5000).contains(&end.recorder_wait_ms),
            "{}",
            end.recorder_wait_ms
        );
        ctrl.join().unwrap();
        let asked = asked.lock().unwrap();
        assert_eq!(
            asked.last(),
            Some(&(RecordedWant::Count, 4 * RECORDER_CHECK_EVERY)),
            "the check at step 500: {asked:?}"
        );
    }

    /// A recorder that never answers the flow-control question (access rules without
    /// `cosim/*/recorded`, an older recorder) is not waited for.
    #[test]
    fn a_recorder_that_never_answers_is_not_waited_for() {
        let net = MemoryNetwork::new();
        let run = RunId::new("flow-mute").unwrap();
        let mut rec = Bus::new(Box::new(net.transport()), run.clone(), Node::Recorder);
        rec.watch_liveliness().unwrap();
        rec.declare_alive().unwrap();
        let last = 3 * RECORDER_CHECK_EVERY;
        let ctrl = fake_controller(&net, &run, last, true);
        let mut bus = Bus::new(Box::new(net.transport()), run.clone(), Node::Plant);
        subscribe(&mut bus).unwrap();
        let opts = options(&[Node::Plant, Node::Controller], last);
        let plant = std::thread::spawn(move || super::run(bus, plant(), &opts));
        ctrl.join().unwrap();
        rec.close();
        let end = plant.join().unwrap().unwrap();
        assert_eq!((end.steps, end.recorder_wait_ms), (last + 1, 0));
    }
}

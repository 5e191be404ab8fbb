//! The controller node as a function over a [`Bus`]: once it holds measurement k and
//! estimate k it publishes command k and guidance k (the step protocol of the `protocol`
//! crate). If it falls behind in real-time mode it jumps to the newest step it has both
//! inputs for. It ends when the plant ends the run and every measurement is answered.

use bus::{Bus, BusError, Follow, Incoming, PlantWatch};
use controller::Controller;
use protocol::{Command, Data, EndOfRun, Estimate, EventKind, Guidance, Measurement, Topic};
use std::collections::BTreeMap;
use std::convert::Infallible;
use std::time::{Duration, Instant};

/// After the end of run, how long the controller waits at most for the inputs of the steps
/// it has not answered yet (an observer that died never sends them).
pub const END_GRACE: Duration = Duration::from_secs(2);

/// How long the controller waits for one message before it checks its timeouts again.
pub const POLL: Duration = Duration::from_millis(100);

/// How the controller runs.
#[derive(Debug, Clone)]
pub struct Options {
    /// Steps, h and timeouts, as every node that follows the plant.
    pub follow: bus::Follow,
    /// Debug: sleep this long before publishing a command, every `debug_delay_every` steps.
    pub debug_delay: Duration,
    pub debug_delay_every: u64,
    /// Nodes the scenario kills or restarts: while the observer is down its estimates count
    /// as lost (the controller runs degraded on the last one).
    pub outages: Vec<scenario::Outage>,
}

/// What computes the controller's commands: our library ([`Controller`]), or a foreign
/// model (an FMU in the `fmu-node` process). The loop calls it in the order of the step
/// protocol; the library's implementation delegates, so the loop over it is the loop as
/// before.
pub trait ControllerModel {
    type Error: std::error::Error + Send + Sync + 'static;
    /// Command and guidance of step `k` from measurement k and estimate k.
    fn step(
        &mut self,
        k: u64,
        m: &Measurement,
        e: &Estimate,
    ) -> Result<(Guidance, Command), Self::Error>;
    /// A restarted controller's first step `k`: take s from the measured position.
    fn reacquire(&mut self, k: u64, m: &Measurement) -> Result<(), Self::Error>;
    /// Steps skipped to catch up in real time: advance s over them.
    fn coast(&mut self, steps: u64) -> Result<(), Self::Error>;
    /// The path variable s, m, if the model tells it (for the rejoin event's text).
    fn s(&self) -> Option<f64>;
}

impl ControllerModel for Controller {
    type Error = Infallible;
    #[inline]
    fn step(
        &mut self,
        _k: u64,
        m: &Measurement,
        e: &Estimate,
    ) -> Result<(Guidance, Command), Infallible> {
        Ok(Controller::step(self, m, e))
    }
    #[inline]
    fn reacquire(&mut self, _k: u64, m: &Measurement) -> Result<(), Infallible> {
        Controller::reacquire(self, m);
        Ok(())
    }
    #[inline]
    fn coast(&mut self, steps: u64) -> Result<(), Infallible> {
        Controller::coast(self, steps);
        Ok(())
    }
    fn s(&self) -> Option<f64> {
        Some(Controller::s(self))
    }
}

/// Why the controller's run failed.
#[derive(Debug, thiserror::Error)]
pub enum ControllerError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("debug crash at step {0} (--debug-crash-at-step)")]
    DebugCrash(u64),
    #[error("the controller model: {0}")]
    Model(Box<dyn std::error::Error + Send + Sync>),
    #[error("no input for {secs:.1} s (waiting for measurement and estimate of step {step} on {measurement_key} and {estimate_key}): are the plant and observer running with run id `{run}`?")]
    NoInput {
        secs: f64,
        step: u64,
        measurement_key: String,
        estimate_key: String,
        run: String,
    },
}

/// Subscribe to measurements, estimates, the end of run and liveliness; declare the command
/// and guidance publishers.
pub fn subscribe(bus: &mut Bus) -> Result<(), BusError> {
    bus.subscribe(Topic::Measurement)?;
    bus.subscribe(Topic::Estimate)?;
    bus.subscribe(Topic::End)?;
    bus.watch_liveliness()?;
    bus.advertise(Topic::Command)?;
    bus.advertise(Topic::Guidance)
}

/// One input of a step: the message, or the fault layer's notice that it will not come.
#[derive(Debug, Clone, Copy)]
enum Slot<T> {
    Got(T),
    Lost,
}

/// Inputs held until a step has both.
#[derive(Default)]
struct Inputs {
    measurements: BTreeMap<u64, Slot<(f64, Measurement)>>,
    estimates: BTreeMap<u64, Slot<Estimate>>,
    /// The next step to answer.
    next: u64,
    end: Option<EndOfRun>,
}

impl Inputs {
    fn take(&mut self, data: Data, last_step: u64) {
        match data {
            Data::Measurement(e) if (self.next..=last_step).contains(&e.step) => {
                // A lost notice stands: whether a late copy came before the step was
                // answered depends on timing, and lockstep must not.
                self.measurements
                    .entry(e.step)
                    .or_insert(Slot::Got((e.t, e.body)));
            }
            Data::Estimate(e) if (self.next..=last_step).contains(&e.step) => {
                // A lost notice stands (a killed observer's late estimate is not used).
                self.estimates.entry(e.step).or_insert(Slot::Got(e.body));
            }
            Data::End(e) => self.end = Some(e.body),
            _ => {}
        }
    }

    /// The fault layer says input `topic` of step k will not come (a message that did come
    /// first is kept).
    fn lost(&mut self, topic: Topic, k: u64, last_step: u64) {
        if !(self.next..=last_step).contains(&k) {
            return;
        }
        match topic {
            Topic::Measurement => {
                self.measurements.entry(k).or_insert(Slot::Lost);
            }
            Topic::Estimate => {
                self.estimates.entry(k).or_insert(Slot::Lost);
            }
            _ => {}
        }
    }

    /// The newest step with both inputs settled (come or lost).
    fn ready(&self) -> Option<u64> {
        self.measurements
            .keys()
            .rev()
            .find(|k| self.estimates.contains_key(k))
            .copied()
    }

    /// Forget everything before step `next`.
    fn advance(&mut self, next: u64) {
        self.next = next;
        self.measurements = self.measurements.split_off(&next);
        self.estimates = self.estimates.split_off(&next);
    }
}

/// What the controller last had of each input, and whether it runs on held inputs.
///
/// Without a fresh estimate it keeps the last one (V̂ changes slowly: the current is
/// constant, Assumption 5). Without a fresh measurement it **holds** the last one (it does
/// not predict: the plant and the observer, not the controller, carry a model of the
/// motion); a quantity that is not available (NaN, a sensor dropout) is held alone.
#[derive(Default)]
struct Held {
    measurement: Option<Measurement>,
    estimate: Option<Estimate>,
    degraded_since: Option<u64>,
    /// A restarted controller: with no estimate yet it takes V̂ = 0 at the measured position.
    rejoined: bool,
}

impl Held {
    /// The inputs of step k, held where missing; `None` if there is nothing to hold yet.
    fn resolve(
        &mut self,
        m: Slot<(f64, Measurement)>,
        e: Slot<Estimate>,
    ) -> Option<(Measurement, Estimate, Vec<&'static str>)> {
        let mut stale = Vec::new();
        let m = match (m, self.measurement) {
            (Slot::Got((_, mut m)), last) => {
                let fields = [
                    ("x", &mut m.x),
                    ("y", &mut m.y),
                    ("psi", &mut m.psi),
                    ("u_r", &mut m.u_r),
                    ("v_r", &mut m.v_r),
                    ("r", &mut m.r),
                ];
                let old = last.map(|l| [l.x, l.y, l.psi, l.u_r, l.v_r, l.r]);
                // No position fix with a fresh estimate: the controller library takes the
                // observer's position (as in-process), nothing is held.
                let fresh_estimate = matches!(e, Slot::Got(_));
                for (i, (name, v)) in fields.into_iter().enumerate() {
                    let from_estimate = matches!(name, "x" | "y") && fresh_estimate;
                    if !v.is_finite() && !from_estimate {
                        *v = old?[i];
                        stale.push(name);
                    }
                }
                m
            }
            (Slot::Lost, Some(last)) => {
                stale.push("measurement");
                last
            }
            (Slot::Lost, None) => return None,
        };
        let e = match (e, self.estimate) {
            (Slot::Got(e), _) => e,
            (Slot::Lost, Some(last)) => {
                stale.push("estimate");
                last
            }
            (Slot::Lost, None) if self.rejoined => Estimate {
                x_hat: m.x,
                y_hat: m.y,
                ..Estimate::default()
            },
            (Slot::Lost, None) => return None,
        };
        self.measurement = Some(m);
        self.estimate = Some(e);
        // With an input held, x − x̂ compares values of different steps: drop the observer's
        // correction K1 (x − x̂) from the ground-velocity estimate (x̂ := x), keep V̂. Without a
        // position fix the library takes x̂ as the position, so the correction is zero already
        // (and x̂ must stay the position, not become NaN).
        let no_fix = !(m.x.is_finite() && m.y.is_finite());
        let e = if stale.is_empty() || no_fix {
            e
        } else {
            Estimate {
                x_hat: m.x,
                y_hat: m.y,
                ..e
            }
        };
        Some((m, e, stale))
    }
}

/// Where a controller process stands with its rejoin: a restarted one joins at a step and
/// re-acquires s there from the measured position.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Rejoin {
    /// The run's first controller process: nothing to rejoin.
    Original,
    /// Restarted after a failure: it joins at the first measurement it sees.
    AtFirstSeen,
    /// It joins at step `at` (the scenario's, or the first it saw) and re-acquires s at the
    /// first step from there with a position.
    Due { at: u64 },
    /// s re-acquired; it joined at step `at`.
    Done { at: u64 },
}

impl Rejoin {
    fn new(f: &Follow) -> Rejoin {
        if f.start_step > 0 {
            Rejoin::Due { at: f.start_step }
        } else if f.rejoin {
            Rejoin::AtFirstSeen
        } else {
            Rejoin::Original
        }
    }

    /// The step it joins at, once known.
    fn at(self) -> Option<u64> {
        match self {
            Rejoin::Due { at } | Rejoin::Done { at } => Some(at),
            Rejoin::Original | Rejoin::AtFirstSeen => None,
        }
    }

    /// Is s to be re-acquired at step k?
    fn due(self, k: u64) -> bool {
        matches!(self, Rejoin::Due { at } if at <= k)
    }

    /// s re-acquired.
    fn done(self) -> Rejoin {
        match self {
            Rejoin::Due { at } => Rejoin::Done { at },
            other => other,
        }
    }
}

impl ControllerError {
    fn model(e: impl std::error::Error + Send + Sync + 'static) -> ControllerError {
        ControllerError::Model(Box::new(e))
    }
}

/// Where the run stands, as the controller sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// Before the plant's end of run: the plant's liveliness and the step deadline are
    /// watched.
    Running,
    /// The plant ended the run: the controller answers the measurements it still holds and
    /// waits at most [`END_GRACE`] (from `since`, the first time it had nothing to answer)
    /// for the inputs of the others.
    Ending { since: Option<Instant> },
}

/// The observer, as the controller counts on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Observer {
    /// Its estimates are waited for.
    Present,
    /// It died and the scenario lets the run go on, or this controller was restarted in real
    /// time: estimates count as lost (the controller runs on the last one) until one comes
    /// that is newer than every step already settled without it.
    Gone,
}

/// What to do with a step whose inputs are settled.
enum Answer {
    /// Compute and publish its command.
    Step,
    /// It was answered (with the safe command) or skipped: go on to the next input.
    Done,
}

/// The controller process's loop: its state between two receives, and one method per
/// thing that happens (an input, a liveliness change, a loss notice, a step to answer, the
/// end of run).
struct Loop<'o, C> {
    bus: Bus,
    controller: C,
    opts: &'o Options,
    phase: Phase,
    observer: Observer,
    rejoin: Rejoin,
    inputs: Inputs,
    held: Held,
    /// When waiting for the next step's inputs fails the run (before the end of run).
    deadline: Instant,
    plant: PlantWatch,
    /// The numberings of observer processes the scenario killed ([`scenario::Outage`]).
    dead_observers: std::collections::BTreeSet<u64>,
}

impl<'o, C: ControllerModel> Loop<'o, C> {
    fn new(bus: Bus, controller: C, opts: &'o Options) -> Loop<'o, C> {
        // A restarted controller joins at its start step: nothing before it is its own, and
        // estimate k of that step was published before it was there (it starts from a zero
        // current estimate at the measured position, and re-acquires s from the
        // measurement).
        let rejoin = Rejoin::new(&opts.follow);
        let rejoined = rejoin != Rejoin::Original;
        // A controller restarted in real time starts with the observer gone: the observer
        // may publish a few estimates before it knows the new process's subscription, and a
        // step must never wait for an estimate that was routed nowhere. In lockstep the
        // plant publishes the rejoin step's measurement only once the observer has seen the
        // new process (and so its subscriptions, declared before its liveliness), so every
        // later estimate is routed to it: waiting for it is deterministic, while taking
        // "measurement first" as "estimate lost" would depend on which of the two came
        // first.
        let observer = if rejoined && !opts.follow.lockstep {
            Observer::Gone
        } else {
            Observer::Present
        };
        Loop {
            bus,
            controller,
            opts,
            phase: Phase::Running,
            observer,
            rejoin,
            inputs: Inputs {
                next: opts.follow.start_step,
                ..Inputs::default()
            },
            held: Held {
                rejoined,
                ..Held::default()
            },
            deadline: Instant::now() + opts.follow.start_timeout,
            plant: PlantWatch::new(opts.follow.reconnect),
            dead_observers: std::collections::BTreeSet::new(),
        }
    }

    /// Until the end of run: the plant must be there (or back within its grace) and the
    /// next step's inputs must come within the step timeout.
    fn watch(&mut self) -> Result<(), ControllerError> {
        if self.phase != Phase::Running {
            return Ok(());
        }
        self.plant.check(self.inputs.next)?;
        if Instant::now() > self.deadline {
            let run = self.bus.run_id().clone();
            return Err(ControllerError::NoInput {
                secs: self.opts.follow.step_timeout.as_secs_f64(),
                step: self.inputs.next,
                measurement_key: Topic::Measurement.pattern(&run),
                estimate_key: Topic::Estimate.pattern(&run),
                run: run.to_string(),
            });
        }
        Ok(())
    }

    /// Take one item (waiting at most [`POLL`]), then everything already queued.
    fn receive(&mut self) -> Result<(), ControllerError> {
        let first = self.bus.recv_timeout(POLL)?;
        for item in first.into_iter().chain(self.bus.drain()?) {
            match item {
                Incoming::Node { node, alive } => self.on_node(node, alive),
                Incoming::Data { data, .. } => self.on_data(data),
                Incoming::Lost { topic, step, .. } => self.on_lost(topic, step),
                Incoming::Token { .. } => {}
            }
        }
        Ok(())
    }

    fn on_node(&mut self, node: protocol::Node, alive: bool) {
        if node == protocol::Node::Observer && !alive && self.opts.follow.tolerate_observer_loss {
            self.observer = Observer::Gone;
            // Measurements already in wait for estimates that will not come.
            let waiting: Vec<u64> = self.inputs.measurements.keys().copied().collect();
            for k in waiting {
                self.inputs.lost(Topic::Estimate, k, self.opts.follow.steps);
            }
        }
        self.plant.note(node, alive)
    }

    /// From the step the scenario kills the observer on, its estimates are lost whether or
    /// not it is dead yet (what it still sends is not used).
    fn observer_out(&self, k: u64) -> bool {
        scenario::Outage::any(&self.opts.outages, protocol::Node::Observer, k)
    }

    /// No estimate of step k is used: the observer is killed there, or this process
    /// rejoins at k (the estimate of its join step was published before it was there).
    fn killed(&self, k: u64) -> bool {
        self.observer_out(k) || self.rejoin.at() == Some(k)
    }

    fn on_data(&mut self, data: Data) {
        let steps = self.opts.follow.steps;
        if let Data::Measurement(m) = &data {
            if self.rejoin == Rejoin::AtFirstSeen {
                self.rejoin = Rejoin::Due { at: m.step };
                self.inputs.advance(m.step);
            }
            if self.observer == Observer::Gone {
                self.inputs.lost(Topic::Estimate, m.step, steps);
            }
        }
        if let Data::Estimate(e) = &data {
            // Back: from the step after the newest one already settled without it.
            if self.observer == Observer::Gone && self.inputs.estimates.keys().all(|&k| k < e.step)
            {
                self.observer = Observer::Present;
            }
        }
        match &data {
            Data::Estimate(e) if self.killed(e.step) => {
                // An observer process the scenario killed is dead from here on, whatever it
                // still sends.
                if self.observer_out(e.step) {
                    self.dead_observers.insert(e.sender);
                }
                self.inputs.lost(Topic::Estimate, e.step, steps);
                return;
            }
            // A killed observer that lived on through the outage also computed the estimate
            // of the step its successor rejoins at (from the measurement before it), and it
            // arrives first: whether it was sent depends on when the kill landed, so it is
            // never used.
            Data::Estimate(e) if self.dead_observers.contains(&e.sender) => return,
            Data::Measurement(m) if self.killed(m.step) => {
                self.inputs.lost(Topic::Estimate, m.step, steps);
            }
            _ => {}
        }
        if let Data::End(_) = &data {
            if self.phase == Phase::Running {
                self.phase = Phase::Ending { since: None };
            }
        }
        self.inputs.take(data, steps)
    }

    fn on_lost(&mut self, topic: Topic, step: u64) {
        let steps = self.opts.follow.steps;
        // A lost measurement of a step whose estimate will not come either (the observer is
        // dead or killed there): that estimate is settled as lost too, as a measurement that
        // came would settle it.
        let no_estimate = self.observer == Observer::Gone
            || self.observer_out(step)
            || self.rejoin.at() == Some(step);
        if topic == Topic::Measurement && no_estimate {
            self.inputs.lost(Topic::Estimate, step, steps);
        }
        self.inputs.lost(topic, step, steps)
    }

    /// Nothing to answer: after the end of run, the run is over once every measurement the
    /// plant sent is answered, or [`END_GRACE`] after the controller first had nothing to
    /// answer. The estimate for the last one may still be on its way (the observer is not on
    /// the critical path), so the end of run alone is not enough.
    fn over(&mut self) -> Option<EndOfRun> {
        let Phase::Ending { since } = &mut self.phase else {
            return None;
        };
        let end = self.inputs.end.as_ref()?;
        let since = *since.get_or_insert_with(Instant::now);
        (self.inputs.next >= end.steps || since.elapsed() > END_GRACE).then(|| end.clone())
    }

    /// A restarted controller at step k, where s is to be re-acquired: from the measured
    /// position, or the observer's where the measurement has none (a dropout). With no
    /// position at all it answers with the safe command.
    fn reacquire(&mut self, k: u64, t_k: f64) -> Result<Answer, ControllerError> {
        let fix = match (self.inputs.measurements[&k], self.inputs.estimates[&k]) {
            (Slot::Got((_, mut m)), e) => {
                if let Slot::Got(e) = e {
                    if !m.x.is_finite() || !m.y.is_finite() {
                        (m.x, m.y) = (e.x_hat, e.y_hat);
                    }
                }
                (m.x.is_finite() && m.y.is_finite()).then_some(m)
            }
            (Slot::Lost, _) => None,
        };
        let Some(m) = fix else {
            // Nothing to steer by yet. The plant waits for a command every step: the safe
            // one (zero thrust, rudder amidships) until there is a position.
            self.bus.publish(k, t_k, &protocol::Command::default())?;
            self.bus.event(
                EventKind::Degraded,
                k,
                t_k,
                format!(
                    "restarted controller has no position at step {k} to rejoin with: safe command"
                ),
            )?;
            self.inputs.advance(k.saturating_add(1));
            self.deadline = Instant::now() + self.opts.follow.step_timeout;
            return Ok(Answer::Done);
        };
        self.controller
            .reacquire(k, &m)
            .map_err(ControllerError::model)?;
        self.rejoin = self.rejoin.done();
        let said = match self.controller.s() {
            Some(s) => format!(
                "restarted controller rejoined at step {k}: s = {s:.3} m from the measured position"
            ),
            None => format!("restarted controller rejoined at step {k}"),
        };
        self.bus.event(EventKind::Recovered, k, t_k, said)?;
        Ok(Answer::Step)
    }

    /// Say when the controller starts running on held inputs, and when it has fresh ones
    /// again.
    fn note_degraded(&mut self, k: u64, t_k: f64, stale: &[&str]) -> Result<(), BusError> {
        match (stale.is_empty(), self.held.degraded_since) {
            (false, None) => {
                self.held.degraded_since = Some(k);
                self.bus.event(
                    EventKind::Degraded,
                    k,
                    t_k,
                    format!("step {k}: holding the last {}", stale.join(", ")),
                )
            }
            (true, Some(since)) => {
                self.held.degraded_since = None;
                self.bus.event(
                    EventKind::Recovered,
                    k,
                    t_k,
                    format!(
                        "fresh inputs at step {k}, after {} degraded steps",
                        k - since
                    ),
                )
            }
            _ => Ok(()),
        }
    }

    /// Answer step k, the newest with both inputs settled: re-acquire s or coast over the
    /// steps skipped, then compute and publish command k and guidance k.
    fn answer(&mut self, k: u64) -> Result<(), ControllerError> {
        if self.opts.follow.crash_at == Some(k) {
            return Err(ControllerError::DebugCrash(k));
        }
        let h = self.opts.follow.h;
        let t_k = k as f64 * h;
        if self.rejoin.due(k) {
            if let Answer::Done = self.reacquire(k, t_k)? {
                return Ok(());
            }
        } else if k > self.inputs.next {
            self.controller
                .coast(k - self.inputs.next)
                .map_err(ControllerError::model)?;
            self.bus.event(
                EventKind::StaleMessage,
                k,
                t_k,
                format!(
                    "controller skipped steps {}..{k} to catch up",
                    self.inputs.next
                ),
            )?;
        }
        let (m_slot, e_slot) = (self.inputs.measurements[&k], self.inputs.estimates[&k]);
        let t = match m_slot {
            Slot::Got((t, _)) => t,
            Slot::Lost => t_k,
        };
        let Some((m, e, stale)) = self.held.resolve(m_slot, e_slot) else {
            // Nothing to hold yet (a fault window cannot start at step 0; a restarted
            // controller got a position above): wait for input.
            self.inputs.advance(k.saturating_add(1));
            return Ok(());
        };
        self.note_degraded(k, t_k, &stale)?;
        let (guidance, command) = self
            .controller
            .step(k, &m, &e)
            .map_err(ControllerError::model)?;
        let opts = self.opts;
        if !opts.debug_delay.is_zero() && k.is_multiple_of(opts.debug_delay_every.max(1)) {
            bus::coop::pause(opts.debug_delay);
        }
        // Command first: the plant waits for it.
        self.bus.publish(k, t, &command)?;
        self.bus.publish(k, t, &guidance)?;
        self.inputs.advance(k.saturating_add(1));
        self.deadline = Instant::now() + opts.follow.step_timeout;
        Ok(())
    }

    /// Leave the run: the last step answered, the sinks told.
    fn finish(self) -> Result<(), ControllerError> {
        let last = self.inputs.next.saturating_sub(1);
        let left = self.bus.finish(
            last,
            last as f64 * self.opts.follow.h,
            self.opts.follow.linger,
        )?;
        bus::warn_sinks_left(protocol::Node::Controller, &left);
        Ok(())
    }
}

/// Run the controller until the plant's end of run; returns it.
pub fn run<C: ControllerModel>(
    mut bus: Bus,
    controller: C,
    opts: &Options,
) -> Result<EndOfRun, ControllerError> {
    bus.declare_alive()?;
    let mut node = Loop::new(bus, controller, opts);
    let end = loop {
        node.watch()?;
        node.receive()?;
        match node.inputs.ready() {
            Some(k) => node.answer(k)?,
            None => {
                if let Some(end) = node.over() {
                    break end;
                }
            }
        }
    };
    node.finish()?;
    Ok(end)
}

#[cfg(test)]
mod tests {
    use super::*;

    use bus::MemoryNetwork;
    use protocol::{
        Command, ControllerConfig, EndReason, Guidance, Node, PathSpec, RunId, VesselParams,
    };

    fn config() -> ControllerConfig {
        ControllerConfig {
            vessel: VesselParams::moe2014(),
            path: PathSpec::Line {
                psi_f: 0.0,
                origin_x: 0.0,
                origin_y: 0.0,
            },
            u_rd: 5.0,
            delta: 50.0,
            k_ur: 0.1,
            k_psi: 0.04,
            k_r: 0.1,
            h: 0.05,
            s0: 0.0,
            k_x1: 4.0,
            k_y1: 4.0,
            v_max: 4.0,
            law: protocol::GuidanceLaw::Moe2014,
            velocity_gain: 1.0,
        }
    }

    /// A measurement lost right after a step without a position fix: the held measurement has
    /// no position, so the controller gets the fresh estimate's x̂ as its position — never NaN.
    #[test]
    fn a_lost_measurement_after_a_step_without_a_fix_keeps_a_position() {
        let mut held = Held::default();
        let no_fix = Measurement {
            x: f64::NAN,
            y: f64::NAN,
            psi: 0.3,
            u_r: 5.0,
            ..Measurement::default()
        };
        let e = Estimate {
            x_hat: 10.0,
            y_hat: 20.0,
            ..Estimate::default()
        };
        let (m, e1, stale) = held
            .resolve(Slot::Got((0.0, no_fix)), Slot::Got(e))
            .unwrap();
        assert!(stale.is_empty() && m.x.is_nan() && e1.x_hat == 10.0);
        let e2 = Estimate {
            x_hat: 11.0,
            y_hat: 21.0,
            ..e
        };
        let (m, e2, stale) = held.resolve(Slot::Lost, Slot::Got(e2)).unwrap();
        assert_eq!(stale, vec!["measurement"]);
        assert!(m.x.is_nan(), "the held measurement has no fix");
        assert_eq!(
            (e2.x_hat, e2.y_hat),
            (11.0, 21.0),
            "the position the library takes"
        );
    }
    #[test]
    fn a_restarted_controller_rejoins_once_at_its_step() {
        let follow = |start_step, rejoin| bus::Follow {
            steps: 12_000,
            h: 0.05,
            start_timeout: Duration::from_secs(5),
            step_timeout: Duration::from_secs(5),
            linger: Duration::from_secs(1),
            start_step,
            rejoin,
            lockstep: true,
            crash_at: None,
            tolerate_observer_loss: false,
            reconnect: Duration::ZERO,
        };
        assert_eq!(Rejoin::new(&follow(0, false)), Rejoin::Original);
        assert!(!Rejoin::Original.due(0) && Rejoin::Original.at().is_none());
        // Planned: due from its step on, until s is re-acquired.
        let r = Rejoin::new(&follow(6000, false));
        assert_eq!(
            (r.at(), r.due(5999), r.due(6000), r.due(6001)),
            (Some(6000), false, true, true)
        );
        let r = r.done();
        assert_eq!(
            (r, r.due(6001), r.at()),
            (Rejoin::Done { at: 6000 }, false, Some(6000))
        );
        // After a failure: at the first measurement seen (set by the loop).
        let r = Rejoin::new(&follow(0, true));
        assert_eq!(
            (r, r.at(), r.due(u64::MAX)),
            (Rejoin::AtFirstSeen, None, false)
        );
        assert_eq!(
            r.done(),
            Rejoin::AtFirstSeen,
            "nothing re-acquired before its step"
        );
    }

    #[test]
    fn commands_answer_each_step_once_both_inputs_are_in() {
        let net = MemoryNetwork::new();
        let run = RunId::new("ctl").unwrap();
        let mut plant = Bus::new(Box::new(net.transport()), run.clone(), Node::Plant);
        plant.subscribe(Topic::Command).unwrap();
        plant.subscribe(Topic::Guidance).unwrap();
        let mut bus = Bus::new(Box::new(net.transport()), run.clone(), Node::Controller);
        subscribe(&mut bus).unwrap();
        let opts = Options {
            follow: bus::Follow {
                steps: 3,
                h: 0.05,
                start_timeout: Duration::from_secs(5),
                step_timeout: Duration::from_secs(5),
                linger: Duration::from_secs(1),
                start_step: 0,
                rejoin: false,
                lockstep: true,
                crash_at: None,
                tolerate_observer_loss: false,
                reconnect: Duration::ZERO,
            },
            debug_delay: Duration::ZERO,
            debug_delay_every: 1,
            outages: Vec::new(),
        };
        let controller = Controller::new(&config()).unwrap();
        let node = std::thread::spawn(move || super::run(bus, controller, &opts));
        let mut observer = Bus::new(Box::new(net.transport()), run.clone(), Node::Observer);
        let inputs: Vec<(Measurement, Estimate)> = (0..4)
            .map(|k| {
                (
                    Measurement {
                        x: 5.0 * k as f64,
                        y: 30.0 - k as f64,
                        psi: 0.1,
                        u_r: 4.0,
                        ..Measurement::default()
                    },
                    Estimate {
                        vx_hat: -0.5,
                        vy_hat: 0.6,
                        ..Estimate::default()
                    },
                )
            })
            .collect();
        let end = EndOfRun {
            steps: 4,
            deadline_misses: 0,
            recorder_wait_ms: 0,
            reason: EndReason::Completed,
        };
        // Estimate first for step 0, measurement first for the others: order does not
        // matter. The last estimate comes after the end of run (the observer is off the
        // critical path): the last step is answered all the same.
        for (k, (m, e)) in inputs.iter().enumerate() {
            let (k, t) = (k as u64, k as f64 * 0.05);
            if k == 0 {
                observer.publish(k, t, e).unwrap();
                plant.publish(k, t, m).unwrap();
            } else if k == 3 {
                plant.publish(k, t, m).unwrap();
                plant.publish(4, 0.15, &end).unwrap();
                std::thread::sleep(Duration::from_millis(150));
                observer.publish(k, t, e).unwrap();
            } else {
                plant.publish(k, t, m).unwrap();
                observer.publish(k, t, e).unwrap();
            }
            std::thread::sleep(Duration::from_millis(30));
        }
        assert_eq!(node.join().unwrap().unwrap(), end);
        let mut reference = Controller::new(&config()).unwrap();
        let expected: Vec<(u64, Guidance, Command)> = inputs
            .iter()
            .enumerate()
            .map(|(k, (m, e))| {
                let (g, c) = reference.step(m, e);
                (k as u64, g, c)
            })
            .collect();
        let (mut commands, mut guidance) = (BTreeMap::new(), BTreeMap::new());
        for item in plant.drain().unwrap() {
            match item {
                Incoming::Data {
                    data: Data::Command(c),
                    ..
                } => assert!(
                    commands.insert(c.step, c.body).is_none(),
                    "two commands {}",
                    c.step
                ),
                Incoming::Data {
                    data: Data::Guidance(g),
                    ..
                } => {
                    guidance.insert(g.step, g.body);
                }
                _ => {}
            }
        }
        let got: Vec<(u64, Guidance, Command)> = commands
            .iter()
            .map(|(k, c)| (*k, guidance[k], *c))
            .collect();
        assert_eq!(got, expected);
    }
}

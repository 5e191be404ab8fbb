//! The fault layer: a [`Transport`] wrapper that injects the scenario's link and value faults
//! into the frames a node receives.
//!
//! It sits between the network and the node's decoder, on the receiving side of every link:
//! the sender's bytes go out untouched (the recorder logs what was sent), and each receiver's
//! layer decides what that receiver gets. A decision depends only on the plan's seed, the
//! fault, the link (topic, sender, receiver) and the message's step, never on when the
//! message arrived, so a lockstep run with faults is as repeatable as one without.
//!
//! For every fault it applies the layer hands the node an [`Arrival::Fault`] notice (the bus
//! publishes it as a `fault` event), and for every message of step k the receiver will not
//! get in time (dropped, partitioned, held back by a delay or a reorder, corrupted) an
//! [`Arrival::Lost`] notice: in lockstep the receiver then goes on at once, deterministically
//! (the plant holds its command, the observer predicts), instead of waiting for a step
//! timeout. A delay in milliseconds (real-time runs) gives no notice: the message comes late.
//!
//! Without a plan, or with a plan without faults for this node, a frame costs one atomic load.

use crate::transport::{Arrival, Deliver, Frame, Responder, Transport, TransportError};
use bytes::Bytes;
use protocol::{decode_envelope, Envelope, Measurement, Node, RunId, Topic};
use protocol::{header_len, CHECKSUM_LEN};
use scenario::{CorruptMode, Fault, FaultKind, FaultPlan};
use std::collections::{BTreeMap, BinaryHeap};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex, OnceLock, RwLock};
use std::time::{Duration, Instant};

use vessel::random::mix;
/// Deterministic uniform number in [0, 1) from the identity of a decision.
pub use vessel::random::unit;

/// Salts that keep the decisions of one message independent of each other.
mod salt {
    pub const FATE: u64 = 1;
    pub const CHAIN: u64 = 2;
    pub const LOSS: u64 = 3;
    pub const BYTES: u64 = 4;
    pub const JITTER: u64 = 5;
    pub const SIGN: u64 = 6;
}

fn topic_id(t: Topic) -> u64 {
    Topic::ALL
        .iter()
        .position(|&x| x == t)
        .unwrap_or(usize::MAX) as u64
}

fn node_id(n: Node) -> u64 {
    Node::ALL.iter().position(|&x| x == n).unwrap_or(usize::MAX) as u64
}

/// A link as the layer keys its state: topic and sender (the receiver is this node).
type Link = (Topic, Node);

#[derive(Default)]
struct State {
    /// Gilbert–Elliott chains per (fault, link): last step advanced to, in the bad state.
    chains: BTreeMap<(usize, Link), (u64, bool)>,
    /// Frames held by a delay in steps: (release step, frame) per link.
    delayed: BTreeMap<Link, Vec<(u64, Frame)>>,
    /// A frame held by a reorder, delivered after the link's next frame.
    reordered: BTreeMap<Link, Frame>,
    /// The last frame passed unfaulted per link (what a freeze repeats).
    last_good: BTreeMap<Link, Bytes>,
    /// Value of a stuck quantity per fault.
    stuck: BTreeMap<usize, f64>,
}

struct Shared {
    run: RunId,
    node: Node,
    /// This receiver's faults (set once, after the scenario is known).
    plan: OnceLock<Plan>,
    state: Mutex<State>,
    applied: AtomicU64,
    timer: OnceLock<mpsc::Sender<Timed>>,
    /// Sealed ([`FaultHandle::seal`]): frames pass unfaulted. Read-held while a frame is
    /// faulted and its notices handed over, so that once sealed no notice is under way.
    sealed: RwLock<bool>,
}

struct Plan {
    seed: u64,
    faults: Vec<Fault>,
    /// Some fault freezes a link: keep the last good frame of each.
    freezes: bool,
}

/// What the node gets for one frame, in order.
#[derive(Default)]
struct Outcome {
    out: Vec<Out>,
}

enum Out {
    Now(Arrival),
    Later(Duration, Frame),
}

impl Outcome {
    fn now(&mut self, a: Arrival) {
        self.out.push(Out::Now(a));
    }
}

/// What one fault does to a frame; the words go into its fault notice.
enum Effect {
    /// Not taken (a draw that missed, a freeze with nothing to repeat).
    Pass,
    /// The frame will not come in time (dropped, cut off, held back): no later fault looks
    /// at it.
    Lost(String),
    /// Delivered as these bytes, which do not decode: lost too.
    Corrupted(Vec<u8>, String),
    /// Delivered after this long (a delay in milliseconds gives no loss notice).
    Later(Duration, String),
    /// Its bytes were changed in place (a freeze, a value fault): not a good frame to repeat.
    Changed(String),
    /// Delivered `n` more times.
    Copies(u32, String),
}

impl Shared {
    fn words(&self, f: &Fault, link: Link, step: u64, salt: u64) -> [u64; 7] {
        let seed = self.plan.get().map(|p| p.seed).unwrap_or(0);
        [
            seed,
            f.index as u64,
            topic_id(link.0),
            node_id(link.1),
            node_id(self.node),
            step,
            salt,
        ]
    }

    fn u(&self, f: &Fault, link: Link, step: u64, salt: u64) -> f64 {
        unit(&self.words(f, link, step, salt))
    }

    fn notice(&self, o: &mut Outcome, f: &Fault, link: Link, step: u64, detail: String) {
        self.applied.fetch_add(1, Ordering::Relaxed);
        o.now(Arrival::Fault {
            step,
            note: protocol::FaultNote {
                index: f.index as u32,
                kind: f.kind.name().to_string(),
                topic: Some(link.0),
                from: Some(link.1),
                to: self.node,
            },
            detail: format!("{}: {detail}", f.label()),
        });
    }

    fn lost(&self, o: &mut Outcome, link: Link, step: u64) {
        o.now(Arrival::Lost {
            topic: link.0,
            from: link.1,
            step,
        });
    }

    /// Decide what happens to a frame on `link` of step `step`.
    fn apply(&self, plan: &Plan, frame: Frame, link: Link, step: u64) -> Outcome {
        let mut o = Outcome::default();
        let mut st = match self.state.lock() {
            Ok(s) => s,
            Err(p) => p.into_inner(),
        };
        // Frames a delay held until this step come first: they were sent earlier.
        if let Some(held) = st.delayed.get_mut(&link) {
            let (due, keep): (Vec<_>, Vec<_>) = held.drain(..).partition(|(at, _)| *at <= step);
            *held = keep;
            o.out
                .extend(due.into_iter().map(|(_, f)| Out::Now(Arrival::Frame(f))));
        }
        let reordered = st.reordered.remove(&link);
        let mut frame = frame;
        let mut faulted = false;
        let mut copies = 0u32;
        let mut fate_taken = false;
        for f in plan.faults.iter() {
            if !f.active(step) || !f.on_link(link.0, link.1, self.node) {
                continue;
            }
            // The notice first, then what the node gets, then the loss notice.
            match self.effect(&mut st, f, link, step, &mut frame) {
                Effect::Pass => {}
                Effect::Lost(detail) => {
                    self.notice(&mut o, f, link, step, detail);
                    self.lost(&mut o, link, step);
                    fate_taken = true;
                }
                Effect::Corrupted(payload, detail) => {
                    self.notice(&mut o, f, link, step, detail);
                    o.now(Arrival::Frame(Frame {
                        key: frame.key.clone(),
                        payload: payload.into(),
                    }));
                    self.lost(&mut o, link, step);
                    fate_taken = true;
                }
                Effect::Later(d, detail) => {
                    self.notice(&mut o, f, link, step, detail);
                    o.out.push(Out::Later(d, frame.clone()));
                    fate_taken = true;
                }
                Effect::Changed(detail) => {
                    self.notice(&mut o, f, link, step, detail);
                    faulted = true;
                }
                Effect::Copies(n, detail) => {
                    self.notice(&mut o, f, link, step, detail);
                    copies += n;
                }
            }
            if fate_taken {
                break;
            }
        }
        if !fate_taken {
            if plan.freezes && !faulted {
                st.last_good.insert(link, frame.payload.clone());
            }
            for _ in 0..copies {
                o.now(Arrival::Frame(frame.clone()));
            }
            o.now(Arrival::Frame(frame));
        }
        if let Some(r) = reordered {
            o.now(Arrival::Frame(r));
        }
        o
    }

    /// What fault `f`, active on `link` at `step`, does to the frame (a freeze or a value
    /// fault changes its bytes in place; a delay or a reorder keeps a copy in the state).
    fn effect(
        &self,
        st: &mut State,
        f: &Fault,
        link: Link,
        step: u64,
        frame: &mut Frame,
    ) -> Effect {
        let drawn = |p: f64| self.u(f, link, step, salt::FATE) < p;
        match &f.kind {
            FaultKind::Drop { p } if drawn(*p) => Effect::Lost(format!("step {step} dropped")),
            FaultKind::Partition => Effect::Lost(format!("step {step} cut off")),
            FaultKind::BurstDrop {
                p,
                r,
                loss_bad,
                loss_good,
            } => {
                let bad = self.burst_state(st, f, link, step, *p, *r);
                let loss = if bad { *loss_bad } else { *loss_good };
                if self.u(f, link, step, salt::LOSS) < loss {
                    let state = if bad { "bad" } else { "good" };
                    Effect::Lost(format!("step {step} dropped in the {state} state"))
                } else {
                    Effect::Pass
                }
            }
            // A delay of 0 steps (a sweep's first value) delivers on time: no fault.
            FaultKind::DelaySteps { steps } if *steps > 0 => {
                let at = step.saturating_add(*steps);
                st.delayed
                    .entry(link)
                    .or_default()
                    .push((at, frame.clone()));
                Effect::Lost(format!("step {step} held until step {at}"))
            }
            FaultKind::DelayMs { ms, jitter_ms } => {
                let j = (2.0 * self.u(f, link, step, salt::JITTER) - 1.0) * jitter_ms;
                let d = (ms + j).max(0.0);
                Effect::Later(
                    Duration::from_secs_f64(d / 1000.0),
                    format!("step {step} delayed {d:.1} ms"),
                )
            }
            FaultKind::Reorder { p } if drawn(*p) => {
                st.reordered.insert(link, frame.clone());
                Effect::Lost(format!("step {step} held behind the next message"))
            }
            FaultKind::Corrupt { p, mode } if drawn(*p) => {
                let bytes = corrupt(
                    &frame.payload,
                    *mode,
                    &self.words(f, link, step, salt::BYTES),
                );
                let detail = format!(
                    "step {step}: {} → {} bytes",
                    frame.payload.len(),
                    bytes.len()
                );
                Effect::Corrupted(bytes, detail)
            }
            FaultKind::Duplicate { p, copies: n } if drawn(*p) => {
                Effect::Copies(*n, format!("step {step} delivered {} times", n + 1))
            }
            FaultKind::Freeze => {
                match st
                    .last_good
                    .get(&link)
                    .and_then(|old| refresh(old, &frame.payload))
                {
                    Some(p) => {
                        frame.payload = p.into();
                        Effect::Changed(format!("step {step} carries the value of an earlier step"))
                    }
                    None => Effect::Pass,
                }
            }
            FaultKind::Bias { .. }
            | FaultKind::Stuck { .. }
            | FaultKind::Spikes { .. }
            | FaultKind::Dropout { .. } => {
                match self.value_fault(st, f, link, step, &frame.payload) {
                    Some((p, detail)) => {
                        frame.payload = p.into();
                        Effect::Changed(detail)
                    }
                    None => Effect::Pass,
                }
            }
            // Draws that missed, a delay of 0 steps, and the launcher's (never on a link).
            FaultKind::Drop { .. }
            | FaultKind::DelaySteps { .. }
            | FaultKind::Reorder { .. }
            | FaultKind::Corrupt { .. }
            | FaultKind::Duplicate { .. }
            | FaultKind::Kill
            | FaultKind::Restart { .. }
            | FaultKind::Pause { .. } => Effect::Pass,
        }
    }

    /// The Gilbert–Elliott chain of fault `f` on `link`, advanced over every step since its
    /// last one (its state at a step depends on the steps only, not on which messages
    /// arrived): is it in the bad state at `step`?
    fn burst_state(
        &self,
        st: &mut State,
        f: &Fault,
        link: Link,
        step: u64,
        p: f64,
        r: f64,
    ) -> bool {
        let chain = st
            .chains
            .entry((f.index, link))
            .or_insert((f.first_step.saturating_sub(1), false));
        for j in chain.0 + 1..=step {
            let u = self.u(f, link, j, salt::CHAIN);
            chain.1 = if chain.1 { u >= r } else { u < p };
        }
        chain.0 = chain.0.max(step);
        chain.1
    }

    /// A value fault on a measurement: the new bytes and what changed, or `None` if the
    /// frame is not a measurement that decodes.
    fn value_fault(
        &self,
        st: &mut State,
        f: &Fault,
        link: Link,
        step: u64,
        payload: &[u8],
    ) -> Option<(Vec<u8>, String)> {
        let mut env: Envelope<Measurement> = decode_envelope(payload).ok()?;
        let detail = match &f.kind {
            FaultKind::Bias { quantity, value } => {
                *quantity.of(&mut env.body) += value;
                format!("step {step}: {} {value:+}", quantity.name())
            }
            FaultKind::Stuck { quantity } => {
                let now = *quantity.of(&mut env.body);
                let v = *st.stuck.entry(f.index).or_insert(now);
                *quantity.of(&mut env.body) = v;
                format!("step {step}: {} stuck at {v}", quantity.name())
            }
            FaultKind::Spikes {
                quantity,
                p,
                magnitude,
            } => {
                if self.u(f, link, step, salt::FATE) >= *p {
                    return None;
                }
                let sign = if self.u(f, link, step, salt::SIGN) < 0.5 {
                    -1.0
                } else {
                    1.0
                };
                *quantity.of(&mut env.body) += sign * magnitude;
                format!(
                    "step {step}: {} spike {:+}",
                    quantity.name(),
                    sign * magnitude
                )
            }
            FaultKind::Dropout { quantity } => {
                *quantity.of(&mut env.body) = f64::NAN;
                format!("step {step}: {} not available", quantity.name())
            }
            _ => return None,
        };
        Some((env.to_bytes().ok()?, detail))
    }
}

/// `fresh`'s header (seq, step, t) in front of `old`'s body, sealed anew: a message that looks
/// like the current one but carries an old value.
fn refresh(old: &[u8], fresh: &[u8]) -> Option<Vec<u8>> {
    let old_body = old.get(header_len(old).ok()?..old.len().checked_sub(CHECKSUM_LEN)?)?;
    let mut out = fresh.get(..header_len(fresh).ok()?)?.to_vec();
    out.extend_from_slice(old_body);
    protocol::seal(&mut out);
    Some(out)
}

/// Damaged bytes, deterministic in `words`.
fn corrupt(bytes: &[u8], mode: CorruptMode, words: &[u64]) -> Vec<u8> {
    let mut r = words.iter().fold(0u64, |h, &w| mix(h ^ w));
    let mut next = move || {
        r = mix(r);
        r
    };
    match mode {
        CorruptMode::BitFlip { bits } => {
            let mut b = bytes.to_vec();
            if !b.is_empty() {
                for _ in 0..bits {
                    let bit = (next() % (b.len() as u64 * 8)) as usize;
                    b[bit / 8] ^= 1 << (bit % 8);
                }
            }
            b
        }
        CorruptMode::Truncate => {
            let n = if bytes.len() > 1 {
                (next() % (bytes.len() as u64 - 1)) as usize + 1
            } else {
                0
            };
            bytes[..n].to_vec()
        }
        CorruptMode::Garbage => {
            let n = (next() % 64) as usize + 1;
            (0..n).map(|_| next() as u8).collect()
        }
    }
}

/// A frame due later (a delay in ms).
struct Timed {
    due: Instant,
    order: u64,
    deliver: Deliver,
    frame: Frame,
}

impl PartialEq for Timed {
    fn eq(&self, o: &Self) -> bool {
        (self.due, self.order) == (o.due, o.order)
    }
}
impl Eq for Timed {}
impl PartialOrd for Timed {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Timed {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        // Earliest first out of a max-heap.
        (o.due, o.order).cmp(&(self.due, self.order))
    }
}

/// The thread that delivers frames delayed in milliseconds.
fn timer() -> mpsc::Sender<Timed> {
    let (tx, rx) = mpsc::channel::<Timed>();
    std::thread::spawn(move || {
        let mut heap = BinaryHeap::new();
        loop {
            let wait = heap
                .peek()
                .map(|t: &Timed| t.due.saturating_duration_since(Instant::now()));
            let got = match wait {
                Some(w) => rx.recv_timeout(w),
                None => rx.recv().map_err(|_| mpsc::RecvTimeoutError::Disconnected),
            };
            match got {
                Ok(t) => heap.push(t),
                Err(mpsc::RecvTimeoutError::Timeout) => {}
                Err(mpsc::RecvTimeoutError::Disconnected) if heap.is_empty() => return,
                Err(mpsc::RecvTimeoutError::Disconnected) => {}
            }
            while heap.peek().is_some_and(|t| t.due <= Instant::now()) {
                if let Some(t) = heap.pop() {
                    (t.deliver)(Arrival::Frame(t.frame));
                }
            }
        }
    });
    tx
}

/// Counts of a node's fault layer.
#[derive(Clone)]
pub struct FaultHandle(Arc<Shared>);

impl FaultHandle {
    /// Install the scenario's faults (those acting on this node's links). Once: a second call
    /// keeps the first plan.
    pub fn install(&self, plan: &FaultPlan) {
        let faults = plan.for_receiver(self.0.node);
        let freezes = faults.iter().any(|f| f.kind == FaultKind::Freeze);
        let _ = self.0.plan.set(Plan {
            seed: plan.seed,
            faults,
            freezes,
        });
    }

    /// A handle of no layer (for a bus without one): its plan never acts.
    pub fn detached(run: RunId, node: Node) -> FaultHandle {
        FaultLayer::wrap(Box::new(Detached), run, node).1
    }

    /// Faults applied so far (each one is a `fault` event).
    pub fn applied(&self) -> u64 {
        self.0.applied.load(Ordering::Relaxed)
    }

    /// Apply no more faults: frames from now on pass unfaulted, and every notice of a fault
    /// applied so far has been handed to the node (its count is final). A node seals its
    /// layer as it ends, before its tally: a fault applied after the tally would be an event
    /// the tally does not count.
    pub fn seal(&self) {
        *self.0.sealed.write().unwrap_or_else(|e| e.into_inner()) = true;
    }

    /// Count on from `n` faults applied (a process that goes on from its predecessor's
    /// checkpoint: its tally is the predecessor's too).
    pub fn count_on_from(&self, n: u64) {
        self.0.applied.fetch_add(n, Ordering::Relaxed);
    }
}

/// The transport of a detached handle: nothing is ever sent through it.
struct Detached;

impl Transport for Detached {
    fn put(&mut self, _: Frame) -> Result<(), TransportError> {
        Ok(())
    }
    fn advertise(&mut self, _: &str) -> Result<(), TransportError> {
        Ok(())
    }
    fn subscribe(&mut self, _: &str, _: Deliver) -> Result<(), TransportError> {
        Ok(())
    }
    fn declare_token(&mut self, _: &str) -> Result<(), TransportError> {
        Ok(())
    }
    fn undeclare_token(&mut self, _: &str) -> Result<(), TransportError> {
        Ok(())
    }
    fn watch_tokens(&mut self, _: &str, _: Deliver) -> Result<(), TransportError> {
        Ok(())
    }
    fn serve(&mut self, _: &str, _: Responder) -> Result<(), TransportError> {
        Ok(())
    }
    fn query(&mut self, _: &str, _: &[u8], _: Duration) -> Result<Option<Vec<u8>>, TransportError> {
        Ok(None)
    }
    fn close(&mut self) {}
}

/// The transport wrapper.
pub struct FaultLayer {
    inner: Box<dyn Transport>,
    shared: Arc<Shared>,
    order: Arc<AtomicU64>,
}

impl FaultLayer {
    /// Wrap node `node`'s transport; faults act once [`FaultHandle::install`] gave a plan.
    pub fn wrap(inner: Box<dyn Transport>, run: RunId, node: Node) -> (FaultLayer, FaultHandle) {
        let shared = Arc::new(Shared {
            run,
            node,
            plan: OnceLock::new(),
            state: Mutex::new(State::default()),
            applied: AtomicU64::new(0),
            timer: OnceLock::new(),
            sealed: RwLock::new(false),
        });
        (
            FaultLayer {
                inner,
                shared: shared.clone(),
                order: Arc::new(AtomicU64::new(0)),
            },
            FaultHandle(shared),
        )
    }
}

impl Transport for FaultLayer {
    fn diagnose(&self, run: &RunId) -> Option<String> {
        self.inner.diagnose(run)
    }

    fn spins(&self) -> bool {
        self.inner.spins()
    }

    fn put(&mut self, frame: Frame) -> Result<(), TransportError> {
        self.inner.put(frame)
    }

    fn advertise(&mut self, key: &str) -> Result<(), TransportError> {
        self.inner.advertise(key)
    }

    fn subscribe(&mut self, keyexpr: &str, deliver: Deliver) -> Result<(), TransportError> {
        let shared = self.shared.clone();
        let order = self.order.clone();
        let wrapped: Deliver = Arc::new(move |a: Arrival| {
            let Arrival::Frame(frame) = a else {
                return deliver(a);
            };
            let Some(plan) = shared.plan.get().filter(|p| !p.faults.is_empty()) else {
                return deliver(Arrival::Frame(frame));
            };
            let Some((topic, from)) = frame.route(&shared.run) else {
                return deliver(Arrival::Frame(frame));
            };
            let Ok(header) = frame.header() else {
                return deliver(Arrival::Frame(frame));
            };
            let sealed = shared.sealed.read().unwrap_or_else(|e| e.into_inner());
            if *sealed {
                return deliver(Arrival::Frame(frame));
            }
            for item in shared.apply(plan, frame, (topic, from), header.step).out {
                match item {
                    Out::Later(after, frame) => {
                        let tx = shared.timer.get_or_init(timer);
                        let _ = tx.send(Timed {
                            due: Instant::now() + after,
                            order: order.fetch_add(1, Ordering::Relaxed),
                            deliver: deliver.clone(),
                            frame,
                        });
                    }
                    Out::Now(a) => deliver(a),
                }
            }
        });
        self.inner.subscribe(keyexpr, wrapped)
    }

    fn declare_token(&mut self, key: &str) -> Result<(), TransportError> {
        self.inner.declare_token(key)
    }

    fn undeclare_token(&mut self, key: &str) -> Result<(), TransportError> {
        self.inner.undeclare_token(key)
    }

    fn watch_tokens(&mut self, keyexpr: &str, deliver: Deliver) -> Result<(), TransportError> {
        self.inner.watch_tokens(keyexpr, deliver)
    }

    fn serve(&mut self, key: &str, answer: Responder) -> Result<(), TransportError> {
        self.inner.serve(key, answer)
    }

    fn query(
        &mut self,
        key: &str,
        request: &[u8],
        timeout: Duration,
    ) -> Result<Option<Vec<u8>>, TransportError> {
        self.inner.query(key, request, timeout)
    }

    fn close(&mut self) {
        self.inner.close()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::MemoryNetwork;
    use crate::{Bus, Incoming};
    use protocol::{Command, Data};

    const H: f64 = 0.05;

    fn plan(toml_faults: &str) -> FaultPlan {
        let base = include_str!("../../scenarios/paper-circle.toml");
        let text = format!("{base}\n[fault_layer]\nseed = 3\n\n{toml_faults}");
        scenario::Scenario::from_toml(&text, "test").unwrap().faults
    }

    /// A controller publishing `steps` commands (step 1…) to a plant whose layer has `plan`;
    /// returns what the plant's bus handed out, in order.
    fn deliver(plan: &FaultPlan, steps: u64) -> Vec<Incoming> {
        let net = MemoryNetwork::new();
        let run = RunId::new("faults").unwrap();
        let mut plant = Bus::new(Box::new(net.transport()), run.clone(), Node::Plant);
        plant.install_faults(plan, H);
        plant.subscribe(Topic::Command).unwrap();
        let mut ctrl = Bus::new(Box::new(net.transport()), run, Node::Controller);
        let mut got = Vec::new();
        for k in 1..=steps {
            let c = Command {
                thrust: k as f64,
                ..Command::default()
            };
            ctrl.publish(k, k as f64 * H, &c).unwrap();
            got.extend(plant.drain().unwrap());
        }
        got
    }

    fn lost(items: &[Incoming]) -> Vec<u64> {
        items
            .iter()
            .filter_map(|i| match i {
                Incoming::Lost { step, .. } => Some(*step),
                _ => None,
            })
            .collect()
    }

    fn commands(items: &[Incoming]) -> Vec<u64> {
        items
            .iter()
            .filter_map(|i| match i {
                Incoming::Data {
                    data: Data::Command(e),
                    ..
                } => Some(e.step),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn unit_is_uniform_and_depends_on_every_word() {
        let n = 200_000u64;
        let mean = (0..n).map(|i| unit(&[1, 2, i])).sum::<f64>() / n as f64;
        assert!((mean - 0.5).abs() < 0.005, "{mean}");
        assert_ne!(unit(&[1, 2, 3]), unit(&[1, 2, 4]));
        assert_ne!(unit(&[1, 2, 3]), unit(&[2, 2, 3]));
        assert_eq!(unit(&[1, 2, 3]), unit(&[1, 2, 3]));
    }

    #[test]
    fn a_drop_gives_a_lost_notice_in_place_of_the_message_at_the_configured_rate() {
        let p = plan("[[faults]]\nkind = \"drop\"\nstart = 0.05\nend = 800.0\ntopic = \"controller/command\"\nprobability = 0.25\n");
        let got = deliver(&p, 15_000);
        let (l, c) = (lost(&got), commands(&got));
        assert_eq!(
            l.len() + c.len(),
            15_000,
            "every step is a command or a lost notice"
        );
        let rate = l.len() as f64 / 15_000.0;
        // Binomial: σ = √(p(1−p)/n) ≈ 0.003.
        assert!((rate - 0.25).abs() < 0.012, "{rate}");
        // The same seed and steps give the same losses, whatever else happens.
        assert_eq!(lost(&deliver(&p, 15_000)), l);
    }

    #[test]
    fn gilbert_elliott_loss_matches_its_stationary_rate_and_burst_length() {
        let (pg, r) = (0.05, 0.25);
        let p = plan(&format!("[[faults]]\nkind = \"burst_drop\"\nstart = 0.05\nend = 8000.0\ntopic = \"controller/command\"\np = {pg}\nr = {r}\n"));
        let n = 100_000;
        let got = deliver(&p, n);
        let l = lost(&got);
        // Stationary bad-state probability p/(p+r); with 1-h = 1, 1-k = 0 that is the loss rate.
        let rate = l.len() as f64 / n as f64;
        let expected = pg / (pg + r);
        assert!((rate - expected).abs() < 0.02, "{rate} vs {expected}");
        // Bursts (runs of consecutive lost steps) last 1/r on average.
        let mut bursts = 0;
        for (i, &k) in l.iter().enumerate() {
            if i == 0 || l[i - 1] + 1 != k {
                bursts += 1;
            }
        }
        let mean = l.len() as f64 / bursts as f64;
        assert!(
            (mean - 1.0 / r).abs() < 0.3,
            "mean burst {mean} vs {}",
            1.0 / r
        );
    }

    #[test]
    fn a_delay_in_steps_hands_each_message_over_that_many_steps_later() {
        let p = plan("[[faults]]\nkind = \"delay\"\nstart = 1.0\nend = 2.0\ntopic = \"controller/command\"\nsteps = 3\n");
        let got = deliver(&p, 60);
        // Steps 20..40 are lost in time; step j comes with step j+3 (before it).
        assert_eq!(lost(&got), (20..40).collect::<Vec<_>>());
        let order = commands(&got);
        let pos = |k: u64| order.iter().position(|&s| s == k).unwrap();
        // Held frames come out in their own order …
        let held: Vec<u64> = order
            .iter()
            .copied()
            .filter(|k| (20..40).contains(k))
            .collect();
        assert_eq!(held, (20..40).collect::<Vec<_>>());
        // … each when the link reaches its step + 3, before that step's own message.
        for j in 37..40 {
            assert_eq!(pos(j) + 1, pos(j + 3), "{order:?}");
        }
        assert_eq!(pos(20), pos(19) + 1);
        assert_eq!(order.len(), 60);
    }

    #[test]
    fn corrupt_bytes_never_decode_and_freeze_keeps_the_old_value_under_a_new_header() {
        let p = plan("[[faults]]\nkind = \"corrupt\"\nstart = 0.05\nend = 1.0\ntopic = \"controller/command\"\nmode = \"bitflip\"\nbits = 1\n\n[[faults]]\nkind = \"freeze\"\nstart = 1.0\nend = 2.0\ntopic = \"controller/command\"\n");
        let net = MemoryNetwork::new();
        let run = RunId::new("faults").unwrap();
        let mut plant = Bus::new(Box::new(net.transport()), run.clone(), Node::Plant);
        plant.install_faults(&p, H);
        plant.subscribe(Topic::Command).unwrap();
        let mut ctrl = Bus::new(Box::new(net.transport()), run, Node::Controller);
        let mut thrusts = Vec::new();
        for k in 1..60u64 {
            let c = Command {
                thrust: k as f64,
                ..Command::default()
            };
            ctrl.publish(k, k as f64 * H, &c).unwrap();
            for i in plant.drain().unwrap() {
                if let Incoming::Data {
                    data: Data::Command(e),
                    ..
                } = i
                {
                    thrusts.push((e.step, e.body.thrust));
                }
            }
        }
        // Steps 1..19 corrupted: each a decode error, none delivered.
        assert_eq!(plant.decode_errors, 19);
        assert!(thrusts.iter().all(|(k, _)| *k >= 20));
        // Step 20 is the first good frame the layer sees in the freeze window: it passes and
        // steps 21..39 repeat its value under their own headers.
        assert_eq!(plant.faults().applied(), 19 + 19);
        let frozen: Vec<(u64, f64)> = thrusts
            .iter()
            .copied()
            .filter(|(k, _)| (20..40).contains(k))
            .collect();
        assert_eq!(frozen, (20..40).map(|k| (k, 20.0)).collect::<Vec<_>>());
        assert!(thrusts
            .iter()
            .filter(|(k, _)| *k >= 40)
            .all(|(k, t)| *t == *k as f64));
    }

    /// A plant that stopped reading its inbox (its controller killed for good) and then ends:
    /// the faults applied to the commands still queued are events before its Done, the Done
    /// counts exactly them, and a command arriving after the tally is not faulted.
    #[test]
    fn every_fault_event_goes_out_before_the_tally_that_counts_it() {
        let p = plan("[[faults]]\nkind = \"drop\"\nstart = 0.05\nend = 800.0\ntopic = \"controller/command\"\nprobability = 1.0\n");
        let net = MemoryNetwork::new();
        let run = RunId::new("seal").unwrap();
        let mut plant = Bus::new(Box::new(net.transport()), run.clone(), Node::Plant);
        plant.install_faults(&p, H);
        plant.subscribe(Topic::Command).unwrap();
        let mut rec = Bus::new(Box::new(net.transport()), run.clone(), Node::Recorder);
        rec.subscribe(Topic::Event).unwrap();
        rec.subscribe(Topic::Done).unwrap();
        let mut ctrl = Bus::new(Box::new(net.transport()), run, Node::Controller);
        for k in 1..=10u64 {
            ctrl.publish(k, k as f64 * H, &Command::default()).unwrap();
        }
        assert_eq!(plant.faults().applied(), 10);
        let faults = plant.faults().clone();
        plant.finish(11, 11.0 * H, Duration::ZERO).unwrap();
        // Sealed: a late command passes the layer unfaulted.
        ctrl.publish(11, 11.0 * H, &Command::default()).unwrap();
        assert_eq!(faults.applied(), 10);
        let mut events_before_done = 0;
        let mut done = None;
        for item in rec.drain().unwrap() {
            match item {
                Incoming::Data {
                    data: Data::Event(e),
                    ..
                } if e.body.node == Node::Plant => {
                    assert!(done.is_none(), "an event after the Done: {e:?}");
                    assert_eq!(e.body.kind, protocol::EventKind::Fault);
                    events_before_done += 1;
                }
                Incoming::Data {
                    data: Data::Done(d),
                    ..
                } => done = Some(d.body),
                _ => {}
            }
        }
        let done = done.expect("the plant's Done");
        assert_eq!((events_before_done, done.faults), (10, 10));
        let tallied: u64 = done
            .published
            .iter()
            .filter(|c| c.key.starts_with("events"))
            .map(|c| c.messages)
            .sum();
        assert_eq!(tallied, 10, "{:?}", done.published);
    }
}

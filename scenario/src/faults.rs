//! Faults of a scenario: the `[fault_layer]` table and the `[[faults]]` entries, resolved into
//! a [`FaultPlan`] the fault layer of every node reads (`bus::faults`).
//!
//! A fault acts on a **link**: the messages of one topic from a sender to a receiver. An entry
//! picks links by `topic` (a key suffix such as `"controller/command"`), `from` and `to` (node
//! names); a field left out matches every link. Faults act only on the data topics
//! (measurement, estimate, command) between the three loop nodes: the sinks (trace,
//! recorder) always get what was sent, and run control (end of run, stop, done, events) is
//! never faulted. Every fault is active for the control steps k with `start` ≤ t_k < `end`.
//! See `scenarios/faults/README.md` for every kind with an example.

use protocol::{Node, Topic};
use serde::Deserialize;

/// The data topics a link fault may act on: the ones a loop node receives.
pub const FAULTABLE: [Topic; 3] = [Topic::Measurement, Topic::Estimate, Topic::Command];

/// Does loop node `node` receive `topic` (the step protocol's links)?
pub fn receives(node: Node, topic: Topic) -> bool {
    matches!(
        (topic, node),
        (Topic::Measurement, Node::Observer | Node::Controller)
            | (Topic::Estimate, Node::Controller)
            | (Topic::Command, Node::Plant)
    )
}

/// A measured quantity a value fault changes (a field of `protocol::Measurement`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Quantity {
    X,
    Y,
    Psi,
    URel,
    VRel,
    R,
}

impl Quantity {
    pub const NAMES: [&'static str; 6] = ["x", "y", "psi", "u_r", "v_r", "r"];

    pub fn parse(name: &str) -> Option<Quantity> {
        Some(match name {
            "x" => Quantity::X,
            "y" => Quantity::Y,
            "psi" => Quantity::Psi,
            "u_r" => Quantity::URel,
            "v_r" => Quantity::VRel,
            "r" => Quantity::R,
            _ => return None,
        })
    }

    pub fn name(self) -> &'static str {
        match self {
            Quantity::X => "x",
            Quantity::Y => "y",
            Quantity::Psi => "psi",
            Quantity::URel => "u_r",
            Quantity::VRel => "v_r",
            Quantity::R => "r",
        }
    }

    /// The field of a measurement.
    pub fn of(self, m: &mut protocol::Measurement) -> &mut f64 {
        match self {
            Quantity::X => &mut m.x,
            Quantity::Y => &mut m.y,
            Quantity::Psi => &mut m.psi,
            Quantity::URel => &mut m.u_r,
            Quantity::VRel => &mut m.v_r,
            Quantity::R => &mut m.r,
        }
    }
}

/// How `corrupt` damages a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CorruptMode {
    /// Flip `bits` random bits.
    BitFlip { bits: u32 },
    /// Cut the message at a random length.
    Truncate,
    /// Replace it with random bytes of a random length.
    Garbage,
}

/// What a fault does.
#[derive(Debug, Clone, PartialEq)]
pub enum FaultKind {
    /// Each message is lost with probability `p`.
    Drop { p: f64 },
    /// Gilbert–Elliott loss, as netem's `loss gemodel p r 1-h 1-k`: a two-state chain per link
    /// over the steps (good → bad with probability `p`, bad → good with `r`), a message lost
    /// with probability `loss_bad` (1−h) in the bad state and `loss_good` (1−k) in the good.
    BurstDrop {
        p: f64,
        r: f64,
        loss_bad: f64,
        loss_good: f64,
    },
    /// Delivered `steps` control steps late (deterministic; for lockstep; 0: on time).
    DelaySteps { steps: u64 },
    /// Delivered `ms` ± `jitter_ms` (uniform) milliseconds late (for real-time runs).
    DelayMs { ms: f64, jitter_ms: f64 },
    /// Delivered `copies` extra times with probability `p`.
    Duplicate { p: f64, copies: u32 },
    /// With probability `p` a message is held back and delivered after the link's next one.
    Reorder { p: f64 },
    /// With probability `p` the bytes are damaged.
    Corrupt { p: f64, mode: CorruptMode },
    /// The receiver keeps getting the last value it got before the fault (with the header of
    /// each new message, so it looks fresh).
    Freeze,
    /// Nothing passes (`both_ways`: in either direction).
    Partition,
    /// A constant added to a measured quantity.
    Bias { quantity: Quantity, value: f64 },
    /// A measured quantity stuck at its value when the fault began.
    Stuck { quantity: Quantity },
    /// With probability `p` a measured quantity gets ± `magnitude` added (sign random).
    Spikes {
        quantity: Quantity,
        p: f64,
        magnitude: f64,
    },
    /// A measured quantity reported as not available (NaN).
    Dropout { quantity: Quantity },
    /// The launcher kills `node` (SIGKILL) at `start`; it is not restarted. From that step
    /// on every node treats the dead node's messages as lost (deterministically, whenever
    /// the process actually dies): the run goes on degraded.
    Kill,
    /// The launcher kills `node` at `start` and starts it again at once; the new process
    /// rejoins the run at the step `seconds` of simulated time later (in lockstep the plant
    /// steps without the node over the window and waits for its rejoin at that step).
    Restart { seconds: f64 },
    /// The launcher stops `node` (SIGSTOP) at `start` and continues it (SIGCONT) `seconds`
    /// of wall time later. In lockstep the run waits for it; in real time commands miss
    /// their deadlines.
    Pause { seconds: f64 },
}

impl FaultKind {
    /// The `kind` name in a scenario.
    pub fn name(&self) -> &'static str {
        match self {
            FaultKind::Drop { .. } => "drop",
            FaultKind::BurstDrop { .. } => "burst_drop",
            FaultKind::DelaySteps { .. } | FaultKind::DelayMs { .. } => "delay",
            FaultKind::Duplicate { .. } => "duplicate",
            FaultKind::Reorder { .. } => "reorder",
            FaultKind::Corrupt { .. } => "corrupt",
            FaultKind::Freeze => "freeze",
            FaultKind::Partition => "partition",
            FaultKind::Bias { .. } => "bias",
            FaultKind::Stuck { .. } => "stuck",
            FaultKind::Spikes { .. } => "spikes",
            FaultKind::Dropout { .. } => "dropout",
            FaultKind::Kill => "kill",
            FaultKind::Restart { .. } => "restart",
            FaultKind::Pause { .. } => "pause",
        }
    }

    /// A process fault (issued by the launcher, not by a fault layer).
    pub fn is_process(&self) -> bool {
        matches!(
            self,
            FaultKind::Kill | FaultKind::Restart { .. } | FaultKind::Pause { .. }
        )
    }

    /// A value fault (on the measurement's content rather than its delivery).
    pub fn is_value(&self) -> bool {
        matches!(
            self,
            FaultKind::Bias { .. }
                | FaultKind::Stuck { .. }
                | FaultKind::Spikes { .. }
                | FaultKind::Dropout { .. }
        )
    }
}

/// One resolved `[[faults]]` entry.
#[derive(Debug, Clone, PartialEq)]
pub struct Fault {
    /// Position in the file (0-based): part of every random choice's identity.
    pub index: usize,
    pub kind: FaultKind,
    /// Active window [start, end), s of simulated time.
    pub start: f64,
    pub end: f64,
    /// The same window in control steps: first_step ≤ k < end_step.
    pub first_step: u64,
    pub end_step: u64,
    pub topic: Option<Topic>,
    pub from: Option<Node>,
    pub to: Option<Node>,
    /// Also the reverse links (to → from).
    pub both_ways: bool,
    /// The node of a process fault.
    pub node: Option<Node>,
}

impl Fault {
    /// Is the fault active at step k?
    pub fn active(&self, k: u64) -> bool {
        (self.first_step..self.end_step).contains(&k)
    }

    /// Does the fault act on `topic` from `from` to `to`?
    pub fn on_link(&self, topic: Topic, from: Node, to: Node) -> bool {
        if self.kind.is_process()
            || topic.publisher() != Some(from)
            || !receives(to, topic)
            || self.topic.is_some_and(|t| t != topic)
        {
            return false;
        }
        let ends = |a: Option<Node>, b: Option<Node>| {
            a.is_none_or(|a| a == from) && b.is_none_or(|b| b == to)
        };
        ends(self.from, self.to) || (self.both_ways && ends(self.to, self.from))
    }

    /// "drop (controller/command *→plant)": how the fault is named in its events, on the
    /// recorder's `/faults` channel and in the report.
    pub fn label(&self) -> String {
        format!("{} ({})", self.kind.name(), self.link_name())
    }

    /// "controller/command controller→plant" style name of the fault's links (the node, for
    /// a process fault).
    pub fn link_name(&self) -> String {
        if let Some(n) = self.node {
            return n.name().to_string();
        }
        let topic = self.topic.map(|t| t.suffix()).unwrap_or("*");
        let node = |n: Option<Node>| n.map(|n| n.name()).unwrap_or("*");
        let arrow = if self.both_ways { "↔" } else { "→" };
        format!("{topic} {}{arrow}{}", node(self.from), node(self.to))
    }
}

/// A node down by a kill (for good) or a restart (until it rejoins).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Outage {
    pub node: Node,
    /// First step without the node.
    pub from: u64,
    /// The step at which it is back (a restart); `None`: killed for good.
    pub until: Option<u64>,
}

impl Outage {
    /// Is the node down at step k (its messages of step k lost)?
    pub fn covers(&self, k: u64) -> bool {
        k >= self.from && self.until.is_none_or(|u| k < u)
    }

    /// The step whose output of `node` stands for step k: k itself, or, while the node is
    /// down, the last step before its outage (what its receivers hold).
    pub fn source_step(outages: &[Outage], node: Node, k: u64) -> Option<u64> {
        match outages.iter().find(|o| o.node == node && o.covers(k)) {
            Some(o) => o.from.checked_sub(1),
            None => Some(k),
        }
    }

    /// Is `node` down at step k by any of `outages`?
    pub fn any(outages: &[Outage], node: Node, k: u64) -> bool {
        outages.iter().any(|o| o.node == node && o.covers(k))
    }
}

/// What happens when a loop node dies without the scenario saying so (`[supervisor]`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Supervision {
    /// `on_node_loss = "degrade"`: an observer or controller that dies does not end the run;
    /// the others go on without it (the plant holds, then the safe command; the controller
    /// holds its last estimate). Default `"end"`: the run ends with an error naming it.
    pub degrade: bool,
    /// Nodes restarted by the launcher when they fail (`restart = { controller =
    /// "on-failure" }`), at most `max_restarts` times each.
    pub restart_on_failure: Vec<Node>,
    pub max_restarts: u32,
}

impl Supervision {
    /// Does the run go on without `node` when it dies unplanned?
    pub fn tolerates(&self, node: Node) -> bool {
        matches!(node, Node::Observer | Node::Controller)
            && (self.degrade || self.restart_on_failure.contains(&node))
    }
}

/// Every fault of a scenario and how the nodes react to them.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultPlan {
    /// Seed of every random choice (`[fault_layer] seed`).
    pub seed: u64,
    /// Steps the plant holds the last command when commands are missing before it applies
    /// the safe command (zero thrust, rudder amidships) (`[fault_layer] hold_steps`).
    pub hold_steps: u64,
    pub faults: Vec<Fault>,
    /// `[supervisor]`: unplanned node losses.
    pub supervision: Supervision,
}

impl Default for FaultPlan {
    fn default() -> Self {
        FaultPlan {
            seed: 1,
            hold_steps: DEFAULT_HOLD_STEPS,
            faults: Vec::new(),
            supervision: Supervision::default(),
        }
    }
}

/// Default bound of the plant's zero-order hold, steps (1 s at h = 0.05 s).
pub const DEFAULT_HOLD_STEPS: u64 = 20;

impl FaultPlan {
    pub fn is_empty(&self) -> bool {
        self.faults.is_empty()
    }

    /// The faults that may act on messages `to` receives.
    pub fn for_receiver(&self, to: Node) -> Vec<Fault> {
        self.faults
            .iter()
            .filter(|f| {
                FAULTABLE
                    .iter()
                    .any(|&t| Node::ALL.iter().any(|&from| f.on_link(t, from, to)))
            })
            .cloned()
            .collect()
    }

    /// The nodes the plan kills or restarts: from which step each is down and, for a
    /// restart, the step at which it is back.
    pub fn outages(&self) -> Vec<Outage> {
        self.faults
            .iter()
            .filter_map(|f| {
                let until = match f.kind {
                    FaultKind::Kill => None,
                    // The run stands still while the plant restarts, and the recorder is off
                    // the loop: nothing is lost either way.
                    FaultKind::Restart { .. }
                        if matches!(f.node, Some(Node::Plant | Node::Recorder)) =>
                    {
                        return None
                    }
                    FaultKind::Restart { .. } => Some(f.end_step),
                    _ => return None,
                };
                f.node.map(|node| Outage {
                    node,
                    from: f.first_step,
                    until,
                })
            })
            .collect()
    }

    /// The steps of the planned plant restarts (`kind = "restart"`, `node = "plant"`): the
    /// plant checkpoints before measurement k and waits there for the launcher to replace it.
    pub fn plant_restarts(&self) -> Vec<u64> {
        self.faults
            .iter()
            .filter(|f| matches!(f.kind, FaultKind::Restart { .. }) && f.node == Some(Node::Plant))
            .map(|f| f.first_step)
            .collect()
    }

    /// A new plant process may take over (planned, or `restart = { plant = "on-failure" }`).
    pub fn plant_may_restart(&self) -> bool {
        !self.plant_restarts().is_empty()
            || self.supervision.restart_on_failure.contains(&Node::Plant)
    }

    /// A new recorder process may take over, writing the next segment (a planned `restart`
    /// of the recorder, or `restart = { recorder = "on-failure" }`).
    pub fn recorder_may_restart(&self) -> bool {
        self.supervision
            .restart_on_failure
            .contains(&Node::Recorder)
            || self.faults.iter().any(|f| {
                matches!(f.kind, FaultKind::Restart { .. }) && f.node == Some(Node::Recorder)
            })
    }

    /// The process faults, in the order of their start.
    pub fn process_faults(&self) -> Vec<Fault> {
        let mut v: Vec<Fault> = self
            .faults
            .iter()
            .filter(|f| f.kind.is_process())
            .cloned()
            .collect();
        v.sort_by(|a, b| a.start.total_cmp(&b.start));
        v
    }

    /// Indices of the faults active at step k.
    pub fn active_at(&self, k: u64) -> impl Iterator<Item = &Fault> + '_ {
        self.faults.iter().filter(move |f| f.active(k))
    }
}

// ------------------------------------------------------------------------------------ the file

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct FaultLayerSection {
    seed: Option<u64>,
    hold_steps: Option<u64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct SupervisorSection {
    on_node_loss: Option<String>,
    restart: Option<std::collections::BTreeMap<String, String>>,
    max_restarts: Option<u32>,
}

/// Default bound of restarts per node under `restart = "on-failure"`.
pub const DEFAULT_MAX_RESTARTS: u32 = 3;

impl SupervisorSection {
    fn resolve(self) -> Result<Supervision, Bad> {
        let degrade = match self.on_node_loss.as_deref() {
            None | Some("end") => false,
            Some("degrade") => true,
            Some(other) => return Err(bad("supervisor.on_node_loss".into(), format!("{other:?}: use \"end\" (the run ends with an error naming the node) or \"degrade\" (the others go on without it)"))),
        };
        let mut restart_on_failure = Vec::new();
        for (name, policy) in self.restart.unwrap_or_default() {
            let key = format!("supervisor.restart.{name}");
            let node = match Node::from_name(&name) {
                Some(n @ (Node::Plant | Node::Observer | Node::Controller | Node::Recorder)) => n,
                _ => return Err(bad(key, format!("{name:?} is not a node the launcher restarts: use \"plant\", \"observer\", \"controller\" or \"recorder\""))),
            };
            match policy.as_str() {
                "never" => {}
                "on-failure" => restart_on_failure.push(node),
                other => {
                    return Err(bad(
                        key,
                        format!("{other:?}: use \"never\" or \"on-failure\""),
                    ))
                }
            }
        }
        let max_restarts = match self.max_restarts.unwrap_or(DEFAULT_MAX_RESTARTS) {
            n @ 1..=100 => n,
            n => {
                return Err(bad(
                    "supervisor.max_restarts".into(),
                    format!("must be in 1..=100, got {n}"),
                ))
            }
        };
        Ok(Supervision {
            degrade,
            restart_on_failure,
            max_restarts,
        })
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct FaultEntry {
    kind: String,
    start: f64,
    end: Option<f64>,
    topic: Option<String>,
    from: Option<String>,
    to: Option<String>,
    both_ways: Option<bool>,
    probability: Option<f64>,
    p: Option<f64>,
    r: Option<f64>,
    loss_bad: Option<f64>,
    loss_good: Option<f64>,
    steps: Option<u64>,
    ms: Option<f64>,
    jitter_ms: Option<f64>,
    copies: Option<u32>,
    mode: Option<String>,
    bits: Option<u32>,
    quantity: Option<String>,
    value: Option<f64>,
    magnitude: Option<f64>,
    node: Option<String>,
    seconds: Option<f64>,
}

type Bad = (String, String);

fn bad(key: String, msg: impl Into<String>) -> Bad {
    (key, msg.into())
}

pub(crate) fn resolve(
    layer: FaultLayerSection,
    supervisor: SupervisorSection,
    entries: Vec<FaultEntry>,
    h: f64,
    duration: f64,
) -> Result<FaultPlan, Bad> {
    let mut plan = FaultPlan {
        seed: layer.seed.unwrap_or(1),
        hold_steps: layer.hold_steps.unwrap_or(DEFAULT_HOLD_STEPS),
        faults: Vec::with_capacity(entries.len()),
        supervision: supervisor.resolve()?,
    };
    for (i, e) in entries.into_iter().enumerate() {
        plan.faults.push(e.resolve(i, h, duration)?);
    }
    Ok(plan)
}

/// How a kind's keys become its [`FaultKind`]: the entry, its index in `[[faults]]`, h and
/// the run's duration (s). Defaults of optional keys are written here, once.
type Parse = fn(&FaultEntry, usize, f64, f64) -> Result<FaultKind, Bad>;

/// One declaration per fault kind: its name in a scenario, the keys it takes besides
/// `kind` and `start` (and, for a link or value fault, `end`, `topic`, `from`, `to`), whether
/// it acts on a process (then it takes `node`, and no link keys), and how its keys are read
/// (with their defaults). The check of which keys go with which kind, the error texts and
/// the parsing are read from it.
#[derive(Debug, Clone, Copy)]
pub struct KindSpec {
    pub name: &'static str,
    pub keys: &'static [&'static str],
    pub process: bool,
    parse: Parse,
}

/// A key `k` of fault `index` that must be given, finite and pass `ok` (`what` says the
/// range), for an error naming `missing` when it is not there.
fn required(
    index: usize,
    k: &str,
    v: Option<f64>,
    ok: impl Fn(f64) -> bool,
    what: &str,
    missing: &str,
) -> Result<f64, Bad> {
    match v {
        Some(v) if v.is_finite() && ok(v) => Ok(v),
        Some(v) => Err(bad(fault_key(index, k), format!("{what}, got {v}"))),
        None => Err(bad(fault_key(index, k), missing.to_string())),
    }
}

/// Every fault kind.
pub const KINDS: [KindSpec; 15] = [
    KindSpec {
        name: "drop",
        keys: &["probability"],
        process: false,
        parse: |e, i, _, _| {
            Ok(FaultKind::Drop {
                p: e.prob(i, "probability", e.probability, None)?,
            })
        },
    },
    KindSpec {
        name: "burst_drop",
        keys: &["p", "r", "loss_bad", "loss_good"],
        process: false,
        parse: |e, i, _, _| {
            Ok(FaultKind::BurstDrop {
                p: e.prob(i, "p", e.p, None)?,
                r: e.prob(i, "r", e.r, None)?,
                loss_bad: e.prob(i, "loss_bad", e.loss_bad, Some(1.0))?,
                loss_good: e.prob(i, "loss_good", e.loss_good, Some(0.0))?,
            })
        },
    },
    KindSpec {
        name: "delay",
        keys: &["steps", "ms", "jitter_ms"],
        process: false,
        parse: |e, i, _, _| e.delay(i),
    },
    KindSpec {
        name: "duplicate",
        keys: &["probability", "copies"],
        process: false,
        parse: |e, i, _, _| {
            Ok(FaultKind::Duplicate {
                p: e.prob(i, "probability", e.probability, Some(1.0))?,
                copies: match e.copies.unwrap_or(1) {
                    c @ 1..=100 => c,
                    c => {
                        return Err(bad(
                            fault_key(i, "copies"),
                            format!("must be in 1..=100, got {c}"),
                        ))
                    }
                },
            })
        },
    },
    KindSpec {
        name: "reorder",
        keys: &["probability"],
        process: false,
        parse: |e, i, _, _| {
            Ok(FaultKind::Reorder {
                p: e.prob(i, "probability", e.probability, Some(1.0))?,
            })
        },
    },
    KindSpec {
        name: "corrupt",
        keys: &["probability", "mode", "bits"],
        process: false,
        parse: |e, i, _, _| {
            Ok(FaultKind::Corrupt {
                mode: e.corrupt_mode(i)?,
                p: e.prob(i, "probability", e.probability, Some(1.0))?,
            })
        },
    },
    KindSpec {
        name: "freeze",
        keys: &[],
        process: false,
        parse: |_, _, _, _| Ok(FaultKind::Freeze),
    },
    KindSpec {
        name: "partition",
        keys: &["both_ways"],
        process: false,
        parse: |_, _, _, _| Ok(FaultKind::Partition),
    },
    KindSpec {
        name: "bias",
        keys: &["quantity", "value"],
        process: false,
        parse: |e, i, _, _| {
            Ok(FaultKind::Bias {
                quantity: e.quantity(i)?,
                value: required(
                    i,
                    "value",
                    e.value,
                    |_| true,
                    "must be finite",
                    "missing: a bias fault needs `value` (in the quantity's unit)",
                )?,
            })
        },
    },
    KindSpec {
        name: "stuck",
        keys: &["quantity"],
        process: false,
        parse: |e, i, _, _| {
            Ok(FaultKind::Stuck {
                quantity: e.quantity(i)?,
            })
        },
    },
    KindSpec {
        name: "spikes",
        keys: &["quantity", "probability", "magnitude"],
        process: false,
        parse: |e, i, _, _| {
            Ok(FaultKind::Spikes {
                quantity: e.quantity(i)?,
                p: e.prob(i, "probability", e.probability, None)?,
                magnitude: required(
                    i,
                    "magnitude",
                    e.magnitude,
                    |v| v > 0.0,
                    "must be finite and > 0",
                    "missing: a spikes fault needs `magnitude`",
                )?,
            })
        },
    },
    KindSpec {
        name: "dropout",
        keys: &["quantity"],
        process: false,
        parse: |e, i, _, _| {
            Ok(FaultKind::Dropout {
                quantity: e.quantity(i)?,
            })
        },
    },
    KindSpec {
        name: "kill",
        keys: &["node"],
        process: true,
        parse: |_, _, _, _| Ok(FaultKind::Kill),
    },
    KindSpec {
        name: "restart",
        keys: &["node", "seconds"],
        process: true,
        parse: |e, i, h, duration| {
            Ok(FaultKind::Restart {
                seconds: e.restart_seconds(i, h, duration)?,
            })
        },
    },
    KindSpec {
        name: "pause",
        keys: &["node", "seconds"],
        process: true,
        parse: |e, i, _, _| {
            Ok(FaultKind::Pause {
                seconds: required(
                    i,
                    "seconds",
                    e.seconds,
                    |v| v > 0.0 && v <= 3600.0,
                    "must be in (0, 3600] s of wall time",
                    "missing: a pause fault needs `seconds` (wall time the process stays stopped)",
                )?,
            })
        },
    },
];

impl KindSpec {
    /// The kind a scenario names.
    pub fn of(name: &str) -> Option<&'static KindSpec> {
        KINDS.iter().find(|k| k.name == name)
    }

    /// "drop, burst_drop, …": the names, for an error.
    pub fn names() -> String {
        KINDS.map(|k| k.name).join(", ")
    }
}

fn fault_key(index: usize, k: &str) -> String {
    format!("faults.{index}.{k}")
}

impl FaultEntry {
    fn resolve(self, index: usize, h: f64, duration: f64) -> Result<Fault, Bad> {
        let key = |k: &str| fault_key(index, k);
        let spec = KindSpec::of(&self.kind).ok_or_else(|| {
            bad(
                key("kind"),
                format!(
                    "unknown fault kind {:?}: use one of {}",
                    self.kind,
                    KindSpec::names()
                ),
            )
        })?;
        self.check_keys(spec, index)?;
        let kind = (spec.parse)(&self, index, h, duration)?;
        let end = self.window(&kind, index, h, duration)?;
        let topic = self.topic(index)?;
        let from = loop_node(index, "from", self.from.as_deref())?;
        let to = loop_node(index, "to", self.to.as_deref())?;
        if from.is_some() && from == to {
            return Err(bad(key("to"), "a link goes between two different nodes"));
        }
        let node = match spec.process {
            false => None,
            true => Some(self.process_node(&kind, index)?),
        };
        let fault = Fault {
            index,
            start: self.start,
            end,
            first_step: (self.start / h).ceil() as u64,
            end_step: ((end / h).ceil() as u64).min(u64::MAX / 2),
            topic,
            from,
            to,
            both_ways: self.both_ways.unwrap_or(false),
            node,
            kind,
        };
        if spec.process {
            return Ok(fault);
        }
        links_of(fault)
    }

    /// The optional keys given (`kind` aside), by name.
    fn given(&self) -> [(&'static str, bool); 17] {
        [
            ("both_ways", self.both_ways.is_some()),
            ("probability", self.probability.is_some()),
            ("p", self.p.is_some()),
            ("r", self.r.is_some()),
            ("loss_bad", self.loss_bad.is_some()),
            ("loss_good", self.loss_good.is_some()),
            ("steps", self.steps.is_some()),
            ("ms", self.ms.is_some()),
            ("jitter_ms", self.jitter_ms.is_some()),
            ("copies", self.copies.is_some()),
            ("mode", self.mode.is_some()),
            ("bits", self.bits.is_some()),
            ("quantity", self.quantity.is_some()),
            ("value", self.value.is_some()),
            ("magnitude", self.magnitude.is_some()),
            ("node", self.node.is_some()),
            ("seconds", self.seconds.is_some()),
        ]
    }

    /// No key the kind does not take: no link keys on a process fault, and no parameter of
    /// another kind.
    fn check_keys(&self, spec: &KindSpec, index: usize) -> Result<(), Bad> {
        if spec.process {
            for (name, is) in [
                ("topic", self.topic.is_some()),
                ("from", self.from.is_some()),
                ("to", self.to.is_some()),
                ("end", self.end.is_some()),
            ] {
                if is {
                    let seconds = if spec.keys.contains(&"seconds") {
                        " and `seconds`"
                    } else {
                        ""
                    };
                    return Err(bad(
                        fault_key(index, name),
                        format!("a {} fault acts on a process: it takes `node` and `start`{seconds}, no `{name}`", spec.name),
                    ));
                }
            }
        }
        if let Some((name, _)) = self
            .given()
            .into_iter()
            .find(|(n, is)| *is && !spec.keys.contains(n))
        {
            let takes = if spec.keys.is_empty() {
                "no parameters".to_string()
            } else {
                spec.keys.join(", ")
            };
            return Err(bad(
                fault_key(index, name),
                format!("a {} fault has no `{name}` (it takes: {takes})", spec.name),
            ));
        }
        Ok(())
    }

    /// A probability key (or its default).
    fn prob(
        &self,
        index: usize,
        name: &str,
        v: Option<f64>,
        default: Option<f64>,
    ) -> Result<f64, Bad> {
        match v.or(default) {
            Some(p) if p.is_finite() && (0.0..=1.0).contains(&p) => Ok(p),
            Some(p) => Err(bad(
                fault_key(index, name),
                format!("must be a probability in [0, 1], got {p}"),
            )),
            None => Err(bad(
                fault_key(index, name),
                format!("missing: a {} fault needs `{name}`", self.kind),
            )),
        }
    }

    fn quantity(&self, index: usize) -> Result<Quantity, Bad> {
        let key = fault_key(index, "quantity");
        let name = self.quantity.as_deref().ok_or_else(|| {
            bad(
                key.clone(),
                format!(
                    "missing: a {} fault needs `quantity` (one of {:?})",
                    self.kind,
                    Quantity::NAMES
                ),
            )
        })?;
        Quantity::parse(name).ok_or_else(|| {
            bad(
                key,
                format!(
                    "unknown quantity {name:?}: use one of {:?}",
                    Quantity::NAMES
                ),
            )
        })
    }

    fn delay(&self, index: usize) -> Result<FaultKind, Bad> {
        let key = |k: &str| fault_key(index, k);
        match (self.steps, self.ms) {
            (Some(steps), None) => {
                if self.jitter_ms.is_some() {
                    return Err(bad(
                        key("jitter_ms"),
                        "jitter goes with `ms`, not with `steps` (a delay in steps is exact)",
                    ));
                }
                // steps = 0 is allowed: on time, no fault (the start of a sweep's axis).
                Ok(FaultKind::DelaySteps { steps })
            }
            (None, Some(ms)) => {
                let jitter_ms = self.jitter_ms.unwrap_or(0.0);
                if !(ms.is_finite() && ms > 0.0 && ms <= 60_000.0) {
                    return Err(bad(
                        key("ms"),
                        format!("must be in (0, 60000] ms, got {ms}"),
                    ));
                }
                if !(jitter_ms.is_finite() && (0.0..=ms).contains(&jitter_ms)) {
                    return Err(bad(
                        key("jitter_ms"),
                        format!("must be in [0, ms = {ms}], got {jitter_ms}"),
                    ));
                }
                Ok(FaultKind::DelayMs { ms, jitter_ms })
            }
            _ => Err(bad(
                key("steps"),
                "a delay needs exactly one of `steps` (lockstep, exact) or `ms` (real time)",
            )),
        }
    }

    fn corrupt_mode(&self, index: usize) -> Result<CorruptMode, Bad> {
        let key = |k: &str| fault_key(index, k);
        Ok(match self.mode.as_deref().unwrap_or("bitflip") {
            "bitflip" => CorruptMode::BitFlip {
                bits: match self.bits.unwrap_or(1) {
                    b @ 1..=64 => b,
                    b => return Err(bad(key("bits"), format!("must be in 1..=64, got {b}"))),
                },
            },
            m if self.bits.is_some() => {
                return Err(bad(
                    key("bits"),
                    format!("`bits` goes with mode \"bitflip\", not {m:?}"),
                ))
            }
            "truncate" => CorruptMode::Truncate,
            "garbage" => CorruptMode::Garbage,
            other => {
                return Err(bad(
                    key("mode"),
                    format!(
                    "unknown corrupt mode {other:?}: use \"bitflip\", \"truncate\" or \"garbage\""
                ),
                ))
            }
        })
    }

    /// Simulated time a restarted node is down: none for the plant (the run's clock) and the
    /// recorder (off the loop, it starts again at once into a new segment).
    fn restart_seconds(&self, index: usize, h: f64, duration: f64) -> Result<f64, Bad> {
        let key = fault_key(index, "seconds");
        match (self.node.as_deref(), self.seconds) {
            (Some("plant" | "recorder"), None | Some(0.0)) => Ok(0.0),
            (Some("plant"), Some(v)) => Err(bad(key, format!("{v}: the plant is the run's clock, so no simulated time passes while it restarts (the run stands still until the new plant is back): leave `seconds` out"))),
            (Some("recorder"), Some(v)) => Err(bad(key, format!("{v}: a restarted recorder starts again at once and writes a new segment (it fills the gap from the publishers' caches): leave `seconds` out"))),
            (_, Some(v)) if v.is_finite() && v >= h && v <= duration => Ok(v),
            (_, Some(v)) => Err(bad(key, format!("must be at least one step (h = {h} s) and at most the run ({duration} s) of simulated time, got {v}"))),
            (_, None) => Err(bad(key, "missing: a restart fault needs `seconds` (simulated time the node is down)")),
        }
    }

    /// The window's end, checked with its start: inside the run, not at step 0 (every node
    /// starts from a real first message: the observer from measurement 0, the controller
    /// from estimate 0).
    fn window(&self, kind: &FaultKind, index: usize, h: f64, duration: f64) -> Result<f64, Bad> {
        let key = |k: &str| fault_key(index, k);
        if !(self.start.is_finite() && self.start >= h) {
            return Err(bad(
                key("start"),
                format!(
                    "must be at least one step (h = {h} s) into the run, got {}",
                    self.start
                ),
            ));
        }
        let end = match (kind, self.end) {
            (FaultKind::Kill, _) => duration,
            // A plant or recorder restart takes no simulated time: its window is one step.
            (FaultKind::Restart { .. }, _)
                if matches!(self.node.as_deref(), Some("plant" | "recorder")) =>
            {
                self.start + h
            }
            (FaultKind::Pause { seconds } | FaultKind::Restart { seconds }, _) => {
                self.start + seconds
            }
            (_, Some(end)) => end,
            (_, None) => {
                return Err(bad(
                    key("end"),
                    "missing: every link and value fault needs `end` (s of simulated time)",
                ))
            }
        };
        if !(end.is_finite() && end > self.start) {
            return Err(bad(
                key("end"),
                format!("must be after start = {} s, got {end}", self.start),
            ));
        }
        if self.start >= duration {
            return Err(bad(
                key("start"),
                format!(
                    "must be before the end of the run ({duration} s), got {}",
                    self.start
                ),
            ));
        }
        Ok(end)
    }

    fn topic(&self, index: usize) -> Result<Option<Topic>, Bad> {
        let Some(name) = self.topic.as_deref() else {
            return Ok(None);
        };
        FAULTABLE
            .iter()
            .copied()
            .find(|t| t.suffix() == name)
            .map(Some)
            .ok_or_else(|| {
                let names: Vec<&str> = FAULTABLE.iter().map(|t| t.suffix()).collect();
                bad(
                    fault_key(index, "topic"),
                    format!("{name:?} is not a topic a fault can act on: use one of {names:?}"),
                )
            })
    }

    /// The node of a process fault.
    fn process_node(&self, kind: &FaultKind, index: usize) -> Result<Node, Bad> {
        let key = fault_key(index, "node");
        let Some(name) = self.node.as_deref() else {
            return Err(bad(
                key,
                format!("missing: a {} fault needs `node`", self.kind),
            ));
        };
        match (Node::from_name(name), kind) {
            (Some(n @ (Node::Observer | Node::Controller)), FaultKind::Kill | FaultKind::Restart { .. }) => Ok(n),
            (Some(n @ (Node::Plant | Node::Recorder)), FaultKind::Restart { .. }) => Ok(n),
            (Some(Node::Plant), FaultKind::Kill) => Err(bad(key, "the plant is the run's clock: killing it for good ends the run (restart it: kind = \"restart\", or kill the observer or the controller)")),
            (Some(n @ (Node::Plant | Node::Observer | Node::Controller | Node::Recorder)), FaultKind::Pause { .. }) => Ok(n),
            _ => Err(bad(key, format!("{name:?}: a kill takes \"observer\" or \"controller\", a restart also \"plant\" or \"recorder\", a pause also \"plant\" or \"recorder\""))),
        }
    }
}

/// A loop node named by `from` or `to`.
fn loop_node(index: usize, field: &str, v: Option<&str>) -> Result<Option<Node>, Bad> {
    match v {
        None => Ok(None),
        Some(name) => match Node::from_name(name) {
            Some(n @ (Node::Plant | Node::Observer | Node::Controller)) => Ok(Some(n)),
            _ => Err(bad(fault_key(index, field), format!("{name:?} is not a loop node: use \"plant\", \"observer\" or \"controller\" (the trace and the recorder always get what was sent)"))),
        },
    }
}

/// A link or value fault's links, checked: a value fault acts on the plant's measurements;
/// a link fault must match some link.
fn links_of(fault: Fault) -> Result<Fault, Bad> {
    let key = |k: &str| fault_key(fault.index, k);
    let (topic, from) = (fault.topic, fault.from);
    if fault.kind.is_value() {
        if topic.is_some_and(|t| t != Topic::Measurement) || from.is_some_and(|n| n != Node::Plant)
        {
            return Err(bad(key("topic"), format!("a {} fault changes measurements: leave `topic` and `from` out or use \"plant/measurement\" and \"plant\"", fault.kind.name())));
        }
        return Ok(Fault {
            topic: Some(Topic::Measurement),
            from: Some(Node::Plant),
            ..fault
        });
    }
    let any = FAULTABLE.iter().any(|&t| {
        Node::ALL
            .iter()
            .any(|&a| Node::ALL.iter().any(|&b| fault.on_link(t, a, b)))
    });
    if !any {
        return Err(bad(
            key("topic"),
            format!(
                "no link matches {}: nothing would be faulted (who publishes and who receives {}?)",
                fault.link_name(),
                topic.map(|t| t.suffix()).unwrap_or("it")
            ),
        ));
    }
    Ok(fault)
}

#[cfg(test)]
mod tests {
    use crate::{Scenario, DEFAULT_CHECKPOINT_EVERY};

    const BASE: &str = include_str!("../../scenarios/paper-circle.toml");

    fn parse(extra: &str) -> Result<Scenario, String> {
        Scenario::from_toml(&format!("{BASE}\n{extra}"), "t.toml").map_err(|e| e.to_string())
    }

    /// Every declared kind has its parser: with only `kind` and `start` each one parses or
    /// names what is missing, never panics and is never "unknown".
    #[test]
    fn every_declared_kind_is_parsed() {
        for spec in super::KINDS {
            let node = if spec.process {
                "node = \"observer\"\n"
            } else {
                ""
            };
            let text = format!(
                "[[faults]]\nkind = \"{}\"\nstart = 100.0\n{node}",
                spec.name
            );
            match parse(&text) {
                Ok(s) => assert_eq!(s.faults.faults[0].kind.name(), spec.name),
                Err(e) => {
                    assert!(!e.contains("unknown fault kind"), "{e}");
                    assert!(e.contains("faults.0."), "{e}");
                }
            }
        }
        let names = super::KindSpec::names();
        assert_eq!(names.split(", ").count(), 15, "{names}");
    }

    #[test]
    fn every_fault_kind_of_the_catalogue_parses_with_its_window_in_steps() {
        let s =
            parse("[[faults]]\nkind = \"drop\"\nstart = 300.0\nend = 330.0\nprobability = 0.5\n")
                .unwrap();
        let f = &s.faults.faults[0];
        assert_eq!((f.first_step, f.end_step), (6000, 6600));
        assert!(f.active(6000) && f.active(6599) && !f.active(6600) && !f.active(5999));
        // Loss on the command link only reaches the plant.
        let p = parse("[[faults]]\nkind = \"partition\"\nstart = 1.0\nend = 2.0\ntopic = \"controller/command\"\n").unwrap();
        assert_eq!(p.faults.for_receiver(protocol::Node::Plant).len(), 1);
        assert!(p.faults.for_receiver(protocol::Node::Observer).is_empty());
        assert!(
            p.faults.for_receiver(protocol::Node::Recorder).is_empty(),
            "sinks are never faulted"
        );
    }

    #[test]
    fn bad_faults_are_named_with_their_line_and_key() {
        let cases = [
            ("[[faults]]\nkind = \"teleport\"\nstart = 1.0\nend = 2.0\n", "key `faults.0.kind`: unknown fault kind \"teleport\""),
            ("[[faults]]\nkind = \"drop\"\nstart = 1.0\nend = 2.0\nprobability = 1.5\n", "key `faults.0.probability`: must be a probability in [0, 1], got 1.5"),
            ("[[faults]]\nkind = \"drop\"\nstart = 1.0\nend = 2.0\nprobability = 0.1\nbits = 3\n", "a drop fault has no `bits` (it takes: probability)"),
            ("[[faults]]\nkind = \"drop\"\nstart = 0.0\nend = 2.0\nprobability = 0.1\n", "must be at least one step (h = 0.05 s) into the run"),
            ("[[faults]]\nkind = \"delay\"\nstart = 1.0\nend = 2.0\n", "a delay needs exactly one of `steps` (lockstep, exact) or `ms` (real time)"),
            ("[[faults]]\nkind = \"drop\"\nstart = 1.0\nend = 2.0\nprobability = 0.1\ntopic = \"controller/guidance\"\n", "\"controller/guidance\" is not a topic a fault can act on"),
            ("[[faults]]\nkind = \"drop\"\nstart = 1.0\nend = 2.0\nprobability = 0.1\nfrom = \"observer\"\ntopic = \"controller/command\"\n", "no link matches controller/command observer→*"),
            ("[[faults]]\nkind = \"kill\"\nstart = 1.0\nnode = \"plant\"\n", "the plant is the run's clock"),
            ("[[faults]]\nkind = \"restart\"\nstart = 1.0\nnode = \"controller\"\n", "a restart fault needs `seconds`"),
            ("[[faults]]\nkind = \"kill\"\nstart = 1.0\nend = 3.0\nnode = \"observer\"\n", "a kill fault acts on a process: it takes `node` and `start`, no `end`"),
            ("[[faults]]\nkind = \"restart\"\nstart = 1.0\nnode = \"plant\"\nseconds = 5.0\n", "key `faults.0.seconds`: 5: the plant is the run's clock, so no simulated time passes while it restarts"),
            ("[supervisor]\nrestart = { trace = \"on-failure\" }\n", "key `supervisor.restart.trace`: \"trace\" is not a node the launcher restarts"),
            ("[[faults]]\nkind = \"restart\"\nstart = 1.0\nnode = \"recorder\"\nseconds = 2.0\n", "a restarted recorder starts again at once and writes a new segment"),
            ("[supervisor]\non_node_loss = \"panic\"\n", "key `supervisor.on_node_loss`: \"panic\""),
        ];
        // A plant restart is planned at its start step and loses nothing (no outage).
        let p = parse("[[faults]]\nkind = \"restart\"\nstart = 300.0\nnode = \"plant\"\n").unwrap();
        assert_eq!(p.faults.plant_restarts(), vec![6000]);
        assert!(p.faults.outages().is_empty());
        assert!(p.faults.plant_may_restart());
        assert_eq!(p.checkpoint_every, DEFAULT_CHECKPOINT_EVERY);
        let p = parse("[supervisor]\nrestart = { plant = \"on-failure\" }\n").unwrap();
        assert!(p.faults.plant_restarts().is_empty() && p.faults.plant_may_restart());
        assert_eq!(p.checkpoint_every, DEFAULT_CHECKPOINT_EVERY);
        assert_eq!(
            parse("").unwrap().checkpoint_every,
            0,
            "no checkpoints by default"
        );
        let runtime = |keys: &str, extra: &str| {
            let base = BASE.replacen("[runtime]", &format!("[runtime]\n{keys}"), 1);
            Scenario::from_toml(&format!("{base}\n{extra}"), "t.toml")
                .map_err(|e| e.to_string())
                .unwrap_err()
        };
        let err = runtime("checkpoint_every = 7000", "");
        assert!(
            err.contains("key `runtime.checkpoint_every`: 7000 steps is more than the 6000"),
            "{err}"
        );
        let err = runtime(
            "checkpoint_every = 0",
            "[supervisor]\nrestart = { plant = \"on-failure\" }\n",
        );
        assert!(
            err.contains("key `runtime.checkpoint_every`: 0 with a plant that may restart"),
            "{err}"
        );
        for (extra, want) in cases {
            let err = parse(extra).unwrap_err();
            assert!(err.contains(want), "{extra}\n→ {err}\nwant {want}");
            assert!(err.starts_with("t.toml:"), "{err}");
        }
        // The line of the offending key.
        let err = parse("[[faults]]\nkind = \"drop\"\nstart = 1.0\nend = 2.0\nprobability = 1.5\n")
            .unwrap_err();
        let line = BASE.lines().count() + 1 + 5;
        assert!(err.starts_with(&format!("t.toml:{line}:")), "{err}");
    }
}

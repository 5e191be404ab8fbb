//! Message bodies, grouped by link. Every body travels inside an
//! [`Envelope`](crate::wire::Envelope) that carries the step index k and t_k.
//!
//! Field order is wire format (see [`crate::wire`]).

use serde::{Deserialize, Serialize};

// ---------------------------------------------------------------- plant → observer, controller

/// What the plant's sensors give at t_k: η = (x, y, ψ) and ν_r = (u_r, v_r, r)
/// (Section IV-D: position, heading and relative velocity are measured).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Measurement {
    /// North position x, m.
    pub x: f64,
    /// East position y, m.
    pub y: f64,
    /// Heading ψ from north towards east, rad (not wrapped: it is the integral of r).
    pub psi: f64,
    /// Relative surge velocity u_r, m/s.
    pub u_r: f64,
    /// Relative sway velocity v_r, m/s.
    pub v_r: f64,
    /// Yaw rate r, rad/s.
    pub r: f64,
}

// ---------------------------------------------------------------- plant → recorder/analysis

/// Ground truth at t_k, for analysis only: no controller or observer may read it.
/// The state (x … r) equals the measurement while sensors are perfect.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Truth {
    /// True north position x, m.
    pub x: f64,
    /// True east position y, m.
    pub y: f64,
    /// True heading ψ, rad.
    pub psi: f64,
    /// True u_r, m/s.
    pub u_r: f64,
    /// True v_r, m/s.
    pub v_r: f64,
    /// True r, rad/s.
    pub r: f64,
    /// True current V_x (north), m/s.
    pub current_x: f64,
    /// True current V_y (east), m/s.
    pub current_y: f64,
    /// Thrust T applied over [t_{k-1}, t_k] after the plant's saturation, N.
    pub thrust: f64,
    /// Rudder angle δ applied over [t_{k-1}, t_k] after the plant's saturation, rad.
    pub rudder: f64,
    /// The plant clipped the commanded T.
    pub thrust_saturated: bool,
    /// The plant clipped the commanded δ.
    pub rudder_saturated: bool,
    /// The command applied over [t_{k-1}, t_k] was not the controller's of step k−1: held
    /// from an earlier step, or the safe command (a deadline miss in real time, a command
    /// lost or rejected, a controller gone; `[fault_layer] hold_steps`).
    pub command_held: bool,
    /// The environmental disturbance (`[disturbance]`: wind and waves) on the ship over
    /// [t_k, t_k+1]: surge force X, N; sway force Y, N; yaw moment N, N·m.
    pub disturbance_x: f64,
    pub disturbance_y: f64,
    pub disturbance_n: f64,
}

// ---------------------------------------------------------------- observer → controller

/// Current estimate for step k, saturated per Assumption 8 (Remark 6: after the loop).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Estimate {
    /// x̂, m.
    pub x_hat: f64,
    /// ŷ, m.
    pub y_hat: f64,
    /// V̂_x after saturation, m/s.
    pub vx_hat: f64,
    /// V̂_y after saturation, m/s.
    pub vy_hat: f64,
    /// d/dt of the saturated V̂_x at t_k, m/s².
    pub vx_hat_dot: f64,
    /// d/dt of the saturated V̂_y at t_k, m/s².
    pub vy_hat_dot: f64,
    /// The saturation √(V̂_x²+V̂_y²) ≤ V_max was active.
    pub saturated: bool,
}

// ---------------------------------------------------------------- controller → plant

/// Actuator command for [t_k, t_{k+1}], held constant (zero-order hold).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Command {
    /// Thrust T after the controller's saturation, N.
    pub thrust: f64,
    /// Rudder angle δ after the controller's saturation, rad.
    pub rudder: f64,
    /// Surge control τ_u of (13) before saturation, m/s².
    pub tau_u: f64,
    /// Yaw control τ_r of (14) before saturation, rad/s².
    pub tau_r: f64,
    /// T was clipped to its limits.
    pub thrust_saturated: bool,
    /// δ was clipped to its limits.
    pub rudder_saturated: bool,
}

// ---------------------------------------------------------------- controller → recorder/analysis

/// Guidance internals at step k.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Guidance {
    /// Path variable s (arc length), m.
    pub s: f64,
    /// ṡ from the update law (8), m/s.
    pub s_dot: f64,
    /// Along-track error x_b/f, m.
    pub x_bf: f64,
    /// Cross-track error y_b/f, m.
    pub y_bf: f64,
    /// Path heading ψ_f(s), rad.
    pub psi_f: f64,
    /// Desired heading ψ_d = ψ_ref of (9), rad (continuous, not wrapped).
    pub psi_d: f64,
    /// ψ̇_d, rad/s.
    pub psi_d_dot: f64,
    /// ψ̈_d, rad/s².
    pub psi_d_ddot: f64,
    /// g of (10)–(12) (ERRATA E2), m; under ILOS σ y_int (m), under ALOS β̂ (rad).
    pub g: f64,
    /// Path curvature κ(s), 1/m.
    pub kappa: f64,
}

// ---------------------------------------------------------------- any node → everyone

/// The kind of a run event.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    PartialOrd,
    Ord,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    /// A command did not arrive before its deadline; the plant held the last one.
    DeadlineMiss,
    /// Bytes on a topic could not be decoded.
    DecodeError,
    /// A node's liveliness token appeared.
    NodeJoined,
    /// A node's liveliness token disappeared.
    NodeLeft,
    /// A message arrived for a step that is already past.
    StaleMessage,
    /// An actuator command was clipped.
    Saturation,
    /// The fault layer applied a fault to a message this node received.
    Fault,
    /// The node runs on held or predicted inputs (its input was lost or not usable).
    Degraded,
    /// The node has fresh inputs again after running degraded.
    Recovered,
}

impl EventKind {
    /// Stable snake_case name for logs and reports.
    pub fn name(self) -> &'static str {
        match self {
            EventKind::DeadlineMiss => "deadline_miss",
            EventKind::DecodeError => "decode_error",
            EventKind::NodeJoined => "node_joined",
            EventKind::NodeLeft => "node_left",
            EventKind::StaleMessage => "stale_message",
            EventKind::Saturation => "saturation",
            EventKind::Fault => "fault",
            EventKind::Degraded => "degraded",
            EventKind::Recovered => "recovered",
        }
    }
}

/// Something worth recording that is not a sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Event {
    /// What happened.
    pub kind: EventKind,
    /// The node reporting it.
    pub node: crate::Node,
    /// Human-readable detail (for people: tools read the typed fields).
    pub detail: String,
    /// For a `fault` event: which fault of the scenario acted on which link.
    pub fault: Option<FaultNote>,
    /// The node the event is about when it is not the reporter: the one that left or joined.
    pub about: Option<crate::Node>,
}

/// The typed account of one fault applied: by a fault layer to one message, or by the
/// launcher to a process. What the fault report counts by (a window by `index`, so two
/// faults of one kind on one link stay apart).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct FaultNote {
    /// The fault's position in the scenario's `[[faults]]` (0-based).
    pub index: u32,
    /// Its kind, as the scenario names it (`drop`, `delay`, `bias`, `restart`, …).
    pub kind: String,
    /// The topic of the message it acted on (`None`: a process fault).
    pub topic: Option<crate::Topic>,
    /// The node that published the message (`None`: a process fault).
    pub from: Option<crate::Node>,
    /// The node that was to receive the message (the one reporting the event), or the
    /// process the launcher acted on.
    pub to: crate::Node,
}

// ---------------------------------------------------------------- plant → everyone

/// Why a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum EndReason {
    /// The scenario's duration was reached.
    Completed,
    /// The user asked for a stop (Ctrl-C).
    Stopped,
    /// A node failed or left; see the events.
    Failed,
}

/// Published once by the plant after its last measurement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct EndOfRun {
    /// Number of measurements the plant published (steps 0..steps).
    pub steps: u64,
    /// Number of commands that missed their deadline and were held.
    pub deadline_misses: u64,
    /// Wall time the lockstep plant spent waiting for a lagging sink, recorder or trace sink (flow control:
    /// the plant's `RECORDER_LAG_LIMIT`), ms.
    pub recorder_wait_ms: u64,
    /// Why the run ended.
    pub reason: EndReason,
}

// ---------------------------------------------------------------- launcher/plant → nodes (query)

/// The scenario as served on the scenario queryable: the TOML text itself, so that every
/// node parses exactly the same file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ScenarioText {
    /// Where the text came from (file name), for error messages.
    pub origin: String,
    /// The TOML source.
    pub toml: String,
}

/// A launcher → node request to stop early (Ctrl-C). An empty struct (zero bytes in
/// postcard, `{}` in JSON).
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema,
)]
pub struct StopRequest {}

// ---------------------------------------------------------------- sink → a node's cache (query)

/// A sink's request to a node's publication cache (`cosim/<run>/cache/<node>`): the
/// envelopes it published on one of its keys with these sequence numbers, exactly as they
/// went out. How a recorder fills the gaps a partition or a full queue left.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct CacheRequest {
    /// Key expression suffix after `cosim/<run>/` (e.g. `controller/command`).
    pub key: String,
    /// Sequence numbers wanted, ascending.
    pub seqs: Vec<u64>,
    /// Also every envelope of step `from_step` or later, in the order published (how a
    /// restarted plant gets the commands it had not applied: it knows their steps, not the
    /// controller's sequence numbers).
    #[serde(default)]
    pub from_step: Option<u64>,
}

/// A node's answer to a [`CacheRequest`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct CacheReply {
    /// Whose numbering the cache holds (the envelopes' `sender`: a restarted node is a new
    /// incarnation with a cache of its own; a plant that went on from a checkpoint keeps its
    /// predecessor's numbering).
    pub incarnation: u64,
    /// The payloads found (postcard envelopes as published), ascending by sequence number.
    pub frames: Vec<Vec<u8>>,
    /// The oldest sequence number the cache still holds on that key (`None`: it holds
    /// nothing there): a wanted one below it is gone for good.
    pub oldest: Option<u64>,
}

/// The launcher's question to the recorder (`cosim/<run>/recorded`) before it replaces the
/// plant at a planned restart: does the recording hold every message the sender of numbering
/// `numbering` published, `counts` per key? What the recorder does with the counts is
/// [`RecordedWant`]; it answers with a [`RecordedReply`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct RecordedRequest {
    /// The sender's numbering (its envelopes' `sender`).
    pub numbering: u64,
    /// Messages published per key (suffixes after `cosim/<run>/`).
    pub counts: Vec<KeyCount>,
    pub want: RecordedWant,
}

/// What a [`RecordedRequest`]'s counts are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub enum RecordedWant {
    /// Only count what has not arrived yet: the sender goes on (the lockstep plant's flow
    /// control: how far the recorder lags).
    Count,
    /// The counts are due, the sender publishes no more (a plant at its planned restart, a
    /// crashing process): fetch what is missing from its cache now.
    Due,
    /// The sender published at least this many and may go on until it dies (a planned
    /// kill): fetch what is missing below them now; they are a floor, not what is due.
    AtLeast,
}

/// The recorder's answer to a [`RecordedRequest`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct RecordedReply {
    /// Messages of those keys the recording still lacks (0: all in).
    pub missing: u64,
}

/// The plant's whole state before measurement k (the envelope's step): what a new plant
/// process needs to go on from step k exactly as the one before it would have
/// (`[runtime] checkpoint_every`; a restarted plant fetches the newest from the launcher).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Checkpoint {
    /// The ship and its environment at t_k. (Boxed, the same on the wire: every decoded
    /// message is as large as the largest, and the in-memory loops spent a tenth of a step
    /// moving them.)
    pub ship: Box<ShipState>,
    /// The newest command received (zero-order hold) and its step (`None`: none yet).
    pub last_command: Command,
    pub last_command_step: Option<u64>,
    /// Steps in a row without a fresh command.
    pub holding: u64,
    /// The safe command is applied (the newest command is older than `hold_steps`).
    pub safe: bool,
    /// Deadline misses so far.
    pub deadline_misses: u64,
    /// Measurements published so far (k).
    pub published: u64,
    /// Messages the plant process published per key so far (its next sequence numbers, this
    /// checkpoint not included): a new process goes on numbering from there, so the
    /// recorder sees one sender without gaps or repeats.
    pub sent: Vec<KeyCount>,
    /// Faults its fault layer applied so far (the `Done` tally's count goes on from it).
    pub faults_applied: u64,
}

/// The simulated ship's state at t_k (the plant library's, field by field).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ShipState {
    /// [x, y, ψ, u_r, v_r, r] in m, m, rad, m/s, m/s, rad/s.
    pub eta_nu: [f64; 6],
    /// True current (V_x, V_y) over [t_k, t_k+1], m/s.
    pub current: [f64; 2],
    /// Gauss–Markov current state: speed, m/s, and direction, rad.
    pub markov: [f64; 2],
    /// Disturbance τ_env = (X, Y, N) over [t_k, t_k+1]: N, N, N·m.
    pub tau_env: [f64; 3],
    /// Thrust T, N, and rudder δ, rad, applied over [t_k-1, t_k].
    pub applied: [f64; 2],
    /// The plant clipped T, δ; the command was held.
    pub thrust_saturated: bool,
    pub rudder_saturated: bool,
    pub command_held: bool,
}

// ---------------------------------------------------------------- any node → everyone (last)

/// How many messages a node published on one of its keys.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct KeyCount {
    /// Key expression suffix after `cosim/<run>/` (e.g. `controller/command`).
    pub key: String,
    /// Messages published on it (its next sequence number).
    pub messages: u64,
}

/// When a node received messages of the loop, on its own clock, published in batches: what
/// turns the publish times of the envelopes (`Envelope::wall_ns`, the sender's clock) into
/// one-way times per link (`cosim report`). On one host the two clocks are one; across hosts
/// a one-way time also holds the offset between the hosts' clocks, which the report
/// estimates from the two directions of a link pair.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Receipts {
    /// The receiving node's host name (`""` if unknown): one-way times compare one clock
    /// only between nodes whose host is the same.
    pub host: String,
    /// The messages received since the last batch, in the order they were taken.
    pub entries: Vec<Receipt>,
}

/// One message received, named as its envelope names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Receipt {
    pub topic: crate::Topic,
    pub from: crate::Node,
    /// The envelope's `sender` and `seq`: which message, of which process's numbering.
    pub sender: u64,
    pub seq: u64,
    pub step: u64,
    /// When the transport handed it to the node (zenoh's callback), ns since the Unix epoch.
    pub arrived_ns: u64,
    /// When the node's loop took it from its inbox and decoded it, ns since the Unix epoch.
    pub taken_ns: u64,
}

/// A node's last message of a run, after all its data: how many messages it published on
/// each key, so that a recorder knows what was due and the end of a run can wait for it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Done {
    /// Messages published per key, this one excluded.
    pub published: Vec<KeyCount>,
    /// Faults this node's fault layer applied to what it received (each one was published
    /// as a `fault` event).
    pub faults: u64,
}

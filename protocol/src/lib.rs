//! Everything that crosses the network, and nothing else.
//!
//! Owns: the message bodies ([`messages`], grouped by link), the topics and the one pairing of
//! topic and body type ([`topics`]: [`Message`], [`Data`]), the versioned envelope and the one
//! postcard codec ([`wire`]), the key expressions ([`keys`]), the parameter types and the
//! narrow per-node configurations ([`config`]) and the step protocol (below).
//! Must not: do I/O, know about zenoh, read scenario files (crate `scenario`), or contain
//! equations.
//!
//! # Step protocol (lockstep)
//!
//! Let h be the control sample time and t_k = k h, k = 0 … N with N = duration / h.
//!
//! 1. The plant publishes `Measurement` k (η, ν_r at t_k) and `Truth` k.
//! 2. The observer, on `Measurement` k: if k = 0 it first publishes `Estimate` 0 (its initial
//!    state); then it advances its exact discretisation over [t_k, t_k+1] with measurement k
//!    held and publishes `Estimate` k+1 (k < N). The estimate for step k+1 thus depends on
//!    measurements up to k only, and reaches the controller while the plant is still working
//!    on step k: the observer is off the critical path (pipelined).
//! 3. The controller, once it holds `Measurement` k and `Estimate` k, computes guidance and
//!    control for step k, publishes `Guidance` k and `Command` k, and advances s by one
//!    explicit Euler step of the update law (8).
//! 4. The plant, on `Command` k (k < N), integrates [t_k, t_k+1] with RK4 substeps holding
//!    the command (zero-order hold) and publishes `Measurement` k+1. After measurement N
//!    (and command N, which is computed for the trace but not applied) it publishes `EndOfRun`.
//! 5. End: every node, after its last data, publishes [`Done`] with the number of messages it
//!    published per key, then stays until the sinks (`trace`, `recorder`) have left. A sink
//!    leaves once it holds the `Done` of every node it saw (or that node left), so it knows
//!    what was due and nothing in flight is cut off by the end of the run.
//!
//! In real-time mode the plant publishes `Measurement` k+1 at wall time (k+1) h / RTF
//! whether or not `Command` k arrived; if it did not, the plant holds the previous command,
//! counts a deadline miss and publishes an `Event`.
//!
//! # Missing, late, duplicated, out-of-order and corrupt input
//!
//! What each node does (the fault layer of `bus::faults` injects all of these; see
//! `scenarios/faults/README.md`):
//!
//! - **Corrupt bytes**: every envelope ends with a CRC-32 ([`wire`]), so a damaged message is
//!   a [`CodecError`] (`Checksum`, `Malformed`, `TrailingBytes`, `Version`), never a panic and
//!   never a wrong value; the receiving bus counts it and publishes a `decode_error` event.
//! - **Duplicates and stale messages** are recognised by their step: the plant takes command k
//!   only during step k, the observer measurement k only when it expects k, the controller a
//!   step's first input only (a later copy, or a copy after a lost notice, is ignored).
//!   Events: `stale_message`.
//! - **Lost in lockstep**: the receiver's fault layer knows when it took a message away and
//!   hands the node a *lost notice* for that step instead, so no node waits for what will not
//!   come and no wall-clock timeout is involved:
//!   - the **plant** holds the last command it got (zero-order hold) for up to
//!     `[fault_layer] hold_steps` steps in a row (default 20 = 1 s), then applies the safe
//!     command: zero thrust, rudder amidships. A late command newer than the one held becomes
//!     the one held. The same bound applies to deadline misses in real time.
//!   - the **observer** propagates its model over the step (prediction only: x̂ moves with
//!     the last relative-velocity term and V̂, V̂ stays) and publishes estimate k+1 as usual;
//!     a measurement with a quantity that is not available (NaN) is treated the same way.
//!   - the **controller** keeps the last estimate, and holds the last measurement (it does
//!     not predict; a quantity that is not available is held alone). It marks itself
//!     degraded (`degraded` / `recovered` events) while it runs on held inputs.
//! - **A node killed by the scenario** (`kind = "kill"`): from the kill step on every node
//!   treats its messages as lost, whether or not the process is already dead, and the plant
//!   expects its departure; the trace's columns of that node hold its last output before.
//! - **A node restarted by the scenario** (`kind = "restart"`): the same over the window
//!   [t_kill, t_kill + d); at the rejoin step K the plant waits until the old process has left
//!   and the new one (started with `--rejoin-step K`) sees every required node, then goes on.
//!   The new observer starts from measurement K (publishing estimate K and K+1), the new
//!   controller re-acquires s by projecting the measured position onto the path and, having no
//!   estimate of step K, takes V̂ = 0 for that step. So kill-and-restart is byte-identical run
//!   to run.
//! - **A node that leaves unplanned** (`node_left`) ends the run with an error naming it,
//!   unless the scenario says otherwise: with `[runtime] reconnect_timeout` the plant treats
//!   it as lost for that long (it holds the last command for `[fault_layer] hold_steps`, then
//!   applies the safe command) and goes on once it is back; `[supervisor]` restarts a crashed
//!   process (`restart = { <node> = "on-failure" }`, the plant from its checkpoint) or lets the
//!   run go on without it (`on_node_loss = "degrade"`).
//!
//! The in-process runner calls the same node libraries in exactly this order, so a lockstep
//! distributed run and an in-process run produce identical numbers.

pub mod config;
pub mod keys;
pub mod messages;
pub mod topics;
pub mod wire;

pub use config::{
    ControllerConfig, Current, CurrentVariation, Disturbance, GuidanceLaw, InitialState,
    ObserverConfig, PathSpec, PlantConfig, Sensors, VesselParams,
};
pub use keys::{Node, RunId};
pub use messages::*;
pub use topics::{Data, Message, Topic};
pub use wire::{
    decode, decode_envelope, decode_header, encode, header_len, seal, unseal, wall_ns, CodecError,
    Envelope, Header, CHECKSUM_LEN, WIRE_VERSION,
};

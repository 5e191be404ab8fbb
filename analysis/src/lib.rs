//! Offline analysis of runs: everything that reads what a run produced and says what it
//! means, free of the runtime (no zenoh, tokio or clap: `tests/tests/layout.rs`).
//!
//! Owns: the trace records and their CSV ([`record`]), the one set of metric definitions
//! ([`metrics`]: y_e, y_b/f, time to the path, current error), the run summary ([`summary`]),
//! a recorded run read once and reported ([`report`]) with its fault section
//! ([`faultreport`]), its step timeline ([`timeline`]) and its per-link latency
//! ([`latency`]), runs side by side ([`compare`]),
//! the figures ([`plots`]), and the sweep file with its tables and figures ([`sweep`]).
//! Must not: run a node or open a transport (the launcher, `cosim`, runs; a node's replay
//! from its recorded inputs runs its loop, so it is the launcher's: `cosim::replay`), contain
//! equations (they live in the node libraries and `vessel`).

pub mod compare;
pub mod faultreport;
pub mod latency;
pub mod metrics;
pub mod plots;
pub mod record;
pub mod report;
pub mod summary;
pub mod sweep;
pub mod timeline;

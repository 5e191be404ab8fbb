//! The launcher library behind the `cosim` binary.
//!
//! Owns: the in-process runner ([`inprocess`]), the trace records and CSV ([`record`]),
//! the run summary ([`metrics`]), the terminal progress line ([`progress`]), the offline
//! report of a recorded run ([`report`]) and its figures ([`plots`]).
//! Must not: contain equations (they live in the node libraries).

pub mod distributed;
pub mod inprocess;
pub mod metrics;
pub mod plots;
pub mod progress;
pub mod record;
pub mod report;

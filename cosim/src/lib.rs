//! The launcher library behind the `cosim` binary.
//!
//! Owns: the in-process runner ([`inprocess`]), the trace records and CSV ([`record`]),
//! the run summary ([`metrics`]) and the terminal progress line ([`progress`]).
//! Must not: contain equations (they live in the node libraries).

pub mod distributed;
pub mod inprocess;
pub mod metrics;
pub mod progress;
pub mod record;

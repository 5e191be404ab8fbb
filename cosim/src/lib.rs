//! The launcher library behind the `cosim` binary (whose subcommands live in `src/cli/`).
//!
//! Owns three products:
//! - **the online launcher**: the three ways to run a scenario — in one loop
//!   ([`inprocess`]), as processes over zenoh ([`distributed`]) and as threads over the
//!   in-memory transport ([`memory`]) — with the run's state machine ([`run`]), child
//!   supervision ([`children`]) and the trace sink ([`sink`]) the last two share; the
//!   terminal progress line ([`progress`]); certificates for mutual TLS ([`certs`]) and a
//!   zenoh router ([`router`]) for runs across hosts;
//! - **offline analysis**: the trace records and CSV ([`record`]), the metric definitions
//!   ([`metrics`]), the run summary ([`summary`]), the report of a recorded run ([`report`])
//!   with its fault section ([`faultreport`]) and figures ([`plots`]), runs side by side
//!   ([`compare`]) and a node's replay from its recorded inputs ([`replay`]);
//! - **experiments**: sweeps over a scenario's keys ([`sweep`]) and generated fault
//!   campaigns ([`campaign`]).
//!
//! Must not: contain equations (they live in the node libraries and `vessel`).

pub mod campaign;
pub mod certs;
pub mod children;
pub mod compare;
pub mod distributed;
pub mod faultreport;
pub mod inprocess;
pub mod memory;
pub mod metrics;
pub mod plots;
pub mod progress;
pub mod record;
pub mod replay;
pub mod report;
pub mod router;
pub mod run;
pub mod sink;
pub mod summary;
pub mod sweep;

//! The launcher library behind the `cosim` binary (whose subcommands live in `src/cli/`).
//!
//! Owns:
//! - **the online launcher**: the three ways to run a scenario — in one loop
//!   ([`inprocess`]), as processes over zenoh ([`distributed`]) and as threads over the
//!   in-memory transport ([`memory`]) — with the run's state machine ([`run`]), child
//!   supervision ([`children`]) and the trace sink ([`sink`]) the last two share, a run's
//!   trace taken from its recording ([`recorded`]); the terminal progress line
//!   ([`progress`]); certificates for mutual TLS ([`certs`]) and a zenoh router ([`router`])
//!   for runs across hosts;
//! - **runs that analyse**: a node's replay from its recorded inputs through its own loop
//!   ([`replay`]), sweeps run on every core ([`sweep::exec`]) and generated fault campaigns
//!   ([`campaign`]).
//!
//! The offline analysis (records, metrics, summary, report, fault report, compare, plots,
//! the sweep file, tables and figures) is the `analysis` crate's, re-exported here under the
//! same names.
//! Must not: contain equations (they live in the node libraries and `vessel`), or analysis
//! (it lives in `analysis`).

pub use analysis::{compare, faultreport, metrics, plots, record, report, summary};

pub mod campaign;
pub mod certs;
pub mod children;
pub mod distributed;
pub mod inprocess;
pub mod memory;
pub mod progress;
pub mod recorded;
pub mod replay;
pub mod router;
pub mod run;
pub mod sink;
pub mod sweep;

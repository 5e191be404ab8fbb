//! Our plant, observer and controller as FMI 2.0 co-simulation FMUs.
//!
//! Owns: the FMU variables of a role (the scenario keys of its node as parameters, its
//! messages' fields as inputs and outputs: [`fields`], [`units`]), the instance's state
//! machine over the node library ([`instance`]), `modelDescription.xml`
//! ([`description`]) and the `.fmu` archive ([`package`]); for a foreign FMU in a node role,
//! its description read leniently ([`read`]) and checked against the role's mapping onto our
//! fields ([`mapping`]).
//! Must not: hold unsafe code or C types (the `cosim-fmu-export` crate beside it has the C
//! entry points and nothing else), or depend on the runtime (zenoh, tokio).

pub mod description;
pub mod fields;
pub mod instance;
pub mod mapping;
pub mod master;
pub mod package;
pub mod read;
pub mod units;

pub use instance::{Causality, Instance, Mode, Role, Scalar, Variable};

/// What an FMU call or an export got wrong, and what to do.
#[derive(Debug, thiserror::Error)]
pub enum FmuError {
    #[error("{0}")]
    Scenario(#[from] scenario::ScenarioError),
    #[error("{origin}: {message}")]
    Text { origin: String, message: String },
    #[error("the controller's path: {0}")]
    Path(#[from] controller::PathError),
    #[error("parameter {name}: {message}")]
    Parameter { name: String, message: String },
    #[error("no variable has value reference {vr} (this FMU has {count}, 0 to {})", count.saturating_sub(1))]
    NoVariable { vr: u32, count: usize },
    #[error("{name} is a {is}, not a {asked}: use fmi2{call}{is}")]
    Type {
        name: String,
        is: &'static str,
        asked: &'static str,
        /// `Get` or `Set`.
        call: &'static str,
    },
    #[error("not supported: {0}")]
    Unsupported(&'static str),
    #[error("{0} is a null pointer (or text that is not UTF-8)")]
    NullArray(&'static str),
    #[error("{name} cannot be set: {why}")]
    NotSettable { name: String, why: &'static str },
    #[error("a communication step of {dt} s, but the FMU steps at h = {h} s: set the parameter time.h to the master's step")]
    Step { dt: f64, h: f64 },
    #[error("fmi2DoStep from t = {t} s, but the FMU is at t = {now} s: step from the last communication point")]
    Time { t: f64, now: f64 },
    #[error("{call} is not allowed in mode {mode:?}")]
    Mode {
        call: &'static str,
        mode: instance::Mode,
    },
    #[error("the .fmu archive: {0}")]
    Archive(String),
    #[error("internal error: {0}")]
    Internal(String),
}

/// The shipped scenario `name` (`paper-line.toml`) with its `extends` chain resolved, for
/// the tests.
#[cfg(test)]
pub(crate) fn shipped(name: &str) -> String {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios");
    match scenario::Source::read(&dir.join(name)) {
        Ok(s) => s.toml,
        Err(e) => panic!("{e}"),
    }
}

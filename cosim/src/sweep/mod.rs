//! `cosim sweep`: the sweep file, its tables and figures are `analysis::sweep`'s (re-exported
//! here); running its runs on every core is [`exec`]'s.

pub use analysis::sweep::*;

pub mod exec;

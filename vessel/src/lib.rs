//! The model every node library shares: the vessel, the paths and the jets.
//!
//! Owns: the 3-DOF maneuvering model (2)–(3) from M, C, D, B with X, Y, F_ur, F_r of the
//! Appendix ([`model`]), the desired paths (line, circle, waypoints with tangent arcs) and
//! their Serret-Frenet frames ([`path`]), the time-varying currents ([`current`]), seeded stateless draws ([`random`]), and second-order jets for exact time derivatives
//! ([`jet`]). All of it over the plain parameter types of `protocol::config`.
//! Must not: do I/O, know a node, a topic or a scenario file. Plant, controller and recorder
//! use it; it uses none of them.

pub mod current;
pub mod jet;
pub mod model;
pub mod path;
pub mod random;

pub use current::current_at;
pub use jet::Jet;
pub use model::VesselModel;
pub use path::{Path, PathError, PathJet, PathPoint};

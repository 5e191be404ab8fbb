//! The controller: everything between a measurement and an actuator command.
//!
//! Owns: the Serret-Frenet guidance and update law ([`guidance`]), the surge and yaw laws and
//! the mapping to T, δ ([`control`]). Paths, jets and the vessel model come from the shared
//! `vessel` crate. Built from a [`ControllerConfig`](protocol::ControllerConfig): its own
//! vessel model, the path, guidance and gains — the type has no current, so the controller
//! cannot be given the true one.
//! Must not: do I/O (the node package `controller/node` does), read the plant's truth (it sees
//! measurements and the observer's estimate only), or depend on another node library or the
//! runtime (zenoh, tokio, clap).
//!
//! # ψ̇_d and ψ̈_d
//!
//! ψ_d = ψ_ref of (9) depends on (x, y, s, v_r, V̂_x, V̂_y). Its time derivatives are taken
//! along the vessel's motion as the controller can estimate it (ERRATA E3): the observer's own
//! ground velocity x̂̇ = R(ψ) ν_r + V̂ + K1 (x − x̂) (V̂ alone is biased for as long as it
//! converges), with the observer's V̂̇ and V̂̈ = 0, by forward-mode differentiation with
//! second-order jets: no finite differences, no lag. The correction K1 (x − x̂) is left out when
//! it exceeds V_max (no current-estimate error can be that large: a fault) or while an input is
//! held. ṡ and s̈ come from the update law (8) the same way. ψ̈_d depends on ṙ through v̈_r, so
//! it is affine in ṙ (ERRATA E3); the yaw law is solved for ṙ exactly (two jet passes give the
//! affine coefficients). u̇_r is the model's prediction under the saturated thrust. Checked
//! against a central difference of the sampled ψ_d in `cosim/tests/paper.rs`.
//!
//! # The update law in discrete time
//!
//! s is advanced by explicit Euler of (8) over each control interval: s_{k+1} = s_k + h ṡ_k.
//! At a constant along-path speed the fixed point is the continuous one (x_b/f = 0).

pub mod control;
pub mod guidance;

pub use control::{wrap_angle, Controller};
pub use vessel::{Path, PathError};

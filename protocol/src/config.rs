//! What each node is built from: the plain parameter types of the model (vessel, path,
//! initial state) and one narrow configuration per node.
//!
//! Each node gets only what it may know, and the types hold it:
//! - [`PlantConfig`]: the true vessel, the true current and the initial state;
//! - [`ObserverConfig`]: the observer's gains, h and V_max (no initial state: it starts from
//!   the first measurement, ERRATA E6);
//! - [`ControllerConfig`]: the controller's own vessel model, the path, guidance and gains.
//!   It has no current: the controller cannot be built with the true current.
//!
//! The scenario file (crate `scenario`) resolves into these; the node libraries never see a
//! whole scenario.

use serde::{Deserialize, Serialize};

/// Vessel parameters of the 3-DOF model (2)–(3), SI units, rudder limits in rad.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VesselParams {
    /// m11 (mass + added mass in surge), kg.
    pub m11: f64,
    /// m22, kg.
    pub m22: f64,
    /// m23, kg·m.
    pub m23: f64,
    /// m33, kg·m².
    pub m33: f64,
    /// d11, kg/s.
    pub d11: f64,
    /// d22, kg/s.
    pub d22: f64,
    /// d23, kg·m/s.
    pub d23: f64,
    /// d32, kg·m/s.
    pub d32: f64,
    /// d33, kg·m²/s.
    pub d33: f64,
    /// b11, thrust to surge force (T in N).
    pub b11: f64,
    /// b22, rudder to sway force, N/rad.
    pub b22: f64,
    /// b32, rudder to yaw moment, N·m/rad.
    pub b32: f64,
    /// Lower thrust limit, N.
    pub thrust_min: f64,
    /// Upper thrust limit, N.
    pub thrust_max: f64,
    /// Lower rudder limit, rad.
    pub rudder_min: f64,
    /// Upper rudder limit, rad.
    pub rudder_max: f64,
}

impl VesselParams {
    /// The `moe2014` preset of ERRATA E5 (CyberShip-I-derived, diagonal M).
    pub fn moe2014() -> VesselParams {
        VesselParams {
            m11: 19.0,
            m22: 33.3567,
            m23: 0.0,
            m33: 4.2,
            d11: 4.0,
            d22: 12.5888,
            d23: 0.0,
            d32: -65.0,
            d33: 110.0,
            b11: 1.0,
            b22: 0.0,
            b32: 60.0,
            thrust_min: -60.0,
            thrust_max: 60.0,
            rudder_min: -35.0_f64.to_radians(),
            rudder_max: 35.0_f64.to_radians(),
        }
    }

    /// Look up a preset by name.
    pub fn preset(name: &str) -> Option<VesselParams> {
        match name {
            "moe2014" => Some(VesselParams::moe2014()),
            _ => None,
        }
    }
}

/// Names of the vessel presets, for error messages.
pub const VESSEL_PRESETS: &[&str] = &["moe2014"];

/// The desired path C.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum PathSpec {
    /// Straight line (23) through (origin_x, origin_y) with constant heading ψ_f.
    Line {
        /// Heading ψ_f, rad.
        psi_f: f64,
        /// Point at s = 0, north, m.
        origin_x: f64,
        /// Point at s = 0, east, m.
        origin_y: f64,
    },
    /// Circle (24): x_f = R cos(s/R) + C1, y_f = R sin(s/R) + C2, ψ_f = s/R + π/2.
    Circle {
        /// Radius R, m.
        radius: f64,
        /// Centre C1 (north), m.
        center_x: f64,
        /// Centre C2 (east), m.
        center_y: f64,
    },
    /// Straight legs between waypoints joined by circular arcs of radius `turn_radius`
    /// tangent to both legs: C¹ (continuous tangent), curvature 0 or ±1/turn_radius.
    Waypoints {
        /// Waypoints (north, east), m; the path starts at the first.
        points: Vec<[f64; 2]>,
        /// Radius of the arcs at the inner waypoints, m.
        turn_radius: f64,
    },
}

/// Initial state of the ship (ERRATA E6).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct InitialState {
    /// x(0), m.
    pub x: f64,
    /// y(0), m.
    pub y: f64,
    /// ψ(0), rad.
    pub psi: f64,
    /// u_r(0), m/s.
    pub u_r: f64,
    /// v_r(0), m/s.
    pub v_r: f64,
    /// r(0), rad/s.
    pub r: f64,
}

/// The true ocean current (constant and irrotational, Assumption 5), NED, m/s.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Current {
    /// V_x (north), m/s: the current at t = 0.
    pub v_x: f64,
    /// V_y (east), m/s.
    pub v_y: f64,
    /// How it changes in time (`[current] kind`); held over each control interval.
    pub variation: CurrentVariation,
}

/// A time-varying current (beyond the paper's Assumption 5). The plant holds the current
/// over each control interval [t_k, t_k+1] (like the command), so every kind is exact at the
/// steps and deterministic.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub enum CurrentVariation {
    /// The paper's constant current.
    #[default]
    Constant,
    /// (v_x, v_y) from t = `at` on.
    Step { at: f64, v_x: f64, v_y: f64 },
    /// V(t) = V(0) + (rate_x, rate_y) t, m/s².
    Linear { rate_x: f64, rate_y: f64 },
    /// V(t) = V(0) + amplitude sin(2π t / period) (cos direction, sin direction): a tide.
    Tidal {
        amplitude: f64,
        period: f64,
        /// rad
        direction: f64,
    },
    /// First-order Gauss–Markov processes on speed and direction (Fossen): ẋ = −μ (x − x₀) + w
    /// for each, x₀ the initial speed and direction, w white with σ, the speed kept within
    /// [0, max_speed]. Seeded; advanced once per control step.
    GaussMarkov {
        /// 1/s
        mu: f64,
        /// m/s/√s
        sigma_speed: f64,
        /// rad/√s
        sigma_direction: f64,
        /// m/s
        max_speed: f64,
        seed: u64,
    },
}

/// The plant: the true ship in the true current.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlantConfig {
    /// The true ship.
    pub vessel: VesselParams,
    /// The true current.
    pub current: Current,
    /// η(0), ν_r(0).
    pub initial: InitialState,
    /// Control sample time h (the zero-order-hold interval), s.
    pub h: f64,
    /// RK4 substeps per control interval.
    pub substeps: u32,
    /// What the plant's sensors add to the truth (`[sensors]`).
    pub sensors: Sensors,
    /// A bounded environmental force and moment on the ship (`[disturbance]`), or none.
    pub disturbance: Option<Disturbance>,
}

/// Wind and waves as first-order Gauss–Markov processes on the surge force, sway force and
/// yaw moment: ẋ = −μ x + w (σ per component), each kept within ±max. Seeded; advanced once
/// per control step and held over it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Disturbance {
    /// 1/s
    pub mu: f64,
    /// σ of w for X (N/√s), Y (N/√s) and N (N·m/√s).
    pub sigma: [f64; 3],
    /// Bounds of |X| (N), |Y| (N), |N| (N·m).
    pub max: [f64; 3],
    pub seed: u64,
}

/// The plant's sensors (`[sensors]`): Gaussian white noise per measured quantity, and a
/// position fix (a GNSS) only every `position_every` control steps — between fixes the
/// measurement's x and y are NaN ("no fix"). Every draw is a function of the seed, the step
/// and the quantity, so a run is the same in-process and distributed. All zero (every step
/// a fix): the exact measurements of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sensors {
    pub seed: u64,
    /// σ of x and y, m.
    pub sigma_pos: f64,
    /// σ of ψ, rad.
    pub sigma_psi: f64,
    /// σ of u_r and v_r, m/s.
    pub sigma_vel: f64,
    /// σ of r, rad/s.
    pub sigma_r: f64,
    /// A position fix at every `position_every`-th step (1: every step).
    pub position_every: u64,
}

impl Default for Sensors {
    fn default() -> Self {
        Sensors {
            seed: 1,
            sigma_pos: 0.0,
            sigma_psi: 0.0,
            sigma_vel: 0.0,
            sigma_r: 0.0,
            position_every: 1,
        }
    }
}

impl Sensors {
    /// Whether the sensors are exact and at the control rate (the paper).
    pub fn is_exact(&self) -> bool {
        self.sigma_pos == 0.0
            && self.sigma_psi == 0.0
            && self.sigma_vel == 0.0
            && self.sigma_r == 0.0
            && self.position_every <= 1
    }
}

/// The observer (6): its gains, sample time and the bound of Assumption 8.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ObserverConfig {
    /// k_x1, 1/s.
    pub k_x1: f64,
    /// k_y1, 1/s.
    pub k_y1: f64,
    /// k_x2, 1/s².
    pub k_x2: f64,
    /// k_y2, 1/s².
    pub k_y2: f64,
    /// Sample time h, s.
    pub h: f64,
    /// V_max of Assumption 8: the estimate leaving the observer is saturated to it, m/s.
    pub v_max: f64,
}

/// The controller: its own model of the ship, the path, guidance and gains. No current.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerConfig {
    /// The controller's model of the ship (may differ from the true one).
    pub vessel: VesselParams,
    /// The desired path C.
    pub path: PathSpec,
    /// Desired relative surge velocity U_rd, m/s.
    pub u_rd: f64,
    /// Lookahead Δ of (8)–(10), m.
    pub delta: f64,
    /// Surge gain k_ur, 1/s.
    pub k_ur: f64,
    /// Yaw gain k_ψ, 1/s².
    pub k_psi: f64,
    /// Yaw-rate gain k_r, 1/s.
    pub k_r: f64,
    /// Sample time h, s.
    pub h: f64,
    /// Initial path variable s(0), m.
    pub s0: f64,
    /// The observer's position gains K1 = diag(k_x1, k_y1) of (6), 1/s: the controller's
    /// ground-velocity estimate is the observer's own x̂̇ = R(ψ) ν_r + V̂ + K1 (x − x̂) (ERRATA E3).
    pub k_x1: f64,
    pub k_y1: f64,
    /// The guidance law that turns the path and the measurements into ψ_d.
    pub law: GuidanceLaw,
    /// Gain L (0 < L < 1) of a model-based velocity observer on u_r, v_r, r: ν̂ is predicted
    /// with the controller's model under its last command, then corrected by L (ν_meas − ν̂).
    /// 1: none (the paper's law on the raw measurements).
    pub velocity_gain: f64,
    /// The current bound V_max of Assumption 5, m/s: an innovation whose correction
    /// K1 (x − x̂) alone exceeds it cannot be a current-estimate error (a fault: a frozen
    /// estimate, a position spike) and is left out.
    pub v_max: f64,
}

/// The guidance law of the controller (`[controller] law`). Every law feeds the same surge
/// law (13) and yaw law (14); only ψ_d (and its derivatives) differ.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum GuidanceLaw {
    /// Moe et al. (2014): the update law (8) for s and ψ_ref of (9) with g of (10)–(12), fed
    /// by the observer's current estimate.
    Moe2014,
    /// Integral LOS (Børhaug, Pavlov and Pettersen 2008; Caharija et al. 2016):
    /// ψ_d = γ_p − atan((y + σ y_int)/Δ), ẏ_int = Δ y / ((y + σ y_int)² + Δ²), at the point
    /// of the path closest to the vessel. No observer input.
    Ilos {
        /// Integral gain σ, dimensionless (> 0).
        sigma: f64,
    },
    /// Adaptive LOS (Fossen 2023): ψ_d = γ_p − β̂ − atan(y/Δ), β̂̇ = γ Δ y / √(Δ² + y²), at
    /// the point of the path closest to the vessel. No observer input.
    Alos {
        /// Adaptation gain γ, 1/(m·s) (> 0).
        gamma: f64,
    },
}

impl GuidanceLaw {
    /// The name used in scenario files and reports.
    pub fn name(&self) -> &'static str {
        match self {
            GuidanceLaw::Moe2014 => "moe2014",
            GuidanceLaw::Ilos { .. } => "ilos",
            GuidanceLaw::Alos { .. } => "alos",
        }
    }
}

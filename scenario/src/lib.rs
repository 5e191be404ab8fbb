//! Scenario files (TOML), the resolved [`Scenario`], and the paper's assumptions checked on it.
//!
//! Owns: reading a scenario (unknown keys, wrong types and impossible values are errors that
//! name the file, the line and the key), splitting it into the narrow configuration of each
//! node ([`Scenario::plant`], [`Scenario::observer`], [`Scenario::controller`]), and the
//! Assumptions 5–10 of the paper ([`assumptions`]), which need the true ship and current.
//! Must not: be a dependency of a node library (a node is built from its configuration only),
//! do I/O beyond reading a scenario file.
//!
//! See `scenarios/paper-circle.toml` for a commented example of every field.

pub mod assumptions;
pub mod faults;
pub mod keys;
pub mod nodes;
pub mod source;

pub use faults::{CorruptMode, Fault, FaultKind, FaultPlan, Outage, Quantity};
pub use source::Source;

pub use protocol::config::{
    ControllerConfig, Current, InitialState, ObserverConfig, PathSpec, PlantConfig, VesselParams,
    VESSEL_PRESETS,
};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// A resolved, value-checked scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scenario {
    /// Scenario name (used for output file names).
    pub name: String,
    /// Simulated duration, s.
    pub duration: f64,
    /// Control and observer sample time h, s.
    pub h: f64,
    /// Plant RK4 substeps per control step (h / plant_substep).
    pub substeps: u32,
    /// The true ship, simulated by the plant.
    pub vessel: VesselParams,
    /// The controller's model of the ship (equal to `vessel` unless the file says otherwise).
    pub controller_vessel: VesselParams,
    /// True current V_x (north), m/s.
    pub current_x: f64,
    /// True current V_y (east), m/s.
    pub current_y: f64,
    /// Desired path.
    pub path: PathSpec,
    /// Desired relative surge velocity U_rd, m/s.
    pub u_rd: f64,
    /// Lookahead Δ of (8)–(10), m.
    pub delta: f64,
    /// Current bound V_max of Assumption 5/8, m/s.
    pub v_max: f64,
    /// Surge gain k_ur, 1/s.
    pub k_ur: f64,
    /// Yaw gain k_ψ, 1/s².
    pub k_psi: f64,
    /// Yaw-rate gain k_r, 1/s.
    pub k_r: f64,
    /// The controller's guidance law.
    pub law: protocol::GuidanceLaw,
    /// The controller's velocity-observer gain (1: none).
    pub velocity_gain: f64,
    /// The plant's sensors (`[sensors]`).
    pub sensors: protocol::Sensors,
    /// How the true current varies (`[current] kind`; the truth, for the plant only).
    pub current_variation: protocol::CurrentVariation,
    /// Wind and waves on the plant (`[disturbance]`).
    pub disturbance: Option<protocol::Disturbance>,
    /// Observer gain k_x1, 1/s.
    pub k_x1: f64,
    /// Observer gain k_y1, 1/s.
    pub k_y1: f64,
    /// Observer gain k_x2, 1/s².
    pub k_x2: f64,
    /// Observer gain k_y2, 1/s².
    pub k_y2: f64,
    /// Initial state η(0), ν_r(0).
    pub initial: InitialState,
    /// Initial path variable s(0), m.
    pub s0: f64,
    /// How long the plant waits for its peers before giving up, s.
    pub peer_timeout: f64,
    /// How long a lockstep node waits for one message before giving up, s.
    pub step_timeout: f64,
    /// How long a node whose link vanished may take to come back before its loss ends the
    /// run, s of wall time (0: at once). Meanwhile the plant holds, then applies the safe
    /// command; the others wait for the plant at least this long.
    pub reconnect_timeout: f64,
    /// The plant publishes its whole state every this many steps (`plant/checkpoint`), so
    /// that a new plant process can take over (0: never). Default: every
    /// [`DEFAULT_CHECKPOINT_EVERY`] steps when the plant may restart, else never.
    pub checkpoint_every: u64,
    /// The `[[faults]]` entries and the `[fault_layer]` settings.
    #[serde(skip)]
    pub faults: FaultPlan,
    /// Roles taken by a foreign FMU (`[nodes.<role>]`; none: our three nodes).
    #[serde(default, skip_serializing_if = "nodes::Nodes::is_empty")]
    pub nodes: nodes::Nodes,
}

/// Default `[runtime] checkpoint_every` when the plant may restart: 100 steps (5 s at the
/// paper's h). An unplanned restart replays the commands since the newest checkpoint.
pub const DEFAULT_CHECKPOINT_EVERY: u64 = 100;

/// The most steps between checkpoints: the commands since the newest one must still be in
/// the controller's publication cache (`bus::cache::CACHE_DEPTH` envelopes per key).
pub const MAX_CHECKPOINT_EVERY: u64 = 6000;

impl Scenario {
    /// Number of control steps k = 0..steps (the plant publishes steps + 1 measurements,
    /// t_0 … t_steps; commands are computed for k = 0..steps-1 plus one at the last sample).
    pub fn steps(&self) -> u64 {
        (self.duration / self.h).round() as u64
    }

    /// How long the nodes that follow the plant wait for a vanished plant, s of wall time:
    /// `reconnect_timeout`, or the peer timeout when a new plant process may take over
    /// (it fetches its checkpoint and waits for its peers like a plant at start-up).
    pub fn plant_grace(&self) -> f64 {
        if self.faults.plant_may_restart() {
            self.reconnect_timeout
                .max(self.peer_timeout + self.step_timeout)
        } else {
            self.reconnect_timeout
        }
    }

    /// What the plant may know: the true ship, the true current, the initial state.
    pub fn plant(&self) -> PlantConfig {
        PlantConfig {
            vessel: self.vessel,
            current: Current {
                v_x: self.current_x,
                v_y: self.current_y,
                variation: self.current_variation,
            },
            initial: self.initial,
            h: self.h,
            substeps: self.substeps,
            sensors: self.sensors,
            disturbance: self.disturbance,
        }
    }

    /// What the observer may know: its gains, h and V_max.
    pub fn observer(&self) -> ObserverConfig {
        ObserverConfig {
            k_x1: self.k_x1,
            k_y1: self.k_y1,
            k_x2: self.k_x2,
            k_y2: self.k_y2,
            h: self.h,
            v_max: self.v_max,
        }
    }

    /// What the controller may know: its own vessel model, the path, guidance and gains
    /// (never the true current).
    pub fn controller(&self) -> ControllerConfig {
        ControllerConfig {
            vessel: self.controller_vessel,
            path: self.path.clone(),
            u_rd: self.u_rd,
            delta: self.delta,
            k_ur: self.k_ur,
            k_psi: self.k_psi,
            k_r: self.k_r,
            h: self.h,
            s0: self.s0,
            k_x1: self.k_x1,
            k_y1: self.k_y1,
            v_max: self.v_max,
            law: self.law,
            velocity_gain: self.velocity_gain,
        }
    }

    /// Parse and check TOML text; `origin` (a file name) is used in error messages.
    pub fn from_toml(text: &str, origin: &str) -> Result<Scenario, ScenarioError> {
        let file: ScenarioFile = toml::from_str(text).map_err(|e| {
            let line = e.span().map(|s| line_of(text, s.start)).unwrap_or(0);
            let message = e.message().replace('\n', " ");
            let key = key_on_line(text, line);
            ScenarioError {
                origin: origin.to_string(),
                line,
                key,
                message,
            }
        })?;
        file.resolve().map_err(|(key, message)| ScenarioError {
            origin: origin.to_string(),
            line: line_of_key(text, &key),
            key,
            message,
        })
    }

    /// Read and check a scenario file, with its `extends` chain ([`Source`]).
    pub fn from_file(path: &std::path::Path) -> Result<Scenario, ScenarioError> {
        Source::read(path)?.parse()
    }
}

/// A scenario that cannot be used: file, line (1-based, 0 if unknown), key and what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct ScenarioError {
    pub origin: String,
    pub line: usize,
    pub key: String,
    pub message: String,
}

impl std::fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.origin)?;
        if self.line > 0 {
            write!(f, ":{}", self.line)?;
        }
        if !self.key.is_empty() {
            write!(f, ": key `{}`", self.key)?;
        }
        write!(f, ": {}", self.message)
    }
}

fn line_of(text: &str, byte: usize) -> usize {
    text[..byte.min(text.len())].matches('\n').count() + 1
}

/// The key written on a 1-based line (`a = 1` → "a", `[t]` → "t").
fn key_on_line(text: &str, line: usize) -> String {
    let Some(l) = line.checked_sub(1).and_then(|i| text.lines().nth(i)) else {
        return String::new();
    };
    let l = l.trim();
    if let Some(h) = l.strip_prefix('[') {
        return h.trim_end_matches(']').trim().to_string();
    }
    l.split('=').next().unwrap_or("").trim().to_string()
}

/// Line of a dotted key (`guidance.u_rd`) in the document, or of its nearest present parent.
fn line_of_key(text: &str, dotted: &str) -> usize {
    let path: Vec<String> = dotted.split('.').map(str::to_string).collect();
    source::find_key(text, &path).1
}

// ------------------------------------------------------------------------------------ the file

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ScenarioFile {
    /// Resolved by [`Source::read`]; a text that still names a base cannot be read alone.
    extends: Option<toml::Value>,
    name: String,
    time: TimeSection,
    #[serde(default)]
    vessel: VesselSection,
    current: CurrentSection,
    path: PathSection,
    guidance: GuidanceSection,
    controller: ControllerSection,
    observer: ObserverSection,
    #[serde(default)]
    initial: InitialSection,
    #[serde(default)]
    runtime: RuntimeSection,
    #[serde(default)]
    fault_layer: faults::FaultLayerSection,
    #[serde(default)]
    supervisor: faults::SupervisorSection,
    #[serde(default)]
    faults: Vec<faults::FaultEntry>,
    sensors: Option<SensorsSection>,
    disturbance: Option<DisturbanceSection>,
    #[serde(default)]
    nodes: nodes::NodesSection,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct DisturbanceSection {
    mu: f64,
    sigma_x: f64,
    sigma_y: f64,
    sigma_n: f64,
    max_x: f64,
    max_y: f64,
    max_n: f64,
    #[serde(default = "default_sensor_seed")]
    seed: u64,
}

fn disturbance(d: Option<&DisturbanceSection>) -> Result<Option<protocol::Disturbance>, Bad> {
    let Some(d) = d else {
        return Ok(None);
    };
    Ok(Some(protocol::Disturbance {
        mu: positive("disturbance.mu", d.mu)?,
        sigma: [
            non_negative("disturbance.sigma_x", d.sigma_x)?,
            non_negative("disturbance.sigma_y", d.sigma_y)?,
            non_negative("disturbance.sigma_n", d.sigma_n)?,
        ],
        max: [
            non_negative("disturbance.max_x", d.max_x)?,
            non_negative("disturbance.max_y", d.max_y)?,
            non_negative("disturbance.max_n", d.max_n)?,
        ],
        seed: d.seed,
    }))
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TimeSection {
    duration: f64,
    h: f64,
    plant_substep: f64,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct VesselSection {
    preset: Option<String>,
    m11: Option<f64>,
    m22: Option<f64>,
    m23: Option<f64>,
    m33: Option<f64>,
    d11: Option<f64>,
    d22: Option<f64>,
    d23: Option<f64>,
    d32: Option<f64>,
    d33: Option<f64>,
    b11: Option<f64>,
    b22: Option<f64>,
    b32: Option<f64>,
    thrust_min: Option<f64>,
    thrust_max: Option<f64>,
    rudder_min_deg: Option<f64>,
    rudder_max_deg: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CurrentSection {
    v_x: f64,
    v_y: f64,
    /// "constant" (default), "step", "linear", "tidal", "gauss_markov".
    kind: Option<String>,
    at: Option<f64>,
    to_x: Option<f64>,
    to_y: Option<f64>,
    rate_x: Option<f64>,
    rate_y: Option<f64>,
    amplitude: Option<f64>,
    period: Option<f64>,
    direction_deg: Option<f64>,
    mu: Option<f64>,
    sigma_speed: Option<f64>,
    sigma_direction_deg: Option<f64>,
    max_speed: Option<f64>,
    seed: Option<u64>,
}

/// The kinds of `[current]`, each with the keys it takes besides `v_x` and `v_y`.
const CURRENT_KINDS: [(&str, &[&str]); 5] = [
    ("constant", &[]),
    ("step", &["at", "to_x", "to_y"]),
    ("linear", &["rate_x", "rate_y"]),
    ("tidal", &["amplitude", "period", "direction_deg"]),
    (
        "gauss_markov",
        &[
            "mu",
            "sigma_speed",
            "sigma_direction_deg",
            "max_speed",
            "seed",
        ],
    ),
];

/// The guidance laws of `[controller] law`, each with the keys it takes.
const LAWS: [(&str, &[&str]); 3] = [("moe2014", &[]), ("ilos", &["sigma"]), ("alos", &["gamma"])];

/// `"a", "b" or "c"`: the names of a table of kinds, for an error.
fn one_of(kinds: &[(&str, &[&str])]) -> String {
    let names: Vec<String> = kinds.iter().map(|(k, _)| format!("\"{k}\"")).collect();
    match names.split_last() {
        Some((last, rest)) if !rest.is_empty() => format!("{} or {last}", rest.join(", ")),
        _ => names.join(""),
    }
}

fn current_variation(c: &CurrentSection, v_max: f64) -> Result<protocol::CurrentVariation, Bad> {
    use protocol::CurrentVariation as V;
    let kind = c.kind.as_deref().unwrap_or("constant");
    let given: [(&str, bool); 13] = [
        ("at", c.at.is_some()),
        ("to_x", c.to_x.is_some()),
        ("to_y", c.to_y.is_some()),
        ("rate_x", c.rate_x.is_some()),
        ("rate_y", c.rate_y.is_some()),
        ("amplitude", c.amplitude.is_some()),
        ("period", c.period.is_some()),
        ("direction_deg", c.direction_deg.is_some()),
        ("mu", c.mu.is_some()),
        ("sigma_speed", c.sigma_speed.is_some()),
        ("sigma_direction_deg", c.sigma_direction_deg.is_some()),
        ("max_speed", c.max_speed.is_some()),
        ("seed", c.seed.is_some()),
    ];
    let Some(&(_, allowed)) = CURRENT_KINDS.iter().find(|(k, _)| *k == kind) else {
        return Err(bad(
            "current.kind",
            format!("expected {}, got \"{kind}\"", one_of(&CURRENT_KINDS)),
        ));
    };
    if let Some((key, _)) = given.iter().find(|(k, g)| *g && !allowed.contains(k)) {
        return Err(bad(
            &format!("current.{key}"),
            format!("does not apply to kind = \"{kind}\""),
        ));
    }
    let need = |key: &str, v: Option<f64>| {
        v.ok_or_else(|| {
            bad(
                &format!("current.{key}"),
                format!("is required for kind = \"{kind}\""),
            )
        })
        .and_then(|v| finite(&format!("current.{key}"), v))
    };
    Ok(match kind {
        "constant" => V::Constant,
        "step" => V::Step {
            at: need("at", c.at)?,
            v_x: need("to_x", c.to_x)?,
            v_y: need("to_y", c.to_y)?,
        },
        "linear" => V::Linear {
            rate_x: need("rate_x", c.rate_x)?,
            rate_y: need("rate_y", c.rate_y)?,
        },
        "tidal" => V::Tidal {
            amplitude: need("amplitude", c.amplitude)?,
            period: positive("current.period", need("period", c.period)?)?,
            direction: need("direction_deg", c.direction_deg)? * PI / 180.0,
        },
        _ => {
            let max_speed = positive("current.max_speed", need("max_speed", c.max_speed)?)?;
            if max_speed >= v_max {
                return Err(bad(
                    "current.max_speed",
                    format!("{max_speed} m/s must stay below guidance.v_max = {v_max} m/s (Assumption 5)"),
                ));
            }
            V::GaussMarkov {
                mu: positive("current.mu", need("mu", c.mu)?)?,
                sigma_speed: need("sigma_speed", c.sigma_speed)?.abs(),
                sigma_direction: need("sigma_direction_deg", c.sigma_direction_deg)?.abs() * PI
                    / 180.0,
                max_speed,
                seed: c.seed.unwrap_or(1),
            }
        }
    })
}

#[derive(Debug, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
enum PathSection {
    Line {
        psi_f_deg: f64,
        #[serde(default)]
        origin_x: f64,
        #[serde(default)]
        origin_y: f64,
    },
    Circle {
        radius: f64,
        center_x: f64,
        center_y: f64,
    },
    Waypoints {
        points: Vec<[f64; 2]>,
        turn_radius: f64,
    },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct GuidanceSection {
    u_rd: f64,
    delta: f64,
    v_max: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ControllerSection {
    k_ur: f64,
    k_psi: f64,
    k_r: f64,
    vessel: Option<VesselSection>,
    /// "moe2014" (default), "ilos" or "alos".
    law: Option<String>,
    /// Relative errors of the controller's model against its ship table (the true one
    /// unless `vessel` says otherwise): `{ d11 = 0.2, m22 = -0.1 }` is +20 % on d11, −10 % on
    /// m22; `all` applies to every mass, damping and actuator coefficient at once.
    model_error: Option<ModelErrorSection>,
    /// ILOS integral gain σ.
    sigma: Option<f64>,
    /// ALOS adaptation gain γ.
    gamma: Option<f64>,
    /// Gain of the velocity observer (0 < L ≤ 1; absent: none).
    velocity_gain: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SensorsSection {
    #[serde(default = "default_sensor_seed")]
    seed: u64,
    #[serde(default)]
    sigma_pos: f64,
    #[serde(default)]
    sigma_psi_deg: f64,
    #[serde(default)]
    sigma_vel: f64,
    #[serde(default)]
    sigma_r_deg_s: f64,
    position_rate: Option<f64>,
}

fn default_sensor_seed() -> u64 {
    1
}

fn sensors(s: Option<&SensorsSection>, h: f64) -> Result<protocol::Sensors, Bad> {
    let Some(s) = s else {
        return Ok(protocol::Sensors::default());
    };
    let rate = 1.0 / h;
    let position_every = match s.position_rate {
        None => 1,
        Some(r) => {
            let every = rate / r;
            if !(r.is_finite() && r > 0.0)
                || every < 1.0 - 1e-9
                || (every - every.round()).abs() > 1e-6
            {
                return Err(bad(
                    "sensors.position_rate",
                    format!("{r} Hz must divide the control rate {rate} Hz (1/h), e.g. 1, 2, 4, 5 or {rate}"),
                ));
            }
            every.round() as u64
        }
    };
    Ok(protocol::Sensors {
        seed: s.seed,
        sigma_pos: non_negative("sensors.sigma_pos", s.sigma_pos)?,
        sigma_psi: non_negative("sensors.sigma_psi_deg", s.sigma_psi_deg)? * PI / 180.0,
        sigma_vel: non_negative("sensors.sigma_vel", s.sigma_vel)?,
        sigma_r: non_negative("sensors.sigma_r_deg_s", s.sigma_r_deg_s)? * PI / 180.0,
        position_every,
    })
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelErrorSection {
    all: Option<f64>,
    m11: Option<f64>,
    m22: Option<f64>,
    m23: Option<f64>,
    m33: Option<f64>,
    d11: Option<f64>,
    d22: Option<f64>,
    d23: Option<f64>,
    d32: Option<f64>,
    d33: Option<f64>,
    b11: Option<f64>,
    b22: Option<f64>,
    b32: Option<f64>,
}

/// The controller's model with relative errors: each coefficient × (1 + all) × (1 + its own).
fn with_model_error(mut v: VesselParams, e: &ModelErrorSection) -> Result<VesselParams, Bad> {
    let factor = |key: &str, own: Option<f64>| -> Result<f64, Bad> {
        let all = e.all.unwrap_or(0.0);
        let own = own.unwrap_or(0.0);
        for (k, x) in [("all", all), (key, own)] {
            if !x.is_finite() || x <= -1.0 {
                return Err(bad(
                    &format!("controller.model_error.{k}"),
                    format!("a relative error must be > −1 (−100 %), got {x}"),
                ));
            }
        }
        Ok((1.0 + all) * (1.0 + own))
    };
    v.m11 *= factor("m11", e.m11)?;
    v.m22 *= factor("m22", e.m22)?;
    v.m23 *= factor("m23", e.m23)?;
    v.m33 *= factor("m33", e.m33)?;
    v.d11 *= factor("d11", e.d11)?;
    v.d22 *= factor("d22", e.d22)?;
    v.d23 *= factor("d23", e.d23)?;
    v.d32 *= factor("d32", e.d32)?;
    v.d33 *= factor("d33", e.d33)?;
    v.b11 *= factor("b11", e.b11)?;
    v.b22 *= factor("b22", e.b22)?;
    v.b32 *= factor("b32", e.b32)?;
    Ok(v)
}

/// ILOS σ when the scenario gives none (ours, see scenarios/compare/README.md).
pub const DEFAULT_ILOS_SIGMA: f64 = 1.0;
/// ALOS γ when the scenario gives none (ours, see scenarios/compare/README.md).
pub const DEFAULT_ALOS_GAMMA: f64 = 3e-4;

fn guidance_law(c: &ControllerSection) -> Result<protocol::GuidanceLaw, Bad> {
    use protocol::GuidanceLaw;
    let law = c.law.as_deref().unwrap_or("moe2014");
    let Some(&(_, takes)) = LAWS.iter().find(|(l, _)| *l == law) else {
        return Err(bad(
            "controller.law",
            format!("expected {}, got \"{law}\"", one_of(&LAWS)),
        ));
    };
    for (key, given) in [("sigma", c.sigma.is_some()), ("gamma", c.gamma.is_some())] {
        if given && !takes.contains(&key) {
            let owner = LAWS
                .iter()
                .find(|(_, k)| k.contains(&key))
                .map_or("", |(l, _)| *l);
            return Err(bad(
                &format!("controller.{key}"),
                format!("applies to law = \"{owner}\" only (law is \"{law}\")"),
            ));
        }
    }
    Ok(match law {
        "ilos" => GuidanceLaw::Ilos {
            sigma: positive("controller.sigma", c.sigma.unwrap_or(DEFAULT_ILOS_SIGMA))?,
        },
        "alos" => GuidanceLaw::Alos {
            gamma: positive("controller.gamma", c.gamma.unwrap_or(DEFAULT_ALOS_GAMMA))?,
        },
        _ => GuidanceLaw::Moe2014,
    })
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ObserverSection {
    k_x1: f64,
    k_y1: f64,
    k_x2: f64,
    k_y2: f64,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct InitialSection {
    #[serde(default)]
    x: f64,
    #[serde(default)]
    y: f64,
    #[serde(default)]
    psi_deg: f64,
    #[serde(default)]
    u_r: f64,
    #[serde(default)]
    v_r: f64,
    #[serde(default)]
    r: f64,
    #[serde(default)]
    s: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RuntimeSection {
    #[serde(default = "default_peer_timeout")]
    peer_timeout: f64,
    #[serde(default = "default_step_timeout")]
    step_timeout: f64,
    #[serde(default)]
    reconnect_timeout: f64,
    #[serde(default)]
    checkpoint_every: Option<u64>,
}

fn default_peer_timeout() -> f64 {
    10.0
}
fn default_step_timeout() -> f64 {
    10.0
}

impl Default for RuntimeSection {
    fn default() -> Self {
        RuntimeSection {
            peer_timeout: default_peer_timeout(),
            step_timeout: default_step_timeout(),
            reconnect_timeout: 0.0,
            checkpoint_every: None,
        }
    }
}

pub(crate) type Bad = (String, String);

pub(crate) fn bad(key: &str, msg: impl Into<String>) -> Bad {
    (key.to_string(), msg.into())
}

fn non_negative(key: &str, v: f64) -> Result<f64, Bad> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(bad(key, format!("must be ≥ 0, got {v}")))
    }
}

fn positive(key: &str, v: f64) -> Result<f64, Bad> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(bad(key, format!("must be a finite number > 0, got {v}")))
    }
}

/// The most control steps a run may have (every sink keeps a row per step).
pub const MAX_STEPS: u64 = 10_000_000;
/// The longest timeout a scenario may set, s (a day).
pub const MAX_TIMEOUT_S: f64 = 86_400.0;

fn timeout(key: &str, v: f64) -> Result<f64, Bad> {
    let v = positive(key, v)?;
    if v > MAX_TIMEOUT_S {
        return Err(bad(
            key,
            format!("must be at most {MAX_TIMEOUT_S} s, got {v}"),
        ));
    }
    Ok(v)
}

fn finite(key: &str, v: f64) -> Result<f64, Bad> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(bad(key, format!("must be a finite number, got {v}")))
    }
}

impl VesselSection {
    fn resolve(&self, table: &str) -> Result<VesselParams, Bad> {
        let key = |k: &str| format!("{table}.{k}");
        let base = match &self.preset {
            Some(name) => Some(VesselParams::preset(name).ok_or_else(|| {
                bad(
                    &key("preset"),
                    format!(
                        "unknown vessel preset {name:?}: use one of {VESSEL_PRESETS:?} or give every parameter"
                    ),
                )
            })?),
            None => None,
        };
        let pick = |name: &str, v: Option<f64>, from: Option<f64>| -> Result<f64, Bad> {
            match v.or(from) {
                Some(x) => finite(&key(name), x),
                None => Err(bad(
                    &key(name),
                    format!("missing: give `{name}` or a `preset` (one of {VESSEL_PRESETS:?})"),
                )),
            }
        };
        let b = base.as_ref();
        let p = VesselParams {
            m11: pick("m11", self.m11, b.map(|b| b.m11))?,
            m22: pick("m22", self.m22, b.map(|b| b.m22))?,
            m23: pick("m23", self.m23, b.map(|b| b.m23))?,
            m33: pick("m33", self.m33, b.map(|b| b.m33))?,
            d11: pick("d11", self.d11, b.map(|b| b.d11))?,
            d22: pick("d22", self.d22, b.map(|b| b.d22))?,
            d23: pick("d23", self.d23, b.map(|b| b.d23))?,
            d32: pick("d32", self.d32, b.map(|b| b.d32))?,
            d33: pick("d33", self.d33, b.map(|b| b.d33))?,
            b11: pick("b11", self.b11, b.map(|b| b.b11))?,
            b22: pick("b22", self.b22, b.map(|b| b.b22))?,
            b32: pick("b32", self.b32, b.map(|b| b.b32))?,
            thrust_min: pick("thrust_min", self.thrust_min, b.map(|b| b.thrust_min))?,
            thrust_max: pick("thrust_max", self.thrust_max, b.map(|b| b.thrust_max))?,
            rudder_min: pick(
                "rudder_min_deg",
                self.rudder_min_deg.map(f64::to_radians),
                b.map(|b| b.rudder_min),
            )?,
            rudder_max: pick(
                "rudder_max_deg",
                self.rudder_max_deg.map(f64::to_radians),
                b.map(|b| b.rudder_max),
            )?,
        };
        positive(&key("m11"), p.m11)?;
        positive(&key("m22"), p.m22)?;
        positive(&key("m33"), p.m33)?;
        if p.m22 * p.m33 - p.m23 * p.m23 <= 0.0 {
            return Err(bad(
                &key("m23"),
                format!(
                    "M is not positive definite: needs m22·m33 − m23² > 0, got {}",
                    p.m22 * p.m33 - p.m23 * p.m23
                ),
            ));
        }
        positive(&key("d11"), p.d11)?;
        positive(&key("b11"), p.b11)?;
        // x_g* of Assumption 3: M⁻¹ B f has no sway component.
        let sway = p.m33 * p.b22 - p.m23 * p.b32;
        if sway.abs() > 1e-9 * (p.m33 * p.b22.abs() + p.m23.abs() * p.b32.abs()).max(1e-12) {
            return Err(bad(
                &key("b22"),
                format!("the rudder must not act on sway (Assumption 3, x_g*): needs m33·b22 = m23·b32, got {} vs {}", p.m33 * p.b22, p.m23 * p.b32),
            ));
        }
        if p.m22 * p.b32 - p.m23 * p.b22 == 0.0 {
            return Err(bad(
                &key("b32"),
                "the rudder has no yaw authority (m22·b32 − m23·b22 = 0)",
            ));
        }
        if p.thrust_min >= p.thrust_max {
            return Err(bad(
                &key("thrust_max"),
                format!("must exceed thrust_min = {}", p.thrust_min),
            ));
        }
        if p.rudder_min >= p.rudder_max {
            return Err(bad(
                &key("rudder_max_deg"),
                format!("must exceed rudder_min_deg = {}", p.rudder_min.to_degrees()),
            ));
        }
        Ok(p)
    }
}

impl TimeSection {
    /// (duration, h, plant substeps per step), checked.
    fn resolve(&self) -> Result<(f64, f64, u32), Bad> {
        let duration = positive("time.duration", self.duration)?;
        let h = positive("time.h", self.h)?;
        let sub = positive("time.plant_substep", self.plant_substep)?;
        let ratio = h / sub;
        let substeps = ratio.round();
        if substeps < 1.0 || (ratio - substeps).abs() > 1e-6 * ratio {
            return Err(bad(
                "time.plant_substep",
                format!("must divide time.h = {h} s into a whole number of substeps, got h / plant_substep = {ratio}"),
            ));
        }
        let steps = duration / h;
        if (steps - steps.round()).abs() > 1e-6 * steps {
            return Err(bad(
                "time.duration",
                format!("must be a whole number of steps of time.h = {h} s, got {steps} steps"),
            ));
        }
        if steps > MAX_STEPS as f64 {
            return Err(bad(
                "time.duration",
                format!("{steps} steps of time.h = {h} s is more than {MAX_STEPS}: shorten the run or raise time.h"),
            ));
        }
        Ok((duration, h, substeps as u32))
    }
}

impl PathSection {
    /// The path, its values checked.
    fn resolve(self) -> Result<PathSpec, Bad> {
        Ok(match self {
            PathSection::Line {
                psi_f_deg,
                origin_x,
                origin_y,
            } => PathSpec::Line {
                psi_f: finite("path.psi_f_deg", psi_f_deg)?.to_radians(),
                origin_x: finite("path.origin_x", origin_x)?,
                origin_y: finite("path.origin_y", origin_y)?,
            },
            PathSection::Circle {
                radius,
                center_x,
                center_y,
            } => PathSpec::Circle {
                radius: positive("path.radius", radius)?,
                center_x: finite("path.center_x", center_x)?,
                center_y: finite("path.center_y", center_y)?,
            },
            PathSection::Waypoints {
                points,
                turn_radius,
            } => {
                if points.len() < 2 {
                    return Err(bad(
                        "path.points",
                        format!("needs at least 2 waypoints, got {}", points.len()),
                    ));
                }
                for (i, p) in points.iter().enumerate() {
                    if !p[0].is_finite() || !p[1].is_finite() {
                        return Err(bad(
                            "path.points",
                            format!("waypoint {i} is not finite: {p:?}"),
                        ));
                    }
                }
                for (i, w) in points.windows(2).enumerate() {
                    if (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]) < 1e-6 {
                        return Err(bad(
                            "path.points",
                            format!("waypoints {i} and {} coincide", i + 1),
                        ));
                    }
                }
                PathSpec::Waypoints {
                    points,
                    turn_radius: positive("path.turn_radius", turn_radius)?,
                }
            }
        })
    }
}

impl RuntimeSection {
    /// `checkpoint_every`, or its default: every [`DEFAULT_CHECKPOINT_EVERY`] steps when the
    /// plant may restart, else never.
    fn checkpoint_every(&self, faults: &FaultPlan) -> Result<u64, Bad> {
        Ok(match self.checkpoint_every {
            None if faults.plant_may_restart() => DEFAULT_CHECKPOINT_EVERY,
            None => 0,
            Some(0) if faults.plant_may_restart() => return Err(bad("runtime.checkpoint_every", "0 with a plant that may restart (a `restart` fault or `[supervisor] restart = { plant = \"on-failure\" }`): a new plant needs a checkpoint to go on from; give the steps between checkpoints or leave the key out")),
            Some(n) if n > MAX_CHECKPOINT_EVERY => return Err(bad("runtime.checkpoint_every", format!("{n} steps is more than the {MAX_CHECKPOINT_EVERY} commands the controller's publication cache holds: a plant restarted from the newest checkpoint could not replay the commands since"))),
            Some(n) => n,
        })
    }
}

impl ScenarioFile {
    fn resolve(self) -> Result<Scenario, Bad> {
        if self.extends.is_some() {
            return Err(bad(
                source::EXTENDS,
                "a scenario that extends a base must be read from its file (`extends` is relative to the file's folder): use Scenario::from_file or Source::read",
            ));
        }
        if self.name.trim().is_empty() {
            return Err(bad("name", "must not be empty"));
        }
        let (duration, h, substeps) = self.time.resolve()?;
        let vessel = self.vessel.resolve("vessel")?;
        let controller_vessel = match &self.controller.vessel {
            Some(v) => v.resolve("controller.vessel")?,
            None => vessel,
        };
        let controller_vessel = match &self.controller.model_error {
            Some(e) => with_model_error(controller_vessel, e)?,
            None => controller_vessel,
        };
        let path = self.path.resolve()?;
        let runtime = self.runtime;
        let faults = faults::resolve(self.fault_layer, self.supervisor, self.faults, h, duration)?;
        let checkpoint_every = runtime.checkpoint_every(&faults)?;
        Ok(Scenario {
            name: self.name,
            duration,
            h,
            substeps,
            vessel,
            controller_vessel,
            current_x: finite("current.v_x", self.current.v_x)?,
            current_y: finite("current.v_y", self.current.v_y)?,
            path,
            u_rd: positive("guidance.u_rd", self.guidance.u_rd)?,
            delta: positive("guidance.delta", self.guidance.delta)?,
            v_max: {
                let v = finite("guidance.v_max", self.guidance.v_max)?;
                if v < 0.0 {
                    return Err(bad("guidance.v_max", format!("must be ≥ 0, got {v}")));
                }
                v
            },
            law: guidance_law(&self.controller)?,
            velocity_gain: match self.controller.velocity_gain {
                None => 1.0,
                Some(l) if l > 0.0 && l <= 1.0 => l,
                Some(l) => {
                    return Err(bad(
                        "controller.velocity_gain",
                        format!("must be in (0, 1], got {l}"),
                    ))
                }
            },
            sensors: sensors(self.sensors.as_ref(), h)?,
            current_variation: current_variation(&self.current, self.guidance.v_max)?,
            disturbance: disturbance(self.disturbance.as_ref())?,
            k_ur: positive("controller.k_ur", self.controller.k_ur)?,
            k_psi: positive("controller.k_psi", self.controller.k_psi)?,
            k_r: positive("controller.k_r", self.controller.k_r)?,
            k_x1: positive("observer.k_x1", self.observer.k_x1)?,
            k_y1: positive("observer.k_y1", self.observer.k_y1)?,
            k_x2: positive("observer.k_x2", self.observer.k_x2)?,
            k_y2: positive("observer.k_y2", self.observer.k_y2)?,
            initial: InitialState {
                x: finite("initial.x", self.initial.x)?,
                y: finite("initial.y", self.initial.y)?,
                psi: finite("initial.psi_deg", self.initial.psi_deg)? * PI / 180.0,
                u_r: finite("initial.u_r", self.initial.u_r)?,
                v_r: finite("initial.v_r", self.initial.v_r)?,
                r: finite("initial.r", self.initial.r)?,
            },
            s0: finite("initial.s", self.initial.s)?,
            peer_timeout: timeout("runtime.peer_timeout", runtime.peer_timeout)?,
            step_timeout: timeout("runtime.step_timeout", runtime.step_timeout)?,
            reconnect_timeout: if runtime.reconnect_timeout == 0.0 {
                0.0
            } else {
                timeout("runtime.reconnect_timeout", runtime.reconnect_timeout)?
            },
            checkpoint_every,
            faults,
            nodes: self.nodes.resolve()?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) const CIRCLE: &str = r#"
name = "t"
[time]
duration = 10.0
h = 0.05
plant_substep = 0.01
[vessel]
preset = "moe2014"
[current]
v_x = -1.0
v_y = 1.2
[path]
kind = "circle"
radius = 400.0
center_x = 0.0
center_y = 800.0
[guidance]
u_rd = 5.0
delta = 50.0
v_max = 4.0
[controller]
k_ur = 0.1
k_psi = 0.04
k_r = 0.1
[observer]
k_x1 = 4.0
k_y1 = 4.0
k_x2 = 0.05
k_y2 = 0.05
"#;

    #[test]
    fn parses_a_valid_scenario() {
        let s = Scenario::from_toml(CIRCLE, "t.toml").unwrap();
        assert_eq!(s.substeps, 5);
        assert_eq!(s.steps(), 200);
        assert_eq!(s.vessel, VesselParams::moe2014());
        assert_eq!(s.controller_vessel, s.vessel);
    }

    #[test]
    fn unknown_key_names_file_line_and_key() {
        let text = CIRCLE.replace("u_rd = 5.0", "u_rdd = 5.0");
        let err = Scenario::from_toml(&text, "t.toml").unwrap_err();
        let line = text.lines().position(|l| l.starts_with("u_rdd")).unwrap() + 1;
        assert_eq!(err.line, line);
        let msg = err.to_string();
        assert!(
            msg.starts_with(&format!(
                "t.toml:{line}: key `u_rdd`: unknown field `u_rdd`"
            )),
            "{msg}"
        );
        assert!(!msg.contains('\n'));
    }

    #[test]
    fn wrong_type_names_the_key() {
        let text = CIRCLE.replace("delta = 50.0", "delta = \"fifty\"");
        let err = Scenario::from_toml(&text, "t.toml").unwrap_err();
        assert_eq!(err.key, "delta");
        assert!(err.message.contains("invalid type"), "{err}");
    }

    #[test]
    fn bad_value_names_line_and_key() {
        let text = CIRCLE.replace("plant_substep = 0.01", "plant_substep = 0.03");
        let err = Scenario::from_toml(&text, "t.toml").unwrap_err();
        let line = text
            .lines()
            .position(|l| l.starts_with("plant_substep"))
            .unwrap()
            + 1;
        assert_eq!((err.line, err.key.as_str()), (line, "time.plant_substep"));
        assert!(
            err.to_string().contains("whole number of substeps"),
            "{err}"
        );

        let text = CIRCLE.replace("k_psi = 0.04", "k_psi = -0.04");
        let err = Scenario::from_toml(&text, "t.toml").unwrap_err();
        assert_eq!(err.key, "controller.k_psi");
        assert!(err.to_string().contains("> 0, got -0.04"), "{err}");
    }

    #[test]
    fn runs_and_timeouts_too_large_to_hold_are_refused() {
        let text = CIRCLE.replace("duration = 10.0", "duration = 1e12");
        let err = Scenario::from_toml(&text, "t.toml").unwrap_err();
        assert_eq!(err.key, "time.duration");
        assert!(err.message.contains("more than 10000000"), "{err}");
        let text = format!("{CIRCLE}[runtime]\nstep_timeout = 1e300\n");
        let err = Scenario::from_toml(&text, "t.toml").unwrap_err();
        assert_eq!(err.key, "runtime.step_timeout");
        assert!(err.message.contains("at most 86400 s"), "{err}");
    }

    #[test]
    fn unknown_preset_is_named() {
        let text = CIRCLE.replace("preset = \"moe2014\"", "preset = \"titanic\"");
        let err = Scenario::from_toml(&text, "t.toml").unwrap_err();
        assert_eq!(err.key, "vessel.preset");
        assert!(err.message.contains("\"titanic\""));
    }

    /// The kinds of `[current]` and the laws are tables: their error texts list them.
    #[test]
    fn unknown_current_kinds_and_laws_and_misplaced_keys_are_named() {
        let err = |text: String| {
            Scenario::from_toml(&text, "t.toml")
                .unwrap_err()
                .to_string()
        };
        let e = err(CIRCLE.replace("v_y = 1.2", "v_y = 1.2\nkind = \"swirl\""));
        assert!(
            e.ends_with("key `current.kind`: expected \"constant\", \"step\", \"linear\", \"tidal\" or \"gauss_markov\", got \"swirl\""),
            "{e}"
        );
        let e = err(CIRCLE.replace("v_y = 1.2", "v_y = 1.2\nkind = \"tidal\"\nat = 3.0"));
        assert!(
            e.contains("key `current.at`: does not apply to kind = \"tidal\""),
            "{e}"
        );
        let e = err(CIRCLE.replace("[controller]\n", "[controller]\nlaw = \"pid\"\n"));
        assert!(
            e.ends_with(
                "key `controller.law`: expected \"moe2014\", \"ilos\" or \"alos\", got \"pid\""
            ),
            "{e}"
        );
        for (law, key, owner) in [
            ("moe2014", "sigma", "ilos"),
            ("moe2014", "gamma", "alos"),
            ("ilos", "gamma", "alos"),
            ("alos", "sigma", "ilos"),
        ] {
            let e = err(CIRCLE.replace(
                "[controller]\n",
                &format!("[controller]\nlaw = \"{law}\"\n{key} = 1.0\n"),
            ));
            assert!(
                e.ends_with(&format!(
                    "key `controller.{key}`: applies to law = \"{owner}\" only (law is \"{law}\")"
                )),
                "{e}"
            );
        }
        let s = Scenario::from_toml(
            &CIRCLE.replace(
                "[controller]\n",
                "[controller]\nlaw = \"ilos\"\nsigma = 2.0\n",
            ),
            "t.toml",
        )
        .unwrap();
        assert_eq!(s.law, protocol::GuidanceLaw::Ilos { sigma: 2.0 });
    }

    #[test]
    fn preset_fields_can_be_overridden() {
        let text = CIRCLE.replace(
            "[controller]\n",
            "[controller]\nvessel = { preset = \"moe2014\", d11 = 5.0 }\n",
        );
        let s = Scenario::from_toml(&text, "t.toml").unwrap();
        assert_eq!(s.controller_vessel.d11, 5.0);
        assert_eq!(s.vessel.d11, 4.0);
    }
}

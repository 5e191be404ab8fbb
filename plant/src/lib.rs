//! The plant: the true ship, simulated.
//!
//! Owns: the fixed-step RK4 integration of the 3-DOF model (2)–(3) (`vessel::VesselModel`)
//! under a zero-order-hold command, the true current and actuator saturation ([`Plant`]);
//! the policies of its node that are pure logic: the command hold ([`hold`]) and the record
//! of its peers ([`peers`]).
//! Built from a [`PlantConfig`] only.
//! Must not: do I/O (the node package `plant/node` does), know about guidance, or depend on
//! another node library or the runtime (zenoh, tokio, clap).

pub mod hold;
pub mod peers;
pub mod rk4;

pub use vessel::VesselModel;

use nalgebra::{Vector3, Vector6};
use protocol::{Command, Measurement, PlantConfig, ShipState, Truth};
use vessel::random::gaussian;

/// State [x, y, ψ, u_r, v_r, r] in SI units and radians.
pub type State = Vector6<f64>;

/// The simulated ship with its true current.
#[derive(Debug, Clone)]
pub struct Plant {
    model: VesselModel,
    state: State,
    current_x: f64,
    current_y: f64,
    h: f64,
    substeps: u32,
    /// Actuators applied over the last interval (after saturation).
    applied: (f64, f64),
    saturated: (bool, bool),
    held: bool,
    sensors: protocol::Sensors,
    /// The step of the current state (k of t_k).
    step: u64,
    /// The current at t = 0 and how it varies.
    current0: (f64, f64),
    variation: protocol::CurrentVariation,
    /// Gauss–Markov state: (speed, direction) now.
    markov: (f64, f64),
    disturbance: Option<protocol::Disturbance>,
    /// The disturbance τ_env = (X, Y, N) over the current interval.
    tau_env: Vector3<f64>,
}

impl Plant {
    /// The plant at its initial state.
    pub fn new(config: &PlantConfig) -> Plant {
        let i = &config.initial;
        let mut plant = Plant {
            model: VesselModel::new(config.vessel),
            state: State::new(i.x, i.y, i.psi, i.u_r, i.v_r, i.r),
            current_x: config.current.v_x,
            current_y: config.current.v_y,
            h: config.h,
            substeps: config.substeps.max(1),
            sensors: config.sensors,
            step: 0,
            current0: (config.current.v_x, config.current.v_y),
            variation: config.current.variation,
            markov: (
                config.current.v_x.hypot(config.current.v_y),
                config.current.v_y.atan2(config.current.v_x),
            ),
            disturbance: config.disturbance,
            tau_env: Vector3::zeros(),
            applied: (0.0, 0.0),
            saturated: (false, false),
            held: false,
        };
        plant.vary_current();
        plant
    }

    /// What the sensors read now: the truth plus their noise; x and y are NaN between
    /// position fixes (`[sensors]`). Exact sensors give the true state.
    pub fn measurement(&self) -> Measurement {
        let m = self.exact();
        let n = &self.sensors;
        if n.is_exact() {
            return m;
        }
        let noise = |q: u64, sigma: f64| {
            if sigma == 0.0 {
                0.0
            } else {
                sigma * gaussian(n.seed, self.step, q)
            }
        };
        #[allow(clippy::manual_is_multiple_of)] // rust-version 1.85
        let fix = self.step % n.position_every.max(1) == 0;
        Measurement {
            x: if fix {
                m.x + noise(0, n.sigma_pos)
            } else {
                f64::NAN
            },
            y: if fix {
                m.y + noise(1, n.sigma_pos)
            } else {
                f64::NAN
            },
            psi: m.psi + noise(2, n.sigma_psi),
            u_r: m.u_r + noise(3, n.sigma_vel),
            v_r: m.v_r + noise(4, n.sigma_vel),
            r: m.r + noise(5, n.sigma_r),
        }
    }

    /// The true state as a measurement.
    fn exact(&self) -> Measurement {
        let s = &self.state;
        Measurement {
            x: s[0],
            y: s[1],
            psi: s[2],
            u_r: s[3],
            v_r: s[4],
            r: s[5],
        }
    }

    /// The disturbance over [t_k, t_k+1] for the step just reached (`[disturbance]`).
    fn vary_disturbance(&mut self) {
        let Some(d) = self.disturbance else {
            return;
        };
        let sq = self.h.sqrt();
        for i in 0..3 {
            let x = self.tau_env[i];
            let next = x - self.h * d.mu * x
                + d.sigma[i] * sq * gaussian(d.seed, self.step, 20 + i as u64);
            self.tau_env[i] = next.clamp(-d.max[i], d.max[i]);
        }
    }

    /// The current over [t_k, t_k+1] for the step just reached (`[current] kind`).
    fn vary_current(&mut self) {
        use protocol::CurrentVariation as V;
        let t = self.step as f64 * self.h;
        let (x0, y0) = self.current0;
        let (vx, vy) = match self.variation {
            V::GaussMarkov {
                mu,
                sigma_speed,
                sigma_direction,
                max_speed,
                seed,
            } => {
                let (s0, d0) = (x0.hypot(y0), y0.atan2(x0));
                let (s, d) = self.markov;
                let sq = self.h.sqrt();
                let speed =
                    s - self.h * mu * (s - s0) + sigma_speed * sq * gaussian(seed, self.step, 10);
                let dir = d - self.h * mu * (d - d0)
                    + sigma_direction * sq * gaussian(seed, self.step, 11);
                let speed = speed.clamp(0.0, max_speed);
                self.markov = (speed, dir);
                (speed * dir.cos(), speed * dir.sin())
            }
            ref deterministic => vessel::current_at(deterministic, (x0, y0), t).unwrap_or((x0, y0)),
        };
        self.current_x = vx;
        self.current_y = vy;
    }

    /// Ground truth now, with the actuators applied over the last interval.
    pub fn truth(&self) -> Truth {
        let m = self.exact();
        Truth {
            x: m.x,
            y: m.y,
            psi: m.psi,
            u_r: m.u_r,
            v_r: m.v_r,
            r: m.r,
            current_x: self.current_x,
            current_y: self.current_y,
            thrust: self.applied.0,
            rudder: self.applied.1,
            thrust_saturated: self.saturated.0,
            rudder_saturated: self.saturated.1,
            command_held: self.held,
            disturbance_x: self.tau_env[0],
            disturbance_y: self.tau_env[1],
            disturbance_n: self.tau_env[2],
        }
    }

    /// (2): η̇ = R(ψ) ν_r + [V_x, V_y, 0]ᵀ and M ν̇_r + C(ν_r) ν_r + D ν_r = B f.
    pub fn derivative(&self, s: &State, thrust: f64, rudder: f64) -> State {
        let (sin, cos) = s[2].sin_cos();
        let (u_r, v_r, r) = (s[3], s[4], s[5]);
        let mut nu_dot = self
            .model
            .nu_r_dot(&Vector3::new(u_r, v_r, r), thrust, rudder);
        if self.disturbance.is_some() {
            // (2) with the environment's force and moment: M ν̇_r + … = B f + τ_env.
            nu_dot += self.model.acceleration_of(&self.tau_env);
        }
        State::new(
            cos * u_r - sin * v_r + self.current_x,
            sin * u_r + cos * v_r + self.current_y,
            r,
            nu_dot[0],
            nu_dot[1],
            nu_dot[2],
        )
    }

    /// The ship's state now, to go on from in another process ([`Plant::restore`]).
    pub fn snapshot(&self) -> ShipState {
        let x = &self.state;
        ShipState {
            eta_nu: [x[0], x[1], x[2], x[3], x[4], x[5]],
            current: [self.current_x, self.current_y],
            markov: [self.markov.0, self.markov.1],
            tau_env: [self.tau_env[0], self.tau_env[1], self.tau_env[2]],
            applied: [self.applied.0, self.applied.1],
            thrust_saturated: self.saturated.0,
            rudder_saturated: self.saturated.1,
            command_held: self.held,
        }
    }

    /// Go on from step `step` in the state `s` (a [`Plant::snapshot`] taken at that step of
    /// a plant of the same config): from here the plant goes on bit for bit as that one.
    pub fn restore(&mut self, step: u64, s: &ShipState) {
        let e = &s.eta_nu;
        self.state = State::new(e[0], e[1], e[2], e[3], e[4], e[5]);
        self.current_x = s.current[0];
        self.current_y = s.current[1];
        self.markov = (s.markov[0], s.markov[1]);
        self.tau_env = Vector3::new(s.tau_env[0], s.tau_env[1], s.tau_env[2]);
        self.applied = (s.applied[0], s.applied[1]);
        self.saturated = (s.thrust_saturated, s.rudder_saturated);
        self.held = s.command_held;
        self.step = step;
    }

    /// The step of the current state (k of t_k).
    pub fn step(&self) -> u64 {
        self.step
    }

    /// Apply a command over one control interval [t_k, t_k + h] (zero-order hold), after
    /// clipping it to the plant's actuator limits. `held` marks a command repeated from an
    /// earlier step because the new one missed its deadline.
    pub fn advance(&mut self, command: &Command, held: bool) {
        let p = self.model.params();
        let thrust = command.thrust.clamp(p.thrust_min, p.thrust_max);
        let rudder = command.rudder.clamp(p.rudder_min, p.rudder_max);
        self.saturated = (thrust != command.thrust, rudder != command.rudder);
        self.applied = (thrust, rudder);
        self.held = held;
        let dt = self.h / f64::from(self.substeps);
        for _ in 0..self.substeps {
            self.state = rk4::step(|s| self.derivative(s, thrust, rudder), &self.state, dt);
        }
        // The current and the disturbance of the interval that starts now, [t_k+1, t_k+2].
        self.step += 1;
        self.vary_current();
        self.vary_disturbance();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{Current, InitialState, VesselParams};

    /// The paper-line plant (ERRATA E5, E6): moe2014 ship at (0, 200) in V_c = (−1, 1.2).
    fn scenario() -> PlantConfig {
        PlantConfig {
            vessel: VesselParams::moe2014(),
            current: Current {
                v_x: -1.0,
                v_y: 1.2,
                variation: protocol::CurrentVariation::Constant,
            },
            initial: InitialState {
                y: 200.0,
                ..InitialState::default()
            },
            h: 0.05,
            substeps: 5,
            sensors: protocol::Sensors::default(),
            disturbance: None,
        }
    }

    /// A ship at rest without thrust drifts with the current alone, so x after k steps is
    /// Σ h V(t_j) over j < k: a current that steps at t = 0.1 s acts from the interval that
    /// starts at 0.1 s on, not one interval early.
    #[test]
    fn a_varying_current_is_held_over_the_interval_it_starts() {
        let mut config = scenario();
        config.initial = InitialState::default();
        config.current.variation = protocol::CurrentVariation::Step {
            at: 0.1,
            v_x: 2.0,
            v_y: 0.0,
        };
        let mut p = Plant::new(&config);
        let xs: Vec<f64> = (0..4)
            .map(|_| {
                p.advance(&Command::default(), false);
                p.truth().x
            })
            .collect();
        let h = config.h;
        let want = [-h, -2.0 * h, -2.0 * h + 2.0 * h, -2.0 * h + 4.0 * h];
        for (got, want) in xs.iter().zip(want) {
            assert!((got - want).abs() < 1e-12, "{xs:?}");
        }
    }

    /// A plant restored from a snapshot at step 40 goes on bit for bit as the original, in a
    /// varying current with noisy sensors and intermittent position fixes (every piece of
    /// state is in the snapshot).
    #[test]
    fn a_restored_plant_goes_on_bit_for_bit() {
        let mut config = scenario();
        config.current.variation = protocol::CurrentVariation::Step {
            at: 1.0,
            v_x: 0.5,
            v_y: -0.3,
        };
        config.sensors = protocol::Sensors {
            sigma_pos: 0.5,
            position_every: 3,
            ..protocol::Sensors::default()
        };
        let cmd = |k: u64| Command {
            thrust: 20.0 + (k % 7) as f64,
            rudder: 0.01 * ((k % 5) as f64 - 2.0),
            ..Command::default()
        };
        let mut a = Plant::new(&config);
        for k in 0..40 {
            a.advance(&cmd(k), k % 9 == 0);
        }
        let mut b = Plant::new(&config);
        b.restore(a.step(), &a.snapshot());
        assert_eq!(b.step(), 40);
        for k in 40..80 {
            assert_eq!(a.truth(), b.truth(), "step {k}");
            assert_eq!(
                format!("{:?}", a.measurement()),
                format!("{:?}", b.measurement()),
                "step {k}"
            );
            a.advance(&cmd(k), false);
            b.advance(&cmd(k), false);
        }
    }

    #[test]
    fn steady_surge_needs_d11_u_thrust() {
        // T = d11·U gives u_r → U with no rudder (ERRATA E5: 20 N at 5 m/s).
        let mut s = scenario();
        s.initial.u_r = 5.0;
        s.current = Current::default();
        let mut plant = Plant::new(&s);
        let cmd = Command {
            thrust: VesselParams::moe2014().d11 * 5.0,
            ..Command::default()
        };
        for _ in 0..100 {
            plant.advance(&cmd, false);
        }
        let m = plant.measurement();
        assert!((m.u_r - 5.0).abs() < 1e-12, "{}", m.u_r);
        // Heading 0 (ψ from north) with x along north: 100 steps of 0.05 s at 5 m/s.
        assert!((m.x - (s.initial.x + 25.0)).abs() < 1e-9, "{}", m.x);
    }

    #[test]
    fn actuators_are_clipped_and_flagged() {
        let mut plant = Plant::new(&scenario());
        plant.advance(
            &Command {
                thrust: 100.0,
                rudder: -1.0,
                ..Command::default()
            },
            false,
        );
        let t = plant.truth();
        assert_eq!(t.thrust, 60.0);
        assert_eq!(t.rudder, -35f64.to_radians());
        assert!(t.thrust_saturated && t.rudder_saturated);
    }

    #[test]
    fn current_drifts_the_ship() {
        let mut plant = Plant::new(&scenario());
        for _ in 0..20 {
            plant.advance(&Command::default(), false);
        }
        let m = plant.measurement();
        // At rest with no command: pure drift with V_c = (−1, 1.2) for 1 s.
        assert!(
            (m.x - -1.0).abs() < 1e-12 && (m.y - 201.2).abs() < 1e-12,
            "{m:?}"
        );
    }
}

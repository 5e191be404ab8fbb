//! The controller node's logic: guidance, update law, surge law (13) and yaw law (14) with
//! ERRATA E3, and the mapping of τ_u, τ_r to T, δ through the controller's own vessel model.

use crate::guidance::{self, Inputs};
use protocol::{Command, ControllerConfig, Estimate, Guidance, GuidanceLaw, Measurement};
use std::f64::consts::PI;
use vessel::{Jet, Path, PathError, VesselModel};

/// Wrap an angle to (−π, π] (ERRATA E4).
pub fn wrap_angle(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w <= -PI {
        w + 2.0 * PI
    } else {
        w
    }
}

/// The surge law's outputs for one step.
#[derive(Debug, Clone, Copy)]
struct Surge {
    tau_u: f64,
    thrust_raw: f64,
    thrust: f64,
    /// The model's u̇_r and v̇_r under the saturated thrust.
    u_r_dot: f64,
    v_r_dot: f64,
}

/// Path-following controller of Moe et al. (2014).
#[derive(Debug, Clone)]
pub struct Controller {
    model: VesselModel,
    path: Path,
    u_rd: f64,
    delta: f64,
    k_ur: f64,
    k_psi: f64,
    k_r: f64,
    h: f64,
    /// The observer's K1, for the ground-velocity estimate (ERRATA E3), 1/s.
    k_x1: f64,
    k_y1: f64,
    /// V_max, m/s: the gate on the correction.
    v_max: f64,
    law: GuidanceLaw,
    /// The velocity observer: its gain (1: none), its ν̂ and the last command.
    velocity_gain: f64,
    nu_hat: Option<nalgebra::Vector3<f64>>,
    last_command: (f64, f64),
    /// The LOS laws' integral state: y_int (ILOS, m) or β̂ (ALOS, rad).
    integral: f64,
    /// The LOS laws' last measured position: their ground velocity is its backward
    /// difference (speed and course over ground, as a GNSS gives them).
    last_position: Option<(f64, f64)>,
    /// Path variable s, m.
    s: f64,
    /// ṡ of the last step, m/s.
    s_dot: f64,
}

impl Controller {
    /// The controller of a configuration; fails if the path cannot be built.
    pub fn new(config: &ControllerConfig) -> Result<Controller, PathError> {
        Ok(Controller {
            model: VesselModel::new(config.vessel),
            path: Path::new(&config.path)?,
            u_rd: config.u_rd,
            delta: config.delta,
            k_ur: config.k_ur,
            k_psi: config.k_psi,
            k_r: config.k_r,
            h: config.h,
            k_x1: config.k_x1,
            k_y1: config.k_y1,
            v_max: config.v_max,
            law: config.law,
            velocity_gain: config.velocity_gain,
            nu_hat: None,
            last_command: (0.0, 0.0),
            integral: 0.0,
            last_position: None,
            s: config.s0,
            s_dot: 0.0,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Current path variable s, m.
    pub fn s(&self) -> f64 {
        self.s
    }

    /// Compute guidance and the actuator command for step k from measurement k and
    /// estimate k, then advance s to step k+1 by explicit Euler of (8).
    pub fn step(&mut self, m: &Measurement, e: &Estimate) -> (Guidance, Command) {
        let mut m = *m;
        // Between position fixes (x, y NaN) the position is the observer's estimate.
        if !(m.x.is_finite() && m.y.is_finite()) {
            (m.x, m.y) = (e.x_hat, e.y_hat);
        }
        if self.velocity_gain < 1.0 {
            (m.u_r, m.v_r, m.r) = self.observe_velocity(&m);
        }
        let (guidance, command) = if self.law != GuidanceLaw::Moe2014 {
            self.los_step(&m)
        } else {
            self.moe_step(&m, e)
        };
        self.last_command = (command.thrust, command.rudder);
        (guidance, command)
    }

    /// The velocity observer: ν̂ predicted over the last interval with the controller's model
    /// under the last command (5 Euler substeps), then corrected by L (ν_meas − ν̂); a
    /// non-finite measurement leaves the prediction.
    fn observe_velocity(&mut self, m: &Measurement) -> (f64, f64, f64) {
        let meas = nalgebra::Vector3::new(m.u_r, m.v_r, m.r);
        let est = match self.nu_hat {
            None => meas,
            Some(mut nu) => {
                let dt = self.h / 5.0;
                for _ in 0..5 {
                    nu += dt
                        * self
                            .model
                            .nu_r_dot(&nu, self.last_command.0, self.last_command.1);
                }
                if meas.iter().all(|v| v.is_finite()) {
                    nu + (meas - nu) * self.velocity_gain
                } else {
                    nu
                }
            }
        };
        self.nu_hat = Some(est);
        (est[0], est[1], est[2])
    }

    /// One step of the Moe et al. law.
    fn moe_step(&mut self, m: &Measurement, e: &Estimate) -> (Guidance, Command) {
        let surge = self.surge(m);

        // Pass 0: values only, for ṡ.
        let mut inputs = Inputs {
            x: Jet::c(m.x),
            y: Jet::c(m.y),
            s: Jet::c(self.s),
            v_r: Jet::c(m.v_r),
            vx_hat: Jet::c(e.vx_hat),
            vy_hat: Jet::c(e.vy_hat),
        };
        let s_dot = guidance::evaluate(&self.path, self.u_rd, self.delta, &inputs)
            .s_dot
            .v;

        // Pass 1: first derivatives along the vessel's motion, estimated as the observer's own
        // x̂̇ (ERRATA E3): ẋ = cos ψ u_r − sin ψ v_r + V̂_x + k_x1 (x − x̂), ẏ likewise. V̂ alone
        // is biased while it converges; K1 (x − x̂) is what the observer adds for it. Its own
        // derivative K1 (ẋ − x̂̇) is zero under this very estimate, V̂̇ = K2 (x − x̂) comes
        // with the estimate, and V̂̈ is taken as 0.
        // Gated: a correction larger than V_max cannot be a current-estimate error (the
        // innovation of a fault: a frozen estimate, a position spike), and is left out.
        let (mut correction_x, mut correction_y) =
            (self.k_x1 * (m.x - e.x_hat), self.k_y1 * (m.y - e.y_hat));
        let size = correction_x.hypot(correction_y);
        if size.is_nan() || size > self.v_max {
            (correction_x, correction_y) = (0.0, 0.0);
        }
        let vx_hat = Jet::new(e.vx_hat, e.vx_hat_dot, 0.0);
        let vy_hat = Jet::new(e.vy_hat, e.vy_hat_dot, 0.0);
        let extra = [
            (vx_hat, vy_hat),
            (Jet::c(correction_x), Jet::c(correction_y)),
        ];
        let velocity = |r_dot: f64| self.motion(m, &surge, r_dot, &extra);
        let (v_r1, x_dot, y_dot) = velocity(0.0);
        inputs.x = Jet::new(m.x, x_dot.v, 0.0);
        inputs.y = Jet::new(m.y, y_dot.v, 0.0);
        inputs.s = Jet::new(self.s, s_dot, 0.0);
        inputs.v_r = Jet::new(m.v_r, v_r1.d1, 0.0);
        inputs.vx_hat = vx_hat;
        inputs.vy_hat = vy_hat;
        let first = guidance::evaluate(&self.path, self.u_rd, self.delta, &inputs);
        let s_ddot = first.s_dot.d1;

        // Pass 2: second derivatives. ψ̈_d is affine in ṙ (through v̈_r): ψ̈_d = A + B ṙ.
        let second = |r_dot: f64| {
            let (v_r, x_dot, y_dot) = velocity(r_dot);
            let i = Inputs {
                x: Jet::new(m.x, x_dot.v, x_dot.d1),
                y: Jet::new(m.y, y_dot.v, y_dot.d1),
                s: Jet::new(self.s, s_dot, s_ddot),
                v_r,
                vx_hat,
                vy_hat,
            };
            guidance::evaluate(&self.path, self.u_rd, self.delta, &i)
        };
        let out = second(0.0);
        let a = out.psi_ref.d2;
        let b = second(1.0).psi_ref.d2 - a;
        let psi_d = out.psi_ref.v;
        let psi_d_dot = out.psi_ref.d1;

        let (r_dot, command) = self.yaw(m, &surge, psi_d, psi_d_dot, a, b);
        let guidance = Guidance {
            s: self.s,
            s_dot,
            x_bf: out.x_bf.v,
            y_bf: out.y_bf.v,
            psi_f: out.psi_f.v,
            psi_d,
            psi_d_dot,
            psi_d_ddot: a + b * r_dot,
            g: out.g.v,
            kappa: out.kappa,
        };
        // Update law (8), explicit Euler over [t_k, t_k+1].
        self.s += self.h * s_dot;
        self.s_dot = s_dot;
        (guidance, command)
    }

    /// One step of an ILOS or ALOS law: ψ_d at the path point closest to the vessel, its
    /// derivatives by the same jets along the motion, the same surge and yaw laws; then the
    /// integral state advances by explicit Euler. The estimate is not used: these laws do not
    /// know the current, so the ground velocity is the backward difference of the measured
    /// positions (R(ψ) ν_r at the first step), its rate of change the model's d/dt (R(ψ) ν_r).
    fn los_step(&mut self, m: &Measurement) -> (Guidance, Command) {
        let surge = self.surge(m);
        let relative = (
            m.psi.cos() * m.u_r - m.psi.sin() * m.v_r,
            m.psi.sin() * m.u_r + m.psi.cos() * m.v_r,
        );
        let ground = match self.last_position {
            Some((x0, y0)) => ((m.x - x0) / self.h, (m.y - y0) / self.h),
            None => relative,
        };
        let extra = [(Jet::c(ground.0 - relative.0), Jet::c(ground.1 - relative.1))];
        let velocity = |r_dot: f64| {
            let (_, x_dot, y_dot) = self.motion(m, &surge, r_dot, &extra);
            (x_dot, y_dot)
        };
        // The closest point s*: continuous from the last step (a circle's projection wraps).
        let raw = self.path.project(m.x, m.y);
        let s_star = match &self.path {
            Path::Circle { radius, .. } => {
                let lap = 2.0 * PI * radius;
                raw + lap * ((self.s - raw) / lap).round()
            }
            _ => raw,
        };
        let delta = self.delta;
        // ψ_d and its jets for s along the closest point: x_b/f = 0 at all times, so
        // ṡ = −A/B and s̈ = −C/B from the affine dependence of x_b/f's derivatives on ṡ, s̈.
        let errors = |x: Jet, y: Jet, s: Jet| {
            let f = self.path.at_jet(s);
            let (x_bf, y_bf) = guidance::frenet_errors(x, y, f.x_f, f.y_f, f.psi_f);
            (x_bf, y_bf, f)
        };
        let law = self.law;
        let integral = self.integral;
        let psi_d_of = |r_dot: f64| {
            let (x_dot, y_dot) = velocity(r_dot);
            let x1 = Jet::new(m.x, x_dot.v, 0.0);
            let y1 = Jet::new(m.y, y_dot.v, 0.0);
            let a = errors(x1, y1, Jet::new(s_star, 0.0, 0.0)).0.d1;
            let b = errors(x1, y1, Jet::new(s_star, 1.0, 0.0)).0.d1 - a;
            let s_dot = if b.abs() > 1e-9 { -a / b } else { 0.0 };
            let x2 = Jet::new(m.x, x_dot.v, x_dot.d1);
            let y2 = Jet::new(m.y, y_dot.v, y_dot.d1);
            let c = errors(x2, y2, Jet::new(s_star, s_dot, 0.0)).0.d2;
            let b2 = errors(x2, y2, Jet::new(s_star, s_dot, 1.0)).0.d2 - c;
            let s_ddot = if b2.abs() > 1e-9 { -c / b2 } else { 0.0 };
            let (_, y_bf, frame) = errors(x2, y2, Jet::new(s_star, s_dot, s_ddot));
            // The integral state as a jet: its rate, then the rate's own derivative.
            let rate = |z: Jet| match law {
                GuidanceLaw::Ilos { sigma } => {
                    let yz = y_bf + z * sigma;
                    y_bf * delta / (yz.powi2() + delta * delta)
                }
                GuidanceLaw::Alos { gamma } => {
                    y_bf * (gamma * delta) / (y_bf.powi2() + delta * delta).sqrt()
                }
                GuidanceLaw::Moe2014 => Jet::c(0.0),
            };
            let z0 = Jet::new(integral, rate(Jet::c(integral)).v, 0.0);
            let r1 = rate(z0);
            let z = Jet::new(integral, r1.v, r1.d1);
            let psi_d = match law {
                GuidanceLaw::Ilos { sigma } => {
                    frame.psi_f - ((y_bf + z * sigma) * (1.0 / delta)).atan()
                }
                _ => frame.psi_f - z - (y_bf * (1.0 / delta)).atan(),
            };
            (psi_d, y_bf, frame, s_dot, r1.v)
        };
        let (out, y_bf, frame, s_dot, z_dot) = psi_d_of(0.0);
        let a = out.d2;
        let b = psi_d_of(1.0).0.d2 - a;
        let (psi_d, psi_d_dot) = (out.v, out.d1);
        let (r_dot, command) = self.yaw(m, &surge, psi_d, psi_d_dot, a, b);
        let shown = match self.law {
            GuidanceLaw::Ilos { sigma } => sigma * self.integral,
            _ => self.integral,
        };
        let guidance = Guidance {
            s: s_star,
            s_dot,
            x_bf: 0.0,
            y_bf: y_bf.v,
            psi_f: frame.psi_f.v,
            psi_d,
            psi_d_dot,
            psi_d_ddot: a + b * r_dot,
            g: shown,
            kappa: frame.kappa,
        };
        self.integral += self.h * z_dot;
        self.last_position = Some((m.x, m.y));
        self.s = s_star;
        self.s_dot = s_dot;
        (guidance, command)
    }

    /// Surge law (13) with u_rd = U_rd constant (u̇_rd = 0):
    /// τ_u = −F_ur(v_r, r) + (d11/m11) U_rd − k_ur (u_r − U_rd), the thrust it takes, and the
    /// model's u̇_r (under the saturated thrust) and v̇_r that the derivative passes use.
    fn surge(&self, m: &Measurement) -> Surge {
        let model = &self.model;
        let p = model.params();
        let tau_u = -model.f_ur(m.v_r, m.r) + model.d11_over_m11() * self.u_rd
            - self.k_ur * (m.u_r - self.u_rd);
        let (thrust_raw, _) = model.actuators_from_tau(tau_u, 0.0);
        let thrust = thrust_raw.clamp(p.thrust_min, p.thrust_max);
        let (tau_u_applied, _) = model.tau_from_actuators(thrust, 0.0);
        Surge {
            tau_u,
            thrust_raw,
            thrust,
            u_r_dot: model.f_ur(m.v_r, m.r) - model.d11_over_m11() * m.u_r + tau_u_applied,
            v_r_dot: model.x_of(m.u_r) * m.r + model.y_of(m.u_r) * m.v_r,
        }
    }

    /// The vessel's motion as jets for the derivative passes: v_r with v̈_r for a given ṙ
    /// (v̈_r = X' u̇_r r + X ṙ + Y' u̇_r v_r + Y v̇_r), and ẋ, ẏ = R(ψ) ν_r + `extra` (the
    /// law's estimate of what the current adds, term by term).
    fn motion(
        &self,
        m: &Measurement,
        surge: &Surge,
        r_dot: f64,
        extra: &[(Jet, Jet)],
    ) -> (Jet, Jet, Jet) {
        let model = &self.model;
        let psi = Jet::new(m.psi, m.r, 0.0);
        let u_r = Jet::new(m.u_r, surge.u_r_dot, 0.0);
        let (sin, cos) = psi.sin_cos();
        let v_r_ddot = model.x_slope() * surge.u_r_dot * m.r
            + model.x_of(m.u_r) * r_dot
            + model.y_slope() * surge.u_r_dot * m.v_r
            + model.y_of(m.u_r) * surge.v_r_dot;
        let v_r = Jet::new(m.v_r, surge.v_r_dot, v_r_ddot);
        // Added one term after the other (the order fixes the rounding, hence the traces).
        let mut x_dot = cos * u_r - sin * v_r;
        let mut y_dot = sin * u_r + cos * v_r;
        for &(ex, ey) in extra {
            x_dot = x_dot + ex;
            y_dot = y_dot + ey;
        }
        (v_r, x_dot, y_dot)
    }

    /// Yaw law (14) with ERRATA E3 and E4: ṙ = F_r + τ_r = ψ̈_d − k_ψ wrap(ψ − ψ_d) − k_r (r −
    /// ψ̇_d), solved for ṙ with ψ̈_d = A + B ṙ: ṙ = (A − k_ψ ψ̃ − k_r ψ̃̇)/(1 − B); then δ and
    /// the command. Returns ṙ and the command.
    fn yaw(
        &self,
        m: &Measurement,
        surge: &Surge,
        psi_d: f64,
        psi_d_dot: f64,
        a: f64,
        b: f64,
    ) -> (f64, Command) {
        let model = &self.model;
        let p = model.params();
        let psi_err = wrap_angle(m.psi - psi_d);
        let rate_err = m.r - psi_d_dot;
        let rhs = a - self.k_psi * psi_err - self.k_r * rate_err;
        let r_dot = if (1.0 - b).abs() > 1e-6 {
            rhs / (1.0 - b)
        } else {
            rhs
        };
        let tau_r = r_dot - model.f_r(m.u_r, m.v_r, m.r);
        let (_, rudder_raw) = model.actuators_from_tau(0.0, tau_r);
        let rudder = rudder_raw.clamp(p.rudder_min, p.rudder_max);
        let command = Command {
            thrust: surge.thrust,
            rudder,
            tau_u: surge.tau_u,
            tau_r,
            thrust_saturated: surge.thrust != surge.thrust_raw,
            rudder_saturated: rudder != rudder_raw,
        };
        (r_dot, command)
    }

    /// Re-acquire s after a restart: the projection of the measured position onto the path
    /// (the update law then goes on from there; ṡ is recomputed at the next step).
    pub fn reacquire(&mut self, m: &Measurement) {
        self.s = self.path.project(m.x, m.y);
        self.s_dot = 0.0;
        self.last_position = None;
        self.nu_hat = None;
    }

    /// Skip `steps` control steps without new measurements (a real-time controller that
    /// fell behind jumps to the newest measurement): s keeps moving at the last ṡ.
    pub fn coast(&mut self, steps: u64) {
        self.s += steps as f64 * self.h * self.s_dot;
        self.last_position = None;
        self.nu_hat = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_is_in_half_open_interval() {
        assert_eq!(wrap_angle(PI), PI);
        assert_eq!(wrap_angle(-PI), PI);
        assert!((wrap_angle(3.0 * PI + 0.1) - (-PI + 0.1)).abs() < 1e-12);
        assert!((wrap_angle(-0.2) + 0.2).abs() < 1e-15);
    }

    fn controller() -> Controller {
        Controller::new(&ControllerConfig {
            vessel: protocol::VesselParams::moe2014(),
            path: protocol::PathSpec::Line {
                psi_f: 0.7,
                origin_x: 0.0,
                origin_y: 0.0,
            },
            u_rd: 5.0,
            delta: 50.0,
            k_ur: 0.1,
            k_psi: 0.04,
            k_r: 0.1,
            h: 0.05,
            s0: 0.0,
            k_x1: 4.0,
            k_y1: 4.0,
            v_max: 4.0,
            law: GuidanceLaw::Moe2014,
            velocity_gain: 1.0,
        })
        .unwrap()
    }

    /// The ground velocity behind ψ̇_d is the observer's x̂̇ = R ν_r + V̂ + K1 (x − x̂): an
    /// innovation changes ψ̇_d, and one whose correction exceeds V_max (or is not finite) is
    /// gated out. (Its match with the sampled ψ_d is cosim/tests/paper.rs.)
    #[test]
    fn innovation_enters_the_ground_velocity_and_is_gated_at_v_max() {
        let m = Measurement {
            x: 10.0,
            y: 40.0,
            psi: 0.3,
            u_r: 4.0,
            v_r: 0.2,
            r: 0.01,
        };
        let e = |dx: f64, vx: f64| Estimate {
            x_hat: m.x - dx,
            y_hat: m.y,
            vx_hat: vx,
            vy_hat: 0.5,
            ..Estimate::default()
        };
        let psi_d_dot = |est: Estimate| controller().step(&m, &est).0.psi_d_dot;
        // A 0.1 m innovation: 0.4 m/s more ground velocity in x, a different ψ̇_d.
        let base = psi_d_dot(e(0.0, -1.0));
        let innov = psi_d_dot(e(0.1, -1.0));
        assert!((innov - base).abs() > 1e-6, "the innovation changes ψ̇_d");
        // Gate: 2 m × 4/s = 8 m/s > V_max = 4 m/s → left out.
        assert_eq!(psi_d_dot(e(2.0, -1.0)), base);
        // Non-finite innovation → left out too.
        assert_eq!(psi_d_dot(e(f64::NAN, -1.0)), base);
        let mut only_y = e(0.0, -1.0);
        only_y.y_hat = f64::NAN;
        assert_eq!(psi_d_dot(only_y), base);
    }
}

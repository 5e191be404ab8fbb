//! The ocean-current observer (6), exactly discretised at the sample time.
//!
//! Owns: the observer state (x̂, ŷ, V̂_x, V̂_y), its discretisation and the saturation of
//! Assumption 8 on the estimate that leaves the observer (Remark 6: outside the loop).
//! Built from an [`ObserverConfig`] (gains, h, V_max) and the first measurement.
//! Must not: do I/O (the node package `observer/node` does), read the plant's truth, or
//! depend on another node library or the runtime (zenoh, tokio, clap).
//!
//! # Discretisation
//!
//! Per axis, (6) reads x̂̇ = a + V̂ + k1 x̃, V̂̇ = k2 x̃ with a = cos ψ u_r − sin ψ v_r the
//! measured relative-velocity term. The discrete observer is the same structure on the
//! sampled model x_{k+1} = x_k + h a_k + h V (V constant, Assumption 5):
//!
//! ```text
//! x̂_{k+1} = x̂_k + h a_k + h V̂_k + L1 (x_k − x̂_k)
//! V̂_{k+1} = V̂_k + L2 (x_k − x̂_k)
//! ```
//!
//! with the gains chosen by pole matching: the error matrix [1−L1, h; −L2, 1] gets the
//! eigenvalues e^{λ h} of the continuous error dynamics [−k1, 1; −k2, 0], i.e.
//! L1 = 2 − tr e^{Ah} and L2 = (e^{−k1 h} − 1 + L1)/h. For h → 0, L1 → k1 h and L2 → k2 h
//! (forward Euler of (6)); for any positive gains and any h > 0 the poles lie inside the
//! unit circle (forward Euler itself needs h < 2/λ_max ≈ 0.5 s for the paper's gains), and a
//! constant current is estimated without bias. h a_k uses the midpoint heading ψ_k + r_k h/2,
//! a second-order approximation of ∫ R(ψ) ν_r dt over the interval.

use nalgebra::{Matrix2, Vector2};
use protocol::{Estimate, Measurement, ObserverConfig};

/// One axis of (6): z = [position estimate, current estimate].
#[derive(Debug, Clone)]
struct Axis {
    /// Pole-matched gains L1 (dimensionless) and L2 (1/s).
    l1: f64,
    l2: f64,
    h: f64,
    z: Vector2<f64>,
    /// Innovation x_k − x̂_k of the last update, m.
    innovation: f64,
    /// Relative-velocity term a of the last update, m/s (what a prediction step holds).
    velocity_term: f64,
}

impl Axis {
    fn new(k1: f64, k2: f64, h: f64, position0: f64) -> Axis {
        let a = Matrix2::new(-k1, 1.0, -k2, 0.0);
        let phi = (a * h).exp();
        let l1 = 2.0 - phi.trace();
        let l2 = ((-k1 * h).exp() - 1.0 + l1) / h;
        Axis {
            l1,
            l2,
            h,
            z: Vector2::new(position0, 0.0),
            innovation: 0.0,
            velocity_term: 0.0,
        }
    }

    /// Error matrix of the discrete observer (its eigenvalues are e^{λh}).
    #[cfg(test)]
    fn error_matrix(&self) -> Matrix2<f64> {
        Matrix2::new(1.0 - self.l1, self.h, -self.l2, 1.0)
    }

    fn advance(&mut self, position: f64, velocity_term: f64) {
        let e = position - self.z[0];
        self.innovation = e;
        self.velocity_term = velocity_term;
        self.z = Vector2::new(
            self.z[0] + self.h * (velocity_term + self.z[1]) + self.l1 * e,
            self.z[1] + self.l2 * e,
        );
    }

    /// The model alone over one interval: x̂ += h (a + V̂) with a held from the last update,
    /// V̂ unchanged (no innovation).
    fn predict(&mut self) {
        self.innovation = 0.0;
        self.z[0] += self.h * (self.velocity_term + self.z[1]);
    }

    /// The model over one interval with this step's relative-velocity term `a` but no
    /// position (no innovation): x̂ += h (a + V̂), V̂ unchanged.
    fn coast(&mut self, velocity_term: f64) {
        self.innovation = 0.0;
        self.velocity_term = velocity_term;
        self.z[0] += self.h * (velocity_term + self.z[1]);
    }

    /// Rate of V̂ over the last interval: (V̂_{k+1} − V̂_k)/h = L2 (x_k − x̂_k)/h, m/s².
    fn current_rate(&self) -> f64 {
        self.l2 * self.innovation / self.h
    }
}

/// The current observer (6).
#[derive(Debug, Clone)]
pub struct Observer {
    x: Axis,
    y: Axis,
    v_max: f64,
}

impl Observer {
    /// The observer started on the first measurement: x̂ = x(0), ŷ = y(0), V̂ = 0 (ERRATA
    /// E6). It exists only once a measurement does, so it never estimates from nothing.
    pub fn start(config: &ObserverConfig, first: &Measurement) -> Observer {
        Observer {
            x: Axis::new(config.k_x1, config.k_x2, config.h, first.x),
            y: Axis::new(config.k_y1, config.k_y2, config.h, first.y),
            v_max: config.v_max,
        }
    }

    /// Unsaturated state [x̂, ŷ, V̂_x, V̂_y].
    pub fn raw_state(&self) -> [f64; 4] {
        [self.x.z[0], self.y.z[0], self.x.z[1], self.y.z[1]]
    }

    /// The estimate for the current step, saturated per Assumption 8:
    /// √(V̂_x² + V̂_y²) ≤ V_max (a radial projection), with the time derivative of the
    /// saturated estimate by the chain rule.
    pub fn estimate(&self) -> Estimate {
        let v = Vector2::new(self.x.z[1], self.y.z[1]);
        let v_dot = Vector2::new(self.x.current_rate(), self.y.current_rate());
        let norm = v.norm();
        let (v_out, v_dot_out, saturated) = if norm > self.v_max && norm > 0.0 {
            let scale = self.v_max / norm;
            // d/dt (V V_max/|V|) = V_max/|V| (V̇ − (V·V̇) V/|V|²)
            let radial = v * (v.dot(&v_dot) / (norm * norm));
            (v * scale, (v_dot - radial) * scale, true)
        } else {
            (v, v_dot, false)
        };
        Estimate {
            x_hat: self.x.z[0],
            y_hat: self.y.z[0],
            vx_hat: v_out[0],
            vy_hat: v_out[1],
            vx_hat_dot: v_dot_out[0],
            vy_hat_dot: v_dot_out[1],
            saturated,
        }
    }

    /// Advance over [t_k, t_k+1] without a measurement (it was lost, or a quantity of it is
    /// not available): prediction only. x̂ and ŷ move with the model, the relative-velocity
    /// term held from the last measurement; V̂ stays (Assumption 5: the current is constant)
    /// and its rate is 0.
    pub fn predict(&mut self) {
        self.x.predict();
        self.y.predict();
    }

    /// Advance over [t_k, t_k+1] with measurement k that has no position fix (x, y NaN: the
    /// position sensor is slower than the control rate): the model with this step's heading
    /// and relative velocities, no innovation, V̂ unchanged.
    pub fn update_without_position(&mut self, m: &Measurement) {
        let (sin, cos) = (m.psi + 0.5 * m.r * self.x.h).sin_cos();
        self.x.coast(cos * m.u_r - sin * m.v_r);
        self.y.coast(sin * m.u_r + cos * m.v_r);
    }

    /// Advance over [t_k, t_k+1] with measurement k held: without a position fix (x, y NaN)
    /// the model with this step's velocities, without any usable velocity a prediction.
    /// Returns which of the three it was.
    pub fn update(&mut self, m: &Measurement) -> Update {
        let motion = [m.psi, m.u_r, m.v_r, m.r].iter().all(|v| v.is_finite());
        if !motion {
            self.predict();
            return Update::Predicted;
        }
        if !(m.x.is_finite() && m.y.is_finite()) {
            self.update_without_position(m);
            return Update::WithoutPosition;
        }
        let (sin, cos) = (m.psi + 0.5 * m.r * self.x.h).sin_cos();
        self.x.advance(m.x, cos * m.u_r - sin * m.v_r);
        self.y.advance(m.y, sin * m.u_r + cos * m.v_r);
        Update::Full
    }
}

/// What [`Observer::update`] made of a measurement.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Update {
    /// Position and motion: the full step of (6).
    Full,
    /// No position fix (a slower position sensor): the model with this step's motion.
    WithoutPosition,
    /// No usable motion either: a prediction with the last velocity term.
    Predicted,
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn scenario(k1: f64, k2: f64, h: f64, v_max: f64) -> ObserverConfig {
        ObserverConfig {
            k_x1: k1,
            k_y1: k1,
            k_x2: k2,
            k_y2: k2,
            h,
            v_max,
        }
    }

    /// The paper-line start (ERRATA E6): (0, 200), at rest.
    fn start(s: &ObserverConfig) -> Observer {
        Observer::start(
            s,
            &Measurement {
                y: 200.0,
                ..Measurement::default()
            },
        )
    }

    /// Run the observer against a ship turning at constant rate in a constant current;
    /// return |Ṽ| at the start and after `t_end`.
    fn current_error(s: &ObserverConfig, t_end: f64) -> (f64, f64) {
        let (vx, vy) = (-1.0, 1.2);
        let mut obs = start(s);
        let steps = (t_end / s.h).round() as usize;
        let (u_r, v_r, r) = (5.0, 0.3, 0.0);
        let (mut x, mut y, mut psi) = (0.0, 200.0, 0.3);
        for _ in 0..steps {
            obs.update(&Measurement {
                x,
                y,
                psi,
                u_r,
                v_r,
                r,
            });
            // exact motion for r = 0
            x += s.h * (psi.cos() * u_r - psi.sin() * v_r + vx);
            y += s.h * (psi.sin() * u_r + psi.cos() * v_r + vy);
            psi += r * s.h;
        }
        let e = obs.estimate();
        (f64::hypot(vx, vy), f64::hypot(e.vx_hat - vx, e.vy_hat - vy))
    }

    /// A step without a position fix is the model with this step's velocities and no
    /// innovation: the same as a full step fed x = x̂ (zero innovation), and a NaN position
    /// never reaches the state.
    #[test]
    fn a_step_without_a_fix_is_a_step_with_zero_innovation() {
        let s = scenario(4.0, 0.05, 0.05, 4.0);
        let mut a = start(&s);
        let mut b = start(&s);
        let m = |x: f64, y: f64| Measurement {
            x,
            y,
            psi: 0.4,
            u_r: 5.0,
            v_r: 0.2,
            r: 0.01,
        };
        a.update(&m(1.0, 201.0));
        b.update(&m(1.0, 201.0));
        let [xh, yh, ..] = b.raw_state();
        a.update(&m(f64::NAN, f64::NAN));
        b.update(&m(xh, yh));
        assert_eq!(a.raw_state(), b.raw_state());
        assert!(a.raw_state().iter().all(|v| v.is_finite()));
        let mut bad = m(1.0, 201.0);
        bad.u_r = f64::NAN;
        a.update(&bad);
        assert!(
            a.raw_state().iter().all(|v| v.is_finite()),
            "a NaN velocity predicts"
        );
    }

    proptest! {
        /// For any positive gains and sample time the discrete observer is stable and its
        /// current error decays.
        #[test]
        fn error_decays_for_any_positive_gains(k1 in 0.05f64..50.0, k2 in 0.005f64..5.0, h in 0.001f64..1.0) {
            let s = scenario(k1, k2, h, 100.0);
            let obs = start(&s);
            let eig = obs.x.error_matrix().complex_eigenvalues();
            prop_assert!(eig.iter().all(|l| l.norm() < 1.0), "eig Φ = {eig:?}");
            // Steps for the slowest discrete mode to shrink by 200.
            let rho = eig.iter().map(|l| l.norm()).fold(0.0, f64::max);
            let steps = 0.005f64.ln() / rho.ln();
            prop_assume!(steps < 300_000.0);
            let t_end = steps.max(20.0) * h;
            let (e0, e_end) = current_error(&s, t_end);
            prop_assert!(e_end < 0.05 * e0, "|Ṽ| {e0} → {e_end} after {t_end} s");
        }
    }

    #[test]
    fn prediction_follows_the_model_with_the_last_velocity_term() {
        let s = scenario(4.0, 0.05, 0.05, 4.0);
        let mut obs = start(&s);
        let m = Measurement {
            y: 200.0,
            psi: 0.3,
            u_r: 5.0,
            v_r: 0.2,
            r: 0.0,
            ..Measurement::default()
        };
        for _ in 0..200 {
            obs.update(&m);
        }
        let before = obs.raw_state();
        let a = (
            0.3f64.cos() * 5.0 - 0.3f64.sin() * 0.2,
            0.3f64.sin() * 5.0 + 0.3f64.cos() * 0.2,
        );
        for _ in 0..10 {
            obs.predict();
        }
        let after = obs.raw_state();
        // Ten steps of x̂ += h (a + V̂), V̂ unchanged, computed independently.
        assert!((after[0] - (before[0] + 10.0 * 0.05 * (a.0 + before[2]))).abs() < 1e-9);
        assert!((after[1] - (before[1] + 10.0 * 0.05 * (a.1 + before[3]))).abs() < 1e-9);
        assert_eq!((after[2], after[3]), (before[2], before[3]));
        let e = obs.estimate();
        assert_eq!((e.vx_hat_dot, e.vy_hat_dot), (0.0, 0.0));
    }

    #[test]
    fn paper_gains_converge_to_the_current() {
        let s = scenario(4.0, 0.05, 0.05, 4.0);
        let (_, e) = current_error(&s, 800.0);
        // Slowest pole: λ ≈ −0.0125 1/s, so |Ṽ| ≈ 1.56 e^{−10} after 800 s.
        assert!(e < 2e-4, "{e}");
    }

    #[test]
    fn saturation_projects_onto_v_max() {
        let s = scenario(4.0, 0.05, 0.05, 0.5);
        let mut obs = start(&s);
        for i in 0..16000 {
            let t = f64::from(i) * 0.05;
            obs.update(&Measurement {
                x: -t,
                y: 200.0 + 1.2 * t,
                ..Measurement::default()
            });
        }
        let e = obs.estimate();
        assert!(e.saturated);
        assert!((e.vx_hat.hypot(e.vy_hat) - 0.5).abs() < 1e-12);
        // Direction kept: V̂ ∥ (−1, 1.2).
        assert!((e.vy_hat / e.vx_hat - -1.2).abs() < 1e-6);
        let raw = obs.raw_state();
        assert!(
            raw[2].hypot(raw[3]) > 1.5,
            "the loop itself is not saturated (Remark 6)"
        );
    }
}

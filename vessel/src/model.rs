//! The 3-DOF maneuvering model (2)–(3) and the component-form functions of the Appendix.

use nalgebra::{Matrix3, Matrix3x2, Vector2, Vector3};
use protocol::VesselParams;

/// A vessel model: the matrices of (3) and the functions X, Y, F_ur, F_r derived from them.
#[derive(Debug, Clone)]
pub struct VesselModel {
    params: VesselParams,
    m_inv: Matrix3<f64>,
    /// D of (3).
    d: Matrix3<f64>,
    /// M⁻¹ B.
    m_inv_b: Matrix3x2<f64>,
    /// m22 m33 − m23².
    det: f64,
}

impl VesselModel {
    /// Build the model. The parameters must have passed scenario validation (M positive
    /// definite); with a singular M the inverse falls back to zero and every rate is zero.
    pub fn new(params: VesselParams) -> VesselModel {
        let p = &params;
        let m = Matrix3::new(p.m11, 0.0, 0.0, 0.0, p.m22, p.m23, 0.0, p.m23, p.m33);
        let d = Matrix3::new(p.d11, 0.0, 0.0, 0.0, p.d22, p.d23, 0.0, p.d32, p.d33);
        let b = Matrix3x2::new(p.b11, 0.0, 0.0, p.b22, 0.0, p.b32);
        let m_inv = m.try_inverse().unwrap_or_else(Matrix3::zeros);
        VesselModel {
            params,
            m_inv,
            d,
            m_inv_b: m_inv * b,
            det: p.m22 * p.m33 - p.m23 * p.m23,
        }
    }

    #[inline]
    pub fn params(&self) -> &VesselParams {
        &self.params
    }

    /// C(ν_r) of (3).
    pub fn coriolis(&self, nu_r: &Vector3<f64>) -> Matrix3<f64> {
        let p = &self.params;
        let (u_r, v_r, r) = (nu_r[0], nu_r[1], nu_r[2]);
        let c13 = -p.m22 * v_r - p.m23 * r;
        let c23 = p.m11 * u_r;
        Matrix3::new(0.0, 0.0, c13, 0.0, 0.0, c23, -c13, -c23, 0.0)
    }

    /// ν̇_r from (2) solved directly: ν̇_r = M⁻¹ (B f − C(ν_r) ν_r − D ν_r), f = [T, δ].
    /// M⁻¹ τ: the acceleration an external force and moment τ = (X, Y, N) (N, N, N·m) adds.
    #[inline]
    pub fn acceleration_of(&self, tau: &Vector3<f64>) -> Vector3<f64> {
        self.m_inv * tau
    }

    pub fn nu_r_dot(&self, nu_r: &Vector3<f64>, thrust: f64, rudder: f64) -> Vector3<f64> {
        let rhs = -self.coriolis(nu_r) * nu_r - self.d * nu_r;
        self.m_inv * rhs + self.m_inv_b * Vector2::new(thrust, rudder)
    }

    /// (26): X(u_r) = (m23² − m11 m33)/(m22 m33 − m23²) u_r + (d33 m23 − d23 m33)/(m22 m33 − m23²).
    #[inline]
    pub fn x_of(&self, u_r: f64) -> f64 {
        self.x_slope() * u_r + self.x_offset()
    }

    /// dX/du_r (X is affine in u_r).
    #[inline]
    pub fn x_slope(&self) -> f64 {
        let p = &self.params;
        (p.m23 * p.m23 - p.m11 * p.m33) / self.det
    }

    #[inline]
    fn x_offset(&self) -> f64 {
        let p = &self.params;
        (p.d33 * p.m23 - p.d23 * p.m33) / self.det
    }

    /// (27): Y(u_r) = (m22 m23 − m11 m23)/(m22 m33 − m23²) u_r − (d22 m33 − d32 m23)/(m22 m33 − m23²).
    #[inline]
    pub fn y_of(&self, u_r: f64) -> f64 {
        self.y_slope() * u_r + self.y_offset()
    }

    /// dY/du_r (Y is affine in u_r).
    #[inline]
    pub fn y_slope(&self) -> f64 {
        let p = &self.params;
        (p.m22 * p.m23 - p.m11 * p.m23) / self.det
    }

    #[inline]
    fn y_offset(&self) -> f64 {
        let p = &self.params;
        -(p.d22 * p.m33 - p.d32 * p.m23) / self.det
    }

    /// (25) with ERRATA E1: F_ur(v_r, r) = (m22 v_r + m23 r) r / m11.
    #[inline]
    pub fn f_ur(&self, v_r: f64, r: f64) -> f64 {
        let p = &self.params;
        (p.m22 * v_r + p.m23 * r) * r / p.m11
    }

    /// (28): F_r(u_r, v_r, r) = [m23 d22 − m22 (d32 + (m22 − m11) u_r)]/(m22 m33 − m23²) v_r
    ///                        + [m23 (d23 + m11 u_r) − m22 (d33 + m23 u_r)]/(m22 m33 − m23²) r.
    #[inline]
    pub fn f_r(&self, u_r: f64, v_r: f64, r: f64) -> f64 {
        let p = &self.params;
        let cv = (p.m23 * p.d22 - p.m22 * (p.d32 + (p.m22 - p.m11) * u_r)) / self.det;
        let cr = (p.m23 * (p.d23 + p.m11 * u_r) - p.m22 * (p.d33 + p.m23 * u_r)) / self.det;
        cv * v_r + cr * r
    }

    /// d11 / m11, 1/s.
    #[inline]
    pub fn d11_over_m11(&self) -> f64 {
        self.params.d11 / self.params.m11
    }

    /// M⁻¹ B f = [τ_u, 0, τ_r]: τ_u and τ_r produced by thrust T (N) and rudder δ (rad).
    #[inline]
    pub fn tau_from_actuators(&self, thrust: f64, rudder: f64) -> (f64, f64) {
        let t = self.m_inv_b * Vector2::new(thrust, rudder);
        (t[0], t[2])
    }

    /// Inverse of [`Self::tau_from_actuators`]: T = τ_u / (M⁻¹B)₁₁, δ = τ_r / (M⁻¹B)₃₂.
    #[inline]
    pub fn actuators_from_tau(&self, tau_u: f64, tau_r: f64) -> (f64, f64) {
        (tau_u / self.m_inv_b[(0, 0)], tau_r / self.m_inv_b[(2, 1)])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn preset_gives_the_papers_x_and_y() {
        let m = VesselModel::new(VesselParams::moe2014());
        assert!((m.x_of(5.0) - -2.8480).abs() < 5e-5, "{}", m.x_of(5.0));
        assert!((m.y_of(5.0) - -0.3774).abs() < 5e-5, "{}", m.y_of(5.0));
    }

    fn general_params() -> VesselParams {
        // A ship with off-diagonal M and D; b22 chosen so that m33 b22 = m23 b32 (x_g*).
        let mut p = VesselParams::moe2014();
        p.m23 = 1.3;
        p.d23 = 2.0;
        p.b22 = p.m23 * p.b32 / p.m33;
        p
    }

    proptest! {
        /// X, Y, F_ur, F_r of the Appendix (with E1) agree with M ν̇ = −C ν − D ν + B f.
        #[test]
        fn component_form_matches_direct_solve(u_r in -2.0f64..8.0, v_r in -3.0f64..3.0, r in -1.0f64..1.0,
                                               thrust in -60.0f64..60.0, rudder in -0.6f64..0.6, general in any::<bool>()) {
            let p = if general { general_params() } else { VesselParams::moe2014() };
            let m = VesselModel::new(p);
            let nu = Vector3::new(u_r, v_r, r);
            let direct = m.nu_r_dot(&nu, thrust, rudder);
            let (tau_u, tau_r) = m.tau_from_actuators(thrust, rudder);
            let u_dot = m.f_ur(v_r, r) - m.d11_over_m11() * u_r + tau_u;
            let v_dot = m.x_of(u_r) * r + m.y_of(u_r) * v_r;
            let r_dot = m.f_r(u_r, v_r, r) + tau_r;
            prop_assert!((direct[0] - u_dot).abs() < 1e-9, "u̇ {} vs {}", direct[0], u_dot);
            prop_assert!((direct[1] - v_dot).abs() < 1e-9, "v̇ {} vs {}", direct[1], v_dot);
            prop_assert!((direct[2] - r_dot).abs() < 1e-9, "ṙ {} vs {}", direct[2], r_dot);
            let (t2, d2) = m.actuators_from_tau(tau_u, tau_r);
            prop_assert!((t2 - thrust).abs() < 1e-9 && (d2 - rudder).abs() < 1e-9);
        }
    }
}

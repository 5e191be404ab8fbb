//! Classical fixed-step fourth-order Runge–Kutta.

use std::ops::{Add, Mul};

/// One RK4 step of ẏ = f(y) from y over dt:
/// y₊ = y + dt/6 (k1 + 2 k2 + 2 k3 + k4).
pub fn step<S, F>(f: F, y: &S, dt: f64) -> S
where
    S: Copy + Add<Output = S> + Mul<f64, Output = S>,
    F: Fn(&S) -> S,
{
    let k1 = f(y);
    let k2 = f(&(*y + k1 * (0.5 * dt)));
    let k3 = f(&(*y + k2 * (0.5 * dt)));
    let k4 = f(&(*y + k3 * dt));
    *y + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (dt / 6.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;

    /// Harmonic oscillator ẍ = −x from (1, 0): exact x(t) = cos t. Halving dt must divide
    /// the global error at t = 10 by 2⁴ = 16.
    #[test]
    fn converges_at_fourth_order() {
        let error = |n: u32| {
            let dt = 10.0 / f64::from(n);
            let mut y = Vector2::new(1.0, 0.0);
            for _ in 0..n {
                y = step(|s: &Vector2<f64>| Vector2::new(s[1], -s[0]), &y, dt);
            }
            (y[0] - 10f64.cos()).abs()
        };
        let errors: Vec<f64> = [200, 400, 800, 1600].iter().map(|&n| error(n)).collect();
        for w in errors.windows(2) {
            let order = (w[0] / w[1]).log2();
            assert!(
                (order - 4.0).abs() < 0.08,
                "observed order {order}, errors {errors:?}"
            );
        }
    }
}

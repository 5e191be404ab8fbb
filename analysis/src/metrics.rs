//! The metric definitions, once: the run summary ([`crate::summary`]), `cosim report`,
//! `cosim compare`, the sweeps and the fault report all measure with these.
//!
//! Two cross-track errors, named as what they are:
//! - [`y_e`]: the signed distance of a position to the nearest path point, the same for
//!   every guidance law (what `cosim compare` and the sweeps rank laws by);
//! - [`y_bf`]: the cross-track error in the path frame at the controller's path variable s
//!   (the paper's y_b/f, eq. (12), which the Moe et al. law drives to 0; the summary's).

use vessel::Path;

/// On the path: |error| below this, m.
pub const ON_PATH_M: f64 = 1.0;

/// y_e of position (x, y): its signed distance to the nearest point of `path` (positive to
/// the left of the path's direction) — y_b/f at the s of that point, m.
pub fn y_e(path: &Path, (x, y): (f64, f64)) -> f64 {
    y_bf(path, path.project(x, y), (x, y))
}

/// y_b/f of position (x, y) in the path frame at path variable `s` (eq. (12)), m.
pub fn y_bf(path: &Path, s: f64, (x, y): (f64, f64)) -> f64 {
    let p = path.at(s);
    let (sin, cos) = p.psi_f.sin_cos();
    -sin * (x - p.x_f) + cos * (y - p.y_f)
}

/// |V̂ − V_c|: the observer's current estimate against the true current, m/s.
pub fn current_error((vx_hat, vy_hat): (f64, f64), (vc_x, vc_y): (f64, f64)) -> f64 {
    (vx_hat - vc_x).hypot(vy_hat - vc_y)
}

/// Time to the path, fed step by step: the first time after which |error| <
/// [`ON_PATH_M`] for the rest of the run — the time of the first step of the last stretch
/// on the path, the first step's if the run never left it, `None` if it ends off the path. A
/// non-finite error is off the path.
#[derive(Debug, Clone, Default)]
pub struct TimeToPath {
    on_since: Option<f64>,
}

impl TimeToPath {
    pub fn add(&mut self, t: f64, error: f64) {
        let on = error.abs() < ON_PATH_M;
        if !on {
            self.on_since = None;
        } else if self.on_since.is_none() {
            self.on_since = Some(t);
        }
    }

    /// The time to the path of the steps so far, s.
    pub fn value(&self) -> Option<f64> {
        self.on_since
    }

    /// The time to the path of a whole series of (t, error).
    pub fn of(series: impl IntoIterator<Item = (f64, f64)>) -> Option<f64> {
        let mut t = TimeToPath::default();
        for (time, e) in series {
            t.add(time, e);
        }
        t.value()
    }
}

/// Root mean square, 0 for no values.
pub fn rms(values: &[f64]) -> f64 {
    if values.is_empty() {
        0.0
    } else {
        (values.iter().map(|v| v * v).sum::<f64>() / values.len() as f64).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line() -> Path {
        // The paper line: through the origin at ψ_f = 40°.
        Path::new(&protocol::PathSpec::Line {
            psi_f: 40f64.to_radians(),
            origin_x: 0.0,
            origin_y: 0.0,
        })
        .unwrap()
    }

    /// On a straight line the two cross-track errors are one: y_b/f at any s equals y_e, the
    /// distance d of a point placed at d · (−sin ψ_f, cos ψ_f) from a path point.
    #[test]
    fn on_a_line_y_e_and_y_bf_are_the_distance_to_it() {
        let path = line();
        let psi = 40f64.to_radians();
        for (along, d) in [(0.0, 5.0), (30.0, -2.5), (100.0, 0.25)] {
            let p = (
                along * psi.cos() - d * psi.sin(),
                along * psi.sin() + d * psi.cos(),
            );
            assert!((y_e(&path, p) - d).abs() < 1e-9, "{p:?}");
            for s in [0.0, along, along + 50.0] {
                assert!((y_bf(&path, s, p) - d).abs() < 1e-9, "s = {s}");
            }
        }
    }

    #[test]
    fn time_to_path_is_the_start_of_the_last_stretch_on_it() {
        let t = |e: &[f64]| TimeToPath::of(e.iter().enumerate().map(|(k, e)| (k as f64 * 0.5, *e)));
        assert_eq!(t(&[5.0, 2.0, 0.5, 1.5, 0.9, 0.2]), Some(2.0));
        assert_eq!(t(&[0.1, -0.2]), Some(0.0));
        assert_eq!(t(&[0.1, 1.0]), None);
        assert_eq!(t(&[0.1, f64::NAN, 0.3]), Some(1.0));
        assert_eq!(t(&[]), None);
    }

    #[test]
    fn current_error_and_rms_by_hand() {
        assert!((current_error((0.3, 0.4), (0.0, 0.0)) - 0.5).abs() < 1e-15);
        assert!((rms(&[3.0, -4.0]) - 12.5f64.sqrt()).abs() < 1e-15);
        assert_eq!(rms(&[]), 0.0);
    }
}

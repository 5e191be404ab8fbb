//! The one place where the paper's NED frame (x north, y east, z down, ψ from north towards
//! east) is converted to Foxglove's right-handed, z-up 3D frame (ENU: x east, y north).

/// ENU position (x east, y north, z up) of a NED position (x north, y east), m.
pub fn enu_from_ned(x_north: f64, y_east: f64) -> (f64, f64, f64) {
    (y_east, x_north, 0.0)
}

/// ENU yaw (from east towards north, about +z) of a NED heading ψ (from north towards east).
pub fn enu_yaw_from_heading(psi: f64) -> f64 {
    std::f64::consts::FRAC_PI_2 - psi
}

/// Quaternion (x, y, z, w) of a rotation by `yaw` about +z.
pub fn quaternion_from_yaw(yaw: f64) -> (f64, f64, f64, f64) {
    let (s, c) = (0.5 * yaw).sin_cos();
    (0.0, 0.0, s, c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn north_is_enu_y_and_east_is_enu_x() {
        assert_eq!(enu_from_ned(10.0, 0.0), (0.0, 10.0, 0.0));
        assert_eq!(enu_from_ned(0.0, 10.0), (10.0, 0.0, 0.0));
        // Heading north (ψ = 0) points along ENU +y: yaw 90°.
        assert_eq!(enu_yaw_from_heading(0.0), FRAC_PI_2);
        // Heading east (ψ = 90°) points along ENU +x: yaw 0.
        assert!(enu_yaw_from_heading(FRAC_PI_2).abs() < 1e-15);
    }
}

//! Units: every unit an FMU variable may carry, as FMI 2.0 `<Unit>` definitions in SI base
//! units, and the units of the scenario keys that become parameters.

/// A unit's name and its exponents of the SI base units (kg, m, s, rad) with its factor to
/// them (1 but for degrees).
pub struct UnitDef {
    pub name: &'static str,
    pub kg: i32,
    pub m: i32,
    pub s: i32,
    pub rad: i32,
    pub factor: f64,
}

const fn unit(name: &'static str, kg: i32, m: i32, s: i32, rad: i32) -> UnitDef {
    UnitDef {
        name,
        kg,
        m,
        s,
        rad,
        factor: 1.0,
    }
}

/// Every unit our variables use.
pub const UNITS: &[UnitDef] = &[
    unit("m", 0, 1, 0, 0),
    unit("s", 0, 0, 1, 0),
    unit("kg", 1, 0, 0, 0),
    unit("rad", 0, 0, 0, 1),
    unit("m/s", 0, 1, -1, 0),
    unit("m/s2", 0, 1, -2, 0),
    unit("rad/s", 0, 0, -1, 1),
    unit("rad/s2", 0, 0, -2, 1),
    unit("1/s", 0, 0, -1, 0),
    unit("1/s2", 0, 0, -2, 0),
    unit("1/m", 0, -1, 0, 0),
    unit("N", 1, 1, -2, 0),
    unit("N.m", 1, 2, -2, 0),
    unit("kg.m", 1, 1, 0, 0),
    unit("kg.m2", 1, 2, 0, 0),
    unit("kg/s", 1, 0, -1, 0),
    unit("kg.m/s", 1, 1, -1, 0),
    unit("kg.m2/s", 1, 2, -1, 0),
    UnitDef {
        name: "deg/s",
        kg: 0,
        m: 0,
        s: -1,
        rad: 1,
        factor: std::f64::consts::PI / 180.0,
    },
    UnitDef {
        name: "deg",
        kg: 0,
        m: 0,
        s: 0,
        rad: 1,
        factor: std::f64::consts::PI / 180.0,
    },
];

/// The unit of a scenario key that is a parameter, by its last part ("" where the scenario
/// documents none, e.g. the actuator gains b11, b22, b32).
pub fn of_key(key: &str) -> &'static str {
    match key {
        "current.at" | "current.period" => return "s",
        "current.to_x" | "current.to_y" | "current.amplitude" | "current.max_speed" => {
            return "m/s"
        }
        "current.rate_x" | "current.rate_y" => return "m/s2",
        "current.mu" | "disturbance.mu" | "sensors.position_rate" => return "1/s",
        "sensors.sigma_pos" => return "m",
        "sensors.sigma_vel" => return "m/s",
        "disturbance.sigma_x"
        | "disturbance.sigma_y"
        | "disturbance.max_x"
        | "disturbance.max_y" => return "N",
        "disturbance.sigma_n" | "disturbance.max_n" => return "N.m",
        _ => {}
    }
    let leaf = key.rsplit('.').next().unwrap_or(key);
    if leaf.ends_with("_deg") {
        return "deg";
    }
    if leaf.ends_with("_deg_s") {
        return "deg/s";
    }
    match leaf {
        "h" | "plant_substep" | "duration" => "s",
        "m11" | "m22" => "kg",
        "m23" => "kg.m",
        "m33" => "kg.m2",
        "d11" | "d22" => "kg/s",
        "d23" | "d32" => "kg.m/s",
        "d33" => "kg.m2/s",
        "thrust_min" | "thrust_max" => "N",
        "x" | "y" | "s" | "delta" | "radius" | "center_x" | "center_y" | "origin_x"
        | "origin_y" | "turn_radius" => "m",
        "v_x" | "v_y" | "u_r" | "v_r" | "u_rd" | "v_max" => "m/s",
        "r" => "rad/s",
        "k_ur" | "k_r" | "k_x1" | "k_y1" => "1/s",
        "k_psi" | "k_x2" | "k_y2" => "1/s2",
        _ => "",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_unit_of_a_key_and_a_field_is_defined() {
        let defined = |u: &str| u.is_empty() || UNITS.iter().any(|d| d.name == u);
        for key in [
            "time.h",
            "vessel.m23",
            "vessel.d33",
            "initial.psi_deg",
            "guidance.k_psi",
            "controller.k_psi",
            "vessel.b11",
            "sensors.sigma_r_deg_s",
            "disturbance.max_n",
            "current.rate_x",
        ] {
            assert!(defined(of_key(key)), "{key}");
        }
        use crate::fields::Fields;
        for (_, u) in protocol::Truth::REALS
            .iter()
            .chain(protocol::Guidance::REALS)
            .chain(protocol::Command::REALS)
            .chain(protocol::Estimate::REALS)
        {
            assert!(defined(u), "{u}");
        }
        assert_eq!(of_key("initial.psi_deg"), "deg");
        assert_eq!(of_key("vessel.b11"), "");
        // 1 deg is π/180 rad.
        let deg = UNITS.iter().find(|d| d.name == "deg").map(|d| d.factor);
        assert_eq!(deg, Some(std::f64::consts::PI / 180.0));
    }
}

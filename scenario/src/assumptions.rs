//! The paper's assumptions, evaluated from a scenario before a run.
//!
//! Uses the true ship (`[vessel]`): the theorem is about the ship that is steered. With the
//! notation of Section III, X^U = |X(U_rd)| and Y^U = |Y(U_rd)|.

use crate::Scenario;
use vessel::{Path, PathError, VesselModel};

/// One assumption evaluated: `value op bound`, with the margin (positive when it holds).
#[derive(Debug, Clone, PartialEq)]
pub struct Check {
    /// "Assumption 9", …
    pub assumption: &'static str,
    /// What is compared, e.g. "Δ".
    pub quantity: &'static str,
    /// Unit of value and bound ("m", "m/s", "1/m", "1/s").
    pub unit: &'static str,
    pub value: f64,
    /// "<" or ">".
    pub op: &'static str,
    pub bound: f64,
    pub holds: bool,
    /// Part of the analysis of the scenario's guidance law (Assumptions 9 and 10 are the
    /// Moe et al. law's bounds on Δ and κ; under ILOS or ALOS they are shown, not enforced).
    pub applies: bool,
}

impl Check {
    fn new(
        assumption: &'static str,
        quantity: &'static str,
        unit: &'static str,
        value: f64,
        op: &'static str,
        bound: f64,
    ) -> Check {
        let holds = match op {
            "<" => value < bound,
            _ => value > bound,
        };
        Check {
            assumption,
            quantity,
            unit,
            value,
            op,
            bound,
            holds,
            applies: true,
        }
    }

    /// value − bound signed so that positive means "holds".
    pub fn margin(&self) -> f64 {
        match self.op {
            "<" => self.bound - self.value,
            _ => self.value - self.bound,
        }
    }

    /// e.g. `Δ = 5 m violates Assumption 9: needs Δ > 12.0 m`.
    pub fn violation(&self) -> String {
        format!(
            "{q} = {v} {u} violates {a}: needs {q} {op} {b} {u}",
            q = self.quantity,
            v = short(self.value),
            u = self.unit,
            a = self.assumption,
            op = self.op,
            b = significant(self.bound)
        )
    }
}

/// Three significant digits, at least one decimal: 11.9987 → "12.0", 0.044166 → "0.0442".
pub fn significant(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v:.1}");
    }
    let digits = (2 - v.abs().log10().floor() as i32).max(1) as usize;
    let s = format!("{v:.digits$}");
    let t = s.trim_end_matches('0');
    if t.ends_with('.') {
        format!("{t}0")
    } else {
        t.to_string()
    }
}

/// A value as written (5 → "5") when short, else four significant digits.
fn short(v: f64) -> String {
    let s = format!("{v}");
    if s.len() <= 7 {
        return s;
    }
    let digits = (3 - v.abs().log10().floor() as i32).max(0) as usize;
    format!("{v:.digits$}")
}

/// X(U_rd), Y(U_rd), κ_max and every check.
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    /// X(U_rd), m/s (eq. 26).
    pub x_urd: f64,
    /// Y(U_rd), 1/s (eq. 27).
    pub y_urd: f64,
    /// κ_max, 1/m.
    pub kappa_max: f64,
    pub checks: Vec<Check>,
}

impl Report {
    pub fn first_violation(&self) -> Option<&Check> {
        self.checks.iter().find(|c| c.applies && !c.holds)
    }
}

/// A scenario that breaks an assumption of the paper.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AssumptionError {
    #[error("{}", .0.violation())]
    Violated(Check),
    #[error(transparent)]
    Path(#[from] PathError),
}

/// Evaluate Assumptions 5, 6, 7, 9, 10 for a scenario.
pub fn evaluate(s: &Scenario) -> Result<Report, PathError> {
    let model = VesselModel::new(s.vessel);
    let path = Path::new(&s.path)?;
    let x_urd = model.x_of(s.u_rd);
    let y_urd = model.y_of(s.u_rd);
    let (xu, yu) = (x_urd.abs(), y_urd.abs());
    let kappa_max = path.kappa_max();
    let mut checks = vec![
        Check::new(
            "Assumption 5",
            "|V_c|",
            "m/s",
            max_current_speed(s),
            "<",
            s.v_max,
        ),
        Check::new("Assumption 6", "Y(U_rd)", "1/s", y_urd, "<", 0.0),
        // −U_rd + a ≤ X(U_rd) with a > 0 (the upper bound X ≤ |X| always holds).
        Check::new("Assumption 6", "X(U_rd)", "m/s", x_urd, ">", -s.u_rd),
        Check::new("Assumption 7", "V_max", "m/s", s.v_max, "<", s.u_rd),
    ];
    // Assumption 10: κ_max < Y^U / (3 X^U).
    let kappa_bound = if xu > 0.0 {
        yu / (3.0 * xu)
    } else {
        f64::INFINITY
    };
    checks.push(Check::new(
        "Assumption 10",
        "κ_max",
        "1/m",
        kappa_max,
        "<",
        kappa_bound,
    ));
    // Assumption 9: Δ > (3/2 X^U) / (Y^U − 3 X^U κ_max); only meaningful with Assumption 10.
    let denominator = yu - 3.0 * xu * kappa_max;
    let delta_bound = if denominator > 0.0 {
        1.5 * xu / denominator
    } else {
        f64::INFINITY
    };
    checks.push(Check::new(
        "Assumption 9",
        "Δ",
        "m",
        s.delta,
        ">",
        delta_bound,
    ));
    if s.law != protocol::GuidanceLaw::Moe2014 {
        for c in checks
            .iter_mut()
            .filter(|c| matches!(c.assumption, "Assumption 9" | "Assumption 10"))
        {
            c.applies = false;
        }
    }
    Ok(Report {
        x_urd,
        y_urd,
        kappa_max,
        checks,
    })
}

/// The largest current speed of the run, m/s: for a varying current (`[current] kind`) the
/// maximum over the steps (Assumption 5 bounds it by V_max at all times).
pub fn max_current_speed(s: &Scenario) -> f64 {
    use protocol::CurrentVariation as V;
    let (x0, y0) = (s.current_x, s.current_y);
    let at = |t: f64| -> f64 {
        vessel::current_at(&s.current_variation, (x0, y0), t)
            .map_or(x0.hypot(y0), |(x, y)| x.hypot(y))
    };
    let steps = s.steps();
    let mut worst = (0..=steps).map(|k| at(k as f64 * s.h)).fold(0.0, f64::max);
    if let V::GaussMarkov { max_speed, .. } = s.current_variation {
        worst = worst.max(max_speed);
    }
    worst
}

/// Evaluate and fail on the first violated assumption.
pub fn require(s: &Scenario) -> Result<Report, AssumptionError> {
    let report = evaluate(s)?;
    if let Some(c) = report.first_violation() {
        return Err(AssumptionError::Violated(c.clone()));
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::PathSpec;

    fn circle() -> Scenario {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenarios/paper-circle.toml"
        ))
        .unwrap();
        Scenario::from_toml(&text, "paper-circle.toml").unwrap()
    }

    #[test]
    fn paper_scenario_holds_with_the_papers_numbers() {
        let r = require(&circle()).unwrap();
        assert_eq!(format!("{:.4} {:.4}", r.x_urd, r.y_urd), "-2.8480 -0.3774");
        assert_eq!(r.kappa_max, 0.0025);
        let a9 = r
            .checks
            .iter()
            .find(|c| c.assumption == "Assumption 9")
            .unwrap();
        assert!((a9.bound - 12.0).abs() < 0.01, "{}", a9.bound);
    }

    fn violated(s: &Scenario) -> String {
        require(s).unwrap_err().to_string()
    }

    #[test]
    fn assumption_9_names_delta_and_bound() {
        let mut s = circle();
        s.delta = 5.0;
        assert_eq!(
            violated(&s),
            "Δ = 5 m violates Assumption 9: needs Δ > 12.0 m"
        );
    }

    #[test]
    fn assumption_10_fails_on_a_tight_circle() {
        let mut s = circle();
        s.path = PathSpec::Circle {
            radius: 20.0,
            center_x: 0.0,
            center_y: 800.0,
        };
        assert_eq!(
            violated(&s),
            "κ_max = 0.05 1/m violates Assumption 10: needs κ_max < 0.0442 1/m"
        );
    }

    #[test]
    fn assumption_7_fails_when_current_bound_exceeds_speed() {
        let mut s = circle();
        s.v_max = 6.0;
        assert_eq!(
            violated(&s),
            "V_max = 6 m/s violates Assumption 7: needs V_max < 5.0 m/s"
        );
    }

    #[test]
    fn assumption_6_fails_for_an_undamped_or_unstable_sway() {
        let mut s = circle();
        s.vessel.d22 = -1.0;
        assert!(
            violated(&s).starts_with("Y(U_rd) = 0.0299"),
            "{}",
            violated(&s)
        );
        assert!(violated(&s).ends_with("violates Assumption 6: needs Y(U_rd) < 0.0 1/s"));
        let mut s = circle();
        // X(U_rd) = −m11 U_rd / m22 < −U_rd when m11 > m22.
        s.vessel.m11 = 40.0;
        assert!(
            violated(&s).contains("violates Assumption 6: needs X(U_rd) > -5.0 m/s"),
            "{}",
            violated(&s)
        );
    }

    #[test]
    fn assumption_5_fails_when_the_current_exceeds_its_bound() {
        let mut s = circle();
        s.v_max = 1.0;
        assert_eq!(
            violated(&s),
            "|V_c| = 1.562 m/s violates Assumption 5: needs |V_c| < 1.0 m/s"
        );
    }
}

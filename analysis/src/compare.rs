//! `cosim compare`: runs side by side — the Moe et al. law against ILOS and ALOS, or any
//! runs of the same path — as one table of metrics and overlay figures.
//!
//! Every metric is computed the same way for every law, from the true position against the
//! path, with the definitions of [`crate::metrics`]: the cross-track error y_e is the signed
//! distance to the path point closest to the vessel (not a law's own y_b/f, which for the Moe
//! law is taken at its s), and the current error is against the true current at the end.

use crate::metrics::{current_error, rms, TimeToPath};
use crate::record::StepRecord;
use scenario::Scenario;
use serde::Serialize;

/// One run to compare: its records and, where known, the true position of each (the plant's).
#[derive(Debug, Clone)]
pub struct Run {
    pub name: String,
    pub rows: Vec<StepRecord>,
    pub truth: Vec<(f64, f64)>,
    /// The true current at the last row (the plant's truth), m/s; `None`: not known, the
    /// scenario's initial current stands in (right only for a constant current).
    pub final_current: Option<(f64, f64)>,
}

impl Run {
    /// The true positions if the run has them (noisy or multi-rate sensors), else the
    /// measured ones.
    pub fn positions(&self) -> Vec<(f64, f64)> {
        if self.truth.len() == self.rows.len() {
            self.truth.clone()
        } else {
            self.rows
                .iter()
                .map(|r| (r.measurement.x, r.measurement.y))
                .collect()
        }
    }
}

/// One run's metrics.
#[derive(Debug, Clone, Serialize)]
pub struct Metrics {
    /// The run (file name).
    pub run: String,
    /// The guidance law.
    pub law: String,
    /// First time after which |y_e| < 1 m for the rest of the run, s (`None`: never).
    pub time_to_path_s: Option<f64>,
    /// The largest excursion past the path, to the side opposite the start, m.
    pub overshoot_m: f64,
    /// RMS and max |y_e| after convergence (from the time to the path on; over the last
    /// 100 s if the run never converged), m.
    pub rms_after_m: f64,
    pub max_after_m: f64,
    /// |V̂ − V_c| at the end, against the true current (the observer runs under every law),
    /// m/s.
    pub final_current_error_m_s: f64,
    /// ∫|δ̇| dt: the rudder's total variation, rad.
    pub rudder_travel_rad: f64,
    /// ∫|T| dt, N·s.
    pub thrust_integral_n_s: f64,
    /// Control steps with a saturated thrust or rudder.
    pub saturated_steps: u64,
}

/// y_e at each position ([`crate::metrics::y_e`]), m.
pub fn cross_track_at(path: &vessel::Path, positions: &[(f64, f64)]) -> Vec<f64> {
    positions
        .iter()
        .map(|&p| crate::metrics::y_e(path, p))
        .collect()
}

/// y_e of every record's measured position (exact sensors), m.
pub fn cross_track(path: &vessel::Path, rows: &[StepRecord]) -> Vec<f64> {
    let positions: Vec<(f64, f64)> = rows
        .iter()
        .map(|r| (r.measurement.x, r.measurement.y))
        .collect();
    cross_track_at(path, &positions)
}

/// The metrics of one run of `s`, from its true positions where it has them (else measured).
pub fn metrics(run: &Run, s: &Scenario) -> Result<Metrics, vessel::PathError> {
    let path = vessel::Path::new(&s.path)?;
    let rows = &run.rows;
    let y_e = cross_track_at(&path, &run.positions());
    let time_to_path_s = TimeToPath::of(rows.iter().zip(&y_e).map(|(r, y)| (r.t, *y)));
    let side = y_e.first().copied().unwrap_or(0.0).signum();
    let overshoot_m = y_e.iter().map(|y| -side * y).fold(0.0, f64::max);
    let end_t = rows.last().map(|r| r.t).unwrap_or(0.0);
    let from = time_to_path_s.unwrap_or(end_t - 100.0);
    let after: Vec<f64> = rows
        .iter()
        .zip(&y_e)
        .filter(|(r, _)| r.t >= from)
        .map(|(_, y)| *y)
        .collect();
    let rms_after_m = rms(&after);
    let max_after_m = after.iter().map(|y| y.abs()).fold(0.0, f64::max);
    let current = run.final_current.unwrap_or((s.current_x, s.current_y));
    let final_current_error_m_s = rows
        .last()
        .map(|r| current_error((r.estimate.vx_hat, r.estimate.vy_hat), current))
        .unwrap_or(0.0);
    let rudder_travel_rad = rows
        .windows(2)
        .map(|w| (w[1].command.rudder - w[0].command.rudder).abs())
        .sum();
    let thrust_integral_n_s = rows.iter().map(|r| r.command.thrust.abs() * s.h).sum();
    let saturated_steps = rows
        .iter()
        .filter(|r| r.command.thrust_saturated || r.command.rudder_saturated)
        .count() as u64;
    Ok(Metrics {
        run: run.name.clone(),
        // A controller FMU steers by its own law: name its file.
        law: match &s.nodes.controller {
            Some(f) => format!(
                "FMU {}",
                std::path::Path::new(&f.fmu)
                    .file_name()
                    .map_or_else(|| f.fmu.clone(), |n| n.to_string_lossy().into_owned())
            ),
            None => s.law.name().to_string(),
        },
        time_to_path_s,
        overshoot_m,
        rms_after_m,
        max_after_m,
        final_current_error_m_s,
        rudder_travel_rad,
        thrust_integral_n_s,
        saturated_steps,
    })
}

/// The table `cosim compare` prints (Markdown).
pub fn table(all: &[Metrics]) -> String {
    let mut out = String::from(
        "| run | law | time to path (s) | overshoot (m) | RMS |y_e| after (m) | max |y_e| after (m) | |V̂ − V_c| end (m/s) | ∫|δ̇| dt (rad) | ∫|T| dt (kN·s) | saturated steps |\n|---|---|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for m in all {
        let t = m
            .time_to_path_s
            .map(|t| format!("{t:.2}"))
            .unwrap_or_else(|| "never".into());
        out.push_str(&format!(
            "| {} | {} | {t} | {:.3} | {:.4} | {:.4} | {:.4} | {:.3} | {:.1} | {} |\n",
            m.run,
            m.law,
            m.overshoot_m,
            m.rms_after_m,
            m.max_after_m,
            m.final_current_error_m_s,
            m.rudder_travel_rad,
            m.thrust_integral_n_s / 1e3,
            m.saturated_steps
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{Command, Estimate, Guidance, Measurement};

    fn row(t: f64, x: f64, y: f64, rudder: f64) -> StepRecord {
        StepRecord {
            step: (t / 0.05).round() as u64,
            t,
            measurement: Measurement {
                x,
                y,
                ..Measurement::default()
            },
            estimate: Estimate::default(),
            guidance: Guidance::default(),
            command: Command {
                rudder,
                thrust: 10.0,
                ..Command::default()
            },
        }
    }

    /// On the paper line (ψ_f = 40° through the origin): y_e by hand, time to path, the
    /// overshoot to the far side, the rudder's travel and ∫|T|.
    #[test]
    fn metrics_of_a_hand_made_run() {
        let path = "scenarios/paper-line.toml";
        let s = Scenario::from_file(std::path::Path::new(&format!(
            "{}/../{path}",
            env!("CARGO_MANIFEST_DIR")
        )))
        .unwrap();
        let psi = 40f64.to_radians();
        // A point at cross-track distance d: d · (−sin ψ_f, cos ψ_f).
        let at = |t: f64, d: f64, rudder: f64| row(t, -d * psi.sin(), d * psi.cos(), rudder);
        let rows = vec![
            at(0.0, 5.0, 0.0),
            at(0.05, 2.0, 0.1),
            at(0.10, -1.5, -0.1),
            at(0.15, 0.5, 0.0),
            at(0.20, 0.2, 0.0),
        ];
        let y = cross_track(&vessel::Path::new(&s.path).unwrap(), &rows);
        assert!(
            (y[0] - 5.0).abs() < 1e-9 && (y[2] + 1.5).abs() < 1e-9,
            "{y:?}"
        );
        let run = Run {
            name: "hand".into(),
            rows: rows.clone(),
            truth: Vec::new(),
            final_current: None,
        };
        let m = metrics(&run, &s).unwrap();
        assert_eq!(m.time_to_path_s, Some(0.15));
        assert!((m.overshoot_m - 1.5).abs() < 1e-9);
        assert!((m.max_after_m - 0.5).abs() < 1e-9);
        assert!((m.rudder_travel_rad - 0.4).abs() < 1e-12);
        assert!((m.thrust_integral_n_s - 5.0 * 10.0 * s.h).abs() < 1e-9);
        assert_eq!(m.law, "moe2014");
        assert!(table(&[m]).contains("| hand | moe2014 | 0.15 | 1.500 |"));
    }
}

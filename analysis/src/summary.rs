//! Run summary: what the acceptance numbers of the paper scenarios are measured on (with the
//! definitions of [`crate::metrics`], on the controller's y_b/f; for a controller that gives
//! none, a controller FMU without guidance outputs, on y_e of the measured position).

use crate::metrics::{current_error, TimeToPath};
use crate::record::StepRecord;
use serde::Serialize;

/// Summary of a run, written by `--summary-json`.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct Summary {
    pub scenario: String,
    pub mode: String,
    /// Control steps recorded (rows of the trace).
    pub steps: u64,
    pub sim_time_s: f64,
    pub wall_time_s: f64,
    pub steps_per_s: f64,
    pub final_x_bf: f64,
    pub final_y_bf: f64,
    pub final_u_r: f64,
    pub final_vx_hat: f64,
    pub final_vy_hat: f64,
    /// |V̂ − V_c| at the end, m/s.
    pub final_current_error: f64,
    /// Steps whose command was clipped (T or δ).
    pub saturated_steps: u64,
    /// First time after which |y_b/f| < 1 m for the rest of the run, s (null if never):
    /// [`TimeToPath`].
    pub time_to_path_s: Option<f64>,
    /// RMS of y_b/f over the last 100 s, m.
    pub rms_y_bf_last_100s: f64,
    /// max |u_r − U_rd| after t = 100 s, m/s.
    pub max_u_r_error_after_100s: f64,
    /// Commands the plant held because they missed their deadline.
    pub deadline_misses: u64,
}

/// Accumulates a summary step by step (no trace kept in memory).
#[derive(Debug, Clone)]
pub struct SummaryBuilder {
    s: Summary,
    u_rd: f64,
    current: (f64, f64),
    duration: f64,
    to_path: TimeToPath,
    sum_sq_last: f64,
    n_last: u64,
    last: Option<StepRecord>,
    /// The path, for a controller that gives no y_b/f (an FMU without guidance outputs: NaN):
    /// then y_e of the measured position stands in for it ([`crate::metrics::y_e`]).
    path: Option<vessel::Path>,
}

impl SummaryBuilder {
    pub fn new(scenario: &scenario::Scenario, mode: &str) -> SummaryBuilder {
        SummaryBuilder {
            s: Summary {
                scenario: scenario.name.clone(),
                mode: mode.to_string(),
                ..Summary::default()
            },
            u_rd: scenario.u_rd,
            current: (scenario.current_x, scenario.current_y),
            duration: scenario.duration,
            to_path: TimeToPath::default(),
            sum_sq_last: 0.0,
            n_last: 0,
            last: None,
            path: vessel::Path::new(&scenario.path).ok(),
        }
    }

    /// The controller's y_b/f, or where it gives none, y_e of the measured position.
    fn y_bf(&self, r: &StepRecord) -> f64 {
        match &self.path {
            Some(p) if !r.guidance.y_bf.is_finite() => {
                crate::metrics::y_e(p, (r.measurement.x, r.measurement.y))
            }
            _ => r.guidance.y_bf,
        }
    }

    pub fn add(&mut self, r: &StepRecord) {
        self.s.steps += 1;
        if r.command.thrust_saturated || r.command.rudder_saturated {
            self.s.saturated_steps += 1;
        }
        let y = self.y_bf(r);
        self.to_path.add(r.t, y);
        if r.t >= self.duration - 100.0 - 1e-9 {
            self.sum_sq_last += y * y;
            self.n_last += 1;
        }
        if r.t > 100.0 {
            let e = (r.measurement.u_r - self.u_rd).abs();
            self.s.max_u_r_error_after_100s = self.s.max_u_r_error_after_100s.max(e);
        }
        self.last = Some(*r);
    }

    /// The true current to compare the final estimate with, when it varies (`[current] kind`):
    /// the plant's truth at the end.
    pub fn true_current(&mut self, current: Option<(f64, f64)>) {
        if let Some(c) = current {
            self.current = c;
        }
    }

    pub fn finish(mut self, wall_time_s: f64, deadline_misses: u64) -> Summary {
        if let Some(r) = self.last {
            self.s.sim_time_s = r.t;
            self.s.final_x_bf = r.guidance.x_bf;
            self.s.final_y_bf = self.y_bf(&r);
            self.s.final_u_r = r.measurement.u_r;
            self.s.final_vx_hat = r.estimate.vx_hat;
            self.s.final_vy_hat = r.estimate.vy_hat;
            self.s.final_current_error =
                current_error((r.estimate.vx_hat, r.estimate.vy_hat), self.current);
            self.s.time_to_path_s = self.to_path.value();
        }
        if self.n_last > 0 {
            self.s.rms_y_bf_last_100s = (self.sum_sq_last / self.n_last as f64).sqrt();
        }
        self.s.wall_time_s = wall_time_s;
        self.s.steps_per_s = if wall_time_s > 0.0 {
            self.s.steps as f64 / wall_time_s
        } else {
            0.0
        };
        self.s.deadline_misses = deadline_misses;
        self.s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A controller that gives no y_b/f (NaN guidance): the summary measures y_e of the
    /// measured position instead, the signed distance to the path, computed here by hand for
    /// the paper line (through the origin at 40°).
    #[test]
    fn without_guidance_the_summary_measures_the_distance_to_the_path() {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenarios/paper-line.toml"
        ))
        .unwrap();
        let s = scenario::Scenario::from_toml(&text, "paper-line.toml").unwrap();
        let mut b = SummaryBuilder::new(&s, "test");
        let (x, y) = (100.0, 20.0);
        let psi_f = 40f64.to_radians();
        let by_hand = -psi_f.sin() * x + psi_f.cos() * y;
        let r = StepRecord {
            step: 0,
            t: 0.0,
            measurement: protocol::Measurement {
                x,
                y,
                ..protocol::Measurement::default()
            },
            estimate: protocol::Estimate::default(),
            guidance: protocol::Guidance {
                y_bf: f64::NAN,
                ..protocol::Guidance::default()
            },
            command: protocol::Command::default(),
        };
        b.add(&r);
        let sum = b.clone().finish(1.0, 0);
        assert!(
            (sum.final_y_bf - by_hand).abs() < 1e-9,
            "{} {by_hand}",
            sum.final_y_bf
        );
        // With the controller's own y_b/f, that one.
        let own = StepRecord {
            guidance: protocol::Guidance {
                y_bf: 0.25,
                ..protocol::Guidance::default()
            },
            ..r
        };
        b.add(&own);
        assert_eq!(b.finish(1.0, 0).final_y_bf, 0.25);
    }
}

//! The paper's two scenarios and the waypoint scenario, in-process, against the acceptance
//! numbers (ERRATA E6 initial conditions, h = 0.05 s, 5 RK4 substeps).

#![allow(clippy::unwrap_used)]

use cosim::record::StepRecord;
use scenario::Scenario;

fn load(name: &str) -> Scenario {
    let path = format!("{}/../scenarios/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    Scenario::from_file(std::path::Path::new(&path)).unwrap()
}

fn run(s: &Scenario) -> Vec<StepRecord> {
    let mut rows = Vec::new();
    let mut saturated = 0;
    cosim::inprocess::run(s, |r, truth| {
        rows.push(*r);
        saturated += u32::from(truth.thrust_saturated || truth.rudder_saturated);
        true
    })
    .unwrap();
    assert_eq!(saturated, 0, "the plant clipped an actuator");
    assert_eq!(rows.len() as u64, s.steps() + 1);
    rows
}

fn at(rows: &[StepRecord], t: f64) -> &StepRecord {
    rows.iter().find(|r| (r.t - t).abs() < 1e-6).unwrap()
}

/// First t after which |y_b/f| < 1 m for the rest of the run.
fn on_path_from(rows: &[StepRecord]) -> f64 {
    let last_off = rows
        .iter()
        .rposition(|r| r.guidance.y_bf.abs() >= 1.0)
        .unwrap();
    rows[last_off + 1].t
}

fn current_error(s: &Scenario, r: &StepRecord) -> f64 {
    (r.estimate.vx_hat - s.current_x).hypot(r.estimate.vy_hat - s.current_y)
}

/// max |u_r − U_rd| after t = 100 s, m/s.
fn max_u_r_error_after_100s(rows: &[StepRecord]) -> f64 {
    rows.iter()
        .filter(|r| r.t > 100.0)
        .map(|r| (r.measurement.u_r - 5.0).abs())
        .fold(0.0, f64::max)
}

fn no_saturation(rows: &[StepRecord]) {
    let n = rows
        .iter()
        .filter(|r| r.command.thrust_saturated || r.command.rudder_saturated)
        .count();
    assert_eq!(n, 0, "saturated steps");
}

#[test]
fn paper_line_meets_the_acceptance_numbers() {
    let s = load("paper-line");
    let rows = run(&s);
    let y200 = at(&rows, 200.0).guidance.y_bf;
    assert!(y200.abs() < 2.0, "|y_b/f(200 s)| = {y200}");
    // 250.35 s before the feed-forward followed the observer's own x̂̇ (ERRATA E3); 229.30 s now.
    let t_on = on_path_from(&rows);
    assert!(t_on <= 235.0, "on the path from {t_on} s");
    let end = rows.last().unwrap();
    assert!(
        end.guidance.y_bf.abs() < 0.05,
        "y_b/f(800) = {}",
        end.guidance.y_bf
    );
    assert!(
        end.guidance.x_bf.abs() < 0.05,
        "x_b/f(800) = {}",
        end.guidance.x_bf
    );
    let u_err = max_u_r_error_after_100s(&rows);
    assert!(u_err < 0.01, "max |u_r − 5| after 100 s = {u_err}");
    assert!(
        current_error(&s, end) < 0.02,
        "|V̂ − V_c| = {}",
        current_error(&s, end)
    );
    no_saturation(&rows);
}

#[test]
fn paper_circle_meets_the_acceptance_numbers() {
    let s = load("paper-circle");
    let rows = run(&s);
    // 223.30 s (222.50 s before the ERRATA E3 feed-forward).
    let t_on = on_path_from(&rows);
    assert!(t_on <= 230.0, "on the path from {t_on} s");
    let end = rows.last().unwrap();
    assert!(
        end.guidance.y_bf.abs() < 0.1,
        "y_b/f(800) = {}",
        end.guidance.y_bf
    );
    let last: Vec<f64> = rows
        .iter()
        .filter(|r| r.t >= 700.0)
        .map(|r| r.guidance.y_bf)
        .collect();
    let rms = (last.iter().map(|y| y * y).sum::<f64>() / last.len() as f64).sqrt();
    assert!(rms < 0.05, "RMS y_b/f over the last 100 s = {rms}");
    assert!(
        current_error(&s, end) < 0.02,
        "|V̂ − V_c| = {}",
        current_error(&s, end)
    );
    let u_err = max_u_r_error_after_100s(&rows);
    assert!(u_err < 0.01, "max |u_r − 5| after 100 s = {u_err}");
    no_saturation(&rows);
}

#[test]
fn waypoint_path_converges() {
    let s = load("waypoints");
    let rows = run(&s);
    let worst = rows
        .iter()
        .filter(|r| r.t >= 700.0)
        .map(|r| r.guidance.y_bf.abs())
        .fold(0.0, f64::max);
    assert!(worst < 0.5, "max |y_b/f| over the last 100 s = {worst}");
    no_saturation(&rows);
}

/// The sampled loop approaches the continuous-time law as h shrinks: the circle's RMS
/// cross-track error over the last 100 s falls with h.
#[test]
fn smaller_sample_time_tracks_better() {
    let mut rms = Vec::new();
    for h in [0.1, 0.05, 0.02] {
        let mut s = load("paper-circle");
        s.substeps = (h / 0.01_f64).round() as u32;
        s.h = h;
        let rows = run(&s);
        let last: Vec<f64> = rows
            .iter()
            .filter(|r| r.t >= 700.0 - 1e-9)
            .map(|r| r.guidance.y_bf)
            .collect();
        rms.push((last.iter().map(|y| y * y).sum::<f64>() / last.len() as f64).sqrt());
    }
    assert!(
        rms[0] > 1.5 * rms[1] && rms[1] > 1.5 * rms[2],
        "RMS by h = 0.1, 0.05, 0.02: {rms:?}"
    );
}

/// Largest |ψ̇_d − (ψ_d[k+1] − ψ_d[k−1]) / 2h| over steps with t in [from, to).
fn feed_forward_error(rows: &[StepRecord], from: f64, to: f64) -> f64 {
    rows.windows(3)
        .filter(|w| w[1].t >= from && w[1].t < to)
        .map(|w| {
            let slope = (w[2].guidance.psi_d - w[0].guidance.psi_d) / (w[2].t - w[0].t);
            (slope - w[1].guidance.psi_d_dot).abs()
        })
        .fold(0.0, f64::max)
}

/// The controller's ψ̇_d is the time derivative of its own ψ_d (ERRATA E3): against a central
/// difference of the sampled ψ_d series, on the line and on the circle, while V̂ still
/// converges (50–200 s) and after.
#[test]
fn psi_d_dot_is_the_derivative_of_the_sampled_psi_d() {
    for name in ["paper-line", "paper-circle"] {
        let rows = run(&load(name));
        let early = feed_forward_error(&rows, 50.0, 200.0);
        let late = feed_forward_error(&rows, 200.0, f64::INFINITY);
        eprintln!(
            "{name}: max |ψ̇_d − central difference| 50–200 s {early:.3e}, ≥ 200 s {late:.3e} rad/s"
        );
        assert!(early < 2e-3, "{name}: 50–200 s: {early} rad/s");
        assert!(late < 5e-4, "{name}: t ≥ 200 s: {late} rad/s");
    }
}

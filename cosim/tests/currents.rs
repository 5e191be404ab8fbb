//! Time-varying currents (`[current] kind`): the observer tracks a slowly varying current and
//! the Moe law stays near the path.

#![allow(clippy::unwrap_used)]

use scenario::Scenario;

fn load(name: &str) -> Scenario {
    let p = format!(
        "{}/../scenarios/currents/{name}.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    Scenario::from_file(std::path::Path::new(&p)).unwrap()
}

/// Per step: t, |V̂ − V_c| against the true current, the true cross-track error, |V_c|.
fn run(s: &Scenario) -> Vec<(f64, f64, f64, f64)> {
    let path = vessel::Path::new(&s.path).unwrap();
    let mut out = Vec::new();
    cosim::inprocess::run(s, |r, t| {
        let err = (r.estimate.vx_hat - t.current_x).hypot(r.estimate.vy_hat - t.current_y);
        let y = cosim::compare::cross_track_at(&path, &[(t.x, t.y)])[0];
        out.push((r.t, err, y, t.current_x.hypot(t.current_y)));
        true
    })
    .unwrap();
    out
}

fn worst(
    rows: &[(f64, f64, f64, f64)],
    from: f64,
    f: impl Fn(&(f64, f64, f64, f64)) -> f64,
) -> f64 {
    rows.iter()
        .filter(|r| r.0 >= from)
        .map(f)
        .fold(0.0, f64::max)
}

/// A Gauss–Markov current within V_max: after the start-up (300 s) the observer's error stays
/// below 0.3 m/s (measured 0.248) and the vessel within 2 m of the path (measured 1.83). The current really wanders: its
/// speed spans more than 0.3 m/s over the run, and stays below max_speed.
#[test]
fn the_observer_tracks_a_gauss_markov_current_and_the_vessel_stays_near_the_path() {
    let s = load("gauss-markov");
    let rows = run(&s);
    let speeds: Vec<f64> = rows.iter().map(|r| r.3).collect();
    let (lo, hi) = speeds
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(a, b), &v| (a.min(v), b.max(v)));
    let err = worst(&rows, 300.0, |r| r.1);
    let off = worst(&rows, 300.0, |r| r.2.abs());
    eprintln!("Gauss–Markov: |V_c| in [{lo:.3}, {hi:.3}] m/s; after 300 s max |V̂ − V_c| {err:.4} m/s, max |y_e| {off:.3} m");
    assert!(hi - lo > 0.3, "the current barely varies: [{lo}, {hi}]");
    assert!(hi <= 2.5 + 1e-12, "above max_speed: {hi}");
    assert!(err < 0.3, "max |V̂ − V_c| after 300 s = {err} m/s");
    assert!(off < 2.0, "max |y_e| after 300 s = {off} m");
}

/// A step in the current at 400 s (2.65 m/s of change): the estimate re-converges (|V̂ − V_c|
/// < 0.05 m/s by 800 s; measured 0.018, as slow as the paper's start: k_x2 = 0.05), and the
/// vessel is back within 1 m.
#[test]
fn the_observer_reconverges_after_a_current_step() {
    let rows = run(&load("step"));
    let before = rows.iter().find(|r| r.0 >= 399.0).unwrap().1;
    let jump = rows.iter().find(|r| r.0 >= 400.1).unwrap().1;
    let end = rows.last().unwrap();
    eprintln!("step: |V̂ − V_c| {before:.4} before, {jump:.3} just after, {:.4} at 800 s; |y_e| at 800 s {:.3} m", end.1, end.2);
    assert!(jump > 1.0, "the step is visible to the observer: {jump}");
    assert!(end.1 < 0.05, "|V̂ − V_c| at 800 s = {}", end.1);
    assert!(end.2.abs() < 1.0, "|y_e| at 800 s = {}", end.2);
}

/// Assumption 5 holds for the whole run of a varying current: `cosim check` sees the largest
/// speed (a tide that peaks above V_max is refused with its peak).
#[test]
fn assumption_5_bounds_the_largest_current_of_the_run() {
    let tidal = load("tidal");
    let peak = scenario::assumptions::max_current_speed(&tidal);
    assert!(peak > tidal.current_x.hypot(tidal.current_y));
    let p = format!(
        "{}/../scenarios/currents/tidal.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    let text = scenario::Source::read(std::path::Path::new(&p))
        .unwrap()
        .toml
        .replace("amplitude = 0.5 ", "amplitude = 3.0 ");
    let s = Scenario::from_toml(&text, "tidal.toml").unwrap();
    let e = scenario::assumptions::require(&s).unwrap_err().to_string();
    assert!(e.contains("violates Assumption 5"), "{e}");
    let bad = scenario::Source::read(std::path::Path::new(&p))
        .unwrap()
        .toml
        .replace("period = 600.0", "period = 600.0\nmu = 0.1");
    let e = Scenario::from_toml(&bad, "tidal.toml")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("current.mu") && e.contains("does not apply to kind = \"tidal\""),
        "{e}"
    );
}

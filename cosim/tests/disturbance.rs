//! `[disturbance]`: a bounded Gauss–Markov force and moment on the ship (wind and waves).

#![allow(clippy::unwrap_used)]

use scenario::Scenario;

fn load(extra: Option<(&str, &str)>) -> Scenario {
    let p = format!(
        "{}/../scenarios/disturbance/wind-waves.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    let mut text = scenario::Source::read(std::path::Path::new(&p))
        .unwrap()
        .toml;
    if let Some((from, to)) = extra {
        assert!(text.contains(from));
        text = text.replacen(from, to, 1);
    }
    Scenario::from_toml(&text, "wind-waves.toml").unwrap()
}

fn truths(s: &Scenario) -> Vec<protocol::Truth> {
    let mut out = Vec::new();
    cosim::inprocess::run(s, |_, t| {
        out.push(*t);
        true
    })
    .unwrap();
    out
}

/// The disturbance stays within its bounds, and without them its stationary variance is the
/// Gauss–Markov one: σ² h / (1 − (1 − μ h)²) ≈ σ² / (2μ) (μ = 1/s here: 800 correlation
/// times, the sample variance within 15 %).
#[test]
fn the_disturbance_is_bounded_and_has_the_gauss_markov_variance() {
    let s = load(None);
    let d = s.disturbance.unwrap();
    let t = truths(&s);
    for tr in &t {
        assert!(
            tr.disturbance_x.abs() <= d.max[0]
                && tr.disturbance_y.abs() <= d.max[1]
                && tr.disturbance_n.abs() <= d.max[2]
        );
    }
    assert!(t.iter().any(|tr| tr.disturbance_x != 0.0));
    let free = load(Some(("mu = 0.05 ", "mu = 1.0 ")));
    let free = Scenario {
        disturbance: free
            .disturbance
            .map(|d| protocol::Disturbance { max: [1e9; 3], ..d }),
        ..free
    };
    let t = truths(&free);
    let d = free.disturbance.unwrap();
    let h = free.h;
    let want = d.sigma[0].powi(2) * h / (1.0 - (1.0 - d.mu * h).powi(2));
    let xs: Vec<f64> = t[200..].iter().map(|tr| tr.disturbance_x).collect();
    let var = xs.iter().map(|x| x * x).sum::<f64>() / xs.len() as f64;
    eprintln!("disturbance X variance {var:.4} N², Gauss–Markov {want:.4} N²");
    assert!((var / want - 1.0).abs() < 0.15, "{var} vs {want}");
}

/// Under the shipped wind and waves the Moe law keeps the vessel within 2.5 m of the line over
/// the last 300 s (measured 2.28 m; the paper gains make the yaw loop soft), without saturating.
#[test]
fn the_vessel_stays_near_the_line_in_wind_and_waves() {
    let s = load(None);
    let path = vessel::Path::new(&s.path).unwrap();
    let t = truths(&s);
    let pos: Vec<(f64, f64)> = t.iter().map(|tr| (tr.x, tr.y)).collect();
    let y = cosim::compare::cross_track_at(&path, &pos);
    let worst = y[y.len() - 6001..]
        .iter()
        .map(|v| v.abs())
        .fold(0.0, f64::max);
    eprintln!("max |y_e| over the last 300 s: {worst:.3} m");
    assert!(worst < 2.5, "{worst} m");
    assert!(t
        .iter()
        .all(|tr| !tr.thrust_saturated && !tr.rudder_saturated));
}

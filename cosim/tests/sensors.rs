//! `[sensors]`: seeded Gaussian noise per measured quantity and a slower position fix; the
//! truth stays exact; every draw comes from the seed, so runs repeat.

#![allow(clippy::unwrap_used)]

use scenario::Scenario;

fn scenario(sensors: &str) -> Scenario {
    let path = format!(
        "{}/../scenarios/paper-line.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    let text = std::fs::read_to_string(&path).unwrap() + "\n[sensors]\n" + sensors;
    Scenario::from_toml(&text, "noisy.toml").unwrap()
}

/// (measurement, truth) of every step.
fn run(s: &Scenario) -> Vec<(protocol::Measurement, protocol::Truth)> {
    let mut plant = plant::Plant::new(&s.plant());
    let mut out = Vec::new();
    cosim::inprocess::run(s, |r, t| {
        out.push((r.measurement, *t));
        true
    })
    .unwrap();
    // The plant alone, stepped the same way, gives the same measurements (no hidden state).
    let m0 = plant.measurement();
    assert_eq!(m0.psi.to_bits(), out[0].0.psi.to_bits());
    plant.advance(&protocol::Command::default(), false);
    out
}

fn sample_sigma(values: &[f64]) -> f64 {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
}

/// The measured-minus-true errors have the configured σ (16 001 draws per quantity: the
/// sample σ is within 3 % of it) and no bias; the truth is the exact state; a position fix
/// comes every 10th step (2 Hz at 20 Hz), NaN in between.
#[test]
fn noise_has_its_sigma_and_fixes_come_at_their_rate() {
    let s = scenario("seed = 7\nsigma_pos = 0.5\nsigma_psi_deg = 0.5\nsigma_vel = 0.05\nsigma_r_deg_s = 0.1\nposition_rate = 2.0\n");
    let rows = run(&s);
    let fixes: Vec<&(protocol::Measurement, protocol::Truth)> =
        rows.iter().filter(|(m, _)| m.x.is_finite()).collect();
    assert_eq!(fixes.len(), 1601, "one fix in 10 steps");
    for (i, (m, _)) in rows.iter().enumerate() {
        assert_eq!(m.x.is_finite(), i % 10 == 0, "step {i}");
        assert_eq!(m.y.is_finite(), i % 10 == 0, "step {i}");
    }
    let check = |name: &str, errors: Vec<f64>, sigma: f64| {
        let got = sample_sigma(&errors);
        let mean = errors.iter().sum::<f64>() / errors.len() as f64;
        assert!(
            (got / sigma - 1.0).abs() < 0.03 + 3.0 / (errors.len() as f64).sqrt(),
            "{name}: σ {got} vs {sigma}"
        );
        assert!(
            mean.abs() < 4.0 * sigma / (errors.len() as f64).sqrt(),
            "{name}: mean {mean}"
        );
    };
    check("x", fixes.iter().map(|(m, t)| m.x - t.x).collect(), 0.5);
    check("y", fixes.iter().map(|(m, t)| m.y - t.y).collect(), 0.5);
    check(
        "psi",
        rows.iter().map(|(m, t)| m.psi - t.psi).collect(),
        0.5f64.to_radians(),
    );
    check(
        "u_r",
        rows.iter().map(|(m, t)| m.u_r - t.u_r).collect(),
        0.05,
    );
    check(
        "v_r",
        rows.iter().map(|(m, t)| m.v_r - t.v_r).collect(),
        0.05,
    );
    check(
        "r",
        rows.iter().map(|(m, t)| m.r - t.r).collect(),
        0.1f64.to_radians(),
    );
    // Independent draws: x and y errors at the same steps are uncorrelated.
    let ex: Vec<f64> = fixes.iter().map(|(m, t)| m.x - t.x).collect();
    let ey: Vec<f64> = fixes.iter().map(|(m, t)| m.y - t.y).collect();
    let corr = ex.iter().zip(&ey).map(|(a, b)| a * b).sum::<f64>() / ex.len() as f64 / 0.25;
    assert!(corr.abs() < 0.1, "corr(x, y) = {corr}");
}

/// The same seed gives the same run; another seed another; no `[sensors]` is the paper's
/// exact loop.
#[test]
fn the_seed_decides_the_draws() {
    let text = |s: &Scenario| -> Vec<u64> {
        run(s)
            .iter()
            .flat_map(|(m, _)| [m.x.to_bits(), m.psi.to_bits()])
            .collect()
    };
    let a = scenario("seed = 3\nsigma_pos = 0.5\nsigma_psi_deg = 0.5\n");
    let b = scenario("seed = 3\nsigma_pos = 0.5\nsigma_psi_deg = 0.5\n");
    let c = scenario("seed = 4\nsigma_pos = 0.5\nsigma_psi_deg = 0.5\n");
    assert_eq!(text(&a), text(&b));
    assert_ne!(text(&a), text(&c));
    let exact = scenario("seed = 3\n");
    for (m, t) in run(&exact) {
        assert_eq!((m.x, m.y, m.psi), (t.x, t.y, t.psi));
    }
}

/// Position noise (σ 0.5 m) and heading noise (0.5°) with a 2 Hz position fix: the Moe law
/// stays on the path — RMS true cross-track error over the last 200 s below 1 m.
/// (With σ_vel = 0.05 m/s on u_r and v_r as well it does not: see scenarios/compare/README.md.)
#[test]
fn the_moe_law_stays_on_the_path_with_noisy_position_and_heading_at_2_hz() {
    let s = scenario("seed = 7\nsigma_pos = 0.5\nsigma_psi_deg = 0.5\nposition_rate = 2.0\n");
    let path = vessel::Path::new(&s.path).unwrap();
    let rows = run(&s);
    let truth: Vec<(f64, f64)> = rows.iter().map(|(_, t)| (t.x, t.y)).collect();
    let y_e = cosim::compare::cross_track_at(&path, &truth);
    let last: Vec<f64> = y_e[y_e.len() - 4001..].to_vec();
    let rms = (last.iter().map(|y| y * y).sum::<f64>() / last.len() as f64).sqrt();
    eprintln!("RMS true y_e over the last 200 s: {rms:.3} m");
    assert!(rms < 1.0, "RMS {rms} m");
}

/// The issue's full sensor set — σ_pos 0.5 m, σ_ψ 0.5°, σ_vel 0.05 m/s on u_r and v_r, position
/// at 2 Hz: on the raw measurements the feedback-linearising yaw law chatters (RMS 1.5 m);
/// with the controller's velocity observer (`velocity_gain = 0.05`: ν̂ predicted by its model
/// under its own command, corrected by 5 % of the innovation) the Moe law stays on the path:
/// RMS true cross-track error over the last 200 s below 1 m.
#[test]
fn the_moe_law_with_its_velocity_observer_stays_on_the_path_under_the_full_noise() {
    let rms_of = |gain: Option<&str>| {
        let mut s = scenario("seed = 7\nsigma_pos = 0.5\nsigma_psi_deg = 0.5\nsigma_vel = 0.05\nposition_rate = 2.0\n");
        if let Some(g) = gain {
            let path = format!(
                "{}/../scenarios/paper-line.toml",
                env!("CARGO_MANIFEST_DIR")
            );
            let text = std::fs::read_to_string(&path).unwrap().replacen(
                "k_r = 0.1     # 1/s\n",
                &format!("k_r = 0.1\nvelocity_gain = {g}\n"),
                1,
            ) + "\n[sensors]\nseed = 7\nsigma_pos = 0.5\nsigma_psi_deg = 0.5\nsigma_vel = 0.05\nposition_rate = 2.0\n";
            s = Scenario::from_toml(&text, "noisy.toml").unwrap();
        }
        let path = vessel::Path::new(&s.path).unwrap();
        let rows = run(&s);
        let truth: Vec<(f64, f64)> = rows.iter().map(|(_, t)| (t.x, t.y)).collect();
        let y_e = cosim::compare::cross_track_at(&path, &truth);
        let last = &y_e[y_e.len() - 4001..];
        (last.iter().map(|y| y * y).sum::<f64>() / last.len() as f64).sqrt()
    };
    let raw = rms_of(None);
    let observed = rms_of(Some("0.05"));
    eprintln!("RMS true y_e over the last 200 s: raw velocities {raw:.3} m, velocity observer {observed:.3} m");
    assert!(
        raw > 1.0,
        "the raw law was expected to suffer from the velocity noise: {raw}"
    );
    assert!(
        observed < 1.0,
        "RMS {observed} m with the velocity observer"
    );
}

/// Bad sensor settings are file:key errors.
#[test]
fn bad_sensor_settings_name_the_key() {
    let path = format!(
        "{}/../scenarios/paper-line.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    let base = std::fs::read_to_string(&path).unwrap();
    let err = |extra: &str| {
        Scenario::from_toml(&format!("{base}\n[sensors]\n{extra}\n"), "x.toml")
            .map(|_| ())
            .unwrap_err()
            .to_string()
    };
    let e = err("position_rate = 3.0");
    assert!(
        e.contains("sensors.position_rate") && e.contains("must divide the control rate 20 Hz"),
        "{e}"
    );
    let e = err("sigma_pos = -1.0");
    assert!(e.contains("sensors.sigma_pos") && e.contains("≥ 0"), "{e}");
    let e = err("sigma_position = 1.0");
    assert!(e.contains("sigma_position"), "{e}");
}

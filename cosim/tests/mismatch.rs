//! Model mismatch (`[controller] model_error`): the controller's model against the true ship.

#![allow(clippy::unwrap_used)]

use cosim::record::StepRecord;
use scenario::Scenario;

fn run(name: &str) -> (Scenario, Vec<StepRecord>) {
    let p = format!("{}/../scenarios/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    let s = Scenario::from_file(std::path::Path::new(&p)).unwrap();
    let mut rows = Vec::new();
    cosim::inprocess::run(&s, |r, _| {
        rows.push(*r);
        true
    })
    .unwrap();
    (s, rows)
}

/// A uniform error scales M, D and B alike: the laws see only M⁻¹D and M⁻¹B, so the run is
/// the exact one (to rounding).
#[test]
fn a_uniform_model_error_changes_nothing() {
    let (s, mm) = run("mismatch/uniform-20");
    assert!((s.controller_vessel.d11 / s.vessel.d11 - 1.2).abs() < 1e-12);
    let (_, exact) = run("paper-line");
    let worst = mm
        .iter()
        .zip(&exact)
        .map(|(a, b)| {
            (a.measurement.y - b.measurement.y).abs() + (a.measurement.x - b.measurement.x).abs()
        })
        .fold(0.0, f64::max);
    assert!(worst < 1e-6, "largest position difference {worst} m");
}

/// 30 % too much surge damping in the model: the surge law's steady state is no longer U_rd
/// but, from (13) against the true surge dynamics on a straight line (v_r r → 0),
/// u_r = (d̂11/m11 + k_ur) U_rd / (d11/m11 + k_ur); the run settles there.
#[test]
fn a_surge_damping_error_moves_the_steady_surge_speed_where_the_law_predicts() {
    let (s, rows) = run("mismatch/d11-plus-30");
    let (d, d_hat) = (
        s.vessel.d11 / s.vessel.m11,
        s.controller_vessel.d11 / s.controller_vessel.m11,
    );
    let predicted = (d_hat + s.k_ur) * s.u_rd / (d + s.k_ur);
    let end = rows.last().unwrap().measurement.u_r;
    eprintln!("u_r at 800 s {end:.4} m/s, predicted {predicted:.4} m/s");
    assert!(
        (end - predicted).abs() < 1e-3 * predicted,
        "u_r {end} vs {predicted}"
    );
    assert!(end > s.u_rd + 0.5);
    let e = {
        let p = format!(
            "{}/../scenarios/mismatch/d11-plus-30.toml",
            env!("CARGO_MANIFEST_DIR")
        );
        let t = scenario::Source::read(std::path::Path::new(&p))
            .unwrap()
            .toml
            .replace("d11 = 0.3", "d11 = -1.5");
        Scenario::from_toml(&t, "x.toml").unwrap_err().to_string()
    };
    assert!(
        e.contains("controller.model_error.d11") && e.contains("> −1"),
        "{e}"
    );
}

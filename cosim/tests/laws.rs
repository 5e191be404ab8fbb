//! The guidance laws side by side: ILOS and ALOS feed the same surge and yaw laws as the Moe
//! et al. law; `cosim compare` tabulates and overlays them.

#![allow(clippy::unwrap_used)]

use cosim::record::StepRecord;
use scenario::Scenario;
use std::path::PathBuf;

fn file(name: &str) -> PathBuf {
    PathBuf::from(format!(
        "{}/../scenarios/{name}.toml",
        env!("CARGO_MANIFEST_DIR")
    ))
}

fn run(name: &str) -> (Scenario, Vec<StepRecord>) {
    let s = Scenario::from_file(&file(name)).unwrap();
    let mut rows = Vec::new();
    cosim::inprocess::run(&s, |r, _| {
        rows.push(*r);
        true
    })
    .unwrap();
    (s, rows)
}

fn csv(rows: &[StepRecord]) -> String {
    rows.iter().map(|r| r.csv_row() + "\n").collect()
}

/// With `law = "moe2014"` written out, the compare scenario is the paper's, byte for byte.
#[test]
fn an_explicit_moe2014_law_is_the_paper_loop() {
    assert_eq!(
        csv(&run("compare/line-moe2014").1),
        csv(&run("paper-line").1)
    );
    assert_eq!(
        csv(&run("compare/circle-moe2014").1),
        csv(&run("paper-circle").1)
    );
}

/// ILOS on the paper line: within 0.5 m of the line over the last 100 s (the measured
/// distance to the nearest path point); ALOS too. Their ψ̇_d is the derivative of their own
/// ψ_d (central difference of the sampled series) once on the path.
#[test]
fn ilos_and_alos_converge_on_the_line_with_a_consistent_feed_forward() {
    for name in ["compare/line-ilos", "compare/line-alos"] {
        let (s, rows) = run(name);
        let path = vessel::Path::new(&s.path).unwrap();
        let y = cosim::compare::cross_track(&path, &rows);
        let worst = rows
            .iter()
            .zip(&y)
            .filter(|(r, _)| r.t >= 700.0)
            .map(|(_, y)| y.abs())
            .fold(0.0, f64::max);
        assert!(
            worst < 0.5,
            "{name}: max |y_e| over the last 100 s = {worst} m"
        );
        let ff = rows
            .windows(3)
            .filter(|w| w[1].t >= 300.0)
            .map(|w| {
                let slope = (w[2].guidance.psi_d - w[0].guidance.psi_d) / (w[2].t - w[0].t);
                (slope - w[1].guidance.psi_d_dot).abs()
            })
            .fold(0.0, f64::max);
        eprintln!("{name}: max |y_e| last 100 s {worst:.2e} m, max |ψ̇_d − central difference| after 300 s {ff:.2e} rad/s");
        assert!(
            ff < 5e-4,
            "{name}: ψ̇_d off its own ψ_d's slope by {ff} rad/s"
        );
        assert!(rows
            .iter()
            .all(|r| !r.command.rudder_saturated && !r.command.thrust_saturated));
    }
}

/// `cosim compare` on the three laws on the paper line: the table (JSON and Markdown) and the
/// three overlay figures.
#[test]
fn compare_tabulates_the_three_laws_and_draws_the_overlays() {
    let exe = env!("CARGO_BIN_EXE_cosim");
    let dir = std::env::temp_dir().join(format!("cosim-compare-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let inputs: Vec<PathBuf> = ["moe2014", "ilos", "alos"]
        .iter()
        .map(|l| file(&format!("compare/line-{l}")))
        .collect();
    let out = std::process::Command::new(exe)
        .arg("compare")
        .args(&inputs)
        .arg("--json")
        .arg("--plots")
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 3);
    let laws: Vec<&str> = rows.iter().map(|r| r["law"].as_str().unwrap()).collect();
    assert_eq!(laws, ["moe2014", "ilos", "alos"]);
    for r in rows {
        let t = r["time_to_path_s"].as_f64().unwrap_or(f64::INFINITY);
        assert!(t < 260.0, "{r}");
        assert_eq!(r["saturated_steps"], 0, "{r}");
        assert!(r["thrust_integral_n_s"].as_f64().unwrap() > 0.0, "{r}");
    }
    // The Moe law's time to the path by the nearest-point distance is its own y_b/f's (229.3 s)
    // within a step.
    let moe = rows[0]["time_to_path_s"].as_f64().unwrap();
    assert!((moe - 229.3).abs() <= 0.1, "{moe}");
    for f in [
        "compare-track.png",
        "compare-cross-track.png",
        "compare-rudder.png",
    ] {
        let bytes = std::fs::read(dir.join(f)).unwrap();
        assert!(
            bytes.starts_with(b"\x89PNG") && bytes.len() > 10_000,
            "{f}: {} bytes",
            bytes.len()
        );
    }
    let table = std::process::Command::new(exe)
        .arg("compare")
        .args(&inputs)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&table.stdout);
    assert_eq!(text.lines().count(), 5, "{text}");
    assert!(text.contains("| line-ilos | ilos |"), "{text}");
    // Another path is refused.
    let mixed = std::process::Command::new(exe)
        .arg("compare")
        .arg(&inputs[0])
        .arg(file("compare/circle-ilos"))
        .output()
        .unwrap();
    assert_eq!(mixed.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&mixed.stderr).contains("another path"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// A law's parameters belong to that law.
#[test]
fn law_parameters_are_checked() {
    let text = std::fs::read_to_string(file("paper-line")).unwrap();
    let with = |extra: &str| {
        let t = text.replacen("k_r = 0.1     # 1/s\n", &format!("k_r = 0.1\n{extra}\n"), 1);
        Scenario::from_toml(&t, "x.toml")
            .map(|_| ())
            .unwrap_err()
            .to_string()
    };
    let e = with("law = \"pid\"");
    assert!(
        e.contains("controller.law") && e.contains("\"ilos\""),
        "{e}"
    );
    let e = with("law = \"alos\"\nsigma = 1.0");
    assert!(
        e.contains("controller.sigma") && e.contains("\"ilos\" only"),
        "{e}"
    );
    let e = with("law = \"ilos\"\nsigma = -1.0");
    assert!(e.contains("controller.sigma"), "{e}");
    let e = with("gamma = 0.001");
    assert!(
        e.contains("controller.gamma") && e.contains("\"alos\" only"),
        "{e}"
    );
    let e = with("velocity_gain = 1.5");
    assert!(
        e.contains("controller.velocity_gain") && e.contains("(0, 1]"),
        "{e}"
    );
}

//! Our plant, observer and controller as FMI 2.0 co-simulation FMUs (`cosim fmu export`) in
//! foreign masters: FMPy validates and runs each one; OSP libcosim (through libcosimpy) runs
//! the three as the paper's loop, and computes exactly what a fixed-step master over our
//! instances computes (`cosim_fmu::master`). The python packages come from the venv that
//! `scripts/test` makes (fmpy, libcosimpy).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use analysis::metrics::TimeToPath;
use cosim_fmu::{master, Instance, Role};
use cosim_tests::{assert_ok, cosim, output, python, scenario, Scratch};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

fn export(dir: &Scratch, scenario_name: &str) -> Vec<PathBuf> {
    Role::ALL
        .iter()
        .map(|r| {
            let out = dir.path(&format!("{}.fmu", r.name()));
            let o = output(
                cosim()
                    .args(["fmu", "export", r.name(), "--scenario"])
                    .arg(scenario(scenario_name))
                    .arg("--out")
                    .arg(&out),
                Duration::from_secs(60),
            );
            assert_ok(&o, "cosim fmu export");
            let said = String::from_utf8_lossy(&o.stdout);
            assert!(said.starts_with(&format!("{} FMU ", r.name())), "{said}");
            out
        })
        .collect()
}

fn script(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(path)
}

#[test]
fn fmpy_validates_and_runs_each_exported_fmu() {
    let dir = Scratch::new("fmpy");
    let fmus = export(&dir, "paper-line");
    let o = output(
        Command::new(python())
            .arg(script("fmi/fmpy_check.py"))
            .args(["--seconds", "10"])
            .args(&fmus),
        Duration::from_secs(120),
    );
    let said = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(
        o.status.success(),
        "fmpy_check.py: {said}{} (scripts/test installs fmpy into its venv)",
        String::from_utf8_lossy(&o.stderr)
    );
    let lines: Vec<&str> = said.lines().collect();
    assert_eq!(lines.len(), 3, "{said}");
    for (line, role) in lines.iter().zip(Role::ALL) {
        assert!(
            line.contains(&format!(
                "{}.fmu: 0 problems, 201 rows to 10 s",
                role.name()
            )),
            "{line}"
        );
    }
    // Alone, with its command input at 0, the plant drifts with the current: x = x0 + V_x t
    // on the line (V_x = −1 m/s from x0 = 0).
    assert!(
        lines[0].contains("measurement.x = -9.99999999999"),
        "{}",
        lines[0]
    );
}

/// One row of a trace CSV (`t,x,y,psi,u_r,v_r,r,x_hat,y_hat,vx_hat,vy_hat,s,x_bf,y_bf,psi_d,
/// thrust,rudder`) as numbers.
fn rows(path: &Path) -> Vec<Vec<f64>> {
    let text = std::fs::read_to_string(path).unwrap();
    text.lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse::<f64>().unwrap()).collect())
        .collect()
}

#[test]
fn osp_libcosim_runs_the_papers_loop_of_our_three_fmus() {
    let dir = Scratch::new("osp");
    export(&dir, "paper-circle");
    std::fs::copy(
        script("fmi/osp/OspSystemStructure.xml"),
        dir.path("OspSystemStructure.xml"),
    )
    .unwrap();
    let trace = dir.path("osp.csv");
    let o = output(
        Command::new(python())
            .arg(script("fmi/osp/run_loop.py"))
            .arg(&dir.0)
            .arg("800")
            .arg(&trace),
        Duration::from_secs(300),
    );
    assert!(
        o.status.success(),
        "run_loop.py: {}{} (scripts/test installs libcosimpy into its venv)",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let osp = rows(&trace);
    assert_eq!(osp.len(), 16000);

    // The same loop under our own fixed-step master, from the same scenario text.
    let text = scenario::Source::read(&scenario("paper-circle"))
        .unwrap()
        .toml;
    let mut instances: Vec<Instance> = Role::ALL
        .iter()
        .map(|r| Instance::new(*r, &text, "paper-circle.toml").unwrap())
        .collect();
    let vr = |i: &Instance, n: &str| i.variables().iter().position(|v| v.name == n).unwrap() as u32;
    let picks = [
        (0, vr(&instances[0], "measurement.x"), 1),
        (0, vr(&instances[0], "measurement.y"), 2),
        (1, vr(&instances[1], "estimate.vx_hat"), 9),
        (2, vr(&instances[2], "guidance.y_bf"), 13),
        (2, vr(&instances[2], "command.thrust"), 15),
        (2, vr(&instances[2], "command.rudder"), 16),
    ];
    let mut differ = 0;
    master::run_fixed_step(&mut instances, 16000, |k, is| {
        let row = &osp[k as usize - 1];
        for &(i, r, col) in &picks {
            if is[i].get_real(r)?.to_bits() != row[col].to_bits() {
                differ += 1;
            }
        }
        Ok(())
    })
    .unwrap();
    assert_eq!(
        differ, 0,
        "libcosim's loop differs from the fixed-step master's"
    );

    // Against the lockstep loop (`cosim run`): the command one step late.
    let ours = dir.path("ours.csv");
    let o = output(
        cosim()
            .args(["run", "--in-process", "--quiet"])
            .arg(scenario("paper-circle"))
            .arg("--trace")
            .arg(&ours),
        Duration::from_secs(60),
    );
    assert_ok(&o, "cosim run");
    let ours = rows(&ours);
    let to_path = |r: &[Vec<f64>]| TimeToPath::of(r.iter().map(|row| (row[0], row[13])));
    let (t_osp, t_ours) = (to_path(&osp), to_path(&ours));
    let (y_osp, y_ours) = (osp[15999][13].abs(), ours[16000][13].abs());
    eprintln!(
        "OSP libcosim: time to the path {t_osp:?} s, final |y_b/f| {y_osp} m; lockstep: {t_ours:?} s, {y_ours} m"
    );
    assert!(t_osp.is_some_and(|t| t < 600.0), "{t_osp:?}");
    assert!(y_osp < 0.2, "{y_osp}");
    assert!(t_ours.is_some_and(|t| t < t_osp.unwrap_or(0.0)));
}

#[test]
fn a_bad_export_gets_one_line_and_exit_2() {
    let dir = Scratch::new("fmu-bad");
    let out = dir.path("x.fmu");
    let o = output(
        cosim()
            .args(["fmu", "export", "rudder", "--scenario"])
            .arg(scenario("paper-line"))
            .arg("--out")
            .arg(&out),
        Duration::from_secs(30),
    );
    assert_eq!(o.status.code(), Some(2));
    assert_eq!(
        String::from_utf8_lossy(&o.stderr).trim(),
        "error: no role \"rudder\": export plant, observer or controller"
    );
    let o = output(
        cosim()
            .args(["fmu", "export", "plant", "--scenario"])
            .arg(scenario("paper-line"))
            .arg("--out")
            .arg(&out)
            .arg("--library")
            .arg(dir.path("none.so")),
        Duration::from_secs(30),
    );
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("cannot read the FMU library"), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(!out.exists());
}

//! Our plant, observer and controller as FMI 2.0 co-simulation FMUs (`cosim fmu export`) in
//! foreign masters: FMPy validates and runs each one; OSP libcosim (through libcosimpy) runs
//! the three as the paper's loop, and computes exactly what a fixed-step master over our
//! instances computes (`cosim_fmu::master`). Our importer (`cosim-fmu-import`) runs our own
//! controller FMU bit for bit as the library, and a controller written in Python and packed
//! by pythonfmu steers our plant. The python packages come from the venv that `scripts/test`
//! makes (fmpy, libcosimpy, pythonfmu).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use analysis::metrics::TimeToPath;
use cosim_fmu::mapping::{Field, Mapping};
use cosim_fmu::{master, Instance, Role, Scalar};
use cosim_fmu_import::Fmu;
use cosim_tests::{assert_ok, cosim, output, python, scenario, trace_sink, Scratch};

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

/// `pythonfmu build` of `scripts` (the first one holds the class; paths from the repository)
/// into `dir`, without bytecode; the examples' folder is on the build's PYTHONPATH.
fn pythonfmu_build(dir: &Scratch, scripts: &[&str]) {
    let o = output(
        Command::new(python())
            .args(["-B", "-m", "pythonfmu", "build", "-f"])
            .args(scripts.iter().map(|s| script(s)))
            .arg("--dest")
            .arg(&dir.0)
            .env("PYTHONPATH", script("fmi/examples")),
        Duration::from_secs(120),
    );
    assert!(
        o.status.success(),
        "pythonfmu build: {} (scripts/test installs pythonfmu into its venv)",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// `cosim report --json` of a recording, with 0 missing on every key asserted.
fn complete_report(mcap: &Path) -> serde_json::Value {
    let r = output(
        cosim().arg("report").arg(mcap).arg("--json"),
        Duration::from_secs(60),
    );
    assert_ok(&r, "cosim report");
    let json: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
    for t in json["topics"].as_array().unwrap() {
        assert_eq!(t["missing"], 0, "{t}");
    }
    json
}

#[test]
fn fmpy_validates_and_runs_each_exported_fmu() {
    let _g = cosim_tests::serial();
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
    let _g = cosim_tests::serial();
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
    let worst = |r: &[Vec<f64>]| {
        r.iter()
            .filter(|row| (400.0..450.0).contains(&row[0]))
            .map(|row| row[13].abs())
            .fold(0.0, f64::max)
    };
    let (w_osp, w_ours) = (worst(&osp), worst(&ours));
    eprintln!(
        "OSP libcosim: time to the path {t_osp:?} s, final |y_b/f| {y_osp} m, largest over 400-450 s {w_osp} m; lockstep: {t_ours:?} s, {y_ours} m, {w_ours} m"
    );
    // The numbers of docs/fmi.md: the command one step late doubles the time to the path.
    let near = |x: Option<f64>, want: f64| x.is_some_and(|x| (x - want).abs() < 0.01);
    assert!(
        near(t_osp, 450.75) && near(t_ours, 223.35),
        "{t_osp:?} {t_ours:?}"
    );
    assert!(
        (y_osp - 0.0964).abs() < 5e-5 && (y_ours - 0.0244).abs() < 5e-5,
        "{y_osp} {y_ours}"
    );
    assert!(
        (w_osp - 1.3).abs() < 0.05 && (w_ours - 0.06).abs() < 0.005,
        "{w_osp} {w_ours}"
    );
}

#[test]
fn a_bad_export_gets_one_line_and_exit_2() {
    let _g = cosim_tests::serial();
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

/// A field's value in our messages, as an FMU variable's.
fn value_of(f: &Field, m: &protocol::Measurement, e: &protocol::Estimate) -> Scalar {
    match f.message {
        "measurement" => f.value_in(m),
        _ => f.value_in(e),
    }
}

/// Our exported controller, loaded by our importer (its C entry points called as any FMU's
/// are, through dlopen), computes the library's commands and guidance bit for bit over the
/// paper line: 14 real outputs and 2 flags.
#[test]
fn our_controller_fmu_through_the_importer_is_the_library_bit_for_bit() {
    let _g = cosim_tests::serial();
    let dir = Scratch::new("import");
    let fmus = export(&dir, "paper-line");
    let text = scenario::Source::read(&scenario("paper-line"))
        .unwrap()
        .toml;
    let s = scenario::Scenario::from_toml(&text, "paper-line").unwrap();
    let mut fmu = Fmu::open(
        &fmus[2],
        Role::Controller,
        &Mapping::default(),
        s.h,
        "controller",
    )
    .unwrap_or_else(|e| panic!("{e}"));
    fmu.initialize(0.0).unwrap_or_else(|e| panic!("{e}"));
    let checked = fmu.checked().clone();
    assert_eq!((checked.inputs.len(), checked.outputs.len()), (13, 16));
    let mut plant = plant::Plant::new(&s.plant());
    let mut observer = observer::Observer::start(&s.observer(), &plant.measurement());
    let mut controller = controller::Controller::new(&s.controller()).unwrap();
    let mut compared = 0;
    for k in 0..s.steps() {
        let t = k as f64 * s.h;
        let (m, e) = (plant.measurement(), observer.estimate());
        observer.update(&m);
        let (g, c) = controller.step(&m, &e);
        for (vr, f) in &checked.inputs {
            fmu.set(*vr, &value_of(f, &m, &e)).unwrap();
        }
        fmu.do_step(t, s.h).unwrap_or_else(|e| panic!("{e}"));
        for (vr, f) in &checked.outputs {
            let ours = match f.message {
                "command" => f.value_in(&c),
                _ => f.value_in(&g),
            };
            let got = match f.unit {
                Some(_) => Scalar::Real(fmu.get_real(*vr).unwrap()),
                None => Scalar::Boolean(fmu.get_boolean(*vr).unwrap()),
            };
            let same = match (&got, &ours) {
                (Scalar::Real(a), Scalar::Real(b)) => a.to_bits() == b.to_bits(),
                _ => got == ours,
            };
            assert!(
                same,
                "{}.{} at step {k}: {got:?} against {ours:?}",
                f.message, f.name
            );
            compared += 1;
        }
        plant.advance(&c, false);
    }
    assert_eq!(compared, 16000 * 16);
    // A step the FMU refuses comes back as an error with the FMU's own words.
    let e = fmu
        .do_step(0.0, 0.1)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(e.contains("fmi2DoStep returned fmi2Error: the FMU says: [fmi2Error logStatusError] fmi2DoStep: a communication step of 0.1 s, but the FMU steps at h = 0.05 s"), "{e}");
}

/// One run of our plant (the library) steered by the LOS autopilot FMU, through the
/// importer: the along-path cross-track error y_e per step.
fn los_run(fmu_path: &Path, s: &scenario::Scenario) -> Vec<(f64, f64)> {
    let mut fmu = Fmu::open(fmu_path, Role::Controller, &Mapping::default(), s.h, "los")
        .unwrap_or_else(|e| panic!("{e}"));
    fmu.initialize(0.0).unwrap_or_else(|e| panic!("{e}"));
    let checked = fmu.checked().clone();
    let path = vessel::Path::new(&s.path).unwrap();
    let mut plant = plant::Plant::new(&s.plant());
    let e0 = protocol::Estimate::default();
    let mut out = Vec::new();
    for k in 0..s.steps() {
        let t = k as f64 * s.h;
        let m = plant.measurement();
        out.push((t, analysis::metrics::y_e(&path, (m.x, m.y))));
        for (vr, f) in &checked.inputs {
            fmu.set(*vr, &value_of(f, &m, &e0)).unwrap();
        }
        fmu.do_step(t, s.h).unwrap_or_else(|e| panic!("{e}"));
        let mut c = protocol::Command::default();
        for (vr, f) in &checked.outputs {
            match f.name {
                "thrust" => c.thrust = fmu.get_real(*vr).unwrap(),
                "rudder" => c.rudder = fmu.get_real(*vr).unwrap(),
                _ => {}
            }
        }
        plant.advance(&c, false);
    }
    out
}

/// A controller written as a Python class, packed by pythonfmu (an FMU whose C++ runs an
/// embedded Python), steers our plant to the paper line through the importer; a second
/// run gives the same numbers.
#[test]
fn a_pythonfmu_autopilot_steers_our_plant_through_the_importer() {
    let _g = cosim_tests::serial();
    let dir = Scratch::new("pythonfmu");
    pythonfmu_build(&dir, &["fmi/examples/los_autopilot.py"]);
    let fmu = dir.path("LosAutopilot.fmu");
    let text = scenario::Source::read(&scenario("paper-line"))
        .unwrap()
        .toml;
    let s = scenario::Scenario::from_toml(&text, "paper-line").unwrap();
    let first = los_run(&fmu, &s);
    let t = TimeToPath::of(first.iter().copied());
    let last = first.last().map_or(f64::NAN, |r| r.1.abs());
    eprintln!("pythonfmu LOS through the importer: time to the path {t:?} s, final |y_e| {last} m");
    assert!(
        t.is_some_and(|t| (t - 154.9).abs() < 0.01),
        "{t:?} (docs/fmi.md says 154.9 s)"
    );
    assert!(last < 0.01, "{last}");
    let again = los_run(&fmu, &s);
    assert!(first
        .iter()
        .zip(&again)
        .all(|(a, b)| a.1.to_bits() == b.1.to_bits()));
}

/// `cosim fmu check`: (exit status, standard error) of checking `fmu` as the controller.
fn fmu_check(fmu: &Path, extra: &[&str]) -> (Option<i32>, String) {
    let o = output(
        cosim()
            .args(["fmu", "check"])
            .arg(fmu)
            .args(["--role", "controller"])
            .args(extra),
        Duration::from_secs(30),
    );
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).to_string(),
    )
}

/// Before a run, a foreign FMU that cannot take the role is refused in one line that names
/// the problem, with exit 2: no such file, not a zip, model exchange only, a missing
/// variable, a wrong causality, a unit of another dimension.
#[test]
fn bad_fmus_and_mappings_get_one_line_and_exit_2_before_the_run() {
    let _g = cosim_tests::serial();
    let dir = Scratch::new("fmu-check");
    let ours = &export(&dir, "paper-line")[2];
    let o = output(
        cosim()
            .args(["fmu", "check"])
            .arg(ours)
            .args(["--role", "controller"]),
        Duration::from_secs(30),
    );
    assert_ok(&o, "cosim fmu check");
    assert!(String::from_utf8_lossy(&o.stdout).contains(
        "as the controller: 13 inputs and 16 outputs mapped, 1 FMU step(s) per h = 0.05 s"
    ));
    let text = dir.path("text.fmu");
    std::fs::write(&text, "not an archive").unwrap();
    let me = dir.path("me.fmu");
    let o = output(
        Command::new(python()).args([
            "-c",
            "import sys, zipfile; zipfile.ZipFile(sys.argv[1], 'w').writestr('modelDescription.xml', \
             '<fmiModelDescription fmiVersion=\"2.0\" guid=\"g\" modelName=\"m\"><ModelExchange modelIdentifier=\"m\"/><ModelVariables/></fmiModelDescription>')",
        ]).arg(&me),
        Duration::from_secs(30),
    );
    assert_ok(&o, "python zipfile");
    let map = |input: &str| {
        vec![
            "--input".to_string(),
            input.to_string(),
            "--output".into(),
            "command.thrust=command.thrust".into(),
            "--output".into(),
            "command.rudder=command.rudder".into(),
        ]
    };
    let cases: Vec<(PathBuf, Vec<String>, String)> = vec![
        (dir.path("none.fmu"), vec![], format!("error: cannot read the FMU {}: No such file", dir.path("none.fmu").display())),
        (text.clone(), vec![], format!("error: {} is not an FMU: not a zip archive", text.display())),
        (me.clone(), vec![], format!("error: {}: the FMU is for model exchange only: export it for co-simulation", me.display())),
        (ours.clone(), map("heading=measurement.psi"), "no variable `heading` in the FMU (its inputs: ".into()),
        (ours.clone(), map("command.rudder=measurement.r"), "`command.rudder` is a variable of causality output, but mapped as an input (measurement.r)".into()),
        (ours.clone(), map("measurement.psi=measurement.x"), "`measurement.psi` is in rad, but measurement.x is in m: give the FMU variable in m, or map another".into()),
    ];
    for (fmu, extra, want) in cases {
        let extra: Vec<&str> = extra.iter().map(String::as_str).collect();
        let (code, err) = fmu_check(&fmu, &extra);
        assert_eq!(code, Some(2), "{err}");
        assert!(err.contains(&want), "{err}\nwanted: {want}");
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    }
}

/// A run in which `fmu-node` with `fmu` takes `role`, the other nodes
/// ours, each a process over zenoh in lockstep, started by hand with a standalone trace sink:
/// its trace.
fn run_with_fmu(dir: &Scratch, scenario_name: &str, role: Role, fmu: &Path, tag: &str) -> Vec<u8> {
    use cosim_tests::{bin, free_port, run_id, wait_timeout};
    let run = run_id(tag);
    let listen = format!("tcp/127.0.0.1:{}", free_port());
    let s = scenario(scenario_name);
    let spawn = |name: &str, extra: &[&str]| {
        Command::new(bin(name))
            .args(["--run-id", &run])
            .args(extra)
            .stdin(std::process::Stdio::null())
            .spawn()
            .unwrap()
    };
    let as_plant = [
        "--scenario",
        s.to_str().unwrap(),
        "--listen",
        &listen,
        "--require",
        "trace",
    ];
    let connect = ["--connect", listen.as_str()];
    let fmu_args = |own: &[&str]| -> Vec<String> {
        let mut a: Vec<String> = own.iter().map(|x| x.to_string()).collect();
        a.extend([
            "--role".into(),
            role.name().into(),
            "--fmu".into(),
            fmu.display().to_string(),
        ]);
        a
    };
    let mut nodes = match role {
        Role::Plant => {
            let a = fmu_args(&as_plant);
            let a: Vec<&str> = a.iter().map(String::as_str).collect();
            vec![
                ("fmu-node", spawn("fmu-node", &a)),
                ("observer", spawn("observer", &connect)),
                ("controller", spawn("controller", &connect)),
            ]
        }
        Role::Observer => {
            let a = fmu_args(&connect);
            let a: Vec<&str> = a.iter().map(String::as_str).collect();
            vec![
                ("plant", spawn("plant", &as_plant)),
                ("fmu-node", spawn("fmu-node", &a)),
                ("controller", spawn("controller", &connect)),
            ]
        }
        Role::Controller => {
            let a = fmu_args(&connect);
            let a: Vec<&str> = a.iter().map(String::as_str).collect();
            vec![
                ("plant", spawn("plant", &as_plant)),
                ("observer", spawn("observer", &connect)),
                ("fmu-node", spawn("fmu-node", &a)),
            ]
        }
    };
    let trace = dir.path(&format!("{tag}.csv"));
    let sink = output(
        &mut trace_sink(&run, &listen, &trace),
        Duration::from_secs(300),
    );
    assert_ok(&sink, "cosim trace");
    for (name, child) in &mut nodes {
        let st = wait_timeout(child, Duration::from_secs(30));
        assert_eq!(st.code(), Some(0), "{name} exit status");
    }
    std::fs::read(&trace).unwrap()
}

/// Each of our exported FMUs, imported as its node (the fmu-node process) over zenoh in
/// lockstep with our other two nodes, gives the built-in trace byte for byte: the plant, the
/// observer and the controller, on the paper line and circle.
#[test]
fn our_fmus_as_nodes_give_the_built_in_trace_byte_for_byte() {
    let _g = cosim_tests::serial();
    for name in ["paper-line", "paper-circle"] {
        let dir = Scratch::new("fmu-node");
        let fmus = export(&dir, name);
        let reference = dir.path("ref.csv");
        let o = output(
            cosim()
                .args(["run", "--in-process", "--quiet"])
                .arg(scenario(name))
                .arg("--trace")
                .arg(&reference),
            Duration::from_secs(60),
        );
        assert_ok(&o, "cosim run");
        let reference = std::fs::read(&reference).unwrap();
        for (role, fmu) in Role::ALL.iter().zip(&fmus) {
            let role = *role;
            let got = run_with_fmu(&dir, name, role, fmu, &format!("{name}-{}", role.name()));
            assert!(
                got == reference,
                "{name}: the {} FMU node's trace differs",
                role.name()
            );
        }
    }
}

/// A controller written as a Python class and packed by pythonfmu runs as the controller
/// node over zenoh (the fmu-node process, lockstep): the vessel reaches the paper line, and
/// a second run gives the same trace.
#[test]
fn a_pythonfmu_controller_node_over_zenoh_reaches_the_line_repeatably() {
    let _g = cosim_tests::serial();
    let dir = Scratch::new("py-node");
    pythonfmu_build(&dir, &["fmi/examples/los_autopilot.py"]);
    let fmu = dir.path("LosAutopilot.fmu");
    let first = run_with_fmu(&dir, "paper-line", Role::Controller, &fmu, "los-a");
    let again = run_with_fmu(&dir, "paper-line", Role::Controller, &fmu, "los-b");
    assert!(first == again, "two runs of the pythonfmu node differ");
    let text = scenario::Source::read(&scenario("paper-line"))
        .unwrap()
        .toml;
    let s = scenario::Scenario::from_toml(&text, "paper-line").unwrap();
    let path = vessel::Path::new(&s.path).unwrap();
    let rows: Vec<(f64, f64)> = String::from_utf8_lossy(&first)
        .lines()
        .skip(1)
        .map(|l| {
            let v: Vec<f64> = l
                .split(',')
                .map(|x| x.parse().unwrap_or(f64::NAN))
                .collect();
            (v[0], analysis::metrics::y_e(&path, (v[1], v[2])))
        })
        .collect();
    let t = TimeToPath::of(rows.iter().copied());
    let last = rows.last().map_or(f64::NAN, |r| r.1.abs());
    eprintln!(
        "pythonfmu controller node over zenoh: time to the path {t:?} s, final |y_e| {last} m"
    );
    assert!(t.is_some_and(|t| t < 400.0), "{t:?}");
    assert!(last < 0.01, "{last}");
}

/// `cosim run` of a scenario whose `[nodes.controller]` is our exported controller FMU (its
/// tables left out: by name), with one parameter set from the scenario: the launcher checks
/// the FMU, starts fmu-node for the controller, records the run, and the trace equals the
/// in-process run of the built-in controller with that parameter written in the scenario, byte
/// for byte (so the FMU ran, and took the parameter). The recording is complete.
#[test]
fn cosim_run_starts_an_fmu_node_for_the_scenarios_controller() {
    let _g = cosim_tests::serial();
    let dir = Scratch::new("fmu-run");
    let fmus = export(&dir, "paper-line");
    assert!(fmus[2].ends_with("controller.fmu"));
    let base = std::fs::canonicalize(scenario("paper-line")).unwrap();
    let with_fmu = dir.path("fmu-line.toml");
    std::fs::write(
        &with_fmu,
        format!(
            "extends = {:?}\n[nodes.controller]\nfmu = \"controller.fmu\"\n[nodes.controller.parameters]\n\"guidance.delta\" = 60\n",
            base.display().to_string()
        ),
    )
    .unwrap();
    let built_in = dir.path("built-in-line.toml");
    std::fs::write(
        &built_in,
        format!(
            "extends = {:?}\n[guidance]\ndelta = 60.0\n",
            base.display().to_string()
        ),
    )
    .unwrap();
    let reference = dir.path("ref.csv");
    let o = output(
        cosim()
            .args(["run", "--in-process", "--quiet"])
            .arg(&built_in)
            .arg("--trace")
            .arg(&reference),
        Duration::from_secs(60),
    );
    assert_ok(&o, "cosim run --in-process");
    let unchanged = dir.path("unchanged.csv");
    let o = output(
        cosim()
            .args(["run", "--in-process", "--quiet"])
            .arg(scenario("paper-line"))
            .arg("--trace")
            .arg(&unchanged),
        Duration::from_secs(60),
    );
    assert_ok(&o, "cosim run --in-process");
    let trace = dir.path("fmu.csv");
    let mcap = dir.path("fmu.mcap");
    let o = output(
        cosim()
            .args(["run", "--quiet"])
            .arg(&with_fmu)
            .arg("--trace")
            .arg(&trace)
            .arg("--out")
            .arg(&mcap),
        Duration::from_secs(300),
    );
    assert_ok(&o, "cosim run with an FMU controller");
    let (got, want) = (
        std::fs::read(&trace).unwrap(),
        std::fs::read(&reference).unwrap(),
    );
    assert!(
        got == want,
        "the FMU controller's trace differs from the built-in one with delta = 60: {}",
        cosim_tests::trace_difference(&got, &want)
    );
    assert!(
        got != std::fs::read(&unchanged).unwrap(),
        "delta = 60 changes nothing: the parameter test proves nothing"
    );
    let json = complete_report(&mcap);
    assert_eq!(json["finished"], true, "{json}");
    assert_eq!(json["summary"]["steps"], 16001, "{json}");
}

/// A scenario's FMU node that cannot run is refused before anything starts, in one line
/// naming the file, the line and the key, exit 2: no such file, a mapping the FMU does not
/// have, a parameter it does not have; and an FMU node cannot run --in-process or
/// --in-memory (its code runs in a process of its own).
#[test]
fn a_scenarios_bad_fmu_node_is_refused_before_the_run() {
    let dir = Scratch::new("fmu-bad-run");
    let fmus = export(&dir, "paper-line");
    let base = std::fs::canonicalize(scenario("paper-line")).unwrap();
    let write = |name: &str, nodes: &str| {
        let p = dir.path(name);
        std::fs::write(
            &p,
            format!("extends = {:?}\n{nodes}", base.display().to_string()),
        )
        .unwrap();
        p
    };
    assert!(fmus[0].ends_with("plant.fmu"));
    let cases = [
        (
            write("gone.toml", "[nodes.controller]\nfmu = \"autopilot.fmu\"\n"),
            vec![],
            "gone.toml:3: key `nodes.controller.fmu`: ".to_string(),
            "autopilot.fmu",
        ),
        (
            write(
                "unmapped.toml",
                "[nodes.controller]\nfmu = \"controller.fmu\"\n[nodes.controller.inputs]\nheading = \"measurement.psi\"\n",
            ),
            vec![],
            "unmapped.toml:3: key `nodes.controller.fmu`: ".to_string(),
            "no variable `heading` in the FMU",
        ),
        (
            write(
                "param.toml",
                "[nodes.plant]\nfmu = \"plant.fmu\"\n[nodes.plant.parameters]\nkp = 0.5\n",
            ),
            vec![],
            "param.toml:3: key `nodes.plant.fmu`: ".to_string(),
            "no parameter `kp` in the FMU",
        ),
        (
            write("inproc.toml", "[nodes.controller]\nfmu = \"controller.fmu\"\n"),
            vec!["--in-process"],
            "its controller is an FMU ([nodes.controller])".to_string(),
            "drop --in-process",
        ),
        (
            write("inmem.toml", "[nodes.observer]\nfmu = \"observer.fmu\"\n"),
            vec!["--in-memory"],
            "its observer is an FMU ([nodes.observer])".to_string(),
            "drop --in-memory",
        ),
    ];
    for (file, flags, head, tail) in cases {
        let o = output(
            cosim().arg("run").arg(&file).args(&flags).arg("--quiet"),
            Duration::from_secs(60),
        );
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(
            err.contains(&head) && err.contains(tail),
            "{err}\nwanted: {head} … {tail}"
        );
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    }
}

/// The fault catalogue's drop and controller-restart scenarios with our controller FMU as the
/// controller node (`[nodes.controller]`): the run survives as it does with the built-in
/// controller, and in lockstep gives its trace byte for byte. The restarted fmu-node
/// initialises a new FMU instance at its rejoin step and re-acquires s there through the
/// FMU's `cosim.reacquire` input, as our node does for our library.
#[test]
fn the_fault_catalogue_with_an_fmu_controller_gives_the_built_in_trace() {
    let _g = cosim_tests::serial();
    let dir = Scratch::new("fmu-faults");
    let fmus = export(&dir, "paper-circle");
    for name in ["drop", "restart-controller"] {
        let base = std::fs::canonicalize(scenario(&format!("faults/{name}"))).unwrap();
        let with_fmu = dir.path(&format!("{name}-fmu.toml"));
        std::fs::write(
            &with_fmu,
            format!(
                "extends = {:?}\n[nodes.controller]\nfmu = {:?}\n",
                base.display().to_string(),
                fmus[2].display().to_string()
            ),
        )
        .unwrap();
        let mut traces = Vec::new();
        for (what, file) in [("built-in", base.as_path()), ("FMU", with_fmu.as_path())] {
            let trace = dir.path(&format!("{name}-{what}.csv"));
            let o = output(
                cosim()
                    .args(["run", "--quiet", "--no-record"])
                    .arg(file)
                    .arg("--trace")
                    .arg(&trace),
                Duration::from_secs(300),
            );
            assert_ok(&o, &format!("{name} with the {what} controller"));
            let err = String::from_utf8_lossy(&o.stderr);
            if name == "restart-controller" {
                assert!(err.contains("recovered 2"), "{what}: {err}");
            }
            traces.push(std::fs::read(&trace).unwrap());
        }
        assert!(
            traces[0] == traces[1],
            "{name}: the FMU controller's trace differs from the built-in one: {}",
            cosim_tests::trace_difference(&traces[1], &traces[0])
        );
    }
}

/// An FMU controller that fails during the run (tests/fmus/faulty_autopilot.py: the LOS
/// autopilot failing once at t = 100 s): an fmi2Error/fmi2Fatal ends its node with the FMU's
/// own words, and the run as the supervisor says (by default it fails, exit 1); what was
/// recorded until then is in the file, nothing missing. An FMU that crashes its process
/// (abort) is restarted under `restart = { controller = "on-failure" }`, a new FMU instance
/// rejoins, and the run completes.
#[test]
fn an_fmu_that_fails_or_crashes_ends_or_restarts_its_node_as_the_supervisor_says() {
    let _g = cosim_tests::serial();
    let dir = Scratch::new("fmu-fail");
    pythonfmu_build(
        &dir,
        &[
            "tests/fmus/faulty_autopilot.py",
            "fmi/examples/los_autopilot.py",
        ],
    );
    let base = std::fs::canonicalize(scenario("paper-line")).unwrap();
    let write = |name: &str, extra: &str, how: u32| {
        let p = dir.path(name);
        std::fs::write(
            &p,
            format!(
                "extends = {:?}\n{extra}[nodes.controller]\nfmu = \"FaultyAutopilot.fmu\"\n[nodes.controller.parameters]\nfail_at = 100.0\nfail_how = {how}.0\n",
                base.display().to_string()
            ),
        )
        .unwrap();
        p
    };
    let run = |file: &Path, mcap: &Path| {
        output(
            cosim()
                .args(["run", "--quiet"])
                .arg(file)
                .arg("--out")
                .arg(mcap),
            Duration::from_secs(300),
        )
    };
    // fmi2Error/Fatal, no supervisor: the run fails naming the controller; the FMU's words
    // are on the node's line.
    let mcap = dir.path("error.mcap");
    let o = run(&write("error.toml", "", 1), &mcap);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("fmi2DoStep returned fmi2")
            && err.contains("injected failure at t = 100.00 s"),
        "{err}"
    );
    assert!(
        err.contains("error: controller exited with exit status: 1 before the run ended"),
        "{err}"
    );
    let json = complete_report(&mcap);
    // The plant stepped to the failure (t = 100 s: step 2000) and no further.
    let steps = json["summary"]["steps"].as_u64().unwrap();
    assert!((2000..=2002).contains(&steps), "{steps}: {json}");
    // A crash of the FMU's code, restarted on failure: the run completes.
    let mcap = dir.path("crash.mcap");
    let o = run(
        &write(
            "crash.toml",
            "[supervisor]\nrestart = { controller = \"on-failure\" }\n",
            2,
        ),
        &mcap,
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{err}");
    assert!(
        err.contains("controller exited with signal: 6 (SIGABRT)")
            && err.contains("restart 1 of at most 3"),
        "{err}"
    );
    let json = complete_report(&mcap);
    assert_eq!(json["finished"], true, "{json}");
    // Every measurement; a row for every step but the one the crash left unanswered (the
    // new process rejoins at the next).
    let steps = json["summary"]["steps"].as_u64().unwrap();
    assert!((15_990..=16_000).contains(&steps), "{steps}: {json}");
    for t in json["topics"].as_array().unwrap() {
        if t["key"].as_str().unwrap().ends_with("/plant/measurement") {
            assert_eq!(t["received"], 16001, "{t}");
        }
    }
}

/// The shipped example, fmi/examples/los-line.toml (the pythonfmu LOS autopilot as the
/// controller node, by `[nodes.controller]`), runs under `cosim run` and is recorded
/// completely; `cosim compare` sets it beside the Moe law on the same line. Measured: the LOS
/// autopilot reaches the path sooner (154.9 s against 229.35 s) but overshoots it (25 m
/// against 0) and moves the rudder more.
#[test]
fn the_example_los_scenario_runs_and_compares_with_the_moe_law() {
    let _g = cosim_tests::serial();
    let dir = Scratch::new("los-example");
    pythonfmu_build(&dir, &["fmi/examples/los_autopilot.py"]);
    let example = std::fs::canonicalize(script("fmi/examples/los-line.toml")).unwrap();
    let los_file = dir.path("los.toml");
    std::fs::write(
        &los_file,
        format!(
            "extends = {:?}\n[nodes.controller]\nfmu = {:?}\n",
            example.display().to_string(),
            dir.path("LosAutopilot.fmu").display().to_string()
        ),
    )
    .unwrap();
    let mcap = dir.path("los.mcap");
    let o = output(
        cosim()
            .args(["run", "--quiet"])
            .arg(&los_file)
            .arg("--out")
            .arg(&mcap)
            .arg("--summary-json")
            .arg(dir.path("los.json")),
        Duration::from_secs(300),
    );
    assert_ok(&o, "cosim run of the LOS example");
    let json = complete_report(&mcap);
    assert_eq!(json["summary"]["steps"], 16001, "{json}");
    let c = output(
        cosim()
            .arg("compare")
            .arg(scenario("paper-line"))
            .arg(&mcap)
            .arg("--json"),
        Duration::from_secs(60),
    );
    assert_ok(&c, "cosim compare");
    let rows: serde_json::Value = serde_json::from_slice(&c.stdout).unwrap();
    let (moe, los) = (&rows[0], &rows[1]);
    eprintln!("Moe law: {moe}\nLOS FMU: {los}");
    assert_eq!(moe["law"], "moe2014");
    assert_eq!(los["law"], "FMU LosAutopilot.fmu");
    let t = |r: &serde_json::Value| r["time_to_path_s"].as_f64().unwrap();
    assert!((t(moe) - 229.35).abs() < 0.01, "{moe}");
    assert!((100.0..229.0).contains(&t(los)), "{los}");
    assert!(los["overshoot_m"].as_f64().unwrap() > moe["overshoot_m"].as_f64().unwrap());
    // The FMU gives no guidance: the run's summary measures the measured position's distance
    // to the path, and finds the time compare finds from the true positions.
    let summary = cosim_tests::summary(&dir.path("los.json"));
    let from_summary = summary["time_to_path_s"].as_f64().unwrap();
    assert!(
        (from_summary - t(los)).abs() < 0.06,
        "{summary} against {los}"
    );
    assert!(
        summary["final_y_bf"].as_f64().unwrap().abs() < 0.01,
        "{summary}"
    );
    // A scenario with an FMU node cannot be run in-process by compare: one line.
    let c = output(
        cosim().arg("compare").arg(&los_file).arg(&mcap),
        Duration::from_secs(60),
    );
    let err = String::from_utf8_lossy(&c.stderr);
    assert_eq!(c.status.code(), Some(2), "{err}");
    assert!(err.contains("record the run"), "{err}");
}

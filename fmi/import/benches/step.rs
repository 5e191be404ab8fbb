//! The cost of one controller step, in one process: our controller library, our controller
//! as an FMU through the importer (13 inputs set, one fmi2DoStep, 16 outputs read, over the C
//! ABI), and a controller written in Python and packed by pythonfmu (5 inputs, 2 outputs).
//! Each over the 16 000 steps of the paper line, fed the library run's measurements and
//! estimates; the best of 5 rounds. Prints a table.
//!
//!     cargo bench --profile release -p cosim-fmu-import --bench step
//!
//! Needs the FMU library built (`cargo build --release --workspace`) and, for the pythonfmu
//! row, a python with pythonfmu (`COSIM_PYTHON`, as `scripts/test` sets up).

use cosim_fmu::mapping::Mapping;
use cosim_fmu::Role;
use cosim_fmu_import::Fmu;
use std::path::{Path, PathBuf};
use std::time::Instant;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The paper line's measurements and estimates, from the library loop.
fn inputs(s: &scenario::Scenario) -> Vec<(protocol::Measurement, protocol::Estimate)> {
    let mut plant = plant::Plant::new(&s.plant());
    let mut observer = observer::Observer::start(&s.observer(), &plant.measurement());
    let mut controller = controller::Controller::new(&s.controller()).expect("the paper line");
    (0..s.steps())
        .map(|_| {
            let (m, e) = (plant.measurement(), observer.estimate());
            observer.update(&m);
            let (_, c) = controller.step(&m, &e);
            plant.advance(&c, false);
            (m, e)
        })
        .collect()
}

/// Nanoseconds per step of `f` over all steps, the best of 5 rounds.
fn best(mut f: impl FnMut() -> usize) -> f64 {
    (0..5)
        .map(|_| {
            let t = Instant::now();
            let n = f();
            t.elapsed().as_nanos() as f64 / n as f64
        })
        .fold(f64::INFINITY, f64::min)
}

fn fmu_round(
    fmu: &Path,
    s: &scenario::Scenario,
    data: &[(protocol::Measurement, protocol::Estimate)],
) -> usize {
    let mut f = Fmu::open(fmu, Role::Controller, &Mapping::default(), s.h, "bench")
        .unwrap_or_else(|e| panic!("{e}"));
    f.initialize(0.0).unwrap_or_else(|e| panic!("{e}"));
    let checked = f.checked().clone();
    for (k, (m, e)) in data.iter().enumerate() {
        for (vr, field) in &checked.inputs {
            let v = match field.message {
                "measurement" => field.value_in(m),
                _ => field.value_in(e),
            };
            f.set(*vr, &v).unwrap_or_else(|e| panic!("{e}"));
        }
        f.do_step(k as f64 * s.h, s.h)
            .unwrap_or_else(|e| panic!("{e}"));
        for (vr, field) in &checked.outputs {
            if field.unit.is_some() {
                std::hint::black_box(f.get_real(*vr).unwrap_or_else(|e| panic!("{e}")));
            } else {
                std::hint::black_box(f.get_boolean(*vr).unwrap_or_else(|e| panic!("{e}")));
            }
        }
    }
    data.len()
}

fn main() {
    let text = scenario::Source::read(&root().join("scenarios/paper-line.toml"))
        .expect("scenarios/paper-line.toml")
        .toml;
    let s = scenario::Scenario::from_toml(&text, "paper-line.toml").expect("the paper line");
    let data = inputs(&s);
    let dir = std::env::temp_dir().join(format!("cosim-fmu-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("a scratch folder");
    let exe = std::env::current_exe().expect("the bench's path");
    let release = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>/deps");
    let library = std::fs::read(release.join("libcosim_fmu_export.so"))
        .expect("the FMU library: cargo build --release --workspace first");
    let ours = dir.join("controller.fmu");
    let exported =
        cosim_fmu::package::package(Role::Controller, &text, "paper-line.toml", &library)
            .expect("export");
    std::fs::write(&ours, exported.bytes).expect("write the FMU");

    let library_ns = best(|| {
        let mut c = controller::Controller::new(&s.controller()).expect("the paper line");
        for (m, e) in &data {
            std::hint::black_box(c.step(m, e));
        }
        data.len()
    });
    let fmu_ns = best(|| fmu_round(&ours, &s, &data));
    println!(
        "| controller step (paper line, {} steps, best of 5) | µs/step | × library |",
        data.len()
    );
    println!("|---|---:|---:|");
    println!(
        "| library (`Controller::step`) | {:.2} | 1.0 |",
        library_ns / 1e3
    );
    println!(
        "| our controller FMU through the importer | {:.2} | {:.1} |",
        fmu_ns / 1e3,
        fmu_ns / library_ns
    );
    let python = std::env::var("COSIM_PYTHON").unwrap_or_else(|_| "python3".into());
    let built = std::process::Command::new(&python)
        .args(["-B", "-m", "pythonfmu", "build", "-f"])
        .arg(root().join("fmi/examples/los_autopilot.py"))
        .arg("--dest")
        .arg(&dir)
        .output();
    match built {
        Ok(o) if o.status.success() => {
            let los = dir.join("LosAutopilot.fmu");
            let py_ns = best(|| fmu_round(&los, &s, &data));
            println!("| pythonfmu LOS autopilot through the importer | {:.2} | {:.1} |", py_ns / 1e3, py_ns / library_ns);
        }
        _ => println!("| pythonfmu LOS autopilot | not measured: {python} has no pythonfmu (set COSIM_PYTHON) | |"),
    }
    let _ = std::fs::remove_dir_all(&dir);
}

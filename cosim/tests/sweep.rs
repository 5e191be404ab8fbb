//! `cosim sweep`: determinism, shards merged = the whole sweep byte for byte, failing points
//! as rows with their reasons, the fault layer's runs, and each metric against an independent
//! computation of it.

#![allow(clippy::unwrap_used)]

use cosim::sweep::{exec, table, Sweep};
use std::path::{Path, PathBuf};
use std::process::Command;

fn scenarios() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios")
}

struct Dir(PathBuf);

impl Dir {
    fn new(tag: &str) -> Dir {
        let d = std::env::temp_dir().join(format!("cosim-sweep-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        Dir(d)
    }
    fn join(&self, p: &str) -> PathBuf {
        self.0.join(p)
    }
    /// Write a sweep file whose base is a scenario of the repository.
    fn sweep(&self, name: &str, base: &str, body: &str) -> PathBuf {
        let base = scenarios().join(base);
        let p = self.join(&format!("{name}.toml"));
        std::fs::write(
            &p,
            format!("name = \"{name}\"\nbase = \"{}\"\n{body}", base.display()),
        )
        .unwrap();
        p
    }
}

impl Drop for Dir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn cosim(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_cosim"))
        .args(args)
        .output()
        .unwrap()
}

fn ok(out: &std::process::Output) -> String {
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Every file of a folder, by name.
fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .map(|p| {
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect();
    v.sort();
    v
}

const NOISY: &str = r#"seeds = 2
seed = 11
[set]
"time.duration" = 200.0
"sensors.sigma_pos" = 0.5
[[axis]]
key = "current.speed"
values = [0.5, 1.5, 4.5]
[[axis]]
key = "current.towards_deg"
values = [40.0, 130.0]
[success]
rms_y_e_m = { below = 1.0 }
"#;

#[test]
fn a_sweep_repeats_and_three_shards_merge_to_it_byte_for_byte() {
    let d = Dir::new("shards");
    let file = d.sweep("noisy", "paper-line.toml", NOISY);
    let f = file.to_str().unwrap();
    let whole = d.join("whole");
    let out = ok(&cosim(&[
        "sweep",
        f,
        "--quiet",
        "--out",
        whole.to_str().unwrap(),
    ]));
    assert!(out.contains("12 runs (6 points × 2 seeds)"), "{out}");
    // Same file, same seed, another thread count: the same bytes.
    let again = d.join("again");
    ok(&cosim(&[
        "sweep",
        f,
        "--quiet",
        "--threads",
        "1",
        "--out",
        again.to_str().unwrap(),
    ]));
    let w = files(&whole);
    assert_eq!(w, files(&again), "a second run differs");
    let names: Vec<&str> = w.iter().map(|(n, _)| n.as_str()).collect();
    for n in ["runs.csv", "summary.csv", "sweep.json"] {
        assert!(names.contains(&n), "{names:?}");
    }
    assert!(
        names.iter().any(|n| n.starts_with("heat-success_rate")),
        "{names:?}"
    );
    assert!(
        names
            .iter()
            .any(|n| n.starts_with("band-rms_y_e_m-vs-current_speed")),
        "{names:?}"
    );
    // 12 rows in run order; both replicates of a point have their own seed and noise, and
    // the points of one replicate share theirs.
    let sweep = Sweep::from_file(&file).unwrap();
    let csv =
        String::from_utf8(w.iter().find(|(n, _)| n == "runs.csv").unwrap().1.clone()).unwrap();
    let rows = table::parse_runs(&sweep, &csv, "runs.csv").unwrap();
    assert_eq!(
        rows.iter().map(|r| r.run).collect::<Vec<_>>(),
        (0..12).collect::<Vec<u64>>()
    );
    assert_ne!(rows[0].seed, rows[1].seed);
    assert_eq!(rows[0].seed, rows[2].seed);
    assert_ne!(rows[0].metric("rms_y_e_m"), rows[1].metric("rms_y_e_m"));
    // Three shards, merged in any order, are the whole sweep.
    let mut shard_dirs = Vec::new();
    for i in 1..=3 {
        let sd = d.join(&format!("shard{i}"));
        let out = ok(&cosim(&[
            "sweep",
            f,
            "--quiet",
            "--shard",
            &format!("{i}/3"),
            "--out",
            sd.to_str().unwrap(),
        ]));
        assert!(
            out.contains("4 runs") && out.contains(&format!("shard {i}/3")),
            "{out}"
        );
        assert!(!sd.join("summary.csv").exists());
        shard_dirs.push(sd.to_str().unwrap().to_string());
    }
    let merged = d.join("merged");
    let m = merged.to_str().unwrap();
    let out = ok(&cosim(&[
        "sweep",
        "merge",
        "--out",
        m,
        &shard_dirs[2],
        &shard_dirs[0],
        &shard_dirs[1],
    ]));
    assert!(out.contains("12 runs"), "{out}");
    assert_eq!(
        files(&merged),
        w,
        "merged shards differ from the whole sweep"
    );
    // A missing shard, or one given twice, is refused with what to do.
    let out = cosim(&["sweep", "merge", "--out", m, &shard_dirs[0], &shard_dirs[2]]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("shards 2/3 are missing"), "{err}");
    let out = cosim(&["sweep", "merge", "--out", m, &shard_dirs[0], &shard_dirs[0]]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("given twice"));
}

#[test]
fn failing_points_are_rows_with_their_reason_and_the_sweep_completes() {
    let d = Dir::new("fail");
    let file = d.sweep(
        "fail",
        "paper-line.toml",
        r#"[set]
"time.duration" = 300.0
"current.towards_deg" = 130.0
[limits]
max_cross_track_m = 300.0
[[axis]]
key = "current.speed"
values = [1.0, 9.0]
[[axis]]
key = "guidance.delta"
values = [50.0, -5.0]
"#,
    );
    let out_dir = d.join("out");
    let out = ok(&cosim(&[
        "sweep",
        file.to_str().unwrap(),
        "--quiet",
        "--out",
        out_dir.to_str().unwrap(),
    ]));
    let sweep = Sweep::from_file(&file).unwrap();
    let rows = table::parse_runs(
        &sweep,
        &std::fs::read_to_string(out_dir.join("runs.csv")).unwrap(),
        "runs",
    )
    .unwrap();
    assert_eq!(rows.len(), 4);
    // 1 m/s, Δ = 50 m: fine.
    assert_eq!(
        (rows[0].status.as_str(), rows[0].success),
        ("ok", true),
        "{:?}",
        rows[0]
    );
    assert_eq!(rows[0].assumption, "");
    // A current of 9 m/s across the path, past U_rd = 5 m/s, pushes the ship off: diverged,
    // stopped where it left the limit, with the broken assumption named.
    assert_eq!(rows[2].status, "diverged", "{:?}", rows[2]);
    assert!(
        rows[2]
            .reason
            .contains("past limits.max_cross_track_m = 300 m")
            || rows[2].reason.contains("non-finite"),
        "{}",
        rows[2].reason
    );
    assert!(
        rows[2].assumption.contains("Assumption 5"),
        "{}",
        rows[2].assumption
    );
    assert!(rows[2].metric("steps").unwrap() < 6001.0);
    assert!(!rows[2].success);
    // Δ = −5 m is not a scenario: invalid, with the key and the rule.
    for r in [&rows[1], &rows[3]] {
        assert_eq!(r.status, "invalid");
        assert!(r.reason.contains("guidance.delta"), "{}", r.reason);
        assert_eq!(r.metric("steps"), None);
    }
    assert!(out.contains("invalid: 2 runs"), "{out}");
    assert!(
        out.contains("success (rms_y_e_m < 1): 1 of 4 runs (25.0 %)"),
        "{out}"
    );
    // The summary counts them per point.
    let summary = std::fs::read_to_string(out_dir.join("summary.csv")).unwrap();
    let lines: Vec<&str> = summary.lines().collect();
    assert_eq!(lines.len(), 5);
    assert!(lines[0]
        .starts_with("point,current.speed,guidance.delta,runs,failed,successes,success_rate,"));
    assert!(lines[1].starts_with("0,1,50,1,0,1,1,"), "{}", lines[1]);
    assert!(lines[3].starts_with("2,9,50,1,1,0,0,"), "{}", lines[3]);
}

#[test]
fn bad_sweep_files_and_shards_are_refused_with_the_fix() {
    let d = Dir::new("bad");
    let file = d.sweep(
        "bad",
        "paper-line.toml",
        "[[axis]]\nkey = \"guidance.nope\"\nvalues = [1.0]\n",
    );
    let out = cosim(&["sweep", file.to_str().unwrap(), "--quiet"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("key `nope`") && err.contains("not a scenario key"),
        "{err}"
    );
    let file = d.sweep(
        "good",
        "paper-line.toml",
        "[set]\n\"time.duration\" = 10.0\n",
    );
    let out = cosim(&["sweep", file.to_str().unwrap(), "--shard", "4/3"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("1 ≤ I ≤ N"));
}

/// The in-memory runs through the fault layer: no fault at p = 0 and a delay of 0 steps (the
/// same numbers as the in-process run of the same scenario), fault events where there are
/// faults.
#[test]
fn fault_points_run_through_the_fault_layer() {
    let d = Dir::new("faults");
    let faulty = d.sweep(
        "faulty",
        "../sweeps/bases/line-faults.toml",
        "[set]\n\"time.duration\" = 60.0\n\"faults[0].end\" = 60.0\n\"faults[1].end\" = 60.0\n[[axis]]\nkey = \"faults[0].probability\"\nvalues = [0.0, 0.3]\n[[axis]]\nkey = \"faults[1].steps\"\nvalues = [0, 3]\n",
    );
    let sweep = Sweep::from_file(&faulty).unwrap();
    let rows = exec::run_all(&sweep, &[0, 1, 2, 3], 2, &|_| {});
    for r in &rows {
        assert_eq!(r.status, "ok", "{r:?}");
        assert_eq!(r.metric("steps"), Some(1201.0));
    }
    assert_eq!(rows[0].metric("fault_events"), Some(0.0));
    for r in &rows[1..] {
        assert!(r.metric("fault_events").unwrap() > 0.0, "{r:?}");
    }
    // The same scenario without its [[faults]], in-process.
    let text = sweep.scenario_text(0, 0).unwrap();
    let cut = text.find("\n[[faults]]").unwrap();
    let clean = d.join("clean.toml");
    std::fs::write(&clean, &text[..cut]).unwrap();
    let plain = d.sweep("plain", "paper-line.toml", "");
    std::fs::write(
        &plain,
        format!("name = \"plain\"\nbase = \"{}\"\n", clean.display()),
    )
    .unwrap();
    let sweep = Sweep::from_file(&plain).unwrap();
    let row = exec::run_one(&sweep, 0);
    assert_eq!(
        row.metrics, rows[0].metrics,
        "in memory at p = 0, 0 steps vs in-process"
    );
}

/// Each metric of a row against its own computation from the run's records.
#[test]
fn metrics_agree_with_an_independent_computation() {
    let d = Dir::new("metrics");
    let file = d.sweep(
        "one",
        "paper-line.toml",
        "[set]\n\"time.duration\" = 400.0\n\"current.speed\" = 2.0\n\"current.towards_deg\" = 100.0\n",
    );
    let sweep = Sweep::from_file(&file).unwrap();
    let row = exec::run_one(&sweep, 0);
    assert_eq!(row.status, "ok");
    let s = scenario::Scenario::from_toml(&sweep.scenario_text(0, 0).unwrap(), "one").unwrap();
    assert!((s.current_x - 2.0 * 100f64.to_radians().cos()).abs() < 1e-9);
    let (mut rows, mut pos, mut current) = (Vec::new(), Vec::new(), None);
    cosim::inprocess::run(&s, |r, t| {
        rows.push(*r);
        pos.push((t.x, t.y));
        current = Some((t.current_x, t.current_y));
        true
    })
    .unwrap();
    let path = vessel::Path::new(&s.path).unwrap();
    let y_e = cosim::compare::cross_track_at(&path, &pos);
    let last: Vec<usize> = (0..rows.len())
        .filter(|&i| rows[i].t >= 300.0 - 1e-9)
        .collect();
    let rms = (last.iter().map(|&i| y_e[i] * y_e[i]).sum::<f64>() / last.len() as f64).sqrt();
    let max = last.iter().map(|&i| y_e[i].abs()).fold(0.0, f64::max);
    let close = |a: Option<f64>, b: f64, what: &str| {
        let a = a.unwrap();
        assert!(
            (a - b).abs() <= 1e-9 * b.abs().max(1.0),
            "{what}: {a} vs {b}"
        );
    };
    close(row.metric("rms_y_e_m"), rms, "rms");
    close(row.metric("max_y_e_m"), max, "max");
    let m = cosim::compare::metrics(
        &cosim::compare::Run {
            name: "one".into(),
            rows: rows.clone(),
            truth: pos.clone(),
            final_current: current,
        },
        &s,
    )
    .unwrap();
    close(
        row.metric("time_to_path_s"),
        m.time_to_path_s.unwrap(),
        "time to path",
    );
    close(
        row.metric("rudder_travel_rad"),
        m.rudder_travel_rad,
        "rudder travel",
    );
    close(
        row.metric("current_error_m_s"),
        m.final_current_error_m_s,
        "current error",
    );
    // Along-track speed over the last 100 s: on a line the mean of the steps' along-track
    // displacements telescopes to (s(end) − s(start)) / (steps · h), s the projection.
    let (a, b) = (last[0] - 1, rows.len() - 1);
    let along = (path.project(pos[b].0, pos[b].1) - path.project(pos[a].0, pos[a].1))
        / ((b - a) as f64 * s.h);
    close(
        row.metric("along_track_speed_m_s"),
        along,
        "along-track speed",
    );
    // … which is the ground speed along the path: U_rd plus the current's along-path part,
    // once converged (u_r = U_rd, the ship crabbing so that it stays on the path).
    let psi_f = 40f64.to_radians();
    let expected = (s.u_rd * s.u_rd - (2.0 * (100f64.to_radians() - psi_f).sin()).powi(2)).sqrt()
        + 2.0 * (100f64.to_radians() - psi_f).cos();
    assert!((along - expected).abs() < 0.05, "{along} vs {expected}");
    assert_eq!(row.metric("steps"), Some(rows.len() as f64));
    assert_eq!(
        row.metric("saturated_steps"),
        Some(m.saturated_steps as f64)
    );
}

/// The cluster files run exactly `cosim sweep … --shard I/N` and `cosim sweep merge`: the
/// Slurm array script with SLURM_ARRAY_TASK_ID / _COUNT, the Kubernetes Indexed Job's
/// command with JOB_COMPLETION_INDEX (run by sh as the pod would), and their merge is the
/// whole sweep.
#[test]
fn the_slurm_script_and_the_indexed_job_shard_and_merge() {
    let d = Dir::new("cluster");
    let file = d.sweep("tiny", "paper-line.toml", "[set]\n\"time.duration\" = 20.0\n[[axis]]\nkey = \"current.speed\"\nvalues = [0.5, 1.0, 1.5, 2.0]\n");
    let f = file.to_str().unwrap();
    let whole = d.join("whole");
    ok(&cosim(&[
        "sweep",
        f,
        "--quiet",
        "--out",
        whole.to_str().unwrap(),
    ]));
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let exe = env!("CARGO_BIN_EXE_cosim");
    // Slurm: three array tasks.
    let slurm = d.join("slurm");
    for i in 1..=3 {
        let out = Command::new("bash")
            .arg(repo.join("docs/cluster/sweep.sbatch"))
            .args([f, slurm.to_str().unwrap()])
            .env("COSIM", exe)
            .env("SLURM_ARRAY_TASK_ID", i.to_string())
            .env("SLURM_ARRAY_TASK_COUNT", "3")
            .output()
            .unwrap();
        ok(&out);
    }
    let shards: Vec<String> = (1..=3)
        .map(|i| {
            slurm
                .join(format!("shard-{i}-of-3"))
                .to_str()
                .unwrap()
                .to_string()
        })
        .collect();
    let merged = d.join("slurm-merged");
    let mut args = vec!["sweep", "merge", "--out", merged.to_str().unwrap()];
    args.extend(shards.iter().map(|s| s.as_str()));
    ok(&cosim(&args));
    assert_eq!(files(&merged), files(&whole), "Slurm shards merged");
    // Kubernetes: the container's command, with the image's paths mapped to this machine.
    let yaml = std::fs::read_to_string(repo.join("docs/cluster/sweep-job.yaml")).unwrap();
    let start = yaml.find("- >-").unwrap() + 4;
    let end = start + yaml[start..].find("resources:").unwrap();
    let script: String = yaml[start..end]
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ");
    assert!(
        script.contains("--shard \"$((JOB_COMPLETION_INDEX + 1))/$SHARDS\""),
        "{script}"
    );
    let k8s = d.join("k8s");
    std::fs::create_dir_all(&k8s).unwrap();
    let script = script
        .replace("target/release/cosim", exe)
        .replace("\"/out/", &format!("\"{}/", k8s.display()));
    for index in 0..3 {
        let out = Command::new("sh")
            .args(["-c", &script])
            .env("SWEEP", f)
            .env("SHARDS", "3")
            .env("JOB_COMPLETION_INDEX", index.to_string())
            .output()
            .unwrap();
        ok(&out);
    }
    let merged = d.join("k8s-merged");
    let mut args = vec![
        "sweep".to_string(),
        "merge".into(),
        "--out".into(),
        merged.to_str().unwrap().into(),
    ];
    args.extend((1..=3).map(|i| {
        k8s.join(format!("tiny/shard-{i}-of-3"))
            .to_str()
            .unwrap()
            .to_string()
    }));
    let args: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
    ok(&cosim(&args));
    assert_eq!(files(&merged), files(&whole), "Kubernetes shards merged");
}

//! Faults between the real processes: the fault layer in each node process's zenoh
//! transport, the launcher's kills and pauses, and what `cosim report` says about them.

#![allow(clippy::unwrap_used)]

use cosim_tests::*;
use std::path::{Path, PathBuf};
use std::time::Duration;

const RUN_TIMEOUT: Duration = Duration::from_secs(180);

fn fault_scenario(dir: &Scratch, name: &str, edits: &[(&str, &str)]) -> PathBuf {
    dir.scenario(&format!("faults/{name}"), edits)
}

/// Time of the last trace row farther than 1 m from the circle (0 if none), s.
fn last_off_path(rows: &[Vec<f64>]) -> f64 {
    rows.iter()
        .filter(|r| circle_error(r) >= 1.0)
        .map(|r| r[0])
        .fold(0.0, f64::max)
}

/// `cosim run SCENARIO --out <name>.mcap --trace <name>.csv` in `dir`: (output, csv, mcap).
fn run_recorded(
    dir: &Scratch,
    s: &Path,
    name: &str,
    extra: &[&str],
) -> (std::process::Output, PathBuf, PathBuf) {
    let (csv, mcap) = (
        dir.path(&format!("{name}.csv")),
        dir.path(&format!("{name}.mcap")),
    );
    let mut args = vec!["run", s.to_str().unwrap()];
    args.extend_from_slice(extra);
    args.extend([
        "--out",
        mcap.to_str().unwrap(),
        "--trace",
        csv.to_str().unwrap(),
    ]);
    let out = run(&args);
    (out, csv, mcap)
}

fn run(args: &[&str]) -> std::process::Output {
    let out = output(cosim().args(args).arg("--quiet"), RUN_TIMEOUT);
    assert_ok(&out, &format!("cosim {args:?}"));
    out
}

fn report(mcap: &Path) -> serde_json::Value {
    let out = output(
        cosim().args(["report", "--json", mcap.to_str().unwrap()]),
        RUN_TIMEOUT,
    );
    assert_ok(&out, "cosim report");
    serde_json::from_slice(&out.stdout).unwrap()
}

/// Rows of a trace CSV: (t, x, y) and the whole line.
fn rows(csv: &Path) -> Vec<Vec<f64>> {
    std::fs::read_to_string(csv)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect()
}

/// The paper circle's true cross-track error at a trace row: the vessel's position against
/// the circle (centre (0, 800), radius 400), independent of the controller's s.
fn circle_error(row: &[f64]) -> f64 {
    let (x, y) = (row[1], row[2]);
    ((x - 0.0).hypot(y - 800.0) - 400.0).abs()
}

/// The bad-day mixture and a partition, as node processes over zenoh, give the trace of the
/// in-memory run byte for byte: the faults act between the real processes, deterministically.
#[test]
fn faults_between_processes_give_the_in_memory_trace_byte_for_byte() {
    let _g = serial();
    let dir = Scratch::new("faults-processes");
    for name in ["bad-day", "partition"] {
        let s = fault_scenario(&dir, name, &[("duration = 800.0", "duration = 480.0")]);
        let s = s.to_str().unwrap();
        let (a, b) = (
            dir.path(&format!("{name}-p.csv")),
            dir.path(&format!("{name}-m.csv")),
        );
        let mcap = dir.path(&format!("{name}.mcap"));
        run(&[
            "run",
            s,
            "--out",
            mcap.to_str().unwrap(),
            "--trace",
            a.to_str().unwrap(),
        ]);
        run(&[
            "run",
            s,
            "--in-memory",
            "--no-record",
            "--trace",
            b.to_str().unwrap(),
        ]);
        assert!(
            std::fs::read(&a).unwrap() == std::fs::read(&b).unwrap(),
            "{name}: traces differ"
        );
        assert_eq!(rows(&a).len(), 9601, "{name}");
        // The recorder's log: every node's fault events equal its layer's tally.
        let r = report(&mcap);
        let nodes = r["faults"]["nodes"].as_object().unwrap();
        let mut total = 0;
        for (node, n) in nodes {
            if node == "trace" {
                continue;
            }
            assert_eq!(n["fault_events"], n["applied_reported"], "{name}: {node}");
            total += n["fault_events"].as_u64().unwrap();
        }
        assert!(total > 100, "{name}: {total} faults");
        for t in r["topics"].as_array().unwrap() {
            assert_eq!(t["missing"], 0, "{name}: {t}");
        }
    }
}

/// `cosim replay` of a faulted run (`--json`): exit code, first divergent step, and the
/// inputs reconstructed as lost, delayed and changed.
fn replay_json(mcap: &Path, node: &str, extra: &[&str]) -> (Option<i32>, serde_json::Value) {
    let out = output(
        cosim()
            .arg("replay")
            .arg(mcap)
            .args(["--node", node, "--json"])
            .args(extra),
        RUN_TIMEOUT,
    );
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    let v = serde_json::from_str(&text)
        .unwrap_or_else(|e| panic!("{e}: {text}{}", String::from_utf8_lossy(&out.stderr)));
    (out.status.code(), v)
}

/// Replay feeds each node what it received: every scenario of the catalogue, recorded over
/// zenoh in lockstep, replays the controller and the observer without divergence, the
/// restarts included (the new process from its rejoin step); the faults on a node's links
/// show up as reconstructed inputs; fed what was sent (`--no-faults`) a faulted node
/// diverges where its faults begin; a changed gain still diverges (exit 1). Then a mixture
/// written here, unlike any catalogue scenario, the same way.
#[test]
fn replay_through_the_fault_plan_reproduces_every_faulted_run() {
    let _g = serial();
    let dir = Scratch::new("faults-replay");
    let mut names: Vec<String> =
        std::fs::read_dir(scenario("faults").parent().unwrap().join("faults"))
            .unwrap()
            .filter_map(|e| {
                let p = e.ok()?.path();
                (p.extension()? == "toml").then(|| p.file_stem()?.to_str().map(String::from))?
            })
            .collect();
    names.sort();
    assert!(names.len() >= 20, "{names:?}");
    // A mixture of our own: delayed and dropped estimates into the controller, reordered and
    // duplicated measurements into the observer, a stuck heading and a dropout of u_r, and
    // the observer restarted in the middle of it.
    let own = dir.scenario("paper-circle", &[("duration = 800.0", "duration = 460.0")]);
    let mut text = std::fs::read_to_string(&own).unwrap();
    text.push_str(
        r#"
[fault_layer]
seed = 7
hold_steps = 15

[[faults]]
kind = "delay"
start = 250.0
end = 290.0
topic = "observer/estimate"
to = "controller"
steps = 3

[[faults]]
kind = "drop"
start = 260.0
end = 330.0
topic = "observer/estimate"
probability = 0.3

[[faults]]
kind = "reorder"
start = 280.0
end = 340.0
topic = "plant/measurement"
to = "observer"
probability = 0.2

[[faults]]
kind = "duplicate"
start = 300.0
end = 320.0
topic = "plant/measurement"
probability = 0.5
copies = 2

[[faults]]
kind = "stuck"
start = 330.0
end = 350.0
quantity = "psi"

[[faults]]
kind = "dropout"
start = 345.0
end = 360.0
quantity = "u_r"

[[faults]]
kind = "restart"
start = 310.0
node = "observer"
seconds = 4.0
"#,
    );
    let own_path = dir.path("own-mixture.toml");
    std::fs::write(&own_path, text).unwrap();
    let mut runs: Vec<(String, PathBuf)> = names
        .iter()
        .map(|n| {
            let s = fault_scenario(&dir, n, &[("duration = 800.0", "duration = 460.0")]);
            (n.clone(), s)
        })
        .collect();
    runs.push(("own-mixture".into(), own_path));
    let mut reconstructed_total = 0;
    for (name, s) in &runs {
        let mcap = dir.path(&format!("{name}.mcap"));
        let out = run(&["run", s.to_str().unwrap(), "--out", mcap.to_str().unwrap()]);
        assert_eq!(
            out.status.code(),
            Some(0),
            "{name}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        for node in ["controller", "observer"] {
            let (code, r) = replay_json(&mcap, node, &[]);
            assert_eq!(code, Some(0), "{name} {node}: {r}");
            assert!(r["first_divergent_step"].is_null(), "{name} {node}: {r}");
            assert!(r["exact_until"].is_null(), "{name} {node}: {r}");
            assert!(r["steps"].as_u64().unwrap() > 5000, "{name} {node}: {r}");
            let c = &r["reconstructed"];
            let n = ["lost", "delayed", "changed"]
                .iter()
                .map(|k| c[k].as_u64().unwrap())
                .sum::<u64>();
            reconstructed_total += n;
            // Fed what was sent, a node whose own links had faults diverges (duplicates
            // alone change nothing: the copies are not taken again).
            if n > 0 && name != "duplicate" {
                let (code, sent) = replay_json(&mcap, node, &["--no-faults"]);
                assert_eq!(code, Some(1), "{name} {node} --no-faults: {sent}");
            }
        }
        if name == "own-mixture" {
            let (_, r) = replay_json(&mcap, "controller", &[]);
            let c = &r["reconstructed"];
            assert!(
                c["lost"].as_u64() > Some(0) && c["delayed"].as_u64() > Some(0),
                "{r}"
            );
            let (_, r) = replay_json(&mcap, "observer", &[]);
            assert!(r["reconstructed"]["changed"].as_u64() > Some(0), "{r}");
        }
    }
    assert!(reconstructed_total > 5000, "{reconstructed_total}");
    // A changed gain on a faulted recording: the first divergent step, exit 1.
    let (code, r) = replay_json(
        &dir.path("bad-day.mcap"),
        "controller",
        &["--set", "k_psi=0.041"],
    );
    assert_eq!(
        (code, r["first_divergent_step"].as_u64()),
        (Some(1), Some(0)),
        "{r}"
    );
}

/// The observer killed at t = 300 s and not restarted: the run completes, the controller
/// runs degraded on its last estimate from then on (the report says so, 150 s of it), the
/// vessel stays on the path, and two runs give the same trace.
#[test]
fn observer_killed_without_restart_leaves_the_controller_degraded_and_on_the_path() {
    let _g = serial();
    let dir = Scratch::new("faults-kill");
    let s = fault_scenario(
        &dir,
        "kill-observer",
        &[("duration = 800.0", "duration = 450.0")],
    );
    let s = s.to_str().unwrap();
    let mut traces = Vec::new();
    for i in 0..2 {
        let (csv, mcap) = (
            dir.path(&format!("k{i}.csv")),
            dir.path(&format!("k{i}.mcap")),
        );
        let out = run(&[
            "run",
            s,
            "--out",
            mcap.to_str().unwrap(),
            "--trace",
            csv.to_str().unwrap(),
        ]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("killed by the scenario"), "{err}");
        let r = report(&mcap);
        let ctl = &r["faults"]["nodes"]["controller"];
        assert_eq!(ctl["detected"]["degraded"], 1, "{r}");
        let degraded = ctl["degraded_s"].as_f64().unwrap();
        assert!((degraded - 150.0).abs() < 0.1, "degraded {degraded} s");
        let rows = rows(&csv);
        assert_eq!(rows.len(), 9001);
        // The estimate columns hold the last estimate before the kill (x̂ at column 7).
        let at_kill = rows[5999][7];
        assert!(rows[6000..].iter().all(|r| r[7] == at_kill));
        let worst = rows
            .iter()
            .filter(|r| r[0] >= 350.0)
            .map(|r| circle_error(r))
            .fold(0.0, f64::max);
        assert!(
            worst < 1.0,
            "worst distance from the circle over the last 100 s: {worst} m"
        );
        traces.push(std::fs::read(&csv).unwrap());
    }
    assert!(traces[0] == traces[1], "two kill runs differ");
}

/// The controller, then the observer, killed at t = 200 s and started again 5 s later (the
/// acceptance runs of issue 8): the run completes, twice with the same trace, and the vessel
/// converges again — the controller re-acquires s and is back within 1 m at most 120 s after
/// its rejoin; the observer restarts from V̂ = 0, whose slowest pole (≈ −0.0125 1/s) takes
/// longer, so the bound for it is the last 100 s of the run within 1 m.
#[test]
fn killed_and_restarted_nodes_rejoin_and_the_run_is_repeatable() {
    let _g = serial();
    let dir = Scratch::new("faults-restart");
    for node in ["controller", "observer"] {
        let name = format!("restart-{node}");
        let s = fault_scenario(&dir, &name, &[("duration = 800.0", "duration = 600.0")]);
        let s = s.to_str().unwrap();
        let mut traces = Vec::new();
        for i in 0..2 {
            let csv = dir.path(&format!("{name}-{i}.csv"));
            let out = run(&["run", s, "--no-record", "--trace", csv.to_str().unwrap()]);
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(err.contains(&format!("{node}: exit status: 0")), "{err}");
            let rows = rows(&csv);
            assert_eq!(rows.len(), 12001, "{name}");
            let last_off = last_off_path(&rows);
            if node == "controller" {
                assert!(
                    last_off <= 205.0 + 120.0,
                    "{name}: off the path until {last_off} s"
                );
            } else {
                assert!(last_off <= 500.0, "{name}: off the path until {last_off} s");
            }
            traces.push(std::fs::read(&csv).unwrap());
        }
        assert!(traces[0] == traces[1], "{name}: two runs differ");
    }
}

/// The plant killed at t = 300 s on the paper circle and started again from its checkpoint
/// of that step (`restart-plant`): in lockstep the trace equals the undisturbed run byte for
/// byte, every node exits 0, the recording says who took over where, and the new plant did
/// not publish measurement 6000 twice.
#[test]
fn a_planned_plant_restart_gives_the_undisturbed_trace_byte_for_byte() {
    let _g = serial();
    let dir = Scratch::new("faults-restart-plant");
    let s = fault_scenario(
        &dir,
        "restart-plant",
        &[("duration = 800.0", "duration = 450.0")],
    );
    let plain = dir.path("plain.toml");
    let text = std::fs::read_to_string(&s).unwrap();
    let cut = text.find("\n[[faults]]").unwrap();
    std::fs::write(&plain, &text[..cut]).unwrap();
    let b = dir.path("u.csv");
    let (out, a, mcap) = run_recorded(&dir, &s, "r", &[]);
    let err = String::from_utf8_lossy(&out.stderr);
    for node in ["plant", "observer", "controller", "recorder"] {
        assert!(err.contains(&format!("{node}: exit status: 0")), "{err}");
    }
    run(&[
        "run",
        plain.to_str().unwrap(),
        "--no-record",
        "--trace",
        b.to_str().unwrap(),
    ]);
    let (ra, rb) = (std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    assert_eq!(rows(&a).len(), 9001);
    assert!(
        ra == rb,
        "the restarted run's trace differs from the undisturbed one"
    );
    assert!(err.contains("events: node_joined 1, fault 1"), "{err}");
    // The launcher's restart event names its fault: the window counts it.
    let r = report(&mcap);
    assert_eq!(
        r["faults"]["windows"][0]["applied"].as_u64(),
        Some(1),
        "{r}"
    );
    assert_eq!(
        r["faults"]["injected"]["restart (plant)"].as_u64(),
        Some(1),
        "{r}"
    );
    // The new plant numbers its messages on from the checkpoint: the recording holds one
    // sender per key, complete, without repeats — one measurement per step 0 … 9000.
    assert_recording_complete(&r);
    let m = topic(&r, "plant/measurement");
    assert_eq!(m["received"].as_u64(), Some(9001), "{m}");
    let c = topic(&r, "plant/checkpoint");
    assert_eq!(
        c["received"].as_u64(),
        Some(91),
        "checkpoints 0, 100, …, 9000: {c}"
    );
}

/// The recorder killed at t = 300 s and started again (`restart-recorder`): the new one writes
/// a second segment, and across the two nothing is missing — what the killed one had not
/// flushed and what went out while no recorder ran came back from the publishers' caches.
/// `cosim report` reads the two files as one run; the trace is the undisturbed one.
#[test]
fn a_restarted_recorder_writes_a_second_segment_and_nothing_is_missing() {
    let _g = serial();
    let dir = Scratch::new("faults-restart-recorder");
    let s = fault_scenario(
        &dir,
        "restart-recorder",
        &[("duration = 800.0", "duration = 450.0")],
    );
    let (out, csv, mcap) = run_recorded(&dir, &s, "r", &[]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("recorder: exit status: 0"), "{err}");
    assert!(
        err.contains("writing ") && err.contains("r.seg2.mcap"),
        "{err}"
    );
    assert!(dir.path("r.seg2.mcap").is_file());
    assert!(!dir.path("r.seg3.mcap").exists());
    assert_eq!(rows(&csv).len(), 9001);
    let r = report(&mcap);
    assert_eq!(
        r["segments"].as_array().map(Vec::len),
        Some(2),
        "{}",
        r["segments"]
    );
    assert_recording_complete(&r);
    let m = topic(&r, "plant/measurement");
    assert_eq!(m["received"].as_u64(), Some(9001), "{m}");
    // The first segment alone stops at or before 300 s (how much earlier depends on how far
    // the killed recorder lagged and what it had not flushed yet, up to 2 s of run: 4 700
    // with one core busy): the second holds the rest.
    let first = recorder::RecordedRun::open_one(&mcap).unwrap();
    let last = first.measurements.last().map(|e| e.step).unwrap_or(0);
    assert!(
        (1..=6100).contains(&last),
        "first segment ends at step {last}"
    );
}

/// A short generated campaign (`cosim campaign 10 --seed 1`): ten random mixtures of the
/// catalogue between real processes, every invariant checked; none may break. (`cosim
/// campaign 200 --seed 2026` is the long one: README.md, "Faults".)
#[test]
fn a_short_campaign_breaks_no_invariant() {
    let _g = serial();
    let dir = Scratch::new("faults-campaign");
    let out = output(
        cosim()
            .args(["campaign", "10", "--seed", "1", "--out"])
            .arg(dir.path("c")),
        Duration::from_secs(900),
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_ok(&out, &format!("cosim campaign\n{stdout}"));
    assert!(
        stdout.contains("mixtures 0..10: 10 run") && stdout.contains("; 0 broke an invariant"),
        "{stdout}"
    );
    assert_eq!(stdout.matches(": ok (").count(), 10, "{stdout}");
    assert!(!dir.path("c/violations").exists());
}

/// Every mixture a campaign found breaking an invariant (`scenarios/regressions/`), run
/// between processes: it ends cleanly, twice with the same trace, its recording is complete
/// and every fault of each tallied process is an event.
#[test]
fn every_regression_scenario_keeps_every_invariant() {
    let _g = serial();
    let dir = Scratch::new("faults-regressions");
    let folder = scenario("regressions/x").parent().unwrap().to_path_buf();
    let mut names: Vec<PathBuf> = std::fs::read_dir(&folder)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    names.sort();
    assert!(
        !names.is_empty(),
        "no regression scenario in {}",
        folder.display()
    );
    for s in names {
        let name = s.file_stem().unwrap().to_string_lossy().into_owned();
        // The trace from the launcher's sink, as the campaign takes it: a recording can lack
        // a killed process's last messages (docs/deployment.md), the sink waits for them.
        let (_, csv, mcap) = run_recorded(&dir, &s, &name, &["--trace-from-sink"]);
        let again = dir.path(&format!("{name}-again.csv"));
        run(&[
            "run",
            s.to_str().unwrap(),
            "--no-record",
            "--trace",
            again.to_str().unwrap(),
        ]);
        assert!(
            std::fs::read(&csv).unwrap() == std::fs::read(&again).unwrap(),
            "{name}: two runs differ"
        );
        let r = report(&mcap);
        assert_recording_complete(&r);
        for (node, n) in r["faults"]["nodes"].as_object().unwrap() {
            assert_eq!(
                n["applied_reported"],
                n["tallied_events"],
                "{}: {node}: {n}",
                s.display()
            );
        }
    }
}

/// The entry of a key suffix in a report's `topics`.
fn topic<'a>(r: &'a serde_json::Value, suffix: &str) -> &'a serde_json::Value {
    r["topics"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["key"].as_str().unwrap().ends_with(&format!("/{suffix}")))
        .unwrap_or_else(|| panic!("no {suffix} in {}", r["topics"]))
}

/// Every key a node's `Done` accounts for arrived whole: 0 missing, 0 duplicates.
fn assert_recording_complete(r: &serde_json::Value) {
    for t in r["topics"].as_array().unwrap() {
        if t["due"].is_null() {
            continue;
        }
        assert_eq!(t["missing"].as_u64(), Some(0), "{t}");
        assert_eq!(t["duplicates"].as_u64(), Some(0), "{t}");
        assert_eq!(t["received"], t["due"], "{t}");
    }
}

/// `[supervisor] restart = { plant = "on-failure" }`: a plant that crashes at step 6050
/// (between two checkpoints, 100 steps apart) is started again; it goes on from the
/// checkpoint of step 6000, replays the 50 commands the controller published since from
/// the controller's publication cache, and the run completes on the path.
#[test]
fn a_crashed_plant_is_restarted_from_its_checkpoint_and_the_run_completes() {
    let _g = serial();
    let dir = Scratch::new("faults-crash-plant");
    let base = std::fs::read_to_string(scenario("paper-circle"))
        .unwrap()
        .replacen("duration = 800.0", "duration = 450.0", 1);
    let s = dir.path("crash.toml");
    std::fs::write(
        &s,
        format!("{base}\n[supervisor]\nrestart = {{ plant = \"on-failure\" }}\nmax_restarts = 1\n"),
    )
    .unwrap();
    let (out, csv, mcap) = run_recorded(&dir, &s, "c", &["--debug-crash", "plant@6050"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("plant exited with exit status: 1 at about step 60"),
        "{err}"
    );
    assert!(err.contains("plant: exit status: 0"), "{err}");
    assert!(
        err.contains("commands replayed") || err.contains("recovered 1"),
        "{err}"
    );
    assert_eq!(rows(&csv).len(), 9001);
    // The replay is exact (the commands were the controller's own, and the crash came before
    // measurement 6050 went out): in lockstep the crash costs nothing, the trace is the
    // undisturbed run's.
    let plain = dir.path("plain.toml");
    std::fs::write(&plain, &base).unwrap();
    let undisturbed = dir.path("u.csv");
    run(&[
        "run",
        plain.to_str().unwrap(),
        "--no-record",
        "--trace",
        undisturbed.to_str().unwrap(),
    ]);
    assert!(
        std::fs::read(&csv).unwrap() == std::fs::read(&undisturbed).unwrap(),
        "the trace after the plant's crash differs from the undisturbed run"
    );
    let r = report(&mcap);
    assert_recording_complete(&r);
}

/// The controller stopped (SIGSTOP) for 5 s of wall time in real time (RTF 20, so 100 s of
/// simulated time): the plant counts a deadline miss per step it had no command for, holds,
/// applies the safe command, and the loop comes back to the path within 120 s of the pause.
#[test]
fn paused_controller_in_real_time_misses_are_counted_and_the_loop_recovers() {
    let _g = serial();
    let dir = Scratch::new("faults-pause");
    let s = fault_scenario(
        &dir,
        "pause-controller",
        &[
            ("duration = 800.0", "duration = 500.0"),
            ("start = 300.0", "start = 250.0"),
        ],
    );
    let (csv, summary_json, mcap) = (dir.path("p.csv"), dir.path("p.json"), dir.path("p.mcap"));
    let out = run(&[
        "run",
        s.to_str().unwrap(),
        "--realtime",
        "20",
        "--out",
        mcap.to_str().unwrap(),
        "--trace",
        csv.to_str().unwrap(),
        "--summary-json",
        summary_json.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    let misses = summary(&summary_json)["deadline_misses"].as_u64().unwrap();
    // The plant's deadline-miss events, by step: those of the pause, and those a busy core
    // causes elsewhere (at RTF 20 a step has 2.5 ms of wall time; with one core busy 243
    // more in one run, spread over the run: the old test's bound on the total failed).
    let log = recorder::RecordedRun::open(&mcap).unwrap();
    let miss_steps: Vec<u64> = log
        .node_events
        .iter()
        .filter(|e| e.body.kind == protocol::EventKind::DeadlineMiss)
        .map(|e| e.step)
        .collect();
    assert_eq!(
        miss_steps.len() as u64,
        misses,
        "every miss counted is an event; {err}"
    );
    // Due: 5 s × RTF 20 / h = 2000 steps without a command from step 5000 (t = 250 s) on (±
    // the pause's edges and the launcher's 50 ms poll at both ends: 2 × 0.05 s × 20 / 0.05 =
    // 40 steps).
    let in_pause = miss_steps
        .iter()
        .filter(|&&k| (5000 - 40..7000 + 40).contains(&k))
        .count() as i64;
    let elsewhere = miss_steps.len() as i64 - in_pause;
    assert!(
        (in_pause - 2000).abs() < 120,
        "{in_pause} misses in the pause ({elsewhere} elsewhere); {err}"
    );
    // Outside the pause the count depends on the machine's load (1 284 once with one core
    // busy and a build beside it), so it is not asserted.
    // Back on the path: 5 s of wall time are 100 s of simulated drift (1 s of hold, then the
    // safe command), three times a catalogue window; measured 114–131 s from the end of the
    // pause (250 s + 100 s) until the last row farther than 1 m from the circle.
    let rows = rows(&csv);
    let last_off = last_off_path(&rows);
    assert!(last_off <= 350.0 + 150.0, "off the path until {last_off} s");
    assert!(
        last_off > 350.0,
        "the pause had no effect? last off-path row at {last_off} s"
    );
}

/// `[supervisor]`: a node that fails unplanned. With `restart = { controller = "on-failure" }`
/// the launcher starts the controller again, it rejoins at the first step it sees and the
/// vessel is back on the path; with `on_node_loss = "degrade"` a failed observer leaves the
/// controller degraded to the end and the run completes; by default the failure ends the run
/// with an error naming the node.
#[test]
fn supervisor_restarts_tolerates_or_ends_on_an_unplanned_failure() {
    let _g = serial();
    let dir = Scratch::new("faults-supervisor");
    let base = std::fs::read_to_string(scenario("paper-circle"))
        .unwrap()
        .replacen("duration = 800.0", "duration = 450.0", 1);
    let write = |name: &str, extra: &str| {
        let p = dir.path(&format!("{name}.toml"));
        std::fs::write(&p, format!("{base}\n{extra}")).unwrap();
        p
    };
    // Restarted after a crash at step 6000 (t = 300 s).
    let s = write(
        "restart",
        "[supervisor]\nrestart = { controller = \"on-failure\" }\nmax_restarts = 1\n",
    );
    let (csv, mcap) = (dir.path("r.csv"), dir.path("r.mcap"));
    let out = output(
        cosim()
            .args([
                "run",
                s.to_str().unwrap(),
                "--quiet",
                "--debug-crash",
                "controller@6000",
            ])
            .args([
                "--out",
                mcap.to_str().unwrap(),
                "--trace",
                csv.to_str().unwrap(),
            ]),
        RUN_TIMEOUT,
    );
    assert_ok(&out, "restart on failure");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("restart 1 of at most 1"), "{err}");
    assert!(err.contains("controller: exit status: 0"), "{err}");
    // Replay cannot derive what follows an unplanned failure: it says where that begins and
    // compares up to it.
    let (code, r) = replay_json(&mcap, "controller", &[]);
    assert_eq!(
        (code, r["exact_until"].as_u64()),
        (Some(0), Some(6000)),
        "{r}"
    );
    assert!(
        r["inexact_because"]
            .as_str()
            .is_some_and(|w| w.contains("controller left at step 6000")),
        "{r}"
    );
    assert_eq!(r["steps"].as_u64(), Some(6000), "{r}");
    let rows = rows(&csv);
    let last_off = last_off_path(&rows);
    assert!(last_off <= 300.0 + 120.0, "off the path until {last_off} s");
    let r = report(&mcap);
    assert!(
        r["events"]["node_left"].as_u64().unwrap() >= 1,
        "{}",
        r["events"]
    );

    // Tolerated: the observer fails at step 6000, nobody restarts it.
    let s = write("degrade", "[supervisor]\non_node_loss = \"degrade\"\n");
    let mcap = dir.path("d.mcap");
    let out = output(
        cosim()
            .args([
                "run",
                s.to_str().unwrap(),
                "--quiet",
                "--debug-crash",
                "observer@6000",
            ])
            .args(["--out", mcap.to_str().unwrap()]),
        RUN_TIMEOUT,
    );
    assert_ok(&out, "degrade on node loss");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("the run went on without it"), "{err}");
    let r = report(&mcap);
    let ctl = &r["faults"]["nodes"]["controller"];
    let degraded = ctl["degraded_s"].as_f64().unwrap();
    assert!(
        degraded > 140.0 && degraded <= 150.0,
        "controller degraded {degraded} s: {r}"
    );

    // Default: the run ends, naming the node.
    let s = write("end", "");
    let out = output(
        cosim().args([
            "run",
            s.to_str().unwrap(),
            "--quiet",
            "--no-record",
            "--debug-crash",
            "observer@6000",
        ]),
        RUN_TIMEOUT,
    );
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("observer left the run at step")
            || err.contains("observer exited with exit status: 1"),
        "{err}"
    );
}

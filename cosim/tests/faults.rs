//! The fault catalogue (`scenarios/faults/`) over the in-memory transport: the node loops of
//! the real processes, the fault layer in each node's transport, the recorder's loop among them.
//! Every scenario runs twice: recorded (and checked through `cosim report`), then again for
//! the trace, which must be byte-identical.

#![allow(clippy::unwrap_used)]

use cosim::faultreport::{true_y_bf, FaultReport};
use cosim::record::StepRecord;
use protocol::{EndReason, EventKind, RunId, ScenarioText};
use scenario::Scenario;
use std::path::{Path, PathBuf};

fn faults_dir() -> PathBuf {
    PathBuf::from(format!(
        "{}/../scenarios/faults",
        env!("CARGO_MANIFEST_DIR")
    ))
}

/// A catalogue scenario, its duration cut to `duration` s (if given).
fn load(name: &str, duration: Option<f64>) -> (Scenario, ScenarioText) {
    let path = faults_dir().join(format!("{name}.toml"));
    let mut toml = scenario::Source::read(&path).unwrap().toml;
    if let Some(d) = duration {
        assert!(toml.contains("duration = 800.0"));
        toml = toml.replacen("duration = 800.0", &format!("duration = {d:.1}"), 1);
    }
    let origin = path.display().to_string();
    let s = Scenario::from_toml(&toml, &origin).unwrap();
    (s, ScenarioText { origin, toml })
}

fn run(
    s: &Scenario,
    text: &ScenarioText,
    tag: &str,
    record: Option<PathBuf>,
) -> cosim::run::Outcome {
    let opts = cosim::memory::Options {
        run_id: RunId::new(&format!("faults-{tag}-{}", std::process::id())).unwrap(),
        record,
        quiet: true,
    };
    cosim::memory::run(s, text, &opts).unwrap()
}

fn csv(rows: &[StepRecord]) -> String {
    rows.iter().map(|r| r.csv_row() + "\n").collect()
}

/// Every check of the catalogue test on one recorded run; returns the fault section.
fn check_run(name: &str, s: &Scenario, out: &cosim::run::Outcome, log: &Path) -> FaultReport {
    // No unplanned exit: every node ended its run cleanly, the plant completed it.
    assert!(
        out.children
            .iter()
            .all(|(_, st)| st.as_ref().is_some_and(|s| s.success)),
        "{name}: {:?}",
        out.children
    );
    assert_eq!(
        out.end.as_ref().unwrap().reason,
        EndReason::Completed,
        "{name}"
    );
    assert_eq!(out.records.len() as u64, s.steps() + 1, "{name}: rows");
    assert!(
        out.without_done.is_empty(),
        "{name}: {:?}",
        out.without_done
    );
    // A complete recording: every key holds what its sender says it published.
    let report = cosim::report::build(&cosim::report::open(log).unwrap());
    assert!(report.finished, "{name}");
    for t in &report.topics {
        assert_eq!(t.missing, 0, "{name}: {t:?}");
        // A `Done` tally is not in any tally itself.
        if !t.key.contains("/done/") {
            assert_eq!(Some(t.received), t.due, "{name}: {t:?}");
        }
    }
    assert!(report
        .topics
        .iter()
        .any(|t| t.key.ends_with("controller/command")));
    let f = report.faults.expect("a fault section");
    // Each node's fault events in the log equal what its fault layer says it applied, and
    // the trace sink (an independent subscriber) saw as many.
    let mut total = 0;
    for (node, n) in &f.nodes {
        assert_eq!(Some(n.fault_events), n.applied_reported, "{name}: {node}");
        total += n.fault_events;
    }
    assert!(total > 0, "{name}: no fault was applied");
    assert_eq!(
        out.events.get(&EventKind::Fault).copied(),
        Some(total),
        "{name}"
    );
    assert_eq!(f.injected.values().sum::<u64>(), total, "{name}");
    // Each window counts the events of its own fault: together, every event once.
    assert_eq!(
        f.windows.iter().map(|w| w.applied).sum::<u64>(),
        total,
        "{name}"
    );
    f
}

/// Two faults of one kind on one link with overlapping windows are two windows: each counts
/// the events of its own fault (the event names it by its index), so the windows add up to
/// what was applied. Told apart by their label and time, as the report once did, the events
/// of the overlap count twice.
#[test]
fn two_overlapping_faults_of_one_kind_on_one_link_are_counted_apart() {
    let circle = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper-circle.toml");
    let mut toml = scenario::Source::read(&circle).unwrap().toml.replacen(
        "duration = 800.0",
        "duration = 200.0",
        1,
    );
    toml.push_str("\n[fault_layer]\nseed = 3\n");
    for (start, end) in [(100.0, 150.0), (120.0, 170.0)] {
        toml.push_str(&format!(
            "\n[[faults]]\nkind = \"drop\"\nstart = {start:.1}\nend = {end:.1}\ntopic = \"controller/command\"\nprobability = 0.3\n"
        ));
    }
    let s = Scenario::from_toml(&toml, "overlap.toml").unwrap();
    let text = ScenarioText {
        origin: "overlap.toml".into(),
        toml,
    };
    let log = std::env::temp_dir().join(format!("faults-overlap-{}.mcap", std::process::id()));
    let out = run(&s, &text, "overlap", Some(log.clone()));
    let f = check_run("overlap", &s, &out, &log);
    assert_eq!(f.windows.len(), 2);
    let events: Vec<_> = cosim::report::open(&log)
        .unwrap()
        .log
        .node_events
        .into_iter()
        .filter(|e| e.body.kind == EventKind::Fault)
        .collect();
    let mut by_label_and_time = 0;
    for (i, (w, fault)) in f.windows.iter().zip(&s.faults.faults).enumerate() {
        let own: Vec<_> = events
            .iter()
            .filter(|e| e.body.fault.as_ref().unwrap().index as usize == i)
            .collect();
        assert!(w.applied > 10, "{w:?}");
        assert_eq!(w.applied, own.len() as u64, "{w:?}");
        // Each event of a fault is of its window, its kind, its link.
        for e in &own {
            let note = e.body.fault.as_ref().unwrap();
            assert!(e.t >= fault.start - 1e-9 && e.t < fault.end + 1e-9, "{e:?}");
            assert_eq!(
                (note.kind.as_str(), note.topic, note.from, note.to),
                (
                    "drop",
                    Some(protocol::Topic::Command),
                    Some(protocol::Node::Controller),
                    protocol::Node::Plant
                )
            );
            assert_eq!(e.body.node, protocol::Node::Plant);
        }
        by_label_and_time += events
            .iter()
            .filter(|e| e.t >= fault.start - 1e-9 && e.t < fault.end + 1e-9)
            .filter(|e| e.body.detail.starts_with(&fault.label()))
            .count();
    }
    let total = events.len();
    assert!(by_label_and_time > total, "{by_label_and_time} vs {total}");
    let _ = std::fs::remove_file(&log);
}

#[test]
fn every_catalogue_fault_is_survived_recorded_counted_recovered_from_and_repeatable() {
    let mut names: Vec<String> = std::fs::read_dir(faults_dir())
        .unwrap()
        .filter_map(|e| {
            let p = e.unwrap().path();
            (p.extension()? == "toml")
                .then(|| p.file_stem().unwrap().to_string_lossy().into_owned())
        })
        .collect();
    names.sort();
    assert!(names.len() >= 19, "{names:?}");
    // Kill, restart and pause act on processes: tests/tests/faults.rs runs those.
    names.retain(|n| load(n, None).0.faults.process_faults().is_empty());
    assert!(names.len() >= 15, "{names:?}");
    let dir = std::env::temp_dir().join(format!("faults-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for name in &names {
        // Shortened: 130 s after the last window ends (the whole run if a fault lasts it).
        let (full, _) = load(name, None);
        let last_end = full.faults.faults.iter().map(|f| f.end).fold(0.0, f64::max);
        let cut = ((last_end + 130.0) / full.h).round() * full.h;
        let duration = (cut < full.duration).then_some(cut);
        let (s, text) = load(name, duration);
        let log = dir.join(format!("{name}.mcap"));
        let out = run(&s, &text, name, Some(log.clone()));
        let f = check_run(name, &s, &out, &log);
        // Back within 1 m of the path at most 120 s after each window that ends in the run.
        for w in f.windows.iter().filter(|w| w.end_s + 120.0 <= s.duration) {
            let rec = w.recovery_s.unwrap_or(f64::INFINITY);
            assert!(
                rec <= 120.0,
                "{name}: {} {}: recovery {rec} s",
                w.kind,
                w.link
            );
        }
        // Deterministic: the same scenario and seed give the same trace.
        let again = run(&s, &text, &format!("{name}-2"), None);
        assert!(
            csv(&out.records) == csv(&again.records),
            "{name}: the two traces differ"
        );
        let _ = std::fs::remove_file(&log);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn ten_percent_drop_on_every_link_for_the_whole_circle_stays_within_1_m_over_the_last_100_s() {
    let (s, text) = load("drop-10", None);
    assert_eq!(s.duration, 800.0);
    let out = run(&s, &text, "drop10", None);
    assert_eq!(out.end.as_ref().unwrap().reason, EndReason::Completed);
    assert_eq!(out.records.len() as u64, s.steps() + 1);
    let path = vessel::Path::new(&s.path).unwrap();
    let worst = out
        .records
        .iter()
        .filter(|r| r.t >= s.duration - 100.0)
        .map(|r| true_y_bf(&path, r).abs().max(r.guidance.y_bf.abs()))
        .fold(0.0, f64::max);
    assert!(worst < 1.0, "worst |y_b/f| over the last 100 s: {worst} m");
    // About 10 % of the 4 loop links' messages (measurement to observer and controller,
    // estimate, command: 4 per step for 16 000 steps) were dropped.
    let dropped = out.events[&EventKind::Fault] as f64;
    let expected = 0.1 * 4.0 * s.steps() as f64;
    assert!(
        (dropped - expected).abs() < 4.0 * (expected * 0.9).sqrt(),
        "{dropped} vs {expected}"
    );
}

#[test]
fn corrupt_commands_are_all_rejected_counted_and_the_plant_holds_then_goes_safe_then_recovers() {
    let (s, text) = load("corrupt-command", Some(450.0));
    let dir = std::env::temp_dir().join(format!("corrupt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let log = dir.join("corrupt.mcap");
    let out = run(&s, &text, "corrupt", Some(log.clone()));
    let f = check_run("corrupt-command", &s, &out, &log);
    // 100 % for 10 s at h = 0.05: exactly 200 commands corrupted, each rejected by the
    // checksum at the plant (a decode error), none panicked.
    let plant = &f.nodes["plant"];
    assert_eq!(plant.fault_events, 200);
    assert_eq!(plant.detected.get("decode_error"), Some(&200));
    let recorded = cosim::report::open(&log).unwrap().log;
    // The fault-state channel: one message per step of the plant's truth.
    assert_eq!(
        recorded.counts.get(recorder::FAULTS_TOPIC),
        Some(&(s.steps() + 1))
    );
    // Applied actuators: truth k+1 carries what the plant applied over [t_k, t_k+1].
    let applied = |k: u64| {
        let t = recorded.truths.iter().find(|e| e.step == k + 1).unwrap();
        (t.body.thrust, t.body.rudder)
    };
    let command = |k: u64| {
        let c = recorded.commands.iter().find(|e| e.step == k).unwrap();
        (c.body.thrust, c.body.rudder)
    };
    let first = (300.0 / s.h).round() as u64;
    let hold = s.faults.hold_steps;
    // Zero-order hold of the last good command for hold_steps steps …
    for k in first..first + hold {
        assert_eq!(applied(k), command(first - 1), "step {k}");
    }
    // … then the safe command, to the end of the window …
    for k in first + hold..first + 200 {
        assert_eq!(applied(k), (0.0, 0.0), "step {k}");
    }
    // … then the controller's commands again.
    for k in first + 200..first + 260 {
        assert_eq!(applied(k), command(k), "step {k}");
    }
    assert!(
        plant.degraded_s > 9.9 && plant.degraded_s < 10.1,
        "{}",
        plant.degraded_s
    );
    let w = &f.windows[0];
    assert!(w.recovery_s.is_some_and(|t| t <= 120.0), "{w:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

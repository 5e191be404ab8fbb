//! The node loops over the in-memory transport (coroutines taking turns on one thread, no
//! sockets) give the in-process trace byte for byte, on both paper scenarios and the
//! waypoints; with the recorder's loop among them, the log holds every message that was due.

#![allow(clippy::unwrap_used)]

use protocol::{RunId, ScenarioText};
use scenario::Scenario;

fn load(name: &str) -> (Scenario, ScenarioText) {
    let path = format!("{}/../scenarios/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    let text = ScenarioText {
        origin: path.clone(),
        toml: scenario::Source::read(std::path::Path::new(&path))
            .unwrap()
            .toml,
    };
    (
        Scenario::from_file(std::path::Path::new(&path)).unwrap(),
        text,
    )
}

fn csv(rows: impl IntoIterator<Item = cosim::record::StepRecord>) -> String {
    rows.into_iter().map(|r| r.csv_row() + "\n").collect()
}

#[test]
fn in_memory_transport_gives_the_in_process_trace_byte_for_byte() {
    for name in ["paper-circle", "paper-line", "waypoints"] {
        let (s, text) = load(name);
        let mut reference = Vec::new();
        cosim::inprocess::run(&s, |r, _| {
            reference.push(*r);
            true
        })
        .unwrap();
        let opts = cosim::memory::Options {
            run_id: RunId::new(&format!("mem-{name}")).unwrap(),
            record: None,
            quiet: true,
        };
        let out = cosim::memory::run(&s, &text, &opts).unwrap();
        assert_eq!(out.records.len() as u64, s.steps() + 1, "{name}");
        assert_eq!(out.end.as_ref().unwrap().steps, s.steps() + 1);
        assert!(out.without_done.is_empty(), "{:?}", out.without_done);
        assert!(
            out.children
                .iter()
                .all(|(_, st)| st.as_ref().is_some_and(|s| s.success)),
            "{:?}",
            out.children
        );
        let (a, b) = (csv(reference), csv(out.records));
        assert!(a == b, "{name}: traces differ");
    }
}

#[test]
fn in_memory_recording_holds_every_message_that_was_due() {
    let (mut s, _) = load("paper-circle");
    let text = ScenarioText {
        origin: "short-circle".into(),
        toml: std::fs::read_to_string(format!(
            "{}/../scenarios/paper-circle.toml",
            env!("CARGO_MANIFEST_DIR")
        ))
        .unwrap()
        .replace("duration = 800.0", "duration = 20.0"),
    };
    s.duration = 20.0;
    assert!(text.toml.contains("duration = 20.0"));
    let dir = std::env::temp_dir().join(format!("cosim-mem-rec-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mcap = dir.join("run.mcap");
    let opts = cosim::memory::Options {
        run_id: RunId::new("mem-rec").unwrap(),
        record: Some(mcap.clone()),
        quiet: true,
    };
    let out = cosim::memory::run(&s, &text, &opts).unwrap();
    let run = recorder::RecordedRun::open(&mcap).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(out.records.len(), 401);
    for (key, st) in &run.stats {
        if key.contains("/events/") || key.contains("/done/") {
            continue;
        }
        let due = st.due.unwrap_or_else(|| panic!("{key}: no tally"));
        assert_eq!(
            (st.received, st.missing, st.duplicates),
            (due, 0, 0),
            "{key}"
        );
    }
    let due = |suffix: &str| run.stats[&format!("cosim/mem-rec/{suffix}")].due;
    for k in [
        "plant/measurement",
        "plant/truth",
        "observer/estimate",
        "controller/command",
        "controller/guidance",
    ] {
        assert_eq!(due(k), Some(401), "{k}");
    }
    assert_eq!(due("plant/end"), Some(1));
}

//! One metric definition: the run summary, `cosim report`, `cosim compare` and a sweep's
//! accumulator measure one recorded run alike, and agree with a computation by hand.

#![allow(clippy::unwrap_used)]

use cosim::summary::SummaryBuilder;

#[test]
fn summary_report_compare_and_sweep_measure_one_recorded_run_alike() {
    // The noisy circle (a Gauss–Markov current, noisy sensors), 300 s, recorded in memory.
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/compare");
    let text = scenario::Source::read(&dir.join("noisy-circle-moe2014.toml"))
        .unwrap()
        .toml
        .replace("duration = 800.0", "duration = 300.0");
    let s = scenario::Scenario::from_toml(&text, "noisy-circle").unwrap();
    let mcap = std::env::temp_dir().join(format!("metrics-{}.mcap", std::process::id()));
    let run_id = protocol::RunId::new("metrics-alike").unwrap();
    let opts = cosim::memory::Options {
        run_id,
        record: Some(mcap.clone()),
        quiet: true,
    };
    let scenario_text = protocol::ScenarioText {
        origin: "noisy-circle".into(),
        toml: text.clone(),
    };
    let outcome = cosim::memory::run(&s, &scenario_text, &opts).unwrap();
    // The summary as `cosim run` makes it.
    let mut sb = SummaryBuilder::new(&s, "in-memory-lockstep");
    sb.true_current(outcome.final_current);
    for r in &outcome.records {
        sb.add(r);
    }
    let summary = sb.finish(0.0, 0);
    // `cosim report` and `cosim compare` of the recording.
    let rec = cosim::report::open(&mcap).unwrap();
    let _ = std::fs::remove_file(&mcap);
    let report = cosim::report::build(&rec);
    let run = cosim::compare::Run {
        name: "noisy".into(),
        rows: rec.records.clone(),
        truth: rec.true_positions(),
        final_current: rec.final_true_current(),
    };
    let compared = cosim::compare::metrics(&run, &s).unwrap();
    // A sweep's accumulator fed the same rows with the plant's truth.
    let truth: std::collections::BTreeMap<u64, protocol::Truth> =
        rec.log.truths.iter().map(|t| (t.step, t.body)).collect();
    let mut acc = cosim::sweep::exec::Accumulator::new(&s, 1e6).unwrap();
    for r in &rec.records {
        let t = truth[&r.step];
        assert!(acc.add(r, (t.x, t.y), (t.current_x, t.current_y)));
    }
    let swept = acc.finish(0, 0);
    let sweep_metric = |name: &str| {
        let i = cosim::sweep::table::METRICS
            .iter()
            .position(|m| *m == name)
            .unwrap();
        swept[i]
    };

    assert_eq!(rec.records.len(), s.steps() as usize + 1);
    // (Debug: a multi-rate position sensor's steps without a fix carry NaN, which is not
    // equal to itself.)
    assert_eq!(
        format!("{:?}", outcome.records),
        format!("{:?}", rec.records),
        "the run's rows are the recording's"
    );
    // The summary and the report: one SummaryBuilder over the same rows and true current.
    let r = &report.summary;
    assert_eq!(
        (
            r.steps,
            r.time_to_path_s,
            r.final_y_bf,
            r.rms_y_bf_last_100s
        ),
        (
            summary.steps,
            summary.time_to_path_s,
            summary.final_y_bf,
            summary.rms_y_bf_last_100s
        )
    );
    // The current error, four times, against one computed by hand from the last row and the
    // plant's true current of its step.
    let last = rec.records.last().unwrap();
    let tc = truth[&last.step];
    let by_hand = ((last.estimate.vx_hat - tc.current_x).powi(2)
        + (last.estimate.vy_hat - tc.current_y).powi(2))
    .sqrt();
    for (who, v) in [
        ("summary", summary.final_current_error),
        ("report", r.final_current_error),
        ("compare", compared.final_current_error_m_s),
        ("sweep", sweep_metric("current_error_m_s").unwrap()),
    ] {
        assert!((v - by_hand).abs() < 1e-12, "{who}: {v} vs {by_hand}");
    }
    // The current drifted: against the scenario's initial current (what compare measured
    // before) the error would be another number.
    let against_initial = ((last.estimate.vx_hat - s.current_x).powi(2)
        + (last.estimate.vy_hat - s.current_y).powi(2))
    .sqrt();
    assert!(
        (against_initial - by_hand).abs() > 0.01,
        "{against_initial} vs {by_hand}"
    );
    // Time to the path on y_e: compare and the sweep alike, and by hand. On this circle
    // (counter-clockwise, R = 400 m about (0, 800)) y_e = R − |p − c|, positive inside.
    let y_e: Vec<f64> = rec
        .records
        .iter()
        .map(|row| {
            let t = truth[&row.step];
            400.0 - (t.x - 0.0).hypot(t.y - 800.0)
        })
        .collect();
    // The step after the last one off the path (none if that is the last).
    let after = |last_off: Option<usize>| {
        let i = last_off.map_or(0, |i| i + 1);
        rec.records.get(i).map(|row| row.t)
    };
    let by_hand = after(y_e.iter().rposition(|y| y.abs() >= 1.0));
    assert!(by_hand.is_some_and(|t| t > 10.0), "{by_hand:?}");
    assert_eq!(compared.time_to_path_s, by_hand);
    assert_eq!(sweep_metric("time_to_path_s"), by_hand);
    // And on y_b/f (the summary's, from the noisy measured position the controller used).
    let by_hand = after(
        rec.records
            .iter()
            .rposition(|row| row.guidance.y_bf.abs() >= 1.0 || row.guidance.y_bf.is_nan()),
    );
    assert_eq!(summary.time_to_path_s, by_hand);
}

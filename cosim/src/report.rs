//! `cosim report`: what a recorded run did, read from its MCAP file alone.

use crate::metrics::{Summary, SummaryBuilder};
use crate::record::{records_from_log, StepRecord};
use protocol::{EventKind, Scenario};
use recorder::RecordedRun;
use serde::Serialize;
use std::collections::BTreeMap;

/// Per key expression: what arrived, what is missing, what came twice.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TopicReport {
    pub key: String,
    pub received: u64,
    pub missing: u64,
    pub duplicates: u64,
}

/// The report of one log.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub file: String,
    /// The recorder finished the file (summary and index written).
    pub finished: bool,
    /// Why reading stopped, for an unfinished file.
    pub truncated: Option<String>,
    pub run_id: String,
    pub summary: Summary,
    /// Wall time from the first to the last measurement (senders' clocks), s.
    pub wall_time_s: f64,
    /// Steps whose applied actuators the plant clipped.
    pub plant_saturated_steps: u64,
    pub topics: Vec<TopicReport>,
    pub events: BTreeMap<String, u64>,
}

/// Errors of the report.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error(transparent)]
    Read(#[from] recorder::read::ReadError),
    #[error("{0} has no scenario attachment: it was not written by the cosim recorder")]
    NoScenario(String),
    #[error("the scenario attached to {file} does not parse: {source}")]
    Scenario {
        file: String,
        source: protocol::ScenarioError,
    },
}

/// Read a log and build its report; also returns the scenario and the records.
pub fn build(
    path: &std::path::Path,
) -> Result<(Report, Scenario, Vec<StepRecord>, RecordedRun), ReportError> {
    let run = RecordedRun::open(path)?;
    let file = path.display().to_string();
    let text = run
        .scenario_toml
        .clone()
        .ok_or_else(|| ReportError::NoScenario(file.clone()))?;
    let scenario =
        Scenario::from_toml(&text, &format!("{file}:scenario.toml")).map_err(|source| {
            ReportError::Scenario {
                file: file.clone(),
                source,
            }
        })?;
    let records = records_from_log(&run);
    let mut sb = SummaryBuilder::new(&scenario, "recorded");
    for r in &records {
        sb.add(r);
    }
    let wall = match (run.measurements.first(), run.measurements.last()) {
        (Some(a), Some(b)) => (b.wall_ns.saturating_sub(a.wall_ns)) as f64 * 1e-9,
        _ => 0.0,
    };
    let mut events: BTreeMap<String, u64> = BTreeMap::new();
    for e in &run.events {
        *events.entry(e.kind.name().to_string()).or_insert(0) += 1;
    }
    let misses = run
        .end
        .as_ref()
        .map(|e| e.deadline_misses)
        .unwrap_or_else(|| {
            events
                .get(EventKind::DeadlineMiss.name())
                .copied()
                .unwrap_or(0)
        });
    let summary = sb.finish(wall, misses);
    // Counts: the recorder's own (finished file) or recomputed from what was read.
    let topics = if run.stats.is_empty() {
        recount(&run)
    } else {
        run.stats
            .iter()
            .map(|(k, s)| TopicReport {
                key: k.clone(),
                received: s.received,
                missing: s.missing,
                duplicates: s.duplicates,
            })
            .collect()
    };
    let report = Report {
        file,
        finished: run.finished,
        truncated: run.truncated_at.clone(),
        run_id: run.run.get("run_id").cloned().unwrap_or_default(),
        summary,
        wall_time_s: wall,
        plant_saturated_steps: run
            .truths
            .iter()
            .filter(|t| t.body.thrust_saturated || t.body.rudder_saturated)
            .count() as u64,
        topics,
        events,
    };
    Ok((report, scenario, records, run))
}

/// Counts from the envelopes read (for a file the recorder did not finish).
fn recount(run: &RecordedRun) -> Vec<TopicReport> {
    fn count(key: &str, seqs: impl Iterator<Item = u64>) -> TopicReport {
        let mut seen = std::collections::BTreeSet::new();
        let (mut received, mut dups, mut max) = (0, 0, None::<u64>);
        for s in seqs {
            received += 1;
            if !seen.insert(s) {
                dups += 1;
            }
            max = Some(max.map_or(s, |m: u64| m.max(s)));
        }
        let missing = max.map_or(0, |m| m + 1 - seen.len() as u64);
        TopicReport {
            key: key.to_string(),
            received,
            missing,
            duplicates: dups,
        }
    }
    let run_id = run.run.get("run_id").cloned().unwrap_or_default();
    let k = |s: &str| format!("cosim/{run_id}/{s}");
    vec![
        count(
            &k("plant/measurement"),
            run.measurements.iter().map(|e| e.seq),
        ),
        count(&k("plant/truth"), run.truths.iter().map(|e| e.seq)),
        count(&k("observer/estimate"), run.estimates.iter().map(|e| e.seq)),
        count(
            &k("controller/guidance"),
            run.guidance.iter().map(|e| e.seq),
        ),
        count(&k("controller/command"), run.commands.iter().map(|e| e.seq)),
    ]
}

/// Human-readable report.
pub fn print(r: &Report) {
    if !r.finished {
        println!(
            "warning: {} was not finished (the recorder was killed?): read every complete chunk{}",
            r.file,
            r.truncated
                .as_ref()
                .map(|t| format!("; reading stopped at: {t}"))
                .unwrap_or_default()
        );
    }
    let s = &r.summary;
    println!("run {} — scenario {} ({})", r.run_id, s.scenario, r.file);
    println!(
        "  steps {}, simulated {:.2} s, wall {:.2} s",
        s.steps, s.sim_time_s, r.wall_time_s
    );
    println!(
        "  cross-track y_b/f: final {:.4} m, RMS over the last 100 s {:.4} m; along-track x_b/f final {:.4} m",
        s.final_y_bf, s.rms_y_bf_last_100s, s.final_x_bf
    );
    println!(
        "  on the path (|y_b/f| < 1 m and staying) from {}",
        s.time_to_path_s
            .map(|t| format!("{t:.2} s"))
            .unwrap_or_else(|| "never".into())
    );
    println!(
        "  current estimate: V̂ = ({:.4}, {:.4}) m/s, |V̂ − V_c| = {:.4} m/s at the end",
        s.final_vx_hat, s.final_vy_hat, s.final_current_error
    );
    println!(
        "  saturated steps: {} commanded, {} applied by the plant; deadline misses {}",
        s.saturated_steps, r.plant_saturated_steps, s.deadline_misses
    );
    println!("  messages per key expression (received / missing / duplicates):");
    for t in &r.topics {
        println!(
            "    {:<48} {:>7} / {} / {}",
            t.key, t.received, t.missing, t.duplicates
        );
    }
    if r.events.is_empty() {
        println!("  events: none");
    } else {
        let ev: Vec<String> = r.events.iter().map(|(k, n)| format!("{k} {n}")).collect();
        println!("  events: {}", ev.join(", "));
    }
}

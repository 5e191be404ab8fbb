//! `cosim report`: what a recorded run did, read from its MCAP file alone.

use crate::record::{records_from_log, StepRecord};
use crate::summary::{Summary, SummaryBuilder};
use protocol::EventKind;
use recorder::{RecordedRun, TopicStats};
use scenario::Scenario;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// Per key expression: what arrived, what is missing, what came twice, what came late, and
/// what the sender said it published.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TopicReport {
    pub key: String,
    pub received: u64,
    pub missing: u64,
    pub duplicates: u64,
    pub reordered: u64,
    /// Messages the sender published (its `Done` tally), if known.
    pub due: Option<u64>,
    /// Of `received`: fetched from the sender's publication cache after they were missed
    /// live (a partition, a full queue).
    pub recovered: u64,
    /// Of `missing`: no longer in the sender's cache (older than its depth, or a process
    /// that restarted since): lost for good.
    pub unrecoverable: u64,
}

impl TopicReport {
    fn new(key: &str, s: &TopicStats) -> TopicReport {
        TopicReport {
            key: key.to_string(),
            received: s.received,
            missing: s.missing,
            duplicates: s.duplicates,
            reordered: s.reordered,
            due: s.due,
            recovered: s.recovered,
            unrecoverable: s.unrecoverable,
        }
    }
}

/// The report of one log.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub file: String,
    /// The files read as this one run: the first, then a restarted recorder's segments.
    pub segments: Vec<String>,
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
    /// The fault section (a run with faults or fault events).
    pub faults: Option<crate::faultreport::FaultReport>,
    /// The step's timeline: spans between the publish times of a step's messages.
    pub timeline: Vec<crate::timeline::Span>,
    /// Per-link one-way times and the step's critical path, from the nodes' receipts
    /// (`None`: the recording holds none).
    pub latency: Option<crate::latency::Latency>,
}

/// Errors of the report.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error(transparent)]
    Read(#[from] recorder::read::ReadError),
    #[error("{0} has no scenario attachment: it was not written by the cosim recorder")]
    NoScenario(String),
    #[error("{file} is truncated: the recording stopped before its first complete chunk ({reason}), so it holds no scenario and no messages of the run; still readable: {readable}")]
    Truncated {
        file: String,
        reason: String,
        readable: String,
    },
    #[error("the scenario attached to {file} does not parse: {source}")]
    Scenario {
        file: String,
        source: scenario::ScenarioError,
    },
}

/// A recorded run, read once: its scenario (the attachment), its trace rows and the log.
#[derive(Debug)]
pub struct Recorded {
    /// The file it was read from.
    pub file: String,
    pub scenario: Scenario,
    /// The trace rows, as `cosim run --trace` writes them.
    pub records: Vec<StepRecord>,
    pub log: RecordedRun,
}

impl Recorded {
    /// The plant's true position at each trace row that has one, m.
    pub fn true_positions(&self) -> Vec<(f64, f64)> {
        let by_step: BTreeMap<u64, (f64, f64)> = self
            .log
            .truths
            .iter()
            .map(|t| (t.step, (t.body.x, t.body.y)))
            .collect();
        self.records
            .iter()
            .filter_map(|r| by_step.get(&r.step).copied())
            .collect()
    }

    /// The plant's true current at the last trace row (else at its last truth), m/s.
    pub fn final_true_current(&self) -> Option<(f64, f64)> {
        let last = self.records.last()?.step;
        let at_last = self.log.truths.iter().rev().find(|t| t.step == last);
        at_last
            .or(self.log.truths.last())
            .map(|t| (t.body.current_x, t.body.current_y))
    }
}

/// Read a recorded run (every segment of it) with its scenario and trace rows.
pub fn open(path: &std::path::Path) -> Result<Recorded, ReportError> {
    let run = RecordedRun::open(path)?;
    let file = path.display().to_string();
    let text = match (&run.scenario_toml, &run.truncated_at) {
        (Some(t), _) => t.clone(),
        (None, reason) if !run.finished => {
            let reason = reason
                .clone()
                .unwrap_or_else(|| "the file ends after its header".into());
            let readable = if run.run.is_empty() {
                "the MCAP header only".to_string()
            } else {
                let mut keys: Vec<&str> = run.run.keys().map(String::as_str).collect();
                keys.sort_unstable();
                format!("the run metadata ({})", keys.join(", "))
            };
            return Err(ReportError::Truncated {
                file,
                reason,
                readable,
            });
        }
        (None, _) => return Err(ReportError::NoScenario(file)),
    };
    let scenario =
        Scenario::from_toml(&text, &format!("{file}:scenario.toml")).map_err(|source| {
            ReportError::Scenario {
                file: file.clone(),
                source,
            }
        })?;
    let records = records_from_log(&run, &scenario.faults.outages());
    Ok(Recorded {
        file,
        scenario,
        records,
        log: run,
    })
}

/// The report of a recorded run.
pub fn build(rec: &Recorded) -> Report {
    let Recorded {
        file,
        scenario,
        records,
        log: run,
    } = rec;
    let mut sb = SummaryBuilder::new(scenario, "recorded");
    sb.true_current(rec.final_true_current());
    for r in records {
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
        recount(run)
    } else {
        run.stats
            .iter()
            .map(|(k, s)| TopicReport::new(k, s))
            .collect()
    };
    Report {
        file: file.clone(),
        segments: run
            .segments
            .iter()
            .map(|p| p.display().to_string())
            .collect(),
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
        faults: crate::faultreport::build(scenario, run, records),
        timeline: crate::timeline::spans(run),
        latency: crate::latency::latency(run),
    }
}

/// Counts from the envelopes read (for a file the recorder did not finish).
fn recount(run: &RecordedRun) -> Vec<TopicReport> {
    fn count(key: &str, seqs: impl Iterator<Item = u64>) -> TopicReport {
        let mut st = TopicStats::default();
        for seq in seqs {
            st.see(seq);
        }
        TopicReport::new(key, &st)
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

/// The human-readable report (what `cosim report` prints).
pub fn render(r: &Report) -> String {
    let mut out = String::new();
    if !r.finished {
        let _ = writeln!(
            out,
            "warning: {} was not finished (the recorder was killed?): read every complete chunk{}",
            r.file,
            r.truncated
                .as_ref()
                .map(|t| format!("; reading stopped at: {t}"))
                .unwrap_or_default()
        );
    }
    let s = &r.summary;
    let _ = writeln!(
        out,
        "run {} — scenario {} ({})",
        r.run_id, s.scenario, r.file
    );
    if r.segments.len() > 1 {
        let _ = writeln!(
            out,
            "  {} segments (the recorder restarted), read as one run: {}",
            r.segments.len(),
            r.segments.join(", ")
        );
    }
    let _ = writeln!(
        out,
        "  steps {}, simulated {:.2} s, wall {:.2} s",
        s.steps, s.sim_time_s, r.wall_time_s
    );
    let _ = writeln!(
        out,
        "  cross-track y_b/f: final {:.4} m, RMS over the last 100 s {:.4} m; along-track x_b/f final {:.4} m",
        s.final_y_bf, s.rms_y_bf_last_100s, s.final_x_bf
    );
    let _ = writeln!(
        out,
        "  on the path (|y_b/f| < 1 m and staying) from {}",
        s.time_to_path_s
            .map(|t| format!("{t:.2} s"))
            .unwrap_or_else(|| "never".into())
    );
    let _ = writeln!(
        out,
        "  current estimate: V̂ = ({:.4}, {:.4}) m/s, |V̂ − V_c| = {:.4} m/s at the end",
        s.final_vx_hat, s.final_vy_hat, s.final_current_error
    );
    let _ = writeln!(
        out,
        "  saturated steps: {} commanded, {} applied by the plant; deadline misses {}",
        s.saturated_steps, r.plant_saturated_steps, s.deadline_misses
    );
    let _ = writeln!(out, "  messages per key expression (received / due / missing / duplicates / reordered / recovered):");
    for t in &r.topics {
        let _ = writeln!(
            out,
            "    {:<48} {:>7} / {} / {}{} / {} / {} / {}",
            t.key,
            t.received,
            t.due.map_or_else(|| "?".to_string(), |d| d.to_string()),
            t.missing,
            if t.unrecoverable > 0 {
                format!(" ({} no longer cached)", t.unrecoverable)
            } else {
                String::new()
            },
            t.duplicates,
            t.reordered,
            t.recovered
        );
    }
    render_spans(
        "step timeline, publish to publish (each sender's clock)",
        &r.timeline,
        &mut out,
    );
    if let Some(l) = &r.latency {
        render_latency(l, &mut out);
    }
    if r.events.is_empty() {
        let _ = writeln!(out, "  events: none");
    } else {
        let ev: Vec<String> = r.events.iter().map(|(k, n)| format!("{k} {n}")).collect();
        let _ = writeln!(out, "  events: {}", ev.join(", "));
    }
    if let Some(f) = &r.faults {
        crate::faultreport::render(f, &mut out);
    }
    out
}

/// The latency section: per link, then the critical path.
fn render_latency(l: &crate::latency::Latency, out: &mut String) {
    let _ = writeln!(
        out,
        "  latency per link, µs p50 / p99 / max (one-way: arrived − published; wake-up: taken − arrived):"
    );
    for k in &l.links {
        let (o, w) = (&k.one_way, &k.wake_up);
        let _ = writeln!(
            out,
            "    {:<40} one-way {:>7.0} / {:>7.0} / {:>7.0}   wake-up {:>6.0} / {:>6.0} / {:>6.0}  ({} messages{})",
            k.link,
            o.p50_us,
            o.p99_us,
            o.max_us,
            w.p50_us,
            w.p99_us,
            w.max_us,
            o.steps,
            if k.one_clock { "" } else { ", two clocks" }
        );
    }
    let _ = writeln!(out, "  clocks: {}", l.clocks);
    if l.unmatched > 0 {
        let _ = writeln!(
            out,
            "  ({} receipts of messages the recording has no publish time for)",
            l.unmatched
        );
    }
    render_spans(
        "critical path of a step (per step the parts add up to the whole)",
        &l.critical_path,
        out,
    );
}

/// A titled table of spans (µs p50 / p99 / max and how many), nothing without spans.
fn render_spans(title: &str, spans: &[crate::timeline::Span], out: &mut String) {
    if spans.is_empty() {
        return;
    }
    let _ = writeln!(out, "  {title}, µs p50 / p99 / max:");
    for s in spans {
        let _ = writeln!(
            out,
            "    {:<48} {:>9.0} / {:>9.0} / {:>9.0}  ({} steps)",
            s.span, s.p50_us, s.p99_us, s.max_us, s.steps
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A recording cut short before its first complete chunk is reported as truncated, with
    /// what can still be read, not as a file of another program.
    #[test]
    fn a_recording_cut_before_its_first_chunk_is_called_truncated() {
        let path = std::env::temp_dir().join(format!("cut-{}.mcap", std::process::id()));
        let s = Scenario::from_file(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenarios/paper-line.toml"
        )))
        .unwrap();
        let info = recorder::RunInfo {
            run_id: "cut".into(),
            scenario: s.clone(),
            scenario_text: "name = \"x\"".into(),
            scenario_origin: "paper-line.toml".into(),
        };
        let rec = recorder::McapRecorder::create(&path, &info, &[[0.0, 0.0]], None).unwrap();
        rec.finish().unwrap();
        let whole = std::fs::read(&path).unwrap();
        for cut in [8, 20, 60] {
            std::fs::write(&path, &whole[..cut]).unwrap();
            let err = open(&path).unwrap_err().to_string();
            assert!(
                err.contains("is truncated: the recording stopped before its first complete chunk"),
                "{cut}: {err}"
            );
            assert!(
                err.contains("still readable: the MCAP header only"),
                "{cut}: {err}"
            );
            assert!(!err.contains("not written by the cosim recorder"), "{err}");
        }
        let _ = std::fs::remove_file(&path);
    }
}

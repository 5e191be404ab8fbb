//! The fault section of `cosim report`: what was injected, what each node noticed, how long
//! it ran degraded, and how the vessel came back to the path after each fault window.
//!
//! Everything comes from the log: the fault windows from the scenario attachment, the faults
//! applied from each node's `fault` events (and its `Done` tally, which says how many it
//! applied), degraded time from its `degraded` / `recovered` events, and the cross-track
//! error from the recorded steps. The error used is the **true** one: the plant's (recorded,
//! never faulted) position against the path point at the controller's s,
//! y_b/f = −sin ψ_f (x − x_f) + cos ψ_f (y − y_f), so that a sensor fault that fools the
//! controller does not fool the report.

use crate::record::StepRecord;
use protocol::EventKind;
use recorder::RecordedRun;
use scenario::Scenario;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use vessel::Path;

/// The threshold of "on the path", m.
pub const ON_PATH_M: f64 = 1.0;

/// One fault window of the scenario and what followed it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct WindowReport {
    pub kind: String,
    pub link: String,
    pub start_s: f64,
    pub end_s: f64,
    /// Faults applied in the window, over every receiver.
    pub applied: u64,
    /// Worst true |y_b/f| while the fault was active, m.
    pub worst_during_m: f64,
    /// Worst true |y_b/f| from the end of the window to the end of the run, m.
    pub worst_after_m: f64,
    /// Time from the end of the window until |y_b/f| < 1 m and staying so (up to the end of
    /// the run or the next window's start), s; `None`: not back within the run.
    pub recovery_s: Option<f64>,
}

/// Per node: what its fault layer did and what it noticed.
#[derive(Debug, Clone, Serialize, PartialEq, Default)]
pub struct NodeFaults {
    /// Fault events it published.
    pub fault_events: u64,
    /// Faults its layer says it applied (its `Done` tally), if the tally was recorded.
    pub applied_reported: Option<u64>,
    /// Of `fault_events`: those of the sender whose tally that is (a process killed before
    /// its `Done` leaves its events untallied), if the tally was recorded.
    pub tallied_events: Option<u64>,
    /// Events of what it detected: decode_error, stale_message, degraded, …
    pub detected: BTreeMap<String, u64>,
    /// Time it ran degraded (held or predicted inputs), s.
    pub degraded_s: f64,
}

/// The fault section.
#[derive(Debug, Clone, Serialize, PartialEq, Default)]
pub struct FaultReport {
    /// Faults applied by kind and link ("drop controller/command controller→plant").
    pub injected: BTreeMap<String, u64>,
    pub nodes: BTreeMap<String, NodeFaults>,
    pub windows: Vec<WindowReport>,
}

/// The cross-track error of a step as the plant published it: its measured position against
/// the path at the controller's s ([`crate::metrics::y_bf`]); the faults between the nodes
/// do not change it, unlike the y_b/f the controller computed from what it received.
pub fn true_y_bf(path: &Path, r: &StepRecord) -> f64 {
    crate::metrics::y_bf(path, r.guidance.s, (r.measurement.x, r.measurement.y))
}

/// Where a `fault` event that names no fault of the scenario is counted (a recording of
/// another scenario's run, or a foreign publisher's event).
pub const UNATTRIBUTED: &str = "(no fault of this scenario)";

/// Build the fault section; `None` for a run without faults and without fault events.
pub fn build(s: &Scenario, run: &RecordedRun, records: &[StepRecord]) -> Option<FaultReport> {
    let has_events = run
        .node_events
        .iter()
        .any(|e| matches!(e.body.kind, EventKind::Fault | EventKind::Degraded));
    if s.faults.is_empty() && !has_events {
        return None;
    }
    let path = Path::new(&s.path).ok()?;
    let mut rep = FaultReport::default();
    let mut degraded_at: BTreeMap<String, u64> = BTreeMap::new();
    let h = s.h;
    for e in &run.node_events {
        let name = e.body.node.name().to_string();
        let node = rep.nodes.entry(name.clone()).or_default();
        match e.body.kind {
            EventKind::Fault => {
                node.fault_events += 1;
                // By the fault it names: "drop (controller/command *→plant)".
                let what = e
                    .body
                    .fault
                    .as_ref()
                    .and_then(|n| s.faults.faults.get(n.index as usize))
                    .map_or_else(|| UNATTRIBUTED.to_string(), |f| f.label());
                *rep.injected.entry(what).or_insert(0) += 1;
            }
            EventKind::Degraded => {
                *node.detected.entry("degraded".into()).or_insert(0) += 1;
                degraded_at.entry(name).or_insert(e.step);
            }
            EventKind::Recovered => {
                if let Some(k) = degraded_at.remove(&name) {
                    node.degraded_s += e.step.saturating_sub(k) as f64 * h;
                }
            }
            k @ (EventKind::DecodeError
            | EventKind::StaleMessage
            | EventKind::DeadlineMiss
            | EventKind::NodeLeft) => {
                *node.detected.entry(k.name().into()).or_insert(0) += 1;
            }
            _ => {}
        }
    }
    // Degraded to the end of the run.
    let last = records.last().map(|r| r.step).unwrap_or(0);
    for (node, k) in degraded_at {
        rep.nodes.entry(node).or_default().degraded_s += last.saturating_sub(k) as f64 * h;
    }
    for (node, done) in &run.dones {
        if done.faults > 0 || rep.nodes.contains_key(node) {
            let sender = run.done_senders.get(node);
            let tallied = run
                .node_events
                .iter()
                .filter(|e| {
                    e.body.kind == EventKind::Fault
                        && e.body.node.name() == node
                        && sender.is_none_or(|s| *s == e.sender)
                })
                .count() as u64;
            let n = rep.nodes.entry(node.clone()).or_default();
            n.applied_reported = Some(done.faults);
            n.tallied_events = Some(tallied);
        }
    }
    rep.windows = windows(s, run, &path, records);
    Some(rep)
}

/// Per fault window: what it applied (its events, by the fault's index), the worst true
/// |y_b/f| during and after it, and how long after its end the vessel was back on the path.
fn windows(
    s: &Scenario,
    run: &RecordedRun,
    path: &Path,
    records: &[StepRecord],
) -> Vec<WindowReport> {
    let mut out = Vec::with_capacity(s.faults.faults.len());
    let y: Vec<(f64, f64)> = records
        .iter()
        .map(|r| (r.t, true_y_bf(path, r).abs()))
        .collect();
    let mut starts: Vec<f64> = s.faults.faults.iter().map(|f| f.start).collect();
    starts.sort_by(f64::total_cmp);
    for f in &s.faults.faults {
        let applied = run
            .node_events
            .iter()
            .filter(|e| e.body.kind == EventKind::Fault)
            .filter(|e| {
                e.body
                    .fault
                    .as_ref()
                    .is_some_and(|n| n.index as usize == f.index)
            })
            .count() as u64;
        let max_in = |a: f64, b: f64| {
            y.iter()
                .filter(|(t, _)| *t >= a && *t < b)
                .map(|(_, v)| *v)
                .fold(0.0, f64::max)
        };
        let horizon = starts
            .iter()
            .copied()
            .find(|&t| t > f.end)
            .unwrap_or(f64::INFINITY);
        // The last step after the window (before the next window) with |y| ≥ 1 m.
        let after: Vec<&(f64, f64)> = y
            .iter()
            .filter(|(t, _)| *t >= f.end && *t < horizon)
            .collect();
        let recovery_s = match after.iter().rposition(|(_, v)| *v >= ON_PATH_M) {
            None => after.first().map(|_| 0.0),
            Some(i) if i + 1 < after.len() => Some(after[i + 1].0 - f.end),
            Some(_) => None,
        };
        out.push(WindowReport {
            kind: f.kind.name().to_string(),
            link: f.link_name(),
            start_s: f.start,
            end_s: f.end,
            applied,
            worst_during_m: max_in(f.start, f.end),
            worst_after_m: max_in(f.end, f64::INFINITY),
            recovery_s,
        });
    }
    out
}

/// The fault section of the human-readable report, appended to `out`.
pub fn render(r: &FaultReport, out: &mut String) {
    let _ = writeln!(out, "  faults injected (by kind and link):");
    if r.injected.is_empty() {
        let _ = writeln!(out, "    none");
    }
    for (what, n) in &r.injected {
        let _ = writeln!(out, "    {what:<56} {n:>7}");
    }
    let _ = writeln!(
        out,
        "  per node (fault events / applied by its layer; detected; time degraded):"
    );
    for (node, n) in &r.nodes {
        let detected: Vec<String> = n.detected.iter().map(|(k, v)| format!("{k} {v}")).collect();
        let _ = writeln!(
            out,
            "    {node:<10} {} / {}; {}; degraded {:.2} s",
            n.fault_events,
            n.applied_reported
                .map_or_else(|| "?".into(), |v| v.to_string()),
            if detected.is_empty() {
                "nothing".into()
            } else {
                detected.join(", ")
            },
            n.degraded_s
        );
    }
    let _ = writeln!(out, "  fault windows (true |y_b/f|: worst during / worst after; recovery to < 1 m after the end):");
    for w in &r.windows {
        let _ = writeln!(
            out,
            "    {} {} [{:.2}, {:.2}) s: {} applied; worst {:.3} m / {:.3} m; recovery {}",
            w.kind,
            w.link,
            w.start_s,
            w.end_s,
            w.applied,
            w.worst_during_m,
            w.worst_after_m,
            w.recovery_s
                .map_or_else(|| "never".into(), |t| format!("{t:.2} s"))
        );
    }
}

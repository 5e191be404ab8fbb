//! A step's timeline from a recording: the spans between the publish times of one step's
//! messages (`Envelope::wall_ns`), per step, summarised as p50, p99 and max.
//!
//! In lockstep a step is: the plant publishes measurement k; the controller, holding it and
//! estimate k, publishes command k; the plant applies it and publishes measurement k + 1.
//! Meanwhile the observer answers measurement k with estimate k + 1, for the next step: it is
//! off the critical path unless it is slower than the controller and the plant together. So
//! each span is one link plus the receiver's work:
//!
//! | span | what it holds |
//! |---|---|
//! | measurement k → estimate k + 1 | plant → observer, the observer's step |
//! | estimate k → command k | observer → controller, the controller's step, and its wait for measurement k when that came later (then this span holds the critical path's) |
//! | measurement k → command k | plant → controller, the controller's step, and its wait for estimate k when that came later |
//! | command k → measurement k + 1 | controller → plant, the plant's step (in real time, its wait for the next tick) |
//! | measurement k → measurement k + 1 | the whole step |
//!
//! The times are each sender's own clock: on one host they compare directly; across hosts each
//! span also holds the offset between the two hosts' clocks.

use crate::record::newest_by_step_env;
use protocol::Envelope;
use recorder::RecordedRun;
use serde::Serialize;
use std::collections::BTreeMap;

/// One span of the step, over the steps that have both ends.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Span {
    /// `plant/measurement k → observer/estimate k`.
    pub span: String,
    pub steps: u64,
    /// Microseconds (negative only across hosts whose clocks differ).
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
}

/// The publish time of each step's newest message (a restarted process's over its
/// predecessor's), ns.
fn times<T>(items: &[Envelope<T>]) -> BTreeMap<u64, u64> {
    newest_by_step_env(items)
        .into_iter()
        .map(|(k, e)| (k, e.wall_ns))
        .collect()
}

/// The p-quantile of sorted values by nearest rank.
fn quantile(sorted: &[f64], p: f64) -> f64 {
    let rank = (p * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// `b − a` in µs, from whole nanoseconds (ns since the epoch, ~1.8e18, as f64 would keep
/// only 256 ns).
pub(crate) fn us(a: u64, b: u64) -> f64 {
    (i128::from(b) - i128::from(a)) as f64 / 1000.0
}

/// p50, p99 and max of samples in µs, named `name`; `None` without samples.
pub(crate) fn summarise(name: &str, mut us: Vec<f64>) -> Option<Span> {
    if us.is_empty() {
        return None;
    }
    us.sort_by(f64::total_cmp);
    Some(Span {
        span: name.to_string(),
        steps: us.len() as u64,
        p50_us: quantile(&us, 0.5),
        p99_us: quantile(&us, 0.99),
        max_us: quantile(&us, 1.0),
    })
}

fn span(name: &str, from: &BTreeMap<u64, u64>, to: &BTreeMap<u64, u64>, next: u64) -> Option<Span> {
    let spans: Vec<f64> = from
        .iter()
        .filter_map(|(&k, &a)| {
            let b = *to.get(&k.checked_add(next)?)?;
            Some(us(a, b))
        })
        .collect();
    summarise(name, spans)
}

/// The spans of the step that the recording has both ends of.
pub fn spans(run: &RecordedRun) -> Vec<Span> {
    let m = times(&run.measurements);
    let e = times(&run.estimates);
    let c = times(&run.commands);
    [
        span("plant/measurement k → observer/estimate k+1", &m, &e, 1),
        span("observer/estimate k → controller/command k", &e, &c, 0),
        span("plant/measurement k → controller/command k", &m, &c, 0),
        span("controller/command k → plant/measurement k+1", &c, &m, 1),
        span("plant/measurement k → plant/measurement k+1", &m, &m, 1),
    ]
    .into_iter()
    .flatten()
    .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env<T: Default>(step: u64, wall_ns: u64) -> Envelope<T> {
        Envelope {
            wire_version: protocol::WIRE_VERSION,
            run_id: "r".into(),
            seq: step,
            step,
            t: 0.0,
            wall_ns,
            sender: 1,
            body: T::default(),
        }
    }

    fn envs<T: Default>(v: &[u64]) -> Vec<Envelope<T>> {
        v.iter()
            .enumerate()
            .map(|(k, &t)| env(k as u64, t))
            .collect()
    }

    /// Spans computed by hand for three steps: measurements at 1 000, 2 000 and 3 100 µs;
    /// estimate 0 at 100 µs, estimate k + 1 100 µs after measurement k; commands 300, 350 and
    /// 400 µs after their measurement.
    #[test]
    fn the_spans_are_the_publish_time_differences_of_a_step() {
        let us = |v: &[u64]| v.iter().map(|t| t * 1000).collect::<Vec<u64>>();
        let (ms, es, cs) = (
            us(&[1000, 2000, 3100]),
            us(&[100, 1100, 2100]),
            us(&[1300, 2350, 3500]),
        );
        let run = RecordedRun {
            measurements: envs(&ms),
            estimates: envs(&es),
            commands: envs(&cs),
            ..RecordedRun::default()
        };
        let s = spans(&run);
        let by = |name: &str| s.iter().find(|x| x.span.starts_with(name)).unwrap().clone();
        let me = by("plant/measurement k → observer");
        assert_eq!((me.steps, me.p50_us, me.max_us), (2, 100.0, 100.0));
        let mc = by("plant/measurement k → controller");
        assert_eq!((mc.p50_us, mc.p99_us, mc.max_us), (350.0, 400.0, 400.0));
        // 1 300 − 100, 2 350 − 1 100, 3 500 − 2 100.
        let ec = by("observer/estimate k");
        assert_eq!((ec.steps, ec.p50_us, ec.max_us), (3, 1250.0, 1400.0));
        // command 0 at 1 300 → measurement 1 at 2 000; command 1 at 2 350 → 3 100.
        let cm = by("controller/command k");
        assert_eq!((cm.steps, cm.p50_us, cm.max_us), (2, 700.0, 750.0));
        let step = by("plant/measurement k → plant");
        assert_eq!((step.steps, step.p50_us, step.max_us), (2, 1000.0, 1100.0));
    }
}

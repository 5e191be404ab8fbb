//! The trace sink: what the launcher (node `trace`) keeps of a run's traffic — per-step rows,
//! event counts, the end of run and every node's `Done` — and whether it holds all that was
//! due. Pure: it takes decoded messages, it does no I/O.

use crate::record::StepRecord;
use protocol::{Command, Data, EndOfRun, Estimate, EventKind, Guidance, Measurement, Node, Topic};
use std::collections::{BTreeMap, BTreeSet};
use std::time::Instant;

/// Per-step buffers of the trace sink, sized for the scenario's steps: a message for a step
/// outside them (a corrupt or foreign envelope) is ignored, never indexed.
pub struct TraceSink {
    measurements: Vec<Option<(f64, Measurement)>>,
    /// The observer's and the controller's outputs, each with the numbering of the process
    /// that sent it ([`put_newest`]).
    estimates: Vec<Option<(u64, Estimate)>>,
    guidance: Vec<Option<(u64, Guidance)>>,
    commands: Vec<Option<(u64, Command)>>,
    /// The plant's true position per step (x, y), m.
    truth: Vec<Option<(f64, f64)>>,
    pub plant_saturated_steps: u64,
    /// The true current of the newest truth seen (a varying current's end value).
    pub final_current: Option<(f64, f64)>,
    pub events: BTreeMap<EventKind, u64>,
    /// A failing node's last words: a `degraded` event whose detail starts with its own name
    /// (`recorder: disk full writing …`), published just before it exits.
    pub last_words: BTreeMap<Node, String>,
    /// The newest measurement's step.
    pub last_measurement: Option<u64>,
    pub end: Option<EndOfRun>,
    /// Nodes whose `Done` arrived.
    pub done_from: BTreeSet<Node>,
    /// Topics the sink subscribed to: only their tallies are due to it.
    subscribed: Vec<Topic>,
    /// Per key suffix (`plant/measurement`, `events/plant`, …): one past the highest sequence
    /// number received. zenoh delivers a link in order, so the last message in means the
    /// ones before it are in too (or were lost before this sink was known, which must not
    /// block it).
    received: BTreeMap<String, u64>,
    /// Messages published per key suffix, from the nodes' `Done`.
    due: BTreeMap<String, u64>,
    /// Per node, the numbering of its newest process and, per key suffix, one past the
    /// highest sequence number of it received (what the recorder must hold before a planned
    /// kill of that process: [`TraceSink::published_by`]).
    newest: BTreeMap<Node, (u64, BTreeMap<String, u64>)>,
    pub first_measurement_at: Option<Instant>,
    pub end_received_at: Option<Instant>,
    /// Nodes the scenario kills or restarts: while one is down its columns hold what it
    /// published last before (`[[faults]] kind = "kill"` / `"restart"`).
    pub outages: Vec<scenario::Outage>,
}

fn put<T>(slots: &mut [Option<T>], step: u64, value: T) {
    if let Some(slot) = usize::try_from(step).ok().and_then(|i| slots.get_mut(i)) {
        *slot = Some(value);
    }
}

/// Like [`put`], a node's output of `sender`'s process, unless a newer process's is there: a
/// restarted node's first output and its killed predecessor's last can share a step, and
/// which arrives last depends on when the kill landed (as in
/// [`analysis::record::newest_by_step`]).
fn put_newest<T>(slots: &mut [Option<(u64, T)>], step: u64, sender: u64, value: T) {
    if let Some(slot) = usize::try_from(step).ok().and_then(|i| slots.get_mut(i)) {
        if slot.as_ref().is_none_or(|(had, _)| *had <= sender) {
            *slot = Some((sender, value));
        }
    }
}

impl TraceSink {
    /// A sink for steps 0 … rows − 1 that subscribed to `subscribed`.
    pub fn new(rows: usize, subscribed: &[Topic]) -> TraceSink {
        TraceSink {
            measurements: vec![None; rows],
            estimates: vec![None; rows],
            guidance: vec![None; rows],
            commands: vec![None; rows],
            truth: vec![None; rows],
            plant_saturated_steps: 0,
            final_current: None,
            events: BTreeMap::new(),
            last_words: BTreeMap::new(),
            last_measurement: None,
            end: None,
            done_from: BTreeSet::new(),
            subscribed: subscribed.to_vec(),
            received: BTreeMap::new(),
            due: BTreeMap::new(),
            newest: BTreeMap::new(),
            first_measurement_at: None,
            end_received_at: None,
            outages: Vec::new(),
        }
    }

    /// Keep what a message says.
    pub fn take(&mut self, from: Node, data: Data) {
        let topic = data.topic();
        let suffix = topic.key_suffix(from);
        let next = data.header().1.saturating_add(1);
        let sender = data.sender();
        let of = self
            .newest
            .entry(from)
            .or_insert_with(|| (sender, BTreeMap::new()));
        // A killed predecessor's late message is not the newest process's.
        if sender > of.0 {
            *of = (sender, BTreeMap::new());
        }
        if sender == of.0 {
            match of.1.get_mut(&suffix) {
                Some(n) => *n = (*n).max(next),
                None => {
                    of.1.insert(suffix.clone(), next);
                }
            }
        }
        let seen = self.received.entry(suffix).or_insert(0);
        *seen = (*seen).max(next);
        match data {
            Data::Measurement(e) => {
                self.last_measurement = Some(e.step);
                self.first_measurement_at.get_or_insert_with(Instant::now);
                put(&mut self.measurements, e.step, (e.t, e.body));
            }
            Data::Truth(e) => {
                put(&mut self.truth, e.step, (e.body.x, e.body.y));
                self.final_current = Some((e.body.current_x, e.body.current_y));
                if e.body.thrust_saturated || e.body.rudder_saturated {
                    self.plant_saturated_steps += 1;
                }
            }
            Data::Estimate(e) => put_newest(&mut self.estimates, e.step, e.sender, e.body),
            Data::Guidance(e) => put_newest(&mut self.guidance, e.step, e.sender, e.body),
            Data::Command(e) => put_newest(&mut self.commands, e.step, e.sender, e.body),
            Data::End(e) => {
                self.end = Some(e.body);
                self.end_received_at = Some(Instant::now());
            }
            Data::Event(e) => {
                *self.events.entry(e.body.kind).or_insert(0) += 1;
                if e.body.kind == EventKind::Degraded
                    && e.body.detail.starts_with(&format!("{from}: "))
                {
                    self.last_words.insert(from, e.body.detail);
                }
            }
            Data::Done(e) => {
                self.done_from.insert(from);
                for kc in e.body.published {
                    self.due.insert(kc.key, kc.messages);
                }
            }
            Data::Stop(_) | Data::Checkpoint(_) => {}
        }
    }

    /// The last message the nodes' tallies say was published on each subscribed key has
    /// arrived (by sequence number).
    pub fn has_all_due(&self) -> bool {
        self.due.iter().all(|(key, n)| {
            let subscribed =
                Topic::parse_suffix(key).is_some_and(|(t, _)| self.subscribed.contains(&t));
            !subscribed || self.received.get(key).copied().unwrap_or(0) >= *n
        })
    }

    /// The sink holds `node`'s outputs of step `k` (the observer's estimate; the controller's
    /// guidance and command), or does not subscribe to them (the trace is then taken from the
    /// recording); the other nodes have no columns in the trace.
    pub fn has_outputs(&self, node: Node, k: u64) -> bool {
        fn at<T>(v: &[Option<T>], k: u64) -> bool {
            usize::try_from(k).is_ok_and(|k| v.get(k).is_some_and(Option::is_some))
        }
        let has = |topic: Topic, held: bool| !self.subscribed.contains(&topic) || held;
        match node {
            Node::Observer => has(Topic::Estimate, at(&self.estimates, k)),
            Node::Controller => {
                has(Topic::Guidance, at(&self.guidance, k))
                    && has(Topic::Command, at(&self.commands, k))
            }
            _ => true,
        }
    }

    /// What this sink received of `node`'s newest process: its numbering and, per key, as
    /// many messages as one past the highest sequence number in (`None`: nothing of it).
    pub fn published_by(&self, node: Node) -> Option<(u64, Vec<protocol::KeyCount>)> {
        self.newest.get(&node).map(|(sender, keys)| {
            let counts = keys
                .iter()
                .map(|(key, &messages)| protocol::KeyCount {
                    key: key.clone(),
                    messages,
                })
                .collect();
            (*sender, counts)
        })
    }

    /// All rows of steps 0 … steps − 1 are complete (steps past the buffers are not).
    pub fn complete(&self, steps: u64) -> bool {
        usize::try_from(steps).is_ok_and(|n| {
            n <= self.measurements.len()
                && (0..n).all(|k| {
                    self.measurements[k].is_some()
                        && self.estimates[k].is_some()
                        && self.guidance[k].is_some()
                        && self.commands[k].is_some()
                })
        })
    }

    /// The complete rows, in step order (see [`crate::record::assemble`]).
    /// The plant's true positions by step, m.
    pub fn truth_positions(&self) -> BTreeMap<u64, (f64, f64)> {
        self.truth
            .iter()
            .enumerate()
            .filter_map(|(k, v)| Some((k as u64, (*v)?)))
            .collect()
    }

    pub fn records(&self) -> Vec<StepRecord> {
        fn by_step<T: Copy>(slots: &[Option<T>]) -> BTreeMap<u64, T> {
            slots
                .iter()
                .enumerate()
                .filter_map(|(k, v)| Some((k as u64, (*v)?)))
                .collect()
        }
        fn bodies<T: Copy>(slots: &[Option<(u64, T)>]) -> BTreeMap<u64, T> {
            by_step(slots)
                .into_iter()
                .map(|(k, (_, v))| (k, v))
                .collect()
        }
        crate::record::assemble(
            &by_step(&self.measurements),
            &bodies(&self.estimates),
            &bodies(&self.guidance),
            &bodies(&self.commands),
            &self.outages,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{EndReason, Envelope, WIRE_VERSION};

    fn env<T>(step: u64, body: T) -> Envelope<T> {
        Envelope {
            wire_version: WIRE_VERSION,
            run_id: "r".into(),
            seq: step,
            step,
            t: step as f64 * 0.05,
            wall_ns: 0,
            sender: 1,
            body,
        }
    }

    #[test]
    fn a_foreign_end_of_run_cannot_make_the_sink_index_out_of_its_buffers() {
        let mut sink = TraceSink::new(3, Topic::ALL);
        for k in [0, 1, 2, u64::MAX] {
            sink.take(
                Node::Plant,
                Data::Measurement(env(k, Measurement::default())),
            );
            sink.take(Node::Observer, Data::Estimate(env(k, Estimate::default())));
            sink.take(
                Node::Controller,
                Data::Guidance(env(k, Guidance::default())),
            );
            sink.take(Node::Controller, Data::Command(env(k, Command::default())));
        }
        let end = EndOfRun {
            steps: u64::MAX,
            deadline_misses: 0,
            recorder_wait_ms: 0,
            reason: EndReason::Completed,
        };
        sink.take(Node::Plant, Data::End(env(9, end)));
        assert!(!sink.complete(u64::MAX));
        assert!(!sink.complete(4));
        assert!(sink.complete(3));
        assert_eq!(sink.records().len(), 3);
    }

    #[test]
    fn what_is_due_comes_from_the_tallies_of_subscribed_keys() {
        use protocol::{Done, KeyCount};
        let mut sink = TraceSink::new(5, &[Topic::Command, Topic::Done]);
        let tally = |key: &str, messages| KeyCount {
            key: key.into(),
            messages,
        };
        sink.take(
            Node::Controller,
            Data::Done(env(
                3,
                Done {
                    published: vec![
                        tally("controller/command", 2),
                        tally("controller/guidance", 2),
                    ],
                    faults: 0,
                },
            )),
        );
        assert!(!sink.has_all_due(), "no command yet");
        sink.take(Node::Controller, Data::Command(env(0, Command::default())));
        assert!(!sink.has_all_due(), "one of two");
        // A copy of the first is not the second.
        sink.take(Node::Controller, Data::Command(env(0, Command::default())));
        assert!(!sink.has_all_due(), "a duplicate is not the last");
        sink.take(Node::Controller, Data::Command(env(1, Command::default())));
        // Guidance is not subscribed: not due to this sink.
        assert!(sink.has_all_due());
    }

    /// A restarted observer's first estimate and its killed predecessor's last share a step:
    /// the newer process's is kept whichever arrives last, and a late message of the old one
    /// does not make it the newest process again.
    #[test]
    fn of_two_processes_outputs_for_one_step_the_newer_one_is_kept() {
        let mut sink = TraceSink::new(3, Topic::ALL);
        let from = |sender, step, x_hat| {
            Data::Estimate(Envelope {
                sender,
                ..env(
                    step,
                    Estimate {
                        x_hat,
                        ..Estimate::default()
                    },
                )
            })
        };
        sink.take(Node::Observer, from(1, 0, 1.0));
        sink.take(Node::Observer, from(7, 1, 7.0));
        sink.take(Node::Observer, from(1, 1, 1.0));
        sink.take(Node::Observer, from(7, 2, 7.5));
        sink.take(Node::Observer, from(1, 2, 1.5));
        for k in 0..3 {
            sink.take(
                Node::Plant,
                Data::Measurement(env(k, Measurement::default())),
            );
            sink.take(
                Node::Controller,
                Data::Guidance(env(k, Guidance::default())),
            );
            sink.take(Node::Controller, Data::Command(env(k, Command::default())));
        }
        let x: Vec<f64> = sink.records().iter().map(|r| r.estimate.x_hat).collect();
        assert_eq!(x, vec![1.0, 7.0, 7.5]);
        assert_eq!(sink.published_by(Node::Observer).unwrap().0, 7);
    }

    /// What the sink saw of a node's newest process: its numbering and one past the highest
    /// sequence number per key; a new process (another numbering) starts the count again.
    #[test]
    fn published_by_counts_the_newest_process_of_a_node() {
        let mut sink = TraceSink::new(10, &[Topic::Estimate]);
        assert_eq!(sink.published_by(Node::Observer), None);
        for seq in [0u64, 1, 3, 2] {
            let e = Envelope {
                seq,
                ..env(seq, protocol::Estimate::default())
            };
            sink.take(Node::Observer, Data::Estimate(e));
        }
        let count = |sink: &TraceSink| {
            sink.published_by(Node::Observer).map(|(n, c)| {
                (
                    n,
                    c.into_iter()
                        .map(|k| (k.key, k.messages))
                        .collect::<Vec<_>>(),
                )
            })
        };
        assert_eq!(
            count(&sink),
            Some((1, vec![("observer/estimate".to_string(), 4)]))
        );
        let restarted = Envelope {
            seq: 0,
            sender: 2,
            ..env(7, protocol::Estimate::default())
        };
        sink.take(Node::Observer, Data::Estimate(restarted));
        assert_eq!(
            count(&sink),
            Some((2, vec![("observer/estimate".to_string(), 1)]))
        );
    }
}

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
    /// Per (topic, node, sender numbering) of the loop's data ([`REPAIRED`]): the sequence
    /// numbers that arrived. Publishers drop a copy towards a sink whose queue stayed full
    /// (`CongestionControl::Drop`), so a hole is possible where a later message arrived.
    arrived: BTreeMap<(Topic, Node, u64), Arrived>,
    /// Holes asked for and not given back: not asked for again.
    given_up: BTreeSet<(Topic, Node, u64, u64)>,
    /// Sequence numbers fetched from a publication cache: their late live copy is not taken
    /// again (a truth would be counted twice).
    recovered_seqs: BTreeSet<(Topic, Node, u64, u64)>,
    /// Messages fetched from the publishers' caches ([`TraceSink::take_recovered`]).
    pub recovered: u64,
}

/// The topics whose holes the sink repairs from the publishers' caches: those its rows and
/// counts are made of.
pub const REPAIRED: &[Topic] = &[
    Topic::Measurement,
    Topic::Truth,
    Topic::Estimate,
    Topic::Guidance,
    Topic::Command,
];

/// The sequence numbers of one sender on one key that arrived, from the first one this sink
/// saw (what was published before it subscribed is not its hole).
#[derive(Debug)]
struct Arrived {
    /// Every number from the first seen up to (not including) it arrived.
    contiguous: u64,
    /// Numbers above `contiguous` that arrived.
    ahead: BTreeSet<u64>,
}

impl Arrived {
    fn new(first: u64) -> Arrived {
        Arrived {
            contiguous: first.saturating_add(1),
            ahead: BTreeSet::new(),
        }
    }

    fn insert(&mut self, seq: u64) {
        if seq == self.contiguous {
            self.contiguous += 1;
            while self.ahead.remove(&self.contiguous) {
                self.contiguous += 1;
            }
        } else if seq > self.contiguous {
            self.ahead.insert(seq);
        }
    }

    /// Of the numbers below `n`, how many have not arrived and are not in `lost` (in flight,
    /// queued, or in a hole being repaired); none before the first seen. Counted over what
    /// arrived and what was given up, so a huge `n` (a foreign request) costs nothing.
    fn pending_below(&self, n: u64, lost: impl Iterator<Item = u64>) -> u64 {
        if n <= self.contiguous {
            return 0;
        }
        let arrived = self.ahead.range(self.contiguous..n).count() as u64;
        let given_up = lost
            .filter(|s| (self.contiguous..n).contains(s) && !self.ahead.contains(s))
            .count() as u64;
        (n - self.contiguous)
            .saturating_sub(arrived)
            .saturating_sub(given_up)
    }

    /// The holes below the highest number that arrived, ascending.
    fn holes(&self) -> impl Iterator<Item = u64> + '_ {
        let top = self.ahead.last().copied().unwrap_or(self.contiguous);
        (self.contiguous..top).filter(|s| !self.ahead.contains(s))
    }
}

/// Holes of one sender on one key ([`TraceSink::holes`]): what to ask its cache for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Hole {
    pub topic: Topic,
    pub node: Node,
    /// Whose numbering: only a cache of that numbering holds them.
    pub sender: u64,
    pub seqs: Vec<u64>,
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
            arrived: BTreeMap::new(),
            given_up: BTreeSet::new(),
            recovered_seqs: BTreeSet::new(),
            recovered: 0,
        }
    }

    /// The holes of every sender on the repaired topics ([`REPAIRED`]) not given up on, at most
    /// `limit` sequence numbers per key.
    pub fn holes(&self, limit: usize) -> Vec<Hole> {
        self.arrived
            .iter()
            .filter_map(|(&(topic, node, sender), a)| {
                let seqs: Vec<u64> = a
                    .holes()
                    .filter(|&s| !self.given_up.contains(&(topic, node, sender, s)))
                    .take(limit)
                    .collect();
                (!seqs.is_empty()).then_some(Hole {
                    topic,
                    node,
                    sender,
                    seqs,
                })
            })
            .collect()
    }

    /// How far this sink lags behind the sender of numbering `numbering` that published
    /// `counts` so far (per key suffix): of those on subscribed keys, the messages not in yet
    /// (in flight, queued, or lost and not repaired; what it gave up on is not coming), plus
    /// every hole it is still repairing in the other senders' messages. The lockstep plant's
    /// flow control ([`protocol::RecordedWant::Count`]) waits while it is large, so that what
    /// a stalled sink missed is still in the publishers' caches when it asks.
    pub fn lag(&self, numbering: u64, counts: &[protocol::KeyCount]) -> u64 {
        let mut lag: u64 = 0;
        let mut own = BTreeSet::new();
        for kc in counts {
            let Some((topic, node)) = Topic::parse_suffix(&kc.key) else {
                continue;
            };
            if !self.subscribed.contains(&topic) {
                continue;
            }
            if !REPAIRED.contains(&topic) {
                let got = self
                    .newest
                    .get(&node)
                    .filter(|(sender, _)| *sender == numbering)
                    .and_then(|(_, keys)| keys.get(&kc.key).copied())
                    .unwrap_or(0);
                lag = lag.saturating_add(kc.messages.saturating_sub(got));
                continue;
            }
            let of = (topic, node, numbering);
            own.insert(of);
            let lost = self
                .given_up
                .range((topic, node, numbering, 0)..=(topic, node, numbering, u64::MAX))
                .map(|&(_, _, _, s)| s);
            let pending = self
                .arrived
                .get(&of)
                .map_or(kc.messages, |a| a.pending_below(kc.messages, lost));
            lag = lag.saturating_add(pending);
        }
        let others: usize = self
            .holes(usize::MAX)
            .iter()
            .filter(|h| !own.contains(&(h.topic, h.node, h.sender)))
            .map(|h| h.seqs.len())
            .sum();
        lag.saturating_add(others as u64)
    }

    /// Every hole left (given up on or not), counted per key suffix (`observer/estimate`);
    /// keys without one are absent.
    pub fn holes_left(&self) -> BTreeMap<String, u64> {
        let mut left = BTreeMap::new();
        for (&(topic, node, _), a) in &self.arrived {
            let n = a.holes().count() as u64;
            if n > 0 {
                *left.entry(topic.key_suffix(node)).or_insert(0) += n;
            }
        }
        left
    }

    /// Keep a message fetched from `from`'s publication cache for a hole; `false` (nothing
    /// kept) if it fills none.
    pub fn take_recovered(&mut self, from: Node, data: Data) -> bool {
        let (topic, sender, seq) = (data.topic(), data.sender(), data.header().1);
        let hole = self
            .arrived
            .get(&(topic, from, sender))
            .is_some_and(|a| a.holes().any(|s| s == seq));
        if !hole {
            return false;
        }
        self.take(from, data);
        self.recovered_seqs.insert((topic, from, sender, seq));
        self.recovered += 1;
        true
    }

    /// The holes asked for in `hole` that its cache did not give back, and every hole of
    /// that sender's key older than the oldest message its cache still holds (`oldest`):
    /// lost for good.
    pub fn give_up(&mut self, hole: &Hole, oldest: Option<u64>) {
        let mut lost = hole.seqs.clone();
        if let Some(a) = self.arrived.get(&(hole.topic, hole.node, hole.sender)) {
            let oldest = oldest.unwrap_or(u64::MAX);
            lost.extend(a.holes().take_while(|&s| s < oldest));
        }
        for s in lost {
            self.given_up
                .insert((hole.topic, hole.node, hole.sender, s));
        }
    }

    /// Keep what a message says.
    pub fn take(&mut self, from: Node, data: Data) {
        let topic = data.topic();
        let suffix = topic.key_suffix(from);
        let seq = data.header().1;
        let next = seq.saturating_add(1);
        let sender = data.sender();
        if REPAIRED.contains(&topic) {
            // The late live copy of a message already fetched from the cache.
            if self.recovered_seqs.remove(&(topic, from, sender, seq)) {
                return;
            }
            match self.arrived.get_mut(&(topic, from, sender)) {
                Some(a) => a.insert(seq),
                None => {
                    self.arrived
                        .insert((topic, from, sender), Arrived::new(seq));
                }
            }
        }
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
            Data::Stop(_) | Data::Checkpoint(_) | Data::Receipts(_) => {}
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

    /// The flow-control answer, counted here by hand from what arrived: the asker's
    /// messages not in (from the first seen, not given up, on subscribed keys) plus the open
    /// holes of the others.
    #[test]
    fn the_lag_counts_the_askers_missing_messages_and_the_others_open_holes() {
        // `env` numbers a message by its step.
        let meas = |seq: u64| Data::Measurement(env(seq, Measurement::default()));
        let truth = |seq: u64| Data::Truth(env(seq, protocol::Truth::default()));
        let est = |seq: u64| Data::Estimate(env(seq, Estimate::default()));
        let event = |seq: u64| {
            Data::Event(env(
                seq,
                protocol::Event {
                    kind: EventKind::Recovered,
                    node: Node::Plant,
                    detail: String::new(),
                    fault: None,
                    about: None,
                },
            ))
        };
        let subscribed: Vec<Topic> = Topic::ALL
            .iter()
            .copied()
            .filter(|&t| t != Topic::Checkpoint)
            .collect();
        let mut sink = TraceSink::new(16, &subscribed);
        for seq in [0, 1, 2, 4, 7] {
            sink.take(Node::Plant, meas(seq));
        }
        for seq in 0..4 {
            sink.take(Node::Plant, truth(seq));
        }
        for seq in 0..3 {
            sink.take(Node::Plant, event(seq));
        }
        for seq in [0, 2, 5] {
            sink.take(Node::Observer, est(seq));
        }
        // The observer's hole 3 was asked for and not given back.
        let hole = Hole {
            topic: Topic::Estimate,
            node: Node::Observer,
            sender: 1,
            seqs: vec![3],
        };
        sink.give_up(&hole, Some(0));
        let counts = |list: &[(&str, u64)]| -> Vec<protocol::KeyCount> {
            list.iter()
                .map(|&(key, messages)| protocol::KeyCount {
                    key: key.to_string(),
                    messages,
                })
                .collect()
        };
        let plant = counts(&[
            ("plant/measurement", 10),
            ("plant/truth", 4),
            ("events/plant", 5),
            ("plant/end", 1),
            ("plant/checkpoint", 3),
        ]);
        // Measurements 3 5 6 8 9, no truth, events 3 4, the end, no checkpoint (not
        // subscribed); the observer's holes 1 and 4.
        assert_eq!(sink.lag(1, &plant), 5 + 2 + 1 + 2);
        // A sender of another numbering: nothing of it is in, and the holes of numbering 1
        // (3 5 6) are the others'.
        assert_eq!(sink.lag(2, &plant), 10 + 4 + 5 + 1 + 2 + 3);
        // A foreign request with a huge count is answered at once, and saturates.
        let huge = counts(&[("plant/measurement", u64::MAX), ("events/plant", u64::MAX)]);
        assert_eq!(sink.lag(1, &huge), u64::MAX);
        // Once the observer's holes are filled only the plant's own count.
        for seq in [1, 4] {
            assert!(sink.take_recovered(Node::Observer, est(seq)));
        }
        assert_eq!(sink.lag(1, &plant), 5 + 2 + 1);
        // The plant's measurement 5 given up on: not coming, not counted.
        let lost = Hole {
            topic: Topic::Measurement,
            node: Node::Plant,
            sender: 1,
            seqs: vec![5],
        };
        sink.give_up(&lost, Some(0));
        assert_eq!(sink.lag(1, &plant), 4 + 2 + 1);
        // Asked without counts: the asker's own open holes (measurements 3 and 6; 5 was given
        // up) count like any other's.
        assert_eq!(sink.lag(1, &[]), 2);
    }

    /// A copy dropped on the way to the sink is a hole below the newest number that arrived
    /// (not before the first one the sink saw); filled from a cache, its row is the sender's
    /// again, and the late live copy is not taken twice.
    #[test]
    fn a_hole_is_found_filled_from_the_cache_and_its_late_copy_ignored() {
        let est = |seq: u64, x_hat: f64| {
            Data::Estimate(Envelope {
                seq,
                ..env(
                    seq,
                    Estimate {
                        x_hat,
                        ..Estimate::default()
                    },
                )
            })
        };
        let truth = |seq: u64| {
            Data::Truth(Envelope {
                seq,
                ..env(
                    seq,
                    protocol::Truth {
                        thrust_saturated: true,
                        ..protocol::Truth::default()
                    },
                )
            })
        };
        let mut sink = TraceSink::new(8, Topic::ALL);
        for seq in [2, 3, 5, 7] {
            sink.take(Node::Observer, est(seq, seq as f64));
        }
        for seq in [0, 2] {
            sink.take(Node::Plant, truth(seq));
        }
        let holes = sink.holes(10);
        let of = |topic| {
            holes
                .iter()
                .find(|h| h.topic == topic)
                .map(|h| h.seqs.clone())
        };
        // Not 0 and 1: published before the first one this sink saw.
        assert_eq!(of(Topic::Estimate), Some(vec![4, 6]));
        assert_eq!(of(Topic::Truth), Some(vec![1]));
        assert_eq!(sink.holes(1).iter().map(|h| h.seqs.len()).sum::<usize>(), 2);
        assert!(sink.take_recovered(Node::Observer, est(4, 4.0)));
        assert!(
            !sink.take_recovered(Node::Observer, est(3, 30.0)),
            "not a hole"
        );
        assert!(
            !sink.take_recovered(Node::Controller, est(6, 6.0)),
            "another node's"
        );
        assert!(sink.take_recovered(Node::Plant, truth(1)));
        assert_eq!(sink.recovered, 2);
        assert_eq!(sink.plant_saturated_steps, 3);
        // The live copy of truth 1, late: not counted again.
        sink.take(Node::Plant, truth(1));
        assert_eq!(sink.plant_saturated_steps, 3);
        assert_eq!(sink.estimates[4].map(|(_, e)| e.x_hat), Some(4.0));
        assert_eq!(sink.estimates[3].map(|(_, e)| e.x_hat), Some(3.0));
        // 6 asked for and not given back: given up, still counted as left.
        let left = sink.holes(10);
        assert_eq!(left.len(), 1);
        sink.give_up(&left[0], Some(6));
        assert!(sink.holes(10).is_empty());
        assert_eq!(
            sink.holes_left().into_iter().collect::<Vec<_>>(),
            vec![("observer/estimate".to_string(), 1)]
        );
        // Holes older than the oldest message of the cache are given up with the ones asked.
        for seq in [9, 12, 14] {
            sink.take(Node::Observer, est(seq, seq as f64));
        }
        let asked = Hole {
            seqs: vec![13],
            ..sink.holes(10)[0].clone()
        };
        assert_eq!(sink.holes(10)[0].seqs, vec![8, 10, 11, 13]);
        sink.give_up(&asked, Some(11));
        assert_eq!(sink.holes(10)[0].seqs, vec![11]);
        sink.give_up(&asked, None);
        assert!(sink.holes(10).is_empty(), "no cache: every hole is lost");
    }
}

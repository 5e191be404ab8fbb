//! Per-link one-way times and the step's critical path, from the receipts in a recording.
//!
//! Every message carries its publish time on the sender's clock (`Envelope::wall_ns`); the
//! plant, the observer and the controller publish, in batches, when they received the loop's
//! messages (`protocol::Receipts`): when the transport handed a message over (*arrived*) and
//! when the node's loop took it from its inbox (*taken*). So, per link:
//!
//! - **one-way** = arrived − published: the wire and the transport, sender's to receiver's
//!   clock;
//! - **wake-up** = taken − arrived: the hand-over from the transport's thread to the node's
//!   loop, on the receiver's clock alone.
//!
//! A one-way time compares two clocks. On one host (the receipts name the receiver's host;
//! network namespaces share the host's clock) it is exact. Across hosts it also holds the
//! offset θ = receiver's clock − sender's clock. The plant and the controller have links both
//! ways, so their θ is estimated as NTP does, assuming the two directions take as long:
//! θ ≈ (p50 of plant → controller − p50 of controller → plant) / 2, and both one-ways are
//! given with it taken out. The observer's links go one way only (plant → observer →
//! controller): its clock's offset cannot be measured from the run, and its one-way times are
//! given as measured, with that said.
//!
//! The **critical path** of a lockstep step k splits the whole step, measurement k published
//! → measurement k + 1 published, into parts that add up to it exactly:
//!
//! | part | from → to |
//! |---|---|
//! | plant → controller | measurement k published → arrived at the controller |
//! | controller wake-up | → taken by its loop |
//! | controller waits for the estimate | → the later of measurement k and estimate k taken |
//! | controller step | → command k published |
//! | controller → plant | → command k arrived at the plant |
//! | plant wake-up | → taken by its loop |
//! | plant step | → measurement k + 1 published (in real time, with its wait for the tick) |

use crate::record::newest_by_step_env;
use crate::timeline::{summarise, us, Span};
use protocol::{Envelope, Node, Receipt, Topic};
use recorder::RecordedRun;
use serde::Serialize;
use std::collections::BTreeMap;

/// One link's times.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Link {
    /// `plant → controller (plant/measurement)`.
    pub link: String,
    pub from: Node,
    pub to: Node,
    pub topic: Topic,
    /// Arrived − published, µs (across hosts: with the offset, see [`Latency::clocks`]).
    pub one_way: Span,
    /// Taken − arrived, µs (the receiver's clock alone).
    pub wake_up: Span,
    /// Both ends on one host: the one-way time compares one clock.
    pub one_clock: bool,
}

/// What the receipts of a recording say.
#[derive(Debug, Clone, Serialize, PartialEq, Default)]
pub struct Latency {
    pub links: Vec<Link>,
    /// The parts of a lockstep step (their p50s add up to about the step's p50; per step
    /// they add up to it exactly).
    pub critical_path: Vec<Span>,
    /// Each receiving node's host.
    pub hosts: BTreeMap<Node, String>,
    /// How the clocks compare: `one host`, or the estimated offset and what it rests on.
    pub clocks: String,
    /// Controller's clock − plant's clock, µs, estimated from the two directions (hosts
    /// differ); the plant ↔ controller one-way times above have it taken out.
    pub offset_controller_plant_us: Option<f64>,
    /// Receipts of messages the recording holds no publish time for (not recorded, or not
    /// of the loop).
    pub unmatched: u64,
}

/// A link: (from, to, topic).
type LinkKey = (Node, Node, Topic);

/// Who published what when: (topic, sender numbering, seq) → publish time, ns.
fn published(run: &RecordedRun) -> BTreeMap<(Topic, u64, u64), u64> {
    fn add<T>(map: &mut BTreeMap<(Topic, u64, u64), u64>, topic: Topic, v: &[Envelope<T>]) {
        for e in v {
            map.insert((topic, e.sender, e.seq), e.wall_ns);
        }
    }
    let mut map = BTreeMap::new();
    add(&mut map, Topic::Measurement, &run.measurements);
    add(&mut map, Topic::Estimate, &run.estimates);
    add(&mut map, Topic::Command, &run.commands);
    map
}

/// The first receipt of each message at each receiver (a duplicated message is received
/// twice; its first copy is the one the node used), in step order.
fn first_receipts(run: &RecordedRun) -> Vec<(Node, Receipt)> {
    let mut first: BTreeMap<(Node, Topic, u64, u64), Receipt> = BTreeMap::new();
    for (node, env) in &run.receipts {
        for r in &env.body.entries {
            first
                .entry((*node, r.topic, r.sender, r.seq))
                .and_modify(|old| {
                    if r.arrived_ns < old.arrived_ns {
                        *old = *r;
                    }
                })
                .or_insert(*r);
        }
    }
    let mut v: Vec<(Node, Receipt)> = first.into_iter().map(|((n, ..), r)| (n, r)).collect();
    v.sort_by_key(|(n, r)| (r.step, *n, r.topic));
    v
}

/// Per step, the newest process's message ([`newest_by_step_env`]: a restarted process's
/// over its predecessor's): (sender, seq, publish time).
fn by_step<T>(v: &[Envelope<T>]) -> BTreeMap<u64, (u64, u64, u64)> {
    newest_by_step_env(v)
        .into_iter()
        .map(|(k, e)| (k, (e.sender, e.seq, e.wall_ns)))
        .collect()
}

/// The per-link one-way times and wake-ups, and the critical path, of a recording; `None`
/// if it holds no receipts (a recording of wire version 5 or older, or an in-process run).
pub fn latency(run: &RecordedRun) -> Option<Latency> {
    if run.receipts.is_empty() {
        return None;
    }
    let hosts: BTreeMap<Node, String> = run
        .receipts
        .iter()
        .map(|(n, e)| (*n, e.body.host.clone()))
        .collect();
    let pubs = published(run);
    let receipts = first_receipts(run);
    let mut unmatched = 0;
    // Per link: (one-way, wake-up) samples, µs.
    let mut samples: BTreeMap<LinkKey, (Vec<f64>, Vec<f64>)> = BTreeMap::new();
    for (to, r) in &receipts {
        let Some(&sent) = pubs.get(&(r.topic, r.sender, r.seq)) else {
            unmatched += 1;
            continue;
        };
        let s = samples.entry((r.from, *to, r.topic)).or_default();
        s.0.push(us(sent, r.arrived_ns));
        s.1.push(us(r.arrived_ns, r.taken_ns));
    }
    // A host named "" is unknown: neither one with another nor known to differ.
    let known = |n: Node| hosts.get(&n).filter(|h| !h.is_empty());
    let one_host = |a: Node, b: Node| matches!((known(a), known(b)), (Some(x), Some(y)) if x == y);
    let differ = |a: Node, b: Node| matches!((known(a), known(b)), (Some(x), Some(y)) if x != y);
    let p50 = |v: &[f64]| summarise("", v.to_vec()).map(|s| s.p50_us);
    let pc = samples.get(&(Node::Plant, Node::Controller, Topic::Measurement));
    let cp = samples.get(&(Node::Controller, Node::Plant, Topic::Command));
    let offset = match (pc, cp) {
        (Some(pc), Some(cp)) if differ(Node::Plant, Node::Controller) => {
            p50(&pc.0).zip(p50(&cp.0)).map(|(a, b)| (a - b) / 2.0)
        }
        _ => None,
    };
    let nodes: Vec<Node> = hosts.keys().copied().collect();
    let all_one = nodes.iter().all(|&a| nodes.iter().all(|&b| one_host(a, b)));
    let clocks = match offset {
        _ if all_one => "one host: every one-way time compares one clock".to_string(),
        Some(o) => format!(
            "hosts differ: controller's clock − plant's ≈ {o:.0} µs (from the two directions, taken as equally long), taken out of the plant ↔ controller times; the observer's links go one way, so where its host differs its times hold its clock's offset"
        ),
        None if nodes.iter().any(|&n| known(n).is_none()) => "a host name is unknown: one-way times from or to it may hold two clocks' offset".to_string(),
        None => "the plant and the controller share a host; the observer's differs, so its one-way times hold its clock's offset (its links go one way: not measurable from the run)".to_string(),
    };
    let links = samples
        .into_iter()
        .filter_map(|((from, to, topic), (mut one_way, wake))| {
            // The offset θ (controller − plant) is in plant → controller as +θ and in
            // controller → plant as −θ.
            let correction = match (offset, from, to) {
                (Some(o), Node::Plant, Node::Controller) => -o,
                (Some(o), Node::Controller, Node::Plant) => o,
                _ => 0.0,
            };
            for v in &mut one_way {
                *v += correction;
            }
            let name = format!("{from} → {to} ({})", topic.suffix());
            Some(Link {
                one_way: summarise(&name, one_way)?,
                wake_up: summarise(&name, wake)?,
                link: name,
                from,
                to,
                topic,
                one_clock: one_host(from, to),
            })
        })
        .collect();
    Some(Latency {
        links,
        critical_path: critical_path(run, offset.unwrap_or(0.0)),
        hosts,
        clocks,
        offset_controller_plant_us: offset,
        unmatched,
    })
}

/// The names of the parts of a step, in order (see the module's table).
pub const PARTS: [&str; 7] = [
    "plant → controller (plant/measurement k)",
    "controller wake-up",
    "controller waits for estimate k",
    "controller step (→ command k published)",
    "controller → plant (controller/command k)",
    "plant wake-up",
    "plant step (→ measurement k+1 published)",
];

/// The parts of each step that has all of them, µs ([`PARTS`] order; they add up to the
/// whole step, measurement k published → measurement k + 1 published). `offset`: the
/// controller's clock − the plant's, µs, taken out where a part crosses.
pub fn step_parts(run: &RecordedRun, offset: f64) -> BTreeMap<u64, [f64; 7]> {
    let receipts = first_receipts(run);
    // Per step: the newest copy of each (a restarted process's over its predecessor's).
    let mut at_controller: BTreeMap<(Topic, u64), &Receipt> = BTreeMap::new();
    let mut at_plant: BTreeMap<u64, &Receipt> = BTreeMap::new();
    for (node, r) in &receipts {
        match (node, r.topic) {
            (Node::Controller, Topic::Measurement | Topic::Estimate) => {
                at_controller.insert((r.topic, r.step), r);
            }
            (Node::Plant, Topic::Command) => {
                at_plant.insert(r.step, r);
            }
            _ => {}
        }
    }
    let measurements = by_step(&run.measurements);
    let commands = by_step(&run.commands);
    let mut out = BTreeMap::new();
    for (&k, &(m_sender, m_seq, m_pub)) in &measurements {
        // The receipt must be of this very measurement (not a predecessor's copy).
        let Some(rm) = at_controller
            .get(&(Topic::Measurement, k))
            .filter(|r| (r.sender, r.seq) == (m_sender, m_seq))
        else {
            continue;
        };
        let Some(re) = at_controller.get(&(Topic::Estimate, k)) else {
            continue;
        };
        let Some(&(c_sender, c_seq, c_pub)) = commands.get(&k) else {
            continue;
        };
        let Some(rc) = at_plant
            .get(&k)
            .filter(|r| (r.sender, r.seq) == (c_sender, c_seq))
        else {
            continue;
        };
        let Some(&(_, _, next_pub)) = measurements.get(&(k + 1)) else {
            continue;
        };
        let start = rm.taken_ns.max(re.taken_ns);
        out.insert(
            k,
            [
                us(m_pub, rm.arrived_ns) - offset,
                us(rm.arrived_ns, rm.taken_ns),
                us(rm.taken_ns, start),
                us(start, c_pub),
                us(c_pub, rc.arrived_ns) + offset,
                us(rc.arrived_ns, rc.taken_ns),
                us(rc.taken_ns, next_pub),
            ],
        );
    }
    out
}

/// The parts of the steps (see the module's table) and the whole step, summarised.
fn critical_path(run: &RecordedRun, offset: f64) -> Vec<Span> {
    let steps = step_parts(run, offset);
    let part = |i: usize| steps.values().map(|p| p[i]).collect::<Vec<f64>>();
    PARTS
        .iter()
        .enumerate()
        .filter_map(|(i, name)| summarise(name, part(i)))
        .chain(summarise(
            "whole step (measurement k → k+1)",
            steps.values().map(|p| p.iter().sum()).collect(),
        ))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{Receipts, WIRE_VERSION};

    fn env<T>(step: u64, seq: u64, wall_ns: u64, body: T) -> Envelope<T> {
        Envelope {
            wire_version: WIRE_VERSION,
            run_id: "r".into(),
            seq,
            step,
            t: step as f64 * 0.05,
            wall_ns,
            sender: 7,
            body,
        }
    }

    fn receipt(topic: Topic, from: Node, step: u64, arrived_ns: u64, taken_ns: u64) -> Receipt {
        Receipt {
            topic,
            from,
            sender: 7,
            seq: step,
            step,
            arrived_ns,
            taken_ns,
        }
    }

    /// Two lockstep steps by hand, in µs from t0: measurement k at 1000 k; the controller
    /// gets it 60 later (wake-up 10), the estimate taken at 1000 k + 90; command k published
    /// at 1000 k + 150, at the plant 50 later (wake-up 20); the observer gets measurement k
    /// 70 later (wake-up 5).
    fn two_steps(host_of_controller: &str) -> RecordedRun {
        let t0 = 1_700_000_000_000_000_000u64;
        let at = |us: u64| t0 + us * 1000;
        let mut run = RecordedRun::default();
        let mut ctl = Vec::new();
        let mut plant = Vec::new();
        let mut obs = Vec::new();
        for k in 0..3u64 {
            let base = 1000 * k;
            run.measurements
                .push(env(k, k, at(base), protocol::Measurement::default()));
            run.estimates
                .push(env(k, k, at(base + 80), protocol::Estimate::default()));
            run.commands
                .push(env(k, k, at(base + 150), protocol::Command::default()));
            ctl.push(receipt(
                Topic::Measurement,
                Node::Plant,
                k,
                at(base + 60),
                at(base + 70),
            ));
            ctl.push(receipt(
                Topic::Estimate,
                Node::Observer,
                k,
                at(base + 85),
                at(base + 90),
            ));
            plant.push(receipt(
                Topic::Command,
                Node::Controller,
                k,
                at(base + 200),
                at(base + 220),
            ));
            obs.push(receipt(
                Topic::Measurement,
                Node::Plant,
                k,
                at(base + 70),
                at(base + 75),
            ));
        }
        let batch = |host: &str, entries| {
            env(
                2,
                0,
                0,
                Receipts {
                    host: host.into(),
                    entries,
                },
            )
        };
        run.receipts = vec![
            (Node::Controller, batch(host_of_controller, ctl)),
            (Node::Plant, batch("a", plant)),
            (Node::Observer, batch("a", obs)),
        ];
        run
    }

    #[test]
    fn one_way_times_wake_ups_and_the_critical_path_by_hand() {
        let l = latency(&two_steps("a")).unwrap();
        let link = |from, to| {
            l.links
                .iter()
                .find(|x| x.from == from && x.to == to)
                .unwrap_or_else(|| panic!("{from} → {to} in {:?}", l.links))
        };
        let pc = link(Node::Plant, Node::Controller);
        assert_eq!(
            (pc.one_way.p50_us, pc.wake_up.p50_us, pc.one_way.steps),
            (60.0, 10.0, 3)
        );
        let cp = link(Node::Controller, Node::Plant);
        assert_eq!((cp.one_way.p50_us, cp.wake_up.p50_us), (50.0, 20.0));
        let po = link(Node::Plant, Node::Observer);
        assert_eq!((po.one_way.max_us, po.wake_up.max_us), (70.0, 5.0));
        let oc = link(Node::Observer, Node::Controller);
        assert_eq!(oc.one_way.p50_us, 5.0);
        assert!(pc.one_clock && l.offset_controller_plant_us.is_none());
        assert!(l.clocks.starts_with("one host"), "{}", l.clocks);
        // Steps 0 and 1 have a next measurement: 60 + 10 + 20 + 60 + 50 + 20 + 780 = 1000.
        let parts: Vec<f64> = l.critical_path.iter().map(|s| s.p50_us).collect();
        assert_eq!(
            parts,
            vec![60.0, 10.0, 20.0, 60.0, 50.0, 20.0, 780.0, 1000.0]
        );
        assert!(l.critical_path.iter().all(|s| s.steps == 2));
        assert_eq!(l.unmatched, 0);
    }

    /// The controller on another host whose clock is 300 µs ahead: plant → controller reads
    /// 360 µs and controller → plant −250 µs; the offset (360 − (−250)) / 2 = 305 µs is
    /// estimated as if both took as long (they take 60 and 50: the estimate is off by half
    /// their difference), and taken out.
    #[test]
    fn across_hosts_the_offset_is_estimated_from_both_directions() {
        let mut run = two_steps("b");
        let shift = |r: &mut Receipt| {
            r.arrived_ns += 300_000;
            r.taken_ns += 300_000;
        };
        for (n, e) in &mut run.receipts {
            if *n == Node::Controller {
                e.body.entries.iter_mut().for_each(shift);
            }
        }
        for c in &mut run.commands {
            c.wall_ns += 300_000;
        }
        let l = latency(&run).unwrap();
        assert_eq!(l.offset_controller_plant_us, Some(305.0));
        let pc = l
            .links
            .iter()
            .find(|x| x.to == Node::Controller && x.topic == Topic::Measurement)
            .unwrap();
        let cp = l.links.iter().find(|x| x.to == Node::Plant).unwrap();
        assert_eq!((pc.one_way.p50_us, cp.one_way.p50_us), (55.0, 55.0));
        assert!(!pc.one_clock && l.clocks.contains("305 µs"), "{}", l.clocks);
        // The whole step is on the plant's clock: still 1000 µs.
        assert_eq!(l.critical_path.last().map(|s| s.p50_us), Some(1000.0));
    }

    #[test]
    fn a_recording_without_receipts_has_no_latency() {
        assert!(latency(&RecordedRun::default()).is_none());
    }
}

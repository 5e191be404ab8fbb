//! The `/latency/<from>-<to>` channels: per message of the loop, its one-way time and the
//! receiver's wake-up, from the receipts the nodes publish (`protocol::Receipts`) and the
//! publish times of the messages they name, for Foxglove's plots. On the sender's and the
//! receiver's clocks: across hosts a one-way time holds the clocks' offset (`cosim report`
//! estimates it for the plant and the controller).

use protocol::{Node, Receipt, Topic};
use std::collections::{HashMap, VecDeque};

/// Publish times kept for receipts still to come: about 20 s of a lockstep run's three
/// topics (receipts come in batches of 256).
pub const SENT_KEPT: usize = 65_536;

/// The JSON schema of a `/latency/…` message.
pub const LATENCY_SCHEMA: &str = r#"{"type":"object","title":"cosim one-way time of a link","properties":{"t":{"type":"number","description":"t_k of the message's step, s"},"step":{"type":"integer"},"one_way_us":{"type":"number","description":"arrived at the receiver − published by the sender, µs (two clocks across hosts)"},"wake_up_us":{"type":"number","description":"taken by the receiver's loop − arrived, µs"}},"required":["t","step","one_way_us","wake_up_us"]}"#;

/// The loop's links whose receipts the nodes publish (what each subscribes to: the observer
/// and the controller the measurement, the controller the estimate, the plant the command).
/// Their channels exist from the start of a recording, like the mirrors: a channel declared
/// in mid-run can miss a live viewer's subscription (the `foxglove` server advertises a
/// channel before it knows it, and refuses a subscription that comes in between).
pub const LINKS: [(Node, Node); 4] = [
    (Node::Plant, Node::Observer),
    (Node::Plant, Node::Controller),
    (Node::Observer, Node::Controller),
    (Node::Controller, Node::Plant),
];

/// The Foxglove topic of a link.
pub fn latency_topic(from: Node, to: Node) -> String {
    format!("/latency/{from}-{to}")
}

/// Publish times of the loop's recent messages, by (topic, sender numbering, seq).
#[derive(Default)]
pub struct Sent {
    at: HashMap<(Topic, u64, u64), u64>,
    order: VecDeque<(Topic, u64, u64)>,
}

impl Sent {
    /// A message of the loop went out at `wall_ns` (the sender's clock).
    pub fn note(&mut self, topic: Topic, sender: u64, seq: u64, wall_ns: u64) {
        if !matches!(topic, Topic::Measurement | Topic::Estimate | Topic::Command) {
            return;
        }
        if self.at.insert((topic, sender, seq), wall_ns).is_none() {
            self.order.push_back((topic, sender, seq));
        }
        while self.order.len() > SENT_KEPT {
            if let Some(old) = self.order.pop_front() {
                self.at.remove(&old);
            }
        }
    }

    /// The JSON message of receipt `r` (one-way and wake-up, µs) at t = step·h, if the
    /// publish time of what it names is kept.
    pub fn message(&self, r: &Receipt, h: f64) -> Option<Vec<u8>> {
        let sent = *self.at.get(&(r.topic, r.sender, r.seq))?;
        let us = |a: u64, b: u64| (i128::from(b) - i128::from(a)) as f64 / 1000.0;
        let msg = serde_json::json!({
            "t": r.step as f64 * h,
            "step": r.step,
            "one_way_us": us(sent, r.arrived_ns),
            "wake_up_us": us(r.arrived_ns, r.taken_ns),
        });
        serde_json::to_vec(&msg).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_receipt_becomes_its_one_way_time_and_old_publish_times_go() {
        let mut sent = Sent::default();
        sent.note(Topic::Measurement, 1, 0, 1_000_000);
        sent.note(Topic::Truth, 1, 0, 1_000_000);
        let r = Receipt {
            topic: Topic::Measurement,
            from: Node::Plant,
            sender: 1,
            seq: 0,
            step: 4,
            arrived_ns: 1_060_000,
            taken_ns: 1_070_500,
        };
        let v: serde_json::Value =
            serde_json::from_slice(&sent.message(&r, 0.05).unwrap()).unwrap();
        assert_eq!(
            (
                v["one_way_us"].as_f64(),
                v["wake_up_us"].as_f64(),
                v["t"].as_f64()
            ),
            (Some(60.0), Some(10.5), Some(0.2))
        );
        assert_eq!(sent.at.len(), 1, "truths are not kept");
        for seq in 1..=SENT_KEPT as u64 {
            sent.note(Topic::Command, 2, seq, seq);
        }
        assert_eq!(sent.at.len(), SENT_KEPT);
        assert!(sent.message(&r, 0.05).is_none(), "the oldest went first");
        assert_eq!(
            latency_topic(Node::Plant, Node::Controller),
            "/latency/plant-controller"
        );
    }
}

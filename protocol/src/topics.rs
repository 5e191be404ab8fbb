//! The data topics of a run, the message type each one carries, and the one decode of
//! incoming bytes into [`Data`].
//!
//! The pairing topic ↔ body type is written once, in the `topics!` table below: it gives
//! [`Topic`], the [`Message`] impl of every body (its `TOPIC`), and [`Data::decode`]. A node
//! publishes with `publish<M: Message>`, so a `Truth` can only go out on the truth key; it
//! receives a [`Data`] and matches on it.

use crate::keys::{Node, RunId, ROOT};
use crate::messages::*;
use crate::wire::{decode_envelope, CodecError, Envelope};
use serde::{de::DeserializeOwned, Serialize};

/// A message body that travels on one topic.
pub trait Message:
    Serialize + DeserializeOwned + schemars::JsonSchema + Clone + std::fmt::Debug + Send + 'static
{
    /// The topic this body is published on.
    const TOPIC: Topic;
}

/// Something done with the body type of a topic, chosen at run time ([`Topic::visit_body`]):
/// e.g. a recorder generating the JSON schema of each topic's body.
pub trait BodyVisitor {
    type Output;
    fn visit<M: Message>(self, topic: Topic) -> Self::Output;
}

/// Something done with a decoded envelope whatever its body type ([`Data::visit`]): e.g. a
/// recorder writing it as JSON.
pub trait EnvelopeVisitor {
    type Output;
    fn visit<M: Message>(self, envelope: &Envelope<M>) -> Self::Output;
}

macro_rules! topics {
    ($( $(#[$doc:meta])* $variant:ident : $body:ty => $suffix:literal, $publisher:expr; )*) => {
        /// A data topic of a run (in JSON by its key suffix, `controller/command`).
        #[derive(
            Debug,
            Clone,
            Copy,
            PartialEq,
            Eq,
            Hash,
            PartialOrd,
            Ord,
            serde::Serialize,
            serde::Deserialize,
            schemars::JsonSchema,
        )]
        pub enum Topic {
            $( $(#[$doc])* #[serde(rename = $suffix)] $variant, )*
        }

        impl Topic {
            /// Every data topic.
            pub const ALL: &'static [Topic] = &[ $( Topic::$variant, )* ];

            /// Key expression suffix after `cosim/<run>/`; for a topic any node publishes on
            /// ([`Topic::publisher`] is `None`) the sender's name follows it (`events/plant`).
            pub fn suffix(self) -> &'static str {
                match self { $( Topic::$variant => $suffix, )* }
            }

            /// Call `v` with this topic's body type.
            pub fn visit_body<V: BodyVisitor>(self, v: V) -> V::Output {
                match self { $( Topic::$variant => v.visit::<$body>(self), )* }
            }

            /// The one node that publishes this topic, or `None` when every node publishes
            /// its own (under `<suffix>/<node>`).
            pub fn publisher(self) -> Option<Node> {
                match self { $( Topic::$variant => $publisher, )* }
            }
        }

        $( impl Message for $body { const TOPIC: Topic = Topic::$variant; } )*

        /// Something that arrived on a data topic, decoded.
        #[derive(Debug, Clone, PartialEq)]
        pub enum Data {
            $( $(#[$doc])* $variant(Envelope<$body>), )*
        }

        impl Data {
            /// Decode the bytes of a topic: the only place where a topic is paired with the
            /// type of its body on the receiving side.
            pub fn decode(topic: Topic, bytes: &[u8]) -> Result<Data, CodecError> {
                Ok(match topic {
                    $( Topic::$variant => Data::$variant(decode_envelope::<$body>(bytes)?), )*
                })
            }

            /// Call `v` with the envelope, whatever its body type.
            pub fn visit<V: EnvelopeVisitor>(&self, v: V) -> V::Output {
                match self { $( Data::$variant(e) => v.visit(e), )* }
            }

            /// The topic it arrived on.
            pub fn topic(&self) -> Topic {
                match self { $( Data::$variant(_) => Topic::$variant, )* }
            }

            /// Whose numbering its `seq` is (`Envelope::sender`).
            pub fn sender(&self) -> u64 {
                match self { $( Data::$variant(e) => e.sender, )* }
            }

            /// Envelope fields common to every topic: (run id, seq, step, t).
            pub fn header(&self) -> (&str, u64, u64, f64) {
                match self { $( Data::$variant(e) => (&e.run_id, e.seq, e.step, e.t), )* }
            }
        }
    };
}

topics! {
    /// `plant/measurement`: [`Measurement`], plant → observer, controller.
    Measurement: Measurement => "plant/measurement", Some(Node::Plant);
    /// `plant/truth`: [`Truth`], plant → analysis only.
    Truth: Truth => "plant/truth", Some(Node::Plant);
    /// `plant/end`: [`EndOfRun`], plant → everyone.
    End: EndOfRun => "plant/end", Some(Node::Plant);
    /// `observer/estimate`: [`Estimate`], observer → controller.
    Estimate: Estimate => "observer/estimate", Some(Node::Observer);
    /// `controller/command`: [`Command`], controller → plant.
    Command: Command => "controller/command", Some(Node::Controller);
    /// `controller/guidance`: [`Guidance`], controller → analysis.
    Guidance: Guidance => "controller/guidance", Some(Node::Controller);
    /// `launcher/stop`: [`StopRequest`], launcher (node `trace`) → everyone.
    Stop: StopRequest => "launcher/stop", Some(Node::Trace);
    /// `events/<node>`: [`Event`], any node → everyone.
    Event: Event => "events", None;
    /// `done/<node>`: [`Done`], a node's last message: what it published.
    Done: Done => "done", None;
    /// `plant/checkpoint`: [`Checkpoint`], plant → the launcher and the recorder.
    Checkpoint: Checkpoint => "plant/checkpoint", Some(Node::Plant);
    /// `receipts/<node>`: [`Receipts`], a node → the recorder: when it received the loop's
    /// messages (appended last: the fault layer's decisions hash a topic's position).
    Receipts: Receipts => "receipts", None;
}

impl Topic {
    /// The key a node publishes this topic on: `cosim/<run>/<suffix>` or, for a topic every
    /// node publishes on, `cosim/<run>/<suffix>/<node>`.
    pub fn key(self, run: &RunId, from: Node) -> String {
        format!("{ROOT}/{run}/{}", self.key_suffix(from))
    }

    /// The part of [`Topic::key`] after `cosim/<run>/`: `plant/measurement`, `events/plant`
    /// (the form `Done` tallies name their keys in).
    pub fn key_suffix(self, from: Node) -> String {
        match self.publisher() {
            Some(_) => self.suffix().to_string(),
            None => format!("{}/{from}", self.suffix()),
        }
    }

    /// The key expression that subscribes to this topic from every publisher.
    pub fn pattern(self, run: &RunId) -> String {
        match self.publisher() {
            Some(_) => format!("{ROOT}/{run}/{}", self.suffix()),
            None => format!("{ROOT}/{run}/{}/*", self.suffix()),
        }
    }

    /// The topic and sender of a key of run `run`, if it is one of the run's data keys.
    pub fn parse(run: &RunId, key: &str) -> Option<(Topic, Node)> {
        let rest = key.strip_prefix(ROOT)?.strip_prefix('/')?;
        let rest = rest.strip_prefix(run.as_str())?.strip_prefix('/')?;
        Topic::parse_suffix(rest)
    }

    /// The topic and sender of a key suffix (after `cosim/<run>/`).
    pub fn parse_suffix(suffix: &str) -> Option<(Topic, Node)> {
        Topic::ALL.iter().find_map(|&t| match t.publisher() {
            Some(node) => (t.suffix() == suffix).then_some((t, node)),
            None => suffix
                .strip_prefix(t.suffix())
                .and_then(|r| r.strip_prefix('/'))
                .and_then(Node::from_name)
                .map(|n| (t, n)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::WIRE_VERSION;

    #[test]
    fn keys_round_trip_through_parse() {
        let run = RunId::new("r-1").unwrap();
        for &t in Topic::ALL {
            let from = t.publisher().unwrap_or(Node::Observer);
            let key = t.key(&run, from);
            assert!(key.starts_with("cosim/r-1/"), "{key}");
            assert_eq!(Topic::parse(&run, &key), Some((t, from)), "{key}");
        }
        assert_eq!(
            Topic::Event.key(&run, Node::Plant),
            "cosim/r-1/events/plant"
        );
        assert_eq!(Topic::Event.pattern(&run), "cosim/r-1/events/*");
        let other = RunId::new("r-2").unwrap();
        assert_eq!(
            Topic::parse(&other, &Topic::Truth.key(&run, Node::Plant)),
            None
        );
        assert_eq!(Topic::parse(&run, "cosim/r-1/events/nobody"), None);
        assert_eq!(Topic::parse(&run, "cosim/r-1/plant/measurements"), None);
    }

    #[test]
    fn data_decodes_each_topic_into_its_own_variant() {
        let env = |body| Envelope {
            wire_version: WIRE_VERSION,
            run_id: "r".into(),
            seq: 4,
            step: 9,
            t: 0.45,
            wall_ns: 1,
            sender: 1,
            body,
        };
        let bytes = env(Command::default()).to_bytes().unwrap();
        let d = Data::decode(Topic::Command, &bytes).unwrap();
        assert_eq!(d.topic(), Topic::Command);
        assert_eq!(d.header(), ("r", 4, 9, 0.45));
        assert!(matches!(d, Data::Command(e) if e.body == Command::default()));
        // A command's bytes are not a measurement (too short) — a typed error, not a panic.
        assert!(Data::decode(Topic::Measurement, &bytes).is_err());
    }
}

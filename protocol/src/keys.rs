//! Zenoh key expressions, defined here once. Everything of a run lives under
//! `cosim/<run-id>/`, so two runs with different ids never see each other's traffic, and
//! `cosim/<run-id>/**` is all of a run's data.
//!
//! | key expression | body | publisher |
//! |---|---|---|
//! | `cosim/<run>/plant/measurement` | [`Measurement`](crate::Measurement) | plant |
//! | `cosim/<run>/plant/truth` | [`Truth`](crate::Truth) | plant |
//! | `cosim/<run>/plant/end` | [`EndOfRun`](crate::EndOfRun) | plant |
//! | `cosim/<run>/observer/estimate` | [`Estimate`](crate::Estimate) | observer |
//! | `cosim/<run>/controller/command` | [`Command`](crate::Command) | controller |
//! | `cosim/<run>/controller/guidance` | [`Guidance`](crate::Guidance) | controller |
//! | `cosim/<run>/events/<node>` | [`Event`](crate::Event) | any node |
//! | `cosim/<run>/done/<node>` | [`Done`](crate::Done) | any node, last |
//! | `cosim/<run>/launcher/stop` | [`StopRequest`](crate::StopRequest) | launcher |
//! | `cosim/<run>/scenario` | queryable → [`ScenarioText`](crate::ScenarioText) | launcher or plant |
//! | `cosim/<run>/alive/<node>` | liveliness token | every node |
//! | `cosim/<run>/cache/<node>` | queryable: [`CacheRequest`](crate::CacheRequest) → [`CacheReply`](crate::CacheReply) | every node |
//!
//! All payloads are `Envelope<Body>` in postcard (see [`crate::wire`]). The data keys are
//! built from [`Topic`](crate::Topic) only ([`crate::topics`]); this module holds the rest.

use std::fmt;

/// First chunk of every key expression.
pub const ROOT: &str = "cosim";

/// The nodes of a run (on the wire and in JSON by [`Node::name`]).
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
#[serde(rename_all = "snake_case")]
pub enum Node {
    Plant,
    Observer,
    Controller,
    /// The launcher's trace sink (or a standalone `cosim sink`).
    Trace,
    Recorder,
}

impl Node {
    /// Every node.
    pub const ALL: [Node; 5] = [
        Node::Plant,
        Node::Observer,
        Node::Controller,
        Node::Trace,
        Node::Recorder,
    ];

    /// Nodes that only listen (and leave once they have every message of the run).
    pub fn is_sink(self) -> bool {
        matches!(self, Node::Trace | Node::Recorder)
    }

    pub fn name(self) -> &'static str {
        match self {
            Node::Plant => "plant",
            Node::Observer => "observer",
            Node::Controller => "controller",
            Node::Trace => "trace",
            Node::Recorder => "recorder",
        }
    }

    pub fn from_name(name: &str) -> Option<Node> {
        Node::ALL.into_iter().find(|n| n.name() == name)
    }
}

impl fmt::Display for Node {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A validated run id: one key-expression chunk of `[A-Za-z0-9_-]`, 1 to 64 characters.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct RunId(String);

/// A run id that cannot be used in a key expression.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("run id {0:?} is not usable: use 1 to 64 characters from A-Z a-z 0-9 _ -")]
pub struct BadRunId(pub String);

impl RunId {
    pub fn new(id: &str) -> Result<RunId, BadRunId> {
        let ok = !id.is_empty()
            && id.len() <= 64
            && id
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
        if ok {
            Ok(RunId(id.to_string()))
        } else {
            Err(BadRunId(id.to_string()))
        }
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// `cosim/<run>/**`: all of a run's data.
    pub fn all(&self) -> String {
        format!("{ROOT}/{}/**", self.0)
    }

    /// `cosim/<run>/scenario` (queryable).
    pub fn scenario(&self) -> String {
        format!("{ROOT}/{}/scenario", self.0)
    }

    /// `cosim/<run>/cache/<node>` (queryable: [`CacheRequest`](crate::CacheRequest) →
    /// [`CacheReply`](crate::CacheReply), the node's recent publications).
    pub fn cache(&self, node: Node) -> String {
        format!("{ROOT}/{}/cache/{node}", self.0)
    }

    /// `cosim/<run>/checkpoint` (queryable, served by the launcher: the newest
    /// [`Checkpoint`](crate::Checkpoint) envelope it holds, for a plant that restarts).
    pub fn checkpoint(&self) -> String {
        format!("{ROOT}/{}/checkpoint", self.0)
    }

    /// `cosim/<run>/recorded` (queryable, served by the recorder: what a recording holds of a
    /// sender, [`RecordedRequest`](crate::RecordedRequest)).
    pub fn recorded(&self) -> String {
        format!("{ROOT}/{}/recorded", self.0)
    }

    /// `cosim/<run>/alive/<node>` (liveliness token).
    pub fn alive(&self, node: Node) -> String {
        format!("{ROOT}/{}/alive/{node}", self.0)
    }

    /// `cosim/<run>/` (prefix of every key of the run).
    pub fn prefix(&self) -> String {
        format!("{ROOT}/{}/", self.0)
    }
}

impl fmt::Display for RunId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_under_the_run() {
        let run = RunId::new("abc-1").unwrap();
        assert_eq!(run.alive(Node::Controller), "cosim/abc-1/alive/controller");
        assert_eq!(run.all(), "cosim/abc-1/**");
    }

    #[test]
    fn bad_run_ids_are_rejected() {
        for bad in ["", "a/b", "a*", "x y", &"a".repeat(65)] {
            let err = RunId::new(bad).unwrap_err();
            assert!(err.to_string().contains("A-Z a-z 0-9 _ -"), "{err}");
        }
    }
}

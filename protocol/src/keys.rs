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
//! | `cosim/<run>/alive/<node>` | liveliness token ([`Token::Alive`]) | every node |
//! | `cosim/<run>/incarnation/<node>/<id>` | liveliness token ([`Token::Incarnation`]) | every node |
//! | `cosim/<run>/link/<a>/<b>` | liveliness token ([`Token::Link`]): a sees b alive | every node |
//! | `cosim/<run>/seen/<a>/<b>/<id>` | liveliness token ([`Token::Seen`]): a sees b's process `id` | every node |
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

/// `cosim/*/alive/*`: the nodes alive in any run (what a node that waits in vain can say is
/// there instead).
pub const ALIVE_IN_ANY_RUN: &str = "cosim/*/alive/*";

/// A liveliness token of a run: the key after `cosim/<run>/`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Token {
    /// `alive/<node>`: the node is up (declared after all its subscriptions). Every process
    /// of the node declares this one key, so whether the node is alive is told by its
    /// `incarnation/` tokens: a restart's new process may be seen before the old one left.
    Alive(Node),
    /// `incarnation/<node>/<id>`: which process of the node it is (its start time).
    Incarnation(Node, u64),
    /// `link/<a>/<b>`: a sees b alive.
    Link(Node, Node),
    /// `seen/<a>/<b>/<id>`: a sees b's process `id` (so a holds its subscriptions).
    Seen(Node, Node, u64),
}

impl Token {
    /// The key after `cosim/<run>/`.
    pub fn suffix(&self) -> String {
        match self {
            Token::Alive(n) => format!("alive/{n}"),
            Token::Incarnation(n, id) => format!("incarnation/{n}/{id}"),
            Token::Link(a, b) => format!("link/{a}/{b}"),
            Token::Seen(a, b, id) => format!("seen/{a}/{b}/{id}"),
        }
    }

    /// The token a key suffix names (`None`: not a token of ours).
    pub fn parse_suffix(s: &str) -> Option<Token> {
        let parts: Vec<&str> = s.split('/').collect();
        let node = |i: usize| parts.get(i).and_then(|n| Node::from_name(n));
        let id = |i: usize| parts.get(i).and_then(|n| n.parse::<u64>().ok());
        match (parts.first().copied(), parts.len()) {
            (Some("alive"), 2) => Some(Token::Alive(node(1)?)),
            (Some("incarnation"), 3) => Some(Token::Incarnation(node(1)?, id(2)?)),
            (Some("link"), 3) => Some(Token::Link(node(1)?, node(2)?)),
            (Some("seen"), 4) => Some(Token::Seen(node(1)?, node(2)?, id(3)?)),
            _ => None,
        }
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

    /// The key on which the sink `sink` answers [`RecordedRequest`](crate::RecordedRequest)s:
    /// the recorder on [`RunId::recorded`], the trace sink on `cosim/<run>/traced` (what it
    /// holds of a sender: the lockstep plant's flow control asks both).
    pub fn held_by(&self, sink: Node) -> String {
        match sink {
            Node::Trace => format!("{ROOT}/{}/traced", self.0),
            _ => self.recorded(),
        }
    }

    /// `cosim/<run>/alive/<node>` (liveliness token).
    pub fn alive(&self, node: Node) -> String {
        self.token(&Token::Alive(node))
    }

    /// The key of a liveliness token of this run.
    pub fn token(&self, t: &Token) -> String {
        format!("{}{}", self.prefix(), t.suffix())
    }

    /// The token of this run a key names, if it names one.
    pub fn parse_token(&self, key: &str) -> Option<Token> {
        Token::parse_suffix(key.strip_prefix(&self.prefix())?)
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
    #[test]
    fn tokens_round_trip_through_their_keys() {
        let run = RunId::new("r1").unwrap();
        let all = [
            Token::Alive(Node::Plant),
            Token::Incarnation(Node::Observer, 17),
            Token::Link(Node::Controller, Node::Recorder),
            Token::Seen(Node::Trace, Node::Plant, 1_700_000_000_000),
        ];
        let keys: Vec<String> = all.iter().map(|t| run.token(t)).collect();
        assert_eq!(
            keys,
            [
                "cosim/r1/alive/plant",
                "cosim/r1/incarnation/observer/17",
                "cosim/r1/link/controller/recorder",
                "cosim/r1/seen/trace/plant/1700000000000",
            ]
        );
        for (t, k) in all.iter().zip(&keys) {
            assert_eq!(run.parse_token(k), Some(*t));
        }
        assert_eq!(run.alive(Node::Plant), keys[0]);
        let other = RunId::new("r2").unwrap();
        for bad in [
            other.alive(Node::Plant),
            "cosim/r1/alive/captain".into(),
            "cosim/r1/alive/plant/x".into(),
            "cosim/r1/incarnation/plant/x".into(),
            "cosim/r1/seen/plant/observer".into(),
            "cosim/r1/plant/measurement".into(),
        ] {
            assert_eq!(run.parse_token(&bad), None, "{bad}");
        }
    }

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

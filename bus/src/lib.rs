//! The one place where bytes leave and enter a node.
//!
//! Owns: opening a zenoh session from command-line options or a zenoh config file
//! ([`ZenohArgs`]), typed publishing (encode + envelope + sequence numbers), one inbox per
//! node into which every subscription, liveliness change and query answer arrives
//! ([`Bus`], [`Incoming`]), decode with error accounting, and the start barrier built from
//! liveliness tokens. Fault injection (drop, delay, duplicate, corrupt, …) belongs here, in
//! [`Bus::publish`] and the inbox callbacks, and nowhere else.
//! Must not: know what a node computes.
//!
//! # QoS
//!
//! Every data publisher uses `CongestionControl::Block` (a publisher waits rather than drops
//! when a queue is full: nothing recorded may be lost) and `express` (no batching: the
//! lockstep protocol is latency-bound). zenoh's TCP links are reliable and ordered.
//!
//! # Start barrier
//!
//! A node subscribes to everything it needs, then declares the liveliness token
//! `cosim/<run>/alive/<node>`. zenoh propagates a peer's subscriber declarations before its
//! tokens, so a node that sees `alive/<B>` knows B's subscriptions and its publications will
//! reach B. Each node declares `cosim/<run>/link/<node>/<B>` for every B it sees alive; the
//! plant starts stepping once the links between all required nodes exist in both directions.

mod node;
mod session;
mod signals;

pub use node::{NodeArgs, StartError};
pub use session::ZenohArgs;
pub use signals::stop_flag;

use protocol::{
    decode_envelope, encode, CodecError, Envelope, Event, EventKind, Node, RunId, Topic,
    WIRE_VERSION,
};
use serde::{de::DeserializeOwned, Serialize};
use std::collections::{BTreeSet, HashMap};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::query::Queryable;
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

/// Errors of the bus.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("zenoh: {what}: {reason}")]
    Zenoh { what: String, reason: String },
    #[error(transparent)]
    Codec(#[from] CodecError),
    #[error("timed out after {secs:.1} s waiting for {nodes}: check that they were started with run id `{run}` and can reach this node (liveliness keys: {keys})")]
    MissingPeers {
        secs: f64,
        run: String,
        nodes: String,
        keys: String,
    },
    #[error("the plant left the run at step {step} without ending it")]
    PlantLeft { step: u64 },
    #[error("no scenario served on `{key}` within {secs:.1} s: start the launcher or the plant with the scenario file, or give this node `--scenario FILE`")]
    NoScenario { key: String, secs: f64 },
}

fn zerr(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> BusError {
    let what = what.into();
    move |e| BusError::Zenoh {
        what,
        reason: e.to_string(),
    }
}

/// Something that arrived at a node.
#[derive(Debug)]
pub enum Incoming {
    /// A sample on one of the node's data topics.
    Data { topic: Topic, payload: Vec<u8> },
    /// A sample on a raw (wildcard) subscription: key expression and bytes.
    Raw { key: String, payload: Vec<u8> },
    /// A liveliness token appeared (true) or disappeared (false).
    Liveliness { key: String, alive: bool },
}

/// A node binary's exit code from its `run()`: on failure, one line `<node>: error: …`
/// (the error and its causes) on stderr and exit code 1.
pub fn exit_code(
    node: &str,
    result: anyhow::Result<std::process::ExitCode>,
) -> std::process::ExitCode {
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("{node}: error: {e:#}");
            std::process::ExitCode::from(1)
        }
    }
}

/// For the nodes that follow the plant (observer, controller): notices the plant's
/// liveliness token disappearing and gives its end of run a grace period to arrive, since the
/// token and the last data travel on different queues.
#[derive(Debug, Default)]
pub struct PlantWatch {
    gone: Option<Instant>,
}

impl PlantWatch {
    /// Grace period for the end of run after the plant's token disappeared.
    pub const GRACE: Duration = Duration::from_secs(2);

    /// Handle a liveliness change (declares link tokens through [`Bus::note_liveliness`]).
    pub fn note(&mut self, bus: &mut Bus, key: &str, alive: bool) -> Result<(), BusError> {
        if let Some((Node::Plant, false)) = bus.note_liveliness(key, alive)? {
            self.gone.get_or_insert_with(Instant::now);
        }
        Ok(())
    }

    /// Fail once the plant has been gone longer than the grace period.
    pub fn check(&self, step: u64) -> Result<(), BusError> {
        match self.gone {
            Some(t) if t.elapsed() > Self::GRACE => Err(BusError::PlantLeft { step }),
            _ => Ok(()),
        }
    }
}

/// Exit code of a node when the plant ends the run: 1 if the run failed, else 0.
pub fn end_exit_code(end: &protocol::EndOfRun) -> std::process::ExitCode {
    if end.reason == protocol::EndReason::Failed {
        std::process::ExitCode::from(1)
    } else {
        std::process::ExitCode::SUCCESS
    }
}

/// Wall clock in ns since the Unix epoch.
pub fn wall_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// A node's connection to a run.
pub struct Bus {
    session: Session,
    run: RunId,
    node: Node,
    tx: Sender<Incoming>,
    rx: Receiver<Incoming>,
    publishers: HashMap<String, Publisher<'static>>,
    seq: HashMap<String, u64>,
    subscribers: Vec<Subscriber<()>>,
    tokens: Vec<LivelinessToken>,
    queryables: Vec<Queryable<()>>,
    /// Tokens seen alive under `cosim/<run>/`, as key suffixes ("alive/plant", "link/a/b").
    seen: BTreeSet<String>,
    linked: BTreeSet<Node>,
    /// Bytes that could not be decoded, per topic.
    pub decode_errors: u64,
}

impl Bus {
    /// Open a session and join run `run` as `node`.
    pub fn open(args: &ZenohArgs, run: RunId, node: Node) -> Result<Bus, BusError> {
        let session = args.open()?;
        Ok(Bus::with_session(session, run, node))
    }

    pub fn with_session(session: Session, run: RunId, node: Node) -> Bus {
        let (tx, rx) = mpsc::channel();
        Bus {
            session,
            run,
            node,
            tx,
            rx,
            publishers: HashMap::new(),
            seq: HashMap::new(),
            subscribers: Vec::new(),
            tokens: Vec::new(),
            queryables: Vec::new(),
            seen: BTreeSet::new(),
            linked: BTreeSet::new(),
            decode_errors: 0,
        }
    }

    pub fn run_id(&self) -> &RunId {
        &self.run
    }

    pub fn node(&self) -> Node {
        self.node
    }

    pub fn session(&self) -> &Session {
        &self.session
    }

    /// A free TCP port on 127.0.0.1 (bound and released: another process could take it
    /// in between, which is unlikely on a test machine).
    pub fn free_loopback_port() -> std::io::Result<u16> {
        Ok(std::net::TcpListener::bind("127.0.0.1:0")?
            .local_addr()?
            .port())
    }

    /// Subscribe to a data topic of the run; samples arrive in the inbox.
    pub fn subscribe(&mut self, topic: Topic) -> Result<(), BusError> {
        let tx = self.tx.clone();
        let key = topic.key(&self.run);
        let sub = self
            .session
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                let _ = tx.send(Incoming::Data {
                    topic,
                    payload: sample.payload().to_bytes().into_owned(),
                });
            })
            .wait()
            .map_err(zerr(format!("subscribe to {key}")))?;
        self.subscribers.push(sub);
        Ok(())
    }

    /// Subscribe to a key expression (e.g. `cosim/<run>/**`) without interpreting it.
    pub fn subscribe_raw(&mut self, keyexpr: &str) -> Result<(), BusError> {
        let tx = self.tx.clone();
        let sub = self
            .session
            .declare_subscriber(keyexpr.to_string())
            .callback(move |sample| {
                let _ = tx.send(Incoming::Raw {
                    key: sample.key_expr().as_str().to_string(),
                    payload: sample.payload().to_bytes().into_owned(),
                });
            })
            .wait()
            .map_err(zerr(format!("subscribe to {keyexpr}")))?;
        self.subscribers.push(sub);
        Ok(())
    }

    /// Subscribe to a key expression and handle each sample in zenoh's receive thread (no
    /// hand-over to the node's thread: the cheapest path for a node that only stores data).
    /// The handler gets the key expression and the payload.
    pub fn subscribe_raw_with<F>(&mut self, keyexpr: &str, handler: F) -> Result<(), BusError>
    where
        F: Fn(&str, &[u8]) + Send + Sync + 'static,
    {
        let sub = self
            .session
            .declare_subscriber(keyexpr.to_string())
            .callback(move |sample| {
                let payload = sample.payload().to_bytes();
                handler(sample.key_expr().as_str(), &payload);
            })
            .wait()
            .map_err(zerr(format!("subscribe to {keyexpr}")))?;
        self.subscribers.push(sub);
        Ok(())
    }

    /// Watch every liveliness token of the run (with history).
    pub fn watch_liveliness(&mut self) -> Result<(), BusError> {
        let tx = self.tx.clone();
        let key = format!("{}/{}/**", protocol::keys::ROOT, self.run);
        let sub = self
            .session
            .liveliness()
            .declare_subscriber(key.clone())
            .history(true)
            .callback(move |sample| {
                let _ = tx.send(Incoming::Liveliness {
                    key: sample.key_expr().as_str().to_string(),
                    alive: sample.kind() == SampleKind::Put,
                });
            })
            .wait()
            .map_err(zerr(format!("watch liveliness on {key}")))?;
        self.subscribers.push(sub);
        Ok(())
    }

    fn declare_token(&mut self, key: String) -> Result<(), BusError> {
        let token = self
            .session
            .liveliness()
            .declare_token(key.clone())
            .wait()
            .map_err(zerr(format!("declare liveliness token {key}")))?;
        self.tokens.push(token);
        Ok(())
    }

    /// Declare this node alive (after all its subscriptions).
    pub fn declare_alive(&mut self) -> Result<(), BusError> {
        self.declare_token(self.run.alive(self.node))
    }

    /// Record a liveliness change; declares link tokens for newly seen nodes.
    /// Returns the node whose `alive` token changed, if any.
    pub fn note_liveliness(
        &mut self,
        key: &str,
        alive: bool,
    ) -> Result<Option<(Node, bool)>, BusError> {
        let prefix = format!("{}/{}/", protocol::keys::ROOT, self.run);
        let Some(rest) = key.strip_prefix(&prefix) else {
            return Ok(None);
        };
        if alive {
            self.seen.insert(rest.to_string());
        } else {
            self.seen.remove(rest);
        }
        let node = rest.strip_prefix("alive/").and_then(Node::from_name);
        if let Some(other) = node {
            if alive && other != self.node && self.linked.insert(other) {
                self.declare_token(format!("{prefix}link/{}/{}", self.node, other))?;
            }
        }
        Ok(node.map(|n| (n, alive)))
    }

    /// Is `node` alive as far as this node knows?
    pub fn is_alive(&self, node: Node) -> bool {
        self.seen.contains(&format!("alive/{node}"))
    }

    /// Links missing for a full mesh among `nodes` (pairs `a → b` where a has not seen b).
    pub fn missing_links(&self, nodes: &[Node]) -> Vec<(Node, Node)> {
        let mut missing = Vec::new();
        for &a in nodes {
            for &b in nodes {
                if a == b {
                    continue;
                }
                let have = if a == self.node {
                    self.linked.contains(&b)
                } else {
                    self.seen.contains(&format!("link/{a}/{b}"))
                };
                if !have {
                    missing.push((a, b));
                }
            }
        }
        missing
    }

    /// Wait until every pair of `nodes` sees each other (the start barrier), handling
    /// liveliness only; other inbox items are returned to the caller's `other` closure.
    pub fn wait_for_mesh(
        &mut self,
        nodes: &[Node],
        timeout: Duration,
        mut other: impl FnMut(Incoming),
    ) -> Result<(), BusError> {
        let deadline = Instant::now() + timeout;
        loop {
            let missing = self.missing_links(nodes);
            if missing.is_empty() {
                return Ok(());
            }
            let now = Instant::now();
            if now >= deadline {
                let absent: BTreeSet<Node> = missing
                    .iter()
                    .flat_map(|&(a, b)| [a, b])
                    .filter(|&n| n != self.node && !self.is_alive(n))
                    .collect();
                let (nodes_text, keys) = if absent.is_empty() {
                    let pairs: Vec<String> =
                        missing.iter().map(|(a, b)| format!("{a} → {b}")).collect();
                    (
                        format!("nodes to see each other ({})", pairs.join(", ")),
                        missing
                            .iter()
                            .map(|(a, b)| {
                                format!("{}/{}/link/{a}/{b}", protocol::keys::ROOT, self.run)
                            })
                            .collect::<Vec<_>>()
                            .join(", "),
                    )
                } else {
                    (
                        format!(
                            "missing nodes: {}",
                            absent
                                .iter()
                                .map(|n| n.name())
                                .collect::<Vec<_>>()
                                .join(", ")
                        ),
                        absent
                            .iter()
                            .map(|&n| self.run.alive(n))
                            .collect::<Vec<_>>()
                            .join(", "),
                    )
                };
                return Err(BusError::MissingPeers {
                    secs: timeout.as_secs_f64(),
                    run: self.run.to_string(),
                    nodes: nodes_text,
                    keys,
                });
            }
            match self.rx.recv_timeout(deadline - now) {
                Ok(Incoming::Liveliness { key, alive }) => {
                    self.note_liveliness(&key, alive)?;
                }
                Ok(item) => other(item),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => {}
            }
        }
    }

    /// Next inbox item, waiting at most `timeout`.
    pub fn recv_timeout(&self, timeout: Duration) -> Option<Incoming> {
        self.rx.recv_timeout(timeout).ok()
    }

    fn publisher(&mut self, key: &str) -> Result<&Publisher<'static>, BusError> {
        if !self.publishers.contains_key(key) {
            let p = self
                .session
                .declare_publisher(key.to_string())
                .congestion_control(CongestionControl::Block)
                .express(true)
                .wait()
                .map_err(zerr(format!("declare publisher {key}")))?;
            self.publishers.insert(key.to_string(), p);
        }
        Ok(&self.publishers[key])
    }

    /// Declare the publisher of a topic ahead of time (so the first message goes out fast).
    pub fn advertise(&mut self, topic: Topic) -> Result<(), BusError> {
        let key = topic.key(&self.run);
        self.publisher(&key).map(|_| ())
    }

    fn put(
        &mut self,
        key: String,
        step: u64,
        t: f64,
        body: impl Serialize,
    ) -> Result<(), BusError> {
        let seq = self.seq.entry(key.clone()).or_insert(0);
        let env = Envelope {
            wire_version: WIRE_VERSION,
            run_id: self.run.to_string(),
            seq: *seq,
            step,
            t,
            wall_ns: wall_ns(),
            body,
        };
        *seq += 1;
        let bytes = encode(&env)?;
        self.publisher(&key)?
            .put(bytes)
            .wait()
            .map_err(zerr(format!("publish on {key}")))
    }

    /// Publish a message for step k at t_k on a topic.
    pub fn publish<T: Serialize>(
        &mut self,
        topic: Topic,
        step: u64,
        t: f64,
        body: &T,
    ) -> Result<(), BusError> {
        self.put(topic.key(&self.run), step, t, body)
    }

    /// Publish an event of this node on `cosim/<run>/events/<node>`.
    pub fn event(
        &mut self,
        kind: EventKind,
        step: u64,
        t: f64,
        detail: impl Into<String>,
    ) -> Result<(), BusError> {
        let ev = Event {
            kind,
            node: self.node.name().to_string(),
            detail: detail.into(),
        };
        self.put(self.run.events(self.node), step, t, &ev)
    }

    /// Decode a payload; a failure is counted and published as a `decode_error` event.
    pub fn decode<T: DeserializeOwned>(
        &mut self,
        topic: Topic,
        payload: &[u8],
    ) -> Option<Envelope<T>> {
        match decode_envelope::<T>(payload) {
            Ok(env) if env.run_id == self.run.as_str() => Some(env),
            Ok(env) => {
                self.decode_errors += 1;
                let _ = self.event(
                    EventKind::DecodeError,
                    0,
                    0.0,
                    format!("message for run {} on {}", env.run_id, topic.key(&self.run)),
                );
                None
            }
            Err(e) => {
                self.decode_errors += 1;
                let _ = self.event(
                    EventKind::DecodeError,
                    0,
                    0.0,
                    format!("{}: {e}", topic.key(&self.run)),
                );
                None
            }
        }
    }

    /// Serve the scenario text on `cosim/<run>/scenario`.
    pub fn serve_scenario(&mut self, text: &protocol::ScenarioText) -> Result<(), BusError> {
        let bytes = encode(text)?;
        let key = self.run.scenario();
        let q = self
            .session
            .declare_queryable(key.clone())
            .callback(move |query| {
                let _ = query.reply(query.key_expr().clone(), bytes.clone()).wait();
            })
            .wait()
            .map_err(zerr(format!("declare queryable {key}")))?;
        self.queryables.push(q);
        Ok(())
    }

    /// Fetch the scenario from the run's queryable, retrying until `timeout`.
    pub fn fetch_scenario(&self, timeout: Duration) -> Result<protocol::ScenarioText, BusError> {
        let key = self.run.scenario();
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            let replies = self
                .session
                .get(key.clone())
                .timeout(Duration::from_millis(500))
                .wait()
                .map_err(zerr(format!("query {key}")))?;
            while let Ok(reply) = replies.recv() {
                if let Ok(sample) = reply.result() {
                    let bytes = sample.payload().to_bytes();
                    return Ok(protocol::decode(&bytes)?);
                }
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        Err(BusError::NoScenario {
            key,
            secs: timeout.as_secs_f64(),
        })
    }

    /// Close the session (flushes pending messages).
    pub fn close(self) {
        let Bus {
            session,
            subscribers,
            tokens,
            queryables,
            publishers,
            ..
        } = self;
        drop(publishers);
        drop(queryables);
        for t in tokens {
            let _ = t.undeclare().wait();
        }
        drop(subscribers);
        let _ = session.close().wait();
    }
}

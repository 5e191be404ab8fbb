//! The runtime of a node: its connection to a run, over a [`Transport`].
//!
//! Owns: the transport seam ([`transport`]: [`Transport`], [`Frame`]) with its two
//! transports, zenoh ([`ZenohTransport`], sessions from command-line options or a zenoh config
//! file via [`ZenohArgs`]) and memory ([`MemoryNetwork`]); typed publishing
//! ([`Bus::publish`] over [`protocol::Message`]: envelope, sequence numbers); one inbox per
//! node where everything arrives decoded once into [`protocol::Data`] ([`Bus::recv_timeout`],
//! [`Incoming`]), with decode errors counted and published as events; the start barrier from
//! liveliness tokens (what the node knows of them is the pure [`ledger`]; the token keys are
//! `protocol::keys::Token`'s); the end of a node ([`Bus::finish`]: its [`protocol::Done`]
//! tally, then waiting for the sinks); the command-line options every node takes
//! ([`NodeArgs`]); a node's words on stderr (`stderr.rs`); and, beside the bus, the policy of
//! the nodes that follow the plant (`follow.rs`: [`Follow`], [`PlantWatch`]).
//! Must not: know what a node computes.
//!
//! # Start barrier
//!
//! A node subscribes to everything it needs, then declares the liveliness tokens
//! `cosim/<run>/alive/<node>` and `cosim/<run>/incarnation/<node>/<id>` (its process). zenoh
//! propagates a peer's subscriber declarations before its tokens, so a node that sees B's
//! tokens knows B's subscriptions and its publications will reach B. B is alive while the
//! token of one of its processes is (a restart's new process may be seen before the old one
//! left; they share the `alive/` key). Each node declares `cosim/<run>/link/<node>/<B>` for
//! every B it sees alive; the
//! plant starts stepping once the links between all required nodes exist in both directions.
//!
//! # End
//!
//! A node that is done publishes [`protocol::Done`] (its message count per key) and waits,
//! at most [`Bus::SINK_LINGER`], until every sink it saw (`trace`, `recorder`) has left. A
//! sink leaves once it holds the `Done` of every node it saw. So the end of a run never
//! overtakes its last messages, and a sink knows what was due.

pub mod cache;
pub mod coop;
pub mod faults;
mod follow;
pub mod ledger;
mod memory;
mod node;
mod session;
mod signals;
mod stderr;
pub mod transport;
mod zenoh_transport;

pub use bytes::Bytes;
pub use faults::{FaultHandle, FaultLayer};
pub use follow::{end_exit_code, Follow, PlantWatch};
pub use memory::{keyexpr_matches, MemoryNetwork, MemoryTransport};
pub use node::{NodeArgs, StartError};
pub use session::{
    ZenohArgs, QUEUE_BATCHES, SECURE_LINK, WAIT_BEFORE_CLOSE_US, WAIT_BEFORE_DROP_US,
};
pub use signals::stop_flag;
pub use stderr::{exit_code, warn_sinks_left, write_stderr_line};
pub use transport::{
    Arrival, Deliver, Frame, Intercept, OnPut, Responder, Transport, TransportError,
};
pub use zenoh_transport::ZenohTransport;

use ledger::{Ledger, Presence};
use protocol::keys::Token;
use protocol::{
    encode, wall_ns, CodecError, Data, Done, Envelope, Event, EventKind, KeyCount, Message, Node,
    RunId, Topic, WIRE_VERSION,
};
use std::collections::{BTreeMap, BTreeSet};
use std::sync::mpsc::{self, Receiver, Sender, TryRecvError};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// A lock that survives a panicked holder (the data is a cache, or a sink's tally: still
/// usable).
pub fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Errors of the bus.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error(transparent)]
    Codec(#[from] CodecError),
    #[error("timed out after {secs:.1} s waiting for {nodes}: check that they were started with run id `{run}` and can reach this node (liveliness keys: {keys}){hint}")]
    MissingPeers {
        secs: f64,
        run: String,
        nodes: String,
        keys: String,
        /// What the transport sees of the network (`; …`), empty if nothing to add.
        hint: String,
    },
    /// Options or configuration that cannot work, with the fix.
    #[error("{0}")]
    Config(String),
    #[error("the plant left the run at step {step} without ending it")]
    PlantLeft { step: u64 },
    #[error("no scenario served on `{key}` within {secs:.1} s: start the launcher or the plant with the scenario file, or give this node `--scenario FILE`{hint}")]
    NoScenario {
        key: String,
        secs: f64,
        /// What the transport sees of the network (`; …`), empty if nothing to add.
        hint: String,
    },
    #[error("no plant checkpoint served on `{key}` within {secs:.1} s: a plant restarts from the newest checkpoint the launcher holds (`[runtime] checkpoint_every`); is the launcher running this run?{hint}")]
    NoCheckpoint {
        key: String,
        secs: f64,
        hint: String,
    },
    #[error("node {node} may not publish {topic:?}: only {publisher} does")]
    NotPublisher {
        node: Node,
        topic: Topic,
        publisher: Node,
    },
}

/// Something that arrived at a node, decoded.
#[derive(Debug, Clone, PartialEq)]
pub enum Incoming {
    /// A message of the run on a subscribed topic, from `from`.
    Data { from: Node, data: Data },
    /// A node came (`alive`: the token of its first process appeared) or left (its last
    /// process's token disappeared). A restart whose new process was seen before the old one
    /// went comes as the old one leaving, then the new one coming: every node sees a restart
    /// the same way, whichever order the tokens took.
    Node { node: Node, alive: bool },
    /// Another liveliness token (a link between two nodes, or a key outside the run's
    /// nodes) appeared or disappeared; the bus has noted it.
    Token { key: String, alive: bool },
    /// The fault layer took away the message of step `step` on `topic` from `from`: it will
    /// not come in time. In lockstep the node goes on without it at once.
    Lost { topic: Topic, from: Node, step: u64 },
}

/// What the transport callbacks put into the inbox.
enum Inbound {
    /// A frame and when the transport handed it over (ns since the epoch).
    Data(Frame, u64),
    Token {
        key: String,
        alive: bool,
    },
    Lost {
        topic: Topic,
        from: Node,
        step: u64,
    },
    Fault {
        step: u64,
        note: protocol::FaultNote,
        detail: String,
    },
}

/// The newest checkpoint a node keeps: (step, envelope as published).
type CheckpointSlot = Arc<Mutex<Option<(u64, Vec<u8>)>>>;

/// `COSIM_RECEIPTS=off` in the environment: no receipts, for the benchmark's A/B of their
/// cost and its ping-pong (`cosim/benches/lockstep.rs`) only; a run without them has no
/// per-link latency in its report.
fn receipts_off() -> bool {
    std::env::var("COSIM_RECEIPTS").is_ok_and(|v| v == "off")
}

/// This machine's host name (Linux: `/proc/sys/kernel/hostname`; else `$HOSTNAME`; else
/// empty). Network namespaces share it: they share the clock too.
fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|h| h.trim().to_string())
        .unwrap_or_default()
}

/// A free TCP port on 127.0.0.1 (bound and released: another process could take it in
/// between, which is unlikely on a test machine).
pub fn free_loopback_port() -> std::io::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// A free port on 127.0.0.1 for the link protocol `proto`: UDP for `quic`, else TCP.
pub fn free_loopback_port_for(proto: &str) -> std::io::Result<u16> {
    if proto == "quic" {
        Ok(std::net::UdpSocket::bind("127.0.0.1:0")?
            .local_addr()?
            .port())
    } else {
        free_loopback_port()
    }
}

/// A node's connection to a run.
pub struct Bus {
    transport: Box<dyn Transport>,
    run: RunId,
    node: Node,
    tx: Sender<Inbound>,
    rx: Receiver<Inbound>,
    /// Own publication keys and their next sequence numbers.
    keys: BTreeMap<Topic, (Arc<str>, u64)>,
    /// What this node knows of the run's liveliness tokens ([`ledger`]), this process's
    /// incarnation included.
    ledger: Ledger,
    /// The second half of a restart told in two ([`Incoming::Node`]): the new process came.
    came_next: Option<Node>,
    /// The Done tally is out ([`Bus::finish`]): no more events.
    tallied: bool,
    /// Whose numbering this process's envelopes carry (`Envelope::sender`): its own
    /// incarnation, or a predecessor's it went on from ([`Bus::take_over`]).
    numbering: u64,
    /// Bytes that could not be decoded, or that belong to another run.
    pub decode_errors: u64,
    faults: FaultHandle,
    /// What this node published lately, for a sink's repair (served once it is alive).
    cache: Arc<Mutex<cache::PublicationCache>>,
    /// Control sample time, s, for the time of fault events (set with the faults).
    h: f64,
    closed: bool,
    /// The newest plant checkpoint received (step, envelope), served to a plant that
    /// restarts ([`Bus::serve_checkpoints`]).
    checkpoint: Option<CheckpointSlot>,
    /// When the loop's messages were received, not yet published ([`protocol::Receipts`]);
    /// kept by the plant, the observer and the controller only.
    receipts: Option<Vec<protocol::Receipt>>,
    /// Receipts that make a batch ([`Bus::RECEIPTS_BATCH`]; unbounded for a plant that
    /// publishes them with its checkpoints, [`Bus::receipts_at_checkpoints`]).
    receipts_batch: usize,
    /// Step and time t_k of the newest message received (what a batch of receipts is
    /// published at).
    newest_received: (u64, f64),
    /// This machine's host name, for the receipts.
    host: String,
    /// Poll the inbox for up to [`Bus::SPIN`] before blocking ([`Transport::spins`]).
    spin: bool,
}

impl Bus {
    /// How long a finished node waits for the sinks to leave before it closes anyway.
    pub const SINK_LINGER: Duration = Duration::from_secs(10);
    /// How long one query for the scenario waits for an answer, and the pause between two.
    pub const QUERY_TIMEOUT: Duration = Duration::from_millis(500);
    pub const QUERY_RETRY: Duration = Duration::from_millis(100);
    /// How often a lingering node looks at the liveliness of the sinks.
    pub const LINGER_POLL: Duration = Duration::from_millis(20);
    /// Receipts per [`protocol::Receipts`] message (about 9 KB; the controller, with two
    /// inputs a step, publishes one every 128 steps).
    pub const RECEIPTS_BATCH: usize = 256;
    /// How long a node on the memory transport, on a thread of its own (the tests), polls its
    /// inbox before it blocks: a lockstep hand-over between threads comes within it, and a
    /// longer wait (a timeout) blocks. (Loops taking turns on one thread, [`coop`], never
    /// block on it.)
    pub const SPIN: Duration = Duration::from_micros(200);

    /// Join run `run` as `node` over `transport`.
    pub fn new(transport: Box<dyn Transport>, run: RunId, node: Node) -> Bus {
        let (layer, faults) = FaultLayer::wrap(transport, run.clone(), node);
        Bus::assemble(Box::new(layer), faults, run, node)
    }

    /// Join without a fault layer around `transport` (faults installed never act): what the
    /// layer's cost is measured against (`cargo bench --profile release -p cosim --bench faults`).
    pub fn without_fault_layer(transport: Box<dyn Transport>, run: RunId, node: Node) -> Bus {
        let faults = FaultHandle::detached(run.clone(), node);
        Bus::assemble(transport, faults, run, node)
    }

    fn assemble(transport: Box<dyn Transport>, faults: FaultHandle, run: RunId, node: Node) -> Bus {
        let (tx, rx) = mpsc::channel();
        let now = wall_ns();
        // The loop's nodes only: the sinks wait most of the time, off the critical path.
        let spin =
            transport.spins() && matches!(node, Node::Plant | Node::Observer | Node::Controller);
        Bus {
            spin,
            transport,
            faults,
            cache: Arc::new(Mutex::new(cache::PublicationCache::new(cache::CACHE_DEPTH))),
            checkpoint: None,
            h: 0.0,
            run,
            node,
            tx,
            rx,
            keys: BTreeMap::new(),
            // Its incarnation is its start time: a restarted process has a larger one than its
            // predecessor.
            ledger: Ledger::new(node, now),
            came_next: None,
            tallied: false,
            numbering: now,
            decode_errors: 0,
            closed: false,
            receipts: (matches!(node, Node::Plant | Node::Observer | Node::Controller)
                && !receipts_off())
            .then(|| Vec::with_capacity(Self::RECEIPTS_BATCH)),
            receipts_batch: Self::RECEIPTS_BATCH,
            newest_received: (0, 0.0),
            host: host_name(),
        }
    }

    /// Open a zenoh session and join run `run` as `node`.
    pub fn open(args: &ZenohArgs, run: RunId, node: Node) -> Result<Bus, BusError> {
        let session = args.open(node.name())?;
        Ok(Bus::new(
            Box::new(ZenohTransport::new(session, args.connect.clone())),
            run,
            node,
        ))
    }

    pub fn run_id(&self) -> &RunId {
        &self.run
    }

    pub fn node(&self) -> Node {
        self.node
    }

    /// Install the scenario's faults on the links into this node (see [`faults`]); `h` is
    /// the control sample time. Call once the scenario is known, before the run starts.
    pub fn install_faults(&mut self, plan: &scenario::FaultPlan, h: f64) {
        self.h = h;
        self.faults.install(plan);
    }

    /// This node's fault layer: how many faults it applied.
    pub fn faults(&self) -> &FaultHandle {
        &self.faults
    }

    /// Subscribe to a data topic of the run; its messages arrive decoded in the inbox.
    pub fn subscribe(&mut self, topic: Topic) -> Result<(), BusError> {
        let tx = self.tx.clone();
        // The arrival time goes into a receipt ([`Bus::note_receipt`]): only the loop's
        // messages into a loop's node get one (and a clock read on their way in).
        let stamped = self.receipts.is_some()
            && matches!(topic, Topic::Measurement | Topic::Estimate | Topic::Command);
        let deliver: Deliver = Arc::new(move |a| {
            let _ = match a {
                Arrival::Frame(f) => tx.send(Inbound::Data(f, if stamped { wall_ns() } else { 0 })),
                Arrival::Lost { topic, from, step } => tx.send(Inbound::Lost { topic, from, step }),
                Arrival::Fault { step, note, detail } => {
                    tx.send(Inbound::Fault { step, note, detail })
                }
                Arrival::Token { .. } => Ok(()),
            };
        });
        Ok(self
            .transport
            .subscribe(&topic.pattern(&self.run), deliver)?)
    }

    /// Subscribe to a key expression and handle each frame on the transport's thread (no
    /// hand-over to the node's thread: the cheapest path for a node that only stores data).
    pub fn subscribe_with<F>(&mut self, keyexpr: &str, handler: F) -> Result<(), BusError>
    where
        F: Fn(&Frame) + Send + Sync + 'static,
    {
        let deliver: Deliver = Arc::new(move |a| {
            if let Arrival::Frame(f) = a {
                handler(&f);
            }
        });
        Ok(self.transport.subscribe(keyexpr, deliver)?)
    }

    /// Watch every liveliness token of the run (the ones already there first).
    pub fn watch_liveliness(&mut self) -> Result<(), BusError> {
        let tx = self.tx.clone();
        let deliver: Deliver = Arc::new(move |a| {
            if let Arrival::Token { key, alive } = a {
                let _ = tx.send(Inbound::Token { key, alive });
            }
        });
        let keyexpr = format!("{}**", self.run.prefix());
        Ok(self.transport.watch_tokens(&keyexpr, deliver)?)
    }

    /// Declare this node alive (after all its subscriptions), with its incarnation: every
    /// node that sees `incarnation/<node>/<id>` declares `seen/<self>/<node>/<id>`, so a
    /// restarted node's peers can be known to have its subscriptions (a peer's declarations
    /// come before its tokens), not only its predecessor's.
    pub fn declare_alive(&mut self) -> Result<(), BusError> {
        let cache = self.cache.clone();
        let incarnation = self.ledger.incarnation();
        let answer: Responder = Arc::new(move |request| {
            let req: protocol::CacheRequest = protocol::decode(request).ok()?;
            let reply = lock(&cache).answer(&req, incarnation);
            protocol::encode(&reply).ok()
        });
        self.transport.serve(&self.run.cache(self.node), answer)?;
        let key = self.run.alive(self.node);
        self.transport.declare_token(&key)?;
        let inc = self.run.token(&Token::Incarnation(self.node, incarnation));
        Ok(self.transport.declare_token(&inc)?)
    }

    /// The incarnation id of `node`'s process alive now, as far as this node knows.
    pub fn incarnation_of(&self, node: Node) -> Option<u64> {
        self.ledger.incarnation_of(node)
    }

    /// Does `a` see the process of `b` alive now (not an earlier one)?
    pub fn sees_incarnation(&self, a: Node, b: Node) -> bool {
        self.ledger.sees_incarnation(a, b)
    }

    /// Record a liveliness change in the ledger and declare or withdraw this node's `link/`
    /// and `seen/` tokens as it answers, so that the tokens always say what this node sees
    /// now: after a partition a peer's mesh wait ends only once the links are back, not on
    /// the tokens of before. Returns how the token changed who is alive.
    fn note_token(&mut self, key: &str, alive: bool) -> Result<Option<Presence>, BusError> {
        let Some(token) = self.run.parse_token(key) else {
            return Ok(None);
        };
        let (change, answers) = self.ledger.note(token, alive);
        for (t, declare) in answers {
            let key = self.run.token(&t);
            if declare {
                self.transport.declare_token(&key)?;
            } else {
                self.transport.undeclare_token(&key)?;
            }
        }
        Ok(change)
    }

    /// Is `node` alive as far as this node knows?
    pub fn is_alive(&self, node: Node) -> bool {
        self.ledger.is_alive(node)
    }

    /// Nodes seen alive at some point of this run (this one included).
    pub fn nodes_seen(&self) -> impl Iterator<Item = Node> + '_ {
        self.ledger.nodes_seen()
    }

    /// How long `node` has been gone (its last process left and none came back).
    pub fn gone_for(&self, node: Node) -> Option<Duration> {
        self.ledger.gone_for(node)
    }

    /// For a sink: the producing nodes seen in the run whose `Done` is not in `done`.
    pub fn without_done(&self, done: &BTreeSet<Node>) -> Vec<Node> {
        self.nodes_seen()
            .filter(|n| !n.is_sink() && !done.contains(n))
            .collect()
    }

    /// For a sink: the nodes whose `Done` is still worth waiting for — without one, and
    /// alive or gone for less than [`PlantWatch::GRACE`] (the token and the last data travel
    /// on different queues).
    pub fn dones_due(&self, done: &BTreeSet<Node>) -> Vec<Node> {
        self.without_done(done)
            .into_iter()
            .filter(|&n| self.gone_for(n).is_none_or(|d| d < PlantWatch::GRACE))
            .collect()
    }

    /// Links missing for a full mesh among `nodes` (pairs `a → b` where a has not seen b).
    pub fn missing_links(&self, nodes: &[Node]) -> Vec<(Node, Node)> {
        self.ledger.missing_links(nodes)
    }

    /// `; <what the transport sees>` for a timeout's error, or nothing.
    fn network_hint(&self) -> String {
        self.transport
            .diagnose(&self.run)
            .map(|h| format!("; {h}"))
            .unwrap_or_default()
    }

    fn missing_peers(&self, missing: &[(Node, Node)], timeout: Duration) -> BusError {
        let absent: BTreeSet<Node> = missing
            .iter()
            .flat_map(|&(a, b)| [a, b])
            .filter(|&n| n != self.node && !self.is_alive(n))
            .collect();
        let (nodes, keys) = if absent.is_empty() {
            let pairs: Vec<String> = missing.iter().map(|(a, b)| format!("{a} → {b}")).collect();
            let keys: Vec<String> = missing
                .iter()
                .map(|&(a, b)| self.run.token(&Token::Link(a, b)))
                .collect();
            (
                format!("nodes to see each other ({})", pairs.join(", ")),
                keys.join(", "),
            )
        } else {
            let names: Vec<&str> = absent.iter().map(|n| n.name()).collect();
            let keys: Vec<String> = absent.iter().map(|&n| self.run.alive(n)).collect();
            (
                format!("missing nodes: {}", names.join(", ")),
                keys.join(", "),
            )
        };
        let hint = self.network_hint();
        BusError::MissingPeers {
            secs: timeout.as_secs_f64(),
            run: self.run.to_string(),
            nodes,
            keys,
            hint,
        }
    }

    /// Wait until every pair of `nodes` sees each other (the start barrier). Data that
    /// arrives meanwhile is handed to `other`, which returns false to stop waiting (a stop
    /// request). Returns true once the mesh is complete, false if `other` stopped the wait.
    pub fn wait_for_mesh(
        &mut self,
        nodes: &[Node],
        timeout: Duration,
        mut other: impl FnMut(Incoming) -> bool,
    ) -> Result<bool, BusError> {
        let deadline = Instant::now() + timeout;
        loop {
            let missing = self.missing_links(nodes);
            if missing.is_empty() {
                return Ok(true);
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(self.missing_peers(&missing, timeout));
            }
            if let Some(item) = self.recv_timeout(deadline - now)? {
                if !other(item) {
                    return Ok(false);
                }
            }
        }
    }

    /// Next inbox item, waiting at most `timeout`. Liveliness tokens are noted on the way
    /// (link tokens declared); bytes that do not decode, or belong to another run, are
    /// counted, published as a `decode_error` event and skipped.
    pub fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<Incoming>, BusError> {
        if let Some(node) = self.came_next.take() {
            return Ok(Some(Incoming::Node { node, alive: true }));
        }
        // A zero timeout (a drain) reads no clock.
        let deadline = (!timeout.is_zero()).then(|| Instant::now() + timeout);
        loop {
            let Some(item) = self.next_inbound(deadline) else {
                return Ok(None);
            };
            match item {
                Inbound::Token { key, alive } => {
                    return Ok(Some(match self.note_token(&key, alive)? {
                        Some(Presence::Node { node, alive }) => Incoming::Node { node, alive },
                        Some(Presence::Replaced { node }) => {
                            self.came_next = Some(node);
                            Incoming::Node { node, alive: false }
                        }
                        None => Incoming::Token { key, alive },
                    }));
                }
                Inbound::Data(f, arrived_ns) => {
                    if let Some(item) = self.decode(&f, arrived_ns)? {
                        return Ok(Some(item));
                    }
                }
                Inbound::Lost { topic, from, step } => {
                    return Ok(Some(Incoming::Lost { topic, from, step }));
                }
                Inbound::Fault { step, note, detail } => {
                    let t = step as f64 * self.h;
                    self.fault_event(step, t, note, detail)?;
                }
            }
            // Bytes that did not decode were skipped: look again, unless the time is up
            // (a zero timeout drains what is queued).
            if deadline.is_some_and(|d| Instant::now() >= d) {
                return Ok(None);
            }
        }
    }

    /// The next item of the inbox, waiting until `deadline` (`None`: only what is queued).
    /// Where loops take turns on this thread ([`coop::active`]): polled, with a turn for the
    /// others ([`coop::idle`]) between two looks, and the clock read only when a look found
    /// nothing after a turn. Otherwise polled for up to [`Bus::SPIN`] first when the transport
    /// spins (a yield between two looks lets the other threads run), then blocking for the
    /// rest.
    fn next_inbound(&self, deadline: Option<Instant>) -> Option<Inbound> {
        let first = self.rx.try_recv();
        let Some(until) = deadline else {
            return first.ok().inspect(|_| coop::moved());
        };
        match first {
            Ok(item) => {
                coop::moved();
                return Some(item);
            }
            Err(TryRecvError::Disconnected) => return None,
            Err(TryRecvError::Empty) => {}
        }
        if coop::active() {
            // Node loops taking turns on this thread: where this one would block, the others
            // go on (a loop suspends; the root gives them turns).
            loop {
                coop::idle(until);
                match self.rx.try_recv() {
                    Ok(item) => {
                        coop::moved();
                        return Some(item);
                    }
                    Err(TryRecvError::Disconnected) => return None,
                    Err(TryRecvError::Empty) => {}
                }
                if Instant::now() >= until {
                    // The wait ended: that is a move too (the loop goes on).
                    coop::moved();
                    return None;
                }
            }
        }
        if self.spin {
            let spin_until = until.min(Instant::now() + Self::SPIN);
            loop {
                match self.rx.try_recv() {
                    Ok(item) => return Some(item),
                    Err(TryRecvError::Disconnected) => return None,
                    Err(TryRecvError::Empty) => {}
                }
                if Instant::now() >= spin_until {
                    break;
                }
                std::thread::yield_now();
            }
        }
        // Timed out or disconnected (the bus holds a sender: only at its end): nothing.
        self.rx
            .recv_timeout(until.saturating_duration_since(Instant::now()))
            .ok()
    }

    /// Every inbox item already queued, without waiting.
    pub fn drain(&mut self) -> Result<Vec<Incoming>, BusError> {
        let mut out = Vec::new();
        while let Some(item) = self.recv_timeout(Duration::ZERO)? {
            out.push(item);
        }
        Ok(out)
    }

    /// Decode a frame of a subscribed topic that arrived at `arrived_ns`; `None` (counted,
    /// published as an event) if it does not decode or belongs to another run.
    fn decode(&mut self, f: &Frame, arrived_ns: u64) -> Result<Option<Incoming>, BusError> {
        let problem = match f.route(&self.run) {
            None => format!("{}: not a data key of run {}", f.key, self.run),
            Some((topic, from)) => match Data::decode(topic, &f.payload) {
                Ok(data) if data.header().0 == self.run.as_str() => {
                    if let (Data::Checkpoint(e), Some(slot)) = (&data, &self.checkpoint) {
                        let mut newest = lock(slot);
                        if newest.as_ref().is_none_or(|(k, _)| e.step >= *k) {
                            *newest = Some((e.step, f.payload.to_vec()));
                        }
                    }
                    self.note_receipt(&data, from, arrived_ns);
                    return Ok(Some(Incoming::Data { from, data }));
                }
                Ok(data) => format!("message for run {} on {}", data.header().0, f.key),
                Err(e) => format!("{}: {e}", f.key),
            },
        };
        self.decode_errors += 1;
        // Counted either way; an event that cannot go out must not end the node.
        let _ = self.event(EventKind::DecodeError, 0, 0.0, problem);
        Ok(None)
    }

    /// Note when a message of the loop (measurement, estimate, command) was received and
    /// taken; publish the receipts once a batch is full. Nothing after the `Done` tally.
    fn note_receipt(&mut self, data: &Data, from: Node, arrived_ns: u64) {
        let topic = data.topic();
        if self.tallied || !matches!(topic, Topic::Measurement | Topic::Estimate | Topic::Command) {
            return;
        }
        let Some(receipts) = self.receipts.as_mut() else {
            return;
        };
        let (_, seq, step, t) = data.header();
        if step >= self.newest_received.0 {
            self.newest_received = (step, t);
        }
        receipts.push(protocol::Receipt {
            topic,
            from,
            sender: data.sender(),
            seq,
            step,
            arrived_ns,
            taken_ns: wall_ns(),
        });
        if receipts.len() >= self.receipts_batch {
            // A batch that cannot go out is not counted (the tally counts what went out):
            // the node's next publication meets the same transport error.
            let _ = self.publish_receipts();
        }
    }

    /// Publish receipts only when asked ([`Bus::publish_receipts`], and at the end), not per
    /// batch: for a plant that a successor may replace from its checkpoint, which publishes
    /// them just before each checkpoint.
    pub fn receipts_at_checkpoints(&mut self) {
        self.receipts_batch = usize::MAX;
    }

    /// Publish the receipts held (at the step of the newest), if any.
    pub fn publish_receipts(&mut self) -> Result<(), BusError> {
        let Some(entries) = self.receipts.as_mut().filter(|r| !r.is_empty()) else {
            return Ok(());
        };
        let entries = std::mem::replace(entries, Vec::with_capacity(Self::RECEIPTS_BATCH));
        let body = protocol::Receipts {
            host: self.host.clone(),
            entries,
        };
        let (step, t) = self.newest_received;
        self.publish(step, t, &body)
    }

    fn key_of(&mut self, topic: Topic) -> Result<(Arc<str>, u64), BusError> {
        if let Some(publisher) = topic.publisher() {
            if publisher != self.node {
                return Err(BusError::NotPublisher {
                    node: self.node,
                    topic,
                    publisher,
                });
            }
        }
        let entry = self
            .keys
            .entry(topic)
            .or_insert_with(|| (topic.key(&self.run, self.node).into(), 0));
        Ok((entry.0.clone(), entry.1))
    }

    /// Prepare publishing a topic (so the first message goes out fast).
    pub fn advertise(&mut self, topic: Topic) -> Result<(), BusError> {
        let key = topic.key(&self.run, self.node);
        Ok(self.transport.advertise(&key)?)
    }

    /// Publish a message for step k at t_k on its topic.
    pub fn publish<M: Message>(&mut self, step: u64, t: f64, body: &M) -> Result<(), BusError> {
        let (key, seq) = self.key_of(M::TOPIC)?;
        let env = Envelope {
            wire_version: WIRE_VERSION,
            run_id: self.run.to_string(),
            seq,
            step,
            t,
            wall_ns: wall_ns(),
            sender: self.numbering,
            body,
        };
        let payload = Bytes::from(env.to_bytes()?);
        if M::TOPIC != Topic::Done {
            lock(&self.cache).keep(M::TOPIC, seq, step, &payload);
        }
        self.transport.put(Frame { key, payload })?;
        // Numbered only once it went out: the `Done` tally counts what was published.
        if let Some(entry) = self.keys.get_mut(&M::TOPIC) {
            entry.1 += 1;
        }
        Ok(())
    }

    /// Publish an event of this node on `cosim/<run>/events/<node>`.
    pub fn event(
        &mut self,
        kind: EventKind,
        step: u64,
        t: f64,
        detail: impl Into<String>,
    ) -> Result<(), BusError> {
        self.publish_event(step, t, kind, detail.into(), None, None)
    }

    /// Publish an event of this node about node `about` (one that left or joined).
    pub fn event_about(
        &mut self,
        kind: EventKind,
        about: Node,
        step: u64,
        t: f64,
        detail: impl Into<String>,
    ) -> Result<(), BusError> {
        self.publish_event(step, t, kind, detail.into(), None, Some(about))
    }

    /// Publish a `fault` event with its typed note (`detail` is for people).
    pub fn fault_event(
        &mut self,
        step: u64,
        t: f64,
        note: protocol::FaultNote,
        detail: String,
    ) -> Result<(), BusError> {
        self.publish_event(step, t, EventKind::Fault, detail, Some(note), None)
    }

    fn publish_event(
        &mut self,
        step: u64,
        t: f64,
        kind: EventKind,
        detail: String,
        fault: Option<protocol::FaultNote>,
        about: Option<Node>,
    ) -> Result<(), BusError> {
        if self.tallied {
            // After the Done tally: an event now would be one the tally does not count.
            return Ok(());
        }
        let ev = Event {
            kind,
            node: self.node,
            detail,
            fault,
            about,
        };
        self.publish(step, t, &ev)
    }

    /// What this node has published so far, per key.
    pub fn tally(&self) -> Done {
        Done {
            published: self
                .keys
                .iter()
                .filter(|(t, _)| **t != Topic::Done)
                .map(|(t, (_, n))| KeyCount {
                    key: t.key_suffix(self.node),
                    messages: *n,
                })
                .collect(),
            faults: self.faults.applied(),
        }
    }

    /// Whose numbering this process's envelopes carry (their `sender`).
    pub fn numbering(&self) -> u64 {
        self.numbering
    }

    /// Go on with the numbering of sender `numbering` (a process before this one) and its
    /// tally of `faults_applied`, holding `envelope` (of `topic`, step `step`, number `seq`)
    /// as if published.
    pub fn take_over(
        &mut self,
        numbering: u64,
        faults_applied: u64,
        topic: Topic,
        seq: u64,
        step: u64,
        envelope: &[u8],
    ) {
        self.numbering = numbering;
        self.faults.count_on_from(faults_applied);
        let mut cache = lock(&self.cache);
        cache.numbering = Some(numbering);
        cache.keep(topic, seq, step, &Bytes::copy_from_slice(envelope));
    }

    /// Go on numbering each key from `sent` messages (a [`Done`] tally of the process this
    /// one takes over from): its sequence numbers and its tally continue that process's.
    pub fn continue_numbering(&mut self, sent: &[KeyCount]) {
        for c in sent {
            if let Some((topic, from)) = Topic::parse_suffix(&c.key) {
                if from == self.node {
                    let key = topic.key(&self.run, self.node);
                    self.keys.insert(topic, (key.into(), c.messages));
                }
            }
        }
    }

    /// End this node's part of the run: publish its [`Done`] tally (step `step`, t `t`), wait
    /// until every sink seen in the run has left or `linger` passed, then close. Returns the
    /// sinks still there when it closed.
    pub fn finish(mut self, step: u64, t: f64, linger: Duration) -> Result<Vec<Node>, BusError> {
        // The tally counts every event this process publishes, and nothing goes out after
        // it: the fault layer applies no more faults, the notices already queued become
        // events now (a node that stopped reading its inbox, such as a plant whose
        // controller was killed, still has them), and later ones are not published. The
        // same reading notes the liveliness changes already queued: which sinks are there.
        self.faults.seal();
        let _ = self.drain()?;
        let _ = self.publish_receipts();
        let done = self.tally();
        let published = self.publish(step, t, &done);
        self.tallied = true;
        let deadline = Instant::now() + linger;
        let sinks = |bus: &Bus| -> Vec<Node> {
            Node::ALL
                .into_iter()
                .filter(|&n| n != bus.node && n.is_sink() && bus.is_alive(n))
                .collect()
        };
        while published.is_ok() && !sinks(&self).is_empty() && Instant::now() < deadline {
            // Everything but liveliness is of no interest any more.
            let _ = self.recv_timeout(Self::LINGER_POLL)?;
        }
        let left = sinks(&self);
        self.close();
        published.map(|_| left)
    }

    /// Serve the scenario text on `cosim/<run>/scenario`.
    pub fn serve_scenario(&mut self, text: &protocol::ScenarioText) -> Result<(), BusError> {
        let bytes = encode(text)?;
        let key = self.run.scenario();
        Ok(self
            .transport
            .serve(&key, Arc::new(move |_| Some(bytes.clone())))?)
    }

    /// Keep the newest plant checkpoint that arrives and serve it on
    /// `cosim/<run>/checkpoint` (the launcher does, for the plant it starts again).
    pub fn serve_checkpoints(&mut self) -> Result<(), BusError> {
        self.subscribe(Topic::Checkpoint)?;
        let slot = Arc::new(Mutex::new(None::<(u64, Vec<u8>)>));
        self.checkpoint = Some(slot.clone());
        let key = self.run.checkpoint();
        Ok(self.transport.serve(
            &key,
            Arc::new(move |_| lock(&slot).as_ref().map(|(_, b)| b.clone())),
        )?)
    }

    /// The step of the newest checkpoint this node keeps ([`Bus::serve_checkpoints`]).
    pub fn newest_checkpoint(&self) -> Option<u64> {
        self.checkpoint
            .as_ref()
            .and_then(|slot| lock(slot).as_ref().map(|(k, _)| *k))
    }

    /// The newest checkpoint this node keeps, decoded ([`Bus::serve_checkpoints`]).
    pub fn newest_checkpoint_envelope(&self) -> Option<Envelope<protocol::Checkpoint>> {
        let slot = self.checkpoint.as_ref()?;
        let bytes = lock(slot).as_ref().map(|(_, b)| b.clone())?;
        protocol::decode_envelope(&bytes).ok()
    }

    /// Answer [`protocol::RecordedRequest`]s with `answer`: on `cosim/<run>/recorded` for the
    /// recorder (what its recording holds of a sender), on `cosim/<run>/traced` for the trace
    /// sink ([`protocol::RunId::held_by`]). A request that does not decode gets no answer.
    pub fn serve_recorded(
        &mut self,
        answer: impl Fn(&protocol::RecordedRequest) -> protocol::RecordedReply + Send + Sync + 'static,
    ) -> Result<(), BusError> {
        let key = self.run.held_by(self.node);
        Ok(self.transport.serve(
            &key,
            Arc::new(move |bytes| {
                let req: protocol::RecordedRequest = protocol::decode(bytes).ok()?;
                encode(&answer(&req)).ok()
            }),
        )?)
    }

    /// Ask the recorder what its recording holds of `req` ([`Bus::serve_recorded`]); `None`
    /// if no recorder answered within `timeout`.
    pub fn ask_recorded(
        &mut self,
        req: &protocol::RecordedRequest,
        timeout: Duration,
    ) -> Result<Option<protocol::RecordedReply>, BusError> {
        self.ask_held(Node::Recorder, req, timeout)
    }

    /// Ask the sink `sink` (recorder or trace sink) what it holds of `req`
    /// ([`Bus::serve_recorded`]); `None` if it did not answer within `timeout`.
    fn ask_held(
        &mut self,
        sink: Node,
        req: &protocol::RecordedRequest,
        timeout: Duration,
    ) -> Result<Option<protocol::RecordedReply>, BusError> {
        let key = self.run.held_by(sink);
        match self.transport.query(&key, &encode(req)?, timeout)? {
            Some(bytes) => Ok(Some(protocol::decode(&bytes)?)),
            None => Ok(None),
        }
    }

    /// Ask the sink `sink`, if it is there, how many of the messages this process published
    /// so far it has not received (`want`: [`protocol::RecordedWant`]); `None`: no such sink,
    /// or no answer within `timeout`.
    fn ask_sink_about_self(
        &mut self,
        sink: Node,
        want: protocol::RecordedWant,
        timeout: Duration,
    ) -> Option<u64> {
        if !self.is_alive(sink) {
            return None;
        }
        let req = protocol::RecordedRequest {
            numbering: self.numbering,
            counts: self.tally().published,
            want,
        };
        self.ask_held(sink, &req, timeout)
            .ok()
            .flatten()
            .map(|r| r.missing)
    }

    /// How far the sink `sink` (recorder or trace sink) lags behind this process: how many of
    /// the messages it published have not reached it yet (in flight, queued, or lost on the
    /// wire and not repaired yet; the trace sink adds the holes it is still repairing in the
    /// others' messages). Nothing becomes due. `None`: no such sink, or no answer within
    /// `timeout`. (The lockstep plant's flow control.)
    pub fn sink_lag(&mut self, sink: Node, timeout: Duration) -> Option<u64> {
        self.ask_sink_about_self(sink, protocol::RecordedWant::Count, timeout)
    }

    /// Before this process ends without its `Done` (a crash it noticed itself): wait until the
    /// recorder, if there is one, holds every message this process published (asked on
    /// `cosim/<run>/recorded` with its tally, so that the recorder's repair fetches the rest
    /// from this process's cache meanwhile), for at most `timeout`. Returns how many are still
    /// missing (`None`: no recorder answered).
    pub fn settle_with_recorder(&mut self, timeout: Duration) -> Option<u64> {
        let mut missing = None;
        let _ = self.retry(timeout, |bus| {
            if !bus.is_alive(Node::Recorder) {
                return Ok(Some(()));
            }
            missing = bus.ask_sink_about_self(
                Node::Recorder,
                protocol::RecordedWant::Due,
                Self::QUERY_TIMEOUT,
            );
            Ok((missing == Some(0)).then_some(()))
        });
        missing
    }

    /// `attempt` until it gives a value or `timeout` is up, [`Bus::QUERY_RETRY`] apart (an
    /// error ends it at once); `Ok(None)`: time ran out.
    fn retry<T>(
        &mut self,
        timeout: Duration,
        mut attempt: impl FnMut(&mut Bus) -> Result<Option<T>, BusError>,
    ) -> Result<Option<T>, BusError> {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if let Some(v) = attempt(self)? {
                return Ok(Some(v));
            }
            coop::pause(Self::QUERY_RETRY);
        }
        Ok(None)
    }

    /// Fetch the newest plant checkpoint from the run's queryable, retrying until `timeout`
    /// (or until one of step `at_least` or later is served); with its bytes as published.
    pub fn fetch_checkpoint(
        &mut self,
        at_least: u64,
        timeout: Duration,
    ) -> Result<(Envelope<protocol::Checkpoint>, Vec<u8>), BusError> {
        let key = self.run.checkpoint();
        let got = self.retry(timeout, |bus| {
            let Some(bytes) = bus.transport.query(&key, &[], Self::QUERY_TIMEOUT)? else {
                return Ok(None);
            };
            let env: Envelope<protocol::Checkpoint> = protocol::decode_envelope(&bytes)?;
            Ok((env.step >= at_least).then_some((env, bytes)))
        })?;
        got.ok_or_else(|| BusError::NoCheckpoint {
            key,
            secs: timeout.as_secs_f64(),
            hint: self.network_hint(),
        })
    }

    /// Ask `node`'s publication cache for `req` ([`cache`]); `None` if it did not answer
    /// within `timeout`.
    pub fn query_cache(
        &mut self,
        node: Node,
        req: &protocol::CacheRequest,
        timeout: Duration,
    ) -> Result<Option<protocol::CacheReply>, BusError> {
        let key = self.run.cache(node);
        match self.transport.query(&key, &encode(req)?, timeout)? {
            Some(bytes) => Ok(Some(protocol::decode(&bytes)?)),
            None => Ok(None),
        }
    }

    /// Fetch the scenario from the run's queryable, retrying until `timeout`.
    pub fn fetch_scenario(
        &mut self,
        timeout: Duration,
    ) -> Result<protocol::ScenarioText, BusError> {
        let key = self.run.scenario();
        let got = self.retry(timeout, |bus| {
            match bus.transport.query(&key, &[], Self::QUERY_TIMEOUT)? {
                Some(bytes) => Ok(Some(protocol::decode(&bytes)?)),
                None => Ok(None),
            }
        })?;
        got.ok_or_else(|| BusError::NoScenario {
            key,
            secs: timeout.as_secs_f64(),
            hint: self.network_hint(),
        })
    }

    /// The transport is closed ([`Bus::close`]).
    pub fn is_closed(&self) -> bool {
        self.closed
    }

    /// Close the transport (flushes what was published; withdraws this node's tokens).
    pub fn close(&mut self) {
        if !self.closed {
            self.closed = true;
            self.transport.close();
        }
    }
}

impl Drop for Bus {
    fn drop(&mut self) {
        self.close();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{Command, Measurement, Truth};

    fn pair() -> (Bus, Bus) {
        let net = MemoryNetwork::new();
        let run = RunId::new("bus-test").unwrap();
        let plant = Bus::new(Box::new(net.transport()), run.clone(), Node::Plant);
        let ctrl = Bus::new(Box::new(net.transport()), run, Node::Controller);
        (plant, ctrl)
    }

    #[test]
    fn publish_takes_the_topic_from_the_type_and_numbers_each_key() {
        let (mut plant, mut ctrl) = pair();
        ctrl.subscribe(Topic::Measurement).unwrap();
        ctrl.subscribe(Topic::Truth).unwrap();
        for k in 0..3 {
            plant
                .publish(k, 0.05 * k as f64, &Measurement::default())
                .unwrap();
        }
        plant.publish(2, 0.1, &Truth::default()).unwrap();
        let got = ctrl.drain().unwrap();
        let seqs: Vec<(Topic, u64, u64)> = got
            .iter()
            .map(|i| match i {
                Incoming::Data { from, data } => {
                    assert_eq!(*from, Node::Plant);
                    (data.topic(), data.header().1, data.header().2)
                }
                other => panic!("{other:?}"),
            })
            .collect();
        assert_eq!(
            seqs,
            vec![
                (Topic::Measurement, 0, 0),
                (Topic::Measurement, 1, 1),
                (Topic::Measurement, 2, 2),
                (Topic::Truth, 0, 2)
            ]
        );
        let done = plant.tally();
        assert_eq!(
            done.published,
            vec![
                KeyCount {
                    key: "plant/measurement".into(),
                    messages: 3
                },
                KeyCount {
                    key: "plant/truth".into(),
                    messages: 1
                }
            ]
        );
    }

    #[test]
    fn a_node_cannot_publish_another_nodes_topic() {
        let (mut plant, _) = pair();
        let err = plant.publish(0, 0.0, &Command::default()).unwrap_err();
        assert_eq!(
            err.to_string(),
            "node plant may not publish Command: only controller does"
        );
    }

    #[test]
    fn garbage_and_foreign_runs_are_counted_not_delivered() {
        let net = MemoryNetwork::new();
        let run = RunId::new("a").unwrap();
        let mut ctrl = Bus::new(Box::new(net.transport()), run.clone(), Node::Controller);
        ctrl.subscribe(Topic::Measurement).unwrap();
        let mut raw = net.transport();
        let key = Topic::Measurement.key(&run, Node::Plant);
        raw.put(Frame {
            key: key.as_str().into(),
            payload: vec![1, 2, 3].into(),
        })
        .unwrap();
        let mut other = Bus::new(
            Box::new(net.transport()),
            RunId::new("b").unwrap(),
            Node::Plant,
        );
        other.publish(0, 0.0, &Measurement::default()).unwrap();
        let bytes = {
            // A valid message of run b, put on run a's key.
            let (tx, rx) = mpsc::channel();
            let mut spy = net.transport();
            spy.subscribe(
                "cosim/b/**",
                Arc::new(move |a| {
                    let _ = tx.send(a);
                }),
            )
            .unwrap();
            other.publish(1, 0.05, &Measurement::default()).unwrap();
            match rx.try_recv().unwrap() {
                Arrival::Frame(f) => f.payload,
                other => panic!("{other:?}"),
            }
        };
        raw.put(Frame {
            key: key.into(),
            payload: bytes,
        })
        .unwrap();
        assert!(ctrl.drain().unwrap().is_empty());
        assert_eq!(ctrl.decode_errors, 2);
    }

    #[test]
    fn a_sink_knows_whose_done_is_still_due() {
        let net = MemoryNetwork::new();
        let run = RunId::new("due").unwrap();
        let mut sink = Bus::new(Box::new(net.transport()), run.clone(), Node::Recorder);
        sink.watch_liveliness().unwrap();
        let mut plant = Bus::new(Box::new(net.transport()), run.clone(), Node::Plant);
        let mut obs = Bus::new(Box::new(net.transport()), run.clone(), Node::Observer);
        let mut trace = Bus::new(Box::new(net.transport()), run, Node::Trace);
        for b in [&mut plant, &mut obs, &mut trace] {
            b.declare_alive().unwrap();
        }
        sink.drain().unwrap();
        let none = BTreeSet::new();
        // Sinks are never due; the two producers are.
        assert_eq!(sink.dones_due(&none), vec![Node::Plant, Node::Observer]);
        let done: BTreeSet<Node> = [Node::Observer].into();
        assert_eq!(sink.dones_due(&done), vec![Node::Plant]);
        // A producer that left is still due for the grace period, and named as without one.
        plant.close();
        sink.drain().unwrap();
        assert!(sink
            .gone_for(Node::Plant)
            .is_some_and(|d| d < PlantWatch::GRACE));
        assert_eq!(sink.dones_due(&done), vec![Node::Plant]);
        assert_eq!(sink.without_done(&done), vec![Node::Plant]);
        assert_eq!(sink.gone_for(Node::Observer), None);
    }

    /// A restart whose new process is seen before the old one goes (the two share the
    /// `alive/` key): the watcher is told the old one left and the new one came, as in the
    /// other order, and keeps its link to the node throughout.
    #[test]
    fn a_restart_seen_new_process_first_is_told_as_left_then_came() {
        let net = MemoryNetwork::new();
        let run = RunId::new("handover").unwrap();
        let mut rec = Bus::new(Box::new(net.transport()), run.clone(), Node::Recorder);
        rec.watch_liveliness().unwrap();
        rec.declare_alive().unwrap();
        let plant_news = |b: &mut Bus| -> Vec<bool> {
            b.drain()
                .unwrap()
                .into_iter()
                .filter_map(|i| match i {
                    Incoming::Node {
                        node: Node::Plant,
                        alive,
                    } => Some(alive),
                    _ => None,
                })
                .collect()
        };
        let mut old = Bus::new(Box::new(net.transport()), run.clone(), Node::Plant);
        old.declare_alive().unwrap();
        assert_eq!(plant_news(&mut rec), [true]);
        // The new process: a later start time, so a larger incarnation.
        std::thread::sleep(Duration::from_millis(2));
        let mut new = Bus::new(Box::new(net.transport()), run.clone(), Node::Plant);
        new.declare_alive().unwrap();
        assert!(plant_news(&mut rec).is_empty());
        assert_eq!(
            rec.incarnation_of(Node::Plant),
            Some(new.ledger.incarnation())
        );
        old.close();
        assert_eq!(plant_news(&mut rec), [false, true]);
        assert!(rec.is_alive(Node::Plant) && rec.ledger.linked(Node::Recorder, Node::Plant));
        assert_eq!(rec.gone_for(Node::Plant), None);
        // Then the new one goes: the node left.
        new.close();
        assert_eq!(plant_news(&mut rec), [false]);
        assert!(!rec.is_alive(Node::Plant) && !rec.ledger.linked(Node::Recorder, Node::Plant));
    }

    /// The link and seen tokens say what a node sees now: withdrawn when the peer goes (a
    /// partition, a kill), declared again when it is back, so a mesh wait after a partition
    /// does not end on the tokens of before.
    #[test]
    fn link_tokens_follow_the_peer_away_and_back() {
        let net = MemoryNetwork::new();
        let run = RunId::new("links").unwrap();
        let mut plant = Bus::new(Box::new(net.transport()), run.clone(), Node::Plant);
        let mut ctrl = Bus::new(Box::new(net.transport()), run.clone(), Node::Controller);
        let mut rec = Bus::new(Box::new(net.transport()), run.clone(), Node::Recorder);
        for b in [&mut plant, &mut ctrl, &mut rec] {
            b.watch_liveliness().unwrap();
            b.declare_alive().unwrap();
        }
        for b in [&mut ctrl, &mut rec, &mut plant] {
            b.drain().unwrap();
        }
        plant.drain().unwrap();
        let all = [Node::Plant, Node::Controller, Node::Recorder];
        assert_eq!(plant.missing_links(&all), vec![]);
        assert!(plant.sees_incarnation(Node::Controller, Node::Recorder));
        // The recorder goes: the controller withdraws its link and seen tokens for it.
        rec.close();
        ctrl.drain().unwrap();
        plant.drain().unwrap();
        assert!(!plant.ledger.linked(Node::Controller, Node::Recorder));
        assert!(!plant.sees_incarnation(Node::Controller, Node::Recorder));
        assert!(plant
            .missing_links(&all)
            .contains(&(Node::Controller, Node::Recorder)));
        // A recorder again: the tokens come back once the controller has seen it.
        let mut rec = Bus::new(Box::new(net.transport()), run, Node::Recorder);
        rec.watch_liveliness().unwrap();
        rec.declare_alive().unwrap();
        rec.drain().unwrap();
        ctrl.drain().unwrap();
        plant.drain().unwrap();
        assert_eq!(plant.missing_links(&all), vec![]);
        assert!(plant.sees_incarnation(Node::Controller, Node::Recorder));
    }

    #[test]
    fn finish_waits_for_the_sinks_and_publishes_the_tally() {
        let net = MemoryNetwork::new();
        let run = RunId::new("fin").unwrap();
        let mut plant = Bus::new(Box::new(net.transport()), run.clone(), Node::Plant);
        let mut trace = Bus::new(Box::new(net.transport()), run.clone(), Node::Trace);
        trace.subscribe(Topic::Done).unwrap();
        trace.watch_liveliness().unwrap();
        trace.declare_alive().unwrap();
        plant.watch_liveliness().unwrap();
        plant.declare_alive().unwrap();
        plant.publish(0, 0.0, &Measurement::default()).unwrap();
        let sink = std::thread::spawn(move || {
            // Leaves on the plant's Done.
            loop {
                if let Some(Incoming::Data {
                    data: Data::Done(d),
                    ..
                }) = trace.recv_timeout(Duration::from_secs(5)).unwrap()
                {
                    std::thread::sleep(Duration::from_millis(100));
                    trace.close();
                    return d.body;
                }
            }
        });
        let t0 = Instant::now();
        let left = plant.finish(1, 0.05, Duration::from_secs(5)).unwrap();
        assert!(left.is_empty(), "{left:?}");
        assert!(t0.elapsed() >= Duration::from_millis(100));
        let done = sink.join().unwrap();
        assert_eq!(done.published[0].messages, 1);
    }
}

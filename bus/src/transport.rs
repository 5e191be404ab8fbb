//! The seam between a node and the network.
//!
//! A [`Transport`] moves [`Frame`]s (a key expression and the bytes of one envelope) and
//! liveliness tokens, and nothing else: it does not know topics, steps or nodes. The
//! [`Bus`](crate::Bus) runs over one — [`ZenohTransport`](crate::ZenohTransport) for real
//! runs, [`MemoryTransport`](crate::MemoryTransport) for tests and in-memory runs.
//!
//! Every message a node sends passes [`Transport::put`] and every message it receives passes
//! the [`Deliver`] callback it subscribed with, so a transport wrapper around node R's
//! transport sees all of R's traffic in both directions: outgoing frames are R → anyone,
//! incoming ones are sender → R, where [`Frame::route`] reads the topic and the sender from
//! the key and [`Frame::header`] the step (and sequence number) from the envelope, without
//! decoding the body. That wrapper is where faults are injected (drop, delay by steps,
//! duplicate, corrupt, partition, and the value faults — bias, stuck, spikes, dropout of a field —
//! which decode the body, change it and encode it again); the node loops cannot tell it is
//! there.

use bytes::Bytes;
use protocol::{decode_header, CodecError, Header, Node, RunId, Topic};
use std::sync::Arc;
use std::time::Duration;

/// One message at the seam: where it is published and its bytes (a postcard envelope, or
/// anything a foreign peer put there). Both are shared, not copied, by a clone: one
/// published frame goes to every subscriber and into the publisher's cache.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    /// Full key expression, e.g. `cosim/<run>/controller/command`.
    pub key: Arc<str>,
    /// The bytes exactly as they cross the network.
    pub payload: Bytes,
}

impl Frame {
    /// Topic and sender of the frame, read from its key (`None` for a key that is not one of
    /// run `run`'s data keys).
    pub fn route(&self, run: &RunId) -> Option<(Topic, Node)> {
        Topic::parse(run, &self.key)
    }

    /// Envelope header (run id, seq, step, t) without decoding the body.
    pub fn header(&self) -> Result<Header, CodecError> {
        decode_header(&self.payload)
    }
}

/// What a transport hands to a subscription's callback.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Arrival {
    /// A message on a subscribed key expression.
    Frame(Frame),
    /// A liveliness token appeared (`alive`) or disappeared.
    Token { key: String, alive: bool },
    /// The fault layer took the message of step `step` on `topic` from `from` away (dropped, cut off,
    /// held back or corrupted): the receiver will not get it in time and goes on without it.
    Lost {
        topic: protocol::Topic,
        from: protocol::Node,
        step: u64,
    },
    /// The fault layer applied a fault to a message of step `step` (published as a `fault`
    /// event): which fault on which link, typed (`note`), and the same for people (`detail`).
    Fault {
        step: u64,
        note: protocol::FaultNote,
        detail: String,
    },
}

/// A subscription callback. It runs on the transport's own thread (zenoh's receive thread,
/// or the sender's thread in memory), so it must be quick: push into a channel, or store.
pub type Deliver = Arc<dyn Fn(Arrival) + Send + Sync>;

/// A queryable's answer to one query: the query's payload (empty when it carried none) →
/// the reply, or `None` for no reply. Runs on the transport's thread, like [`Deliver`].
pub type Responder = Arc<dyn Fn(&[u8]) -> Option<Vec<u8>> + Send + Sync>;

/// The transport failed: what it was doing and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{transport}: {what}: {reason}")]
pub struct TransportError {
    /// "zenoh", "memory", …
    pub transport: &'static str,
    pub what: String,
    pub reason: String,
}

/// Moves frames and liveliness tokens between nodes. Object safe: the bus holds a
/// `Box<dyn Transport>`, and a wrapper (a fault layer) holds another transport inside.
pub trait Transport: Send {
    /// Publish a frame on its key.
    fn put(&mut self, frame: Frame) -> Result<(), TransportError>;
    /// Prepare publishing on `key` (so the first message goes out fast).
    fn advertise(&mut self, key: &str) -> Result<(), TransportError>;
    /// Hand every frame published on `keyexpr` (zenoh syntax: `*` one chunk, `**` any) to
    /// `deliver`, as [`Arrival::Frame`].
    fn subscribe(&mut self, keyexpr: &str, deliver: Deliver) -> Result<(), TransportError>;
    /// Declare a liveliness token; it disappears when the transport closes.
    fn declare_token(&mut self, key: &str) -> Result<(), TransportError>;
    /// Withdraw the liveliness token(s) declared on `key` (none: nothing to do).
    fn undeclare_token(&mut self, key: &str) -> Result<(), TransportError>;
    /// Hand every liveliness token under `keyexpr` to `deliver` as [`Arrival::Token`], the
    /// ones already there first.
    fn watch_tokens(&mut self, keyexpr: &str, deliver: Deliver) -> Result<(), TransportError>;
    /// Answer queries on `key` with `answer`.
    fn serve(&mut self, key: &str, answer: Responder) -> Result<(), TransportError>;
    /// Ask `key` once, with `request` as the query's payload (empty: none); the first reply,
    /// or `None` if nobody answered within `timeout`.
    fn query(
        &mut self,
        key: &str,
        request: &[u8],
        timeout: Duration,
    ) -> Result<Option<Vec<u8>>, TransportError>;
    /// Withdraw tokens, subscriptions and queryables and close (flushing what was put).
    fn close(&mut self);
    /// What this transport sees of the network, for an error that says why nobody of run
    /// `run` answered (connected to nobody? other runs there?). `None`: nothing to add.
    fn diagnose(&self, _run: &RunId) -> Option<String> {
        None
    }
    /// Whether a node's inbox is better polled for a moment before it blocks: its peers are
    /// threads of this process (the memory transport), a hand-over comes microseconds after
    /// the put, and waking a blocked thread costs more than that.
    fn spins(&self) -> bool {
        false
    }
}

/// What [`Intercept`] does with one outgoing frame: send it (possibly changed), swallow it
/// (`Ok(None)`: lost on the wire, as a full queue or a closed link loses it), or fail the put.
pub type OnPut = Box<dyn FnMut(Frame) -> Result<Option<Frame>, TransportError> + Send>;

/// A transport that passes everything through to `inner` but hands each outgoing frame to
/// `on_put` first: losses and failures of the network below the bus, for tests (the fault
/// layer, by contrast, acts on what a node receives and publishes what it did).
pub struct Intercept {
    pub inner: Box<dyn Transport>,
    pub on_put: OnPut,
}

impl Transport for Intercept {
    fn put(&mut self, frame: Frame) -> Result<(), TransportError> {
        match (self.on_put)(frame)? {
            Some(frame) => self.inner.put(frame),
            None => Ok(()),
        }
    }
    fn advertise(&mut self, key: &str) -> Result<(), TransportError> {
        self.inner.advertise(key)
    }
    fn subscribe(&mut self, keyexpr: &str, deliver: Deliver) -> Result<(), TransportError> {
        self.inner.subscribe(keyexpr, deliver)
    }
    fn declare_token(&mut self, key: &str) -> Result<(), TransportError> {
        self.inner.declare_token(key)
    }
    fn undeclare_token(&mut self, key: &str) -> Result<(), TransportError> {
        self.inner.undeclare_token(key)
    }
    fn watch_tokens(&mut self, keyexpr: &str, deliver: Deliver) -> Result<(), TransportError> {
        self.inner.watch_tokens(keyexpr, deliver)
    }
    fn serve(&mut self, key: &str, answer: Responder) -> Result<(), TransportError> {
        self.inner.serve(key, answer)
    }
    fn query(
        &mut self,
        key: &str,
        request: &[u8],
        timeout: Duration,
    ) -> Result<Option<Vec<u8>>, TransportError> {
        self.inner.query(key, request, timeout)
    }
    fn close(&mut self) {
        self.inner.close()
    }
    fn diagnose(&self, run: &RunId) -> Option<String> {
        self.inner.diagnose(run)
    }
    fn spins(&self) -> bool {
        self.inner.spins()
    }
}

//! The transport of real runs: a zenoh session.
//!
//! QoS: every publisher uses `CongestionControl::Drop`, one priority (`Data`) and `express`
//! (no batching: the lockstep protocol is latency-bound). zenoh's TCP links are reliable and
//! ordered, and one priority keeps a node's messages in the order it put them (its last
//! measurement before its end of run, its `Done` last).
//!
//! Why `Drop` and not `Block`: zenoh pushes a message to its destinations one after another,
//! on the publisher's thread. With `Block`, one destination that stopped reading (a host cut
//! off by a partition) holds the publisher for up to `wait_before_close` (5 s), and its
//! healthy peers, hearing nothing for their lease, drop it (docs/deployment.md, "Partitions").
//! With `Drop`, a full queue towards that one destination costs one wait of
//! [`WAIT_BEFORE_DROP_US`](crate::session::WAIT_BEFORE_DROP_US) (zenoh then marks that
//! transport congested and drops at once until it drains), and the other destinations go on.
//! The queues are made deep ([`QUEUE_BATCHES`](crate::session::QUEUE_BATCHES) batches per
//! destination, then the TCP send buffer), so a live peer that only reads late loses nothing.
//!
//! Queries (the recorder's repair, the scenario and checkpoint fetches) and their replies use
//! `Drop` too, on priority `DataLow` (zenoh's default for them is `Block` on `Data`).
//! zenoh's TCP sockets linger at most 1 s on close (`TCP_LINGER_TIMEOUT` in
//! `.cargo/config.toml`; zenoh's own default of 10 s parks one of its two receive threads in
//! `close()` for that long when the peer is unreachable).

use crate::session::block_scheme;
use crate::transport::{Arrival, Deliver, Frame, Responder, Transport, TransportError};
use protocol::RunId;
use std::collections::HashMap;
use std::time::Duration;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::Queryable;
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

/// `Drop`, or `Block` under [`block_scheme`] (the cost benchmark's A/B).
fn congestion() -> CongestionControl {
    if block_scheme() {
        CongestionControl::Block
    } else {
        CongestionControl::Drop
    }
}

fn zerr(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> TransportError {
    let what = what.into();
    move |e| TransportError {
        transport: "zenoh",
        what,
        reason: e.to_string(),
    }
}

/// A zenoh session as a [`Transport`].
pub struct ZenohTransport {
    session: Session,
    /// The endpoints it was told to connect to (for errors).
    connect: Vec<String>,
    publishers: HashMap<String, Publisher<'static>>,
    subscribers: Vec<Subscriber<()>>,
    tokens: Vec<(String, LivelinessToken)>,
    queryables: Vec<Queryable<()>>,
    closed: bool,
}

impl ZenohTransport {
    /// Over `session`, opened with `connect` as its connect endpoints.
    pub fn new(session: Session, connect: Vec<String>) -> ZenohTransport {
        ZenohTransport {
            session,
            connect,
            publishers: HashMap::new(),
            subscribers: Vec::new(),
            tokens: Vec::new(),
            queryables: Vec::new(),
            closed: false,
        }
    }

    fn publisher(&mut self, key: &str) -> Result<&Publisher<'static>, TransportError> {
        if !self.publishers.contains_key(key) {
            let p = self
                .session
                .declare_publisher(key.to_string())
                .congestion_control(congestion())
                .priority(Priority::Data)
                .express(true)
                .wait()
                .map_err(zerr(format!("declare publisher {key}")))?;
            self.publishers.insert(key.to_string(), p);
        }
        self.publishers.get(key).ok_or_else(|| TransportError {
            transport: "zenoh",
            what: format!("declare publisher {key}"),
            reason: "the publisher was not kept".into(),
        })
    }
}

impl Transport for ZenohTransport {
    fn put(&mut self, frame: Frame) -> Result<(), TransportError> {
        let Frame { key, payload } = frame;
        self.publisher(&key)?
            .put(payload)
            .wait()
            .map_err(zerr(format!("publish on {key}")))
    }

    fn advertise(&mut self, key: &str) -> Result<(), TransportError> {
        self.publisher(key).map(|_| ())
    }

    fn subscribe(&mut self, keyexpr: &str, deliver: Deliver) -> Result<(), TransportError> {
        let sub = self
            .session
            .declare_subscriber(keyexpr.to_string())
            .callback(move |sample| {
                deliver(Arrival::Frame(Frame {
                    key: sample.key_expr().as_str().into(),
                    payload: sample.payload().to_bytes().into_owned().into(),
                }))
            })
            .wait()
            .map_err(zerr(format!("subscribe to {keyexpr}")))?;
        self.subscribers.push(sub);
        Ok(())
    }

    fn declare_token(&mut self, key: &str) -> Result<(), TransportError> {
        let token = self
            .session
            .liveliness()
            .declare_token(key.to_string())
            .wait()
            .map_err(zerr(format!("declare liveliness token {key}")))?;
        self.tokens.push((key.to_string(), token));
        Ok(())
    }

    fn undeclare_token(&mut self, key: &str) -> Result<(), TransportError> {
        let (gone, kept): (Vec<_>, Vec<_>) = std::mem::take(&mut self.tokens)
            .into_iter()
            .partition(|(k, _)| k == key);
        self.tokens = kept;
        for (_, t) in gone {
            t.undeclare()
                .wait()
                .map_err(zerr(format!("undeclare liveliness token {key}")))?;
        }
        Ok(())
    }

    fn watch_tokens(&mut self, keyexpr: &str, deliver: Deliver) -> Result<(), TransportError> {
        let sub = self
            .session
            .liveliness()
            .declare_subscriber(keyexpr.to_string())
            .history(true)
            .callback(move |sample| {
                deliver(Arrival::Token {
                    key: sample.key_expr().as_str().to_string(),
                    alive: sample.kind() == SampleKind::Put,
                })
            })
            .wait()
            .map_err(zerr(format!("watch liveliness on {keyexpr}")))?;
        self.subscribers.push(sub);
        Ok(())
    }

    fn serve(&mut self, key: &str, answer: Responder) -> Result<(), TransportError> {
        let q = self
            .session
            .declare_queryable(key.to_string())
            .callback(move |query| {
                let request = query
                    .payload()
                    .map(|p| p.to_bytes().into_owned())
                    .unwrap_or_default();
                if let Some(reply) = answer(&request) {
                    let _ = query.reply(query.key_expr().clone(), reply).wait();
                }
            })
            .wait()
            .map_err(zerr(format!("declare queryable {key}")))?;
        self.queryables.push(q);
        Ok(())
    }

    fn query(
        &mut self,
        key: &str,
        request: &[u8],
        timeout: Duration,
    ) -> Result<Option<Vec<u8>>, TransportError> {
        // Queries and their replies (which take the query's QoS) go with `Drop` on a priority
        // of their own: a reply towards a peer that stopped reading (a recorder cut off, its
        // repair query still in flight) is dropped after one wait instead of holding the
        // receive task it runs on and the queue it shares with the loop's data for up to
        // `wait_before_close`; the asker asks again.
        let mut get = self
            .session
            .get(key.to_string())
            .congestion_control(congestion())
            .priority(if block_scheme() {
                Priority::Data
            } else {
                Priority::DataLow
            })
            .timeout(timeout);
        if !request.is_empty() {
            get = get.payload(request.to_vec());
        }
        let replies = get.wait().map_err(zerr(format!("query {key}")))?;
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                return Ok(Some(sample.payload().to_bytes().into_owned()));
            }
        }
        Ok(None)
    }

    fn diagnose(&self, run: &RunId) -> Option<String> {
        let info = self.session.info();
        let links = info.peers_zid().wait().count() + info.routers_zid().wait().count();
        if links == 0 {
            return Some(if self.connect.is_empty() {
                "this node is connected to no zenoh peer or router: give it --connect <endpoint of the plant or router>".into()
            } else {
                format!(
                    "this node is connected to no zenoh peer or router: nothing answered at {} (is a node or `cosim router` listening there, is the port open, with TLS: same CA?)",
                    self.connect.join(", ")
                )
            });
        }
        // Other runs on this network: a wrong run id shows up here.
        let mut runs = std::collections::BTreeSet::new();
        if let Ok(replies) = self
            .session
            .liveliness()
            .get(protocol::keys::ALIVE_IN_ANY_RUN)
            .timeout(Duration::from_millis(500))
            .wait()
        {
            while let Ok(reply) = replies.recv() {
                if let Ok(sample) = reply.result() {
                    let key = sample.key_expr().as_str();
                    if let Some(other) = key.split('/').nth(1) {
                        if other != run.as_str() {
                            runs.insert(other.to_string());
                        }
                    }
                }
            }
        }
        let runs: Vec<String> = runs.into_iter().map(|r| format!("`{r}`")).collect();
        Some(if runs.is_empty() {
            format!("connected to {links} zenoh peer(s) or router(s), none of them in run `{run}`")
        } else {
            format!(
                "connected to {links} zenoh peer(s) or router(s); nodes of other runs are there: {} — check --run-id",
                runs.join(", ")
            )
        })
    }

    fn close(&mut self) {
        if self.closed {
            return;
        }
        self.closed = true;
        self.publishers.clear();
        self.queryables.clear();
        for (_, t) in self.tokens.drain(..) {
            let _ = t.undeclare().wait();
        }
        self.subscribers.clear();
        let _ = self.session.close().wait();
    }
}

impl Drop for ZenohTransport {
    fn drop(&mut self) {
        self.close();
    }
}

//! An in-memory network: transports in one process that deliver frames and liveliness tokens
//! to each other synchronously, with zenoh's key-expression matching. Node loops run over it
//! in threads exactly as over zenoh, so tests need no processes and no sockets.

use crate::transport::{Arrival, Deliver, Frame, Responder, Transport, TransportError};
use std::collections::HashMap;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

/// zenoh key-expression matching of a concrete `key` against `pattern` (`*`: exactly one
/// chunk, `**`: zero or more chunks).
pub fn keyexpr_matches(pattern: &str, key: &str) -> bool {
    fn go(p: &[&str], k: &[&str]) -> bool {
        match (p.first(), k.first()) {
            (None, None) => true,
            (Some(&"**"), _) => go(&p[1..], k) || (!k.is_empty() && go(p, &k[1..])),
            (Some(&"*"), Some(_)) => go(&p[1..], &k[1..]),
            (Some(a), Some(b)) if a == b => go(&p[1..], &k[1..]),
            _ => false,
        }
    }
    let p: Vec<&str> = pattern.split('/').collect();
    let k: Vec<&str> = key.split('/').collect();
    go(&p, &k)
}

#[derive(Default)]
struct Hub {
    next_id: usize,
    /// +1 whenever the subscribers change: a transport's cached routes of an older
    /// generation are matched again.
    generation: u64,
    subscribers: Vec<(usize, String, Deliver)>,
    watchers: Vec<(usize, String, Deliver)>,
    tokens: Vec<(usize, String)>,
    queryables: Vec<(usize, String, Responder)>,
}

/// Tell the watchers that the tokens `keys` are gone.
fn notify_gone(hub: &Hub, keys: &[String]) {
    for key in keys {
        for (_, p, w) in &hub.watchers {
            if keyexpr_matches(p, key) {
                w(Arrival::Token {
                    key: key.clone(),
                    alive: false,
                });
            }
        }
    }
}

/// A network in memory; [`MemoryNetwork::transport`] gives each node its end of it.
#[derive(Clone, Default)]
pub struct MemoryNetwork {
    hub: Arc<Mutex<Hub>>,
}

impl MemoryNetwork {
    pub fn new() -> MemoryNetwork {
        MemoryNetwork::default()
    }

    fn hub(&self) -> MutexGuard<'_, Hub> {
        self.hub.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A new transport on this network.
    pub fn transport(&self) -> MemoryTransport {
        let mut hub = self.hub();
        hub.next_id += 1;
        MemoryTransport {
            net: self.clone(),
            id: hub.next_id,
            closed: false,
            routes: HashMap::new(),
        }
    }
}

/// One node's end of a [`MemoryNetwork`].
pub struct MemoryTransport {
    net: MemoryNetwork,
    id: usize,
    closed: bool,
    /// Per key put on: the subscribers it reaches, as of a generation of the hub (a key's
    /// matching is done once, not on every put).
    routes: HashMap<Arc<str>, (u64, Arc<[Deliver]>)>,
}

impl MemoryTransport {
    fn check_open(&self, what: &str) -> Result<(), TransportError> {
        if self.closed {
            Err(TransportError {
                transport: "memory",
                what: what.to_string(),
                reason: "the transport is closed".into(),
            })
        } else {
            Ok(())
        }
    }
}

impl Transport for MemoryTransport {
    fn put(&mut self, frame: Frame) -> Result<(), TransportError> {
        if self.closed {
            return self.check_open(&format!("publish on {}", frame.key));
        }
        // Deliver outside the lock: a callback may be slow or publish itself.
        let targets: Arc<[Deliver]> = {
            let hub = self.net.hub();
            match self.routes.get(&*frame.key) {
                Some((generation, targets)) if *generation == hub.generation => targets.clone(),
                _ => {
                    // Routes of an older generation may hold closed subscribers: all go.
                    if self
                        .routes
                        .values()
                        .any(|(generation, _)| *generation != hub.generation)
                    {
                        self.routes.clear();
                    }
                    let targets: Arc<[Deliver]> = hub
                        .subscribers
                        .iter()
                        .filter(|(_, p, _)| keyexpr_matches(p, &frame.key))
                        .map(|(_, _, d)| d.clone())
                        .collect();
                    self.routes
                        .insert(frame.key.clone(), (hub.generation, targets.clone()));
                    targets
                }
            }
        };
        // The last target takes the frame itself, the others a copy.
        if let Some((last, others)) = targets.split_last() {
            for d in others {
                d(Arrival::Frame(frame.clone()));
            }
            last(Arrival::Frame(frame));
        }
        Ok(())
    }

    fn advertise(&mut self, key: &str) -> Result<(), TransportError> {
        self.check_open(&format!("declare publisher {key}"))
    }

    fn spins(&self) -> bool {
        true
    }

    fn subscribe(&mut self, keyexpr: &str, deliver: Deliver) -> Result<(), TransportError> {
        self.check_open(&format!("subscribe to {keyexpr}"))?;
        let mut hub = self.net.hub();
        hub.subscribers
            .push((self.id, keyexpr.to_string(), deliver));
        hub.generation += 1;
        Ok(())
    }

    // Token callbacks run under the network's lock, so that every watcher sees every token's
    // appearances and disappearances in one order (a history replay cannot overtake a close).
    // They must not call the transport; the bus's only push into a channel.
    fn declare_token(&mut self, key: &str) -> Result<(), TransportError> {
        self.check_open(&format!("declare liveliness token {key}"))?;
        let mut hub = self.net.hub();
        hub.tokens.push((self.id, key.to_string()));
        for (_, p, w) in &hub.watchers {
            if keyexpr_matches(p, key) {
                w(Arrival::Token {
                    key: key.to_string(),
                    alive: true,
                });
            }
        }
        Ok(())
    }

    fn undeclare_token(&mut self, key: &str) -> Result<(), TransportError> {
        self.check_open(&format!("undeclare liveliness token {key}"))?;
        let id = self.id;
        let mut hub = self.net.hub();
        let before = hub.tokens.len();
        hub.tokens.retain(|(o, k)| !(*o == id && k == key));
        if hub.tokens.len() < before {
            notify_gone(&hub, std::slice::from_ref(&key.to_string()));
        }
        Ok(())
    }

    fn watch_tokens(&mut self, keyexpr: &str, deliver: Deliver) -> Result<(), TransportError> {
        self.check_open(&format!("watch liveliness on {keyexpr}"))?;
        let mut hub = self.net.hub();
        hub.watchers
            .push((self.id, keyexpr.to_string(), deliver.clone()));
        for (_, key) in &hub.tokens {
            if keyexpr_matches(keyexpr, key) {
                deliver(Arrival::Token {
                    key: key.clone(),
                    alive: true,
                });
            }
        }
        Ok(())
    }

    fn serve(&mut self, key: &str, answer: Responder) -> Result<(), TransportError> {
        self.check_open(&format!("declare queryable {key}"))?;
        self.net
            .hub()
            .queryables
            .push((self.id, key.to_string(), answer));
        Ok(())
    }

    fn query(
        &mut self,
        key: &str,
        request: &[u8],
        _timeout: Duration,
    ) -> Result<Option<Vec<u8>>, TransportError> {
        self.check_open(&format!("query {key}"))?;
        // Answer outside the lock: a responder may take its own locks.
        let answers: Vec<Responder> = self
            .net
            .hub()
            .queryables
            .iter()
            .filter(|(_, k, _)| keyexpr_matches(k, key) || keyexpr_matches(key, k))
            .map(|(_, _, r)| r.clone())
            .collect();
        Ok(answers.iter().find_map(|answer| answer(request)))
    }

    fn close(&mut self) {
        if self.closed {
            return;
        }
        self.closed = true;
        let id = self.id;
        let mut hub = self.net.hub();
        hub.subscribers.retain(|(o, _, _)| *o != id);
        hub.generation += 1;
        hub.watchers.retain(|(o, _, _)| *o != id);
        hub.queryables.retain(|(o, _, _)| *o != id);
        let gone: Vec<String> = hub
            .tokens
            .iter()
            .filter(|(o, _)| *o == id)
            .map(|(_, k)| k.clone())
            .collect();
        hub.tokens.retain(|(o, _)| *o != id);
        notify_gone(&hub, &gone);
    }
}

impl Drop for MemoryTransport {
    fn drop(&mut self) {
        self.close();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::mpsc;

    #[test]
    fn key_expressions_match_like_zenoh() {
        assert!(keyexpr_matches("cosim/r/**", "cosim/r/plant/measurement"));
        assert!(keyexpr_matches("cosim/r/**", "cosim/r"));
        assert!(keyexpr_matches("cosim/r/events/*", "cosim/r/events/plant"));
        assert!(!keyexpr_matches(
            "cosim/r/events/*",
            "cosim/r/events/plant/x"
        ));
        assert!(!keyexpr_matches("cosim/r/**", "cosim/r2/plant/measurement"));
        assert!(keyexpr_matches("a/**/c", "a/b/b/c"));
        assert!(!keyexpr_matches("a/b", "a/b/c"));
    }

    #[test]
    fn frames_and_tokens_reach_the_matching_subscribers() {
        let net = MemoryNetwork::new();
        let (mut a, mut b) = (net.transport(), net.transport());
        let (tx, rx) = mpsc::channel();
        let tx2 = tx.clone();
        b.subscribe("x/*", Arc::new(move |a| drop(tx.send(a))))
            .unwrap();
        a.declare_token("alive/a").unwrap();
        b.watch_tokens("alive/*", Arc::new(move |a| drop(tx2.send(a))))
            .unwrap();
        a.put(Frame {
            key: "x/1".into(),
            payload: vec![7].into(),
        })
        .unwrap();
        a.put(Frame {
            key: "y/1".into(),
            payload: vec![8].into(),
        })
        .unwrap();
        a.close();
        let got: Vec<Arrival> = rx.try_iter().collect();
        assert_eq!(
            got,
            vec![
                Arrival::Token {
                    key: "alive/a".into(),
                    alive: true
                },
                Arrival::Frame(Frame {
                    key: "x/1".into(),
                    payload: vec![7].into()
                }),
                Arrival::Token {
                    key: "alive/a".into(),
                    alive: false
                },
            ]
        );
        assert!(a
            .put(Frame {
                key: "x/1".into(),
                payload: bytes::Bytes::new()
            })
            .unwrap_err()
            .to_string()
            .contains("closed"));
    }
}

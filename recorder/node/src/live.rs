//! Live view: the Foxglove mirror channels served over Foxglove's WebSocket protocol (the
//! `foxglove` crate's server), so a user watches a run in the Foxglove app while it is
//! recorded.
//!
//! # Both subprotocol names
//!
//! The crate's server accepts only the subprotocol `foxglove.sdk.v1` (and `.v1.1`) and answers
//! a client that offers only the older name `foxglove.websocket.v1` (`@foxglove/ws-protocol`
//! clients, Lichtblick before 1.22) with HTTP 400; it has no option to accept that name. The
//! two names speak the same wire format, so the public port is a small front: it reads each
//! client's HTTP upgrade request, and when the client offers only the old name, hands the
//! request to the crate's server (on a loopback port) with the new name, and the answer back
//! with the old one; then it relays the bytes both ways untouched.
//!
//! # Latched topics
//!
//! A client that connects in the middle of a run would miss what is sent once or built up
//! piece by piece: the path (the first `/scene` message), the vessel's trail (one `/scene`
//! piece a second), the run's events (`/events`, mostly at the start) and the end of run. The
//! server keeps the history of these [`LATCHED`] topics and sends it to each client when it
//! subscribes, then the live messages after it, in order and without duplicates (one lock
//! covers both, and these topics are sent to each subscribed client by itself).

use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{
    ChannelBuilder, ChannelId, Context, PartialMetadata, RawChannel, Schema, SinkId,
    WebSocketServer, WebSocketServerHandle,
};
use std::collections::{HashMap, VecDeque};
use std::io::{self, Read, Write};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// The subprotocol of the `foxglove` crate's server.
pub const SDK_SUBPROTOCOL: &str = "foxglove.sdk.v1";
/// The older name of the same protocol, still the only one some clients offer.
pub const LEGACY_SUBPROTOCOL: &str = "foxglove.websocket.v1";
/// The largest HTTP head the front reads before it gives up on a client.
const MAX_HEAD: usize = 16 * 1024;
/// Topics whose history a client gets when it subscribes (see the module's documentation).
pub const LATCHED: [&str; 3] = ["/scene", "/events", "/plant/end"];
/// The most messages kept per latched topic; beyond it the oldest but the first (the path)
/// are dropped. An 800 s run has 801 `/scene` messages.
pub const LATCH_LIMIT: usize = 8192;

/// A latched topic: its channel, its history (bytes, log time ns) and the clients subscribed.
struct Latched {
    channel: Arc<RawChannel>,
    history: VecDeque<(Vec<u8>, u64)>,
    sinks: Vec<SinkId>,
}

impl Latched {
    fn send(&self, bytes: &[u8], log_time_ns: u64, sink: SinkId) {
        self.channel.log_with_meta_to_sink(
            bytes,
            PartialMetadata {
                log_time: Some(log_time_ns),
            },
            Some(sink),
        );
    }
}

type LatchMap = Arc<Mutex<HashMap<ChannelId, Latched>>>;

/// Sends a latched topic's history to a client as it subscribes and adds it to the topic's
/// receivers.
struct Latch(LatchMap);

impl ServerListener for Latch {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        let (Ok(mut map), Some(sink)) = (self.0.lock(), client.sink_id()) else {
            return;
        };
        if let Some(l) = map.get_mut(&channel.id()) {
            for (bytes, time) in &l.history {
                l.send(bytes, *time, sink);
            }
            l.sinks.push(sink);
        }
    }

    fn on_unsubscribe(&self, client: Client, channel: ChannelView) {
        let (Ok(mut map), Some(sink)) = (self.0.lock(), client.sink_id()) else {
            return;
        };
        if let Some(l) = map.get_mut(&channel.id()) {
            l.sinks.retain(|s| *s != sink);
        }
    }
}

/// A running Foxglove WebSocket server with one channel per mirror topic.
pub struct LiveServer {
    ctx: Arc<Context>,
    handle: Option<WebSocketServerHandle>,
    channels: HashMap<String, Arc<RawChannel>>,
    latched: LatchMap,
    /// The public port (the front's).
    port: u16,
    front_stop: Arc<AtomicBool>,
}

/// The subprotocols offered in an HTTP head (every `Sec-WebSocket-Protocol` line).
fn offered(head: &str) -> Vec<String> {
    head.lines()
        .filter_map(|l| {
            let (name, value) = l.split_once(':')?;
            name.trim()
                .eq_ignore_ascii_case("sec-websocket-protocol")
                .then(|| {
                    value
                        .split(',')
                        .map(|v| v.trim().to_string())
                        .collect::<Vec<_>>()
                })
        })
        .flatten()
        .collect()
}

/// The head with every `Sec-WebSocket-Protocol` line set to `value`.
fn with_protocol(head: &str, value: &str) -> String {
    head.split_inclusive("\r\n")
        .map(|l| match l.split_once(':') {
            Some((name, _)) if name.trim().eq_ignore_ascii_case("sec-websocket-protocol") => {
                format!("{}: {value}\r\n", name.trim())
            }
            _ => l.to_string(),
        })
        .collect()
}

/// Read an HTTP head (through the blank line); returns it and any bytes read past it.
fn read_head(s: &mut TcpStream) -> io::Result<(String, Vec<u8>)> {
    let mut buf = Vec::new();
    let mut chunk = [0u8; 2048];
    loop {
        if let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            let rest = buf.split_off(end + 4);
            return Ok((String::from_utf8_lossy(&buf).into_owned(), rest));
        }
        if buf.len() > MAX_HEAD {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                "HTTP head too long",
            ));
        }
        let n = s.read(&mut chunk)?;
        if n == 0 {
            return Err(io::Error::new(
                io::ErrorKind::UnexpectedEof,
                "closed before the HTTP head ended",
            ));
        }
        buf.extend_from_slice(&chunk[..n]);
    }
}

/// One client through the front: the handshake (renamed if it offers only the old name),
/// then the bytes both ways.
fn relay(mut client: TcpStream, inner: u16) -> io::Result<()> {
    client.set_read_timeout(Some(Duration::from_secs(10)))?;
    let (head, early) = read_head(&mut client)?;
    let names = offered(&head);
    let legacy = names.iter().any(|n| n == LEGACY_SUBPROTOCOL)
        && !names.iter().any(|n| n.starts_with(SDK_SUBPROTOCOL));
    let head = if legacy {
        with_protocol(&head, SDK_SUBPROTOCOL)
    } else {
        head
    };
    let mut server = TcpStream::connect(("127.0.0.1", inner))?;
    server.write_all(head.as_bytes())?;
    server.write_all(&early)?;
    let (answer, rest) = read_head(&mut server)?;
    let answer = if legacy {
        with_protocol(&answer, LEGACY_SUBPROTOCOL)
    } else {
        answer
    };
    client.write_all(answer.as_bytes())?;
    client.write_all(&rest)?;
    client.set_read_timeout(None)?;
    let (mut from_client, mut to_server) = (client.try_clone()?, server.try_clone()?);
    let up = std::thread::spawn(move || {
        let _ = io::copy(&mut from_client, &mut to_server);
        let _ = to_server.shutdown(Shutdown::Write);
    });
    let _ = io::copy(&mut server, &mut client);
    let _ = client.shutdown(Shutdown::Both);
    let _ = up.join();
    Ok(())
}

/// The live server could not start.
#[derive(Debug, thiserror::Error)]
#[error(
    "cannot serve the live view on {host}:{port}: {reason} (choose another port with --live PORT)"
)]
pub struct LiveError {
    pub host: String,
    pub port: u16,
    pub reason: String,
}

impl LiveServer {
    /// Start serving on host:port (port 0 picks a free one; see [`Self::port`]).
    pub fn start(host: &str, port: u16, name: &str) -> Result<LiveServer, LiveError> {
        let err = |reason: String| LiveError {
            host: host.into(),
            port,
            reason,
        };
        let front = TcpListener::bind((host, port)).map_err(|e| err(e.to_string()))?;
        let public = front.local_addr().map_err(|e| err(e.to_string()))?;
        let ctx = Context::new();
        let latched = LatchMap::default();
        let handle = WebSocketServer::new()
            .name(name)
            .bind("127.0.0.1", 0)
            .listener(Arc::new(Latch(latched.clone())))
            // Room for the latched history on top of the live messages.
            .message_backlog_size(LATCH_LIMIT * LATCHED.len() + 1024)
            .context(&ctx)
            .start_blocking()
            .map_err(|e| err(e.to_string()))?;
        let inner = handle.port();
        let front_stop = Arc::new(AtomicBool::new(false));
        let stop = front_stop.clone();
        std::thread::Builder::new()
            .name("live-front".into())
            .spawn(move || {
                for client in front.incoming() {
                    if stop.load(Ordering::SeqCst) {
                        break;
                    }
                    if let Ok(client) = client {
                        std::thread::spawn(move || relay(client, inner));
                    }
                }
            })
            .map_err(|e| err(e.to_string()))?;
        Ok(LiveServer {
            ctx,
            handle: Some(handle),
            channels: HashMap::new(),
            latched,
            port: public.port(),
            front_stop,
        })
    }

    /// The port clients connect to.
    pub fn port(&self) -> u16 {
        self.port
    }
}

impl recorder::LiveSink for LiveServer {
    /// Declare a channel (once per topic).
    fn channel(
        &mut self,
        topic: &str,
        message_encoding: &str,
        schema_name: &str,
        schema_encoding: &str,
        schema_data: &[u8],
    ) {
        if self.channels.contains_key(topic) {
            return;
        }
        let schema = Schema::new(schema_name, schema_encoding, schema_data.to_vec());
        if let Ok(ch) = ChannelBuilder::new(topic)
            .context(&self.ctx)
            .message_encoding(message_encoding)
            .schema(schema)
            .build_raw()
        {
            if LATCHED.contains(&topic) {
                if let Ok(mut map) = self.latched.lock() {
                    map.insert(
                        ch.id(),
                        Latched {
                            channel: ch.clone(),
                            history: VecDeque::new(),
                            sinks: Vec::new(),
                        },
                    );
                }
            }
            self.channels.insert(topic.to_string(), ch);
        }
    }

    /// Log a message with its simulation time as log time.
    fn log(&self, topic: &str, bytes: &[u8], log_time_ns: u64) {
        if let Some(ch) = self.channels.get(topic) {
            if LATCHED.contains(&topic) {
                if let Ok(mut map) = self.latched.lock() {
                    if let Some(l) = map.get_mut(&ch.id()) {
                        if l.history.len() >= LATCH_LIMIT {
                            l.history.remove(1);
                        }
                        l.history.push_back((bytes.to_vec(), log_time_ns));
                        for sink in &l.sinks {
                            l.send(bytes, log_time_ns, *sink);
                        }
                    }
                }
                return;
            }
            ch.log_with_meta(
                bytes,
                PartialMetadata {
                    log_time: Some(log_time_ns),
                },
            );
        }
    }

    fn stop(mut self: Box<Self>) {
        if let Some(h) = self.handle.take() {
            let _ = h.stop();
        }
        // Wake the front's accept loop so that it sees the flag and ends.
        self.front_stop.store(true, Ordering::SeqCst);
        let _ = TcpStream::connect(("127.0.0.1", self.port));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_old_subprotocol_name_is_renamed_both_ways() {
        let head =
            "GET / HTTP/1.1\r\nHost: x\r\nsec-websocket-protocol:  foxglove.websocket.v1 \r\n\r\n";
        assert_eq!(offered(head), vec!["foxglove.websocket.v1"]);
        let new = with_protocol(head, SDK_SUBPROTOCOL);
        assert_eq!(
            new,
            "GET / HTTP/1.1\r\nHost: x\r\nsec-websocket-protocol: foxglove.sdk.v1\r\n\r\n"
        );
        let two = "GET / HTTP/1.1\r\nSec-WebSocket-Protocol: foxglove.websocket.v1, foxglove.sdk.v1\r\n\r\n";
        assert_eq!(
            offered(two),
            vec!["foxglove.websocket.v1", "foxglove.sdk.v1"]
        );
    }
}

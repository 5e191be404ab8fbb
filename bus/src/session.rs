//! zenoh session options shared by every binary.
//!
//! Defaults work on one machine with no router: a peer that listens on an ephemeral loopback
//! port, multicast scouting off. Across hosts (`--connect` names another machine) a peer
//! listens on every interface instead, so the nodes that learn its address by gossip can
//! reach it. `--tls-certs DIR` turns on mutual TLS with the certificates of `cosim certs`;
//! `--zenoh-config FILE.json5` takes any zenoh configuration (lease, retry, access control),
//! and the flags override it. Examples: `config/` in the repository, `docs/deployment.md`.

use crate::{BusError, TransportError};
use std::net::{IpAddr, ToSocketAddrs};
use std::path::{Path, PathBuf};
use zenoh::{Session, Wait};

/// How a node reaches the others.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ZenohArgs {
    /// Endpoint to connect to, e.g. `tcp/192.0.2.7:7447` (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Endpoint to listen on (repeatable). Default: `tcp/127.0.0.1:0` when every --connect is
    /// on this machine, `tcp/0.0.0.0:0` (every interface) when one names another host, none
    /// in client mode, unless the zenoh config file sets listen endpoints.
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// zenoh mode: `peer` (default: nodes talk directly, learning each other by gossip) or
    /// `client` (every message goes through the router named by --connect).
    #[arg(long, value_name = "peer|client")]
    pub mode: Option<String>,
    /// Mutual TLS on every link: a folder with `ca.pem` and this node's `<name>.pem` and
    /// `<name>.key` (make them with `cosim certs DIR`). Endpoints must then be `quic/…`
    /// (TLS 1.3 inside QUIC; zenoh's `tls/` link is refused, see [`SECURE_LINK`]).
    #[arg(long, value_name = "DIR")]
    pub tls_certs: Option<PathBuf>,
    /// Whose certificate in --tls-certs this process presents (default: its node name).
    #[arg(long, value_name = "NAME")]
    pub tls_identity: Option<String>,
    /// A zenoh configuration file (JSON5): lease, retry, access control, … The flags above
    /// override it.
    #[arg(long, value_name = "FILE.json5")]
    pub zenoh_config: Option<PathBuf>,
    /// Enable zenoh multicast scouting (off by default).
    #[arg(long)]
    pub multicast_scouting: bool,
    /// zenoh's low-latency transport (no QoS priorities, no batching). Every peer of the
    /// run, including foreign clients, must use it too.
    #[arg(long)]
    pub low_latency: bool,
}

/// The link protocol of mutual TLS: QUIC (TLS 1.3 inside QUIC, over UDP), with the same
/// certificates and the same access control by certificate common name.
///
/// Not zenoh's `tls/` link: in zenoh 1.10.2 `zenoh-link-tls` shares one `TlsStream` between
/// concurrent reads and writes through an `UnsafeCell` (`unsafe impl Sync`), which rustls
/// does not support (zenoh issue 2557, open). It crashed a node of ours at start-up
/// (`memory allocation of 140058413800528 bytes failed` in `rustls::error::Error::clone`
/// from `LinkUnicastTls::write_all`). The QUIC link gives quinn its own send and receive
/// streams; zenoh's TLS link is not even built into our binaries.
pub const SECURE_LINK: &str = "quic";

/// Batches of the `Data` priority's queue towards each destination (zenoh's default is 2, its
/// maximum 16): with `express` every message is a batch, so this is how many messages may wait
/// for a destination's link before a `Drop` publisher waits (crate docs of `zenoh_transport`).
pub const QUEUE_BATCHES: u32 = 16;

/// How long a put waits for a free batch towards one destination before that destination's
/// copy is dropped (zenoh's default: 1 ms). Waited once per congestion: zenoh then marks that
/// transport congested and drops at once until a batch is free again. 20 ms rides out a busy
/// core's scheduling delays of the sending thread; a cut-off host costs one such wait.
pub const WAIT_BEFORE_DROP_US: u32 = 20_000;

/// How long zenoh's own messages, which always block (declarations: subscribers, liveliness
/// tokens), wait for a full queue towards one destination before zenoh closes that transport
/// (zenoh's default: 5 s). Such a push can hold a receive task of the node, so it must end
/// well inside the 3 s lease of the shipped configs: else the node's healthy peers hear
/// nothing and drop it. A destination whose queue stayed full for 1 s is cut off; closing its
/// transport is what its lease would do anyway, and the side that dialled re-dials.
pub const WAIT_BEFORE_CLOSE_US: u32 = 1_000_000;

/// The queue keys the publication scheme depends on, with their values; a `--zenoh-config`
/// file that sets one of them (to a value other than zenoh's default) keeps its own.
const QUEUE_KEYS: [(&str, u32); 4] = [
    ("transport/link/tx/queue/size/data", QUEUE_BATCHES),
    // Declarations go on the control priority: deep enough for every declaration a node
    // makes while a peer is cut off and its lease not yet out.
    ("transport/link/tx/queue/size/control", QUEUE_BATCHES),
    (
        "transport/link/tx/queue/congestion_control/drop/wait_before_drop",
        WAIT_BEFORE_DROP_US,
    ),
    (
        "transport/link/tx/queue/congestion_control/block/wait_before_close",
        WAIT_BEFORE_CLOSE_US,
    ),
];

/// `COSIM_PUBLICATION=block` in the environment: the publication scheme of before the
/// partition work (every put and query `Block` on `Data`, zenoh's queue defaults), for the
/// cost benchmark's A/B only (`cosim/benches/lockstep.rs`). Never for a run: one cut-off peer
/// stalls such a publisher's healthy destinations (docs/deployment.md).
pub fn block_scheme() -> bool {
    std::env::var("COSIM_PUBLICATION").is_ok_and(|v| v == "block")
}

/// The TLS file settings zenoh reads, and what each one is.
const TLS_FILES: [(&str, &str); 5] = [
    ("root_ca_certificate", "the CA certificate"),
    ("listen_certificate", "this node's certificate"),
    ("listen_private_key", "this node's private key"),
    ("connect_certificate", "this node's certificate"),
    ("connect_private_key", "this node's private key"),
];

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items
        .iter()
        .map(|s| serde_json::Value::String(s.clone()).to_string())
        .collect();
    format!("[{}]", quoted.join(","))
}

fn json_str(s: &str) -> String {
    serde_json::Value::String(s.to_string()).to_string()
}

/// `tcp/192.0.2.7:7447#…` → ("tcp", "192.0.2.7", "7447").
fn split_endpoint(endpoint: &str) -> Option<(&str, &str, &str)> {
    let (proto, rest) = endpoint.split_once('/')?;
    let addr = rest.split(['#', '?']).next()?;
    let (host, port) = addr.rsplit_once(':')?;
    Some((
        proto,
        host.trim_start_matches('[').trim_end_matches(']'),
        port,
    ))
}

/// Whether an endpoint's host is this machine's loopback (by address or by name).
fn is_loopback(endpoint: &str) -> bool {
    let Some((_, host, port)) = split_endpoint(endpoint) else {
        return false;
    };
    if let Ok(ip) = host.parse::<IpAddr>() {
        return ip.is_loopback();
    }
    match (host, port.parse::<u16>().unwrap_or(0)).to_socket_addrs() {
        Ok(mut addrs) => addrs.all(|a| a.ip().is_loopback()),
        Err(_) => false,
    }
}

/// Whether a zenoh config value read back with `get_json` at `key` was set (unset lists read
/// back as `[]`, `{}` or `null`, unset endpoints as zenoh's mode-dependent defaults).
fn is_set(key: &str, json: &str) -> bool {
    let default = zenoh::Config::default().get_json(key).unwrap_or_default();
    !matches!(json.trim(), "" | "[]" | "{}" | "null") && json != default
}

/// A zenoh error while doing `what` to the configuration.
fn zenoh_err(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> BusError {
    let what = what.into();
    move |e: zenoh::Error| {
        BusError::Transport(TransportError {
            transport: "zenoh",
            what,
            reason: e.to_string(),
        })
    }
}

fn config_error(what: impl Into<String>) -> BusError {
    BusError::Config(what.into())
}

impl ZenohArgs {
    /// Loopback-only options: listen on an ephemeral port, connect to `connect`.
    pub fn loopback(connect: Vec<String>) -> ZenohArgs {
        ZenohArgs {
            connect,
            ..ZenohArgs::default()
        }
    }

    /// Arguments that reproduce these options on another node's command line (the
    /// certificate identity is not passed on: each node presents its own).
    pub fn to_args(&self) -> Vec<String> {
        let mut out = Vec::new();
        for c in &self.connect {
            out.extend(["--connect".to_string(), c.clone()]);
        }
        for l in &self.listen {
            out.extend(["--listen".to_string(), l.clone()]);
        }
        if let Some(m) = &self.mode {
            out.extend(["--mode".to_string(), m.clone()]);
        }
        if let Some(d) = &self.tls_certs {
            out.extend(["--tls-certs".to_string(), d.display().to_string()]);
        }
        if let Some(f) = &self.zenoh_config {
            out.extend(["--zenoh-config".to_string(), f.display().to_string()]);
        }
        if self.multicast_scouting {
            out.push("--multicast-scouting".into());
        }
        if self.low_latency {
            out.push("--low-latency".into());
        }
        out
    }

    /// The link protocol of an endpoint this process makes up itself (a launcher's or a
    /// router's listen endpoint): [`SECURE_LINK`] with certificates, else `tcp`.
    pub fn link_protocol(&self) -> &'static str {
        if self.tls_certs.is_some() {
            SECURE_LINK
        } else {
            "tcp"
        }
    }

    /// The listen endpoints to use when none is given: loopback when every connect endpoint
    /// is on this machine, every interface otherwise; the protocol of the links (tls with
    /// certificates).
    fn default_listen(&self) -> String {
        let proto = if self.tls_certs.is_some() {
            SECURE_LINK
        } else {
            self.connect
                .first()
                .and_then(|c| split_endpoint(c))
                .map(|(p, _, _)| p)
                .unwrap_or("tcp")
        };
        let host = if self.connect.iter().all(|c| is_loopback(c)) {
            "127.0.0.1"
        } else {
            "0.0.0.0"
        };
        format!("{proto}/{host}:0")
    }

    /// The zenoh configuration these options describe, for the process presenting
    /// certificate `identity` (a node's name, `router`, …).
    pub fn config(&self, identity: &str) -> Result<zenoh::Config, BusError> {
        let mut config = self.base_config()?;
        let mode = self.set_mode(&mut config)?;
        if let Some(dir) = &self.tls_certs {
            let id = self.tls_identity.as_deref().unwrap_or(identity);
            self.set_certificates(&mut config, dir, id)?;
        }
        self.set_endpoints(&mut config, &mode)?;
        if self.multicast_scouting || self.zenoh_config.is_none() {
            config
                .insert_json5(
                    "scouting/multicast/enabled",
                    if self.multicast_scouting {
                        "true"
                    } else {
                        "false"
                    },
                )
                .map_err(zenoh_err("set multicast scouting"))?;
        }
        for (key, value) in QUEUE_KEYS.into_iter().filter(|_| !block_scheme()) {
            let own =
                self.zenoh_config.is_some() && config.get_json(key).is_ok_and(|j| is_set(key, &j));
            if !own {
                config
                    .insert_json5(key, &value.to_string())
                    .map_err(zenoh_err(format!("set {key}")))?;
            }
        }
        if self.low_latency {
            config
                .insert_json5("transport/unicast/lowlatency", "true")
                .map_err(zenoh_err("set low-latency transport"))?;
            config
                .insert_json5("transport/unicast/qos/enabled", "false")
                .map_err(zenoh_err("disable QoS for the low-latency transport"))?;
        }
        self.check_tls_files(&config)?;
        Ok(config)
    }

    /// The `--zenoh-config` file's configuration, or zenoh's default.
    fn base_config(&self) -> Result<zenoh::Config, BusError> {
        let Some(path) = &self.zenoh_config else {
            return Ok(zenoh::Config::default());
        };
        if !path.is_file() {
            return Err(config_error(format!(
                "zenoh config {}: no such file (examples: config/*.json5 in the repository)",
                path.display()
            )));
        }
        zenoh::Config::from_file(path)
            .map_err(zenoh_err(format!("read zenoh config {}", path.display())))
    }

    /// Set the mode (`--mode`, else the file's, else peer); the mode in force.
    fn set_mode(&self, config: &mut zenoh::Config) -> Result<String, BusError> {
        Ok(match (&self.mode, &self.zenoh_config) {
            (Some(m), _) => {
                if !matches!(m.as_str(), "peer" | "client" | "router") {
                    return Err(config_error(format!(
                        "--mode {m}: expected peer or client (a router is `cosim router`)"
                    )));
                }
                config
                    .insert_json5("mode", &json_str(m))
                    .map_err(zenoh_err("set mode"))?;
                m.clone()
            }
            (None, None) => {
                config
                    .insert_json5("mode", "\"peer\"")
                    .map_err(zenoh_err("set mode"))?;
                "peer".into()
            }
            (None, Some(_)) => config
                .get_json("mode")
                .ok()
                .map(|j| j.trim_matches('"').to_string())
                .unwrap_or_else(|| "peer".into()),
        })
    }

    /// Listen (`--listen`, else the file's, else a free port unless a client) and connect
    /// endpoints; a client needs one to connect to.
    fn set_endpoints(&self, config: &mut zenoh::Config, mode: &str) -> Result<(), BusError> {
        let listen_set = self.zenoh_config.is_some()
            && config
                .get_json("listen/endpoints")
                .is_ok_and(|j| is_set("listen/endpoints", &j));
        if !self.listen.is_empty() {
            config
                .insert_json5("listen/endpoints", &json_list(&self.listen))
                .map_err(zenoh_err("set listen endpoints"))?;
        } else if !listen_set && mode != "client" {
            config
                .insert_json5("listen/endpoints", &json_list(&[self.default_listen()]))
                .map_err(zenoh_err("set listen endpoints"))?;
        }
        if !self.connect.is_empty() {
            config
                .insert_json5("connect/endpoints", &json_list(&self.connect))
                .map_err(zenoh_err("set connect endpoints"))?;
        }
        if mode == "client" && self.connect.is_empty() && !self.connects_in_file(config) {
            return Err(config_error(
                "client mode needs the router's endpoint: --connect tcp/<router>:7447 (start one with `cosim router`)",
            ));
        }
        Ok(())
    }

    fn connects_in_file(&self, config: &zenoh::Config) -> bool {
        config
            .get_json("connect/endpoints")
            .is_ok_and(|j| is_set("connect/endpoints", &j))
    }

    /// Whether the zenoh config file (if any) sets listen endpoints itself.
    pub fn file_sets_listen(&self) -> bool {
        self.zenoh_config
            .as_ref()
            .and_then(|f| zenoh::Config::from_file(f).ok())
            .and_then(|c| c.get_json("listen/endpoints").ok())
            .is_some_and(|j| is_set("listen/endpoints", &j))
    }

    /// Mutual TLS with the certificates in `dir`: every endpoint must be `quic/…`, and only
    /// QUIC links are accepted ([`SECURE_LINK`]).
    fn set_certificates(
        &self,
        config: &mut zenoh::Config,
        dir: &Path,
        id: &str,
    ) -> Result<(), BusError> {
        for e in self.connect.iter().chain(&self.listen) {
            if e.starts_with("tls/") {
                return Err(config_error(format!(
                    "endpoint {e}: zenoh's tls/ link is unsound (zenoh issue 2557: one rustls stream shared by concurrent reads and writes; it can crash a node): with --tls-certs use {SECURE_LINK}/<host>:<port>, the same certificates over QUIC (UDP)"
                )));
            }
            if !e.starts_with(&format!("{SECURE_LINK}/")) {
                return Err(config_error(format!(
                    "endpoint {e}: with --tls-certs every endpoint is {SECURE_LINK}/<host>:<port>"
                )));
            }
        }
        let path = |name: String| dir.join(name).display().to_string();
        let settings = [
            ("root_ca_certificate", path("ca.pem".into())),
            ("listen_certificate", path(format!("{id}.pem"))),
            ("listen_private_key", path(format!("{id}.key"))),
            ("connect_certificate", path(format!("{id}.pem"))),
            ("connect_private_key", path(format!("{id}.key"))),
        ];
        for (key, value) in settings {
            config
                .insert_json5(&format!("transport/link/tls/{key}"), &json_str(&value))
                .map_err(|e| config_error(format!("transport/link/tls/{key}: {e}")))?;
        }
        let protocols = format!("[\"{SECURE_LINK}\"]");
        for (key, value) in [
            ("transport/link/tls/enable_mtls", "true"),
            ("transport/link/protocols", protocols.as_str()),
        ] {
            config
                .insert_json5(key, value)
                .map_err(|e| config_error(format!("{key}: {e}")))?;
        }
        Ok(())
    }

    /// Every TLS file the configuration names exists (zenoh would otherwise fail later, or
    /// only log a warning per connection attempt).
    fn check_tls_files(&self, config: &zenoh::Config) -> Result<(), BusError> {
        let source = match (&self.tls_certs, &self.zenoh_config) {
            (Some(d), _) => format!("--tls-certs {}", d.display()),
            (None, Some(f)) => format!("zenoh config {}", f.display()),
            (None, None) => return Ok(()),
        };
        for (key, what) in TLS_FILES {
            let Ok(json) = config.get_json(&format!("transport/link/tls/{key}")) else {
                continue;
            };
            let Ok(serde_json::Value::String(file)) = serde_json::from_str(&json) else {
                continue;
            };
            if !Path::new(&file).is_file() {
                return Err(config_error(format!(
                    "{source}: transport/link/tls/{key}: {file}: no such file ({what}; make certificates with `cosim certs DIR`)"
                )));
            }
        }
        Ok(())
    }

    /// Open a session as `identity`.
    pub fn open(&self, identity: &str) -> Result<Session, BusError> {
        // zenoh logs through `tracing`: RUST_LOG=… shows it (TLS refusals, access control).
        static LOG: std::sync::Once = std::sync::Once::new();
        LOG.call_once(zenoh::try_init_log_from_env);
        let config = self.config(identity)?;
        zenoh::open(config).wait().map_err(|e| {
            let reason = e.to_string();
            if reason.contains("Unable to connect") {
                let tls = if self.tls_certs.is_some() {
                    " (with TLS: its certificate must come from the same CA, and name the address you connect to)"
                } else {
                    ""
                };
                config_error(format!(
                    "nothing answered at {}: start the router or node there first (`cosim router --listen …`), check the address, and that the port is open{tls}",
                    self.connect.join(", ")
                ))
            } else {
                BusError::Transport(TransportError {
                    transport: "zenoh",
                    what: "open session".into(),
                    reason,
                })
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// zenoh reads its TCP linger at compile time from the same environment as this crate:
    /// `.cargo/config.toml` sets it to 1 s (docs/deployment.md), which only holds when cargo
    /// runs in the workspace root.
    #[test]
    fn zenoh_is_built_with_a_1_s_tcp_linger() {
        assert_eq!(
            option_env!("TCP_LINGER_TIMEOUT"),
            Some("1"),
            "build from the workspace root: cargo reads .cargo/config.toml from the folder it runs in"
        );
    }

    fn listen_of(args: &ZenohArgs) -> String {
        args.config("plant")
            .unwrap()
            .get_json("listen/endpoints")
            .unwrap()
    }

    #[test]
    fn listen_default_follows_the_connect_endpoints() {
        let local = ZenohArgs::loopback(vec!["tcp/127.0.0.1:7447".into()]);
        assert_eq!(listen_of(&local), r#"["tcp/127.0.0.1:0"]"#);
        let by_name = ZenohArgs::loopback(vec!["tcp/localhost:7447".into()]);
        assert_eq!(listen_of(&by_name), r#"["tcp/127.0.0.1:0"]"#);
        let remote = ZenohArgs::loopback(vec!["tcp/10.77.0.1:7447".into()]);
        assert_eq!(listen_of(&remote), r#"["tcp/0.0.0.0:0"]"#);
        let alone = ZenohArgs::default();
        assert_eq!(listen_of(&alone), r#"["tcp/127.0.0.1:0"]"#);
        let given = ZenohArgs {
            listen: vec!["tcp/10.77.0.2:7448".into()],
            ..remote.clone()
        };
        assert_eq!(listen_of(&given), r#"["tcp/10.77.0.2:7448"]"#);
        let client = ZenohArgs {
            mode: Some("client".into()),
            ..remote
        };
        let c = client.config("plant").unwrap();
        assert_eq!(c.get_json("mode").unwrap(), r#""client""#);
        // zenoh's default (no client entry: a client listens on nothing).
        assert!(
            !c.get_json("listen/endpoints").unwrap().contains("client"),
            "{:?}",
            c.get_json("listen/endpoints")
        );
    }

    #[test]
    fn the_shipped_configs_parse_and_keep_the_listen_default() {
        let config =
            |name: &str| PathBuf::from(format!("{}/../config/{name}", env!("CARGO_MANIFEST_DIR")));
        let peer = ZenohArgs {
            zenoh_config: Some(config("peer.json5")),
            ..ZenohArgs::default()
        };
        assert!(!peer.file_sets_listen());
        assert_eq!(listen_of(&peer), r#"["tcp/127.0.0.1:0"]"#);
        let c = peer.config("plant").unwrap();
        assert_eq!(c.get_json("transport/link/tx/lease").unwrap(), "3000");
        let client = ZenohArgs {
            zenoh_config: Some(config("client.json5")),
            connect: vec!["tcp/10.77.0.4:7447".into()],
            ..ZenohArgs::default()
        };
        assert_eq!(
            client.config("plant").unwrap().get_json("mode").unwrap(),
            r#""client""#
        );
        for f in ["router.json5", "mtls-acl.json5", "router-mtls-acl.json5"] {
            zenoh::Config::from_file(config(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        }
        let acl = zenoh::Config::from_file(config("mtls-acl.json5")).unwrap();
        assert_eq!(
            acl.get_json("access_control/default_permission").unwrap(),
            r#""deny""#
        );
    }

    #[test]
    fn bad_options_name_the_fix() {
        let err = |args: ZenohArgs| args.config("plant").unwrap_err().to_string();
        let bad_mode = ZenohArgs {
            mode: Some("router-ish".into()),
            ..ZenohArgs::default()
        };
        assert!(err(bad_mode).contains("--mode router-ish: expected peer or client"));
        let lonely_client = ZenohArgs {
            mode: Some("client".into()),
            ..ZenohArgs::default()
        };
        assert!(err(lonely_client).contains("client mode needs the router's endpoint"));
        let no_file = ZenohArgs {
            zenoh_config: Some("does/not/exist.json5".into()),
            ..ZenohArgs::default()
        };
        assert!(err(no_file).contains("zenoh config does/not/exist.json5: no such file"));
        let dir = std::env::temp_dir().join(format!("cosim-tls-{}", std::process::id()));
        let tcp_with_tls = ZenohArgs {
            tls_certs: Some(dir.clone()),
            connect: vec!["tcp/127.0.0.1:7447".into()],
            ..ZenohArgs::default()
        };
        assert!(err(tcp_with_tls)
            .contains("endpoint tcp/127.0.0.1:7447: with --tls-certs every endpoint is quic/"));
        // zenoh's TLS link is refused, naming why and the fix.
        let unsound = ZenohArgs {
            tls_certs: Some(dir.clone()),
            connect: vec!["tls/127.0.0.1:7447".into()],
            ..ZenohArgs::default()
        };
        let e = err(unsound);
        assert!(
            e.contains(
                "endpoint tls/127.0.0.1:7447: zenoh's tls/ link is unsound (zenoh issue 2557"
            ) && e.contains("use quic/<host>:<port>"),
            "{e}"
        );
        let missing = ZenohArgs {
            tls_certs: Some(dir.clone()),
            ..ZenohArgs::default()
        };
        let e = err(missing);
        assert!(
            e.contains("transport/link/tls/root_ca_certificate")
                && e.contains("ca.pem: no such file")
                && e.contains("cosim certs"),
            "{e}"
        );
    }

    #[test]
    fn certificates_set_mutual_tls_over_quic_only() {
        let dir = std::env::temp_dir().join(format!("cosim-tls-ok-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for f in ["ca.pem", "observer.pem", "observer.key"] {
            std::fs::write(dir.join(f), "x").unwrap();
        }
        let args = ZenohArgs {
            tls_certs: Some(dir.clone()),
            connect: vec!["quic/10.77.0.1:7447".into()],
            ..ZenohArgs::default()
        };
        let c = args.config("observer").unwrap();
        assert_eq!(
            c.get_json("transport/link/tls/enable_mtls").unwrap(),
            "true"
        );
        assert!(c
            .get_json("transport/link/tls/connect_certificate")
            .unwrap()
            .ends_with("observer.pem\""));
        assert_eq!(
            c.get_json("listen/endpoints").unwrap(),
            r#"["quic/0.0.0.0:0"]"#
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}

//! `cosim router`: a zenoh router for runs whose nodes cannot all reach each other (several
//! hosts, nodes in client mode, one place for access control).
//!
//! A router passes pub/sub, queries and liveliness between its clients (and between clients
//! and peers), so nodes started with `--mode client --connect tcp/<router>:7447` need to reach
//! the router only. It does not pass messages between two *peers*: peers connected to it find
//! each other by gossip and talk directly (see docs/deployment.md).

use anyhow::{Context, Result};
use bus::ZenohArgs;
use std::io::Write as _;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use zenoh::Wait;

/// The port a router listens on unless told otherwise (zenoh's own default).
pub const DEFAULT_PORT: u16 = 7447;

/// The options of a router: router mode, and `<proto>/0.0.0.0:7447` if no listen endpoint
/// is given on the command line or in the zenoh config file.
pub fn options(zenoh: &ZenohArgs) -> ZenohArgs {
    let mut z = zenoh.clone();
    z.mode = Some("router".into());
    if z.listen.is_empty() && !z.file_sets_listen() {
        z.listen = vec![format!("{}/0.0.0.0:{DEFAULT_PORT}", z.link_protocol())];
    }
    z
}

/// Run a router until `stop` is set (SIGINT, SIGTERM). Prints where it listens.
pub fn serve(zenoh: &ZenohArgs, stop: Arc<AtomicBool>) -> Result<()> {
    let opts = options(zenoh);
    let session = opts.open("router").context("start the zenoh router")?;
    let listening = if opts.listen.is_empty() {
        "the zenoh config's listen endpoints".to_string()
    } else {
        opts.listen.join(", ")
    };
    let _ = writeln!(
        std::io::stdout(),
        "cosim router {} listening on {listening}",
        session.zid()
    );
    while !stop.load(Ordering::SeqCst) {
        std::thread::sleep(Duration::from_millis(100));
    }
    session
        .close()
        .wait()
        .map_err(|e| anyhow::anyhow!("close the router: {e}"))?;
    Ok(())
}

//! Several "hosts" on one machine: Linux network namespaces joined by a bridge.
//!
//! [`Net::new`] makes a namespace per host (`10.77.0.<i+1>/24` on its `eth0`) and one more
//! holding the bridge; every host reaches the others through its veth pair only (each
//! namespace has its own loopback, so `127.0.0.1` of one host is not another's). Needs root
//! and `ip` (iproute2); where namespaces cannot be made, [`Net::new`] says why and the test
//! skips. Everything is removed on drop.

use std::process::Command;

/// Why namespaces cannot be used here, or `None` if they can.
pub fn unavailable() -> Option<String> {
    let probe = format!("cosim-probe-{}", std::process::id());
    match Command::new("ip").args(["netns", "add", &probe]).output() {
        Err(e) => Some(format!("`ip` (iproute2) not runnable: {e}")),
        Ok(o) if !o.status.success() => Some(format!(
            "`ip netns add` failed (needs root): {}",
            String::from_utf8_lossy(&o.stderr).trim()
        )),
        Ok(_) => {
            let _ = Command::new("ip").args(["netns", "del", &probe]).output();
            None
        }
    }
}

/// The skip line a test prints when namespaces are unavailable.
pub fn skip(test: &str, why: &str) {
    eprintln!("SKIPPED {test}: network namespaces unavailable ({why}); run as root with iproute2");
}

/// Hosts in namespaces on one bridge.
pub struct Net {
    hosts: Vec<String>,
    bridge: String,
}

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("ip {}: {e}", args.join(" ")))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

impl Net {
    /// `n` hosts named `<tag>…`; `Err` says why namespaces cannot be made.
    pub fn new(tag: &str, n: usize) -> Result<Net, String> {
        if let Some(why) = unavailable() {
            return Err(why);
        }
        let base = format!("cz{}{tag}", std::process::id());
        let mut net = Net {
            hosts: Vec::new(),
            bridge: format!("{base}-br"),
        };
        ip(&["netns", "add", &net.bridge])?;
        ip(&["-n", &net.bridge, "link", "set", "lo", "up"])?;
        ip(&["-n", &net.bridge, "link", "add", "br0", "type", "bridge"])?;
        ip(&["-n", &net.bridge, "link", "set", "br0", "up"])?;
        for i in 0..n {
            let host = format!("{base}-h{i}");
            ip(&["netns", "add", &host])?;
            net.hosts.push(host.clone());
            let port = format!("vb{i}");
            ip(&[
                "-n",
                &host,
                "link",
                "add",
                "eth0",
                "type",
                "veth",
                "peer",
                "name",
                &port,
                "netns",
                &net.bridge,
            ])?;
            ip(&["-n", &net.bridge, "link", "set", &port, "master", "br0"])?;
            ip(&["-n", &net.bridge, "link", "set", &port, "up"])?;
            let addr = format!("{}/24", net.addr(i));
            ip(&["-n", &host, "addr", "add", &addr, "dev", "eth0"])?;
            ip(&["-n", &host, "link", "set", "eth0", "up"])?;
            ip(&["-n", &host, "link", "set", "lo", "up"])?;
        }
        Ok(net)
    }

    /// Address of host `i`.
    pub fn addr(&self, i: usize) -> String {
        format!("10.77.0.{}", i + 1)
    }

    /// A command that runs `program` on host `i`.
    pub fn command(&self, i: usize, program: &std::path::Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.hosts[i]]).arg(program);
        c
    }

    /// Take host `i`'s network link down (`up = false`) or bring it back.
    pub fn set_link(&self, i: usize, up: bool) -> Result<(), String> {
        let state = if up { "up" } else { "down" };
        ip(&["-n", &self.hosts[i], "link", "set", "eth0", state])
    }
}

impl Drop for Net {
    fn drop(&mut self) {
        for h in self.hosts.iter().chain(std::iter::once(&self.bridge)) {
            let _ = Command::new("ip").args(["netns", "del", h]).output();
        }
    }
}

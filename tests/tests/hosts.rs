//! Separate hosts: the nodes in network namespaces of their own (peer to peer, and through a
//! router in client mode), mutual TLS with certificates made at test time, access control
//! against a stranger with a valid certificate, and bad configurations that must end a node
//! with one clear line.

#![allow(clippy::unwrap_used)]

use cosim_tests::netns::{skip, Net};
use cosim_tests::*;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

const RUN_TIMEOUT: Duration = Duration::from_secs(180);

fn config(name: &str) -> String {
    format!("{}/../config/{name}", env!("CARGO_MANIFEST_DIR"))
}

fn in_process_trace(scenario: &Path, out: &Path) {
    let o = output(
        cosim()
            .args(["run", "--in-process", "--quiet"])
            .arg(scenario)
            .arg("--trace")
            .arg(out),
        RUN_TIMEOUT,
    );
    assert_ok(&o, "in-process reference");
}

fn spawn(mut cmd: Command, log: &Path) -> Child {
    let f = std::fs::File::create(log).unwrap();
    cmd.stdin(Stdio::null())
        .stdout(f.try_clone().unwrap())
        .stderr(f)
        .spawn()
        .unwrap()
}

fn logs(dir: &Scratch, names: &[&str]) -> String {
    names
        .iter()
        .map(|n| {
            format!(
                "--- {n}:\n{}",
                std::fs::read_to_string(dir.path(&format!("{n}.log"))).unwrap_or_default()
            )
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// Where the nodes of a multi-host run sit and how they reach each other.
struct Layout<'a> {
    net: &'a Net,
    plant: usize,
    controller: usize,
    /// observer, trace sink and recorder
    others: usize,
    /// zenoh options of the plant, and of everyone else
    plant_args: Vec<String>,
    node_args: Vec<String>,
}

/// Run the paper line with every node on its host of `layout`; returns the trace path.
fn run_on_hosts(dir: &Scratch, layout: &Layout, run: &str) -> PathBuf {
    let line = scenario("paper-line");
    let net = layout.net;
    let node = |host: usize, name: &str, extra: &[&str], zenoh: &[String]| {
        let mut c = net.command(host, &bin(name));
        c.args(["--run-id", run]).args(extra).args(zenoh);
        spawn(c, &dir.path(&format!("{name}.log")))
    };
    let mcap = dir.path("run.mcap");
    let mut children = vec![
        (
            "plant",
            node(
                layout.plant,
                "plant",
                &[
                    "--scenario",
                    line.to_str().unwrap(),
                    "--require",
                    "trace,recorder",
                    "--peer-timeout",
                    "30",
                ],
                &layout.plant_args,
            ),
        ),
        (
            "controller",
            node(layout.controller, "controller", &[], &layout.node_args),
        ),
        (
            "observer",
            node(layout.others, "observer", &[], &layout.node_args),
        ),
        (
            "recorder",
            node(
                layout.others,
                "recorder",
                &["--out", mcap.to_str().unwrap()],
                &layout.node_args,
            ),
        ),
    ];
    let trace = dir.path("hosts.csv");
    let mut sink = net.command(layout.others, &bin("cosim"));
    sink.args(["trace", "--run-id", run, "--quiet", "--trace"])
        .arg(&trace)
        .args(&layout.node_args);
    let sink = output(&mut sink, RUN_TIMEOUT);
    let names = ["plant", "controller", "observer", "recorder"];
    assert_ok(&sink, &format!("cosim trace\n{}", logs(dir, &names)));
    for (name, child) in children.iter_mut() {
        let st = wait_timeout(child, Duration::from_secs(30));
        assert_eq!(st.code(), Some(0), "{name}:\n{}", logs(dir, &names));
    }
    // The recording of the nodes on three hosts is complete.
    let report = output(cosim().arg("report").arg(&mcap).arg("--json"), RUN_TIMEOUT);
    assert_ok(&report, "cosim report");
    let json: serde_json::Value = serde_json::from_slice(&report.stdout).unwrap();
    assert_eq!(json["finished"], true, "{json}");
    assert_eq!(json["summary"]["steps"], 16001, "{json}");
    for t in json["topics"].as_array().unwrap() {
        assert_eq!(t["missing"], 0, "{t}");
    }
    trace
}

fn assert_same_trace(got: &Path, reference: &Path, what: &str) {
    let (a, b) = (std::fs::read(got).unwrap(), std::fs::read(reference).unwrap());
    assert!(
        a == b,
        "{what}: trace differs from the in-process one ({} vs {} bytes)",
        a.len(),
        b.len()
    );
}

/// Plant, controller, and observer + recorder + trace sink on three hosts, peer to peer. The
/// plant listens on its address; the others only `--connect` to it (no --listen: a node whose
/// connect endpoint is another host listens on every interface, and gossip tells the others).
#[test]
fn three_hosts_peer_to_peer_give_the_in_process_trace() {
    let _g = serial();
    let net = match Net::new("p2p", 3) {
        Ok(n) => n,
        Err(why) => return skip("three_hosts_peer_to_peer", &why),
    };
    let dir = Scratch::new("p2p");
    let plant_at = format!("tcp/{}:7447", net.addr(0));
    let peer = config("peer.json5");
    let layout = Layout {
        net: &net,
        plant: 0,
        controller: 1,
        others: 2,
        plant_args: vec![
            "--listen".into(),
            plant_at.clone(),
            "--zenoh-config".into(),
            peer.clone(),
        ],
        node_args: vec![
            "--connect".into(),
            plant_at,
            "--zenoh-config".into(),
            peer,
        ],
    };
    let trace = run_on_hosts(&dir, &layout, &run_id("p2p"));
    let reference = dir.path("ref.csv");
    in_process_trace(&scenario("paper-line"), &reference);
    assert_same_trace(&trace, &reference, "three hosts, peer to peer");
}

/// The same through a router on a fourth host: every node in client mode reaches the router
/// only (config/router.json5, config/client.json5).
#[test]
fn three_hosts_through_a_router_give_the_in_process_trace() {
    let _g = serial();
    let net = match Net::new("rt", 4) {
        Ok(n) => n,
        Err(why) => return skip("three_hosts_through_a_router", &why),
    };
    let dir = Scratch::new("router");
    let mut router = net.command(3, &bin("cosim"));
    router.args(["router", "--zenoh-config", &config("router.json5")]);
    let mut router = spawn(router, &dir.path("router.log"));
    let client = vec![
        "--zenoh-config".to_string(),
        config("client.json5"),
        "--connect".into(),
        format!("tcp/{}:7447", net.addr(3)),
    ];
    // The router must be up before a client's one attempt.
    let mut up = false;
    for _ in 0..100 {
        if std::fs::read_to_string(dir.path("router.log"))
            .unwrap_or_default()
            .contains("listening on")
        {
            up = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(up, "router did not start: {}", logs(&dir, &["router"]));
    let layout = Layout {
        net: &net,
        plant: 0,
        controller: 1,
        others: 2,
        plant_args: client.clone(),
        node_args: client,
    };
    let trace = run_on_hosts(&dir, &layout, &run_id("router"));
    signal(router.id(), SIGINT);
    let st = wait_timeout(&mut router, Duration::from_secs(10));
    assert_eq!(st.code(), Some(0), "router exit: {}", logs(&dir, &["router"]));
    let reference = dir.path("ref.csv");
    in_process_trace(&scenario("paper-line"), &reference);
    assert_same_trace(&trace, &reference, "three hosts through a router");
}

const SIGINT: i32 = 2;

/// Start a lockstep run on loopback with every link over mutual TLS; returns the launcher.
fn tls_run(dir: &Scratch, scenario: &Path, run: &str, port: u16, certs: &Path, cfg: &str) -> Child {
    let mut c = cosim();
    c.arg("run")
        .arg(scenario)
        .args(["--run-id", run, "--quiet", "--no-record", "--listen"])
        .arg(format!("tls/127.0.0.1:{port}"))
        .arg("--tls-certs")
        .arg(certs)
        .args(["--zenoh-config", &config(cfg), "--trace"])
        .arg(dir.path(&format!("{cfg}.csv")));
    spawn(c, &dir.path(&format!("{cfg}.log")))
}

fn intruder(run: &str, port: u16, certs: &Path, extra: &[&str]) -> Command {
    let mut c = Command::new(bin("intruder"));
    c.args(["--run-id", run, "--connect"])
        .arg(format!("tls/127.0.0.1:{port}"))
        .arg("--tls-certs")
        .arg(certs)
        .args(extra);
    c
}

fn certs(dir: &Path, nodes: &str) {
    let o = output(
        cosim().arg("certs").arg(dir).args(["--nodes", nodes]),
        Duration::from_secs(30),
    );
    assert_ok(&o, "cosim certs");
}

/// Mutual TLS on every link (certificates made now, by `cosim certs`) with the access rules of
/// config/mtls-acl.json5:
/// - the run gives the in-process trace;
/// - a process holding a certificate of another CA is refused (client mode: one attempt, exit
///   2 naming the endpoint), while the same attempt with our CA gets in;
/// - a process with a certificate of our CA but identity `intruder` puts commands that would
///   turn the ship for every step: the plant never applies one (the trace equals the
///   undisturbed one). Without the access rules the same intruder does change the run.
#[test]
fn mutual_tls_refuses_a_foreign_ca_and_access_control_a_wrong_identity() {
    let _g = serial();
    let dir = Scratch::new("mtls");
    let pki = dir.path("pki");
    let foreign = dir.path("foreign");
    certs(&pki, "plant,observer,controller,trace,recorder,intruder");
    certs(&foreign, "controller");
    let short = dir.scenario("paper-line", &[("duration = 800.0", "duration = 40.0")]);
    let reference = dir.path("ref.csv");
    in_process_trace(&short, &reference);

    // With access control.
    let run = run_id("mtls");
    let port = free_port();
    let mut launcher = tls_run(&dir, &short, &run, port, &pki, "mtls-acl.json5");
    drop(wait_for_port(port, Duration::from_secs(20), "the launcher's TLS endpoint"));
    // Our CA, client mode: gets in (opens, puts nothing, leaves).
    let ok = output(
        &mut intruder(&run, port, &pki, &["--mode", "client", "--seconds", "0"]),
        Duration::from_secs(30),
    );
    // Another CA: refused.
    let refused = output(
        &mut intruder(
            &run,
            port,
            &foreign,
            &["--mode", "client", "--tls-identity", "controller", "--seconds", "0"],
        ),
        Duration::from_secs(30),
    );
    let attack = output(
        &mut intruder(
            &run,
            port,
            &pki,
            &["--zenoh-config", &config("peer.json5"), "--steps", "801", "--seconds", "4", "--pause-ms", "100"],
        ),
        Duration::from_secs(30),
    );
    let st = wait_timeout(&mut launcher, RUN_TIMEOUT);
    assert_eq!(st.code(), Some(0), "{}", logs(&dir, &["mtls-acl.json5"]));
    assert_ok(&ok, "a client with our CA's certificate");
    assert_eq!(refused.status.code(), Some(2), "foreign CA");
    let why = String::from_utf8_lossy(&refused.stderr);
    assert!(
        why.contains(&format!("nothing answered at tls/127.0.0.1:{port}"))
            && why.contains("same CA"),
        "{why}"
    );
    assert_ok(&attack, "intruder");
    let puts: u64 = String::from_utf8_lossy(&attack.stdout)
        .split_whitespace()
        .nth(1)
        .and_then(|n| n.parse().ok())
        .unwrap_or(0);
    assert!(puts >= 801, "the intruder put {puts} commands");
    assert_same_trace(&dir.path("mtls-acl.json5.csv"), &reference, "mTLS + ACL under attack");

    // The same attack without access rules (mutual TLS only) changes the run.
    let run = run_id("mtls-open");
    let port = free_port();
    let mut launcher = tls_run(&dir, &short, &run, port, &pki, "peer.json5");
    drop(wait_for_port(port, Duration::from_secs(20), "the launcher's TLS endpoint"));
    let attack = output(
        &mut intruder(
            &run,
            port,
            &pki,
            &["--zenoh-config", &config("peer.json5"), "--steps", "801", "--seconds", "4", "--pause-ms", "100"],
        ),
        Duration::from_secs(30),
    );
    assert_ok(&attack, "intruder without access rules");
    let _ = wait_timeout(&mut launcher, RUN_TIMEOUT);
    let open = std::fs::read(dir.path("peer.json5.csv")).unwrap_or_default();
    assert!(
        open != std::fs::read(&reference).unwrap(),
        "without access control the intruder should have changed the run"
    );
}

/// Bad configurations end a node within a bounded time, with one line naming the file, the
/// endpoint or the run.
#[test]
fn bad_configuration_ends_a_node_with_one_clear_line() {
    let line = scenario("paper-line");
    let line = line.to_str().unwrap();
    let closed = free_port();
    let bounded = Duration::from_secs(20);
    let err_of = |args: &[&str]| -> (Option<i32>, String) {
        let o = output(Command::new(bin("plant")).args(args), bounded);
        let text = String::from_utf8_lossy(&o.stderr).trim().to_string();
        (o.status.code(), text)
    };
    // A missing certificate file.
    let (code, e) = err_of(&[
        "--run-id", "bad-cert", "--scenario", line, "--tls-certs", "/nonexistent-certs",
    ]);
    assert_eq!(code, Some(1), "{e}");
    assert!(
        e.contains("/nonexistent-certs/ca.pem: no such file") && e.contains("cosim certs"),
        "{e}"
    );
    assert_eq!(e.lines().count(), 1, "{e}");
    // A router that is not there (client mode: one attempt).
    let (code, e) = err_of(&[
        "--run-id", "no-router", "--scenario", line, "--mode", "client", "--connect",
        &format!("tcp/127.0.0.1:{closed}"),
    ]);
    assert_eq!(code, Some(1), "{e}");
    assert!(e.contains(&format!("nothing answered at tcp/127.0.0.1:{closed}")), "{e}");
    assert_eq!(e.lines().count(), 1, "{e}");
    // An unreachable endpoint (peer mode keeps trying; the start barrier's timeout ends it).
    let (code, e) = err_of(&[
        "--run-id", "unreachable", "--scenario", line, "--peer-timeout", "2", "--connect",
        &format!("tcp/127.0.0.1:{closed}"),
    ]);
    assert_eq!(code, Some(1), "{e}");
    assert!(
        e.contains("connected to no zenoh peer or router")
            && e.contains(&format!("nothing answered at tcp/127.0.0.1:{closed}")),
        "{e}"
    );
    assert_eq!(e.lines().count(), 1, "{e}");
    // A wrong run id: the plant sees nodes of another run.
    let port = free_port();
    let listen = format!("tcp/127.0.0.1:{port}");
    let mut other = Command::new(bin("observer"))
        .args(["--run-id", "the-other-run", "--scenario", line, "--listen", &listen])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let (code, e) = err_of(&[
        "--run-id", "my-run", "--scenario", line, "--peer-timeout", "3", "--connect", &listen,
    ]);
    let _ = other.kill();
    let _ = other.wait();
    assert_eq!(code, Some(1), "{e}");
    assert!(
        e.contains("nodes of other runs are there: `the-other-run`") && e.contains("--run-id"),
        "{e}"
    );
    assert_eq!(e.lines().count(), 1, "{e}");
}

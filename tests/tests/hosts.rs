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
    let mut children = [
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
    let (a, b) = (
        std::fs::read(got).unwrap(),
        std::fs::read(reference).unwrap(),
    );
    assert!(
        a == b,
        "{what}: trace differs from the in-process one ({} vs {} bytes): {}",
        a.len(),
        b.len(),
        cosim_tests::trace_difference(&a, &b)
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
    paper_line_on_three_hosts(
        &dir,
        &net,
        vec![
            "--listen".into(),
            plant_at.clone(),
            "--zenoh-config".into(),
            peer.clone(),
        ],
        vec!["--connect".into(), plant_at, "--zenoh-config".into(), peer],
        "p2p",
        "three hosts, peer to peer",
    );
}

/// The paper line in lockstep with the plant on host 0, the controller on host 1 and the rest
/// on host 2 (the plant's and the other nodes' zenoh arguments given): its trace must equal
/// the in-process one.
fn paper_line_on_three_hosts(
    dir: &Scratch,
    net: &Net,
    plant_args: Vec<String>,
    node_args: Vec<String>,
    tag: &str,
    what: &str,
) {
    let layout = Layout {
        net,
        plant: 0,
        controller: 1,
        others: 2,
        plant_args,
        node_args,
    };
    let trace = run_on_hosts(dir, &layout, &run_id(tag));
    let reference = dir.path("ref.csv");
    in_process_trace(&scenario("paper-line"), &reference);
    assert_same_trace(&trace, &reference, what);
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
    paper_line_on_three_hosts(
        &dir,
        &net,
        client.clone(),
        client,
        "router",
        "three hosts through a router",
    );
    signal(router.id(), SIGINT);
    let st = wait_timeout(&mut router, Duration::from_secs(10));
    assert_eq!(
        st.code(),
        Some(0),
        "router exit: {}",
        logs(&dir, &["router"])
    );
}

/// Plant, controller, and observer + recorder + trace sink on three hosts, every link QUIC
/// with mutual TLS (certificates made now, naming each host's address) and the access rules
/// of config/mtls-acl.json5: the lockstep trace equals the in-process one and the recording
/// is complete.
#[test]
fn three_hosts_over_mutual_tls_and_access_control_give_the_in_process_trace() {
    let _g = serial();
    let net = match Net::new("tls", 3) {
        Ok(n) => n,
        Err(why) => return skip("three_hosts_over_mutual_tls", &why),
    };
    let dir = Scratch::new("hosts-mtls");
    let pki = dir.path("pki");
    let hosts: Vec<String> = (0..3).map(|i| net.addr(i)).collect();
    certs(&pki, "plant,observer,controller,trace,recorder", &hosts);
    let plant_at = format!("quic/{}:7447", net.addr(0));
    let acl = config("mtls-acl.json5");
    let tls = |endpoint: &str, at: &str| -> Vec<String> {
        vec![
            endpoint.into(),
            at.into(),
            "--tls-certs".into(),
            pki.display().to_string(),
            "--zenoh-config".into(),
            acl.clone(),
        ]
    };
    paper_line_on_three_hosts(
        &dir,
        &net,
        tls("--listen", &plant_at),
        tls("--connect", &plant_at),
        "hosts-mtls",
        "three hosts over mutual TLS + ACL",
    );
}

const SIGINT: i32 = 2;

/// Start a lockstep run on loopback with every link over mutual TLS; returns the launcher.
fn tls_run(dir: &Scratch, scenario: &Path, run: &str, port: u16, certs: &Path, cfg: &str) -> Child {
    let mut c = cosim();
    c.arg("run")
        .arg(scenario)
        .args(["--run-id", run, "--quiet", "--no-record", "--listen"])
        .arg(format!("quic/127.0.0.1:{port}"))
        .arg("--tls-certs")
        .arg(certs)
        .args(["--zenoh-config", &config(cfg), "--trace"])
        .arg(dir.path(&format!("{cfg}.csv")));
    spawn(c, &dir.path(&format!("{cfg}.log")))
}

fn intruder(run: &str, port: u16, certs: &Path, extra: &[&str]) -> Command {
    let mut c = Command::new(bin("intruder"));
    c.args(["--run-id", run, "--connect"])
        .arg(format!("quic/127.0.0.1:{port}"))
        .arg("--tls-certs")
        .arg(certs)
        .args(extra);
    c
}

/// The intruder (our CA, identity `intruder`) forging a full-thrust, 0.3 rad rudder command
/// for each of the 801 steps of the shortened run every 100 ms, and answering each
/// measurement it hears with one for that step, for `seconds`: (commands put, answers).
fn forge_commands(run: &str, port: u16, pki: &Path, seconds: u32) -> (u64, u64) {
    let o = output(
        &mut intruder(
            run,
            port,
            pki,
            &[
                "--zenoh-config",
                &config("peer.json5"),
                "--steps",
                "801",
                "--seconds",
                &seconds.to_string(),
                "--pause-ms",
                "100",
                "--react",
            ],
        ),
        Duration::from_secs(30 + u64::from(seconds)),
    );
    assert_ok(&o, "intruder");
    // "intruder: PUTS commands put on KEY, ANSWERS of them answers to measurements heard"
    let out = String::from_utf8_lossy(&o.stdout).to_string();
    let words: Vec<&str> = out.split_whitespace().collect();
    let count = |i: usize| -> u64 {
        words
            .get(i)
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("the intruder's count {i} in {out:?}"))
    };
    (count(1), count(6))
}

/// A launcher's QUIC endpoint is bound: its UDP port is in /proc/net/udp (QUIC has no
/// listening TCP socket to connect to).
fn wait_for_launcher(port: u16) {
    let bound = format!("0100007F:{port:04X}");
    let deadline = std::time::Instant::now() + Duration::from_secs(20);
    while std::time::Instant::now() < deadline {
        let table = std::fs::read_to_string("/proc/net/udp").unwrap_or_default();
        if table
            .lines()
            .any(|l| l.split_whitespace().nth(1) == Some(bound.as_str()))
        {
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    panic!("the launcher's QUIC endpoint 127.0.0.1:{port}/udp was not bound within 20 s");
}

/// A free UDP port on loopback (QUIC's).
fn free_udp_port() -> u16 {
    bus::free_loopback_port_for("quic").expect("a free UDP port on loopback")
}

/// `cosim certs DIR --nodes NODES`, the certificates also valid for `sans`.
fn certs(dir: &Path, nodes: &str, sans: &[String]) {
    let mut c = cosim();
    c.arg("certs").arg(dir).args(["--nodes", nodes]);
    if !sans.is_empty() {
        c.args(["--san", &sans.join(",")]);
    }
    let o = output(&mut c, Duration::from_secs(30));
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
    certs(
        &pki,
        "plant,observer,controller,trace,recorder,intruder",
        &[],
    );
    certs(&foreign, "controller", &[]);
    let short = dir.scenario("paper-line", &[("duration = 800.0", "duration = 40.0")]);
    let reference = dir.path("ref.csv");
    in_process_trace(&short, &reference);

    // With access control.
    let run = run_id("mtls");
    let port = free_udp_port();
    let mut launcher = tls_run(&dir, &short, &run, port, &pki, "mtls-acl.json5");
    wait_for_launcher(port);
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
            &[
                "--mode",
                "client",
                "--tls-identity",
                "controller",
                "--seconds",
                "0",
            ],
        ),
        Duration::from_secs(30),
    );
    let (puts, answers) = forge_commands(&run, port, &pki, 4);
    let st = wait_timeout(&mut launcher, RUN_TIMEOUT);
    assert_eq!(st.code(), Some(0), "{}", logs(&dir, &["mtls-acl.json5"]));
    assert_ok(&ok, "a client with our CA's certificate");
    assert_eq!(refused.status.code(), Some(2), "foreign CA");
    let why = String::from_utf8_lossy(&refused.stderr);
    assert!(
        why.contains(&format!("nothing answered at quic/127.0.0.1:{port}"))
            && why.contains("same CA"),
        "{why}"
    );
    assert!(puts >= 801, "the intruder put {puts} commands");
    assert_eq!(
        answers, 0,
        "access control lets the intruder hear no measurement"
    );
    assert_same_trace(
        &dir.path("mtls-acl.json5.csv"),
        &reference,
        "mTLS + ACL under attack",
    );

    // The same attack without access rules (mutual TLS only) changes the run. A run of 200 s
    // (4001 steps, seconds of wall time) so that the intruder is surely in it for a while.
    let longer = dir.scenario("paper-line", &[("duration = 800.0", "duration = 200.0")]);
    let longer_reference = dir.path("ref-200.csv");
    in_process_trace(&longer, &longer_reference);
    let run = run_id("mtls-open");
    let port = free_udp_port();
    let mut launcher = tls_run(&dir, &longer, &run, port, &pki, "peer.json5");
    wait_for_launcher(port);
    let (_, answers) = forge_commands(&run, port, &pki, 8);
    let _ = wait_timeout(&mut launcher, RUN_TIMEOUT);
    assert!(
        answers > 0,
        "the intruder heard no measurement of the open run: {}",
        logs(&dir, &["peer.json5"])
    );
    let open = std::fs::read(dir.path("peer.json5.csv")).unwrap_or_default();
    assert!(
        open != std::fs::read(&longer_reference).unwrap(),
        "without access control the intruder's {answers} answers should have changed the run"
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
        "--run-id",
        "bad-cert",
        "--scenario",
        line,
        "--tls-certs",
        "/nonexistent-certs",
    ]);
    assert_eq!(code, Some(1), "{e}");
    assert!(
        e.contains("/nonexistent-certs/ca.pem: no such file") && e.contains("cosim certs"),
        "{e}"
    );
    assert_eq!(e.lines().count(), 1, "{e}");
    // A router that is not there (client mode: one attempt).
    let (code, e) = err_of(&[
        "--run-id",
        "no-router",
        "--scenario",
        line,
        "--mode",
        "client",
        "--connect",
        &format!("tcp/127.0.0.1:{closed}"),
    ]);
    assert_eq!(code, Some(1), "{e}");
    assert!(
        e.contains(&format!("nothing answered at tcp/127.0.0.1:{closed}")),
        "{e}"
    );
    assert_eq!(e.lines().count(), 1, "{e}");
    // An unreachable endpoint (peer mode keeps trying; the start barrier's timeout ends it).
    let (code, e) = err_of(&[
        "--run-id",
        "unreachable",
        "--scenario",
        line,
        "--peer-timeout",
        "2",
        "--connect",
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
        .args([
            "--run-id",
            "the-other-run",
            "--scenario",
            line,
            "--listen",
            &listen,
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let (code, e) = err_of(&[
        "--run-id",
        "my-run",
        "--scenario",
        line,
        "--peer-timeout",
        "3",
        "--connect",
        &listen,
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

/// Wall clock now, ns since the epoch (what every envelope's `wall_ns` holds).
fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// The events of a recording: (sender's wall clock ns, kind, detail, node).
fn recorded_events(mcap: &Path) -> Vec<(u64, String, String, String)> {
    let bytes = std::fs::read(mcap).unwrap();
    let mut out = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic != "/events" {
            continue;
        }
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        out.push((
            m.publish_time,
            v["kind"].as_str().unwrap_or("").to_string(),
            v["detail"].as_str().unwrap_or("").to_string(),
            v["node"].as_str().unwrap_or("").to_string(),
        ));
    }
    out
}

/// The hosts of the partition tests, one node each (the trace sink beside the plant).
const PARTITION_HOSTS: [&str; 4] = ["plant", "controller", "observer", "recorder"];

/// A network partition in real time: the host of `cut` (one of [`PARTITION_HOSTS`], each
/// node on a host of its own) loses its link for 10 s mid-run (`ip link set eth0 down`, then
/// up). The run survives (the plant holds, then applies the safe command; everyone waits up
/// to `[runtime] reconnect_timeout` for the others), zenoh re-dials (config/peer.json5: 3 s
/// lease, retries every ≤ 1 s) and the vessel converges again. No node other than `cut` is
/// dropped by anyone, and the recording is complete: what the cut lost on the wire comes back
/// from the publishers' caches.
fn partition(cut: &str) {
    let _g = serial();
    let net = match Net::new("part", PARTITION_HOSTS.len()) {
        Ok(n) => n,
        Err(why) => return skip(&format!("partition of the {cut}"), &why),
    };
    let host_of = |name: &str| PARTITION_HOSTS.iter().position(|n| *n == name).unwrap_or(0);
    let dir = Scratch::new(&format!("partition-{cut}"));
    const RTF: f64 = 4.0;
    let s = dir.scenario(
        "paper-line",
        &[
            ("duration = 800.0", "duration = 400.0"),
            (
                "step_timeout = 10.0",
                "step_timeout = 10.0\nreconnect_timeout = 20.0",
            ),
        ],
    );
    let run = run_id("partition");
    let plant_at = format!("tcp/{}:7447", net.addr(0));
    let peer = config("peer.json5");
    let zenoh = ["--connect", &plant_at, "--zenoh-config", &peer];
    let node = |name: &str, extra: &[&str]| {
        let mut c = net.command(host_of(name), &bin(name));
        c.args(["--run-id", &run]).args(extra);
        spawn(c, &dir.path(&format!("{name}.log")))
    };
    let mcap = dir.path("partition.mcap");
    let rtf = RTF.to_string();
    let mut children = [
        (
            "plant",
            node(
                "plant",
                &[
                    "--scenario",
                    s.to_str().unwrap(),
                    "--require",
                    "trace,recorder",
                    "--realtime",
                    &rtf,
                    "--listen",
                    &plant_at,
                    "--zenoh-config",
                    &peer,
                ],
            ),
        ),
        ("controller", node("controller", &zenoh)),
        ("observer", node("observer", &zenoh)),
        (
            "recorder",
            node(
                "recorder",
                &[&["--out", mcap.to_str().unwrap()], &zenoh[..]].concat(),
            ),
        ),
    ];
    let trace = dir.path("partition.csv");
    let mut sink = net.command(host_of("plant"), &bin("cosim"));
    sink.args(["trace", "--run-id", &run, "--quiet", "--trace"])
        .arg(&trace)
        .args(zenoh);
    let mut sink = spawn(sink, &dir.path("trace.log"));
    // 400 s at RTF 4 is 100 s of wall time; cut the link 30 s in, for 10 s.
    std::thread::sleep(Duration::from_secs(30));
    let down_ns = wall_ns();
    net.set_link(host_of(cut), false).unwrap();
    std::thread::sleep(Duration::from_secs(10));
    net.set_link(host_of(cut), true).unwrap();
    let up_ns = wall_ns();
    let names = ["plant", "controller", "observer", "recorder", "trace"];
    let st = wait_timeout(&mut sink, RUN_TIMEOUT);
    assert_eq!(st.code(), Some(0), "trace sink:\n{}", logs(&dir, &names));
    for (name, child) in children.iter_mut() {
        let st = wait_timeout(child, Duration::from_secs(30));
        assert_eq!(st.code(), Some(0), "{name}:\n{}", logs(&dir, &names));
    }
    let events = recorded_events(&mcap);
    let when = |kind: &str, text: &str| {
        events
            .iter()
            .find(|(_, k, d, _)| k == kind && d.contains(text))
            .map(|(t, _, _, _)| *t)
            .unwrap_or_else(|| {
                panic!(
                    "no {kind} event with {text:?}: {events:?}\n{}",
                    logs(&dir, &names)
                )
            })
    };
    let secs = |a: u64, b: u64| (a as f64 - b as f64) / 1e9;
    // The plant's own account of the cut node (for the recorder's cut, recovered from the
    // plant's cache: it was published while the recorder was away).
    let left = when("node_left", &format!("{cut} left at step"));
    let back = when("node_joined", &format!("{cut} is back"));
    eprintln!(
        "partition of the {cut}: loss noticed {:.2} s after the link went down; back {:.2} s after the link came up",
        secs(left, down_ns),
        secs(back, up_ns)
    );
    assert!(secs(left, down_ns) < 6.0, "loss noticed late");
    assert!(
        secs(back, up_ns) < 5.0,
        "reconnect took {:.2} s",
        secs(back, up_ns)
    );
    if cut == "controller" {
        let safe = when("degraded", "safe command");
        eprintln!(
            "partition: safe command {:.2} s after the cut",
            secs(safe, down_ns)
        );
    }
    // No healthy node was dropped by anyone: the only node that left is the one cut off (a
    // publisher blocked on the cut-off host used to stall its healthy peers past their lease).
    let dropped: Vec<_> = events
        .iter()
        .filter(|(t, k, d, _)| {
            // (A cut recorder saw everyone leave: its own notes read "<node> left (<key>)". At
            // the end the sinks leave, as they should, once they hold every `Done`.)
            let own_view = cut == "recorder" && d.contains(" left (cosim/");
            k == "node_left" && !d.starts_with(cut) && !own_view && *t < up_ns + 20_000_000_000
        })
        .collect();
    assert!(
        dropped.is_empty(),
        "healthy nodes dropped: {dropped:?}\n{}",
        logs(&dir, &names)
    );
    // The recording is complete on every key: what the cut lost on the wire came back from
    // the publishers' caches.
    let report = output(cosim().arg("report").arg(&mcap).arg("--json"), RUN_TIMEOUT);
    assert_ok(&report, "cosim report");
    let json: serde_json::Value = serde_json::from_slice(&report.stdout).unwrap();
    let mut recovered = 0;
    for t in json["topics"].as_array().unwrap() {
        assert_eq!(t["missing"], 0, "{t}\n{}", logs(&dir, &names));
        recovered += t["recovered"].as_u64().unwrap_or(0);
    }
    let measurements = json["topics"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| {
            t["key"]
                .as_str()
                .unwrap_or("")
                .ends_with("plant/measurement")
        })
        .cloned()
        .unwrap_or_else(|| panic!("no measurements in {json}"));
    assert_eq!(measurements["received"], 8001, "{measurements}");
    eprintln!(
        "partition of the {cut}: {recovered} message(s) recovered from the publishers' caches"
    );
    let recorded = recorder::RecordedRun::open(&mcap).unwrap();
    let seqs: Vec<u64> = recorded.measurements.iter().map(|m| m.seq).collect();
    assert_eq!(
        seqs,
        (0..8001).collect::<Vec<u64>>(),
        "measurements in order, once"
    );
    // The vessel on the path again: true cross-track error of the line (ψ_f = 40°, through
    // the origin) within 1 m over the last 60 s.
    let text = std::fs::read_to_string(&trace).unwrap();
    let rows: Vec<Vec<f64>> = text
        .lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .map(|v| v.parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect();
    // The trace has no rows for the steps the partition took the controller's outputs from
    // (≈ lease + outage + reconnect of wall time).
    let gap = 8001 - rows.len();
    let outage_steps = (secs(back, down_ns) * RTF / 0.05) as usize;
    eprintln!("partition of the {cut}: {gap} steps without controller output (outage {outage_steps} steps)");
    assert!(
        gap <= outage_steps + 80,
        "{gap} rows missing for an outage of {outage_steps} steps"
    );
    assert_eq!(rows.last().map(|r| r[0]), Some(400.0));
    let psi_f = 40f64.to_radians();
    let y_e = |r: &Vec<f64>| -r[1] * psi_f.sin() + r[2] * psi_f.cos();
    let worst_end = rows
        .iter()
        .filter(|r| r[0] >= 340.0)
        .map(|r| y_e(r).abs())
        .fold(0.0, f64::max);
    assert!(
        worst_end < 1.0,
        "|y_e| over the last 60 s up to {worst_end:.2} m"
    );
}

#[test]
fn a_partitioned_controller_reconnects_and_the_vessel_converges_again() {
    partition("controller");
}

#[test]
fn a_partitioned_observer_costs_only_its_own_links() {
    partition("observer");
}

/// The recorder's host cut: nobody else is dropped, and what the recorder missed comes back
/// from the caches. (It lost a healthy node in 3 of 4 runs while zenoh's TCP sockets lingered
/// 10 s on close and replies to the cut recorder were `Block`: docs/deployment.md.)
#[test]
fn a_partitioned_recorder_recovers_what_it_missed() {
    partition("recorder");
}

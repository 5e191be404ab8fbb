//! Plant, observer and controller as separate processes over zenoh on loopback.

#![allow(clippy::unwrap_used)]

use cosim_tests::*;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const RUN_TIMEOUT: Duration = Duration::from_secs(120);

fn run_trace(args: &[&str], trace: &std::path::Path) -> std::process::Output {
    let out = output(
        cosim().args(args).arg("--trace").arg(trace).arg("--quiet"),
        RUN_TIMEOUT,
    );
    assert_ok(&out, &format!("cosim {args:?}"));
    out
}

/// The acceptance test of the step protocol: a distributed lockstep run and an in-process
/// run of the same scenario write byte-identical traces, for all three scenarios; running
/// the distributed circle twice gives the same bytes again (determinism).
#[test]
fn distributed_and_in_process_traces_are_byte_identical() {
    let _g = serial();
    let dir = Scratch::new("identical");
    for name in [
        "paper-circle",
        "paper-line",
        "waypoints",
        "compare/line-ilos",
        "compare/noisy-line-moe2014",
    ] {
        let s = scenario(name);
        let s = s.to_str().unwrap();
        // The ILOS law runs as the same controller node (its own law, the same processes).
        let file = name.replace('/', "-");
        let a = dir.path(&format!("{file}-distributed.csv"));
        let b = dir.path(&format!("{file}-in-process.csv"));
        // The circle is recorded (trace assembled from the recorder's log); the others use
        // the launcher's live trace sink.
        let mcap = dir.path(&format!("{file}.mcap"));
        let mut args = vec!["run", s];
        if name == "paper-circle" {
            args.extend(["--out", mcap.to_str().unwrap()]);
        } else {
            args.push("--no-record");
        }
        run_trace(&args, &a);
        run_trace(&["run", s, "--in-process"], &b);
        let (ta, tb) = (std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
        assert_eq!(
            ta.iter().filter(|&&c| c == b'\n').count(),
            16002,
            "{name}: header + 16001 rows"
        );
        assert!(ta == tb, "{name}: distributed and in-process traces differ");
        if name == "paper-circle" {
            let c = dir.path("paper-circle-again.csv");
            run_trace(
                &["run", s, "--out", dir.path("again.mcap").to_str().unwrap()],
                &c,
            );
            assert!(
                std::fs::read(&c).unwrap() == ta,
                "two distributed runs differ"
            );
        }
    }
}

/// The nodes are distinct processes; SIGINT to the launcher stops them all cleanly.
#[test]
fn sigint_to_the_launcher_leaves_no_child() {
    let _g = serial();
    let dir = Scratch::new("sigint");
    let mut launcher = cosim()
        .args([
            "run",
            scenario("paper-circle").to_str().unwrap(),
            "--realtime",
            "1",
            "--quiet",
        ])
        .arg("--out")
        .arg(dir.path("sigint.mcap"))
        .arg("--summary-json")
        .arg(dir.path("s.json"))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until the three nodes run.
    let kids = wait_for_children(
        launcher.id(),
        &["plant", "observer", "controller", "recorder"],
        Duration::from_secs(15),
    );
    assert_eq!(
        kids.len(),
        4,
        "plant, observer, controller, recorder: {kids:?}"
    );
    let pids: Vec<u32> = kids.iter().map(|(p, _)| *p).collect();
    let distinct: std::collections::BTreeSet<u32> = pids.iter().copied().collect();
    assert!(distinct.len() == 4 && !distinct.contains(&launcher.id()));
    std::thread::sleep(Duration::from_millis(1500));
    signal(launcher.id(), 2);
    let status = wait_timeout(&mut launcher, Duration::from_secs(15));
    assert_eq!(status.code(), Some(130), "a stopped run exits 130");
    for p in pids {
        assert!(
            !alive(p),
            "child {p} still running after the launcher exited"
        );
    }
}

/// The plant alone gives up after its peer timeout and names who is missing where.
#[test]
fn plant_alone_names_the_missing_nodes() {
    let _g = serial();
    let dir = Scratch::new("alone");
    let s = dir.scenario(
        "paper-circle",
        &[("peer_timeout = 10.0", "peer_timeout = 5.0")],
    );
    let run = run_id("alone");
    let start = Instant::now();
    let out = output(
        Command::new(bin("plant")).args(["--run-id", &run, "--scenario", s.to_str().unwrap()]),
        Duration::from_secs(30),
    );
    let took = start.elapsed().as_secs_f64();
    assert_eq!(out.status.code(), Some(1));
    assert!((4.5..8.0).contains(&took), "gave up after {took:.2} s");
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("timed out after 5.0 s waiting for missing nodes: observer, controller"),
        "{err}"
    );
    assert!(
        err.contains(&format!(
            "cosim/{run}/alive/observer, cosim/{run}/alive/controller"
        )),
        "{err}"
    );
    assert_eq!(err.lines().count(), 1, "{err}");
}

/// The plant (listening on `listen`, waiting for a trace sink), the observer and the
/// controller started by hand for run `run` of `scenario`, each with `extra` arguments and its
/// standard error in `logs` (none: inherited): (name, process) in that order.
fn nodes_by_hand(
    run: &str,
    listen: &str,
    scenario: &std::path::Path,
    extra: &[&std::ffi::OsStr],
    logs: Option<&Scratch>,
) -> Vec<(&'static str, std::process::Child)> {
    let spawn = |name: &'static str, own: &[&str]| {
        let mut cmd = Command::new(bin(name));
        cmd.args(["--run-id", run])
            .args(own)
            .args(extra)
            .stdin(Stdio::null());
        if let Some(dir) = logs {
            cmd.stderr(std::fs::File::create(dir.path(&format!("{name}.log"))).unwrap());
        }
        (name, cmd.spawn().unwrap())
    };
    let s = scenario.to_str().unwrap();
    vec![
        spawn(
            "plant",
            &["--scenario", s, "--listen", listen, "--require", "trace"],
        ),
        spawn("observer", &["--connect", listen]),
        spawn("controller", &["--connect", listen]),
    ]
}

/// Nodes started by hand with only --listen/--connect and a run id, plus a standalone
/// trace sink, complete the paper scenario; the trace equals the in-process one.
#[test]
fn nodes_started_by_hand_complete_the_scenario() {
    let _g = serial();
    let dir = Scratch::new("byhand");
    let run = run_id("byhand");
    let port = free_port();
    let listen = format!("tcp/127.0.0.1:{port}");
    let circle = scenario("paper-circle");
    let mut nodes = nodes_by_hand(&run, &listen, &circle, &[], None);
    let trace = dir.path("byhand.csv");
    let sink = output(
        trace_sink(&run, &listen, &trace)
            .arg("--summary-json")
            .arg(dir.path("byhand.json")),
        RUN_TIMEOUT,
    );
    assert_ok(&sink, "cosim trace");
    for (name, child) in &mut nodes {
        let st = wait_timeout(child, Duration::from_secs(20));
        assert_eq!(st.code(), Some(0), "{name} exit status");
    }
    let reference = dir.path("ref.csv");
    run_trace(
        &["run", circle.to_str().unwrap(), "--in-process"],
        &reference,
    );
    assert!(
        std::fs::read(&trace).unwrap() == std::fs::read(&reference).unwrap(),
        "by-hand trace differs from in-process"
    );
    let s = summary(&dir.path("byhand.json"));
    assert_eq!(s["steps"], 16001);
    assert!(s["final_y_bf"].as_f64().unwrap().abs() < 0.1);
}

/// Bytes a process has received on its established TCP connections (`ss -tinp`), 0 once it
/// is gone.
fn bytes_received(pid: u32) -> u64 {
    let Ok(out) = Command::new("ss")
        .args(["-tinpH", "state", "established"])
        .output()
    else {
        return 0;
    };
    let text = String::from_utf8_lossy(&out.stdout);
    let owner = format!("pid={pid},");
    let mut lines = text.lines();
    let mut total = 0;
    while let Some(line) = lines.next() {
        if !line.contains(&owner) {
            continue;
        }
        let info = lines.next().unwrap_or("");
        total += info
            .split_whitespace()
            .find_map(|w| w.strip_prefix("bytes_received:")?.parse::<u64>().ok())
            .unwrap_or(0);
    }
    total
}

/// A trace sink that stalls mid-run (SIGSTOP for 1 s; every node's TCP buffers kept small)
/// misses the copies its publishers drop towards it (`CongestionControl::Drop`): it fetches
/// them from their publication caches as the run goes on, says how many, and the lockstep
/// trace still equals the in-process one byte for byte. (Without the repair such a trace
/// lacked about 1 000 rows per second of stall and held old estimates; a lockstep run goes
/// through a cache's 300 s of run in seconds, so a repair at the end alone found them gone.
/// The 1-byte difference of a hosts run with one core busy was this.)
#[test]
fn a_stalled_trace_sink_fetches_what_it_missed_from_the_caches() {
    let _g = serial();
    let dir = Scratch::new("stall");
    let run = run_id("stall");
    let port = free_port();
    let listen = format!("tcp/127.0.0.1:{port}");
    let line = scenario("paper-line");
    // A lease well past the stall (the others drop a peer silent for longer), and small TCP
    // buffers: what the stall holds up overflows the publishers' queues within the stall.
    let cfg = dir.path("small-buffers.json5");
    std::fs::write(
        &cfg,
        "{ transport: { link: { tx: { lease: 20000 }, tcp: { so_rcvbuf: 8192, so_sndbuf: 8192 } } } }",
    )
    .unwrap();
    let zenoh = [std::ffi::OsStr::new("--zenoh-config"), cfg.as_os_str()];
    let mut nodes = nodes_by_hand(&run, &listen, &line, &zenoh, Some(&dir));
    let trace = dir.path("stall.csv");
    let sink_log = dir.path("trace.log");
    let mut sink = cosim()
        .args(["trace", "--run-id", &run, "--connect", &listen, "--quiet"])
        .arg("--zenoh-config")
        .arg(&cfg)
        .arg("--trace")
        .arg(&trace)
        .stdin(Stdio::null())
        .stderr(std::fs::File::create(&sink_log).unwrap())
        .spawn()
        .unwrap();
    // Stall it once the loop's traffic flows (1 MB in: some 1 500 of the 16 001 steps).
    let pid = sink.id();
    let start = Instant::now();
    while bytes_received(pid) < 1_000_000 && start.elapsed() < RUN_TIMEOUT {
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(
        start.elapsed() < RUN_TIMEOUT,
        "the sink never received the run"
    );
    signal(pid, 19); // SIGSTOP
    std::thread::sleep(Duration::from_secs(1));
    signal(pid, 18); // SIGCONT
    let st = wait_timeout(&mut sink, RUN_TIMEOUT);
    let log = std::fs::read_to_string(&sink_log).unwrap();
    assert_eq!(st.code(), Some(0), "cosim trace: {log}");
    for (name, child) in &mut nodes {
        let st = wait_timeout(child, Duration::from_secs(30));
        assert_eq!(st.code(), Some(0), "{name} exit status");
    }
    // It missed copies and fetched them: the count it names is of messages really taken.
    let fetched: u64 = log
        .lines()
        .find_map(|l| {
            l.strip_prefix("trace sink: ")?
                .split(' ')
                .next()?
                .parse()
                .ok()
        })
        .unwrap_or_else(|| panic!("the sink fetched nothing: {log}"));
    eprintln!("the stalled sink fetched {fetched} messages from the caches");
    assert!(fetched > 0, "{log}");
    // The plant's flow control held the loop for the stopped sink: "waited 0.4 s for a
    // lagging sink" on its last line (without it the plant never waits for a trace sink).
    let plant_log = std::fs::read_to_string(dir.path("plant.log")).unwrap();
    let waited: f64 = plant_log
        .split(", waited ")
        .nth(1)
        .and_then(|r| r.split(' ').next()?.parse().ok())
        .unwrap_or_else(|| panic!("the plant never waited for the stalled sink: {plant_log}"));
    eprintln!("the plant waited {waited} s for it");
    assert!((0.05..5.0).contains(&waited), "{plant_log}");
    assert!(!log.contains("warning"), "{log}");
    let reference = dir.path("ref.csv");
    run_trace(&["run", line.to_str().unwrap(), "--in-process"], &reference);
    let (a, b) = (
        std::fs::read(&trace).unwrap(),
        std::fs::read(&reference).unwrap(),
    );
    assert!(
        a == b,
        "stalled sink's trace differs from the in-process one: {}",
        trace_difference(&a, &b)
    );
}

/// Real time at RTF 20: 800 s of simulation take 40 s ± 10 %.
#[test]
fn realtime_20_takes_40_seconds() {
    let _g = serial();
    let dir = Scratch::new("rt");
    let json = dir.path("rt.json");
    let start = Instant::now();
    let out = output(
        cosim()
            .args([
                "run",
                scenario("paper-circle").to_str().unwrap(),
                "--realtime",
                "20",
                "--quiet",
            ])
            .arg("--out")
            .arg(dir.path("rt.mcap"))
            .arg("--summary-json")
            .arg(&json),
        RUN_TIMEOUT,
    );
    let wall = start.elapsed().as_secs_f64();
    assert_ok(&out, "cosim run");
    assert!((36.0..44.0).contains(&wall), "RTF 20 run took {wall:.2} s");
    let s = summary(&json);
    let misses = s["deadline_misses"].as_u64().unwrap();
    // How many steps miss the 2.5 ms budget is the machine's: about 0.3 % on an idle 2-vCPU
    // VM, 1-9 % with one core busy (173 and 1 390 of 16 001 measured). Their bound is the
    // lockstep bench's (issue 18); here each must be counted once, and the recording must
    // say the same.
    let run = recorder::RecordedRun::open(&dir.path("rt.mcap")).unwrap();
    let steps = miss_steps(&run);
    assert_eq!(
        steps.len() as u64,
        misses,
        "summary against the recorded events"
    );
    assert!(steps.windows(2).all(|w| w[0] < w[1]), "a step missed twice");
    assert!(s["final_y_bf"].as_f64().unwrap().abs() < 0.5, "{s}");
}

/// The steps of the plant's deadline-miss events in a recording, in order.
fn miss_steps(run: &recorder::RecordedRun) -> Vec<u64> {
    let mut steps: Vec<u64> = run
        .node_events
        .iter()
        .filter(|e| {
            e.body.kind == protocol::EventKind::DeadlineMiss && e.body.node == protocol::Node::Plant
        })
        .map(|e| e.step)
        .collect();
    steps.sort_unstable();
    steps
}

/// A controller slowed on purpose misses deadlines; the plant holds the last command,
/// counts the misses, publishes them as events, and the run still finishes.
#[test]
fn slow_controller_misses_are_counted_and_the_run_finishes() {
    let _g = serial();
    let dir = Scratch::new("slow");
    let s = dir.scenario("paper-circle", &[("duration = 800.0", "duration = 40.0")]);
    let json = dir.path("slow.json");
    let out = output(
        cosim()
            .args(["run", s.to_str().unwrap(), "--realtime", "20", "--quiet"])
            .args([
                "--debug-controller-delay-ms",
                "10",
                "--debug-controller-delay-every",
                "50",
            ])
            .arg("--out")
            .arg(dir.path("slow.mcap"))
            .arg("--summary-json")
            .arg(&json),
        RUN_TIMEOUT,
    );
    assert_ok(&out, "cosim run");
    let err = String::from_utf8(out.stderr).unwrap();
    let s = summary(&json);
    let misses = s["deadline_misses"].as_u64().unwrap();
    let steps = miss_steps(&recorder::RecordedRun::open(&dir.path("slow.mcap")).unwrap());
    assert_eq!(
        steps.len() as u64,
        misses,
        "summary against the recorded events"
    );
    // Every delay of 10 ms at a 2.5 ms budget (steps 50, 100, …, 750) costs a miss of its
    // step or of the few after it, while the controller catches up. (Misses elsewhere are
    // the machine's: a busy core adds some.)
    for d in (50..=750).step_by(50) {
        assert!(
            steps.iter().any(|&k| (d..=d + 4).contains(&k)),
            "no miss at steps {d}..={}: {steps:?}",
            d + 4
        );
    }
    assert!(
        err.contains(&format!("deadline_miss {misses}")),
        "events must match the count: {err}"
    );
    assert!(
        err.contains("plant: exit status: 0, observer: exit status: 0, controller: exit status: 0"),
        "{err}"
    );
}

/// A zenoh client that is not ours (the eclipse-zenoh Python package) subscribes to the
/// documented key expressions during a run and decodes the measurements.
#[test]
fn python_zenoh_client_subscribes_to_the_run() {
    let _g = serial();
    let dir = Scratch::new("python");
    let run = run_id("py");
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let key = format!("cosim/{run}/**");
    let mut py = python_client(
        port,
        &["--key", &key, "--seconds", "60", "--until-end"],
        Stdio::piped(),
    );
    let trace = dir.path("py.csv");
    let circle = scenario("paper-circle");
    let out = output(
        cosim()
            .args([
                "run",
                circle.to_str().unwrap(),
                "--run-id",
                &run,
                "--connect",
                &endpoint,
                "--quiet",
                "--no-record",
                "--trace",
            ])
            .arg(&trace),
        RUN_TIMEOUT,
    );
    assert_ok(&out, "cosim run");
    let st = wait_timeout(&mut py, Duration::from_secs(30));
    let mut stdout = String::new();
    std::io::Read::read_to_string(py.stdout.as_mut().unwrap(), &mut stdout).unwrap();
    assert!(st.success(), "python exited with {st}");
    let counts: serde_json::Value =
        serde_json::from_str(stdout.trim()).expect("python prints JSON");
    for key in [
        "plant/measurement",
        "plant/truth",
        "observer/estimate",
        "controller/command",
        "controller/guidance",
        "plant/end",
    ] {
        let n = counts["counts"][format!("cosim/{run}/{key}")]
            .as_u64()
            .unwrap_or(0);
        assert!(n > 0, "python saw no {key}: {counts}");
    }
    // The last measurement it decoded is the one in the trace.
    let text = std::fs::read_to_string(&trace).unwrap();
    let last: Vec<f64> = text
        .lines()
        .last()
        .unwrap()
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    assert_eq!(counts["last_measurement"]["step"], 16000);
    assert_eq!(counts["last_measurement"]["x"].as_f64().unwrap(), last[1]);
    assert_eq!(counts["last_measurement"]["y"].as_f64().unwrap(), last[2]);
}

/// Malformed bytes from the network are data, not a crash: a foreign client puts garbage on
/// the command key during a lockstep run; the plant counts and publishes decode errors, the
/// run completes and its trace is unchanged.
#[test]
fn malformed_messages_are_counted_and_the_run_goes_on() {
    let _g = serial();
    let dir = Scratch::new("garbage");
    let run = run_id("garbage");
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let command_key = format!("cosim/{run}/controller/command");
    let key = format!("cosim/{run}/**");
    let mut py = python_client(
        port,
        &[
            "--key",
            &key,
            "--seconds",
            "60",
            "--until-end",
            "--garbage-to",
            &command_key,
            "--garbage-count",
            "3",
        ],
        Stdio::null(),
    );
    let line = scenario("paper-line");
    let trace = dir.path("garbage.csv");
    let out = output(
        cosim()
            .args([
                "run",
                line.to_str().unwrap(),
                "--run-id",
                &run,
                "--connect",
                &endpoint,
            ])
            .args(["--quiet", "--no-record", "--trace"])
            .arg(&trace),
        RUN_TIMEOUT,
    );
    assert_ok(&out, "cosim run with garbage on the command key");
    assert!(wait_timeout(&mut py, Duration::from_secs(30)).success());
    let err = String::from_utf8(out.stderr).unwrap();
    let decode_errors: u64 = err
        .lines()
        .find_map(|l| l.strip_prefix("events: "))
        .and_then(|ev| ev.split(", ").find_map(|e| e.strip_prefix("decode_error ")))
        .and_then(|n| n.parse().ok())
        .unwrap_or(0);
    // The plant and the launcher's trace sink both subscribe to commands: 3 each.
    assert_eq!(decode_errors, 6, "{err}");
    let reference = dir.path("ref.csv");
    run_trace(&["run", line.to_str().unwrap(), "--in-process"], &reference);
    assert!(
        std::fs::read(&trace).unwrap() == std::fs::read(&reference).unwrap(),
        "garbage changed the trace"
    );
}

/// Two runs with different run ids on one zenoh network (the second launcher connects to
/// the first) do not see each other: both complete with their own traces, and neither
/// recording holds a single message of the other run (every envelope carries its own run id,
/// every key is under its own run, no node reported bytes of a foreign run).
#[test]
fn two_runs_on_one_network_stay_apart() {
    let _g = serial();
    let dir = Scratch::new("apart");
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let circle = dir.scenario("paper-circle", &[("duration = 800.0", "duration = 100.0")]);
    let line = dir.scenario("paper-line", &[("duration = 800.0", "duration = 100.0")]);
    let (ta, tb) = (dir.path("a.csv"), dir.path("b.csv"));
    let (ma, mb) = (dir.path("a.mcap"), dir.path("b.mcap"));
    let spawn = |s: &std::path::Path,
                 run: &str,
                 flag: &str,
                 trace: &std::path::Path,
                 mcap: &std::path::Path| {
        cosim()
            .args(["run", s.to_str().unwrap(), "--run-id", run, flag, &endpoint])
            .args(["--quiet", "--trace"])
            .arg(trace)
            .arg("--out")
            .arg(mcap)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let (ra, rb) = (run_id("apart-a"), run_id("apart-b"));
    let mut a = spawn(&circle, &ra, "--listen", &ta, &ma);
    std::thread::sleep(Duration::from_millis(300));
    let mut b = spawn(&line, &rb, "--connect", &tb, &mb);
    assert_eq!(wait_timeout(&mut a, RUN_TIMEOUT).code(), Some(0));
    assert_eq!(wait_timeout(&mut b, RUN_TIMEOUT).code(), Some(0));
    for (s, t, name) in [(&circle, &ta, "circle"), (&line, &tb, "line")] {
        let reference = dir.path(&format!("{name}-ref.csv"));
        run_trace(&["run", s.to_str().unwrap(), "--in-process"], &reference);
        assert!(
            std::fs::read(t).unwrap() == std::fs::read(&reference).unwrap(),
            "{name}: the other run's traffic leaked in"
        );
    }
    for (mcap, own, other) in [(&ma, &ra, &rb), (&mb, &rb, &ra)] {
        let run = recorder::RecordedRun::open(mcap).unwrap();
        assert!(run.finished);
        let ids: std::collections::BTreeSet<&str> = run
            .measurements
            .iter()
            .map(|e| e.run_id.as_str())
            .chain(run.truths.iter().map(|e| e.run_id.as_str()))
            .chain(run.estimates.iter().map(|e| e.run_id.as_str()))
            .chain(run.guidance.iter().map(|e| e.run_id.as_str()))
            .chain(run.commands.iter().map(|e| e.run_id.as_str()))
            .collect();
        assert_eq!(ids, [own.as_str()].into(), "{own}: envelopes of {ids:?}");
        assert_eq!(run.measurements.len(), 2001, "{own}");
        for key in run.counts.keys().filter(|k| k.starts_with("cosim/")) {
            assert!(
                key.starts_with(&format!("cosim/{own}/")),
                "{own}: key {key}"
            );
            assert!(!key.contains(other.as_str()), "{own}: key {key}");
        }
        let foreign = run
            .events
            .iter()
            .filter(|e| e.kind == protocol::EventKind::DecodeError)
            .count();
        assert_eq!(
            foreign, 0,
            "{own}: a node saw bytes it could not take as its run's"
        );
    }
}

/// A foreign peer on every data key that answers each message with a duplicate, a stale
/// replay, garbage and a truncated copy changes nothing: in each of three lockstep runs the
/// trace equals the in-process trace byte for byte, and the nodes counted what they threw
/// away. (`scripts/hostile-runs 20` runs the same on the full scenario.)
#[test]
fn a_hostile_peer_leaves_the_lockstep_trace_unchanged() {
    let _g = serial();
    let dir = Scratch::new("hostile");
    let line = dir.scenario("paper-line", &[("duration = 800.0", "duration = 100.0")]);
    let reference = dir.path("ref.csv");
    run_trace(&["run", line.to_str().unwrap(), "--in-process"], &reference);
    let reference = std::fs::read(&reference).unwrap();
    for seed in 1..=3 {
        let run = run_id("hostile");
        let port = free_port();
        let mut peer = python_script(
            "hostile.py",
            port,
            &[
                "--run",
                &run,
                "--seed",
                &seed.to_string(),
                "--seconds",
                "60",
            ],
            Stdio::piped(),
        );
        let trace = dir.path(&format!("hostile-{seed}.csv"));
        let out = output(
            cosim()
                .args(["run", line.to_str().unwrap(), "--run-id", &run])
                .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
                .args(["--quiet", "--no-record", "--trace"])
                .arg(&trace),
            RUN_TIMEOUT,
        );
        assert_ok(&out, "cosim run with a hostile peer");
        assert!(wait_python(&mut peer, port, Duration::from_secs(75)).success());
        let mut sent = String::new();
        std::io::Read::read_to_string(peer.stdout.as_mut().unwrap(), &mut sent).unwrap();
        let sent: serde_json::Value = serde_json::from_str(sent.trim()).expect("peer's JSON");
        for kind in ["duplicate", "stale", "garbage", "truncated"] {
            assert!(
                sent["sent"][kind].as_u64().unwrap_or(0) > 1000,
                "seed {seed}: the peer put too few {kind}: {sent}"
            );
        }
        let err = String::from_utf8(out.stderr).unwrap();
        let count = |kind: &str| -> u64 {
            err.lines()
                .find_map(|l| l.strip_prefix("events: "))
                .and_then(|ev| ev.split(", ").find_map(|e| e.strip_prefix(kind)))
                .and_then(|n| n.trim().parse().ok())
                .unwrap_or(0)
        };
        assert!(count("decode_error ") > 1000, "seed {seed}: {err}");
        assert!(count("stale_message ") > 100, "seed {seed}: {err}");
        assert!(
            std::fs::read(&trace).unwrap() == reference,
            "seed {seed}: the hostile peer changed the trace"
        );
    }
}

//! Lockstep steps/s of the paper circle with every node its own process on this machine,
//! beside a zenoh ping-pong between two processes with the same session settings (the
//! `bus` crate: peer mode, loopback TCP, CongestionControl::Block, express, one inbox).
//!
//! Needs the node binaries: `cargo build --release --workspace` first, then
//! `cargo bench -p cosim --bench lockstep` (`-- recorder`: only the recorder's cost, with and
//! without receipts; `-- fmu`: only our controller FMU in fmu-node
//! against the built-in controller). Target: lockstep ≥ 0.5 × ping-pong; the FMU controller
//! ≥ 0.9 × the built-in one.

#![allow(clippy::unwrap_used)]

use anyhow::{Context, Result};
use bus::{Bus, Incoming, ZenohArgs};
use protocol::{Command, Data, Measurement, Node, RunId, ScenarioText, Topic};
use scenario::Scenario;
use std::path::PathBuf;
use std::time::{Duration, Instant};

const ROUND_TRIPS: u64 = 20_000;

fn bin_dir() -> PathBuf {
    // target/release/deps/lockstep-… → target/release
    let exe = std::env::current_exe().expect("the bench knows its own path");
    exe.parent()
        .and_then(|p| p.parent())
        .map(PathBuf::from)
        .expect("bench lives in target/<profile>/deps")
}

/// The other side of the ping-pong, as `node`: takes every measurement and, if `answer`
/// (the echo), answers it with a command; a silent one is a subscriber as the observer, the
/// recorder and the trace sink are in lockstep.
fn peer(port: u16, run: &str, node: Node, answer: bool) -> Result<()> {
    let args = ZenohArgs::loopback(vec![format!("tcp/127.0.0.1:{port}")]);
    let mut bus = Bus::open(&args, RunId::new(run)?, node)?;
    bus.subscribe(Topic::Measurement)?;
    if answer {
        bus.advertise(Topic::Command)?;
    }
    bus.watch_liveliness()?;
    bus.declare_alive()?;
    loop {
        match bus.recv_timeout(Duration::from_secs(5))? {
            Some(Incoming::Data {
                data: Data::Measurement(env),
                ..
            }) => {
                if answer {
                    bus.publish(env.step, env.t, &Command::default())?;
                }
                if env.step + 1 == ROUND_TRIPS {
                    break;
                }
            }
            Some(_) => {}
            None => break,
        }
    }
    std::thread::sleep(Duration::from_millis(200));
    bus.close();
    Ok(())
}

/// Ping side: returns (round trips/s, p50 µs). The two buses keep no receipts (the wire's
/// round trip alone; the pong process inherits the setting).
fn ping() -> Result<(f64, f64)> {
    ping_with(&[])
}

/// The same with `listeners` also subscribed to the ping (each its own process).
fn ping_with(listeners: &[Node]) -> Result<(f64, f64)> {
    std::env::set_var("COSIM_RECEIPTS", "off");
    let got = ping_pong(listeners);
    std::env::remove_var("COSIM_RECEIPTS");
    got
}

fn ping_pong(listeners: &[Node]) -> Result<(f64, f64)> {
    let port = bus::free_loopback_port()?;
    let run = format!("pingpong-{}", std::process::id());
    let args = ZenohArgs {
        listen: vec![format!("tcp/127.0.0.1:{port}")],
        ..ZenohArgs::default()
    };
    let mut bus = Bus::open(&args, RunId::new(&run)?, Node::Plant)?;
    bus.subscribe(Topic::Command)?;
    bus.advertise(Topic::Measurement)?;
    bus.watch_liveliness()?;
    bus.declare_alive()?;
    let mut child = std::process::Command::new(std::env::current_exe()?)
        .args(["--pong", &port.to_string(), &run])
        .spawn()
        .context("start the pong process")?;
    let mut others = Vec::new();
    for node in listeners {
        others.push(
            std::process::Command::new(std::env::current_exe()?)
                .args(["--listen-only", &port.to_string(), &run, &node.to_string()])
                .spawn()
                .context("start a listening process")?,
        );
    }
    let mut mesh = vec![Node::Plant, Node::Controller];
    mesh.extend_from_slice(listeners);
    bus.wait_for_mesh(&mesh, Duration::from_secs(10), |_| true)?;
    let mut lat = Vec::with_capacity(ROUND_TRIPS as usize);
    let start = Instant::now();
    for k in 0..ROUND_TRIPS {
        let t0 = Instant::now();
        bus.publish(k, 0.0, &Measurement::default())?;
        loop {
            match bus.recv_timeout(Duration::from_secs(5))? {
                Some(Incoming::Data { .. }) => break,
                Some(_) => {}
                None => anyhow::bail!("pong stopped answering at round trip {k}"),
            }
        }
        lat.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    let wall = start.elapsed().as_secs_f64();
    let _ = child.wait();
    for mut other in others {
        let _ = other.wait();
    }
    bus.close();
    lat.sort_by(f64::total_cmp);
    Ok((ROUND_TRIPS as f64 / wall, lat[lat.len() / 2]))
}

const CIRCLE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../scenarios/paper-circle.toml"
);

fn circle() -> Result<(Scenario, ScenarioText)> {
    let source = scenario::Source::read(std::path::Path::new(CIRCLE))?;
    let scenario = source.parse()?;
    let text: ScenarioText = source.into();
    Ok((scenario, text))
}

/// The same node loops taking turns on one thread over the in-memory transport (`bus::coop`):
/// (steps, stepping s).
fn in_memory() -> Result<(u64, f64)> {
    let (scenario, text) = circle()?;
    let opts = cosim::memory::Options {
        run_id: RunId::new(&format!("bench-mem-{}", std::process::id()))?,
        record: None,
        quiet: true,
    };
    let out = cosim::memory::run(&scenario, &text, &opts)?;
    Ok((out.records.len() as u64, out.stepping_wall_s))
}

fn lockstep(record: Option<PathBuf>) -> Result<(u64, f64, f64)> {
    lockstep_with(record, ZenohArgs::default())
}

fn lockstep_with(record: Option<PathBuf>, zenoh: ZenohArgs) -> Result<(u64, f64, f64)> {
    lockstep_fmus(record, zenoh, Vec::new())
}

/// A lockstep run with `fmus` taking their roles (fmu-node processes).
fn lockstep_fmus(
    record: Option<PathBuf>,
    zenoh: ZenohArgs,
    fmus: Vec<(Node, PathBuf)>,
) -> Result<(u64, f64, f64)> {
    let (scenario, text) = circle()?;
    let opts = cosim::distributed::Options {
        bin_dir: bin_dir(),
        run_id: RunId::new(&format!("bench-{}", std::process::id()))?,
        realtime: None,
        zenoh,
        controller_args: Vec::new(),
        observer_args: Vec::new(),
        plant_args: Vec::new(),
        trace_from_sink: false,
        record,
        live: None,
        quiet: true,
        fmus,
    };
    let t = Instant::now();
    let out = cosim::distributed::run(&scenario, &text, &opts)?;
    let total = t.elapsed().as_secs_f64();
    Ok((out.records.len() as u64, out.stepping_wall_s, total))
}

/// One run: steps, the stepping wall time (s) and the whole wall time with start-up (s).
type Run = (u64, f64, f64);

/// The run of median rate (steps / stepping s) of `runs`.
fn median(runs: &mut [Run]) -> Run {
    runs.sort_by(|a, b| (a.0 as f64 / a.1).total_cmp(&(b.0 as f64 / b.1)));
    runs[runs.len() / 2]
}

/// Steps per second of the stepping.
fn rate(r: &Run) -> f64 {
    r.0 as f64 / r.1
}

/// `rounds` runs of each of `arms`, taking turns, with the order turned round by one each
/// round (A B, B A, A B …; A B C, B C A, C A B …): no arm always runs first, so a VM whose
/// speed drifts within the bench, or a run that is slower for following another, is shared
/// out. The median run of each arm, in the arms' order.
fn alternate(rounds: usize, arms: &mut [&mut dyn FnMut() -> Result<Run>]) -> Result<Vec<Run>> {
    let n = arms.len();
    let mut runs: Vec<Vec<Run>> = vec![Vec::new(); n];
    for round in 0..rounds {
        for i in 0..n {
            let arm = (i + round) % n;
            runs[arm].push(arms[arm]()?);
        }
    }
    Ok(runs.iter_mut().map(|r| median(r)).collect())
}

/// `f` with the environment variable `key` set to `value` (read by the processes the
/// launcher starts), removed again afterwards.
fn with_env<T>(key: &str, value: &str, f: impl FnOnce() -> T) -> T {
    std::env::set_var(key, value);
    let out = f();
    std::env::remove_var(key);
    out
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--pong") {
        return peer(args[i + 1].parse()?, &args[i + 2], Node::Controller, true);
    }
    if let Some(i) = args.iter().position(|a| a == "--listen-only") {
        let node = Node::from_name(&args[i + 3]).context("a node's name")?;
        return peer(args[i + 1].parse()?, &args[i + 2], node, false);
    }
    for n in [
        "plant",
        "observer",
        "controller",
        "recorder",
        "fmu-node",
        "cosim",
    ] {
        cosim::children::node_binary(&bin_dir(), n)?;
    }
    // `cargo bench -p cosim --bench lockstep -- fmu`: only the FMU controller against the
    // built-in one.
    if args.iter().skip(1).any(|a| a == "fmu") {
        println!("| measurement | value |");
        println!("|---|---:|");
        return fmu_controller();
    }
    // `… -- tune`: only the transport settings that may bring lockstep nearer the round trip,
    // each against the default, alternating.
    if args.iter().skip(1).any(|a| a == "tune") {
        println!("| measurement | value |");
        println!("|---|---:|");
        return tune();
    }
    // `… -- memory`: only the node loops over the in-memory transport, median of 5.
    if args.iter().skip(1).any(|a| a == "memory") {
        println!("| measurement | value |");
        println!("|---|---:|");
        return in_memory_median();
    }
    // `… -- recorder`: only the recorder's cost, five runs each, alternating.
    if args.iter().skip(1).any(|a| a == "recorder") {
        println!("| measurement | value |");
        println!("|---|---:|");
        return recorder_cost();
    }
    let (rt_per_s, p50) = ping()?;
    // Runs with and without the recorder take turns, three each, and the medians are
    // compared: single runs on a shared 2-core machine vary by ±10 %.
    let mcap = std::env::temp_dir().join(format!("cosim-bench-{}.mcap", std::process::id()));
    let mut size = 0;
    let medians = alternate(
        3,
        &mut [&mut || lockstep(None), &mut || {
            let run = lockstep(Some(mcap.clone()));
            size = std::fs::metadata(&mcap).map(|m| m.len()).unwrap_or(0);
            let _ = std::fs::remove_file(&mcap);
            run
        }],
    )?;
    let ((steps, stepping, total), (rsteps, rstepping, rtotal)) = (medians[0], medians[1]);
    let (steps_per_s, rsteps_per_s) = (rate(&medians[0]), rate(&medians[1]));
    println!("| measurement | value |");
    println!("|---|---:|");
    println!("| zenoh ping-pong, 2 processes ({ROUND_TRIPS} round trips) | {rt_per_s:.0} round trips/s (p50 {p50:.0} µs) |");
    println!("| lockstep paper circle, 3 node processes + launcher (median of 3) | {steps_per_s:.0} steps/s ({steps} steps in {stepping:.2} s; {total:.2} s with start-up) |");
    println!(
        "| ratio lockstep / ping-pong | {:.2} (target ≥ 0.5) |",
        steps_per_s / rt_per_s
    );
    println!("| lockstep paper circle with the recorder (median of 3) | {rsteps_per_s:.0} steps/s ({rsteps} steps in {rstepping:.2} s; {rtotal:.2} s with start-up; {:.1} MB MCAP) |", size as f64 / 1e6);
    println!(
        "| slow-down by the recorder | {:+.1} % (target ≤ 10 %) |",
        100.0 * (steps_per_s / rsteps_per_s - 1.0)
    );
    // The publication scheme (Drop, deep queues, queries on their own priority) against the
    // one before it (every put Block, zenoh's queue defaults: `COSIM_PUBLICATION=block`, read
    // by this process and the nodes it starts), alternating. (The 1 s TCP linger is a build
    // setting: both sides have it.)
    let m = alternate(
        3,
        &mut [&mut || lockstep(None), &mut || {
            with_env("COSIM_PUBLICATION", "block", || lockstep(None))
        }],
    )?;
    let (drop_rate, block_rate) = (rate(&m[0]), rate(&m[1]));
    println!("| lockstep paper circle, publication scheme Drop + deep queues (median of 3, alternating) | {drop_rate:.0} steps/s |");
    println!("| lockstep paper circle, the scheme before: every put Block, zenoh's queues (median of 3) | {block_rate:.0} steps/s |");
    println!(
        "| ratio Drop scheme / Block scheme | {:.3} (target ≥ 0.95) |",
        drop_rate / block_rate
    );
    // The nodes' receipts (per-link latency in the report) against none (`COSIM_RECEIPTS=off`,
    // read by the nodes this process starts), alternating.
    let m = alternate(
        3,
        &mut [&mut || lockstep(None), &mut || {
            with_env("COSIM_RECEIPTS", "off", || lockstep(None))
        }],
    )?;
    let (with_rate, without_rate) = (rate(&m[0]), rate(&m[1]));
    println!("| lockstep paper circle with the nodes' receipts (median of 3, alternating) | {with_rate:.0} steps/s |");
    println!(
        "| lockstep paper circle without receipts (median of 3) | {without_rate:.0} steps/s |"
    );
    println!(
        "| ratio with receipts / without | {:.3} (target ≥ 0.95) |",
        with_rate / without_rate
    );
    // Every link over mutual TLS in QUIC (certificates made here) against plain TCP, alternating.
    let pki = std::env::temp_dir().join(format!("cosim-bench-pki-{}", std::process::id()));
    let names: Vec<String> = ["plant", "observer", "controller", "trace"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    cosim::certs::issue(&pki, &names, &[], "bench CA")?;
    let tls = ZenohArgs {
        tls_certs: Some(pki.clone()),
        ..ZenohArgs::default()
    };
    let m = alternate(
        3,
        &mut [&mut || lockstep(None), &mut || {
            lockstep_with(None, tls.clone())
        }],
    );
    let _ = std::fs::remove_dir_all(&pki);
    let m = m?;
    let (tcp_rate, tls_rate) = (rate(&m[0]), rate(&m[1]));
    println!("| lockstep paper circle over plain TCP (median of 3, alternating with TLS) | {tcp_rate:.0} steps/s |");
    println!(
        "| lockstep paper circle over mutual TLS in QUIC (median of 3) | {tls_rate:.0} steps/s |"
    );
    println!("| ratio TLS (QUIC) / TCP | {:.3} |", tls_rate / tcp_rate);
    fmu_controller()?;
    in_memory_median()
}

/// Five in-memory runs, each one's rate and their median: one run on a shared VM varies
/// by ±25 %.
fn in_memory_median() -> Result<()> {
    let mut runs = Vec::new();
    for _ in 0..5 {
        let (steps, wall) = in_memory()?;
        runs.push((steps, wall, wall));
    }
    let rates: Vec<String> = runs
        .iter()
        .map(|(n, w, _)| format!("{:.0}", *n as f64 / w))
        .collect();
    let (steps, wall, _) = median(&mut runs);
    println!(
        "| lockstep paper circle, node loops taking turns on one thread over the in-memory transport (median of 5) | {:.0} steps/s (target ≥ 100 000) (runs in order: {} steps/s) |",
        steps as f64 / wall,
        rates.join(", ")
    );
    Ok(())
}

/// Lockstep with one setting changed against the default, alternating, three runs each:
/// zenoh's low-latency transport (`--low-latency`), and one receiving thread per process
/// instead of two (`ZENOH_RUNTIME`, read by every process the launcher starts).
fn tune() -> Result<()> {
    let (rt_per_s, p50) = ping()?;
    println!("| zenoh ping-pong, 2 processes ({ROUND_TRIPS} round trips) | {rt_per_s:.0} round trips/s (p50 {p50:.0} µs) |");
    // The ping as lockstep's measurement goes: to three more subscribers (the observer, the
    // recorder and the trace sink's processes), which answer nothing.
    let (fan_per_s, fan_p50) = ping_with(&[Node::Observer, Node::Recorder, Node::Trace])?;
    println!("| zenoh ping-pong with 3 more subscribers of the ping (5 processes) | {fan_per_s:.0} round trips/s (p50 {fan_p50:.0} µs; {:.2} × ping-pong) |", fan_per_s / rt_per_s);
    let low = ZenohArgs {
        low_latency: true,
        ..ZenohArgs::default()
    };
    // zenoh writes a process's links on one tx thread, one after another: a put to four
    // subscribers reaches the last after three other writes.
    let settings: [(&str, Option<ZenohArgs>, Option<&str>); 4] = [
        (
            "zenoh's low-latency transport (--low-latency)",
            Some(low),
            None,
        ),
        (
            "one rx thread per process (ZENOH_RUNTIME='(rx: (worker_threads: 1))')",
            None,
            Some("(rx: (worker_threads: 1))"),
        ),
        (
            "two tx threads per process (ZENOH_RUNTIME='(tx: (worker_threads: 2))')",
            None,
            Some("(tx: (worker_threads: 2))"),
        ),
        (
            "four tx threads per process (ZENOH_RUNTIME='(tx: (worker_threads: 4))')",
            None,
            Some("(tx: (worker_threads: 4))"),
        ),
    ];
    for (name, zenoh, runtime) in settings {
        let m = alternate(
            3,
            &mut [&mut || lockstep(None), &mut || {
                let changed = || lockstep_with(None, zenoh.clone().unwrap_or_default());
                match runtime {
                    Some(r) => with_env("ZENOH_RUNTIME", r, changed),
                    None => changed(),
                }
            }],
        )?;
        against_default(name, &m, rt_per_s);
    }
    // Idle vCPUs that poll instead of halting (a wake-up without the hypervisor): a PM QoS
    // request for 0 µs of wake-up latency, held while /dev/cpu_dma_latency is open (root).
    let name = "idle CPUs polling (PM QoS 0 µs held on /dev/cpu_dma_latency)";
    match hold_idle_latency() {
        Err(e) => println!("| lockstep paper circle, {name} | not measured: {e} |"),
        Ok(probe) => {
            drop(probe);
            let m = alternate(
                3,
                &mut [&mut || lockstep(None), &mut || {
                    let _held = hold_idle_latency()?;
                    lockstep(None)
                }],
            )?;
            against_default(name, &m, rt_per_s);
            let _held = hold_idle_latency()?;
            let (q_per_s, q_p50) = ping()?;
            println!("| zenoh ping-pong, {name} | {q_per_s:.0} round trips/s (p50 {q_p50:.0} µs; {:.2} × ping-pong) |", q_per_s / rt_per_s);
        }
    }
    Ok(())
}

/// The rows of one `-- tune` setting: the default's median and the setting's (`m`: default
/// first), each against ping-pong, and the setting against the default.
fn against_default(name: &str, m: &[Run], rt_per_s: f64) {
    let (b, c) = (rate(&m[0]), rate(&m[1]));
    println!("| lockstep paper circle, default (median of 3, alternating) | {b:.0} steps/s ({:.2} × ping-pong) |", b / rt_per_s);
    println!("| lockstep paper circle, {name} (median of 3) | {c:.0} steps/s ({:.2} × ping-pong; {:.3} × default) |", c / rt_per_s, c / b);
}

/// A PM QoS request for 0 µs of CPU wake-up latency, in force while the file is open.
fn hold_idle_latency() -> Result<std::fs::File> {
    use std::io::Write;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")
        .context("open /dev/cpu_dma_latency (root only)")?;
    f.write_all(&0i32.to_ne_bytes())
        .context("write the 0 µs request")?;
    Ok(f)
}

/// The recorder's cost: runs without it, with it, and with it but no receipts
/// (`COSIM_RECEIPTS=off`: no `/latency` messages, no receipts batches), alternating, five
/// each; the medians' rates and the slow-downs.
fn recorder_cost() -> Result<()> {
    let mcap = std::env::temp_dir().join(format!("cosim-bench-{}.mcap", std::process::id()));
    let m = alternate(
        5,
        &mut [
            &mut || lockstep(None),
            &mut || lockstep(Some(mcap.clone())),
            &mut || with_env("COSIM_RECEIPTS", "off", || lockstep(Some(mcap.clone()))),
        ],
    );
    let _ = std::fs::remove_file(&mcap);
    let m = m?;
    let (p, r, b) = (rate(&m[0]), rate(&m[1]), rate(&m[2]));
    println!("| lockstep paper circle, no recorder (median of 5, alternating) | {p:.0} steps/s |");
    println!(
        "| with the recorder | {r:.0} steps/s: {:+.1} % (target ≤ 10 %) |",
        100.0 * (p / r - 1.0)
    );
    println!(
        "| with the recorder, no receipts (`COSIM_RECEIPTS=off`) | {b:.0} steps/s: {:+.1} % |",
        100.0 * (p / b - 1.0)
    );
    Ok(())
}

/// Our controller as an FMU in the fmu-node process (`cosim fmu export controller`) against
/// the built-in controller, alternating, three runs each: the medians' rates and their ratio.
fn fmu_controller() -> Result<()> {
    let fmu = std::env::temp_dir().join(format!("cosim-bench-{}.fmu", std::process::id()));
    let export = std::process::Command::new(bin_dir().join("cosim"))
        .args(["fmu", "export", "controller", "--scenario", CIRCLE, "--out"])
        .arg(&fmu)
        .output()
        .context("run cosim fmu export")?;
    anyhow::ensure!(
        export.status.success(),
        "cosim fmu export: {}",
        String::from_utf8_lossy(&export.stderr)
    );
    let m = alternate(
        3,
        &mut [&mut || lockstep(None), &mut || {
            lockstep_fmus(
                None,
                ZenohArgs::default(),
                vec![(Node::Controller, fmu.clone())],
            )
        }],
    );
    let _ = std::fs::remove_file(&fmu);
    let m = m?;
    let (builtin_rate, fmu_rate, fsteps) = (rate(&m[0]), rate(&m[1]), m[1].0);
    println!("| lockstep paper circle, built-in controller (median of 3, alternating with the FMU) | {builtin_rate:.0} steps/s |");
    println!("| lockstep paper circle, our controller FMU in fmu-node (median of 3) | {fmu_rate:.0} steps/s ({fsteps} steps) |");
    println!(
        "| ratio FMU controller / built-in | {:.3} (target ≥ 0.9) |",
        fmu_rate / builtin_rate
    );
    Ok(())
}

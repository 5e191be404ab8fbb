//! The recorder: every message into MCAP, a structurally sound file, JSON mirrors that
//! match their schemas, traces and plots from the log, a killed recorder, the live view.

#![allow(clippy::unwrap_used)]

use cosim_tests::*;
use std::collections::BTreeMap;
use std::process::Stdio;
use std::time::{Duration, Instant};

const RUN_TIMEOUT: Duration = Duration::from_secs(120);

/// Run a scenario distributed with the recorder; returns the MCAP path.
fn record(dir: &Scratch, name: &str, trace: Option<&std::path::Path>) -> std::path::PathBuf {
    let mcap = dir.path(&format!("{name}.mcap"));
    let mut cmd = cosim();
    cmd.args(["run", scenario(name).to_str().unwrap(), "--quiet", "--out"])
        .arg(&mcap);
    if let Some(t) = trace {
        cmd.arg("--trace").arg(t);
    }
    assert_ok(&output(&mut cmd, RUN_TIMEOUT), "cosim run");
    mcap
}

/// `cosim replay`: the controller and the observer of a recorded paper circle, fed their
/// logged inputs, give their logged outputs bit for bit (exit 0); with one gain changed the
/// replay names the first divergent step and exits 1.
fn replay_finds_no_divergence_and_then_a_changed_gain(mcap: &std::path::Path) {
    let replay = |args: &[&str]| {
        let out = output(cosim().arg("replay").arg(mcap).args(args), RUN_TIMEOUT);
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stdout).into_owned(),
        )
    };
    for node in ["controller", "observer"] {
        let (code, text) = replay(&["--node", node]);
        assert_eq!(code, Some(0), "{text}");
        assert!(text.contains("over 16001 steps: no divergence"), "{text}");
    }
    let (code, text) = replay(&["--node", "controller", "--set", "k_psi=0.041", "--json"]);
    assert_eq!(code, Some(1), "{text}");
    let r: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(r["first_divergent_step"], 0, "{r}");
    let rudder = r["fields"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["field"] == "command.rudder")
        .unwrap()["max_abs"]
        .as_f64()
        .unwrap();
    assert!(rudder > 0.0, "{r}");
    // The observer with another K2: the first innovation reaches V̂ a few steps in.
    let (code, text) = replay(&["--node", "observer", "--set", "k_x2=0.06", "--json"]);
    assert_eq!(code, Some(1), "{text}");
    let r: serde_json::Value = serde_json::from_str(&text).unwrap();
    let first = r["first_divergent_step"].as_u64().unwrap();
    assert!((1..=5).contains(&first), "{r}");
    let (code, _) = replay(&[
        "--node",
        "controller",
        "--set",
        "k_psi=0.041",
        "--tolerance",
        "1e9",
    ]);
    assert_eq!(code, Some(0), "a tolerance above every difference passes");
}

/// `b − a` in µs, from whole nanoseconds.
fn us(a: u64, b: u64) -> f64 {
    (b as i64 - a as i64) as f64 / 1000.0
}

/// (count, p50 by nearest rank, max) of samples.
fn stats(mut v: Vec<f64>) -> (u64, f64, f64) {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    (n as u64, v[n.div_ceil(2) - 1], v[n - 1])
}

/// The same of a span in the report's JSON.
fn stats_of(s: &serde_json::Value) -> (u64, f64, f64) {
    (
        s["steps"].as_u64().unwrap(),
        s["p50_us"].as_f64().unwrap(),
        s["max_us"].as_f64().unwrap(),
    )
}

/// Equal but for the last bit the JSON text may round.
fn same(a: (u64, f64, f64), b: (u64, f64, f64)) -> bool {
    a.0 == b.0 && (a.1 - b.1).abs() < 1e-6 && (a.2 - b.2).abs() < 1e-6
}

/// The report's step timeline against the publish times of the raw messages read with the
/// `mcap` crate's own reader (each record's `publish_time`, its step from the envelope's
/// header): the p50 and the max of measurement k → command k and of the whole step.
fn timeline_matches_the_raw_publish_times(mcap: &std::path::Path, report: &serde_json::Value) {
    use std::collections::BTreeMap;
    let bytes = std::fs::read(mcap).unwrap();
    let mut at: BTreeMap<&str, BTreeMap<u64, u64>> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        // The raw channels (`cosim/<run>/plant/measurement`), not their JSON mirrors.
        for key in ["plant/measurement", "controller/command"] {
            let t = &m.channel.topic;
            if t.starts_with("cosim/") && t.ends_with(&format!("/{key}")) {
                if let Ok(h) = protocol::decode_header(&m.data) {
                    at.entry(key).or_default().insert(h.step, m.publish_time);
                }
            }
        }
    }
    let (ms, cs) = (&at["plant/measurement"], &at["controller/command"]);
    let to_command = stats(
        ms.iter()
            .filter_map(|(k, &a)| Some(us(a, *cs.get(k)?)))
            .collect(),
    );
    let step = stats(
        ms.iter()
            .filter_map(|(k, &a)| Some(us(a, *ms.get(&(k + 1))?)))
            .collect(),
    );
    let spans = report["timeline"].as_array().unwrap();
    let span = |name: &str| stats_of(spans.iter().find(|s| s["span"] == name).unwrap());
    let got = span("plant/measurement k → controller/command k");
    assert!(same(got, to_command), "{got:?} against {to_command:?}");
    let got = span("plant/measurement k → plant/measurement k+1");
    assert!(same(got, step), "{got:?} against {step:?}");
    assert_eq!(step.0, 16000);
}

/// The report's per-link latency against the receipts and publish times read with the
/// `mcap` crate's own reader: the controller's receipts of measurements (decoded from the raw
/// `receipts/controller` records) matched by (sender, seq) to the raw measurements'
/// `publish_time`; the p50 and max of arrived − published and of taken − arrived; and the
/// critical path's parts, which per step add up to the whole step.
fn latency_matches_the_raw_receipts(mcap: &std::path::Path, report: &serde_json::Value) {
    let bytes = std::fs::read(mcap).unwrap();
    let mut published: BTreeMap<(u64, u64), u64> = BTreeMap::new();
    let mut receipts: Vec<protocol::Receipt> = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let t = &m.channel.topic;
        if !t.starts_with("cosim/") {
            continue;
        }
        if t.ends_with("/plant/measurement") {
            let h = protocol::decode_header(&m.data).unwrap();
            published.insert((h.sender, h.seq), m.publish_time);
        } else if t.ends_with("/receipts/controller") {
            let e: protocol::Envelope<protocol::Receipts> =
                protocol::decode_envelope(&m.data).unwrap();
            receipts.extend(
                e.body
                    .entries
                    .into_iter()
                    .filter(|r| r.topic == protocol::Topic::Measurement),
            );
        }
    }
    let one_way = stats(
        receipts
            .iter()
            .map(|r| us(published[&(r.sender, r.seq)], r.arrived_ns))
            .collect(),
    );
    let wake_up = stats(
        receipts
            .iter()
            .map(|r| us(r.arrived_ns, r.taken_ns))
            .collect(),
    );
    let l = &report["latency"];
    let link = l["links"]
        .as_array()
        .unwrap()
        .iter()
        .find(|k| k["from"] == "plant" && k["to"] == "controller")
        .unwrap_or_else(|| panic!("no plant → controller link in {l}"));
    assert!(
        same(stats_of(&link["one_way"]), one_way),
        "{link} against {one_way:?}"
    );
    assert!(
        same(stats_of(&link["wake_up"]), wake_up),
        "{link} against {wake_up:?}"
    );
    // Every measurement the controller answered, received once.
    assert_eq!(one_way.0, 16001);
    assert_eq!(link["one_clock"], true, "{link}");
    // On one host every one-way time is positive, and so is every part of the step.
    assert!(one_way.1 > 0.0, "{one_way:?}");
    let parts = l["critical_path"].as_array().unwrap();
    assert_eq!(parts.len(), 8, "{parts:?}");
    let whole = parts[7]["p50_us"].as_f64().unwrap();
    let sum: f64 = parts[..7]
        .iter()
        .map(|p| p["p50_us"].as_f64().unwrap())
        .sum();
    // The p50s of the parts need not add up to the p50 of the whole (each step's do); on
    // a run of 16 000 steps they come within half of it.
    assert!(
        sum > 0.5 * whole && sum < 1.5 * whole,
        "{sum} against {whole}: {parts:?}"
    );
}

/// Byte identity of the trace exported from the log, the run's own trace and the
/// in-process trace; 0 missing and 0 duplicates; one raw message per plant step; figures for
/// both paper scenarios.
#[test]
fn log_gives_the_same_trace_counts_and_plots() {
    let _g = serial();
    let dir = Scratch::new("rec");
    for name in ["paper-circle", "paper-line"] {
        let run_trace = dir.path(&format!("{name}-run.csv"));
        let mcap = record(&dir, name, Some(&run_trace));
        let from_log = dir.path(&format!("{name}-log.csv"));
        let plots = dir.path(&format!("{name}-plots"));
        let out = output(
            cosim()
                .arg("report")
                .arg(&mcap)
                .arg("--json")
                .arg("--trace")
                .arg(&from_log)
                .arg("--plots")
                .arg(&plots),
            RUN_TIMEOUT,
        );
        assert_ok(&out, "cosim report");
        if name == "paper-circle" {
            replay_finds_no_divergence_and_then_a_changed_gain(&mcap);
        }
        let in_process = dir.path(&format!("{name}-inproc.csv"));
        assert_ok(
            &output(
                cosim()
                    .args([
                        "run",
                        scenario(name).to_str().unwrap(),
                        "--in-process",
                        "--quiet",
                        "--trace",
                    ])
                    .arg(&in_process),
                RUN_TIMEOUT,
            ),
            "in-process run",
        );
        let a = std::fs::read(&from_log).unwrap();
        assert!(
            a == std::fs::read(&run_trace).unwrap(),
            "{name}: log trace differs from the run's trace"
        );
        assert!(
            a == std::fs::read(&in_process).unwrap(),
            "{name}: log trace differs from the in-process trace"
        );

        let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("report JSON");
        assert_eq!(report["finished"], true);
        let topics = report["topics"].as_array().unwrap();
        // Six data keys, the three nodes' receipts and their tallies.
        assert_eq!(topics.len(), 12, "{topics:?}");
        for t in topics {
            assert_eq!(
                (
                    t["missing"].as_u64(),
                    t["duplicates"].as_u64(),
                    t["reordered"].as_u64()
                ),
                (Some(0), Some(0), Some(0)),
                "{t}"
            );
            let key = t["key"].as_str().unwrap();
            if key.contains("/receipts/") {
                // A batch per 256 messages received (the plant may or may not take the
                // last command before it ends): all that was published is in.
                assert!(t["received"].as_u64() >= Some(16000 / 256), "{t}");
                assert_eq!(t["received"], t["due"], "{t}");
                continue;
            }
            let (expect, due) = if key.contains("/done/") {
                (1, None)
            } else if key.ends_with("/plant/end") {
                (1, Some(1))
            } else {
                (16001, Some(16001))
            };
            assert_eq!(t["received"].as_u64(), Some(expect), "{key}");
            assert_eq!(
                t["due"].as_u64(),
                due,
                "{key}: what the sender said it published"
            );
        }
        timeline_matches_the_raw_publish_times(&mcap, &report);
        latency_matches_the_raw_receipts(&mcap, &report);
        let run = recorder::RecordedRun::open(&mcap).unwrap();
        assert_eq!(
            run.end.as_ref().map(|e| e.steps),
            Some(16001),
            "steps the plant made"
        );
        assert_eq!(run.measurements.len(), 16001);
        for png in [
            "track", "errors", "surge", "heading", "current", "thrust", "rudder",
        ] {
            let bytes = std::fs::read(plots.join(format!("{png}.png"))).unwrap();
            assert!(
                bytes.starts_with(b"\x89PNG\r\n\x1a\n") && bytes.len() > 20_000,
                "{png}.png"
            );
        }
    }
}

/// An independent reader (the `mcap` crate's own) finds the summary, chunk indexes and
/// statistics, and counts per channel equal to the statistics; every JSON mirror message
/// validates against its channel's JSON schema.
#[test]
fn mcap_is_structurally_sound_and_mirrors_match_their_schemas() {
    let _g = serial();
    let dir = Scratch::new("struct");
    let mcap = record(&dir, "paper-circle", None);
    let bytes = std::fs::read(&mcap).unwrap();
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("a summary section");
    assert!(!summary.chunk_indexes.is_empty(), "chunk indexes");
    let stats = summary.stats.as_ref().expect("statistics");
    assert!(stats.chunk_count as usize == summary.chunk_indexes.len());
    // Every message is reachable through the chunk and message indexes (a chunk holding only
    // schema and channel records has no message index).
    let mut indexed = 0u64;
    for ci in summary
        .chunk_indexes
        .iter()
        .filter(|ci| !ci.message_index_offsets.is_empty())
    {
        let idx = summary.read_message_indexes(&bytes, ci).unwrap();
        indexed += idx.values().map(|v| v.len() as u64).sum::<u64>();
    }
    let mut counted: BTreeMap<u16, u64> = BTreeMap::new();
    let mut validators: BTreeMap<u16, jsonschema::Validator> = BTreeMap::new();
    let mut mirror_messages = 0u64;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        *counted.entry(m.channel.id).or_insert(0) += 1;
        if m.channel.message_encoding == "json" {
            let v = validators.entry(m.channel.id).or_insert_with(|| {
                let schema = m
                    .channel
                    .schema
                    .as_ref()
                    .expect("mirror channels have a schema");
                assert_eq!(schema.encoding, "jsonschema");
                let s: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
                jsonschema::validator_for(&s).unwrap()
            });
            let value: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            if let Err(e) = v.validate(&value) {
                panic!(
                    "{} message does not match its schema: {e}: {value}",
                    m.channel.topic
                );
            }
            mirror_messages += 1;
        }
    }
    assert_eq!(
        &counted,
        &stats
            .channel_message_counts
            .iter()
            .map(|(k, v)| (*k, *v))
            .collect::<BTreeMap<_, _>>()
    );
    assert_eq!(stats.message_count, counted.values().sum::<u64>());
    assert_eq!(
        indexed, stats.message_count,
        "messages reachable through the indexes"
    );
    // Raw and mirror: the same number of messages on each of the six protocol topics.
    assert!(
        mirror_messages > 5 * 16001,
        "{mirror_messages} mirror messages"
    );
    let topics: Vec<&str> = summary
        .channels
        .values()
        .map(|c| c.topic.as_str())
        .collect();
    // Every plot of the shipped Foxglove layout names a topic and field of the log.
    let layout: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(format!(
            "{}/../foxglove/cosim-layout.json",
            env!("CARGO_MANIFEST_DIR")
        ))
        .unwrap(),
    )
    .unwrap();
    let mut plotted = 0;
    for (id, panel) in layout["configById"].as_object().unwrap() {
        for p in panel["paths"].as_array().into_iter().flatten() {
            let path = p["value"].as_str().unwrap();
            let (topic, field) = path.split_once('.').unwrap();
            let ch = summary
                .channels
                .values()
                .find(|c| c.topic == topic)
                .unwrap_or_else(|| panic!("{id}: no channel {topic}"));
            let schema: serde_json::Value =
                serde_json::from_slice(&ch.schema.as_ref().unwrap().data).unwrap();
            assert!(
                schema["properties"].get(field).is_some(),
                "{id}: {topic} has no field {field}"
            );
            plotted += 1;
        }
    }
    assert!(plotted >= 10 && layout["configById"].get("3D!scene").is_some());
    for t in [
        "/plant/measurement",
        "/plant/truth",
        "/observer/estimate",
        "/controller/command",
        "/controller/guidance",
        "/events",
        "/tf",
        "/scene",
    ] {
        assert!(topics.contains(&t), "{t} missing from {topics:?}");
    }
}

/// Start a recorded paper-circle run at RTF 4 (long enough to interfere with); returns the
/// launcher and the recorder's pid.
fn recorded_run(mcap: &std::path::Path, stderr: Stdio) -> (std::process::Child, u32) {
    let launcher = cosim()
        .args([
            "run",
            scenario("paper-circle").to_str().unwrap(),
            "--realtime",
            "4",
            "--quiet",
            "--out",
        ])
        .arg(mcap)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(stderr)
        .spawn()
        .unwrap();
    let recorder = wait_for_children(launcher.id(), &["recorder"], Duration::from_secs(15))
        .into_iter()
        .find(|(_, n)| n == "recorder")
        .map(|(p, _)| p)
        .unwrap();
    (launcher, recorder)
}

/// A recorder killed with SIGKILL mid-run leaves a file whose complete chunks decode; the
/// report says the file was not finished instead of crashing.
#[test]
fn killed_recorder_leaves_a_readable_file() {
    let _g = serial();
    let dir = Scratch::new("kill");
    let mcap = dir.path("killed.mcap");
    let (mut launcher, recorder) = recorded_run(&mcap, Stdio::piped());
    // Two flush intervals (2 s each) of recording.
    std::thread::sleep(Duration::from_secs(7));
    let others: Vec<u32> = children_of(launcher.id())
        .into_iter()
        .map(|(p, _)| p)
        .collect();
    signal(recorder, 9);
    // A required node died: the plant stops the run, every other node exits, the launcher
    // fails with the reason.
    let status = wait_timeout(&mut launcher, Duration::from_secs(60));
    assert_ne!(
        status.code(),
        Some(0),
        "the run cannot complete without its recorder"
    );
    let mut err = String::new();
    std::io::Read::read_to_string(launcher.stderr.as_mut().unwrap(), &mut err).unwrap();
    // The launcher names the dead node; the plant saw the recorder's token go, the launcher's
    // stop request, or the launcher itself leaving on the failure (all three race to the plant).
    assert!(
        err.contains("error: recorder exited with signal: 9 (SIGKILL) before the run ended"),
        "{err}"
    );
    assert!(err.contains("(recorder: signal: 9"), "{err}");
    assert!(
        err.contains("plant: error: recorder left the run at step")
            || err.contains("plant: error: trace left the run at step")
            || err.contains("Stopped"),
        "{err}"
    );
    for p in others {
        assert!(!alive(p), "child {p} outlived the launcher");
    }

    let run = recorder::RecordedRun::open(&mcap).unwrap();
    assert!(!run.finished);
    let n = run.measurements.len();
    assert!(n > 100, "only {n} measurements decoded");
    for (i, m) in run.measurements.iter().enumerate() {
        assert_eq!(m.step, i as u64, "measurements are contiguous from step 0");
    }
    let out = output(cosim().arg("report").arg(&mcap), Duration::from_secs(30));
    assert_ok(&out, "report of a killed recording");
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.starts_with(&format!("warning: {} was not finished", mcap.display())),
        "{text}"
    );
    // The report counts exactly the complete rows that were read back.
    let rows = cosim::record::records_from_log(&run, &[]).len();
    assert!(rows > 100 && rows <= n, "{rows} rows of {n} measurements");
    assert!(text.contains(&format!("steps {rows},")), "{text}");
}

/// The live view speaks Foxglove's WebSocket protocol: channel advertisements and at least
/// one message on every channel.
/// What one live client saw: the advertised channels and, per topic, the messages' log times.
struct Watched {
    server_info: bool,
    channels: BTreeMap<u64, String>,
    times: BTreeMap<String, Vec<u64>>,
}

/// Open a Foxglove WebSocket client on the live view, offering `protocol`.
fn live_client(
    port: u16,
    protocol: &str,
) -> (
    tungstenite::WebSocket<std::net::TcpStream>,
    tungstenite::handshake::client::Response,
) {
    use tungstenite::client::IntoClientRequest;
    let stream = wait_for_port(port, Duration::from_secs(20), "the live server");
    stream
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let mut req = format!("ws://127.0.0.1:{port}/")
        .into_client_request()
        .unwrap();
    req.headers_mut()
        .insert("Sec-WebSocket-Protocol", protocol.parse().unwrap());
    tungstenite::client(req, stream).expect("websocket handshake")
}

/// Subscribe to every advertised channel and read until the server closes (the run ended),
/// a read times out or 40 s pass.
fn watch(mut ws: tungstenite::WebSocket<std::net::TcpStream>) -> Watched {
    use tungstenite::Message;
    let mut w = Watched {
        server_info: false,
        channels: BTreeMap::new(),
        times: BTreeMap::new(),
    };
    let deadline = Instant::now() + Duration::from_secs(40);
    while Instant::now() < deadline {
        let Ok(msg) = ws.read() else { break };
        match msg {
            Message::Text(t) => {
                let v: serde_json::Value = serde_json::from_str(t.as_str()).unwrap();
                match v["op"].as_str() {
                    Some("serverInfo") => w.server_info = true,
                    Some("advertise") => {
                        let mut subs = Vec::new();
                        for c in v["channels"].as_array().unwrap() {
                            let id = c["id"].as_u64().unwrap();
                            w.channels
                                .insert(id, c["topic"].as_str().unwrap().to_string());
                            subs.push(serde_json::json!({"id": id, "channelId": id}));
                        }
                        let sub = serde_json::json!({"op": "subscribe", "subscriptions": subs});
                        if ws.send(Message::Text(sub.to_string().into())).is_err() {
                            break;
                        }
                    }
                    _ => {}
                }
            }
            // op 1 = message data: u32 subscription id (= the channel id here), u64 log time,
            // payload.
            Message::Binary(b) if b.first() == Some(&1) && b.len() >= 13 => {
                let sub = u32::from_le_bytes(b[1..5].try_into().unwrap()) as u64;
                let time = u64::from_le_bytes(b[5..13].try_into().unwrap());
                let topic = w.channels.get(&sub).cloned().unwrap_or_default();
                w.times.entry(topic).or_default().push(time);
            }
            _ => {}
        }
    }
    w
}

#[test]
fn live_view_serves_every_channel() {
    let _g = serial();
    let dir = Scratch::new("live");
    let s = dir.scenario("paper-circle", &[("duration = 800.0", "duration = 60.0")]);
    let port = free_port();
    let mut launcher = cosim()
        .args([
            "run",
            s.to_str().unwrap(),
            "--realtime",
            "10",
            "--quiet",
            "--live",
            &port.to_string(),
            "--out",
        ])
        .arg(dir.path("live.mcap"))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let (ws, _) = live_client(port, "foxglove.sdk.v1");
    // A client that offers only the protocol's older name (`@foxglove/ws-protocol`, Lichtblick
    // before 1.22) is answered in that name and served the same protocol.
    let (mut old, answer) = live_client(port, "foxglove.websocket.v1");
    assert_eq!(
        answer
            .headers()
            .get("sec-websocket-protocol")
            .and_then(|v| v.to_str().ok()),
        Some("foxglove.websocket.v1")
    );
    let first = old.read().expect("a first message for the old-name client");
    let text = first.into_text().expect("serverInfo is text");
    assert!(text.contains("\"op\":\"serverInfo\""), "{text}");
    drop(old);
    // A client that joins 2 s into the 6 s run (wall) gets the latched history: the path, the
    // trail so far, the events of the start.
    let late = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_secs(2));
        watch(live_client(port, "foxglove.sdk.v1").0)
    });
    let w = watch(ws);
    let late = late.join().unwrap();
    let _ = wait_timeout(&mut launcher, Duration::from_secs(60));
    assert!(w.server_info, "no serverInfo");
    let topics: Vec<&String> = w.channels.values().collect();
    for t in [
        "/plant/measurement",
        "/plant/truth",
        "/observer/estimate",
        "/controller/command",
        "/controller/guidance",
        "/events",
        "/tf",
        "/scene",
        "/plant/end",
    ] {
        assert!(
            topics.iter().any(|x| x.as_str() == t),
            "{t} not advertised: {topics:?}"
        );
    }
    for topic in w.channels.values() {
        assert!(w.times.contains_key(topic), "no message on {topic}");
    }
    let count = |w: &Watched, t: &str| w.times.get(t).map_or(0, |v| v.len());
    // 1201 steps at h = 0.05 s, the scene once a second (steps 0, 20, …, 1200) after the path.
    let scene_due = 1 + (1201 - 1) / 20 + 1;
    for (who, w) in [("first", &w), ("late", &late)] {
        // Advertised up front, so only its message shows the end of run was served live.
        assert_eq!(count(w, "/plant/end"), 1, "{who}: /plant/end");
        assert_eq!(count(w, "/scene"), scene_due, "{who}: /scene");
        // node_joined of plant, observer, controller and recorder, at the start.
        assert!(
            count(w, "/events") >= 4,
            "{who}: {:?}",
            w.times.get("/events")
        );
        // The scene has one source (the recorder): in order. The events are not: an event's
        // time is the step it is about, and in real time a node may say something of step k
        // after it spoke of step k + 1 (the plant's held command of a step after the miss of
        // the next), and a busy core delays one process's events behind another's.
        let v = &w.times["/scene"];
        assert!(
            v.windows(2).all(|p| p[0] <= p[1]),
            "{who}: /scene out of order {v:?}"
        );
        assert_eq!(w.times["/scene"][0], 0, "{who}: the path first");
    }
    // The late client joined late: its first live /tf is seconds of simulated time in, yet it
    // has the whole scene and every event the first client saw before that time.
    let late_start = late.times["/tf"][0];
    assert!(
        late_start > 5_000_000_000,
        "late client's first /tf at {late_start} ns"
    );
    let before = |w: &Watched| {
        w.times["/events"]
            .iter()
            .filter(|t| **t < late_start)
            .count()
    };
    assert_eq!(
        before(&late),
        before(&w),
        "events before the late client joined"
    );
}

#[test]
fn every_recorded_run_holds_every_message_that_was_due() {
    let _g = serial();
    let dir = Scratch::new("due");
    let s = dir.scenario("paper-circle", &[("duration = 800.0", "duration = 10.0")]);
    const RUNS: usize = 12;
    // Two busy threads make the nodes late at the end of a run, as on a loaded machine (the
    // old end of run lost the controller's last command in 1 of 15 such runs).
    let busy = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
    let burners: Vec<_> = (0..2)
        .map(|_| {
            let busy = busy.clone();
            std::thread::spawn(move || {
                let mut x = 0u64;
                while busy.load(std::sync::atomic::Ordering::Relaxed) {
                    x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                }
            })
        })
        .collect();
    let _stop = scopeguard(move || busy.store(false, std::sync::atomic::Ordering::Relaxed));
    for i in 0..RUNS {
        let mcap = dir.path(&format!("due-{i}.mcap"));
        let mut cmd = cosim();
        cmd.args(["run", s.to_str().unwrap(), "--quiet", "--out"])
            .arg(&mcap);
        assert_ok(&output(&mut cmd, RUN_TIMEOUT), "cosim run");
        let run = recorder::RecordedRun::open(&mcap).unwrap();
        assert!(run.finished, "run {i}");
        assert_eq!(run.end.as_ref().map(|e| e.steps), Some(201), "run {i}");
        let mut data_keys = 0;
        for (key, st) in &run.stats {
            if key.contains("/done/") || key.contains("/events/") {
                continue;
            }
            if key.contains("/receipts/") {
                // A batch per 256 messages received and the last at the end: all that was
                // published is in.
                assert_eq!(
                    (st.due, st.missing, st.duplicates),
                    (Some(st.received), 0, 0),
                    "run {i}: {key}"
                );
                assert!(st.received >= 1, "run {i}: {key}");
                continue;
            }
            data_keys += 1;
            let due = if key.ends_with("/plant/end") { 1 } else { 201 };
            assert_eq!(
                (st.received, st.due, st.missing, st.duplicates),
                (due, Some(due), 0, 0),
                "run {i}: {key}"
            );
        }
        assert_eq!(data_keys, 6, "run {i}: {:?}", run.stats.keys());
        for node in ["plant", "observer", "controller"] {
            assert!(
                run.stats
                    .keys()
                    .any(|k| k.ends_with(&format!("/done/{node}"))),
                "run {i}: no tally from {node}"
            );
        }
        assert_eq!(run.commands.len(), 201, "run {i}: the last command is in");
        assert_eq!(run.guidance.len(), 201, "run {i}: the last guidance is in");
        let _ = std::fs::remove_file(&mcap);
    }
    drop(_stop);
    for b in burners {
        b.join().unwrap();
    }
}

/// Runs `f` when dropped (so the busy threads stop even if an assertion fails).
fn scopeguard(f: impl FnOnce()) -> impl Drop {
    struct Guard<F: FnOnce()>(Option<F>);
    impl<F: FnOnce()> Drop for Guard<F> {
        fn drop(&mut self) {
            if let Some(f) = self.0.take() {
                f();
            }
        }
    }
    Guard(Some(f))
}

/// SIGTERM to the recorder finishes its file properly (summary, index, counts).
#[test]
fn sigterm_finishes_the_recording() {
    let _g = serial();
    let dir = Scratch::new("term");
    let mcap = dir.path("term.mcap");
    let (mut launcher, recorder) = recorded_run(&mcap, Stdio::null());
    std::thread::sleep(Duration::from_secs(3));
    signal(recorder, 15);
    let _ = wait_timeout(&mut launcher, Duration::from_secs(60));
    let run = recorder::RecordedRun::open(&mcap).unwrap();
    assert!(run.finished, "SIGTERM must finish the file");
    assert!(run.truncated_at.is_none());
    let measurements = run
        .stats
        .iter()
        .find(|(k, _)| k.ends_with("/plant/measurement"))
        .map(|(_, s)| s.clone())
        .unwrap();
    assert!(
        measurements.received > 100 && measurements.missing == 0,
        "{measurements:?}"
    );
    assert_eq!(run.measurements.len() as u64, measurements.received);
}

/// A 1 MiB tmpfs in `dir` (unmounted when the guard drops); `None`, said on stderr, where it
/// cannot be mounted (needs root).
fn small_disk(dir: &Scratch, test: &str) -> Option<(std::path::PathBuf, impl Drop)> {
    let disk = dir.path("disk");
    std::fs::create_dir_all(&disk).unwrap();
    let mounted = std::process::Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=1m", "tmpfs"])
        .arg(&disk)
        .output();
    if !mounted.as_ref().is_ok_and(|o| o.status.success()) {
        eprintln!("SKIPPED {test}: cannot mount a tmpfs (needs root): {mounted:?}");
        return None;
    }
    let at = disk.clone();
    let unmount = scopeguard(move || {
        let _ = std::process::Command::new("umount").arg(&at).status();
    });
    Some((disk, unmount))
}

/// The same full disk with `restart = { recorder = "on-failure" }`: each restarted recorder
/// finds the disk still full and says so; the launcher restarts it up to `max_restarts` and
/// then ends the run as failed. The failed restarts leave one empty segment at most (each
/// writes into it again), and the recording still reads, report included, up to where the
/// disk filled.
#[test]
fn a_full_disk_with_recorder_restarts_ends_failed_and_keeps_what_was_written() {
    let _g = serial();
    let dir = Scratch::new("enospc-restart");
    let Some((disk, _unmount)) = small_disk(&dir, "a_full_disk_with_recorder_restarts…") else {
        return;
    };
    let base = dir.scenario("paper-circle", &[]);
    let mut text = std::fs::read_to_string(&base).unwrap();
    text.push_str("\n[supervisor]\nrestart = { recorder = \"on-failure\" }\nmax_restarts = 2\n");
    std::fs::write(&base, text).unwrap();
    let mcap = disk.join("full.mcap");
    let out = output(
        cosim()
            .args(["run", base.to_str().unwrap(), "--quiet", "--out"])
            .arg(&mcap),
        RUN_TIMEOUT,
    );
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(!err.contains("not an MCAP file"), "{err}");
    for n in 1..=2 {
        assert!(
            err.contains(&format!(
                "restart {n} of at most 2 ([supervisor] restart = on-failure)"
            )),
            "{err}"
        );
    }
    assert!(
        err.lines()
            .filter(|l| l.starts_with("recorder: error: disk full writing"))
            .count()
            >= 2,
        "{err}"
    );
    let seg2 = recorder::segment_path(&mcap, 2);
    assert!(recorder::is_empty_file(&seg2), "{}", seg2.display());
    assert!(!recorder::segment_path(&mcap, 3).exists());
    let run = reads_back_up_to_the_full_disk(&mcap);
    assert_eq!(run.segments, vec![mcap.clone()]);
    assert_eq!(run.empty_segments, vec![seg2]);
}

/// A recording cut by a full disk reads back: contiguous measurements from step 0, far fewer
/// than the run's, and `cosim report` reads it. The run read, for more checks.
fn reads_back_up_to_the_full_disk(mcap: &std::path::Path) -> recorder::RecordedRun {
    let run = recorder::RecordedRun::open(mcap).unwrap();
    let n = run.measurements.len();
    assert!(n > 100 && n < 16_001, "{n} measurements read back");
    for (i, m) in run.measurements.iter().enumerate() {
        assert_eq!(m.step, i as u64, "measurements are contiguous from step 0");
    }
    let report = output(cosim().arg("report").arg(mcap), Duration::from_secs(30));
    assert_ok(&report, "report of a recording cut by a full disk");
    run
}

/// The recorder's disk fills up (ENOSPC) in the middle of a lockstep run: a 1 MiB tmpfs holds
/// about a tenth of the paper circle's recording. The recorder says so in one line and leaves
/// its last words as an event, the launcher's error names the full disk, the run ends as
/// failed (exit 1), nothing panics, and the file reads back up to its last complete chunk.
/// Needs root (mount); elsewhere it says it skipped.
#[test]
fn a_full_disk_ends_the_run_with_one_clear_line_and_a_readable_file() {
    let _g = serial();
    let dir = Scratch::new("enospc");
    let Some((disk, _unmount)) = small_disk(&dir, "a_full_disk_ends_the_run…") else {
        return;
    };
    let mcap = disk.join("full.mcap");
    let out = output(
        cosim()
            .args([
                "run",
                scenario("paper-circle").to_str().unwrap(),
                "--quiet",
                "--out",
            ])
            .arg(&mcap),
        RUN_TIMEOUT,
    );
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    // One line from the recorder, and the launcher's error names the same cause.
    let full: Vec<&str> = err
        .lines()
        .filter(|l| l.contains("disk full writing"))
        .collect();
    assert!(
        full.iter()
            .any(|l| l.starts_with("recorder: error: disk full writing")
                && l.contains("(ENOSPC)")
                && l.contains("record elsewhere with --out")),
        "{err}"
    );
    // The launcher names the first child it saw exit (the recorder, or a node that ended
    // on the plant's failed end while the recorder was still finishing its file) and then
    // the recorder's last words.
    assert!(
        full.iter().any(|l| l.starts_with("error: ")
            && l.contains(" exited with exit status: 1 before the run ended")
            && l.contains("recorder: exit status: 1")
            && l.contains("; recorder: disk full writing")),
        "{err}"
    );
    let run = reads_back_up_to_the_full_disk(&mcap);
    assert!(!run.finished);
}

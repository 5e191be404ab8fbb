//! The recorder node as a function over a [`Bus`]: every message of the run
//! (`cosim/<run>/**`) into one MCAP file, optionally served live to Foxglove ([`live`]).
//!
//! Messages are recorded on the transport's receive thread; the node's own thread watches
//! liveliness, flushes, and decides when to stop, as a state machine ([`Phase`]): it records
//! until the plant's end of run, then drains until it holds the `Done` of every node it saw
//! (a node that left without one is waited for [`PlantWatch::GRACE`]), at most
//! [`DRAIN_TIMEOUT`]. Only then does it leave, so the nodes, which wait for it, never close
//! before their last messages are in, and the counts know what each node published.
//!
//! # Repair
//!
//! Publishers drop a copy towards a destination whose queue stayed full, and a transport
//! closed by its lease drops what it held (a partition). Every [`REPAIR_EVERY`] while
//! recording, and once more when every `Done` is in, the recorder asks each live publisher's
//! cache ([`bus::cache`], [`bus::cache::CACHE_DEPTH`] messages per key) for the sequence
//! numbers it is missing and writes what comes back as recovered
//! ([`McapRecorder::record_recovered`]). What the cache no longer holds, or what a publisher
//! that restarted since never had, is given up on and stays counted as missing.

pub mod live;

use bus::{Bus, BusError, Incoming, PlantWatch};
use protocol::{CacheRequest, EventKind, Node, RecordedWant, Topic};
use recorder::{LiveSink, McapRecorder, RecordError, RunInfo, TopicStats};
use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// After the end of run, how long the recorder waits at most for the nodes' `Done`.
pub const DRAIN_TIMEOUT: Duration = Duration::from_secs(10);

/// How long the recorder's own thread waits for liveliness news before it looks at the
/// recording (flush, end of run, silence) again.
pub const POLL: Duration = Duration::from_millis(20);

/// How often the recorder looks for gaps to fill from the publishers' caches while recording.
pub const REPAIR_EVERY: Duration = Duration::from_secs(1);
/// One cache query asks for at most this many sequence numbers.
pub const REPAIR_BATCH: usize = 1000;
/// How long one cache query waits for its answer.
pub const REPAIR_TIMEOUT: Duration = Duration::from_millis(500);

/// What the recorder needs.
pub struct Options {
    pub out: PathBuf,
    pub info: RunInfo,
    /// The desired path sampled in NED, for the scene.
    pub polyline: Vec<[f64; 2]>,
    pub live: Option<Box<dyn LiveSink>>,
    /// No traffic for this long (before the end of run) is an error.
    pub quiet_limit: Duration,
    /// How long a vanished plant may take to come back before the recording drains
    /// (at least `PlantWatch::GRACE`; `[runtime] reconnect_timeout`).
    pub plant_grace: Duration,
    /// The sequence numbers the earlier segments of this recording hold per key (a
    /// restarted recorder writes the next segment and goes on from them).
    pub earlier: BTreeMap<(String, u64), Vec<u64>>,
}

impl Options {
    /// The options of a scenario's recording into `out`: the run's metadata, the desired path
    /// for the scene, silence allowed for a peer and a step timeout.
    pub fn of(
        s: &scenario::Scenario,
        text: &protocol::ScenarioText,
        run_id: &protocol::RunId,
        out: PathBuf,
        live: Option<Box<dyn LiveSink>>,
    ) -> Result<Options, vessel::PathError> {
        Ok(Options {
            out,
            info: RunInfo {
                run_id: run_id.to_string(),
                scenario: s.clone(),
                scenario_text: text.toml.clone(),
                scenario_origin: text.origin.clone(),
            },
            polyline: recorder::path_polyline(s)?,
            live,
            quiet_limit: Duration::from_secs_f64(
                s.peer_timeout + s.step_timeout + s.reconnect_timeout,
            ),
            plant_grace: Duration::from_secs_f64(s.plant_grace()).max(PlantWatch::GRACE),
            earlier: BTreeMap::new(),
        })
    }
}

/// Why recording failed.
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error("no traffic on {keys} for {secs:.0} s; finished {out} with what arrived")]
    Quiet {
        keys: String,
        secs: f64,
        out: String,
    },
}

/// What was recorded.
#[derive(Debug)]
pub struct Recorded {
    pub stats: BTreeMap<String, TopicStats>,
    /// Messages fetched from the publishers' caches after they were missed live.
    pub recovered: u64,
    /// Nodes that did not send their `Done` before the recorder left.
    pub without_done: Vec<Node>,
    /// It stopped on a signal.
    pub stopped: bool,
}

struct Shared {
    rec: Option<McapRecorder>,
    error: Option<RecordError>,
    last_message: Instant,
    end_seen: bool,
    done_from: BTreeSet<Node>,
    /// A [`protocol::RecordedRequest`] made counts due: repair now, not at the next period.
    repair_now: bool,
}

fn lock(s: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    s.lock().unwrap_or_else(|e| e.into_inner())
}

/// The phases of a recording.
#[derive(Debug, Clone, Copy)]
pub enum Phase {
    /// Before the plant's end of run.
    Recording,
    /// After it: waiting for every node's `Done`.
    Draining { since: Instant },
}

/// The recorder's side of the repair.
#[derive(Default)]
struct Repair {
    last: Option<Instant>,
    recovered: u64,
}

impl Repair {
    /// Ask every live publisher with gaps for them (at most [`REPAIR_BATCH`] per key); the
    /// number of messages recovered.
    fn run(&mut self, bus: &mut Bus, shared: &Mutex<Shared>) -> Result<u64, RecorderError> {
        self.last = Some(Instant::now());
        let run = bus.run_id().clone();
        let gaps = match lock(shared).rec.as_ref() {
            Some(rec) => rec.gaps(REPAIR_BATCH),
            None => return Ok(0),
        };
        let mut got = 0;
        for gap in gaps {
            let Some((_, node)) = Topic::parse(&run, &gap.key) else {
                continue;
            };
            if node == bus.node() || !bus.is_alive(node) {
                continue;
            }
            let req = CacheRequest {
                key: gap
                    .key
                    .strip_prefix(&run.prefix())
                    .unwrap_or(&gap.key)
                    .to_string(),
                seqs: gap.seqs,
                from_step: None,
            };
            // Not answered (yet), or the query failed: asked again next time.
            let Some(reply) = bus.query_cache(node, &req, REPAIR_TIMEOUT).ok().flatten() else {
                continue;
            };
            let mut g = lock(shared);
            let Some(rec) = g.rec.as_mut() else {
                break;
            };
            // Only the cache of the same numbering holds them (a process restarted since
            // numbers from 0 again): from another, nothing is taken.
            if reply.incarnation == gap.sender {
                for frame in &reply.frames {
                    if rec.record_recovered(&gap.key, frame)? {
                        got += 1;
                    }
                }
            }
            // What did not come back now is not coming (give_up passes over what arrived).
            rec.give_up(&gap.row, &req.seqs);
        }
        self.recovered += got;
        Ok(got)
    }

    fn due(&self) -> bool {
        self.last.is_none_or(|t| t.elapsed() >= REPAIR_EVERY)
    }
}

/// Subscribe to liveliness (the data subscription is made by [`run`], with the file open).
pub fn subscribe(bus: &mut Bus) -> Result<(), BusError> {
    bus.watch_liveliness()
}

/// How the recording loop ended, when it did without an error.
enum Ending {
    /// A stop signal.
    Stopped,
    /// The run is over; these nodes did not send their `Done`.
    Over { without_done: Vec<Node> },
}

/// A recording in progress: the file behind the bus's callbacks, the repair and the phase.
struct Recording<'o> {
    bus: Bus,
    opts: &'o Options,
    shared: Arc<Mutex<Shared>>,
    repair: Repair,
    phase: Phase,
}

impl<'o> Recording<'o> {
    /// Open the file, record everything of the run from the bus's callback, answer what the
    /// recording holds, and say this node is alive.
    fn start(
        mut bus: Bus,
        opts: &'o Options,
        live: Option<Box<dyn LiveSink>>,
    ) -> Result<Recording<'o>, RecorderError> {
        let run_id = bus.run_id().clone();
        let mut rec = McapRecorder::create(&opts.out, &opts.info, &opts.polyline, live)?;
        rec.continue_from(&opts.earlier);
        let shared = Arc::new(Mutex::new(Shared {
            rec: Some(rec),
            error: None,
            last_message: Instant::now(),
            end_seen: false,
            done_from: BTreeSet::new(),
            repair_now: false,
        }));
        {
            let shared = shared.clone();
            let run = run_id.clone();
            bus.subscribe_with(&run_id.all(), move |frame| {
                let mut g = lock(&shared);
                g.last_message = Instant::now();
                match frame.route(&run) {
                    Some((Topic::End, _)) => g.end_seen = true,
                    Some((Topic::Done, node)) => {
                        g.done_from.insert(node);
                    }
                    _ => {}
                }
                if let Some(rec) = g.rec.as_mut() {
                    if let Err(e) = rec.record(&frame.key, &frame.payload, protocol::wall_ns()) {
                        g.error.get_or_insert(e);
                    }
                }
            })?;
        }
        {
            // What the recording holds of a sender. Asked before a planned plant restart or
            // by a crashing process (`Due`), or before a planned kill (`AtLeast`): the next
            // repair asks the still-running process for the rest. Asked by the lockstep plant
            // as it goes (flow control, `Count`): only counted.
            let shared = shared.clone();
            let prefix = run_id.prefix();
            bus.serve_recorded(move |req| {
                let mut g = lock(&shared);
                let missing = match g.rec.as_mut() {
                    Some(rec) => rec.answer(&prefix, req),
                    None => req.counts.iter().map(|c| c.messages).sum(),
                };
                g.repair_now |= req.want != RecordedWant::Count && missing > 0;
                protocol::RecordedReply { missing }
            })?;
        }
        bus.declare_alive()?;
        Ok(Recording {
            bus,
            opts,
            shared,
            repair: Repair::default(),
            phase: Phase::Recording,
        })
    }

    /// Take up an error of the callbacks, flush, and move the phase on: the run is over once
    /// every node's `Done` is in after the end of run (or [`DRAIN_TIMEOUT`]); what is missing
    /// is fetched last, while the nodes still wait for this one.
    fn advance(&mut self) -> Result<Option<Vec<Node>>, RecorderError> {
        let mut g = lock(&self.shared);
        if let Some(e) = g.error.take() {
            return Err(e.into());
        }
        if let Some(rec) = g.rec.as_mut() {
            rec.maybe_flush()?;
        }
        self.phase = match self.phase {
            Phase::Recording if g.end_seen => Phase::Draining {
                since: Instant::now(),
            },
            // The plant left without an end of run: what is still due is the others' Done.
            Phase::Recording
                if self
                    .bus
                    .gone_for(Node::Plant)
                    .is_some_and(|d| d > self.opts.plant_grace) =>
            {
                Phase::Draining {
                    since: Instant::now(),
                }
            }
            Phase::Recording => {
                if g.last_message.elapsed() > self.opts.quiet_limit {
                    return Err(RecorderError::Quiet {
                        keys: self.bus.run_id().all(),
                        secs: self.opts.quiet_limit.as_secs_f64(),
                        out: self.opts.out.display().to_string(),
                    });
                }
                self.phase
            }
            Phase::Draining { since } => {
                if self.bus.dones_due(&g.done_from).is_empty() || since.elapsed() > DRAIN_TIMEOUT {
                    drop(g);
                    while self.repair.run(&mut self.bus, &self.shared)? > 0 {}
                    return Ok(Some(self.bus.without_done(&lock(&self.shared).done_from)));
                }
                self.phase
            }
        };
        Ok(None)
    }

    /// Repair every [`REPAIR_EVERY`], or at once when asked.
    fn repair_if_due(&mut self) -> Result<(), RecorderError> {
        if self.repair.due() || std::mem::take(&mut lock(&self.shared).repair_now) {
            // A round that brought something back goes on at once: a gap is fetched
            // [`REPAIR_BATCH`] per key a round, and in lockstep the run moves on while it
            // waits, until the publishers' caches no longer hold the gap.
            let got = self.repair.run(&mut self.bus, &self.shared)?;
            lock(&self.shared).repair_now |= got > 0;
        }
        Ok(())
    }

    /// Everything queued, before the next decision (the nodes seen must be up to date when
    /// the end of run is): nodes that join or leave become events of the recording.
    fn receive(&mut self) -> Result<(), RecorderError> {
        let first = self.bus.recv_timeout(POLL)?;
        let items: Vec<Incoming> = first.into_iter().chain(self.bus.drain()?).collect();
        let run_id = self.bus.run_id();
        for item in items {
            let Incoming::Node { node, alive } = item else {
                continue;
            };
            if node == Node::Recorder {
                continue;
            }
            let (kind, what) = if alive {
                (EventKind::NodeJoined, "joined")
            } else {
                (EventKind::NodeLeft, "left")
            };
            let mut g = lock(&self.shared);
            if let Some(rec) = g.rec.as_mut() {
                let key = run_id.alive(node);
                if let Err(e) = rec.note_event(kind, node, &format!("{node} {what} ({key})")) {
                    // Picked up by the next `advance`, which then finishes the file.
                    g.error.get_or_insert(e);
                }
            }
        }
        Ok(())
    }

    /// Until a stop signal, an error, or the end of the run.
    fn go(&mut self, stop: &AtomicBool) -> Result<Ending, RecorderError> {
        loop {
            if stop.load(Ordering::SeqCst) {
                return Ok(Ending::Stopped);
            }
            if let Some(without_done) = self.advance()? {
                return Ok(Ending::Over { without_done });
            }
            self.repair_if_due()?;
            self.receive()?;
        }
    }

    /// Stop recording first, then leave (nodes waiting for the recorder may close now), then
    /// finish the file. The first error is the one reported; finishing the file is tried in
    /// any case.
    fn finish(mut self, ending: Result<Ending, RecorderError>) -> Result<Recorded, RecorderError> {
        let rec = lock(&self.shared).rec.take();
        if let Err(e) = &ending {
            // Last words, for the launcher's error and the other nodes' logs (a full disk, …).
            let (step, t) = rec.as_ref().map_or((0, 0.0), McapRecorder::position);
            let _ = self
                .bus
                .event(EventKind::Degraded, step, t, format!("recorder: {e}"));
        }
        self.bus.close();
        let stats = match rec.map(McapRecorder::finish) {
            Some(Ok(stats)) => stats,
            Some(Err(e)) => return Err(ending.err().unwrap_or(e.into())),
            None => BTreeMap::new(),
        };
        let (without_done, stopped) = match ending? {
            Ending::Stopped => (Vec::new(), true),
            Ending::Over { without_done } => (without_done, false),
        };
        Ok(Recorded {
            stats,
            recovered: self.repair.recovered,
            without_done,
            stopped,
        })
    }
}

/// Record the run until it ended and every node's last message is in, a stop signal, or
/// silence.
pub fn run(bus: Bus, mut opts: Options, stop: Arc<AtomicBool>) -> Result<Recorded, RecorderError> {
    let live = opts.live.take();
    let mut recording = Recording::start(bus, &opts, live)?;
    let ending = recording.go(&stop);
    recording.finish(ending)
}

#[cfg(test)]
mod tests {
    use super::*;
    use bus::{Frame, Intercept, MemoryNetwork};
    use protocol::{Command, EndOfRun, EndReason, Measurement, RunId};

    fn scenario() -> scenario::Scenario {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../scenarios/paper-line.toml"
        );
        scenario::Scenario::from_file(std::path::Path::new(path)).unwrap()
    }

    /// The recorder of run `name` on its thread, recording the paper line into a temporary
    /// file: (run id, file, scenario, the thread).
    fn start(
        net: &MemoryNetwork,
        name: &str,
    ) -> (
        RunId,
        std::path::PathBuf,
        scenario::Scenario,
        std::thread::JoinHandle<Result<Recorded, RecorderError>>,
    ) {
        let run_id = RunId::new(name).unwrap();
        let out = std::env::temp_dir().join(format!("{name}-{}.mcap", std::process::id()));
        let s = scenario();
        let mut bus = Bus::new(Box::new(net.transport()), run_id.clone(), Node::Recorder);
        subscribe(&mut bus).unwrap();
        let opts = options(&run_id, &s, &out);
        let node = std::thread::spawn(move || run(bus, opts, Arc::new(AtomicBool::new(false))));
        (run_id, out, s, node)
    }

    /// Until `bus` (watching liveliness) sees the recorder, which subscribes to the data
    /// before it declares itself alive (a fixed sleep was too short on a loaded machine).
    fn until_recorder(bus: &mut Bus) {
        let until = Instant::now() + Duration::from_secs(30);
        while !bus.is_alive(Node::Recorder) {
            assert!(Instant::now() < until, "the recorder never came up");
            let _ = bus.recv_timeout(Duration::from_millis(10)).unwrap();
        }
    }

    fn options(run_id: &RunId, s: &scenario::Scenario, out: &std::path::Path) -> Options {
        Options {
            out: out.to_path_buf(),
            info: RunInfo {
                run_id: run_id.to_string(),
                scenario: s.clone(),
                scenario_text: String::new(),
                scenario_origin: "paper-line.toml".into(),
            },
            polyline: recorder::path_polyline(s).unwrap(),
            live: None,
            quiet_limit: Duration::from_secs(10),
            plant_grace: PlantWatch::GRACE,
            earlier: BTreeMap::new(),
        }
    }

    /// Messages lost on the wire towards the recorder (a full queue, a link closed by its
    /// lease) are fetched from the publisher's cache: the file holds every one, at its
    /// original times, the counts say 0 missing and how many were recovered, and the
    /// `recovered` metadata names them.
    #[test]
    fn messages_lost_on_the_wire_are_recovered_from_the_publishers_cache() {
        let net = MemoryNetwork::new();
        let (run_id, out, s, node) = start(&net, "rec-repair");
        // The plant's measurements 10..20 and 50, and its last one (99), never arrive.
        let lost = |seq: u64| (10..20).contains(&seq) || seq == 50 || seq == 99;
        let wire = Intercept {
            inner: Box::new(net.transport()),
            on_put: Box::new(move |f: Frame| {
                let seq = f.header().map(|h| h.seq).unwrap_or(0);
                Ok((!(f.key.ends_with("plant/measurement") && lost(seq))).then_some(f))
            }),
        };
        let mut plant = Bus::new(Box::new(wire), run_id.clone(), Node::Plant);
        // It watches the run, as every node does: its end waits for the recorder to leave.
        plant.watch_liveliness().unwrap();
        plant.declare_alive().unwrap();
        until_recorder(&mut plant);
        for k in 0..100u64 {
            let m = Measurement {
                x: k as f64,
                ..Measurement::default()
            };
            plant.publish(k, k as f64 * s.h, &m).unwrap();
        }
        let end = EndOfRun {
            steps: 100,
            deadline_misses: 0,
            recorder_wait_ms: 0,
            reason: EndReason::Completed,
        };
        plant.publish(100, 100.0 * s.h, &end).unwrap();
        let finished = std::thread::spawn(move || plant.finish(100, 100.0 * s.h, Bus::SINK_LINGER));
        let recorded = node.join().unwrap().unwrap();
        assert!(
            finished.join().unwrap().unwrap().is_empty(),
            "the recorder left"
        );
        assert_eq!(recorded.recovered, 12);
        let file = recorder::RecordedRun::open(&out).unwrap();
        let _ = std::fs::remove_file(&out);
        let st = &file.stats["cosim/rec-repair/plant/measurement"];
        assert_eq!(
            (st.received, st.due, st.missing, st.recovered, st.reordered),
            (100, Some(100), 0, 12, 0)
        );
        // Every measurement once, each with its own step and x, in the order of steps.
        let got: Vec<(u64, f64)> = file
            .measurements
            .iter()
            .map(|m| (m.step, m.body.x))
            .collect();
        let want: Vec<(u64, f64)> = (0..100).map(|k| (k, k as f64)).collect();
        assert_eq!(got, want);
        assert_eq!(
            file.recovered
                .get("cosim/rec-repair/plant/measurement")
                .map(String::as_str),
            Some("10-19,50,99")
        );
    }

    /// A node's last messages that come long after the end of run are still recorded: the
    /// recorder leaves on every node's `Done`, not on a quiet spell.
    #[test]
    fn messages_after_the_end_of_run_are_recorded_until_every_done() {
        let net = MemoryNetwork::new();
        let (run_id, out, _, node) = start(&net, "rec-late");
        let mut plant = Bus::new(Box::new(net.transport()), run_id.clone(), Node::Plant);
        let mut ctrl = Bus::new(Box::new(net.transport()), run_id.clone(), Node::Controller);
        plant.declare_alive().unwrap();
        ctrl.declare_alive().unwrap();
        plant.watch_liveliness().unwrap();
        until_recorder(&mut plant);
        plant.publish(0, 0.0, &Measurement::default()).unwrap();
        let end = EndOfRun {
            steps: 1,
            deadline_misses: 0,
            recorder_wait_ms: 0,
            reason: EndReason::Completed,
        };
        plant.publish(1, 0.0, &end).unwrap();
        let done = plant.tally();
        plant.publish(1, 0.0, &done).unwrap();
        // Longer than any quiet spell a recorder could take for the end.
        std::thread::sleep(Duration::from_millis(1500));
        ctrl.publish(0, 0.0, &Command::default()).unwrap();
        let done = ctrl.tally();
        ctrl.publish(0, 0.0, &done).unwrap();
        let recorded = node.join().unwrap().unwrap();
        assert!(
            recorded.without_done.is_empty(),
            "{:?}",
            recorded.without_done
        );
        let file = recorder::RecordedRun::open(&out).unwrap();
        let _ = std::fs::remove_file(&out);
        assert!(file.finished);
        assert_eq!(file.commands.len(), 1, "the late command is in the file");
        let st = &file.stats["cosim/rec-late/controller/command"];
        assert_eq!((st.received, st.due, st.missing), (1, Some(1), 0));
        let st = &file.stats["cosim/rec-late/plant/measurement"];
        assert_eq!((st.received, st.due, st.missing), (1, Some(1), 0));
    }

    /// The lockstep plant's flow-control question (`RecordedWant::Count`) is only counted: the
    /// answer is what has not arrived of the counts asked about, and nothing becomes due (the
    /// recording says 0 missing of the 100 published, not 50 of 150).
    #[test]
    fn a_flow_control_question_is_counted_and_makes_nothing_due() {
        let net = MemoryNetwork::new();
        let (run_id, out, s, node) = start(&net, "rec-flow");
        let mut plant = Bus::new(Box::new(net.transport()), run_id.clone(), Node::Plant);
        plant.watch_liveliness().unwrap();
        plant.declare_alive().unwrap();
        until_recorder(&mut plant);
        for k in 0..100u64 {
            plant
                .publish(k, k as f64 * s.h, &Measurement::default())
                .unwrap();
        }
        let ask = |plant: &mut Bus, messages: u64| {
            let req = protocol::RecordedRequest {
                numbering: plant.numbering(),
                counts: vec![protocol::KeyCount {
                    key: "plant/measurement".into(),
                    messages,
                }],
                want: RecordedWant::Count,
            };
            plant
                .ask_recorded(&req, Duration::from_secs(1))
                .unwrap()
                .map(|r| r.missing)
        };
        // Until the 100 are in (the recorder subscribes on its own thread).
        let until = Instant::now() + Duration::from_secs(5);
        while ask(&mut plant, 100) != Some(0) {
            assert!(Instant::now() < until, "the recorder never held the 100");
            std::thread::sleep(Duration::from_millis(10));
        }
        assert_eq!(ask(&mut plant, 150), Some(50));
        assert_eq!(ask(&mut plant, 60), Some(0));
        let end = EndOfRun {
            steps: 100,
            deadline_misses: 0,
            recorder_wait_ms: 0,
            reason: EndReason::Completed,
        };
        plant.publish(100, 100.0 * s.h, &end).unwrap();
        let finished = std::thread::spawn(move || plant.finish(100, 100.0 * s.h, Bus::SINK_LINGER));
        node.join().unwrap().unwrap();
        assert!(finished.join().unwrap().unwrap().is_empty());
        let file = recorder::RecordedRun::open(&out).unwrap();
        let _ = std::fs::remove_file(&out);
        let st = &file.stats["cosim/rec-flow/plant/measurement"];
        assert_eq!((st.received, st.due, st.missing), (100, Some(100), 0));
    }
}

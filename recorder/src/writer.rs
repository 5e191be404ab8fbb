//! Writing a run into MCAP: raw postcard channels (bytes exactly as they crossed the network),
//! JSON mirrors for Foxglove, the 3D scene, metadata, the scenario attachment, and per-topic
//! received/missing/duplicate counts.

use crate::latency::{latency_topic, Sent, LATENCY_SCHEMA, LINKS};
use crate::mirror::{self, mirror_topic, topic_of_suffix};
use crate::scene;
use protocol::{Data, Envelope, Event, EventKind, RecordedWant, Topic, WIRE_VERSION};
use scenario::Scenario;
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Schema encoding of the raw channels: postcard bytes of a Rust type (not self-describing);
/// the schema data is JSON naming the type, the wire version, the envelope layout and the
/// JSON schema of the body.
pub const RAW_SCHEMA_ENCODING: &str = "x-rust-postcard";
/// Message encoding of the raw channels.
pub const RAW_MESSAGE_ENCODING: &str = "postcard";
/// Name of the metadata record holding the per-topic counts.
pub const STATS_METADATA: &str = "recorder_stats";
/// Name of the metadata record listing, per key, the sequence numbers recovered from the
/// sender's publication cache after the fact (`3-7,12`; keys with none are absent).
pub const RECOVERED_METADATA: &str = "recovered";
/// Name of the metadata record describing the run.
pub const RUN_METADATA: &str = "run";
/// Name of the scenario attachment.
pub const SCENARIO_ATTACHMENT: &str = "scenario.toml";

/// Counts for one key expression, from the envelopes' sequence numbers and the sender's
/// Missing messages of one sender on one key ([`McapRecorder::gaps`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Gap {
    /// The key expression.
    pub key: String,
    /// Whose numbering (`Envelope::sender`): only that sender's cache holds them.
    pub sender: u64,
    /// The stats row ([`McapRecorder::give_up`] takes it).
    pub row: String,
    pub seqs: Vec<u64>,
}

/// [`protocol::Done`] tally. Missing, duplicate and reordered are counted separately: a late
/// message is reordered, not missing and not a duplicate.
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct TopicStats {
    /// Messages received (every copy).
    pub received: u64,
    /// Sequence numbers that never arrived: below `due` when the sender said how many it
    /// published, else below the highest one seen.
    pub missing: u64,
    /// Copies of a sequence number already received.
    pub duplicates: u64,
    /// Messages that arrived after one with a higher sequence number (first copies only).
    #[serde(default)]
    pub reordered: u64,
    /// Payloads that did not decode (still written raw).
    pub decode_errors: u64,
    /// Messages the sender published on this key, from its `Done` (None: it did not say).
    #[serde(default)]
    pub due: Option<u64>,
    /// Messages that did not arrive live but were fetched afterwards from the sender's
    /// publication cache (counted in `received` too, never as reordered).
    #[serde(default)]
    pub recovered: u64,
    /// Missing ones that the sender's cache no longer held (or that its process, restarted,
    /// never had): lost for good, still counted in `missing`.
    #[serde(default)]
    pub unrecoverable: u64,
    /// The sequence numbers recovered, as ranges.
    #[serde(skip)]
    recovered_seqs: Vec<(u64, u64)>,
    #[serde(skip)]
    given_up: BTreeSet<u64>,
    /// Every sequence number below it has arrived.
    #[serde(skip)]
    contiguous: u64,
    /// Sequence numbers above `contiguous` that arrived.
    #[serde(skip)]
    ahead: BTreeSet<u64>,
    #[serde(skip)]
    max_seen: Option<u64>,
    /// At least this many were published ([`TopicStats::raise_floor`]).
    #[serde(skip)]
    floor: u64,
}

impl TopicStats {
    /// Count a message with sequence number `seq`; `false` (and nothing counted) for the late
    /// live copy of one already fetched from the sender's cache (a repair can overtake a
    /// message still on its way): not a duplicate, and not written again.
    pub fn see(&mut self, seq: u64) -> bool {
        if seq < self.contiguous || self.ahead.contains(&seq) {
            // Only a number already taken can have been recovered: the ranges are looked at
            // off the path of every new message.
            if self
                .recovered_seqs
                .iter()
                .rev()
                .any(|&(a, b)| (a..b).contains(&seq))
            {
                return false;
            }
            self.received += 1;
            self.duplicates += 1;
            return true;
        }
        self.received += 1;
        if self.max_seen.is_some_and(|m| seq < m) {
            self.reordered += 1;
        }
        self.take(seq);
        true
    }

    /// Note the first copy of `seq` as arrived.
    fn take(&mut self, seq: u64) {
        self.max_seen = Some(self.max_seen.map_or(seq, |m| m.max(seq)));
        if seq == self.contiguous {
            self.contiguous += 1;
            while self.ahead.remove(&self.contiguous) {
                self.contiguous += 1;
            }
        } else {
            self.ahead.insert(seq);
        }
        self.recount();
    }

    /// Count a message with sequence number `seq` that an earlier segment of this recording
    /// holds (a restarted recorder goes on from there): received, never a duplicate.
    pub fn see_earlier(&mut self, seq: u64) {
        if seq < self.contiguous || self.ahead.contains(&seq) {
            return;
        }
        self.received += 1;
        self.take(seq);
    }

    /// Count a message with sequence number `seq` fetched from the sender's cache; `false`
    /// (and nothing counted) if it is not missing.
    pub fn see_recovered(&mut self, seq: u64) -> bool {
        if seq < self.contiguous || self.ahead.contains(&seq) {
            return false;
        }
        self.received += 1;
        self.recovered += 1;
        match self.recovered_seqs.last_mut() {
            Some((_, end)) if *end == seq => *end += 1,
            _ => self.recovered_seqs.push((seq, seq + 1)),
        }
        if self.given_up.remove(&seq) {
            self.unrecoverable -= 1;
        }
        self.take(seq);
        true
    }

    /// The missing sequence numbers not given up on, ascending, at most `limit`.
    pub fn gaps(&self, limit: usize) -> Vec<u64> {
        (self.contiguous..self.expected())
            .filter(|s| !self.ahead.contains(s) && !self.given_up.contains(s))
            .take(limit)
            .collect()
    }

    /// These missing ones cannot be fetched any more.
    pub fn give_up(&mut self, seqs: &[u64]) {
        for &s in seqs {
            if s >= self.contiguous && !self.ahead.contains(&s) && self.given_up.insert(s) {
                self.unrecoverable += 1;
            }
        }
    }

    /// The recovered sequence numbers as `a-b` ranges (inclusive), comma separated.
    pub fn recovered_ranges(&self) -> String {
        let r: Vec<String> = self
            .recovered_seqs
            .iter()
            .map(|&(a, b)| {
                if b == a + 1 {
                    a.to_string()
                } else {
                    format!("{a}-{}", b - 1)
                }
            })
            .collect();
        r.join(",")
    }

    /// The sender published `messages` on this key.
    pub fn set_due(&mut self, messages: u64) {
        self.due = Some(messages);
        self.recount();
    }

    /// The sender published at least `messages` on this key and may publish more (it is
    /// about to be killed): they are missing if they do not arrive, but not what was due.
    pub fn raise_floor(&mut self, messages: u64) {
        self.floor = self.floor.max(messages);
        self.recount();
    }

    /// The sender published at least `messages` on this key (it said so before its `Done`).
    pub fn raise_due(&mut self, messages: u64) {
        self.due = Some(self.due.map_or(messages, |d| d.max(messages)));
        self.recount();
    }

    /// How many of the sequence numbers below `messages` have not arrived.
    pub fn missing_below(&self, messages: u64) -> u64 {
        // Counted from what arrived, so that a huge `messages` costs nothing.
        let span = messages.saturating_sub(self.contiguous);
        span - self
            .ahead
            .range(self.contiguous..messages.max(self.contiguous))
            .count() as u64
    }

    /// How many of the sequence numbers below `messages` have not arrived and are not given
    /// up on (still in flight, or still in the sender's cache).
    pub fn pending_below(&self, messages: u64) -> u64 {
        self.missing_below(messages) - self.given_up.range(..messages).count() as u64
    }

    /// Distinct sequence numbers received.
    pub fn unique(&self) -> u64 {
        self.contiguous + self.ahead.len() as u64
    }

    /// Messages due: the sender's tally, or as far as the sequence numbers seen reach.
    fn expected(&self) -> u64 {
        let seen_span = self.max_seen.map_or(0, |m| m.saturating_add(1));
        self.due.unwrap_or(0).max(seen_span).max(self.floor)
    }

    fn recount(&mut self) {
        self.missing = self.expected().saturating_sub(self.unique());
    }
}

/// A live view fed while recording (the recorder node's Foxglove WebSocket server): the
/// library only declares channels and logs messages into it, so it needs no network.
pub trait LiveSink: Send {
    /// Declare a channel (once per topic).
    fn channel(
        &mut self,
        topic: &str,
        message_encoding: &str,
        schema_name: &str,
        schema_encoding: &str,
        schema_data: &[u8],
    );
    /// Log a message with its simulation time as log time.
    fn log(&self, topic: &str, bytes: &[u8], log_time_ns: u64);
    /// Stop serving.
    fn stop(self: Box<Self>);
}

/// Errors while recording.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("cannot create {path}: {source} (check that the folder exists and is writable)")]
    Create {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("MCAP write to {path} failed: {source}")]
    Mcap {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("disk full writing {path} (ENOSPC) at t = {t:.2} s: the file is readable up to its last complete chunk (chunks are flushed every 2 s); free space, or record elsewhere with --out")]
    DiskFull { path: PathBuf, t: f64 },
}

impl RecordError {
    /// The disk (or the file system's quota) is full.
    pub fn is_disk_full(&self) -> bool {
        matches!(self, RecordError::DiskFull { .. })
    }
}

/// The run's metadata record (what `cosim report` and Foxglove show of the run) and the
/// scenario file as an attachment.
fn write_run_info(
    writer: &mut mcap::Writer<BufWriter<File>>,
    info: &RunInfo,
) -> Result<(), mcap::McapError> {
    let s = &info.scenario;
    let mut meta = BTreeMap::new();
    meta.insert("run_id".to_string(), info.run_id.clone());
    meta.insert("scenario".to_string(), s.name.clone());
    meta.insert("law".to_string(), s.law.name().to_string());
    meta.insert("scenario_file".to_string(), info.scenario_origin.clone());
    meta.insert(
        "software_version".to_string(),
        env!("CARGO_PKG_VERSION").to_string(),
    );
    meta.insert("wire_version".to_string(), WIRE_VERSION.to_string());
    meta.insert(
        "vessel".to_string(),
        serde_json::to_string(&s.vessel).unwrap_or_default(),
    );
    meta.insert(
        "controller_vessel".to_string(),
        serde_json::to_string(&s.controller_vessel).unwrap_or_default(),
    );
    meta.insert("h_s".to_string(), s.h.to_string());
    meta.insert("duration_s".to_string(), s.duration.to_string());
    meta.insert(
        "frames".to_string(),
        "NED inside messages; /tf and /scene in ENU (x east, y north, z up)".to_string(),
    );
    writer.write_metadata(&mcap::records::Metadata {
        name: RUN_METADATA.to_string(),
        metadata: meta,
    })?;
    writer.attach(&mcap::Attachment {
        log_time: 0,
        create_time: 0,
        name: SCENARIO_ATTACHMENT.to_string(),
        media_type: "application/toml".to_string(),
        data: std::borrow::Cow::Owned(info.scenario_text.clone().into_bytes()),
    })?;
    Ok(())
}

/// The channels of every recording (the 3D scene and the fault states), advertised to a
/// live viewer.
fn advertise_fixed(live: &mut dyn LiveSink, tf: &scene::WellKnown, su: &scene::WellKnown) {
    live.channel(
        scene::TF_TOPIC,
        &tf.message_encoding,
        &tf.schema_name,
        &tf.schema_encoding,
        &tf.schema_data,
    );
    live.channel(
        scene::SCENE_TOPIC,
        &su.message_encoding,
        &su.schema_name,
        &su.schema_encoding,
        &su.schema_data,
    );
    live.channel(
        FAULTS_TOPIC,
        "json",
        "cosim.FaultState",
        "jsonschema",
        FAULTS_SCHEMA.as_bytes(),
    );
}

/// An MCAP error while writing `path` at simulation time `t`: a full disk named as such.
fn mcap_error(path: &Path, t: f64, source: mcap::McapError) -> RecordError {
    if let mcap::McapError::Io(e) = &source {
        if e.raw_os_error() == Some(28) || e.kind() == std::io::ErrorKind::StorageFull {
            return RecordError::DiskFull {
                path: path.to_path_buf(),
                t,
            };
        }
    }
    RecordError::Mcap {
        path: path.to_path_buf(),
        source,
    }
}

/// What the run was, for the metadata record.
#[derive(Debug, Clone)]
pub struct RunInfo {
    pub run_id: String,
    pub scenario: Scenario,
    pub scenario_text: String,
    pub scenario_origin: String,
}

struct Channels {
    raw: HashMap<String, u16>,
    mirror: HashMap<Topic, u16>,
    tf: u16,
    scene: u16,
    faults: u16,
    /// `/latency/<from>-<to>` per link, and their schema (made with the first).
    latency: HashMap<(protocol::Node, protocol::Node), u16>,
    latency_schema: Option<u16>,
}

/// The fault-state channel: per step of the plant's truth, how many of the scenario's faults
/// are active and which (to plot next to y_b/f in Foxglove); once a second for a scenario
/// without faults.
pub const FAULTS_TOPIC: &str = "/faults";

const FAULTS_SCHEMA: &str = r#"{"type":"object","title":"cosim fault state","properties":{"t":{"type":"number","description":"t_k, s"},"step":{"type":"integer"},"active":{"type":"integer","description":"faults of the scenario active at step k"},"faults":{"type":"string","description":"the active faults: kind (topic from→to)"}},"required":["t","step","active","faults"]}"#;

/// An MCAP file being written.
pub struct McapRecorder {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    channels: Channels,
    schemas_raw: HashMap<Topic, u16>,
    stats: BTreeMap<String, TopicStats>,
    /// The stats row of each (key, sender): the key itself for the first sender seen on it,
    /// `<key>#<sender>` for a later one (a restarted process numbers from 0 again).
    rows: BTreeMap<(String, u64), String>,
    mirror_seq: HashMap<u16, u32>,
    last_t: f64,
    last_step: u64,
    last_flush: Instant,
    flush_every: Duration,
    trail_last: Option<[f64; 2]>,
    trail_pieces: usize,
    scene_every: u64,
    /// The scenario's fault windows (first step, end step, label).
    fault_windows: Vec<(u64, u64, String)>,
    live: Option<Box<dyn LiveSink>>,
    messages: u64,
    bytes_in: u64,
    /// Publish times of the loop's recent messages, for the receipts that name them.
    sent: Sent,
    /// Control sample time, s (a receipt's time is its step's).
    h: f64,
}

fn ns(t: f64) -> u64 {
    (t.max(0.0) * 1e9).round() as u64
}

impl McapRecorder {
    /// Create the file and write the run's metadata, the scenario attachment and the
    /// desired path. `path_polyline` is the desired path sampled in NED.
    pub fn create(
        path: &Path,
        info: &RunInfo,
        path_polyline: &[[f64; 2]],
        live: Option<Box<dyn LiveSink>>,
    ) -> Result<McapRecorder, RecordError> {
        let file = File::create(path).map_err(|source| RecordError::Create {
            path: path.to_path_buf(),
            source,
        })?;
        let mcap_err = |source| mcap_error(path, 0.0, source);
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(1 << 20))
            .profile("")
            .library(format!("cosim-recorder {}", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))
            .map_err(mcap_err)?;
        let tf = scene::frame_transform_schema();
        let su = scene::scene_update_schema();
        let tf_schema = writer
            .add_schema(&tf.schema_name, &tf.schema_encoding, &tf.schema_data)
            .map_err(mcap_err)?;
        let su_schema = writer
            .add_schema(&su.schema_name, &su.schema_encoding, &su.schema_data)
            .map_err(mcap_err)?;
        let no_meta = BTreeMap::new();
        let tf_channel = writer
            .add_channel(tf_schema, scene::TF_TOPIC, &tf.message_encoding, &no_meta)
            .map_err(mcap_err)?;
        let scene_channel = writer
            .add_channel(
                su_schema,
                scene::SCENE_TOPIC,
                &su.message_encoding,
                &no_meta,
            )
            .map_err(mcap_err)?;

        let faults_schema = writer
            .add_schema("cosim.FaultState", "jsonschema", FAULTS_SCHEMA.as_bytes())
            .map_err(mcap_err)?;
        let faults_channel = writer
            .add_channel(faults_schema, FAULTS_TOPIC, "json", &no_meta)
            .map_err(mcap_err)?;
        let s = &info.scenario;
        write_run_info(&mut writer, info).map_err(mcap_err)?;

        let mut rec = McapRecorder {
            path: path.to_path_buf(),
            writer,
            channels: Channels {
                raw: HashMap::new(),
                mirror: HashMap::new(),
                tf: tf_channel,
                scene: scene_channel,
                faults: faults_channel,
                latency: HashMap::new(),
                latency_schema: None,
            },
            schemas_raw: HashMap::new(),
            stats: BTreeMap::new(),
            rows: BTreeMap::new(),
            mirror_seq: HashMap::new(),
            last_t: 0.0,
            last_step: 0,
            last_flush: Instant::now(),
            flush_every: Duration::from_secs(2),
            trail_last: None,
            trail_pieces: 0,
            scene_every: ((1.0 / s.h).round() as u64).max(1),
            fault_windows: s
                .faults
                .faults
                .iter()
                .map(|f| (f.first_step, f.end_step, f.label()))
                .collect(),
            live,
            messages: 0,
            bytes_in: 0,
            sent: Sent::default(),
            h: s.h,
        };
        if let Some(live) = rec.live.as_mut() {
            advertise_fixed(live.as_mut(), &tf, &su);
        }
        rec.begin(scene_channel, path_polyline)?;
        Ok(rec)
    }

    /// The mirror channels, and the path in the scene: what a viewer sees first.
    fn begin(&mut self, scene_channel: u16, path_polyline: &[[f64; 2]]) -> Result<(), RecordError> {
        // Mirror channels exist from the start, so a live client sees them advertised before
        // their first message: the `foxglove` server sends a new channel's advertisement
        // before it adds the channel to its own table, and refuses a subscription that comes
        // in between (a viewer then gets nothing on it). The stop channel appears only if a
        // stop is requested, the checkpoints' if the plant publishes them.
        for topic in [
            Topic::Measurement,
            Topic::Truth,
            Topic::Estimate,
            Topic::Command,
            Topic::Guidance,
            Topic::Event,
            Topic::End,
            Topic::Done,
            Topic::Receipts,
        ] {
            self.mirror_channel(topic)?;
        }
        for (from, to) in LINKS {
            self.latency_channel(from, to)?;
        }
        let path_msg = scene::path_entity(0.0, path_polyline);
        self.write_channel(scene_channel, 0, 0, &path_msg)?;
        self.live_log(scene::SCENE_TOPIC, &path_msg, 0);
        Ok(())
    }

    fn err(&self) -> impl Fn(mcap::McapError) -> RecordError + '_ {
        move |source| mcap_error(&self.path, self.last_t, source)
    }

    fn live_log(&self, topic: &str, bytes: &[u8], log_time: u64) {
        if let Some(live) = &self.live {
            live.log(topic, bytes, log_time);
        }
    }

    fn write_channel(
        &mut self,
        channel_id: u16,
        log_time: u64,
        publish_time: u64,
        data: &[u8],
    ) -> Result<(), RecordError> {
        let seq = self.mirror_seq.entry(channel_id).or_insert(0);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: *seq,
            log_time,
            publish_time,
        };
        *seq = seq.wrapping_add(1);
        self.messages += 1;
        let (path, t) = (self.path.clone(), self.last_t);
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|source| mcap_error(&path, t, source))
    }

    /// The newest step and time recorded.
    pub fn position(&self) -> (u64, f64) {
        (self.last_step, self.last_t)
    }

    fn raw_channel(&mut self, key: &str, kind: Topic) -> Result<u16, RecordError> {
        if let Some(id) = self.channels.raw.get(key) {
            return Ok(*id);
        }
        let schema_id = match self.schemas_raw.get(&kind) {
            Some(id) => *id,
            None => {
                let data = serde_json::json!({
                    "type": format!("protocol::Envelope<{}>", mirror::type_name(kind)),
                    "wire_version": WIRE_VERSION,
                    "envelope": "postcard, fields in order: wire_version u16 varint, run_id string, seq u64 varint, step u64 varint, t f64 LE, wall_ns u64 varint, body; then a CRC-32 (IEEE, 4 bytes LE) of those bytes",
                    "body_json_schema": mirror::json_schema(kind),
                });
                let name = format!(
                    "protocol::Envelope<{}> (wire v{WIRE_VERSION})",
                    mirror::type_name(kind)
                );
                let id = self
                    .writer
                    .add_schema(&name, RAW_SCHEMA_ENCODING, data.to_string().as_bytes())
                    .map_err(self.err())?;
                self.schemas_raw.insert(kind, id);
                id
            }
        };
        let id = self
            .writer
            .add_channel(schema_id, key, RAW_MESSAGE_ENCODING, &BTreeMap::new())
            .map_err(self.err())?;
        self.channels.raw.insert(key.to_string(), id);
        Ok(id)
    }

    fn mirror_channel(&mut self, kind: Topic) -> Result<u16, RecordError> {
        if let Some(id) = self.channels.mirror.get(&kind) {
            return Ok(*id);
        }
        let schema = mirror::json_schema(kind).to_string();
        let name = mirror::type_name(kind).replace("::", ".");
        let schema_id = self
            .writer
            .add_schema(&name, "jsonschema", schema.as_bytes())
            .map_err(self.err())?;
        let id = self
            .writer
            .add_channel(schema_id, mirror_topic(kind), "json", &BTreeMap::new())
            .map_err(self.err())?;
        self.channels.mirror.insert(kind, id);
        if let Some(live) = self.live.as_mut() {
            live.channel(
                mirror_topic(kind),
                "json",
                &name,
                "jsonschema",
                schema.as_bytes(),
            );
        }
        Ok(id)
    }

    /// Record one message exactly as it crossed the network on key expression `key`
    /// (`cosim/<run>/<suffix>`), plus its JSON mirror and, for the plant's truth, the scene.
    pub fn record(
        &mut self,
        key: &str,
        payload: &[u8],
        received_wall_ns: u64,
    ) -> Result<(), RecordError> {
        self.record_as(key, payload, received_wall_ns, false)
            .map(|_| ())
    }

    /// Record a message of `key` fetched from its sender's publication cache after it was
    /// missed live: written like a live one, with its original log and publish times (so it
    /// sorts where it belongs), counted as recovered, listed in the `recovered` metadata, and
    /// not drawn into the scene or the live view (they are past). `false`: it was not missing
    /// (or not a protocol message) and nothing was written.
    pub fn record_recovered(&mut self, key: &str, payload: &[u8]) -> Result<bool, RecordError> {
        self.record_as(key, payload, protocol::wall_ns(), true)
    }

    /// The missing sequence numbers of every key, at most `limit` per key, with the key.
    pub fn gaps(&self, limit: usize) -> Vec<Gap> {
        self.rows
            .iter()
            .filter_map(|((key, sender), row)| {
                let st = self.stats.get(row).filter(|st| st.missing > 0)?;
                let seqs = st.gaps(limit);
                (!seqs.is_empty()).then(|| Gap {
                    key: key.clone(),
                    sender: *sender,
                    row: row.clone(),
                    seqs,
                })
            })
            .collect()
    }

    /// The missing `seqs` of `key` cannot be fetched any more.
    /// Start from the earlier segments of this recording: the sequence numbers they hold
    /// per key count as received, so that this segment's counts (and the gaps it asks the
    /// publishers' caches for) are the whole recording's.
    pub fn continue_from(&mut self, earlier: &BTreeMap<(String, u64), Vec<u64>>) {
        for ((key, sender), seqs) in earlier {
            let row = self.row(key, *sender);
            let st = self.stats.entry(row).or_default();
            for &seq in seqs {
                st.see_earlier(seq);
            }
        }
    }

    pub fn give_up(&mut self, key: &str, seqs: &[u64]) {
        if let Some(st) = self.stats.get_mut(key) {
            st.give_up(seqs);
        }
    }

    fn record_as(
        &mut self,
        key: &str,
        payload: &[u8],
        received_wall_ns: u64,
        recovered: bool,
    ) -> Result<bool, RecordError> {
        self.bytes_in += payload.len() as u64;
        let suffix = key.splitn(3, '/').nth(2).unwrap_or("");
        let Some(kind) = topic_of_suffix(suffix) else {
            // Not a protocol topic: keep the bytes on a schemaless channel.
            let id = match self.channels.raw.get(key) {
                Some(id) => *id,
                None => {
                    let id = self
                        .writer
                        .add_channel(0, key, "", &BTreeMap::new())
                        .map_err(self.err())?;
                    self.channels.raw.insert(key.to_string(), id);
                    id
                }
            };
            if recovered {
                return Ok(false);
            }
            self.stats.entry(key.to_string()).or_default().received += 1;
            self.write_channel(id, ns(self.last_t), received_wall_ns, payload)?;
            return Ok(true);
        };
        let raw_id = self.raw_channel(key, kind)?;
        match mirror::mirror(kind, payload) {
            Ok((data, d)) => {
                let row = self.row(key, d.sender);
                let st = self.stats.entry(row).or_default();
                if recovered {
                    if !st.see_recovered(d.seq) {
                        return Ok(false);
                    }
                } else if !st.see(d.seq) {
                    return Ok(false);
                }
                self.last_t = self.last_t.max(d.t);
                self.last_step = self.last_step.max(d.step);
                let (log_time, publish_time) = (ns(d.t), d.wall_ns);
                let header = mcap::records::MessageHeader {
                    channel_id: raw_id,
                    sequence: d.seq as u32,
                    log_time,
                    publish_time,
                };
                self.messages += 1;
                self.writer
                    .write_to_known_channel(&header, payload)
                    .map_err(self.err())?;
                let mirror_id = self.mirror_channel(kind)?;
                self.write_channel(mirror_id, log_time, publish_time, &d.json)?;
                if recovered {
                    return Ok(true);
                }
                self.live_log(mirror_topic(kind), &d.json, log_time);
                match &data {
                    Data::Truth(env) => self.scene(d.step, d.t, env)?,
                    Data::Done(env) => self.note_due(key, env.sender, &env.body),
                    Data::Measurement(e) => self.sent.note(kind, e.sender, e.seq, e.wall_ns),
                    Data::Estimate(e) => self.sent.note(kind, e.sender, e.seq, e.wall_ns),
                    Data::Command(e) => self.sent.note(kind, e.sender, e.seq, e.wall_ns),
                    Data::Receipts(env) => self.latency(suffix, env)?,
                    _ => {}
                }
            }
            Err(_) if recovered => return Ok(false),
            Err(e) => {
                let st = self.stats.entry(key.to_string()).or_default();
                st.received += 1;
                st.decode_errors += 1;
                let t = self.last_t;
                self.write_channel(raw_id, ns(t), received_wall_ns, payload)?;
                self.note_event(
                    EventKind::DecodeError,
                    protocol::Node::Recorder,
                    &format!("{key}: {e}"),
                )?;
            }
        }
        Ok(true)
    }

    fn scene(
        &mut self,
        step: u64,
        t: f64,
        env: &Envelope<protocol::Truth>,
    ) -> Result<(), RecordError> {
        let tr = env.body;
        // Every step when the scenario has faults; once a second (a flat 0) when it has none.
        if !self.fault_windows.is_empty() || step.is_multiple_of(self.scene_every) {
            let active: Vec<&str> = self
                .fault_windows
                .iter()
                .filter(|(a, b, _)| (*a..*b).contains(&step))
                .map(|(_, _, l)| l.as_str())
                .collect();
            let msg = serde_json::json!({
                "t": t,
                "step": step,
                "active": active.len(),
                "faults": active.join(", "),
            });
            let bytes = serde_json::to_vec(&msg).unwrap_or_default();
            let id = self.channels.faults;
            self.write_channel(id, ns(t), env.wall_ns, &bytes)?;
            self.live_log(FAULTS_TOPIC, &bytes, ns(t));
        }
        let tf = scene::vessel_transform(t, tr.x, tr.y, tr.psi);
        let tf_id = self.channels.tf;
        self.write_channel(tf_id, ns(t), env.wall_ns, &tf)?;
        self.live_log(scene::TF_TOPIC, &tf, ns(t));
        if step.is_multiple_of(self.scene_every) {
            let here = [tr.x, tr.y];
            let from = self.trail_last.unwrap_or(here);
            self.trail_last = Some(here);
            self.trail_pieces += 1;
            let msg = scene::vessel_and_trail(t, self.trail_pieces, from, here);
            let id = self.channels.scene;
            self.write_channel(id, ns(t), env.wall_ns, &msg)?;
            self.live_log(scene::SCENE_TOPIC, &msg, ns(t));
        }
        Ok(())
    }

    /// A node's receipts: each one whose message's publish time is kept becomes a message of
    /// its link's `/latency/<from>-<to>` channel, at its step's time.
    fn latency(
        &mut self,
        suffix: &str,
        env: &Envelope<protocol::Receipts>,
    ) -> Result<(), RecordError> {
        let Some((_, to)) = Topic::parse_suffix(suffix) else {
            return Ok(());
        };
        for r in &env.body.entries {
            let Some(bytes) = self.sent.message(r, self.h) else {
                continue;
            };
            let id = self.latency_channel(r.from, to)?;
            let log_time = ns(r.step as f64 * self.h);
            self.write_channel(id, log_time, r.arrived_ns, &bytes)?;
            self.live_log(&latency_topic(r.from, to), &bytes, log_time);
        }
        Ok(())
    }

    fn latency_channel(
        &mut self,
        from: protocol::Node,
        to: protocol::Node,
    ) -> Result<u16, RecordError> {
        if let Some(id) = self.channels.latency.get(&(from, to)) {
            return Ok(*id);
        }
        let schema = match self.channels.latency_schema {
            Some(id) => id,
            None => {
                let id = self
                    .writer
                    .add_schema("cosim.Latency", "jsonschema", LATENCY_SCHEMA.as_bytes())
                    .map_err(self.err())?;
                self.channels.latency_schema = Some(id);
                id
            }
        };
        let topic = latency_topic(from, to);
        let id = self
            .writer
            .add_channel(schema, &topic, "json", &BTreeMap::new())
            .map_err(self.err())?;
        self.channels.latency.insert((from, to), id);
        if let Some(live) = self.live.as_mut() {
            live.channel(
                &topic,
                "json",
                "cosim.Latency",
                "jsonschema",
                LATENCY_SCHEMA.as_bytes(),
            );
        }
        Ok(id)
    }

    /// A node's `Done`: what it published per key, so the counts know what was due.
    fn note_due(&mut self, key: &str, sender: u64, done: &protocol::Done) {
        // `cosim/<run>/done/<node>` → `cosim/<run>/`
        let prefix: String = key.split_inclusive('/').take(2).collect();
        for kc in &done.published {
            let row = self.row(&format!("{prefix}{}", kc.key), sender);
            self.stats.entry(row).or_default().set_due(kc.messages);
        }
    }

    /// A [`protocol::RecordedRequest`]: of the first `counts` messages per key (suffixes
    /// after `prefix` = `cosim/<run>/`) of the sender of numbering `numbering`, how many the
    /// recording lacks. With [`RecordedWant::Due`] the counts become due, with
    /// [`RecordedWant::AtLeast`] a floor ([`TopicStats::raise_floor`]: the sender may publish
    /// more until it dies); either way the next repair asks for what is missing. With
    /// [`RecordedWant::Count`] nothing changes: the sender is still publishing, and only what
    /// has not arrived and may still is counted (what the repair gave up on is not coming).
    pub fn answer(&mut self, prefix: &str, req: &protocol::RecordedRequest) -> u64 {
        let mut missing = 0;
        for kc in &req.counts {
            let key = format!("{prefix}{}", kc.key);
            if req.want == RecordedWant::Count {
                missing += self
                    .rows
                    .get(&(key, req.numbering))
                    .and_then(|row| self.stats.get(row))
                    .map_or(kc.messages, |st| st.pending_below(kc.messages));
                continue;
            }
            let row = self.row(&key, req.numbering);
            let st = self.stats.entry(row).or_default();
            if req.want == RecordedWant::AtLeast {
                st.raise_floor(kc.messages);
            } else {
                st.raise_due(kc.messages);
            }
            missing += st.missing_below(kc.messages);
        }
        missing
    }

    /// The stats row of `key` for `sender` ([`McapRecorder::rows`]).
    fn row(&mut self, key: &str, sender: u64) -> String {
        if let Some(r) = self.rows.get(&(key.to_string(), sender)) {
            return r.clone();
        }
        let first = !self.rows.keys().any(|(k, _)| k == key);
        let row = if first {
            key.to_string()
        } else {
            format!("{key}#{sender}")
        };
        self.rows.insert((key.to_string(), sender), row.clone());
        row
    }

    /// Record an event the recorder itself observed (a node joining or leaving, a payload it
    /// could not decode) on `/events`.
    pub fn note_event(
        &mut self,
        kind: EventKind,
        node: protocol::Node,
        detail: &str,
    ) -> Result<(), RecordError> {
        let ev = crate::mirror::Stamped {
            step: self.last_step,
            t: self.last_t,
            body: Event {
                kind,
                node,
                detail: detail.to_string(),
                fault: None,
                about: matches!(kind, EventKind::NodeJoined | EventKind::NodeLeft).then_some(node),
            },
        };
        let json = serde_json::to_vec(&ev).unwrap_or_default();
        let id = self.mirror_channel(Topic::Event)?;
        let t = ns(self.last_t);
        self.write_channel(id, t, protocol::wall_ns(), &json)?;
        self.live_log(mirror_topic(Topic::Event), &json, t);
        Ok(())
    }

    /// End the current chunk and flush it to disk if `flush_every` has passed.
    pub fn maybe_flush(&mut self) -> Result<(), RecordError> {
        if self.last_flush.elapsed() >= self.flush_every {
            self.writer.flush().map_err(self.err())?;
            self.last_flush = Instant::now();
        }
        Ok(())
    }

    pub fn stats(&self) -> &BTreeMap<String, TopicStats> {
        &self.stats
    }

    /// Messages written (all channels) and raw bytes received.
    pub fn totals(&self) -> (u64, u64) {
        (self.messages, self.bytes_in)
    }

    /// Write the counts and finish the file (summary, indexes, footer).
    pub fn finish(mut self) -> Result<BTreeMap<String, TopicStats>, RecordError> {
        let mut meta = BTreeMap::new();
        for (key, st) in &self.stats {
            meta.insert(key.clone(), serde_json::to_string(st).unwrap_or_default());
        }
        self.writer
            .write_metadata(&mcap::records::Metadata {
                name: STATS_METADATA.to_string(),
                metadata: meta,
            })
            .map_err(self.err())?;
        let recovered: BTreeMap<String, String> = self
            .stats
            .iter()
            .filter(|(_, st)| st.recovered > 0)
            .map(|(k, st)| (k.clone(), st.recovered_ranges()))
            .collect();
        self.writer
            .write_metadata(&mcap::records::Metadata {
                name: RECOVERED_METADATA.to_string(),
                metadata: recovered,
            })
            .map_err(self.err())?;
        self.writer.finish().map_err(self.err())?;
        if let Some(live) = self.live.take() {
            live.stop();
        }
        Ok(self.stats)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_duplicate_and_reordered_are_counted_apart() {
        let mut st = TopicStats::default();
        for seq in [0, 1, 2, 5, 5, 6, 3, 7] {
            st.see(seq);
        }
        // 4 never came; the second 5 is a copy; 3 came late (after 6), which is neither.
        assert_eq!(
            (st.received, st.missing, st.duplicates, st.reordered),
            (8, 1, 1, 1)
        );
        assert_eq!(st.unique(), 7);
        // A late copy of a late message is a duplicate.
        st.see(3);
        assert_eq!((st.duplicates, st.reordered), (2, 1));
        // A subscriber that joins late counts the messages before it as missing.
        let mut late = TopicStats::default();
        late.see(4);
        assert_eq!(late.missing, 4);
    }

    #[test]
    fn the_senders_tally_reveals_a_lost_tail() {
        let mut st = TopicStats::default();
        for seq in 0..10 {
            st.see(seq);
        }
        assert_eq!(st.missing, 0, "no gap to see without the tally");
        st.set_due(12);
        assert_eq!((st.missing, st.due), (2, Some(12)));
        // A foreign sequence number far out allocates nothing and is counted honestly.
        st.see(u64::MAX - 1);
        assert_eq!(st.unique(), 11);
        assert_eq!(st.missing, u64::MAX - 11);
    }

    #[test]
    fn a_live_copy_after_its_recovery_is_no_duplicate() {
        let mut st = TopicStats::default();
        assert!(st.see(0));
        assert!(st.see_recovered(1) && st.see_recovered(2));
        assert!(!st.see(2), "the late live copy of a recovered message");
        assert!(st.see(3));
        assert!(st.see(3), "a true duplicate is counted and kept");
        assert_eq!(
            (st.received, st.duplicates, st.recovered, st.missing),
            (5, 1, 2, 0)
        );
    }

    #[test]
    fn counts_said_before_the_done_are_due_and_their_gaps_named() {
        let mut st = TopicStats::default();
        for seq in [0, 1, 2, 5, 6, 9] {
            st.see(seq);
        }
        // Against an independent count: the numbers below 8 not among those seen.
        let seen = [0u64, 1, 2, 5, 6, 9];
        let below = |m: u64| (0..m).filter(|s| !seen.contains(s)).count() as u64;
        for m in [0, 2, 3, 7, 8, 10, 12] {
            assert_eq!(st.missing_below(m), below(m), "below {m}");
        }
        assert_eq!(st.missing_below(u64::MAX), u64::MAX - 6);
        st.raise_due(12);
        assert_eq!(
            (st.due, st.missing, st.gaps(100)),
            (Some(12), 6, vec![3, 4, 7, 8, 10, 11])
        );
        // A smaller count later (an earlier checkpoint) does not lower what is due.
        st.raise_due(4);
        assert_eq!(st.due, Some(12));
        // Given up on (the cache no longer held them): no longer pending.
        st.give_up(&[4, 7, 11]);
        let given = [4u64, 7, 11];
        for m in [0, 4, 5, 8, 12, 20] {
            let pending = (0..m)
                .filter(|s| !seen.contains(s) && !given.contains(s))
                .count() as u64;
            assert_eq!(st.pending_below(m), pending, "pending below {m}");
        }
        // A floor (a process about to be killed said it published 14): missing below it,
        // but not due.
        let before = st.missing;
        st.raise_floor(14);
        assert_eq!((st.due, st.missing), (Some(12), before + 2));
        let mut rec_rows = TopicStats::default();
        rec_rows.raise_due(3);
        assert_eq!((rec_rows.missing, rec_rows.gaps(2)), (3, vec![0, 1]));
    }
}

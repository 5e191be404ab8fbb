//! Writing a run into MCAP: raw postcard channels (bytes exactly as they crossed the network),
//! JSON mirrors for Foxglove, the 3D scene, metadata, the scenario attachment, and per-topic
//! received/missing/duplicate counts.

use crate::live::LiveServer;
use crate::mirror::Kind;
use crate::scene;
use protocol::{Event, EventKind, Scenario, WIRE_VERSION};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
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
/// Name of the metadata record describing the run.
pub const RUN_METADATA: &str = "run";
/// Name of the scenario attachment.
pub const SCENARIO_ATTACHMENT: &str = "scenario.toml";

/// Counts for one key expression.
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct TopicStats {
    /// Messages received.
    pub received: u64,
    /// Sequence numbers skipped (messages that never arrived).
    pub missing: u64,
    /// Messages whose sequence number was already seen.
    pub duplicates: u64,
    /// Payloads that did not decode (still written raw).
    pub decode_errors: u64,
    #[serde(skip)]
    next_seq: Option<u64>,
}

impl TopicStats {
    fn see(&mut self, seq: u64) {
        self.received += 1;
        match self.next_seq {
            None => {
                self.missing += seq;
                self.next_seq = Some(seq + 1);
            }
            Some(next) if seq == next => self.next_seq = Some(next + 1),
            Some(next) if seq > next => {
                self.missing += seq - next;
                self.next_seq = Some(seq + 1);
            }
            Some(_) => self.duplicates += 1,
        }
    }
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
    raw: HashMap<String, (u16, Kind)>,
    mirror: HashMap<Kind, u16>,
    tf: u16,
    scene: u16,
}

/// An MCAP file being written.
pub struct McapRecorder {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    channels: Channels,
    schemas_raw: HashMap<Kind, u16>,
    stats: BTreeMap<String, TopicStats>,
    mirror_seq: HashMap<u16, u32>,
    last_t: f64,
    last_step: u64,
    last_flush: Instant,
    flush_every: Duration,
    trail_last: Option<[f64; 2]>,
    trail_pieces: usize,
    scene_every: u64,
    live: Option<LiveServer>,
    messages: u64,
    bytes_in: u64,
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
        live: Option<LiveServer>,
    ) -> Result<McapRecorder, RecordError> {
        let file = File::create(path).map_err(|source| RecordError::Create {
            path: path.to_path_buf(),
            source,
        })?;
        let mcap_err = |source| RecordError::Mcap {
            path: path.to_path_buf(),
            source,
        };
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

        let s = &info.scenario;
        let mut meta = BTreeMap::new();
        meta.insert("run_id".to_string(), info.run_id.clone());
        meta.insert("scenario".to_string(), s.name.clone());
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
        writer
            .write_metadata(&mcap::records::Metadata {
                name: RUN_METADATA.to_string(),
                metadata: meta,
            })
            .map_err(mcap_err)?;
        writer
            .attach(&mcap::Attachment {
                log_time: 0,
                create_time: 0,
                name: SCENARIO_ATTACHMENT.to_string(),
                media_type: "application/toml".to_string(),
                data: std::borrow::Cow::Owned(info.scenario_text.clone().into_bytes()),
            })
            .map_err(mcap_err)?;

        let mut rec = McapRecorder {
            path: path.to_path_buf(),
            writer,
            channels: Channels {
                raw: HashMap::new(),
                mirror: HashMap::new(),
                tf: tf_channel,
                scene: scene_channel,
            },
            schemas_raw: HashMap::new(),
            stats: BTreeMap::new(),
            mirror_seq: HashMap::new(),
            last_t: 0.0,
            last_step: 0,
            last_flush: Instant::now(),
            flush_every: Duration::from_secs(2),
            trail_last: None,
            trail_pieces: 0,
            scene_every: ((1.0 / s.h).round() as u64).max(1),
            live,
            messages: 0,
            bytes_in: 0,
        };
        if let Some(live) = rec.live.as_mut() {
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
        }
        // Mirror channels exist from the start, so a live client sees them advertised before
        // their first message (the stop channel appears only if a stop is requested).
        for kind in [
            Kind::Measurement,
            Kind::Truth,
            Kind::Estimate,
            Kind::Command,
            Kind::Guidance,
            Kind::Event,
            Kind::End,
        ] {
            rec.mirror_channel(kind)?;
        }
        let path_msg = scene::path_entity(0.0, path_polyline);
        rec.write_channel(scene_channel, 0, 0, &path_msg)?;
        rec.live_log(scene::SCENE_TOPIC, &path_msg, 0);
        Ok(rec)
    }

    fn err(&self) -> impl Fn(mcap::McapError) -> RecordError + '_ {
        move |source| RecordError::Mcap {
            path: self.path.clone(),
            source,
        }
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
        let path = self.path.clone();
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|source| RecordError::Mcap { path, source })
    }

    fn raw_channel(&mut self, key: &str, kind: Kind) -> Result<u16, RecordError> {
        if let Some((id, _)) = self.channels.raw.get(key) {
            return Ok(*id);
        }
        let schema_id = match self.schemas_raw.get(&kind) {
            Some(id) => *id,
            None => {
                let data = serde_json::json!({
                    "type": format!("protocol::Envelope<{}>", kind.type_name()),
                    "wire_version": WIRE_VERSION,
                    "envelope": "postcard, fields in order: wire_version u16 varint, run_id string, seq u64 varint, step u64 varint, t f64 LE, wall_ns u64 varint, body",
                    "body_json_schema": kind.json_schema(),
                });
                let name = format!(
                    "protocol::Envelope<{}> (wire v{WIRE_VERSION})",
                    kind.type_name()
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
        self.channels.raw.insert(key.to_string(), (id, kind));
        Ok(id)
    }

    fn mirror_channel(&mut self, kind: Kind) -> Result<u16, RecordError> {
        if let Some(id) = self.channels.mirror.get(&kind) {
            return Ok(*id);
        }
        let schema = kind.json_schema().to_string();
        let name = kind.type_name().replace("::", ".");
        let schema_id = self
            .writer
            .add_schema(&name, "jsonschema", schema.as_bytes())
            .map_err(self.err())?;
        let id = self
            .writer
            .add_channel(schema_id, kind.mirror_topic(), "json", &BTreeMap::new())
            .map_err(self.err())?;
        self.channels.mirror.insert(kind, id);
        if let Some(live) = self.live.as_mut() {
            live.channel(
                kind.mirror_topic(),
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
        self.bytes_in += payload.len() as u64;
        let suffix = key.splitn(3, '/').nth(2).unwrap_or("");
        let Some(kind) = Kind::of_suffix(suffix) else {
            // Not a protocol topic: keep the bytes on a schemaless channel.
            let id = match self.channels.raw.get(key) {
                Some((id, _)) => *id,
                None => {
                    let id = self
                        .writer
                        .add_channel(0, key, "", &BTreeMap::new())
                        .map_err(self.err())?;
                    self.channels.raw.insert(key.to_string(), (id, Kind::Event));
                    id
                }
            };
            self.stats.entry(key.to_string()).or_default().received += 1;
            return self.write_channel(id, ns(self.last_t), received_wall_ns, payload);
        };
        let raw_id = self.raw_channel(key, kind)?;
        match kind.mirror(payload) {
            Ok(d) => {
                self.stats.entry(key.to_string()).or_default().see(d.seq);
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
                self.live_log(kind.mirror_topic(), &d.json, log_time);
                if kind == Kind::Truth {
                    self.scene(d.step, d.t, payload)?;
                }
            }
            Err(e) => {
                let st = self.stats.entry(key.to_string()).or_default();
                st.received += 1;
                st.decode_errors += 1;
                let t = self.last_t;
                self.write_channel(raw_id, ns(t), received_wall_ns, payload)?;
                self.note_event(EventKind::DecodeError, "recorder", &format!("{key}: {e}"))?;
            }
        }
        Ok(())
    }

    fn scene(&mut self, step: u64, t: f64, payload: &[u8]) -> Result<(), RecordError> {
        let Ok(env) = protocol::decode_envelope::<protocol::Truth>(payload) else {
            return Ok(());
        };
        let tr = env.body;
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

    /// Record an event the recorder itself observed (a node joining or leaving, a payload it
    /// could not decode) on `/events`.
    pub fn note_event(
        &mut self,
        kind: EventKind,
        node: &str,
        detail: &str,
    ) -> Result<(), RecordError> {
        let ev = crate::mirror::Stamped {
            step: self.last_step,
            t: self.last_t,
            body: Event {
                kind,
                node: node.to_string(),
                detail: detail.to_string(),
            },
        };
        let json = serde_json::to_vec(&ev).unwrap_or_default();
        let id = self.mirror_channel(Kind::Event)?;
        let t = ns(self.last_t);
        self.write_channel(id, t, bus::wall_ns(), &json)?;
        self.live_log(Kind::Event.mirror_topic(), &json, t);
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
    fn sequence_gaps_and_repeats_are_counted() {
        let mut st = TopicStats::default();
        for seq in [0, 1, 2, 5, 5, 6, 3, 7] {
            st.see(seq);
        }
        assert_eq!((st.received, st.missing, st.duplicates), (8, 2, 2));
        // A subscriber that joins late counts the messages before it as missing.
        let mut late = TopicStats::default();
        late.see(4);
        assert_eq!(late.missing, 4);
    }
}

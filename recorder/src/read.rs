//! Reading a recorded run back (for `cosim report`): with the `mcap` crate, from the file,
//! tolerating a file whose recorder was killed (every complete chunk is read).

use crate::mirror::{mirror_topic, topic_of_suffix};
use crate::writer::{
    TopicStats, RAW_MESSAGE_ENCODING, RECOVERED_METADATA, RUN_METADATA, SCENARIO_ATTACHMENT,
    STATS_METADATA,
};
use protocol::{
    Checkpoint, Command, Data, Done, EndOfRun, Envelope, Estimate, Event, Guidance, Measurement,
    Node, Receipts, Topic, Truth,
};
use std::collections::BTreeMap;
use std::path::Path;

/// Everything a report needs from a log.
#[derive(Debug, Default)]
pub struct RecordedRun {
    /// The file ended with a summary and footer (the recorder finished it).
    pub finished: bool,
    /// Why reading stopped early, for an unfinished file.
    pub truncated_at: Option<String>,
    pub measurements: Vec<Envelope<Measurement>>,
    pub truths: Vec<Envelope<Truth>>,
    pub estimates: Vec<Envelope<Estimate>>,
    pub guidance: Vec<Envelope<Guidance>>,
    pub commands: Vec<Envelope<Command>>,
    /// The plant's checkpoints (`[runtime] checkpoint_every`).
    pub checkpoints: Vec<Envelope<Checkpoint>>,
    /// Each node's receipts (when it received the loop's messages), by receiving node, in
    /// file order.
    pub receipts: Vec<(Node, Envelope<Receipts>)>,
    pub end: Option<EndOfRun>,
    /// Events from the `/events` mirror (nodes' own events and the recorder's).
    pub events: Vec<Event>,
    /// The events the nodes published (raw channels), with their step and time, in file
    /// order: what the fault report reads (fault, degraded, recovered, …).
    pub node_events: Vec<Envelope<Event>>,
    /// Each node's `Done` tally, by node name.
    pub dones: BTreeMap<String, Done>,
    /// Messages per channel topic, as read.
    pub counts: BTreeMap<String, u64>,
    /// The recorder's per-key counts (metadata record), if the file was finished.
    pub stats: BTreeMap<String, TopicStats>,
    /// Per key, the sequence numbers recovered from the publisher's cache after they were
    /// missed live (`10-19,50`), if any.
    pub recovered: BTreeMap<String, String>,
    /// The run metadata record.
    pub run: BTreeMap<String, String>,
    /// The scenario attachment (TOML text).
    pub scenario_toml: Option<String>,
    /// Raw messages that did not decode.
    pub decode_errors: u64,
    /// Raw messages of another run (a foreign peer publishing on this run's keys), left out.
    pub foreign: u64,
    /// MCAP summary statistics per channel topic (finished files only).
    pub summary_counts: BTreeMap<String, u64>,
    /// The sequence numbers recorded per raw key and sender (what a restarted recorder
    /// starts from).
    pub seqs: BTreeMap<(String, u64), Vec<u64>>,
    /// The sender (`Envelope::sender`) of each node's `Done`: the process its tally is of.
    pub done_senders: BTreeMap<String, u64>,
    /// The files read: the first segment, then `<stem>.seg2.mcap`, … ([`segment_path`]).
    pub segments: Vec<std::path::PathBuf>,
    /// Later segments that hold nothing: a restarted recorder that could not write even the
    /// file's header (a disk still full) leaves an empty file. Skipped, not read.
    pub empty_segments: Vec<std::path::PathBuf>,
}

/// Segment `n` of a recording whose first file is `first`: `first` itself for n = 1, else
/// `<stem>.seg<n>.mcap` beside it (what a restarted recorder writes).
pub fn segment_path(first: &Path, n: u32) -> std::path::PathBuf {
    if n <= 1 {
        return first.to_path_buf();
    }
    let stem = first
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    first.with_file_name(format!("{stem}.seg{n}.mcap"))
}

/// The segments of the recording that starts with `first` that exist, in order.
pub fn segments(first: &Path) -> Vec<std::path::PathBuf> {
    (1..)
        .map(|n| segment_path(first, n))
        .take_while(|p| p.is_file())
        .collect()
}

/// A file of no bytes (a segment whose recorder failed before it wrote the header).
pub fn is_empty_file(path: &Path) -> bool {
    std::fs::metadata(path).is_ok_and(|m| m.len() == 0)
}

/// Where a restarted recorder writes: after the last segment that exists, or into it again
/// when it is empty (its recorder could not begin it), so that a run of failed restarts
/// leaves no trail of empty files. `None` when the recording has no first segment.
pub fn next_segment(first: &Path) -> Option<std::path::PathBuf> {
    let existing = segments(first);
    let n = existing.len() as u32;
    match existing.last() {
        None => None,
        Some(last) if n > 1 && is_empty_file(last) => Some(last.clone()),
        Some(_) => Some(segment_path(first, n + 1)),
    }
}

/// A log that cannot be read at all.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path} is not an MCAP file (bad magic): {reason}")]
    NotMcap { path: String, reason: String },
}

impl RecordedRun {
    /// Read a recording: `path` and the segments after it (a restarted recorder's
    /// `<stem>.seg2.mcap`, …) as one run.
    pub fn open(path: &Path) -> Result<RecordedRun, ReadError> {
        let mut run = Self::open_one(path)?;
        run.segments = vec![path.to_path_buf()];
        for n in 2.. {
            let next = segment_path(path, n);
            if !next.is_file() {
                break;
            }
            if is_empty_file(&next) {
                run.empty_segments.push(next);
                continue;
            }
            let later = Self::open_one(&next)?;
            run.append(later);
            run.segments.push(next);
        }
        Ok(run)
    }

    /// Append the next segment: its messages join this run's (a message in both counts
    /// once), its counts, metadata and end are the run's from there on (a later segment's
    /// stats cover the segments before it).
    fn append(&mut self, later: RecordedRun) {
        fn merge<T>(a: &mut Vec<Envelope<T>>, b: Vec<Envelope<T>>) {
            a.extend(b);
            a.sort_by_key(|e| (e.step, e.seq));
            a.dedup_by_key(|e| (e.step, e.seq));
        }
        merge(&mut self.measurements, later.measurements);
        merge(&mut self.truths, later.truths);
        merge(&mut self.estimates, later.estimates);
        merge(&mut self.guidance, later.guidance);
        merge(&mut self.commands, later.commands);
        merge(&mut self.checkpoints, later.checkpoints);
        self.receipts.extend(later.receipts);
        self.receipts
            .sort_by_key(|(n, e)| (e.step, *n, e.sender, e.seq));
        self.receipts.dedup_by_key(|(n, e)| (*n, e.sender, e.seq));
        self.node_events.extend(later.node_events);
        self.node_events.sort_by_key(|e| e.step);
        self.events.extend(later.events);
        self.end = later.end.or(self.end.take());
        self.dones.extend(later.dones);
        self.done_senders.extend(later.done_senders);
        for (k, n) in later.counts {
            *self.counts.entry(k).or_insert(0) += n;
        }
        for (k, v) in later.summary_counts {
            *self.summary_counts.entry(k).or_insert(0) += v;
        }
        if !later.stats.is_empty() {
            self.stats = later.stats;
        }
        for (k, v) in later.recovered {
            self.recovered
                .entry(k)
                .and_modify(|r| {
                    r.push(',');
                    r.push_str(&v);
                })
                .or_insert(v);
        }
        for (k, v) in later.seqs {
            let seqs = self.seqs.entry(k).or_default();
            seqs.extend(v);
            seqs.sort_unstable();
            seqs.dedup();
        }
        if !later.run.is_empty() {
            self.run = later.run;
        }
        self.scenario_toml = later.scenario_toml.or(self.scenario_toml.take());
        self.decode_errors += later.decode_errors;
        self.foreign += later.foreign;
        self.finished = later.finished;
        self.truncated_at = later.truncated_at;
    }

    /// Read one file.
    pub fn open_one(path: &Path) -> Result<RecordedRun, ReadError> {
        let bytes = std::fs::read(path).map_err(|source| ReadError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_bytes(&bytes).map_err(|reason| ReadError::NotMcap {
            path: path.display().to_string(),
            reason,
        })
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<RecordedRun, String> {
        if bytes.len() < 8 || &bytes[..8] != mcap::MAGIC {
            return Err("the file does not start with the MCAP magic".into());
        }
        let mut run = RecordedRun {
            finished: matches!(mcap::Summary::read(bytes), Ok(Some(_))),
            ..RecordedRun::default()
        };
        if let Ok(Some(summary)) = mcap::Summary::read(bytes) {
            if let Some(stats) = &summary.stats {
                for (id, n) in &stats.channel_message_counts {
                    if let Some(ch) = summary.channels.get(id) {
                        run.summary_counts.insert(ch.topic.clone(), *n);
                    }
                }
            }
        }
        // Records in file order: chunks are decompressed; a truncated tail ends the loop.
        let options = enumset::EnumSet::only(mcap::read::Options::IgnoreEndMagic);
        let reader = match mcap::read::LinearReader::new_with_options(bytes, options) {
            Ok(r) => r,
            Err(e) => return Err(e.to_string()),
        };
        let mut channels: BTreeMap<u16, (String, String)> = BTreeMap::new();
        for record in reader {
            let record = match record {
                Ok(r) => r,
                Err(e) => {
                    run.truncated_at = Some(e.to_string());
                    break;
                }
            };
            match record {
                mcap::records::Record::Chunk { header, data } => {
                    let chunk = match mcap::read::ChunkReader::new(header, &data) {
                        Ok(c) => c,
                        Err(e) => {
                            run.truncated_at = Some(e.to_string());
                            break;
                        }
                    };
                    for r in chunk {
                        match r {
                            Ok(r) => run.take(&mut channels, r),
                            Err(e) => {
                                run.truncated_at = Some(e.to_string());
                                break;
                            }
                        }
                    }
                }
                other => run.take(&mut channels, other),
            }
        }
        if !run.recovered.is_empty() {
            // Recovered messages were written after the fact (at their own log times, late in
            // the file): put each sequence back in the order of steps, as it was published.
            run.measurements.sort_by_key(|e| e.step);
            run.truths.sort_by_key(|e| e.step);
            run.estimates.sort_by_key(|e| e.step);
            run.guidance.sort_by_key(|e| e.step);
            run.commands.sort_by_key(|e| e.step);
            run.node_events.sort_by_key(|e| e.step);
        }
        Ok(run)
    }

    fn take(
        &mut self,
        channels: &mut BTreeMap<u16, (String, String)>,
        record: mcap::records::Record<'_>,
    ) {
        use mcap::records::Record;
        match record {
            Record::Channel(c) => {
                channels.insert(c.id, (c.topic.clone(), c.message_encoding.clone()));
            }
            Record::Message { header, data } => {
                if let Some((topic, encoding)) = channels.get(&header.channel_id) {
                    self.take_message(topic, encoding, &data);
                }
            }
            Record::Metadata(m) if m.name == STATS_METADATA => {
                for (k, v) in m.metadata {
                    if let Ok(st) = serde_json::from_str(&v) {
                        self.stats.insert(k, st);
                    }
                }
            }
            Record::Metadata(m) if m.name == RUN_METADATA => self.run = m.metadata,
            Record::Metadata(m) if m.name == RECOVERED_METADATA => self.recovered = m.metadata,
            Record::Attachment { header, data, .. } if header.name == SCENARIO_ATTACHMENT => {
                self.scenario_toml = Some(String::from_utf8_lossy(&data).into_owned());
            }
            _ => {}
        }
    }

    /// A message on `topic`: counted, and kept decoded if it is one of the run's.
    fn take_message(&mut self, topic: &str, encoding: &str, data: &[u8]) {
        *self.counts.entry(topic.to_string()).or_insert(0) += 1;
        if topic == mirror_topic(Topic::Event) {
            if let Ok(v) = serde_json::from_slice::<serde_json::Value>(data) {
                if let Ok(e) = serde_json::from_value::<Event>(v) {
                    self.events.push(e);
                }
            }
            return;
        }
        if encoding != RAW_MESSAGE_ENCODING {
            return;
        }
        let suffix = topic.splitn(3, '/').nth(2).unwrap_or("");
        let Some(kind) = topic_of_suffix(suffix) else {
            return;
        };
        let d = match Data::decode(kind, data) {
            Ok(d) => d,
            Err(_) => {
                self.decode_errors += 1;
                return;
            }
        };
        // A foreign peer's envelope on this run's keys is not part of the run.
        if let Some(own) = self.run.get("run_id") {
            if d.header().0 != own {
                self.foreign += 1;
                return;
            }
        }
        let key = (topic.to_string(), d.sender());
        self.seqs.entry(key).or_default().push(d.header().1);
        self.keep(d, suffix);
    }

    /// A decoded message of the run, into its sequence.
    fn keep(&mut self, d: Data, suffix: &str) {
        match d {
            Data::Measurement(e) => self.measurements.push(e),
            Data::Truth(e) => self.truths.push(e),
            Data::Estimate(e) => self.estimates.push(e),
            Data::Guidance(e) => self.guidance.push(e),
            Data::Command(e) => self.commands.push(e),
            Data::End(e) => self.end = Some(e.body),
            Data::Event(e) => self.node_events.push(e),
            Data::Done(e) => {
                let node = suffix.rsplit('/').next().unwrap_or("").to_string();
                self.done_senders.insert(node.clone(), e.sender);
                self.dones.insert(node, e.body);
            }
            Data::Checkpoint(e) => self.checkpoints.push(e),
            Data::Receipts(e) => {
                if let Some((_, node)) = Topic::parse_suffix(suffix) {
                    self.receipts.push((node, e));
                }
            }
            Data::Stop(_) => {}
        }
    }
}

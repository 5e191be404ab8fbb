//! The recorder: every message of a run into one MCAP file, readable by Foxglove.
//!
//! Owns: the MCAP layout ([`writer`]: raw postcard channels, JSON mirrors with generated
//! schemas, metadata, attachment, loss counts), the JSON mirrors ([`mirror`]), the 3D scene in
//! Foxglove's well-known schemas ([`scene`]), the per-link one-way times from the nodes'
//! receipts ([`latency`]: `/latency/<from>-<to>`), the NED → ENU conversion ([`frames`], the only
//! place it happens) and reading logs back ([`read`]). A live view plugs in as a
//! [`LiveSink`] (the recorder node's Foxglove WebSocket server).
//! Must not: re-encode the raw channels (they hold the bytes as they crossed the network),
//! depend on a node library or the runtime (zenoh, tokio, clap; the live server, which needs
//! tokio, lives in the node package `recorder/node`).

pub mod frames;
pub mod latency;
pub mod mirror;
pub mod read;
pub mod scene;
pub mod writer;

pub use read::{is_empty_file, next_segment, segment_path, segments, RecordedRun};
pub use writer::{
    Gap, LiveSink, McapRecorder, RecordError, RunInfo, TopicStats, FAULTS_TOPIC, RECOVERED_METADATA,
};

/// The desired path of a scenario sampled every 5 m in NED, for the scene: the whole path
/// when it has an end, else from 200 m behind s(0) to 1.2 × the distance the run can cover.
pub fn path_polyline(s: &scenario::Scenario) -> Result<Vec<[f64; 2]>, vessel::PathError> {
    let path = vessel::Path::new(&s.path)?;
    let s_span = s.u_rd.max(1.0) * s.duration * 1.2;
    Ok(match path.length() {
        Some(len) => path.polyline(-200.0, len + 500.0, 5.0),
        None => path.polyline(s.s0 - 200.0, s.s0 + s_span.min(20_000.0), 5.0),
    })
}

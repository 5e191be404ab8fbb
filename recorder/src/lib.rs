//! The recorder: every message of a run into one MCAP file, readable by Foxglove.
//!
//! Owns: the MCAP layout ([`writer`]: raw postcard channels, JSON mirrors with generated
//! schemas, metadata, attachment, loss counts), the JSON mirrors ([`mirror`]), the 3D scene in
//! Foxglove's well-known schemas ([`scene`]), the NED → ENU conversion ([`frames`], the only
//! place it happens), the live WebSocket view ([`live`]) and reading logs back ([`read`]).
//! Must not: re-encode the raw channels (they hold the bytes as they crossed the network).

pub mod frames;
pub mod live;
pub mod mirror;
pub mod read;
pub mod scene;
pub mod writer;

pub use read::RecordedRun;
pub use writer::{McapRecorder, RecordError, RunInfo, TopicStats};

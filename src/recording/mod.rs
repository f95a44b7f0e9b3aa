//! Recordings in MCAP, the container ROS 2 and Foxglove use, with the
//! standard Foxglove protobuf schemas so a file opens in Foxglove as is.
//!
//! Layout, per sensor `ID`:
//! - `/ID/depth` — `foxglove.RawImage`, encoding `16UC1`, the sensor's raw
//!   depth units (lossless; a cloud replays bit for bit by unprojection);
//! - `/ID/calibration` — `foxglove.CameraCalibration` (pinhole K, P), written
//!   before the first image and whenever the chunk is flushed;
//! - `/ID/points` — `foxglove.PointCloud` (x, y, z float32) for frames that
//!   have no depth image;
//! - `/ID/truth` — ground truth, JSON (schema `scantag.GroundTruth`);
//! - metadata record `scantag.sensor` per sensor: id, depth scale,
//!   intrinsics, and the 4×4 extrinsic (world ← sensor) as JSON;
//! - `/tags` — tags, JSON (written by the pipeline, issue #7).
//!
//! Log time is the frame's device capture time in ns; the message sequence
//! is the device sequence number. Chunks are flushed every
//! [`FLUSH_EVERY`] frames, so a recorder killed mid-way leaves a file that
//! [`reader`] replays up to its last complete chunk, saying where it stopped.

pub mod messages;
pub mod reader;
pub mod scan;
pub mod writer;

pub use reader::{inspect, RecordingInfo, ReplaySource};
pub use writer::RecordingWriter;

/// Frames between chunk flushes (the most a killed recorder loses).
pub const FLUSH_EVERY: u64 = 10;

/// Per-sensor description stored as MCAP metadata (`scantag.sensor`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorMeta {
    /// Sensor id.
    pub id: String,
    /// World ← sensor transform, row-major 4×4 (identity for a lone sensor).
    pub extrinsic: [f64; 16],
    /// Pinhole intrinsics, when the sensor gives depth images.
    pub intrinsics: Option<crate::sensor::depth::Intrinsics>,
}

/// The identity extrinsic.
pub const IDENTITY: [f64; 16] = [
    1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
];

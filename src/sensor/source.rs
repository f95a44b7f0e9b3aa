//! The source abstraction every sensor implements, and the frame envelope
//! that travels from source to sink.

use serde::Serialize;

use std::sync::Arc;

use super::depth::Intrinsics;
use super::protocol::DepthImage;
use crate::cloud::PointCloud;
use crate::Result;

/// One captured frame: the cloud in the sensor's camera frame plus where
/// and when it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorFrame {
    /// Sensor id (from the pipeline file or the source URL).
    pub sensor: String,
    /// Device sequence number (monotonic per sensor session).
    pub seq: u64,
    /// Capture time on the device clock, ns.
    pub stamp_ns: u64,
    /// Image size the cloud came from (0×0 for clouds without an image).
    pub width: u16,
    /// Image height.
    pub height: u16,
    /// Points, camera frame (x right, y down, z forward), metres.
    pub cloud: PointCloud,
    /// Ground truth JSON, when the device knows it (simulators).
    pub ground_truth: Option<String>,
    /// The depth image the cloud was unprojected from, when there was one
    /// (recordings store it: smaller than the cloud, and lossless).
    pub depth: Option<Arc<DepthImage>>,
    /// Intrinsics of `depth`.
    pub intrinsics: Option<Intrinsics>,
    /// A fused booth frame's members, each with its own sequence number and
    /// device capture stamp (kept when the booth matched on arrival times and
    /// stamped the fused frame on its own clock); empty for one sensor's frame.
    pub members: Vec<MemberStamp>,
    /// A fused booth frame's members' depth images as they arrived, each
    /// with its intrinsics and world ← camera extrinsic (shared, not copied:
    /// for sinks that show each sensor, such as the live view); empty for
    /// one sensor's frame and for members that delivered no image.
    pub member_depth: Vec<MemberDepth>,
}

/// One booth member's depth image inside a fused frame.
#[derive(Debug, Clone, PartialEq)]
pub struct MemberDepth {
    /// The member sensor's id.
    pub sensor: String,
    /// Its sequence number.
    pub seq: u64,
    /// Its capture time on its own device clock, ns.
    pub stamp_ns: u64,
    /// World ← camera, row-major.
    pub world_from_camera: [f64; 16],
    /// The image.
    pub depth: Arc<DepthImage>,
    /// Its intrinsics.
    pub intrinsics: Intrinsics,
}

/// Which frame of which sensor went into a fused frame, and when it was
/// captured on that sensor's clock.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct MemberStamp {
    /// The member sensor's id.
    pub sensor: String,
    /// Its sequence number.
    pub seq: u64,
    /// Its capture time on its own device clock, ns.
    pub stamp_ns: u64,
}

impl SensorFrame {
    /// The frame's ground truth parsed (`Null` when there is none or it is
    /// not JSON).
    pub fn truth(&self) -> serde_json::Value {
        self.ground_truth
            .as_deref()
            .and_then(|t| serde_json::from_str(t).ok())
            .unwrap_or_default()
    }

    /// The ground truth's `label` (the simulated person), if it has one.
    pub fn truth_label(&self) -> Option<String> {
        Self::label_in(&self.truth())
    }

    /// The `label` of ground truth already parsed with [`SensorFrame::truth`].
    pub fn label_in(truth: &serde_json::Value) -> Option<String> {
        truth
            .get("label")
            .and_then(|l| l.as_str())
            .map(str::to_string)
    }
}

/// Counters every source keeps.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct SourceStats {
    /// Frames delivered.
    pub frames: u64,
    /// Frames rejected (CRC, framing, length, payload, oversize).
    pub bad_frames: u64,
    /// Frames of unknown type skipped.
    pub unknown_frames: u64,
    /// Gaps in the device sequence numbers (frames lost on the way).
    pub missing_frames: u64,
    /// Reconnections after a disconnect.
    pub reconnects: u64,
    /// Read timeouts while streaming (stalls).
    pub stalls: u64,
}

/// A stream of frames.
pub trait Source: Send {
    /// The next frame; `Ok(None)` at the end of the stream.
    ///
    /// # Errors
    /// When the source is gone for good (reconnect budget spent, file unreadable).
    fn next_frame(&mut self) -> Result<Option<SensorFrame>>;
    /// Counters so far.
    fn stats(&self) -> SourceStats;
    /// Sensor id.
    fn id(&self) -> &str;
    /// World ← sensor, when the source itself knows it (a recording of one
    /// sensor declares the extrinsic it was recorded with). A pipeline
    /// file's `extrinsic` overrides it.
    fn extrinsic(&self) -> Option<[f64; 16]> {
        None
    }
}

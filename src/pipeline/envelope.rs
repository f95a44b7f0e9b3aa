//! What travels between the stages: an [`Envelope`] — the frame's
//! [`Header`] (sensor, sequence, capture stamp, when it left the source,
//! latencies so far) and a payload whose type says what has been done to
//! it:
//!
//! ```text
//! Capture  ── preprocess ─▶ Prepared ── encode ─▶ Encoded ── retrieve ─▶ Tagged ─▶ sinks
//! (frame, world ← camera)   (+ model-ready cloud,  (+ codes)              (+ the Tag)
//!                            its similarity)
//! ```
//!
//! Each payload keeps the [`Capture`] it came from, because sinks that store
//! frames (MCAP) write what the sensor saw beside the tag.

use std::time::Instant;

use super::tag::{Tag, Timing};
use crate::model::Codes;
use crate::preprocess::Similarity;
use crate::sensor::SensorFrame;

/// What every stage passes on unchanged (but for the timings it adds).
#[derive(Debug, Clone)]
pub struct Header {
    /// Sensor (or booth) id.
    pub sensor: String,
    /// The source's sequence number.
    pub seq: u64,
    /// Capture time on the source's clock, ns (a booth's: its fusion clock).
    pub stamp_ns: u64,
    /// When the frame left the source, on the host's monotonic clock.
    pub left_source: Instant,
    /// Latencies so far (each stage's is filled in by the runner).
    pub timing: Timing,
}

/// A header and a payload.
#[derive(Debug)]
pub struct Envelope<P> {
    /// Sensor, sequence, stamps, timings.
    pub header: Header,
    /// What the last stage made.
    pub payload: P,
}

impl Envelope<Capture> {
    /// A frame as it leaves the source, stamped now.
    pub fn capture(frame: SensorFrame, world_from_camera: Option<[f64; 16]>) -> Self {
        Envelope {
            header: Header {
                sensor: frame.sensor.clone(),
                seq: frame.seq,
                stamp_ns: frame.stamp_ns,
                left_source: Instant::now(),
                timing: Timing::default(),
            },
            payload: Capture {
                points_in: frame.cloud.len(),
                frame,
                world_from_camera,
            },
        }
    }
}

/// A frame as the source delivered it: its cloud in the world frame (the
/// source step applied the extrinsic), its depth image and intrinsics in
/// the camera's.
#[derive(Debug)]
pub struct Capture {
    /// The frame. Its cloud is replaced by the cleaned one in [`Prepared`].
    pub frame: SensorFrame,
    /// World ← camera of the depth image: the lone sensor's extrinsic, if
    /// one was applied; `None` for fused booth frames (no image).
    pub world_from_camera: Option<[f64; 16]>,
    /// Points as captured.
    pub points_in: usize,
}

/// A frame after all its geometry: `capture.frame.cloud` is the cleaned
/// world-frame cloud (crop, voxel grid, outliers), `points` what the model
/// takes (its point count, its normalisation).
#[derive(Debug)]
pub struct Prepared {
    /// The capture, its cloud cleaned.
    pub capture: Capture,
    /// The model's input: resampled and normalised.
    pub points: Vec<[f32; 3]>,
    /// Further inputs from other random subsets of the same cloud, each
    /// normalised on its own (`[model] subsets` − 1 of them; usually none):
    /// the encoder averages their codes with `points`'.
    pub more_points: Vec<Vec<[f32; 3]>>,
    /// World → model frame, as normalisation applied it (to `points`).
    pub similarity: Similarity,
}

/// A frame and its codes.
#[derive(Debug)]
pub struct Encoded {
    /// The capture, its cloud cleaned.
    pub capture: Capture,
    /// World → model frame.
    pub similarity: Similarity,
    /// The encoder's output.
    pub codes: Codes,
}

/// A frame and its finished tag (timing but for the total).
#[derive(Debug)]
pub struct Tagged {
    /// The capture, its cloud cleaned.
    pub capture: Capture,
    /// What the pipeline says about it.
    pub tag: Tag,
}

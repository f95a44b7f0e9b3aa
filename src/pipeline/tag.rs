//! The tag: what the pipeline says about one frame, as every sink writes it.

use std::collections::BTreeMap;

use serde::Serialize;

use super::stats::StageId;
use crate::gallery::Match;
use crate::model::Codes;
use crate::preprocess::Similarity;
use crate::sensor::MemberStamp;

/// Per-stage latencies of one frame, ms.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Timing {
    /// Preprocessing.
    pub preprocess_ms: f64,
    /// Encoding.
    pub encode_ms: f64,
    /// Gallery lookups.
    pub retrieve_ms: f64,
    /// From leaving the source to reaching the sinks (queueing included).
    pub total_ms: f64,
}

impl Timing {
    /// Sets one stage's latency (the sinks' is part of no tag).
    pub fn record(&mut self, stage: StageId, ms: f64) {
        match stage {
            StageId::Preprocess => self.preprocess_ms = ms,
            StageId::Encode => self.encode_ms = ms,
            StageId::Retrieve => self.retrieve_ms = ms,
            StageId::Sink => {}
        }
    }
}

/// One tag: what the pipeline says about one frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Tag {
    /// Sensor (or booth) id.
    pub sensor: String,
    /// Sequence number.
    pub seq: u64,
    /// Capture time, ns.
    pub stamp_ns: u64,
    /// Points received.
    pub points_in: usize,
    /// Points after preprocessing (before the model's resampling).
    pub points_out: usize,
    /// World → model frame, `p' = (p − center) · scale`, as the model's
    /// normalisation applied it: maps decoded shapes back into the world
    /// (`None` in tags made outside a pipeline).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub similarity: Option<Similarity>,
    /// z_R mean.
    pub z_r: Vec<f32>,
    /// Pose code (z_E mean).
    pub z_e: Vec<f32>,
    /// Shape code (z_I mean).
    pub z_i: Vec<f32>,
    /// A booth frame's members: each sensor's sequence number and capture
    /// stamp on its own clock (`stamp_ns` is the booth's).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub members: Vec<MemberStamp>,
    /// Top-k gallery matches per space.
    pub matches: BTreeMap<String, Vec<Match>>,
    /// Ground-truth label, when the source knows it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub truth_label: Option<String>,
    /// Latencies (left out with `no_timing`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub timing: Option<Timing>,
    /// The full codes (for sinks that store entries; not serialised).
    #[serde(skip)]
    pub codes: Option<Codes>,
}

impl Tag {
    /// The tag as one JSON line, with or without its timing.
    pub fn to_json(&self, with_timing: bool) -> String {
        let r = if with_timing || self.timing.is_none() {
            serde_json::to_string(self)
        } else {
            serde_json::to_string(&Tag {
                timing: None,
                ..self.clone()
            })
        };
        // A Tag holds only strings, numbers and maps of them: serialisation cannot fail.
        r.unwrap_or_default()
    }
}

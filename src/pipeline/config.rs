//! Pipeline files (TOML): sources, fusion, preprocessing, model, gallery,
//! sinks, queue and failure policy. This file holds the validated types;
//! `config_file.rs` the file as written (serde structs with spans),
//! `config_check.rs` the step between them ([`PipelineConfig::parse`],
//! [`PipelineConfig::load`]): unknown keys and bad values are errors that
//! name the line.

use std::path::PathBuf;

use serde::Deserialize;

use crate::gallery::Space;
use crate::preprocess::{Aabb, OutlierParams};
use crate::sensor::SourceSpec;

/// Queue policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Live sensors: a stage that falls behind loses its oldest frame (counted).
    Live,
    /// Recordings: lossless, with backpressure.
    Replay,
}

/// Deepest channel queue accepted (frames; each may hold a full cloud).
pub const MAX_QUEUE: usize = 1024;
/// Most outlier neighbours accepted.
pub const MAX_NEIGHBORS: usize = 1000;
/// Largest voxel edge accepted, metres.
pub const MAX_VOXEL_M: f64 = 10.0;

/// A world ← sensor extrinsic must be a rigid motion: finite, last row
/// `0 0 0 1`, rotation part orthonormal with determinant +1 (to 1e-3).
/// A NaN, zero or scaled matrix would fail every frame (#14).
///
/// # Errors
/// Says which property fails.
pub fn check_extrinsic(m: &[f64; 16]) -> std::result::Result<(), String> {
    if m.iter().any(|v| !v.is_finite()) {
        return Err("holds a non-finite value".into());
    }
    if m[12..] != [0.0, 0.0, 0.0, 1.0] {
        return Err(format!("last row must be 0 0 0 1, got {:?}", &m[12..]));
    }
    let r = nalgebra::Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]);
    let err = (r.transpose() * r - nalgebra::Matrix3::identity())
        .abs()
        .max();
    if err > 1e-3 || (r.determinant() - 1.0).abs() > 1e-3 {
        return Err(format!(
            "rotation part is not a rotation (‖RᵀR − I‖max = {err:.3e}, det = {:.4})",
            r.determinant()
        ));
    }
    Ok(())
}

/// One source of the file.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceConfig {
    /// What `url` names: `serial://...`, `depthai://...`, or a recording
    /// (relative paths are relative to the pipeline file).
    pub spec: SourceSpec,
    /// World ← sensor extrinsic, row-major (default identity).
    pub extrinsic: Option<[f64; 16]>,
}

/// A sink.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "lowercase")]
pub enum SinkConfig {
    /// JSON lines, one tag per line; `path = "-"` is stdout.
    Jsonl {
        /// File or `-`.
        path: PathBuf,
        /// Leave out the per-stage latencies (for byte-identical replays).
        #[serde(default)]
        no_timing: bool,
    },
    /// An MCAP file with the frames and their tags (`/tags`).
    Mcap {
        /// Output file.
        path: PathBuf,
    },
    /// A running `scantag serve`: every tag becomes a gallery entry
    /// (`POST /v1/entries` with its codes; id `<sensor>-<seq>`, label the
    /// frame's ground-truth label or the sensor).
    Daemon {
        /// Base URL, e.g. `http://127.0.0.1:7878`.
        url: String,
        /// Environment variable holding the bearer token for writes.
        #[serde(default)]
        token_env: Option<String>,
        /// Per-request timeout, ms.
        #[serde(default = "default_http_timeout")]
        timeout_ms: u64,
    },
}

fn default_http_timeout() -> u64 {
    2000
}

/// What happens when a source or a sink fails (per-frame failures of the
/// processing stages are always counted and the frame skipped).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FailurePolicy {
    /// Stop the pipeline (flushing what there is) and report the failure.
    Stop,
    /// Reopen the failed source or sink after `backoff_ms`, at most
    /// `max_restarts` times each; then stop as above.
    Restart {
        /// Restarts allowed per source/sink.
        max_restarts: u32,
        /// Wait before each restart, ms.
        backoff_ms: u64,
    },
}

/// Where retrieval looks.
#[derive(Debug, Clone, PartialEq)]
pub enum GallerySource {
    /// A gallery file loaded into the pipeline.
    File(PathBuf),
    /// A `scantag serve` daemon queried over HTTP.
    Daemon {
        /// Base URL.
        url: String,
        /// Per-request timeout, ms.
        timeout_ms: u64,
    },
}

/// Gallery lookups.
#[derive(Debug, Clone, PartialEq)]
pub struct GalleryConfig {
    /// Gallery file or daemon.
    pub source: GallerySource,
    /// Spaces to query.
    pub spaces: Vec<Space>,
    /// Neighbours per space.
    pub k: usize,
}

/// A validated pipeline.
#[derive(Debug, Clone, PartialEq)]
pub struct PipelineConfig {
    /// Queue policy.
    pub mode: Mode,
    /// Channel capacity.
    pub queue: usize,
    /// Stop after this many tags.
    pub max_frames: Option<u64>,
    /// Failing sources and sinks.
    pub on_failure: FailurePolicy,
    /// How long the end of a run waits for the sinks, ms.
    pub sink_flush_timeout_ms: u64,
    /// Sources (more than one: fused into a booth).
    pub sources: Vec<SourceConfig>,
    /// Fusion tolerance, ns.
    pub fusion_tolerance_ns: u64,
    /// Fusion on arrival times (else device stamps).
    pub fusion_arrival: bool,
    /// Voxel edge, m.
    pub voxel: Option<f64>,
    /// Outlier removal.
    pub outliers: Option<OutlierParams>,
    /// Crop box.
    pub crop: Option<Aabb>,
    /// Model folder.
    pub model: PathBuf,
    /// Encoder delay (tests, benchmarks).
    pub encoder_delay_ms: u64,
    /// Random subsets of every frame encoded, their codes averaged
    /// (`[model] subsets`, 1–64; default 1).
    pub encoder_subsets: usize,
    /// Gallery lookups.
    pub gallery: Option<GalleryConfig>,
    /// Sinks (default: JSON lines on stdout).
    pub sinks: Vec<SinkConfig>,
}

/// Most random subsets a frame may be encoded from (`[model] subsets`,
/// `eval live --subsets`): each is one more cloud through the encoder.
pub const MAX_SUBSETS: usize = 64;

impl PipelineConfig {
    /// The `[preprocess]` steps as the pipeline runs them.
    pub fn preprocess_steps(&self) -> crate::preprocess::Steps {
        crate::preprocess::Steps {
            crop: self.crop,
            voxel: self.voxel,
            outliers: self.outliers,
            ..Default::default()
        }
    }
}

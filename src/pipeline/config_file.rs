//! The pipeline file as written: the serde structs TOML is read into,
//! spans kept where a bad value must name its line. [`super::config_check`]
//! turns them into a validated [`super::PipelineConfig`].

use std::path::PathBuf;

use serde::Deserialize;
use toml::Spanned;

use super::config::Mode;
use super::config::SinkConfig;
use crate::gallery::Space;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawPipeline {
    /// Queue policy (default: replay for recordings, live otherwise).
    pub(super) mode: Option<Mode>,
    /// Capacity of every inter-stage channel (default 4).
    #[serde(default = "default_queue")]
    pub(super) queue: Spanned<usize>,
    /// Stop after this many tags (default: run to the end).
    pub(super) max_frames: Option<u64>,
    /// What a failing source or sink does: `stop` (default) or `restart`.
    pub(super) on_failure: Option<OnFailure>,
    /// Restarts allowed per source/sink with `on_failure = "restart"` (default 5).
    pub(super) max_restarts: Option<u32>,
    /// Wait before a restart, ms (default 500).
    pub(super) restart_backoff_ms: Option<u64>,
    /// How long the end of a run waits for the sinks to flush, ms (default 5000).
    pub(super) sink_flush_timeout_ms: Option<u64>,
}

/// `pipeline.on_failure` as written (the restart settings are separate keys).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub(super) enum OnFailure {
    Stop,
    Restart,
}

/// `fusion.time_base`: which clock booth frames are matched on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub(super) enum TimeBaseName {
    Arrival,
    Device,
}

pub(super) fn default_queue() -> Spanned<usize> {
    Spanned::new(0..0, 4)
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawSource {
    pub(super) url: Spanned<String>,
    #[serde(default)]
    pub(super) extrinsic: Option<Spanned<[f64; 16]>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawFusion {
    #[serde(default = "default_tolerance")]
    pub(super) tolerance_ms: Spanned<f64>,
    #[serde(default)]
    pub(super) time_base: Option<TimeBaseName>,
}

pub(super) fn default_tolerance() -> Spanned<f64> {
    Spanned::new(0..0, 40.0)
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawPreprocess {
    pub(super) voxel: Option<Spanned<f64>>,
    pub(super) outliers: Option<Spanned<RawOutliers>>,
    pub(super) crop: Option<Spanned<RawCrop>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawOutliers {
    pub(super) neighbors: usize,
    pub(super) std_ratio: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawCrop {
    pub(super) min: [f32; 3],
    pub(super) max: [f32; 3],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawModel {
    pub(super) path: PathBuf,
    /// A model whose z_E the tags take (the pose model).
    #[serde(default)]
    pub(super) pose_path: Option<PathBuf>,
    /// Test and benchmark knob: sleep this long per frame in the encoder.
    #[serde(default)]
    pub(super) delay_ms: u64,
    /// Random subsets of each frame encoded and averaged (default 1).
    #[serde(default)]
    pub(super) subsets: Option<Spanned<usize>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawGallery {
    /// A gallery file, queried in process…
    pub(super) path: Option<PathBuf>,
    /// …or a running `scantag serve`, queried over HTTP.
    pub(super) url: Option<Spanned<String>>,
    #[serde(default = "default_spaces")]
    pub(super) spaces: Vec<Space>,
    #[serde(default = "default_k")]
    pub(super) k: Spanned<usize>,
    /// Per-request timeout against a daemon, ms (default 2000).
    pub(super) timeout_ms: Option<u64>,
}

pub(super) fn default_spaces() -> Vec<Space> {
    vec![Space::Person, Space::Shape, Space::Pose]
}

pub(super) fn default_k() -> Spanned<usize> {
    Spanned::new(0..0, 3)
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawFile {
    pub(super) pipeline: Option<RawPipeline>,
    #[serde(default)]
    pub(super) source: Vec<RawSource>,
    pub(super) fusion: Option<RawFusion>,
    #[serde(default)]
    pub(super) preprocess: RawPreprocess,
    pub(super) model: RawModel,
    pub(super) gallery: Option<RawGallery>,
    #[serde(default)]
    pub(super) sink: Vec<SinkConfig>,
}

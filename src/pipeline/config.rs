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
    /// A NATS JetStream stream (#17, `docs/fleet.md`): every tag published
    /// to `subject`, kept until the server acknowledged it.
    Nats(NatsSinkConfig),
    /// A live view (#17, `docs/live-view.md`): the Foxglove WebSocket
    /// protocol, for the Foxglove app or any client of that protocol.
    Foxglove(FoxgloveSinkConfig),
}

/// `[[sink]] kind = "foxglove"`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FoxgloveSinkConfig {
    /// `HOST:PORT` to listen on; loopback unless a wider address is
    /// written here (port 0: any free one, logged at `info` at start).
    #[serde(default = "default_foxglove_listen")]
    pub listen: String,
    /// Messages queued per viewer; a viewer that falls behind loses its
    /// oldest (the pipeline never waits for one).
    #[serde(default = "default_foxglove_backlog")]
    pub backlog: usize,
    /// Send each sensor's depth image and calibration (the largest
    /// messages: 2 bytes a pixel).
    #[serde(default = "default_true")]
    pub depth: bool,
    /// Before the first frame, wait up to this long for a viewer to
    /// subscribe to every channel (0: do not wait), ms. For replays
    /// watched from their first frame.
    #[serde(default)]
    pub wait_for_viewer_ms: u64,
    /// After the last frame, keep serving this long so that viewers
    /// receive what their queues still hold, ms.
    #[serde(default = "default_foxglove_linger")]
    pub linger_ms: u64,
}

/// Most messages a `foxglove` sink may queue per viewer.
pub const MAX_FOXGLOVE_BACKLOG: usize = 100_000;

fn default_foxglove_listen() -> String {
    "127.0.0.1:8765".into()
}
fn default_foxglove_linger() -> u64 {
    250
}
fn default_foxglove_backlog() -> usize {
    1024
}
fn default_true() -> bool {
    true
}

/// `[[sink]] kind = "nats"`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NatsSinkConfig {
    /// Server(s): `nats://HOST:PORT`, several comma-separated for a cluster.
    pub url: String,
    /// The JetStream stream; created (file storage) when absent, with
    /// `subject`'s placeholders as wildcards for its subjects.
    #[serde(default = "default_nats_stream")]
    pub stream: String,
    /// Subject of each tag: `{site}` and `{sensor}` are filled in (a
    /// sensor id's characters that NATS subjects forbid become `_`).
    #[serde(default = "default_nats_subject")]
    pub subject: String,
    /// This booth's site name (a subject token).
    #[serde(default = "default_nats_site")]
    pub site: String,
    /// Tags held while the server is unreachable or slow (1–1,000,000).
    /// Full: live pipelines drop the oldest (counted), replays wait.
    #[serde(default = "default_nats_buffer")]
    pub buffer: usize,
    /// How long one publish waits for the server's acknowledgement, ms.
    #[serde(default = "default_nats_ack_timeout")]
    pub ack_timeout_ms: u64,
    /// Replay only: how long a write waits for room in a full buffer
    /// before it fails (the pipeline's failure policy then applies), ms.
    #[serde(default = "default_nats_block_timeout")]
    pub block_timeout_ms: u64,
    /// At the end of a run, how long the buffer may take to drain, ms.
    #[serde(default = "default_nats_flush_timeout")]
    pub flush_timeout_ms: u64,
    /// Replicas of a stream this sink creates (1 on a single server; 3 on
    /// a three-node cluster).
    #[serde(default = "default_nats_replicas")]
    pub replicas: usize,
    /// Drop the oldest tag when the buffer is full (live pipelines) rather
    /// than wait (replays): set from the pipeline's mode, not the file.
    #[serde(skip)]
    pub drop_oldest: bool,
}

/// Most tags a `nats` sink may buffer.
pub const MAX_NATS_BUFFER: usize = 1_000_000;

fn default_nats_stream() -> String {
    "SCANTAG_TAGS".into()
}
fn default_nats_subject() -> String {
    "scantag.tags.{site}.{sensor}".into()
}
fn default_nats_site() -> String {
    "default".into()
}
fn default_nats_buffer() -> usize {
    1024
}
fn default_nats_ack_timeout() -> u64 {
    2000
}
fn default_nats_block_timeout() -> u64 {
    30_000
}
fn default_nats_flush_timeout() -> u64 {
    5000
}
fn default_nats_replicas() -> usize {
    1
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
    /// The replicated gallery `name` on NATS (#17): any replica answers
    /// (`url = "nats://HOST:PORT[,HOST:PORT…]/NAME"`, docs/fleet.md).
    Fleet {
        /// `nats://HOST:PORT` of each server.
        servers: Vec<String>,
        /// The gallery's name.
        name: String,
        /// Per-query timeout, ms.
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
    /// A second model folder whose z_E replaces the model's in every tag
    /// (`[model] pose_path`; [`crate::model::TagEncoder`]).
    pub pose_model: Option<PathBuf>,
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

//! Pipelines as data: a TOML file names sources, preprocessing, model,
//! gallery, sinks and policies ([`config`]); [`run`] executes it as actors
//! on threads joined by bounded channels ([`stages`]), writing a [`Tag`]
//! per frame to its [`sinks`] and counting everything ([`stats`]).
//!
//! ```text
//! [[source]]s ─ sources.rs: open each SourceSpec, apply its extrinsic once
//!     │         (the file's, else the recording's); several → booth fusion
//!     ▼         (sensor::fusion)
//! preprocess ─ stages.rs: crop, voxel grid, outliers (world frame)
//!     ▼
//! encode     ─ stages.rs: the model's resample + normalise, tract encoder
//!     ▼
//! retrieve   ─ stages.rs + retrieve.rs: top-k per space, gallery file or
//!     ▼        daemon (daemon_client.rs)
//! sinks      ─ run.rs (sink actor, failure policy) + sinks.rs (jsonl, mcap,
//!              daemon): one tag.rs Tag per frame
//! ```
//!
//! `run.rs` wires the threads, the queue policy (`hand_on`: drop-oldest
//! live, lossless replay) and the supervisor, which hands the status line to
//! the caller's [`StatusFn`]; `stats.rs` owns the counters and the summary.

pub mod config;
pub mod daemon_client;
pub mod retrieve;
mod run;
pub mod sinks;
mod sources;
pub mod stages;
pub mod stats;
pub mod tag;

pub use config::{FailurePolicy, GalleryConfig, GallerySource, Mode, PipelineConfig, SinkConfig};
pub use run::{run, run_with_sinks, StatusFn};
pub use sources::open_source;
pub use stats::{RunSummary, StageSummary};
pub use tag::{Tag, Timing};

//! Pipelines as data: a TOML file names sources, preprocessing, model,
//! gallery, sinks and policies ([`config`]); [`run`] executes it as stages
//! on threads joined by bounded channels, each stage a [`Stage`] driven by
//! the one runner [`stage::run_stage`], passing an [`Envelope`] whose
//! payload type says what has been done ([`envelope`]), writing a [`Tag`]
//! per frame to its [`sinks`] and counting everything ([`stats`]).
//!
//! ```text
//! [[source]]s ─ sources.rs: open each SourceSpec, apply its extrinsic once
//!     │         (the file's, else the recording's); several → booth fusion
//!     │         (sensor::fusion); source_actor.rs reads, restarts
//!     ▼ Envelope<Capture>
//! preprocess ─ prepare.rs: crop, voxel grid, outliers (world frame), then
//!     │        the model's resampling and normalisation (its similarity kept)
//!     ▼ Envelope<Prepared>
//! encode     ─ encode.rs: tract encoder on the model-ready cloud
//!     ▼ Envelope<Encoded>
//! retrieve   ─ retrieve.rs: top-k per space (gallery file, or a daemon via
//!     │        daemon_client.rs), the Tag (tag.rs)
//!     ▼ Envelope<Tagged>
//! sinks      ─ sink_stage.rs: every sink (sinks.rs: jsonl, mcap, daemon;
//!              nats_sink.rs: NATS JetStream; foxglove_sink.rs: the live
//!              view), each recovering as it declares
//! ```
//!
//! `stage.rs` owns what every stage shares: the queue policy (`hand_on`:
//! drop-oldest live, lossless replay), counters, spans, latencies and panic
//! capture. `run.rs` wires the threads; `supervise.rs` watches them and
//! hands the status line to the caller's [`StatusFn`]; `stats.rs` owns the
//! counters and the summary.

pub mod config;
mod config_check;
mod config_file;
pub mod daemon_client;
pub mod encode;
pub mod envelope;
#[cfg(feature = "nats")]
pub mod fleet_client;
#[cfg(feature = "live")]
pub mod foxglove_sink;
#[cfg(feature = "nats")]
pub mod nats_sink;
pub mod prepare;
pub mod retrieve;
mod run;
pub mod sink;
pub mod sink_stage;
pub mod sinks;
mod source_actor;
mod sources;
pub mod stage;
pub mod stats;
mod supervise;
pub mod tag;

pub use config::{FailurePolicy, GalleryConfig, GallerySource, Mode, PipelineConfig, SinkConfig};
pub use envelope::{Capture, Encoded, Envelope, Header, Prepared, Tagged};
pub use run::{run, run_with_sinks};
pub use sources::{in_world_frame, open_source, open_sources};
pub use stage::Stage;
pub use stats::{RunSummary, StageSummary};
pub use supervise::StatusFn;
pub use tag::{Tag, Timing};

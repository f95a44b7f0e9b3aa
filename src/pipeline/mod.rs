//! Pipelines as data: a TOML file names sources, preprocessing, model,
//! gallery, sinks and policies ([`config`]); [`run`] executes it as actors
//! on threads joined by bounded channels ([`stages`]), writing a [`Tag`]
//! per frame to its [`sinks`] and counting everything ([`stats`]).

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

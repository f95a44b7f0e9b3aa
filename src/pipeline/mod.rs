//! Pipelines as data: a TOML file names sources, preprocessing, model,
//! gallery and sinks ([`config`]); [`run`] executes it as actors on threads.

pub mod config;
mod run;

pub use config::{Mode, PipelineConfig, SinkConfig};
pub use run::{run, RunSummary, Tag, Timing};

//! Sensor sources: the serial protocol and its depth frames, unprojection
//! to point clouds, the [`Source`] trait and its serial implementation
//! (replay and DepthAI land with the rest of issue #5).

pub mod depth;
pub mod protocol;
pub mod serial;
mod source;

pub use source::{SensorFrame, Source, SourceStats};

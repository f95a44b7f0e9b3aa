//! Sensor sources: the serial protocol and its depth frames, unprojection
//! to point clouds, the [`Source`] trait, its serial and DepthAI
//! implementations, booth fusion, and [`SourceSpec`], a source URL parsed
//! once. Recordings (`crate::recording`) implement [`Source`] too; the
//! pipeline opens a spec (`pipeline::open_source`), so this module does not
//! depend on `recording`.

pub mod depth;
#[cfg(any(feature = "depthai", feature = "depthai-no-native"))]
pub mod depthai;
pub mod extrinsic;
pub mod fusion;
pub mod protocol;
pub mod serial;
pub mod simulate;
mod source;
pub mod source_spec;
pub mod url_query;

pub use source::{MemberDepth, MemberStamp, SensorFrame, Source, SourceStats};
pub use source_spec::SourceSpec;

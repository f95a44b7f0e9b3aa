//! Sensor sources: the serial protocol and its depth frames, unprojection
//! to point clouds, the [`Source`] trait and its serial implementation
//! (replay and DepthAI land with the rest of issue #5).

pub mod depth;
#[cfg(any(feature = "depthai", feature = "depthai-no-native"))]
pub mod depthai;
pub mod extrinsic;
pub mod fusion;
pub mod protocol;
pub mod serial;
pub mod simulate;
mod source;

pub use source::{SensorFrame, Source, SourceStats};

/// Opens a source from a URL: `serial:///dev/ttyX?...` or a recording
/// (`replay://PATH`, or any path ending in `.mcap`; `?realtime=1` paces it).
///
/// # Errors
/// An unknown scheme, bad options, or the source's own open error.
pub fn open_source(url: &str) -> crate::Result<Box<dyn Source>> {
    #[cfg(any(feature = "depthai", feature = "depthai-no-native"))]
    if url.starts_with("depthai://") {
        return Ok(Box::new(depthai::DepthAiSource::open(
            depthai::DepthAiConfig::from_url(url)?,
        )?));
    }
    if url.starts_with("serial://") {
        return Ok(Box::new(serial::SerialSource::open(
            serial::SerialConfig::from_url(url)?,
        )?));
    }
    let rest = url.strip_prefix("replay://").unwrap_or(url);
    let (path, query) = rest.split_once('?').unwrap_or((rest, ""));
    if url.starts_with("replay://") || path.ends_with(".mcap") {
        let realtime = match query {
            "" | "realtime=0" => false,
            "realtime=1" => true,
            other => {
                return Err(crate::Error::invalid(
                    "source",
                    format!("unknown replay option `{other}`"),
                ))
            }
        };
        return Ok(Box::new(crate::recording::ReplaySource::open(
            std::path::Path::new(path),
            realtime,
        )?));
    }
    Err(crate::Error::invalid(
        "source",
        format!("`{url}`: expected serial://DEVICE, replay://FILE.mcap or a .mcap path"),
    ))
}

//! Source URLs, parsed once (#15): [`SourceSpec`] says which kind of source a
//! URL names and holds its typed options, so the pipeline file, `scantag
//! record` and the runner never sniff strings again. Every scheme's options
//! go through the one query parser of [`super::url_query`].
//!
//! Schemes: `serial://DEVICE?…` ([`SerialConfig::from_url`]),
//! `depthai://?…` (with the `depthai` features), and recordings:
//! `replay://PATH` or any path whose file name ends in `.mcap`, each with an
//! optional `?realtime=0|1`. `x.mcap?realtime=1` is a recording (the old
//! sniffers disagreed on it). Opening a spec is the pipeline's job
//! (`pipeline::open_source`): this module knows no concrete reader, so
//! `sensor` does not depend on `recording`.

use std::path::{Path, PathBuf};
use std::str::FromStr;

use super::serial::SerialConfig;
use super::url_query::{flag, pairs};
use crate::{Error, Result};

/// What a source URL names.
#[derive(Debug, Clone, PartialEq)]
pub enum SourceSpec {
    /// A serial depth sensor.
    Serial(SerialConfig),
    /// A DepthAI (OAK) device.
    #[cfg(any(feature = "depthai", feature = "depthai-no-native"))]
    DepthAi(super::depthai::DepthAiConfig),
    /// A recording replayed from disk.
    Replay {
        /// The `.mcap` file.
        path: PathBuf,
        /// Paced at the recorded rate (else as fast as the pipeline takes it).
        realtime: bool,
    },
}

impl SourceSpec {
    /// A recording at `path`, replayed as fast as the pipeline takes it.
    pub fn recording(path: impl Into<PathBuf>) -> SourceSpec {
        SourceSpec::Replay {
            path: path.into(),
            realtime: false,
        }
    }

    /// True for a recording (pipelines default to replay mode when every
    /// source is one).
    pub fn is_recording(&self) -> bool {
        matches!(self, SourceSpec::Replay { .. })
    }

    /// A recording's relative path made relative to `base` (the directory of
    /// the pipeline file); other sources are unchanged.
    pub fn resolve_against(&mut self, base: &Path) {
        if let SourceSpec::Replay { path, .. } = self {
            if path.is_relative() {
                *path = base.join(&*path);
            }
        }
    }
}

impl FromStr for SourceSpec {
    type Err = Error;

    fn from_str(url: &str) -> Result<SourceSpec> {
        if url.starts_with("serial://") {
            return Ok(SourceSpec::Serial(SerialConfig::from_url(url)?));
        }
        if url.starts_with("depthai://") {
            #[cfg(any(feature = "depthai", feature = "depthai-no-native"))]
            return Ok(SourceSpec::DepthAi(
                super::depthai::DepthAiConfig::from_url(url)?,
            ));
            #[cfg(not(any(feature = "depthai", feature = "depthai-no-native")))]
            return Err(Error::invalid(
                "source",
                format!("`{url}`: this build has no DepthAI support (the `depthai` feature)"),
            ));
        }
        let explicit = url.strip_prefix("replay://");
        let rest = explicit.unwrap_or(url);
        let (path, query) = rest.split_once('?').unwrap_or((rest, ""));
        if explicit.is_none() && (url.contains("://") || !path.ends_with(".mcap")) {
            return Err(Error::invalid(
                "source",
                format!(
                    "`{url}`: expected serial://DEVICE, depthai://, replay://FILE.mcap or a .mcap path"
                ),
            ));
        }
        if path.is_empty() {
            return Err(Error::invalid("source", format!("`{url}` names no file")));
        }
        let mut realtime = false;
        for (k, v) in pairs(query)? {
            match k {
                "realtime" => realtime = flag(k, v)?,
                other => {
                    return Err(Error::invalid(
                        "source",
                        format!("unknown replay option `{other}` in `{url}`"),
                    ))
                }
            }
        }
        Ok(SourceSpec::Replay {
            path: PathBuf::from(path),
            realtime,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sensor::url_query::number;

    #[test]
    fn recordings_by_path_or_scheme_with_their_one_option() {
        for (url, path, realtime) in [
            ("a/b.mcap", "a/b.mcap", false),
            ("a/b.mcap?realtime=1", "a/b.mcap", true),
            ("replay://x.bin?realtime=0", "x.bin", false),
            ("replay:///abs/x.mcap?realtime=true", "/abs/x.mcap", true),
        ] {
            let s: SourceSpec = url.parse().unwrap();
            assert_eq!(
                s,
                SourceSpec::Replay {
                    path: path.into(),
                    realtime
                },
                "{url}"
            );
            assert!(s.is_recording());
        }
    }

    #[test]
    fn serial_urls_keep_their_options() {
        let s: SourceSpec = "serial:///dev/pts/4?id=front&rate=15".parse().unwrap();
        let SourceSpec::Serial(c) = &s else {
            panic!("{s:?}")
        };
        assert_eq!((c.id.as_str(), c.rate_hz), ("front", Some(15.0)));
        assert!(!s.is_recording());
    }

    #[test]
    fn every_malformed_url_is_refused_with_what_is_wrong() {
        for (url, says) in [
            ("tcp://host:1", "expected serial://"),
            ("frames.bin", "expected serial://"),
            ("x.mcap?speed=2", "unknown replay option `speed`"),
            ("x.mcap?realtime=2", "not 0 or 1"),
            ("x.mcap?realtime", "not key=value"),
            ("x.mcap?realtime=1&realtime=0", "given twice"),
            ("replay://", "names no file"),
            ("serial:///dev/x?baud=fast", "baud"),
            ("serial:///dev/x?id=a&id=b", "given twice"),
        ] {
            let e = url.parse::<SourceSpec>().unwrap_err().to_string();
            assert!(e.contains(says), "{url}: {e}");
        }
    }

    #[test]
    fn relative_recordings_resolve_against_the_pipeline_file() {
        let mut s: SourceSpec = "r/x.mcap?realtime=1".parse().unwrap();
        s.resolve_against(Path::new("/etc/scantag"));
        assert_eq!(
            s,
            SourceSpec::Replay {
                path: "/etc/scantag/r/x.mcap".into(),
                realtime: true
            }
        );
        let mut abs: SourceSpec = "/data/x.mcap".parse().unwrap();
        abs.resolve_against(Path::new("/etc"));
        assert_eq!(abs, SourceSpec::recording("/data/x.mcap"));
    }

    #[test]
    fn numbers_and_flags_say_which_option_is_bad() {
        assert_eq!(number("rate", "0", false).unwrap(), 0.0);
        assert!(number("rate", "0", true).is_err());
        for bad in ["-1", "inf", "NaN", "x"] {
            let e = number("rate", bad, false).unwrap_err().to_string();
            assert!(e.contains("rate="), "{e}");
        }
    }
}

//! Pipeline files (TOML): sources, fusion, preprocessing, model, gallery,
//! sinks and queue policy. Unknown keys and bad values are errors that name
//! the line. Raw file structs → validated [`PipelineConfig`] (no I/O).

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::error::Location;
use crate::gallery::Space;
use crate::preprocess::{Aabb, OutlierParams};
use crate::{Error, Result};

/// Queue policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Live sensors: a stage that falls behind loses its oldest frame (counted).
    Live,
    /// Recordings: lossless, with backpressure.
    Replay,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPipeline {
    /// Queue policy (default: replay for recordings, live otherwise).
    mode: Option<Mode>,
    /// Capacity of every inter-stage channel (default 4).
    #[serde(default = "default_queue")]
    queue: usize,
    /// Stop after this many tags (default: run to the end).
    max_frames: Option<u64>,
}

fn default_queue() -> usize {
    4
}

/// One source of the file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceConfig {
    /// URL: `serial://...`, `depthai://...`, or a `.mcap` path (relative paths
    /// are relative to the pipeline file).
    pub url: String,
    /// World ← sensor extrinsic, row-major (default identity).
    #[serde(default)]
    pub extrinsic: Option<[f64; 16]>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFusion {
    #[serde(default = "default_tolerance")]
    tolerance_ms: f64,
    #[serde(default)]
    time_base: Option<String>,
}

fn default_tolerance() -> f64 {
    40.0
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPreprocess {
    voxel: Option<f64>,
    outliers: Option<RawOutliers>,
    crop: Option<RawCrop>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawOutliers {
    neighbors: usize,
    std_ratio: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCrop {
    min: [f32; 3],
    max: [f32; 3],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawModel {
    path: PathBuf,
    /// Test and benchmark knob: sleep this long per frame in the encoder.
    #[serde(default)]
    delay_ms: u64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawGallery {
    path: PathBuf,
    #[serde(default = "default_spaces")]
    spaces: Vec<String>,
    #[serde(default = "default_k")]
    k: usize,
}

fn default_spaces() -> Vec<String> {
    vec!["shape".into(), "pose".into()]
}

fn default_k() -> usize {
    3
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
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    pipeline: Option<RawPipeline>,
    #[serde(default)]
    source: Vec<SourceConfig>,
    fusion: Option<RawFusion>,
    #[serde(default)]
    preprocess: RawPreprocess,
    model: RawModel,
    gallery: Option<RawGallery>,
    #[serde(default)]
    sink: Vec<SinkConfig>,
}

/// Gallery lookups.
#[derive(Debug, Clone, PartialEq)]
pub struct GalleryConfig {
    /// Gallery file.
    pub path: PathBuf,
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
    /// Encoder delay (tests, benchmarks).
    pub encoder_delay_ms: u64,
    /// Gallery lookups.
    pub gallery: Option<GalleryConfig>,
    /// Sinks (default: JSON lines on stdout).
    pub sinks: Vec<SinkConfig>,
}

fn resolve(base: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() || p.as_os_str() == "-" {
        p.to_path_buf()
    } else {
        base.join(p)
    }
}

impl PipelineConfig {
    /// Parses and validates pipeline TOML. Relative paths resolve against `base`.
    ///
    /// # Errors
    /// [`Error::Parse`] with the line of a syntax error, unknown key or bad value.
    pub fn parse(path: &Path, text: &str, base: &Path) -> Result<PipelineConfig> {
        let line_of = |span: Option<std::ops::Range<usize>>| {
            span.map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1)
                .unwrap_or(0)
        };
        let raw: RawFile = toml::from_str(text).map_err(|e| {
            Error::parse(
                path,
                Location::Line(line_of(e.span())),
                e.message().to_string(),
            )
        })?;
        let bad = |m: String| Error::parse(path, Location::Header, m);
        if raw.source.is_empty() {
            return Err(bad("no [[source]]".into()));
        }
        let p = raw.pipeline.unwrap_or(RawPipeline {
            mode: None,
            queue: 4,
            max_frames: None,
        });
        if p.queue == 0 {
            return Err(bad("pipeline.queue must be at least 1".into()));
        }
        let all_recordings = raw
            .source
            .iter()
            .all(|s| s.url.ends_with(".mcap") || s.url.starts_with("replay://"));
        let sources = raw
            .source
            .into_iter()
            .map(|mut s| {
                if s.url.ends_with(".mcap") && !s.url.contains("://") {
                    s.url = resolve(base, Path::new(&s.url))
                        .to_string_lossy()
                        .into_owned();
                }
                s
            })
            .collect();
        let (tol, arrival) = match raw.fusion {
            Some(f) => {
                if !(f.tolerance_ms.is_finite() && f.tolerance_ms > 0.0) {
                    return Err(bad(format!(
                        "fusion.tolerance_ms must be positive, got {}",
                        f.tolerance_ms
                    )));
                }
                let arrival = match f.time_base.as_deref() {
                    None | Some("arrival") => true,
                    Some("device") => false,
                    Some(o) => {
                        return Err(bad(format!(
                            "fusion.time_base `{o}` (expected arrival or device)"
                        )))
                    }
                };
                ((f.tolerance_ms * 1e6) as u64, arrival)
            }
            None => (40_000_000, !all_recordings),
        };
        let outliers = match raw.preprocess.outliers {
            Some(o) if o.neighbors == 0 || o.std_ratio.is_nan() || o.std_ratio <= 0.0 => {
                return Err(bad(
                    "preprocess.outliers needs neighbors ≥ 1 and std_ratio > 0".into(),
                ))
            }
            Some(o) => Some(OutlierParams {
                neighbors: o.neighbors,
                std_ratio: o.std_ratio,
            }),
            None => None,
        };
        if let Some(v) = raw.preprocess.voxel {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(format!("preprocess.voxel must be positive, got {v}")));
            }
        }
        let crop = raw
            .preprocess
            .crop
            .map(|c| Aabb::try_new(c.min, c.max))
            .transpose()
            .map_err(|e| bad(e.to_string()))?;
        let gallery = match raw.gallery {
            Some(g) => {
                if g.k == 0 {
                    return Err(bad("gallery.k must be at least 1".into()));
                }
                let spaces = g
                    .spaces
                    .iter()
                    .map(|s| Space::parse(s))
                    .collect::<Result<Vec<_>>>()
                    .map_err(|e| bad(e.to_string()))?;
                Some(GalleryConfig {
                    path: resolve(base, &g.path),
                    spaces,
                    k: g.k,
                })
            }
            None => None,
        };
        let sinks = if raw.sink.is_empty() {
            vec![SinkConfig::Jsonl {
                path: "-".into(),
                no_timing: false,
            }]
        } else {
            raw.sink
                .into_iter()
                .map(|s| match s {
                    SinkConfig::Jsonl { path, no_timing } => SinkConfig::Jsonl {
                        path: resolve(base, &path),
                        no_timing,
                    },
                    SinkConfig::Mcap { path } => SinkConfig::Mcap {
                        path: resolve(base, &path),
                    },
                })
                .collect()
        };
        Ok(PipelineConfig {
            mode: p.mode.unwrap_or(if all_recordings {
                Mode::Replay
            } else {
                Mode::Live
            }),
            queue: p.queue,
            max_frames: p.max_frames,
            sources,
            fusion_tolerance_ns: tol,
            fusion_arrival: arrival,
            voxel: raw.preprocess.voxel,
            outliers,
            crop,
            model: resolve(base, &raw.model.path),
            encoder_delay_ms: raw.model.delay_ms,
            gallery,
            sinks,
        })
    }

    /// Reads a pipeline file; relative paths resolve against the current directory.
    ///
    /// # Errors
    /// As [`PipelineConfig::parse`], plus [`Error::Io`].
    pub fn load(path: &Path) -> Result<PipelineConfig> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        PipelineConfig::parse(path, &text, Path::new("."))
    }
}

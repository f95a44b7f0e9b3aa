//! Pipeline files (TOML): sources, fusion, preprocessing, model, gallery,
//! sinks, queue and failure policy. Unknown keys and bad values are errors
//! that name the line. Raw file structs → validated [`PipelineConfig`] (no I/O).

use std::path::{Path, PathBuf};

use serde::Deserialize;
use toml::Spanned;

use crate::error::Location;
use crate::gallery::Space;
use crate::preprocess::{Aabb, OutlierParams};
use crate::sensor::SourceSpec;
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
    queue: Spanned<usize>,
    /// Stop after this many tags (default: run to the end).
    max_frames: Option<u64>,
    /// What a failing source or sink does: `stop` (default) or `restart`.
    on_failure: Option<OnFailure>,
    /// Restarts allowed per source/sink with `on_failure = "restart"` (default 5).
    max_restarts: Option<u32>,
    /// Wait before a restart, ms (default 500).
    restart_backoff_ms: Option<u64>,
    /// How long the end of a run waits for the sinks to flush, ms (default 5000).
    sink_flush_timeout_ms: Option<u64>,
}

/// `pipeline.on_failure` as written (the restart settings are separate keys).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
enum OnFailure {
    Stop,
    Restart,
}

/// `fusion.time_base`: which clock booth frames are matched on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
enum TimeBaseName {
    Arrival,
    Device,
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

fn default_queue() -> Spanned<usize> {
    Spanned::new(0..0, 4)
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSource {
    url: Spanned<String>,
    #[serde(default)]
    extrinsic: Option<Spanned<[f64; 16]>>,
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

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFusion {
    #[serde(default = "default_tolerance")]
    tolerance_ms: Spanned<f64>,
    #[serde(default)]
    time_base: Option<TimeBaseName>,
}

fn default_tolerance() -> Spanned<f64> {
    Spanned::new(0..0, 40.0)
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPreprocess {
    voxel: Option<Spanned<f64>>,
    outliers: Option<Spanned<RawOutliers>>,
    crop: Option<Spanned<RawCrop>>,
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
    /// A gallery file, queried in process…
    path: Option<PathBuf>,
    /// …or a running `scantag serve`, queried over HTTP.
    url: Option<Spanned<String>>,
    #[serde(default = "default_spaces")]
    spaces: Vec<Space>,
    #[serde(default = "default_k")]
    k: Spanned<usize>,
    /// Per-request timeout against a daemon, ms (default 2000).
    timeout_ms: Option<u64>,
}

fn default_spaces() -> Vec<Space> {
    vec![Space::Shape, Space::Pose]
}

fn default_k() -> Spanned<usize> {
    Spanned::new(0..0, 3)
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
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    pipeline: Option<RawPipeline>,
    #[serde(default)]
    source: Vec<RawSource>,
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
    /// Encoder delay (tests, benchmarks).
    pub encoder_delay_ms: u64,
    /// Gallery lookups.
    pub gallery: Option<GalleryConfig>,
    /// Sinks (default: JSON lines on stdout).
    pub sinks: Vec<SinkConfig>,
}

/// A daemon base URL: `http://host:port` (no TLS: daemons listen on
/// loopback or a private network), without a trailing slash.
fn check_url(u: &str) -> std::result::Result<String, String> {
    let rest = u
        .strip_prefix("http://")
        .ok_or_else(|| format!("`{u}`: expected http://HOST:PORT"))?;
    if rest.trim_end_matches('/').is_empty() || rest.contains(char::is_whitespace) {
        return Err(format!("`{u}`: expected http://HOST:PORT"));
    }
    Ok(u.trim_end_matches('/').to_string())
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
        // A bad value: the error names the line it came from.
        let bad_at = |span: std::ops::Range<usize>, m: String| {
            Error::parse(path, Location::Line(line_of(Some(span))), m)
        };
        if raw.source.is_empty() {
            return Err(bad("no [[source]]".into()));
        }
        let p = raw.pipeline.unwrap_or(RawPipeline {
            mode: None,
            queue: default_queue(),
            max_frames: None,
            on_failure: None,
            max_restarts: None,
            restart_backoff_ms: None,
            sink_flush_timeout_ms: None,
        });
        if !(1..=MAX_QUEUE).contains(p.queue.get_ref()) {
            return Err(bad_at(
                p.queue.span(),
                format!(
                    "pipeline.queue must be in 1..={MAX_QUEUE}, got {}",
                    p.queue.get_ref()
                ),
            ));
        }
        let on_failure = match p.on_failure {
            None | Some(OnFailure::Stop) => FailurePolicy::Stop,
            Some(OnFailure::Restart) => FailurePolicy::Restart {
                max_restarts: p.max_restarts.unwrap_or(5),
                backoff_ms: p.restart_backoff_ms.unwrap_or(500),
            },
        };
        let sources = raw
            .source
            .into_iter()
            .map(|s| {
                let mut spec: SourceSpec = s
                    .url
                    .get_ref()
                    .parse()
                    .map_err(|e: Error| bad_at(s.url.span(), e.to_string()))?;
                spec.resolve_against(base);
                let extrinsic = match s.extrinsic {
                    Some(m) => {
                        check_extrinsic(m.get_ref()).map_err(|why| {
                            bad_at(
                                m.span(),
                                format!("extrinsic of source `{}`: {why}", s.url.get_ref()),
                            )
                        })?;
                        Some(m.into_inner())
                    }
                    None => None,
                };
                Ok(SourceConfig { spec, extrinsic })
            })
            .collect::<Result<Vec<_>>>()?;
        let all_recordings = sources.iter().all(|s| s.spec.is_recording());
        let (tol, arrival) = match raw.fusion {
            Some(f) => {
                let tol = *f.tolerance_ms.get_ref();
                if !(tol.is_finite() && tol > 0.0) {
                    return Err(bad_at(
                        f.tolerance_ms.span(),
                        format!("fusion.tolerance_ms must be positive, got {tol}"),
                    ));
                }
                let arrival = f.time_base != Some(TimeBaseName::Device);
                ((tol * 1e6) as u64, arrival)
            }
            None => (40_000_000, !all_recordings),
        };
        let outliers = match raw.preprocess.outliers {
            Some(o) => {
                let span = o.span();
                let o = o.into_inner();
                // std_ratio = inf passed once and then failed every frame (#14).
                let valid = (1..=MAX_NEIGHBORS).contains(&o.neighbors)
                    && o.std_ratio.is_finite()
                    && o.std_ratio > 0.0;
                if !valid {
                    return Err(bad_at(
                        span,
                        format!(
                            "preprocess.outliers needs neighbors in 1..={MAX_NEIGHBORS} and a finite std_ratio > 0, got {} and {}",
                            o.neighbors, o.std_ratio
                        ),
                    ));
                }
                Some(OutlierParams {
                    neighbors: o.neighbors,
                    std_ratio: o.std_ratio,
                })
            }
            None => None,
        };
        let voxel = match raw.preprocess.voxel {
            Some(v) => {
                let x = *v.get_ref();
                if !(x.is_finite() && x > 0.0 && x <= MAX_VOXEL_M) {
                    return Err(bad_at(
                        v.span(),
                        format!("preprocess.voxel must be in (0, {MAX_VOXEL_M}] m, got {x}"),
                    ));
                }
                Some(x)
            }
            None => None,
        };
        let crop = match raw.preprocess.crop {
            Some(c) => {
                let span = c.span();
                let c = c.into_inner();
                Some(Aabb::try_new(c.min, c.max).map_err(|e| bad_at(span, e.to_string()))?)
            }
            None => None,
        };
        let gallery = match raw.gallery {
            Some(g) => {
                if *g.k.get_ref() == 0 {
                    return Err(bad_at(g.k.span(), "gallery.k must be at least 1".into()));
                }
                let spaces = g.spaces;
                let source =
                    match (g.path, g.url) {
                        (Some(p), None) => GallerySource::File(resolve(base, &p)),
                        (None, Some(u)) => GallerySource::Daemon {
                            url: check_url(u.get_ref()).map_err(|m| bad_at(u.span(), m))?,
                            timeout_ms: g.timeout_ms.unwrap_or(2000),
                        },
                        _ => return Err(bad(
                            "[gallery] needs exactly one of `path` (a file) and `url` (a daemon)"
                                .into(),
                        )),
                    };
                Some(GalleryConfig {
                    source,
                    spaces,
                    k: *g.k.get_ref(),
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
                    SinkConfig::Jsonl { path, no_timing } => Ok(SinkConfig::Jsonl {
                        path: resolve(base, &path),
                        no_timing,
                    }),
                    SinkConfig::Mcap { path } => Ok(SinkConfig::Mcap {
                        path: resolve(base, &path),
                    }),
                    SinkConfig::Daemon {
                        url,
                        token_env,
                        timeout_ms,
                    } => Ok(SinkConfig::Daemon {
                        url: check_url(&url).map_err(|m| bad(format!("[[sink]] daemon: {m}")))?,
                        token_env,
                        timeout_ms,
                    }),
                })
                .collect::<Result<Vec<_>>>()?
        };
        Ok(PipelineConfig {
            mode: p.mode.unwrap_or(if all_recordings {
                Mode::Replay
            } else {
                Mode::Live
            }),
            queue: *p.queue.get_ref(),
            max_frames: p.max_frames,
            on_failure,
            sink_flush_timeout_ms: p.sink_flush_timeout_ms.unwrap_or(5000),
            sources,
            fusion_tolerance_ns: tol,
            fusion_arrival: arrival,
            voxel,
            outliers,
            crop,
            model: resolve(base, &raw.model.path),
            encoder_delay_ms: raw.model.delay_ms,
            gallery,
            sinks,
        })
    }

    /// The `[preprocess]` steps as the pipeline runs them.
    pub fn preprocess_steps(&self) -> crate::preprocess::Steps {
        crate::preprocess::Steps {
            crop: self.crop,
            voxel: self.voxel,
            outliers: self.outliers,
            ..Default::default()
        }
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

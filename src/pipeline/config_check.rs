//! From the file as written ([`super::config_file`]) to a validated
//! [`PipelineConfig`]: every value that would fail every frame is refused
//! here, with the line it came from; relative paths resolve against the
//! file's folder. No I/O.

use std::ops::Range;
use std::path::{Path, PathBuf};

use toml::Spanned;

use super::config::{
    check_extrinsic, FailurePolicy, GalleryConfig, GallerySource, Mode, PipelineConfig, SinkConfig,
    SourceConfig, MAX_NEIGHBORS, MAX_QUEUE, MAX_VOXEL_M,
};
use super::config_file::{
    default_queue, OnFailure, RawFile, RawFusion, RawGallery, RawPipeline, RawPreprocess,
    RawSource, TimeBaseName,
};
use crate::error::Location;
use crate::preprocess::{Aabb, OutlierParams};
use crate::sensor::SourceSpec;
use crate::{Error, Result};

/// Errors that name where in the file they come from.
struct Here<'a> {
    path: &'a Path,
    text: &'a str,
}

impl Here<'_> {
    fn line_of(&self, span: Option<Range<usize>>) -> usize {
        span.map(|s| {
            self.text[..s.start.min(self.text.len())]
                .matches('\n')
                .count()
                + 1
        })
        .unwrap_or(0)
    }
    /// A problem of the file as a whole.
    fn bad(&self, m: String) -> Error {
        Error::parse(self.path, Location::Header, m)
    }
    /// A bad value: the error names the line it came from.
    fn at(&self, span: Range<usize>, m: String) -> Error {
        Error::parse(self.path, Location::Line(self.line_of(Some(span))), m)
    }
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

/// `nats://HOST:PORT[,HOST:PORT…]/NAME` → the servers and the name.
fn check_fleet_url(u: &str) -> std::result::Result<(Vec<String>, String), String> {
    let bad = || format!("`{u}`: expected nats://HOST:PORT[,HOST:PORT…]/NAME");
    let rest = u.strip_prefix("nats://").ok_or_else(bad)?;
    let (hosts, name) = rest.rsplit_once('/').ok_or_else(bad)?;
    let named = !name.is_empty()
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    let servers: Vec<String> = hosts
        .split(',')
        .map(|h| h.trim())
        .filter(|h| !h.is_empty() && !h.contains(char::is_whitespace))
        .map(|h| format!("nats://{h}"))
        .collect();
    if !named || servers.is_empty() || servers.len() != hosts.split(',').count() {
        return Err(bad());
    }
    Ok((servers, name.to_string()))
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
        parse(path, text, base)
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

fn parse(path: &Path, text: &str, base: &Path) -> Result<PipelineConfig> {
    let here = Here { path, text };
    let raw: RawFile = toml::from_str(text).map_err(|e| {
        Error::parse(
            path,
            Location::Line(here.line_of(e.span())),
            e.message().to_string(),
        )
    })?;
    if raw.source.is_empty() {
        return Err(here.bad("no [[source]]".into()));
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
        return Err(here.at(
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
        .map(|s| source(&here, s, base))
        .collect::<Result<Vec<_>>>()?;
    let all_recordings = sources.iter().all(|s| s.spec.is_recording());
    let (fusion_tolerance_ns, fusion_arrival) = match raw.fusion {
        Some(f) => fusion(&here, f)?,
        None => (40_000_000, !all_recordings),
    };
    let (voxel, outliers, crop) = preprocess(&here, raw.preprocess)?;
    let encoder_subsets = match &raw.model.subsets {
        None => 1,
        Some(k) if (1..=super::config::MAX_SUBSETS).contains(k.get_ref()) => *k.get_ref(),
        Some(k) => {
            return Err(here.at(
                k.span(),
                format!(
                    "model.subsets must be in 1..={}, got {}",
                    super::config::MAX_SUBSETS,
                    k.get_ref()
                ),
            ))
        }
    };
    let gallery = raw.gallery.map(|g| gallery(&here, g, base)).transpose()?;
    let sinks = if raw.sink.is_empty() {
        vec![SinkConfig::Jsonl {
            path: "-".into(),
            no_timing: false,
        }]
    } else {
        raw.sink
            .into_iter()
            .map(|s| sink(&here, s, base))
            .collect::<Result<Vec<_>>>()?
    };
    let mode = p.mode.unwrap_or(if all_recordings {
        Mode::Replay
    } else {
        Mode::Live
    });
    let sinks = sinks
        .into_iter()
        .map(|s| match s {
            SinkConfig::Nats(mut n) => {
                n.drop_oldest = mode == Mode::Live;
                SinkConfig::Nats(n)
            }
            other => other,
        })
        .collect();
    Ok(PipelineConfig {
        mode,
        queue: *p.queue.get_ref(),
        max_frames: p.max_frames,
        on_failure,
        sink_flush_timeout_ms: p.sink_flush_timeout_ms.unwrap_or(5000),
        sources,
        fusion_tolerance_ns,
        fusion_arrival,
        voxel,
        outliers,
        crop,
        model: resolve(base, &raw.model.path),
        pose_model: raw.model.pose_path.as_ref().map(|p| resolve(base, p)),
        encoder_delay_ms: raw.model.delay_ms,
        encoder_subsets,
        gallery,
        sinks,
    })
}

fn source(here: &Here<'_>, s: RawSource, base: &Path) -> Result<SourceConfig> {
    let mut spec: SourceSpec = s
        .url
        .get_ref()
        .parse()
        .map_err(|e: Error| here.at(s.url.span(), e.to_string()))?;
    spec.resolve_against(base);
    let extrinsic = match s.extrinsic {
        Some(m) => {
            check_extrinsic(m.get_ref()).map_err(|why| {
                here.at(
                    m.span(),
                    format!("extrinsic of source `{}`: {why}", s.url.get_ref()),
                )
            })?;
            Some(m.into_inner())
        }
        None => None,
    };
    Ok(SourceConfig { spec, extrinsic })
}

/// Tolerance in ns, and whether frames match on arrival times.
fn fusion(here: &Here<'_>, f: RawFusion) -> Result<(u64, bool)> {
    let tol = *f.tolerance_ms.get_ref();
    if !(tol.is_finite() && tol > 0.0) {
        return Err(here.at(
            f.tolerance_ms.span(),
            format!("fusion.tolerance_ms must be positive, got {tol}"),
        ));
    }
    let arrival = f.time_base != Some(TimeBaseName::Device);
    Ok(((tol * 1e6) as u64, arrival))
}

type Geometry = (Option<f64>, Option<OutlierParams>, Option<Aabb>);

fn preprocess(here: &Here<'_>, raw: RawPreprocess) -> Result<Geometry> {
    let outliers = match raw.outliers {
        Some(o) => {
            let span = o.span();
            let o = o.into_inner();
            // std_ratio = inf passed once and then failed every frame (#14).
            let valid = (1..=MAX_NEIGHBORS).contains(&o.neighbors)
                && o.std_ratio.is_finite()
                && o.std_ratio > 0.0;
            if !valid {
                return Err(here.at(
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
    let voxel = raw.voxel.map(|v: Spanned<f64>| {
        let x = *v.get_ref();
        if x.is_finite() && x > 0.0 && x <= MAX_VOXEL_M {
            Ok(x)
        } else {
            Err(here.at(
                v.span(),
                format!("preprocess.voxel must be in (0, {MAX_VOXEL_M}] m, got {x}"),
            ))
        }
    });
    let crop = raw.crop.map(|c| {
        let span = c.span();
        let c = c.into_inner();
        Aabb::try_new(c.min, c.max).map_err(|e| here.at(span, e.to_string()))
    });
    Ok((voxel.transpose()?, outliers, crop.transpose()?))
}

fn gallery(here: &Here<'_>, g: RawGallery, base: &Path) -> Result<GalleryConfig> {
    if *g.k.get_ref() == 0 {
        return Err(here.at(g.k.span(), "gallery.k must be at least 1".into()));
    }
    let source = match (g.path, g.url) {
        (Some(p), None) => GallerySource::File(resolve(base, &p)),
        (None, Some(u)) if u.get_ref().starts_with("nats://") => {
            let (servers, name) = check_fleet_url(u.get_ref()).map_err(|m| here.at(u.span(), m))?;
            GallerySource::Fleet {
                servers,
                name,
                timeout_ms: g.timeout_ms.unwrap_or(2000),
            }
        }
        (None, Some(u)) => GallerySource::Daemon {
            url: check_url(u.get_ref()).map_err(|m| here.at(u.span(), m))?,
            timeout_ms: g.timeout_ms.unwrap_or(2000),
        },
        _ => {
            return Err(here
                .bad("[gallery] needs exactly one of `path` (a file) and `url` (a daemon, or nats://…/NAME: the fleet)".into()))
        }
    };
    Ok(GalleryConfig {
        source,
        spaces: g.spaces,
        k: *g.k.get_ref(),
    })
}

fn sink(here: &Here<'_>, s: SinkConfig, base: &Path) -> Result<SinkConfig> {
    Ok(match s {
        SinkConfig::Jsonl { path, no_timing } => SinkConfig::Jsonl {
            path: resolve(base, &path),
            no_timing,
        },
        SinkConfig::Mcap { path } => SinkConfig::Mcap {
            path: resolve(base, &path),
        },
        SinkConfig::Daemon {
            url,
            token_env,
            timeout_ms,
        } => SinkConfig::Daemon {
            url: check_url(&url).map_err(|m| here.bad(format!("[[sink]] daemon: {m}")))?,
            token_env,
            timeout_ms,
        },
        SinkConfig::Nats(n) => {
            SinkConfig::Nats(check_nats(n).map_err(|m| here.bad(format!("[[sink]] nats: {m}")))?)
        }
        SinkConfig::Foxglove(f) => SinkConfig::Foxglove(
            check_foxglove(f).map_err(|m| here.bad(format!("[[sink]] foxglove: {m}")))?,
        ),
    })
}

fn check_foxglove(
    f: super::config::FoxgloveSinkConfig,
) -> std::result::Result<super::config::FoxgloveSinkConfig, String> {
    let bad = || {
        format!(
            "listen `{}`: expected HOST:PORT, e.g. 127.0.0.1:8765",
            f.listen
        )
    };
    let (host, port) = f.listen.rsplit_once(':').ok_or_else(bad)?;
    if host.is_empty() || host.contains(char::is_whitespace) || port.parse::<u16>().is_err() {
        return Err(bad());
    }
    if !(1..=super::config::MAX_FOXGLOVE_BACKLOG).contains(&f.backlog) {
        return Err(format!(
            "backlog must be in 1..={}, got {}",
            super::config::MAX_FOXGLOVE_BACKLOG,
            f.backlog
        ));
    }
    for (name, v) in [
        ("wait_for_viewer_ms", f.wait_for_viewer_ms),
        ("linger_ms", f.linger_ms),
    ] {
        if v > 600_000 {
            return Err(format!("{name} must be at most 600000 (10 min), got {v}"));
        }
    }
    Ok(f)
}

/// A NATS subject token: not empty, none of `. * >` or white space.
fn subject_token_ok(t: &str) -> bool {
    !t.is_empty() && !t.contains(|c: char| c == '.' || c == '*' || c == '>' || c.is_whitespace())
}

fn check_nats(
    n: super::config::NatsSinkConfig,
) -> std::result::Result<super::config::NatsSinkConfig, String> {
    for u in n.url.split(',') {
        let rest = u
            .trim()
            .strip_prefix("nats://")
            .ok_or_else(|| format!("`{u}`: expected nats://HOST:PORT"))?;
        if rest.is_empty() || rest.contains(char::is_whitespace) {
            return Err(format!("`{u}`: expected nats://HOST:PORT"));
        }
    }
    if !n
        .stream
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        || n.stream.is_empty()
    {
        return Err(format!(
            "stream `{}`: letters, digits, `_` and `-` only",
            n.stream
        ));
    }
    let filled = n
        .subject
        .replace("{site}", "site")
        .replace("{sensor}", "sensor");
    if !filled.split('.').all(subject_token_ok) || filled.contains('{') {
        return Err(format!(
            "subject `{}`: dot-separated tokens without `* >` or spaces; placeholders {{site}} and {{sensor}}",
            n.subject
        ));
    }
    if !subject_token_ok(&n.site) {
        return Err(format!(
            "site `{}` must be one subject token (no `. * >` or spaces)",
            n.site
        ));
    }
    if !(1..=super::config::MAX_NATS_BUFFER).contains(&n.buffer) {
        return Err(format!(
            "buffer must be in 1..={}, got {}",
            super::config::MAX_NATS_BUFFER,
            n.buffer
        ));
    }
    if n.ack_timeout_ms == 0 || n.replicas == 0 || n.replicas > 5 {
        return Err("ack_timeout_ms must be > 0 and replicas in 1..=5".into());
    }
    Ok(n)
}

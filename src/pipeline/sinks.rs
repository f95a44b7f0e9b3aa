//! Where tags go: JSON lines (a file or stdout), MCAP (the frames with their
//! tags on `/tags`, so a tagged recording opens in Foxglove), or a
//! `scantag serve` daemon (each tag becomes a gallery entry), or a NATS
//! JetStream stream (`nats_sink.rs`, feature `nats`), or a live view over
//! the Foxglove WebSocket protocol (`foxglove_sink.rs`, feature `live`). Every sink is
//! opened from its `[[sink]]` section and says how it recovers from a failed
//! write ([`Recovery`]): files are reopened without losing what they already
//! hold (`on_failure = "restart"`), a daemon's client is kept.

use std::collections::HashSet;
use std::io::Write;
use std::path::{Path, PathBuf};

use super::config::SinkConfig;
use super::daemon_client::{DaemonClient, Pushed};
use super::envelope::Capture;
use super::tag::Tag;
use crate::recording::{RecordingWriter, SensorMeta, IDENTITY};
use crate::{Error, Result};

pub use super::sink::{Recovery, Sink, Written};

/// Opens the sink of `cfg`; `attempt` > 0 reopens after a failure (JSON
/// lines append to the same file; MCAP, which cannot be appended to,
/// continues in `<name>.<attempt>.mcap`).
///
/// # Errors
/// When the file cannot be created or the token variable is unset.
pub fn open_sink(cfg: &SinkConfig, attempt: u32) -> Result<Box<dyn Sink>> {
    Ok(match cfg {
        SinkConfig::Jsonl { path, no_timing } => {
            Box::new(JsonlSink::open(path, *no_timing, attempt)?)
        }
        SinkConfig::Mcap { path } => {
            let path = if attempt == 0 {
                path.clone()
            } else {
                numbered(path, attempt)
            };
            Box::new(McapSink {
                writer: RecordingWriter::create(&path)?,
                declared: HashSet::new(),
            })
        }
        SinkConfig::Daemon {
            url,
            token_env,
            timeout_ms,
        } => {
            let token = match token_env {
                Some(var) => Some(std::env::var(var).map_err(|_| {
                    Error::invalid(
                        "sink.token_env",
                        format!("environment variable `{var}` is not set"),
                    )
                })?),
                None => None,
            };
            Box::new(DaemonSink {
                client: DaemonClient::new(url, *timeout_ms, token),
            })
        }
        #[cfg(feature = "nats")]
        SinkConfig::Nats(n) => Box::new(super::nats_sink::NatsSink::open(n)?),
        #[cfg(not(feature = "nats"))]
        SinkConfig::Nats(_) => {
            return Err(Error::invalid(
                "sink",
                "kind = \"nats\" needs a build with the `nats` feature",
            ))
        }
        #[cfg(feature = "live")]
        SinkConfig::Foxglove(f) => Box::new(super::foxglove_sink::FoxgloveSink::open(f)?),
        #[cfg(not(feature = "live"))]
        SinkConfig::Foxglove(_) => {
            return Err(Error::invalid(
                "sink",
                "kind = \"foxglove\" needs a build with the `live` feature",
            ))
        }
    })
}

fn numbered(path: &Path, n: u32) -> PathBuf {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = path
        .extension()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!("{stem}.{n}.{ext}"))
}

/// JSON lines, one tag per line, flushed per tag (a script reading the
/// stream sees each frame as it is tagged).
struct JsonlSink {
    out: Box<dyn Write + Send>,
    no_timing: bool,
    path: PathBuf,
}

impl JsonlSink {
    fn open(path: &Path, no_timing: bool, attempt: u32) -> Result<JsonlSink> {
        let out: Box<dyn Write + Send> = if path.as_os_str() == "-" {
            Box::new(std::io::stdout())
        } else {
            let f = std::fs::OpenOptions::new()
                .create(true)
                .write(true)
                .append(attempt > 0)
                .truncate(attempt == 0)
                .open(path)
                .map_err(|e| Error::io(path, e))?;
            Box::new(std::io::BufWriter::new(f))
        };
        Ok(JsonlSink {
            out,
            no_timing,
            path: path.to_path_buf(),
        })
    }
}

impl Sink for JsonlSink {
    fn write(&mut self, tag: &Tag, _: &Capture) -> Result<Written> {
        let mut line = tag.to_json(!self.no_timing);
        line.push('\n');
        self.out
            .write_all(line.as_bytes())
            .and_then(|_| self.out.flush())
            .map_err(|e| Error::io(&self.path, e))?;
        Ok(Written::Stored)
    }

    fn finish(mut self: Box<Self>) -> Result<()> {
        self.out.flush().map_err(|e| Error::io(&self.path, e))
    }
}

/// MCAP: the frame (depth image when it came with one, else the cleaned
/// world-frame cloud) and its tag.
struct McapSink {
    writer: RecordingWriter,
    declared: HashSet<String>,
}

impl Sink for McapSink {
    fn write(&mut self, tag: &Tag, capture: &Capture) -> Result<Written> {
        let frame = &capture.frame;
        if self.declared.insert(frame.sensor.clone()) {
            self.writer.add_sensor(SensorMeta {
                id: frame.sensor.clone(),
                // A depth image is in the camera frame: declare where the
                // camera was (the pipeline moved the cloud, not the image).
                // Clouds are written in the world frame.
                extrinsic: match (&frame.depth, capture.world_from_camera) {
                    (Some(_), Some(m)) => m,
                    _ => IDENTITY,
                },
                intrinsics: frame.intrinsics,
            })?;
        }
        // The writer stores the depth image when the frame has one (smaller,
        // lossless; the cloud is derived from it), else the cloud.
        self.writer.write_frame(frame)?;
        self.writer
            .write_tag(frame.seq, frame.stamp_ns, &tag.to_json(true))?;
        Ok(Written::Stored)
    }

    fn finish(self: Box<Self>) -> Result<()> {
        self.writer.finish().map(|_| ())
    }
}

/// Pushes every tag into a daemon's gallery.
struct DaemonSink {
    client: DaemonClient,
}

impl Sink for DaemonSink {
    fn write(&mut self, tag: &Tag, _: &Capture) -> Result<Written> {
        let Some(codes) = &tag.codes else {
            return Err(Error::invalid(
                "sink",
                "a tag without codes cannot be pushed",
            ));
        };
        let id = format!("{}-{}", tag.sensor, tag.seq);
        let label = tag
            .truth_label
            .clone()
            .unwrap_or_else(|| tag.sensor.clone());
        let meta =
            serde_json::json!({ "sensor": tag.sensor, "seq": tag.seq, "stamp_ns": tag.stamp_ns });
        Ok(
            match self.client.push(&id, &label, "scantag run", meta, codes)? {
                Pushed::Added => Written::Stored,
                Pushed::AlreadyThere => Written::Duplicate,
            },
        )
    }

    fn recovery(&self) -> Recovery {
        // The client holds no connection state worth rebuilding.
        Recovery::Retry
    }

    fn finish(self: Box<Self>) -> Result<()> {
        Ok(())
    }
}

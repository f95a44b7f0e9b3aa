//! The `foxglove` sink (#17): a live view of a running pipeline over the
//! Foxglove WebSocket protocol, served by the `foxglove` crate's server
//! (the protocol the Foxglove app, and the robotics tools our users run,
//! speak). Off unless a pipeline names it; loopback unless its `listen`
//! says otherwise.
//!
//! What a viewer gets, per frame (docs/live-view.md):
//!
//! - `/world/points` — the cleaned cloud the model was given before its
//!   normalisation (`foxglove.PointCloud`, frame `world`): a booth's fused
//!   cloud, or the one sensor's cloud moved by its extrinsic;
//! - `/ID/depth`, `/ID/calibration` — each sensor's depth image as it came
//!   in (`foxglove.RawImage` 16UC1 in the sensor's units,
//!   `foxglove.CameraCalibration`), for a booth every member's; the same
//!   messages a recording holds (`recording/messages.rs`);
//! - `/tf` — each sensor's world ← camera extrinsic (`foxglove.FrameTransform`),
//!   sent with every frame so a viewer that connects late places the images;
//! - `/tags` — the tag, JSON, schema `docs/tag.schema.json`.
//!
//! Logging never blocks the pipeline: the server keeps a queue per viewer
//! (`backlog` messages) and a viewer that falls behind loses its oldest
//! messages there, not our frames. Nothing is encoded for a channel nobody
//! subscribes to. The server runs on a one-thread tokio runtime of its own.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use foxglove::messages::{CameraCalibration, FrameTransform, PointCloud, RawImage};
use foxglove::{Channel, ChannelBuilder, Context, RawChannel, Schema, WebSocketServer};

use super::config::FoxgloveSinkConfig;
use super::envelope::Capture;
use super::sink::{Sink, Written};
use super::tag::Tag;
use crate::recording::messages;
use crate::recording::writer::TAG_SCHEMA;
use crate::recording::IDENTITY;
use crate::sensor::depth::Intrinsics;
use crate::sensor::protocol::DepthImage;
use crate::{Error, Result};

/// One sensor's image channels.
struct DepthChannels {
    depth: Channel<RawImage>,
    calibration: Channel<CameraCalibration>,
}

/// The sink: the server, its runtime and the channels made so far.
pub struct FoxgloveSink {
    cfg: FoxgloveSinkConfig,
    ctx: Arc<Context>,
    server: Option<foxglove::WebSocketServerHandle>,
    rt: Option<tokio::runtime::Runtime>,
    points: Channel<PointCloud>,
    tf: Channel<FrameTransform>,
    tags: Arc<RawChannel>,
    sensors: HashMap<String, DepthChannels>,
    frames: u64,
}

impl FoxgloveSink {
    /// Starts the server on `cfg.listen`.
    ///
    /// # Errors
    /// When the runtime cannot start or the address cannot be bound.
    pub fn open(cfg: &FoxgloveSinkConfig) -> Result<FoxgloveSink> {
        let (host, port) = cfg
            .listen
            .rsplit_once(':')
            .and_then(|(h, p)| Some((h.trim_matches(['[', ']']), p.parse::<u16>().ok()?)))
            .ok_or_else(|| {
                Error::invalid(
                    "sink.listen",
                    format!("`{}`: expected HOST:PORT", cfg.listen),
                )
            })?;
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("foxglove")
            .enable_all()
            .build()
            .map_err(|e| Error::invalid("sink", format!("foxglove: starting its runtime: {e}")))?;
        let ctx = Context::new();
        let server = rt
            .block_on(
                WebSocketServer::new()
                    .name("scantag")
                    .context(&ctx)
                    .bind(host, port)
                    .message_backlog_size(cfg.backlog)
                    .tokio_runtime(rt.handle())
                    .start(),
            )
            .map_err(|e| {
                Error::invalid(
                    "sink.listen",
                    format!("foxglove: cannot serve on {}: {e}", cfg.listen),
                )
            })?;
        tracing::info!(
            address = %format!("{host}:{}", server.port()),
            "live view: open ws://{host}:{} in Foxglove", server.port()
        );
        let tags = ChannelBuilder::new("/tags")
            .context(&ctx)
            .message_encoding("json")
            .schema(Schema::new("scantag.Tag", "jsonschema", TAG_SCHEMA))
            .build_raw()
            .map_err(|e| Error::invalid("sink", format!("foxglove: /tags channel: {e}")))?;
        Ok(FoxgloveSink {
            points: ChannelBuilder::new("/world/points").context(&ctx).build(),
            tf: ChannelBuilder::new("/tf").context(&ctx).build(),
            tags,
            cfg: cfg.clone(),
            ctx,
            server: Some(server),
            rt: Some(rt),
            sensors: HashMap::new(),
            frames: 0,
        })
    }

    /// The port the server listens on (the chosen one for port 0).
    pub fn port(&self) -> Option<u16> {
        self.server.as_ref().map(|s| s.port())
    }

    fn depth_channels(&mut self, sensor: &str) -> &DepthChannels {
        let ctx = &self.ctx;
        self.sensors
            .entry(sensor.to_string())
            .or_insert_with(|| DepthChannels {
                depth: ChannelBuilder::new(format!("/{sensor}/depth"))
                    .context(ctx)
                    .build(),
                calibration: ChannelBuilder::new(format!("/{sensor}/calibration"))
                    .context(ctx)
                    .build(),
            })
    }

    /// Sends one sensor's image, calibration and transform.
    fn send_view(
        &mut self,
        sensor: &str,
        t_ns: u64,
        world_from_camera: &[f64; 16],
        image: Option<(&DepthImage, &Intrinsics)>,
    ) {
        if self.tf.has_sinks() {
            self.tf
                .log_with_time(&messages::transform(sensor, t_ns, world_from_camera), t_ns);
        }
        let Some((img, k)) = image.filter(|_| self.cfg.depth) else {
            return;
        };
        let ch = self.depth_channels(sensor);
        if ch.calibration.has_sinks() {
            ch.calibration
                .log_with_time(&messages::calibration(sensor, t_ns, img, k), t_ns);
        }
        if ch.depth.has_sinks() {
            ch.depth
                .log_with_time(&messages::depth_image(sensor, t_ns, img), t_ns);
        }
    }

    /// Waits (up to `wait_for_viewer_ms`) until every channel made so far
    /// has a subscriber.
    fn wait_for_viewer(&self) {
        let deadline = Instant::now() + Duration::from_millis(self.cfg.wait_for_viewer_ms);
        let all = || {
            self.points.has_sinks()
                && self.tf.has_sinks()
                && self.tags.has_sinks()
                && self
                    .sensors
                    .values()
                    .all(|c| c.depth.has_sinks() && c.calibration.has_sinks())
        };
        while !all() {
            if Instant::now() >= deadline {
                tracing::warn!(
                    waited_ms = self.cfg.wait_for_viewer_ms,
                    "live view: no viewer subscribed to every channel; going on"
                );
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Sink for FoxgloveSink {
    fn write(&mut self, tag: &Tag, capture: &Capture) -> Result<Written> {
        let frame = &capture.frame;
        let t = frame.stamp_ns;
        if self.frames == 0 && self.cfg.wait_for_viewer_ms > 0 {
            // Make this frame's channels first so a viewer can see them.
            if self.cfg.depth {
                if frame.depth.is_some() {
                    self.depth_channels(&frame.sensor);
                }
                for m in &frame.member_depth {
                    self.depth_channels(&m.sensor);
                }
            }
            self.wait_for_viewer();
        }
        self.frames += 1;
        if frame.members.is_empty() {
            // One sensor: its image (if it came with one) and where it is
            // (the camera at the world's origin when nothing placed it).
            let image = frame.depth.as_deref().zip(frame.intrinsics.as_ref());
            let m = capture.world_from_camera.unwrap_or(IDENTITY);
            self.send_view(&frame.sensor, t, &m, image);
        }
        for m in &frame.member_depth {
            self.send_view(
                &m.sensor,
                m.stamp_ns,
                &m.world_from_camera,
                Some((&m.depth, &m.intrinsics)),
            );
        }
        if self.points.has_sinks() {
            self.points.log_with_time(
                &messages::cloud(messages::WORLD_FRAME, t, &frame.cloud.points),
                t,
            );
        }
        if self.tags.has_sinks() {
            self.tags.log_with_meta(
                tag.to_json(true).as_bytes(),
                foxglove::PartialMetadata::with_log_time(t),
            );
        }
        Ok(Written::Stored)
    }

    fn finish(mut self: Box<Self>) -> Result<()> {
        if let (Some(server), Some(rt)) = (self.server.take(), self.rt.take()) {
            // What the viewers' queues still hold goes out before the server
            // closes (bounded: the queues drain in well under a second on
            // loopback; `linger_ms` keeps it up longer).
            std::thread::sleep(Duration::from_millis(self.cfg.linger_ms));
            stop(server, rt);
        }
        Ok(())
    }
}

/// Stops the server; a viewer whose socket is full gets `STOP_WAIT` to go.
fn stop(server: foxglove::WebSocketServerHandle, rt: tokio::runtime::Runtime) {
    let done = server.stop();
    if rt
        .block_on(tokio::time::timeout(STOP_WAIT, done.wait()))
        .is_err()
    {
        tracing::warn!("live view: a viewer did not close in time; closing anyway");
    }
    rt.shutdown_timeout(STOP_WAIT);
}

/// How long closing waits for the server's tasks.
const STOP_WAIT: Duration = Duration::from_secs(2);

impl Drop for FoxgloveSink {
    fn drop(&mut self) {
        if let (Some(server), Some(rt)) = (self.server.take(), self.rt.take()) {
            stop(server, rt);
        }
    }
}

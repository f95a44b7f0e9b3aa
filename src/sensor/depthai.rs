//! DepthAI (Luxonis OAK) depth cameras through the `depthai` crate, behind
//! the `depthai` cargo feature (off by default: its build downloads and
//! compiles DepthAI-Core). CI type-checks this file with
//! `cargo check --features depthai-no-native` (bindings only, nothing
//! native built). With a camera:
//!
//! ```sh
//! apt-get install clang libclang-dev cmake        # autocxx + DepthAI-Core build
//! cargo build --release --features depthai         # downloads/builds DepthAI-Core
//! # or, with a local DepthAI-Core install:
//! DEPTHAI_CORE_ROOT=/opt/depthai-core cargo build --release --features depthai
//! scantag record --source 'depthai://?width=640&height=400&fps=30' --out oak.mcap --seconds 10
//! ```
//!
//! The device runs a stereo pair (CAM_B, CAM_C) into a StereoDepth node; its
//! 16-bit depth (millimetres) is unprojected with the intrinsics given in the
//! URL (`fx`, `fy`, `cx`, `cy`; defaults suit an OAK-D at 640×400 — replace
//! them with your unit's calibration). The native handles are not `Send`,
//! so they live on a capture thread that hands frames over a bounded queue.

use std::sync::mpsc::{sync_channel, Receiver};
use std::sync::Arc;
use std::time::Duration;

use super::depth::{unproject, Intrinsics};
use super::protocol::DepthImage;
use super::{SensorFrame, Source, SourceStats};
use crate::{Error, Result};

/// Settings parsed from `depthai://?width=640&height=400&fps=30&id=oak&fx=..&fy=..&cx=..&cy=..`.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthAiConfig {
    /// Depth image width.
    pub width: u32,
    /// Depth image height.
    pub height: u32,
    /// Frame rate, Hz.
    pub fps: f32,
    /// Sensor id.
    pub id: String,
    /// Intrinsics of the depth image (depth unit: 1 mm).
    pub intrinsics: Intrinsics,
}

impl DepthAiConfig {
    /// Parses a `depthai://` URL.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] naming the bad key.
    pub fn from_url(url: &str) -> Result<DepthAiConfig> {
        let rest = url
            .strip_prefix("depthai://")
            .ok_or_else(|| Error::invalid("source", format!("`{url}` is not a depthai:// URL")))?;
        let query = rest.split_once('?').map(|(_, q)| q).unwrap_or("");
        let mut c = DepthAiConfig {
            width: 640,
            height: 400,
            fps: 30.0,
            id: "oak".into(),
            intrinsics: Intrinsics {
                fx: 400.0,
                fy: 400.0,
                cx: 319.5,
                cy: 199.5,
                depth_scale_m: 0.001,
            },
        };
        for (k, v) in super::url_query::pairs(query)? {
            let num = || super::url_query::number(k, v, true).map(|x| x as f32);
            match k {
                "width" => c.width = num()? as u32,
                "height" => c.height = num()? as u32,
                "fps" => c.fps = num()?,
                "id" => c.id = v.into(),
                "fx" => c.intrinsics.fx = num()?,
                "fy" => c.intrinsics.fy = num()?,
                "cx" => c.intrinsics.cx = num()?,
                "cy" => c.intrinsics.cy = num()?,
                other => {
                    return Err(Error::invalid(
                        "source",
                        format!("unknown depthai option `{other}`"),
                    ))
                }
            }
        }
        Ok(c)
    }
}

fn dai(e: depthai::DepthaiError) -> Error {
    Error::io("depthai", std::io::Error::other(e.to_string()))
}

/// Builds the device pipeline and pulls depth frames until the receiver goes.
fn capture(c: DepthAiConfig, tx: std::sync::mpsc::SyncSender<Result<DepthImage>>) -> Result<()> {
    use depthai::camera::{CameraNode, CameraOutputConfig};
    use depthai::common::{CameraBoardSocket, ImageFrameType, ResizeMode};
    use depthai::{Device, Pipeline, StereoDepthNode, StereoPresetMode};

    let device = Device::new().map_err(dai)?;
    let pipeline = Pipeline::new().with_device(&device).build().map_err(dai)?;
    let mono = |socket| -> Result<_> {
        let cam = pipeline.create_with::<CameraNode, _>(socket).map_err(dai)?;
        cam.request_output(CameraOutputConfig {
            size: (c.width, c.height),
            frame_type: Some(ImageFrameType::GRAY8),
            resize_mode: ResizeMode::Crop,
            fps: Some(c.fps),
            enable_undistortion: None,
        })
        .map_err(dai)
    };
    let (left, right) = (
        mono(CameraBoardSocket::CamB)?,
        mono(CameraBoardSocket::CamC)?,
    );
    let stereo = pipeline.create::<StereoDepthNode>().map_err(dai)?;
    stereo.set_default_profile_preset(StereoPresetMode::Robotics);
    stereo.set_left_right_check(true);
    stereo.set_output_size(c.width as i32, c.height as i32);
    left.link_to(stereo.as_node(), Some("left")).map_err(dai)?;
    right
        .link_to(stereo.as_node(), Some("right"))
        .map_err(dai)?;
    let queue = stereo
        .as_node()
        .output("depth")
        .map_err(dai)?
        .create_queue(4, false)
        .map_err(dai)?;
    pipeline.start().map_err(dai)?;
    let mut seq = 0u32;
    let t0 = std::time::Instant::now();
    loop {
        let Some(frame) = queue
            .blocking_next(Some(Duration::from_millis(1000)))
            .map_err(dai)?
        else {
            continue;
        };
        let (w, h) = (frame.width() as u16, frame.height() as u16);
        let bytes = frame.bytes();
        let depth: Vec<u16> = bytes
            .chunks_exact(2)
            .map(|b| u16::from_le_bytes([b[0], b[1]]))
            .collect();
        if depth.len() != w as usize * h as usize {
            continue;
        }
        let img = DepthImage {
            seq,
            device_time_us: t0.elapsed().as_micros() as u64,
            width: w,
            height: h,
            depth,
        };
        seq = seq.wrapping_add(1);
        if tx.send(Ok(img)).is_err() {
            return Ok(());
        }
    }
}

/// A DepthAI depth camera.
pub struct DepthAiSource {
    config: DepthAiConfig,
    rx: Receiver<Result<DepthImage>>,
    stats: SourceStats,
}

impl DepthAiSource {
    /// Opens the first DepthAI device and starts streaming depth.
    ///
    /// # Errors
    /// When the capture thread cannot be started.
    pub fn open(config: DepthAiConfig) -> Result<DepthAiSource> {
        let (tx, rx) = sync_channel(4);
        let c = config.clone();
        std::thread::Builder::new()
            .name("depthai".into())
            .spawn(move || {
                if let Err(e) = capture(c, tx.clone()) {
                    let _ = tx.send(Err(e));
                }
            })
            .map_err(|e| Error::io("depthai", e))?;
        Ok(DepthAiSource {
            config,
            rx,
            stats: SourceStats::default(),
        })
    }
}

impl Source for DepthAiSource {
    fn next_frame(&mut self) -> Result<Option<SensorFrame>> {
        match self.rx.recv() {
            Ok(Ok(img)) => {
                self.stats.frames += 1;
                let k = self.config.intrinsics;
                Ok(Some(SensorFrame {
                    sensor: self.config.id.clone(),
                    seq: img.seq as u64,
                    stamp_ns: img.device_time_us * 1000,
                    width: img.width,
                    height: img.height,
                    cloud: unproject(&img, &k),
                    ground_truth: None,
                    depth: Some(Arc::new(img)),
                    intrinsics: Some(k),
                    members: Vec::new(),
                    member_depth: Vec::new(),
                }))
            }
            Ok(Err(e)) => Err(e),
            Err(_) => Ok(None),
        }
    }

    fn stats(&self) -> SourceStats {
        self.stats
    }

    fn id(&self) -> &str {
        &self.config.id
    }
}

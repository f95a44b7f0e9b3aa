//! Reading recordings: [`ReplaySource`] replays frames (as fast as possible
//! or at recorded pace) through the [`Source`] trait, and [`inspect`]
//! summarises a file. Both read damaged files up to the damage and say
//! where they stopped.

use std::collections::{BTreeMap, HashMap};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver};
use std::sync::Arc;
use std::time::{Duration, Instant};

use foxglove::messages::{PointCloud, RawImage};
use serde::Serialize;

use super::scan::{scan, Event, Message};
use super::SensorMeta;
use crate::error::Location;
use crate::sensor::depth::{unproject, Intrinsics};
use crate::sensor::protocol::DepthImage;
use crate::sensor::{SensorFrame, Source, SourceStats};
use crate::{Error, Result};

fn read_file(path: &Path) -> Result<Vec<u8>> {
    crate::cloud::io::read_input(path, crate::cloud::io::MAX_INPUT_BYTES)
}

/// Sensor metadata records of a file, read until the end or the damage.
fn sensors_of(bytes: &[u8]) -> BTreeMap<String, SensorMeta> {
    let mut out = BTreeMap::new();
    scan(bytes, false, |ev| {
        if let Event::Metadata(m) = ev {
            if m.name == "scantag.sensor" {
                if let Some(meta) = m
                    .metadata
                    .get("sensor")
                    .and_then(|s| serde_json::from_str::<SensorMeta>(s).ok())
                {
                    out.insert(meta.id.clone(), meta);
                }
            }
        }
        ControlFlow::Continue(())
    });
    out
}

fn topic_parts(topic: &str) -> Option<(&str, &str)> {
    let t = topic.strip_prefix('/')?;
    t.rsplit_once('/')
}

type Item = Result<SensorFrame>;

/// Decodes the file's messages into frames, in log-time order of writing.
/// Damaged chunks are skipped (their frames are lost, the rest replayed);
/// when the walk skipped or stopped at damage, the last item says where.
fn decode_loop(
    path: PathBuf,
    bytes: Vec<u8>,
    sensors: BTreeMap<String, SensorMeta>,
    tx: std::sync::mpsc::SyncSender<Item>,
) {
    let mut truth: HashMap<(String, u64), String> = HashMap::new();
    let (mut frames, mut last_ns) = (0u64, 0u64);
    let mut failed = false;
    let report = scan(&bytes, true, |ev| {
        let Event::Message(msg) = ev else {
            return ControlFlow::Continue(());
        };
        match decode_message(&path, &msg, &sensors, &mut truth) {
            Ok(None) => ControlFlow::Continue(()),
            Ok(Some(frame)) => {
                frames += 1;
                last_ns = msg.log_time;
                if tx.send(Ok(frame)).is_err() {
                    failed = true;
                    return ControlFlow::Break(());
                }
                ControlFlow::Continue(())
            }
            Err(e) => {
                let _ = tx.send(Err(e));
                failed = true;
                ControlFlow::Break(())
            }
        }
    });
    if failed {
        return;
    }
    if let Some(d) = report.damage() {
        let _ = tx.send(Err(Error::parse(
            &path,
            Location::Element {
                kind: "frame",
                index: frames as usize,
            },
            format!(
                "recording damaged ({frames} frames replayed, last good capture time {:.3} s): {d}",
                last_ns as f64 * 1e-9
            ),
        )));
    }
}

/// One message as a frame (`None` for topics that are not frames: ground
/// truth is kept for the frame it belongs to).
fn decode_message(
    path: &Path,
    msg: &Message<'_>,
    sensors: &BTreeMap<String, SensorMeta>,
    truth: &mut HashMap<(String, u64), String>,
) -> Result<Option<SensorFrame>> {
    // Where a bad message sits: the channel and its sequence number.
    let bad = |m: String| {
        Error::parse(
            path,
            Location::Element {
                kind: "message",
                index: msg.sequence as usize,
            },
            format!("{}: {m}", msg.channel.topic),
        )
    };
    let Some((sensor, kind)) = topic_parts(&msg.channel.topic) else {
        return Ok(None);
    };
    let seq = msg.sequence as u64;
    let frame = match kind {
        "truth" => {
            truth.insert(
                (sensor.to_string(), seq),
                String::from_utf8_lossy(&msg.data).into_owned(),
            );
            if truth.len() > 256 {
                truth.clear();
            }
            return Ok(None);
        }
        "depth" => {
            let img: RawImage = prost::Message::decode(&msg.data[..])
                .map_err(|e| bad(format!("bad RawImage: {e}")))?;
            let Some(k) = sensors.get(sensor).and_then(|m| m.intrinsics) else {
                return Err(bad(format!("no intrinsics recorded for sensor `{sensor}`")));
            };
            if img.encoding != "16UC1"
                || img.width > u16::MAX as u32
                || img.height > u16::MAX as u32
                || img.data.len() != img.width as usize * img.height as usize * 2
            {
                return Err(bad(format!(
                    "depth image is not 16UC1 {}×{}",
                    img.width, img.height
                )));
            }
            let depth = DepthImage {
                seq: seq as u32,
                device_time_us: msg.log_time / 1000,
                width: img.width as u16,
                height: img.height as u16,
                depth: img
                    .data
                    .chunks_exact(2)
                    .map(|c| u16::from_le_bytes([c[0], c[1]]))
                    .collect(),
            };
            SensorFrame {
                sensor: sensor.to_string(),
                seq,
                stamp_ns: msg.log_time,
                width: depth.width,
                height: depth.height,
                cloud: unproject(&depth, &k),
                ground_truth: truth.remove(&(sensor.to_string(), seq)),
                depth: Some(Arc::new(depth)),
                intrinsics: Some(k),
                members: Vec::new(),
                member_depth: Vec::new(),
            }
        }
        "points" => {
            let pc: PointCloud = prost::Message::decode(&msg.data[..])
                .map_err(|e| bad(format!("bad PointCloud: {e}")))?;
            let offset = |n: &str| {
                pc.fields
                    .iter()
                    .find(|f| f.name == n)
                    .map(|f| f.offset as usize)
            };
            let (Some(ox), Some(oy), Some(oz)) = (offset("x"), offset("y"), offset("z")) else {
                return Err(bad("PointCloud without x/y/z".into()));
            };
            let stride = pc.point_stride as usize;
            let f = |b: &[u8], o: usize| f32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]);
            let points = if stride >= 12 && ox.max(oy).max(oz).saturating_add(4) <= stride {
                pc.data
                    .chunks_exact(stride)
                    .map(|b| [f(b, ox), f(b, oy), f(b, oz)])
                    .collect()
            } else {
                Vec::new()
            };
            SensorFrame {
                sensor: sensor.to_string(),
                seq,
                stamp_ns: msg.log_time,
                width: 0,
                height: 0,
                cloud: crate::cloud::PointCloud::from_points(points),
                ground_truth: truth.remove(&(sensor.to_string(), seq)),
                depth: None,
                intrinsics: None,
                members: Vec::new(),
                member_depth: Vec::new(),
            }
        }
        _ => return Ok(None),
    };
    Ok(Some(frame))
}

/// Replays a recording. Frames are decoded on a helper thread into a small
/// bounded queue (memory stays bounded; replay is lossless, with
/// backpressure).
pub struct ReplaySource {
    rx: Receiver<Item>,
    id: String,
    realtime: bool,
    start: Option<(Instant, u64)>,
    stats: SourceStats,
    sensors: BTreeMap<String, SensorMeta>,
    done: bool,
}

impl ReplaySource {
    /// Opens a recording; `realtime` paces frames by their recorded times.
    ///
    /// # Errors
    /// [`Error::Io`] when the file cannot be read.
    pub fn open(path: &Path, realtime: bool) -> Result<ReplaySource> {
        let bytes = read_file(path)?;
        let sensors = sensors_of(&bytes);
        let (tx, rx) = sync_channel(4);
        let p = path.to_path_buf();
        let metas = sensors.clone();
        std::thread::Builder::new()
            .name("mcap-replay".into())
            .spawn(move || decode_loop(p, bytes, metas, tx))
            .map_err(|e| Error::io(path, e))?;
        Ok(ReplaySource {
            rx,
            id: path.display().to_string(),
            realtime,
            start: None,
            stats: SourceStats::default(),
            sensors,
            done: false,
        })
    }

    /// Sensors declared in the file.
    pub fn sensors(&self) -> &BTreeMap<String, SensorMeta> {
        &self.sensors
    }
}

impl Source for ReplaySource {
    fn next_frame(&mut self) -> Result<Option<SensorFrame>> {
        if self.done {
            return Ok(None);
        }
        match self.rx.recv() {
            Ok(Ok(f)) => {
                if self.realtime {
                    let (t0, s0) = *self.start.get_or_insert((Instant::now(), f.stamp_ns));
                    let due = t0 + Duration::from_nanos(f.stamp_ns.saturating_sub(s0));
                    if let Some(wait) = due.checked_duration_since(Instant::now()) {
                        std::thread::sleep(wait);
                    }
                }
                self.stats.frames += 1;
                Ok(Some(f))
            }
            Ok(Err(e)) => {
                self.done = true;
                Err(e)
            }
            Err(_) => {
                self.done = true;
                Ok(None)
            }
        }
    }

    fn stats(&self) -> SourceStats {
        self.stats
    }

    fn id(&self) -> &str {
        &self.id
    }

    /// The declared extrinsic of a one-sensor recording (a file of several
    /// sensors has no single one).
    fn extrinsic(&self) -> Option<[f64; 16]> {
        let mut declared = self.sensors.values();
        match (declared.next(), declared.next()) {
            (Some(one), None) => Some(one.extrinsic),
            _ => None,
        }
    }
}

/// One channel of [`RecordingInfo`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChannelInfo {
    /// Topic.
    pub topic: String,
    /// Schema name.
    pub schema: String,
    /// Messages.
    pub count: u64,
    /// Mean rate over the span, Hz.
    pub rate_hz: f64,
    /// Gaps longer than twice the median interval.
    pub gaps: u64,
    /// The longest interval, s.
    pub max_gap_s: f64,
}

/// What [`inspect`] reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RecordingInfo {
    /// The file.
    pub path: PathBuf,
    /// Bytes.
    pub bytes: u64,
    /// Sensors declared.
    pub sensors: Vec<SensorMeta>,
    /// Channels with messages.
    pub channels: Vec<ChannelInfo>,
    /// First and last log time, s.
    pub start_s: f64,
    /// Last log time, s.
    pub end_s: f64,
    /// Whether the file ends with a footer (the recorder finished cleanly).
    pub finished: bool,
    /// `None` when the file reads to its end; else where and why it stopped.
    pub damage: Option<String>,
    /// Whether messages were lost: damaged chunks skipped, or the walk
    /// stopped before the data end (a file that merely lacks its footer
    /// loses nothing).
    pub data_lost: bool,
}

/// Summarises a recording: channels, counts, rates, time span, gaps, damage.
///
/// # Errors
/// [`Error::Io`] when the file cannot be read at all.
pub fn inspect(path: &Path) -> Result<RecordingInfo> {
    let bytes = read_file(path)?;
    let sensors = sensors_of(&bytes).into_values().collect();
    let mut per: BTreeMap<String, (String, Vec<u64>)> = BTreeMap::new();
    let report = scan(&bytes, true, |ev| {
        if let Event::Message(m) = ev {
            per.entry(m.channel.topic.clone())
                .or_insert_with(|| (m.channel.schema.clone(), Vec::new()))
                .1
                .push(m.log_time);
        }
        ControlFlow::Continue(())
    });
    let mut damage = report.damage();
    let data_lost = damage.is_some();
    let (mut start, mut end) = (u64::MAX, 0u64);
    let channels = per
        .into_iter()
        .map(|(topic, (schema, mut times))| {
            times.sort_unstable();
            start = start.min(times[0]);
            end = end.max(times[times.len() - 1]);
            let mut d: Vec<u64> = times.windows(2).map(|w| w[1] - w[0]).collect();
            let max_gap = d.iter().copied().max().unwrap_or(0);
            d.sort_unstable();
            let median = d.get(d.len() / 2).copied().unwrap_or(0);
            let gaps = d.iter().filter(|&&x| median > 0 && x > 2 * median).count() as u64;
            let span = (times[times.len() - 1] - times[0]) as f64 * 1e-9;
            ChannelInfo {
                topic,
                schema,
                count: times.len() as u64,
                rate_hz: if span > 0.0 {
                    (times.len() - 1) as f64 / span
                } else {
                    0.0
                },
                gaps,
                max_gap_s: max_gap as f64 * 1e-9,
            }
        })
        .collect::<Vec<_>>();
    let finished = report.finished;
    if !finished && damage.is_none() {
        damage =
            Some("no footer: the recorder did not finish; every complete chunk was read".into());
    }
    Ok(RecordingInfo {
        path: path.to_path_buf(),
        bytes: bytes.len() as u64,
        finished,
        sensors,
        channels,
        start_s: if start == u64::MAX {
            0.0
        } else {
            start as f64 * 1e-9
        },
        end_s: end as f64 * 1e-9,
        damage,
        data_lost,
    })
}

/// Intrinsics recorded for a sensor, if any.
pub fn intrinsics_of(info: &RecordingInfo, sensor: &str) -> Option<Intrinsics> {
    info.sensors
        .iter()
        .find(|s| s.id == sensor)
        .and_then(|s| s.intrinsics)
}

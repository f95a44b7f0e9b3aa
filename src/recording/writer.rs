//! Writing recordings (see the parent module for the layout).

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use foxglove::messages::{CameraCalibration, FrameTransform, PointCloud, RawImage};
use foxglove::Encode;

use super::messages;
use super::{SensorMeta, FLUSH_EVERY};
use crate::sensor::SensorFrame;
use crate::{Error, Result};

/// JSON schema of the ground-truth channel: the published one.
const TRUTH_SCHEMA: &[u8] = include_bytes!("../../docs/ground-truth.schema.json");
/// JSON schema of the tag channel: the published one (#17).
pub(crate) const TAG_SCHEMA: &[u8] = include_bytes!("../../docs/tag.schema.json");

#[derive(Default)]
struct Channels {
    depth: u16,
    calibration: u16,
    points: u16,
    truth: u16,
}

/// An open recording.
pub struct RecordingWriter {
    path: PathBuf,
    mcap: Option<mcap::Writer<BufWriter<File>>>,
    schemas: HashMap<&'static str, u16>,
    sensors: HashMap<String, (Channels, SensorMeta)>,
    tags: Option<u16>,
    /// `/tf`: each sensor's world ← sensor extrinsic as a Foxglove
    /// `FrameTransform` (#17), so a booth's images and clouds line up in one
    /// world frame in Foxglove.
    tf: Option<u16>,
    frames: u64,
    calibrated: HashMap<String, bool>,
}

fn mcap_err(path: &Path, e: mcap::McapError) -> Error {
    Error::io(path, std::io::Error::other(e.to_string()))
}

impl RecordingWriter {
    /// Creates (truncates) `path`. The file is written in place, chunk by
    /// chunk, so an interrupted recording keeps what was flushed.
    ///
    /// # Errors
    /// [`Error::Io`] naming the file.
    pub fn create(path: &Path) -> Result<RecordingWriter> {
        let file = File::create(path).map_err(|e| Error::io(path, e))?;
        let mcap = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("")
            .library(format!("scantag {}", env!("CARGO_PKG_VERSION")))
            // 1 MiB of uncompressed records (two 640×400 depth frames): a
            // damaged chunk (its CRC is checked on read, #14) or a crash
            // loses at most that much.
            .chunk_size(Some(1 << 20))
            .create(BufWriter::new(file))
            .map_err(|e| mcap_err(path, e))?;
        Ok(RecordingWriter {
            path: path.to_path_buf(),
            mcap: Some(mcap),
            schemas: HashMap::new(),
            sensors: HashMap::new(),
            tags: None,
            tf: None,
            frames: 0,
            calibrated: HashMap::new(),
        })
    }

    fn w(&mut self) -> Result<&mut mcap::Writer<BufWriter<File>>> {
        let path = self.path.clone();
        self.mcap
            .as_mut()
            .ok_or_else(|| Error::io(path, std::io::Error::other("recording already finished")))
    }

    fn schema(&mut self, name: &'static str, encoding: &str, data: &[u8]) -> Result<u16> {
        if let Some(&id) = self.schemas.get(name) {
            return Ok(id);
        }
        let path = self.path.clone();
        let id = self
            .w()?
            .add_schema(name, encoding, data)
            .map_err(|e| mcap_err(&path, e))?;
        self.schemas.insert(name, id);
        Ok(id)
    }

    fn proto_schema<T: Encode>(&mut self, name: &'static str) -> Result<u16> {
        let s = T::get_schema()
            .ok_or_else(|| Error::invalid("schema", format!("{name} has no schema")))?;
        self.schema(name, &s.encoding, &s.data)
    }

    /// Declares a sensor: writes its metadata and channels.
    ///
    /// # Errors
    /// [`Error::Io`]; a sensor declared twice is an [`Error::InvalidParameter`].
    pub fn add_sensor(&mut self, meta: SensorMeta) -> Result<()> {
        if self.sensors.contains_key(&meta.id) {
            return Err(Error::invalid(
                "sensor",
                format!("sensor `{}` declared twice", meta.id),
            ));
        }
        let path = self.path.clone();
        let raw = self.proto_schema::<RawImage>("foxglove.RawImage")?;
        let cal = self.proto_schema::<CameraCalibration>("foxglove.CameraCalibration")?;
        let pc = self.proto_schema::<PointCloud>("foxglove.PointCloud")?;
        let truth = self.schema("scantag.GroundTruth", "jsonschema", TRUTH_SCHEMA)?;
        let none = BTreeMap::new();
        let id = meta.id.clone();
        let w = self.w()?;
        let ch = Channels {
            depth: w
                .add_channel(raw, &format!("/{id}/depth"), "protobuf", &none)
                .map_err(|e| mcap_err(&path, e))?,
            calibration: w
                .add_channel(cal, &format!("/{id}/calibration"), "protobuf", &none)
                .map_err(|e| mcap_err(&path, e))?,
            points: w
                .add_channel(pc, &format!("/{id}/points"), "protobuf", &none)
                .map_err(|e| mcap_err(&path, e))?,
            truth: w
                .add_channel(truth, &format!("/{id}/truth"), "json", &none)
                .map_err(|e| mcap_err(&path, e))?,
        };
        let json =
            serde_json::to_string(&meta).map_err(|e| Error::invalid("sensor", e.to_string()))?;
        let mut md = BTreeMap::new();
        md.insert("sensor".to_string(), json);
        w.write_metadata(&mcap::records::Metadata {
            name: "scantag.sensor".into(),
            metadata: md,
        })
        .map_err(|e| mcap_err(&path, e))?;
        self.write_transform(&meta)?;
        self.sensors.insert(id, (ch, meta));
        Ok(())
    }

    /// The sensor's extrinsic on `/tf` (parent `world`, child the sensor id
    /// every one of its messages names), stamped 0: it holds for the whole
    /// recording.
    fn write_transform(&mut self, meta: &SensorMeta) -> Result<()> {
        let ch = match self.tf {
            Some(c) => c,
            None => {
                let s = self.proto_schema::<FrameTransform>("foxglove.FrameTransform")?;
                let path = self.path.clone();
                let c = self
                    .w()?
                    .add_channel(s, "/tf", "protobuf", &BTreeMap::new())
                    .map_err(|e| mcap_err(&path, e))?;
                self.tf = Some(c);
                c
            }
        };
        let msg = messages::transform(&meta.id, 0, &meta.extrinsic);
        self.put(ch, 0, 0, &prost::Message::encode_to_vec(&msg))
    }

    fn put(&mut self, channel: u16, seq: u64, time_ns: u64, data: &[u8]) -> Result<()> {
        let path = self.path.clone();
        self.w()?
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: channel,
                    sequence: seq as u32,
                    log_time: time_ns,
                    publish_time: time_ns,
                },
                data,
            )
            .map_err(|e| mcap_err(&path, e))
    }

    /// Writes one frame (depth image when it has one, else its cloud; truth if known).
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for an undeclared sensor; [`Error::Io`].
    pub fn write_frame(&mut self, f: &SensorFrame) -> Result<()> {
        let Some((ch, _)) = self.sensors.get(&f.sensor) else {
            return Err(Error::invalid(
                "sensor",
                format!("frame from undeclared sensor `{}`", f.sensor),
            ));
        };
        let (depth_ch, cal_ch, points_ch, truth_ch) =
            (ch.depth, ch.calibration, ch.points, ch.truth);
        let t = f.stamp_ns;
        let frame_id = f.sensor.clone();
        if let Some(gt) = &f.ground_truth {
            self.put(truth_ch, f.seq, t, gt.as_bytes())?;
        }
        match (&f.depth, &f.intrinsics) {
            (Some(img), Some(k)) => {
                if !self.calibrated.get(&f.sensor).copied().unwrap_or(false) {
                    let cal = messages::calibration(&frame_id, t, img, k);
                    self.put(cal_ch, f.seq, t, &prost::Message::encode_to_vec(&cal))?;
                    self.calibrated.insert(f.sensor.clone(), true);
                }
                let msg = messages::depth_image(&frame_id, t, img);
                self.put(depth_ch, f.seq, t, &prost::Message::encode_to_vec(&msg))?;
            }
            _ => {
                let msg = messages::cloud(&frame_id, t, &f.cloud.points);
                self.put(points_ch, f.seq, t, &prost::Message::encode_to_vec(&msg))?;
            }
        }
        self.frames += 1;
        if self.frames.is_multiple_of(FLUSH_EVERY) {
            self.flush()?;
        }
        Ok(())
    }

    /// Writes a tag (JSON) on `/tags`.
    ///
    /// # Errors
    /// [`Error::Io`].
    pub fn write_tag(&mut self, seq: u64, time_ns: u64, json: &str) -> Result<()> {
        let ch = match self.tags {
            Some(c) => c,
            None => {
                let s = self.schema("scantag.Tag", "jsonschema", TAG_SCHEMA)?;
                let path = self.path.clone();
                let c = self
                    .w()?
                    .add_channel(s, "/tags", "json", &BTreeMap::new())
                    .map_err(|e| mcap_err(&path, e))?;
                self.tags = Some(c);
                c
            }
        };
        self.put(ch, seq, time_ns, json.as_bytes())
    }

    /// Ends the current chunk and pushes it to disk.
    ///
    /// # Errors
    /// [`Error::Io`].
    pub fn flush(&mut self) -> Result<()> {
        let path = self.path.clone();
        let w = self.w()?;
        w.flush().map_err(|e| mcap_err(&path, e))?;
        // Calibration is repeated after each flush so any chunk-aligned
        // prefix of the file is self-describing.
        self.calibrated.clear();
        Ok(())
    }

    /// Writes the summary and footer and closes the file.
    ///
    /// # Errors
    /// [`Error::Io`].
    pub fn finish(mut self) -> Result<u64> {
        let path = self.path.clone();
        let mut w = self
            .mcap
            .take()
            .ok_or_else(|| Error::io(&path, std::io::Error::other("already finished")))?;
        w.finish().map_err(|e| mcap_err(&path, e))?;
        let buf = w.into_inner();
        let file = buf
            .into_inner()
            .map_err(|e| Error::io(&path, e.into_error()))?;
        file.sync_all().map_err(|e| Error::io(&path, e))?;
        Ok(self.frames)
    }
}

impl Drop for RecordingWriter {
    fn drop(&mut self) {
        // Dropped without finish(): leave a readable file (summary included).
        if let Some(mut w) = self.mcap.take() {
            let _ = w.finish();
        }
    }
}

//! Scanner booths: several sensors at once, each with an extrinsic pose,
//! fused into one cloud per time step. Each source runs on its own thread;
//! frames are matched by time: when every sensor has a frame and their
//! times lie within the tolerance, their clouds are transformed into the
//! world frame and concatenated (in sensor order); otherwise the oldest
//! pending frame is dropped and counted as unmatched.
//!
//! Which time: [`TimeBase::Device`] uses the capture stamps — right for
//! hardware-synchronised sensors and for recordings of them;
//! [`TimeBase::Arrival`] stamps frames on the host as they arrive — right
//! for free-running sensors whose clocks start independently (each device
//! clock starts at its own START). With arrival times a tolerance of about
//! one frame period fuses one set per period.

use std::sync::mpsc::{sync_channel, Receiver};

use super::extrinsic::transform_points;
use super::{SensorFrame, Source, SourceStats};
use crate::cloud::PointCloud;
use crate::{Error, Result};

/// One member of a booth.
pub struct BoothSensor {
    /// The source.
    pub source: Box<dyn Source>,
    /// World ← sensor, row-major.
    pub extrinsic: [f64; 16],
}

/// Which clock frames are matched on (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeBase {
    /// The frames' capture stamps.
    Device,
    /// Host arrival time since the booth started.
    Arrival,
}

enum Msg {
    Frame(usize, Box<SensorFrame>),
    End(usize),
    Failed(usize, String),
}

/// A fused multi-sensor source.
pub struct FusedSource {
    id: String,
    rx: Receiver<Msg>,
    extrinsics: Vec<[f64; 16]>,
    pending: Vec<Option<SensorFrame>>,
    ended: Vec<bool>,
    tolerance_ns: u64,
    seq: u64,
    stats: SourceStats,
    /// Frames dropped because no partner arrived within the tolerance.
    pub unmatched: u64,
}

impl FusedSource {
    /// Starts one reader thread per sensor. `tolerance_ns` is the largest
    /// spread of capture times fused into one step.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for an empty booth.
    pub fn new(
        id: &str,
        sensors: Vec<BoothSensor>,
        tolerance_ns: u64,
        time_base: TimeBase,
    ) -> Result<FusedSource> {
        if sensors.is_empty() {
            return Err(Error::invalid(
                "sensors",
                "a booth needs at least one sensor",
            ));
        }
        let n = sensors.len();
        // Small per-sensor buffering: live sources are already lossy upstream.
        let (tx, rx) = sync_channel(4 * n);
        let mut extrinsics = Vec::with_capacity(n);
        let start = std::time::Instant::now();
        for (i, s) in sensors.into_iter().enumerate() {
            extrinsics.push(s.extrinsic);
            let tx = tx.clone();
            let mut src = s.source;
            std::thread::Builder::new()
                .name(format!("booth-{i}"))
                .spawn(move || loop {
                    let msg = match src.next_frame() {
                        Ok(Some(mut f)) => {
                            if time_base == TimeBase::Arrival {
                                f.stamp_ns = start.elapsed().as_nanos() as u64;
                            }
                            Msg::Frame(i, Box::new(f))
                        }
                        Ok(None) => Msg::End(i),
                        Err(e) => Msg::Failed(i, e.to_string()),
                    };
                    let last = !matches!(msg, Msg::Frame(..));
                    if tx.send(msg).is_err() || last {
                        return;
                    }
                })
                .map_err(|e| Error::io("booth thread", e))?;
        }
        Ok(FusedSource {
            id: id.to_string(),
            rx,
            extrinsics,
            pending: (0..n).map(|_| None).collect(),
            ended: vec![false; n],
            tolerance_ns,
            seq: 0,
            stats: SourceStats::default(),
            unmatched: 0,
        })
    }

    fn try_fuse(&mut self) -> Option<SensorFrame> {
        if self.pending.iter().any(Option::is_none) {
            return None;
        }
        let stamps: Vec<u64> = self.pending.iter().flatten().map(|f| f.stamp_ns).collect();
        let (lo, hi) = (stamps.iter().min().copied()?, stamps.iter().max().copied()?);
        if hi - lo > self.tolerance_ns {
            // Drop the oldest; its partners are newer than it can match.
            let oldest = stamps.iter().position(|&s| s == lo)?;
            self.pending[oldest] = None;
            self.unmatched += 1;
            return None;
        }
        let mut cloud = PointCloud::default();
        let mut truth = None;
        for (i, f) in self.pending.iter_mut().enumerate() {
            let mut f = f.take()?;
            transform_points(&self.extrinsics[i], &mut f.cloud.points);
            cloud.points.extend_from_slice(&f.cloud.points);
            truth = truth.or(f.ground_truth);
        }
        let frame = SensorFrame {
            sensor: self.id.clone(),
            seq: self.seq,
            stamp_ns: lo,
            width: 0,
            height: 0,
            cloud,
            ground_truth: truth,
            depth: None,
            intrinsics: None,
        };
        self.seq += 1;
        self.stats.frames += 1;
        Some(frame)
    }
}

impl Source for FusedSource {
    fn next_frame(&mut self) -> Result<Option<SensorFrame>> {
        loop {
            if let Some(f) = self.try_fuse() {
                return Ok(Some(f));
            }
            // A sensor that ended with nothing pending ends the booth.
            if (0..self.pending.len()).any(|i| self.ended[i] && self.pending[i].is_none()) {
                return Ok(None);
            }
            match self.rx.recv() {
                Ok(Msg::Frame(i, f)) => {
                    if self.pending[i].replace(*f).is_some() {
                        self.unmatched += 1;
                    }
                }
                Ok(Msg::End(i)) => self.ended[i] = true,
                Ok(Msg::Failed(i, e)) => {
                    return Err(Error::Unprocessable {
                        operation: "booth",
                        message: format!("sensor {i} failed: {e}"),
                    })
                }
                Err(_) => return Ok(None),
            }
        }
    }

    fn stats(&self) -> SourceStats {
        self.stats
    }

    fn id(&self) -> &str {
        &self.id
    }
}

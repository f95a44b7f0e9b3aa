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
//!
//! Live, a sensor whose next frame arrives before its partners' replaces its
//! pending one (counted as unmatched): the freshest set wins. In replay
//! ([`FusedSource::lossless`]) the booth takes a sensor's next frame only
//! once its pending one is fused or dropped, and a reader that runs ahead
//! waits (per-sensor channels): every set of a recording is fused, in the
//! same way on every run.

use crossbeam_channel::{bounded, Receiver, Select};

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
    Frame(Box<SensorFrame>),
    End,
    Failed(Error),
}

/// A fused multi-sensor source.
pub struct FusedSource {
    id: String,
    rxs: Vec<Receiver<Msg>>,
    lossless: bool,
    extrinsics: Vec<[f64; 16]>,
    /// Each sensor's id, for its errors.
    sensor_ids: Vec<String>,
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
        let mut extrinsics = Vec::with_capacity(n);
        let mut rxs = Vec::with_capacity(n);
        let mut sensor_ids = Vec::with_capacity(n);
        let start = std::time::Instant::now();
        for (i, s) in sensors.into_iter().enumerate() {
            extrinsics.push(s.extrinsic);
            sensor_ids.push(s.source.id().to_string());
            // Small per-sensor buffering: live sources are already lossy upstream.
            let (tx, rx) = bounded(4);
            rxs.push(rx);
            let mut src = s.source;
            std::thread::Builder::new()
                .name(format!("booth-{i}"))
                .spawn(move || loop {
                    let msg = match src.next_frame() {
                        Ok(Some(mut f)) => {
                            if time_base == TimeBase::Arrival {
                                f.stamp_ns = start.elapsed().as_nanos() as u64;
                            }
                            Msg::Frame(Box::new(f))
                        }
                        Ok(None) => Msg::End,
                        Err(e) => Msg::Failed(e),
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
            rxs,
            lossless: false,
            extrinsics,
            sensor_ids,
            pending: (0..n).map(|_| None).collect(),
            ended: vec![false; n],
            tolerance_ns,
            seq: 0,
            stats: SourceStats::default(),
            unmatched: 0,
        })
    }

    /// Replay semantics (see the module doc): no pending frame is ever
    /// replaced; readers wait instead.
    pub fn lossless(mut self, on: bool) -> FusedSource {
        self.lossless = on;
        self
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
            // Listen to every live sensor, or (lossless) to those with
            // nothing pending.
            let listen: Vec<usize> = (0..self.rxs.len())
                .filter(|&i| !(self.ended[i] || self.lossless && self.pending[i].is_some()))
                .collect();
            if listen.is_empty() {
                return Ok(None);
            }
            let mut sel = Select::new();
            for &i in &listen {
                sel.recv(&self.rxs[i]);
            }
            let op = sel.select();
            let i = listen[op.index()];
            match op.recv(&self.rxs[i]) {
                Ok(Msg::Frame(f)) => {
                    if self.pending[i].replace(*f).is_some() {
                        self.unmatched += 1;
                    }
                }
                Ok(Msg::End) | Err(_) => self.ended[i] = true,
                Ok(Msg::Failed(e)) => {
                    return Err(Error::Sensor {
                        sensor: self.sensor_ids[i].clone(),
                        error: Box::new(e),
                    })
                }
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Frames stamped 0, 33 ms, 66 ms, …, then the end or an error.
    struct Scripted {
        id: String,
        left: u64,
        fail_at_end: bool,
        seq: u64,
    }

    impl Source for Scripted {
        fn next_frame(&mut self) -> Result<Option<SensorFrame>> {
            if self.left == 0 {
                return if self.fail_at_end {
                    Err(Error::Unprocessable {
                        operation: "read",
                        message: "cable pulled".into(),
                    })
                } else {
                    Ok(None)
                };
            }
            self.left -= 1;
            self.seq += 1;
            Ok(Some(SensorFrame {
                sensor: self.id.clone(),
                seq: self.seq,
                stamp_ns: self.seq * 33_000_000,
                width: 0,
                height: 0,
                cloud: PointCloud::from_points(vec![[self.seq as f32, 0.0, 0.0]]),
                ground_truth: None,
                depth: None,
                intrinsics: None,
            }))
        }
        fn stats(&self) -> SourceStats {
            SourceStats::default()
        }
        fn id(&self) -> &str {
            &self.id
        }
    }

    fn booth(fail_second: bool) -> FusedSource {
        let sensor = |id: &str, fail| BoothSensor {
            source: Box::new(Scripted {
                id: id.into(),
                left: 3,
                fail_at_end: fail,
                seq: 0,
            }),
            extrinsic: [
                1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
            ],
        };
        FusedSource::new(
            "booth",
            vec![sensor("front", false), sensor("back", fail_second)],
            5_000_000,
            TimeBase::Device,
        )
        .unwrap()
        .lossless(true)
    }

    #[test]
    fn synchronised_sensors_fuse_frame_by_frame() {
        let mut b = booth(false);
        let mut fused = Vec::new();
        while let Some(f) = b.next_frame().unwrap() {
            fused.push((f.seq, f.stamp_ns, f.cloud.len()));
        }
        assert_eq!(
            fused,
            vec![(0, 33_000_000, 2), (1, 66_000_000, 2), (2, 99_000_000, 2)]
        );
    }

    #[test]
    fn a_failing_sensor_is_named_and_its_error_kept_typed() {
        let mut b = booth(true);
        let mut frames = 0;
        let err = loop {
            match b.next_frame() {
                Ok(Some(_)) => frames += 1,
                Ok(None) => panic!("the failure was lost"),
                Err(e) => break e,
            }
        };
        assert!(frames <= 3);
        match &err {
            Error::Sensor { sensor, error } => {
                assert_eq!(sensor, "back");
                assert!(matches!(
                    **error,
                    Error::Unprocessable {
                        operation: "read",
                        ..
                    }
                ));
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(err.to_string(), "sensor `back`: read: cable pulled");
    }
}

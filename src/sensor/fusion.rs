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

use std::sync::Arc;
use std::time::Instant;

use crossbeam_channel::{bounded, Receiver, Select};

use super::extrinsic::transform_points;
use super::{MemberDepth, MemberStamp, SensorFrame, Source, SourceStats};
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

/// The host clock arrival stamps are read from, ns since some start.
/// Injected so a test can say when frames arrive.
pub trait Clock: Send + Sync {
    /// Now, ns.
    fn now_ns(&self) -> u64;
}

/// Monotonic host time since the booth started.
struct SinceStart(Instant);

impl Clock for SinceStart {
    fn now_ns(&self) -> u64 {
        self.0.elapsed().as_nanos() as u64
    }
}

/// A member's frame and the stamp it is matched on (its capture stamp, or
/// its arrival time on the booth's clock).
struct Pending {
    match_ns: u64,
    frame: SensorFrame,
}

enum Msg {
    Frame(Box<Pending>),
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
    pending: Vec<Option<Pending>>,
    ended: Vec<bool>,
    tolerance_ns: u64,
    seq: u64,
    stats: SourceStats,
    /// Frames dropped because no partner arrived within the tolerance.
    pub unmatched: u64,
}

impl FusedSource {
    /// Starts one reader thread per sensor. `tolerance_ns` is the largest
    /// spread of capture times fused into one step. Arrival times are read
    /// from the host's monotonic clock.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for an empty booth.
    pub fn new(
        id: &str,
        sensors: Vec<BoothSensor>,
        tolerance_ns: u64,
        time_base: TimeBase,
    ) -> Result<FusedSource> {
        let clock = Arc::new(SinceStart(Instant::now()));
        FusedSource::with_clock(id, sensors, tolerance_ns, time_base, clock)
    }

    /// As [`FusedSource::new`], with arrival times read from `clock`.
    ///
    /// # Errors
    /// As [`FusedSource::new`].
    pub fn with_clock(
        id: &str,
        sensors: Vec<BoothSensor>,
        tolerance_ns: u64,
        time_base: TimeBase,
        clock: Arc<dyn Clock>,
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
        for (i, s) in sensors.into_iter().enumerate() {
            extrinsics.push(s.extrinsic);
            sensor_ids.push(s.source.id().to_string());
            // Small per-sensor buffering: live sources are already lossy upstream.
            let (tx, rx) = bounded(4);
            rxs.push(rx);
            let mut src = s.source;
            let clock = clock.clone();
            std::thread::Builder::new()
                .name(format!("booth-{i}"))
                .spawn(move || loop {
                    let msg = match src.next_frame() {
                        Ok(Some(frame)) => {
                            // The capture stamp stays in the frame; the
                            // arrival time is only what it is matched on.
                            let match_ns = match time_base {
                                TimeBase::Arrival => clock.now_ns(),
                                TimeBase::Device => frame.stamp_ns,
                            };
                            Msg::Frame(Box::new(Pending { match_ns, frame }))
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
        let stamps: Vec<u64> = self.pending.iter().flatten().map(|p| p.match_ns).collect();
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
        let mut members = Vec::with_capacity(self.pending.len());
        let mut member_depth = Vec::new();
        for (i, p) in self.pending.iter_mut().enumerate() {
            let mut f = p.take()?.frame;
            transform_points(&self.extrinsics[i], &mut f.cloud.points);
            cloud.points.extend_from_slice(&f.cloud.points);
            truth = truth.or(f.ground_truth);
            if let (Some(depth), Some(intrinsics)) = (f.depth, f.intrinsics) {
                member_depth.push(MemberDepth {
                    sensor: f.sensor.clone(),
                    seq: f.seq,
                    stamp_ns: f.stamp_ns,
                    world_from_camera: self.extrinsics[i],
                    depth,
                    intrinsics,
                });
            }
            members.push(MemberStamp {
                sensor: f.sensor,
                seq: f.seq,
                stamp_ns: f.stamp_ns,
            });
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
            members,
            member_depth,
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
                Ok(Msg::Frame(p)) => {
                    if self.pending[i].replace(*p).is_some() {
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
                members: Vec::new(),
                member_depth: Vec::new(),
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

    /// A host clock that stands still.
    struct Frozen(u64);

    impl Clock for Frozen {
        fn now_ns(&self) -> u64 {
            self.0
        }
    }

    #[test]
    fn arrival_fusion_keeps_every_members_capture_stamp() {
        // Device clocks 10 s apart: matched on device time nothing fuses;
        // on (frozen) arrival time every set does, stamped on the booth's
        // clock, each member keeping its own seq and capture stamp.
        let sensor = |id: &str, offset_s: u64| BoothSensor {
            source: Box::new(Offset {
                inner: Scripted {
                    id: id.into(),
                    left: 3,
                    fail_at_end: false,
                    seq: 0,
                },
                offset_ns: offset_s * 1_000_000_000,
            }),
            extrinsic: [
                1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
            ],
        };
        let run = |tb| {
            let mut b = FusedSource::with_clock(
                "booth",
                vec![sensor("front", 0), sensor("back", 10)],
                5_000_000,
                tb,
                Arc::new(Frozen(7)),
            )
            .unwrap()
            .lossless(true);
            let mut fused = Vec::new();
            while let Some(f) = b.next_frame().unwrap() {
                fused.push(f);
            }
            (fused, b.unmatched)
        };
        let (fused, unmatched) = run(TimeBase::Device);
        assert!(fused.is_empty());
        assert_eq!(unmatched, 3);
        let (fused, _) = run(TimeBase::Arrival);
        assert_eq!(fused.len(), 3);
        for (k, f) in fused.iter().enumerate() {
            let n = k as u64 + 1;
            assert_eq!(f.stamp_ns, 7);
            assert_eq!(
                f.members,
                vec![
                    MemberStamp {
                        sensor: "front".into(),
                        seq: n,
                        stamp_ns: n * 33_000_000
                    },
                    MemberStamp {
                        sensor: "back".into(),
                        seq: n,
                        stamp_ns: 10_000_000_000 + n * 33_000_000
                    },
                ]
            );
        }
    }

    /// A source whose device clock starts `offset_ns` later.
    struct Offset {
        inner: Scripted,
        offset_ns: u64,
    }

    impl Source for Offset {
        fn next_frame(&mut self) -> Result<Option<SensorFrame>> {
            let f = self.inner.next_frame()?;
            Ok(f.map(|mut f| {
                f.stamp_ns += self.offset_ns;
                f
            }))
        }
        fn stats(&self) -> SourceStats {
            SourceStats::default()
        }
        fn id(&self) -> &str {
            self.inner.id()
        }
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

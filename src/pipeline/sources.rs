//! Opening what a pipeline's `[[source]]`s name: one [`SourceSpec`] → one
//! [`Source`]; one source with an extrinsic is moved into the world frame,
//! several are fused into a booth.

use super::config::{Mode, PipelineConfig};
use crate::recording::{ReplaySource, IDENTITY};
use crate::sensor::fusion::{BoothSensor, FusedSource, TimeBase};
use crate::sensor::{Source, SourceSpec, SourceStats};
use crate::Result;

/// Opens the source a spec names.
///
/// # Errors
/// The source's own open error (device, handshake, file).
pub fn open_source(spec: &SourceSpec) -> Result<Box<dyn Source>> {
    Ok(match spec {
        SourceSpec::Serial(c) => Box::new(crate::sensor::serial::SerialSource::open(c.clone())?),
        #[cfg(any(feature = "depthai", feature = "depthai-no-native"))]
        SourceSpec::DepthAi(c) => Box::new(crate::sensor::depthai::DepthAiSource::open(c.clone())?),
        SourceSpec::Replay { path, realtime } => Box::new(ReplaySource::open(path, *realtime)?),
    })
}

/// One sensor with an extrinsic: its clouds moved into the world frame
/// (where the model's height axis is Z), as a booth does for each of its sensors.
struct WorldFrame {
    inner: Box<dyn Source>,
    extrinsic: [f64; 16],
}

impl Source for WorldFrame {
    fn next_frame(&mut self) -> Result<Option<crate::sensor::SensorFrame>> {
        let mut f = self.inner.next_frame()?;
        // Identity moves nothing; skipping it keeps every bit (and −0.0) as read.
        if let Some(f) = f.as_mut().filter(|_| self.extrinsic != IDENTITY) {
            crate::sensor::extrinsic::transform_points(&self.extrinsic, &mut f.cloud.points);
        }
        Ok(f)
    }
    fn stats(&self) -> SourceStats {
        self.inner.stats()
    }
    fn id(&self) -> &str {
        self.inner.id()
    }
    fn extrinsic(&self) -> Option<[f64; 16]> {
        Some(self.extrinsic)
    }
}

/// A lone source moved into the world frame by `file_extrinsic` (a pipeline
/// file's), else by the extrinsic the source declares; unchanged when
/// neither says.
pub fn in_world_frame(
    inner: Box<dyn Source>,
    file_extrinsic: Option<[f64; 16]>,
) -> Box<dyn Source> {
    // Wrapped whenever an extrinsic applies, so `extrinsic()` reports the
    // one applied (the file's override, not the recording's) to the sinks.
    match file_extrinsic.or_else(|| inner.extrinsic()) {
        Some(extrinsic) => Box::new(WorldFrame { inner, extrinsic }),
        None => inner,
    }
}

/// The pipeline's sources, opened: a lone one moved into the world frame by
/// its extrinsic — the file's, else the one its recording declares — and
/// several fused into a booth (each moved by its own). The extrinsic is
/// applied here and nowhere else in the pipeline.
///
/// # Errors
/// A source's open error, or a booth that cannot be built.
pub fn open_sources(cfg: &PipelineConfig) -> Result<Box<dyn Source>> {
    if let [one] = cfg.sources.as_slice() {
        return Ok(in_world_frame(open_source(&one.spec)?, one.extrinsic));
    }
    let sensors = cfg
        .sources
        .iter()
        .map(|s| {
            let source = open_source(&s.spec)?;
            let extrinsic = s
                .extrinsic
                .or_else(|| source.extrinsic())
                .unwrap_or(IDENTITY);
            Ok(BoothSensor { source, extrinsic })
        })
        .collect::<Result<Vec<_>>>()?;
    let tb = if cfg.fusion_arrival {
        TimeBase::Arrival
    } else {
        TimeBase::Device
    };
    Ok(Box::new(
        FusedSource::new("booth", sensors, cfg.fusion_tolerance_ns, tb)?
            .lossless(cfg.mode == Mode::Replay),
    ))
}

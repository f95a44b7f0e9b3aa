//! The actor pipeline: source → preprocess → encode → retrieve → sinks, each
//! on its own thread, joined by bounded crossbeam channels. Live mode drops
//! the oldest queued frame when a stage is behind (counted per stage);
//! replay mode blocks (lossless, with backpressure). Every frame carries its
//! sensor, sequence number and capture time to its tag, with per-stage
//! latencies.

use std::collections::BTreeMap;
use std::io::Write;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crossbeam_channel::{bounded, Receiver, Sender, TrySendError};
use serde::Serialize;

use super::config::{Mode, PipelineConfig, SinkConfig};
use crate::cloud::PointCloud;
use crate::gallery::{store, Match};
use crate::model::{Codes, Encoder};
use crate::preprocess::Steps;
use crate::sensor::fusion::{BoothSensor, FusedSource, TimeBase};
use crate::sensor::{open_source, SensorFrame, Source};
use crate::{Error, Result};

/// Per-stage latencies of one frame, ms.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Timing {
    /// Preprocessing.
    pub preprocess_ms: f64,
    /// Encoding.
    pub encode_ms: f64,
    /// Gallery lookups.
    pub retrieve_ms: f64,
    /// From leaving the source to reaching the sinks.
    pub total_ms: f64,
}

/// One tag: what the pipeline says about one frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Tag {
    /// Sensor (or booth) id.
    pub sensor: String,
    /// Sequence number.
    pub seq: u64,
    /// Capture time, ns.
    pub stamp_ns: u64,
    /// Points received.
    pub points_in: usize,
    /// Points after preprocessing (before the model's resampling).
    pub points_out: usize,
    /// z_R, z_E, z_I means.
    pub z_r: Vec<f32>,
    /// Pose code.
    pub z_e: Vec<f32>,
    /// Shape code.
    pub z_i: Vec<f32>,
    /// Top-k gallery matches per space.
    pub matches: BTreeMap<String, Vec<Match>>,
    /// Ground-truth label, when the source knows it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub truth_label: Option<String>,
    /// Latencies (left out with `no_timing`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub timing: Option<Timing>,
}

struct Work {
    frame: SensorFrame,
    start: Instant,
    points_in: usize,
    codes: Option<Codes>,
    matches: BTreeMap<String, Vec<Match>>,
    timing: Timing,
}

/// Counters of one stage.
#[derive(Debug, Default)]
pub struct StageCounters {
    /// Frames handled.
    pub processed: AtomicU64,
    /// Frames dropped at this stage's input (live mode).
    pub dropped: AtomicU64,
    /// Frames that failed in this stage (skipped).
    pub failed: AtomicU64,
}

/// Counters of every stage, shared with the status line.
#[derive(Debug, Default)]
pub struct Counters {
    /// Source → preprocess.
    pub preprocess: StageCounters,
    /// → encode.
    pub encode: StageCounters,
    /// → retrieve.
    pub retrieve: StageCounters,
    /// → sinks.
    pub sink: StageCounters,
    /// Frames the source produced.
    pub frames_in: AtomicU64,
}

/// What a run did.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    /// Frames from the source.
    pub frames_in: u64,
    /// Tags written.
    pub tags: u64,
    /// Dropped per stage (live mode).
    pub dropped: BTreeMap<String, u64>,
    /// Failed per stage.
    pub failed: BTreeMap<String, u64>,
    /// End-to-end latency percentiles, ms.
    pub latency_p50_ms: f64,
    /// 99th percentile.
    pub latency_p99_ms: f64,
    /// Wall time, s.
    pub seconds: f64,
    /// Tags per second.
    pub fps: f64,
    /// Why the source ended, if it failed.
    pub source_error: Option<String>,
}

fn send(
    tx: &Sender<Work>,
    rx_for_drop: &Receiver<Work>,
    w: Work,
    mode: Mode,
    c: &StageCounters,
) -> bool {
    match mode {
        Mode::Replay => tx.send(w).is_ok(),
        Mode::Live => {
            let mut w = w;
            loop {
                match tx.try_send(w) {
                    Ok(()) => return true,
                    Err(TrySendError::Disconnected(_)) => return false,
                    Err(TrySendError::Full(back)) => {
                        // Drop the oldest queued frame to make room for the newest.
                        if rx_for_drop.try_recv().is_ok() {
                            c.dropped.fetch_add(1, Ordering::Relaxed);
                        }
                        w = back;
                    }
                }
            }
        }
    }
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

fn open_sources(cfg: &PipelineConfig) -> Result<Box<dyn Source>> {
    if cfg.sources.len() == 1 {
        return open_source(&cfg.sources[0].url);
    }
    let sensors = cfg
        .sources
        .iter()
        .map(|s| {
            Ok(BoothSensor {
                source: open_source(&s.url)?,
                extrinsic: s.extrinsic.unwrap_or(crate::recording::IDENTITY),
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let tb = if cfg.fusion_arrival {
        TimeBase::Arrival
    } else {
        TimeBase::Device
    };
    Ok(Box::new(FusedSource::new(
        "booth",
        sensors,
        cfg.fusion_tolerance_ns,
        tb,
    )?))
}

/// Runs a pipeline until the source ends, `max_frames` tags are written, or
/// `stop` is set; flushes the sinks and returns the summary.
///
/// # Errors
/// Setup failures (model, gallery, sink files, opening the source). Errors
/// while running are counted and reported in the summary.
pub fn run(cfg: &PipelineConfig, stop: Arc<AtomicBool>, status: bool) -> Result<RunSummary> {
    let t0 = Instant::now();
    let encoder = Encoder::load(&cfg.model)?;
    let mut gallery = match &cfg.gallery {
        Some(g) => Some(store::load(&g.path)?),
        None => None,
    };
    if let Some(g) = gallery.as_mut() {
        g.build_indexes();
    }
    let mut source = open_sources(cfg)?;
    let counters = Arc::new(Counters::default());
    let (tx_pre, rx_pre) = bounded::<Work>(cfg.queue);
    let (tx_enc, rx_enc) = bounded::<Work>(cfg.queue);
    let (tx_ret, rx_ret) = bounded::<Work>(cfg.queue);
    let (tx_sink, rx_sink) = bounded::<Work>(cfg.queue);
    let mode = cfg.mode;
    let source_error = Arc::new(Mutex::new(None::<String>));
    let latencies = Arc::new(Mutex::new(Vec::<f64>::new()));
    let tags = Arc::new(AtomicU64::new(0));
    std::thread::scope(|s| -> Result<()> {
        // Source.
        {
            let (tx, rxd, c, stop, err) = (
                tx_pre,
                rx_pre.clone(),
                counters.clone(),
                stop.clone(),
                source_error.clone(),
            );
            let max = cfg.max_frames;
            s.spawn(move || {
                let mut n = 0u64;
                while !stop.load(Ordering::Relaxed) && max.is_none_or(|m| n < m) {
                    match source.next_frame() {
                        Ok(Some(frame)) => {
                            n += 1;
                            c.frames_in.fetch_add(1, Ordering::Relaxed);
                            let w = Work {
                                points_in: frame.cloud.len(),
                                frame,
                                start: Instant::now(),
                                codes: None,
                                matches: BTreeMap::new(),
                                timing: Timing::default(),
                            };
                            if !send(&tx, &rxd, w, mode, &c.preprocess) {
                                break;
                            }
                        }
                        Ok(None) => break,
                        Err(e) => {
                            tracing::error!(error = %e, "source failed");
                            if let Ok(mut g) = err.lock() {
                                *g = Some(e.to_string());
                            }
                            break;
                        }
                    }
                }
            });
        }
        // Preprocess.
        {
            let steps = Steps {
                crop: cfg.crop,
                voxel: cfg.voxel,
                outliers: cfg.outliers,
                ..Default::default()
            };
            let (rx, tx, rxd, c) = (rx_pre, tx_enc, rx_enc.clone(), counters.clone());
            s.spawn(move || {
                for mut w in rx {
                    let _span = tracing::debug_span!("preprocess", seq = w.frame.seq, sensor = %w.frame.sensor).entered();
                    let t = Instant::now();
                    match steps.run(&w.frame.cloud) {
                        Ok((cloud, _)) if !cloud.is_empty() => w.frame.cloud = cloud,
                        Ok(_) => {
                            c.preprocess.failed.fetch_add(1, Ordering::Relaxed);
                            continue;
                        }
                        Err(e) => {
                            tracing::warn!(error = %e, seq = w.frame.seq, "preprocess failed");
                            c.preprocess.failed.fetch_add(1, Ordering::Relaxed);
                            continue;
                        }
                    }
                    w.timing.preprocess_ms = ms(t.elapsed());
                    c.preprocess.processed.fetch_add(1, Ordering::Relaxed);
                    if !send(&tx, &rxd, w, mode, &c.encode) {
                        break;
                    }
                }
            });
        }
        // Encode.
        {
            let (rx, tx, rxd, c, enc) =
                (rx_enc, tx_ret, rx_ret.clone(), counters.clone(), &encoder);
            let delay = Duration::from_millis(cfg.encoder_delay_ms);
            s.spawn(move || {
                for mut w in rx {
                    let _span = tracing::debug_span!("encode", seq = w.frame.seq).entered();
                    let t = Instant::now();
                    if !delay.is_zero() {
                        std::thread::sleep(delay);
                    }
                    // Seeded by the sequence number: replays resample identically.
                    match enc.encode_cloud(&w.frame.cloud, w.frame.seq) {
                        Ok((codes, _)) => w.codes = Some(codes),
                        Err(e) => {
                            tracing::warn!(error = %e, seq = w.frame.seq, "encode failed");
                            c.encode.failed.fetch_add(1, Ordering::Relaxed);
                            continue;
                        }
                    }
                    w.timing.encode_ms = ms(t.elapsed());
                    c.encode.processed.fetch_add(1, Ordering::Relaxed);
                    if !send(&tx, &rxd, w, mode, &c.retrieve) {
                        break;
                    }
                }
            });
        }
        // Retrieve.
        {
            let (rx, tx, rxd, c) = (rx_ret, tx_sink, rx_sink.clone(), counters.clone());
            let spec = cfg.gallery.clone();
            let mut gallery = gallery;
            s.spawn(move || {
                for mut w in rx {
                    let t = Instant::now();
                    if let (Some(g), Some(spec), Some(codes)) = (gallery.as_mut(), &spec, &w.codes)
                    {
                        for &space in &spec.spaces {
                            match g.query(space, &space.vector(codes), spec.k) {
                                Ok(mut m) => {
                                    // Tags carry id, label and distance; metadata stays in the gallery.
                                    m.iter_mut()
                                        .for_each(|x| x.metadata = serde_json::Value::Null);
                                    w.matches.insert(format!("{space:?}").to_lowercase(), m);
                                }
                                Err(e) => {
                                    tracing::warn!(error = %e, "gallery query failed");
                                    c.retrieve.failed.fetch_add(1, Ordering::Relaxed);
                                }
                            }
                        }
                    }
                    w.timing.retrieve_ms = ms(t.elapsed());
                    c.retrieve.processed.fetch_add(1, Ordering::Relaxed);
                    if !send(&tx, &rxd, w, mode, &c.sink) {
                        break;
                    }
                }
            });
        }
        // Status line.
        if status {
            let (c, stop2) = (counters.clone(), stop.clone());
            let tags2 = tags.clone();
            s.spawn(move || {
                let mut last = (Instant::now(), 0u64);
                while !stop2.load(Ordering::Relaxed) {
                    std::thread::sleep(Duration::from_millis(1000));
                    let n = tags2.load(Ordering::Relaxed);
                    let fps = (n - last.1) as f64 / last.0.elapsed().as_secs_f64();
                    last = (Instant::now(), n);
                    let d = |s: &StageCounters| s.dropped.load(Ordering::Relaxed);
                    eprint!(
                        "\r{n} tags, {fps:.1} fps, drops pre/enc/ret/sink {}/{}/{}/{}   ",
                        d(&c.preprocess),
                        d(&c.encode),
                        d(&c.retrieve),
                        d(&c.sink)
                    );
                }
            });
        }
        // Sinks (this thread).
        let mut jsonl: Vec<(Box<dyn Write>, bool)> = Vec::new();
        let mut mcap: Vec<crate::recording::RecordingWriter> = Vec::new();
        for sc in &cfg.sinks {
            match sc {
                SinkConfig::Jsonl { path, no_timing } => {
                    let w: Box<dyn Write> = if path.as_os_str() == "-" {
                        Box::new(std::io::BufWriter::new(std::io::stdout()))
                    } else {
                        Box::new(std::io::BufWriter::new(
                            std::fs::File::create(path).map_err(|e| Error::io(path, e))?,
                        ))
                    };
                    jsonl.push((w, *no_timing));
                }
                SinkConfig::Mcap { path } => {
                    mcap.push(crate::recording::RecordingWriter::create(path)?)
                }
            }
        }
        let mut declared = std::collections::HashSet::new();
        for w in rx_sink {
            let Some(codes) = &w.codes else { continue };
            let mut timing = w.timing.clone();
            timing.total_ms = ms(w.start.elapsed());
            let truth_label = w
                .frame
                .ground_truth
                .as_deref()
                .and_then(|t| serde_json::from_str::<serde_json::Value>(t).ok())
                .and_then(|v| v.get("label").and_then(|l| l.as_str()).map(str::to_string));
            let mut tag = Tag {
                sensor: w.frame.sensor.clone(),
                seq: w.frame.seq,
                stamp_ns: w.frame.stamp_ns,
                points_in: w.points_in,
                points_out: w.frame.cloud.len(),
                z_r: codes.z_r.clone(),
                z_e: codes.z_e.clone(),
                z_i: codes.z_i.clone(),
                matches: w.matches,
                truth_label,
                timing: Some(timing.clone()),
            };
            for (out, no_timing) in jsonl.iter_mut() {
                let t = if *no_timing { tag.timing.take() } else { None };
                let line = serde_json::to_string(&tag).unwrap_or_default();
                if t.is_some() {
                    tag.timing = t;
                }
                if writeln!(out, "{line}").is_err() {
                    counters.sink.failed.fetch_add(1, Ordering::Relaxed);
                }
            }
            for m in mcap.iter_mut() {
                if declared.insert(w.frame.sensor.clone()) {
                    let _ = m.add_sensor(crate::recording::SensorMeta {
                        id: w.frame.sensor.clone(),
                        extrinsic: crate::recording::IDENTITY,
                        intrinsics: w.frame.intrinsics,
                    });
                }
                let mut f = w.frame.clone();
                f.cloud = PointCloud::default();
                let ok = m.write_frame(&f).is_ok()
                    && m.write_tag(
                        w.frame.seq,
                        w.frame.stamp_ns,
                        &serde_json::to_string(&tag).unwrap_or_default(),
                    )
                    .is_ok();
                if !ok {
                    counters.sink.failed.fetch_add(1, Ordering::Relaxed);
                }
            }
            if let Ok(mut l) = latencies.lock() {
                if l.len() < 1_000_000 {
                    l.push(timing.total_ms);
                }
            }
            counters.sink.processed.fetch_add(1, Ordering::Relaxed);
            tags.fetch_add(1, Ordering::Relaxed);
        }
        for (mut out, _) in jsonl {
            let _ = out.flush();
        }
        for m in mcap {
            m.finish()?;
        }
        stop.store(true, Ordering::Relaxed);
        Ok(())
    })?;
    if status {
        eprintln!();
    }
    let mut l = latencies.lock().map(|l| l.clone()).unwrap_or_default();
    l.sort_by(f64::total_cmp);
    let pct = |p: f64| {
        if l.is_empty() {
            0.0
        } else {
            l[((l.len() - 1) as f64 * p).round() as usize]
        }
    };
    let c = &counters;
    let per = |f: &dyn Fn(&StageCounters) -> u64| -> BTreeMap<String, u64> {
        [
            ("preprocess", &c.preprocess),
            ("encode", &c.encode),
            ("retrieve", &c.retrieve),
            ("sink", &c.sink),
        ]
        .into_iter()
        .map(|(n, s)| (n.to_string(), f(s)))
        .collect()
    };
    let seconds = t0.elapsed().as_secs_f64();
    let n = tags.load(Ordering::Relaxed);
    Ok(RunSummary {
        frames_in: c.frames_in.load(Ordering::Relaxed),
        tags: n,
        dropped: per(&|s| s.dropped.load(Ordering::Relaxed)),
        failed: per(&|s| s.failed.load(Ordering::Relaxed)),
        latency_p50_ms: pct(0.5),
        latency_p99_ms: pct(0.99),
        seconds,
        fps: n as f64 / seconds.max(1e-9),
        source_error: source_error.lock().ok().and_then(|g| g.clone()),
    })
}

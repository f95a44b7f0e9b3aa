//! What a run counts: frames in, per-stage processed / dropped / failed
//! frames with latency histograms (bounded memory: HDR histograms, not
//! sample lists), restarts, and the summary and status line made of them.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

use hdrhistogram::Histogram;
use serde::Serialize;

use crate::sensor::SourceStats;

/// Latencies of one stage, µs resolution, 1 µs … 10 min, 3 significant digits.
#[derive(Debug)]
pub struct Latency(Mutex<Option<Histogram<u64>>>);

impl Default for Latency {
    fn default() -> Self {
        // The bounds are constants hdrhistogram accepts, so this is always Some.
        Latency(Mutex::new(
            Histogram::new_with_bounds(1, 600_000_000, 3).ok(),
        ))
    }
}

impl Latency {
    /// Records one latency, ms.
    pub fn record_ms(&self, ms: f64) {
        if let Ok(mut g) = self.0.lock() {
            if let Some(h) = g.as_mut() {
                h.saturating_record((ms * 1e3).max(1.0) as u64);
            }
        }
    }

    /// The `q` quantile, ms (0 when nothing was recorded).
    pub fn quantile_ms(&self, q: f64) -> f64 {
        match self.0.lock().ok().as_deref() {
            Some(Some(h)) if !h.is_empty() => h.value_at_quantile(q) as f64 / 1e3,
            _ => 0.0,
        }
    }
}

/// Counters of one stage.
#[derive(Debug, Default)]
pub struct StageCounters {
    /// Frames handled.
    pub processed: AtomicU64,
    /// Frames dropped at this stage's input (live mode: oldest first).
    pub dropped: AtomicU64,
    /// Frames that failed in this stage (skipped).
    pub failed: AtomicU64,
    /// Time spent on each frame in this stage.
    pub latency: Latency,
    /// CPU time of the stage's thread over the run, ns (0 where the
    /// platform does not say; see [`thread_cpu_ns`]).
    pub cpu_ns: AtomicU64,
}

/// CPU time the calling thread has used, ns: the first field of Linux's
/// `/proc/thread-self/schedstat` (time on a CPU, from the scheduler).
/// `None` elsewhere. Read once per stage at the end of a run (#16 item 5:
/// what a stage costs on one core, apart from what it waited).
pub fn thread_cpu_ns() -> Option<u64> {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// The stages, in pipeline order, as named in summaries.
pub const STAGES: [&str; 4] = ["preprocess", "encode", "retrieve", "sink"];

/// Which stage: the key of its counters and of its latency in the tag.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StageId {
    /// Crop, voxel grid, outliers, the model's resampling and normalisation.
    Preprocess,
    /// The encoder.
    Encode,
    /// Gallery lookups.
    Retrieve,
    /// Every sink.
    Sink,
}

impl StageId {
    /// Its name in summaries, spans and the status line (one of [`STAGES`]).
    pub fn name(self) -> &'static str {
        STAGES[self as usize]
    }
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
    /// Tags written (every sink got them).
    pub tags: AtomicU64,
    /// Source → sinks latency of each tag.
    pub total: Latency,
    /// Source reopenings (`on_failure = "restart"`).
    pub source_restarts: AtomicU64,
    /// Sink reopenings.
    pub sink_restarts: AtomicU64,
    /// Tags a daemon sink already had (replays pushed twice).
    pub sink_duplicates: AtomicU64,
    /// Tags a buffering sink dropped (a `nats` sink's full buffer in a live
    /// pipeline, or what it could not deliver by the end of the run).
    pub sink_dropped: AtomicU64,
    /// Gallery lookups that failed (the tag went out without that space).
    pub lookup_failures: AtomicU64,
}

impl Counters {
    /// The counters of a stage.
    pub fn get(&self, id: StageId) -> &StageCounters {
        match id {
            StageId::Preprocess => &self.preprocess,
            StageId::Encode => &self.encode,
            StageId::Retrieve => &self.retrieve,
            StageId::Sink => &self.sink,
        }
    }

    /// The counters of a stage by its [`STAGES`] name.
    pub fn stage(&self, name: &str) -> Option<&StageCounters> {
        Some(match name {
            "preprocess" => &self.preprocess,
            "encode" => &self.encode,
            "retrieve" => &self.retrieve,
            "sink" => &self.sink,
            _ => return None,
        })
    }

    /// One status line: tags, fps, drops and p50/p99 per stage.
    pub fn status_line(&self, fps: f64) -> String {
        let mut s = format!("{} tags {fps:.1} fps |", self.tags.load(Ordering::Relaxed));
        for name in STAGES {
            if let Some(c) = self.stage(name) {
                s.push_str(&format!(
                    " {name} {:.1}/{:.1} ms drop {}",
                    c.latency.quantile_ms(0.5),
                    c.latency.quantile_ms(0.99),
                    c.dropped.load(Ordering::Relaxed)
                ));
            }
        }
        s
    }
}

/// One stage in the summary.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct StageSummary {
    /// Frames handled.
    pub processed: u64,
    /// Frames dropped at its input.
    pub dropped: u64,
    /// Frames that failed in it.
    pub failed: u64,
    /// Median time per frame, ms.
    pub p50_ms: f64,
    /// 99th percentile, ms.
    pub p99_ms: f64,
    /// CPU time of the stage's thread per frame it handled, ms (`None`
    /// where the platform does not report thread CPU time).
    pub cpu_ms_per_frame: Option<f64>,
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
    /// Per-stage counts and latencies.
    pub stages: BTreeMap<String, StageSummary>,
    /// End-to-end latency percentiles, ms.
    pub latency_p50_ms: f64,
    /// 99th percentile.
    pub latency_p99_ms: f64,
    /// Wall time, s.
    pub seconds: f64,
    /// Tags per second.
    pub fps: f64,
    /// The source's counters (bad frames, gaps, reconnects, stalls), summed
    /// over restarts.
    pub source: SourceStats,
    /// Source reopenings.
    pub source_restarts: u64,
    /// Sink reopenings.
    pub sink_restarts: u64,
    /// Tags a daemon sink already had.
    pub sink_duplicates: u64,
    /// Tags a buffering sink dropped (counted, never silent).
    pub sink_dropped: u64,
    /// Gallery lookups that failed (tags without that space's matches).
    pub lookup_failures: u64,
    /// Why the source ended, if it failed.
    pub source_error: Option<String>,
    /// Why a sink gave up, if one did.
    pub sink_error: Option<String>,
    /// Peak resident memory of the process, KiB (Linux `VmHWM`).
    pub peak_rss_kib: Option<u64>,
    /// CPU time of the whole process so far, s (Linux `/proc/self/stat`
    /// user + system, 10 ms ticks): with the stages' own figures, what the
    /// rest (source decoding, helper threads, setup) costs.
    pub process_cpu_s: Option<f64>,
}

/// User + system CPU time of this process, s (Linux; `None` elsewhere).
/// Assumes the usual 100 ticks per second of `/proc`.
pub fn process_cpu_s() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are the
    // 14th and 15th fields of the line, the 12th and 13th after it.
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    Some(ticks as f64 / 100.0)
}

impl RunSummary {
    /// Builds the summary from the counters.
    pub fn of(c: &Counters, seconds: f64, source: SourceStats) -> RunSummary {
        let stages: BTreeMap<String, StageSummary> = STAGES
            .iter()
            .filter_map(|&n| c.stage(n).map(|s| (n, s)))
            .map(|(n, s)| {
                (
                    n.to_string(),
                    StageSummary {
                        processed: s.processed.load(Ordering::Relaxed),
                        dropped: s.dropped.load(Ordering::Relaxed),
                        failed: s.failed.load(Ordering::Relaxed),
                        p50_ms: s.latency.quantile_ms(0.5),
                        p99_ms: s.latency.quantile_ms(0.99),
                        cpu_ms_per_frame: {
                            let (cpu, n) = (
                                s.cpu_ns.load(Ordering::Relaxed),
                                s.processed.load(Ordering::Relaxed)
                                    + s.failed.load(Ordering::Relaxed),
                            );
                            (cpu > 0 && n > 0).then(|| cpu as f64 / 1e6 / n as f64)
                        },
                    },
                )
            })
            .collect();
        let tags = c.tags.load(Ordering::Relaxed);
        RunSummary {
            frames_in: c.frames_in.load(Ordering::Relaxed),
            tags,
            dropped: stages.iter().map(|(n, s)| (n.clone(), s.dropped)).collect(),
            failed: stages.iter().map(|(n, s)| (n.clone(), s.failed)).collect(),
            stages,
            latency_p50_ms: c.total.quantile_ms(0.5),
            latency_p99_ms: c.total.quantile_ms(0.99),
            seconds,
            fps: tags as f64 / seconds.max(1e-9),
            source,
            source_restarts: c.source_restarts.load(Ordering::Relaxed),
            sink_restarts: c.sink_restarts.load(Ordering::Relaxed),
            sink_duplicates: c.sink_duplicates.load(Ordering::Relaxed),
            sink_dropped: c.sink_dropped.load(Ordering::Relaxed),
            lookup_failures: c.lookup_failures.load(Ordering::Relaxed),
            source_error: None,
            sink_error: None,
            peak_rss_kib: peak_rss_kib(),
            process_cpu_s: process_cpu_s(),
        }
    }
}

/// Peak resident set size of this process (Linux `/proc/self/status` VmHWM), KiB.
pub fn peak_rss_kib() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    s.lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

/// Adds the counters of a replaced source to the running total.
pub fn add_stats(total: &mut SourceStats, s: SourceStats) {
    total.frames += s.frames;
    total.bad_frames += s.bad_frames;
    total.unknown_frames += s.unknown_frames;
    total.missing_frames += s.missing_frames;
    total.reconnects += s.reconnects;
    total.stalls += s.stalls;
}

//! The processing actors between source and sinks — preprocess, encode,
//! retrieve — and the queue policy joining them: each stage takes [`Work`]
//! from its input channel, does one job, and hands it on with [`hand_on`]
//! (live: drop the oldest queued frame when the next stage is behind;
//! replay: block, lossless). A frame that fails (or panics) in a stage is
//! counted and skipped; the stage carries on with the next one.

use std::collections::BTreeMap;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, SendTimeoutError, Sender, TrySendError};

use super::config::Mode;
use super::retrieve::Retriever;
use super::stats::StageCounters;
use super::tag::Timing;
use crate::gallery::{Match, Space};
use crate::model::{Codes, Encoder};
use crate::preprocess::Steps;
use crate::sensor::SensorFrame;

/// A frame on its way through the stages.
#[derive(Debug)]
pub struct Work {
    /// The frame; its cloud is replaced by the preprocessed one.
    pub frame: SensorFrame,
    /// When it left the source.
    pub start: Instant,
    /// Points as captured.
    pub points_in: usize,
    /// Codes, once encoded.
    pub codes: Option<Codes>,
    /// Matches per space, once retrieved.
    pub matches: BTreeMap<String, Vec<Match>>,
    /// Latencies so far.
    pub timing: Timing,
}

impl Work {
    /// A fresh frame from the source.
    pub fn new(frame: SensorFrame) -> Work {
        Work {
            points_in: frame.cloud.len(),
            frame,
            start: Instant::now(),
            codes: None,
            matches: BTreeMap::new(),
            timing: Timing::default(),
        }
    }
}

/// The channel ends and flags one stage works with.
pub struct Link<'a> {
    /// Input.
    pub rx: Receiver<Work>,
    /// Output.
    pub tx: Sender<Work>,
    /// The output's receiving end, to drop its oldest frame (live mode).
    pub tx_oldest: Receiver<Work>,
    /// Queue policy.
    pub mode: Mode,
    /// This stage's counters.
    pub me: &'a StageCounters,
    /// The next stage's counters (its input drops are counted there).
    pub next: &'a StageCounters,
    /// Set when a shutdown has waited long enough: stop waiting on a stuck consumer.
    pub abandon: &'a AtomicBool,
}

/// Hands `w` to the next stage under the queue policy; false when the next
/// stage is gone (or, on an abandoned shutdown, will not take it).
pub fn hand_on(
    tx: &Sender<Work>,
    oldest: &Receiver<Work>,
    w: Work,
    mode: Mode,
    next: &StageCounters,
    abandon: &AtomicBool,
) -> bool {
    let mut w = w;
    match mode {
        Mode::Replay => loop {
            match tx.send_timeout(w, Duration::from_millis(100)) {
                Ok(()) => return true,
                Err(SendTimeoutError::Disconnected(_)) => return false,
                Err(SendTimeoutError::Timeout(back)) => {
                    if abandon.load(Ordering::Relaxed) {
                        next.dropped.fetch_add(1, Ordering::Relaxed);
                        return false;
                    }
                    w = back;
                }
            }
        },
        Mode::Live => loop {
            match tx.try_send(w) {
                Ok(()) => return true,
                Err(TrySendError::Disconnected(_)) => return false,
                Err(TrySendError::Full(back)) => {
                    // Drop the oldest queued frame to make room for the newest.
                    if oldest.try_recv().is_ok() {
                        next.dropped.fetch_add(1, Ordering::Relaxed);
                    }
                    w = back;
                }
            }
        },
    }
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// Runs `job` on every frame of the link's input: `Ok(true)` hands the
/// frame on, `Ok(false)` skips it, `Err` or a panic counts a failure.
fn stage_loop(link: Link<'_>, name: &str, mut job: impl FnMut(&mut Work) -> crate::Result<bool>) {
    for mut w in link.rx.iter() {
        let _span = tracing::debug_span!("stage", stage = name, seq = w.frame.seq, sensor = %w.frame.sensor)
            .entered();
        let t = Instant::now();
        let outcome = catch_unwind(AssertUnwindSafe(|| job(&mut w)));
        let took = ms(t.elapsed());
        match outcome {
            Ok(Ok(true)) => {}
            Ok(Ok(false)) => {
                link.me.failed.fetch_add(1, Ordering::Relaxed);
                continue;
            }
            Ok(Err(e)) => {
                tracing::warn!(stage = name, seq = w.frame.seq, error = %e, "frame failed");
                link.me.failed.fetch_add(1, Ordering::Relaxed);
                continue;
            }
            Err(_) => {
                tracing::error!(
                    stage = name,
                    seq = w.frame.seq,
                    "stage panicked on a frame; skipped"
                );
                link.me.failed.fetch_add(1, Ordering::Relaxed);
                continue;
            }
        }
        link.me.latency.record_ms(took);
        link.me.processed.fetch_add(1, Ordering::Relaxed);
        if !hand_on(
            &link.tx,
            &link.tx_oldest,
            w,
            link.mode,
            link.next,
            link.abandon,
        ) {
            break;
        }
    }
    if let Some(ns) = super::stats::thread_cpu_ns() {
        link.me.cpu_ns.store(ns, Ordering::Relaxed);
    }
}

/// Preprocessing: crop, voxel grid, outlier removal. An empty result skips the frame.
pub fn preprocess_stage(link: Link<'_>, steps: Steps) {
    stage_loop(link, "preprocess", |w| {
        let t = Instant::now();
        let (cloud, _) = steps.run(&w.frame.cloud)?;
        w.timing.preprocess_ms = ms(t.elapsed());
        if cloud.is_empty() {
            tracing::debug!(seq = w.frame.seq, "nothing left after preprocessing");
            return Ok(false);
        }
        w.frame.cloud = cloud;
        Ok(true)
    });
}

/// Encoding with the model (its own resampling, seeded by the sequence
/// number so replays resample identically). `delay` slows it on purpose.
pub fn encode_stage(link: Link<'_>, encoder: &Encoder, delay: Duration) {
    stage_loop(link, "encode", |w| {
        let t = Instant::now();
        if !delay.is_zero() {
            std::thread::sleep(delay);
        }
        let (codes, _) = encoder.encode_cloud(&w.frame.cloud, w.frame.seq)?;
        w.codes = Some(codes);
        w.timing.encode_ms = ms(t.elapsed());
        Ok(true)
    });
}

/// Retrieval: top-k per configured space. A failed lookup leaves that
/// space out of the tag (counted in `lookup_failures`) but keeps the tag.
pub fn retrieve_stage(
    link: Link<'_>,
    retriever: Option<Retriever>,
    spaces: &[Space],
    k: usize,
    lookup_failures: &AtomicU64,
) {
    stage_loop(link, "retrieve", |w| {
        let t = Instant::now();
        if let (Some(r), Some(codes)) = (retriever.as_ref(), &w.codes) {
            for &space in spaces {
                match r.query(space, codes, k) {
                    Ok(mut m) => {
                        // Tags carry id, label and distance; metadata stays in the gallery.
                        m.iter_mut()
                            .for_each(|x| x.metadata = serde_json::Value::Null);
                        w.matches.insert(space.name().to_string(), m);
                    }
                    Err(e) => {
                        tracing::warn!(error = %e, ?space, "gallery query failed");
                        lookup_failures.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
        }
        w.timing.retrieve_ms = ms(t.elapsed());
        Ok(true)
    });
}

//! Running a pipeline: source → preprocess → encode → retrieve → sinks, each
//! on its own thread, joined by bounded crossbeam channels, watched by a
//! supervisor (this thread) that prints the status line, applies the
//! failure policy's shutdown deadline, and builds the summary. Every frame
//! carries its sensor, sequence number and capture time to its tag.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crossbeam_channel::{bounded, Receiver, Sender};

use super::config::{FailurePolicy, PipelineConfig, SinkConfig};
use super::retrieve::Retriever;
use super::sinks::{open_sink, Sink, Written};
use super::sources::open_sources;
use super::stages::{encode_stage, hand_on, preprocess_stage, retrieve_stage, Link, Work};
use super::stats::{add_stats, Counters, RunSummary};
use super::tag::Tag;
use crate::model::Encoder;
use crate::sensor::{Source, SourceStats};
use crate::{Error, Result};

/// Receives the status line (frames/s, latencies, drops) about once a
/// second while a pipeline runs; the caller decides where it goes (the CLI
/// redraws one stderr line). The library prints nothing itself.
pub type StatusFn<'a> = dyn Fn(&str) + Sync + 'a;

/// Sleeps `ms`, waking early when `stop` is set; false if it was.
fn wait_unless_stopped(ms: u64, stop: &AtomicBool) -> bool {
    let end = Instant::now() + Duration::from_millis(ms);
    while Instant::now() < end {
        if stop.load(Ordering::Relaxed) {
            return false;
        }
        std::thread::sleep(Duration::from_millis(10).min(end - Instant::now()));
    }
    !stop.load(Ordering::Relaxed)
}

/// The source actor: reads frames until the end, `max` frames, or `stop`;
/// on failure reopens the source per `policy`. Returns its counters and,
/// if it gave up, why.
#[allow(clippy::too_many_arguments)]
fn source_actor(
    cfg: &PipelineConfig,
    mut source: Box<dyn Source>,
    tx: Sender<Work>,
    oldest: Receiver<Work>,
    c: &Counters,
    stop: &AtomicBool,
    abandon: &AtomicBool,
) -> (SourceStats, Option<String>) {
    let mut total = SourceStats::default();
    let mut restarts = 0u32;
    let mut n = 0u64;
    let mut error = None;
    while !stop.load(Ordering::Relaxed) && cfg.max_frames.is_none_or(|m| n < m) {
        match source.next_frame() {
            Ok(Some(frame)) => {
                n += 1;
                c.frames_in.fetch_add(1, Ordering::Relaxed);
                if !hand_on(
                    &tx,
                    &oldest,
                    Work::new(frame),
                    cfg.mode,
                    &c.preprocess,
                    abandon,
                ) {
                    break;
                }
            }
            Ok(None) => break,
            Err(e) => {
                tracing::error!(error = %e, sensor = source.id(), "source failed");
                let mut last = e.to_string();
                let FailurePolicy::Restart {
                    max_restarts,
                    backoff_ms,
                } = cfg.on_failure
                else {
                    error = Some(last);
                    break;
                };
                add_stats(&mut total, source.stats());
                let mut reopened = None;
                while reopened.is_none() && restarts < max_restarts {
                    restarts += 1;
                    c.source_restarts.fetch_add(1, Ordering::Relaxed);
                    if !wait_unless_stopped(backoff_ms, stop) {
                        break;
                    }
                    match open_sources(cfg) {
                        Ok(s) => {
                            tracing::info!(restart = restarts, "source reopened");
                            reopened = Some(s);
                        }
                        Err(e) => {
                            tracing::warn!(error = %e, restart = restarts, "reopening the source failed");
                            last = e.to_string();
                        }
                    }
                }
                match reopened {
                    Some(s) => source = s,
                    None => {
                        if !stop.load(Ordering::Relaxed) {
                            error = Some(format!("{last} (after {restarts} restarts)"));
                        }
                        return (total, error);
                    }
                }
            }
        }
    }
    add_stats(&mut total, source.stats());
    (total, error)
}

/// One open sink and how often it was reopened.
struct SinkSlot {
    /// The configuration it was opened from; `None` for a sink handed in
    /// by the caller ([`run_with_sinks`]), which is never reopened.
    cfg: Option<SinkConfig>,
    sink: Option<Box<dyn Sink>>,
    attempts: u32,
    /// World ← camera of a lone source (see [`open_sink`]).
    camera_extrinsic: Option<[f64; 16]>,
}

/// The sink actor: turns every finished frame into a tag and gives it to
/// each sink. Runs on a thread of its own (not scoped), so a sink stuck in a
/// write cannot keep the pipeline from ending; the supervisor waits for it
/// `sink_flush_timeout_ms` at most.
fn sink_actor(
    rx: Receiver<Work>,
    mut slots: Vec<SinkSlot>,
    policy: FailurePolicy,
    c: Arc<Counters>,
    stop: Arc<AtomicBool>,
    error: Arc<Mutex<Option<String>>>,
) {
    for w in rx.iter() {
        let t = Instant::now();
        let Some(codes) = w.codes else {
            // The encoder fills every frame it hands on; should one come
            // without codes, it is a failure, counted, never a silent skip.
            tracing::error!(seq = w.frame.seq, "a frame reached the sinks without codes");
            c.sink.failed.fetch_add(1, Ordering::Relaxed);
            continue;
        };
        let mut timing = w.timing.clone();
        timing.total_ms = w.start.elapsed().as_secs_f64() * 1e3;
        let truth_label = w.frame.truth_label();
        let tag = Tag {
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
            codes: Some(codes),
        };
        let mut all_ok = true;
        for slot in slots.iter_mut() {
            let Some(sink) = slot.sink.as_mut() else {
                all_ok = false;
                continue;
            };
            match sink.write(&tag, &w.frame) {
                Ok(Written::Stored) => {}
                Ok(Written::Duplicate) => {
                    c.sink_duplicates.fetch_add(1, Ordering::Relaxed);
                }
                Err(e) => {
                    all_ok = false;
                    tracing::warn!(error = %e, "sink write failed");
                    let reopen = match policy {
                        FailurePolicy::Restart {
                            max_restarts,
                            backoff_ms,
                        } if slot.attempts < max_restarts => Some(backoff_ms),
                        _ => None,
                    };
                    // A daemon sink keeps its client: the next tag is the retry.
                    if matches!(slot.cfg, Some(SinkConfig::Daemon { .. })) && reopen.is_some() {
                        slot.attempts += 1;
                        c.sink_restarts.fetch_add(1, Ordering::Relaxed);
                        continue;
                    }
                    if let Some(old) = slot.sink.take() {
                        let _ = old.finish();
                    }
                    // A caller's sink has no configuration to reopen from: it gives up.
                    match reopen.zip(slot.cfg.clone()) {
                        Some((backoff, cfg)) => {
                            slot.attempts += 1;
                            c.sink_restarts.fetch_add(1, Ordering::Relaxed);
                            wait_unless_stopped(backoff, &stop);
                            match open_sink(&cfg, slot.attempts, slot.camera_extrinsic) {
                                Ok(s) => slot.sink = Some(s),
                                Err(e2) => {
                                    tracing::error!(error = %e2, "reopening a sink failed");
                                    give_up(&error, &stop, format!("{e}; reopening: {e2}"));
                                }
                            }
                        }
                        None => give_up(&error, &stop, e.to_string()),
                    }
                }
            }
        }
        c.sink.latency.record_ms(t.elapsed().as_secs_f64() * 1e3);
        c.sink.processed.fetch_add(1, Ordering::Relaxed);
        // A frame is a tag when every sink took it, else one sink failure.
        if all_ok {
            c.total.record_ms(timing.total_ms);
            c.tags.fetch_add(1, Ordering::Relaxed);
        } else {
            c.sink.failed.fetch_add(1, Ordering::Relaxed);
        }
    }
    if let Some(ns) = super::stats::thread_cpu_ns() {
        c.sink.cpu_ns.store(ns, Ordering::Relaxed);
    }
    for slot in slots {
        if let Some(s) = slot.sink {
            if let Err(e) = s.finish() {
                give_up(&error, &stop, format!("flushing a sink: {e}"));
            }
        }
    }
}

/// Watches the running stages from the calling thread until `done()`:
/// prints the status line once a second, and once `stop` has been set for
/// `sink_flush_timeout_ms` tells the stages to stop waiting on a stuck
/// consumer (`abandon`), so a shutdown never hangs.
fn supervise(
    cfg: &PipelineConfig,
    c: &Counters,
    stop: &AtomicBool,
    abandon: &AtomicBool,
    status: Option<&StatusFn<'_>>,
    t0: Instant,
    done: impl Fn() -> bool,
) {
    let mut stopped_at: Option<Instant> = None;
    let (mut last_t, mut last_n) = (t0, 0u64);
    while !done() {
        std::thread::sleep(Duration::from_millis(20));
        if stop.load(Ordering::Relaxed) {
            let at = *stopped_at.get_or_insert_with(Instant::now);
            if at.elapsed() > Duration::from_millis(cfg.sink_flush_timeout_ms) {
                abandon.store(true, Ordering::Relaxed);
            }
        }
        if let Some(report) = status.filter(|_| last_t.elapsed() >= Duration::from_secs(1)) {
            let n = c.tags.load(Ordering::Relaxed);
            let fps = (n - last_n) as f64 / last_t.elapsed().as_secs_f64();
            (last_t, last_n) = (Instant::now(), n);
            report(&c.status_line(fps));
        }
    }
}

fn give_up(error: &Mutex<Option<String>>, stop: &AtomicBool, message: String) {
    tracing::error!(%message, "a sink gave up; stopping the pipeline");
    if let Ok(mut g) = error.lock() {
        g.get_or_insert(message);
    }
    stop.store(true, Ordering::Relaxed);
}

/// Runs a pipeline until the source ends, `max_frames` frames are read, or
/// `stop` is set; flushes the sinks and returns the summary.
///
/// # Errors
/// Setup failures (model, gallery, sink files, opening the source). Errors
/// while running are counted and reported in the summary.
pub fn run(
    cfg: &PipelineConfig,
    stop: Arc<AtomicBool>,
    status: Option<&StatusFn<'_>>,
) -> Result<RunSummary> {
    run_with_sinks(cfg, Vec::new(), stop, status)
}

/// As [`run`], with `extra` sinks given by the caller beside the
/// configured ones (e.g. `scantag eval live`, which keeps every tag with
/// its frame's ground truth). A failing extra sink is not reopened.
///
/// # Errors
/// As [`run`].
pub fn run_with_sinks(
    cfg: &PipelineConfig,
    extra: Vec<Box<dyn Sink>>,
    stop: Arc<AtomicBool>,
    status: Option<&StatusFn<'_>>,
) -> Result<RunSummary> {
    let t0 = Instant::now();
    let encoder = Encoder::load(&cfg.model)?;
    let retriever = cfg.gallery.as_ref().map(Retriever::open).transpose()?;
    if let Some(Retriever::Local(g)) = &retriever {
        // `serve` refuses this pairing; so does `run` (#14): every lookup
        // would fail.
        let want = crate::gallery::Dims::of_model(&encoder.card.arch);
        if g.dims() != want {
            return Err(Error::invalid(
                "gallery",
                format!(
                    "holds codes of sizes {:?}, the model {} makes {:?}",
                    g.dims(),
                    cfg.model.display(),
                    want
                ),
            ));
        }
    }
    let source = open_sources(cfg)?;
    // A lone source's frames reach the sinks with their camera-frame depth
    // image and the extrinsic that moved their cloud; fused booth frames
    // carry only their world-frame cloud.
    let camera_extrinsic = match cfg.sources.as_slice() {
        [_] => source.extrinsic(),
        _ => None,
    };
    let mut slots = cfg
        .sinks
        .iter()
        .map(|s| {
            Ok(SinkSlot {
                cfg: Some(s.clone()),
                sink: Some(open_sink(s, 0, camera_extrinsic)?),
                attempts: 0,
                camera_extrinsic,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    slots.extend(extra.into_iter().map(|sink| SinkSlot {
        cfg: None,
        sink: Some(sink),
        attempts: 0,
        camera_extrinsic,
    }));
    let c = Arc::new(Counters::default());
    let abandon = AtomicBool::new(false);
    let (tx_pre, rx_pre) = bounded::<Work>(cfg.queue);
    let (tx_enc, rx_enc) = bounded::<Work>(cfg.queue);
    let (tx_ret, rx_ret) = bounded::<Work>(cfg.queue);
    let (tx_sink, rx_sink) = bounded::<Work>(cfg.queue);
    let sink_error = Arc::new(Mutex::new(None::<String>));
    let rx_sink_oldest = rx_sink.clone();
    let sink_thread = {
        let (c, stop, err, policy) = (c.clone(), stop.clone(), sink_error.clone(), cfg.on_failure);
        std::thread::Builder::new()
            .name("sink".into())
            .spawn(move || sink_actor(rx_sink, slots, policy, c, stop, err))
            .map_err(|e| crate::Error::io("<thread>", e))?
    };
    let (spaces, k) = cfg
        .gallery
        .as_ref()
        .map(|g| (g.spaces.clone(), g.k))
        .unwrap_or_default();
    let steps = cfg.preprocess_steps();
    let delay = Duration::from_millis(cfg.encoder_delay_ms);
    let mode = cfg.mode;
    let (source_stats, source_error) = std::thread::scope(|s| {
        let c = &*c;
        let abandon = &abandon;
        let link = |rx, tx, tx_oldest, me, next| Link {
            rx,
            tx,
            tx_oldest,
            mode,
            me,
            next,
            abandon,
        };
        let src = {
            let (oldest, stop) = (rx_pre.clone(), &*stop);
            s.spawn(move || source_actor(cfg, source, tx_pre, oldest, c, stop, abandon))
        };
        let pre = link(rx_pre, tx_enc, rx_enc.clone(), &c.preprocess, &c.encode);
        let enc = link(rx_enc, tx_ret, rx_ret.clone(), &c.encode, &c.retrieve);
        let ret = link(rx_ret, tx_sink, rx_sink_oldest, &c.retrieve, &c.sink);
        let stages = [
            s.spawn(move || preprocess_stage(pre, steps)),
            s.spawn(|| encode_stage(enc, &encoder, delay)),
            s.spawn(move || retrieve_stage(ret, retriever, &spaces, k, &c.lookup_failures)),
        ];
        supervise(cfg, c, &stop, abandon, status, t0, || {
            src.is_finished() && stages.iter().all(|h| h.is_finished())
        });
        src.join().unwrap_or_else(|_| {
            (
                SourceStats::default(),
                Some("the source thread panicked".into()),
            )
        })
    });
    // The stages are done; give the sinks until the deadline to flush.
    let deadline = Instant::now() + Duration::from_millis(cfg.sink_flush_timeout_ms);
    while !sink_thread.is_finished() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
    }
    if sink_thread.is_finished() {
        let _ = sink_thread.join();
    } else if let Ok(mut g) = sink_error.lock() {
        g.get_or_insert(format!(
            "a sink did not finish within {} ms; its last tags may be lost",
            cfg.sink_flush_timeout_ms
        ));
    }
    let mut summary = RunSummary::of(&c, t0.elapsed().as_secs_f64(), source_stats);
    summary.source_error = source_error;
    summary.sink_error = sink_error.lock().ok().and_then(|g| g.clone());
    Ok(summary)
}

//! Stages and the one runner that drives them. A [`Stage`] is only its own
//! logic — turn one payload into the next (in the spirit of copper-rs's
//! tasks: built from the configuration, `process` one message, `stop`).
//! [`run_stage`] owns everything around it, the same for every stage: the
//! input loop, the tracing span, the latency it records into the header,
//! panic capture, the counters, and the queue policy of [`hand_on`] (live:
//! drop the oldest queued frame when the next stage is behind; replay:
//! block, lossless).

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, SendTimeoutError, Sender, TrySendError};

use super::config::Mode;
use super::envelope::{Envelope, Header};
use super::stats::{thread_cpu_ns, Counters, StageCounters, StageId};

/// One step of the pipeline.
pub trait Stage: Send {
    /// What it takes.
    type In: Send;
    /// What it hands on.
    type Out: Send;
    /// Which stage it is (its counters, its latency in the tag, its span).
    const ID: StageId;

    /// Turns one input into its output. `Ok(None)` skips the frame (counted
    /// as failed by the runner, like an error, but not logged as one).
    ///
    /// # Errors
    /// When this frame cannot be processed; the runner counts it and goes on
    /// with the next.
    fn process(&mut self, header: &Header, input: Self::In) -> crate::Result<Option<Self::Out>>;

    /// Called once after the last input (flush, close).
    fn stop(&mut self) {}
}

/// Where a stage hands its output.
pub struct Output<T> {
    /// The next stage's input.
    pub tx: Sender<Envelope<T>>,
    /// The same queue's receiving end, to drop its oldest frame (live mode).
    pub oldest: Receiver<Envelope<T>>,
    /// The next stage (its input drops are counted there).
    pub next: StageId,
}

/// The channel ends and shared state a stage runs with.
pub struct Link<I, O> {
    /// Input.
    pub rx: Receiver<Envelope<I>>,
    /// Output; `None` for the last stage, whose successes are the run's tags.
    pub out: Option<Output<O>>,
    /// Queue policy.
    pub mode: Mode,
    /// Every stage's counters.
    pub counters: Arc<Counters>,
    /// Set when a shutdown has waited long enough: stop waiting on a stuck consumer.
    pub abandon: Arc<AtomicBool>,
}

impl<I, O> Link<I, O> {
    /// A stage's link; `out` is `None` for the last stage.
    pub fn new(
        rx: Receiver<Envelope<I>>,
        out: Option<Output<O>>,
        mode: Mode,
        counters: &Arc<Counters>,
        abandon: &Arc<AtomicBool>,
    ) -> Link<I, O> {
        Link {
            rx,
            out,
            mode,
            counters: counters.clone(),
            abandon: abandon.clone(),
        }
    }
}

/// Hands `item` to the next stage under the queue policy; false when the
/// next stage is gone (or, on an abandoned shutdown, will not take it).
pub fn hand_on<T>(
    tx: &Sender<T>,
    oldest: &Receiver<T>,
    item: T,
    mode: Mode,
    next: &StageCounters,
    abandon: &AtomicBool,
) -> bool {
    let mut item = item;
    match mode {
        Mode::Replay => loop {
            match tx.send_timeout(item, Duration::from_millis(100)) {
                Ok(()) => return true,
                Err(SendTimeoutError::Disconnected(_)) => return false,
                Err(SendTimeoutError::Timeout(back)) => {
                    if abandon.load(Ordering::Relaxed) {
                        next.dropped.fetch_add(1, Ordering::Relaxed);
                        return false;
                    }
                    item = back;
                }
            }
        },
        Mode::Live => loop {
            match tx.try_send(item) {
                Ok(()) => return true,
                Err(TrySendError::Disconnected(_)) => return false,
                Err(TrySendError::Full(back)) => {
                    // Drop the oldest queued frame to make room for the newest.
                    if oldest.try_recv().is_ok() {
                        next.dropped.fetch_add(1, Ordering::Relaxed);
                    }
                    item = back;
                }
            }
        },
    }
}

/// Runs `stage` on every envelope of the link's input until the input ends
/// (or the next stage is gone), then stops it. A frame that fails, is
/// skipped or panics is counted as failed and the stage carries on.
pub fn run_stage<S: Stage>(mut stage: S, link: Link<S::In, S::Out>) {
    let c = &*link.counters;
    let me = c.get(S::ID);
    let name = S::ID.name();
    for Envelope {
        mut header,
        payload,
    } in link.rx.iter()
    {
        let _span =
            tracing::debug_span!("stage", stage = name, seq = header.seq, sensor = %header.sensor)
                .entered();
        let t = Instant::now();
        let outcome = catch_unwind(AssertUnwindSafe(|| stage.process(&header, payload)));
        let took_ms = t.elapsed().as_secs_f64() * 1e3;
        let payload = match outcome {
            Ok(Ok(Some(out))) => out,
            Ok(Ok(None)) => {
                me.failed.fetch_add(1, Ordering::Relaxed);
                continue;
            }
            Ok(Err(e)) => {
                tracing::warn!(stage = name, seq = header.seq, error = %e, "frame failed");
                me.failed.fetch_add(1, Ordering::Relaxed);
                continue;
            }
            Err(_) => {
                tracing::error!(
                    stage = name,
                    seq = header.seq,
                    "stage panicked on a frame; skipped"
                );
                me.failed.fetch_add(1, Ordering::Relaxed);
                continue;
            }
        };
        header.timing.record(S::ID, took_ms);
        me.latency.record_ms(took_ms);
        me.processed.fetch_add(1, Ordering::Relaxed);
        let Some(out) = &link.out else {
            // The last stage: a frame it took is a tag.
            c.total
                .record_ms(header.left_source.elapsed().as_secs_f64() * 1e3);
            c.tags.fetch_add(1, Ordering::Relaxed);
            continue;
        };
        let next = c.get(out.next);
        let env = Envelope { header, payload };
        if !hand_on(&out.tx, &out.oldest, env, link.mode, next, &link.abandon) {
            break;
        }
    }
    if catch_unwind(AssertUnwindSafe(|| stage.stop())).is_err() {
        tracing::error!(stage = name, "stage panicked while stopping");
    }
    if let Some(ns) = thread_cpu_ns() {
        me.cpu_ns.store(ns, Ordering::Relaxed);
    }
}

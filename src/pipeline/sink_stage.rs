//! The sink stage: every finished tag to every sink, and each sink's own
//! recovery ([`Recovery`]) when a write fails and the failure policy
//! allows it. A sink that cannot recover stops the pipeline with the
//! reason, which the summary reports.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use super::config::{FailurePolicy, SinkConfig};
use super::envelope::{Header, Tagged};
use super::sinks::{open_sink, Recovery, Sink, Written};
use super::stage::Stage;
use super::stats::{Counters, StageId};
use super::supervise::wait_unless_stopped;
use super::tag::Timing;
use crate::{Error, Result};

/// One open sink and how often it was reopened.
pub struct SinkSlot {
    /// The configuration it was opened from; `None` for a sink handed in by
    /// the caller, which is never reopened.
    cfg: Option<SinkConfig>,
    sink: Option<Box<dyn Sink>>,
    attempts: u32,
}

impl SinkSlot {
    /// Opens a configured sink.
    ///
    /// # Errors
    /// As [`open_sink`].
    pub fn open(cfg: &SinkConfig) -> Result<SinkSlot> {
        Ok(SinkSlot {
            sink: Some(open_sink(cfg, 0)?),
            cfg: Some(cfg.clone()),
            attempts: 0,
        })
    }

    /// A caller's sink (given up on at its first failure).
    pub fn given(sink: Box<dyn Sink>) -> SinkSlot {
        SinkSlot {
            cfg: None,
            sink: Some(sink),
            attempts: 0,
        }
    }
}

/// Why a sink gave up (the first reason), shared with the run's summary.
pub type SinkError = Arc<Mutex<Option<String>>>;

/// Writes every tag to every sink.
pub struct SinkStage {
    slots: Vec<SinkSlot>,
    policy: FailurePolicy,
    counters: Arc<Counters>,
    stop: Arc<AtomicBool>,
    error: SinkError,
}

impl SinkStage {
    /// `stop` is set (and `error` filled) when a sink gives up.
    pub fn new(
        slots: Vec<SinkSlot>,
        policy: FailurePolicy,
        counters: Arc<Counters>,
        stop: Arc<AtomicBool>,
        error: SinkError,
    ) -> SinkStage {
        SinkStage {
            slots,
            policy,
            counters,
            stop,
            error,
        }
    }

    fn give_up(&self, message: String) {
        tracing::error!(%message, "a sink gave up; stopping the pipeline");
        if let Ok(mut g) = self.error.lock() {
            g.get_or_insert(message);
        }
        self.stop.store(true, Ordering::Relaxed);
    }

    /// After `slots[i]` failed with `e`: its recovery, or giving up.
    fn recover(&mut self, i: usize, e: &Error) {
        let backoff = match self.policy {
            FailurePolicy::Restart {
                max_restarts,
                backoff_ms,
            } if self.slots[i].attempts < max_restarts => Some(backoff_ms),
            _ => None,
        };
        let slot = &mut self.slots[i];
        let recovery = slot.sink.as_ref().map(|s| s.recovery());
        if backoff.is_some() && recovery == Some(Recovery::Retry) {
            slot.attempts += 1;
            self.counters.sink_restarts.fetch_add(1, Ordering::Relaxed);
            return;
        }
        if let Some(old) = slot.sink.take() {
            self.counters
                .sink_dropped
                .fetch_add(old.dropped(), Ordering::Relaxed);
            let _ = old.finish();
        }
        // A caller's sink has no configuration to reopen from: it gives up.
        let Some((backoff, cfg)) = backoff.zip(slot.cfg.clone()) else {
            return self.give_up(e.to_string());
        };
        slot.attempts += 1;
        let attempt = slot.attempts;
        self.counters.sink_restarts.fetch_add(1, Ordering::Relaxed);
        wait_unless_stopped(backoff, &self.stop);
        match open_sink(&cfg, attempt) {
            Ok(s) => self.slots[i].sink = Some(s),
            Err(e2) => {
                tracing::error!(error = %e2, "reopening a sink failed");
                self.give_up(format!("{e}; reopening: {e2}"));
            }
        }
    }
}

impl Stage for SinkStage {
    type In = Tagged;
    type Out = ();
    const ID: StageId = StageId::Sink;

    /// A frame is a tag when every sink took it; else one failure.
    fn process(&mut self, h: &Header, t: Tagged) -> Result<Option<()>> {
        let mut tag = t.tag;
        tag.timing = Some(Timing {
            total_ms: h.left_source.elapsed().as_secs_f64() * 1e3,
            ..h.timing.clone()
        });
        let mut failed = None;
        for i in 0..self.slots.len() {
            let Some(sink) = self.slots[i].sink.as_mut() else {
                failed.get_or_insert_with(|| Error::invalid("sink", "a sink has given up"));
                continue;
            };
            match sink.write(&tag, &t.capture) {
                Ok(Written::Stored) => {}
                Ok(Written::Duplicate) => {
                    self.counters
                        .sink_duplicates
                        .fetch_add(1, Ordering::Relaxed);
                }
                Err(e) => {
                    tracing::warn!(error = %e, "sink write failed");
                    self.recover(i, &e);
                    failed.get_or_insert(e);
                }
            }
        }
        failed.map_or(Ok(Some(())), Err)
    }

    fn stop(&mut self) {
        for slot in std::mem::take(&mut self.slots) {
            if let Some(mut s) = slot.sink {
                let flushed = s.flush();
                self.counters
                    .sink_dropped
                    .fetch_add(s.dropped(), Ordering::Relaxed);
                if let Err(e) = flushed.and_then(|()| s.finish()) {
                    self.give_up(format!("flushing a sink: {e}"));
                }
            }
        }
    }
}

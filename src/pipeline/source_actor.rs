//! The source actor: reads frames until the end, `max_frames` frames, or a
//! stop; hands each on as an [`Envelope`] under the queue policy; on a
//! failure reopens the sources as `on_failure` says.

use std::sync::atomic::{AtomicBool, Ordering};

use crossbeam_channel::{Receiver, Sender};

use super::config::{FailurePolicy, PipelineConfig};
use super::envelope::{Capture, Envelope};
use super::sources::open_sources;
use super::stage::hand_on;
use super::stats::{add_stats, Counters};
use super::supervise::wait_unless_stopped;
use crate::sensor::{Source, SourceStats};

/// World ← camera of a lone source's depth images; a booth's fused frames
/// have none.
fn camera_pose(cfg: &PipelineConfig, source: &dyn Source) -> Option<[f64; 16]> {
    match cfg.sources.as_slice() {
        [_] => source.extrinsic(),
        _ => None,
    }
}

/// Runs the source; returns its counters (summed over restarts) and, if it
/// gave up, why.
pub(super) fn source_actor(
    cfg: &PipelineConfig,
    mut source: Box<dyn Source>,
    tx: Sender<Envelope<Capture>>,
    oldest: Receiver<Envelope<Capture>>,
    c: &Counters,
    stop: &AtomicBool,
    abandon: &AtomicBool,
) -> (SourceStats, Option<String>) {
    let mut total = SourceStats::default();
    let mut restarts = 0u32;
    let mut n = 0u64;
    let mut pose = camera_pose(cfg, source.as_ref());
    while !stop.load(Ordering::Relaxed) && cfg.max_frames.is_none_or(|m| n < m) {
        match source.next_frame() {
            Ok(Some(frame)) => {
                n += 1;
                c.frames_in.fetch_add(1, Ordering::Relaxed);
                let env = Envelope::capture(frame, pose);
                if !hand_on(&tx, &oldest, env, cfg.mode, &c.preprocess, abandon) {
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
                    add_stats(&mut total, source.stats());
                    return (total, Some(last));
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
                let Some(s) = reopened else {
                    let error = (!stop.load(Ordering::Relaxed))
                        .then(|| format!("{last} (after {restarts} restarts)"));
                    return (total, error);
                };
                source = s;
                pose = camera_pose(cfg, source.as_ref());
            }
        }
    }
    add_stats(&mut total, source.stats());
    (total, None)
}

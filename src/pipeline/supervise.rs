//! The supervisor: watches the running stages from the calling thread,
//! hands the status line to the caller's [`StatusFn`] about once a second,
//! and once a stop has waited `sink_flush_timeout_ms` tells the stages to
//! stop waiting on a stuck consumer (`abandon`), so a shutdown never hangs.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::stats::Counters;

/// Receives the status line (frames/s, latencies, drops) about once a
/// second while a pipeline runs; the caller decides where it goes (the CLI
/// redraws one stderr line). The library prints nothing itself.
pub type StatusFn<'a> = dyn Fn(&str) + Sync + 'a;

/// Sleeps `ms`, waking early when `stop` is set; false if it was.
pub(super) fn wait_unless_stopped(ms: u64, stop: &AtomicBool) -> bool {
    let end = Instant::now() + Duration::from_millis(ms);
    while Instant::now() < end {
        if stop.load(Ordering::Relaxed) {
            return false;
        }
        std::thread::sleep(Duration::from_millis(10).min(end - Instant::now()));
    }
    !stop.load(Ordering::Relaxed)
}

/// Watches until `done()`; see the module doc.
pub(super) fn supervise(
    flush_timeout: Duration,
    c: &Counters,
    stop: &AtomicBool,
    abandon: &AtomicBool,
    status: Option<&StatusFn<'_>>,
    done: impl Fn() -> bool,
) {
    let mut stopped_at: Option<Instant> = None;
    let (mut last_t, mut last_n) = (Instant::now(), 0u64);
    while !done() {
        std::thread::sleep(Duration::from_millis(20));
        if stop.load(Ordering::Relaxed) {
            let at = *stopped_at.get_or_insert_with(Instant::now);
            if at.elapsed() > flush_timeout {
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

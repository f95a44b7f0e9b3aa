//! `scantag run PIPELINE.toml`: run a pipeline file until its sources end
//! or Ctrl-C, then print the summary.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::Context;
use clap::Args;
use std::io::IsTerminal;

use scantag::pipeline::{run, PipelineConfig};

/// `scantag run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Pipeline file (pipelines/*.toml).
    pub pipeline: PathBuf,
    /// Live status line on stderr (default: when stderr is a terminal).
    #[arg(long)]
    pub status: bool,
    /// Stop after this many tags (overrides the file's pipeline.max_frames).
    #[arg(long)]
    pub frames: Option<u64>,
}

pub fn run_pipeline(a: RunArgs) -> anyhow::Result<()> {
    let mut cfg = PipelineConfig::load(&a.pipeline)
        .with_context(|| format!("reading {}", a.pipeline.display()))?;
    if a.frames.is_some() {
        cfg.max_frames = a.frames;
    }
    let stop = Arc::new(AtomicBool::new(false));
    let s2 = stop.clone();
    // Ctrl-C / SIGTERM: stop the source; the stages drain and the sinks flush.
    let _ = ctrlc::set_handler(move || s2.store(true, Ordering::Relaxed));
    let status = a.status || std::io::stderr().is_terminal();
    let redraw = |line: &str| eprint!("\r{line}   ");
    let summary = run(
        &cfg,
        stop,
        status.then_some(&redraw as &scantag::pipeline::StatusFn),
    )?;
    if status {
        eprintln!();
    }
    let stages: Vec<String> = summary
        .stages
        .iter()
        .map(|(n, s)| {
            format!(
                "{n} {:.1}/{:.1} ms (dropped {}, failed {})",
                s.p50_ms, s.p99_ms, s.dropped, s.failed
            )
        })
        .collect();
    let src = &summary.source;
    eprintln!(
        "{} frames in, {} tags in {:.1} s ({:.1} fps); latency p50 {:.1} ms p99 {:.1} ms; stages p50/p99: {}; \
         source: {} bad frames, {} missing, {} reconnects, {} stalls, {} restarts; sinks: {} dropped{}{}",
        summary.frames_in,
        summary.tags,
        summary.seconds,
        summary.fps,
        summary.latency_p50_ms,
        summary.latency_p99_ms,
        stages.join(", "),
        src.bad_frames,
        src.missing_frames,
        src.reconnects,
        src.stalls,
        summary.source_restarts,
        summary.sink_dropped,
        summary.source_error.as_deref().map(|e| format!("; source error: {e}")).unwrap_or_default(),
        summary.sink_error.as_deref().map(|e| format!("; sink error: {e}")).unwrap_or_default(),
    );
    // One machine-readable line (scripts and tests parse it).
    eprintln!("summary: {}", serde_json::to_string(&summary)?);
    let spaces = cfg.gallery.as_ref().map_or(0, |g| g.spaces.len()) as u64;
    if let Some(why) = run_failure(&summary, spaces) {
        anyhow::bail!("{why}");
    }
    Ok(())
}

/// Why a finished run must exit non-zero (#14: runs that tagged nothing,
/// lost their source or sink, or failed every lookup exited 0), or `None`.
/// `spaces`: gallery spaces queried per tag (each a lookup).
fn run_failure(s: &scantag::pipeline::RunSummary, spaces: u64) -> Option<String> {
    if let Some(e) = &s.source_error {
        return Some(format!("the source failed: {e}"));
    }
    if let Some(e) = &s.sink_error {
        return Some(format!("a sink failed: {e}"));
    }
    if s.tags == 0 {
        if s.frames_in == 0 {
            return Some("the source gave no frames".into());
        }
        let failed: Vec<String> = s
            .failed
            .iter()
            .filter(|(_, n)| **n > 0)
            .map(|(stage, n)| format!("{stage}: {n}"))
            .collect();
        return Some(format!(
            "{} frames in, no tag out (failed per stage: {}; dropped: {:?})",
            s.frames_in,
            if failed.is_empty() {
                "none".into()
            } else {
                failed.join(", ")
            },
            s.dropped
        ));
    }
    if s.lookup_failures > 0 && s.lookup_failures >= s.tags * spaces {
        return Some(format!(
            "every gallery lookup failed ({} lookups for {} tags)",
            s.lookup_failures, s.tags
        ));
    }
    None
}

//! `scantag eval live` (#13): the product measured the way a user meets it.
//! Recordings that carry ground truth (firmware-sim writes label, phenotype
//! and pose per frame) are replayed through a pipeline file's own sources
//! (their extrinsics, fusion), preprocessing and model — the real
//! [`crate::pipeline::run_with_sinks`], threads and all — once for an
//! enrolment set and once for a query set of the same people in other
//! poses. Then, query against enrolment:
//!
//! - **identity** top-1 / top-3: people ranked by their nearest enrolled
//!   frame (L2) in a space; a hit when the true label is among the first
//!   1 / 3 people. Chance: 1/P and 3/P for P enrolled people. And the
//!   same with people ranked by the **mean** of their enrolled frames (the
//!   gallery's `person` space, [`crate::gallery::people`]).
//! - **E_θ** of the top-k pose neighbours: the Table 2 pose error (mean over
//!   joints of 1 − |⟨q, q'⟩| between joint quaternions), divided by its mean
//!   over all query × enrolment pairs (1.0 = random retrieval).
//! - **phenotype read-out** of z_I: a ridge regression z_I → standardised
//!   phenotype fitted on the enrolment frames, scored on the queries as MSE
//!   per parameter divided by that parameter's variance over the queries
//!   (1.0 = predicting the queries' mean; ≥ 1 = no information). With few
//!   people the fit has few distinct targets: read it as a trend.
//!
//! - a **baseline**: the same identity and E_θ figures for `height`, the
//!   vertical extent of the preprocessed cloud in metres — one number the
//!   sensor measures for free, which the codes should beat;
//! - on request, a **ceiling**: the same for `spectrum`, the true body's
//!   Laplace–Beltrami spectrum ([`super::live_spectrum`]), what a code tied
//!   to the spectrum could reach.
//!
//! Differences from `eval retrieval` (full bodies, leave-one-out): queries
//! never retrieve from their own set, and truth comes from the recordings.
//!
//! This module replays and collects the frames; [`super::live_score`]
//! computes the figures above from them.

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

use serde::Serialize;

use crate::body::{Phenotype, PoseSpec};
use crate::model::Codes;
use crate::pipeline::sinks::{Sink, Written};
use crate::pipeline::Capture;
use crate::pipeline::{Mode, PipelineConfig, RunSummary, Tag};
use crate::train::eval::pose_quaternions;
use crate::{Error, Result};

/// One tagged frame with its ground truth.
#[derive(Debug, Clone)]
pub struct LiveFrame {
    /// Sensor (or booth) id and sequence number.
    pub sensor: String,
    /// Sequence number.
    pub seq: u64,
    /// The codes the pipeline made.
    pub codes: Codes,
    /// Vertical extent of the preprocessed world-frame cloud, metres (a
    /// one-number size cue the sensor gives for free: the `height`
    /// baseline space).
    pub extent_z_m: f32,
    /// log(λᵢ·A) of the frame's true body (empty unless
    /// [`super::live_spectrum::add_true_spectra`] filled it): the
    /// `spectrum` space, the ceiling of a code tied to the spectrum.
    pub true_spectrum: Vec<f32>,
    /// Who it is.
    pub label: String,
    /// Their phenotype β (raw Anny parameters).
    pub phenotype: Phenotype,
    /// Their pose.
    pub pose: PoseSpec,
}

/// A sink that keeps every tag's codes with its frame's ground truth.
/// Frames without truth are counted, not kept.
#[derive(Debug, Clone, Default)]
pub struct TruthCollector {
    frames: Arc<Mutex<Vec<LiveFrame>>>,
    without_truth: Arc<Mutex<u64>>,
}

#[derive(serde::Deserialize)]
struct Truth {
    label: String,
    phenotype: Phenotype,
    #[serde(default)]
    pose: PoseSpec,
}

impl TruthCollector {
    /// The frames kept so far and how many came without truth.
    pub fn take(&self) -> (Vec<LiveFrame>, u64) {
        let frames = self.frames.lock().map(|mut f| std::mem::take(&mut *f));
        let missing = self.without_truth.lock().map(|n| *n);
        (frames.unwrap_or_default(), missing.unwrap_or(0))
    }
}

impl Sink for TruthCollector {
    fn write(&mut self, tag: &Tag, capture: &Capture) -> Result<Written> {
        let frame = &capture.frame;
        let truth = frame
            .ground_truth
            .as_deref()
            .and_then(|t| serde_json::from_str::<Truth>(t).ok());
        let (Some(truth), Some(codes)) = (truth, tag.codes.clone()) else {
            if let Ok(mut n) = self.without_truth.lock() {
                *n += 1;
            }
            return Ok(Written::Stored);
        };
        let (lo, hi) = frame
            .cloud
            .points
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p[2]), hi.max(p[2]))
            });
        let f = LiveFrame {
            sensor: tag.sensor.clone(),
            seq: tag.seq,
            codes,
            extent_z_m: if hi >= lo { hi - lo } else { 0.0 },
            true_spectrum: Vec::new(),
            label: truth.label,
            phenotype: truth.phenotype,
            pose: truth.pose,
        };
        self.frames
            .lock()
            .map_err(|_| Error::invalid("eval live", "collector lock poisoned"))?
            .push(f);
        Ok(Written::Stored)
    }

    fn finish(self: Box<Self>) -> Result<()> {
        Ok(())
    }
}

/// `cfg` made to replay `recordings` (one per configured source, in order,
/// each keeping that source's extrinsic) losslessly through its model (and
/// pose model; `eval live --model` sets them on `cfg`), with no gallery and no sinks of its own. Several sources fuse on device time:
/// recordings of a booth are of hardware-synchronised sensors
/// (firmware-sim `--sync`).
///
/// # Errors
/// When the counts differ.
pub fn replay_config(cfg: &PipelineConfig, recordings: &[PathBuf]) -> Result<PipelineConfig> {
    if recordings.len() != cfg.sources.len() {
        return Err(Error::invalid(
            "eval live",
            format!(
                "the pipeline has {} source(s), {} recording(s) given (one per source, in order)",
                cfg.sources.len(),
                recordings.len()
            ),
        ));
    }
    let mut c = cfg.clone();
    for (s, r) in c.sources.iter_mut().zip(recordings) {
        s.spec = crate::sensor::SourceSpec::recording(r.clone());
    }
    c.mode = Mode::Replay;
    c.fusion_arrival = false;
    c.max_frames = None;
    c.gallery = None;
    c.sinks.clear();
    Ok(c)
}

/// Replays `recordings` through `cfg` (see [`replay_config`]) and returns
/// every tagged frame with its truth, plus the run's summary.
///
/// # Errors
/// Setup failures, a source that failed, or no frame with truth.
pub fn collect(
    cfg: &PipelineConfig,
    recordings: &[PathBuf],
) -> Result<(Vec<LiveFrame>, RunSummary)> {
    let c = replay_config(cfg, recordings)?;
    let sink = TruthCollector::default();
    let summary = crate::pipeline::run_with_sinks(
        &c,
        vec![Box::new(sink.clone())],
        Arc::new(AtomicBool::new(false)),
        None,
    )?;
    let names = || {
        recordings
            .iter()
            .map(|r| r.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    };
    if let Some(e) = &summary.source_error {
        return Err(Error::invalid("eval live", format!("{}: {e}", names())));
    }
    let (mut frames, missing) = sink.take();
    if frames.is_empty() {
        return Err(Error::invalid(
            "eval live",
            format!(
                "{}: no tagged frame carries ground truth ({missing} without)",
                names()
            ),
        ));
    }
    frames.sort_by(|a, b| a.sensor.cmp(&b.sensor).then(a.seq.cmp(&b.seq)));
    Ok((frames, summary))
}

/// Every bone that moves in either set, sorted: the joints E_θ compares
/// (a bone a frame does not name is at rest in it).
pub(super) fn posed_bones(enrolled: &[LiveFrame], queries: &[LiveFrame]) -> Vec<String> {
    enrolled
        .iter()
        .chain(queries)
        .flat_map(|f| f.pose.bones.keys().cloned())
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect()
}

/// One line of `eval live --frames-out`.
#[derive(Serialize)]
struct FrameLine<'a> {
    set: &'a str,
    sensor: &'a str,
    seq: u64,
    label: &'a str,
    phenotype: &'a Phenotype,
    extent_z_m: f32,
    x: &'a [f32],
    z_r: &'a [f32],
    z_e: &'a [f32],
    z_i: &'a [f32],
    logvar_i: &'a [f32],
    /// Joint rotations as unit quaternions `[w, x, y, z]`, one per bone of
    /// [`posed_bones`] in that order: E_θ between two lines is the mean
    /// of 1 − |⟨q, q'⟩| over them.
    pose_q: Vec<[f64; 4]>,
}

/// Writes every frame of both sets to `path` atomically, one JSON object
/// per line (`set` is `enrol` or `query`), in the order they were scored.
///
/// # Errors
/// [`Error::Io`] naming `path`.
pub fn write_frames(
    path: &std::path::Path,
    enrolled: &[LiveFrame],
    queries: &[LiveFrame],
) -> Result<()> {
    let bones = posed_bones(enrolled, queries);
    crate::cloud::write_atomically(path, |w| {
        for (set, frames) in [("enrol", enrolled), ("query", queries)] {
            for f in frames {
                let line = FrameLine {
                    set,
                    sensor: &f.sensor,
                    seq: f.seq,
                    label: &f.label,
                    phenotype: &f.phenotype,
                    extent_z_m: f.extent_z_m,
                    x: &f.codes.x,
                    z_r: &f.codes.z_r,
                    z_e: &f.codes.z_e,
                    z_i: &f.codes.z_i,
                    logvar_i: &f.codes.logvar_i,
                    pose_q: pose_quaternions(&f.pose, &bones)
                        .iter()
                        .map(|q| [q.w, q.i, q.j, q.k])
                        .collect(),
                };
                serde_json::to_writer(&mut *w, &line)?;
                w.write_all(b"\n")?;
            }
        }
        Ok(())
    })
}

//! Running a pipeline: the source actor and the four stages (preprocess →
//! encode → retrieve → sinks), each on its own thread under the one
//! [`run_stage`] runner, joined by bounded crossbeam channels of
//! [`Envelope`]s, watched by the supervisor on this thread.

use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crossbeam_channel::{bounded, Receiver, Sender};

use super::config::PipelineConfig;
use super::encode::EncodeStage;
use super::envelope::Envelope;
use super::prepare::{PreprocessStage, ResampleSeed};
use super::retrieve::{RetrieveStage, Retriever};
use super::sink_stage::{SinkError, SinkSlot, SinkStage};
use super::sinks::Sink;
use super::source_actor::source_actor;
use super::sources::open_sources;
use super::stage::{run_stage, Link, Output};
use super::stats::{Counters, RunSummary, StageId};
use super::supervise::{supervise, StatusFn};
use crate::model::TagEncoder;
use crate::sensor::SourceStats;
use crate::{Error, Result};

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

/// Opens the retriever and checks that its gallery holds this model's codes.
fn open_retriever(cfg: &PipelineConfig, encoder: &TagEncoder) -> Result<Option<Retriever>> {
    let retriever = cfg.gallery.as_ref().map(Retriever::open).transpose()?;
    if let Some(Retriever::Local(g)) = &retriever {
        // `serve` refuses this pairing; so does `run` (#14): every lookup
        // would fail.
        let want = crate::gallery::Dims::of_model(&encoder.arch());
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
        if let Some(super::config::GallerySource::File(path)) =
            cfg.gallery.as_ref().map(|c| &c.source)
        {
            g.check_encoder(path, encoder)?;
        }
    }
    Ok(retriever)
}

/// One bounded queue: its sending end with the receiving end kept to drop
/// the oldest, and the receiving end for the next stage.
fn queue<T>(cap: usize, next: StageId) -> (Output<T>, Receiver<Envelope<T>>) {
    let (tx, rx): (Sender<Envelope<T>>, _) = bounded(cap);
    let out = Output {
        tx,
        oldest: rx.clone(),
        next,
    };
    (out, rx)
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
    let encoder = TagEncoder::load(&cfg.model, cfg.pose_model.as_deref())?;
    let retriever = open_retriever(cfg, &encoder)?;
    let source = open_sources(cfg)?;
    let mut slots = cfg
        .sinks
        .iter()
        .map(SinkSlot::open)
        .collect::<Result<Vec<_>>>()?;
    slots.extend(extra.into_iter().map(SinkSlot::given));

    let c = Arc::new(Counters::default());
    let abandon = Arc::new(AtomicBool::new(false));
    let (to_pre, rx_pre) = queue(cfg.queue, StageId::Preprocess);
    let (to_enc, rx_enc) = queue(cfg.queue, StageId::Encode);
    let (to_ret, rx_ret) = queue(cfg.queue, StageId::Retrieve);
    let (to_sink, rx_sink) = queue(cfg.queue, StageId::Sink);
    let sink_error: SinkError = Arc::new(Mutex::new(None));
    // The sinks run on a thread of their own (not scoped), so a sink stuck
    // in a write cannot keep the pipeline from ending: the wait for it below
    // is bounded by `sink_flush_timeout_ms`.
    let sinks = SinkStage::new(
        slots,
        cfg.on_failure,
        c.clone(),
        stop.clone(),
        sink_error.clone(),
    );
    let sink_link = Link::new(rx_sink, None, cfg.mode, &c, &abandon);
    let sink_thread = std::thread::Builder::new()
        .name("sink".into())
        .spawn(move || run_stage(sinks, sink_link))
        .map_err(|e| Error::io("<thread>", e))?;

    let (spaces, k) = cfg
        .gallery
        .as_ref()
        .map(|g| (g.spaces.clone(), g.k))
        .unwrap_or_default();
    let pre = PreprocessStage::new(
        cfg.preprocess_steps(),
        encoder.card(),
        ResampleSeed::Sequence,
    )
    .with_subsets(cfg.encoder_subsets);
    let enc = EncodeStage::new(encoder, Duration::from_millis(cfg.encoder_delay_ms));
    let ret = RetrieveStage::new(retriever, spaces, k, c.clone());
    let links = (
        Link::new(rx_pre, Some(to_enc), cfg.mode, &c, &abandon),
        Link::new(rx_enc, Some(to_ret), cfg.mode, &c, &abandon),
        Link::new(rx_ret, Some(to_sink), cfg.mode, &c, &abandon),
    );
    let (source_stats, source_error) = std::thread::scope(|s| {
        let (counters, stop, abandon) = (&*c, &*stop, &*abandon);
        let src = s.spawn(move || {
            source_actor(
                cfg,
                source,
                to_pre.tx,
                to_pre.oldest,
                counters,
                stop,
                abandon,
            )
        });
        let stages = [
            s.spawn(move || run_stage(pre, links.0)),
            s.spawn(move || run_stage(enc, links.1)),
            s.spawn(move || run_stage(ret, links.2)),
        ];
        let flush = Duration::from_millis(cfg.sink_flush_timeout_ms);
        supervise(flush, counters, stop, abandon, status, || {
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

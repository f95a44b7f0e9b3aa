//! Each pipeline stage alone (#15), driven by the one runner with a fake
//! upstream — a channel the test fills with envelopes — and its output read
//! from a channel: what it makes is checked against an independent
//! computation, and the runner's accounting (processed, failed, dropped,
//! tags, panics, latency in the header) against what was sent.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use crossbeam_channel::{bounded, Receiver};
use scantag::cloud::PointCloud;
use scantag::gallery::{Dims, Entry, Gallery, Space};
use scantag::model::{Codes, Encoder};
use scantag::pipeline::encode::EncodeStage;
use scantag::pipeline::prepare::{PreprocessStage, ResampleSeed};
use scantag::pipeline::retrieve::{RetrieveStage, Retriever};
use scantag::pipeline::sink_stage::{SinkError, SinkSlot, SinkStage};
use scantag::pipeline::sinks::{Recovery, Sink, Written};
use scantag::pipeline::stage::{run_stage, Link, Output};
use scantag::pipeline::stats::{Counters, StageId};
use scantag::pipeline::{
    Capture, Encoded, Envelope, FailurePolicy, Header, Mode, Prepared, Stage, Tag, Tagged,
};
use scantag::preprocess::{Aabb, Steps};
use scantag::sensor::SensorFrame;
use scantag::Result;

const MODEL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/models/small-bodies");

fn frame(seq: u64, points: Vec<[f32; 3]>) -> SensorFrame {
    SensorFrame {
        sensor: "test".into(),
        seq,
        stamp_ns: 1_000 + seq,
        width: 0,
        height: 0,
        cloud: PointCloud::from_points(points),
        ground_truth: None,
        depth: None,
        intrinsics: None,
        members: Vec::new(),
        member_depth: Vec::new(),
    }
}

/// A blob of `n` points around `c` (deterministic).
fn blob(n: usize, c: [f32; 3]) -> Vec<[f32; 3]> {
    (0..n)
        .map(|i| {
            let t = i as f32 * 0.618;
            [
                c[0] + 0.2 * t.sin(),
                c[1] + 0.2 * (1.7 * t).cos(),
                c[2] + 0.4 * (0.3 * t).sin(),
            ]
        })
        .collect()
}

/// Runs `stage` over `inputs` (header + payload), in `mode`, with an output
/// queue of `cap`; returns what came out (after the stage ended) and the counters.
fn drive<S: Stage + 'static>(
    stage: S,
    inputs: Vec<Envelope<S::In>>,
    mode: Mode,
    cap: usize,
    last: bool,
) -> (Vec<Envelope<S::Out>>, Arc<Counters>)
where
    S::In: 'static,
    S::Out: 'static,
{
    drive_with(
        stage,
        inputs,
        mode,
        cap,
        last,
        Arc::new(Counters::default()),
    )
}

/// As [`drive`], counting into `c`.
fn drive_with<S: Stage + 'static>(
    stage: S,
    inputs: Vec<Envelope<S::In>>,
    mode: Mode,
    cap: usize,
    last: bool,
    c: Arc<Counters>,
) -> (Vec<Envelope<S::Out>>, Arc<Counters>)
where
    S::In: 'static,
    S::Out: 'static,
{
    let abandon = Arc::new(AtomicBool::new(false));
    let (tx_in, rx_in) = bounded(inputs.len().max(1));
    let (tx_out, rx_out): (_, Receiver<Envelope<S::Out>>) = bounded(cap);
    let out = (!last).then(|| Output {
        tx: tx_out,
        oldest: rx_out.clone(),
        next: StageId::Sink,
    });
    for e in inputs {
        tx_in.send(e).unwrap();
    }
    drop(tx_in);
    let link = Link::new(rx_in, out, mode, &c, &abandon);
    std::thread::spawn(move || run_stage(stage, link))
        .join()
        .unwrap();
    (rx_out.try_iter().collect(), c)
}

fn captures(clouds: Vec<Vec<[f32; 3]>>) -> Vec<Envelope<Capture>> {
    clouds
        .into_iter()
        .enumerate()
        .map(|(i, p)| Envelope::capture(frame(i as u64, p), None))
        .collect()
}

#[test]
fn preprocess_stage_makes_the_models_input_and_keeps_its_similarity() {
    let enc = Encoder::load(Path::new(MODEL)).unwrap();
    let geometry = Steps {
        crop: Some(Aabb {
            min: [-1.0, -1.0, -1.0],
            max: [1.0, 1.0, 1.0],
        }),
        ..Default::default()
    };
    let mut inside = blob(900, [0.1, -0.2, 0.3]);
    inside.push([f32::NAN, 0.0, 0.0]);
    inside.push([5.0, 5.0, 5.0]); // cropped
    let outside = blob(50, [4.0, 4.0, 4.0]); // nothing left: skipped
    let stage = PreprocessStage::new(geometry, &enc.card, ResampleSeed::Sequence);
    let (out, c) = drive(
        stage,
        captures(vec![inside, outside]),
        Mode::Replay,
        4,
        false,
    );
    assert_eq!(out.len(), 1);
    assert_eq!(c.preprocess.processed.load(Ordering::Relaxed), 1);
    assert_eq!(c.preprocess.failed.load(Ordering::Relaxed), 1);
    let p: &Prepared = &out[0].payload;
    assert_eq!(out[0].header.seq, 0);
    assert!(out[0].header.timing.preprocess_ms > 0.0);
    // The cleaned world cloud: the blob, without the NaN and the cropped point.
    assert_eq!(p.capture.frame.cloud.len(), 900);
    assert_eq!(p.capture.points_in, 902);
    assert_eq!(p.points.len(), enc.card.input_points);
    // The similarity maps the model's points back onto points of the blob
    // (an independent check: every resampled point is one of the cleaned ones).
    for q in &p.points {
        let w = p.similarity.invert(*q);
        let nearest = p
            .capture
            .frame
            .cloud
            .points
            .iter()
            .map(|b| (0..3).map(|a| (b[a] - w[a]).powi(2)).sum::<f32>())
            .fold(f32::INFINITY, f32::min);
        assert!(
            nearest < 1e-10,
            "{q:?} ↦ {w:?} is no input point ({nearest})"
        );
    }
    // And is the one the model's own steps give for this seed.
    let (_, report) = Encoder::input_steps(&enc.card, 0)
        .run(&p.capture.frame.cloud)
        .unwrap();
    assert_eq!(report.transform, Some(p.similarity));
}

fn prepared(enc: &Encoder, seqs: usize) -> Vec<Envelope<Prepared>> {
    let stage = PreprocessStage::new(Steps::default(), &enc.card, ResampleSeed::Sequence);
    let clouds = (0..seqs)
        .map(|i| blob(600 + 50 * i, [0.0, 0.0, 0.1 * i as f32]))
        .collect();
    drive(stage, captures(clouds), Mode::Replay, seqs, false).0
}

#[test]
fn encode_stage_gives_the_encoders_codes_in_order() {
    let enc = Encoder::load(Path::new(MODEL)).unwrap();
    let input = prepared(&enc, 3);
    let want: Vec<Codes> = input
        .iter()
        .map(|e| enc.encode(&e.payload.points).unwrap())
        .collect();
    let (out, c) = drive(
        EncodeStage::new(enc, Duration::ZERO),
        input,
        Mode::Replay,
        4,
        false,
    );
    assert_eq!(c.encode.processed.load(Ordering::Relaxed), 3);
    let got: Vec<(u64, &Codes)> = out
        .iter()
        .map(|e| (e.header.seq, &e.payload.codes))
        .collect();
    assert_eq!(
        got,
        want.iter()
            .enumerate()
            .map(|(i, w)| (i as u64, w))
            .collect::<Vec<_>>()
    );
    assert!(out.iter().all(|e| e.header.timing.encode_ms > 0.0));
}

/// `[model] subsets = K`: the preprocess stage draws K random subsets of
/// the cleaned cloud (the first as with one subset), and the encode stage
/// gives the average of their codes — checked against encoding each subset
/// alone and averaging by hand.
#[test]
fn several_subsets_are_encoded_and_averaged() {
    let enc = Encoder::load(Path::new(MODEL)).unwrap();
    let k = 4;
    let stage =
        PreprocessStage::new(Steps::default(), &enc.card, ResampleSeed::Sequence).with_subsets(k);
    let one = prepared(&enc, 1);
    let (out, _) = drive(
        stage,
        captures(vec![blob(600, [0.0, 0.0, 0.0])]),
        Mode::Replay,
        4,
        false,
    );
    let p = &out[0].payload;
    assert_eq!(p.points, one[0].payload.points, "subset 0 is the usual one");
    assert_eq!(p.similarity, one[0].payload.similarity);
    assert_eq!(p.more_points.len(), k - 1);
    for m in &p.more_points {
        assert_eq!(m.len(), enc.card.input_points);
        assert_ne!(m, &p.points, "each subset is drawn afresh");
    }
    let singles: Vec<Codes> = std::iter::once(&p.points)
        .chain(&p.more_points)
        .map(|c| enc.encode(c).unwrap())
        .collect();
    let (coded, _) = drive(
        EncodeStage::new(enc.clone(), Duration::ZERO),
        out,
        Mode::Replay,
        4,
        false,
    );
    let got = &coded[0].payload.codes;
    for (i, g) in got.z_i.iter().enumerate() {
        let want = singles.iter().map(|c| c.z_i[i]).sum::<f32>() / k as f32;
        assert!((g - want).abs() < 1e-4, "z_I[{i}]: {g} vs {want}");
    }
    for (i, g) in got.x.iter().enumerate() {
        let want = singles.iter().map(|c| c.x[i]).sum::<f32>() / k as f32;
        assert!((g - want).abs() < 1e-4, "X[{i}]: {g} vs {want}");
    }
    assert_ne!(got.z_i, singles[0].z_i);
}

fn encoded(n: usize) -> (Vec<Envelope<Encoded>>, Encoder) {
    let enc = Encoder::load(Path::new(MODEL)).unwrap();
    let stage = EncodeStage::new(enc.clone(), Duration::ZERO);
    (
        drive(stage, prepared(&enc, n), Mode::Replay, n, false).0,
        enc,
    )
}

#[test]
fn retrieve_stage_tags_with_the_nearest_entries() {
    let (input, enc) = encoded(3);
    // A gallery of 12 made-up entries; the reference is a linear scan.
    let dims = Dims::of_model(&enc.card.arch);
    let mut g = Gallery::new(dims);
    let mut rows = Vec::new();
    for i in 0..12 {
        let f = |w: usize, s: f32| (0..w).map(|j| ((i * 7 + j) as f32 * s).sin()).collect();
        let codes = Codes {
            r: [1.0, 0.0, 0.0, 0.0],
            x: f(dims.x, 0.3),
            z_r: f(dims.z_r, 0.5),
            z_e: f(dims.z_e, 0.7),
            z_i: f(dims.z_i, 1.1),
            logvar_r: vec![],
            logvar_e: vec![],
            logvar_i: vec![],
        };
        rows.push((format!("e{i}"), codes.clone()));
        g.add(Entry {
            id: format!("e{i}"),
            label: format!("person-{}", i % 4),
            metadata: serde_json::json!({"i": i}),
            source: String::new(),
            codes,
        })
        .unwrap();
    }
    let c0 = Arc::new(Counters::default());
    let stage = RetrieveStage::new(
        Some(Retriever::Local(Box::new(g))),
        vec![Space::Shape, Space::Pose],
        3,
        c0,
    );
    let similarities: Vec<_> = input.iter().map(|e| e.payload.similarity).collect();
    let (out, c) = drive(stage, input, Mode::Replay, 4, false);
    assert_eq!(c.retrieve.processed.load(Ordering::Relaxed), 3);
    for (e, sim) in out.iter().zip(similarities) {
        let t = &e.payload.tag;
        let codes = t.codes.as_ref().unwrap();
        assert_eq!((t.seq, t.stamp_ns), (e.header.seq, e.header.stamp_ns));
        assert_eq!(t.similarity, Some(sim));
        for space in [Space::Shape, Space::Pose] {
            let q = space.vector(codes);
            let mut scan: Vec<(f32, &str)> = rows
                .iter()
                .map(|(id, r)| {
                    let v = space.vector(r);
                    let d = v.iter().zip(&q).map(|(a, b)| (a - b).powi(2)).sum::<f32>();
                    (d.sqrt(), id.as_str())
                })
                .collect();
            scan.sort_by(|a, b| a.0.total_cmp(&b.0));
            let m = &t.matches[space.name()];
            let ids: Vec<&str> = m.iter().map(|m| m.id.as_str()).collect();
            assert_eq!(ids, scan[..3].iter().map(|s| s.1).collect::<Vec<_>>());
            for (m, s) in m.iter().zip(&scan) {
                assert!((m.distance - s.0).abs() < 1e-4, "{} vs {}", m.distance, s.0);
                assert!(m.metadata.is_null(), "tags leave metadata in the gallery");
            }
        }
    }
}

/// A sink that fails its first `fail` writes and keeps the rest.
struct Flaky {
    fail: usize,
    recovery: Recovery,
    kept: Arc<Mutex<Vec<u64>>>,
}

impl Sink for Flaky {
    fn write(&mut self, tag: &Tag, _: &Capture) -> Result<Written> {
        if self.fail > 0 {
            self.fail -= 1;
            return Err(scantag::Error::invalid("flaky", "refused on purpose"));
        }
        self.kept.lock().unwrap().push(tag.seq);
        Ok(Written::Stored)
    }
    fn recovery(&self) -> Recovery {
        self.recovery
    }
    fn finish(self: Box<Self>) -> Result<()> {
        Ok(())
    }
}

fn tagged(n: usize) -> Vec<Envelope<Tagged>> {
    let (input, _) = encoded(n);
    drive(
        RetrieveStage::new(None, vec![], 3, Arc::new(Counters::default())),
        input,
        Mode::Replay,
        n,
        false,
    )
    .0
}

fn sink_run(
    recovery: Recovery,
    policy: FailurePolicy,
) -> (Vec<u64>, Arc<Counters>, Option<String>, bool) {
    let kept = Arc::new(Mutex::new(Vec::new()));
    let flaky = Flaky {
        fail: 1,
        recovery,
        kept: kept.clone(),
    };
    let c = Arc::new(Counters::default());
    let stop = Arc::new(AtomicBool::new(false));
    let error: SinkError = Arc::new(Mutex::new(None));
    let stage = SinkStage::new(
        vec![SinkSlot::given(Box::new(flaky))],
        policy,
        c.clone(),
        stop.clone(),
        error.clone(),
    );
    let (_, c) = drive_with(stage, tagged(3), Mode::Replay, 1, true, c);
    let e = error.lock().unwrap().clone();
    let kept = kept.lock().unwrap().clone();
    (kept, c, e, stop.load(Ordering::Relaxed))
}

#[test]
fn a_sink_that_declares_retry_keeps_going_and_one_that_cannot_reopen_gives_up() {
    let restart = FailurePolicy::Restart {
        max_restarts: 2,
        backoff_ms: 1,
    };
    // Retry: the failed tag is lost (counted), the next ones are written.
    let (kept, c, error, stopped) = sink_run(Recovery::Retry, restart);
    assert_eq!(kept, vec![1, 2]);
    assert_eq!(c.sink.failed.load(Ordering::Relaxed), 1);
    assert_eq!(c.tags.load(Ordering::Relaxed), 2);
    assert_eq!(c.sink_restarts.load(Ordering::Relaxed), 1);
    assert!(error.is_none() && !stopped);
    // Reopen, but a caller's sink has no configuration to reopen from: the
    // pipeline is told to stop, with the reason.
    let (kept, c, error, stopped) = sink_run(Recovery::Reopen, restart);
    assert!(kept.is_empty());
    assert_eq!(c.tags.load(Ordering::Relaxed), 0);
    assert_eq!(c.sink.failed.load(Ordering::Relaxed), 3);
    assert!(error.unwrap().contains("refused on purpose"));
    assert!(stopped);
}

#[test]
fn every_tag_reaching_the_last_stage_is_timed_end_to_end() {
    let (kept, c, _, _) = sink_run(Recovery::Retry, FailurePolicy::Stop);
    // Under `stop` a failed write gives up even when the sink could retry.
    assert!(kept.is_empty());
    assert_eq!(c.sink.failed.load(Ordering::Relaxed), 3);
    let (_, c, _, _) = sink_run(
        Recovery::Retry,
        FailurePolicy::Restart {
            max_restarts: 1,
            backoff_ms: 1,
        },
    );
    assert_eq!(c.tags.load(Ordering::Relaxed), 2);
    assert!(c.total.quantile_ms(0.5) > 0.0);
}

/// A stage that panics on odd sequence numbers and errs on 4.
struct Moody;

impl Stage for Moody {
    type In = u64;
    type Out = u64;
    const ID: StageId = StageId::Encode;
    fn process(&mut self, h: &Header, x: u64) -> Result<Option<u64>> {
        if h.seq == 4 {
            return Err(scantag::Error::invalid("moody", "four"));
        }
        assert!(h.seq.is_multiple_of(2), "odd");
        Ok(Some(x * 10))
    }
}

fn numbers(n: u64) -> Vec<Envelope<u64>> {
    (0..n)
        .map(|i| {
            let e = Envelope::capture(frame(i, vec![]), None);
            Envelope {
                header: e.header,
                payload: i,
            }
        })
        .collect()
}

#[test]
fn the_runner_counts_panics_and_errors_and_carries_on() {
    let (out, c) = drive(Moody, numbers(8), Mode::Replay, 8, false);
    let got: Vec<u64> = out.iter().map(|e| e.payload).collect();
    assert_eq!(got, vec![0, 20, 60]);
    assert_eq!(c.encode.processed.load(Ordering::Relaxed), 3);
    assert_eq!(c.encode.failed.load(Ordering::Relaxed), 5);
}

/// A stage that hands every input on unchanged.
struct Pass;

impl Stage for Pass {
    type In = u64;
    type Out = u64;
    const ID: StageId = StageId::Retrieve;
    fn process(&mut self, _: &Header, x: u64) -> Result<Option<u64>> {
        Ok(Some(x))
    }
}

#[test]
fn live_mode_drops_the_oldest_when_the_next_stage_is_behind() {
    // Nobody reads the 2-deep output: live keeps the two newest of ten and
    // counts eight drops at the next stage; replay would block, so it is
    // given room for all.
    let (out, c) = drive(Pass, numbers(10), Mode::Live, 2, false);
    assert_eq!(
        out.iter().map(|e| e.payload).collect::<Vec<_>>(),
        vec![8, 9]
    );
    assert_eq!(c.retrieve.processed.load(Ordering::Relaxed), 10);
    assert_eq!(c.sink.dropped.load(Ordering::Relaxed), 8);
    let (out, c) = drive(Pass, numbers(10), Mode::Replay, 10, false);
    assert_eq!(out.len(), 10);
    assert_eq!(c.sink.dropped.load(Ordering::Relaxed), 0);
}

//! The actor pipeline (issue #7): every shipped pipeline file parses; bad
//! files name the line; a replay of the shipped recording through the
//! shipped (trained) model and gallery gives identical tags on two runs, one
//! per frame, in order, whose shape matches name the recording's person far
//! more often than chance; and live mode accounts for every frame when the
//! encoder is slowed on purpose (tags + drops + failures = frames in).

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use scantag::pipeline::{run, GallerySource, Mode, PipelineConfig, SinkConfig};
use scantag::sensor::SourceSpec;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
/// Required top-1 same-person rate by shape (chance: 1/3). Measured 0.817,
/// 147 of 180, with `models/small-views-sw30`, the default of every
/// pipeline since session 26 (chosen on forty validation people, README
/// "One model for both layouts"). Before it: `small-views-distill` 0.806
/// (session 22), `small-views-warm` seed 1
/// 0.850, seed 0 0.911 (when this floor was 0.90), `small-views-zeta`
/// 0.983, the whole-body model of #12 0.583. A regression guard for the
/// shipped folder, not what chooses it (README "Latent distillation").
const SAME_PERSON_AT_LEAST: f64 = 0.75;

#[test]
fn every_shipped_pipeline_parses() {
    let mut n = 0;
    for e in std::fs::read_dir(Path::new(ROOT).join("pipelines")).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "toml") {
            PipelineConfig::load(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            n += 1;
        }
    }
    assert!(n >= 3);
}

#[test]
fn a_paced_recording_is_still_a_recording_resolved_against_the_file() {
    // `x.mcap?realtime=1` was live mode with an unresolved path before #15:
    // two sniffers disagreed on it.
    let text = "[[source]]\nurl = \"r/x.mcap?realtime=1\"\n[model]\npath = \"m\"\n";
    let cfg = PipelineConfig::parse(Path::new("p.toml"), text, Path::new("/etc/st")).unwrap();
    assert_eq!(cfg.mode, scantag::pipeline::Mode::Replay);
    assert_eq!(
        cfg.sources[0].spec,
        scantag::sensor::SourceSpec::Replay {
            path: "/etc/st/r/x.mcap".into(),
            realtime: true
        }
    );
}

#[test]
fn a_nats_sink_takes_its_defaults_and_its_overflow_from_the_mode() {
    let text = |mode: &str| {
        format!(
            "[pipeline]\nmode = \"{mode}\"\n[[source]]\nurl = \"x.mcap\"\n[model]\npath = \"m\"\n\
             [[sink]]\nkind = \"nats\"\nurl = \"nats://a:4222, nats://b:4222\"\n"
        )
    };
    for (mode, drop_oldest) in [("live", true), ("replay", false)] {
        let cfg = PipelineConfig::parse(Path::new("p.toml"), &text(mode), Path::new("/")).unwrap();
        let scantag::pipeline::SinkConfig::Nats(n) = &cfg.sinks[0] else {
            panic!("{:?}", cfg.sinks)
        };
        assert_eq!(n.drop_oldest, drop_oldest, "{mode}");
        assert_eq!(
            (n.stream.as_str(), n.subject.as_str(), n.site.as_str()),
            ("SCANTAG_TAGS", "scantag.tags.{site}.{sensor}", "default")
        );
        assert_eq!((n.buffer, n.replicas), (1024, 1));
    }
}

#[test]
fn a_foxglove_sink_is_loopback_and_waits_for_nobody_by_default() {
    let text =
        "[[source]]\nurl = \"x.mcap\"\n[model]\npath = \"m\"\n[[sink]]\nkind = \"foxglove\"\n";
    let cfg = PipelineConfig::parse(Path::new("p.toml"), text, Path::new("/")).unwrap();
    let scantag::pipeline::SinkConfig::Foxglove(f) = &cfg.sinks[0] else {
        panic!("{:?}", cfg.sinks)
    };
    assert_eq!(f.listen, "127.0.0.1:8765");
    assert_eq!(
        (f.backlog, f.depth, f.wait_for_viewer_ms, f.linger_ms),
        (1024, true, 0, 250)
    );
}

#[test]
fn bad_pipeline_files_name_the_line() {
    let p = Path::new("bad.toml");
    let base = "[[source]]\nurl = \"x.mcap\"\n[model]\npath = \"m\"\n";
    for (text, needle) in [
        (format!("{base}[preprocess]\nvoxle = 0.01\n"), "line 6"),
        (format!("{base}[pipeline]\nmode = \"fast\"\n"), "line 6"),
        (
            format!("{base}[gallery]\npath = \"g\"\nspaces = [\"colour\"]\n"),
            "colour",
        ),
        (format!("{base}[preprocess]\nvoxel = -1.0\n"), "line 6"),
        (
            format!("{base}[pipeline]\non_failure = \"retry\"\n"),
            "line 6",
        ),
        (format!("{base}[pipeline]\nqueue = 0\n"), "line 6"),
        ("[[source]]\nurl = \"x.mcap\"\n[model]\npath = \"m\"\nsubsets = 0\n".to_string(), "line 5"),
        ("[[source]]\nurl = \"x.mcap\"\n[model]\npath = \"m\"\nsubsets = 65\n".to_string(), "1..=64"),
        (format!("{base}[gallery]\npath = \"g\"\nk = 0\n"), "line 7"),
        (
            format!("{base}[gallery]\npath = \"g\"\nurl = \"http://127.0.0.1:1\"\n"),
            "exactly one",
        ),
        (format!("{base}[gallery]\nurl = \"ftp://x\"\n"), "line 6"),
        (
            format!("{base}[[sink]]\nkind = \"daemon\"\nurl = \"localhost\"\n"),
            "http://",
        ),
        (
            format!("{base}[[sink]]\nkind = \"nats\"\nurl = \"localhost:4222\"\n"),
            "nats://HOST:PORT",
        ),
        (
            format!("{base}[gallery]\nurl = \"nats://127.0.0.1:4222\"\n"),
            "line 6",
        ),
        (
            format!("{base}[gallery]\nurl = \"nats://a:1,,b:2/g\"\n"),
            "/NAME",
        ),
        (
            format!("{base}[[sink]]\nkind = \"nats\"\nurl = \"nats://h:1\"\nsite = \"a.b\"\n"),
            "subject token",
        ),
        (
            format!("{base}[[sink]]\nkind = \"nats\"\nurl = \"nats://h:1\"\nbuffer = 0\n"),
            "buffer must be in",
        ),
        (
            format!("{base}[[sink]]\nkind = \"nats\"\nurl = \"nats://h:1\"\nsubject = \"a.>\"\n"),
            "subject `a.>`",
        ),
        (
            format!("{base}[[sink]]\nkind = \"nats\"\nurl = \"nats://h:1\"\nbufer = 9\n"),
            "bufer",
        ),
        (
            format!("{base}[[sink]]\nkind = \"foxglove\"\nlisten = \"8765\"\n"),
            "expected HOST:PORT",
        ),
        (
            format!("{base}[[sink]]\nkind = \"foxglove\"\nlisten = \"127.0.0.1:99999\"\n"),
            "expected HOST:PORT",
        ),
        (
            format!("{base}[[sink]]\nkind = \"foxglove\"\nbacklog = 0\n"),
            "backlog must be in",
        ),
        (
            format!("{base}[[sink]]\nkind = \"foxglove\"\nwait_for_viewer_ms = 3600000\n"),
            "wait_for_viewer_ms must be at most",
        ),
        (
            format!("{base}[[sink]]\nkind = \"foxglove\"\nport = 1\n"),
            "port",
        ),
        ("[model]\npath = \"m\"\n".to_string(), "source"),
        (format!("{base}[fusion]\ntime_base = \"gps\"\n"), "line 6"),
        (
            format!("{base}[gallery]\npath = \"g\"\nspaces = [\"z\", \"colour\"]\n"),
            "line 7",
        ),
        (
            "[[source]]\nurl = \"tcp://x\"\n[model]\npath = \"m\"\n".to_string(),
            "line 2",
        ),
        (
            "[[source]]\nurl = \"x.mcap?realtime=2\"\n[model]\npath = \"m\"\n".to_string(),
            "line 2",
        ),
        (
            "[[source]]\nurl = \"x.mcap\"\nextrinsic = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]\n[model]\npath = \"m\"\n".to_string(),
            "line 3",
        ),
        (
            format!("{base}[preprocess]\noutliers = {{ neighbors = 20, std_ratio = inf }}\n"),
            "line 6",
        ),
        (
            format!("{base}[preprocess]\noutliers = {{ neighbors = 20, std_ratio = 0.0 }}\n"),
            "line 6",
        ),
        (
            format!("{base}[preprocess]\noutliers = {{ neighbors = 0, std_ratio = 2.0 }}\n"),
            "line 6",
        ),
        (
            format!("{base}[preprocess]\noutliers = {{ neighbors = 1001, std_ratio = 2.0 }}\n"),
            "line 6",
        ),
        (format!("{base}[preprocess]\nvoxel = 11.0\n"), "line 6"),
        (format!("{base}[preprocess]\nvoxel = nan\n"), "line 6"),
        (
            format!("{base}[preprocess]\ncrop = {{ min = [1.0, 0.0, 0.0], max = [0.0, 1.0, 1.0] }}\n"),
            "line 6",
        ),
        (format!("{base}[pipeline]\nqueue = 1025\n"), "line 6"),
        (format!("{base}[fusion]\ntolerance_ms = 0.0\n"), "line 6"),
        (format!("{base}[fusion]\ntolerance_ms = nan\n"), "line 6"),
        (
            "[[source]]\nurl = \"serial:///dev/ttyACM0?baud=0\"\n[model]\npath = \"m\"\n".to_string(),
            "line 2",
        ),
        (
            "[[source]]\nurl = \"serial:///dev/ttyACM0?baud=9600&baud=115200\"\n[model]\npath = \"m\"\n".to_string(),
            "line 2",
        ),
        (
            "[[source]]\nurl = \"serial:///dev/ttyACM0?rate=0\"\n[model]\npath = \"m\"\n".to_string(),
            "line 2",
        ),
        (
            "[[source]]\nurl = \"serial:///dev/ttyACM0?handshake_s=0\"\n[model]\npath = \"m\"\n".to_string(),
            "line 2",
        ),
        (
            "[[source]]\nurl = \"serial:///dev/ttyACM0?baud=9600.5\"\n[model]\npath = \"m\"\n".to_string(),
            "line 2",
        ),
        ("[[source]]\nurl = \"x.mcap\"\n".to_string(), "model"),
    ] {
        let e = PipelineConfig::parse(p, &text, Path::new("."))
            .err()
            .unwrap_or_else(|| panic!("accepted: {text}"))
            .to_string();
        assert!(
            e.contains(needle) && e.contains("bad.toml"),
            "{needle}: {e}"
        );
    }
}

fn replay_config(out: &Path) -> PipelineConfig {
    let mut cfg = PipelineConfig::load(&Path::new(ROOT).join("pipelines/replay.toml")).unwrap();
    // Paths in the file are relative to the repository root.
    cfg.sources[0].spec =
        SourceSpec::recording(Path::new(ROOT).join("recordings/front-3people.mcap"));
    cfg.model = Path::new(ROOT).join(&cfg.model);
    cfg.pose_model = cfg.pose_model.map(|p| Path::new(ROOT).join(p));
    if let Some(g) = cfg.gallery.as_mut() {
        g.source = GallerySource::File(Path::new(ROOT).join("recordings/3people-enrolled.gallery"));
    }
    cfg.sinks = vec![SinkConfig::Jsonl {
        path: out.to_path_buf(),
        no_timing: true,
    }];
    cfg
}

/// Runs `cfg` to the end of its source, no status line.
fn run_to_end(cfg: &PipelineConfig) -> scantag::pipeline::RunSummary {
    run(cfg, Arc::new(AtomicBool::new(false)), None).unwrap()
}

/// The tags `pipelines/replay.toml` gives: recorded when the pipeline became
/// typed stages (#15; the same bytes as the build before that redesign,
/// once the new `similarity` and `members` fields are taken out), and
/// rewritten in session 14 when the file's model became
/// `models/small-views-metric` with 8 averaged subsets (#13), and in
/// session 21 for `models/small-views-warm`, in session 22 for
/// `models/small-views-distill`, in session 26 for
/// `models/small-views-sw30`, and in session 37 for its pose model
/// `models/small-bodies` (`[model] pose_path`: z_E and the pose matches
/// moved, z_R and z_I did not). Rewrite with
/// `SCANTAG_BLESS=1 cargo test --test pipeline replay_tags_match` after a
/// change that is meant to move them.
const GOLDEN_TAGS: &str = "tests/data/replay-tags.jsonl";

/// Codes may differ in their last bits on another CPU (tract picks its
/// kernels at run time); everything the geometry decides must not.
const CODE_TOLERANCE: f64 = 1e-3;

#[test]
fn replay_tags_match_the_golden_file() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("tags.jsonl");
    run_to_end(&replay_config(&out));
    let golden_path = Path::new(ROOT).join(GOLDEN_TAGS);
    let got = std::fs::read_to_string(&out).unwrap();
    if std::env::var_os("SCANTAG_BLESS").is_some() {
        std::fs::write(&golden_path, &got).unwrap();
    }
    let want = std::fs::read_to_string(&golden_path).unwrap();
    assert_eq!(got.lines().count(), want.lines().count());
    let mut same_top = 0;
    for (i, (g, w)) in got.lines().zip(want.lines()).enumerate() {
        let g: serde_json::Value = serde_json::from_str(g).unwrap();
        let w: serde_json::Value = serde_json::from_str(w).unwrap();
        for key in [
            "sensor",
            "seq",
            "stamp_ns",
            "points_in",
            "points_out",
            "truth_label",
        ] {
            assert_eq!(g[key], w[key], "tag {i}: {key}");
        }
        let floats = |v: &serde_json::Value| -> Vec<f64> {
            v.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect()
        };
        for key in ["z_r", "z_e", "z_i"] {
            let (a, b) = (floats(&g[key]), floats(&w[key]));
            assert_eq!(a.len(), b.len(), "tag {i}: {key}");
            for (x, y) in a.iter().zip(&b) {
                assert!((x - y).abs() <= CODE_TOLERANCE, "tag {i}: {key} {x} vs {y}");
            }
        }
        // The similarity comes from the preprocessed cloud alone: exact.
        assert_eq!(g["similarity"], w["similarity"], "tag {i}: similarity");
        let top = |v: &serde_json::Value, space: &str| v["matches"][space][0]["id"].clone();
        same_top += usize::from(top(&g, "shape") == top(&w, "shape"));
    }
    // A near-tie may flip on another CPU's rounding; a regression flips many.
    let n = want.lines().count();
    assert!(
        same_top + 3 >= n,
        "{same_top} of {n} top shape matches as recorded"
    );
}

/// The extrinsic `recordings/front-3people.mcap` declares.
fn recorded_extrinsic() -> [f64; 16] {
    let info = scantag::recording::inspect(&Path::new(ROOT).join("recordings/front-3people.mcap"))
        .unwrap();
    info.sensors[0].extrinsic
}

#[test]
fn the_recorded_extrinsic_gives_the_tags_a_hand_copied_one_gives() {
    // #15: replay.toml no longer repeats the matrix the recording declares.
    let d = tempfile::tempdir().unwrap();
    let (from_file, by_hand, none) = (
        d.path().join("file.jsonl"),
        d.path().join("hand.jsonl"),
        d.path().join("identity.jsonl"),
    );
    run_to_end(&replay_config(&from_file));
    let mut hand = replay_config(&by_hand);
    hand.sources[0].extrinsic = Some(recorded_extrinsic());
    run_to_end(&hand);
    let text = |p: &Path| std::fs::read_to_string(p).unwrap();
    assert_eq!(text(&from_file).lines().count(), 180);
    assert_eq!(text(&from_file), text(&by_hand));
    // The file's own line still wins: an identity override leaves the cloud
    // in the camera frame, where the world crop keeps almost nothing.
    let mut identity = replay_config(&none);
    identity.sources[0].extrinsic = Some(scantag::recording::IDENTITY);
    let s = run_to_end(&identity);
    assert!(s.tags < 180, "{s:?}");
    // …and, without the crop, a recording of that run declares the
    // extrinsic it applied, not the one the source recording declares.
    let tagged = d.path().join("identity.mcap");
    identity.crop = None;
    identity.max_frames = Some(5);
    identity.sinks.push(SinkConfig::Mcap {
        path: tagged.clone(),
    });
    let s = run_to_end(&identity);
    assert_eq!(s.tags, 5, "{s:?}");
    let info = scantag::recording::inspect(&tagged).unwrap();
    assert_eq!(info.sensors[0].extrinsic, scantag::recording::IDENTITY);
}

#[test]
fn replay_is_deterministic_and_lossless() {
    let d = tempfile::tempdir().unwrap();
    let (a, b) = (d.path().join("a.jsonl"), d.path().join("b.jsonl"));
    let sa = run_to_end(&replay_config(&a));
    let sb = run_to_end(&replay_config(&b));
    assert_eq!((sa.frames_in, sa.tags), (180, 180), "{sa:?}");
    assert_eq!(sb.tags, 180);
    let (ta, tb) = (
        std::fs::read_to_string(&a).unwrap(),
        std::fs::read_to_string(&b).unwrap(),
    );
    assert_eq!(ta, tb, "two replays must give identical tags");
    // Each stage's thread CPU (Linux): positive, and all of it together no
    // more than the wall time on every core of the machine.
    let cores = std::thread::available_parallelism().unwrap().get() as f64;
    let mut cpu_s = 0.0;
    for (name, st) in &sa.stages {
        let per = st
            .cpu_ms_per_frame
            .unwrap_or_else(|| panic!("{name}: no CPU time"));
        assert!(per > 0.0, "{name}: {per}");
        cpu_s += per * (st.processed + st.failed) as f64 / 1e3;
    }
    assert!(
        cpu_s <= sa.seconds * cores * 1.05,
        "{cpu_s:.3} CPU s in {:.3} s on {cores} cores",
        sa.seconds
    );
    let tags: Vec<serde_json::Value> = ta
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    for (i, t) in tags.iter().enumerate() {
        assert_eq!(t["seq"].as_u64(), Some(i as u64), "in order, none lost");
        assert_eq!(t["z_i"].as_array().unwrap().len(), 5);
        assert_eq!(t["matches"]["shape"].as_array().unwrap().len(), 3);
        // Three people enrolled: each once, nearest mean first.
        let people = t["matches"]["person"].as_array().unwrap();
        let named: std::collections::BTreeSet<_> = people
            .iter()
            .map(|p| p["label"].as_str().unwrap())
            .collect();
        assert_eq!(named.len(), 3);
        assert!(people
            .windows(2)
            .all(|w| w[0]["distance"].as_f64() <= w[1]["distance"].as_f64()));
        assert!(t["truth_label"].as_str().unwrap().starts_with("person-"));
        assert!(t.get("timing").is_none());
    }
    // Ground truth: the gallery enrolls the same three people in other
    // poses (recordings/enrol-3people.mcap, 15 frames each); a query frame's
    // nearest shape entry should be the same person. Chance is 1/3.
    let hits = tags
        .iter()
        .filter(|t| t["matches"]["shape"][0]["label"] == t["truth_label"])
        .count();
    let rate = hits as f64 / tags.len() as f64;
    eprintln!(
        "shape top-1 names the person in {hits}/{} frames ({rate:.3})",
        tags.len()
    );
    assert!(
        rate >= SAME_PERSON_AT_LEAST,
        "same-person shape retrieval {rate:.3}, chance 0.333, required {SAME_PERSON_AT_LEAST}"
    );
    // The person match (nearest mean of each person's 15 enrolled codes):
    // 148 of 180 (0.82) with the shipped model (`small-views-distill`
    // 152), the same floor.
    let by_mean = tags
        .iter()
        .filter(|t| t["matches"]["person"][0]["label"] == t["truth_label"])
        .count() as f64
        / tags.len() as f64;
    assert!(by_mean >= SAME_PERSON_AT_LEAST, "person match {by_mean:.3}");
}

/// The MCAP sink writes each frame's camera-frame depth image, so it must
/// declare the pipeline's extrinsic: replaying the tagged recording through
/// the same pipeline reads that extrinsic back and gives the same tags.
#[test]
fn tagged_mcap_declares_the_extrinsic_and_replays_to_the_same_tags() {
    let d = tempfile::tempdir().unwrap();
    let (first, second, tagged) = (
        d.path().join("first.jsonl"),
        d.path().join("second.jsonl"),
        d.path().join("tagged.mcap"),
    );
    let mut cfg = replay_config(&first);
    assert_eq!(
        cfg.sources[0].extrinsic, None,
        "replay.toml relies on the recording's"
    );
    let extrinsic = recorded_extrinsic();
    assert_ne!(extrinsic, scantag::recording::IDENTITY);
    cfg.sinks.push(SinkConfig::Mcap {
        path: tagged.clone(),
    });
    let s = run_to_end(&cfg);
    assert_eq!(s.tags, 180, "{s:?}");
    let info = scantag::recording::inspect(&tagged).unwrap();
    assert!(info.finished && info.damage.is_none(), "{info:?}");
    assert_eq!(info.sensors.len(), 1);
    assert_eq!(info.sensors[0].extrinsic, extrinsic);
    let tags_channel = info.channels.iter().find(|c| c.topic == "/tags");
    assert_eq!(tags_channel.map(|c| c.count), Some(180), "{info:?}");
    // Replay the tagged file: the runner takes its extrinsic from the file.
    let mut again = replay_config(&second);
    again.sources[0].spec = SourceSpec::recording(tagged.clone());
    run_to_end(&again);
    let codes = |p: &Path| -> Vec<serde_json::Value> {
        std::fs::read_to_string(p)
            .unwrap()
            .lines()
            .map(|l| {
                let t: serde_json::Value = serde_json::from_str(l).unwrap();
                serde_json::json!([t["seq"], t["z_r"], t["z_e"], t["z_i"], t["matches"]])
            })
            .collect()
    };
    assert_eq!(codes(&first), codes(&second));
}

#[test]
fn live_mode_accounts_for_every_frame_when_the_encoder_is_slow() {
    let d = tempfile::tempdir().unwrap();
    let mut cfg = replay_config(&d.path().join("t.jsonl"));
    cfg.mode = Mode::Live;
    cfg.queue = 1;
    cfg.encoder_delay_ms = 40;
    let s = run_to_end(&cfg);
    let dropped: u64 = s.dropped.values().sum();
    let failed: u64 = s.failed.values().sum();
    assert_eq!(s.frames_in, 180);
    assert!(
        dropped > 50,
        "a 40 ms encoder behind a free-running replay must drop: {s:?}"
    );
    assert_eq!(
        s.tags + dropped + failed,
        s.frames_in,
        "every frame is a tag, a drop or a failure: {s:?}"
    );
    let lines = std::fs::read_to_string(d.path().join("t.jsonl"))
        .unwrap()
        .lines()
        .count() as u64;
    assert_eq!(lines, s.tags);
}

/// A damaged recording fails the source mid-run: `stop` ends the run with the
/// frames before the damage tagged and the reason reported; `restart` reopens
/// the source `max_restarts` times (replaying the good prefix again each time)
/// and then reports the failure with the restart count.
#[test]
fn a_failing_source_stops_or_restarts_as_the_file_says() {
    let d = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(Path::new(ROOT).join("recordings/front-3people.mcap")).unwrap();
    let cut = d.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 3]).unwrap();
    let mut cfg = replay_config(&d.path().join("t.jsonl"));
    cfg.sources[0].spec = SourceSpec::recording(cut.clone());
    let s = run_to_end(&cfg);
    let prefix = s.frames_in;
    assert!(prefix > 10 && prefix < 180, "{s:?}");
    assert_eq!(
        s.tags, prefix,
        "every frame before the damage is tagged: {s:?}"
    );
    assert!(
        s.source_error.as_deref().unwrap().contains("cut.mcap"),
        "{s:?}"
    );
    cfg.on_failure = scantag::pipeline::FailurePolicy::Restart {
        max_restarts: 2,
        backoff_ms: 10,
    };
    let s = run_to_end(&cfg);
    assert_eq!(s.source_restarts, 2, "{s:?}");
    assert_eq!(
        s.frames_in,
        3 * prefix,
        "the prefix again after each restart: {s:?}"
    );
    assert!(
        s.source_error
            .as_deref()
            .unwrap()
            .contains("after 2 restarts"),
        "{s:?}"
    );
}

/// A sink whose writes fail (/dev/full): the run stops and says why, under
/// either policy, once the restarts are spent; it does not hang.
#[test]
fn a_failing_sink_is_reported_and_the_run_ends() {
    let mut cfg = replay_config(Path::new("/dev/full"));
    for policy in [
        scantag::pipeline::FailurePolicy::Stop,
        scantag::pipeline::FailurePolicy::Restart {
            max_restarts: 3,
            backoff_ms: 10,
        },
    ] {
        cfg.on_failure = policy;
        let s = run_to_end(&cfg);
        assert_eq!(s.tags, 0, "{s:?}");
        let restarts = if policy == scantag::pipeline::FailurePolicy::Stop {
            0
        } else {
            3
        };
        assert_eq!(s.sink_restarts, restarts, "{s:?}");
        let e = s.sink_error.as_deref().unwrap();
        assert!(e.contains("/dev/full"), "{e}");
        assert!(s.frames_in < 180, "the run stopped early: {s:?}");
    }
}

#[test]
fn status_lines_go_to_the_callers_callback() {
    // #15: the library prints nothing; the caller gets about one line a second.
    let d = tempfile::tempdir().unwrap();
    let mut cfg = replay_config(&d.path().join("t.jsonl"));
    cfg.encoder_delay_ms = 15; // 180 frames ≥ 2.7 s
    let lines = std::sync::Mutex::new(Vec::<String>::new());
    let collect = |l: &str| lines.lock().unwrap().push(l.to_string());
    let s = run(&cfg, Arc::new(AtomicBool::new(false)), Some(&collect)).unwrap();
    assert_eq!(s.tags, 180);
    let lines = lines.into_inner().unwrap();
    assert!(
        (2..=(s.seconds as usize + 1)).contains(&lines.len()),
        "{} lines in {:.1} s: {lines:?}",
        lines.len(),
        s.seconds
    );
    let tags = |l: &str| l.split(' ').next().unwrap().parse::<u64>().unwrap();
    assert!(lines
        .iter()
        .all(|l| l.contains("fps") && l.contains("encode")));
    assert!(
        lines.windows(2).all(|w| tags(&w[0]) <= tags(&w[1])),
        "{lines:?}"
    );
}

/// `[model] pose_path` (#13, rule 28): every tag's z_E is the pose model's
/// and its z_I and z_R the model's. The oracle is two runs of one model
/// each: the two-model run must match one in z_E and the other in z_I and
/// z_R, tag for tag (and the two single models' z_E must differ, or the
/// test could not fail).
#[test]
fn a_pose_model_gives_the_tags_their_z_e_and_nothing_else() {
    let d = tempfile::tempdir().unwrap();
    let tags = |model: &str, pose: Option<&str>| -> Vec<serde_json::Value> {
        let out = d.path().join("tags.jsonl");
        let mut cfg = replay_config(&out);
        cfg.model = Path::new(ROOT).join(model);
        cfg.pose_model = pose.map(|p| Path::new(ROOT).join(p));
        cfg.gallery = None;
        cfg.max_frames = Some(12);
        run_to_end(&cfg);
        std::fs::read_to_string(&out)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    };
    let (shape, pose) = ("models/small-views-sw30", "models/small-bodies");
    let both = tags(shape, Some(pose));
    let alone = tags(shape, None);
    let posed = tags(pose, None);
    assert_eq!(both.len(), 12);
    assert_eq!((alone.len(), posed.len()), (12, 12));
    for ((b, s), p) in both.iter().zip(&alone).zip(&posed) {
        assert_eq!(b["seq"], s["seq"]);
        assert_eq!(b["z_e"], p["z_e"]);
        assert_eq!(b["z_i"], s["z_i"]);
        assert_eq!(b["z_r"], s["z_r"]);
        assert_ne!(s["z_e"], p["z_e"]);
    }
    // Written in a file, relative to the directory it is read against.
    let text = "[[source]]\nurl = \"x.mcap\"\n[model]\npath = \"m\"\npose_path = \"models/p\"\n";
    let cfg = PipelineConfig::parse(Path::new("p.toml"), text, Path::new("/etc/st")).unwrap();
    assert_eq!(
        cfg.pose_model.as_deref(),
        Some(Path::new("/etc/st/models/p"))
    );
}

/// A pose model that takes other inputs than the model is refused at
/// start, naming both.
#[test]
fn a_pose_model_of_other_inputs_is_refused_at_start() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("pose");
    std::fs::create_dir(&p).unwrap();
    let src = Path::new(ROOT).join("models/small-bodies");
    for f in ["encoder.onnx", "encoder.nnef.tar"] {
        std::fs::copy(src.join(f), p.join(f)).unwrap();
    }
    let mut card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(src.join("model.json")).unwrap()).unwrap();
    card["normalization"] = serde_json::json!("centroid");
    std::fs::write(p.join("model.json"), card.to_string()).unwrap();
    let mut cfg = replay_config(&d.path().join("tags.jsonl"));
    cfg.pose_model = Some(p.clone());
    let e = run(&cfg, Arc::new(AtomicBool::new(false)), None)
        .expect_err("refused")
        .to_string();
    assert!(
        e.contains("pose model")
            && e.contains("\"centroid-metric\" normalisation")
            && e.contains("points, \"centroid\""),
        "{e}"
    );
}

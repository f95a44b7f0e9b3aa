//! `scantag eval live` (#13) on the shipped ten-people recordings
//! (`recordings/ten-*.mcap`, made by `bash recordings/make.sh ten`): a
//! booth replay fuses every synchronised set, the same way on every run;
//! every frame is scored; the shipped model's identity figures hold their
//! measured level; a wrong recording count is a clear error.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

use std::path::{Path, PathBuf};
use std::process::Command;

use scantag::recording::ReplaySource;
use scantag::sensor::fusion::{BoothSensor, FusedSource, TimeBase};
use scantag::sensor::Source;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
const SENSORS: [&str; 3] = ["front", "back-left", "back-right"];

/// The shipped model's booth identity top-1 by z_I on these recordings
/// (`models/small-views-booth-pose` through `pipelines/booth-3-sensors.toml`,
/// 8 averaged subsets) must not fall below #13's 0.85: measured 0.95 = 57
/// of 60 (chance 0.10; `small-views-booth` before it 0.97,
/// `small-views-sw30` 0.90, `small-views-sw10` 0.90, `small-views-distill`
/// 0.88, `small-views-warm` seeds 1 and 0 0.93, 0.87; `small-views-zeta`
/// 0.92; today's whole-body `small-bodies` 0.63). Recipe
/// (`small-views-booth`'s, z_E distilled from `small-bodies`' z_E) chosen on
/// forty validation people by a rule written before its second seed
/// trained, two seeds against the recipe without the teacher on the same
/// AE, seed 0 shipped (README "The pose teacher at w_P = 3000").
const SHIPPED_BOOTH_TOP1_FLOOR: f64 = 0.85;
/// The same with one sensor (`pipelines/replay.toml`, the same model since
/// session 26): measured 0.78 (47 of 60; `small-views-distill` 0.88,
/// `small-views-warm` 0.85 / 0.80; `small-views-zeta` 0.80).
const SHIPPED_ONE_SENSOR_TOP1_FLOOR: f64 = 0.75;
/// #13's pose bar for the shipped pipelines on these recordings: E_θ of
/// the tags' z_E at most 0.85 and at least 0.08 below z_I's. Measured
/// since session 37 (z_E from the pose model `models/small-bodies`,
/// `[model] pose_path`; docs/rule-log.md rule 28): booth 0.802 against
/// z_I 0.963, one sensor 0.795 against 0.968 (the layouts' models alone:
/// 0.851 and 0.893).
const SHIPPED_POSE_E_THETA_AT_MOST: f64 = 0.85;
const SHIPPED_POSE_BELOW_SHAPE_BY: f64 = 0.08;

fn set(name: &str) -> Vec<PathBuf> {
    SENSORS
        .iter()
        .map(|s| Path::new(ROOT).join(format!("recordings/ten-{name}-{s}.mcap")))
        .collect()
}

fn joined(p: &[PathBuf]) -> String {
    p.iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(",")
}

fn eval_live(pipeline: &str, enrol: &[PathBuf], query: &[PathBuf]) -> std::process::Output {
    eval_live_with(pipeline, enrol, query, &[])
}

fn eval_live_with(
    pipeline: &str,
    enrol: &[PathBuf],
    query: &[PathBuf],
    extra: &[&str],
) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_scantag"))
        .current_dir(ROOT)
        .args(["eval", "live", "--json", "--pipeline", pipeline])
        .args(["--enrol", &joined(enrol), "--query", &joined(query)])
        .args(extra)
        .output()
        .unwrap()
}

/// The ceiling (#13): each frame's true body's spectrum names the person
/// (measured 1.00 with 3–20 eigenvalues on these recordings; a wrong pose
/// or phenotype read from the truth would scatter it), and is read out of
/// the codes: not out of z_E (the pose code; measured 0.98 with 5
/// eigenvalues).
#[test]
fn the_true_spectrum_is_the_ceiling_of_a_spectral_code() {
    let out = eval_live_with(
        "pipelines/replay.toml",
        &set("enrol")[..1],
        &set("query")[..1],
        &["--true-spectrum", "5"],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let spectrum = r["spaces"]
        .as_array()
        .unwrap()
        .iter()
        .find(|x| x["space"] == "spectrum")
        .expect("a spectrum space")
        .clone();
    let top1 = spectrum["identity_top1"].as_f64().unwrap();
    assert!(top1 >= 0.9, "identity by the true spectrum {top1}");
    let readout = &r["spectrum_readout"];
    for space in ["x", "z_e", "z_i"] {
        assert!(readout[space].as_f64().is_some(), "{readout}");
    }
    // The shape code reads the spectrum out better than the pose code does.
    let (ze, zi) = (
        readout["z_e"].as_f64().unwrap(),
        readout["z_i"].as_f64().unwrap(),
    );
    assert!(zi < ze, "spectrum read out of z_I at {zi}, of z_E at {ze}");
    // Without the flag there is no such space.
    let plain = eval_live(
        "pipelines/replay.toml",
        &set("enrol")[..1],
        &set("query")[..1],
    );
    let p: serde_json::Value = serde_json::from_slice(&plain.stdout).unwrap();
    assert!(p["spaces"]
        .as_array()
        .unwrap()
        .iter()
        .all(|x| x["space"] != "spectrum"));
    assert!(p.get("spectrum_readout").is_none());
}

#[test]
fn a_booth_replay_fuses_every_synchronised_set_in_order() {
    let sensors = set("query")
        .iter()
        .map(|p| BoothSensor {
            source: Box::new(ReplaySource::open(p, false).unwrap()),
            extrinsic: scantag::recording::IDENTITY,
        })
        .collect();
    let mut booth = FusedSource::new("booth", sensors, 40_000_000, TimeBase::Device)
        .unwrap()
        .lossless(true);
    let mut n = 0u64;
    while let Some(f) = booth.next_frame().unwrap() {
        let truth: serde_json::Value =
            serde_json::from_str(f.ground_truth.as_deref().unwrap()).unwrap();
        // Set k holds every sensor's frame k (stamped k/30 s by --sync).
        assert_eq!(truth["seq"].as_u64(), Some(n), "set {n}");
        assert_eq!(
            f.stamp_ns,
            (n as f64 * 1e9 / 30.0 / 1e3).round() as u64 * 1000
        );
        n += 1;
    }
    assert_eq!(n, 60);
    assert_eq!(booth.unmatched, 0);
}

#[test]
fn the_shipped_model_on_held_out_people_booth_and_single_sensor() {
    let booth = eval_live(
        "pipelines/booth-3-sensors.toml",
        &set("enrol"),
        &set("query"),
    );
    assert!(
        booth.status.success(),
        "{}",
        String::from_utf8_lossy(&booth.stderr)
    );
    let r: serde_json::Value = serde_json::from_slice(&booth.stdout).unwrap();
    assert_eq!(r["queries"], 60);
    assert_eq!(r["enrolled"], 60);
    assert_eq!(r["people"], 10);
    assert!((r["chance_top1"].as_f64().unwrap() - 0.1).abs() < 1e-12);
    let space = |r: &serde_json::Value, s: &str| {
        r["spaces"]
            .as_array()
            .unwrap()
            .iter()
            .find(|x| x["space"] == s)
            .unwrap()
            .clone()
    };
    let zi = space(&r, "z_i");
    let top1 = zi["identity_top1"].as_f64().unwrap();
    assert!(
        top1 >= SHIPPED_BOOTH_TOP1_FLOOR,
        "booth identity top-1 {top1}"
    );
    assert!(zi["identity_top3"].as_f64().unwrap() >= top1);
    // The one-number baseline is scored too, and the booth's z_I beats it
    // (measured 0.95 vs 0.22).
    let height = space(&r, "height")["identity_top1"].as_f64().unwrap();
    assert!(top1 > height, "z_I {top1} vs height alone {height}");
    let pose_bar = |r: &serde_json::Value, layout: &str| {
        let ze = space(r, "z_e")["e_theta"].as_f64().unwrap();
        let zi = space(r, "z_i")["e_theta"].as_f64().unwrap();
        assert!(
            ze <= SHIPPED_POSE_E_THETA_AT_MOST && zi - ze >= SHIPPED_POSE_BELOW_SHAPE_BY,
            "{layout}: E_θ z_E {ze}, z_I {zi}"
        );
    };
    pose_bar(&r, "booth");
    // The same evaluation twice: identical (lossless, deterministic replay).
    let again = eval_live(
        "pipelines/booth-3-sensors.toml",
        &set("enrol"),
        &set("query"),
    );
    assert_eq!(booth.stdout, again.stdout);

    let single = eval_live(
        "pipelines/replay.toml",
        &set("enrol")[..1],
        &set("query")[..1],
    );
    assert!(single.status.success());
    let s: serde_json::Value = serde_json::from_slice(&single.stdout).unwrap();
    assert_eq!(s["queries"], 60);
    pose_bar(&s, "one sensor");
}

/// `models/small-views-spectral` (#13: views, a spectral head on the AE;
/// seed 0 of three, committed because it was the first, not the best): its
/// booth identity by X beats the whole-body model's (`models/small-bodies`)
/// on the same recordings — an AE trained on views knows people as a
/// sensor sees them — and its z_I keeps its measured floor (0.45; it beat
/// the whole-body model shipped before session 19, 0.32, too, but the
/// session-19 `small-bodies`, its z_I tied to the metric spectrum, names
/// 0.55 by z_I: README "Bodies").
#[test]
fn the_spectral_head_model_names_people_better_than_the_whole_body_one() {
    // Booth identity top-1 by (z_I, X), one subset per frame.
    let top1 = |model| identity("pipelines/booth-3-sensors.toml", 3, Some(model), "1");
    let (zi, x) = top1("models/small-views-spectral");
    let (_, x0) = top1("models/small-bodies");
    assert!(zi >= 0.40, "z_I {zi}");
    assert!(x >= 0.45 && x > x0, "X {x} vs whole-body {x0}");
}

/// Identity top-1 by (z_I, X) of `model` (None: the pipeline's) with
/// `subsets` averaged per frame, through `pipeline` on `sensors` of the
/// ten-people set.
fn identity(pipeline: &str, sensors: usize, model: Option<&str>, subsets: &str) -> (f64, f64) {
    let mut extra = vec!["--subsets", subsets];
    if let Some(m) = model {
        extra.extend(["--model", m]);
    }
    let o = eval_live_with(
        pipeline,
        &set("enrol")[..sensors],
        &set("query")[..sensors],
        &extra,
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let of = |s: &str| {
        let sp = r["spaces"]
            .as_array()
            .unwrap()
            .iter()
            .find(|x| x["space"] == s);
        sp.unwrap()["identity_top1"].as_f64().unwrap()
    };
    (of("z_i"), of("x"))
}

/// The shipped models (#13: rendered views, the AE fine-tuned from the
/// whole-body one and distilled from its codes of whole bodies, z_I tied
/// to the metric spectrum with ζ = 20000: `small-views-booth-pose` on the
/// booth since session 30, `small-views-sw30` with one sensor) with the
/// pipelines' 8 averaged subsets per frame name more of the ten people
/// than the whole-body model (`small-bodies`, one subset), on the booth
/// and with one sensor (measured 0.95 and 0.78 against 0.55 and 0.47), and
/// the averaging lifts z_I on the booth (0.95 against 0.83 with one
/// subset; X 0.67 against 0.65).
#[test]
fn averaged_subsets_and_the_metric_model_name_more_people() {
    let booth = "pipelines/booth-3-sensors.toml";
    let one = "pipelines/replay.toml";
    let before = Some("models/small-bodies");
    let (zi, x) = identity(booth, 3, None, "8");
    let (zi_before, _) = identity(booth, 3, before, "1");
    assert!(
        zi >= SHIPPED_BOOTH_TOP1_FLOOR && zi > zi_before,
        "booth z_I {zi} vs whole-body {zi_before}"
    );
    let (zi1, x1) = identity(booth, 3, None, "1");
    assert!(
        zi > zi1 + 0.1,
        "booth z_I {zi} with 8 subsets vs {zi1} with one (X {x} vs {x1})"
    );
    let (zi_one, _) = identity(one, 1, None, "8");
    let (zi_one_before, _) = identity(one, 1, before, "1");
    assert!(
        zi_one >= SHIPPED_ONE_SENSOR_TOP1_FLOOR && zi_one > zi_one_before,
        "one sensor z_I {zi_one} vs whole-body {zi_one_before}"
    );
}

#[test]
fn a_recording_per_pipeline_source_or_a_clear_error() {
    let out = eval_live(
        "pipelines/booth-3-sensors.toml",
        &set("enrol")[..1],
        &set("query"),
    );
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("3 source(s), 1 recording(s)"), "{err}");
}

/// README command 1 (`scantag run pipelines/replay-ten.toml`): the ten
/// held-out people tagged by the shipped model against the shipped gallery
/// of them in other poses. The person match (the nearest mean of a
/// person's enrolled codes) names the right one in 54 of the 60 frames
/// (0.90, `small-views-sw30` since session 26), the nearest shape entry in
/// 47 (0.78; `small-views-distill` 51 and 53, `small-views-warm` 51 and
/// 48; chance 0.10; the tags' `truth_label` is who it is); this holds both
/// above 0.65 and the
/// deterministic replay to one answer.
#[test]
fn readme_command_one_names_most_of_the_ten_people() {
    let run = || {
        let o = Command::new(env!("CARGO_BIN_EXE_scantag"))
            .args(["run", "pipelines/replay-ten.toml"])
            .current_dir(ROOT)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8(o.stdout).unwrap()
    };
    let out = run();
    let tags: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(tags.len(), 60);
    for space in ["person", "shape"] {
        let right = tags
            .iter()
            .filter(|t| t["matches"][space][0]["label"] == t["truth_label"])
            .count();
        assert!(right >= 39, "{space}: {right} of 60 named right");
    }
    let people: std::collections::BTreeSet<_> =
        tags.iter().map(|t| t["truth_label"].to_string()).collect();
    assert_eq!(people.len(), 10);
    let strip = |s: &str| -> Vec<serde_json::Value> {
        s.lines()
            .map(|l| {
                let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
                v.as_object_mut().unwrap().remove("timing");
                v
            })
            .collect()
    };
    assert_eq!(strip(&out), strip(&run()), "two replays, one answer");
}

/// `--frames-out` writes every scored frame, and the frames it writes are
/// the ones scored: z_I identity top-1 recomputed here from the file (the
/// nearest enrolled frame, L2, ties to the first) is the report's.
#[test]
fn the_frames_written_out_reproduce_the_reported_identity() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("frames.jsonl");
    let o = eval_live_with(
        "pipelines/replay.toml",
        &set("enrol")[..1],
        &set("query")[..1],
        &["--frames-out", path.to_str().unwrap()],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(&path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    // A numeric array field of a line, and a figure of the report.
    let field = |l: &serde_json::Value, k: &str| -> Vec<f64> {
        l[k].as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect()
    };
    let reported = |space: &str, figure: &str| -> f64 {
        r["spaces"]
            .as_array()
            .unwrap()
            .iter()
            .find(|x| x["space"] == space)
            .unwrap()[figure]
            .as_f64()
            .unwrap()
    };
    let of = |set: &str| -> Vec<(String, Vec<f64>)> {
        lines
            .iter()
            .filter(|l| l["set"] == set)
            .map(|l| (l["label"].as_str().unwrap().to_string(), field(l, "z_i")))
            .collect()
    };
    let (enrolled, queries) = (of("enrol"), of("query"));
    assert_eq!(enrolled.len(), 60);
    assert_eq!(queries.len(), 60);
    assert!(lines
        .iter()
        .all(|l| l["x"].as_array().unwrap().len() > 8 && l["extent_z_m"].as_f64().unwrap() > 0.5));
    let d = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>();
    let hits = queries
        .iter()
        .filter(|(label, z)| {
            let mut best = (f64::INFINITY, "");
            for (l, e) in &enrolled {
                let dist = d(z, e);
                if dist < best.0 {
                    best = (dist, l);
                }
            }
            best.1 == label
        })
        .count();
    let reported_id = reported("z_i", "identity_top1");
    assert!(
        (hits as f64 / 60.0 - reported_id).abs() < 1e-9,
        "{hits} of 60 recomputed, {reported_id} reported"
    );

    // E_θ of z_E recomputed from the file's quaternions: the mean over
    // queries of the 3 nearest enrolled frames' pose error (ties to the
    // first), over the mean of all query × enrolled pairs.
    let pose = |l: &serde_json::Value| -> Vec<[f64; 4]> {
        l["pose_q"]
            .as_array()
            .unwrap()
            .iter()
            .map(|q| {
                let q = q.as_array().unwrap();
                std::array::from_fn(|i| q[i].as_f64().unwrap())
            })
            .collect()
    };
    let e_theta = |a: &[[f64; 4]], b: &[[f64; 4]]| -> f64 {
        let d = |p: &[f64; 4], q: &[f64; 4]| (0..4).map(|i| p[i] * q[i]).sum::<f64>();
        a.iter()
            .zip(b)
            .map(|(p, q)| 1.0 - d(p, q).abs())
            .sum::<f64>()
            / a.len() as f64
    };
    let en: Vec<_> = lines.iter().filter(|l| l["set"] == "enrol").collect();
    let qu: Vec<_> = lines.iter().filter(|l| l["set"] == "query").collect();
    assert!(pose(en[0]).len() > 5, "a quaternion per moving bone");
    let (mut all, mut top) = (0.0, 0.0);
    for q in &qu {
        let (zq, pq) = (field(q, "z_e"), pose(q));
        let mut near: Vec<(f64, usize)> = en
            .iter()
            .enumerate()
            .map(|(i, e)| (d(&zq, &field(e, "z_e")), i))
            .collect();
        near.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        top += near[..3]
            .iter()
            .map(|&(_, i)| e_theta(&pq, &pose(en[i])))
            .sum::<f64>()
            / 3.0;
        all += en.iter().map(|e| e_theta(&pq, &pose(e))).sum::<f64>() / en.len() as f64;
    }
    let reported_e = reported("z_e", "e_theta");
    assert!(
        (top / all - reported_e).abs() < 1e-6,
        "E_θ of z_E {} recomputed, {reported_e} reported",
        top / all
    );
}

/// `--pose-model` (#13, rule 28) scores a two-model tag: its z_I and X
/// figures are the model's alone, its z_E figures the pose model's alone,
/// to the last digit (both encoders read the same prepared points); and
/// `--model` alone drops the pipeline's pose model. The report names both.
#[test]
fn a_pose_model_is_scored_as_its_own_z_e() {
    let (e, q) = (
        [Path::new(ROOT).join("recordings/enrol-3people.mcap")],
        [Path::new(ROOT).join("recordings/front-3people.mcap")],
    );
    let spaces = |extra: &[&str]| -> Vec<serde_json::Value> {
        let o = eval_live_with("pipelines/replay.toml", &e, &q, extra);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        // The report names the models it scored: `--model`'s, and the
        // pose model only where `--pose-model` named one.
        assert_eq!(r["model"].as_str(), Some(extra[1]));
        assert_eq!(r["pose_model"].as_str(), extra.get(3).copied());
        r["spaces"].as_array().unwrap().clone()
    };
    let space =
        |v: &[serde_json::Value], s: &str| v.iter().find(|x| x["space"] == s).unwrap().clone();
    let (shape, pose) = ("models/small-views-sw30", "models/small-bodies");
    let both = spaces(&["--model", shape, "--pose-model", pose]);
    let alone = spaces(&["--model", shape]);
    let posed = spaces(&["--model", pose]);
    for s in ["z_i", "x"] {
        assert_eq!(space(&both, s), space(&alone, s), "{s}");
    }
    assert_eq!(space(&both, "z_e"), space(&posed, "z_e"));
    assert_ne!(space(&alone, "z_e"), space(&posed, "z_e"));
}

//! `scantag train ae|vae` end to end on a tiny body dataset: checkpoints,
//! `--resume` continuing where it stopped, refusal of a mismatched resume,
//! a clean stop on SIGINT that keeps the last epoch, and the exported model
//! folder loading in the runtime.
#![cfg(feature = "train")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_scantag");

fn run(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap()
}

fn tiny_config(dir: &Path, ae_epochs: usize) -> String {
    let base = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/small.toml");
    config_variant(dir, base, "tiny.toml", |cfg| {
        let arch = cfg["arch"].as_table_mut().unwrap();
        arch.insert("conv".into(), toml::Value::try_from(vec![16, 32]).unwrap());
        arch.insert("tnet_conv".into(), toml::Value::try_from(vec![16]).unwrap());
        arch.insert("tnet_fc".into(), 16.into());
        arch.insert(
            "fc_encoder".into(),
            toml::Value::try_from(vec![32]).unwrap(),
        );
        arch.insert("latent".into(), 16.into());
        arch.insert(
            "fc_decoder".into(),
            toml::Value::try_from(vec![32]).unwrap(),
        );
        arch.insert("out_points".into(), 64.into());
        cut_training_to_tiny_bodies(cfg, ae_epochs);
        let vae = cfg["vae"].as_table_mut().unwrap();
        vae.insert("batch".into(), 16.into());
        vae.insert("epochs".into(), 2.into());
        vae.insert("augment_copies".into(), 1.into());
    })
}

/// The training settings of `cfg` cut to [`tiny_bodies`]: `ae_epochs` AE
/// epochs on 32 bodies of 256 surface points (64 in), batches of 8, a
/// 10-eigenvalue spectrum, and ten training-split bodies after the AE's
/// 32 for the epoch selection.
fn cut_training_to_tiny_bodies(cfg: &mut toml::Table, ae_epochs: usize) {
    let ae = cfg["ae"].as_table_mut().unwrap();
    ae.insert("surface_points".into(), 256.into());
    ae.insert("input_points".into(), 64.into());
    ae.insert("batch".into(), 8.into());
    ae.insert("epochs".into(), (ae_epochs as i64).into());
    ae.insert("max_shapes".into(), 32.into());
    let vae = cfg["vae"].as_table_mut().unwrap();
    vae.insert("spectrum_len".into(), 10.into());
    vae.insert("validation_shapes".into(), 10.into());
}

/// A 48-body dataset (512 surface points, 12 eigenvalues) in `dir/bodies`.
fn tiny_bodies(dir: &Path) -> String {
    let data = dir.join("bodies");
    let data_s = data.to_string_lossy().into_owned();
    let o = run(&[
        "data",
        "bodies",
        "--n",
        "48",
        "--out",
        &data_s,
        "--points",
        "512",
        "--spectrum",
        "12",
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    data_s
}

/// The config file `base` with `edit` applied, written as `dir/name`.
fn config_variant(
    dir: &Path,
    base: impl AsRef<Path>,
    name: &str,
    edit: impl FnOnce(&mut toml::Table),
) -> String {
    let mut t: toml::Table = toml::from_str(&std::fs::read_to_string(base).unwrap()).unwrap();
    edit(&mut t);
    let p = dir.join(name);
    std::fs::write(&p, toml::to_string(&t).unwrap()).unwrap();
    p.to_string_lossy().into_owned()
}

fn epochs_done(dir: &Path, level: &str) -> u64 {
    let s: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join(format!("{level}.state.json"))).unwrap(),
    )
    .unwrap();
    s["epochs_done"].as_u64().unwrap()
}

/// Pose distillation (`vae.pose_teacher`, #13 session 29): a GDVAE whose
/// z_E learns a frozen model's z_E of the same inputs. The teacher here is
/// a tiny model trained first on the same AE with another seed, so the two
/// z_E spaces start apart: the logged term falls over the epochs, the card
/// names the teacher; without a weight the column is null; a teacher with
/// another |z_E| is refused before anything is exported.
#[test]
fn pose_distillation_pulls_z_e_toward_the_teacher() {
    let d = tempfile::tempdir().unwrap();
    let data_s = tiny_bodies(d.path());
    let cfg = tiny_config(d.path(), 2);
    let ae = d.path().join("ae").to_string_lossy().into_owned();
    let o = run(&[
        "train", "ae", "--config", &cfg, "--data", &data_s, "--out", &ae,
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (teacher, _) = train_vae_and_load(d.path(), &cfg, &data_s, &ae);
    let student_cfg = |name: &str, teacher: &str, weight: f64| -> String {
        config_variant(d.path(), &cfg, name, |t| {
            let vae = t["vae"].as_table_mut().unwrap();
            vae.insert("epochs".into(), 6.into());
            vae.insert("pose_teacher".into(), teacher.into());
            vae.insert("pose_distill".into(), weight.into());
        })
    };
    let student = |cfg: &str, out: &str| {
        let out = d.path().join(out);
        let out_s = out.to_string_lossy().into_owned();
        let o = run(&[
            "train", "vae", "--config", cfg, "--data", &data_s, "--ae", &ae, "--out", &out_s,
            "--seed", "5",
        ]);
        (o, out)
    };
    let teacher_s = teacher.to_string_lossy().into_owned();
    let (o, out) = student(&student_cfg("taught.toml", &teacher_s, 3.0e4), "taught");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_six_epochs_fall(&out, "pose_distill");
    let card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("model.json")).unwrap()).unwrap();
    assert_eq!(
        card["metrics"]["pose_teacher"].as_str(),
        Some(teacher_s.as_str())
    );

    let (o, out) = student(&student_cfg("plain.toml", &teacher_s, 0.0), "plain");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(log_column(&out, "pose_distill").iter().all(|v| v.is_null()));

    let (o, out) = student(
        &student_cfg("digits.toml", "models/small-digits", 3.0e4),
        "digits",
    );
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("vae.pose_teacher") && err.contains("|z_E|"),
        "{err}"
    );
    assert!(!out.join("model.json").exists());
}

/// A distillation term logged over six epochs: finite, positive, and the
/// last below 0.8 of the first (the student moved toward its teacher).
fn assert_six_epochs_fall(dir: &Path, column: &str) {
    let term: Vec<f64> = log_column(dir, column)
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    eprintln!("{column} by epoch: {term:?}");
    assert_eq!(term.len(), 6);
    assert!(term.iter().all(|x| x.is_finite() && *x > 0.0), "{term:?}");
    assert!(
        term[5] < 0.8 * term[0],
        "{column}: the student did not move toward the teacher's codes: {term:?}"
    );
}

/// The values of `column` in `dir/metrics.json`, one per logged epoch
/// (JSON `null` where the run had nothing to measure).
fn log_column(dir: &Path, column: &str) -> Vec<serde_json::Value> {
    let log: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("metrics.json")).unwrap()).unwrap();
    let cols: Vec<String> = serde_json::from_value(log["columns"].clone()).unwrap();
    let i = cols.iter().position(|c| c == column).unwrap();
    log["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r[1][i].clone())
        .collect()
}

/// `train vae` on the AE in `ae` into `dir/model`; the exported encoder.
fn train_vae_and_load(
    dir: &Path,
    cfg: &str,
    data: &str,
    ae: &str,
) -> (std::path::PathBuf, scantag::model::Encoder) {
    let m = dir.join("model");
    let m_s = m.to_string_lossy().into_owned();
    let o = run(&[
        "train", "vae", "--config", cfg, "--data", data, "--ae", ae, "--out", &m_s,
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let enc = scantag::model::Encoder::load(&m).unwrap();
    (m, enc)
}

#[test]
fn train_resume_export_and_refusals() {
    let d = tempfile::tempdir().unwrap();
    let data_s = tiny_bodies(d.path());
    let cfg = tiny_config(d.path(), 3);
    let ae = d.path().join("ae");
    let ae_s = ae.to_string_lossy().into_owned();
    // Two epochs, then resume to three.
    let o = run(&[
        "train", "ae", "--config", &cfg, "--data", &data_s, "--out", &ae_s, "--epochs", "2",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(epochs_done(&ae, "ae"), 2);
    // Same folder without --resume: refused, checkpoint untouched.
    let o = run(&[
        "train", "ae", "--config", &cfg, "--data", &data_s, "--out", &ae_s, "--epochs", "2",
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--resume"));
    // A different config: refused.
    let o = run(&[
        "train", "ae", "--config", &cfg, "--data", &data_s, "--out", &ae_s, "--resume", "--epochs",
        "3", "--seed", "9",
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("different config"));
    // Resume extends the run to the file's 3 epochs.
    let o = run(&[
        "train", "ae", "--config", &cfg, "--data", &data_s, "--out", &ae_s, "--resume",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(epochs_done(&ae, "ae"), 3);
    let log: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(ae.join("metrics.json")).unwrap()).unwrap();
    let rows = log["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 3);
    assert_eq!(rows[2][0], 3, "epochs numbered on after the resume");
    // No spectral head in this config: its columns hold nothing (null in
    // the JSON, which the resume above read back).
    let spectral = log_column(&ae, "val_spectral");
    assert!(spectral.iter().all(|v| v.is_null()), "{spectral:?}");
    // X's retrieval errors on the 10 validation bodies, every epoch (#12
    // item 5): normalised by their all-pairs mean, so finite and near 1
    // for an AE this small.
    for c in ["val_eb_x", "val_et_x"] {
        for v in log_column(&ae, c) {
            let v = v.as_f64().unwrap_or(f64::NAN);
            assert!(v > 0.0 && v < 2.0, "{c} {v}");
        }
    }
    assert!(ae.join("metrics.png").exists() && ae.join("metrics.csv").exists());
    // The GDVAE on it, exported.
    let (m, enc) = train_vae_and_load(d.path(), &cfg, &data_s, &ae_s);
    assert!(enc.card.trained);
    scantag::model::Decoder::load(&m).unwrap();
    // Both VAE epochs are logged.
    let vae_log: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(m.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(vae_log["rows"].as_array().unwrap().len(), 2);
    // The exported epoch is the best by held-out l_v (configs/small.toml's
    // unsupervised `select = "validation_loss"`, #12), recorded in model.json.
    let cols: Vec<String> = serde_json::from_value(vae_log["columns"].clone()).unwrap();
    let at = cols.iter().position(|c| c == "val_l_v").unwrap();
    let scores: Vec<f64> = vae_log["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r[1][at].as_f64().unwrap())
        .collect();
    assert!(scores.iter().all(|x| x.is_finite()), "{scores:?}");
    let best = if scores[1] < scores[0] { 2 } else { 1 };
    let card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(m.join("model.json")).unwrap()).unwrap();
    let meta = card.to_string();
    assert!(
        meta.contains(&format!("\"selected_epoch\":{best}")),
        "epoch {best} of {scores:?} should be exported: {meta}"
    );
    assert!(m.join("vae-best.weights.bpk").exists());
    // The folder records the effective config that trained it.
    let written = scantag::train::config::TrainConfig::load(&m.join("config.toml")).unwrap();
    let given = scantag::train::config::TrainConfig::load(Path::new(&cfg)).unwrap();
    assert_eq!(
        toml::to_string(&written).unwrap(),
        toml::to_string(&given).unwrap()
    );
    // The exact held-out HFVAE terms (#12) keep their bounds every epoch:
    // I(x; z) ≤ log N of the 10 validation codes, the TCs and the
    // dimension-wise KL ≥ 0 up to one sample's noise.
    let col = |c: &str| -> Vec<f64> {
        log_column(&m, c)
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect()
    };
    let log_n = 10f64.ln();
    for mi in col("val_mutual_info") {
        assert!(
            (0.0..=log_n + 1e-4).contains(&mi),
            "I(x; z) {mi} vs log N {log_n}"
        );
    }
    for name in ["val_tc_inter", "val_tc_intra", "val_kl_dim"] {
        for v in col(name) {
            assert!(v > -0.1, "{name} {v}");
        }
    }
    // `eval retrieval --validation N` scores the training split's last N
    // bodies: 10 are this run's validation bodies (after the 32 it trained
    // on), accepted; 15 would include trained-on bodies, refused by the
    // config the run recorded.
    let m_s = m.to_string_lossy().into_owned();
    let retrieval = |n: &str| {
        run(&[
            "eval",
            "retrieval",
            "--model",
            &m_s,
            "--data",
            &data_s,
            "--validation",
            n,
            "--repeats",
            "1",
            "--json",
        ])
    };
    let o = retrieval("10");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let t: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        (t["scored"].as_str(), t["shapes"].as_u64()),
        (Some("validation"), Some(10))
    );
    let o = retrieval("15");
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("trained on the first 32"), "{err}");
}

/// `ae.spectral_weight` (#13): the head's error on the standardised log
/// spectrum is logged for training and held-out shapes and falls as the AE
/// trains; the GDVAE trains on that AE (same config) and the export is the
/// plain encoder, its outputs checked by `Encoder::load`.
#[test]
fn the_spectral_head_learns_and_stays_out_of_the_export() {
    let d = tempfile::tempdir().unwrap();
    let data_s = tiny_bodies(d.path());
    let cfg = config_variant(d.path(), tiny_config(d.path(), 8), "spectral.toml", |t| {
        let ae = t["ae"].as_table_mut().unwrap();
        ae.insert("spectral_weight".into(), 1.0.into());
    });
    let ae = d.path().join("ae");
    let ae_s = ae.to_string_lossy().into_owned();
    let o = run(&[
        "train", "ae", "--config", &cfg, "--data", &data_s, "--out", &ae_s,
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let col = |name: &str| -> Vec<f64> {
        log_column(&ae, name)
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect()
    };
    let (train, held_out) = (col("spectral"), col("val_spectral"));
    assert_eq!(train.len(), 8);
    assert!(
        held_out.iter().all(|x| x.is_finite() && *x > 0.0),
        "{held_out:?}"
    );
    // Standardised targets: an untrained head scores about 1.
    assert!(train[0] > 0.3 && train[0] < 3.0, "{train:?}");
    assert!(train[7] < train[0], "the head did not learn: {train:?}");
    let (_, enc) = train_vae_and_load(d.path(), &cfg, &data_s, &ae_s);
    assert_eq!(enc.card.arch.latent, 16);
}

/// Latent distillation (`ae.distill`, #13): a views AE warm-started from a
/// whole-body AE learns that AE's codes of the whole bodies: the logged
/// term falls over the epochs; without a weight it is not computed (null),
/// and without a teacher the run is refused before it trains.
#[test]
fn distillation_pulls_view_codes_toward_the_whole_body_codes() {
    let d = tempfile::tempdir().unwrap();
    let data_s = tiny_bodies(d.path());
    let whole_cfg = tiny_config(d.path(), 3);
    let teacher = d.path().join("teacher").to_string_lossy().into_owned();
    let o = run(&[
        "train", "ae", "--config", &whole_cfg, "--data", &data_s, "--out", &teacher,
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    let views_cfg = |name: &str, distill: f64| -> String {
        config_variant(d.path(), &whole_cfg, name, |t| {
            let ae = t["ae"].as_table_mut().unwrap();
            ae.insert("epochs".into(), 6.into());
            ae.insert("target_points".into(), 64.into());
            ae.insert("distill".into(), distill.into());
            let views: toml::Table = toml::from_str("per_body = 1").unwrap();
            t.insert("views".into(), views.into());
        })
    };
    let student = |cfg: &str, out: &str, init: bool| {
        let out = d.path().join(out);
        let out_s = out.to_string_lossy().into_owned();
        let mut args = vec![
            "train", "ae", "--config", cfg, "--data", &data_s, "--out", &out_s,
        ];
        if init {
            args.extend(["--init", teacher.as_str()]);
        }
        (run(&args), out)
    };
    let distilled = views_cfg("distill.toml", 10.0);
    let (o, out) = student(&distilled, "no-teacher", false);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("ae.distill") && err.contains("--init"),
        "{err}"
    );
    assert!(!out.join("ae.weights.bpk").exists());

    let (o, out) = student(&distilled, "distilled", true);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_six_epochs_fall(&out, "distill");

    let (o, out) = student(&views_cfg("plain.toml", 0.0), "plain", true);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(log_column(&out, "distill").iter().all(|v| v.is_null()));
}

#[test]
fn sigint_stops_cleanly_and_keeps_the_last_epoch() {
    let d = tempfile::tempdir().unwrap();
    let data_s = tiny_bodies(d.path());
    let cfg = tiny_config(d.path(), 10_000);
    let ae = d.path().join("ae");
    let mut child = Command::new(BIN)
        .args(["train", "ae", "--config", &cfg, "--data", &data_s, "--out"])
        .arg(&ae)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while !ae.join("ae.state.json").exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "no checkpoint after 120 s"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let pid = child.id().to_string();
    assert!(Command::new("kill")
        .args(["-INT", &pid])
        .status()
        .unwrap()
        .success());
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(180),
            "no exit after SIGINT"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(
        status.success(),
        "SIGINT must be a clean stop, got {status}"
    );
    let done = epochs_done(&ae, "ae");
    assert!((1..10_000).contains(&done), "{done}");
    let log: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(ae.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(
        log["rows"].as_array().unwrap().len() as u64,
        done,
        "metrics and checkpoint agree"
    );
}

#[test]
fn every_shipped_config_loads_and_bad_keys_name_their_line() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "toml") {
            scantag::train::config::TrainConfig::load(&p)
                .unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            n += 1;
        }
    }
    assert!(n >= 6, "{n} configs");
    let d = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(dir.join("small.toml"))
        .unwrap()
        .replace("r_h = 0.1", "r_h = 0.1\nr_x = 3");
    let bad = d.path().join("bad.toml");
    std::fs::write(&bad, &text).unwrap();
    let line = text.lines().position(|l| l.starts_with("r_x")).unwrap() + 1;
    let e = scantag::train::config::TrainConfig::load(&bad)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(&format!("line {line}")) && e.contains("r_x"),
        "{e}"
    );
}

/// Differently seeded runs validate on one set (`samples::VALIDATION_SEED`,
/// #13, session 24): the validation shapes' rendered views are the same
/// whatever the config's seed, while the training shapes' views follow it.
/// (Before, both followed it, and `train pick` compared validation sets.)
#[test]
fn the_validation_views_are_the_same_for_every_seed() {
    use scantag::train::config::TrainConfig;
    use scantag::train::dataset::{Dataset, Split};
    use scantag::train::samples::{
        load_samples, validation_samples, TrainingSplit, VALIDATION_SEED,
    };

    let d = tempfile::tempdir().unwrap();
    let data = Dataset::open(Path::new(&tiny_bodies(d.path()))).unwrap();
    let mut cfg = TrainConfig::load(Path::new(&tiny_config(d.path(), 1))).unwrap();
    cfg.views = Some(toml::from_str("per_body = 1").unwrap());
    let split =
        TrainingSplit::of_dataset(&data, cfg.ae.max_shapes, cfg.vae.validation_shapes).unwrap();
    assert!(split.validation > 0);
    let views = cfg.views.as_ref();
    let val = validation_samples(&data, &split, 64, views).unwrap();
    assert!(val
        .iter()
        .all(|s| !s.views.is_empty() && !s.views[0].is_empty()));
    // The views of `n` training-split shapes from `skip` on, drawn with `seed`.
    let views_of = |skip: usize, n: usize, seed: u64| -> Vec<Vec<Vec<[f32; 3]>>> {
        load_samples(
            &data,
            Split::Train,
            64,
            skip,
            Some(n),
            views.map(|v| (v, seed)),
            false,
        )
        .unwrap()
        .into_iter()
        .map(|s| s.views)
        .collect()
    };
    assert_ne!(
        views_of(0, 4, 0),
        views_of(0, 4, 7),
        "training views follow the seed"
    );
    // What the validation set would be if it followed the seed, as it did:
    // it differs from one seed to the next, and the shipped rule's set is
    // neither.
    let seeded = |seed: u64| views_of(split.train, split.validation, seed);
    let fixed: Vec<_> = val.into_iter().map(|s| s.views).collect();
    assert_eq!(fixed, seeded(VALIDATION_SEED), "drawn with VALIDATION_SEED");
    assert_ne!(seeded(0), seeded(7));
    assert_ne!(fixed, seeded(0));
    assert_ne!(fixed, seeded(7));
}

/// Reposed views (`[views] repose`, #13, session 33): a view that takes
/// another body's pose is the render of this body's phenotype in the
/// donor's pose (rebuilt here from the records), the own-pose views are
/// unchanged by it, and the validation set keeps every view in its own
/// pose whatever the config asks.
#[test]
fn reposed_views_keep_the_phenotype_and_take_a_donors_pose() {
    use scantag::train::config::TrainConfig;
    use scantag::train::dataset::{Dataset, ShapeSource, Split};
    use scantag::train::samples::{load_samples, validation_samples, TrainingSplit};
    use scantag::train::views::ViewsConfig;

    let d = tempfile::tempdir().unwrap();
    let data = Dataset::open(Path::new(&tiny_bodies(d.path()))).unwrap();
    let cfg = TrainConfig::load(Path::new(&tiny_config(d.path(), 1))).unwrap();
    let own: ViewsConfig = toml::from_str("per_body = 2").unwrap();
    let reposed = ViewsConfig {
        repose: 0.5,
        ..own.clone()
    };
    let n = 6;
    let load = |v: &ViewsConfig| {
        load_samples(&data, Split::Train, 64, 0, Some(n), Some((v, 3)), false).unwrap()
    };
    let (plain, mixed) = (load(&own), load(&reposed));
    let source = ShapeSource::open(&data.manifest, None).unwrap();
    let records: Vec<_> = data.split(Split::Train).take(n).collect();
    for (i, (p, m)) in plain.iter().zip(&mixed).enumerate() {
        let seed = 3u64
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(records[i].id as u64);
        let donors = reposed.pose_donors(i, n, seed);
        assert_eq!(donors.len(), 1);
        assert_ne!(donors[0], i);
        let mut other = records[i].clone();
        other.pose.clone_from(&records[donors[0]].pose);
        assert_ne!(other.pose, records[i].pose, "the donor's pose is another");
        let (mine, theirs) = (
            source.mesh(records[i]).unwrap(),
            source.mesh(&other).unwrap(),
        );
        assert_eq!(
            m.views,
            reposed.render_each(&[&mine, &theirs], seed).unwrap()
        );
        assert_eq!(m.views[0], p.views[0], "the own-pose view is unchanged");
        assert_ne!(m.views[1], p.views[1]);
        assert_eq!(m.record.phenotype, p.record.phenotype);
    }
    let mut with = cfg.clone();
    with.vae.validation_shapes = 4;
    let split =
        TrainingSplit::of_dataset(&data, with.ae.max_shapes, with.vae.validation_shapes).unwrap();
    let strip = |v: Vec<scantag::train::samples::Sample>| -> Vec<_> {
        v.into_iter().map(|s| s.views).collect()
    };
    assert_eq!(
        strip(validation_samples(&data, &split, 64, Some(&reposed)).unwrap()),
        strip(validation_samples(&data, &split, 64, Some(&own)).unwrap()),
        "validation views stay in their own pose"
    );
}

/// A shipped config with its network kept and its training cut to the
/// tiny dataset (one epoch on 32 bodies, 256 surface points).
fn shrunk_shipped_config(dir: &Path, name: &str) -> String {
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    config_variant(dir, base.join(name), name, |cfg| {
        cut_training_to_tiny_bodies(cfg, 1);
        let ae = cfg["ae"].as_table_mut().unwrap();
        if ae.contains_key("target_points") {
            ae.insert("target_points".into(), 64.into());
        }
        if let Some(views) = cfg.get_mut("views").and_then(|v| v.as_table_mut()) {
            views.insert("per_body".into(), 1.into());
        }
    })
}

/// The views configs' own recipe, as their headers print it: the teacher
/// command, then `--init runs/bodies-ae`. Session 26 found it failing from
/// a clean clone (the teacher's T-net had trained since `a992b8a`, and
/// `--init` drops only an identity T-net); this runs every config that
/// names the teacher, on its real network, for one short epoch each.
#[test]
fn the_views_configs_start_from_the_teacher_they_name() {
    let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    let teacher_line = |text: &str| -> Option<String> {
        text.lines()
            .find(|l| l.starts_with('#') && l.contains("--out runs/bodies-ae"))
            .and_then(|l| l.split("--config configs/").nth(1))
            .and_then(|r| r.split_whitespace().next())
            .map(str::to_owned)
    };
    let mut students = Vec::new();
    let mut teachers = std::collections::BTreeSet::new();
    for e in std::fs::read_dir(&configs).unwrap() {
        let p = e.unwrap().path();
        let text = std::fs::read_to_string(&p).unwrap();
        if text.contains("--init runs/bodies-ae") {
            let t = teacher_line(&text)
                .unwrap_or_else(|| panic!("{}: no teacher command", p.display()));
            teachers.insert(t);
            students.push(p.file_name().unwrap().to_string_lossy().into_owned());
        }
    }
    students.sort();
    assert!(students.len() >= 4, "{students:?}");
    assert_eq!(teachers.len(), 1, "one teacher for all: {teachers:?}");
    let teacher_cfg = teachers.into_iter().next().unwrap();

    let d = tempfile::tempdir().unwrap();
    let data_s = tiny_bodies(d.path());
    let teacher = d.path().join("teacher").to_string_lossy().into_owned();
    let cfg = shrunk_shipped_config(d.path(), &teacher_cfg);
    let o = run(&[
        "train", "ae", "--config", &cfg, "--data", &data_s, "--out", &teacher,
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for s in &students {
        let cfg = shrunk_shipped_config(d.path(), s);
        let out = d.path().join(s.trim_end_matches(".toml"));
        let out_s = out.to_string_lossy().into_owned();
        let o = run(&[
            "train", "ae", "--config", &cfg, "--data", &data_s, "--out", &out_s, "--init", &teacher,
        ]);
        assert!(
            o.status.success(),
            "{s} from {teacher_cfg}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert_eq!(epochs_done(&out, "ae"), 1, "{s}");
    }
}

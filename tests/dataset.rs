//! Datasets (issue #3): resumable generation equals a fresh run, settings
//! mismatches are refused, records regenerate their meshes, spectra and
//! points deterministically, and MNIST files are read and validated.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

use std::path::Path;

use scantag::body::{DEFAULT_MODEL_PATH, POSE_SAMPLER_VERSION};
use scantag::train::dataset::{generate, Dataset, DatasetKind, Params, ShapeSource, Split};
use scantag::train::samples::TrainingSplit;
use scantag::train::spectrum::{lbo_spectrum, MassKind};

fn params(count: usize) -> Params {
    Params {
        count,
        seed: 9,
        surface_points: 300,
        spectrum_len: 10,
        mass: MassKind::Voronoi,
        test_fraction: 0.25,
        pose_amplitude: 0.8,
        min_age_years: 16.0,
        reject_crossings: true,
    }
}

#[test]
fn bodies_resume_after_a_torn_write_and_match_a_fresh_run() {
    let d = tempfile::tempdir().unwrap();
    let (fresh, resumed) = (d.path().join("fresh"), d.path().join("resumed"));
    let model = Path::new(DEFAULT_MODEL_PATH);
    let s = generate(DatasetKind::Bodies, params(12), model, &fresh, false).unwrap();
    assert_eq!((s.total, s.train, s.test, s.skipped), (12, 9, 3, 0));
    // A crash mid-record: keep 5 full lines and half of the sixth.
    generate(DatasetKind::Bodies, params(12), model, &resumed, false).unwrap();
    let text = std::fs::read_to_string(resumed.join("shapes.jsonl")).unwrap();
    let cut: usize = text.lines().take(5).map(|l| l.len() + 1).sum::<usize>() + 40;
    std::fs::write(resumed.join("shapes.jsonl"), &text[..cut]).unwrap();
    let s2 = generate(DatasetKind::Bodies, params(12), model, &resumed, false).unwrap();
    assert_eq!((s2.resumed, s2.generated), (5, 7));
    assert_eq!(
        std::fs::read(fresh.join("shapes.jsonl")).unwrap(),
        std::fs::read(resumed.join("shapes.jsonl")).unwrap(),
        "resumed output must equal a fresh run byte for byte"
    );
    // Other settings on the same folder are refused.
    let e = generate(DatasetKind::Bodies, params(13), model, &resumed, false).unwrap_err();
    assert!(e.to_string().contains("other settings"), "{e}");
}

#[test]
fn records_regenerate_meshes_spectra_and_points() {
    let d = tempfile::tempdir().unwrap();
    generate(
        DatasetKind::Bodies,
        params(4),
        Path::new(DEFAULT_MODEL_PATH),
        d.path(),
        false,
    )
    .unwrap();
    let ds = Dataset::open(d.path()).unwrap();
    assert_eq!(ds.manifest.params, params(4));
    let src = ShapeSource::open(&ds.manifest, None).unwrap();
    for rec in &ds.shapes {
        let mesh = src.mesh(rec).unwrap();
        let s = lbo_spectrum(&mesh, 10, MassKind::Voronoi).unwrap();
        assert_eq!(
            s.raw, rec.spectrum,
            "shape {}: spectrum from the stored pose",
            rec.id
        );
        let p1 = src.surface_points(rec, 300).unwrap();
        assert_eq!(p1, src.surface_points(rec, 300).unwrap());
        assert_eq!(p1.len(), 300);
        let pheno = rec.phenotype.unwrap();
        assert!(pheno.iter().all(|v| (0.0..=1.0).contains(v)));
        assert!(!rec.pose.as_ref().unwrap().bones.is_empty());
    }
    // Different shapes get different bodies.
    assert_ne!(ds.shapes[0].phenotype, ds.shapes[1].phenotype);
    assert_eq!(ds.split(Split::Test).count(), 1);
}

/// Writes an MNIST-like package under `root`: `per_class` images per class,
/// image `img` of `label` a vertical bar `width(label, img)` pixels wide (or
/// empty for `None`). Returns the class files' folder.
fn bar_package(
    root: &Path,
    per_class: usize,
    width: impl Fn(usize, usize) -> Option<usize>,
) -> std::path::PathBuf {
    let pkg = root.join("package/src/digits");
    std::fs::create_dir_all(&pkg).unwrap();
    for label in 0..10 {
        let mut data = vec![0f32; per_class * 784];
        for img in 0..per_class {
            for r in 6..22 {
                for c in 10..10 + width(label, img).unwrap_or(0) {
                    data[img * 784 + r * 28 + c] = 0.8;
                }
            }
        }
        std::fs::write(
            pkg.join(format!("{label}.json")),
            serde_json::json!({ "data": data }).to_string(),
        )
        .unwrap();
    }
    pkg
}

#[test]
fn digits_from_a_package_folder_with_bad_files_reported() {
    let d = tempfile::tempdir().unwrap();
    // Two images per class: a filled bar of width label+2, and an empty one.
    let pkg = bar_package(d.path(), 2, |label, img| (img == 0).then_some(label + 2));
    let out = d.path().join("digits");
    let mut p = params(usize::MAX);
    p.test_fraction = 0.5;
    let s = generate(DatasetKind::Digits, p.clone(), d.path(), &out, false).unwrap();
    assert_eq!(
        (s.total, s.skipped),
        (20, 10),
        "the empty images are skipped with a reason"
    );
    let ds = Dataset::open(&out).unwrap();
    assert!(ds
        .shapes
        .iter()
        .filter(|r| r.skipped.is_some())
        .all(|r| r.mnist_index == Some(1)));
    assert_eq!(
        ds.split(Split::Train).count() + ds.split(Split::Test).count(),
        10
    );
    // A malformed class file names itself.
    std::fs::write(pkg.join("3.json"), "{\"data\": [0.5, 2.0]}").unwrap();
    let e = generate(
        DatasetKind::Digits,
        p,
        d.path(),
        &d.path().join("again"),
        false,
    )
    .unwrap_err();
    assert!(e.to_string().contains("3.json"), "{e}");
}

#[test]
fn pose_sampler_version_follows_reject_crossings_and_old_manifests_resume() {
    let d = tempfile::tempdir().unwrap();
    let model = Path::new(DEFAULT_MODEL_PATH);
    let (v2, v1) = (d.path().join("v2"), d.path().join("v1"));
    let old = Params {
        reject_crossings: false,
        ..params(12)
    };
    generate(DatasetKind::Bodies, params(12), model, &v2, false).unwrap();
    generate(DatasetKind::Bodies, old.clone(), model, &v1, false).unwrap();
    let (a, b) = (Dataset::open(&v2).unwrap(), Dataset::open(&v1).unwrap());
    assert_eq!(
        a.manifest.generator.pose_sampler_version,
        POSE_SAMPLER_VERSION
    );
    assert_eq!(b.manifest.generator.pose_sampler_version, 1);
    for (x, y) in a.shapes.iter().zip(&b.shapes) {
        assert_eq!(y.pose_draws, None);
        match x.pose_draws {
            // An accepted first draw is sampler 1's pose.
            Some(1) => assert_eq!(x.pose, y.pose, "shape {}", x.id),
            Some(_) => assert_ne!(x.pose, y.pose, "shape {}", x.id),
            None => panic!("shape {}: no pose_draws with reject_crossings", x.id),
        }
        assert_eq!(x.phenotype, y.phenotype);
    }
    // A manifest written before `reject_crossings` existed resumes as sampler 1.
    let mpath = v1.join("manifest.json");
    let mut json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&mpath).unwrap()).unwrap();
    let params = json["params"].as_object_mut().unwrap();
    assert_eq!(params.remove("reject_crossings"), Some(false.into()));
    std::fs::write(&mpath, serde_json::to_string_pretty(&json).unwrap()).unwrap();
    let s = generate(DatasetKind::Bodies, old, model, &v1, false).unwrap();
    assert_eq!((s.resumed, s.generated), (12, 0));
}

#[test]
fn any_first_digits_hold_every_class_and_each_class_keeps_its_test_share() {
    // Session 18: ids were in class order, so the first 5,000 training
    // digits (`eval classify`) and the first 3,000 (AE `max_shapes`) held
    // only the low classes. Three bars per class, the first 20 taken.
    let d = tempfile::tempdir().unwrap();
    bar_package(d.path(), 3, |label, img| Some(label + img + 2));
    let out = d.path().join("digits");
    let mut p = params(20);
    p.test_fraction = 0.5;
    generate(DatasetKind::Digits, p, d.path(), &out, false).unwrap();
    let ds = Dataset::open(&out).unwrap();
    assert_eq!(
        ds.manifest.generator.digit_order.as_deref(),
        Some("interleaved")
    );
    let labels: Vec<u8> = ds.shapes.iter().map(|r| r.digit.unwrap()).collect();
    let expect: Vec<u8> = (0..20).map(|i| (i % 10) as u8).collect();
    assert_eq!(labels, expect, "ids cycle through the classes");
    let first: std::collections::BTreeSet<u8> = ds
        .split(Split::Train)
        .take(10)
        .map(|r| r.digit.unwrap())
        .collect();
    assert_eq!(first.len(), 10, "the first 10 training digits: {first:?}");
    // Two digits of each class taken: index 0 trains, index 1 tests.
    let test: Vec<(u8, usize)> = ds
        .split(Split::Test)
        .map(|r| (r.digit.unwrap(), r.mnist_index.unwrap()))
        .collect();
    assert_eq!(test, (0..10).map(|c| (c, 1)).collect::<Vec<_>>());
    assert!(TrainingSplit::of_dataset(&ds, Some(5), 2).is_ok());
    // A dataset made before (class order, no `digit_order`) is refused
    // where a first-N would take only low classes.
    let mpath = out.join("manifest.json");
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&mpath).unwrap()).unwrap();
    m["generator"]
        .as_object_mut()
        .unwrap()
        .remove("digit_order");
    std::fs::write(&mpath, m.to_string()).unwrap();
    let old = Dataset::open(&out).unwrap();
    let e = TrainingSplit::of_dataset(&old, Some(5), 0).unwrap_err();
    assert!(e.to_string().contains("class order"), "{e}");
    assert!(
        TrainingSplit::of_dataset(&old, None, 0).is_ok(),
        "all of it is fine"
    );
    // Resuming it with this build says why it cannot.
    let mut p = params(20);
    p.test_fraction = 0.5;
    let e = generate(DatasetKind::Digits, p, d.path(), &out, false).unwrap_err();
    assert!(e.to_string().contains("class order"), "{e}");
}

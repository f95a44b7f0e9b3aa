//! A model folder's two graph forms (#16 item 7): `encoder.onnx` and the
//! `encoder.nnef.tar` that `scantag model nnef` writes from it for builds
//! without tract's ONNX front end. On every shipped model that carries both,
//! the NNEF plan gives the ONNX plan's codes bit for bit (single clouds and
//! batches, several point counts), the shipped NNEF file is what a fresh
//! conversion writes (no drift after a model changes), and a folder without
//! the asked-for form is a clear error naming the file.

#![cfg(feature = "onnx")]
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use scantag::model::{Encoder, ModelFormat};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// Shipped model folders with an NNEF encoder (at least the pipelines' own).
fn shipped_with_nnef() -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(Path::new(ROOT).join("models"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.join("encoder.nnef.tar").exists())
        .collect();
    v.sort();
    for needed in [
        "small-bodies",
        "small-views-warm",
        "small-views-distill",
        "small-views-booth",
        "small-views-booth-pose",
        "small-views-sw30",
        "small-views-zeta",
    ] {
        assert!(
            v.iter().any(|p| p.ends_with(needed)),
            "models/{needed} has no encoder.nnef.tar: `scantag model nnef models/{needed}`"
        );
    }
    v
}

fn cloud(rng: &mut rand_chacha::ChaCha8Rng, n: usize) -> Vec<[f32; 3]> {
    (0..n)
        .map(|_| {
            [
                rng.random_range(-0.4..0.4),
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.9..0.9),
            ]
        })
        .collect()
}

#[test]
fn nnef_and_onnx_encoders_give_the_same_codes() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(16);
    for dir in shipped_with_nnef() {
        let onnx = Encoder::load_format(&dir, ModelFormat::Onnx).unwrap();
        let nnef = Encoder::load_format(&dir, ModelFormat::Nnef).unwrap();
        assert!(nnef.graph.ends_with("encoder.nnef.tar"));
        for n in [256, 1024, 1500] {
            let clouds: Vec<Vec<[f32; 3]>> = (0..3).map(|_| cloud(&mut rng, n)).collect();
            let refs: Vec<&[[f32; 3]]> = clouds.iter().map(Vec::as_slice).collect();
            let a = onnx.encode_batch(&refs).unwrap();
            let b = nnef.encode_batch(&refs).unwrap();
            assert_eq!(a, b, "{} at N = {n}, batch 3", dir.display());
            assert_eq!(
                onnx.encode(refs[0]).unwrap(),
                nnef.encode(refs[0]).unwrap(),
                "{} at N = {n}, one cloud",
                dir.display()
            );
        }
    }
}

#[test]
fn shipped_nnef_files_are_a_fresh_conversion() {
    for dir in shipped_with_nnef() {
        let tmp = tempfile::tempdir().unwrap();
        for f in ["encoder.onnx", "model.json"] {
            std::fs::copy(dir.join(f), tmp.path().join(f)).unwrap();
        }
        let written = scantag::model::plan::write_nnef(tmp.path(), "encoder").unwrap();
        assert!(
            std::fs::read(&written).unwrap()
                == std::fs::read(dir.join("encoder.nnef.tar")).unwrap(),
            "{}/encoder.nnef.tar is not what `scantag model nnef` writes from its encoder.onnx now",
            dir.display()
        );
    }
}

#[test]
fn a_missing_form_is_a_clear_error() {
    let tmp = tempfile::tempdir().unwrap();
    let src = Path::new(ROOT).join("models/small-bodies");
    for f in ["encoder.onnx", "model.json"] {
        std::fs::copy(src.join(f), tmp.path().join(f)).unwrap();
    }
    let nnef_err = || {
        Encoder::load_format(tmp.path(), ModelFormat::Nnef)
            .err()
            .unwrap()
            .to_string()
    };
    let err = nnef_err();
    assert!(
        err.contains("encoder.nnef.tar") && err.contains("missing"),
        "{err}"
    );
    // Auto reads the ONNX form where the build has it.
    let enc = Encoder::load(tmp.path()).unwrap();
    assert!(enc.graph.ends_with("encoder.onnx"));
    // A file that is not NNEF says so.
    std::fs::write(tmp.path().join("encoder.nnef.tar"), b"not a tar").unwrap();
    let err = nnef_err();
    assert!(
        err.contains("encoder.nnef.tar") && err.contains("NNEF"),
        "{err}"
    );
}

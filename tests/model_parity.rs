//! The tract runtime against the reference forward pass (issue #4/#6
//! parity): the encoder graph written from a set of weights, run by tract,
//! equals the plain-Rust forward pass of the same weights to 1e-4 on random
//! inputs of several N; batching equals one-by-one; wrong model folders are
//! refused with a message naming the file and the mismatch.

#![cfg(feature = "onnx")]
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

use rand::{Rng, SeedableRng};
use scantag::model::{
    write_folder, ArchSpec, DecoderWeights, Encoder, EncoderWeights, ModelCard, POINTS_PER_RUN,
};
use scantag::preprocess::Centering;

fn card(arch: ArchSpec) -> ModelCard {
    ModelCard {
        format: "scantag-model".into(),
        version: 1,
        arch,
        input_points: 256,
        normalization: Centering::Centroid,
        trained: false,
        training_data: "none (random initialisation)".into(),
        metrics: serde_json::Value::Null,
        producer: "test".into(),
    }
}

fn close(a: &[f32], b: &[f32], what: &str) -> f32 {
    assert_eq!(a.len(), b.len(), "{what}: width");
    let mut worst = 0f32;
    for (x, y) in a.iter().zip(b) {
        let e = (x - y).abs() / y.abs().max(1.0);
        worst = worst.max(e);
    }
    assert!(
        worst <= 1e-4,
        "{what}: tract differs from the reference by {worst:.2e}"
    );
    worst
}

#[test]
fn tract_matches_the_reference_forward_pass() {
    let mut arches = vec![ArchSpec::small()];
    let mut two_tnets = ArchSpec::small();
    two_tnets.tnet_after = vec![0, 2];
    arches.push(two_tnets);
    let mut no_tnet = ArchSpec::small();
    no_tnet.tnet_after.clear();
    arches.push(no_tnet);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    for (ai, arch) in arches.into_iter().enumerate() {
        let d = tempfile::tempdir().unwrap();
        let w = EncoderWeights::random(&arch, 10 + ai as u64);
        write_folder(
            d.path(),
            &card(arch.clone()),
            &w,
            &DecoderWeights::random(&arch, 1),
        )
        .unwrap();
        let enc = Encoder::load(d.path()).unwrap();
        let mut worst = 0f32;
        for n in [16usize, 100, 1024] {
            let pts: Vec<[f32; 3]> = (0..n)
                .map(|_| {
                    [
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                    ]
                })
                .collect();
            let got = enc.encode(&pts).unwrap();
            let want = w.forward(&pts, arch.z_e);
            worst = worst
                .max(close(&got.r, &want.r, "R"))
                .max(close(&got.x, &want.x, "X"))
                .max(close(&got.z_r, &want.mu_r, "mu_r"))
                .max(close(&got.logvar_r, &want.logvar_r, "logvar_r"))
                .max(close(&got.z_e, &want.mu_e, "mu_e"))
                .max(close(&got.logvar_e, &want.logvar_e, "logvar_e"))
                .max(close(&got.z_i, &want.mu_i, "mu_i"))
                .max(close(&got.logvar_i, &want.logvar_i, "logvar_i"));
            let qn: f32 = got.r.iter().map(|v| v * v).sum();
            assert!((qn - 1.0).abs() < 1e-5, "R is a unit quaternion");
        }
        println!("architecture {ai}: worst relative difference {worst:.2e}");
        // A batch equals one by one, in order: 3 clouds in one run, and 5
        // of 1,000 points, run in chunks of POINTS_PER_RUN points (2, 2, 1).
        const {
            assert!(
                5 * 1000 > 2 * POINTS_PER_RUN,
                "the second case spans three runs"
            )
        };
        for (count, n) in [(3usize, 64usize), (5, 1000)] {
            let clouds: Vec<Vec<[f32; 3]>> = (0..count)
                .map(|_| {
                    (0..n)
                        .map(|_| [rng.random(), rng.random(), rng.random()])
                        .collect()
                })
                .collect();
            let refs: Vec<&[[f32; 3]]> = clouds.iter().map(|c| c.as_slice()).collect();
            let batch = enc.encode_batch(&refs).unwrap();
            assert_eq!(batch.len(), count);
            for (c, b) in clouds.iter().zip(&batch) {
                let one = enc.encode(c).unwrap();
                close(&b.x, &one.x, "batch X");
                close(&b.z_i, &one.z_i, "batch z_i");
            }
        }
    }
}

#[test]
fn mismatched_or_broken_model_folders_are_refused() {
    let d = tempfile::tempdir().unwrap();
    let arch = ArchSpec::small();
    let w = EncoderWeights::random(&arch, 3);
    write_folder(
        d.path(),
        &card(arch.clone()),
        &w,
        &DecoderWeights::random(&arch, 1),
    )
    .unwrap();
    // model.json disagrees with the graph.
    let mut lying = card(arch.clone());
    lying.arch.z_e = 9;
    std::fs::write(
        d.path().join("model.json"),
        serde_json::to_vec(&lying).unwrap(),
    )
    .unwrap();
    let e = Encoder::load(d.path())
        .err()
        .expect("mismatch refused")
        .to_string();
    assert!(e.contains("mu_e") && e.contains("encoder.onnx"), "{e}");
    // A damaged graph.
    std::fs::write(
        d.path().join("model.json"),
        serde_json::to_vec(&card(arch.clone())).unwrap(),
    )
    .unwrap();
    let good = std::fs::read(d.path().join("encoder.onnx")).unwrap();
    std::fs::write(d.path().join("encoder.onnx"), &good[..good.len() / 2]).unwrap();
    let e = Encoder::load(d.path())
        .err()
        .expect("damage refused")
        .to_string();
    assert!(e.contains("encoder.onnx"), "{e}");
    // Missing files and a malformed card. Without encoder.onnx the NNEF
    // form that write_folder also wrote is read; without either, an error.
    std::fs::remove_file(d.path().join("encoder.onnx")).unwrap();
    let from_nnef = Encoder::load(d.path()).unwrap();
    assert!(from_nnef.graph.ends_with("encoder.nnef.tar"));
    std::fs::remove_file(d.path().join("encoder.nnef.tar")).unwrap();
    assert!(Encoder::load(d.path())
        .err()
        .unwrap()
        .to_string()
        .contains("missing"));
    std::fs::write(d.path().join("model.json"), b"{\"format\": 3").unwrap();
    assert!(Encoder::load(d.path())
        .err()
        .unwrap()
        .to_string()
        .contains("model.json"));
    // Bad input to a good model.
    write_folder(
        d.path(),
        &card(arch.clone()),
        &w,
        &DecoderWeights::random(&arch, 1),
    )
    .unwrap();
    let enc = Encoder::load(d.path()).unwrap();
    assert!(enc.encode(&[]).is_err());
    assert!(enc.encode(&[[f32::NAN, 0.0, 0.0]]).is_err());
    assert!(enc.encode_batch(&[&[[0.0; 3]; 4], &[[0.0; 3]; 5]]).is_err());
}

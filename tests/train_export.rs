//! Parity of the exported model folder with the training framework: tract
//! running `encoder.onnx` / `decoder.onnx` against burn's own forward pass
//! (eval mode, BatchNorm with running statistics) on random inputs of
//! several point counts, to 1e-4.
#![cfg(feature = "train")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use scantag::model::{ArchSpec, Decoder, Encoder};
use scantag::train::config::TrainConfig;
use scantag::train::export::XNorm;
use scantag::train::losses::chamfer_hausdorff;
use scantag::train::nets::{Autoencoder, Gdvae};

fn tiny() -> ArchSpec {
    ArchSpec {
        conv: vec![16, 24, 32],
        tnet_after: vec![0, 1],
        tnet_conv: vec![16, 32],
        tnet_fc: 24,
        fc_encoder: vec![40],
        latent: 12,
        fc_decoder: vec![32, 48],
        out_points: 20,
        vae_rot_shared: vec![16, 8],
        vae_shape_shared: vec![24, 16],
        vae_head_hidden: 10,
        z_r: 3,
        z_e: 4,
        z_i: 2,
        vae_rot_decoder: vec![8, 16],
        vae_shape_decoder: vec![16, 24],
    }
}

fn vals<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

fn config(arch: ArchSpec) -> TrainConfig {
    let mut c: TrainConfig = toml::from_str(
        &std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/small.toml"))
            .unwrap(),
    )
    .unwrap();
    c.arch = arch;
    c
}

/// A few real optimizer steps so BatchNorm's running statistics and the
/// T-net outputs are far from their initial values.
fn trained_ae(arch: &ArchSpec, device: &Device) -> Autoencoder {
    let mut ae = Autoencoder::new(arch, true, None, device);
    let mut opt = AdamConfig::new().init();
    for _ in 0..6 {
        let x = Tensor::<3>::random([8, 64, 3], Distribution::Normal(0.3, 0.5), device);
        let (r, code) = ae.encoder.forward(x.clone());
        let y = ae.decoder.forward(r, code);
        let (lc, lh) = chamfer_hausdorff(x, y, 0.75, 0.5);
        let loss = lc.mean() + lh.mean();
        let g = GradientsParams::from_grads(loss.backward(), &ae);
        ae = opt.step(0.01, ae, g);
    }
    ae
}

#[test]
fn tract_matches_burn_on_encoder_and_decoder() {
    let arch = tiny();
    let device = Device::flex().autodiff();
    device.seed(11);
    let ae = trained_ae(&arch, &device);
    let vae = Gdvae::new(&arch, &[12, 12], 6, &device);
    let dir = tempfile::tempdir().unwrap();
    // A non-trivial X standardisation, folded into the graphs on export.
    let norm = XNorm {
        mean: (0..arch.latent).map(|i| 0.1 * i as f32 - 0.4).collect(),
        std: (0..arch.latent).map(|i| 0.5 + 0.1 * i as f32).collect(),
    };
    scantag::train::export::write_model_folder(
        dir.path(),
        &ae,
        &vae,
        &norm,
        &config(arch.clone()),
        "test".into(),
        serde_json::Value::Null,
    )
    .unwrap();
    let enc = Encoder::load(dir.path()).unwrap();
    let dec = Decoder::load(dir.path()).unwrap();
    assert!(enc.card.trained);
    let (ae, vae) = (ae.valid(), vae.valid());
    let plain = Device::flex();
    let mut worst = 0f32;
    for n in [7usize, 100, 1024] {
        let x = Tensor::<3>::random([2, n, 3], Distribution::Normal(0.0, 0.6), &plain);
        let flat = vals(x.clone());
        let (r, code) = ae.encoder.forward(x);
        let mut std_code = vals(code.clone());
        norm.apply(&mut std_code);
        let std_code = Tensor::<2>::from_data(TensorData::new(std_code, [2, arch.latent]), &plain);
        let post = vae.encoder.forward(r.clone(), std_code);
        let (r, code, mu, lv) = (vals(r), vals(code), vals(post.mu()), vals(post.logvar()));
        let clouds: Vec<Vec<[f32; 3]>> = (0..2)
            .map(|b| {
                flat[b * n * 3..(b + 1) * n * 3]
                    .chunks(3)
                    .map(|p| [p[0], p[1], p[2]])
                    .collect()
            })
            .collect();
        let refs: Vec<&[[f32; 3]]> = clouds.iter().map(|c| c.as_slice()).collect();
        let got = enc.encode_batch(&refs).unwrap();
        let zd = arch.z_r + arch.z_e + arch.z_i;
        for (b, c) in got.iter().enumerate() {
            let mut pairs: Vec<(f32, f32)> = Vec::new();
            pairs.extend(c.r.iter().copied().zip(r[b * 4..b * 4 + 4].iter().copied()));
            pairs.extend(
                c.x.iter()
                    .copied()
                    .zip(code[b * arch.latent..(b + 1) * arch.latent].iter().copied()),
            );
            pairs.extend(
                c.z()
                    .into_iter()
                    .zip(mu[b * zd..(b + 1) * zd].iter().copied()),
            );
            let lvs = [c.logvar_r.clone(), c.logvar_e.clone(), c.logvar_i.clone()].concat();
            pairs.extend(
                lvs.into_iter()
                    .zip(lv[b * zd..(b + 1) * zd].iter().copied()),
            );
            for (t, u) in pairs {
                let e = (t - u).abs() / u.abs().max(1.0);
                worst = worst.max(e);
            }
        }
    }
    assert!(
        worst < 1e-4,
        "encoder: tract vs burn relative error {worst}"
    );
    // Decoder on random codes.
    let mut worst = 0f32;
    for seed in 0..4u64 {
        plain.seed(seed);
        let z = vals(Tensor::<2>::random(
            [1, 9],
            Distribution::Normal(0.0, 1.0),
            &plain,
        ));
        let (zr, ze, zi) = (&z[0..3], &z[3..7], &z[7..9]);
        let t =
            |v: &[f32]| Tensor::<2>::from_data(TensorData::new(v.to_vec(), [1, v.len()]), &plain);
        let zx: Vec<f32> = ze.iter().chain(zi).copied().collect();
        let (rh, xh) = vae.decode(t(zr), t(&zx));
        // X̂ back in AE units: s · x̂ + m.
        let xh_raw: Vec<f32> = vals(xh)
            .iter()
            .enumerate()
            .map(|(i, v)| v * norm.std[i] + norm.mean[i])
            .collect();
        let xh = t(&xh_raw);
        let pts = vals(ae.decoder.forward(rh.clone(), xh.clone()));
        let out = dec.decode(zr, ze, zi).unwrap();
        let flat: Vec<f32> = out.points.iter().flatten().copied().collect();
        for (a, b) in out
            .r
            .iter()
            .chain(&out.x)
            .chain(&flat)
            .zip(vals(rh).iter().chain(&vals(xh)).chain(&pts))
        {
            worst = worst.max((a - b).abs() / b.abs().max(1.0));
        }
    }
    assert!(
        worst < 1e-4,
        "decoder: tract vs burn relative error {worst}"
    );
}

#[test]
fn export_refuses_nothing_silently() {
    // A folder whose decoder.onnx is damaged is refused with the file named.
    let arch = tiny();
    let device = Device::flex().autodiff();
    let ae = Autoencoder::new(&arch, true, None, &device);
    let vae = Gdvae::new(&arch, &[8], 6, &device);
    let dir = tempfile::tempdir().unwrap();
    scantag::train::export::write_model_folder(
        dir.path(),
        &ae,
        &vae,
        &XNorm::identity(arch.latent),
        &config(arch),
        "test".into(),
        serde_json::Value::Null,
    )
    .unwrap();
    std::fs::write(dir.path().join("decoder.onnx"), b"not onnx").unwrap();
    let e = Decoder::load(dir.path())
        .err()
        .expect("damaged decoder must fail")
        .to_string();
    assert!(e.contains("decoder.onnx"), "{e}");
}

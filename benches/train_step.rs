//! One AE training step with burn (#16 item 6): forward, the max-average
//! Chamfer + Hausdorff loss, backward and Adam, on a fixed batch of
//! `configs/small-metric.toml`'s shape (B = 32, N_S = 256, PointNet
//! 32-64-128-256 with BatchNorm and one feature T-net, decoder 256-512 →
//! 512 points) — the network the shipped model was trained with. Beside it
//! the Chamfer/Hausdorff term alone (forward + backward), the part that
//! grows as N_S × N_out. `benches/compare_pytorch.py` runs the same step in
//! PyTorch; read shapes/s as 32 / time. Threads: burn's `flex` backend uses
//! rayon's global pool (`RAYON_NUM_THREADS`, default all cores).
//!
//! A second group times the GDVAE's Jacobian penalty, exact against its
//! Hutchinson estimate (`bench_jacobian`).
//!
//!   cargo bench --bench train_step -- --measurement-time 10
//!
//! `TRAIN_CONFIG=configs/small-views-warm.toml` times the pipelines'
//! default network instead (no T-net, |X| = 256; the same step: its
//! spectral head and completion target are left out, as here);
//! `compare_pytorch.py THREADS views-warm` is its PyTorch twin.

#![allow(clippy::unwrap_used, clippy::expect_used)] // bench code

use std::path::Path;

use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Distribution, Tensor};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use scantag::train::config::TrainConfig;
use scantag::train::losses::{chamfer_hausdorff, jacobian_penalty};
use scantag::train::nets::{Autoencoder, Gdvae};

/// The binary's allocator (src/main.rs), so the bench times what ships.
#[cfg(feature = "mimalloc")]
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn bench(c: &mut Criterion) {
    // As `scantag train` does (src/cli/train.rs).
    #[cfg(feature = "mimalloc")]
    scantag::train::allocator::keep_freed_pages();
    let path = std::env::var("TRAIN_CONFIG").unwrap_or_else(|_| "configs/small-metric.toml".into());
    let cfg = TrainConfig::load(Path::new(&path)).expect("config");
    let (b, n) = (cfg.ae.batch, cfg.ae.input_points);
    let device = Device::flex().autodiff();
    device.seed(1);
    let mut model = Some(Autoencoder::new(
        &cfg.arch,
        cfg.ae.batch_norm,
        None,
        &device,
    ));
    let mut optim = AdamConfig::new().init();
    let x = Tensor::<3>::random([b, n, 3], Distribution::Uniform(-0.5, 0.5), &device);
    let mut g = c.benchmark_group("train_ae_step");
    g.sample_size(20);
    g.throughput(Throughput::Elements(b as u64));
    g.bench_function(format!("b{b}_n{n}_out{}", cfg.arch.out_points), |bench| {
        bench.iter(|| {
            let m = model.take().unwrap();
            let (r, code) = m.encoder.forward(x.clone());
            let y = m.decoder.forward(r, code);
            let (lc, lh) = chamfer_hausdorff(x.clone(), y, cfg.ae.alpha_c, cfg.ae.alpha_h);
            let loss = lc.mean().mul_scalar(cfg.ae.r_c) + lh.mean().mul_scalar(cfg.ae.r_h);
            let grads = GradientsParams::from_grads(loss.backward(), &m);
            model = Some(optim.step(cfg.ae.lr, m, grads));
        })
    });
    let out = cfg.arch.out_points;
    let y0 = Tensor::<3>::random([b, out, 3], Distribution::Uniform(-0.5, 0.5), &device);
    g.bench_function(format!("chamfer_hausdorff_b{b}_n{n}_out{out}"), |bench| {
        bench.iter(|| {
            let y = y0.clone().require_grad();
            let (lc, lh) = chamfer_hausdorff(x.clone(), y.clone(), cfg.ae.alpha_c, cfg.ae.alpha_h);
            let loss = lc.mean().mul_scalar(cfg.ae.r_c) + lh.mean().mul_scalar(cfg.ae.r_h);
            let grads = loss.backward();
            y.grad(&grads).map(|t| t.into_data())
        })
    });
    g.finish();
}

/// The GDVAE's Jacobian penalty alone (forward + backward through the
/// shape decoder and encoder, B = `vae.batch`), exact (one central
/// difference per z_E and z_I dimension) against the Hutchinson estimate
/// with one probe per block (`vae.jacobian_probes = 1`, #12 item 9).
fn bench_jacobian(c: &mut Criterion) {
    let cfg = TrainConfig::load(Path::new("configs/small-metric.toml")).expect("config");
    let device = Device::flex().autodiff();
    device.seed(2);
    let vae = Gdvae::new(
        &cfg.arch,
        &cfg.vae.spectral_widths,
        cfg.vae.spectrum_len,
        &device,
    );
    let (b, groups) = (cfg.vae.batch, [cfg.arch.z_e, cfg.arch.z_i]);
    let mu = Tensor::<2>::random(
        [b, groups[0] + groups[1]],
        Distribution::Normal(0.0, 1.0),
        &device,
    );
    let mut g = c.benchmark_group("vae_jacobian_penalty");
    g.sample_size(20);
    g.throughput(Throughput::Elements(b as u64));
    for (name, probes) in [("exact", None), ("probes1", Some(1))] {
        g.bench_function(format!("b{b}_{name}"), |bench| {
            bench.iter(|| {
                let f = |m: Tensor<2>| vae.encoder.shape_mu(vae.shape_decoder.forward(m));
                let (pen, _) =
                    jacobian_penalty(f, mu.clone(), &groups, cfg.vae.jacobian_step, probes);
                GradientsParams::from_grads(pen.backward(), &vae)
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench, bench_jacobian);
criterion_main!(benches);

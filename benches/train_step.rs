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
//!   cargo bench --bench train_step -- --measurement-time 10

#![allow(clippy::unwrap_used, clippy::expect_used)] // bench code

use std::path::Path;

use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Distribution, Tensor};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use scantag::train::config::TrainConfig;
use scantag::train::losses::chamfer_hausdorff;
use scantag::train::nets::Autoencoder;

fn bench(c: &mut Criterion) {
    let cfg = TrainConfig::load(Path::new("configs/small-metric.toml")).expect("config");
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

criterion_group!(benches, bench);
criterion_main!(benches);

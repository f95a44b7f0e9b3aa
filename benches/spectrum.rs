//! LBO spectrum of the 1,229-vertex Anny body (cotangent Laplacian, Voronoi
//! mass, shift-invert Lanczos), 40 eigenvalues after λ₀, on one thread —
//! the issue #3 target is under 50 ms. Also the forward pass of the body
//! model (phenotype + pose → posed vertices), which dataset generation runs
//! once per shape.

#![allow(clippy::unwrap_used, clippy::expect_used)] // bench code

use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion};
use rand::SeedableRng;
use scantag::body::{sample_pose, BodyModel, DEFAULT_MODEL_PATH};
use scantag::train::spectrum::{lbo_spectrum, MassKind};

fn bench(c: &mut Criterion) {
    let model = BodyModel::load(Path::new(DEFAULT_MODEL_PATH)).expect("model");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let (pose, _) = sample_pose(&model, &mut rng, 1.0);
    let phen = [0.5, 0.8, 0.5, 0.5, 0.5, 0.5];
    let mesh = model.mesh(&model.forward(&phen, &pose).vertices);
    let mut g = c.benchmark_group("body");
    g.sample_size(30);
    g.bench_function("spectrum_1229v_40", |b| {
        b.iter(|| lbo_spectrum(&mesh, 40, MassKind::Voronoi).expect("spectrum"))
    });
    g.bench_function("forward_pass", |b| b.iter(|| model.forward(&phen, &pose)));
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);

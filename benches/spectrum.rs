//! LBO spectrum of the 1,229-vertex Anny body (cotangent Laplacian, Voronoi
//! mass, shift-invert Lanczos), 40 eigenvalues after λ₀, on one thread —
//! the issue #3 target is under 50 ms. Also the forward pass of the body
//! model (phenotype + pose → posed vertices), which dataset generation runs
//! once per shape, and the self-intersection check of the crossing-free pose
//! sampler (`benches/compare_open3d_mesh.py` times Open3D's
//! `get_self_intersecting_triangles` on the same mesh).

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
    let posed = model.forward(&phen, &pose).vertices;
    g.bench_function("self_intersections_2454f", |b| {
        b.iter(|| scantag::cloud::self_intersecting_triangles(&posed, model.faces()))
    });
    if let Ok(path) = std::env::var("SCANTAG_BENCH_WRITE_MESH") {
        scantag::cloud::write_mesh(
            Path::new(&path),
            &model.mesh(&posed),
            scantag::cloud::CloudFormat::Obj,
        )
        .expect("write mesh");
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);

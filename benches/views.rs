//! Virtual scans for training (#13, `src/train/views.rs`): one view of an
//! Anny body rendered by the sensor simulator (320×240, ray cast + noise),
//! unprojected, moved to the world frame and preprocessed (crop, 1 cm voxel,
//! outliers); and a booth view (three sensors, fused, 2 cm voxel). Read
//! views/s as 1 / time; `scantag train` renders `per_body` views per body
//! on all cores before the first epoch.

#![allow(clippy::unwrap_used, clippy::expect_used)] // bench code

use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use rand::SeedableRng;
use scantag::body::{sample_pose, BodyModel, DEFAULT_MODEL_PATH};
use scantag::train::views::ViewsConfig;

fn bench(c: &mut Criterion) {
    let model = BodyModel::load(Path::new(DEFAULT_MODEL_PATH)).expect("model");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let phen = [0.5, 0.5, 0.5, 0.5, 0.5, 0.5];
    let (pose, _) = sample_pose(&model, &mut rng, 1.0);
    let mesh = model.mesh(&model.forward(&phen, &pose).vertices);
    let mut g = c.benchmark_group("training_views");
    g.throughput(Throughput::Elements(1));
    for (name, booth) in [("single_320x240_1cm", 0.0), ("booth_3x320x240_2cm", 1.0)] {
        let cfg: ViewsConfig = toml::from_str(&format!("per_body = 1\nbooth = {booth}")).unwrap();
        let mut seed = 0u64;
        g.bench_function(name, |b| {
            b.iter(|| {
                seed += 1;
                let v = cfg.render(&mesh, seed).unwrap();
                assert_eq!(v.len(), 1);
                v
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);

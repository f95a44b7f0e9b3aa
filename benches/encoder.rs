//! Encoder latency (one frame) and throughput (batches of 8) with tract on
//! the committed trained model, at N = 1024 and 2048 points; and exact
//! gallery queries (k = 5) at 10k / 100k / 1M entries per space against
//! brute force. `benches/compare_onnxruntime.py` times onnxruntime on the
//! same file for the ratio in BENCHMARKS.md.

#![allow(clippy::unwrap_used, clippy::expect_used)] // bench code

use std::path::Path;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use rand::{Rng, SeedableRng};
use scantag::gallery::{brute_force, SpaceIndex};
use scantag::model::Encoder;

fn cloud(n: usize, seed: u64) -> Vec<[f32; 3]> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            [
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.2..0.2),
                rng.random_range(-0.9..0.9),
            ]
        })
        .collect()
}

fn encoder(c: &mut Criterion) {
    let enc =
        Encoder::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("models/small-bodies")).unwrap();
    let mut g = c.benchmark_group("encoder_tract");
    for n in [1024usize, 2048] {
        let one = cloud(n, 1);
        g.throughput(Throughput::Elements(1));
        g.bench_with_input(BenchmarkId::new("latency_b1", n), &one, |b, p| {
            b.iter(|| enc.encode(p).unwrap())
        });
        let batch: Vec<Vec<[f32; 3]>> = (0..8).map(|s| cloud(n, s)).collect();
        let refs: Vec<&[[f32; 3]]> = batch.iter().map(|c| c.as_slice()).collect();
        g.throughput(Throughput::Elements(8));
        g.bench_with_input(BenchmarkId::new("throughput_b8", n), &refs, |b, r| {
            b.iter(|| enc.encode_batch(r).unwrap())
        });
    }
    g.finish();
}

fn gallery(c: &mut Criterion) {
    let mut g = c.benchmark_group("gallery_query_k5");
    g.sample_size(20);
    // The shipped model's widths: z_E 12, z_I 5, z 21, X 64.
    for (dim, name) in [
        (12usize, "pose_12d"),
        (5, "shape_5d"),
        (21, "full_21d"),
        (64, "ae_64d"),
    ] {
        for n in [10_000usize, 100_000, 1_000_000] {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(n as u64 + dim as u64);
            let rows: Vec<Vec<f32>> = (0..n)
                .map(|_| (0..dim).map(|_| rng.random_range(-2.0..2.0)).collect())
                .collect();
            let q: Vec<f32> = (0..dim).map(|_| rng.random_range(-2.0..2.0)).collect();
            let idx = SpaceIndex::build(dim, rows.concat());
            g.bench_function(BenchmarkId::new(format!("{name}_index"), n), |b| {
                b.iter(|| idx.nearest(&q, 5))
            });
            g.bench_function(BenchmarkId::new(format!("{name}_brute"), n), |b| {
                b.iter(|| brute_force(&rows, &q, 5))
            });
        }
    }
    g.finish();
}

criterion_group!(benches, encoder, gallery);
criterion_main!(benches);

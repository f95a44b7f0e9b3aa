//! Encoder latency (one frame) and throughput (batches of 8, and the same 8
//! as single calls) with tract on the committed trained model, at N = 256
//! (the shipped models' N_S), 1024 and 2048 points; and exact
//! gallery queries (k = 5) at 10k / 100k / 1M entries per space against
//! brute force, and on codes shaped like real ones (`GALLERY_CODES`, #16
//! item 3). `benches/compare_onnxruntime.py` times onnxruntime on the
//! same file for the ratio in BENCHMARKS.md. And the `person` space
//! against its plain twin.

#![allow(clippy::unwrap_used, clippy::expect_used)] // bench code

use std::path::Path;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use rand::{Rng, SeedableRng};
use scantag::gallery::{brute_force, SpaceIndex};
use scantag::model::Encoder;

/// The binary's allocator (src/main.rs), so the bench times what ships.
#[cfg(feature = "mimalloc")]
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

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
    // ENCODER_MODEL: another model folder (relative to the repository),
    // e.g. the pipelines' default; benches/compare_onnxruntime.py takes the
    // same folder as its argument.
    let model = std::env::var("ENCODER_MODEL").unwrap_or_else(|_| "models/small-bodies".into());
    let enc = Encoder::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join(model)).unwrap();
    let mut g = c.benchmark_group("encoder_tract");
    for n in [256usize, 1024, 2048] {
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
        g.bench_with_input(BenchmarkId::new("singles_b8", n), &refs, |b, r| {
            b.iter(|| r.iter().map(|c| enc.encode(c).unwrap()).collect::<Vec<_>>())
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

/// Codes shaped like real ones for the wide spaces (#16 item 3): with
/// `GALLERY_CODES=FILE` (a gallery of real codes, e.g. `scantag gallery
/// build --model models/small-bodies --from data/bodies`), a Gaussian with
/// the mean and full covariance of its X and z codes, 1M draws; the index
/// (a kd-tree of principal components, checked exactly, when the codes
/// allow one) against the flat scan it replaces. Skipped without the file.
fn gallery_real_codes(c: &mut Criterion) {
    use nalgebra::{DMatrix, DVector};
    use rand_distr::{Distribution, StandardNormal};
    use scantag::gallery::{scan_flat, Space};
    let Some(file) = std::env::var_os("GALLERY_CODES") else {
        eprintln!("gallery_real_codes: set GALLERY_CODES=FILE (a gallery of real codes)");
        return;
    };
    let real = scantag::gallery::store::load(Path::new(&file)).unwrap();
    let n = std::env::var("GALLERY_ROWS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1_000_000usize);
    let mut g = c.benchmark_group("gallery_real_k5");
    g.sample_size(20);
    for (space, name) in [
        (Space::Pose, "pose"),
        (Space::Shape, "shape"),
        (Space::Full, "full"),
        (Space::Ae, "ae"),
    ] {
        let codes: Vec<Vec<f64>> = real
            .entries()
            .map(|e| {
                space
                    .vector(&e.codes)
                    .iter()
                    .map(|&v| f64::from(v))
                    .collect()
            })
            .collect();
        let dim = codes[0].len();
        let m = codes.len() as f64;
        let mean = DVector::from_fn(dim, |j, _| codes.iter().map(|c| c[j]).sum::<f64>() / m);
        let cov = DMatrix::from_fn(dim, dim, |a, b| {
            codes
                .iter()
                .map(|c| (c[a] - mean[a]) * (c[b] - mean[b]))
                .sum::<f64>()
                / m
        }) + DMatrix::identity(dim, dim) * 1e-9;
        let l = cov.clone().cholesky().unwrap().l();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(dim as u64);
        let mut draw = || -> Vec<f32> {
            let z = DVector::from_fn(dim, |_, _| StandardNormal.sample(&mut rng));
            (&mean + &l * z).iter().map(|&v| v as f32).collect()
        };
        let flat: Vec<f32> = (0..n).flat_map(|_| draw()).collect();
        let queries: Vec<Vec<f32>> = (0..16).map(|_| draw()).collect();
        // The narrow spaces get their kd-tree, the wide ones a PCA index.
        let idx = if dim <= scantag::gallery::KD_MAX_DIM {
            SpaceIndex::build(dim, flat.clone())
        } else {
            SpaceIndex::build_with_pca(dim, flat.clone())
        };
        let eig = cov.clone().symmetric_eigenvalues();
        let mut eig: Vec<f64> = eig.iter().copied().collect();
        eig.sort_by(|a, b| b.total_cmp(a));
        let total: f64 = eig.iter().sum();
        let shares: Vec<String> = eig
            .iter()
            .take(12)
            .map(|v| format!("{:.3}", v / total))
            .collect();
        eprintln!(
            "{name} ({dim}-d, {n} rows): variance shares of the first components [{}]; outside 12 components {:?}",
            shares.join(", "),
            idx.pca_residual_share()
        );
        // Exactness on these very codes, before timing them.
        for q in &queries {
            assert_eq!(idx.nearest(q, 5), scan_flat(&flat, dim, q, 5, |_| true));
        }
        let id = format!("{name}_{dim}d");
        g.bench_function(BenchmarkId::new(format!("{id}_index"), n), |b| {
            let mut i = 0;
            b.iter(|| {
                i = (i + 1) % queries.len();
                idx.nearest(&queries[i], 5)
            })
        });
        g.bench_function(BenchmarkId::new(format!("{id}_scan"), n), |b| {
            let mut i = 0;
            b.iter(|| {
                i = (i + 1) % queries.len();
                scan_flat(&flat, dim, &queries[i], 5, |_| true)
            })
        });
    }
    g.finish();
}

/// The `person` space (labels by their entries' mean z_I): a gallery of n
/// entries, ten per person, 5-d z_I, with 1,000 adds and 100 removes
/// pending (as between two merges), against the plain group-average-sort
/// over the same live entries (`people_by_mean`).
fn gallery_people(c: &mut Criterion) {
    use scantag::gallery::people::people_by_mean;
    use scantag::gallery::{Dims, Entry, Gallery, Space};
    use scantag::model::Codes;
    let d = Dims {
        x: 4,
        z_r: 4,
        z_e: 4,
        z_i: 5,
    };
    let mut g = c.benchmark_group("gallery_person_k5");
    g.sample_size(10);
    for n in [100_000usize, 1_000_000] {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(n as u64);
        let mut entry = |i: usize| {
            let mut v =
                |k: usize| -> Vec<f32> { (0..k).map(|_| rng.random_range(-2.0..2.0)).collect() };
            Entry {
                id: format!("e{i}"),
                label: format!("p{}", i / 10),
                metadata: serde_json::Value::Null,
                source: String::new(),
                codes: Codes {
                    r: [1.0, 0.0, 0.0, 0.0],
                    x: v(4),
                    z_r: v(4),
                    z_e: v(4),
                    z_i: v(5),
                    logvar_r: Vec::new(),
                    logvar_e: Vec::new(),
                    logvar_i: Vec::new(),
                },
            }
        };
        let mut gal = Gallery::from_entries(d, (0..n).map(&mut entry)).unwrap();
        gal.set_auto_merge(false);
        for i in n..n + 1000 {
            gal.add(entry(i)).unwrap();
        }
        for i in 0..100 {
            gal.remove(&format!("e{}", i * 97)).unwrap();
        }
        let live: Vec<Entry> = gal.entries().cloned().collect();
        let q: Vec<f32> = vec![0.1, -0.2, 0.3, 0.0, 0.5];
        g.bench_function(BenchmarkId::new("index", n), |b| {
            b.iter(|| gal.query(Space::Person, &q, 5).unwrap())
        });
        g.bench_function(BenchmarkId::new("plain", n), |b| {
            b.iter(|| {
                people_by_mean(
                    live.iter()
                        .map(|e| (e.label.as_str(), e.codes.z_i.as_slice())),
                    &q,
                    5,
                )
            })
        });
    }
    g.finish();
}

criterion_group!(
    benches,
    encoder,
    gallery,
    gallery_real_codes,
    gallery_people
);
criterion_main!(benches);

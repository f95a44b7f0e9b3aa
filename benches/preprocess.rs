//! Preprocessing speed on a 300k-point surface sample of a real mesh (the
//! Anny template body, seed 1): voxel downsampling (single-threaded, at 3 mm
//! and 1 cm) and statistical outlier removal (k = 20, std 2; uses every
//! core, as Open3D's OpenMP loop does). Throughput is in points.
//!
//! `benches/compare_open3d.py` runs this and times Open3D on the same
//! cloud in the same run, and prints the ratios recorded in BENCHMARKS.md.
//!
//! `frame_640x400`: the live path on real frames — the first frames of
//! `recordings/front-640x400.mcap` moved into the world frame and run
//! through `pipelines/replay.toml`'s chain (crop, 1 cm voxels, outliers);
//! the outlier pass alone on the voxelised frame, beside the per-point
//! kd-tree query it replaced (kiddo `nearest_n`, same threads).

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use std::num::NonZeroUsize;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use scantag::cloud::{read_mesh, sample_surface, PointCloud};
use scantag::pipeline::PipelineConfig;
use scantag::preprocess::{remove_statistical_outliers, voxel_downsample, OutlierParams};
use scantag::recording::ReplaySource;
use scantag::sensor::Source;

fn cloud() -> PointCloud {
    let mesh = read_mesh(Path::new("tests/data/anny_template.obj")).expect("fixture mesh");
    let mut c = sample_surface(&mesh, 300_000, 1).expect("sample");
    c.normals = None;
    c
}

fn bench(c: &mut Criterion) {
    let cloud = cloud();
    let mut g = c.benchmark_group("preprocess_300k");
    g.throughput(Throughput::Elements(cloud.len() as u64));
    g.sample_size(20);
    for s in [0.003, 0.01] {
        g.bench_function(format!("voxel_{s}"), |b| {
            b.iter(|| voxel_downsample(&cloud, s).expect("voxel"))
        });
    }
    g.sample_size(10);
    g.bench_function("outliers_k20_std2", |b| {
        b.iter(|| {
            remove_statistical_outliers(
                &cloud,
                OutlierParams {
                    neighbors: 20,
                    std_ratio: 2.0,
                },
            )
            .expect("sor")
        })
    });
    g.finish();
}

/// The first `n` frames of the shipped 640×400 recording in the world frame.
fn frames(cfg: &PipelineConfig, n: usize) -> Vec<PointCloud> {
    let mut src =
        ReplaySource::open(Path::new("recordings/front-640x400.mcap"), false).expect("recording");
    // The file's extrinsic if it has one, else the recording's (as `run` does).
    let extrinsic = cfg.sources[0]
        .extrinsic
        .or_else(|| src.extrinsic())
        .expect("the recording declares an extrinsic");
    (0..n)
        .map(|_| {
            let mut f = src.next_frame().expect("frame").expect("enough frames");
            scantag::sensor::extrinsic::transform_points(&extrinsic, &mut f.cloud.points);
            f.cloud
        })
        .collect()
}

/// Mean k-NN distances with one kiddo query per point, chunked over
/// threads as the outlier pass did before the grid.
fn kd_tree_means(points: &[[f32; 3]], k: usize) -> Vec<f64> {
    let pts: Vec<[f64; 3]> = points.iter().map(|p| p.map(f64::from)).collect();
    let tree: ImmutableKdTree<f64, 3> = ImmutableKdTree::new_from_slice(&pts).expect("tree");
    let k = NonZeroUsize::new(k).expect("k > 0");
    let mut out = vec![0f64; pts.len()];
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let chunk = pts.len().div_ceil(threads);
    std::thread::scope(|s| {
        for (ci, slot) in out.chunks_mut(chunk).enumerate() {
            let (tree, pts) = (&tree, &pts);
            s.spawn(move || {
                for (j, o) in slot.iter_mut().enumerate() {
                    let nn = tree
                        .query(&pts[ci * chunk + j])
                        .nearest_n::<SquaredEuclidean<f64>>(k)
                        .execute();
                    *o = nn.iter().map(|r| r.distance.sqrt()).sum::<f64>() / nn.len() as f64;
                }
            });
        }
    });
    out
}

fn bench_frames(c: &mut Criterion) {
    let cfg = PipelineConfig::load(Path::new("pipelines/replay.toml")).expect("pipeline");
    let steps = cfg.preprocess_steps();
    let params = steps.outliers.expect("replay.toml removes outliers");
    let frames = frames(&cfg, 8);
    let voxelised: Vec<PointCloud> = frames
        .iter()
        .map(|f| {
            let mut only_voxel = steps.clone();
            only_voxel.outliers = None;
            only_voxel.run(f).expect("steps").0
        })
        .collect();
    let mut g = c.benchmark_group("frame_640x400");
    g.throughput(Throughput::Elements(frames.len() as u64));
    g.sample_size(20);
    g.bench_function("replay_toml_chain", |b| {
        b.iter(|| {
            for f in &frames {
                steps.run(f).expect("steps");
            }
        })
    });
    g.bench_function("outliers_grid", |b| {
        b.iter(|| {
            for v in &voxelised {
                remove_statistical_outliers(v, params).expect("sor");
            }
        })
    });
    g.bench_function("outliers_kd_tree_per_point", |b| {
        b.iter(|| {
            for v in &voxelised {
                kd_tree_means(&v.points, params.neighbors);
            }
        })
    });
    g.finish();
}

criterion_group!(benches, bench, bench_frames);
criterion_main!(benches);

//! Preprocessing speed on a 300k-point surface sample of a real mesh (the
//! Anny template body, seed 1): voxel downsampling (single-threaded, at 3 mm
//! and 1 cm) and statistical outlier removal (k = 20, std 2; uses every
//! core, as Open3D's OpenMP loop does). Throughput is in points.
//!
//! `benches/compare_open3d.py` runs this and times Open3D on the same
//! cloud in the same run, and prints the ratios recorded in BENCHMARKS.md.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use scantag::cloud::{read_mesh, sample_surface, PointCloud};
use scantag::preprocess::{remove_statistical_outliers, voxel_downsample, OutlierParams};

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

criterion_group!(benches, bench);
criterion_main!(benches);

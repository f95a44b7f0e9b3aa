//! Preprocessing edge cases and slow-twin checks (issue #2): empty, all-NaN,
//! one point, bad parameters, voxels too small for a 32-bit grid, and a
//! BTreeMap f64 twin of the voxel grid.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

use std::collections::BTreeMap;

use proptest::prelude::*;
use scantag::cloud::PointCloud;
use scantag::preprocess::{
    remove_statistical_outliers, voxel_downsample, Centering, OutlierParams, Resampling, Steps,
};

/// The obvious implementation: f64 keys in a BTreeMap (sorted = our documented order).
fn voxel_twin(points: &[[f32; 3]], s: f64) -> Vec<[f64; 3]> {
    let mut lo = [f64::INFINITY; 3];
    for p in points {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a] as f64);
        }
    }
    let mut map: BTreeMap<[i64; 3], ([f64; 3], usize)> = BTreeMap::new();
    for p in points {
        let mut k = [0i64; 3];
        for a in 0..3 {
            k[a] = ((p[a] as f64 - (lo[a] - s * 0.5)) / s).floor() as i64;
        }
        let e = map.entry(k).or_insert(([0.0; 3], 0));
        for a in 0..3 {
            e.0[a] += p[a] as f64;
        }
        e.1 += 1;
    }
    map.values()
        .map(|(sum, n)| [sum[0] / *n as f64, sum[1] / *n as f64, sum[2] / *n as f64])
        .collect()
}

fn assert_matches_twin(points: Vec<[f32; 3]>, s: f64) {
    let got = voxel_downsample(&PointCloud::from_points(points.clone()), s).expect("voxel");
    let want = voxel_twin(&points, s);
    assert_eq!(got.len(), want.len(), "count at s={s}");
    for (g, w) in got.points.iter().zip(&want) {
        for a in 0..3 {
            let tol = 1e-6 * w[a].abs().max(1.0);
            assert!((g[a] as f64 - w[a]).abs() <= tol, "s={s}: {g:?} vs {w:?}");
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn voxel_equals_f64_twin_in_order(
        pts in prop::collection::vec(prop::array::uniform3(-10f32..10f32), 1..400),
        s in 0.01f64..5.0,
    ) {
        assert_matches_twin(pts, s);
    }

    #[test]
    fn steps_never_produce_nan_and_hit_the_count(
        pts in prop::collection::vec(prop::array::uniform3(-1f32..1f32), 1..300),
        nan_every in 2usize..10,
        n in 1usize..600,
    ) {
        let mut pts = pts;
        for i in (0..pts.len()).step_by(nan_every) { pts[i][1] = f32::NAN; }
        let steps = Steps { voxel: Some(0.05), points: Some((n, Resampling::Random)), seed: 1, ..Default::default() };
        let c = PointCloud::from_points(pts);
        match steps.run(&c) {
            Ok((out, rep)) => {
                prop_assert_eq!(out.len(), n);
                prop_assert_eq!(rep.output, n);
                prop_assert!(out.points.iter().all(|p| p.iter().all(|v| v.is_finite())));
            }
            // Only possible when every point was NaN.
            Err(_) => prop_assert!(c.points.iter().all(|p| p[1].is_nan())),
        }
    }
}

#[test]
fn voxel_edge_cases() {
    let empty = PointCloud::default();
    assert!(voxel_downsample(&empty, 0.1).expect("empty ok").is_empty());
    let one = PointCloud::from_points(vec![[1.0, -2.0, 3.0]]);
    assert_eq!(voxel_downsample(&one, 0.1).expect("one").points, one.points);
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let e = voxel_downsample(&one, bad).expect_err("bad size");
        assert!(e.to_string().contains("voxel"), "{e}");
    }
    let nan = PointCloud::from_points(vec![[0.0; 3], [f32::NAN, 0.0, 0.0]]);
    let e = voxel_downsample(&nan, 0.1).expect_err("nan");
    assert!(e.to_string().contains("point 1"), "{e}");
    // All-NaN goes through Steps: removed first, then an empty result.
    let all_nan = PointCloud::from_points(vec![[f32::NAN; 3]; 10]);
    let (out, rep) = Steps {
        voxel: Some(0.1),
        ..Default::default()
    }
    .run(&all_nan)
    .expect("steps");
    assert!(out.is_empty() && rep.finite == 0);
}

#[test]
fn voxel_smaller_than_an_i32_grid_still_works() {
    // Extent 100 m at 1e-8 m is 1e10 cells per axis: past i32 (Open3D refuses).
    let pts: Vec<[f32; 3]> = (0..2000)
        .map(|i| {
            let t = i as f32 / 2000.0;
            [100.0 * t, 50.0 * (t * 7.0).fract(), 0.001 * i as f32]
        })
        .collect();
    // Packed keys would need 34+33+27 bits > 64: the wide (triple-sort) path.
    assert_matches_twin(pts.clone(), 1e-8);
    assert_matches_twin(pts.clone(), 1e-9);
    // Same grid resolution along one axis only (34 bits): the packed fast path.
    let line: Vec<[f32; 3]> = pts.iter().map(|p| [p[0], 0.0, 0.0]).collect();
    assert_matches_twin(line, 1e-8);
    // Past 2^62 cells per axis we refuse with a reason.
    let wide = PointCloud::from_points(vec![[0.0; 3], [1e30, 0.0, 0.0]]);
    let e = voxel_downsample(&wide, 1e-10).expect_err("too many cells");
    assert!(e.to_string().contains("2^62"), "{e}");
}

#[test]
fn voxel_output_is_sorted_by_voxel_index_and_means_attributes() {
    let c = PointCloud {
        points: vec![
            [0.9, 0.0, 0.0],
            [0.0, 0.0, 0.0],
            [0.02, 0.0, 0.0],
            [0.0, 0.9, 0.0],
        ],
        colors: Some(vec![
            [1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0],
            [0.0, 1.0, 1.0],
            [0.5, 0.5, 0.5],
        ]),
        normals: Some(vec![
            [1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0],
            [0.0, 1.0, 0.0],
            [1.0, 0.0, 0.0],
        ]),
    };
    let d = voxel_downsample(&c, 0.1).expect("voxel");
    // Voxels (0,0,0) ← {1, 2}; (0,9,0) ← {3}; (9,0,0) ← {0}: x-major order.
    assert_eq!(
        d.points,
        vec![[0.01, 0.0, 0.0], [0.0, 0.9, 0.0], [0.9, 0.0, 0.0]]
    );
    assert_eq!(d.colors.as_ref().map(|c| c[0]), Some([0.0, 0.5, 1.0]));
    let n0 = d.normals.as_ref().map(|n| n[0]).unwrap_or_default();
    let h = std::f32::consts::FRAC_1_SQRT_2;
    assert!(
        (n0[1] - h).abs() < 1e-6 && (n0[2] - h).abs() < 1e-6,
        "{n0:?}"
    );
}

#[test]
fn outliers_follow_open3d_rule_computed_by_hand() {
    // Open3D's rule by hand on 3 collinear points: means (k=2) are 0.5, 0.5, 1.0 → mean 2/3,
    // sample std 0.2887; threshold with ratio 1: 0.955 → last point dropped.
    let c = PointCloud::from_points(vec![[0.0; 3], [1.0, 0.0, 0.0], [3.0, 0.0, 0.0]]);
    let (kept, idx) = remove_statistical_outliers(
        &c,
        OutlierParams {
            neighbors: 2,
            std_ratio: 1.0,
        },
    )
    .expect("sor");
    assert_eq!(idx, vec![0, 1]);
    assert_eq!(kept.len(), 2);
    // Ratio 2: threshold 1.244 keeps all.
    let (_, idx) = remove_statistical_outliers(
        &c,
        OutlierParams {
            neighbors: 2,
            std_ratio: 2.0,
        },
    )
    .expect("sor");
    assert_eq!(idx, vec![0, 1, 2]);
}

#[test]
fn steps_normalize_and_crop() {
    let pts: Vec<[f32; 3]> = (0..1000).map(|i| [i as f32 * 0.01, 5.0, -3.0]).collect();
    let steps = Steps {
        crop: Some(
            scantag::preprocess::Aabb::try_new([0.0, 0.0, -10.0], [5.0, 10.0, 10.0]).expect("box"),
        ),
        normalize: Some(Centering::BboxCenter),
        ..Default::default()
    };
    let (out, rep) = steps.run(&PointCloud::from_points(pts)).expect("run");
    assert_eq!(rep.cropped, 501);
    let t = rep.transform.expect("transform");
    assert!((t.center[0] - 2.5).abs() < 1e-9 && (t.scale - 0.4).abs() < 1e-6);
    assert!((out.points[0][0] + 1.0).abs() < 1e-6 && (out.points[500][0] - 1.0).abs() < 1e-6);
}

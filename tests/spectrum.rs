//! Spectrum correctness (issue #3) against analytic results: the unit
//! sphere (λ = l(l+1), multiplicity 2l+1, error shrinking under refinement),
//! the unit square (Neumann λ = π²(m²+n²)); and the isometry test: a body in
//! two poses moves its low spectrum far less than a change of shape does.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

use std::collections::HashMap;
use std::path::Path;

use scantag::body::{sample_pose, BodyModel, Pose, DEFAULT_MODEL_PATH};
use scantag::cloud::TriangleMesh;
use scantag::train::spectrum::{lbo_spectrum, MassKind};

/// Icosahedron subdivided `level` times, projected onto the unit sphere.
fn icosphere(level: usize) -> TriangleMesh {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let mut v: Vec<[f64; 3]> = vec![
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ];
    let mut f: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    let unit = |p: [f64; 3]| {
        let n = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        [p[0] / n, p[1] / n, p[2] / n]
    };
    v.iter_mut().for_each(|p| *p = unit(*p));
    for _ in 0..level {
        let mut mid: HashMap<(u32, u32), u32> = HashMap::new();
        let mut nf = Vec::with_capacity(f.len() * 4);
        let mut midpoint = |a: u32, b: u32, v: &mut Vec<[f64; 3]>| {
            *mid.entry((a.min(b), a.max(b))).or_insert_with(|| {
                let (p, q) = (v[a as usize], v[b as usize]);
                v.push(unit([
                    (p[0] + q[0]) / 2.0,
                    (p[1] + q[1]) / 2.0,
                    (p[2] + q[2]) / 2.0,
                ]));
                (v.len() - 1) as u32
            })
        };
        for [a, b, c] in f {
            let (ab, bc, ca) = (
                midpoint(a, b, &mut v),
                midpoint(b, c, &mut v),
                midpoint(c, a, &mut v),
            );
            nf.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        f = nf;
    }
    TriangleMesh {
        vertices: v
            .iter()
            .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
            .collect(),
        faces: f,
    }
}

#[test]
fn unit_sphere_gives_l_l_plus_1_with_multiplicity_and_converges() {
    // l = 1..4: 3 + 5 + 7 + 9 = 24 eigenvalues after λ₀.
    let expected: Vec<f64> = (1..=4u32)
        .flat_map(|l| std::iter::repeat_n((l * (l + 1)) as f64, (2 * l + 1) as usize))
        .collect();
    let mut last = f64::INFINITY;
    for level in [2, 3, 4] {
        let mesh = icosphere(level);
        let s = lbo_spectrum(&mesh, expected.len(), MassKind::Voronoi).unwrap();
        let err = s
            .raw
            .iter()
            .zip(&expected)
            .map(|(a, b)| (a - b).abs() / b)
            .fold(0.0, f64::max);
        println!(
            "icosphere level {level} ({} vertices): max rel error {err:.2e}",
            mesh.vertices.len()
        );
        assert!(
            err < last,
            "error must shrink under refinement: {err} after {last}"
        );
        last = err;
        // The inscribed polyhedron has a little less area than the sphere.
        assert!(
            (s.area / (4.0 * std::f64::consts::PI) - 1.0).abs() < 0.05,
            "area {}",
            s.area
        );
    }
    assert!(last < 0.01, "finest mesh error {last}");
}

#[test]
fn unit_square_gives_the_neumann_spectrum() {
    let n = 40; // 41×41 grid: 1681 vertices, the Lanczos path
    let mut vertices = Vec::new();
    for j in 0..=n {
        for i in 0..=n {
            vertices.push([i as f32 / n as f32, j as f32 / n as f32, 0.0]);
        }
    }
    let id = |i: usize, j: usize| (j * (n + 1) + i) as u32;
    let mut faces = Vec::new();
    for j in 0..n {
        for i in 0..n {
            // Alternate the diagonal so the mesh has no preferred direction.
            if (i + j) % 2 == 0 {
                faces.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                faces.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            } else {
                faces.push([id(i, j), id(i + 1, j), id(i, j + 1)]);
                faces.push([id(i + 1, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
    }
    let mesh = TriangleMesh { vertices, faces };
    let mut expected: Vec<f64> = (0..6u32)
        .flat_map(|a| (0..6u32).map(move |b| std::f64::consts::PI.powi(2) * (a * a + b * b) as f64))
        .filter(|&x| x > 0.0)
        .collect();
    expected.sort_by(f64::total_cmp);
    expected.truncate(12);
    let s = lbo_spectrum(&mesh, expected.len(), MassKind::Voronoi).unwrap();
    for (a, b) in s.raw.iter().zip(&expected) {
        assert!((a - b).abs() / b < 0.01, "{a} vs π²(m²+n²) = {b}");
    }
}

#[test]
fn pose_moves_the_low_spectrum_far_less_than_shape() {
    use rand::SeedableRng;
    let model = BodyModel::load(Path::new(DEFAULT_MODEL_PATH)).unwrap();
    let a = [0.2, 0.8, 0.5, 0.5, 0.5, 0.3];
    let b = [0.9, 0.8, 0.9, 0.9, 0.2, 0.8];
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let (posed, _) = sample_pose(&model, &mut rng, 0.7);
    let spec = |phen: &[f64; 6], pose: &Pose| {
        let out = model.forward(phen, pose);
        lbo_spectrum(&model.mesh(&out.vertices), 20, MassKind::Voronoi)
            .unwrap()
            .area_normalized()
    };
    let rel = |x: &[f64], y: &[f64]| {
        x.iter()
            .zip(y)
            .map(|(p, q)| ((p - q) / q).abs())
            .sum::<f64>()
            / x.len() as f64
    };
    let rest = Pose::identity(model.bone_count());
    let (a0, a1, b0) = (spec(&a, &rest), spec(&a, &posed), spec(&b, &rest));
    let pose_change = rel(&a0, &a1);
    let shape_change = rel(&a0, &b0);
    println!("mean relative change of λ₁..λ₂₀·A: pose {pose_change:.4}, shape {shape_change:.4}");
    assert!(
        pose_change * 3.0 < shape_change,
        "pose {pose_change} vs shape {shape_change}"
    );
}

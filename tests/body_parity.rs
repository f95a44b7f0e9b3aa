//! Anny parity (issue #3): the Rust forward pass reproduces every fixture
//! made with the real anny 0.6.2 (rest and posed vertices, bone poses, rest
//! bone poses, and the Euler → delta construction of the pose sampler) to
//! < 1e-4 (FORWARD.md §9; a correct port reaches ~5e-6).

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

use std::path::Path;

use nalgebra::Matrix4;
use safetensors::SafeTensors;
use scantag::body::{BodyModel, Pose, DEFAULT_MODEL_PATH};

const TOL: f64 = 1e-4;

fn f32s(st: &SafeTensors, name: &str) -> (Vec<usize>, Vec<f64>) {
    let t = st.tensor(name).expect(name);
    let v = t
        .data()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64)
        .collect();
    (t.shape().to_vec(), v)
}

fn max_err(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

fn flat_m4(ms: &[Matrix4<f64>]) -> Vec<f64> {
    // Row-major, as the fixtures store them.
    ms.iter()
        .flat_map(|m| (0..4).flat_map(move |r| (0..4).map(move |c| m[(r, c)])))
        .collect()
}

fn check_file(model: &BodyModel, file: &str) -> Vec<(String, f64)> {
    let bytes = std::fs::read(Path::new("tests/data/anny").join(file)).expect("fixture");
    let st = SafeTensors::deserialize(&bytes).expect("safetensors");
    let (ps, phen) = f32s(&st, "phenotypes");
    let (_, poses) = f32s(&st, "pose_parameters");
    let (_, rest_v) = f32s(&st, "rest_vertices");
    let (_, verts) = f32s(&st, "vertices");
    let (_, bones) = f32s(&st, "bone_poses");
    let rest_bones = st
        .tensor("rest_bone_poses")
        .ok()
        .map(|_| f32s(&st, "rest_bone_poses").1);
    let euler = st
        .tensor("local_euler_xyz_deg")
        .ok()
        .map(|_| f32s(&st, "local_euler_xyz_deg").1);
    let (n, j, v) = (ps[0], model.bone_count(), model.vertex_count());
    let mut errs = vec![
        ("rest_vertices".to_string(), 0.0f64),
        ("vertices".into(), 0.0),
        ("bone_poses".into(), 0.0),
        ("rest_bone_poses".into(), 0.0),
        ("pose_from_euler".into(), 0.0),
    ];
    for b in 0..n {
        let phenotype: [f64; 6] = std::array::from_fn(|i| phen[b * 6 + i]);
        let deltas = (0..j)
            .map(|k| Matrix4::from_row_slice(&poses[(b * j + k) * 16..(b * j + k + 1) * 16]))
            .collect();
        let out = model.forward(&phenotype, &Pose { deltas });
        let flat = |x: &[[f64; 3]]| x.iter().flatten().copied().collect::<Vec<_>>();
        let span = |len: usize| b * len..(b + 1) * len;
        errs[0].1 = errs[0]
            .1
            .max(max_err(&flat(&out.rest.vertices), &rest_v[span(v * 3)]));
        errs[1].1 = errs[1]
            .1
            .max(max_err(&flat(&out.vertices), &verts[span(v * 3)]));
        errs[2].1 = errs[2]
            .1
            .max(max_err(&flat_m4(&out.bone_poses), &bones[span(j * 16)]));
        if let Some(rb) = &rest_bones {
            errs[3].1 = errs[3]
                .1
                .max(max_err(&flat_m4(&out.rest.bone_poses()), &rb[span(j * 16)]));
        }
        if let Some(e) = &euler {
            // Non-root bones: D = U E Uᵀ from the sampler's angles equals the fixture's deltas.
            let mut pose = Pose::identity(j);
            for k in 1..j {
                let a = [
                    e[(b * j + k) * 3],
                    e[(b * j + k) * 3 + 1],
                    e[(b * j + k) * 3 + 2],
                ];
                pose.set_local_euler(model, k, a);
            }
            let ours = flat_m4(&pose.deltas[1..]);
            let theirs = &poses[(b * j + 1) * 16..(b + 1) * j * 16];
            errs[4].1 = errs[4].1.max(max_err(&ours, theirs));
        }
    }
    errs
}

#[test]
fn forward_pass_matches_anny_fixtures() {
    let model = BodyModel::load(Path::new(DEFAULT_MODEL_PATH)).expect("model");
    assert_eq!(
        (
            model.vertex_count(),
            model.bone_count(),
            model.faces().len()
        ),
        (1229, 104, 2454)
    );
    for file in [
        "anny_reference_notoes_collapse10pc.safetensors",
        "anny_reference_articulated_notoes_collapse10pc.safetensors",
    ] {
        let errs = check_file(&model, file);
        println!("{file}: {errs:?}");
        for (name, e) in errs {
            assert!(e < TOL, "{file}: max |Δ {name}| = {e:.3e} ≥ {TOL}");
        }
    }
}

#[test]
fn wrong_model_files_are_clear_errors() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("bad.safetensors");
    std::fs::write(&p, b"not a model").unwrap();
    let e = BodyModel::load(&p).unwrap_err().to_string();
    assert!(e.contains("bad.safetensors"), "{e}");
    // A fixture file is a valid safetensors file but not a model.
    let e = BodyModel::load(Path::new(
        "tests/data/anny/anny_reference_notoes_collapse10pc.safetensors",
    ))
    .unwrap_err()
    .to_string();
    assert!(e.contains("missing") || e.contains("tensor"), "{e}");
}

//! Self-crossing bodies (FORWARD.md §7.4): the collision check flags a hand
//! in the face and crossed legs, not the skin folds of a sitting pose; the
//! crossing-free sampler never returns a crossing body (checked with an
//! all-pairs loop, not the library's sweep), keeps the plain sampler's
//! first draw, and redraws at the rate the draws cross.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

use std::collections::HashSet;
use std::path::Path;

use rand::SeedableRng;
use scantag::body::collision::{bone_hops, face_bones, CollisionCheck, CREASE_HOPS};
use scantag::body::{
    sample_phenotype, sample_pose, sample_pose_without_crossings, BodyModel, Pose, PoseSpec,
    DEFAULT_MODEL_PATH, MAX_POSE_DRAWS,
};
use scantag::cloud::self_intersection::triangles_intersect;

/// A bone label and its bone-local Euler angles, degrees.
type BoneAngles = (&'static str, [f64; 3]);

fn model() -> BodyModel {
    BodyModel::load(Path::new(DEFAULT_MODEL_PATH)).unwrap()
}

/// Counted crossings by brute force over all face pairs (box test first).
fn brute_force_crossings(model: &BodyModel, reference: &[[f64; 3]], posed: &[[f64; 3]]) -> usize {
    let bones = face_bones(model);
    let nb = model.bone_count();
    let hops: Vec<usize> = (0..nb * nb)
        .map(|k| bone_hops(model.parents(), k / nb, k % nb))
        .collect();
    let faces = model.faces();
    let far_apart_crossing = |v: &[[f64; 3]]| -> HashSet<(usize, usize)> {
        let tris: Vec<[[f64; 3]; 3]> = faces.iter().map(|f| f.map(|k| v[k as usize])).collect();
        let boxes: Vec<([f64; 3], [f64; 3])> = tris
            .iter()
            .map(|t| {
                let lo = [0, 1, 2].map(|a| t[0][a].min(t[1][a]).min(t[2][a]));
                let hi = [0, 1, 2].map(|a| t[0][a].max(t[1][a]).max(t[2][a]));
                (lo, hi)
            })
            .collect();
        let mut out = HashSet::new();
        for i in 0..faces.len() {
            for j in i + 1..faces.len() {
                let ((lo, hi), (lo2, hi2)) = (boxes[i], boxes[j]);
                if (0..3).any(|a| lo2[a] > hi[a] || hi2[a] < lo[a])
                    || faces[i].iter().any(|k| faces[j].contains(k))
                    || hops[bones[i] * nb + bones[j]] <= CREASE_HOPS
                {
                    continue;
                }
                if triangles_intersect(tris[i], tris[j]) {
                    out.insert((i, j));
                }
            }
        }
        out
    };
    let at_rest = far_apart_crossing(reference);
    far_apart_crossing(posed).difference(&at_rest).count()
}

fn posed(model: &BodyModel, bones: &[BoneAngles]) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let spec = PoseSpec {
        bones: bones.iter().map(|(b, e)| (b.to_string(), *e)).collect(),
        ..Default::default()
    };
    let rest = model.rest(&[0.5, 0.8, 0.5, 0.5, 0.5, 0.5]);
    let reference = model.pose(rest.clone(), &Pose::identity(model.bone_count()));
    let body = model.pose(rest, &spec.to_pose(model).unwrap());
    (reference.vertices, body.vertices)
}

#[test]
fn skeleton_hops() {
    let m = model();
    let j = |l: &str| m.bone_index(l).unwrap();
    let p = m.parents();
    assert_eq!(bone_hops(p, j("head"), j("head")), 0);
    assert_eq!(bone_hops(p, j("upperleg01.L"), j("pelvis.L")), 1);
    assert_eq!(bone_hops(p, j("pelvis.L"), j("upperleg01.L")), 1);
    // Through pelvis.L, the root and pelvis.R.
    assert_eq!(bone_hops(p, j("upperleg01.L"), j("upperleg01.R")), 4);
    assert_eq!(bone_hops(p, j("lowerleg01.L"), j("lowerleg01.R")), 8);
}

#[test]
fn collisions_are_flagged_and_creases_are_not() {
    let m = model();
    let check = CollisionCheck::new(&m);
    let cases: [(&str, Vec<BoneAngles>, bool); 4] = [
        (
            "left hand in the face",
            vec![
                ("upperarm01.L", [90.0, 0.0, -25.0]),
                ("lowerarm01.L", [100.0, 0.0, 0.0]),
            ],
            true,
        ),
        (
            "knees bent and crossed",
            vec![
                ("upperleg01.L", [-60.0, 0.0, 15.0]),
                ("lowerleg01.L", [110.0, 0.0, 0.0]),
                ("upperleg01.R", [-60.0, 0.0, -15.0]),
                ("lowerleg01.R", [110.0, 0.0, 0.0]),
            ],
            true,
        ),
        (
            "sitting: hips and knees at 90°, only crease folds",
            vec![
                ("upperleg01.L", [-90.0, 0.0, 0.0]),
                ("upperleg01.R", [-90.0, 0.0, 0.0]),
                ("lowerleg01.L", [90.0, 0.0, 0.0]),
                ("lowerleg01.R", [90.0, 0.0, 0.0]),
            ],
            false,
        ),
        (
            "arms lowered",
            vec![
                ("upperarm01.L", [0.0, 0.0, -25.0]),
                ("upperarm01.R", [0.0, 0.0, -25.0]),
            ],
            false,
        ),
    ];
    for (name, bones, collides) in cases {
        let (reference, body) = posed(&m, &bones);
        let counted = check.pose_crossings(&reference, &body).len();
        assert_eq!(
            counted,
            brute_force_crossings(&m, &reference, &body),
            "{name}"
        );
        assert_eq!(counted > 0, collides, "{name}: {counted} crossings");
    }
    // The sitting pose does cross itself, in the creases the rule leaves out.
    let (reference, sit) = posed(
        &m,
        &[
            ("upperleg01.L", [-90.0, 0.0, 0.0]),
            ("upperleg01.R", [-90.0, 0.0, 0.0]),
        ],
    );
    let raw = |v: &[[f64; 3]]| scantag::cloud::self_intersecting_triangles(v, m.faces()).len();
    assert!(
        raw(&sit) > raw(&reference),
        "{} vs {}",
        raw(&sit),
        raw(&reference)
    );
}

#[test]
fn the_crossing_free_sampler_never_returns_a_crossing_body() {
    let m = model();
    let check = CollisionCheck::new(&m);
    let (n, mut redrawn) = (60, 0);
    for seed in 0..n {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let phenotype = sample_phenotype(&mut rng, 16.0);
        let mut plain_rng = rng.clone();
        let rest = m.rest(&phenotype);
        let d = sample_pose_without_crossings(&m, &check, &rest, &mut rng, 1.0);
        assert!((1..=MAX_POSE_DRAWS + 1).contains(&d.draws));
        if d.draws == 1 {
            assert_eq!(
                d.angles,
                sample_pose(&m, &mut plain_rng, 1.0).1,
                "seed {seed}"
            );
        } else {
            redrawn += 1;
        }
        // Rebuild the body from the recorded angles, as a dataset reader does.
        let spec = PoseSpec::from_angles(&m, &d.angles);
        let body = m.pose(rest.clone(), &spec.to_pose(&m).unwrap());
        let reference = m.pose(rest, &Pose::identity(m.bone_count()));
        assert_eq!(body.vertices, d.body.vertices, "seed {seed}");
        assert_eq!(
            brute_force_crossings(&m, &reference.vertices, &body.vertices),
            0,
            "seed {seed}"
        );
    }
    // 17 % of amplitude-1 draws cross (collision.rs): expect ~10 of 60;
    // fewer than 3 or more than 25 means the check is off or too eager.
    assert!((3..=25).contains(&redrawn), "{redrawn} of {n} redrawn");
}

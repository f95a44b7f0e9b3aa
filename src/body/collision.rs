//! Self-intersection of a posed body (FORWARD.md §7.4: independent joint
//! angles can push a hand into the chest or one thigh through the other).
//!
//! A crossing counts when two triangles that share no vertex meet (see
//! [`crate::cloud::self_intersection`]) and
//! - the reference (identity) pose of the same body does not already have it (the
//!   coarse hands cross themselves at rest), and
//! - the bones that carry the two triangles are more than [`CREASE_HOPS`]
//!   apart in the skeleton: skin folding into itself inside a bent hip,
//!   shoulder, elbow or knee is what linear blend skinning always does
//!   there, not a limb passing through another part.

use std::collections::HashSet;

use super::BodyModel;
use crate::cloud::self_intersecting_triangles;

/// Crossings between triangles whose bones are this many skeleton hops
/// apart or fewer are joint creases, not collisions. Measured on 400 draws
/// of the §7.4 sampler at amplitude 1: the hip crease (thigh against the
/// lower spine in flexion, 3–5 hops) and the armpit (upper arm against the
/// chest, 3–5 hops) cross in half of all draws, as LBS does; the crossings
/// that are collisions (a hand or forearm in the head, 9–15 hops; a shin
/// through the other, 8–9) are further apart. Five keeps the first and
/// counts the second: 17 % of draws at amplitude 1, 4.5 % at 0.8, 0.5 % at 0.5.
pub const CREASE_HOPS: usize = 5;

/// Per triangle, the bone with the largest skinning weight summed over the
/// triangle's three vertices.
pub fn face_bones(model: &BodyModel) -> Vec<usize> {
    let mut weight = vec![0.0f64; model.bone_count()];
    model
        .faces
        .iter()
        .map(|f| {
            weight.iter_mut().for_each(|w| *w = 0.0);
            for &v in f {
                let v = v as usize;
                for (b, w) in model.vertex_bones[v].iter().zip(&model.vertex_weights[v]) {
                    if let Some(slot) = weight.get_mut(*b as usize) {
                        *slot += w;
                    }
                }
            }
            (0..weight.len())
                .max_by(|&a, &b| weight[a].total_cmp(&weight[b]))
                .unwrap_or(0)
        })
        .collect()
}

/// Edges between bones `a` and `b` in the skeleton tree.
pub fn bone_hops(parents: &[Option<usize>], a: usize, b: usize) -> usize {
    let chain = |mut j: usize| {
        let mut c = vec![j];
        while let Some(p) = parents.get(j).copied().flatten() {
            c.push(p);
            j = p;
        }
        c
    };
    let (ca, cb) = (chain(a), chain(b));
    // Walk both chains from the root end to the last common ancestor.
    let common = ca
        .iter()
        .rev()
        .zip(cb.iter().rev())
        .take_while(|(x, y)| x == y)
        .count();
    (ca.len() - common) + (cb.len() - common)
}

/// What is needed to judge many poses of one model: bones per triangle.
#[derive(Debug, Clone)]
pub struct CollisionCheck {
    face_bone: Vec<usize>,
    parents: Vec<Option<usize>>,
    faces: Vec<[u32; 3]>,
}

impl CollisionCheck {
    /// Precomputes the triangles' bones.
    pub fn new(model: &BodyModel) -> CollisionCheck {
        CollisionCheck {
            face_bone: face_bones(model),
            parents: model.parents.clone(),
            faces: model.faces.clone(),
        }
    }

    /// The crossings of `posed` that count (module comment), as sorted
    /// triangle pairs; `reference` is the same body in the reference
    /// (identity) pose.
    pub fn pose_crossings(&self, reference: &[[f64; 3]], posed: &[[f64; 3]]) -> Vec<(u32, u32)> {
        self.crossings_beyond(&self.reference_crossings(reference), posed)
    }

    /// The far-apart crossings a body has in its reference pose; give them
    /// to [`CollisionCheck::crossings_beyond`] to judge many poses of it.
    pub fn reference_crossings(&self, reference: &[[f64; 3]]) -> HashSet<(u32, u32)> {
        self.part_crossings(reference).into_iter().collect()
    }

    /// [`CollisionCheck::pose_crossings`] with the reference pose's
    /// crossings already found.
    pub fn crossings_beyond(
        &self,
        at_rest: &HashSet<(u32, u32)>,
        posed: &[[f64; 3]],
    ) -> Vec<(u32, u32)> {
        self.part_crossings(posed)
            .into_iter()
            .filter(|p| !at_rest.contains(p))
            .collect()
    }

    /// Crossings between triangles more than [`CREASE_HOPS`] bones apart.
    fn part_crossings(&self, vertices: &[[f64; 3]]) -> Vec<(u32, u32)> {
        self_intersecting_triangles(vertices, &self.faces)
            .into_iter()
            .filter(|&(i, j)| {
                let (a, b) = (self.face_bone[i as usize], self.face_bone[j as usize]);
                bone_hops(&self.parents, a, b) > CREASE_HOPS
            })
            .collect()
    }
}

//! Triangle-mesh self-intersection: which pairs of triangles that share no
//! vertex cross each other. The same question as Open3D's
//! `TriangleMesh.get_self_intersecting_triangles()` (checked against it in
//! `tests/open3d/parity.py`), answered with a sweep-and-prune broad phase
//! instead of Open3D's all-pairs loop.
//!
//! Written here rather than taken from a crate: parry3d answers
//! triangle-triangle overlap through GJK with a tolerance and has no
//! self-intersection query, and the exact predicate is short. The narrow
//! phase uses orientation tests (signed volumes): two non-coplanar triangles
//! meet exactly when an edge of one crosses the other, because the ends of
//! their common segment lie on edges. Coplanar pairs are tested in the plane.

/// A vertex position.
type P = [f64; 3];

fn sub(a: P, b: P) -> P {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: P, b: P) -> P {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn dot(a: P, b: P) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Six times the signed volume of the tetrahedron (a, b, c, d): positive
/// when d is on the side of plane abc that its normal (b−a)×(c−a) points to.
fn orient3d(a: P, b: P, c: P, d: P) -> f64 {
    dot(cross(sub(b, a), sub(c, a)), sub(d, a))
}

/// Whether segment pq meets triangle abc (non-degenerate, normal `n`).
/// Touching counts as meeting.
fn segment_meets_triangle(p: P, q: P, a: P, b: P, c: P, n: P) -> bool {
    let sp = orient3d(a, b, c, p);
    let sq = orient3d(a, b, c, q);
    if (sp > 0.0 && sq > 0.0) || (sp < 0.0 && sq < 0.0) {
        return false;
    }
    if sp == 0.0 && sq == 0.0 {
        // The segment lies in the triangle's plane: the 3-D test below
        // would see five coplanar points and say yes.
        let (i, j) = projection_axes(n);
        let t2 = [a, b, c].map(|v| [v[i], v[j]]);
        let (p2, q2) = ([p[i], p[j]], [q[i], q[j]]);
        return (0..3).any(|e| segments_cross_2d(p2, q2, t2[e], t2[(e + 1) % 3]))
            || inside_2d(p2, t2);
    }
    // The line pq passes through the triangle when it sees the three edges
    // turn the same way.
    let u = orient3d(p, q, a, b);
    let v = orient3d(p, q, b, c);
    let w = orient3d(p, q, c, a);
    (u >= 0.0 && v >= 0.0 && w >= 0.0) || (u <= 0.0 && v <= 0.0 && w <= 0.0)
}

/// The two axes of the coordinate plane most facing normal `n`.
fn projection_axes(n: P) -> (usize, usize) {
    let n = n.map(f64::abs);
    if n[0] >= n[1] && n[0] >= n[2] {
        (1, 2)
    } else if n[1] >= n[2] {
        (0, 2)
    } else {
        (0, 1)
    }
}

/// 2-D orientation of (a, b, c) in the plane of the two kept axes.
fn orient2d(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

fn segments_cross_2d(p: [f64; 2], q: [f64; 2], a: [f64; 2], b: [f64; 2]) -> bool {
    let d1 = orient2d(a, b, p);
    let d2 = orient2d(a, b, q);
    if d1 == 0.0 && d2 == 0.0 {
        return collinear_overlap(p, q, a, b);
    }
    let d3 = orient2d(p, q, a);
    let d4 = orient2d(p, q, b);
    d1 * d2 <= 0.0 && d3 * d4 <= 0.0
}

/// For four collinear points: whether segments pq and ab overlap.
fn collinear_overlap(p: [f64; 2], q: [f64; 2], a: [f64; 2], b: [f64; 2]) -> bool {
    let axis = if (q[0] - p[0]).abs() >= (q[1] - p[1]).abs() {
        0
    } else {
        1
    };
    let (lo1, hi1) = (p[axis].min(q[axis]), p[axis].max(q[axis]));
    let (lo2, hi2) = (a[axis].min(b[axis]), a[axis].max(b[axis]));
    lo1 <= hi2 && lo2 <= hi1
}

fn inside_2d(p: [f64; 2], t: [[f64; 2]; 3]) -> bool {
    let u = orient2d(t[0], t[1], p);
    let v = orient2d(t[1], t[2], p);
    let w = orient2d(t[2], t[0], p);
    (u >= 0.0 && v >= 0.0 && w >= 0.0) || (u <= 0.0 && v <= 0.0 && w <= 0.0)
}

/// Coplanar triangles: project on the plane most facing the normal and
/// test edge crossings and containment.
fn coplanar_overlap(t: [P; 3], s: [P; 3], normal: P) -> bool {
    let (i, j) = projection_axes(normal);
    let t2 = t.map(|p| [p[i], p[j]]);
    let s2 = s.map(|p| [p[i], p[j]]);
    for e in 0..3 {
        for f in 0..3 {
            if segments_cross_2d(t2[e], t2[(e + 1) % 3], s2[f], s2[(f + 1) % 3]) {
                return true;
            }
        }
    }
    inside_2d(t2[0], s2) || inside_2d(s2[0], t2)
}

/// Whether triangles `t` and `s` intersect (touching counts). Degenerate
/// (zero-area) triangles never intersect anything.
pub fn triangles_intersect(t: [P; 3], s: [P; 3]) -> bool {
    let nt = cross(sub(t[1], t[0]), sub(t[2], t[0]));
    let ns = cross(sub(s[1], s[0]), sub(s[2], s[0]));
    if dot(nt, nt) == 0.0 || dot(ns, ns) == 0.0 {
        return false;
    }
    // Quick reject: all of s strictly on one side of t's plane, or the reverse.
    let ds = s.map(|p| dot(nt, sub(p, t[0])));
    if ds.iter().all(|&d| d > 0.0) || ds.iter().all(|&d| d < 0.0) {
        return false;
    }
    let dt = t.map(|p| dot(ns, sub(p, s[0])));
    if dt.iter().all(|&d| d > 0.0) || dt.iter().all(|&d| d < 0.0) {
        return false;
    }
    if ds.iter().all(|&d| d == 0.0) {
        return coplanar_overlap(t, s, nt);
    }
    (0..3).any(|e| segment_meets_triangle(t[e], t[(e + 1) % 3], s[0], s[1], s[2], ns))
        || (0..3).any(|e| segment_meets_triangle(s[e], s[(e + 1) % 3], t[0], t[1], t[2], nt))
}

fn shares_vertex(a: [u32; 3], b: [u32; 3]) -> bool {
    a.iter().any(|v| b.contains(v))
}

/// Pairs `(i, j)`, `i < j`, of faces that share no vertex and intersect,
/// sorted. Faces with an out-of-range index or a non-finite vertex are
/// ignored (validate the mesh first to reject them).
pub fn self_intersecting_triangles(vertices: &[P], faces: &[[u32; 3]]) -> Vec<(u32, u32)> {
    let tri = |f: [u32; 3]| -> Option<[P; 3]> {
        let t = f.map(|v| vertices.get(v as usize).copied());
        match t {
            [Some(a), Some(b), Some(c)] if a.iter().chain(&b).chain(&c).all(|x| x.is_finite()) => {
                Some([a, b, c])
            }
            _ => None,
        }
    };
    // Sweep and prune on x: boxes sorted by their low x; each box meets only
    // the boxes that start before it ends.
    let mut boxes: Vec<(u32, [P; 3], P, P)> = Vec::with_capacity(faces.len());
    for (i, &f) in faces.iter().enumerate() {
        if let Some(t) = tri(f) {
            let lo = [0, 1, 2].map(|k| t[0][k].min(t[1][k]).min(t[2][k]));
            let hi = [0, 1, 2].map(|k| t[0][k].max(t[1][k]).max(t[2][k]));
            boxes.push((i as u32, t, lo, hi));
        }
    }
    boxes.sort_by(|a, b| a.2[0].total_cmp(&b.2[0]));
    let mut pairs = Vec::new();
    for (n, (i, t, lo, hi)) in boxes.iter().enumerate() {
        for (j, s, lo2, hi2) in &boxes[n + 1..] {
            if lo2[0] > hi[0] {
                break;
            }
            if lo2[1] > hi[1] || hi2[1] < lo[1] || lo2[2] > hi[2] || hi2[2] < lo[2] {
                continue;
            }
            if shares_vertex(faces[*i as usize], faces[*j as usize]) {
                continue;
            }
            if triangles_intersect(*t, *s) {
                pairs.push(((*i).min(*j), (*i).max(*j)));
            }
        }
    }
    pairs.sort_unstable();
    pairs
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Möller (1997)'s interval method, a second and independent narrow
    /// phase: each triangle cuts the other's plane in an interval of the
    /// planes' common line; they meet iff the intervals overlap. Only for
    /// pairs in general position (no vertex on the other's plane).
    fn intersect_by_intervals(t: [P; 3], s: [P; 3]) -> Option<bool> {
        let nt = cross(sub(t[1], t[0]), sub(t[2], t[0]));
        let ns = cross(sub(s[1], s[0]), sub(s[2], s[0]));
        let ds = s.map(|p| dot(nt, sub(p, t[0])));
        let dt = t.map(|p| dot(ns, sub(p, s[0])));
        let eps = 1e-9;
        if ds.iter().chain(&dt).any(|d| d.abs() < eps) {
            return None;
        }
        if ds.iter().all(|&d| d > 0.0) || ds.iter().all(|&d| d < 0.0) {
            return Some(false);
        }
        if dt.iter().all(|&d| d > 0.0) || dt.iter().all(|&d| d < 0.0) {
            return Some(false);
        }
        let dir = cross(nt, ns);
        let interval = |tri: [P; 3], d: [f64; 3]| -> (f64, f64) {
            // The lone vertex on its side of the other plane.
            let lone = (0..3)
                .find(|&k| {
                    (d[k] > 0.0) != (d[(k + 1) % 3] > 0.0) && (d[k] > 0.0) != (d[(k + 2) % 3] > 0.0)
                })
                .unwrap_or(0);
            let proj = tri.map(|p| dot(dir, p));
            let cut = |o: usize| proj[lone] + (proj[o] - proj[lone]) * d[lone] / (d[lone] - d[o]);
            let a = cut((lone + 1) % 3);
            let b = cut((lone + 2) % 3);
            (a.min(b), a.max(b))
        };
        let (a0, a1) = interval(t, dt);
        let (b0, b1) = interval(s, ds);
        Some(a0 <= b1 && b0 <= a1)
    }

    fn all_pairs(vertices: &[P], faces: &[[u32; 3]]) -> Vec<(u32, u32)> {
        let mut out = Vec::new();
        for i in 0..faces.len() {
            for j in i + 1..faces.len() {
                if shares_vertex(faces[i], faces[j]) {
                    continue;
                }
                let t = faces[i].map(|v| vertices[v as usize]);
                let s = faces[j].map(|v| vertices[v as usize]);
                if triangles_intersect(t, s) {
                    out.push((i as u32, j as u32));
                }
            }
        }
        out
    }

    #[test]
    fn crossing_and_separated_triangles() {
        let t = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        // Pierces t through its interior.
        let s = [[0.2, 0.2, -1.0], [0.3, 0.2, 1.0], [0.2, 0.3, 1.0]];
        assert!(triangles_intersect(t, s));
        assert!(triangles_intersect(s, t));
        // The same, moved off t's edge.
        let far = s.map(|p| [p[0] + 1.0, p[1], p[2]]);
        assert!(!triangles_intersect(t, far));
        // Crossing the plane beside the triangle, not through it.
        let beside = s.map(|p| [p[0] + 0.45, p[1] + 0.45, p[2]]);
        assert!(!triangles_intersect(t, beside));
        // Coplanar: overlapping, containing, disjoint.
        let over = [[0.5, 0.5, 0.0], [-0.5, 0.5, 0.0], [0.5, -0.5, 0.0]];
        assert!(triangles_intersect(t, over));
        let inner = [[0.1, 0.1, 0.0], [0.2, 0.1, 0.0], [0.1, 0.2, 0.0]];
        assert!(triangles_intersect(t, inner) && triangles_intersect(inner, t));
        let apart = inner.map(|p| [p[0] + 2.0, p[1], p[2]]);
        assert!(!triangles_intersect(t, apart));
        // One edge of s lies in t's plane, away from t; then across t.
        let edge_far = [[2.0, 0.0, 0.0], [2.0, 1.0, 0.0], [2.5, 0.5, 1.0]];
        assert!(!triangles_intersect(t, edge_far) && !triangles_intersect(edge_far, t));
        let edge_across = [[0.2, -0.5, 0.0], [0.2, 1.5, 0.0], [0.5, 0.5, 1.0]];
        assert!(triangles_intersect(t, edge_across) && triangles_intersect(edge_across, t));
        // Degenerate.
        let flat = [[0.2, 0.2, -1.0], [0.2, 0.2, 1.0], [0.2, 0.2, 0.0]];
        assert!(!triangles_intersect(t, flat));
    }

    #[test]
    fn closed_box_has_none_and_a_pierced_one_names_the_pair() {
        // A unit cube (12 triangles) is not self-intersecting; add a
        // triangle poking through one face and exactly the pierced faces pair up.
        let mut v: Vec<P> = (0..8)
            .map(|i| [(i & 1) as f64, ((i >> 1) & 1) as f64, ((i >> 2) & 1) as f64])
            .collect();
        let mut f: Vec<[u32; 3]> = vec![
            [0, 2, 1],
            [1, 2, 3],
            [4, 5, 6],
            [5, 7, 6],
            [0, 1, 4],
            [1, 5, 4],
            [2, 6, 3],
            [3, 6, 7],
            [0, 4, 2],
            [2, 4, 6],
            [1, 3, 5],
            [3, 7, 5],
        ];
        assert!(self_intersecting_triangles(&v, &f).is_empty());
        v.extend([[0.3, 0.4, 0.5], [0.3, 0.6, 0.5], [1.5, 0.5, 0.5]]);
        f.push([8, 9, 10]);
        let pairs = self_intersecting_triangles(&v, &f);
        assert!(!pairs.is_empty());
        // Every pair involves the new face and a face of the x = 1 side.
        for &(i, j) in &pairs {
            assert_eq!(j, 12, "{pairs:?}");
            assert!(
                f[i as usize].iter().all(|&k| v[k as usize][0] == 1.0),
                "{pairs:?}"
            );
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        /// The edge-crossing predicate agrees with the interval method on
        /// triangles in general position.
        #[test]
        fn predicate_matches_intervals(c in prop::collection::vec(-1.0f64..1.0, 18)) {
            let t = [[c[0], c[1], c[2]], [c[3], c[4], c[5]], [c[6], c[7], c[8]]];
            let s = [[c[9], c[10], c[11]], [c[12], c[13], c[14]], [c[15], c[16], c[17]]];
            if let Some(expected) = intersect_by_intervals(t, s) {
                prop_assert_eq!(triangles_intersect(t, s), expected);
            }
        }

        /// Sweep and prune finds exactly what the all-pairs loop finds.
        #[test]
        fn broad_phase_is_exact(
            pts in prop::collection::vec(prop::array::uniform3(-1.0f64..1.0), 6..40),
            picks in prop::collection::vec(prop::array::uniform3(0usize..1000), 1..60),
        ) {
            let n = pts.len() as u32;
            let faces: Vec<[u32; 3]> = picks
                .iter()
                .map(|p| p.map(|k| k as u32 % n))
                .filter(|f| f[0] != f[1] && f[1] != f[2] && f[0] != f[2])
                .collect();
            prop_assert_eq!(self_intersecting_triangles(&pts, &faces), all_pairs(&pts, &faces));
        }
    }
}

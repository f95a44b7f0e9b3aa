//! Area-weighted uniform random sampling of a triangle mesh's surface.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{triangle_area, PointCloud, TriangleMesh};
use crate::{Error, Result};

/// Draws `n` points uniformly over the surface of `mesh` (each triangle
/// chosen with probability proportional to its area, then a uniform point
/// inside it by the square-root barycentric rule), with the triangle's unit
/// normal attached. Deterministic for a given `seed`.
///
/// # Errors
/// [`Error::Unprocessable`] when the mesh has no faces or zero area.
pub fn sample_surface(mesh: &TriangleMesh, n: usize, seed: u64) -> Result<PointCloud> {
    let mut cumulative = Vec::with_capacity(mesh.faces.len());
    let mut total = 0.0f64;
    for f in &mesh.faces {
        total += triangle_area(mesh, f);
        cumulative.push(total);
    }
    if !(total.is_finite() && total > 0.0) {
        return Err(Error::Unprocessable {
            operation: "sample_surface",
            message: format!(
                "mesh has {} faces and total area {total}; nothing to sample",
                mesh.faces.len()
            ),
        });
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut points = Vec::with_capacity(n);
    let mut normals = Vec::with_capacity(n);
    for _ in 0..n {
        let target = rng.random::<f64>() * total;
        let fi = cumulative
            .partition_point(|&c| c <= target)
            .min(mesh.faces.len() - 1);
        let f = mesh.faces[fi];
        let v = |i: u32| {
            let p = mesh.vertices[i as usize];
            [p[0] as f64, p[1] as f64, p[2] as f64]
        };
        let (a, b, c) = (v(f[0]), v(f[1]), v(f[2]));
        let r1 = rng.random::<f64>().sqrt();
        let r2 = rng.random::<f64>();
        let (wa, wb, wc) = (1.0 - r1, r1 * (1.0 - r2), r1 * r2);
        let mut p = [0f32; 3];
        for k in 0..3 {
            p[k] = (wa * a[k] + wb * b[k] + wc * c[k]) as f32;
        }
        points.push(p);
        let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let w = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        let nrm = [
            u[1] * w[2] - u[2] * w[1],
            u[2] * w[0] - u[0] * w[2],
            u[0] * w[1] - u[1] * w[0],
        ];
        let len = (nrm[0] * nrm[0] + nrm[1] * nrm[1] + nrm[2] * nrm[2])
            .sqrt()
            .max(1e-300);
        normals.push([
            (nrm[0] / len) as f32,
            (nrm[1] / len) as f32,
            (nrm[2] / len) as f32,
        ]);
    }
    Ok(PointCloud {
        points,
        colors: None,
        normals: Some(normals),
    })
}

//! Laplace–Beltrami spectra of triangle meshes: the cotangent Laplacian
//! (Meyer et al. 2003, as the paper uses), a lumped mass matrix (mixed
//! Voronoi — libigl's default — or barycentric), and the smallest
//! eigenvalues of `L x = λ M x` by shift-invert Lanczos on a sparse LDLᵀ
//! factorisation (sprs-ldl, reverse Cuthill–McKee ordering).
//!
//! Conventions, and why:
//! - `L` is positive semi-definite (libigl's `cotmatrix` negated), so λ ≥ 0.
//! - `M` is diagonal (lumped): the generalised problem becomes the
//!   symmetric standard problem `M^{-1/2} L M^{-1/2} y = λ y`, and
//!   Lanczos runs in the Euclidean inner product.
//! - [`lbo_spectrum`] drops λ₀ (≈ 0, the constant function: no shape
//!   information) and returns λ₁..λ_N.
//! - Scale: raw eigenvalues scale as 1 / area. Training targets use
//!   `λ_i · A` (A = surface area): dimensionless, unchanged by isometric
//!   deformation (pose) and by the unit-sphere normalisation of the input
//!   clouds, so z_I is asked for exactly what the network can see. By
//!   Weyl's law `λ_i · A ≈ 4π i`. Raw values are kept beside them.

use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use sprs::{CsMat, TriMat};

use crate::cloud::TriangleMesh;
use crate::{Error, Result};

/// Lumped mass matrix variants.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MassKind {
    /// Mixed Voronoi areas (Meyer et al.; libigl `MASSMATRIX_TYPE_VORONOI`).
    #[default]
    Voronoi,
    /// A third of each incident triangle's area.
    Barycentric,
}

/// Below this size a dense symmetric eigensolver is used.
const DENSE_MAX: usize = 300;

fn positions(mesh: &TriangleMesh) -> Vec<[f64; 3]> {
    mesh.vertices
        .iter()
        .map(|v| [v[0] as f64, v[1] as f64, v[2] as f64])
        .collect()
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross_norm(a: [f64; 3], b: [f64; 3]) -> f64 {
    let c = [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ];
    dot(c, c).sqrt()
}

/// Per face: squared edge lengths opposite each corner and twice the area.
fn face_geometry(p: &[[f64; 3]], f: &[u32; 3]) -> ([f64; 3], f64) {
    let (a, b, c) = (p[f[0] as usize], p[f[1] as usize], p[f[2] as usize]);
    let l2 = [
        dot(sub(b, c), sub(b, c)),
        dot(sub(c, a), sub(c, a)),
        dot(sub(a, b), sub(a, b)),
    ];
    (l2, cross_norm(sub(b, a), sub(c, a)))
}

fn check_faces(mesh: &TriangleMesh, p: &[[f64; 3]]) -> Result<()> {
    if mesh.faces.is_empty() {
        return Err(Error::Unprocessable {
            operation: "lbo_spectrum",
            message: "mesh has no faces".into(),
        });
    }
    for (i, f) in mesh.faces.iter().enumerate() {
        if f.iter().any(|&v| v as usize >= p.len()) {
            return Err(Error::Unprocessable {
                operation: "lbo_spectrum",
                message: format!("face {i} indexes past the {} vertices", p.len()),
            });
        }
        let (_, dbl) = face_geometry(p, f);
        if !(dbl.is_finite() && dbl > 0.0) {
            return Err(Error::Unprocessable {
                operation: "lbo_spectrum",
                message: format!("face {i} {f:?} is degenerate (zero or non-finite area)"),
            });
        }
    }
    Ok(())
}

/// The cotangent Laplacian, positive semi-definite: `L_ij = −½(cot α + cot β)`
/// for an edge ij, `L_ii = −Σ_j L_ij` (libigl's `-cotmatrix`).
///
/// # Errors
/// [`Error::Unprocessable`] for a mesh without faces or with a degenerate face.
pub fn cotangent_laplacian(mesh: &TriangleMesh) -> Result<CsMat<f64>> {
    let p = positions(mesh);
    check_faces(mesh, &p)?;
    let n = p.len();
    let mut tri = TriMat::with_capacity((n, n), mesh.faces.len() * 12);
    for f in &mesh.faces {
        let (l2, dbl) = face_geometry(&p, f);
        // Half the cotangent of the corner k: (l_i² + l_j² − l_k²) / (4·2A) ... as libigl.
        for k in 0..3 {
            let (i, j) = ((k + 1) % 3, (k + 2) % 3);
            let half_cot = (l2[i] + l2[j] - l2[k]) / dbl / 4.0;
            let (vi, vj) = (f[i] as usize, f[j] as usize);
            tri.add_triplet(vi, vj, -half_cot);
            tri.add_triplet(vj, vi, -half_cot);
            tri.add_triplet(vi, vi, half_cot);
            tri.add_triplet(vj, vj, half_cot);
        }
    }
    Ok(tri.to_csr())
}

/// The diagonal of the lumped mass matrix.
///
/// # Errors
/// As [`cotangent_laplacian`]; also a vertex with zero mass (unused vertex).
pub fn mass_diagonal(mesh: &TriangleMesh, kind: MassKind) -> Result<Vec<f64>> {
    let p = positions(mesh);
    check_faces(mesh, &p)?;
    let mut m = vec![0.0; p.len()];
    for f in &mesh.faces {
        let (l2, dbl) = face_geometry(&p, f);
        let q = match kind {
            MassKind::Barycentric => [dbl / 6.0; 3],
            MassKind::Voronoi => {
                let l = [l2[0].sqrt(), l2[1].sqrt(), l2[2].sqrt()];
                let cos = [
                    (l2[2] + l2[1] - l2[0]) / (l[1] * l[2] * 2.0),
                    (l2[0] + l2[2] - l2[1]) / (l[2] * l[0] * 2.0),
                    (l2[1] + l2[0] - l2[2]) / (l[0] * l[1] * 2.0),
                ];
                if let Some(obtuse) = (0..3).find(|&k| cos[k] < 0.0) {
                    let mut q = [0.125 * dbl; 3];
                    q[obtuse] = 0.25 * dbl;
                    q
                } else {
                    // Barycentric coordinates of the circumcentre, then quads.
                    let b = [cos[0] * l[0], cos[1] * l[1], cos[2] * l[2]];
                    let s = b[0] + b[1] + b[2];
                    let part = [
                        b[0] / s * dbl * 0.5,
                        b[1] / s * dbl * 0.5,
                        b[2] / s * dbl * 0.5,
                    ];
                    [
                        (part[1] + part[2]) * 0.5,
                        (part[2] + part[0]) * 0.5,
                        (part[0] + part[1]) * 0.5,
                    ]
                }
            }
        };
        for k in 0..3 {
            m[f[k] as usize] += q[k];
        }
    }
    if let Some(i) = m.iter().position(|&x| x <= 0.0) {
        return Err(Error::Unprocessable {
            operation: "mass_diagonal",
            message: format!("vertex {i} belongs to no face (zero mass); remove unused vertices"),
        });
    }
    Ok(m)
}

/// The `k` smallest eigenvalues of `L x = λ M x` (ascending, λ₀ included),
/// for symmetric PSD `L` and positive diagonal `M`. Dense below
/// 300 vertices; shift-invert Lanczos with full
/// reorthogonalisation above, converged to a relative residual of 1e-10.
///
/// # Errors
/// [`Error::InvalidParameter`] when `k` exceeds the size; [`Error::Unprocessable`]
/// when the factorisation fails or Lanczos does not converge.
pub fn smallest_eigenvalues(l: &CsMat<f64>, mass: &[f64], k: usize) -> Result<Vec<f64>> {
    let n = mass.len();
    if k == 0 || k > n {
        return Err(Error::invalid(
            "eigenvalues",
            format!("asked for {k} of {n}"),
        ));
    }
    let inv_sqrt_m: Vec<f64> = mass.iter().map(|m| 1.0 / m.sqrt()).collect();
    if n <= DENSE_MAX {
        let mut a = DMatrix::<f64>::zeros(n, n);
        for (v, (i, j)) in l.iter() {
            a[(i, j)] += v * inv_sqrt_m[i] * inv_sqrt_m[j];
        }
        let mut ev: Vec<f64> = a.symmetric_eigen().eigenvalues.iter().copied().collect();
        ev.sort_by(f64::total_cmp);
        ev.truncate(k);
        return Ok(ev);
    }
    // Shift below the spectrum so K = L − σM is positive definite; σ sits
    // near the bottom (Weyl: λ₁ ≈ 4π/A), where shift-invert converges fastest.
    let area: f64 = mass.iter().sum();
    let sigma = -0.1 * 4.0 * std::f64::consts::PI / area;
    let mut shifted = l.clone();
    for (i, &m) in mass.iter().enumerate() {
        if let Some(d) = shifted.get_mut(i, i) {
            *d -= sigma * m;
        } else {
            return Err(Error::Unprocessable {
                operation: "smallest_eigenvalues",
                message: format!("row {i} of L has no diagonal entry (isolated vertex)"),
            });
        }
    }
    let ldl = sprs_ldl::Ldl::new()
        .check_symmetry(sprs::SymmetryCheck::DontCheckSymmetry)
        .numeric(shifted.view())
        .map_err(|e| Error::Unprocessable {
            operation: "smallest_eigenvalues",
            message: format!("LDLᵀ factorisation of L − σM failed: {e}"),
        })?;
    // Operator: y ↦ M^{1/2} K^{-1} M^{1/2} y, whose largest eigenvalues are
    // θ = 1 / (λ − σ).
    let sqrt_m: Vec<f64> = mass.iter().map(|m| m.sqrt()).collect();
    let apply = |y: &[f64]| -> Vec<f64> {
        let rhs: Vec<f64> = y.iter().zip(&sqrt_m).map(|(a, b)| a * b).collect();
        let x = ldl.solve(&rhs);
        x.iter().zip(&sqrt_m).map(|(a, b)| a * b).collect()
    };
    let (theta, m) = lanczos_largest(&apply, n, k).ok_or_else(|| Error::Unprocessable {
        operation: "smallest_eigenvalues",
        message: format!("Lanczos did not converge for {k} eigenvalues within {n} steps"),
    })?;
    tracing::debug!(n, k, steps = m, "lanczos converged");
    let mut ev: Vec<f64> = theta.iter().map(|t| sigma + 1.0 / t).collect();
    ev.sort_by(f64::total_cmp);
    Ok(ev)
}

/// Relative Ritz residual below which a Ritz value counts as converged.
/// |θ − θ*| ≤ residual, so λ = σ + 1/θ is then right to ~1e-9 relative.
const RESIDUAL_TOL: f64 = 1e-9;

/// Lanczos with full reorthogonalisation on a symmetric positive operator:
/// runs until the `k` largest Ritz values have converged (checked at
/// 2k + 10 steps, then every 10), returns them with the step count, or
/// `None` if `n` steps did not suffice.
fn lanczos_largest(
    apply: &dyn Fn(&[f64]) -> Vec<f64>,
    n: usize,
    k: usize,
) -> Option<(Vec<f64>, usize)> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x05ca_77a9);
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let orthogonalize = |w: &mut Vec<f64>, q: &[Vec<f64>]| {
        // Two passes of classical Gram–Schmidt against every Lanczos vector.
        for _ in 0..2 {
            for qi in q {
                let c = dot(w, qi);
                w.iter_mut().zip(qi).for_each(|(x, y)| *x -= c * y);
            }
        }
    };
    let random_unit = |rng: &mut rand_chacha::ChaCha8Rng, q: &[Vec<f64>]| {
        let mut v: Vec<f64> = (0..n).map(|_| rng.random::<f64>() - 0.5).collect();
        orthogonalize(&mut v, q);
        let nv = dot(&v, &v).sqrt();
        v.iter_mut().for_each(|x| *x /= nv);
        v
    };
    let mut q: Vec<Vec<f64>> = vec![random_unit(&mut rng, &[])];
    let (mut alpha, mut beta): (Vec<f64>, Vec<f64>) = (Vec::new(), Vec::new());
    let mut next_check = (2 * k + 10).min(n);
    for j in 0..n {
        let mut w = apply(&q[j]);
        let a = dot(&w, &q[j]);
        alpha.push(a);
        orthogonalize(&mut w, &q);
        let b = dot(&w, &w).sqrt();
        if b < 1e-12 * a.abs().max(1e-300) {
            // Invariant subspace: continue with a fresh orthogonal direction.
            beta.push(0.0);
            let fresh = random_unit(&mut rng, &q);
            q.push(fresh);
        } else {
            beta.push(b);
            w.iter_mut().for_each(|x| *x /= b);
            q.push(w);
        }
        let m = j + 1;
        if m < next_check && m < n {
            continue;
        }
        next_check = (m + 10).min(n);
        let mut t = DMatrix::<f64>::zeros(m, m);
        for i in 0..m {
            t[(i, i)] = alpha[i];
            if i + 1 < m {
                t[(i, i + 1)] = beta[i];
                t[(i + 1, i)] = beta[i];
            }
        }
        let eig = t.symmetric_eigen();
        let mut idx: Vec<usize> = (0..m).collect();
        idx.sort_by(|&x, &y| eig.eigenvalues[y].total_cmp(&eig.eigenvalues[x]));
        let b_last = beta[m - 1];
        let top: Vec<usize> = idx.into_iter().take(k).collect();
        let converged = top.len() == k
            && top.iter().all(|&i| {
                let theta = eig.eigenvalues[i];
                let resid = (b_last * eig.eigenvectors[(m - 1, i)]).abs();
                theta > 0.0 && resid <= RESIDUAL_TOL * theta
            });
        if converged || m == n {
            return converged.then(|| (top.iter().map(|&i| eig.eigenvalues[i]).collect(), m));
        }
    }
    None
}

/// A mesh's LBO spectrum, λ₀ dropped (see the module doc).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Spectrum {
    /// λ₁..λ_N, raw (1 / m²).
    pub raw: Vec<f64>,
    /// Surface area (sum of the mass diagonal), m².
    pub area: f64,
}

impl Spectrum {
    /// `λ_i · A`: the scale-free training target.
    pub fn area_normalized(&self) -> Vec<f64> {
        self.raw.iter().map(|l| l * self.area).collect()
    }
}

/// The first `n` non-trivial eigenvalues λ₁..λ_n of `mesh`.
///
/// # Errors
/// As [`cotangent_laplacian`] and [`smallest_eigenvalues`].
pub fn lbo_spectrum(mesh: &TriangleMesh, n: usize, kind: MassKind) -> Result<Spectrum> {
    if n + 1 > mesh.vertices.len() {
        return Err(Error::Unprocessable {
            operation: "lbo_spectrum",
            message: format!(
                "mesh has {} vertices, too few for λ₀..λ_{n} ({} eigenvalues)",
                mesh.vertices.len(),
                n + 1
            ),
        });
    }
    let l = cotangent_laplacian(mesh)?;
    let mass = mass_diagonal(mesh, kind)?;
    let mut ev = smallest_eigenvalues(&l, &mass, n + 1)?;
    ev.remove(0);
    Ok(Spectrum {
        raw: ev,
        area: mass.iter().sum(),
    })
}

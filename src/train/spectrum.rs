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
/// [`DENSE_MAX`] vertices; shift-invert Lanczos with full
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
    let mut m = (2 * k + 20).min(n);
    loop {
        let (theta, converged) = lanczos_largest(&apply, n, m, k);
        if converged || m == n {
            if !converged {
                return Err(Error::Unprocessable {
                    operation: "smallest_eigenvalues",
                    message: format!(
                        "Lanczos did not converge for {k} eigenvalues at dimension {m}"
                    ),
                });
            }
            let mut ev: Vec<f64> = theta.iter().map(|t| sigma + 1.0 / t).collect();
            ev.sort_by(f64::total_cmp);
            return Ok(ev);
        }
        m = (m * 2).min(n);
    }
}

/// Lanczos with full reorthogonalisation: the `k` largest Ritz values of a
/// symmetric positive operator after `m` steps, and whether all of them have
/// relative residual below 1e-10.
fn lanczos_largest(
    apply: &dyn Fn(&[f64]) -> Vec<f64>,
    n: usize,
    m: usize,
    k: usize,
) -> (Vec<f64>, bool) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x05ca_77a9);
    let mut q: Vec<Vec<f64>> = Vec::with_capacity(m + 1);
    let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    let mut v: Vec<f64> = (0..n).map(|_| rng.random::<f64>() - 0.5).collect();
    let nv = norm(&v);
    v.iter_mut().for_each(|x| *x /= nv);
    q.push(v);
    let (mut alpha, mut beta) = (Vec::with_capacity(m), Vec::with_capacity(m));
    for j in 0..m {
        let mut w = apply(&q[j]);
        let a: f64 = w.iter().zip(&q[j]).map(|(x, y)| x * y).sum();
        alpha.push(a);
        // Two passes of classical Gram–Schmidt against every Lanczos vector.
        for _ in 0..2 {
            for qi in &q {
                let c: f64 = w.iter().zip(qi).map(|(x, y)| x * y).sum();
                w.iter_mut().zip(qi).for_each(|(x, y)| *x -= c * y);
            }
        }
        let mut b = norm(&w);
        if b < 1e-12 * a.abs().max(1e-300) {
            // Invariant subspace: continue with a fresh direction orthogonal to q.
            w = (0..n).map(|_| rng.random::<f64>() - 0.5).collect();
            for _ in 0..2 {
                for qi in &q {
                    let c: f64 = w.iter().zip(qi).map(|(x, y)| x * y).sum();
                    w.iter_mut().zip(qi).for_each(|(x, y)| *x -= c * y);
                }
            }
            let nw = norm(&w);
            w.iter_mut().for_each(|x| *x /= nw);
            b = 0.0;
            beta.push(b);
            q.push(w);
            continue;
        }
        beta.push(b);
        w.iter_mut().for_each(|x| *x /= b);
        q.push(w);
    }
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
    idx.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let b_last = beta[m - 1];
    let mut converged = true;
    let mut out = Vec::with_capacity(k);
    for &i in idx.iter().take(k) {
        let theta = eig.eigenvalues[i];
        let resid = (b_last * eig.eigenvectors[(m - 1, i)]).abs();
        if theta.is_nan() || theta <= 0.0 || resid > 1e-10 * theta {
            converged = false;
        }
        out.push(theta);
    }
    (out, converged && m >= k)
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
    let l = cotangent_laplacian(mesh)?;
    let mass = mass_diagonal(mesh, kind)?;
    let mut ev = smallest_eigenvalues(&l, &mass, n + 1)?;
    ev.remove(0);
    Ok(Spectrum {
        raw: ev,
        area: mass.iter().sum(),
    })
}

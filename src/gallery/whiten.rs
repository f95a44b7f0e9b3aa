//! Within-person whitening: a metric for the `person` rule learnt from
//! the gallery's own labels (#13, rule 20 of the RULE log in
//! `docs/rule-log.md`).
//!
//! A person enrolled in several poses and views spreads their `z_I` along
//! some directions more than others; the Euclidean nearest mean
//! ([`super::people`]) weighs every direction alike. This module owns the
//! pooled within-person covariance of a labelled set,
//!
//! ```text
//! W   = Σ_p Σ_{i∈p} (z_i − m_p)(z_i − m_p)ᵀ / (N − P)
//! W_s = (1 − α)·W + α·(tr W / d)·I          (α = SHRINK)
//! ```
//!
//! and the map `v ↦ L⁻¹ v` with `W_s = L Lᵀ` (Cholesky), so that the
//! squared Euclidean distance of two mapped vectors is their Mahalanobis
//! distance under `W_s`. Nearest mean in the mapped space is the decision
//! rule of linear discriminant analysis with equal priors. The map is
//! linear, so the mean of mapped rows is the mapped mean: the people of
//! [`super::people`] rank mapped rows unchanged.
//!
//! The reference is the plain formula: [`mahalanobis_sq`] inverts `W_s`
//! and evaluates `(a − b)ᵀ W_s⁻¹ (a − b)`; the tests hold the map to it.
//! Computed in f64; `None` where the set cannot estimate `W` (fewer than
//! `d + 1` degrees of freedom, N − P ≤ d) or it is not positive definite
//! (every person's rows identical).

use std::collections::HashMap;

use nalgebra::{DMatrix, DVector};

/// Shrinkage α toward the scaled identity, fixed in rule 20 before any
/// figure: a little, so that a direction no person varies along cannot
/// dominate the metric.
pub const SHRINK: f64 = 0.1;

/// The within-person covariance of a labelled set and its whitening map.
#[derive(Debug, Clone)]
pub struct Whitening {
    /// `W_s` (shrunk), `dim × dim`.
    pub covariance: DMatrix<f64>,
    /// `L⁻¹`, lower triangular, `W_s = L Lᵀ`.
    inv_factor: DMatrix<f64>,
}

impl Whitening {
    /// Fits `W_s` on `rows` (label, vector `dim` wide). `None` when the
    /// set has N − P ≤ `dim` or `W_s` is not positive definite.
    pub fn fit<'a>(
        rows: impl IntoIterator<Item = (&'a str, &'a [f32])>,
        dim: usize,
    ) -> Option<Whitening> {
        let mut by_label: HashMap<&str, Vec<&[f32]>> = HashMap::new();
        let mut n = 0usize;
        for (label, v) in rows {
            if v.len() != dim {
                return None;
            }
            by_label.entry(label).or_default().push(v);
            n += 1;
        }
        let p = by_label.len();
        if dim == 0 || n <= p + dim {
            return None;
        }
        let mut w = DMatrix::<f64>::zeros(dim, dim);
        for vs in by_label.values() {
            let rows: Vec<DVector<f64>> = vs.iter().map(|v| widened(v)).collect();
            let mean = rows.iter().sum::<DVector<f64>>() / rows.len() as f64;
            for r in &rows {
                let d = r - &mean;
                w += &d * d.transpose();
            }
        }
        w /= (n - p) as f64;
        let scale = w.trace() / dim as f64;
        if !(scale.is_finite() && scale > 0.0) {
            return None;
        }
        let ws = w * (1.0 - SHRINK) + DMatrix::<f64>::identity(dim, dim) * (SHRINK * scale);
        let l = ws.clone().cholesky()?.l();
        let inv_factor = l.solve_lower_triangular(&DMatrix::identity(dim, dim))?;
        Some(Whitening {
            covariance: ws,
            inv_factor,
        })
    }

    /// Width of the vectors it maps.
    pub fn dim(&self) -> usize {
        self.covariance.nrows()
    }

    /// `L⁻¹ v`: squared distances of mapped vectors are Mahalanobis
    /// distances under `W_s`. `v` must be [`Self::dim`] wide.
    pub fn apply(&self, v: &[f32]) -> Vec<f32> {
        (&self.inv_factor * widened(&v[..self.dim()]))
            .iter()
            .map(|x| *x as f32)
            .collect()
    }
}

/// `v` as an f64 column vector.
fn widened(v: &[f32]) -> DVector<f64> {
    DVector::from_iterator(v.len(), v.iter().map(|x| f64::from(*x)))
}

/// `(a − b)ᵀ W_s⁻¹ (a − b)` by inverting `W_s`: the plain formula, the
/// tests' reference for [`Whitening::apply`].
pub fn mahalanobis_sq(w: &Whitening, a: &[f32], b: &[f32]) -> Option<f64> {
    let d = w.dim();
    let inv = w.covariance.clone().try_inverse()?;
    let diff = widened(&a[..d]) - widened(&b[..d]);
    Some((diff.transpose() * inv * &diff)[(0, 0)])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gallery::hit::dist_sq;
    use crate::gallery::people::people_by_mean;

    /// A small deterministic generator (no dependency on the test order).
    fn lcg(state: &mut u64) -> f32 {
        *state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        ((*state >> 33) as f32 / (1u64 << 31) as f32) * 2.0 - 1.0
    }

    /// Mapped squared distances equal the inverted-matrix formula within
    /// 1e-4 relative (f32 outputs of an f64 map) on random correlated rows.
    #[test]
    fn mapped_distances_are_mahalanobis_distances() {
        let mut s = 7u64;
        let rows: Vec<(String, Vec<f32>)> = (0..40)
            .map(|i| {
                let a = lcg(&mut s);
                let b = lcg(&mut s);
                let c = lcg(&mut s);
                (
                    format!("p{}", i % 5),
                    vec![a + 0.5 * b, 3.0 * b, 0.1 * c + a],
                )
            })
            .collect();
        let w = Whitening::fit(rows.iter().map(|(l, v)| (l.as_str(), v.as_slice())), 3).unwrap();
        for i in 0..rows.len() {
            for j in 0..rows.len() {
                let (a, b) = (&rows[i].1, &rows[j].1);
                let want = mahalanobis_sq(&w, a, b).unwrap();
                let got = f64::from(dist_sq(&w.apply(a), &w.apply(b)));
                assert!(
                    (got - want).abs() <= 1e-4 * want.max(1e-3),
                    "{i},{j}: {got} vs {want}"
                );
            }
        }
    }

    /// The analytic case: two people, each spread only along x about
    /// their mean, means (0, 0) and (0, 1). Four rows (±1) are too few
    /// (N − P = 2 ≤ d); with a third row each at the mean, W = diag(1, 0),
    /// tr W / d = 0.5, W_s = diag(0.95, 0.05): a step along y costs 19
    /// times a step along x (squared). The query (2, 0.55) is nearer B by
    /// both rules; (0.2, 0.3) nearer A by both (the sums in the body).
    #[test]
    fn the_analytic_two_person_case() {
        let rows: Vec<(&str, Vec<f32>)> = vec![
            ("A", vec![-1.0, 0.0]),
            ("A", vec![1.0, 0.0]),
            ("B", vec![-1.0, 1.0]),
            ("B", vec![1.0, 1.0]),
        ];
        // N − P = 2 ≤ d = 2: too few rows to estimate W.
        assert!(Whitening::fit(rows.iter().map(|(l, v)| (*l, v.as_slice())), 2).is_none());
        let mut more = rows.clone();
        more.push(("A", vec![0.0, 0.0]));
        more.push(("B", vec![0.0, 1.0]));
        // Now N = 6, P = 2: W = diag(4 / 4, 0) = diag(1, 0); tr/d = 0.5;
        // W_s = diag(0.9 + 0.05, 0.05) = diag(0.95, 0.05).
        let w = Whitening::fit(more.iter().map(|(l, v)| (*l, v.as_slice())), 2).unwrap();
        let c = &w.covariance;
        assert!((c[(0, 0)] - 0.95).abs() < 1e-12 && (c[(1, 1)] - 0.05).abs() < 1e-12);
        assert!(c[(0, 1)].abs() < 1e-12);
        // A query at (0, 0.45) far out along x: Euclidean-nearest A's mean
        // by a hair either way; at (2, 0.55): Euclidean A at 4.3025, B at
        // 4.2025 (B); whitened A 4/0.95 + 0.3025/0.05 = 10.26, B 4/0.95 +
        // 0.2025/0.05 = 8.26 (B). At (0.2, 0.3): Euclidean A (0.13 vs
        // 0.53), whitened A (0.04/0.95 + 0.09/0.05 = 1.84 vs 0.04/0.95 +
        // 0.49/0.05 = 9.84).
        let mapped: Vec<(&str, Vec<f32>)> = more.iter().map(|(l, v)| (*l, w.apply(v))).collect();
        for (q, want) in [([2.0f32, 0.55], "B"), ([0.2, 0.3], "A")] {
            let got = people_by_mean(
                mapped.iter().map(|(l, v)| (*l, v.as_slice())),
                &w.apply(&q),
                1,
            );
            assert_eq!(got[0].label, want, "{q:?}");
            let d_a = mahalanobis_sq(&w, &q, &[0.0, 0.0]).unwrap();
            let d_b = mahalanobis_sq(&w, &q, &[0.0, 1.0]).unwrap();
            assert_eq!(if d_a < d_b { "A" } else { "B" }, want);
        }
        // Along x the metric is 1/0.95, along y 1/0.05: a unit step in y
        // costs 19 unit steps in x (squared).
        let dx = mahalanobis_sq(&w, &[1.0, 0.0], &[0.0, 0.0]).unwrap();
        let dy = mahalanobis_sq(&w, &[0.0, 1.0], &[0.0, 0.0]).unwrap();
        assert!((dy / dx - 19.0).abs() < 1e-9, "{dx} {dy}");
    }

    /// Identical rows within every person: no spread to whiten by.
    #[test]
    fn no_within_person_spread_is_refused() {
        let rows: Vec<(&str, Vec<f32>)> = (0..8)
            .map(|i| {
                (
                    if i % 2 == 0 { "A" } else { "B" },
                    vec![i as f32 % 2.0, 0.0],
                )
            })
            .collect();
        assert!(Whitening::fit(rows.iter().map(|(l, v)| (*l, v.as_slice())), 2).is_none());
    }
}

//! Exact kNN for the wide spaces (the AE's X, 64-d; the full z, 21-d) when
//! their codes have a low intrinsic dimension: a kd-tree over the top `m`
//! principal components, whose distances are lower bounds of the true
//! ones, and an exact check of every candidate (#16 item 3).
//!
//! Why this is exact: with an orthonormal basis `P` of the top components
//! and the mean `μ`, a row splits as `x = μ + Pᵀy + r` with `r ⟂ P`, so
//! `‖x − q‖² = ‖y_x − y_q‖² + ‖r_x − r_q‖² ≥ ‖y_x − y_q‖²`. Candidates come
//! out of the kd-tree nearest-projection first (in rounds of growing size);
//! each gets its true distance from [`dist_sq`] — the same function the
//! flat scan and [`super::index::brute_force`] use, so distances and ties
//! are bit for bit theirs. The search stops when the projected distance of
//! the last candidate of a round exceeds the k-th true distance by more
//! than the projection's rounding (`slack`): every row not yet seen is then
//! farther than the k-th, strictly, so none could enter or tie.
//! `‖r_x‖` per row gives a second, cheaper bound (`(‖r_x‖ − ‖r_q‖)²` added
//! to the projected one) that skips most exact checks.
//!
//! When it pays: only where most of the variance lies in `m ≤`
//! [`KD_MAX_DIM`] components. [`PcaIndex::build`] declines (`None`) when the
//! residual holds more than [`MAX_RESIDUAL_SHARE`] of the variance, or
//! when a few probe queries on its own rows examine more than a tenth of
//! them — uniform random codes, for instance — and the caller scans
//! instead. Measured in BENCHMARKS.md ("Gallery queries").

use std::collections::BinaryHeap;

use nalgebra::{DMatrix, SymmetricEigen};

use super::hit::{dist_sq, Hit};
use super::kd::{build_kd_tree, query_kd_tree, KdTree, KD_MAX_DIM};

/// Largest share of the total variance the discarded components may hold
/// for the index to be tried (measured on 1M rows: real X codes, 0.195
/// outside 12 components, 3.3× faster than the scan; uniform random 21-d
/// codes, 0.43, 4× slower).
pub const MAX_RESIDUAL_SHARE: f64 = 0.30;

/// Probe queries a new index answers before it is kept, and the share of
/// the rows they may examine on average: beyond it the scan is as fast.
const PROBES: usize = 8;
const MAX_PROBE_SHARE: f64 = 0.10;

/// Rows sampled to estimate the covariance (all of them below this).
const COVARIANCE_SAMPLE: usize = 100_000;

/// First round of candidates, as a multiple of k (then ×4 a round).
const FIRST_ROUND: usize = 32;

/// The projected kd-tree and what it needs to bound distances.
pub struct PcaIndex {
    dim: usize,
    /// Components kept (≤ [`KD_MAX_DIM`]).
    m: usize,
    mean: Vec<f64>,
    /// `m` orthonormal rows of `dim` values.
    basis: Vec<f64>,
    tree: KdTree,
    /// ‖r‖ of each row: its distance to the principal subspace.
    residual: Vec<f32>,
    /// Allowance for rounding in the projected distances (see the module
    /// doc): a multiple of the mean squared norm of the centred rows.
    slack: f32,
    /// Share of the variance outside the kept components.
    residual_share: f64,
}

impl PcaIndex {
    /// Builds the index over `flat` (`dim`-wide rows), or `None` when the
    /// rows are too few or too spread over their dimensions to gain (see
    /// the module doc).
    pub fn build(dim: usize, flat: &[f32]) -> Option<PcaIndex> {
        let n = flat.len().checked_div(dim)?;
        if dim <= KD_MAX_DIM || n < 2 {
            return None;
        }
        let step = n.div_ceil(COVARIANCE_SAMPLE).max(1);
        let sample: Vec<&[f32]> = flat.chunks_exact(dim).step_by(step).collect();
        let (mean, cov) = mean_and_covariance(&sample, dim);
        let total: f64 = (0..dim).map(|j| cov[(j, j)]).sum();
        if total <= 0.0 || !total.is_finite() {
            return None;
        }
        let eig = SymmetricEigen::new(cov);
        let mut order: Vec<usize> = (0..dim).collect();
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let m = KD_MAX_DIM.min(dim);
        let kept: f64 = order[..m]
            .iter()
            .map(|&i| eig.eigenvalues[i].max(0.0))
            .sum();
        let residual_share = (1.0 - kept / total).max(0.0);
        if residual_share > MAX_RESIDUAL_SHARE {
            return None;
        }
        let mut basis = Vec::with_capacity(m * dim);
        for &i in &order[..m] {
            basis.extend(eig.eigenvectors.column(i).iter().copied());
        }
        let mut proj = Vec::with_capacity(n * m);
        let mut residual = Vec::with_capacity(n);
        let mut norm_sum = 0.0f64;
        for r in flat.chunks_exact(dim) {
            let (y, res, norm) = project(r, &mean, &basis, m);
            proj.extend(y);
            residual.push(res);
            norm_sum += norm;
        }
        let tree = build_kd_tree(m, &proj)?;
        // Projection and kd distances are f32 sums of O(‖x − μ‖²) terms:
        // 1e-5 of the mean squared norm is well above their rounding.
        let slack = (1e-5 * norm_sum / n as f64) as f32;
        let index = PcaIndex {
            dim,
            m,
            mean,
            basis,
            tree,
            residual,
            slack,
            residual_share,
        };
        // Kept only if it prunes on its own rows: probes at rows spread
        // over the gallery, each moved halfway towards the next probe's row
        // (a new code between known ones), k = 5.
        let row = |i: usize| &flat[i * dim..(i + 1) * dim];
        let mut examined = 0usize;
        for p in 0..PROBES {
            let (a, b) = (row(p * n / PROBES), row(((p + 1) % PROBES) * n / PROBES));
            let q: Vec<f32> = a.iter().zip(b).map(|(x, y)| 0.75 * x + 0.25 * y).collect();
            examined += index.search(flat, &q, 5).1;
        }
        let share = examined as f64 / (PROBES * n) as f64;
        tracing::debug!(
            dim,
            rows = n,
            residual_share,
            probe_share = share,
            "pca index"
        );
        (share <= MAX_PROBE_SHARE).then_some(index)
    }

    /// Share of the variance outside the kept components.
    pub fn residual_share(&self) -> f64 {
        self.residual_share
    }

    /// The `k` nearest rows of `flat` (the rows the index was built on) to
    /// `q`, nearest first, ties by row: exactly the flat scan's answer.
    pub fn nearest(&self, flat: &[f32], q: &[f32], k: usize) -> Vec<Hit> {
        self.search(flat, q, k).0
    }

    /// [`PcaIndex::nearest`] and how many candidates it drew from the
    /// kd-tree, over all rounds.
    fn search(&self, flat: &[f32], q: &[f32], k: usize) -> (Vec<Hit>, usize) {
        let n = self.residual.len();
        let k = k.min(n);
        if k == 0 {
            return (Vec::new(), 0);
        }
        let mut drawn = 0;
        let (yq, rq, _) = project(q, &self.mean, &self.basis, self.m);
        let mut round = (k * FIRST_ROUND).min(n);
        loop {
            let cands = query_kd_tree(&self.tree, &yq, round);
            drawn += cands.len();
            let mut best: BinaryHeap<Hit> = BinaryHeap::with_capacity(k + 1);
            for c in &cands {
                let worst = if best.len() == k {
                    best.peek().map_or(f32::INFINITY, |h| h.dist_sq)
                } else {
                    f32::INFINITY
                };
                // Lower bound with the residual norms; `slack` keeps it a
                // bound under rounding.
                let dr = self.residual[c.row] - rq;
                if self.surely_above(c.dist_sq + dr * dr, worst) {
                    continue;
                }
                let row = &flat[c.row * self.dim..(c.row + 1) * self.dim];
                let hit = Hit {
                    row: c.row,
                    dist_sq: dist_sq(row, q),
                };
                if best.len() < k {
                    best.push(hit);
                } else if best.peek().is_some_and(|w| hit < *w) {
                    best.pop();
                    best.push(hit);
                }
            }
            let kth = best.peek().map_or(f32::INFINITY, |h| h.dist_sq);
            // Every row not among the candidates projects at least this far.
            let last = cands.iter().map(|h| h.dist_sq).fold(0.0f32, f32::max);
            if cands.len() >= n || (best.len() == k && self.surely_above(last, kth)) {
                return (best.into_sorted_vec(), drawn);
            }
            round = (round * 4).min(n);
        }
    }
}

impl PcaIndex {
    /// Whether a row whose lower bound (as computed, in f32) is `bound`
    /// is certainly farther than `d` (a distance from [`dist_sq`]): beyond
    /// the absolute slack of the projection and a relative 1e-5 for the
    /// f32 sums on both sides (64 terms round by < 64 · 6e-8).
    fn surely_above(&self, bound: f32, d: f32) -> bool {
        bound * (1.0 - 1e-5) - self.slack > d
    }
}

/// Rows of the covariance product taken at once (a block of 2,048 × 256
/// f64 is 4 MiB).
const COVARIANCE_BLOCK: usize = 2048;

/// The mean and covariance (divided by the count) of `sample`'s rows, in
/// f64. The covariance is summed as blocked products `BᵀB` of the centred
/// rows (nalgebra's matrix product): at 100,000 rows of 256 it took 20 s
/// of a 29 s daemon start as a triple loop (`perf record`, #16), and any
/// symmetric estimate serves — exactness does not depend on the basis.
fn mean_and_covariance(sample: &[&[f32]], dim: usize) -> (Vec<f64>, DMatrix<f64>) {
    let s = sample.len() as f64;
    let mut mean = vec![0.0f64; dim];
    for r in sample {
        for (m, v) in mean.iter_mut().zip(*r) {
            *m += f64::from(*v);
        }
    }
    for m in &mut mean {
        *m /= s;
    }
    let mut cov = DMatrix::<f64>::zeros(dim, dim);
    for block in sample.chunks(COVARIANCE_BLOCK) {
        let b = DMatrix::<f64>::from_fn(block.len(), dim, |i, j| f64::from(block[i][j]) - mean[j]);
        cov += b.tr_mul(&b);
    }
    cov /= s;
    // Exactly symmetric for the eigen-solver.
    for a in 0..dim {
        for b in 0..a {
            cov[(a, b)] = cov[(b, a)];
        }
    }
    (mean, cov)
}

/// `(P(x − μ), ‖residual‖, ‖x − μ‖²)` of one row, in f64 then rounded.
fn project(x: &[f32], mean: &[f64], basis: &[f64], m: usize) -> (Vec<f32>, f32, f64) {
    let c: Vec<f64> = x.iter().zip(mean).map(|(v, m)| f64::from(*v) - m).collect();
    let norm: f64 = c.iter().map(|v| v * v).sum();
    let dim = c.len();
    let y: Vec<f64> = (0..m)
        .map(|i| {
            basis[i * dim..(i + 1) * dim]
                .iter()
                .zip(&c)
                .map(|(b, v)| b * v)
                .sum()
        })
        .collect();
    let inside: f64 = y.iter().map(|v| v * v).sum();
    let residual = (norm - inside).max(0.0).sqrt();
    (y.iter().map(|&v| v as f32).collect(), residual as f32, norm)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gallery::{brute_force, scan_flat};
    use rand::{Rng, SeedableRng};

    /// Rows near a `rank`-dimensional subspace of `dim`, plus `noise`.
    fn low_rank(n: usize, dim: usize, rank: usize, noise: f32, seed: u64) -> Vec<Vec<f32>> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let dirs: Vec<Vec<f32>> = (0..rank)
            .map(|_| (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect())
            .collect();
        (0..n)
            .map(|_| {
                let w: Vec<f32> = (0..rank).map(|_| rng.random_range(-2.0..2.0)).collect();
                (0..dim)
                    .map(|j| {
                        let s: f32 = (0..rank).map(|i| w[i] * dirs[i][j]).sum();
                        s + 0.5 + rng.random_range(-noise..noise)
                    })
                    .collect()
            })
            .collect()
    }

    /// The blocked covariance equals the obvious pairwise sum (over more
    /// rows than one block, so blocks are added) to 1e-12 relative.
    #[test]
    fn blocked_covariance_equals_the_pairwise_sum() {
        let rows = low_rank(COVARIANCE_BLOCK * 2 + 37, 9, 3, 0.1, 4);
        let sample: Vec<&[f32]> = rows.iter().map(Vec::as_slice).collect();
        let (mean, cov) = mean_and_covariance(&sample, 9);
        let n = rows.len() as f64;
        for a in 0..9 {
            let m: f64 = rows.iter().map(|r| f64::from(r[a])).sum::<f64>() / n;
            assert!((m - mean[a]).abs() <= 1e-12 * m.abs().max(1.0), "mean {a}");
            for b in 0..9 {
                let mb: f64 = rows.iter().map(|r| f64::from(r[b])).sum::<f64>() / n;
                let want: f64 = rows
                    .iter()
                    .map(|r| (f64::from(r[a]) - m) * (f64::from(r[b]) - mb))
                    .sum::<f64>()
                    / n;
                let scale = (cov[(a, a)] * cov[(b, b)]).sqrt();
                assert!((cov[(a, b)] - want).abs() <= 1e-12 * scale, "cov {a},{b}");
                assert_eq!(cov[(a, b)].to_bits(), cov[(b, a)].to_bits());
            }
        }
    }

    /// Equal to the brute-force twin, hits and distances bit for bit, for
    /// many queries and k, on low-rank codes with noise, including queries
    /// far off the subspace and rows repeated (exact ties).
    #[test]
    fn equals_brute_force_on_low_rank_codes() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        for (dim, rank) in [(21usize, 6usize), (64, 10)] {
            let mut rows = low_rank(3000, dim, rank, 0.02, dim as u64);
            let dup = rows[17].clone();
            rows.push(dup.clone());
            rows.push(dup);
            let flat = rows.concat();
            let idx = PcaIndex::build(dim, &flat).expect("low-rank codes are indexed");
            assert!(idx.residual_share() < 0.01, "{}", idx.residual_share());
            for t in 0..60 {
                let q: Vec<f32> = if t % 3 == 0 {
                    (0..dim).map(|_| rng.random_range(-3.0..3.0)).collect()
                } else if t % 3 == 1 {
                    rows[17].clone()
                } else {
                    let r = &rows[rng.random_range(0..rows.len())];
                    r.iter()
                        .map(|v| v + rng.random_range(-0.05..0.05))
                        .collect()
                };
                for k in [1usize, 5, 40] {
                    let got = idx.nearest(&flat, &q, k);
                    // The flat scan: ties by row, as the index promises.
                    let want = scan_flat(&flat, dim, &q, k, |_| true);
                    assert_eq!(got, want, "dim {dim} query {t} k {k}");
                    // And the obvious twin agrees on the distances.
                    let brute: Vec<u32> = brute_force(&rows, &q, k)
                        .iter()
                        .map(|h| h.dist_sq.to_bits())
                        .collect();
                    let bits: Vec<u32> = got.iter().map(|h| h.dist_sq.to_bits()).collect();
                    assert_eq!(bits, brute);
                }
            }
        }
    }

    /// A gallery segment of [`PCA_MIN_ROWS`] low-rank rows picks the
    /// index by itself and answers as the scan does; one row fewer scans.
    #[test]
    fn a_large_wide_space_index_uses_it() {
        use crate::gallery::{SpaceIndex, PCA_MIN_ROWS};
        let rows = low_rank(PCA_MIN_ROWS, 21, 5, 0.01, 4);
        let flat = rows.concat();
        let idx = SpaceIndex::build(21, flat.clone());
        assert!(idx.pca_residual_share().is_some());
        let q = rows[100].iter().map(|v| v + 0.01).collect::<Vec<f32>>();
        assert_eq!(idx.nearest(&q, 7), scan_flat(&flat, 21, &q, 7, |_| true));
        let fewer = SpaceIndex::build(21, rows[1..].concat());
        assert!(fewer.pca_residual_share().is_none());
    }

    /// Codes spread evenly over their dimensions are declined: the caller
    /// scans. So are spaces a plain kd-tree serves, and empty ones.
    #[test]
    fn declines_where_it_cannot_gain() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let flat: Vec<f32> = (0..2000 * 21)
            .map(|_| rng.random_range(-2.0..2.0))
            .collect();
        assert!(PcaIndex::build(21, &flat).is_none());
        let narrow = low_rank(500, 12, 3, 0.01, 1).concat();
        assert!(PcaIndex::build(12, &narrow).is_none());
        assert!(PcaIndex::build(21, &[]).is_none());
    }
}

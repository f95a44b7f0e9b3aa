//! Exact k-nearest-neighbour search over one latent space of an immutable
//! set of rows: a kiddo kd-tree for low dimensions ([`super::kd`]); above
//! [`KD_MAX_DIM`], where a kd-tree stops paying (measured: 20-d, 50k
//! entries, kd 0.96 ms vs brute 0.85 ms), a kd-tree of principal
//! components checked exactly ([`super::pca`]) when the codes have a low
//! intrinsic dimension and the gallery is large, else a flat scan. All are
//! exact; ties order by row.
//!
//! [`brute_force`] is the slow, obvious twin every fast path is tested
//! against; [`scan_flat`] is the scan the index (and the gallery's delta of
//! recent writes) actually runs: rows stored contiguously, a bounded heap of
//! the best `k`, rows the caller marks dead skipped.

use std::collections::BinaryHeap;
use std::num::NonZeroUsize;

pub use super::hit::Hit;
use super::hit::{dist_sq, dist_sq_within};
pub use super::kd::KD_MAX_DIM;
use super::kd::{build_kd_tree, query_kd_tree, KdTree};
use super::pca::PcaIndex;

/// An index over fixed-dimension vectors (immutable once built).
pub struct SpaceIndex {
    dim: usize,
    flat: Vec<f32>,
    kd: Option<KdTree>,
    /// Wider than [`KD_MAX_DIM`] with a low intrinsic dimension: a
    /// kd-tree of principal components, checked exactly ([`PcaIndex`]).
    pca: Option<PcaIndex>,
}

/// Rows below which a wide space is scanned without trying a
/// [`PcaIndex`] (a scan of that many rows takes well under a millisecond).
pub const PCA_MIN_ROWS: usize = 20_000;

/// Exact kNN by scanning every row: the reference the indexes are tested
/// against.
pub fn brute_force(rows: &[Vec<f32>], q: &[f32], k: usize) -> Vec<Hit> {
    let mut hits: Vec<Hit> = rows
        .iter()
        .enumerate()
        .map(|(row, r)| Hit {
            row,
            dist_sq: dist_sq(r, q),
        })
        .collect();
    let k = k.min(hits.len());
    if k == 0 {
        return Vec::new();
    }
    hits.select_nth_unstable_by(k - 1, |a, b| a.dist_sq.total_cmp(&b.dist_sq));
    hits.truncate(k);
    hits.sort_by(|a, b| a.dist_sq.total_cmp(&b.dist_sq).then(a.row.cmp(&b.row)));
    hits
}

/// Exact kNN over `dim`-wide rows stored one after another in `flat`,
/// skipping rows for which `live(row)` is false; nearest first.
pub fn scan_flat(
    flat: &[f32],
    dim: usize,
    q: &[f32],
    k: usize,
    live: impl Fn(usize) -> bool,
) -> Vec<Hit> {
    if k == 0 || dim == 0 {
        return Vec::new();
    }
    // A max-heap of the best k: a row is kept only when nearer than the
    // worst kept one, so most rows cost one distance and one compare.
    let mut best: BinaryHeap<Hit> = BinaryHeap::with_capacity(k + 1);
    for (row, r) in flat.chunks_exact(dim).enumerate() {
        // Rows come in ascending order, so an equal distance loses the tie.
        let worst = if best.len() == k {
            best.peek().map_or(f32::INFINITY, |h| h.dist_sq)
        } else {
            f32::INFINITY
        };
        let Some(d) = dist_sq_within(r, q, worst) else {
            continue;
        };
        if !live(row) {
            continue;
        }
        best.push(Hit { row, dist_sq: d });
        if best.len() > k {
            best.pop();
        }
    }
    best.into_sorted_vec()
}

impl SpaceIndex {
    /// Builds the index over `flat` (rows of `dim` values one after
    /// another), with a kd-tree when `dim ≤ KD_MAX_DIM`.
    /// Wider spaces of at least [`PCA_MIN_ROWS`] rows get a [`PcaIndex`]
    /// when their codes allow one.
    pub fn build(dim: usize, flat: Vec<f32>) -> SpaceIndex {
        let kd = if (1..=KD_MAX_DIM).contains(&dim) && !flat.is_empty() {
            build_kd_tree(dim, &flat)
        } else {
            None
        };
        let rows = flat.len().checked_div(dim).unwrap_or(0);
        let pca = if kd.is_none() && rows >= PCA_MIN_ROWS {
            PcaIndex::build(dim, &flat)
        } else {
            None
        };
        SpaceIndex { dim, flat, kd, pca }
    }

    /// [`SpaceIndex::build`] with a [`PcaIndex`] tried at any size (tests
    /// and benchmarks compare it with the scan on small galleries).
    pub fn build_with_pca(dim: usize, flat: Vec<f32>) -> SpaceIndex {
        let pca = PcaIndex::build(dim, &flat);
        SpaceIndex {
            dim,
            flat,
            kd: None,
            pca,
        }
    }

    /// An index that always scans (no kd-tree).
    pub fn flat_only(dim: usize, flat: Vec<f32>) -> SpaceIndex {
        SpaceIndex {
            dim,
            flat,
            kd: None,
            pca: None,
        }
    }

    /// Rows indexed.
    pub fn len(&self) -> usize {
        self.flat.len().checked_div(self.dim).unwrap_or(0)
    }

    /// True when no rows are indexed.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Whether a kd-tree backs it.
    pub fn uses_kd_tree(&self) -> bool {
        self.kd.is_some()
    }

    /// Whether a kd-tree of principal components backs it, and the share
    /// of the variance outside them.
    pub fn pca_residual_share(&self) -> Option<f64> {
        self.pca.as_ref().map(PcaIndex::residual_share)
    }

    /// The `k` nearest rows to `q`, nearest first.
    pub fn nearest(&self, q: &[f32], k: usize) -> Vec<Hit> {
        let Some(kk) = NonZeroUsize::new(k.min(self.len())) else {
            return Vec::new();
        };
        debug_assert_eq!(q.len(), self.dim);
        if let Some(pca) = &self.pca {
            return pca.nearest(&self.flat, q, kk.get());
        }
        match &self.kd {
            Some(kd) => {
                let mut hits = query_kd_tree(kd, q, kk.get());
                hits.sort();
                hits
            }
            None => scan_flat(&self.flat, self.dim, q, kk.get(), |_| true),
        }
    }
}

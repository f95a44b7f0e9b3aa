//! Exact k-nearest-neighbour search over one latent space of an immutable
//! set of rows: a kiddo kd-tree for low dimensions, a flat scan above
//! [`KD_MAX_DIM`] where a kd-tree stops paying (measured: 20-d, 50k
//! entries, kd 0.96 ms vs brute 0.85 ms). Both are exact; ties order by row.
//!
//! [`brute_force`] is the slow, obvious twin every fast path is tested
//! against; [`scan_flat`] is the scan the index (and the gallery's delta of
//! recent writes) actually runs: rows stored contiguously, a bounded heap of
//! the best `k`, rows the caller marks dead skipped.

use std::collections::BinaryHeap;
use std::num::NonZeroUsize;

use kiddo::{ImmutableKdTree, SquaredEuclidean};

/// Largest dimension indexed by a kd-tree.
pub const KD_MAX_DIM: usize = 12;

/// One neighbour: row into the vectors and squared distance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Row of the vector.
    pub row: usize,
    /// Squared Euclidean distance.
    pub dist_sq: f32,
}

impl Eq for Hit {}

impl PartialOrd for Hit {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Hit {
    /// Nearer first; equal distances by row.
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.dist_sq
            .total_cmp(&other.dist_sq)
            .then(self.row.cmp(&other.row))
    }
}

macro_rules! kd_enum {
    ($($k:literal => $v:ident),*) => {
        enum Kd { $($v(ImmutableKdTree<f32, $k>)),* }
        fn build_kd(dim: usize, flat: &[f32]) -> Option<Kd> {
            match dim {
                $($k => {
                    let pts: Vec<[f32; $k]> = flat
                        .chunks_exact($k)
                        .map(|r| std::array::from_fn(|i| r[i]))
                        .collect();
                    ImmutableKdTree::new_from_slice(&pts).ok().map(Kd::$v)
                })*
                _ => None,
            }
        }
        fn query_kd(kd: &Kd, q: &[f32], k: NonZeroUsize) -> Vec<Hit> {
            match kd {
                $(Kd::$v(t) => {
                    let q: [f32; $k] = std::array::from_fn(|i| q[i]);
                    t.query(&q).nearest_n::<SquaredEuclidean<f32>>(k).execute()
                        .into_iter().map(|r| Hit { row: r.item as usize, dist_sq: r.distance }).collect()
                })*
            }
        }
    };
}

kd_enum!(1 => K1, 2 => K2, 3 => K3, 4 => K4, 5 => K5, 6 => K6, 7 => K7, 8 => K8, 9 => K9, 10 => K10, 11 => K11, 12 => K12);

/// An index over fixed-dimension vectors (immutable once built).
pub struct SpaceIndex {
    dim: usize,
    flat: Vec<f32>,
    kd: Option<Kd>,
}

/// Squared distance.
pub fn dist_sq(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// [`dist_sq`], abandoned as soon as the running sum reaches `bound`
/// (`None`): checked every 8 terms, summed in the same order as
/// [`dist_sq`], so a returned distance is bit for bit the same and an
/// abandoned row was never nearer than `bound` (a sum of squares only
/// grows). In 21 and 64 dimensions most rows of a large gallery are
/// abandoned after the first block (BENCHMARKS.md, "Gallery queries").
pub fn dist_sq_within(a: &[f32], b: &[f32], bound: f32) -> Option<f32> {
    let mut acc = 0.0f32;
    for (ca, cb) in a.chunks(8).zip(b.chunks(8)) {
        for (x, y) in ca.iter().zip(cb) {
            acc += (x - y) * (x - y);
        }
        if acc >= bound {
            return None;
        }
    }
    Some(acc)
}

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
    pub fn build(dim: usize, flat: Vec<f32>) -> SpaceIndex {
        let kd = if (1..=KD_MAX_DIM).contains(&dim) && !flat.is_empty() {
            build_kd(dim, &flat)
        } else {
            None
        };
        SpaceIndex { dim, flat, kd }
    }

    /// An index that always scans (no kd-tree).
    pub fn flat_only(dim: usize, flat: Vec<f32>) -> SpaceIndex {
        SpaceIndex {
            dim,
            flat,
            kd: None,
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

    /// The `k` nearest rows to `q`, nearest first.
    pub fn nearest(&self, q: &[f32], k: usize) -> Vec<Hit> {
        let Some(kk) = NonZeroUsize::new(k.min(self.len())) else {
            return Vec::new();
        };
        debug_assert_eq!(q.len(), self.dim);
        match &self.kd {
            Some(kd) => {
                let mut hits = query_kd(kd, q, kk);
                hits.sort();
                hits
            }
            None => scan_flat(&self.flat, self.dim, q, kk.get(), |_| true),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The early-abandoned distance is the plain one bit for bit, or `None`
    /// exactly when the plain one reaches the bound.
    #[test]
    fn bounded_distance_is_the_plain_one_or_at_least_the_bound() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for dim in [1usize, 5, 8, 9, 21, 64] {
            for _ in 0..200 {
                let a: Vec<f32> = (0..dim).map(|_| rng.random_range(-2.0..2.0)).collect();
                let b: Vec<f32> = (0..dim).map(|_| rng.random_range(-2.0..2.0)).collect();
                let d = dist_sq(&a, &b);
                let bound = rng.random_range(0.0..2.0 * d.max(1e-3));
                match dist_sq_within(&a, &b, bound) {
                    Some(x) => assert!(x.to_bits() == d.to_bits() && d < bound),
                    None => assert!(d >= bound, "{d} < {bound}"),
                }
                assert_eq!(dist_sq_within(&a, &b, f32::INFINITY), Some(d));
            }
        }
    }
}

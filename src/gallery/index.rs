//! Exact k-nearest-neighbour search over one latent space: a kiddo kd-tree
//! for low dimensions, brute force above [`KD_MAX_DIM`] where a kd-tree
//! stops paying (measured: 20-d, 50k entries, kd 0.96 ms vs brute 0.85 ms).
//! Both are exact; ties may order differently.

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

macro_rules! kd_enum {
    ($($k:literal => $v:ident),*) => {
        enum Kd { $($v(ImmutableKdTree<f32, $k>)),* }
        fn build_kd(dim: usize, rows: &[Vec<f32>]) -> Option<Kd> {
            match dim {
                $($k => {
                    let pts: Vec<[f32; $k]> = rows.iter().map(|r| std::array::from_fn(|i| r[i])).collect();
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

/// An index over fixed-dimension vectors.
pub struct SpaceIndex {
    dim: usize,
    rows: Vec<Vec<f32>>,
    kd: Option<Kd>,
}

/// Squared distance.
pub fn dist_sq(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Exact kNN by scanning every row (the reference, and the index above
/// [`KD_MAX_DIM`]).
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

impl SpaceIndex {
    /// Builds the index (kd-tree when `dim ≤ KD_MAX_DIM`).
    pub fn build(dim: usize, rows: Vec<Vec<f32>>) -> SpaceIndex {
        let kd = if dim <= KD_MAX_DIM && !rows.is_empty() {
            build_kd(dim, &rows)
        } else {
            None
        };
        SpaceIndex { dim, rows, kd }
    }

    /// Whether a kd-tree backs it.
    pub fn uses_kd_tree(&self) -> bool {
        self.kd.is_some()
    }

    /// The `k` nearest rows to `q`, nearest first.
    pub fn nearest(&self, q: &[f32], k: usize) -> Vec<Hit> {
        let Some(kk) = NonZeroUsize::new(k.min(self.rows.len())) else {
            return Vec::new();
        };
        debug_assert_eq!(q.len(), self.dim);
        match &self.kd {
            Some(kd) => query_kd(kd, q, kk),
            None => brute_force(&self.rows, q, kk.get()),
        }
    }
}

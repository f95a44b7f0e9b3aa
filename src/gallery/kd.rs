//! kiddo kd-trees of every width up to [`KD_MAX_DIM`], behind one enum:
//! kiddo fixes the width at compile time, the gallery learns it from the
//! model.

use std::num::NonZeroUsize;

use kiddo::{ImmutableKdTree, SquaredEuclidean};

use super::hit::Hit;

/// Largest dimension indexed by a kd-tree.
pub const KD_MAX_DIM: usize = 12;

macro_rules! kd_enum {
    ($($k:literal => $v:ident),*) => {
        /// A kiddo kd-tree of one of the widths 1..=[`KD_MAX_DIM`].
        pub(super) enum KdTree { $($v(ImmutableKdTree<f32, $k>)),* }
        /// A kd-tree over `flat`'s `dim`-wide rows (`None` above
        /// [`KD_MAX_DIM`] or when kiddo refuses the rows).
        pub(super) fn build_kd_tree(dim: usize, flat: &[f32]) -> Option<KdTree> {
            match dim {
                $($k => {
                    let pts: Vec<[f32; $k]> = flat
                        .chunks_exact($k)
                        .map(|r| std::array::from_fn(|i| r[i]))
                        .collect();
                    ImmutableKdTree::new_from_slice(&pts).ok().map(KdTree::$v)
                })*
                _ => None,
            }
        }
        /// The `k` nearest rows, as kiddo orders them.
        pub(super) fn query_kd_tree(kd: &KdTree, q: &[f32], k: usize) -> Vec<Hit> {
            let Some(k) = NonZeroUsize::new(k) else {
                return Vec::new();
            };
            match kd {
                $(KdTree::$v(t) => {
                    let q: [f32; $k] = std::array::from_fn(|i| q[i]);
                    t.query(&q).nearest_n::<SquaredEuclidean<f32>>(k).execute()
                        .into_iter().map(|r| Hit { row: r.item as usize, dist_sq: r.distance }).collect()
                })*
            }
        }
    };
}

kd_enum!(1 => K1, 2 => K2, 3 => K3, 4 => K4, 5 => K5, 6 => K6, 7 => K7, 8 => K8, 9 => K9, 10 => K10, 11 => K11, 12 => K12);

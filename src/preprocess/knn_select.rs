//! The best-k selection of the grid kNN (`knn_grid`): the `k` smallest of
//! a point's candidate squared distances, all known to lie under a bound
//! (the radius the scan admitted them under).
//!
//! `perf` of a pinned replay put about a third of the outlier pass in the
//! standard `select_nth_unstable` on the ~34 candidates a point's first
//! scan leaves for k = 20 (its partitions branch on the data and
//! mispredict; ~200 ns a call in a scratch benchmark of such arrays).
//! The candidates of a point on a surface are spread about evenly in
//! squared distance up to the bound, so `bound · k / len` is a good first
//! pivot: a branch-free partition around it, then, while the split misses
//! the k-th by more than [`NEAR`] places, the next pivot scaled by
//! `k / below` (at most [`PARTITIONS`] partitions), then branch-free max
//! (or min) passes move the split onto the k-th (~90 ns in the same
//! benchmark). Should the values not behave so, the standard selection
//! finishes what is left, so the cost is bounded either way.
//!
//! What is selected does not depend on the pivots: the k smallest as a
//! multiset and the k-th value are unique even with ties (only their
//! order inside `c[..k]` differs), so the grid's means stay exact. The
//! oracle in the tests is a sort.

/// How far (in places) the split may miss the k-th and still be moved
/// onto it by max / min passes (each a pass over what is left); past it,
/// another partition, or in the end the standard selection.
const NEAR: usize = 4;

/// Partitions tried before the standard selection takes what is left.
const PARTITIONS: usize = 3;

/// Moves the `k` smallest of `c` into `c[..k]` (any order) and returns
/// the k-th smallest, `0 < k ≤ c.len()`. `bound`: a value (as f64) that
/// every candidate is at or under; any value is correct, a tight one is
/// fast.
pub(crate) fn select_k_smallest(c: &mut [u64], k: usize, bound: f64) -> u64 {
    debug_assert!(k > 0 && k <= c.len());
    // The k-th lies in c[lo..hi]; c[..lo] are under it, c[hi..] not below it.
    let (mut lo, mut hi) = (0, c.len());
    let mut pivot = bound * k as f64 / c.len() as f64;
    for _ in 0..PARTITIONS {
        if k - lo <= NEAR || hi - k <= NEAR || !(pivot.is_finite() && pivot >= 0.0) {
            break;
        }
        let m = lo + partition_below(&mut c[lo..hi], pivot.to_bits());
        if m >= k {
            hi = m;
        } else {
            lo = m;
        }
        pivot *= k as f64 / m.max(1) as f64;
    }
    if k - lo <= NEAR {
        // Take the smallest of the rest until k are in front.
        for s in lo..k {
            let at = s + argmin(&c[s..hi]);
            c.swap(at, s);
        }
        c[k - 1]
    } else if hi - k <= NEAR {
        // Drop the largest until k remain; the k-th is then their max.
        for end in (k + 1..=hi).rev() {
            let at = lo + argmax(&c[lo..end]);
            c.swap(at, end - 1);
        }
        c[lo + argmax(&c[lo..k])]
    } else {
        *c[lo..hi].select_nth_unstable(k - lo - 1).1
    }
}

/// Branch-free Lomuto partition: values under `pivot` to the front, in
/// one pass; returns how many.
#[allow(clippy::manual_swap)] // `x` is compared after the swap; this form was measured
fn partition_below(c: &mut [u64], pivot: u64) -> usize {
    let mut j = 0;
    for i in 0..c.len() {
        let x = c[i];
        c[i] = c[j];
        c[j] = x;
        j += usize::from(x < pivot);
    }
    j
}

fn argmax(c: &[u64]) -> usize {
    let (mut at, mut best) = (0, 0);
    for (i, &x) in c.iter().enumerate() {
        if x >= best {
            (at, best) = (i, x);
        }
    }
    at
}

fn argmin(c: &[u64]) -> usize {
    let (mut at, mut best) = (0, u64::MAX);
    for (i, &x) in c.iter().enumerate() {
        if x <= best {
            (at, best) = (i, x);
        }
    }
    at
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Against a sort, for every k, with bounds that are tight, too small
    /// (the split moves up), loose (more partitions), useless (infinite,
    /// NaN: the standard selection), with and without ties (the oracle:
    /// the sorted prefix).
    #[test]
    fn selects_what_a_sort_selects_for_any_bound() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for case in 0..400 {
            let n = rng.random_range(1..70);
            // Few distinct values in every other case: many ties.
            let span = if case % 2 == 0 { 1_000_000 } else { 5 };
            let v: Vec<u64> = (0..n)
                .map(|_| (rng.random_range(0..span) as f64 * 0.37).to_bits())
                .collect();
            let mut sorted = v.clone();
            sorted.sort_unstable();
            for k in 1..=n {
                let max = f64::from_bits(sorted[n - 1]);
                for bound in [
                    0.0,
                    max,
                    max * 0.5,
                    max * 1.5,
                    max * rng.random::<f64>(),
                    max * 10.0,
                    f64::INFINITY,
                    f64::NAN,
                ] {
                    let mut c = v.clone();
                    let kth = select_k_smallest(&mut c, k, bound);
                    assert_eq!(kth, sorted[k - 1], "n {n} k {k} bound {bound}");
                    let mut front = c[..k].to_vec();
                    front.sort_unstable();
                    assert_eq!(front, sorted[..k], "n {n} k {k} bound {bound}");
                    let mut all = c.clone();
                    all.sort_unstable();
                    assert_eq!(all, sorted, "a permutation");
                }
            }
        }
    }
}

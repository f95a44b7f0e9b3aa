//! One neighbour ([`Hit`]) and the distance every search computes: the
//! plain squared distance and its early-abandoning twin, summed in the same
//! order so that every index returns the same bits.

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

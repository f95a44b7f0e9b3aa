//! LSD radix sort of `(key, index)` pairs by a 64-bit key, touching only the
//! bytes that vary. Hand-written because it is ~40 lines and the voxel grid
//! sort is the hot path of `voxel_downsample` (3–5× faster than
//! `sort_unstable` on 300k keys here); stable, so equal keys keep input order.

/// Sorts `pairs` by `.0`, stably. `max_key` bounds the keys (for pass count).
pub(crate) fn radix_sort_pairs(pairs: &mut Vec<(u64, u32)>, max_key: u64) {
    const BITS: u32 = 11;
    const BUCKETS: usize = 1 << BITS;
    let key_bits = 64 - max_key.leading_zeros();
    let passes = key_bits.div_ceil(BITS);
    if pairs.len() < 256 || passes == 0 {
        pairs.sort_by_key(|p| p.0);
        return;
    }
    let mut buf = vec![(0u64, 0u32); pairs.len()];
    for pass in 0..passes {
        let shift = pass * BITS;
        let mut counts = vec![0usize; BUCKETS];
        for p in pairs.iter() {
            counts[((p.0 >> shift) as usize) & (BUCKETS - 1)] += 1;
        }
        let mut sum = 0;
        for c in counts.iter_mut() {
            let n = *c;
            *c = sum;
            sum += n;
        }
        for p in pairs.iter() {
            let b = ((p.0 >> shift) as usize) & (BUCKETS - 1);
            buf[counts[b]] = *p;
            counts[b] += 1;
        }
        std::mem::swap(pairs, &mut buf);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn equals_stable_sort() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for &(n, max) in &[
            (10usize, 100u64),
            (5000, 1 << 20),
            (5000, u64::MAX),
            (3000, 3),
        ] {
            let mut v: Vec<(u64, u32)> = (0..n)
                .map(|i| (rng.random_range(0..=max), i as u32))
                .collect();
            let mut expect = v.clone();
            expect.sort_by_key(|p| p.0);
            radix_sort_pairs(&mut v, max);
            assert_eq!(v, expect, "n={n} max={max}");
        }
    }
}

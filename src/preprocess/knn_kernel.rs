//! The inner loop of the grid kNN (`knn_grid`): squared distances from a
//! query to a run of points, those under a bound appended to a candidate
//! buffer as f64 bit patterns, in input order.
//!
//! Two implementations that give the same bits: a portable scalar loop
//! (branch-free: every distance is written, the length only moves past the
//! kept ones) and an AVX-512 one, chosen at run time where the CPU has it.
//! The scalar loop's serial length update is what keeps the compiler from
//! vectorising it; AVX-512's compress instruction does that step for 8
//! lanes at once. Written here because no crate offers a "filter by a
//! distance bound into a buffer" kernel, and `knn_grid::scan_cells`,
//! where this loop runs, was 35 % of a pinned live replay's samples
//! (`perf`, BENCHMARKS.md "Pipeline on one core"). The sums are formed in the same order in both,
//! `(dx² + dy²) + dz²`, with separate multiplies and adds (no fused
//! multiply-add), so the two agree bit for bit; the tests hold them to
//! that.
//!
//! One of two modules allowed `unsafe` (the workspace denies it elsewhere;
//! the other is `src/train/allocator.rs`): the vector kernel is a
//! `#[target_feature]` function called after run-time detection, and it
//! loads and stores through raw pointers. Each block says what it relies on.
#![allow(unsafe_code)]

/// The points a kernel reads: one array per axis (structure of arrays, so a
/// vector load takes 8 consecutive x's).
pub(super) struct Axes<'a> {
    pub x: &'a [f64],
    pub y: &'a [f64],
    pub z: &'a [f64],
}

/// Which implementation of the kernel runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Kernel {
    Scalar,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

/// How far past `len + points` a kernel may write scratch (a whole vector
/// store at the end): the buffer must be this much longer.
pub(super) const SLACK: usize = 8;

impl Kernel {
    /// The fastest kernel this CPU runs.
    pub(super) fn detect() -> Kernel {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f") {
            return Kernel::Avx512;
        }
        Kernel::Scalar
    }

    /// Appends to `buf[len..]` the bit patterns of the squared distances
    /// from `q` to `points` that are below `worst`, and returns the new
    /// length. Entries of `buf` past the returned length are scratch.
    ///
    /// # Panics
    /// If `buf` is shorter than `len + points + SLACK` or the axes differ
    /// in length.
    pub(super) fn offer(
        self,
        buf: &mut [u64],
        len: usize,
        worst: f64,
        q: &[f64; 3],
        points: Axes<'_>,
    ) -> usize {
        let n = points.x.len();
        assert!(points.y.len() == n && points.z.len() == n);
        assert!(buf.len() >= len + n + SLACK);
        match self {
            Kernel::Scalar => offer_scalar(buf, len, worst, q, points),
            // SAFETY: `detect` chose this kernel only where the CPU has
            // AVX-512F; the lengths were checked above.
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => unsafe { offer_avx512(buf, len, worst, q, points) },
        }
    }

    /// The sum of the square roots of `d2s` (f64 bit patterns), added in a
    /// fixed order both kernels follow: eight running sums, the i-th root
    /// into sum `i mod 8`, then `((s0 + s4) + (s2 + s6)) + ((s1 + s5) +
    /// (s3 + s7))`. (The outlier pass's mean of its k distances; a serial
    /// sum was a chain of k dependent adds.)
    pub(super) fn sum_sqrt(self, d2s: &[u64]) -> f64 {
        let s = match self {
            Kernel::Scalar => {
                let mut lanes = [0.0f64; 8];
                for (i, &d) in d2s.iter().enumerate() {
                    lanes[i % 8] += f64::from_bits(d).sqrt();
                }
                lanes
            }
            // SAFETY: chosen by `detect` only where the CPU has AVX-512F.
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => unsafe { sqrt_lanes_avx512(d2s) },
        };
        ((s[0] + s[4]) + (s[2] + s[6])) + ((s[1] + s[5]) + (s[3] + s[7]))
    }
}

fn offer_scalar(buf: &mut [u64], mut len: usize, worst: f64, q: &[f64; 3], p: Axes<'_>) -> usize {
    // Branch-free: a filter that rejects about half would otherwise
    // mispredict half the time.
    for ((&x, &y), &z) in p.x.iter().zip(p.y).zip(p.z) {
        let (dx, dy, dz) = (q[0] - x, q[1] - y, q[2] - z);
        let d2 = dx * dx + dy * dy + dz * dz;
        buf[len] = d2.to_bits();
        len += usize::from(d2 < worst);
    }
    len
}

/// The mask of the lanes of an 8-wide step at `i` that hold one of `n`
/// elements: all 8, or the tail's.
#[cfg(target_arch = "x86_64")]
fn lanes_from(i: usize, n: usize) -> u8 {
    if n - i >= 8 {
        0xff
    } else {
        (1u8 << (n - i)) - 1
    }
}

/// # Safety
/// The CPU must have AVX-512F; `buf.len() >= len + p.x.len() + SLACK` and
/// the three axes are equally long.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn offer_avx512(
    buf: &mut [u64],
    mut len: usize,
    worst: f64,
    q: &[f64; 3],
    p: Axes<'_>,
) -> usize {
    use std::arch::x86_64::*;
    let n = p.x.len();
    let (qx, qy, qz) = (
        _mm512_set1_pd(q[0]),
        _mm512_set1_pd(q[1]),
        _mm512_set1_pd(q[2]),
    );
    let bound = _mm512_set1_pd(worst);
    let out = buf.as_mut_ptr().cast::<f64>();
    let mut i = 0;
    while i < n {
        let lanes = lanes_from(i, n);
        // SAFETY: masked loads touch only lanes i..min(i + 8, n) of the
        // axes; the store writes buf[len..len + 8], and len ≤ len₀ + i.
        unsafe {
            let dx = _mm512_sub_pd(qx, _mm512_maskz_loadu_pd(lanes, p.x.as_ptr().add(i)));
            let dy = _mm512_sub_pd(qy, _mm512_maskz_loadu_pd(lanes, p.y.as_ptr().add(i)));
            let dz = _mm512_sub_pd(qz, _mm512_maskz_loadu_pd(lanes, p.z.as_ptr().add(i)));
            let d2 = _mm512_add_pd(
                _mm512_add_pd(_mm512_mul_pd(dx, dx), _mm512_mul_pd(dy, dy)),
                _mm512_mul_pd(dz, dz),
            );
            let keep = _mm512_mask_cmp_pd_mask::<_CMP_LT_OQ>(lanes, d2, bound);
            // The register form of compress, then a plain store: the
            // memory form is microcoded on Zen 4.
            _mm512_storeu_pd(out.add(len), _mm512_maskz_compress_pd(keep, d2));
            len += keep.count_ones() as usize;
        }
        i += 8;
    }
    len
}

/// The eight running sums of [`Kernel::sum_sqrt`].
///
/// # Safety
/// The CPU must have AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn sqrt_lanes_avx512(d2s: &[u64]) -> [f64; 8] {
    use std::arch::x86_64::*;
    let n = d2s.len();
    let mut acc = _mm512_setzero_pd();
    let mut i = 0;
    while i < n {
        let lanes = lanes_from(i, n);
        // SAFETY: the masked load touches only d2s[i..min(i + 8, n)]; the
        // lanes past the end read as +0.0, whose root adds nothing.
        let d2 = unsafe { _mm512_maskz_loadu_pd(lanes, d2s.as_ptr().add(i).cast::<f64>()) };
        acc = _mm512_add_pd(acc, _mm512_sqrt_pd(d2));
        i += 8;
    }
    let mut out = [0.0f64; 8];
    // SAFETY: `out` holds 8 f64s.
    unsafe { _mm512_storeu_pd(out.as_mut_ptr(), acc) };
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Every kernel this CPU runs gives the scalar loop's buffer, bit for
    /// bit, over lengths that cover the vector tail and bounds that keep
    /// none, some and all.
    #[test]
    fn kernels_agree_bit_for_bit() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let kernel = Kernel::detect();
        eprintln!("kernel on this CPU: {kernel:?}");
        for n in [0usize, 1, 7, 8, 9, 15, 16, 17, 63, 200] {
            let pts: Vec<[f64; 3]> = (0..n)
                .map(|_| [rng.random(), rng.random(), rng.random::<f64>() * 1e-3])
                .collect();
            let (x, y, z): (Vec<f64>, Vec<f64>, Vec<f64>) = (
                pts.iter().map(|p| p[0]).collect(),
                pts.iter().map(|p| p[1]).collect(),
                pts.iter().map(|p| p[2]).collect(),
            );
            let q = [rng.random(), rng.random(), 0.0];
            for worst in [0.0, 0.05, 0.3, f64::INFINITY] {
                let run = |k: Kernel| {
                    let start = 3; // a prefix already in the buffer stays
                    let mut buf = vec![7u64; start + n + SLACK];
                    let len = k.offer(
                        &mut buf,
                        start,
                        worst,
                        &q,
                        Axes {
                            x: &x,
                            y: &y,
                            z: &z,
                        },
                    );
                    buf.truncate(len);
                    buf
                };
                let want = run(Kernel::Scalar);
                assert_eq!(run(kernel), want, "n {n}, bound {worst}");
                // The scalar loop itself against the definition.
                let kept: Vec<u64> = pts
                    .iter()
                    .map(|p| {
                        let d = [q[0] - p[0], q[1] - p[1], q[2] - p[2]];
                        d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
                    })
                    .filter(|&d2| d2 < worst)
                    .map(f64::to_bits)
                    .collect();
                assert_eq!(want[..3], [7; 3]);
                assert_eq!(want[3..], kept[..]);
            }
        }
    }

    /// The sums of roots agree bit for bit, and the scalar one is the sum
    /// (to rounding: 1e-14 relative, n ≤ 200 terms of one sign).
    #[test]
    fn sums_of_roots_agree_bit_for_bit() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(6);
        for n in [0usize, 1, 5, 8, 9, 20, 23, 200] {
            let d2s: Vec<u64> = (0..n)
                .map(|_| (rng.random::<f64>() * 1e-3).to_bits())
                .collect();
            let scalar = Kernel::Scalar.sum_sqrt(&d2s);
            assert_eq!(
                Kernel::detect().sum_sqrt(&d2s).to_bits(),
                scalar.to_bits(),
                "n {n}"
            );
            let serial: f64 = d2s.iter().map(|&d| f64::from_bits(d).sqrt()).sum();
            assert!(
                (scalar - serial).abs() <= 1e-14 * serial,
                "n {n}: {scalar} vs {serial}"
            );
        }
    }
}

//! The inner loop of the grid kNN (`knn_grid`): squared distances from a
//! query to a run of points, those under a bound appended to a candidate
//! buffer as f64 bit patterns, in input order.
//!
//! Three implementations that give the same bits: a portable scalar loop
//! (branch-free: every distance is written, the length only moves past the
//! kept ones), an AVX-512 one and an AVX2 one, the widest the CPU has
//! chosen at run time. The scalar loop's serial length update is what
//! keeps the compiler from vectorising it; AVX-512's compress instruction
//! does that step for 8 lanes at once, and AVX2, which has no compress,
//! does it for 4 lanes with a permutation looked up from the lanes' keep
//! mask (16 entries). AVX2 is what most small x86 machines have: Intel's
//! client cores since Alder Lake and AMD's before Zen 4 lack AVX-512.
//!
//! Written here because no crate offers a "filter by a distance bound into
//! a buffer" kernel, and `knn_grid::scan_cells`, where this loop runs, was
//! 35 % of a pinned live replay's samples (`perf`, BENCHMARKS.md "Pipeline
//! on one core"). The sums are formed in the same order in all three,
//! `(dx² + dy²) + dz²`, with separate multiplies and adds (no fused
//! multiply-add), so they agree bit for bit; the tests hold every kernel
//! the CPU has to the scalar one.
//!
//! One of two modules allowed `unsafe` (the workspace denies it elsewhere;
//! the other is `src/train/allocator.rs`): the vector kernels are
//! `#[target_feature]` functions called after run-time detection, and they
//! load and store through raw pointers. Each block says what it relies on.
#![allow(unsafe_code)]

/// The points a kernel reads: one array per axis (structure of arrays, so a
/// vector load takes 4 or 8 consecutive x's).
#[derive(Clone, Copy)]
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
    #[cfg(target_arch = "x86_64")]
    Avx2,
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
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            return Kernel::Avx2;
        }
        Kernel::Scalar
    }

    /// Every kernel this CPU runs, the scalar one first (for the tests:
    /// each against the scalar twin).
    #[cfg(test)]
    pub(super) fn available() -> Vec<Kernel> {
        #[allow(unused_mut)]
        let mut all = vec![Kernel::Scalar];
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                all.push(Kernel::Avx2);
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                all.push(Kernel::Avx512);
            }
        }
        all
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
            // SAFETY: chosen only where the CPU has AVX2; lengths as above.
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => unsafe { offer_avx2(buf, len, worst, q, points) },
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
            // SAFETY: chosen only where the CPU has AVX2.
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => unsafe { sqrt_lanes_avx2(d2s) },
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

/// For each 4-bit keep mask, the 32-bit lane indices that move the kept
/// f64 lanes (two 32-bit halves each) to the front, in order; the lanes
/// after them are don't-care (0).
#[cfg(target_arch = "x86_64")]
static COMPRESS4: [[i32; 8]; 16] = {
    let mut t = [[0i32; 8]; 16];
    let mut m = 0;
    while m < 16 {
        let mut out: usize = 0;
        let mut lane: usize = 0;
        while lane < 4 {
            if m & (1 << lane) != 0 {
                t[m][2 * out] = (2 * lane) as i32;
                t[m][2 * out + 1] = (2 * lane + 1) as i32;
                out += 1;
            }
            lane += 1;
        }
        m += 1;
    }
    t
};

/// The 64-bit lane mask (all ones in a lane to load) for the 4-wide step at
/// `i` of `n` elements (`i ≤ n`): all 4, or the tail's.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn load_mask4(i: usize, n: usize) -> std::arch::x86_64::__m256i {
    use std::arch::x86_64::*;
    let left = (n - i).min(4) as i64;
    // Lane j is loaded iff j < left: (j - left) is then negative, its sign
    // bit set, which is what maskload reads.
    _mm256_sub_epi64(_mm256_set_epi64x(3, 2, 1, 0), _mm256_set1_epi64x(left))
}

/// # Safety
/// The CPU must have AVX2; `buf.len() >= len + p.x.len() + SLACK` and the
/// three axes are equally long.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn offer_avx2(
    buf: &mut [u64],
    mut len: usize,
    worst: f64,
    q: &[f64; 3],
    p: Axes<'_>,
) -> usize {
    use std::arch::x86_64::*;
    let n = p.x.len();
    let (qx, qy, qz) = (
        _mm256_set1_pd(q[0]),
        _mm256_set1_pd(q[1]),
        _mm256_set1_pd(q[2]),
    );
    let bound = _mm256_set1_pd(worst);
    let out = buf.as_mut_ptr().cast::<f64>();
    let mut i = 0;
    while i < n {
        let lanes = load_mask4(i, n);
        // SAFETY: masked loads touch only lanes i..min(i + 4, n) of the
        // axes (the others read as +0.0 and are dropped from `keep`); the
        // store writes buf[len..len + 4], and len ≤ len₀ + i; the table
        // index is a 4-bit mask.
        unsafe {
            let dx = _mm256_sub_pd(qx, _mm256_maskload_pd(p.x.as_ptr().add(i), lanes));
            let dy = _mm256_sub_pd(qy, _mm256_maskload_pd(p.y.as_ptr().add(i), lanes));
            let dz = _mm256_sub_pd(qz, _mm256_maskload_pd(p.z.as_ptr().add(i), lanes));
            let d2 = _mm256_add_pd(
                _mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dy, dy)),
                _mm256_mul_pd(dz, dz),
            );
            let below = _mm256_and_pd(
                _mm256_cmp_pd::<_CMP_LT_OQ>(d2, bound),
                _mm256_castsi256_pd(lanes),
            );
            let keep = _mm256_movemask_pd(below) as usize;
            let perm = _mm256_loadu_si256(COMPRESS4[keep].as_ptr().cast::<__m256i>());
            let packed = _mm256_permutevar8x32_ps(_mm256_castpd_ps(d2), perm);
            _mm256_storeu_pd(out.add(len), _mm256_castps_pd(packed));
            len += keep.count_ones() as usize;
        }
        i += 4;
    }
    len
}

/// The eight running sums of [`Kernel::sum_sqrt`]: sums 0–3 in one
/// register, 4–7 in another, each 8-wide step adding its two halves.
///
/// # Safety
/// The CPU must have AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn sqrt_lanes_avx2(d2s: &[u64]) -> [f64; 8] {
    use std::arch::x86_64::*;
    let n = d2s.len();
    let (mut lo, mut hi) = (_mm256_setzero_pd(), _mm256_setzero_pd());
    let base = d2s.as_ptr().cast::<f64>();
    let mut i = 0;
    while i < n {
        // SAFETY: the masked loads touch only d2s[i..min(i + 8, n)]; lanes
        // past the end read as +0.0, whose root adds nothing.
        unsafe {
            let a = _mm256_maskload_pd(base.add(i), load_mask4(i, n));
            lo = _mm256_add_pd(lo, _mm256_sqrt_pd(a));
            // A tail of at most 4 has nothing for the upper sums (and
            // `load_mask4` needs i + 4 ≤ n).
            if i + 4 < n {
                let b = _mm256_maskload_pd(base.add(i + 4), load_mask4(i + 4, n));
                hi = _mm256_add_pd(hi, _mm256_sqrt_pd(b));
            }
        }
        i += 8;
    }
    let mut out = [0.0f64; 8];
    // SAFETY: `out` holds 8 f64s.
    unsafe {
        _mm256_storeu_pd(out.as_mut_ptr(), lo);
        _mm256_storeu_pd(out.as_mut_ptr().add(4), hi);
    }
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
        eprintln!("kernels on this CPU: {:?}", Kernel::available());
        for n in [0usize, 1, 2, 3, 4, 5, 7, 8, 9, 15, 16, 17, 63, 200] {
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
                for kernel in Kernel::available() {
                    assert_eq!(run(kernel), want, "{kernel:?}, n {n}, bound {worst}");
                }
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
        for n in [0usize, 1, 3, 4, 5, 8, 9, 12, 13, 20, 23, 200] {
            let d2s: Vec<u64> = (0..n)
                .map(|_| (rng.random::<f64>() * 1e-3).to_bits())
                .collect();
            let scalar = Kernel::Scalar.sum_sqrt(&d2s);
            for kernel in Kernel::available() {
                assert_eq!(
                    kernel.sum_sqrt(&d2s).to_bits(),
                    scalar.to_bits(),
                    "{kernel:?}, n {n}"
                );
            }
            let serial: f64 = d2s.iter().map(|&d| f64::from_bits(d).sqrt()).sum();
            assert!(
                (scalar - serial).abs() <= 1e-14 * serial,
                "n {n}: {scalar} vs {serial}"
            );
        }
    }
}

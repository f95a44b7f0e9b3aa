//! Exact all-points k-nearest-neighbour distances on a uniform grid: for
//! every point of a cloud, the distances to its `k` nearest points (itself
//! included), reduced to their mean — what statistical outlier removal
//! needs.
//!
//! Hand-written because the general kd-tree query is the wrong shape for
//! this job: kiddo's `nearest_n` (k = 20, f64) costs ≈ 2.2 µs per query on
//! a 12k-point voxelised body here, and this path runs on every live frame.
//! Here every query is a point of the cloud itself, the cloud is a surface
//! of near-uniform density, and the queries can run cell by cell: points
//! are sorted by cell (radix sort), each cell looks up the point ranges of
//! its 3×3×3 block once (nine z-columns, each one contiguous slice of the
//! sorted points, found through each column's table of cell starts) and copies
//! them end to end into one scratch block, and its points scan only that
//! (one call of the distance loop per point, vectorised where the CPU
//! allows: `knn_kernel`). A point whose k-th distance is not yet inside
//! the searched block widens its own search ring by ring, and past two
//! rings (a point far from the rest) asks a kiddo kd-tree built on first
//! need; so the result is exact for any cloud and the cell size only
//! changes the speed. Each settling of the best k is a selection
//! pivoted on the bound the candidates came in under (`knn_select`).
//! kiddo is also the
//! reference in the tests. Measured: 2.7× faster than one kiddo query per
//! point on 640×400 frames (62–65 vs 172.5 ms per 8 frames, one core, with
//! the guess of the k-th distance and the tree after ring 2; 1.96× on the
//! earlier machine before them: `cargo bench --bench preprocess -- frame_640x400`).

use std::num::NonZeroUsize;
use std::sync::OnceLock;

use kiddo::{ImmutableKdTree, SquaredEuclidean};

use super::knn_kernel::{Axes, Kernel, SLACK};
use super::knn_select::select_k_smallest;
use super::radix::radix_sort_pairs;

type KdTree = ImmutableKdTree<f64, 3>;

/// The grid: points sorted by cell, their cell keys, and the geometry.
struct Grid {
    origin: [f64; 3],
    cell: f64,
    dims: [i64; 3],
    /// Points in cell order, f64, one array per axis (what the distance
    /// kernel reads; [`Grid::point`] gathers one).
    axes: [Vec<f64>; 3],
    /// Cell key of each sorted point (ascending).
    keys: Vec<u64>,
    /// First sorted position of each (x, y) column, plus one end entry.
    column_start: Vec<u32>,
    /// Per column, its first z cell and where its z table starts in
    /// `z_starts` (`columns + 1` entries, so a column's table length is
    /// the difference of two).
    z_first: Vec<u32>,
    z_table_at: Vec<u32>,
    /// Each tabled column's cells' first sorted positions, from its first
    /// to one past its last z cell: a column's z-range is then two loads.
    /// A column whose z extent is large for its point count
    /// ([`Z_TABLE_SLACK`]: a far outlier above a column's body points)
    /// has no table and searches its keys instead. (`perf`: the two binary
    /// searches were a quarter of `scan_cells`' own time on the shipped
    /// 640×400 frames, their compares mispredicting; session 32's table
    /// of every cell of the bounding box did not fit the frames whose
    /// flying pixels stretch the box to the crop's walls.)
    z_starts: Vec<u32>,
    /// Input index of each sorted point.
    order: Vec<u32>,
}

impl Grid {
    fn new(input: &[[f32; 3]], cell: f64, lo: [f64; 3], hi: [f64; 3]) -> Grid {
        // At most 2^20 cells along z and a column table of at most ~4 entries
        // per point (a far outlier can stretch the box: the cells grow, the
        // memory does not).
        let n = input.len();
        let mut cell = cell
            .max((hi[2] - lo[2]) / f64::from(1u32 << 20))
            .max(f64::MIN_POSITIVE);
        let cells_along =
            |a: usize, cell: f64| (((hi[a] - lo[a]) / cell).floor() as i64 + 1).max(1);
        while (cells_along(0, cell) as f64) * (cells_along(1, cell) as f64) > (4 * n + 4096) as f64
        {
            cell *= 1.25;
        }
        let dims = [0, 1, 2].map(|a| cells_along(a, cell));
        let grid = Grid {
            origin: lo,
            cell,
            dims,
            axes: Default::default(),
            keys: Vec::new(),
            column_start: Vec::new(),
            z_first: Vec::new(),
            z_table_at: Vec::new(),
            z_starts: Vec::new(),
            order: Vec::new(),
        };
        let mut pairs: Vec<(u64, u32)> = input
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let c = grid.cell_of(&[p[0] as f64, p[1] as f64, p[2] as f64]);
                (grid.key(c[0], c[1], c[2]), i as u32)
            })
            .collect();
        let max_key = grid.key(dims[0] - 1, dims[1] - 1, dims[2] - 1);
        radix_sort_pairs(&mut pairs, max_key);
        let axes = [0, 1, 2].map(|a| {
            pairs
                .iter()
                .map(|&(_, i)| f64::from(input[i as usize][a]))
                .collect()
        });
        let columns = (dims[0] * dims[1]) as usize;
        let mut column_start = vec![0u32; columns + 1];
        for &(key, _) in &pairs {
            column_start[(key / dims[2] as u64) as usize + 1] += 1;
        }
        for c in 0..columns {
            column_start[c + 1] += column_start[c];
        }
        let keys: Vec<u64> = pairs.iter().map(|p| p.0).collect();
        let dz = dims[2] as u64;
        // A column's z extent if it gets a table.
        let tabled = |c: usize| {
            let (s, e) = (column_start[c] as usize, column_start[c + 1] as usize);
            (s < e)
                .then(|| (keys[s] % dz, keys[e - 1] % dz))
                .filter(|(z0, z1)| z1 - z0 < (Z_TABLE_SLACK * (e - s) + Z_TABLE_SLACK) as u64)
        };
        // Sized once: grown by pushes, the per-frame table went through
        // every doubling, and the live pipeline's resident memory crept up
        // (tests/pipeline_live.rs, `resident_memory_stays_flat_over_a_long_run`).
        let entries: u64 = (0..columns)
            .filter_map(tabled)
            .map(|(z0, z1)| z1 - z0 + 2)
            .sum();
        let mut z_first = vec![0u32; columns];
        let mut z_table_at = vec![0u32; columns + 1];
        let mut z_starts: Vec<u32> = Vec::with_capacity(entries as usize);
        for c in 0..columns {
            let (s, e) = (column_start[c] as usize, column_start[c + 1] as usize);
            if let Some((z0, z1)) = tabled(c) {
                z_first[c] = z0 as u32;
                let mut p = s;
                for z in z0..=z1 + 1 {
                    while p < e && keys[p] % dz < z {
                        p += 1;
                    }
                    z_starts.push(p as u32);
                }
            }
            z_table_at[c + 1] = z_starts.len() as u32;
        }
        Grid {
            axes,
            keys,
            column_start,
            z_first,
            z_table_at,
            z_starts,
            order: pairs.iter().map(|p| p.1).collect(),
            ..grid
        }
    }

    fn cell_of(&self, p: &[f64; 3]) -> [i64; 3] {
        [0, 1, 2].map(|a| {
            (((p[a] - self.origin[a]) / self.cell).floor() as i64).clamp(0, self.dims[a] - 1)
        })
    }

    fn key(&self, x: i64, y: i64, z: i64) -> u64 {
        ((x * self.dims[1] + y) * self.dims[2] + z) as u64
    }

    /// The point at sorted position `i`.
    fn point(&self, i: usize) -> [f64; 3] {
        [self.axes[0][i], self.axes[1][i], self.axes[2][i]]
    }

    /// The points at sorted positions `r`, as the kernel reads them.
    fn axes(&self, r: std::ops::Range<usize>) -> Axes<'_> {
        Axes {
            x: &self.axes[0][r.clone()],
            y: &self.axes[1][r.clone()],
            z: &self.axes[2][r],
        }
    }

    /// Sorted positions of the points in column (x, y), cells z0..=z1
    /// (clamped to the grid; empty outside it).
    fn column(&self, x: i64, y: i64, z0: i64, z1: i64) -> std::ops::Range<usize> {
        let (z0, z1) = (z0.max(0), z1.min(self.dims[2] - 1));
        if x < 0 || y < 0 || x >= self.dims[0] || y >= self.dims[1] || z0 > z1 {
            return 0..0;
        }
        let column = (x * self.dims[1] + y) as usize;
        let (at, end) = (
            self.z_table_at[column] as usize,
            self.z_table_at[column + 1] as usize,
        );
        if at == end {
            // Empty, or no table.
            let (k0, k1) = (self.key(x, y, z0), self.key(x, y, z1));
            return self.column_searched(x, y, k0, k1);
        }
        // The table covers cells first..=first + (end − at − 2): one
        // entry per cell and one past the last.
        let first = i64::from(self.z_first[column]);
        let (a, b) = ((z0 - first).max(0), (z1 - first).min((end - at - 2) as i64));
        if a > b {
            // Where the search would land: before the column's cells or
            // after them.
            let s = self.z_starts[if z1 < first { at } else { end - 1 }] as usize;
            return s..s;
        }
        self.z_starts[at + a as usize] as usize..self.z_starts[at + b as usize + 1] as usize
    }

    /// [`Grid::column`] by binary search of the column's keys, for columns
    /// without a z table (and the tables' oracle in the tests).
    fn column_searched(&self, x: i64, y: i64, k0: u64, k1: u64) -> std::ops::Range<usize> {
        let column = (x * self.dims[1] + y) as usize;
        let (s, e) = (
            self.column_start[column] as usize,
            self.column_start[column + 1] as usize,
        );
        let start = s + self.keys[s..e].partition_point(|&k| k < k0);
        let end = start + self.keys[start..e].partition_point(|&k| k <= k1);
        start..end
    }

    /// Distance from `q` to the nearest face of the block of cells within
    /// Chebyshev radius `r` of cell `c` that still has points beyond it
    /// (infinite when the block covers the grid). Shrunk by a margin that
    /// covers the rounding of `cell_of`, so it never overstates.
    fn searched_radius(&self, q: &[f64; 3], c: &[i64; 3], r: i64) -> f64 {
        let mut g = f64::INFINITY;
        for a in 0..3 {
            if c[a] - r > 0 {
                g = g.min(q[a] - (self.origin[a] + (c[a] - r) as f64 * self.cell));
            }
            if c[a] + r < self.dims[a] - 1 {
                g = g.min(self.origin[a] + (c[a] + r + 1) as f64 * self.cell - q[a]);
            }
        }
        g - 1e-9 * (self.cell + self.origin.iter().fold(0.0f64, |m, o| m.max(o.abs())))
    }
}

/// The `k` smallest squared distances seen so far: candidates are
/// appended unsorted and cut back to the best `k` by selection after each
/// ring (cheaper than keeping a sorted list through ~100 offers). Kept as
/// the bit patterns of the non-negative f64s, which order like the values
/// and compare faster. `buf` only grows: its first `len` entries are the
/// candidates, the rest scratch that `offer_all` writes without clearing
/// (a `resize` per offer zero-filled every block first).
struct Best {
    buf: Vec<u64>,
    len: usize,
    k: usize,
    kernel: Kernel,
    /// A bound on the squared k-th distance: the k-th best after the last
    /// `settle`, or before that the bound the search started with.
    /// Candidates at or beyond it cannot enter.
    worst: f64,
}

impl Best {
    fn new(k: usize, kernel: Kernel) -> Best {
        Best {
            buf: vec![0; 4 * k],
            len: 0,
            k,
            kernel,
            worst: f64::INFINITY,
        }
    }

    /// Starts a query whose k-th distance is known to be at most `bound`.
    fn start(&mut self, bound: f64) {
        self.len = 0;
        self.worst = bound * bound;
    }

    fn candidates(&self) -> &[u64] {
        &self.buf[..self.len]
    }

    fn offer_all(&mut self, q: &[f64; 3], points: Axes<'_>) {
        self.grow_to(self.len + points.x.len() + SLACK);
        self.len = self
            .kernel
            .offer(&mut self.buf, self.len, self.worst, q, points);
    }

    /// Makes `buf` at least `n` long (it never shrinks).
    fn grow_to(&mut self, n: usize) {
        if self.buf.len() < n {
            self.buf.resize(n, 0);
        }
    }

    /// Replaces the candidates with `d2s` (bit patterns).
    fn replace(&mut self, d2s: impl ExactSizeIterator<Item = u64>) {
        self.grow_to(d2s.len());
        self.len = d2s.len();
        for (slot, d) in self.buf.iter_mut().zip(d2s) {
            *slot = d;
        }
    }

    /// Keeps the best `k` and updates `worst` (every candidate is at or
    /// under `worst`, the bound it was admitted under: the selection's
    /// first pivot comes from it).
    fn settle(&mut self) {
        if self.len > self.k {
            let kth = select_k_smallest(&mut self.buf[..self.len], self.k, self.worst);
            self.worst = f64::from_bits(kth);
            self.len = self.k;
        } else if self.len == self.k {
            self.worst =
                f64::from_bits(self.candidates().iter().copied().max().unwrap_or(u64::MAX));
        }
    }

    fn done_within(&self, radius: f64) -> bool {
        self.len >= self.k && radius > 0.0 && self.worst <= radius * radius
    }

    /// Mean of the distances. (Summed in eight lanes, `Kernel::sum_sqrt`,
    /// not ascending as Open3D's `std::accumulate` over a sorted result:
    /// the means differ in the last bits at most — the tests hold them to
    /// 1e-12 of the kd-tree's.)
    fn mean(&self) -> f64 {
        self.kernel.sum_sqrt(self.candidates()) / self.len.max(1) as f64
    }
}

/// A cell edge near the typical k-th neighbour distance, so most points
/// finish inside their 3×3×3 block. Estimated on a strided subsample:
/// thinning a cloud by `f` and asking for `k / f` neighbours gives the same
/// radius in any intrinsic dimension.
fn estimate_cell(points: &[[f32; 3]], k: usize, lo: [f64; 3], hi: [f64; 3]) -> f64 {
    let n = points.len();
    let stride = (k / 4).max(n / 16384).max(1);
    let sample: Vec<[f64; 3]> = points
        .iter()
        .step_by(stride)
        .map(|p| p.map(f64::from))
        .collect();
    let kk = k
        .div_ceil(stride)
        .clamp(2, sample.len().max(2))
        .min(sample.len());
    let probes = sample.len().min(32);
    let mut radii: Vec<f64> = (0..probes)
        .map(|j| {
            let q = sample[j * sample.len() / probes];
            let mut d: Vec<f64> = sample
                .iter()
                .map(|p| (0..3).map(|a| (q[a] - p[a]).powi(2)).sum::<f64>())
                .collect();
            let kth = kk.saturating_sub(1);
            d.select_nth_unstable_by(kth, f64::total_cmp);
            d[kth].sqrt()
        })
        .collect();
    radii.sort_by(f64::total_cmp);
    let median = radii.get(radii.len() / 2).copied().unwrap_or(0.0);
    if median > 0.0 && median.is_finite() {
        return median;
    }
    // Mostly duplicates: a cell per ~k points of the bounding box's volume.
    let extent = (0..3).fold(0.0f64, |m, a| m.max(hi[a] - lo[a]));
    if extent > 0.0 {
        extent / (n as f64 / k as f64).cbrt().max(1.0)
    } else {
        1.0
    }
}

/// For every point, the mean distance to its `k` nearest points (itself
/// included; `k` is clamped to the cloud size), exactly, in input order.
/// Runs on `threads` threads. Points must be finite.
pub(crate) fn mean_knn_distances(points: &[[f32; 3]], k: usize, threads: usize) -> Vec<f64> {
    mean_knn_distances_on(points, k, threads, Kernel::detect())
}

/// [`mean_knn_distances`] with the distance kernel chosen by the caller
/// (the tests run both).
fn mean_knn_distances_on(
    points: &[[f32; 3]],
    k: usize,
    threads: usize,
    kernel: Kernel,
) -> Vec<f64> {
    let n = points.len();
    if n == 0 {
        return Vec::new();
    }
    let k = k.clamp(1, n);
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a] as f64);
            hi[a] = hi[a].max(p[a] as f64);
        }
    }
    // 1.2 × the typical k-th distance: fastest of 0.6–1.5 on a 640×400
    // body frame (smaller cells send more points to outer rings).
    let grid = Grid::new(points, 1.2 * estimate_cell(points, k, lo, hi), lo, hi);
    // Chunks of whole cells, about equal in points.
    let threads = threads.clamp(1, n.div_ceil(2048));
    let mut bounds = vec![0usize];
    for t in 1..threads {
        let mut at = (n * t / threads).max(*bounds.last().unwrap_or(&0));
        while at < n && at > 0 && grid.keys[at] == grid.keys[at - 1] {
            at += 1;
        }
        bounds.push(at);
    }
    bounds.push(n);
    let mut sorted_out = vec![0f64; n];
    let fallback = Fallback::new();
    if let [start, _] = bounds[..] {
        // One share: on the calling thread (no spawn; on a pinned core its
        // CPU time is the caller's).
        scan_cells(&grid, &fallback, k, kernel, start, &mut sorted_out);
    } else {
        std::thread::scope(|s| {
            let mut rest: &mut [f64] = &mut sorted_out;
            for w in bounds.windows(2) {
                let (mine, tail) = rest.split_at_mut(w[1] - w[0]);
                rest = tail;
                let (grid, fallback, start) = (&grid, &fallback, w[0]);
                s.spawn(move || scan_cells(grid, fallback, k, kernel, start, mine));
            }
        });
    }
    let mut out = vec![0f64; n];
    for (pos, &i) in grid.order.iter().enumerate() {
        out[i as usize] = sorted_out[pos];
    }
    out
}

/// A column gets a z table ([`Grid`]'s `z_starts`) when its z extent in
/// cells is under this many per point plus this many: the tables then
/// hold at most about `2 · Z_TABLE_SLACK + 1` entries a point (4 bytes
/// each) and a far outlier cannot blow them up.
const Z_TABLE_SLACK: usize = 4;

/// Rings searched on the grid before a point falls back to the kd-tree.
/// On the shipped 640×400 frames ~2.5 % of the points get past ring 2; for
/// them the tree was faster than ring 3 (`frame_640x400/outliers_grid`,
/// one core: 62.0–63.0 ms at 2, 63.7–64.8 at 3, 66.7 at 4, 73–74 at 1).
const MAX_RING: i64 = 2;

/// The first scan of a point's block admits only candidates under this
/// multiple of the point before's k-th distance, so the selection that
/// follows runs on fewer than the ~55 it saw without the guess (counted
/// on the shipped 640×400 frames, k = 20; the selection was a third of
/// the pass, `perf`). A point with fewer than `k` under the guess scans
/// its block again under the proven bound, so the result stays exact. On
/// those frames a factor of 1.2 sent 9 % of the points to the second scan
/// (1.1: 22 %); 1.25 was the fastest of 1.2–1.4
/// (`frame_640x400/outliers_grid`: −7 %).
const GUESS_FACTOR: f64 = 1.25;

type Fallback = OnceLock<Option<KdTree>>;

fn nz(k: usize) -> NonZeroUsize {
    NonZeroUsize::new(k).unwrap_or(NonZeroUsize::MIN)
}

/// Means for sorted positions `start..start + out.len()` (whole cells).
fn scan_cells(
    grid: &Grid,
    fallback: &Fallback,
    k: usize,
    kernel: Kernel,
    start: usize,
    out: &mut [f64],
) {
    let mut best = Best::new(k, kernel);
    // The cell's 3×3×3 block, its nine column slices copied end to end
    // (in the order they were scanned one by one before, so the candidates
    // come in the same order): one kernel call per query instead of nine
    // short ones, each with its own tail.
    let mut block: [Vec<f64>; 3] = Default::default();
    // The point before and its k-th distance: the k-th neighbour distance
    // is 1-Lipschitz, so d_k(q) ≤ d_k(prev) + |q − prev| bounds the search
    // before it starts, and d_k(prev) · GUESS_FACTOR is a good first guess.
    let mut prev: Option<([f64; 3], f64)> = None;
    let end = start + out.len();
    let mut pos = start;
    while pos < end {
        let cell_end = pos + grid.keys[pos..end].partition_point(|&key| key == grid.keys[pos]);
        let c = grid.cell_of(&grid.point(pos));
        block.iter_mut().for_each(Vec::clear);
        for x in c[0] - 1..=c[0] + 1 {
            for y in c[1] - 1..=c[1] + 1 {
                let r = grid.column(x, y, c[2] - 1, c[2] + 1);
                for (b, a) in block.iter_mut().zip(&grid.axes) {
                    b.extend_from_slice(&a[r.clone()]);
                }
            }
        }
        let ring1 = Axes {
            x: &block[0],
            y: &block[1],
            z: &block[2],
        };
        for i in pos..cell_end {
            let q = &grid.point(i);
            let (bound, guess) = prev.map_or((f64::INFINITY, f64::INFINITY), |(p, kth)| {
                let step =
                    ((q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2)).sqrt();
                // Inflated past any rounding of the sums and roots.
                (
                    (kth + step) * (1.0 + 1e-9) + f64::MIN_POSITIVE,
                    kth * GUESS_FACTOR,
                )
            });
            // Under the guess first; with fewer than k under it the k
            // nearest may lie beyond it: again, under the bound that holds.
            for first in [guess.min(bound), bound] {
                best.start(first);
                best.offer_all(q, ring1);
                if best.len >= k || first >= bound {
                    break;
                }
            }
            best.settle();
            let mut ring = 1;
            while !best.done_within(grid.searched_radius(q, &c, ring))
                && !covers_grid(grid, &c, ring)
            {
                if ring == MAX_RING {
                    // A point far from the rest (the outliers this is run
                    // to find): rings grow as r², a tree does not. Should
                    // the tree not build, the rings go on (slow, exact).
                    let tree = fallback.get_or_init(|| {
                        let points: Vec<[f64; 3]> =
                            (0..grid.keys.len()).map(|j| grid.point(j)).collect();
                        KdTree::new_from_slice(&points).ok()
                    });
                    if let Some(tree) = tree {
                        // `worst` bounds the squared k-th distance (the
                        // k-th candidate so far, or with fewer than k the
                        // squared Lipschitz bound): a radius the tree
                        // prunes with from its first leaf. Inclusive, so
                        // the k nearest are all inside it.
                        let nn = tree
                            .query(q)
                            .nearest_n::<SquaredEuclidean<f64>>(nz(k))
                            .within(best.worst)
                            .unsorted()
                            .execute();
                        best.replace(nn.iter().map(|r| r.distance.to_bits()));
                        best.settle();
                        break;
                    }
                }
                ring += 1;
                offer_shell(grid, &mut best, q, &c, ring);
                best.settle();
            }

            out[i - start] = best.mean();
            prev = Some((*q, best.worst.sqrt()));
        }
        pos = cell_end;
    }
}

fn covers_grid(grid: &Grid, c: &[i64; 3], r: i64) -> bool {
    (0..3).all(|a| c[a] - r <= 0 && c[a] + r >= grid.dims[a] - 1)
}

/// Offers the points of the cells at Chebyshev distance exactly `r` from
/// `c`, skipping cells that lie wholly beyond the current k-th distance.
fn offer_shell(grid: &Grid, best: &mut Best, q: &[f64; 3], c: &[i64; 3], r: i64) {
    // Squared distance from q to the slab of cells i along axis a.
    let gap2 = |a: usize, i: i64| {
        let lo = grid.origin[a] + i as f64 * grid.cell;
        let d = (lo - q[a]).max(q[a] - (lo + grid.cell)).max(0.0);
        d * d
    };
    for x in c[0] - r..=c[0] + r {
        let gx = gap2(0, x);
        if gx >= best.worst {
            continue;
        }
        for y in c[1] - r..=c[1] + r {
            let gxy = gx + gap2(1, y);
            if gxy >= best.worst {
                continue;
            }
            if (x - c[0]).abs() == r || (y - c[1]).abs() == r {
                best.offer_all(q, grid.axes(grid.column(x, y, c[2] - r, c[2] + r)));
            } else {
                for z in [c[2] - r, c[2] + r] {
                    if gxy + gap2(2, z) < best.worst {
                        best.offer_all(q, grid.axes(grid.column(x, y, z, z)));
                    }
                }
            }
        }
    }
}

#[cfg(test)]
#[path = "knn_grid_tests.rs"]
mod tests;

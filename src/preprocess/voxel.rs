//! Voxel-grid downsampling with the semantics of Open3D's legacy
//! `PointCloud::VoxelDownSample`: the grid is anchored at the cloud's min
//! bound minus half a voxel, a point's voxel is
//! `floor((p - anchor) / size)` computed in f64 from the f32 input (so
//! boundary points bin exactly as Open3D bins them), and each occupied voxel
//! becomes the f64 mean of its points (colours averaged too; normals
//! averaged and re-normalised, where Open3D leaves them unnormalised).
//!
//! Differences from Open3D, on purpose:
//! - output order is ascending voxel index, lexicographic in (x, y, z);
//!   Open3D's is hash-map order;
//! - voxel indices are 64-bit, so voxels too small for Open3D's `int`
//!   grid (which it refuses) still work; only a grid over 2^62 cells per
//!   axis is refused;
//! - non-finite points are an error rather than undefined behaviour.

use super::radix::radix_sort_pairs;
use super::require_finite;
use crate::cloud::PointCloud;
use crate::{Error, Result};

/// Largest voxel index per axis we accept (keeps `floor` results exact and
/// their differences inside i64).
const MAX_CELLS: f64 = (1u64 << 62) as f64;

/// Downsamples `cloud` to one point per occupied voxel of edge
/// `voxel_size` metres. Output order: ascending (ix, iy, iz). An empty cloud
/// gives an empty cloud.
///
/// # Errors
/// - [`Error::InvalidParameter`] when `voxel_size` is not a positive finite number;
/// - [`Error::Unprocessable`] when a point is non-finite, or the grid would
///   need more than 2^62 cells along an axis.
pub fn voxel_downsample(cloud: &PointCloud, voxel_size: f64) -> Result<PointCloud> {
    if !(voxel_size.is_finite() && voxel_size > 0.0) {
        return Err(Error::invalid(
            "voxel",
            format!("voxel size must be a positive finite number, got {voxel_size}"),
        ));
    }
    cloud.check_attributes()?;
    require_finite(cloud, "voxel_downsample")?;
    let Some((lo, hi)) = cloud.bounds() else {
        return Ok(PointCloud::default());
    };
    let half = voxel_size * 0.5;
    let anchor = [
        lo[0] as f64 - half,
        lo[1] as f64 - half,
        lo[2] as f64 - half,
    ];
    let mut cells = [0u64; 3];
    for a in 0..3 {
        let extent = (hi[a] as f64 + half) - anchor[a];
        let n = (extent / voxel_size).floor();
        if n.is_nan() || n >= MAX_CELLS {
            return Err(Error::Unprocessable {
                operation: "voxel_downsample",
                message: format!(
                    "voxel size {voxel_size} over an extent of {extent} m on axis {a} needs {n:e} cells (limit 2^62)"
                ),
            });
        }
        cells[a] = n as u64 + 1;
    }
    let index = |p: &[f32; 3]| -> [u64; 3] {
        let mut k = [0u64; 3];
        for a in 0..3 {
            // Division (not multiplication by 1/size) to match Open3D bit for bit.
            // `p >= min > anchor`, and rounding is monotonic, so the quotient
            // is >= 0 and truncation (`as u64`) is floor; `f64::floor` is a
            // libm call on baseline x86-64 and costs more than the division.
            k[a] = ((p[a] as f64 - anchor[a]) / voxel_size) as u64;
        }
        k
    };
    let bits = |n: u64| 64 - n.saturating_sub(1).leading_zeros();
    let (bx, by, bz) = (bits(cells[0]), bits(cells[1]), bits(cells[2]));
    let total_cells = cells[0]
        .checked_mul(cells[1])
        .and_then(|c| c.checked_mul(cells[2]));
    match total_cells {
        // Small grid (≤ 2^21 cells or ~4 cells per point): a dense table of
        // slot numbers, indexed by the linear cell index, whose order is the
        // lexicographic order of (ix, iy, iz). No hashing, no point sort.
        Some(total)
            if cloud.len() <= u32::MAX as usize
                && total <= (1 << 21).max(4 * cloud.len() as u64) =>
        {
            let (cy, cz) = (cells[1], cells[2]);
            let mut table = vec![u32::MAX; total as usize];
            let mut keys: Vec<u64> = Vec::new();
            let slots: Vec<u32> = cloud
                .points
                .iter()
                .map(|p| {
                    let k = index(p);
                    let linear = (k[0] * cy + k[1]) * cz + k[2];
                    let entry = &mut table[linear as usize];
                    if *entry == u32::MAX {
                        *entry = keys.len() as u32;
                        keys.push(linear);
                    }
                    *entry
                })
                .collect();
            Ok(means_by_slot(cloud, &slots, &keys))
        }
        // Large grid that packs into 64 bits: radix-sort (key, index) pairs.
        _ if bx + by + bz <= 64 && cloud.len() <= u32::MAX as usize => {
            let pack = |k: [u64; 3]| -> u64 {
                let x = if by + bz >= 64 { 0 } else { k[0] << (by + bz) };
                let y = if bz >= 64 { 0 } else { k[1] << bz };
                x | y | k[2]
            };
            let mut pairs: Vec<(u64, u32)> = cloud
                .points
                .iter()
                .enumerate()
                .map(|(i, p)| (pack(index(p)), i as u32))
                .collect();
            let max_key = pairs.iter().map(|p| p.0).max().unwrap_or(0);
            radix_sort_pairs(&mut pairs, max_key);
            Ok(accumulate(cloud, pairs.into_iter()))
        }
        // Wide grid (more than 64 bits of index): sort by the triple itself.
        _ => {
            let keys: Vec<[u64; 3]> = cloud.points.iter().map(index).collect();
            let mut order: Vec<u32> = (0..cloud.len() as u32).collect();
            order.sort_by_key(|&i| keys[i as usize]);
            Ok(accumulate(
                cloud,
                order.into_iter().map(|i| (keys[i as usize], i)),
            ))
        }
    }
}

/// Means per voxel from each point's slot number (`slots[i]`) and each
/// slot's sortable key (`keys[slot]`); output in ascending key order. Sums
/// run in point order, as Open3D's do.
fn means_by_slot(cloud: &PointCloud, slots: &[u32], keys: &[u64]) -> PointCloud {
    let mut order: Vec<(u64, u32)> = keys
        .iter()
        .enumerate()
        .map(|(i, &k)| (k, i as u32))
        .collect();
    let max_key = keys.iter().copied().max().unwrap_or(0);
    radix_sort_pairs(&mut order, max_key);
    let sum_by_slot = |values: &[[f32; 3]]| -> Vec<[f64; 3]> {
        let mut acc = vec![[0f64; 3]; keys.len()];
        for (v, &slot) in values.iter().zip(slots) {
            let a = &mut acc[slot as usize];
            a[0] += v[0] as f64;
            a[1] += v[1] as f64;
            a[2] += v[2] as f64;
        }
        acc
    };
    let mut counts = vec![0u32; keys.len()];
    for &s in slots {
        counts[s as usize] += 1;
    }
    let mean = |acc: &[[f64; 3]], unit: bool| -> Vec<[f32; 3]> {
        order
            .iter()
            .map(|&(_, i)| {
                let s = acc[i as usize];
                let n = if unit {
                    let l = (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt();
                    if l > 0.0 {
                        l
                    } else {
                        1.0
                    }
                } else {
                    counts[i as usize] as f64
                };
                [(s[0] / n) as f32, (s[1] / n) as f32, (s[2] / n) as f32]
            })
            .collect()
    };
    PointCloud {
        points: mean(&sum_by_slot(&cloud.points), false),
        colors: cloud.colors.as_ref().map(|c| mean(&sum_by_slot(c), false)),
        normals: cloud.normals.as_ref().map(|n| mean(&sum_by_slot(n), true)),
    }
}

/// Averages consecutive runs of equal keys from a key-sorted stream.
fn accumulate<K: PartialEq + Copy>(
    cloud: &PointCloud,
    sorted: impl Iterator<Item = (K, u32)>,
) -> PointCloud {
    let mut out = PointCloud {
        points: Vec::new(),
        colors: cloud.colors.as_ref().map(|_| Vec::new()),
        normals: cloud.normals.as_ref().map(|_| Vec::new()),
    };
    let mut current: Option<K> = None;
    let mut sum = [0f64; 9];
    let mut count = 0usize;
    let flush = |out: &mut PointCloud, sum: &[f64; 9], count: usize| {
        let n = count as f64;
        out.points.push([
            (sum[0] / n) as f32,
            (sum[1] / n) as f32,
            (sum[2] / n) as f32,
        ]);
        if let Some(c) = out.colors.as_mut() {
            c.push([
                (sum[3] / n) as f32,
                (sum[4] / n) as f32,
                (sum[5] / n) as f32,
            ]);
        }
        if let Some(nm) = out.normals.as_mut() {
            let l = (sum[6] * sum[6] + sum[7] * sum[7] + sum[8] * sum[8]).sqrt();
            let l = if l > 0.0 { l } else { 1.0 };
            nm.push([
                (sum[6] / l) as f32,
                (sum[7] / l) as f32,
                (sum[8] / l) as f32,
            ]);
        }
    };
    for (key, i) in sorted {
        if current != Some(key) {
            if current.is_some() {
                flush(&mut out, &sum, count);
            }
            current = Some(key);
            sum = [0.0; 9];
            count = 0;
        }
        let i = i as usize;
        let p = cloud.points[i];
        sum[0] += p[0] as f64;
        sum[1] += p[1] as f64;
        sum[2] += p[2] as f64;
        if let Some(c) = &cloud.colors {
            sum[3] += c[i][0] as f64;
            sum[4] += c[i][1] as f64;
            sum[5] += c[i][2] as f64;
        }
        if let Some(nm) = &cloud.normals {
            sum[6] += nm[i][0] as f64;
            sum[7] += nm[i][1] as f64;
            sum[8] += nm[i][2] as f64;
        }
        count += 1;
    }
    if current.is_some() {
        flush(&mut out, &sum, count);
    }
    out
}

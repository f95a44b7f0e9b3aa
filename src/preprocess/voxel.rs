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
            let r = ((p[a] as f64 - anchor[a]) / voxel_size).floor();
            k[a] = r.max(0.0) as u64;
        }
        k
    };
    let bits = |n: u64| 64 - n.saturating_sub(1).leading_zeros();
    let (bx, by, bz) = (bits(cells[0]), bits(cells[1]), bits(cells[2]));
    if bx + by + bz <= 64 && cloud.len() <= u32::MAX as usize {
        // Fast path: pack (ix, iy, iz) into one u64 whose order is the
        // lexicographic order of the triple, then radix-sort.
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
    } else {
        // Wide grid (more than 64 bits of index): sort by the triple itself.
        let keys: Vec<[u64; 3]> = cloud.points.iter().map(index).collect();
        let mut order: Vec<u32> = (0..cloud.len() as u32).collect();
        order.sort_by_key(|&i| keys[i as usize]);
        Ok(accumulate(
            cloud,
            order.into_iter().map(|i| (keys[i as usize], i)),
        ))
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

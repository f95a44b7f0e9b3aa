//! Statistical outlier removal with the semantics of Open3D's
//! `PointCloud::RemoveStatisticalOutliers`:
//!
//! - each point's mean distance to its `k` nearest neighbours, the point
//!   itself included (so its zero distance counts), exact kNN in f64 from
//!   the f32 input, as Open3D's FLANN search does (on a uniform grid,
//!   `knn_grid`, ~2× faster here than a kd-tree query per point);
//! - the cloud mean and *sample* standard deviation (Bessel) of those means;
//!   means of exactly zero (points whose k neighbours all coincide with
//!   them) are left out of both sums but not of the count, as in Open3D;
//! - a point is kept iff `0 < mean_i < cloud_mean + std_ratio * std`.
//!
//! The last two rules are Open3D's quirks (exact duplicates with k copies
//! are always dropped); we keep them so our kept set equals Open3D's
//! exactly, and document them here rather than "fix" them silently.

use super::{knn_grid, require_finite};
use crate::cloud::PointCloud;
use crate::{Error, Result};

/// Parameters of [`remove_statistical_outliers`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutlierParams {
    /// Neighbours per point, the point itself included (Open3D's `nb_neighbors`).
    pub neighbors: usize,
    /// Threshold in standard deviations above the mean (Open3D's `std_ratio`).
    pub std_ratio: f64,
}

/// Removes statistical outliers; returns the kept cloud and the kept
/// indices (ascending) into `cloud`.
///
/// # Errors
/// [`Error::InvalidParameter`] for `neighbors == 0` or a non-positive
/// `std_ratio`; [`Error::Unprocessable`] for non-finite points.
pub fn remove_statistical_outliers(
    cloud: &PointCloud,
    params: OutlierParams,
) -> Result<(PointCloud, Vec<usize>)> {
    if params.neighbors == 0 {
        return Err(Error::invalid(
            "outliers",
            "neighbour count must be at least 1",
        ));
    }
    if !(params.std_ratio.is_finite() && params.std_ratio > 0.0) {
        return Err(Error::invalid(
            "outliers",
            format!(
                "std ratio must be positive and finite, got {}",
                params.std_ratio
            ),
        ));
    }
    cloud.check_attributes()?;
    require_finite(cloud, "remove_statistical_outliers")?;
    if cloud.is_empty() {
        return Ok((PointCloud::default(), Vec::new()));
    }
    let mean_dist = mean_neighbor_distances(&cloud.points, params.neighbors)?;
    let keep = select_inliers(&mean_dist, params.std_ratio);
    Ok((cloud.select(&keep), keep))
}

/// Mean distance of each point to its `k` nearest neighbours (itself
/// included), computed in parallel over the machine's cores.
fn mean_neighbor_distances(points: &[[f32; 3]], k: usize) -> Result<Vec<f64>> {
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    Ok(knn_grid::mean_knn_distances(points, k, threads))
}

/// Open3D's thresholding of the per-point mean distances (see module doc).
fn select_inliers(mean_dist: &[f64], std_ratio: f64) -> Vec<usize> {
    let valid = mean_dist.len();
    let cloud_mean = mean_dist
        .iter()
        .fold(0.0, |acc, &d| if d > 0.0 { acc + d } else { acc })
        / valid as f64;
    let sq_sum = mean_dist.iter().fold(0.0, |acc, &d| {
        acc + if d > 0.0 {
            (d - cloud_mean) * (d - cloud_mean)
        } else {
            0.0
        }
    });
    // With one point Open3D divides by zero and keeps nothing; so do we.
    let std_dev = (sq_sum / (valid as f64 - 1.0)).sqrt();
    let threshold = cloud_mean + std_ratio * std_dev;
    (0..mean_dist.len())
        .filter(|&i| mean_dist[i] > 0.0 && mean_dist[i] < threshold)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute-force twin of the kd-tree path.
    fn brute_mean(points: &[[f32; 3]], k: usize) -> Vec<f64> {
        points
            .iter()
            .map(|p| {
                let mut d: Vec<f64> = points
                    .iter()
                    .map(|q| {
                        (0..3)
                            .map(|a| (p[a] as f64 - q[a] as f64).powi(2))
                            .sum::<f64>()
                            .sqrt()
                    })
                    .collect();
                d.sort_by(f64::total_cmp);
                d[..k.min(d.len())].iter().sum::<f64>() / k.min(d.len()) as f64
            })
            .collect()
    }

    #[test]
    fn kd_tree_means_equal_brute_force() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let pts: Vec<[f32; 3]> = (0..3000)
            .map(|_| [rng.random(), rng.random(), rng.random::<f32>() * 0.1])
            .collect();
        for k in [1, 2, 8, 30] {
            let fast = mean_neighbor_distances(&pts, k).unwrap();
            let slow = brute_mean(&pts, k);
            for (a, b) in fast.iter().zip(&slow) {
                assert!((a - b).abs() <= 1e-12 * b.max(1e-12), "k={k}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn far_point_is_removed_and_edge_cases() {
        let mut pts: Vec<[f32; 3]> = (0..100)
            .map(|i| [(i % 10) as f32 * 0.1, (i / 10) as f32 * 0.1, 0.0])
            .collect();
        pts.push([50.0, 50.0, 50.0]);
        let c = PointCloud::from_points(pts);
        let p = OutlierParams {
            neighbors: 5,
            std_ratio: 2.0,
        };
        let (kept, idx) = remove_statistical_outliers(&c, p).unwrap();
        assert!(!idx.contains(&100));
        assert_eq!(kept.len(), idx.len());
        assert!(idx.len() >= 90);
        // Empty and one point.
        assert!(remove_statistical_outliers(&PointCloud::default(), p)
            .unwrap()
            .1
            .is_empty());
        let one = PointCloud::from_points(vec![[1.0, 2.0, 3.0]]);
        assert!(remove_statistical_outliers(&one, p).unwrap().1.is_empty());
        // Bad parameters and NaN.
        assert!(remove_statistical_outliers(
            &c,
            OutlierParams {
                neighbors: 0,
                std_ratio: 1.0
            }
        )
        .is_err());
        assert!(remove_statistical_outliers(
            &c,
            OutlierParams {
                neighbors: 3,
                std_ratio: -1.0
            }
        )
        .is_err());
        let nan = PointCloud::from_points(vec![[f32::NAN; 3], [0.0; 3]]);
        assert!(remove_statistical_outliers(&nan, p).is_err());
    }
}

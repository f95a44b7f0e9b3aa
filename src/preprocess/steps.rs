//! The preprocessing chain in its fixed order — non-finite removal, crop,
//! voxel downsample, outlier removal, resample, normalise — as one value
//! that the CLI, pipelines and model folders share.

use serde::{Deserialize, Serialize};

use super::{
    crop_aabb, farthest_point_sample, normalize, remove_non_finite, remove_statistical_outliers,
    resample_random, voxel_downsample, Aabb, Centering, OutlierParams, Similarity,
};
use crate::cloud::PointCloud;
use crate::Result;

/// How [`Steps`] reaches the target point count.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Resampling {
    /// Seeded random subset, padded with replacement.
    #[default]
    Random,
    /// Farthest-point sampling from point 0.
    Farthest,
}

/// Which steps run and with what parameters. `None` skips a step;
/// non-finite removal always runs.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Steps {
    /// Keep only points inside this box.
    pub crop: Option<Aabb>,
    /// Voxel edge, metres.
    pub voxel: Option<f64>,
    /// Statistical outlier removal.
    pub outliers: Option<OutlierParams>,
    /// Target point count and method.
    pub points: Option<(usize, Resampling)>,
    /// Centre and scale into the unit sphere (after resampling).
    pub normalize: Option<Centering>,
    /// Seed of the random resampling.
    pub seed: u64,
}

/// Point counts after each step, and the normalising transform.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct StepsReport {
    /// Points read.
    pub input: usize,
    /// After non-finite removal.
    pub finite: usize,
    /// After crop.
    pub cropped: usize,
    /// After voxel downsampling.
    pub voxelized: usize,
    /// After outlier removal.
    pub inliers: usize,
    /// Final count.
    pub output: usize,
    /// Transform applied by normalisation (maps sensor → normalised frame).
    pub transform: Option<Similarity>,
}

impl Steps {
    /// Runs the chain.
    ///
    /// # Errors
    /// The first step's error (bad parameter, nothing left to resample or
    /// normalise, ...).
    pub fn run(&self, cloud: &PointCloud) -> Result<(PointCloud, StepsReport)> {
        let mut report = StepsReport {
            input: cloud.len(),
            ..Default::default()
        };
        let mut c = remove_non_finite(cloud);
        report.finite = c.len();
        if let Some(b) = &self.crop {
            c = crop_aabb(&c, b);
        }
        report.cropped = c.len();
        if let Some(s) = self.voxel {
            c = voxel_downsample(&c, s)?;
        }
        report.voxelized = c.len();
        if let Some(p) = self.outliers {
            c = remove_statistical_outliers(&c, p)?.0;
        }
        report.inliers = c.len();
        if let Some((n, how)) = self.points {
            c = match how {
                Resampling::Random => resample_random(&c, n, self.seed)?,
                Resampling::Farthest => farthest_point_sample(&c, n, 0, self.seed)?,
            };
        }
        if let Some(centering) = self.normalize {
            let (n, t) = normalize(&c, centering)?;
            c = n;
            report.transform = Some(t);
        }
        report.output = c.len();
        Ok((c, report))
    }
}

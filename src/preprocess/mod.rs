//! Preprocessing every frame goes through before the encoder: non-finite
//! removal, crop, voxel downsampling and statistical outlier removal with
//! Open3D's semantics, normalisation into the unit sphere, and resampling to
//! the model's fixed point count. Each step is a plain function; [`Steps`]
//! chains them in the order the CLI and pipelines use.

mod crop;
mod finite;
mod knn_grid;
mod knn_kernel;
mod knn_select;
mod normalize;
mod outliers;
mod radix;
mod resample;
mod steps;
mod voxel;

pub use crop::{crop_aabb, Aabb};
pub use finite::remove_non_finite;
pub use normalize::{normalize, Centering, Similarity};
pub use outliers::{remove_statistical_outliers, OutlierParams};
pub use resample::{farthest_point_sample, resample_random};
pub use steps::{Resampling, Steps, StepsReport};
pub use voxel::voxel_downsample;

use crate::{Error, Result};

/// Errors unless every point is finite; names the first offender.
pub(crate) fn require_finite(
    cloud: &crate::cloud::PointCloud,
    operation: &'static str,
) -> Result<()> {
    if let Some(i) = cloud
        .points
        .iter()
        .position(|p| !p.iter().all(|c| c.is_finite()))
    {
        return Err(Error::Unprocessable {
            operation,
            message: format!(
                "point {i} is {:?}; run remove_non_finite first",
                cloud.points[i]
            ),
        });
    }
    Ok(())
}

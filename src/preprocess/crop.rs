//! Axis-aligned box crop (bounds inclusive, as Open3D's `crop`).

use crate::cloud::PointCloud;
use crate::{Error, Result};

/// An axis-aligned box, metres, in the cloud's frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    /// Lower corner.
    pub min: [f32; 3],
    /// Upper corner.
    pub max: [f32; 3],
}

impl Aabb {
    /// A validated box.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] when a bound is NaN or `min > max` on an axis.
    pub fn try_new(min: [f32; 3], max: [f32; 3]) -> Result<Aabb> {
        for a in 0..3 {
            if min[a].is_nan() || max[a].is_nan() || min[a] > max[a] {
                return Err(Error::invalid(
                    "crop",
                    format!("axis {a}: min {} must be <= max {}", min[a], max[a]),
                ));
            }
        }
        Ok(Aabb { min, max })
    }

    /// Whether `p` lies inside (inclusive).
    pub fn contains(&self, p: &[f32; 3]) -> bool {
        (0..3).all(|a| p[a] >= self.min[a] && p[a] <= self.max[a])
    }
}

/// Keeps the points inside `bounds` (inclusive), in order. NaN points are
/// never inside.
pub fn crop_aabb(cloud: &PointCloud, bounds: &Aabb) -> PointCloud {
    let keep: Vec<usize> = (0..cloud.len())
        .filter(|&i| bounds.contains(&cloud.points[i]))
        .collect();
    cloud.select(&keep)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inclusive_bounds_and_nan() {
        let c = PointCloud::from_points(vec![[0.0; 3], [1.0; 3], [1.5, 0.5, 0.5], [f32::NAN; 3]]);
        let b = Aabb::try_new([0.0; 3], [1.0; 3]).unwrap();
        assert_eq!(crop_aabb(&c, &b).points, vec![[0.0; 3], [1.0; 3]]);
        assert!(Aabb::try_new([1.0, 0.0, 0.0], [0.0, 1.0, 1.0]).is_err());
        assert!(crop_aabb(&PointCloud::default(), &b).is_empty());
    }
}

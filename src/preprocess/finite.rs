//! Removal of points with a NaN or infinite coordinate.

use crate::cloud::PointCloud;

/// Returns the cloud without points that have a non-finite coordinate, in
/// the original order, attributes kept aligned. Normals and colours are not
/// inspected (a NaN normal on a good point is kept).
pub fn remove_non_finite(cloud: &PointCloud) -> PointCloud {
    if cloud.points.iter().all(|p| p.iter().all(|c| c.is_finite())) {
        return cloud.clone();
    }
    let keep: Vec<usize> = (0..cloud.len())
        .filter(|&i| cloud.points[i].iter().all(|c| c.is_finite()))
        .collect();
    cloud.select(&keep)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drops_nan_and_inf_keeps_order() {
        let c = PointCloud::from_points(vec![
            [0.0, 0.0, 0.0],
            [f32::NAN, 0.0, 0.0],
            [1.0, f32::INFINITY, 0.0],
            [2.0, 2.0, 2.0],
        ]);
        assert_eq!(
            remove_non_finite(&c).points,
            vec![[0.0, 0.0, 0.0], [2.0, 2.0, 2.0]]
        );
        let all_nan = PointCloud::from_points(vec![[f32::NAN; 3]; 5]);
        assert!(remove_non_finite(&all_nan).is_empty());
        assert!(remove_non_finite(&PointCloud::default()).is_empty());
    }
}

//! Resampling to exactly `n` points: a seeded random subset (padded with
//! with-replacement draws when the cloud is smaller), or farthest-point
//! sampling with Open3D's `farthest_point_down_sample` rule.

use rand::seq::index;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::cloud::PointCloud;
use crate::{Error, Result};

fn check(cloud: &PointCloud, n: usize, op: &'static str) -> Result<()> {
    if n == 0 {
        return Err(Error::invalid(
            "points",
            "target point count must be at least 1",
        ));
    }
    if cloud.is_empty() {
        return Err(Error::Unprocessable {
            operation: op,
            message: format!("cannot draw {n} points from an empty cloud"),
        });
    }
    Ok(())
}

/// Exactly `n` points. When the cloud has at least `n`, a uniform random
/// subset without replacement, in input order; otherwise every point once,
/// then `n - len` uniform draws with replacement appended. Deterministic
/// for a given `seed`.
///
/// # Errors
/// [`Error::InvalidParameter`] for `n == 0`; [`Error::Unprocessable`] for
/// an empty cloud.
pub fn resample_random(cloud: &PointCloud, n: usize, seed: u64) -> Result<PointCloud> {
    check(cloud, n, "resample_random")?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let len = cloud.len();
    let idx: Vec<usize> = if len >= n {
        let mut v = index::sample(&mut rng, len, n).into_vec();
        v.sort_unstable();
        v
    } else {
        (0..len)
            .chain((0..n - len).map(|_| rng.random_range(0..len)))
            .collect()
    };
    Ok(cloud.select(&idx))
}

/// Farthest-point sampling: starts at `start`, then repeatedly takes the
/// point farthest (squared distance, f64) from all chosen so far, the first
/// such point on ties — Open3D's rule, so results match it index for index.
/// When `n` exceeds the cloud, all points come first (in FPS order) and
/// the rest is padded as in [`resample_random`].
///
/// # Errors
/// As [`resample_random`], plus `start` out of range.
pub fn farthest_point_sample(
    cloud: &PointCloud,
    n: usize,
    start: usize,
    seed: u64,
) -> Result<PointCloud> {
    check(cloud, n, "farthest_point_sample")?;
    let len = cloud.len();
    if start >= len {
        return Err(Error::invalid(
            "start",
            format!("start index {start} out of range ({len} points)"),
        ));
    }
    let pts: Vec<[f64; 3]> = cloud
        .points
        .iter()
        .map(|p| [p[0] as f64, p[1] as f64, p[2] as f64])
        .collect();
    let take = n.min(len);
    let mut chosen = Vec::with_capacity(n);
    let mut dist = vec![f64::INFINITY; len];
    let mut far = start;
    for _ in 0..take {
        chosen.push(far);
        let s = pts[far];
        let mut best = 0.0;
        for (j, p) in pts.iter().enumerate() {
            let d = (p[0] - s[0]).powi(2) + (p[1] - s[1]).powi(2) + (p[2] - s[2]).powi(2);
            if d < dist[j] {
                dist[j] = d;
            }
            if dist[j] > best {
                best = dist[j];
                far = j;
            }
        }
    }
    if n > len {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        chosen.extend((0..n - len).map(|_| rng.random_range(0..len)));
    }
    Ok(cloud.select(&chosen))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(n: usize) -> PointCloud {
        PointCloud::from_points((0..n).map(|i| [i as f32, 0.0, 0.0]).collect())
    }

    #[test]
    fn random_subset_and_padding() {
        let c = line(100);
        let s = resample_random(&c, 10, 1).unwrap();
        assert_eq!(s.len(), 10);
        let mut xs: Vec<i32> = s.points.iter().map(|p| p[0] as i32).collect();
        let sorted = xs.clone();
        xs.dedup();
        assert_eq!(xs, sorted, "subset has no repeats and keeps order");
        assert_eq!(resample_random(&c, 10, 1).unwrap(), s, "seeded");
        assert_ne!(resample_random(&c, 10, 2).unwrap(), s);
        let p = resample_random(&line(3), 8, 1).unwrap();
        assert_eq!(p.len(), 8);
        assert_eq!(&p.points[..3], &line(3).points[..]);
        assert_eq!(
            resample_random(&line(1), 4, 0).unwrap().points,
            vec![[0.0; 3]; 4]
        );
        assert!(resample_random(&PointCloud::default(), 4, 0).is_err());
        assert!(resample_random(&c, 0, 0).is_err());
    }

    #[test]
    fn fps_on_a_line_takes_ends_then_middle() {
        let s = farthest_point_sample(&line(11), 3, 0, 0).unwrap();
        assert_eq!(
            s.points,
            vec![[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [5.0, 0.0, 0.0]]
        );
        assert_eq!(farthest_point_sample(&line(2), 5, 0, 0).unwrap().len(), 5);
        assert!(farthest_point_sample(&line(2), 1, 9, 0).is_err());
    }
}

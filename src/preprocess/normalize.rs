//! Normalisation into the unit sphere: translate a centre to the origin and
//! scale so the farthest point lies at radius 1 — or, with
//! [`Centering::CentroidMetric`], translate only, keeping metres (a depth
//! sensor measures size; the unit sphere divides it away and makes the
//! scale depend on pose: arms out, body smaller). The transform is returned
//! so codes and decoded clouds map back to sensor space.

use super::require_finite;
use crate::cloud::PointCloud;
use crate::{Error, Result};

/// Which centre [`normalize`] moves to the origin.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Centering {
    /// Mean of the points (f64 accumulation).
    #[default]
    Centroid,
    /// Centre of the axis-aligned bounding box.
    BboxCenter,
    /// Mean of the points, no rescaling: the cloud keeps its metric size
    /// (scale 1). For models trained on metric clouds (#12, #13).
    CentroidMetric,
}

/// A similarity transform `p' = (p - center) * scale` (no rotation).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Similarity {
    /// Centre in the input frame, metres.
    pub center: [f64; 3],
    /// Scale factor (1 / radius).
    pub scale: f64,
}

impl Similarity {
    /// Input frame → normalised frame.
    pub fn apply(&self, p: [f32; 3]) -> [f32; 3] {
        let mut o = [0f32; 3];
        for a in 0..3 {
            o[a] = ((p[a] as f64 - self.center[a]) * self.scale) as f32;
        }
        o
    }

    /// Normalised frame → input frame.
    pub fn invert(&self, p: [f32; 3]) -> [f32; 3] {
        let mut o = [0f32; 3];
        for a in 0..3 {
            o[a] = (p[a] as f64 / self.scale + self.center[a]) as f32;
        }
        o
    }
}

/// Centres and scales `cloud` into the unit ball. Normals are unchanged
/// (a uniform scale keeps directions).
///
/// # Errors
/// [`Error::Unprocessable`] for an empty cloud, non-finite points, or a
/// cloud whose points all coincide (no scale exists).
pub fn normalize(cloud: &PointCloud, centering: Centering) -> Result<(PointCloud, Similarity)> {
    require_finite(cloud, "normalize")?;
    let Some((lo, hi)) = cloud.bounds() else {
        return Err(Error::Unprocessable {
            operation: "normalize",
            message: "empty cloud".into(),
        });
    };
    let center = match centering {
        Centering::Centroid | Centering::CentroidMetric => {
            let mut s = [0f64; 3];
            for p in &cloud.points {
                for a in 0..3 {
                    s[a] += p[a] as f64;
                }
            }
            let n = cloud.len() as f64;
            [s[0] / n, s[1] / n, s[2] / n]
        }
        Centering::BboxCenter => {
            let mut c = [0f64; 3];
            for a in 0..3 {
                c[a] = 0.5 * (lo[a] as f64 + hi[a] as f64);
            }
            c
        }
    };
    let radius = cloud
        .points
        .iter()
        .map(|p| {
            (0..3)
                .map(|a| (p[a] as f64 - center[a]).powi(2))
                .sum::<f64>()
        })
        .fold(0.0f64, f64::max)
        .sqrt();
    if radius.is_nan() || radius <= 0.0 {
        return Err(Error::Unprocessable {
            operation: "normalize",
            message: format!("all {} points coincide; no scale exists", cloud.len()),
        });
    }
    let t = Similarity {
        center,
        scale: if centering == Centering::CentroidMetric {
            1.0
        } else {
            1.0 / radius
        },
    };
    let mut out = cloud.clone();
    for p in out.points.iter_mut() {
        *p = t.apply(*p);
    }
    Ok((out, t))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unit_ball_and_round_trip() {
        let c = PointCloud::from_points(vec![[10.0, 0.0, 0.0], [12.0, 0.0, 0.0], [11.0, 3.0, 0.0]]);
        for centering in [Centering::Centroid, Centering::BboxCenter] {
            let (n, t) = normalize(&c, centering).unwrap();
            let r = n
                .points
                .iter()
                .map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt())
                .fold(0.0f32, f32::max);
            assert!((r - 1.0).abs() < 1e-6, "{r}");
            for (a, b) in n.points.iter().zip(&c.points) {
                let back = t.invert(*a);
                for k in 0..3 {
                    assert!((back[k] - b[k]).abs() < 1e-5);
                }
            }
        }
        let (n, _) = normalize(&c, Centering::Centroid).unwrap();
        let m: f32 = n.points.iter().map(|p| p[1]).sum::<f32>() / 3.0;
        assert!(m.abs() < 1e-6);
        assert!(normalize(&PointCloud::default(), Centering::Centroid).is_err());
        assert!(normalize(
            &PointCloud::from_points(vec![[1.0; 3]; 4]),
            Centering::Centroid
        )
        .is_err());
    }

    #[test]
    fn centroid_metric_translates_only() {
        // Two bodies of different size: the unit sphere makes them equal,
        // the metric normalisation keeps their size ratio (2×).
        let small =
            PointCloud::from_points(vec![[1.0, 0.0, 0.0], [1.0, 0.0, 1.7], [1.3, 0.2, 0.9]]);
        let big = PointCloud::from_points(
            small
                .points
                .iter()
                .map(|p| [2.0 * p[0], 2.0 * p[1], 2.0 * p[2]])
                .collect(),
        );
        let (a, ta) = normalize(&small, Centering::CentroidMetric).unwrap();
        let (b, tb) = normalize(&big, Centering::CentroidMetric).unwrap();
        assert_eq!((ta.scale, tb.scale), (1.0, 1.0));
        for (p, q) in a.points.iter().zip(&b.points) {
            for k in 0..3 {
                assert!((2.0 * p[k] - q[k]).abs() < 1e-5, "{p:?} {q:?}");
            }
        }
        // Centred on the centroid, distances between points unchanged.
        let m: [f32; 3] = std::array::from_fn(|k| a.points.iter().map(|p| p[k]).sum::<f32>() / 3.0);
        assert!(m.iter().all(|v| v.abs() < 1e-6), "{m:?}");
        let d = |u: [f32; 3], v: [f32; 3]| {
            ((u[0] - v[0]).powi(2) + (u[1] - v[1]).powi(2) + (u[2] - v[2]).powi(2)).sqrt()
        };
        assert!((d(a.points[0], a.points[1]) - d(small.points[0], small.points[1])).abs() < 1e-6);
        assert!(normalize(
            &PointCloud::from_points(vec![[1.0; 3]; 4]),
            Centering::CentroidMetric
        )
        .is_err());
    }
}

//! Depth images to point clouds: pinhole unprojection `x = (u − cx) z / fx`,
//! `y = (v − cy) z / fy` in the camera frame (OpenCV convention: x right,
//! y down, z forward, metres). Pixels with depth 0 (no return) are skipped.

use serde::{Deserialize, Serialize};

use super::protocol::{DepthImage, SensorInfo};
use crate::cloud::PointCloud;

/// Pinhole intrinsics and depth scale.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length x, pixels.
    pub fx: f32,
    /// Focal length y, pixels.
    pub fy: f32,
    /// Principal point x, pixels.
    pub cx: f32,
    /// Principal point y, pixels.
    pub cy: f32,
    /// Metres per depth unit.
    pub depth_scale_m: f32,
}

impl From<&SensorInfo> for Intrinsics {
    fn from(i: &SensorInfo) -> Self {
        Intrinsics {
            fx: i.fx,
            fy: i.fy,
            cx: i.cx,
            cy: i.cy,
            depth_scale_m: i.depth_scale_m,
        }
    }
}

/// Unprojects every valid pixel into `out` (cleared first; its allocation
/// is reused across frames). Points are in row-major pixel order.
pub fn unproject_into(img: &DepthImage, k: &Intrinsics, out: &mut PointCloud) {
    out.points.clear();
    out.colors = None;
    out.normals = None;
    let w = img.width as usize;
    let (ifx, ify) = (1.0 / k.fx, 1.0 / k.fy);
    // Per-column and per-row factors, so the inner loop is two multiplies.
    let xs: Vec<f32> = (0..w).map(|u| (u as f32 - k.cx) * ifx).collect();
    for (v, row) in img.depth.chunks_exact(w.max(1)).enumerate() {
        let yv = (v as f32 - k.cy) * ify;
        for (u, &d) in row.iter().enumerate() {
            if d != 0 {
                let z = d as f32 * k.depth_scale_m;
                out.points.push([xs[u] * z, yv * z, z]);
            }
        }
    }
}

/// Unprojects into a new cloud.
pub fn unproject(img: &DepthImage, k: &Intrinsics) -> PointCloud {
    let mut c = PointCloud::default();
    unproject_into(img, k, &mut c);
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unprojection_inverts_projection() {
        let k = Intrinsics {
            fx: 200.0,
            fy: 210.0,
            cx: 3.5,
            cy: 2.5,
            depth_scale_m: 0.001,
        };
        let mut depth = vec![0u16; 8 * 6];
        depth[2 * 8 + 5] = 1500;
        depth[0] = 700;
        let img = DepthImage {
            seq: 0,
            device_time_us: 0,
            width: 8,
            height: 6,
            depth,
        };
        let c = unproject(&img, &k);
        assert_eq!(c.len(), 2);
        for p in &c.points {
            // Project back: u = fx x / z + cx.
            let (u, v) = (k.fx * p[0] / p[2] + k.cx, k.fy * p[1] / p[2] + k.cy);
            assert!((u.round() - u).abs() < 1e-4 && (v.round() - v).abs() < 1e-4);
        }
        assert!((c.points[1][2] - 1.5).abs() < 1e-6);
        assert!((c.points[1][0] - (5.0 - 3.5) * 1.5 / 200.0).abs() < 1e-6);
    }
}

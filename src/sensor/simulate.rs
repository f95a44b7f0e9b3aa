//! What a simulated time-of-flight sensor sees — one implementation for
//! firmware-sim (which streams it over the serial protocol) and for
//! training on virtual scans (#13, `train::views`).
//!
//! Depth rendering: a pinhole camera looking at a triangle mesh, one ray per
//! pixel centre intersected with the first triangle it hits (triangles are
//! rasterised to find the candidate pixels, then each pixel's ray is
//! intersected with the triangle's plane exactly), followed by the noise
//! model of a time-of-flight sensor:
//!
//! - depth noise σ(z) = `noise_k · z²` (Gaussian, along the ray);
//! - missing returns when the incidence angle is grazing (|cos| below
//!   `grazing_cos`, with a linear ramp of dropout probability above it) or
//!   outside [`min_range_m`, `max_range_m`];
//! - flying pixels: a pixel on a silhouette edge (a neighbour is background
//!   or 10 cm farther) is, with probability `flying_p`, pushed to a random
//!   depth between the surface and up to 0.5 m behind it, as mixed returns do.

use nalgebra::{Matrix4, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::cloud::{PointCloud, TriangleMesh};
use crate::sensor::depth::{unproject, Intrinsics};
use crate::sensor::extrinsic::{rigid_inverse, to_row_major, transform_points};
use crate::sensor::protocol::DepthImage;

/// Camera: intrinsics and pose.
#[derive(Debug, Clone)]
pub struct Camera {
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Focal length x, pixels.
    pub fx: f64,
    /// Focal length y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// World → camera (OpenCV axes: x right, y down, z forward).
    pub camera_from_world: Matrix4<f64>,
}

impl Camera {
    /// A camera at `eye` looking at `target`, world Z up, horizontal field of view `hfov_deg`.
    pub fn look_at(
        width: usize,
        height: usize,
        hfov_deg: f64,
        eye: [f64; 3],
        target: [f64; 3],
    ) -> Camera {
        let m = crate::sensor::extrinsic::camera_from_world_look_at(eye, target);
        let fx = width as f64 / 2.0 / (hfov_deg.to_radians() / 2.0).tan();
        Camera {
            width,
            height,
            fx,
            fy: fx,
            cx: (width as f64 - 1.0) / 2.0,
            cy: (height as f64 - 1.0) / 2.0,
            camera_from_world: m,
        }
    }
}

/// Noise model parameters (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Noise {
    /// k in σ(z) = k z², 1/m.
    pub noise_k: f64,
    /// Returns vanish below this incidence cosine.
    pub grazing_cos: f64,
    /// Nearest return, metres.
    pub min_range_m: f64,
    /// Farthest return, metres.
    pub max_range_m: f64,
    /// Probability of a flying pixel at a silhouette edge.
    pub flying_p: f64,
}

impl Default for Noise {
    /// firmware-sim's defaults: a 640×400-class ToF camera at 0.5–6 m.
    fn default() -> Noise {
        Noise {
            noise_k: 0.0015,
            grazing_cos: 0.12,
            min_range_m: 0.2,
            max_range_m: 6.0,
            flying_p: 0.3,
        }
    }
}

/// Metres per depth unit of the simulated sensor.
pub const DEPTH_SCALE_M: f64 = 0.0005;

impl Camera {
    /// The intrinsics a source reports for this camera.
    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics {
            fx: self.fx as f32,
            fy: self.fy as f32,
            cx: self.cx as f32,
            cy: self.cy as f32,
            depth_scale_m: DEPTH_SCALE_M as f32,
        }
    }
}

/// One noisy view of `mesh` as the sensor reports it, unprojected and
/// moved into the world frame (the frame a pipeline's extrinsic gives):
/// [`ray_cast`], [`sensor_depth`] at [`DEPTH_SCALE_M`], unprojection,
/// world ← camera.
pub fn world_view(
    mesh: &TriangleMesh,
    cam: &Camera,
    noise: &Noise,
    rng: &mut ChaCha8Rng,
) -> PointCloud {
    let (depth, cosine) = ray_cast(mesh, cam);
    let img = DepthImage {
        seq: 0,
        device_time_us: 0,
        width: cam.width as u16,
        height: cam.height as u16,
        depth: sensor_depth(&depth, &cosine, cam, noise, DEPTH_SCALE_M, rng),
    };
    let mut c = unproject(&img, &cam.intrinsics());
    let world_from_camera = to_row_major(&rigid_inverse(&cam.camera_from_world));
    transform_points(&world_from_camera, &mut c.points);
    c
}

/// Renders exact per-pixel depth (metres, 0 = no hit) and the incidence cosine.
pub fn ray_cast(mesh: &TriangleMesh, cam: &Camera) -> (Vec<f64>, Vec<f64>) {
    let (w, h) = (cam.width, cam.height);
    let mut depth = vec![0.0f64; w * h];
    let mut cosine = vec![0.0f64; w * h];
    let m = &cam.camera_from_world;
    let pts: Vec<Vector3<f64>> = mesh
        .vertices
        .iter()
        .map(|v| {
            let p = m * nalgebra::Vector4::new(v[0] as f64, v[1] as f64, v[2] as f64, 1.0);
            Vector3::new(p.x, p.y, p.z)
        })
        .collect();
    for f in &mesh.faces {
        let (a, b, c) = (pts[f[0] as usize], pts[f[1] as usize], pts[f[2] as usize]);
        if a.z <= 1e-3 || b.z <= 1e-3 || c.z <= 1e-3 {
            continue;
        }
        let n = (b - a).cross(&(c - a));
        let nn = n.norm();
        if nn == 0.0 {
            continue;
        }
        let proj = |p: &Vector3<f64>| (cam.fx * p.x / p.z + cam.cx, cam.fy * p.y / p.z + cam.cy);
        let (pa, pb, pc) = (proj(&a), proj(&b), proj(&c));
        let minx = pa.0.min(pb.0).min(pc.0).ceil().max(0.0) as usize;
        let maxx = pa.0.max(pb.0).max(pc.0).floor().min(w as f64 - 1.0);
        let miny = pa.1.min(pb.1).min(pc.1).ceil().max(0.0) as usize;
        let maxy = pa.1.max(pb.1).max(pc.1).floor().min(h as f64 - 1.0);
        if maxx < 0.0 || maxy < 0.0 {
            continue;
        }
        let area = (pb.0 - pa.0) * (pc.1 - pa.1) - (pb.1 - pa.1) * (pc.0 - pa.0);
        if area.abs() < 1e-12 {
            continue;
        }
        let nd = n.dot(&a);
        for v in miny..=maxy as usize {
            for u in minx..=maxx as usize {
                let (x, y) = (u as f64, v as f64);
                let w0 = ((pb.0 - x) * (pc.1 - y) - (pb.1 - y) * (pc.0 - x)) / area;
                let w1 = ((pc.0 - x) * (pa.1 - y) - (pc.1 - y) * (pa.0 - x)) / area;
                if w0 < 0.0 || w1 < 0.0 || w0 + w1 > 1.0 {
                    continue;
                }
                // Exact ray–plane intersection along d = ((u−cx)/fx, (v−cy)/fy, 1).
                let d = Vector3::new((x - cam.cx) / cam.fx, (y - cam.cy) / cam.fy, 1.0);
                let den = n.dot(&d);
                if den.abs() < 1e-12 {
                    continue;
                }
                let z = nd / den;
                let i = v * w + u;
                if z > 0.0 && (depth[i] == 0.0 || z < depth[i]) {
                    depth[i] = z;
                    cosine[i] = (den / (nn * d.norm())).abs();
                }
            }
        }
    }
    (depth, cosine)
}

/// Applies the noise model and quantises to sensor units.
pub fn sensor_depth(
    depth: &[f64],
    cosine: &[f64],
    cam: &Camera,
    noise: &Noise,
    scale_m: f64,
    rng: &mut ChaCha8Rng,
) -> Vec<u16> {
    let (w, h) = (cam.width, cam.height);
    let mut out = vec![0u16; w * h];
    let gauss = |rng: &mut ChaCha8Rng| {
        // Box–Muller.
        let (u1, u2): (f64, f64) = (rng.random::<f64>().max(1e-300), rng.random());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    };
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            let z = depth[i];
            if z == 0.0 || z < noise.min_range_m || z > noise.max_range_m {
                continue;
            }
            // Grazing-angle dropout: certain below grazing_cos, ramping to none at 2×.
            let c = cosine[i];
            if c < noise.grazing_cos {
                continue;
            }
            if c < 2.0 * noise.grazing_cos
                && rng.random::<f64>() > (c - noise.grazing_cos) / noise.grazing_cos
            {
                continue;
            }
            let mut zm = z + noise.noise_k * z * z * gauss(rng);
            // Flying pixels at silhouette edges.
            let edge = [(0i64, 1i64), (1, 0), (0, -1), (-1, 0)]
                .iter()
                .any(|(du, dv)| {
                    let (uu, vv) = (u as i64 + du, v as i64 + dv);
                    if uu < 0 || vv < 0 || uu >= w as i64 || vv >= h as i64 {
                        return false;
                    }
                    let zn = depth[vv as usize * w + uu as usize];
                    zn == 0.0 || zn > z + 0.1
                });
            if edge && rng.random::<f64>() < noise.flying_p {
                zm = z + rng.random::<f64>() * 0.5;
            }
            let q = (zm / scale_m).round();
            if (1.0..65535.0).contains(&q) {
                out[i] = q as u16;
            }
        }
    }
    out
}

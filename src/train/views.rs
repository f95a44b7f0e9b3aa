//! Virtual scans for training (#13): what a depth sensor sees of a body,
//! rendered by the same simulator firmware-sim streams
//! ([`crate::sensor::simulate`]) and taken through the pipeline's own
//! preprocessing (crop, voxel, outliers), so training sees what inference
//! sees. Each body gets `per_body` views, made when the samples are loaded
//! (deterministic from the run's seed and the shape's id); a training step
//! draws one of them, then the usual N_S-point subset, rotation and
//! normalisation ([`crate::train::samples::augmented_pair`]).
//!
//! A view is either one sensor at a random azimuth (all around), distance
//! and eye height, looking at the subject's centre, or — with probability
//! `booth` — three such sensors 120° apart fused into one cloud, the layout
//! of `pipelines/booth-3-sensors.toml` turned to a random azimuth.

use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::cloud::{PointCloud, TriangleMesh};
use crate::preprocess::{Aabb, OutlierParams, Steps};
use crate::sensor::simulate::{world_view, Camera, Noise};
use crate::Result;

/// How views are made (a `[views]` table of a training config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViewsConfig {
    /// Views rendered and kept per body.
    pub per_body: usize,
    /// Sensor distance from the subject's axis, metres (uniform).
    #[serde(default = "distance")]
    pub distance_m: [f64; 2],
    /// Sensor eye height, metres, world Z (uniform).
    #[serde(default = "height")]
    pub height_m: [f64; 2],
    /// Fraction of views fused from a three-sensor booth.
    #[serde(default)]
    pub booth: f64,
    /// Image size and horizontal field of view (firmware-sim's defaults).
    #[serde(default = "image")]
    pub image: [usize; 2],
    /// Horizontal field of view, degrees.
    #[serde(default = "hfov")]
    pub hfov_deg: f64,
    /// Crop box (world frame, metres), as the shipped pipelines.
    #[serde(default = "crop_min")]
    pub crop_min: [f32; 3],
    /// See `crop_min`.
    #[serde(default = "crop_max")]
    pub crop_max: [f32; 3],
    /// Voxel edge of a single view, metres (`pipelines/replay.toml`).
    #[serde(default = "voxel")]
    pub voxel: f64,
    /// Voxel edge of a booth view (`pipelines/booth-3-sensors.toml`).
    #[serde(default = "booth_voxel")]
    pub booth_voxel: f64,
    /// Statistical outlier removal: neighbours, std ratio.
    #[serde(default = "outliers")]
    pub outliers: (usize, f64),
    /// Points kept per view (a random subset; bounds memory — the network
    /// takes N_S of them).
    #[serde(default = "max_points")]
    pub max_points: usize,
    /// Fraction of each body's views rendered in *another* body's pose
    /// (#13, session 33; its phenotype kept): the last
    /// `round(repose · per_body)` views each take the pose of a different
    /// body of the same loaded set, drawn at random. The spectral target
    /// and the ground truth stay the body's own. With a view term
    /// (`vae.view_contrast`, `vae.view_consistency`) two copies of a body
    /// then mostly show it in two poses, so matching them needs its shape,
    /// not its pose. 0 (the default) = every view in the body's own pose.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub repose: f64,
}

/// serde's `skip_serializing_if` for settings that are off at 0 (the
/// training config's weights use it too).
pub(crate) fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

fn distance() -> [f64; 2] {
    [1.8, 3.2]
}
fn height() -> [f64; 2] {
    [-0.3, 0.5]
}
fn image() -> [usize; 2] {
    [320, 240]
}
fn hfov() -> f64 {
    70.0
}
fn crop_min() -> [f32; 3] {
    [-1.0, -1.0, -1.2]
}
fn crop_max() -> [f32; 3] {
    [1.0, 1.0, 1.2]
}
fn voxel() -> f64 {
    0.01
}
fn booth_voxel() -> f64 {
    0.02
}
fn outliers() -> (usize, f64) {
    (20, 2.0)
}
fn max_points() -> usize {
    1024
}

impl ViewsConfig {
    fn steps(&self, booth: bool) -> Steps {
        Steps {
            crop: Some(Aabb {
                min: self.crop_min,
                max: self.crop_max,
            }),
            voxel: Some(if booth { self.booth_voxel } else { self.voxel }),
            outliers: Some(OutlierParams {
                neighbors: self.outliers.0,
                std_ratio: self.outliers.1,
            }),
            ..Default::default()
        }
    }

    fn camera(&self, azimuth: f64, rng: &mut ChaCha8Rng) -> Camera {
        let d = rng.random_range(self.distance_m[0]..=self.distance_m[1]);
        let h = rng.random_range(self.height_m[0]..=self.height_m[1]);
        // Azimuth 0 is the front (Anny faces −Y).
        let eye = [d * azimuth.sin(), -d * azimuth.cos(), h];
        Camera::look_at(self.image[0], self.image[1], self.hfov_deg, eye, [0.0; 3])
    }

    /// `per_body` preprocessed world-frame views of `mesh`, each at most
    /// `max_points` points; views with fewer than 32 points left are
    /// dropped (a sensor that missed the subject), so the result may be
    /// shorter — or empty.
    ///
    /// # Errors
    /// A preprocessing parameter error.
    pub fn render(&self, mesh: &TriangleMesh, seed: u64) -> Result<Vec<Vec<[f32; 3]>>> {
        self.render_each(&[mesh], seed)
    }

    /// The same views with every one in the body's own pose (`repose` 0):
    /// for what needs a view's pose to be its record's — the AE, whose
    /// completion target is the body's own surface, and the validation
    /// bodies' ground truth.
    pub fn own_pose(&self) -> ViewsConfig {
        ViewsConfig {
            repose: 0.0,
            ..self.clone()
        }
    }

    /// Views reposed ([`ViewsConfig::repose`]) per body.
    pub fn reposed_views(&self) -> usize {
        ((self.repose.clamp(0.0, 1.0) * self.per_body as f64).round() as usize).min(self.per_body)
    }

    /// For a body of a loaded set of `n` bodies (seed as [`Self::render`]'s):
    /// which of the others lends its pose to each reposed view (distinct
    /// where `n` allows), one per [`Self::reposed_views`]. Its own random
    /// stream, so the cameras of [`Self::render`] do not move.
    pub fn pose_donors(&self, body: usize, n: usize, seed: u64) -> Vec<usize> {
        let want = self.reposed_views();
        if n < 2 || want == 0 {
            return Vec::new();
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7265_706f_7365);
        let mut out: Vec<usize> = Vec::with_capacity(want);
        while out.len() < want {
            let j = rng.random_range(0..n - 1);
            let j = if j >= body { j + 1 } else { j };
            if !out.contains(&j) || out.len() + 1 >= n {
                out.push(j);
            }
        }
        out
    }

    /// [`Self::render`] with view `v` of the `per_body` rendered from
    /// `meshes[v]` (the last mesh for every later view); of one mesh,
    /// exactly `render`'s views. (The random stream runs on through each
    /// view's noise, so a view's camera depends on the meshes before it.)
    ///
    /// # Errors
    /// A preprocessing parameter error.
    pub fn render_each(&self, meshes: &[&TriangleMesh], seed: u64) -> Result<Vec<Vec<[f32; 3]>>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let noise = Noise::default();
        let mut out = Vec::with_capacity(self.per_body);
        for v in 0..self.per_body {
            let Some(mesh) = meshes.get(v).or(meshes.last()) else {
                return Ok(out);
            };
            let booth = rng.random::<f64>() < self.booth;
            let az0 = rng.random_range(0.0..std::f64::consts::TAU);
            let sensors = if booth { 3 } else { 1 };
            let mut cloud = PointCloud::default();
            for s in 0..sensors {
                let az = az0 + s as f64 * std::f64::consts::TAU / 3.0;
                let cam = self.camera(az, &mut rng);
                cloud
                    .points
                    .extend(world_view(mesh, &cam, &noise, &mut rng).points);
            }
            if cloud.points.len() < 32 {
                continue;
            }
            let (kept, _) = self.steps(booth).run(&cloud)?;
            let mut pts = kept.points;
            if pts.len() > self.max_points {
                let idx = rand::seq::index::sample(&mut rng, pts.len(), self.max_points);
                pts = idx.into_iter().map(|i| pts[i]).collect();
            }
            if pts.len() >= 32 {
                out.push(pts);
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A latitude–longitude sphere of radius `r` (outward faces).
    fn sphere(r: f32, n: usize) -> TriangleMesh {
        let mut vertices = Vec::new();
        for i in 0..=n {
            let th = std::f32::consts::PI * i as f32 / n as f32;
            for j in 0..2 * n {
                let ph = std::f32::consts::PI * j as f32 / n as f32;
                vertices.push([
                    r * th.sin() * ph.cos(),
                    r * th.sin() * ph.sin(),
                    r * th.cos(),
                ]);
            }
        }
        let at = |i: usize, j: usize| (i * 2 * n + j % (2 * n)) as u32;
        let mut faces = Vec::new();
        for i in 0..n {
            for j in 0..2 * n {
                faces.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
                faces.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
            }
        }
        TriangleMesh { vertices, faces }
    }

    fn config(per_body: usize, booth: f64) -> ViewsConfig {
        toml::from_str(&format!("per_body = {per_body}\nbooth = {booth}")).unwrap()
    }

    /// A sphere of radius 0.5 m at the origin: every view point lies near
    /// its surface (noise σ = k z² ≈ 1 cm at 2.6 m, flying pixels removed
    /// by the outlier step or kept within 0.5 m behind), on the side that
    /// faces the sensor; a booth view covers more of it than one sensor.
    #[test]
    fn views_of_a_sphere_lie_on_its_visible_surface() {
        let mesh = sphere(0.5, 48);
        let one = config(4, 0.0).render(&mesh, 1).unwrap();
        assert_eq!(one.len(), 4);
        for v in &one {
            let r: Vec<f32> = v
                .iter()
                .map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt())
                .collect();
            let near = r.iter().filter(|r| (**r - 0.5).abs() < 0.03).count();
            assert!(near as f64 > 0.95 * r.len() as f64, "{near} of {}", r.len());
        }
        let booth = config(2, 1.0).render(&mesh, 1).unwrap();
        let spread = |v: &Vec<[f32; 3]>| {
            let n = v.len() as f32;
            let m = v
                .iter()
                .fold([0.0f32; 2], |a, p| [a[0] + p[0] / n, a[1] + p[1] / n]);
            (m[0] * m[0] + m[1] * m[1]).sqrt()
        };
        // Three sensors 120° apart: the horizontal centroid is near the axis.
        for v in &booth {
            assert!(spread(v) < 0.1, "{}", spread(v));
        }
        assert!(spread(&one[0]) > 0.15, "{}", spread(&one[0]));
    }

    #[test]
    fn views_are_deterministic_per_seed() {
        let mesh = sphere(0.5, 24);
        let c = config(2, 0.5);
        assert_eq!(c.render(&mesh, 7).unwrap(), c.render(&mesh, 7).unwrap());
        assert_ne!(c.render(&mesh, 7).unwrap(), c.render(&mesh, 8).unwrap());
    }

    /// `render_each` takes view v from mesh v (the last mesh after): the
    /// first view is `render`'s of the first mesh, the later ones lie on
    /// the second mesh's surface, and the result is the same for a seed.
    #[test]
    fn render_each_takes_each_view_from_its_mesh() {
        let (small, large) = (sphere(0.4, 32), sphere(0.6, 32));
        let c = config(3, 0.0);
        let mixed = c.render_each(&[&small, &large], 5).unwrap();
        assert_eq!(mixed, c.render_each(&[&small, &large], 5).unwrap());
        assert_eq!(
            c.render_each(&[&small], 5).unwrap(),
            c.render(&small, 5).unwrap()
        );
        assert_eq!(mixed.len(), 3);
        assert_eq!(mixed[0], c.render(&small, 5).unwrap()[0]);
        let mean_r = |v: &Vec<[f32; 3]>| {
            v.iter()
                .map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt())
                .sum::<f32>()
                / v.len() as f32
        };
        assert!((mean_r(&mixed[0]) - 0.4).abs() < 0.03);
        assert!((mean_r(&mixed[1]) - 0.6).abs() < 0.03);
        assert!((mean_r(&mixed[2]) - 0.6).abs() < 0.03);
    }

    /// Pose donors: `round(repose · per_body)` of them, never the body
    /// itself, distinct while the set allows, the same for a seed; none
    /// without `repose` or without another body.
    #[test]
    fn pose_donors_are_other_bodies() {
        let mut c = config(4, 0.0);
        assert!(c.pose_donors(3, 10, 1).is_empty());
        c.repose = 0.75;
        assert_eq!(c.reposed_views(), 3);
        for body in 0..10 {
            let d = c.pose_donors(body, 10, body as u64);
            assert_eq!(d.len(), 3);
            assert!(d.iter().all(|&j| j != body && j < 10), "{d:?}");
            let mut u = d.clone();
            u.sort_unstable();
            u.dedup();
            assert_eq!(u.len(), 3, "{d:?}");
            assert_eq!(d, c.pose_donors(body, 10, body as u64));
        }
        assert_eq!(c.pose_donors(0, 2, 9), vec![1, 1, 1]);
        assert!(c.pose_donors(0, 1, 9).is_empty());
        c.repose = 1.0;
        assert_eq!(c.pose_donors(0, 50, 9).len(), 4);
        assert_eq!(c.own_pose().reposed_views(), 0);
    }
}

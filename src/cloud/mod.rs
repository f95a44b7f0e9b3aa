//! Point clouds and triangle meshes: the in-memory types every other part
//! passes around, their file formats (PLY, PCD, OBJ, OFF) and area-weighted
//! surface sampling.
//!
//! Coordinates are `f32` metres in the frame of whoever made the cloud
//! (sensor frame for live data). Optional attributes (colour, normals) are
//! either absent or exactly as long as the points.

mod atomic;
pub mod io;
pub mod obj;
pub mod off;
pub mod pcd;
pub mod ply;
pub mod render;
mod sample;
pub mod self_intersection;

pub use atomic::write_atomically;
pub use io::{read_cloud, read_mesh, write_cloud, write_mesh, CloudFormat};
pub use sample::sample_surface;
pub use self_intersection::self_intersecting_triangles;

/// A point cloud: xyz positions with optional per-point colour and normals.
///
/// Invariant: `colors` and `normals`, when present, have `points.len()`
/// entries. Points may be non-finite until [`crate::preprocess::remove_non_finite`]
/// has run; duplicates are allowed.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    /// Positions, metres.
    pub points: Vec<[f32; 3]>,
    /// RGB colour in `[0, 1]`, if known.
    pub colors: Option<Vec<[f32; 3]>>,
    /// Unit normals, if known.
    pub normals: Option<Vec<[f32; 3]>>,
}

impl PointCloud {
    /// A cloud of bare positions.
    pub fn from_points(points: Vec<[f32; 3]>) -> Self {
        PointCloud {
            points,
            colors: None,
            normals: None,
        }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when there are no points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Keeps the points (and their attributes) at `indices`, in that order.
    ///
    /// # Panics
    /// If an index is out of range (indices come from our own code).
    pub fn select(&self, indices: &[usize]) -> PointCloud {
        let pick = |v: &Vec<[f32; 3]>| indices.iter().map(|&i| v[i]).collect::<Vec<_>>();
        PointCloud {
            points: pick(&self.points),
            colors: self.colors.as_ref().map(pick),
            normals: self.normals.as_ref().map(pick),
        }
    }

    /// Checks the attribute-length invariant.
    pub fn check_attributes(&self) -> crate::Result<()> {
        for (name, attr) in [("colors", &self.colors), ("normals", &self.normals)] {
            if let Some(a) = attr {
                if a.len() != self.points.len() {
                    return Err(crate::Error::Unprocessable {
                        operation: "point cloud",
                        message: format!(
                            "{name} has {} entries for {} points",
                            a.len(),
                            self.points.len()
                        ),
                    });
                }
            }
        }
        Ok(())
    }

    /// Axis-aligned bounds `(min, max)` over finite points, or `None` when
    /// there are none.
    pub fn bounds(&self) -> Option<([f32; 3], [f32; 3])> {
        let mut it = self
            .points
            .iter()
            .filter(|p| p.iter().all(|c| c.is_finite()));
        let first = *it.next()?;
        let (mut lo, mut hi) = (first, first);
        for p in it {
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        Some((lo, hi))
    }
}

/// A triangle mesh: vertices and counter-clockwise triangles indexing them.
///
/// Invariant (checked by [`TriangleMesh::validate`], which every reader
/// calls): every index is `< vertices.len()`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TriangleMesh {
    /// Vertex positions.
    pub vertices: Vec<[f32; 3]>,
    /// Triangles as vertex indices.
    pub faces: Vec<[u32; 3]>,
}

impl TriangleMesh {
    /// Checks that every face index is in range.
    ///
    /// # Errors
    /// [`crate::Error::Parse`] naming `path` and the first bad face.
    pub fn validate(&self, path: &std::path::Path) -> crate::Result<()> {
        let n = self.vertices.len();
        for (i, f) in self.faces.iter().enumerate() {
            if let Some(&bad) = f.iter().find(|&&v| v as usize >= n) {
                return Err(crate::Error::parse(
                    path,
                    crate::error::Location::Element {
                        kind: "face",
                        index: i,
                    },
                    format!("vertex index {bad} out of range (mesh has {n} vertices)"),
                ));
            }
        }
        Ok(())
    }

    /// Total surface area (f64 accumulation).
    pub fn area(&self) -> f64 {
        self.faces.iter().map(|f| triangle_area(self, f)).sum()
    }

    /// Pairs `(i, j)`, `i < j`, of faces that share no vertex and cross
    /// (Open3D's `get_self_intersecting_triangles`); see [`self_intersection`].
    pub fn self_intersecting_triangles(&self) -> Vec<(u32, u32)> {
        let v: Vec<[f64; 3]> = self.vertices.iter().map(|p| p.map(f64::from)).collect();
        self_intersecting_triangles(&v, &self.faces)
    }
}

pub(crate) fn triangle_area(mesh: &TriangleMesh, f: &[u32; 3]) -> f64 {
    let p = |i: u32| {
        let v = mesh.vertices[i as usize];
        [v[0] as f64, v[1] as f64, v[2] as f64]
    };
    let (a, b, c) = (p(f[0]), p(f[1]), p(f[2]));
    let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
    let cx = u[1] * v[2] - u[2] * v[1];
    let cy = u[2] * v[0] - u[0] * v[2];
    let cz = u[0] * v[1] - u[1] * v[0];
    0.5 * (cx * cx + cy * cy + cz * cz).sqrt()
}

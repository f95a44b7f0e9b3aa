//! The Anny parametric human body (CC0 MakeHuman assets, Apache-2.0 code
//! origin; see `assets/anny/LICENSE-NOTES.md`): phenotype β ∈ \[0, 1\]⁶ →
//! rest mesh → posed mesh by forward kinematics and linear blend skinning,
//! following `assets/anny/FORWARD.md` section by section, in f64.
//!
//! A port of anny's forward pass (anny, Copyright (C) 2025 NAVER Corporation,
//! Apache-2.0) to Rust. It lives outside `train` because the firmware
//! simulator renders posed bodies too, and neither should link the ML stack.

pub mod collision;
mod forward;
mod phenotype;
mod pose;
mod tensors;

use std::path::{Path, PathBuf};

use nalgebra::Matrix3;

pub use forward::{BodyOutput, RestState};
pub use phenotype::sample_phenotype;
pub use pose::{
    euler_xyz_deg, sample_pose, sample_pose_without_crossings, BodyFrame, BodySequence, Pose,
    PoseDraw, PoseSpec, MAX_POSE_DRAWS, POSE_SAMPLER_VERSION,
};

use crate::cloud::TriangleMesh;
use crate::error::Location;
use crate::{Error, Result};

/// Phenotype labels, in the order of a phenotype vector.
pub const PHENOTYPE_LABELS: [&str; 6] =
    ["gender", "age", "muscle", "weight", "height", "proportions"];

/// The committed model file, relative to the repository root. Loading this
/// path reads the copy built into the binary ([`EMBEDDED_MODEL`]), so the
/// binary finds its body model wherever it runs (#14); any other path is
/// read from disk.
pub const DEFAULT_MODEL_PATH: &str = "assets/anny/anny_anny_notoes_collapse10pc_f32.safetensors";

/// The committed model, embedded at build time (3.3 MB).
pub const EMBEDDED_MODEL: &[u8] =
    include_bytes!("../../assets/anny/anny_anny_notoes_collapse10pc_f32.safetensors");

/// A phenotype β: gender, age, muscle, weight, height, proportions, each
/// nominally in [0, 1] (age down to −1/3 for newborns); clamped by the model.
pub type Phenotype = [f64; 6];

/// The loaded Anny model (FORWARD.md §2). Sizes: V vertices, F faces, J
/// bones, C compact shape coefficients, K phenotype blendshapes.
#[derive(Debug, Clone)]
pub struct BodyModel {
    pub(crate) template_vertices: Vec<[f64; 3]>,
    /// C × V × 3.
    pub(crate) blendshapes: Vec<f64>,
    /// K × 26, 0/1.
    pub(crate) mask: Vec<f64>,
    /// K × C.
    pub(crate) projection: Vec<f64>,
    pub(crate) template_bone_heads: Vec<[f64; 3]>,
    /// C × J × 3.
    pub(crate) bone_heads_blendshapes: Vec<f64>,
    /// J × 9.
    pub(crate) orient_template: Vec<f64>,
    /// C × J × 9.
    pub(crate) orient_blendshapes: Vec<f64>,
    pub(crate) reference_orientations: Vec<Matrix3<f64>>,
    pub(crate) vertex_bones: Vec<[u32; 9]>,
    pub(crate) vertex_weights: Vec<[f64; 9]>,
    pub(crate) parents: Vec<Option<usize>>,
    pub(crate) faces: Vec<[u32; 3]>,
    pub(crate) bone_labels: Vec<String>,
    pub(crate) n_coeffs: usize,
    pub(crate) n_blend: usize,
    /// Where it was loaded from.
    pub path: PathBuf,
}

impl BodyModel {
    /// Loads the exported model (FORWARD.md §2).
    ///
    /// # Errors
    /// [`Error::Io`] or [`Error::Parse`] naming the file and the tensor
    /// that is missing or has the wrong shape or type.
    pub fn load(path: &Path) -> Result<BodyModel> {
        if path == Path::new(DEFAULT_MODEL_PATH) {
            return BodyModel::from_bytes(path, EMBEDDED_MODEL);
        }
        let bytes = crate::cloud::io::read_input(path, crate::cloud::io::MAX_INPUT_BYTES)?;
        BodyModel::from_bytes(path, &bytes)
    }

    /// Parses an exported model from memory; `path` names it in errors.
    ///
    /// # Errors
    /// As [`BodyModel::load`], without the I/O.
    pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<BodyModel> {
        let meta = tensors::metadata(path, bytes)?;
        let t = tensors::TensorFile::parse(path, bytes)?;
        let bad = |m: String| Error::parse(path, Location::Header, m);
        let v = t.shape("template_vertices")?.first().copied().unwrap_or(0);
        let j = t
            .shape("template_bone_heads")?
            .first()
            .copied()
            .unwrap_or(0);
        let c = t.shape("blendshapes")?.first().copied().unwrap_or(0);
        let k = t
            .shape("phenotype_blendshape_projection")?
            .first()
            .copied()
            .unwrap_or(0);
        let f = t.shape("faces")?.first().copied().unwrap_or(0);
        let triples = |x: Vec<f64>| {
            x.chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect::<Vec<_>>()
        };
        let template_vertices = triples(t.f64s("template_vertices", &[v, 3])?);
        let reference: Vec<Matrix3<f64>> = t
            .f64s("reference_bone_orientations", &[j, 3, 3])?
            .chunks_exact(9)
            .map(Matrix3::from_row_slice)
            .collect();
        let bones = t.i64s("vertex_bone_indices", &[v, 9])?;
        if let Some(b) = bones.iter().find(|&&b| b < 0 || b as usize >= j) {
            return Err(bad(format!(
                "vertex_bone_indices holds {b}, outside 0..{j}"
            )));
        }
        let vertex_bones = bones
            .chunks_exact(9)
            .map(|c| std::array::from_fn(|i| c[i] as u32))
            .collect();
        let vertex_weights = t
            .f64s("vertex_bone_weights", &[v, 9])?
            .chunks_exact(9)
            .map(|c| std::array::from_fn(|i| c[i]))
            .collect();
        let parents_raw = if t.has("bone_parents") {
            t.i64s("bone_parents", &[j])?
        } else {
            let mut p = t.i64s("kinematic_chain_indices", &[4, j])?[3 * j..].to_vec();
            if let Some(r) = p.first_mut() {
                *r = -1;
            }
            p
        };
        let mut parents = Vec::with_capacity(j);
        for (i, &p) in parents_raw.iter().enumerate() {
            parents.push(match (i, p) {
                (0, p) if p < 0 => None,
                (i, p) if p >= 0 && (p as usize) < i => Some(p as usize),
                _ => {
                    return Err(bad(format!(
                        "bone {i} has parent {p}: bones must follow their parents"
                    )))
                }
            });
        }
        let faces_raw = t.i64s("faces", &[f, 3])?;
        if let Some(x) = faces_raw.iter().find(|&&x| x < 0 || x as usize >= v) {
            return Err(bad(format!("faces holds vertex index {x}, outside 0..{v}")));
        }
        let faces = faces_raw
            .chunks_exact(3)
            .map(|c| [c[0] as u32, c[1] as u32, c[2] as u32])
            .collect();
        let bone_labels: Vec<String> = match meta.get("bone_labels") {
            Some(s) => {
                serde_json::from_str(s).map_err(|e| bad(format!("metadata bone_labels: {e}")))?
            }
            None => (0..j).map(|i| format!("bone{i}")).collect(),
        };
        if bone_labels.len() != j {
            return Err(bad(format!(
                "{} bone labels for {j} bones",
                bone_labels.len()
            )));
        }
        Ok(BodyModel {
            template_vertices,
            blendshapes: t.f64s("blendshapes", &[c, v, 3])?,
            mask: t.f64s("stacked_phenotype_blend_shapes_mask", &[k, 26])?,
            projection: t.f64s("phenotype_blendshape_projection", &[k, c])?,
            template_bone_heads: triples(t.f64s("template_bone_heads", &[j, 3])?),
            bone_heads_blendshapes: t.f64s("bone_heads_blendshapes", &[c, j, 3])?,
            orient_template: t.f64s("bone_template_orientation_matrices", &[j, 3, 3])?,
            orient_blendshapes: t.f64s("bone_orientation_blendshapes", &[c, j, 3, 3])?,
            reference_orientations: reference,
            vertex_bones,
            vertex_weights,
            parents,
            faces,
            bone_labels,
            n_coeffs: c,
            n_blend: k,
            path: path.to_path_buf(),
        })
    }

    /// Number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.template_vertices.len()
    }

    /// Number of bones.
    pub fn bone_count(&self) -> usize {
        self.parents.len()
    }

    /// Bone labels in index order (`root`, `pelvis.L`, ...).
    pub fn bone_labels(&self) -> &[String] {
        &self.bone_labels
    }

    /// Index of a bone by label.
    pub fn bone_index(&self, label: &str) -> Option<usize> {
        self.bone_labels.iter().position(|l| l == label)
    }

    /// Parent of each bone (`None` for the root).
    pub fn parents(&self) -> &[Option<usize>] {
        &self.parents
    }

    /// Triangles (counter-clockwise seen from outside).
    pub fn faces(&self) -> &[[u32; 3]] {
        &self.faces
    }

    /// A mesh of the model's topology with the given vertices.
    pub fn mesh(&self, vertices: &[[f64; 3]]) -> TriangleMesh {
        TriangleMesh {
            vertices: vertices
                .iter()
                .map(|v| [v[0] as f32, v[1] as f32, v[2] as f32])
                .collect(),
            faces: self.faces.clone(),
        }
    }
}

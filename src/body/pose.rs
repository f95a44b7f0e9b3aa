//! Poses (FORWARD.md §5, §7): per-bone "local-ref" deltas, authored as
//! bone-local Euler angles (E = Rx Ry Rz, D = U E Uᵀ, eq. 7.1); a seeded
//! sampler of plausible articulations (§7.4's table of major joints and
//! limits); and a file format for shape-and-pose sequences.
//!
//! Sequence files are JSON or TOML (by extension):
//!
//! ```toml
//! version = 1
//! [[frames]]
//! label = "person-a"
//! phenotype = [0.0, 0.8, 0.5, 0.5, 0.5, 0.3]
//! [frames.pose]
//! root_euler_deg = [0.0, 0.0, 90.0]
//! root_translation = [0.0, 0.0, 0.0]
//! bones = { "upperarm01.L" = [60.0, 0.0, 10.0], "lowerleg01.R" = [45.0, 0.0, 0.0] }
//! ```

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::{Matrix3, Matrix4, Rotation3, Vector3};
use rand::Rng;
use serde::{Deserialize, Serialize};

use super::collision::CollisionCheck;
use super::{BodyModel, BodyOutput, Phenotype, RestState};
use crate::error::Location;
use crate::{Error, Result};

/// Version of the pose sampler; datasets record it. 1: the §7.4 table.
/// 2: the same draws, redrawn while the body crosses itself
/// ([`sample_pose_without_crossings`]).
pub const POSE_SAMPLER_VERSION: u32 = 2;

/// Draws [`sample_pose_without_crossings`] makes before it settles for the
/// reference pose.
pub const MAX_POSE_DRAWS: usize = 16;

/// Per-bone pose deltas Δ_j (4×4, top 3×4 used), one per bone.
#[derive(Debug, Clone, PartialEq)]
pub struct Pose {
    /// Δ_j in "local-ref" form (world-aligned axes of the parent).
    pub deltas: Vec<Matrix4<f64>>,
}

/// E = Rx(x) Ry(y) Rz(z), degrees.
pub fn euler_xyz_deg(e: [f64; 3]) -> Matrix3<f64> {
    let r = |axis: Vector3<f64>, deg: f64| {
        *Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), deg.to_radians()).matrix()
    };
    r(Vector3::x(), e[0]) * r(Vector3::y(), e[1]) * r(Vector3::z(), e[2])
}

impl Pose {
    /// The reference pose (every Δ = I).
    pub fn identity(bones: usize) -> Pose {
        Pose {
            deltas: vec![Matrix4::identity(); bones],
        }
    }

    /// Sets bone `j` from bone-local Euler angles (eq. 7.1). For the root
    /// (U_0 = I) these are world angles.
    pub fn set_local_euler(&mut self, model: &BodyModel, j: usize, euler_deg: [f64; 3]) {
        let u = &model.reference_orientations[j];
        let d = u * euler_xyz_deg(euler_deg) * u.transpose();
        self.deltas[j].fixed_view_mut::<3, 3>(0, 0).copy_from(&d);
    }

    /// Sets the root's world translation d_0.
    pub fn set_root_translation(&mut self, t: [f64; 3]) {
        self.deltas[0]
            .fixed_view_mut::<3, 1>(0, 3)
            .copy_from(&Vector3::new(t[0], t[1], t[2]));
    }
}

/// A pose as people write it: root world rotation and translation plus
/// bone-local Euler angles (degrees) for the bones that move.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseSpec {
    /// Root rotation, Rx Ry Rz world angles, degrees. Default 0.
    #[serde(default)]
    pub root_euler_deg: [f64; 3],
    /// Root (pelvis centre) world position, metres. Default 0.
    #[serde(default)]
    pub root_translation: [f64; 3],
    /// Bone label → bone-local Euler angles (x, y, z), degrees.
    #[serde(default)]
    pub bones: BTreeMap<String, [f64; 3]>,
}

impl PoseSpec {
    /// The spec of per-bone bone-local angles (as [`sample_pose`] returns
    /// them): the bones that move, by label; root at identity.
    pub fn from_angles(model: &BodyModel, angles: &[[f64; 3]]) -> PoseSpec {
        let bones = angles
            .iter()
            .enumerate()
            .filter(|(_, a)| a.iter().any(|&x| x != 0.0))
            .filter_map(|(j, a)| Some((model.bone_labels().get(j)?.clone(), *a)))
            .collect();
        PoseSpec {
            bones,
            ..Default::default()
        }
    }

    /// Builds the model's deltas.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for an unknown bone label or a non-finite angle.
    pub fn to_pose(&self, model: &BodyModel) -> Result<Pose> {
        let mut pose = Pose::identity(model.bone_count());
        let finite = |v: &[f64; 3]| v.iter().all(|x| x.is_finite());
        if !finite(&self.root_euler_deg) || !finite(&self.root_translation) {
            return Err(Error::invalid(
                "pose",
                "root rotation/translation must be finite",
            ));
        }
        pose.set_local_euler(model, 0, self.root_euler_deg);
        pose.set_root_translation(self.root_translation);
        for (label, e) in &self.bones {
            let j = model
                .bone_index(label)
                .ok_or_else(|| Error::invalid("pose", format!("unknown bone `{label}`")))?;
            if j == 0 {
                return Err(Error::invalid(
                    "pose",
                    "set the root with root_euler_deg, not bones.root",
                ));
            }
            if !finite(e) {
                return Err(Error::invalid(
                    "pose",
                    format!("bone `{label}`: angles must be finite"),
                ));
            }
            pose.set_local_euler(model, j, *e);
        }
        Ok(pose)
    }
}

/// §7.4: (bone base name, x range, y range, z range), degrees, for .L bones;
/// .R bones use the same x range and negated y and z ranges.
/// An angle range, degrees.
type Range = [f64; 2];

const LIMITS: &[(&str, Range, Range, Range)] = &[
    ("spine05", [-6.0, 12.0], [-6.0, 6.0], [-6.0, 6.0]),
    ("spine04", [-6.0, 12.0], [-6.0, 6.0], [-6.0, 6.0]),
    ("spine03", [-6.0, 12.0], [-6.0, 6.0], [-6.0, 6.0]),
    ("spine02", [-6.0, 12.0], [-6.0, 6.0], [-6.0, 6.0]),
    ("spine01", [-6.0, 12.0], [-6.0, 6.0], [-6.0, 6.0]),
    ("neck01", [-10.0, 12.0], [-15.0, 15.0], [-8.0, 8.0]),
    ("neck02", [-10.0, 12.0], [-15.0, 15.0], [-8.0, 8.0]),
    ("neck03", [-10.0, 12.0], [-15.0, 15.0], [-8.0, 8.0]),
    ("head", [-15.0, 15.0], [-20.0, 20.0], [-10.0, 10.0]),
    ("clavicle", [-10.0, 10.0], [0.0, 0.0], [-5.0, 15.0]),
    ("shoulder01", [-5.0, 5.0], [0.0, 0.0], [-5.0, 5.0]),
    ("upperarm01", [-40.0, 90.0], [-40.0, 40.0], [-25.0, 80.0]),
    ("upperarm02", [0.0, 0.0], [-20.0, 20.0], [0.0, 0.0]),
    ("lowerarm01", [-30.0, 100.0], [0.0, 0.0], [0.0, 0.0]),
    ("lowerarm02", [0.0, 0.0], [-45.0, 45.0], [0.0, 0.0]),
    ("wrist", [-45.0, 45.0], [0.0, 0.0], [-20.0, 20.0]),
    ("upperleg01", [-90.0, 20.0], [-30.0, 30.0], [-40.0, 15.0]),
    ("upperleg02", [0.0, 0.0], [-15.0, 15.0], [0.0, 0.0]),
    ("lowerleg01", [0.0, 110.0], [0.0, 0.0], [0.0, 0.0]),
    ("lowerleg02", [0.0, 0.0], [-10.0, 10.0], [0.0, 0.0]),
    ("foot", [-20.0, 35.0], [0.0, 0.0], [-15.0, 15.0]),
];

/// Draws a plausible articulation (FORWARD.md §7.4): independent uniform
/// bone-local angles within the table's limits for the major joints, each
/// multiplied by `amplitude` ∈ [0, 1] (1 = the full table; smaller values
/// shrink every range towards the reference pose). Root, pelvis, toes,
/// fingers and eyes stay at identity. Returns the pose and, per bone, the
/// angles drawn (ground truth for datasets).
pub fn sample_pose<R: Rng + ?Sized>(
    model: &BodyModel,
    rng: &mut R,
    amplitude: f64,
) -> (Pose, Vec<[f64; 3]>) {
    let mut pose = Pose::identity(model.bone_count());
    let mut angles = vec![[0.0; 3]; model.bone_count()];
    let amplitude = amplitude.clamp(0.0, 1.0);
    for &(base, x, y, z) in LIMITS {
        for side in ["", ".L", ".R"] {
            let Some(j) = model.bone_index(&format!("{base}{side}")) else {
                continue;
            };
            let mut draw = |r: [f64; 2]| {
                let v = if r[0] < r[1] {
                    rng.random_range(r[0]..r[1])
                } else {
                    r[0]
                };
                v * amplitude
            };
            let mut e = [draw(x), draw(y), draw(z)];
            if side == ".R" {
                e[1] = -e[1];
                e[2] = -e[2];
            }
            pose.set_local_euler(model, j, e);
            angles[j] = e;
        }
    }
    (pose, angles)
}

/// What [`sample_pose_without_crossings`] settled on.
#[derive(Debug, Clone)]
pub struct PoseDraw {
    /// The pose.
    pub pose: Pose,
    /// Per bone, the bone-local angles (degrees); all zero for the fallback.
    pub angles: Vec<[f64; 3]>,
    /// Draws made, this one included (1 = the first was accepted);
    /// `MAX_POSE_DRAWS + 1` when every draw crossed and the reference
    /// pose was taken.
    pub draws: usize,
    /// The posed body.
    pub body: BodyOutput,
}

/// [`sample_pose`] for body `rest`, redrawn while the posed body crosses
/// itself (see [`super::collision`]): after every four rejected draws the
/// amplitude shrinks by a quarter, and after [`MAX_POSE_DRAWS`] the
/// reference pose (which never crosses, by definition) is taken. The first
/// draw is exactly [`sample_pose`]'s, so bodies that did not cross keep
/// their pose of sampler version 1.
pub fn sample_pose_without_crossings<R: Rng + ?Sized>(
    model: &BodyModel,
    check: &CollisionCheck,
    rest: &RestState,
    rng: &mut R,
    amplitude: f64,
) -> PoseDraw {
    let reference = model.pose(rest.clone(), &Pose::identity(model.bone_count()));
    let at_rest = check.reference_crossings(&reference.vertices);
    let mut amplitude = amplitude;
    for draw in 1..=MAX_POSE_DRAWS {
        let (pose, angles) = sample_pose(model, rng, amplitude);
        let body = model.pose(rest.clone(), &pose);
        if check.crossings_beyond(&at_rest, &body.vertices).is_empty() {
            return PoseDraw {
                pose,
                angles,
                draws: draw,
                body,
            };
        }
        if draw % 4 == 0 {
            amplitude *= 0.75;
        }
    }
    PoseDraw {
        pose: Pose::identity(model.bone_count()),
        angles: vec![[0.0; 3]; model.bone_count()],
        draws: MAX_POSE_DRAWS + 1,
        body: reference,
    }
}

/// One frame of a body sequence: who, and how they stand.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodyFrame {
    /// Free label (a person's id, for ground truth).
    #[serde(default)]
    pub label: String,
    /// Phenotype β.
    pub phenotype: Phenotype,
    /// Pose.
    #[serde(default)]
    pub pose: PoseSpec,
}

/// A scripted sequence of shapes and poses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodySequence {
    /// Format version (1).
    pub version: u32,
    /// Frames in order.
    pub frames: Vec<BodyFrame>,
}

impl BodySequence {
    /// Reads a `.json` or `.toml` sequence file.
    ///
    /// # Errors
    /// [`Error::Io`]; [`Error::Parse`] with the line of a syntax error or
    /// unknown key; [`Error::UnsupportedFormat`] for another extension or version.
    pub fn load(path: &Path) -> Result<BodySequence> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
        let seq: BodySequence = match ext {
            "json" => serde_json::from_str(&text)
                .map_err(|e| Error::parse(path, Location::Line(e.line()), e.to_string()))?,
            "toml" => toml::from_str(&text).map_err(|e| {
                let line = e
                    .span()
                    .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1)
                    .unwrap_or(0);
                Error::parse(path, Location::Line(line), e.message().to_string())
            })?,
            _ => {
                return Err(Error::UnsupportedFormat {
                    path: path.into(),
                    message: "body sequences are .json or .toml".into(),
                })
            }
        };
        if seq.version != 1 {
            return Err(Error::UnsupportedFormat {
                path: path.into(),
                message: format!("sequence version {} (this build reads 1)", seq.version),
            });
        }
        Ok(seq)
    }
}

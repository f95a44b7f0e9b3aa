//! Versioned training datasets: a folder with `manifest.json` (format,
//! generator version, parameters) and `shapes.jsonl` (one record per shape:
//! split, ground truth, LBO spectrum, and what regenerates its surface points
//! deterministically — a body's phenotype and pose, or a digit's MNIST index —
//! rather than megabytes of stored points).
//!
//! Generation is resumable: records are appended in id order and flushed per
//! batch; a rerun with the same parameters keeps every complete record (a
//! torn last line from a crash is cut off) and continues. Different
//! parameters on an existing folder are an error, never a silent mix.

mod generate;

use std::collections::BTreeMap;
use std::io::BufRead;
use std::path::{Path, PathBuf};

use rand::SeedableRng;
use serde::{Deserialize, Serialize};

pub use generate::{generate, GenerateSummary};

use crate::body::{BodyModel, PoseSpec};
use crate::cloud::{sample_surface, PointCloud, TriangleMesh};
use crate::error::Location;
use crate::train::digits::{height_field_mesh, Digit};
use crate::train::spectrum::MassKind;
use crate::{Error, Result};

/// `manifest.json`'s `format` value.
pub const FORMAT: &str = "scantag-dataset";
/// Current dataset format version.
pub const VERSION: u32 = 1;

/// What a dataset holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DatasetKind {
    /// Posed Anny bodies.
    Bodies,
    /// MNIST height-field digits.
    Digits,
}

/// Generation parameters; a resumed run must match them exactly.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Bodies to generate (digits: all 10,000 of the package).
    pub count: usize,
    /// Master seed.
    pub seed: u64,
    /// N_T: surface points per shape.
    pub surface_points: usize,
    /// N_λ: eigenvalues after λ₀.
    pub spectrum_len: usize,
    /// Mass matrix of the spectrum.
    pub mass: MassKind,
    /// Fraction held out for testing.
    pub test_fraction: f64,
    /// Bodies: pose sampler amplitude (FORWARD.md §7.4 ranges × amplitude).
    pub pose_amplitude: f64,
    /// Bodies: youngest age, years.
    pub min_age_years: f64,
    /// Bodies: redraw poses whose body crosses itself
    /// ([`crate::body::sample_pose_without_crossings`], pose sampler 2).
    /// Absent in manifests of sampler 1, which did not.
    #[serde(default)]
    pub reject_crossings: bool,
}

/// Who made the data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Generator {
    /// Always "scantag".
    pub name: String,
    /// scantag's version.
    pub version: String,
    /// [`crate::body::POSE_SAMPLER_VERSION`].
    pub pose_sampler_version: u32,
    /// Human-readable spectrum convention.
    pub spectrum: String,
    /// Digits: the order of shape ids. `interleaved` (classes 0, 1, …, 9,
    /// 0, …, so any first N are class-balanced; since session 18) or
    /// `class` (all 0s, then all 1s, …: the first N of a split held only the
    /// low classes, which AE `max_shapes` and `eval classify` took). Absent
    /// in older manifests, which are `class`. Bodies: absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub digit_order: Option<String>,
}

/// `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// [`FORMAT`].
    pub format: String,
    /// [`VERSION`].
    pub version: u32,
    /// Bodies or digits.
    pub kind: DatasetKind,
    /// Generator identity.
    pub generator: Generator,
    /// Parameters.
    pub params: Params,
    /// Source data: the body model file or the MNIST folder, as given.
    pub source: PathBuf,
}

impl Manifest {
    /// A digits dataset made before session 18, its ids in class order
    /// ([`Generator::digit_order`] absent): any first N of it holds only
    /// the low classes.
    pub fn digits_in_class_order(&self) -> bool {
        self.kind == DatasetKind::Digits && self.generator.digit_order.is_none()
    }
}

/// Train or test.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Split {
    /// Training set.
    Train,
    /// Held out.
    Test,
}

/// One shape of `shapes.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShapeRecord {
    /// 0-based, consecutive.
    pub id: usize,
    /// Split.
    pub split: Split,
    /// Label: `body-000123` or the digit class.
    pub label: String,
    /// Why the shape was skipped (then nothing else is meaningful).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub skipped: Option<String>,
    /// Bodies: phenotype β.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub phenotype: Option<[f64; 6]>,
    /// Bodies: the pose (bone-local Euler angles of the moved bones).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose: Option<PoseSpec>,
    /// Digits: class 0–9.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub digit: Option<u8>,
    /// Digits: index within the class file of the MNIST package.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mnist_index: Option<usize>,
    /// Bodies with `reject_crossings`: pose draws made (1 = first accepted;
    /// see [`crate::body::PoseDraw::draws`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose_draws: Option<usize>,
    /// Seed of the surface sampling.
    pub sample_seed: u64,
    /// Mesh vertex count.
    pub vertices: usize,
    /// Surface area, m² (digits: image-width units²).
    pub area: f64,
    /// λ₁..λ_N raw; multiply by `area` for the scale-free target.
    pub spectrum: Vec<f64>,
}

impl ShapeRecord {
    /// The first `n` Laplace–Beltrami eigenvalues (raw, as computed on the
    /// mesh), for a spectral target asked for by `vae.spectrum_len`.
    ///
    /// # Errors
    /// When the record holds fewer than `n`.
    pub fn first_eigenvalues(&self, n: usize) -> crate::Result<&[f64]> {
        self.spectrum.get(..n).ok_or_else(|| {
            crate::Error::invalid(
                "vae.spectrum_len",
                format!(
                    "shape {} has {} eigenvalues, the config asks for {n}",
                    self.id,
                    self.spectrum.len()
                ),
            )
        })
    }
}

/// A dataset on disk.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// Folder.
    pub dir: PathBuf,
    /// Its manifest.
    pub manifest: Manifest,
    /// Complete records, in id order.
    pub shapes: Vec<ShapeRecord>,
}

/// Per-shape RNG seed from the master seed (SplitMix64 of both).
pub(crate) fn shape_seed(seed: u64, id: usize, stream: u64) -> u64 {
    let mut z = seed
        ^ (id as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Reads `shapes.jsonl`, keeping complete, consecutive records; returns
/// them and the byte length of the good prefix (a torn tail is reported,
/// not fatal).
pub(crate) fn read_records(path: &Path) -> Result<(Vec<ShapeRecord>, u64)> {
    let file = match std::fs::File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok((Vec::new(), 0)),
        Err(e) => return Err(Error::io(path, e)),
    };
    let mut reader = std::io::BufReader::new(file);
    let mut out = Vec::new();
    let mut good = 0u64;
    let mut line = String::new();
    let mut line_no = 0;
    loop {
        line.clear();
        let n = reader
            .read_line(&mut line)
            .map_err(|e| Error::io(path, e))?;
        if n == 0 {
            break;
        }
        line_no += 1;
        if !line.ends_with('\n') {
            tracing::warn!(path = %path.display(), line = line_no, "dropping a torn last record");
            break;
        }
        let rec: ShapeRecord = serde_json::from_str(&line)
            .map_err(|e| Error::parse(path, Location::Line(line_no), e.to_string()))?;
        if rec.id != out.len() {
            return Err(Error::parse(
                path,
                Location::Line(line_no),
                format!("record id {} where {} was expected", rec.id, out.len()),
            ));
        }
        out.push(rec);
        good += n as u64;
    }
    Ok((out, good))
}

impl Dataset {
    /// Opens a dataset folder.
    ///
    /// # Errors
    /// [`Error::Io`]/[`Error::Parse`] naming the file; [`Error::UnsupportedFormat`]
    /// for another format or a newer version.
    pub fn open(dir: &Path) -> Result<Dataset> {
        let mpath = dir.join("manifest.json");
        let text = std::fs::read_to_string(&mpath).map_err(|e| Error::io(&mpath, e))?;
        let manifest: Manifest = serde_json::from_str(&text)
            .map_err(|e| Error::parse(&mpath, Location::Line(e.line()), e.to_string()))?;
        if manifest.format != FORMAT || manifest.version > VERSION {
            return Err(Error::UnsupportedFormat {
                path: mpath,
                message: format!(
                    "{} v{} (this build reads {FORMAT} v{VERSION})",
                    manifest.format, manifest.version
                ),
            });
        }
        let (shapes, _) = read_records(&dir.join("shapes.jsonl"))?;
        Ok(Dataset {
            dir: dir.to_path_buf(),
            manifest,
            shapes,
        })
    }

    /// Records of a split, skipped shapes left out.
    pub fn split(&self, split: Split) -> impl Iterator<Item = &ShapeRecord> {
        self.shapes
            .iter()
            .filter(move |s| s.split == split && s.skipped.is_none())
    }
}

/// Regenerates shapes' meshes and surface points from their records.
pub enum ShapeSource {
    /// The body model the dataset was made with.
    Bodies(Box<BodyModel>),
    /// The MNIST digits, indexed by (class, index).
    Digits(BTreeMap<(u8, usize), Vec<f32>>),
}

impl ShapeSource {
    /// Loads the source named in the manifest (`source_override` replaces it,
    /// e.g. on another machine).
    ///
    /// # Errors
    /// When the model or MNIST folder cannot be read.
    pub fn open(manifest: &Manifest, source_override: Option<&Path>) -> Result<ShapeSource> {
        let src = source_override.unwrap_or(&manifest.source);
        Ok(match manifest.kind {
            DatasetKind::Bodies => ShapeSource::Bodies(Box::new(BodyModel::load(src)?)),
            DatasetKind::Digits => ShapeSource::Digits(
                crate::train::digits::load_mnist(src)?
                    .into_iter()
                    .map(|d: Digit| ((d.label, d.index), d.pixels))
                    .collect(),
            ),
        })
    }

    /// The shape's mesh.
    ///
    /// # Errors
    /// When the record does not fit the source (missing fields, unknown bone,
    /// unknown digit index).
    pub fn mesh(&self, rec: &ShapeRecord) -> Result<TriangleMesh> {
        match self {
            ShapeSource::Bodies(model) => {
                let (Some(p), Some(pose)) = (&rec.phenotype, &rec.pose) else {
                    return Err(Error::invalid(
                        "record",
                        format!("shape {} lacks phenotype/pose", rec.id),
                    ));
                };
                let out = model.forward(p, &pose.to_pose(model)?);
                Ok(model.mesh(&out.vertices))
            }
            ShapeSource::Digits(d) => {
                let (Some(c), Some(i)) = (rec.digit, rec.mnist_index) else {
                    return Err(Error::invalid(
                        "record",
                        format!("shape {} lacks digit/mnist_index", rec.id),
                    ));
                };
                let px = d
                    .get(&(c, i))
                    .ok_or_else(|| Error::invalid("record", format!("no MNIST digit {c}/{i}")))?;
                height_field_mesh(px)
            }
        }
    }

    /// The shape's N_T surface points (deterministic from the record's seed).
    ///
    /// # Errors
    /// As [`ShapeSource::mesh`].
    pub fn surface_points(&self, rec: &ShapeRecord, n: usize) -> Result<PointCloud> {
        surface_points_of(&self.mesh(rec)?, rec, n)
    }
}

/// The N_T surface points of `rec` on its already regenerated `mesh`
/// (what [`ShapeSource::surface_points`] returns).
///
/// # Errors
/// When the mesh cannot be sampled.
pub fn surface_points_of(mesh: &TriangleMesh, rec: &ShapeRecord, n: usize) -> Result<PointCloud> {
    let mut c = sample_surface(mesh, n, rec.sample_seed)?;
    c.normals = None;
    Ok(c)
}

/// A fresh RNG for a shape.
pub(crate) fn shape_rng(seed: u64, id: usize, stream: u64) -> rand_chacha::ChaCha8Rng {
    rand_chacha::ChaCha8Rng::seed_from_u64(shape_seed(seed, id, stream))
}

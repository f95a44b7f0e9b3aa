//! `scantag body` (write a posed Anny body mesh) and `scantag spectrum`
//! (print a mesh's LBO spectrum).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context};
use clap::Args;
use rand::SeedableRng;

use scantag::body::{sample_pose, BodyModel, BodySequence, Pose, DEFAULT_MODEL_PATH};
use scantag::cloud::{self, CloudFormat};
use scantag::train::spectrum::{lbo_spectrum, MassKind};

/// Arguments of `scantag body`.
#[derive(Debug, Args)]
pub struct BodyArgs {
    /// Output mesh (.obj, .ply, .off).
    pub output: PathBuf,
    /// Phenotype: gender,age,muscle,weight,height,proportions (each in [0,1]).
    #[arg(
        long,
        default_value = "0.5,0.8,0.5,0.5,0.5,0.5",
        allow_hyphen_values = true
    )]
    pub phenotype: String,
    /// Draw a random articulation with this seed (FORWARD.md §7.4 sampler).
    #[arg(long, conflicts_with = "sequence")]
    pub pose_seed: Option<u64>,
    /// Scale of the sampled joint angles, 0..1.
    #[arg(long, default_value_t = 1.0)]
    pub amplitude: f64,
    /// Take phenotype and pose from frame --frame of this sequence file (.json/.toml).
    #[arg(long)]
    pub sequence: Option<PathBuf>,
    /// Frame index for --sequence.
    #[arg(long, default_value_t = 0, requires = "sequence")]
    pub frame: usize,
    /// Write the rest mesh (no articulation) instead of the posed one.
    #[arg(long)]
    pub rest: bool,
    /// The Anny model file.
    #[arg(long, default_value = DEFAULT_MODEL_PATH)]
    pub model: PathBuf,
}

pub(crate) fn parse_phenotype(s: &str) -> anyhow::Result<[f64; 6]> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| {
            t.trim()
                .parse::<f64>()
                .with_context(|| format!("phenotype value `{t}`"))
        })
        .collect::<anyhow::Result<_>>()?;
    let Ok(p) = <[f64; 6]>::try_from(v.as_slice()) else {
        bail!(
            "a phenotype has 6 values (gender,age,muscle,weight,height,proportions), got {}",
            v.len()
        );
    };
    if p.iter().any(|x| !x.is_finite()) {
        bail!("phenotype values must be finite");
    }
    Ok(p)
}

pub fn run_body(a: BodyArgs) -> anyhow::Result<()> {
    let model = BodyModel::load(&a.model).context("loading the body model")?;
    let (phenotype, pose) = match &a.sequence {
        Some(path) => {
            let seq = BodySequence::load(path)?;
            let Some(f) = seq.frames.get(a.frame) else {
                bail!(
                    "{} has {} frames; --frame {} is out of range",
                    path.display(),
                    seq.frames.len(),
                    a.frame
                );
            };
            (f.phenotype, f.pose.to_pose(&model)?)
        }
        None => {
            let p = parse_phenotype(&a.phenotype)?;
            let pose = match a.pose_seed {
                Some(seed) => {
                    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
                    sample_pose(&model, &mut rng, a.amplitude).0
                }
                None => Pose::identity(model.bone_count()),
            };
            (p, pose)
        }
    };
    let out = model.forward(&phenotype, &pose);
    let verts = if a.rest {
        &out.rest.vertices
    } else {
        &out.vertices
    };
    let mesh = model.mesh(verts);
    cloud::write_mesh(&a.output, &mesh, CloudFormat::from_path(&a.output)?)?;
    println!(
        "{}",
        serde_json::json!({"output": a.output, "vertices": mesh.vertices.len(), "faces": mesh.faces.len(), "phenotype": phenotype})
    );
    Ok(())
}

/// Arguments of `scantag spectrum`.
#[derive(Debug, Args)]
pub struct SpectrumArgs {
    /// A triangle mesh (.obj, .ply with faces, .off).
    pub input: PathBuf,
    /// Number of eigenvalues after λ₀.
    #[arg(long, default_value_t = 40)]
    pub n: usize,
    /// Lumped mass matrix.
    #[arg(long, value_enum, default_value = "voronoi")]
    pub mass: MassArg,
}

/// Mass matrix choice on the command line.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum MassArg {
    /// Mixed Voronoi areas (libigl default).
    Voronoi,
    /// A third of each incident triangle.
    Barycentric,
}

pub fn run_spectrum(a: SpectrumArgs) -> anyhow::Result<()> {
    let mesh = cloud::read_mesh(&a.input)?;
    let kind = match a.mass {
        MassArg::Voronoi => MassKind::Voronoi,
        MassArg::Barycentric => MassKind::Barycentric,
    };
    let t = Instant::now();
    let s = lbo_spectrum(&mesh, a.n, kind)
        .with_context(|| format!("spectrum of {}", a.input.display()))?;
    let ms = t.elapsed().as_secs_f64() * 1e3;
    println!(
        "{}",
        serde_json::json!({"input": a.input, "vertices": mesh.vertices.len(), "area": s.area,
            "raw": s.raw, "area_normalized": s.area_normalized(), "ms": ms})
    );
    Ok(())
}

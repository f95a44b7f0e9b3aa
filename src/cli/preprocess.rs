//! `scantag preprocess` and `scantag info`.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context};
use clap::Args;

use scantag::cloud::{self, CloudFormat};
use scantag::preprocess::{Aabb, Centering, OutlierParams, Resampling, Steps};

/// Arguments of `scantag preprocess`.
#[derive(Debug, Args)]
pub struct PreprocessArgs {
    /// Input cloud or mesh (.ply, .pcd, .obj, .off).
    pub input: PathBuf,
    /// Output file; the format follows its extension (.ply, .pcd, .obj, .off).
    pub output: PathBuf,
    /// Treat the input as a mesh and start from N area-weighted random
    /// surface samples (seeded by --seed) instead of its vertices.
    #[arg(long, value_name = "N")]
    pub sample_surface: Option<usize>,
    /// Keep only points in the box XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX (metres, inclusive).
    #[arg(long, value_name = "BOX", allow_hyphen_values = true)]
    pub crop: Option<String>,
    /// Voxel downsample with edge S metres (Open3D `voxel_down_sample` semantics).
    #[arg(long, value_name = "S")]
    pub voxel: Option<f64>,
    /// Statistical outlier removal: K neighbours (self included), STD ratio
    /// (Open3D `remove_statistical_outlier` semantics).
    #[arg(long, value_name = "K,STD")]
    pub outliers: Option<String>,
    /// Resample to exactly N points.
    #[arg(long, value_name = "N")]
    pub points: Option<usize>,
    /// Use farthest-point sampling for --points (default: random subset).
    #[arg(long, requires = "points")]
    pub fps: bool,
    /// Centre and scale into the unit sphere (after resampling).
    #[arg(long)]
    pub normalize: bool,
    /// Centre used by --normalize.
    #[arg(long, value_enum, default_value = "centroid", requires = "normalize")]
    pub center: CenterArg,
    /// Seed for surface sampling and random resampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Write text (ascii PLY/PCD) instead of binary.
    #[arg(long)]
    pub ascii: bool,
    /// Print the step report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Centre choice on the command line.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum CenterArg {
    /// Mean of the points.
    Centroid,
    /// Bounding-box centre.
    BboxCenter,
}

fn parse_floats(s: &str, n: usize, flag: &str) -> anyhow::Result<Vec<f64>> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| {
            t.trim()
                .parse::<f64>()
                .with_context(|| format!("--{flag}: `{t}` is not a number"))
        })
        .collect::<anyhow::Result<_>>()?;
    if v.len() != n {
        bail!(
            "--{flag} takes {n} comma-separated numbers, got {}",
            v.len()
        );
    }
    Ok(v)
}

impl PreprocessArgs {
    /// The validated step chain.
    ///
    /// # Errors
    /// A malformed --crop or --outliers value.
    pub fn steps(&self) -> anyhow::Result<Steps> {
        let crop = match &self.crop {
            Some(s) => {
                let v = parse_floats(s, 6, "crop")?;
                let f = |i: usize| v[i] as f32;
                Some(Aabb::try_new([f(0), f(1), f(2)], [f(3), f(4), f(5)])?)
            }
            None => None,
        };
        let outliers = match &self.outliers {
            Some(s) => {
                let v = parse_floats(s, 2, "outliers")?;
                if v[0] < 1.0 || v[0].fract() != 0.0 {
                    bail!("--outliers: K must be a positive integer, got {}", v[0]);
                }
                Some(OutlierParams {
                    neighbors: v[0] as usize,
                    std_ratio: v[1],
                })
            }
            None => None,
        };
        Ok(Steps {
            crop,
            voxel: self.voxel,
            outliers,
            points: self.points.map(|n| {
                (
                    n,
                    if self.fps {
                        Resampling::Farthest
                    } else {
                        Resampling::Random
                    },
                )
            }),
            normalize: self.normalize.then_some(match self.center {
                CenterArg::Centroid => Centering::Centroid,
                CenterArg::BboxCenter => Centering::BboxCenter,
            }),
            seed: self.seed,
        })
    }
}

pub fn run_preprocess(a: PreprocessArgs) -> anyhow::Result<()> {
    let steps = a.steps()?;
    let mut format = CloudFormat::from_path(&a.output)?;
    if a.ascii {
        format = format.ascii();
    }
    let t0 = Instant::now();
    let input = match a.sample_surface {
        Some(n) => {
            let mesh = cloud::read_mesh(&a.input).context("reading input mesh")?;
            cloud::sample_surface(&mesh, n, a.seed)
                .with_context(|| format!("sampling the surface of {}", a.input.display()))?
        }
        None => cloud::read_cloud(&a.input).context("reading input cloud")?,
    };
    let (out, report) = steps
        .run(&input)
        .with_context(|| format!("preprocessing {}", a.input.display()))?;
    if out.is_empty() {
        // Nothing is written: an empty OUT would look like a result (#14).
        anyhow::bail!(
            "preprocessing {} left no points ({} in; {report:?}); {} not written",
            a.input.display(),
            input.len(),
            a.output.display()
        );
    }
    cloud::write_cloud(&a.output, &out, format).context("writing output")?;
    let elapsed = t0.elapsed();
    tracing::info!(?report, ms = elapsed.as_secs_f64() * 1e3, "preprocess done");
    if a.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        eprintln!(
            "{} → {}: {} points in, {} finite, {} cropped, {} voxels, {} inliers, {} out ({:.1} ms)",
            a.input.display(),
            a.output.display(),
            report.input,
            report.finite,
            report.cropped,
            report.voxelized,
            report.inliers,
            report.output,
            elapsed.as_secs_f64() * 1e3
        );
    }
    Ok(())
}

/// Arguments of `scantag info`.
#[derive(Debug, Args)]
pub struct InfoArgs {
    /// A cloud or mesh file.
    pub input: PathBuf,
    /// Meshes: also list, as `self_intersecting`, the pairs of faces
    /// (0-based, i < j) that share no vertex and cross each other (what
    /// Open3D's `get_self_intersecting_triangles` returns).
    #[arg(long)]
    pub self_intersections: bool,
}

pub fn run_info(a: InfoArgs) -> anyhow::Result<()> {
    let ext_is_mesh = matches!(
        CloudFormat::from_path(&a.input)?,
        CloudFormat::Obj | CloudFormat::Off
    );
    // Meshes are read once: their vertices are the cloud.
    if a.self_intersections && !ext_is_mesh {
        anyhow::bail!(
            "--self-intersections needs a mesh (.obj, .off); {} is a point cloud",
            a.input.display()
        );
    }
    let (faces, crossings, c) = if ext_is_mesh {
        let m = cloud::read_mesh(&a.input)?;
        let crossings = a
            .self_intersections
            .then(|| m.self_intersecting_triangles());
        (
            Some(m.faces.len()),
            crossings,
            cloud::PointCloud::from_points(m.vertices),
        )
    } else {
        (None, None, cloud::read_cloud(&a.input)?)
    };
    let finite = c
        .points
        .iter()
        .filter(|p| p.iter().all(|v| v.is_finite()))
        .count();
    let mut info = serde_json::json!({
        "path": a.input,
        "points": c.len(),
        "finite": finite,
        "faces": faces,
        "bounds": c.bounds(),
        "colors": c.colors.is_some(),
        "normals": c.normals.is_some(),
    });
    if let Some(pairs) = crossings {
        info["self_intersecting"] = serde_json::json!(pairs);
    }
    println!("{info}");
    Ok(())
}

//! `scantag transfer|interpolate|sample`: latent manipulation through a
//! model's decoder, writing PLY clouds (and optionally a PNG strip).

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;

use scantag::cloud::render::{fit_of, Image, View};
use scantag::cloud::{self, PointCloud};
use scantag::model::latent::{self, Group, Latent};
use scantag::model::{Codes, Decoder, Encoder};

/// Inputs shared by the latent commands.
#[derive(Debug, Args)]
pub struct ModelInput {
    /// Model folder (needs decoder.onnx).
    #[arg(long)]
    pub model: PathBuf,
    /// Treat inputs as meshes and encode N surface samples of each.
    #[arg(long, value_name = "N")]
    pub sample_surface: Option<usize>,
    /// Seed for sampling and resampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// How --png tiles look at a cloud: `front` (bodies) or `top` (digits,
    /// height fields seen from above).
    #[arg(long, value_enum, default_value_t = TileView::Front)]
    pub view: TileView,
}

/// `--view`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum TileView {
    /// From −Y, Z up.
    Front,
    /// From +Z, Y up.
    Top,
}

impl From<TileView> for View {
    fn from(v: TileView) -> View {
        match v {
            TileView::Front => View::Front,
            TileView::Top => View::Top,
        }
    }
}

/// `scantag transfer`: pose transfer (the z_E of --pose with the z_R, z_I of --shape).
#[derive(Debug, Args)]
pub struct TransferArgs {
    #[command(flatten)]
    pub m: ModelInput,
    /// Cloud/mesh whose pose (z_E) is taken; repeat for several rows.
    #[arg(long, required = true)]
    pub pose: Vec<PathBuf>,
    /// Cloud/mesh whose shape (z_R, z_I) is kept; one per --pose.
    #[arg(long, required = true)]
    pub shape: Vec<PathBuf>,
    /// Output PLY (row k > 0 gets `-k` before the extension).
    #[arg(long)]
    pub out: PathBuf,
    /// Also render a PNG: one row per pair (pose source, shape source, result).
    #[arg(long)]
    pub png: Option<PathBuf>,
}

/// `scantag interpolate`.
#[derive(Debug, Args)]
pub struct InterpolateArgs {
    #[command(flatten)]
    pub m: ModelInput,
    /// Start cloud/mesh.
    #[arg(long)]
    pub from: PathBuf,
    /// End cloud/mesh.
    #[arg(long)]
    pub to: PathBuf,
    /// Groups to move (r, e, i; comma-separated), others stay at --from's.
    #[arg(
        long,
        default_value = "e",
        value_delimiter = ',',
        conflicts_with = "grid"
    )]
    pub group: Vec<Group>,
    /// Number of codes, both ends included (per axis with --grid).
    #[arg(long, default_value_t = 5)]
    pub steps: usize,
    /// The paper's grid instead of a strip: z_E moves from --from's to
    /// --to's along the columns, z_I down the rows, z_R stays --from's
    /// (grid-RR-CC.ply).
    #[arg(long)]
    pub grid: bool,
    /// Output folder (step-00.ply ...).
    #[arg(long)]
    pub out: PathBuf,
    /// Also render the strip as a PNG.
    #[arg(long)]
    pub png: Option<PathBuf>,
}

/// `scantag sample`.
#[derive(Debug, Args)]
pub struct SampleArgs {
    #[command(flatten)]
    pub m: ModelInput,
    /// Cloud/mesh whose fixed groups are kept.
    #[arg(long)]
    pub like: PathBuf,
    /// Groups kept from --like (r, e, i); the rest are drawn from N(0, I).
    #[arg(long, default_value = "r,i", value_delimiter = ',')]
    pub fix: Vec<Group>,
    /// Number of samples.
    #[arg(long, default_value_t = 4)]
    pub n: usize,
    /// Output folder (sample-00.ply ...).
    #[arg(long)]
    pub out: PathBuf,
    /// Also render the strip as a PNG.
    #[arg(long)]
    pub png: Option<PathBuf>,
}

struct Loaded {
    enc: Encoder,
    dec: Decoder,
}

impl ModelInput {
    fn load(&self) -> anyhow::Result<Loaded> {
        let enc = Encoder::load(&self.model)?;
        let dec = Decoder::load(&self.model)?;
        if !enc.card.trained {
            tracing::warn!(model = %self.model.display(), "model is untrained: decoded shapes carry no meaning");
        }
        Ok(Loaded { enc, dec })
    }

    /// Reads and encodes one input; returns its normalised cloud too.
    fn encode(&self, l: &Loaded, path: &Path) -> anyhow::Result<(Codes, Vec<[f32; 3]>)> {
        let c = match self.sample_surface {
            Some(n) => cloud::sample_surface(&cloud::read_mesh(path)?, n, self.seed)?,
            None => cloud::read_cloud(path)?,
        };
        let steps = scantag::preprocess::Steps {
            points: Some((
                l.enc.card.input_points,
                scantag::preprocess::Resampling::Random,
            )),
            normalize: Some(l.enc.card.normalization),
            seed: self.seed,
            ..Default::default()
        };
        let (norm, _) = steps
            .run(&c)
            .with_context(|| format!("preprocessing {}", path.display()))?;
        let codes = l
            .enc
            .encode(&norm.points)
            .with_context(|| format!("encoding {}", path.display()))?;
        Ok((codes, norm.points))
    }
}

fn decode(l: &Loaded, z: &Latent) -> anyhow::Result<Vec<[f32; 3]>> {
    Ok(l.dec.decode(&z.z_r, &z.z_e, &z.z_i)?.points)
}

fn write_ply(path: &Path, pts: &[[f32; 3]]) -> anyhow::Result<()> {
    cloud::write_cloud(
        path,
        &PointCloud::from_points(pts.to_vec()),
        cloud::CloudFormat::PlyBinary,
    )
    .with_context(|| format!("writing {}", path.display()))
}

/// Renders rows of clouds (one view, one shared scale) into a PNG.
fn strip(path: &Path, rows: &[Vec<Vec<[f32; 3]>>], view: View) -> anyhow::Result<()> {
    let tile = 240;
    let cols = rows.iter().map(|r| r.len()).max().unwrap_or(1);
    let mut img = Image::new(tile * cols, tile * rows.len().max(1), [255, 255, 255]);
    let all: Vec<[f32; 3]> = rows.iter().flatten().flatten().copied().collect();
    let fit = fit_of(&all, view);
    let colours = [[0.2, 0.45, 0.9], [0.9, 0.5, 0.2], [0.25, 0.65, 0.3]];
    for (ri, row) in rows.iter().enumerate() {
        for (ci, pts) in row.iter().enumerate() {
            let c = if row.len() == 3 {
                colours[ci]
            } else {
                colours[0]
            };
            img.draw_points(pts, view, ci * tile, ri * tile, tile, c, Some(fit));
        }
    }
    img.write_png(path)?;
    eprintln!("wrote {}", path.display());
    Ok(())
}

fn numbered(out: &Path, k: usize) -> PathBuf {
    if k == 0 {
        return out.to_path_buf();
    }
    let stem = out
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = out
        .extension()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "ply".into());
    out.with_file_name(format!("{stem}-{k}.{ext}"))
}

pub fn run_transfer(a: TransferArgs) -> anyhow::Result<()> {
    if a.pose.len() != a.shape.len() {
        anyhow::bail!(
            "{} --pose but {} --shape: give them in pairs",
            a.pose.len(),
            a.shape.len()
        );
    }
    let l = a.m.load()?;
    let mut rows = Vec::new();
    for (k, (p, s)) in a.pose.iter().zip(&a.shape).enumerate() {
        let (cp, pp) = a.m.encode(&l, p)?;
        let (cs, ps) = a.m.encode(&l, s)?;
        let out = decode(&l, &latent::transfer(&cp, &cs))?;
        let path = numbered(&a.out, k);
        write_ply(&path, &out)?;
        println!(
            "{}",
            serde_json::json!({"pose": p, "shape": s, "out": path})
        );
        rows.push(vec![pp, ps, out]);
    }
    if let Some(png) = &a.png {
        strip(png, &rows, a.m.view.into())?;
    }
    Ok(())
}

pub fn run_interpolate(a: InterpolateArgs) -> anyhow::Result<()> {
    let l = a.m.load()?;
    let (ca, _) = a.m.encode(&l, &a.from)?;
    let (cb, _) = a.m.encode(&l, &a.to)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    if a.grid {
        let grid = latent::grid(&Latent::of(&ca), &Latent::of(&cb), a.steps)?;
        let mut rows = Vec::new();
        for (r, codes) in grid.iter().enumerate() {
            let mut row = Vec::new();
            for (c, z) in codes.iter().enumerate() {
                let pts = decode(&l, z)?;
                write_ply(&a.out.join(format!("grid-{r:02}-{c:02}.ply")), &pts)?;
                row.push(pts);
            }
            rows.push(row);
        }
        println!(
            "{}",
            serde_json::json!({"out": a.out, "rows": grid.len(), "columns": a.steps, "rows_move": "i", "columns_move": "e"})
        );
        if let Some(png) = &a.png {
            strip(png, &rows, a.m.view.into())?;
        }
        return Ok(());
    }
    let codes = latent::interpolate(&Latent::of(&ca), &Latent::of(&cb), &a.group, a.steps)?;
    let mut row = Vec::new();
    for (k, z) in codes.iter().enumerate() {
        let pts = decode(&l, z)?;
        let path = a.out.join(format!("step-{k:02}.ply"));
        write_ply(&path, &pts)?;
        row.push(pts);
    }
    println!(
        "{}",
        serde_json::json!({"out": a.out, "steps": codes.len(), "groups": a.group})
    );
    if let Some(png) = &a.png {
        strip(png, &[row], a.m.view.into())?;
    }
    Ok(())
}

pub fn run_sample(a: SampleArgs) -> anyhow::Result<()> {
    let l = a.m.load()?;
    let (c, _) = a.m.encode(&l, &a.like)?;
    let codes = latent::sample(&Latent::of(&c), &a.fix, a.n, a.m.seed);
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let mut row = Vec::new();
    for (k, z) in codes.iter().enumerate() {
        let pts = decode(&l, z)?;
        let path = a.out.join(format!("sample-{k:02}.ply"));
        write_ply(&path, &pts)?;
        row.push(pts);
    }
    println!(
        "{}",
        serde_json::json!({"out": a.out, "samples": codes.len(), "fixed": a.fix})
    );
    if let Some(png) = &a.png {
        strip(png, &[row], a.m.view.into())?;
    }
    Ok(())
}

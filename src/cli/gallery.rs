//! `scantag gallery build|import|add|remove|query|stats`.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::{Args, Subcommand};

use scantag::cloud::{self, CloudFormat, PointCloud};
use scantag::gallery::{store, Dims, Entry, Gallery, Space};
use scantag::model::TagEncoder;
use scantag::recording::ReplaySource;
use scantag::sensor::{SensorFrame, Source};

/// `scantag gallery ...`
#[derive(Debug, Args)]
pub struct GalleryArgs {
    /// What to do.
    #[command(subcommand)]
    pub command: GalleryCommand,
}

/// Gallery subcommands.
#[derive(Debug, Subcommand)]
pub enum GalleryCommand {
    /// Build a gallery from a folder of cloud/mesh files, a dataset folder, or a recording.
    Build(BuildArgs),
    /// Build (or extend) a gallery from entries with their codes, one JSON
    /// object per line (the daemon's entry objects): the bulk path, no model run.
    /// A new gallery records no model (the codes were made elsewhere, so
    /// nothing checks them against the model that queries it).
    Import(ImportArgs),
    /// Add one cloud or mesh file.
    Add(AddArgs),
    /// Remove an entry by id.
    Remove(RemoveArgs),
    /// The k nearest entries to a file's codes in one space (JSON).
    Query(QueryArgs),
    /// Entry count, dimensions, labels, index kinds and the model (and pose
    /// model) the codes came from, null where the file records none (JSON).
    Stats(StatsArgs),
}

/// `gallery build`.
#[derive(Debug, Args)]
pub struct BuildArgs {
    /// Model folder.
    #[arg(long)]
    pub model: PathBuf,
    /// A second model whose z_E the entries take (a pipeline's `[model]
    /// pose_path`): X, z_R and z_I stay `--model`'s.
    #[arg(long)]
    pub pose_model: Option<PathBuf>,
    /// A folder of .ply/.pcd/.obj/.off files, a dataset folder (manifest.json), or a .mcap recording.
    #[arg(long)]
    pub from: PathBuf,
    /// Output gallery file.
    #[arg(long)]
    pub out: PathBuf,
    /// Dataset only: which split (default: all).
    #[arg(long, value_parser = ["train", "test"])]
    pub split: Option<String>,
    /// At most this many entries.
    #[arg(long)]
    pub limit: Option<usize>,
    /// Surface samples drawn from meshes before the model's preprocessing.
    #[arg(long, default_value_t = 4096)]
    pub mesh_points: usize,
    /// Recording only: move each frame by this pipeline file's (first)
    /// source extrinsic and clean it with its `[preprocess]` steps (crop,
    /// voxel grid, outliers), so entries are encoded exactly as `scantag
    /// run` encodes its frames.
    #[arg(long)]
    pub pipeline: Option<PathBuf>,
}

/// `gallery import`.
#[derive(Debug, Args)]
pub struct ImportArgs {
    /// JSON Lines of entries (`{"id", "label", "metadata"?, "source"?, "codes"}`); `-` reads stdin.
    pub entries: PathBuf,
    /// Gallery file to write; extended when it exists.
    #[arg(long)]
    pub out: PathBuf,
    /// Model folder whose code sizes a new gallery takes.
    #[arg(long, required_unless_present = "dims")]
    pub model: Option<PathBuf>,
    /// Code sizes of a new gallery instead of a model's: `x,z_r,z_e,z_i`.
    #[arg(long, value_delimiter = ',', num_args = 4)]
    pub dims: Option<Vec<usize>>,
}

/// `gallery add`.
#[derive(Debug, Args)]
pub struct AddArgs {
    /// Gallery file.
    pub gallery: PathBuf,
    /// Cloud or mesh file.
    pub input: PathBuf,
    /// Model folder.
    #[arg(long)]
    pub model: PathBuf,
    /// A second model whose z_E the entries take (a pipeline's `[model]
    /// pose_path`): X, z_R and z_I stay `--model`'s.
    #[arg(long)]
    pub pose_model: Option<PathBuf>,
    /// Entry id (default: the file stem).
    #[arg(long)]
    pub id: Option<String>,
    /// Label (default: the id).
    #[arg(long)]
    pub label: Option<String>,
}

/// `gallery remove`.
#[derive(Debug, Args)]
pub struct RemoveArgs {
    /// Gallery file.
    pub gallery: PathBuf,
    /// Entry id.
    pub id: String,
}

/// `gallery query`.
#[derive(Debug, Args)]
pub struct QueryArgs {
    /// Gallery file.
    pub gallery: PathBuf,
    /// Cloud or mesh file to query with.
    pub input: PathBuf,
    /// Model folder.
    #[arg(long)]
    pub model: PathBuf,
    /// A second model whose z_E the query's codes take (the one the
    /// gallery's entries were made with, if any): X, z_R and z_I stay
    /// `--model`'s.
    #[arg(long)]
    pub pose_model: Option<PathBuf>,
    /// pose (z_E), shape (z_I), full (z), ae (X), or person (labels by
    /// the mean z_I of their entries).
    #[arg(long, default_value = "shape")]
    pub space: String,
    /// Neighbours.
    #[arg(short, long, default_value_t = 3)]
    pub k: usize,
}

/// `gallery stats`.
#[derive(Debug, Args)]
pub struct StatsArgs {
    /// Gallery file.
    pub gallery: PathBuf,
}

fn read_any(path: &Path, mesh_points: usize) -> anyhow::Result<PointCloud> {
    let is_mesh = matches!(
        CloudFormat::from_path(path)?,
        CloudFormat::Obj | CloudFormat::Off
    );
    Ok(if is_mesh {
        cloud::sample_surface(&cloud::read_mesh(path)?, mesh_points, 0)?
    } else {
        cloud::read_cloud(path)?
    })
}

fn entry(
    enc: &TagEncoder,
    id: String,
    label: String,
    source: String,
    metadata: serde_json::Value,
    c: &PointCloud,
) -> anyhow::Result<Entry> {
    let (codes, _) = enc
        .encode_cloud(c, 0)
        .with_context(|| format!("encoding {source}"))?;
    Ok(Entry {
        id,
        label,
        metadata,
        source,
        codes,
    })
}

fn import(a: ImportArgs) -> anyhow::Result<()> {
    use std::io::BufRead;
    let t0 = std::time::Instant::now();
    let model_dims = match &a.model {
        Some(m) => Some(Dims::of_model(&scantag::model::read_card(m)?.arch)),
        None => None,
    };
    let mut g = if a.out.exists() {
        store::load(&a.out)?
    } else {
        let dims = match (&a.dims, model_dims) {
            (Some(d), _) => Dims {
                x: d[0],
                z_r: d[1],
                z_e: d[2],
                z_i: d[3],
            },
            (None, Some(d)) => d,
            (None, None) => bail!("give --model or --dims for a new gallery"),
        };
        Gallery::new(dims)
    };
    if let Some(want) = model_dims {
        if want != g.dims() {
            bail!(
                "{} holds codes of sizes {:?}; the model makes {want:?}",
                a.out.display(),
                g.dims()
            );
        }
    }
    // Merged once at the end (the file is what matters here).
    g.set_auto_merge(false);
    let before = g.len();
    let reader: Box<dyn BufRead> = if a.entries.as_os_str() == "-" {
        Box::new(std::io::BufReader::new(std::io::stdin()))
    } else {
        let f = std::fs::File::open(&a.entries)
            .with_context(|| format!("opening {}", a.entries.display()))?;
        Box::new(std::io::BufReader::with_capacity(1 << 20, f))
    };
    let bar = indicatif::ProgressBar::new_spinner();
    for (n, line) in reader.lines().enumerate() {
        let line = line.with_context(|| format!("{}: line {}", a.entries.display(), n + 1))?;
        if line.trim().is_empty() {
            continue;
        }
        let e: Entry = serde_json::from_str(&line)
            .with_context(|| format!("{}: line {}", a.entries.display(), n + 1))?;
        g.add(e)
            .with_context(|| format!("{}: line {}", a.entries.display(), n + 1))?;
        if n.is_multiple_of(10_000) {
            bar.set_message(format!("{} entries", g.len()));
            bar.tick();
        }
    }
    bar.finish_and_clear();
    store::save(&g, &a.out)?;
    println!(
        "{}",
        serde_json::json!({
            "gallery": a.out,
            "imported": g.len() - before,
            "entries": g.len(),
            "seconds": t0.elapsed().as_secs_f64(),
        })
    );
    Ok(())
}

/// `gallery build` from a dataset folder: its shapes' surface samples.
#[cfg(feature = "bodies")]
fn add_from_dataset(
    a: &BuildArgs,
    enc: &TagEncoder,
    g: &mut Gallery,
    limit: usize,
    bar: &indicatif::ProgressBar,
) -> anyhow::Result<()> {
    use scantag::train::dataset::{Dataset, ShapeSource, Split};
    let ds = Dataset::open(&a.from)?;
    let src = ShapeSource::open(&ds.manifest, None)?;
    let want = a.split.as_deref().map(|s| {
        if s == "test" {
            Split::Test
        } else {
            Split::Train
        }
    });
    for rec in ds
        .shapes
        .iter()
        .filter(|r| r.skipped.is_none() && want.is_none_or(|w| r.split == w))
        .take(limit)
    {
        let c = src.surface_points(rec, ds.manifest.params.surface_points)?;
        let meta =
            serde_json::json!({"split": rec.split, "phenotype": rec.phenotype, "digit": rec.digit});
        g.add(entry(
            enc,
            format!("shape-{:06}", rec.id),
            rec.label.clone(),
            format!("{}#{}", a.from.display(), rec.id),
            meta,
            &c,
        )?)?;
        bar.inc(1);
    }
    Ok(())
}

#[cfg(not(feature = "bodies"))]
fn add_from_dataset(
    a: &BuildArgs,
    _: &TagEncoder,
    _: &mut Gallery,
    _: usize,
    _: &indicatif::ProgressBar,
) -> anyhow::Result<()> {
    anyhow::bail!(
        "{} is a dataset; this build reads none (rebuild with the `bodies` feature)",
        a.from.display()
    )
}

/// Entries enrolled "as `scantag run` encodes its frames" must take z_E
/// from the model the pipeline takes it from: a pipeline with a pose model
/// needs `--pose-model` naming it (and one without, none).
fn same_pose_model(
    pipeline: &Path,
    file: Option<&Path>,
    given: Option<&Path>,
) -> anyhow::Result<()> {
    let canon = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
    match (file, given) {
        (None, None) => Ok(()),
        (Some(f), Some(g)) if canon(f) == canon(g) => Ok(()),
        (Some(f), _) => bail!(
            "{} takes z_E from the pose model {}: pass `--pose-model {}` so entries match its tags",
            pipeline.display(),
            f.display(),
            f.display()
        ),
        (None, Some(g)) => bail!(
            "{} has no pose model, but `--pose-model {}` was given: its tags' z_E would not match the entries'",
            pipeline.display(),
            g.display()
        ),
    }
}

/// A recording's frames through the pipeline's own stages, run in order on
/// this thread: `scantag run`'s extrinsic (the pipeline file's, else the
/// recording's) and preprocess stage, then its encode stage. Without a
/// pipeline, neither extrinsic nor cleaning: the model's own steps only.
/// Resampling is seeded with each frame's sequence number, as `run` does.
fn add_from_recording(
    a: &BuildArgs,
    enc: &TagEncoder,
    g: &mut Gallery,
    limit: usize,
    bar: &indicatif::ProgressBar,
) -> anyhow::Result<()> {
    use scantag::pipeline::encode::EncodeStage;
    use scantag::pipeline::prepare::{PreprocessStage, ResampleSeed};
    use scantag::pipeline::{Envelope, Stage};
    let replay: Box<dyn Source> = Box::new(ReplaySource::open(&a.from, false)?);
    let (mut src, geometry, subsets) = match &a.pipeline {
        Some(p) => {
            let cfg = scantag::pipeline::PipelineConfig::load(p)
                .with_context(|| format!("reading {}", p.display()))?;
            same_pose_model(p, cfg.pose_model.as_deref(), a.pose_model.as_deref())?;
            let file = cfg.sources.first().and_then(|s| s.extrinsic);
            (
                scantag::pipeline::in_world_frame(replay, file),
                cfg.preprocess_steps(),
                cfg.encoder_subsets,
            )
        }
        None => (replay, Default::default(), 1),
    };
    // The pipeline's own `[model] subsets` and `scantag run`'s seeds (each
    // frame's sequence number): enrolled codes are the tags a run of the
    // same recording makes, and `eval live`'s enrolment codes.
    let mut pre =
        PreprocessStage::new(geometry, enc.card(), ResampleSeed::Sequence).with_subsets(subsets);
    let mut encode = EncodeStage::new(enc.clone(), std::time::Duration::ZERO);
    while let Some(f) = src.next_frame()? {
        if g.len() >= limit {
            break;
        }
        let Envelope { header, payload } = Envelope::capture(f, None);
        let Some(prepared) = pre
            .process(&header, payload)
            .with_context(|| format!("preprocessing frame {}", header.seq))?
        else {
            tracing::warn!(
                seq = header.seq,
                "nothing left after preprocessing; skipped"
            );
            continue;
        };
        let source = format!("{}#{}", a.from.display(), header.seq);
        let encoded = encode
            .process(&header, prepared)
            .with_context(|| format!("encoding {source}"))?
            .context("the encode stage kept no codes")?;
        let frame = &encoded.capture.frame;
        let truth = frame.truth();
        g.add(Entry {
            id: format!("{}-{}", header.sensor, header.seq),
            label: SensorFrame::label_in(&truth).unwrap_or_else(|| header.sensor.clone()),
            metadata: truth,
            source,
            codes: encoded.codes,
        })?;
        bar.inc(1);
    }
    Ok(())
}

fn build(a: BuildArgs) -> anyhow::Result<()> {
    let enc = TagEncoder::load(&a.model, a.pose_model.as_deref())?;
    let mut g = Gallery::for_encoder(&enc)?;
    // Indexed by nothing here: the file is written, never queried.
    g.set_auto_merge(false);
    let limit = a.limit.unwrap_or(usize::MAX);
    let bar = indicatif::ProgressBar::new_spinner();
    if a.from.join("manifest.json").exists() {
        add_from_dataset(&a, &enc, &mut g, limit, &bar)?;
    } else if a.from.extension().is_some_and(|e| e == "mcap") {
        add_from_recording(&a, &enc, &mut g, limit, &bar)?;
    } else if a.from.is_dir() {
        let mut files: Vec<PathBuf> = std::fs::read_dir(&a.from)
            .with_context(|| format!("listing {}", a.from.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| CloudFormat::from_path(p).is_ok())
            .collect();
        files.sort();
        for p in files.into_iter().take(limit) {
            let stem = p
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            let c = read_any(&p, a.mesh_points)?;
            g.add(entry(
                &enc,
                stem.clone(),
                stem,
                p.display().to_string(),
                serde_json::Value::Null,
                &c,
            )?)?;
            bar.inc(1);
        }
    } else {
        bail!(
            "{}: expected a folder of cloud files, a dataset folder or a .mcap recording",
            a.from.display()
        );
    }
    bar.finish_and_clear();
    if g.is_empty() {
        bail!(
            "{}: no entry could be made; {} not written",
            a.from.display(),
            a.out.display()
        );
    }
    store::save(&g, &a.out)?;
    println!("{}", serde_json::json!({"out": a.out, "entries": g.len()}));
    Ok(())
}

pub fn run_gallery(a: GalleryArgs) -> anyhow::Result<()> {
    match a.command {
        GalleryCommand::Build(b) => build(b),
        GalleryCommand::Add(a) => {
            let enc = TagEncoder::load(&a.model, a.pose_model.as_deref())?;
            let mut g = store::load(&a.gallery)?;
            g.check_encoder(&a.gallery, &enc)?;
            let id = a.id.unwrap_or_else(|| {
                a.input
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default()
            });
            let label = a.label.unwrap_or_else(|| id.clone());
            let c = read_any(&a.input, 4096)?;
            g.add(entry(
                &enc,
                id.clone(),
                label,
                a.input.display().to_string(),
                serde_json::Value::Null,
                &c,
            )?)?;
            store::save(&g, &a.gallery)?;
            println!("{}", serde_json::json!({"added": id, "entries": g.len()}));
            Ok(())
        }
        GalleryCommand::Import(a) => import(a),
        GalleryCommand::Remove(r) => {
            let mut g = store::load(&r.gallery)?;
            if g.remove(&r.id).is_none() {
                bail!("{}: no entry `{}`", r.gallery.display(), r.id);
            }
            store::save(&g, &r.gallery)?;
            println!(
                "{}",
                serde_json::json!({"removed": r.id, "entries": g.len()})
            );
            Ok(())
        }
        GalleryCommand::Query(q) => {
            let enc = TagEncoder::load(&q.model, q.pose_model.as_deref())?;
            let g = store::load(&q.gallery)?;
            if g.dims() != Dims::of_model(&enc.arch()) {
                bail!(
                    "{} was built with codes {:?}; the model gives {:?}",
                    q.gallery.display(),
                    g.dims(),
                    Dims::of_model(&enc.arch())
                );
            }
            g.check_encoder(&q.gallery, &enc)?;
            let space = Space::parse(&q.space)?;
            let (codes, _) = enc.encode_cloud(&read_any(&q.input, 4096)?, 0)?;
            let matches = g.query(space, &space.vector(&codes), q.k)?;
            println!(
                "{}",
                serde_json::json!({"space": space, "matches": matches})
            );
            Ok(())
        }
        GalleryCommand::Stats(s) => {
            let g = store::load(&s.gallery)?;
            let mut labels: Vec<&str> = g.entries().map(|e| e.label.as_str()).collect();
            labels.sort_unstable();
            labels.dedup();
            let n_labels = labels.len();
            let kd: Vec<_> = Space::ALL
                .iter()
                .map(|&sp| (sp, g.uses_kd_tree(sp)))
                .collect();
            println!(
                "{}",
                serde_json::json!({
                    "entries": g.len(),
                    "dims": g.dims(),
                    "labels": n_labels,
                    "kd_tree": kd,
                    "model": g.provenance().map(|p| &p.model),
                    "pose_model": g.provenance().and_then(|p| p.pose_model.as_ref()),
                })
            );
            Ok(())
        }
    }
}

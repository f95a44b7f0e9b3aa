//! `scantag model init` (an untrained model folder) and `scantag encode`.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Subcommand};

use scantag::cloud;
use scantag::model::{write_folder, ArchSpec, DecoderWeights, Encoder, EncoderWeights, ModelCard};
use scantag::preprocess::Centering;

/// `scantag model ...`
#[derive(Debug, Args)]
pub struct ModelArgs {
    /// What to do.
    #[command(subcommand)]
    pub command: ModelCommand,
}

/// Model subcommands.
#[derive(Debug, Subcommand)]
pub enum ModelCommand {
    /// Write a model folder with seeded random (untrained) weights of the
    /// `small` architecture: it exercises every path, it means nothing.
    Init(InitArgs),
}

/// `scantag model init`.
#[derive(Debug, Args)]
pub struct InitArgs {
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Weight seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Points per input cloud recorded in model.json.
    #[arg(long, default_value_t = 1024)]
    pub points: usize,
}

pub fn run_model(a: ModelArgs) -> anyhow::Result<()> {
    match a.command {
        ModelCommand::Init(i) => {
            let arch = ArchSpec::small();
            let card = ModelCard {
                format: "scantag-model".into(),
                version: 1,
                arch: arch.clone(),
                input_points: i.points,
                normalization: Centering::Centroid,
                trained: false,
                training_data: format!("none: random initialisation, seed {}", i.seed),
                metrics: serde_json::Value::Null,
                producer: format!("scantag {}", env!("CARGO_PKG_VERSION")),
            };
            write_folder(
                &i.out,
                &card,
                &EncoderWeights::random(&arch, i.seed),
                &DecoderWeights::random(&arch, i.seed),
            )?;
            Encoder::load(&i.out).context("re-loading the folder just written")?;
            println!("{}", serde_json::json!({"out": i.out, "trained": false}));
            Ok(())
        }
    }
}

/// `scantag encode`.
#[derive(Debug, Args)]
pub struct EncodeArgs {
    /// A cloud or mesh file (meshes: their vertices, or --sample-surface N).
    pub input: PathBuf,
    /// Model folder.
    #[arg(long)]
    pub model: PathBuf,
    /// Treat the input as a mesh and encode N surface samples.
    #[arg(long, value_name = "N")]
    pub sample_surface: Option<usize>,
    /// Seed for sampling and resampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print the codes as one JSON object (default: a short summary).
    #[arg(long)]
    pub json: bool,
}

pub fn run_encode(a: EncodeArgs) -> anyhow::Result<()> {
    let enc = Encoder::load(&a.model)?;
    let input = match a.sample_surface {
        Some(n) => cloud::sample_surface(&cloud::read_mesh(&a.input)?, n, a.seed)?,
        None => cloud::read_cloud(&a.input)?,
    };
    let (codes, report) = enc
        .encode_cloud(&input, a.seed)
        .with_context(|| format!("encoding {}", a.input.display()))?;
    if a.json {
        println!(
            "{}",
            serde_json::json!({"input": a.input, "preprocess": report, "codes": codes, "trained": enc.card.trained})
        );
    } else {
        println!(
            "R {:?}\nz_R {:?}\nz_E {:?}\nz_I {:?}",
            codes.r, codes.z_r, codes.z_e, codes.z_i
        );
    }
    Ok(())
}

//! `scantag model init` (an untrained model folder), `scantag model nnef`
//! (a folder's graphs in tract's NNEF form, for builds without ONNX) and
//! `scantag encode`.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
#[cfg(feature = "onnx")]
use clap::Subcommand;

use scantag::cloud;
use scantag::model::Encoder;
#[cfg(feature = "onnx")]
use scantag::model::{
    write_folder, ArchSpec, DecoderWeights, EncoderWeights, ModelCard, ModelFormat,
};
#[cfg(feature = "onnx")]
use scantag::preprocess::Centering;

#[cfg(feature = "onnx")]
/// `scantag model ...`
#[derive(Debug, Args)]
pub struct ModelArgs {
    /// What to do.
    #[command(subcommand)]
    pub command: ModelCommand,
}

#[cfg(feature = "onnx")]
/// Model subcommands.
#[derive(Debug, Subcommand)]
pub enum ModelCommand {
    /// Write a model folder with seeded random (untrained) weights of the
    /// `small` architecture: it exercises every path, it means nothing.
    Init(InitArgs),
    /// Write `encoder.nnef.tar` (and with --decoder `decoder.nnef.tar`)
    /// beside a folder's ONNX graphs: tract's NNEF form of the same typed
    /// graph, deterministic bytes. Checks that the NNEF encoder gives the
    /// ONNX one's codes and prints what was written. Builds without the
    /// `onnx` feature (boards) read only these.
    Nnef(NnefArgs),
}

#[cfg(feature = "onnx")]
/// `scantag model nnef`.
#[derive(Debug, Args)]
pub struct NnefArgs {
    /// Model folder (holds encoder.onnx, decoder.onnx, model.json).
    pub dir: PathBuf,
    /// Also write `decoder.nnef.tar` (pose transfer, interpolation and
    /// sampling on a board; tagging needs the encoder only).
    #[arg(long)]
    pub decoder: bool,
}

#[cfg(feature = "onnx")]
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

#[cfg(feature = "onnx")]
pub fn run_model(a: ModelArgs) -> anyhow::Result<()> {
    match a.command {
        ModelCommand::Nnef(n) => {
            let mut out = Vec::new();
            let stems: &[&str] = if n.decoder {
                &["encoder", "decoder"]
            } else {
                &["encoder"]
            };
            for stem in stems {
                let p = scantag::model::plan::write_nnef(&n.dir, stem)?;
                out.push(serde_json::json!({
                    "path": p,
                    "bytes": std::fs::metadata(&p).map(|m| m.len()).unwrap_or(0),
                }));
            }
            let cloud: Vec<[f32; 3]> = (0..256)
                .map(|i| {
                    let t = i as f32 * 0.1;
                    [t.sin() * 0.3, t.cos() * 0.3, (i as f32 / 256.0) - 0.5]
                })
                .collect();
            let a = Encoder::load_format(&n.dir, ModelFormat::Onnx)?.encode(&cloud)?;
            let b = Encoder::load_format(&n.dir, ModelFormat::Nnef)?.encode(&cloud)?;
            let diff =
                a.x.iter()
                    .chain(&a.z())
                    .zip(b.x.iter().chain(&b.z()))
                    .map(|(p, q)| (p - q).abs())
                    .fold(0f32, f32::max);
            anyhow::ensure!(
                diff <= 1e-5,
                "the NNEF encoder's codes differ from the ONNX one's by {diff}"
            );
            println!(
                "{}",
                serde_json::json!({"written": out, "max_code_difference": diff})
            );
            Ok(())
        }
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

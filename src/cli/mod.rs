//! The command line: clap definitions and thin handlers that parse, build
//! the library's config and call it. Output meant for scripts goes to
//! stdout (one JSON document with `--json`); logs and summaries to stderr.

#[cfg(feature = "bodies")]
mod body;
#[cfg(feature = "bodies")]
mod data;
mod gallery;
mod latent;
mod model;
mod preprocess;
mod recording;
mod run;
#[cfg(feature = "daemon")]
mod serve;
#[cfg(feature = "train")]
mod train;

use clap::{Parser, Subcommand};

/// Pose and shape tags from 3D depth-sensor point clouds.
#[derive(Debug, Parser)]
#[command(name = "scantag", version, about, long_about = None)]
pub struct Cli {
    /// Log filter: a level or comma-separated `target=level` directives
    /// (e.g. `info`, `warn,scantag::pipeline=debug`); overrides `RUST_LOG`.
    #[arg(long, global = true)]
    pub log: Option<String>,
    /// The command to run.
    #[command(subcommand)]
    pub command: Command,
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Preprocess a point cloud or mesh file: non-finite removal, crop,
    /// voxel downsample, outlier removal, resample, normalise — in that
    /// order — and write the result (format from OUT's extension).
    Preprocess(preprocess::PreprocessArgs),
    /// Print a cloud or mesh file's size, bounds and attributes.
    Info(preprocess::InfoArgs),
    /// Write an Anny body mesh: a phenotype, and a sampled, scripted or rest pose.
    #[cfg(feature = "bodies")]
    Body(body::BodyArgs),
    /// Print the Laplace–Beltrami spectrum (λ₁..λₙ, raw and ·area) of a mesh as JSON.
    #[cfg(feature = "bodies")]
    Spectrum(body::SpectrumArgs),
    /// Generate training datasets (bodies, digits) and contact sheets.
    #[cfg(feature = "bodies")]
    Data(data::DataArgs),
    /// Record a source (serial sensor) into an MCAP file.
    Record(recording::RecordArgs),
    /// Summarise an MCAP recording: sensors, channels, counts, rates, gaps, damage.
    Inspect(recording::InspectArgs),
    /// Replay a recording's frames (one JSON line per frame on stdout).
    Replay(recording::ReplayArgs),
    /// Model folders (`model init`: an untrained folder that exercises every path).
    #[cfg(feature = "onnx")]
    Model(model::ModelArgs),
    /// Print the codes (R, X, z_R, z_E, z_I) of a cloud or mesh after the model's preprocessing.
    Encode(model::EncodeArgs),
    /// Build, change and query galleries of known shapes.
    Gallery(gallery::GalleryArgs),
    /// Run a pipeline file: sources → preprocess → encode → retrieve → sinks (tags as JSON lines).
    Run(run::RunArgs),
    /// Serve a gallery over HTTP: query, add, remove, health, metrics (feature `daemon`).
    #[cfg(feature = "daemon")]
    Serve(serve::ServeArgs),
    /// Pose transfer: the z_E of one cloud with the z_R, z_I of another, decoded (PLY).
    Transfer(latent::TransferArgs),
    /// Interpolate between two clouds in chosen latent groups, decoded (PLY per step).
    Interpolate(latent::InterpolateArgs),
    /// Sample codes keeping some groups of a cloud, the rest from the prior (PLY each).
    Sample(latent::SampleArgs),
    /// Train the AE or the GDVAE, or pick one of several runs (feature `train`).
    #[cfg(feature = "train")]
    Train(train::TrainArgs),
    /// Evaluate a model folder: retrieval (bodies) or classification (digits).
    #[cfg(feature = "train")]
    Eval(train::EvalArgs),
}

/// Runs a parsed command line.
///
/// # Errors
/// Whatever the command fails with, with context.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Preprocess(a) => preprocess::run_preprocess(a),
        Command::Info(a) => preprocess::run_info(a),
        #[cfg(feature = "bodies")]
        Command::Body(a) => body::run_body(a),
        #[cfg(feature = "bodies")]
        Command::Spectrum(a) => body::run_spectrum(a),
        #[cfg(feature = "bodies")]
        Command::Data(a) => data::run_data(a),
        Command::Record(a) => recording::run_record(a),
        Command::Inspect(a) => recording::run_inspect(a),
        Command::Replay(a) => recording::run_replay(a),
        #[cfg(feature = "onnx")]
        Command::Model(a) => model::run_model(a),
        Command::Encode(a) => model::run_encode(a),
        Command::Gallery(a) => gallery::run_gallery(a),
        Command::Run(a) => run::run_pipeline(a),
        #[cfg(feature = "daemon")]
        Command::Serve(a) => serve::run_serve(a),
        Command::Transfer(a) => latent::run_transfer(a),
        Command::Interpolate(a) => latent::run_interpolate(a),
        Command::Sample(a) => latent::run_sample(a),
        #[cfg(feature = "train")]
        Command::Train(a) => train::run_train(a),
        #[cfg(feature = "train")]
        Command::Eval(a) => train::run_eval(a),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_preprocess_flags() {
        let cli = Cli::try_parse_from([
            "scantag",
            "preprocess",
            "in.ply",
            "out.pcd",
            "--voxel",
            "0.01",
            "--outliers",
            "20,2.0",
            "--crop",
            "-1,-1,-1,1,1,1",
            "--normalize",
            "--points",
            "1024",
            "--seed",
            "7",
        ])
        .unwrap();
        let Command::Preprocess(a) = cli.command else {
            panic!("wrong command")
        };
        let steps = a.steps().unwrap();
        assert_eq!(steps.voxel, Some(0.01));
        assert_eq!(steps.outliers.map(|o| o.neighbors), Some(20));
        assert_eq!(steps.points.map(|p| p.0), Some(1024));
        assert_eq!(steps.seed, 7);
        assert!(steps.normalize.is_some());
    }

    #[test]
    fn rejects_bad_values() {
        for bad in [
            vec!["--outliers", "20"],
            vec!["--outliers", "x,2"],
            vec!["--crop", "1,2,3"],
            vec!["--crop", "1,1,1,0,0,0"],
            vec!["--points", "-3"],
            vec!["--voxel", "abc"],
        ] {
            let mut args = vec!["scantag", "preprocess", "a.ply", "b.ply"];
            args.extend(bad.iter().copied());
            let parsed = Cli::try_parse_from(&args);
            let ok = match parsed {
                Err(_) => false,
                Ok(Cli {
                    command: Command::Preprocess(a),
                    ..
                }) => a.steps().is_ok(),
                Ok(_) => true,
            };
            assert!(!ok, "{bad:?} should be refused");
        }
        // A repeated scalar flag is refused rather than silently resolved.
        let cli = Cli::try_parse_from([
            "scantag",
            "preprocess",
            "a.ply",
            "b.ply",
            "--seed",
            "1",
            "--seed",
            "2",
        ]);
        assert!(cli.is_err(), "--seed given twice must be an error");
    }
}

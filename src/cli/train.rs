//! `scantag train ae|vae`: the two training levels (feature `train`).

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::Context;
use clap::{Args, Subcommand};

use scantag::train::config::{Ablation, TrainConfig};

/// `scantag train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    #[command(subcommand)]
    pub level: TrainLevel,
}

/// Which level to train.
#[derive(Debug, Subcommand)]
pub enum TrainLevel {
    /// Level one: the PointNet autoencoder (Chamfer + Hausdorff loss).
    Ae(AeArgs),
    /// Level two: the GDVAE on a trained AE's latent space; writes the model folder.
    Vae(VaeArgs),
    /// Rank GDVAE runs of one config (different seeds) by their held-out
    /// objective, without labels: L_V + Σ β·HFVAE terms + ζ·L_λ on the
    /// validation codes at each run's exported epoch. Prints one JSON
    /// object: the runs lowest first and the `picked` folder.
    Pick(PickArgs),
}

/// `scantag train pick`.
#[derive(Debug, Args)]
pub struct PickArgs {
    /// Run folders (`train vae --out`) or model folders, two or more.
    #[arg(required = true, num_args = 1..)]
    pub runs: Vec<PathBuf>,
}

/// Flags shared by both levels.
#[derive(Debug, Args)]
pub struct Common {
    /// Training config (configs/*.toml).
    #[arg(long)]
    pub config: PathBuf,
    /// Dataset folder (from `scantag data bodies|digits`).
    #[arg(long)]
    pub data: PathBuf,
    /// Output folder: checkpoints, metrics.csv/json/png.
    #[arg(long)]
    pub out: PathBuf,
    /// Continue from the checkpoint in --out (same config required).
    #[arg(long)]
    pub resume: bool,
    /// Override the config's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Override the number of epochs.
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Progress bars (default: when stderr is a terminal).
    #[arg(long)]
    pub progress: bool,
}

/// `scantag train ae`.
#[derive(Debug, Args)]
pub struct AeArgs {
    #[command(flatten)]
    pub common: Common,
    /// Start from the encoder and decoder of the AE trained in this folder
    /// (`train ae --out`; same architecture) instead of random weights.
    /// Recorded as the config's `ae.init`, so `--resume` needs it again.
    #[arg(long)]
    pub init: Option<PathBuf>,
}

/// `scantag train vae`.
#[derive(Debug, Args)]
pub struct VaeArgs {
    #[command(flatten)]
    pub common: Common,
    /// Folder of the trained AE (`scantag train ae --out`).
    #[arg(long)]
    pub ae: PathBuf,
    /// Ablation: no Jacobian penalty.
    #[arg(long)]
    pub no_jacobian: bool,
    /// Ablation: no covariance penalty.
    #[arg(long)]
    pub no_covariance: bool,
}

/// The config of `c` with its overrides (`--seed`, `--epochs`, the AE's
/// `--init`) and the text checkpoints record.
fn load_config(
    c: &Common,
    init: Option<&Path>,
    epochs_of: impl Fn(&mut TrainConfig) -> &mut usize,
) -> anyhow::Result<(TrainConfig, String)> {
    let mut cfg =
        TrainConfig::load(&c.config).with_context(|| format!("reading {}", c.config.display()))?;
    if let Some(s) = c.seed {
        cfg.seed = s;
    }
    if let Some(e) = c.epochs {
        *epochs_of(&mut cfg) = e;
    }
    if let Some(dir) = init {
        cfg.ae.init = Some(dir.to_path_buf());
    }
    // The effective config is what checkpoints record and compare — all of
    // it but the epoch counts, so `--resume --epochs N` can extend a run.
    let mut identity = cfg.clone();
    identity.ae.epochs = 0;
    identity.vae.epochs = 0;
    let text = toml::to_string(&identity).context("serialising the config")?;
    Ok((cfg, text))
}

fn stop_flag() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    let s2 = stop.clone();
    // Ctrl-C: finish the step (or the chunk of a re-encode), keep the last
    // epoch checkpoint, exit cleanly.
    let _ = ctrlc::set_handler(move || {
        if !s2.swap(true, Ordering::Relaxed) {
            eprintln!("interrupt: stopping after this step; the last epoch checkpoint is kept");
        }
    });
    stop
}

pub fn run_train(a: TrainArgs) -> anyhow::Result<()> {
    // A training step frees and reallocates the same tensors every step:
    // keep the pages rather than fault them in again (train::allocator).
    #[cfg(feature = "mimalloc")]
    scantag::train::allocator::keep_freed_pages();
    match a.level {
        TrainLevel::Pick(p) => {
            let ranked = scantag::train::pick::rank_runs(&p.runs)?;
            for c in &ranked {
                eprintln!(
                    "{:>12.3}  seed {:>3}  epoch {:>3}  l_v {:.4}  spectral {:.4}  {}",
                    c.objective,
                    c.seed,
                    c.epoch,
                    c.terms.l_v,
                    c.terms.spectral,
                    c.dir.display()
                );
            }
            println!(
                "{}",
                serde_json::json!({"picked": ranked[0].dir, "runs": ranked})
            );
            Ok(())
        }
        TrainLevel::Ae(a) => {
            let (config, config_text) =
                load_config(&a.common, a.init.as_deref(), |c| &mut c.ae.epochs)?;
            let run = scantag::train::ae::AeRun {
                config,
                config_text,
                data: a.common.data.clone(),
                out: a.common.out.clone(),
                resume: a.common.resume,
                progress: a.common.progress || std::io::stderr().is_terminal(),
                stop: stop_flag(),
            };
            let s = scantag::train::ae::train_ae(&run)?;
            eprintln!(
                "ae: {} epochs{} on {} shapes, {:.1} shapes/s, loss {:.5}, validation chamfer {:.5}; checkpoint in {}",
                s.epochs_done,
                if s.stopped { " (stopped)" } else { "" },
                s.shapes,
                s.shapes_per_s,
                s.train_loss,
                s.val_chamfer,
                a.common.out.display()
            );
            println!("{}", serde_json::to_string(&s)?);
            Ok(())
        }
        TrainLevel::Vae(a) => {
            let (config, config_text) = load_config(&a.common, None, |c| &mut c.vae.epochs)?;
            let run = scantag::train::vae::VaeRun {
                config,
                config_text,
                data: a.common.data.clone(),
                ae: a.ae.clone(),
                out: a.common.out.clone(),
                resume: a.common.resume,
                progress: a.common.progress || std::io::stderr().is_terminal(),
                stop: stop_flag(),
                ablation: Ablation {
                    no_jacobian: a.no_jacobian,
                    no_covariance: a.no_covariance,
                },
            };
            let s = scantag::train::vae::train_vae(&run)?;
            eprintln!(
                "vae: {} epochs{} on {} codes, {:.1} shapes/s, loss {:.5}; exported epoch {}; model folder {}",
                s.epochs_done,
                if s.stopped { " (stopped)" } else { "" },
                s.codes,
                s.shapes_per_s,
                s.loss,
                s.selected_epoch,
                a.common.out.display()
            );
            println!("{}", serde_json::to_string(&s)?);
            Ok(())
        }
    }
}

/// `scantag eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    #[command(subcommand)]
    pub task: EvalTask,
}

/// Which evaluation.
#[derive(Debug, Subcommand)]
pub enum EvalTask {
    /// Pose-aware retrieval on held-out bodies (paper §5.3, Table 2).
    Retrieval(RetrievalArgs),
    /// Linear classification of digits from latent segments (paper Table 1).
    Classify(ClassifyArgs),
    /// Pose transfer against the true Anny body of shape B in pose A (#12).
    Transfer(TransferEvalArgs),
    /// Identity, pose and phenotype from recordings with ground truth,
    /// replayed through a pipeline file, against an enrolment (#13).
    Live(LiveEvalArgs),
}

/// `scantag eval live`.
#[derive(Debug, Args)]
pub struct LiveEvalArgs {
    /// Pipeline file: its sources' extrinsics and fusion, preprocessing and
    /// model are used; its sources' URLs, gallery and sinks are not.
    #[arg(long)]
    pub pipeline: PathBuf,
    /// Model folder (default: the pipeline's). Given, it is scored alone:
    /// the pipeline's pose model is dropped unless `--pose-model` names one.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// A model whose z_E replaces the model's (default: the pipeline's
    /// `[model] pose_path`, unless `--model` is given).
    #[arg(long)]
    pub pose_model: Option<PathBuf>,
    /// Random subsets encoded and averaged per frame (default: the
    /// pipeline's `[model] subsets`, else 1), for enrolment and queries.
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..=scantag::pipeline::config::MAX_SUBSETS as i64))]
    pub subsets: Option<u16>,
    /// Enrolment recordings, one per pipeline source, comma-separated, in
    /// the pipeline's source order.
    #[arg(long, value_delimiter = ',', required = true)]
    pub enrol: Vec<PathBuf>,
    /// Query recordings (the same people in other poses), as --enrol.
    #[arg(long, value_delimiter = ',', required = true)]
    pub query: Vec<PathBuf>,
    /// Pose neighbours per query for E_θ.
    #[arg(long, default_value_t = 3)]
    pub k: usize,
    /// JSON on stdout (default: a Markdown table).
    #[arg(long)]
    pub json: bool,
    /// Also score the true body's Laplace–Beltrami spectrum (this many
    /// eigenvalues, from each frame's recorded phenotype and pose): the
    /// ceiling of a code tied to the spectrum. 0: not scored.
    #[arg(long, default_value_t = 0)]
    pub true_spectrum: usize,
    /// The Anny model file (for --true-spectrum).
    #[arg(long, default_value = scantag::body::DEFAULT_MODEL_PATH)]
    pub body_model: PathBuf,
    /// Also write every scored frame (set, sensor, seq, label, phenotype,
    /// height, codes) to this file, one JSON object per line, for an
    /// analysis of one's own. Written atomically.
    #[arg(long)]
    pub frames_out: Option<PathBuf>,
}

fn run_live_eval(l: LiveEvalArgs) -> anyhow::Result<()> {
    use scantag::train::{live_eval, live_score};
    let mut cfg = scantag::pipeline::PipelineConfig::load(&l.pipeline)
        .with_context(|| format!("reading {}", l.pipeline.display()))?;
    if let Some(k) = l.subsets {
        cfg.encoder_subsets = usize::from(k);
    }
    if let Some(m) = &l.model {
        cfg.model = m.clone();
        cfg.pose_model = None;
    }
    if let Some(p) = &l.pose_model {
        cfg.pose_model = Some(p.clone());
    }
    let (mut enrolled, _) =
        live_eval::collect(&cfg, &l.enrol).context("replaying the enrolment")?;
    let (mut queries, _) = live_eval::collect(&cfg, &l.query).context("replaying the queries")?;
    if l.true_spectrum > 0 {
        let model = scantag::body::BodyModel::load(&l.body_model)
            .with_context(|| format!("loading {}", l.body_model.display()))?;
        for set in [&mut enrolled, &mut queries] {
            scantag::train::live_spectrum::add_true_spectra(set, &model, l.true_spectrum)
                .context("the true bodies' spectra")?;
        }
    }
    let r = live_score::score(&enrolled, &queries, l.k)?;
    if let Some(path) = &l.frames_out {
        live_eval::write_frames(path, &enrolled, &queries)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if l.json {
        // Which models made the codes scored, beside the figures.
        let mut v = serde_json::to_value(&r)?;
        v["model"] = serde_json::json!(cfg.model);
        v["pose_model"] = serde_json::json!(cfg.pose_model);
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    match &cfg.pose_model {
        Some(p) => println!(
            "model {}, z_E from the pose model {}\n",
            cfg.model.display(),
            p.display()
        ),
        None => println!("model {}\n", cfg.model.display()),
    }
    let ceiling = if l.true_spectrum > 0 {
        " true spectrum |"
    } else {
        ""
    };
    let rule = "---|".repeat(r.spaces.len() + 2);
    println!("| | X | z | z_E | z_I | height alone |{ceiling} chance |\n|{rule}");
    let row = |f: &dyn Fn(&live_score::SpaceScore) -> f64| {
        r.spaces
            .iter()
            .map(|s| format!("{:.2}", f(s)))
            .collect::<Vec<_>>()
            .join(" | ")
    };
    type Rate = fn(&live_score::SpaceScore) -> f64;
    let identity_rows: [(&str, Rate, f64); 4] = [
        ("identity top-1", |s| s.identity_top1, r.chance_top1),
        ("identity top-3", |s| s.identity_top3, r.chance_top3),
        (
            "identity top-1, person mean",
            |s| s.identity_mean_top1,
            r.chance_top1,
        ),
        (
            "identity top-3, person mean",
            |s| s.identity_mean_top3,
            r.chance_top3,
        ),
    ];
    for (title, rate, chance) in identity_rows {
        println!("| {title} | {} | {chance:.2} |", row(&rate));
    }
    // Where the enrolment cannot fit the metric (N − P ≤ width): "–".
    let whitened: Vec<String> = r
        .spaces
        .iter()
        .map(|s| {
            s.identity_whitened_mean_top1
                .map_or("–".into(), |v| format!("{v:.2}"))
        })
        .collect();
    println!(
        "| identity top-1, person mean, whitened within people | {} | {:.2} |",
        whitened.join(" | "),
        r.chance_top1
    );
    println!("| E_θ (top-{}) | {} | 1.00 |", r.k, row(&|s| s.e_theta));
    println!(
        "\nE_θ floor (the true poses' own top-{} neighbours among the enrolled frames): {:.2}",
        r.k, r.e_theta_floor
    );
    let names: Vec<&String> = r.readout.keys().collect();
    let values: Vec<String> = r.readout.values().map(|v| format!("{v:.2}")).collect();
    println!(
        "\n| z_I read-out, MSE / variance | {} | mean |\n|---|{}---|",
        names
            .iter()
            .map(|n| n.as_str())
            .collect::<Vec<_>>()
            .join(" | "),
        "---|".repeat(names.len())
    );
    println!(
        "| ridge on the enrolment | {} | {:.2} |",
        values.join(" | "),
        r.readout_mean
    );
    if !r.spectrum_readout.is_empty() {
        let cells: Vec<String> = r
            .spectrum_readout
            .iter()
            .map(|(space, v)| format!("{space} {v:.2}"))
            .collect();
        println!(
            "\nTrue log spectrum read out (ridge, MSE / variance, mean over eigenvalues): {}",
            cells.join(", ")
        );
    }
    eprintln!(
        "{} query frames against {} enrolled frames of {} people; identity by the nearest enrolled frame per person, and by the nearest mean of a person's enrolled frames; E_θ divided by its all-pairs mean",
        r.queries, r.enrolled, r.people
    );
    Ok(())
}

/// `scantag eval transfer`.
#[derive(Debug, Args)]
pub struct TransferEvalArgs {
    /// Model folder (needs decoder.onnx).
    #[arg(long)]
    pub model: PathBuf,
    /// Bodies dataset (consecutive test-split bodies are paired).
    #[arg(long)]
    pub data: PathBuf,
    /// Pairs (A, B).
    #[arg(long, default_value_t = 100)]
    pub pairs: usize,
    /// Seed of the point subsets and the true bodies' surface samples.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// JSON on stdout (default: a Markdown table).
    #[arg(long)]
    pub json: bool,
}

/// `scantag eval retrieval`.
#[derive(Debug, Args)]
pub struct RetrievalArgs {
    /// Model folder.
    #[arg(long)]
    pub model: PathBuf,
    /// Bodies dataset (its test split is used, or with --validation the
    /// training split's last bodies).
    #[arg(long)]
    pub data: PathBuf,
    /// Held-out shapes to use (at most).
    #[arg(long, default_value_t = 1000)]
    pub n: usize,
    /// Score the last N bodies of the training split instead of the test
    /// split, to compare settings without looking at the test split; the
    /// model's folder must hold the config it trained with, and the run
    /// must not have trained on them (`ae.max_shapes` at most the split
    /// less N).
    #[arg(long, value_name = "N", conflicts_with = "n")]
    pub validation: Option<usize>,
    /// Neighbours per query (paper: 3).
    #[arg(long, default_value_t = 3)]
    pub k: usize,
    /// Independent encodings (point subsets) to average (paper: 3).
    #[arg(long, default_value_t = 3)]
    pub repeats: usize,
    /// Print the table as JSON on stdout (default: a Markdown table).
    #[arg(long)]
    pub json: bool,
}

/// `scantag eval classify`.
#[derive(Debug, Args)]
pub struct ClassifyArgs {
    /// Model folder (trained on digits).
    #[arg(long)]
    pub model: PathBuf,
    /// Digits dataset.
    #[arg(long)]
    pub data: PathBuf,
    /// Training digits for the classifier (at most).
    #[arg(long, default_value_t = 5000)]
    pub train: usize,
    /// Test digits (at most).
    #[arg(long, default_value_t = 1000)]
    pub test: usize,
    /// JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// Score on the last N digits of the training split instead of the
    /// test split (N = the config's `vae.validation_shapes`: the digits
    /// neither level trained on), to compare settings without looking at
    /// the test split.
    #[arg(long, value_name = "N", conflicts_with = "test")]
    pub validation: Option<usize>,
    /// Also write the digits' codes here, one JSON object per line (`split`,
    /// `digit`, `r`, `x`, `z_r`, `z_e`, `z_i`, ...), for
    /// `scripts/classify_check.py`.
    #[arg(long)]
    pub codes: Option<PathBuf>,
}

pub fn run_eval(a: EvalArgs) -> anyhow::Result<()> {
    let progress = std::io::stderr().is_terminal();
    match a.task {
        EvalTask::Retrieval(r) => {
            let enc = scantag::model::Encoder::load(&r.model)?;
            let data = scantag::train::dataset::Dataset::open(&r.data)?;
            let scored = match r.validation {
                Some(n) => scantag::train::samples::Scored::Validation(n),
                None => scantag::train::samples::Scored::Test(r.n),
            };
            let t = scantag::train::eval::retrieval(&enc, &data, scored, r.k, r.repeats, progress)?;
            if r.json {
                println!("{}", serde_json::to_string_pretty(&t)?);
            } else {
                println!("|  | X | z | z_E | z_I |\n|---|---|---|---|---|");
                let row = |f: &dyn Fn(&scantag::train::eval::RetrievalRow) -> String| {
                    t.rows.iter().map(f).collect::<Vec<_>>().join(" | ")
                };
                println!(
                    "| E_β | {} |",
                    row(&|x| format!("{:.3} ± {:.3}", x.e_beta, x.e_beta_se))
                );
                println!(
                    "| E_θ | {} |",
                    row(&|x| format!("{:.3} ± {:.3}", x.e_theta, x.e_theta_se))
                );
                for (d, name) in scantag::body::PHENOTYPE_LABELS.iter().enumerate() {
                    println!(
                        "| E_β {name} | {} |",
                        row(&|x| format!("{:.3}", x.e_beta_params[d]))
                    );
                }
                println!(
                    "\nFloors (each body's top-{} by its true phenotype / pose): E_β {:.3}, E_θ {:.3}",
                    t.k, t.e_beta_floor, t.e_theta_floor
                );
                eprintln!(
                    "{} held-out {} shapes, top-{}, {} encodings each; errors divided by the all-pairs mean; E_β on standardised phenotype parameters (per parameter below it)",
                    t.shapes, t.scored, t.k, t.repeats
                );
            }
            Ok(())
        }
        EvalTask::Transfer(t) => {
            let enc = scantag::model::Encoder::load(&t.model)?;
            let dec = scantag::model::Decoder::load(&t.model)?;
            let data = scantag::train::dataset::Dataset::open(&t.data)?;
            let r = scantag::train::transfer_eval::transfer_eval(
                &enc, &dec, &data, t.pairs, t.seed, progress,
            )?;
            if t.json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                let f = |m: scantag::train::transfer_eval::MeanSe| {
                    format!("{:.4} ± {:.4}", m.mean, m.se)
                };
                println!(
                    "| Chamfer of the transfer to | mean ± SEM |
|---|---|"
                );
                println!("| the true body (β_B in θ_A) | {} |", f(r.to_truth));
                println!("| A, the pose source | {} |", f(r.to_pose_source));
                println!("| B, the shape source | {} |", f(r.to_shape_source));
                println!(
                    "| (B decoded from its own code, to B) | {} |",
                    f(r.reconstruction)
                );
                println!(
                    "| closer to the truth than to both sources | {:.0} % of pairs |",
                    100.0 * r.closer_to_truth
                );
                eprintln!(
                    "{} held-out pairs, {} points per true body; in the model's input frame (its normalisation: unit radius, or metres for centroid-metric)",
                    r.pairs, r.points
                );
            }
            Ok(())
        }
        EvalTask::Live(l) => run_live_eval(l),
        EvalTask::Classify(c) => {
            let enc = scantag::model::Encoder::load(&c.model)?;
            let data = scantag::train::dataset::Dataset::open(&c.data)?;
            let codes = scantag::train::classify::DigitCodes::encode(
                &enc,
                &data,
                c.train,
                match c.validation {
                    Some(n) => scantag::train::classify::Scored::Validation(n),
                    None => scantag::train::classify::Scored::Test(c.test),
                },
                progress,
            )?;
            if let Some(p) = &c.codes {
                codes.write_jsonl(p)?;
            }
            let t = codes.table();
            if c.json {
                println!("{}", serde_json::to_string_pretty(&t)?);
            } else {
                let names: Vec<&str> = t.rows.iter().map(|r| r.0.as_str()).collect();
                println!("| | {} |", names.join(" | "));
                println!("|---|{}", "---|".repeat(names.len()));
                println!(
                    "| scantag | {} |",
                    t.rows
                        .iter()
                        .map(|r| format!("{:.2}", r.1))
                        .collect::<Vec<_>>()
                        .join(" | ")
                );
                println!(
                    "| paper (Table 1) | 0.32 | 0.47 | 0.60 | 0.64 | 0.68 | 0.88 | 0.88 | 0.98 |"
                );
                eprintln!(
                    "{} training digits, {} {} digits scored",
                    t.train, t.test, t.scored
                );
            }
            Ok(())
        }
    }
}

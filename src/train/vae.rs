//! Level two: the GDVAE on the trained AE's latent space (paper §4): the
//! training loop over [`crate::train::objective`] (per-epoch codes, batches
//! — paired by body for view consistency —, validation, checkpoints), then
//! export of the model folder (encoder.onnx, decoder.onnx, model.json).

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use burn::optim::decay::WeightDecayConfig;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::Device;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::error::{Error, Result};
use crate::model::Encoder;
use crate::train::ae::{floats, load_ae};
use crate::train::checkpoint::{self, CheckpointState};
use crate::train::codes::{batch, encode_codes, paired_order, pose_batch};
use crate::train::config::{Ablation, EpochSelect, TrainConfig};
use crate::train::dataset::{Dataset, Split};
use crate::train::eval::RetrievalTruth;
use crate::train::export::XNorm;
use crate::train::nets::Gdvae;
use crate::train::objective::{objective, LOSS_COLUMNS, OPTIONAL_FROM};
use crate::train::samples::{
    cross_pose_validation_samples, load_samples, validation_samples, TrainingSplit, VALIDATION_SEED,
};
use crate::train::validation::{Validation, VALIDATION_COLUMNS};

/// Options of one `scantag train vae` run.
#[derive(Debug, Clone)]
pub struct VaeRun {
    /// Configuration.
    pub config: TrainConfig,
    /// Its text (kept in checkpoints).
    pub config_text: String,
    /// Dataset folder.
    pub data: PathBuf,
    /// Trained AE folder.
    pub ae: PathBuf,
    /// Output: checkpoints, metrics and the exported model folder.
    pub out: PathBuf,
    /// Continue from the checkpoint in `out`.
    pub resume: bool,
    /// Progress bars.
    pub progress: bool,
    /// Stop request.
    pub stop: Arc<AtomicBool>,
    /// Penalties switched off.
    pub ablation: Ablation,
}

/// What a VAE run did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct VaeSummary {
    /// Epochs completed.
    pub epochs_done: usize,
    /// The epoch whose weights were exported (or would be).
    pub selected_epoch: usize,
    /// Stopped early on request.
    pub stopped: bool,
    /// Training codes (shapes × augment copies).
    pub codes: usize,
    /// Codes per second.
    pub shapes_per_s: f64,
    /// Last epoch's total loss.
    pub loss: f64,
    /// Whether the model folder was written.
    pub exported: bool,
}

/// Every column of the VAE log: the loss terms, the validation figures
/// ([`VALIDATION_COLUMNS`]), then throughput.
pub fn vae_columns() -> Vec<&'static str> {
    let mut c = LOSS_COLUMNS.to_vec();
    c.extend(VALIDATION_COLUMNS);
    c.push("shapes_per_s");
    c
}

/// Loads the pose teacher (`vae.pose_teacher`) and checks that it takes
/// the inputs this run's AE takes and gives a z_E of this run's width.
///
/// # Errors
/// [`Error::InvalidParameter`] naming the mismatch; the loader's errors.
fn pose_teacher(dir: &std::path::Path, cfg: &TrainConfig) -> Result<Encoder> {
    let t = Encoder::load(dir)?;
    let c = &t.card;
    let mismatch = if c.arch.z_e != cfg.arch.z_e {
        Some(format!(
            "|z_E| {} (this config: {})",
            c.arch.z_e, cfg.arch.z_e
        ))
    } else if c.input_points != cfg.ae.input_points {
        Some(format!(
            "{} input points (this config: {})",
            c.input_points, cfg.ae.input_points
        ))
    } else if c.normalization != cfg.ae.normalization {
        Some(format!(
            "normalisation {:?} (this config: {:?})",
            c.normalization, cfg.ae.normalization
        ))
    } else {
        None
    };
    match mismatch {
        Some(m) => Err(Error::invalid(
            "vae.pose_teacher",
            format!("{}: the teacher has {m}", dir.display()),
        )),
        None => {
            tracing::info!(teacher = %dir.display(), weight = cfg.vae.pose_distill, "distilling the teacher's z_E");
            Ok(t)
        }
    }
}

/// Trains the GDVAE on the AE's codes and exports the model folder.
///
/// # Errors
/// Bad data or AE folder, a mismatched checkpoint, or an I/O failure.
pub fn train_vae(run: &VaeRun) -> Result<VaeSummary> {
    let cfg = &run.config;
    std::fs::create_dir_all(&run.out).map_err(|e| Error::io(&run.out, e))?;
    let device = Device::flex().autodiff();
    device.seed(cfg.seed);
    let ae = load_ae(&run.ae, cfg, &device)?;
    let teacher = match &cfg.vae.pose_teacher {
        Some(dir) if cfg.vae.pose_distill > 0.0 => Some(pose_teacher(dir, cfg)?),
        _ => None,
    };
    let data = Dataset::open(&run.data)?;
    let split = TrainingSplit::of_dataset(&data, cfg.ae.max_shapes, cfg.vae.validation_shapes)?;
    let n_val = split.validation;
    let train = load_samples(
        &data,
        Split::Train,
        cfg.ae.surface_points,
        0,
        Some(split.train),
        cfg.views.as_ref().map(|v| (v, cfg.seed)),
        run.progress,
    )?;
    // The validation shapes come after the AE's training shapes: neither
    // level trains on them. Their views are the same for every seed
    // (VALIDATION_SEED), so seeded runs are scored on one set.
    let val = validation_samples(&data, &split, cfg.ae.surface_points, cfg.views.as_ref())?;
    let val_truth = if val.is_empty() || val.iter().any(|s| s.record.phenotype.is_none()) {
        None
    } else {
        Some(RetrievalTruth::of(&val)?)
    };
    tracing::info!(
        shapes = train.len(),
        copies = cfg.vae.augment_copies,
        "encoding AE codes"
    );
    // Epoch e's encoding (`fresh_codes`) is seeded by e; epoch 0's is the
    // one-off encoding, so the standardisation below and a resumed run see
    // the same codes as an uninterrupted one.
    let encode_epoch = |epoch: usize| {
        encode_codes(
            &ae,
            &train,
            cfg,
            cfg.vae.augment_copies,
            cfg.vae.rotation_deg,
            cfg.seed ^ 0xc0de ^ (epoch as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15),
            teacher.as_ref(),
            Some(run.stop.as_ref()),
            &device,
        )
    };
    // A stop before the first epoch (both encodings look at the flag) ends
    // the call with the checkpoint as it was.
    let stopped_early = || {
        Error::invalid(
            "training",
            "stopped while encoding the codes, before any epoch; the checkpoint (if any) is unchanged",
        )
    };
    let mut codes = encode_epoch(0)?.ok_or_else(stopped_early)?;
    let mut val_codes = encode_codes(
        &ae,
        &val,
        cfg,
        1,
        0.0,
        VALIDATION_SEED ^ 0x7e57,
        None,
        Some(run.stop.as_ref()),
        &device,
    )?
    .ok_or_else(stopped_early)?;
    // Runs on views: the same held-out bodies seen once more, each in
    // another held-out body's pose, for the held-out view consistency and
    // one-view identity of z_I.
    let mut second_view = match &cfg.views {
        Some(views) => Some(
            encode_codes(
                &ae,
                &cross_pose_validation_samples(&data, &split, cfg.ae.surface_points, views)?,
                cfg,
                1,
                0.0,
                VALIDATION_SEED ^ 0x7e58,
                None,
                Some(run.stop.as_ref()),
                &device,
            )?
            .ok_or_else(stopped_early)?,
        ),
        None => None,
    };
    // The GDVAE works on standardised X (folded back into the graphs on export).
    let x_norm = XNorm::of(&codes.x, cfg.arch.latent);
    x_norm.apply(&mut codes.x);
    x_norm.apply(&mut val_codes.x);
    if let Some(b) = second_view.as_mut() {
        x_norm.apply(&mut b.x);
    }
    let validation = Validation {
        codes: val_codes,
        truth: val_truth,
        second_view,
    };
    if codes.len < cfg.vae.batch {
        return Err(Error::invalid(
            "data",
            format!(
                "{} codes, fewer than one batch of {}",
                codes.len, cfg.vae.batch
            ),
        ));
    }
    let vae = Gdvae::new(
        &cfg.arch,
        &cfg.vae.spectral_widths,
        cfg.vae.spectrum_len,
        &device,
    );
    let adam = AdamConfig::new().with_weight_decay(
        (cfg.vae.weight_decay > 0.0).then(|| WeightDecayConfig::new(cfg.vae.weight_decay as f32)),
    );
    let optim = adam.init();
    let columns = vae_columns();
    let st = checkpoint::start(
        &run.out,
        "vae",
        &run.config_text,
        run.resume,
        &columns,
        vae,
        optim,
    )?;
    let (mut vae, mut optim, mut log) = (st.model, st.optim, st.log);
    let (mut done, mut steps) = (st.epochs_done, st.steps);
    // The best validation epoch so far by the selection criterion (its
    // weights are kept as `vae-best`): held-out l_v unless the labelled
    // diagnostic was asked for.
    let col = |name: &str| columns.iter().position(|c| *c == name);
    let score_col = match cfg.vae.select {
        EpochSelect::Disentanglement => col("val_score"),
        EpochSelect::ValidationLoss | EpochSelect::Last => col("val_l_v"),
    }
    .unwrap_or(columns.len() - 2);
    let criterion = |v: &crate::train::validation::ValidationRow| match cfg.vae.select {
        EpochSelect::Disentanglement => v.score(),
        EpochSelect::ValidationLoss | EpochSelect::Last => v.l_v,
    };
    let mut best: Option<(usize, f64)> = log
        .rows
        .iter()
        .filter(|(_, v)| v.get(score_col).is_some_and(|x| x.is_finite()))
        .map(|(e, v)| (*e, v[score_col]))
        .min_by(|a, b| a.1.total_cmp(&b.1));
    let (mut seen, t_run) = (0usize, Instant::now());
    let mut stopped = false;
    let bsz = cfg.vae.batch;
    let first = done;
    for epoch in first..cfg.vae.epochs {
        if cfg.vae.fresh_codes && epoch > 0 {
            let Some(fresh) = encode_epoch(epoch)? else {
                tracing::warn!(
                    epoch = epoch + 1,
                    "stopped while re-encoding; the last epoch checkpoint is kept"
                );
                stopped = true;
                break;
            };
            codes = fresh;
            x_norm.apply(&mut codes.x);
        }
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed.wrapping_add(977 * epoch as u64 + 5));
        let order = if cfg.vae.paired_views() {
            paired_order(train.len(), cfg.vae.augment_copies, &mut rng)
        } else {
            let mut o: Vec<usize> = (0..codes.len).collect();
            o.shuffle(&mut rng);
            o
        };
        let nb = order.len() / bsz;
        let bar = crate::train::progress::bar(
            nb as u64,
            &format!("vae epoch {}/{}", epoch + 1, cfg.vae.epochs),
            run.progress,
        );
        let mut sums = [0f64; LOSS_COLUMNS.len()];
        // The optional terms a run does not compute are NaN in its log.
        let off = [
            teacher.is_none(),
            cfg.vae.view_consistency <= 0.0,
            cfg.vae.view_contrast <= 0.0,
        ];
        for (k, off) in off.into_iter().enumerate() {
            if off {
                sums[OPTIONAL_FROM + k] = f64::NAN;
            }
        }
        let t0 = Instant::now();
        for bi in 0..nb {
            if run.stop.load(Ordering::Relaxed) {
                stopped = true;
                break;
            }
            let idx = &order[bi * bsz..(bi + 1) * bsz];
            let [r, x, l] = batch(&codes, idx, cfg, &device);
            let pose = pose_batch(&codes, idx, cfg, &device);
            let t = objective(&vae, r, x, l, pose, cfg, run.ablation, codes.len);
            let total = floats(t.total.clone().detach())?[0] as f64;
            if !total.is_finite() {
                return Err(Error::invalid(
                    "training",
                    format!(
                        "VAE loss became {total} at epoch {} step {bi}; lower vae.lr",
                        epoch + 1
                    ),
                ));
            }
            sums[0] += total;
            for (k, p) in t.parts.iter().enumerate() {
                sums[k + 1] += floats(p.clone().detach())?[0] as f64;
            }
            for (k, p) in t.optional().into_iter().enumerate() {
                if let Some(p) = p {
                    sums[OPTIONAL_FROM + k] += floats(p.clone().detach())?[0] as f64;
                }
            }
            let grads = GradientsParams::from_grads(t.total.backward(), &vae);
            vae = optim.step(cfg.vae.lr, vae, grads);
            steps += 1;
            seen += bsz;
            bar.inc(1);
        }
        bar.finish_and_clear();
        if stopped {
            tracing::warn!(
                epoch = epoch + 1,
                "stopped; the last epoch checkpoint is kept"
            );
            break;
        }
        let rate = (nb * bsz) as f64 / t0.elapsed().as_secs_f64();
        let val = validation.measure(&vae, cfg, &device)?;
        let mut row: Vec<f64> = sums.iter().map(|s| s / nb.max(1) as f64).collect();
        row.extend(val.values());
        row.push(rate);
        tracing::info!(
            epoch = epoch + 1,
            loss = row[0],
            l_v = row[1],
            spectral = row[11],
            val_l_v = val.l_v,
            val_score = val.score(),
            "vae epoch"
        );
        log.push(epoch + 1, row);
        done = epoch + 1;
        let c = criterion(&val);
        if c.is_finite() && best.is_none_or(|(_, b)| c < b) {
            best = Some((done, c));
            checkpoint::save_weights(&run.out, "vae-best", &vae)?;
        }
        checkpoint::save(
            &run.out,
            &vae,
            &optim,
            &CheckpointState {
                level: "vae".into(),
                epochs_done: done,
                config: run.config_text.clone(),
                steps,
            },
        )?;
        log.write(&run.out)?;
    }
    let exported = !stopped && done == cfg.vae.epochs;
    let mut selected = done;
    if exported {
        if cfg.vae.select != EpochSelect::Last {
            let (epoch, score) = best.ok_or_else(|| {
                Error::invalid(
                    "vae.select",
                    "no epoch had a finite validation criterion (are the shapes bodies?)",
                )
            })?;
            tracing::info!(epoch, score, "exporting the best validation epoch");
            vae = checkpoint::load_weights(&run.out, "vae-best", vae)?;
            selected = epoch;
        }
        let metrics = serde_json::json!({
            "ae": crate::train::export::last_row(&run.ae.join("metrics.json")),
            "selected_epoch": selected,
            "select": cfg.vae.select,
            "validation_shapes": n_val,
            "validation_seed": VALIDATION_SEED,
            "vae": log.rows.iter().find(|(e, _)| *e == selected).map(|(e, v)| {
                let mut m = serde_json::Map::new();
                m.insert("epoch".into(), (*e).into());
                for (c, x) in columns.iter().zip(v) {
                    m.insert((*c).into(), serde_json::json!(x));
                }
                m
            }),
            "ablation": run.ablation,
            "pose_teacher": teacher.as_ref().map(|t| t.dir.display().to_string()),
        });
        crate::train::export::write_model_folder(
            &run.out,
            &ae,
            &vae,
            &x_norm,
            cfg,
            format!(
                "{} {:?} shapes (dataset seed {}; {} training shapes used), config '{}', seed {}",
                data.manifest.params.count,
                data.manifest.kind,
                data.manifest.params.seed,
                train.len(),
                cfg.name,
                cfg.seed
            ),
            metrics,
        )?;
    }
    Ok(VaeSummary {
        epochs_done: done,
        selected_epoch: selected,
        stopped,
        codes: codes.len,
        shapes_per_s: seen as f64 / t_run.elapsed().as_secs_f64().max(1e-9),
        loss: log.last("loss").unwrap_or(f64::NAN),
        exported,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn booth_config() -> TrainConfig {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        TrainConfig::load(&root.join("configs/small-views-booth.toml")).unwrap()
    }

    /// A teacher whose inputs or z_E differ from the student's is refused
    /// with what differs; the whole-body model fits the booth's config.
    #[test]
    fn a_pose_teacher_must_take_the_same_inputs() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let cfg = booth_config();
        pose_teacher(&root.join("models/small-bodies"), &cfg).unwrap();
        let e = pose_teacher(&root.join("models/small-digits"), &cfg)
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("vae.pose_teacher") && e.contains("|z_E| 5"),
            "{e}"
        );
        let mut other = cfg.clone();
        other.ae.input_points = 512;
        let e = pose_teacher(&root.join("models/small-bodies"), &other)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("256 input points"), "{e}");
    }
}

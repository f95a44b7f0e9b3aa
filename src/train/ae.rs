//! Level one: training the PointNet autoencoder with the max-average
//! Chamfer + Hausdorff loss `L_R = r_C L_C + r_H L_H` (paper §3), random
//! height-axis rotations and random N_S-point subsets as augmentation.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::error::{Error, Result};
use crate::preprocess::Centering;
use crate::train::ae_spectrum::{spectral_mse, SpectrumTargets};
use crate::train::checkpoint::{self, CheckpointState};
use crate::train::config::TrainConfig;
use crate::train::dataset::{Dataset, Split};
use crate::train::eval::RetrievalTruth;
use crate::train::losses::chamfer_hausdorff;
use crate::train::nets::Autoencoder;
use crate::train::samples::{
    augmented_example, augmented_input, flatten, load_samples, validation_samples, Points, Sample,
    TrainingSplit, VALIDATION_SEED,
};
use crate::train::views::ViewsConfig;

/// Options of one `scantag train ae` run.
#[derive(Debug, Clone)]
pub struct AeRun {
    /// Configuration (and its text, kept in checkpoints).
    pub config: TrainConfig,
    /// The config file's text.
    pub config_text: String,
    /// Dataset folder.
    pub data: PathBuf,
    /// Output folder (checkpoints, metrics).
    pub out: PathBuf,
    /// Continue from the checkpoint in `out`.
    pub resume: bool,
    /// Show progress bars.
    pub progress: bool,
    /// Set to stop after the current step (the last epoch checkpoint stays).
    pub stop: Arc<AtomicBool>,
}

/// What a finished (or stopped) AE run did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct AeSummary {
    /// Epochs completed in total.
    pub epochs_done: usize,
    /// Whether it stopped early on request.
    pub stopped: bool,
    /// Training shapes.
    pub shapes: usize,
    /// Shapes per second over this run's steps.
    pub shapes_per_s: f64,
    /// Last epoch's training loss.
    pub train_loss: f64,
    /// Last epoch's Chamfer term on the held-out validation shapes (NaN
    /// without `vae.validation_shapes`).
    pub val_chamfer: f64,
}

/// Metric columns of the AE log.
pub const AE_COLUMNS: [&str; 12] = [
    "loss",
    "chamfer",
    "hausdorff",
    "spectral",
    "distill",
    "val_chamfer",
    "val_hausdorff",
    "val_spectral",
    "val_eb_x",
    "val_et_x",
    "shapes_per_s",
    "lr",
];

/// The AE of `cfg`: with a spectral head when `ae.spectral_weight > 0`.
pub fn new_ae(cfg: &TrainConfig, device: &Device) -> Autoencoder {
    let head = (cfg.ae.spectral_weight > 0.0).then_some(cfg.vae.spectrum_len);
    Autoencoder::new(&cfg.arch, cfg.ae.batch_norm, head, device)
}

/// The AE of `cfg` with the encoder and decoder of the AE trained in
/// `from` (`ae.init`, a warm start); a spectral head of `cfg` starts fresh.
///
/// # Errors
/// When `from` holds no AE run, or one of another architecture.
pub fn warm_start(from: &Path, cfg: &TrainConfig, device: &Device) -> Result<Autoencoder> {
    let src = init_config(from)?;
    let (a, b) = (&src.arch, &cfg.arch);
    // Dropping T-nets is allowed when they are the identity (see below).
    let drop_tnets = b.tnet_after.is_empty() && !a.tnet_after.is_empty();
    let same_tnets = drop_tnets
        || (a.tnet_after == b.tnet_after && a.tnet_conv == b.tnet_conv && a.tnet_fc == b.tnet_fc);
    let same = a.conv == b.conv
        && same_tnets
        && a.fc_encoder == b.fc_encoder
        && a.latent == b.latent
        && a.fc_decoder == b.fc_decoder
        && a.out_points == b.out_points
        && src.ae.batch_norm == cfg.ae.batch_norm;
    if !same {
        return Err(Error::invalid(
            "ae.init",
            format!(
                "{} trained another AE architecture (arch conv/tnet/fc/latent/out_points or ae.batch_norm differ)",
                from.display()
            ),
        ));
    }
    let mut trained = load_ae(from, &src, device)?;
    if drop_tnets {
        // A T-net whose output layer is zero computes T = I (every AE
        // before session 20 trained so): the encoder without it computes
        // the same codes. Any other T-net cannot be dropped.
        for (t, l) in trained.encoder.tnets.iter().zip(&a.tnet_after) {
            let w = floats(t.out.weight.val())?;
            let bias = match &t.out.bias {
                Some(p) => floats(p.val())?,
                None => Vec::new(),
            };
            if w.iter().chain(&bias).any(|v| *v != 0.0) {
                return Err(Error::invalid(
                    "ae.init",
                    format!(
                        "{}: the T-net after layer {l} is not the identity, so it cannot be dropped (arch.tnet_after = [])",
                        from.display()
                    ),
                ));
            }
        }
        trained.encoder.tnets.clear();
        trained.encoder.tnet_after.clear();
    }
    let fresh = new_ae(cfg, device);
    Ok(Autoencoder {
        encoder: trained.encoder,
        decoder: trained.decoder,
        spectral: fresh.spectral,
    })
}

/// The config an AE run in `from` (`ae.init`) recorded.
fn init_config(from: &Path) -> Result<TrainConfig> {
    let state = checkpoint::read_state(from, "ae")?.ok_or_else(|| {
        Error::invalid(
            "ae.init",
            format!("{} holds no AE run (ae.state.json)", from.display()),
        )
    })?;
    toml::from_str(&state.config).map_err(|e| {
        Error::invalid(
            "ae.init",
            format!("{}: its recorded config: {}", from.display(), e.message()),
        )
    })
}

/// The distillation teacher (`ae.distill`): the `ae.init` AE as it was
/// trained, frozen (no autodiff), with its own architecture.
///
/// # Errors
/// When `from` holds no AE run.
pub fn distill_teacher(from: &Path, device: &Device) -> Result<Autoencoder> {
    let src = init_config(from)?;
    Ok(load_ae(from, &src, device)?.valid())
}

/// The augmented inputs of `samples`, in order (one draw of `rng` each).
pub(crate) fn augmented_clouds(
    samples: &[&Sample],
    n_s: usize,
    max_deg: f64,
    centering: Centering,
    rng: &mut ChaCha8Rng,
) -> Result<Vec<Points>> {
    samples
        .iter()
        .map(|s| augmented_input(s, n_s, max_deg, centering, rng))
        .collect()
}

/// One step's batch ([`batch_with_target`]).
pub(crate) struct Batch {
    /// `[B, N_S, 3]` inputs.
    pub input: Tensor<3>,
    /// `[B, M, 3]` reconstruction targets.
    pub target: Tensor<3>,
    /// The whole bodies for the distillation teacher (`n_whole > 0`).
    pub whole: Vec<Points>,
}

/// `[B, N, 3]` from clouds of equal size.
pub(crate) fn cloud_tensor(clouds: &[Points], device: &Device) -> Tensor<3> {
    let n = clouds.first().map(|c| c.len()).unwrap_or(0);
    Tensor::from_data(
        TensorData::new(flatten(clouds), [clouds.len(), n, 3]),
        device,
    )
}

/// Builds the AE's `[B, N_S, 3]` inputs and `[B, M, 3]` reconstruction
/// targets (`M = n_target`, or the inputs themselves when it is 0), and
/// with `n_whole > 0` the teacher's whole bodies
/// ([`crate::train::samples::Augmented::whole`]).
#[allow(clippy::too_many_arguments)] // the augmentation's settings, each named at the call
pub(crate) fn batch_with_target(
    samples: &[&Sample],
    n_s: usize,
    n_target: usize,
    n_whole: usize,
    max_deg: f64,
    centering: Centering,
    rng: &mut ChaCha8Rng,
    device: &Device,
) -> Result<Batch> {
    let mut inputs = Vec::with_capacity(samples.len());
    let mut targets = Vec::with_capacity(samples.len());
    let mut whole = Vec::new();
    for s in samples {
        let a = augmented_example(s, n_s, n_target, n_whole, max_deg, centering, rng)?;
        inputs.push(a.input);
        targets.extend(a.target);
        whole.extend(a.whole);
    }
    let input = cloud_tensor(&inputs, device);
    // n_target = 0: the input is its own target (the same tensor).
    let target = if n_target == 0 {
        input.clone()
    } else {
        cloud_tensor(&targets, device)
    };
    Ok(Batch {
        input,
        target,
        whole,
    })
}

/// Reads a float tensor back.
pub(crate) fn floats<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>> {
    t.into_data()
        .try_to_vec::<f32>()
        .map_err(|e| Error::invalid("tensor", format!("{e:?}")))
}

/// What [`evaluate`] measures on the held-out shapes.
pub(crate) struct HeldOut {
    /// Chamfer and Hausdorff terms, means over the shapes.
    chamfer: f64,
    hausdorff: f64,
    /// The spectral head's error (NaN without one).
    spectral: f64,
    /// The retrieval protocol's E_β and E_θ by X (top 3, one encoding;
    /// NaN for shapes without phenotype and pose, e.g. digits): what the
    /// GDVAE can find in X, against the AE's training budget (#12 item 5).
    e_beta_x: f64,
    e_theta_x: f64,
}

/// Held-out reconstruction terms, the spectral head's error and X's
/// retrieval errors, one pass (all NaN when there are no held-out shapes).
pub(crate) fn evaluate(
    model: &Autoencoder,
    test: &[Sample],
    cfg: &TrainConfig,
    targets: Option<&SpectrumTargets>,
    device: &Device,
) -> Result<HeldOut> {
    if test.is_empty() {
        return Ok(HeldOut {
            chamfer: f64::NAN,
            hausdorff: f64::NAN,
            spectral: f64::NAN,
            e_beta_x: f64::NAN,
            e_theta_x: f64::NAN,
        });
    }
    let mut xs: Vec<Vec<f32>> = Vec::with_capacity(test.len());
    let plain = device.clone().inner();
    let valid = model.valid();
    let mut rng = ChaCha8Rng::seed_from_u64(VALIDATION_SEED ^ 0x7e57);
    let (mut c, mut h, mut sp) = (0.0, 0.0, 0.0);
    for chunk in test.chunks(cfg.ae.batch) {
        let refs: Vec<&Sample> = chunk.iter().collect();
        let Batch {
            input: x, target, ..
        } = batch_with_target(
            &refs,
            cfg.ae.input_points,
            cfg.ae.target_points,
            0,
            0.0,
            cfg.ae.normalization,
            &mut rng,
            &plain,
        )?;
        let (r, code) = valid.encoder.forward(x);
        let width = code.dims()[1];
        xs.extend(floats(code.clone())?.chunks(width).map(<[f32]>::to_vec));
        if let (Some(head), Some(t)) = (&valid.spectral, targets) {
            let e = spectral_mse(head.forward(code.clone()), t.batch(&refs, &plain)?);
            sp += floats(e)?[0] as f64 * chunk.len() as f64;
        }
        let y = valid.decoder.forward(r, code);
        let (lc, lh) = chamfer_hausdorff(target, y, cfg.ae.alpha_c, cfg.ae.alpha_h);
        c += floats(lc.sum())?[0] as f64;
        h += floats(lh.sum())?[0] as f64;
    }
    let m = test.len() as f64;
    let sp = if targets.is_some() { sp / m } else { f64::NAN };
    // Bodies only: digits have no phenotype, and k = 3 needs four shapes.
    let (e_beta_x, e_theta_x) = match RetrievalTruth::of(test) {
        Ok(truth) if test.len() > 3 => {
            let (b, t, _) = truth.score_with_params(&xs, 3);
            (b, t)
        }
        _ => (f64::NAN, f64::NAN),
    };
    Ok(HeldOut {
        chamfer: c / m,
        hausdorff: h / m,
        spectral: sp,
        e_beta_x,
        e_theta_x,
    })
}

/// Trains the AE; checkpoints and metrics land in `run.out`.
///
/// # Errors
/// Bad data, a mismatched checkpoint, or an I/O failure.
pub fn train_ae(run: &AeRun) -> Result<AeSummary> {
    let cfg = &run.config;
    std::fs::create_dir_all(&run.out).map_err(|e| Error::io(&run.out, e))?;
    let data = Dataset::open(&run.data)?;
    tracing::info!(dataset = %run.data.display(), shapes = data.shapes.len(), "loading training shapes");
    // The AE's completion target is the body's own surface: its views stay
    // in the body's own pose (`views.repose` is for the GDVAE's pairs).
    let own_pose = cfg.views.as_ref().map(ViewsConfig::own_pose);
    let views = own_pose.as_ref().map(|v| (v, cfg.seed));
    let split = TrainingSplit::of_dataset(&data, cfg.ae.max_shapes, cfg.vae.validation_shapes)?;
    let train = load_samples(
        &data,
        Split::Train,
        cfg.ae.surface_points,
        0,
        Some(split.train),
        views,
        run.progress,
    )?;
    // Held out of the training split (the GDVAE's validation bodies too),
    // never the test split: these figures may select settings.
    let val = validation_samples(&data, &split, cfg.ae.surface_points, cfg.views.as_ref())?;
    if train.len() < cfg.ae.batch {
        return Err(Error::invalid(
            "data",
            format!(
                "{} training shapes, fewer than one batch of {}",
                train.len(),
                cfg.ae.batch
            ),
        ));
    }
    let targets = if cfg.ae.spectral_weight > 0.0 {
        Some(SpectrumTargets::fit(&train, cfg.vae.spectrum_len)?)
    } else {
        None
    };
    let device = Device::flex().autodiff();
    device.seed(cfg.seed);
    let model = match (&cfg.ae.init, run.resume) {
        (Some(from), false) => {
            tracing::info!(from = %from.display(), "warm start");
            warm_start(from, cfg, &device)?
        }
        _ => new_ae(cfg, &device),
    };
    let teacher = match &cfg.ae.init {
        _ if cfg.ae.distill == 0.0 => None,
        Some(from) => {
            tracing::info!(from = %from.display(), weight = cfg.ae.distill, "distilling whole-body codes");
            Some(distill_teacher(from, &device)?)
        }
        None => return Err(Error::invalid(
            "ae.distill",
            "needs a teacher: the AE whose whole-body codes the views learn (--init or ae.init)",
        )),
    };
    let plain = device.clone().inner();
    let optim = AdamConfig::new().init();
    let st = checkpoint::start(
        &run.out,
        "ae",
        &run.config_text,
        run.resume,
        &AE_COLUMNS,
        model,
        optim,
    )?;
    let (mut model, mut optim, mut log) = (st.model, st.optim, st.log);
    let (mut done, mut steps) = (st.epochs_done, st.steps);
    let (mut shapes_run, t_run) = (0usize, Instant::now());
    let mut stopped = false;
    let first = done;
    for epoch in first..cfg.ae.epochs {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed.wrapping_add(epoch as u64 * 7919));
        let mut order: Vec<usize> = (0..train.len()).collect();
        order.shuffle(&mut rng);
        let batches = order.len() / cfg.ae.batch;
        let bar = crate::train::progress::bar(
            batches as u64,
            &format!("ae epoch {}/{}", epoch + 1, cfg.ae.epochs),
            run.progress,
        );
        let (mut sl, mut sc, mut sh, mut ss, mut sd) = (0.0, 0.0, 0.0, 0.0, 0.0);
        let t0 = Instant::now();
        for bi in 0..batches {
            if run.stop.load(Ordering::Relaxed) {
                stopped = true;
                break;
            }
            let refs: Vec<&Sample> = order[bi * cfg.ae.batch..(bi + 1) * cfg.ae.batch]
                .iter()
                .map(|&i| &train[i])
                .collect();
            let n_whole = if teacher.is_some() {
                cfg.ae.input_points
            } else {
                0
            };
            let Batch {
                input: x,
                target,
                whole,
            } = batch_with_target(
                &refs,
                cfg.ae.input_points,
                cfg.ae.target_points,
                n_whole,
                cfg.ae.rotation_deg,
                cfg.ae.normalization,
                &mut rng,
                &device,
            )?;
            // The teacher's codes of the whole bodies: constants of the step.
            let taught = match &teacher {
                Some(t) => {
                    let code = t.encoder.forward(cloud_tensor(&whole, &plain)).1;
                    let dims = code.dims();
                    Some(Tensor::<2>::from_data(
                        TensorData::new(floats(code)?, dims),
                        &device,
                    ))
                }
                None => None,
            };
            let (r, code) = model.encoder.forward(x);
            let distill = taught.map(|t| {
                let d = code.clone() - t;
                (d.clone() * d).mean()
            });
            let spectral = match (&model.spectral, &targets) {
                (Some(head), Some(t)) => Some(spectral_mse(
                    head.forward(code.clone()),
                    t.batch(&refs, &device)?,
                )),
                _ => None,
            };
            let y = model.decoder.forward(r, code);
            let (lc, lh) = chamfer_hausdorff(target, y, cfg.ae.alpha_c, cfg.ae.alpha_h);
            let (lc, lh) = (lc.mean(), lh.mean());
            let mut loss = lc.clone().mul_scalar(cfg.ae.r_c) + lh.clone().mul_scalar(cfg.ae.r_h);
            if let Some(e) = spectral {
                ss += floats(e.clone().detach())?[0] as f64;
                loss = loss + e.mul_scalar(cfg.ae.spectral_weight);
            }
            if let Some(e) = distill {
                sd += floats(e.clone().detach())?[0] as f64;
                loss = loss + e.mul_scalar(cfg.ae.distill);
            }
            let lv = floats(loss.clone().detach())?[0] as f64;
            if !lv.is_finite() {
                return Err(Error::invalid(
                    "training",
                    format!(
                        "AE loss became {lv} at epoch {} step {bi}; lower ae.lr",
                        epoch + 1
                    ),
                ));
            }
            sl += lv;
            sc += floats(lc.detach())?[0] as f64;
            sh += floats(lh.detach())?[0] as f64;
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            model = optim.step(cfg.ae.lr, model, grads);
            steps += 1;
            shapes_run += cfg.ae.batch;
            bar.inc(1);
            bar.set_message(format!(
                "ae epoch {}/{} loss {:.4}",
                epoch + 1,
                cfg.ae.epochs,
                sl / (bi + 1) as f64
            ));
        }
        bar.finish_and_clear();
        if stopped {
            tracing::warn!(
                epoch = epoch + 1,
                "stopped; the last epoch checkpoint is kept"
            );
            break;
        }
        let nb = batches.max(1) as f64;
        let held = evaluate(&model, &val, cfg, targets.as_ref(), &device)?;
        let (tc, th, ts) = (held.chamfer, held.hausdorff, held.spectral);
        let rate = (batches * cfg.ae.batch) as f64 / t0.elapsed().as_secs_f64();
        let train_spectral = if targets.is_some() { ss / nb } else { f64::NAN };
        let train_distill = if teacher.is_some() { sd / nb } else { f64::NAN };
        log.push(
            epoch + 1,
            vec![
                sl / nb,
                sc / nb,
                sh / nb,
                train_spectral,
                train_distill,
                tc,
                th,
                ts,
                held.e_beta_x,
                held.e_theta_x,
                rate,
                cfg.ae.lr,
            ],
        );
        tracing::info!(
            epoch = epoch + 1,
            loss = sl / nb,
            chamfer = sc / nb,
            hausdorff = sh / nb,
            val_chamfer = tc,
            val_spectral = ts,
            val_eb_x = held.e_beta_x,
            val_et_x = held.e_theta_x,
            shapes_per_s = rate,
            "ae epoch"
        );
        done = epoch + 1;
        checkpoint::save(
            &run.out,
            &model,
            &optim,
            &CheckpointState {
                level: "ae".into(),
                epochs_done: done,
                config: run.config_text.clone(),
                steps,
            },
        )?;
        log.write(&run.out)?;
    }
    Ok(AeSummary {
        epochs_done: done,
        stopped,
        shapes: train.len(),
        shapes_per_s: shapes_run as f64 / t_run.elapsed().as_secs_f64().max(1e-9),
        train_loss: log.last("loss").unwrap_or(f64::NAN),
        val_chamfer: log.last("val_chamfer").unwrap_or(f64::NAN),
    })
}

/// Loads a trained AE from a training output folder.
///
/// # Errors
/// When the folder lacks `ae.weights.bpk` or it does not fit `cfg`.
pub fn load_ae(dir: &Path, cfg: &TrainConfig, device: &Device) -> Result<Autoencoder> {
    checkpoint::load_weights(dir, "ae", new_ae(cfg, device))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    /// A warm start takes the trained encoder and decoder as they are (the
    /// same codes and reconstructions, bit for bit), gives a config with a
    /// spectral head a fresh one, and refuses another architecture.
    #[test]
    fn a_warm_start_keeps_the_trained_encoder_and_decoder() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let src = TrainConfig::load(&root.join("configs/small-metric.toml")).unwrap();
        let device = Device::flex().autodiff();
        device.seed(5);
        let trained = new_ae(&src, &device);
        let d = tempfile::tempdir().unwrap();
        let state = CheckpointState {
            level: "ae".into(),
            epochs_done: 1,
            config: toml::to_string(&src).unwrap(),
            steps: 1,
        };
        let optim = AdamConfig::new().init();
        checkpoint::save(d.path(), &trained, &optim, &state).unwrap();

        let mut cfg = src.clone();
        cfg.ae.spectral_weight = 1.0;
        cfg.ae.init = Some(d.path().to_path_buf());
        device.seed(6);
        let warm = warm_start(d.path(), &cfg, &device).unwrap();
        assert!(warm.spectral.is_some(), "the config's spectral head");
        let x = Tensor::<3>::random([2, 64, 3], Distribution::Uniform(-0.5, 0.5), &device);
        let out = |m: &Autoencoder| -> (Vec<f32>, Vec<f32>) {
            let v = m.valid();
            let x = Tensor::<3>::from_data(x.to_data(), &device.clone().inner());
            let (r, code) = v.encoder.forward(x);
            let y = v.decoder.forward(r, code.clone());
            (floats(code).unwrap(), floats(y).unwrap())
        };
        assert_eq!(out(&trained), out(&warm), "codes and reconstructions");
        // A randomly initialised AE of the same seed is not the trained one.
        device.seed(6);
        assert_ne!(out(&trained).0, out(&new_ae(&cfg, &device)).0);

        // The fresh T-net is the identity (a zero output layer): without it
        // the encoder computes the same codes, up to rounding.
        let mut no_tnet = cfg.clone();
        no_tnet.arch.tnet_after.clear();
        let dropped = warm_start(d.path(), &no_tnet, &device).unwrap();
        assert!(dropped.encoder.tnets.is_empty());
        let (c0, y0) = out(&trained);
        let (c1, y1) = out(&dropped);
        let close = |a: &[f32], b: &[f32]| {
            a.iter()
                .zip(b)
                .all(|(p, q)| (p - q).abs() <= 1e-5 * (1.0 + p.abs()))
        };
        assert!(
            close(&c0, &c1) && close(&y0, &y1),
            "codes without the identity T-net"
        );
        // A trained (non-zero) T-net is refused.
        let mut moved = new_ae(&src, &device);
        let t = &mut moved.encoder.tnets[0];
        t.out.weight = t.out.weight.clone().map(|w| w.add_scalar(0.01));
        let d2 = tempfile::tempdir().unwrap();
        checkpoint::save(d2.path(), &moved, &optim, &state).unwrap();
        let e = warm_start(d2.path(), &no_tnet, &device).err().unwrap();
        assert!(e.to_string().contains("not the identity"), "{e}");

        let mut other = cfg.clone();
        other.arch.latent += 1;
        let e = warm_start(d.path(), &other, &device).err().unwrap();
        assert!(e.to_string().contains("architecture"), "{e}");
        let e = warm_start(&d.path().join("none"), &cfg, &device)
            .err()
            .unwrap();
        assert!(e.to_string().contains("no AE run"), "{e}");
    }
}

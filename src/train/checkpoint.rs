//! Training checkpoints: the module's weights, the optimizer's state and a
//! small JSON of where training stands, each written atomically, so a run
//! stopped at any point (Ctrl-C, power loss) resumes from the last epoch
//! boundary with `--resume`.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::store::ModuleRecord;
use serde::{Deserialize, Serialize};

use crate::cloud::write_atomically;
use crate::error::{Error, Location, Result};

/// Where training stands.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointState {
    /// "ae" or "vae".
    pub level: String,
    /// Epochs completed.
    pub epochs_done: usize,
    /// The config it was trained with (TOML text), to refuse a mismatched resume.
    pub config: String,
    /// Optimizer steps taken.
    pub steps: u64,
}

fn paths(dir: &Path, level: &str) -> (PathBuf, PathBuf, PathBuf) {
    (
        dir.join(format!("{level}.weights.bpk")),
        dir.join(format!("{level}.optim.bpk")),
        dir.join(format!("{level}.state.json")),
    )
}

fn record_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Model {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// Saves weights, optimizer state and `state` for `level` into `dir`.
///
/// # Errors
/// When serialisation or a write fails.
pub fn save<M: Module>(
    dir: &Path,
    model: &M,
    optim: &ModuleOptimizer,
    state: &CheckpointState,
) -> Result<()> {
    let (_, o, s) = paths(dir, &state.level);
    save_weights(dir, &state.level, model)?;
    let ob = optim.into_bytes().map_err(|e| record_err(&o, e))?;
    write_atomically(&o, |f| f.write_all(&ob))?;
    let sj = serde_json::to_vec_pretty(state).map_err(|e| record_err(&s, e))?;
    // The state file goes last: it names a complete checkpoint.
    write_atomically(&s, |f| f.write_all(&sj))
}

/// Saves only the weights of `model` as `level` in `dir` (atomically).
///
/// # Errors
/// When serialisation or the write fails.
pub fn save_weights<M: Module>(dir: &Path, level: &str, model: &M) -> Result<()> {
    let (w, _, _) = paths(dir, level);
    // BatchNorm's running statistics (burn's `RunningState`) keep the last
    // update aside per thread; `valid()` folds it in (the state is shared
    // with `model`), so the record holds the statistics a validation pass
    // sees, not those of one step before — and a resumed run continues
    // bit for bit (`a_resumed_run_steps_as_the_uninterrupted_one`).
    drop(model.valid());
    let wb = model
        .clone()
        .into_record()
        .into_bytes()
        .map_err(|e| record_err(&w, e))?;
    write_atomically(&w, |f| f.write_all(&wb))
}

/// Loads only the weights of `level` from `dir` into `model`.
///
/// # Errors
/// When the file is missing or does not fit the module.
pub fn load_weights<M: Module>(dir: &Path, level: &str, model: M) -> Result<M> {
    let (w, _, _) = paths(dir, level);
    let bytes = std::fs::read(&w).map_err(|e| Error::io(&w, e))?;
    let rec = ModuleRecord::from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
        .map_err(|e| record_err(&w, e))?;
    model.try_load_record(rec).map_err(|e| record_err(&w, e))
}

/// Reads where the run of `level` in `dir` stands, if it has a checkpoint.
///
/// # Errors
/// When the state file cannot be read or parsed.
pub fn read_state(dir: &Path, level: &str) -> Result<Option<CheckpointState>> {
    let (_, _, s) = paths(dir, level);
    if !s.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&s).map_err(|e| Error::io(&s, e))?;
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|e| Error::parse(&s, Location::Line(e.line()), e.to_string()))
}

/// Loads a checkpoint of `level` if `dir` has one: (model, optimizer, state).
///
/// # Errors
/// When a file is damaged or the checkpoint was made with another config.
pub fn load<M: Module>(
    dir: &Path,
    level: &str,
    config_text: &str,
    model: M,
    optim: ModuleOptimizer,
) -> Result<Option<(M, ModuleOptimizer, CheckpointState)>> {
    let (_, o, s) = paths(dir, level);
    let Some(state) = read_state(dir, level)? else {
        return Ok(None);
    };
    if state.config != config_text {
        return Err(Error::parse(
            &s,
            Location::Header,
            "the checkpoint was made with a different config; use the same file or a new --out",
        ));
    }
    let model = load_weights(dir, level, model)?;
    let ob = std::fs::read(&o).map_err(|e| Error::io(&o, e))?;
    let optim = optim
        .from_bytes(burn::tensor::Bytes::from_bytes_vec(ob))
        .map_err(|e| record_err(&o, e))?;
    Ok(Some((model, optim, state)))
}

/// Where a run begins: fresh, or (with `resume`) from the checkpoint of
/// `level` in `dir` with its metrics log. A fresh start over an existing
/// checkpoint is refused, so nothing is overwritten by accident.
pub struct Start<M> {
    /// The module (loaded when resuming).
    pub model: M,
    /// The optimizer (its state loaded when resuming).
    pub optim: ModuleOptimizer,
    /// Epochs already done.
    pub epochs_done: usize,
    /// Optimizer steps already taken.
    pub steps: u64,
    /// The metrics so far.
    pub log: crate::train::metrics::MetricsLog,
}

/// Starts or resumes a run of `level` in `dir`.
///
/// # Errors
/// `--resume` without a checkpoint, a fresh start over one, a checkpoint of
/// another config, or damaged files.
pub fn start<M: Module>(
    dir: &Path,
    level: &str,
    config_text: &str,
    resume: bool,
    columns: &[&str],
    model: M,
    optim: ModuleOptimizer,
) -> Result<Start<M>> {
    let fresh = crate::train::metrics::MetricsLog::new(columns);
    if !resume {
        if paths(dir, level).2.exists() {
            return Err(Error::invalid(
                "--out",
                format!(
                    "{} already holds a {level} checkpoint; pass --resume or choose another folder",
                    dir.display()
                ),
            ));
        }
        return Ok(Start {
            model,
            optim,
            epochs_done: 0,
            steps: 0,
            log: fresh,
        });
    }
    let Some((model, optim, s)) = load(dir, level, config_text, model, optim)? else {
        return Err(Error::invalid(
            "--resume",
            format!("no {level} checkpoint in {}", dir.display()),
        ));
    };
    let log = crate::train::metrics::MetricsLog::load(dir, columns, s.epochs_done)?;
    tracing::info!(level, epochs_done = s.epochs_done, "resumed");
    Ok(Start {
        model,
        optim,
        epochs_done: s.epochs_done,
        steps: s.steps,
        log,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use burn::optim::{AdamConfig, GradientsParams};
    use burn::tensor::{Device, Distribution, Tensor};

    use crate::train::config::TrainConfig;
    use crate::train::losses::chamfer_hausdorff;
    use crate::train::nets::Autoencoder;

    fn step(
        m: Autoencoder,
        optim: &mut ModuleOptimizer,
        x: &Tensor<3>,
        lr: f64,
    ) -> (Autoencoder, f32) {
        let (r, code) = m.encoder.forward(x.clone());
        let y = m.decoder.forward(r, code);
        let (lc, lh) = chamfer_hausdorff(x.clone(), y, 0.75, 0.5);
        let loss = lc.mean() + lh.mean().mul_scalar(0.1);
        let value = loss.clone().into_scalar();
        let grads = GradientsParams::from_grads(loss.backward(), &m);
        (optim.step(lr, m, grads), value)
    }

    /// Counts the float parameters that take a gradient.
    struct Trainable(usize);

    impl burn::module::ModuleVisitor for Trainable {
        fn visit_float<const D: usize>(&mut self, p: &burn::module::Param<Tensor<D>>) {
            self.0 += usize::from(p.val().is_require_grad());
        }
    }

    /// A run saved after three Adam steps and resumed in a fresh module and
    /// optimizer takes its next steps exactly as the run that never
    /// stopped: the same losses and, afterwards, the same codes (weights,
    /// Adam's moments and step count, BatchNorm's running statistics all
    /// restored). Until session 20 neither held: the T-net's output layer
    /// was built without a gradient and only trained after a resume, and
    /// the record kept BatchNorm's statistics of one step before.
    #[test]
    fn a_resumed_run_steps_as_the_uninterrupted_one() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let cfg = TrainConfig::load(&root.join("configs/small-metric.toml")).unwrap();
        let device = Device::flex().autodiff();
        device.seed(3);
        let fresh = || Autoencoder::new(&cfg.arch, cfg.ae.batch_norm, None, &device);
        let x = Tensor::<3>::random([4, 64, 3], Distribution::Uniform(-0.5, 0.5), &device);
        let probe = Tensor::<3>::from_data(x.to_data(), &device.clone().inner());
        let codes = |m: &Autoencoder| -> Vec<f32> {
            let c = m.valid().encoder.forward(probe.clone()).1;
            c.into_data().try_to_vec::<f32>().unwrap()
        };
        let (mut m, mut optim) = (fresh(), AdamConfig::new().init());
        for _ in 0..3 {
            m = step(m, &mut optim, &x, 1e-3).0;
        }
        let d = tempfile::tempdir().unwrap();
        let state = CheckpointState {
            level: "ae".into(),
            epochs_done: 1,
            config: "c".into(),
            steps: 3,
        };
        save(d.path(), &m, &optim, &state).unwrap();
        let (mut m2, mut optim2, s2) = load(d.path(), "ae", "c", fresh(), AdamConfig::new().init())
            .unwrap()
            .unwrap();
        assert_eq!(s2, state);
        // As many parameters train before and after loading (BatchNorm's
        // running statistics are visited too, as parameters that do not).
        let (mut ta, mut tb) = (Trainable(0), Trainable(0));
        m.visit(&mut ta);
        m2.visit(&mut tb);
        assert_eq!(ta.0, tb.0, "trainable parameters before / after loading");
        assert_eq!(codes(&m), codes(&m2), "codes right after loading");
        for k in 4..=6 {
            let (a, loss) = step(m, &mut optim, &x, 1e-3);
            let (b, loss2) = step(m2, &mut optim2, &x, 1e-3);
            (m, m2) = (a, b);
            assert_eq!(
                loss.to_bits(),
                loss2.to_bits(),
                "step {k}: {loss} vs resumed {loss2}"
            );
        }
        assert_eq!(codes(&m), codes(&m2), "codes after three resumed steps");
    }
}

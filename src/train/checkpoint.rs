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
    if !s.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&s).map_err(|e| Error::io(&s, e))?;
    let state: CheckpointState = serde_json::from_str(&text)
        .map_err(|e| Error::parse(&s, Location::Line(e.line()), e.to_string()))?;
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

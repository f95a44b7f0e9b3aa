//! Loading a model graph into a tract plan, from either of the two forms a
//! model folder carries: `STEM.onnx` (what training writes, read by tract's
//! ONNX front end behind the `onnx` feature) and `STEM.nnef.tar` (the same
//! graph in tract's NNEF form, written from the ONNX one by
//! [`write_nnef`], read by `tract-nnef` alone, through the two-primitive
//! reader of [`super::nnef_reader`]). A build without the `onnx`
//! feature — the board build, #16 item 7 — carries no ONNX parser, no
//! protobuf and no inference-level operators, and reads the NNEF form only.
//!
//! Both forms end in the same typed graph: the NNEF file is the ONNX graph
//! after tract's typing and decluttering, serialised with deterministic
//! tar headers, so the optimised plans are the same and so are the codes
//! (`tests/model_forms.rs` holds the two to each other on the shipped
//! models, and the shipped NNEF files to a fresh conversion).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use tract_nnef::prelude::*;

use crate::{Error, Result};

/// An [`Error::Model`] naming `path`.
pub(crate) fn model_err(path: &Path, message: impl Into<String>) -> Error {
    Error::Model {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// Which form of a model graph to read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModelFormat {
    /// `STEM.onnx` where this build reads ONNX and the file exists, else
    /// `STEM.nnef.tar`.
    Auto,
    /// `STEM.onnx` (builds with the `onnx` feature only).
    Onnx,
    /// `STEM.nnef.tar`.
    Nnef,
}

/// The NNEF file name of a graph stem (`encoder` → `encoder.nnef.tar`).
pub fn nnef_name(stem: &str) -> String {
    format!("{stem}.nnef.tar")
}

/// The file `format` resolves to for `DIR/STEM`.
///
/// # Errors
/// [`crate::Error::Model`] when ONNX is asked of a build without it.
pub fn graph_path(dir: &Path, stem: &str, format: ModelFormat) -> Result<PathBuf> {
    let onnx = dir.join(format!("{stem}.onnx"));
    let nnef = dir.join(nnef_name(stem));
    match format {
        ModelFormat::Onnx if !cfg!(feature = "onnx") => Err(model_err(
            &onnx,
            "this build reads NNEF only (built without the `onnx` feature)",
        )),
        ModelFormat::Onnx => Ok(onnx),
        ModelFormat::Nnef => Ok(nnef),
        ModelFormat::Auto if cfg!(feature = "onnx") && (onnx.exists() || !nnef.exists()) => {
            Ok(onnx)
        }
        ModelFormat::Auto => Ok(nnef),
    }
}

/// Loads `DIR/STEM` in `format`, checks its input and output names, and
/// returns the optimised plan and the file it came from.
///
/// # Errors
/// [`crate::Error::Model`] naming the file: missing, unreadable, wrong
/// names, or not optimisable.
pub fn load_plan(
    dir: &Path,
    stem: &str,
    format: ModelFormat,
    inputs: &[&str],
    outputs: &[&str],
) -> Result<(Arc<TypedRunnableModel>, PathBuf)> {
    let path = graph_path(dir, stem, format)?;
    if !path.exists() {
        let hint = if cfg!(feature = "onnx") {
            ""
        } else {
            "; this build reads NNEF only: `scantag model nnef DIR` on a full build writes it"
        };
        return Err(model_err(&path, format!("missing{hint}")));
    }
    let typed = if path.extension().is_some_and(|e| e == "onnx") {
        read_onnx(&path)?
    } else {
        super::nnef_reader::nnef_reader()
            .model_for_path(&path)
            .map_err(|e| model_err(&path, format!("not a loadable NNEF model: {e}")))?
    };
    check_names(&typed, &path, inputs, outputs)?;
    let plan =
        optimised_plan(typed).map_err(|e| model_err(&path, format!("cannot optimise: {e}")))?;
    Ok((plan, path))
}

/// tract's optimised plan of `typed`, its max-pools run by
/// [`AxisMax`](super::axis_max::AxisMax) (the same values, faster).
fn optimised_plan(typed: TypedModel) -> TractResult<Arc<TypedRunnableModel>> {
    super::kernels::choose_matmul_kernels();
    let mut optimised = typed.into_optimized()?;
    super::axis_max::use_axis_max(&mut optimised);
    optimised.into_runnable()
}

/// The ONNX file typed and decluttered: the graph both forms share.
#[cfg(feature = "onnx")]
fn read_onnx(path: &Path) -> Result<TypedModel> {
    use tract_onnx::prelude::{Framework as _, InferenceModelExt as _};
    tract_onnx::onnx()
        .model_for_path(path)
        .map_err(|e| model_err(path, format!("not a loadable ONNX model: {e}")))?
        .into_typed()
        .and_then(|m| m.into_decluttered())
        .map_err(|e| model_err(path, format!("cannot type the graph: {e}")))
}

#[cfg(not(feature = "onnx"))]
fn read_onnx(path: &Path) -> Result<TypedModel> {
    Err(model_err(
        path,
        "this build reads NNEF only (built without the `onnx` feature)",
    ))
}

fn check_names(m: &TypedModel, path: &Path, inputs: &[&str], outputs: &[&str]) -> Result<()> {
    let got_in: Vec<String> = m
        .input_outlets()
        .map_err(|e| model_err(path, e.to_string()))?
        .iter()
        .map(|o| m.node(o.node).name.clone())
        .collect();
    if got_in != inputs {
        return Err(model_err(
            path,
            format!("inputs {got_in:?}, expected {inputs:?}"),
        ));
    }
    let got_out: Vec<String> = m
        .output_outlets()
        .map_err(|e| model_err(path, e.to_string()))?
        .iter()
        .map(|o| {
            m.outlet_label(*o)
                .map(str::to_string)
                .unwrap_or_else(|| m.node(o.node).name.clone())
        })
        .collect();
    if got_out != outputs {
        return Err(model_err(
            path,
            format!("outputs {got_out:?}, expected {outputs:?}"),
        ));
    }
    Ok(())
}

/// Writes `DIR/STEM.nnef.tar` from `DIR/STEM.onnx`, atomically: the typed,
/// decluttered graph (symbolic batch and point counts kept) with
/// deterministic tar headers, so the same ONNX file always gives the same
/// bytes. Returns the path written.
///
/// # Errors
/// [`crate::Error::Model`] when the ONNX file does not load or the graph
/// has an operator NNEF cannot express; [`crate::Error::Io`] on writing.
#[cfg(feature = "onnx")]
pub fn write_nnef(dir: &Path, stem: &str) -> Result<PathBuf> {
    let onnx = dir.join(format!("{stem}.onnx"));
    let typed = read_onnx(&onnx)?;
    let out = dir.join(nnef_name(stem));
    let mut bytes = Vec::new();
    tract_nnef::nnef()
        .write_to_tar_with_config(&typed, &mut bytes, false, true)
        .map_err(|e| model_err(&onnx, format!("cannot write as NNEF: {e}")))?;
    crate::cloud::write_atomically(&out, |w| w.write_all(&bytes))?;
    Ok(out)
}

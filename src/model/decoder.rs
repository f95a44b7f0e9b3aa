//! The decoder at run time: `decoder.onnx` (or its NNEF form,
//! [`super::plan`]) loaded with tract, checked
//! against `model.json`, turning codes `(z_R, z_E, z_I)` into points — what
//! pose transfer, interpolation and sampling run on.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use tract_nnef::prelude::*;

use super::decoder_weights::{DecoderOutput, DECODER_INPUTS, DECODER_OUTPUTS};
use super::encoder::read_card;
use super::plan::{load_plan, model_err, ModelFormat};
use super::spec::ModelCard;
use crate::{Error, Result};

/// A loaded decoder.
#[derive(Clone)]
pub struct Decoder {
    plan: Arc<TypedRunnableModel>,
    /// The model card.
    pub card: ModelCard,
    /// The folder.
    pub dir: PathBuf,
}

impl Decoder {
    /// Loads `DIR/decoder.onnx` (or its NNEF form, as
    /// [`super::Encoder::load`] chooses) and checks its inputs and outputs.
    ///
    /// # Errors
    /// [`Error::Model`] naming the file and the mismatch.
    pub fn load(dir: &Path) -> Result<Decoder> {
        Decoder::load_format(dir, ModelFormat::Auto)
    }

    /// [`Decoder::load`] from the graph form `format` names.
    ///
    /// # Errors
    /// As [`Decoder::load`].
    pub fn load_format(dir: &Path, format: ModelFormat) -> Result<Decoder> {
        let card = read_card(dir)?;
        let (plan, path) = load_plan(dir, "decoder", format, &DECODER_INPUTS, &DECODER_OUTPUTS)?;
        let dec = Decoder {
            plan,
            card,
            dir: dir.to_path_buf(),
        };
        let a = &dec.card.arch;
        let probe = dec.decode(&vec![0.0; a.z_r], &vec![0.0; a.z_e], &vec![0.0; a.z_i])?;
        if probe.x.len() != a.latent || probe.points.len() != a.out_points {
            return Err(model_err(
                &path,
                format!(
                    "decodes {} X values and {} points; model.json says {} and {}",
                    probe.x.len(),
                    probe.points.len(),
                    a.latent,
                    a.out_points
                ),
            ));
        }
        Ok(dec)
    }

    /// Decodes one code.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for a wrong width or non-finite value;
    /// [`Error::Model`] if inference fails.
    pub fn decode(&self, z_r: &[f32], z_e: &[f32], z_i: &[f32]) -> Result<DecoderOutput> {
        let a = &self.card.arch;
        for (name, v, w) in [
            ("z_r", z_r, a.z_r),
            ("z_e", z_e, a.z_e),
            ("z_i", z_i, a.z_i),
        ] {
            if v.len() != w {
                return Err(Error::invalid(
                    "code",
                    format!("{name} has {} values, the model takes {w}", v.len()),
                ));
            }
            if !v.iter().all(|x| x.is_finite()) {
                return Err(Error::invalid(
                    "code",
                    format!("{name} has a non-finite value"),
                ));
            }
        }
        let t = |v: &[f32]| -> Result<TValue> {
            Ok(Tensor::from_shape(&[1, v.len()], v)
                .map_err(|e| model_err(&self.dir, e.to_string()))?
                .into_tvalue())
        };
        let out = self
            .plan
            .run(tvec!(t(z_r)?, t(z_e)?, t(z_i)?))
            .map_err(|e| model_err(&self.dir, format!("inference failed: {e}")))?;
        let get = |i: usize| -> Result<Vec<f32>> {
            Ok(out[i]
                .to_plain_array_view::<f32>()
                .map_err(|e| model_err(&self.dir, e.to_string()))?
                .iter()
                .copied()
                .collect())
        };
        let r = get(0)?;
        let pts = get(2)?;
        Ok(DecoderOutput {
            r: [r[0], r[1], r[2], r[3]],
            x: get(1)?,
            points: pts.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect(),
        })
    }
}

//! The encoder at run time: `encoder.onnx` (or its NNEF form,
//! [`super::plan`]) loaded with tract (symbolic batch and point counts, one
//! optimised plan shared across threads), checked against `model.json`
//! before use, turning clouds into [`Codes`].

use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::{Deserialize, Serialize};
use tract_nnef::prelude::*;

use super::plan::model_err;
use super::plan::{load_plan, ModelFormat};
use super::spec::{ModelCard, ENCODER_OUTPUTS};
use crate::{Error, Result};

/// The codes of one cloud: the AE's (R, X) and the GDVAE's posterior means
/// and log-variances per group. `z_*` are the means (what retrieval uses).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Codes {
    /// Unit quaternion (w, x, y, z).
    pub r: [f32; 4],
    /// AE shape code X.
    pub x: Vec<f32>,
    /// z_R mean.
    pub z_r: Vec<f32>,
    /// z_E mean (extrinsic pose).
    pub z_e: Vec<f32>,
    /// z_I mean (intrinsic shape).
    pub z_i: Vec<f32>,
    /// log σ² of z_R, z_E, z_I.
    pub logvar_r: Vec<f32>,
    /// log σ² of z_E.
    pub logvar_e: Vec<f32>,
    /// log σ² of z_I.
    pub logvar_i: Vec<f32>,
}

impl Codes {
    /// The full code z = (z_R, z_E, z_I).
    pub fn z(&self) -> Vec<f32> {
        [self.z_r.as_slice(), &self.z_e, &self.z_i].concat()
    }

    /// The codes of several encodings of one frame (different random
    /// subsets of its points) combined into one: X and the posterior means
    /// averaged, each variance the mean of the variances, the rotation the
    /// normalised sum of the quaternions sign-aligned to the first (q and
    /// −q are one rotation). `None` for no codes; one code comes back
    /// unchanged.
    pub fn mean(codes: &[Codes]) -> Option<Codes> {
        let first = codes.first()?;
        if codes.len() == 1 {
            return Some(first.clone());
        }
        let n = codes.len() as f32;
        let avg = |get: fn(&Codes) -> &Vec<f32>| -> Vec<f32> {
            let mut out = vec![0f32; get(first).len()];
            for c in codes {
                for (o, v) in out.iter_mut().zip(get(c)) {
                    *o += v / n;
                }
            }
            out
        };
        let avg_logvar = |get: fn(&Codes) -> &Vec<f32>| -> Vec<f32> {
            let mut out = vec![0f32; get(first).len()];
            for c in codes {
                for (o, v) in out.iter_mut().zip(get(c)) {
                    *o += v.exp() / n;
                }
            }
            out.iter().map(|v| v.max(f32::MIN_POSITIVE).ln()).collect()
        };
        let mut r = [0f32; 4];
        for c in codes {
            let dot: f32 = c.r.iter().zip(&first.r).map(|(a, b)| a * b).sum();
            let sign = if dot < 0.0 { -1.0 } else { 1.0 };
            for (o, v) in r.iter_mut().zip(&c.r) {
                *o += sign * v;
            }
        }
        let norm = r.iter().map(|v| v * v).sum::<f32>().sqrt();
        let r = if norm > 1e-12 {
            r.map(|v| v / norm)
        } else {
            first.r
        };
        Some(Codes {
            r,
            x: avg(|c| &c.x),
            z_r: avg(|c| &c.z_r),
            z_e: avg(|c| &c.z_e),
            z_i: avg(|c| &c.z_i),
            logvar_r: avg_logvar(|c| &c.logvar_r),
            logvar_e: avg_logvar(|c| &c.logvar_e),
            logvar_i: avg_logvar(|c| &c.logvar_i),
        })
    }
}

/// A loaded encoder.
#[derive(Clone)]
pub struct Encoder {
    plan: Arc<TypedRunnableModel>,
    /// The model card.
    pub card: ModelCard,
    /// The folder.
    pub dir: PathBuf,
    /// The graph file the plan was read from (`encoder.onnx` or
    /// `encoder.nnef.tar`).
    pub graph: PathBuf,
}

/// Reads and validates `model.json`.
///
/// # Errors
/// [`Error::Model`] for a missing or malformed card or an invalid architecture.
pub fn read_card(dir: &Path) -> Result<ModelCard> {
    let p = dir.join("model.json");
    let text =
        std::fs::read_to_string(&p).map_err(|e| model_err(&p, format!("cannot read: {e}")))?;
    let card: ModelCard = serde_json::from_str(&text)
        .map_err(|e| model_err(&p, format!("line {}: {e}", e.line())))?;
    if card.format != "scantag-model" || card.version != 1 {
        return Err(model_err(
            &p,
            format!(
                "format {} v{} (this build reads scantag-model v1)",
                card.format, card.version
            ),
        ));
    }
    card.arch
        .validate()
        .map_err(|e| model_err(&p, e.to_string()))?;
    Ok(card)
}

/// The most points one run of the plan takes: a larger batch is run in
/// chunks of whole clouds. Measured on the shipped encoder (one core,
/// BENCHMARKS.md "Encoder"): 8 clouds of 1,024 points cost 19.5–24.7 ms as
/// one run against 16.7–17.6 ms as eight, while 8 × 256 points, the shipped
/// models' N_S, cost the same either way. The likely cause, not measured:
/// tract evaluates layer by layer, and past ~2,048 points a run's widest
/// activation (points × 256 floats, 2 MB) no longer fits the cache.
pub const POINTS_PER_RUN: usize = 2048;

impl Encoder {
    /// Loads `DIR/encoder.onnx` (or, where this build reads no ONNX or the
    /// folder has none, `DIR/encoder.nnef.tar`) and checks it against
    /// `DIR/model.json`: input `points [B, N, 3]`, the eight outputs by
    /// name, and their widths.
    ///
    /// # Errors
    /// [`Error::Model`] naming the file and the mismatch.
    pub fn load(dir: &Path) -> Result<Encoder> {
        Encoder::load_format(dir, ModelFormat::Auto)
    }

    /// [`Encoder::load`] from the graph form `format` names.
    ///
    /// # Errors
    /// As [`Encoder::load`].
    pub fn load_format(dir: &Path, format: ModelFormat) -> Result<Encoder> {
        let card = read_card(dir)?;
        let (plan, path) = load_plan(dir, "encoder", format, &["points"], &ENCODER_OUTPUTS)?;
        let enc = Encoder {
            plan,
            card,
            dir: dir.to_path_buf(),
            graph: path.clone(),
        };
        // Widths are checked on a dry run: symbolic shapes say little.
        let probe = enc.encode(&[[0.1, 0.2, 0.3], [-0.2, 0.0, 0.5], [0.3, -0.4, 0.1]])?;
        let a = &enc.card.arch;
        for (name, got, want) in [
            ("X", probe.x.len(), a.latent),
            ("mu_r", probe.z_r.len(), a.z_r),
            ("mu_e", probe.z_e.len(), a.z_e),
            ("mu_i", probe.z_i.len(), a.z_i),
        ] {
            if got != want {
                return Err(model_err(
                    &path,
                    format!("output `{name}` has width {got} but model.json says {want}"),
                ));
            }
        }
        tracing::debug!(graph = %enc.graph.display(), "encoder loaded");
        Ok(enc)
    }

    /// Encodes clouds that all have the same point count, as one batch
    /// (run in chunks of at most [`POINTS_PER_RUN`] points).
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for an empty batch, an empty cloud or
    /// unequal point counts; [`Error::Model`] if inference fails.
    pub fn encode_batch(&self, clouds: &[&[[f32; 3]]]) -> Result<Vec<Codes>> {
        let b = clouds.len();
        let n = clouds.first().map(|c| c.len()).unwrap_or(0);
        if b == 0 || n == 0 {
            return Err(Error::invalid(
                "points",
                "nothing to encode (empty batch or cloud)",
            ));
        }
        if let Some(c) = clouds.iter().find(|c| c.len() != n) {
            return Err(Error::invalid(
                "points",
                format!(
                    "batch mixes {n}-point and {}-point clouds; resample first",
                    c.len()
                ),
            ));
        }
        // Runs of at most POINTS_PER_RUN points (a chunk of whole clouds).
        let per_run = (POINTS_PER_RUN / n).clamp(1, b);
        let mut codes = Vec::with_capacity(b);
        for chunk in clouds.chunks(per_run) {
            codes.extend(self.encode_run(chunk, n)?);
        }
        Ok(codes)
    }

    /// One run of the plan on `clouds` (each `n` points, checked).
    fn encode_run(&self, clouds: &[&[[f32; 3]]], n: usize) -> Result<Vec<Codes>> {
        let b = clouds.len();
        let mut flat = Vec::with_capacity(b * n * 3);
        for c in clouds {
            for p in c.iter() {
                if !p.iter().all(|v| v.is_finite()) {
                    return Err(Error::invalid(
                        "points",
                        "non-finite point; run remove_non_finite first",
                    ));
                }
                flat.extend_from_slice(p);
            }
        }
        let input = Tensor::from_shape(&[b, n, 3], &flat)
            .map_err(|e| model_err(&self.dir, e.to_string()))?;
        let out = self
            .plan
            .run(tvec!(input.into_tvalue()))
            .map_err(|e| model_err(&self.dir, format!("inference failed: {e}")))?;
        let col = |i: usize| -> Result<(usize, Vec<f32>)> {
            let v = out[i]
                .to_plain_array_view::<f32>()
                .map_err(|e| model_err(&self.dir, e.to_string()))?;
            let w = v.shape().last().copied().unwrap_or(0);
            Ok((w, v.iter().copied().collect()))
        };
        let cols: Vec<(usize, Vec<f32>)> = (0..8).map(col).collect::<Result<_>>()?;
        Ok((0..b)
            .map(|k| {
                let g = |i: usize| {
                    let (w, ref d) = cols[i];
                    d[k * w..(k + 1) * w].to_vec()
                };
                let r = g(0);
                Codes {
                    r: [r[0], r[1], r[2], r[3]],
                    x: g(1),
                    z_r: g(2),
                    logvar_r: g(3),
                    z_e: g(4),
                    logvar_e: g(5),
                    z_i: g(6),
                    logvar_i: g(7),
                }
            })
            .collect())
    }

    /// The model's own preprocessing: finite points, its point count by a
    /// seeded random subset, its normalisation. What [`Encoder::encode`]
    /// expects; the pipeline runs it in its preprocess stage.
    pub fn input_steps(card: &ModelCard, seed: u64) -> crate::preprocess::Steps {
        crate::preprocess::Steps {
            points: Some((card.input_points, crate::preprocess::Resampling::Random)),
            normalize: Some(card.normalization),
            seed,
            ..Default::default()
        }
    }

    /// [`Encoder::input_steps`], then [`Encoder::encode`].
    ///
    /// # Errors
    /// When nothing is left to encode, or inference fails.
    pub fn encode_cloud(
        &self,
        cloud: &crate::cloud::PointCloud,
        seed: u64,
    ) -> Result<(Codes, crate::preprocess::StepsReport)> {
        let (c, report) = Encoder::input_steps(&self.card, seed).run(cloud)?;
        Ok((self.encode(&c.points)?, report))
    }

    /// Encodes one cloud (latency path).
    ///
    /// # Errors
    /// As [`Encoder::encode_batch`].
    pub fn encode(&self, cloud: &[[f32; 3]]) -> Result<Codes> {
        let mut v = self.encode_batch(&[cloud])?;
        v.pop().ok_or_else(|| model_err(&self.dir, "no output"))
    }
}

/// Writes a model folder (encoder.onnx, decoder.onnx, the encoder's NNEF
/// form for builds without ONNX, model.json) atomically, file by file; model.json last, so a folder with
/// a card is complete.
///
/// # Errors
/// [`Error::Io`] naming the file; [`Error::Model`] if a graph cannot be
/// written as NNEF.
#[cfg(feature = "onnx")]
pub fn write_folder(
    dir: &Path,
    card: &ModelCard,
    weights: &super::weights::EncoderWeights,
    decoder: &super::decoder_weights::DecoderWeights,
) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let bytes = super::onnx::to_bytes(&super::onnx::encoder_model(weights, &card.arch));
    crate::cloud::write_atomically(&dir.join("encoder.onnx"), |w| w.write_all(&bytes))?;
    let bytes = super::onnx::to_bytes(&super::decoder_weights::decoder_model(decoder, &card.arch));
    crate::cloud::write_atomically(&dir.join("decoder.onnx"), |w| w.write_all(&bytes))?;
    super::plan::write_nnef(dir, "encoder")?;
    let json =
        serde_json::to_vec_pretty(card).map_err(|e| Error::invalid("model.json", e.to_string()))?;
    crate::cloud::write_atomically(&dir.join("model.json"), |w| w.write_all(&json))
}

#[cfg(test)]
mod tests {
    use super::Codes;

    fn code(r: [f32; 4], v: f32, logvar: f32) -> Codes {
        Codes {
            r,
            x: vec![v, 2.0 * v],
            z_r: vec![v],
            z_e: vec![v, -v],
            z_i: vec![3.0 * v],
            logvar_r: vec![logvar],
            logvar_e: vec![logvar, logvar],
            logvar_i: vec![logvar],
        }
    }

    #[test]
    fn mean_of_codes_averages_means_and_variances_and_aligns_quaternions() {
        assert!(Codes::mean(&[]).is_none());
        let a = code([1.0, 0.0, 0.0, 0.0], 1.0, 0.0);
        assert_eq!(Codes::mean(std::slice::from_ref(&a)), Some(a.clone()));
        // −q is the rotation q: the average must not cancel to nothing.
        let h = std::f32::consts::FRAC_1_SQRT_2;
        let b = code([-h, -h, 0.0, 0.0], 3.0, 2f32.ln());
        let m = Codes::mean(&[a, b]).unwrap();
        assert_eq!(m.x, vec![2.0, 4.0]);
        assert_eq!(m.z_e, vec![2.0, -2.0]);
        assert_eq!(m.z_i, vec![6.0]);
        // Variances 1 and 2 average to 1.5.
        assert!((m.logvar_i[0] - 1.5f32.ln()).abs() < 1e-6);
        // q₁ = 1, q₂ = −(cos 45°, sin 45°, 0, 0) aligned to +: the mean
        // rotation is the half-way one, 22.5° about x.
        let want = [22.5f32.to_radians().cos(), 22.5f32.to_radians().sin()];
        assert!(
            (m.r[0] - want[0]).abs() < 1e-5 && (m.r[1] - want[1]).abs() < 1e-5,
            "{:?}",
            m.r
        );
        let norm: f32 = m.r.iter().map(|v| v * v).sum();
        assert!((norm - 1.0).abs() < 1e-5);
    }
}

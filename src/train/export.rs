//! Export of trained burn modules into the plain weights the ONNX writer
//! takes (BatchNorm folded into the preceding affine map with its running
//! statistics), and the model folder: encoder.onnx, decoder.onnx, model.json.

use std::path::Path;

use burn::module::Module;
use burn::nn::Linear as BurnLinear;

use crate::error::{Error, Result};
use crate::model::decoder_weights::{DecoderWeights, Head};
use crate::model::spec::ModelCard;
use crate::model::weights::{EncoderWeights, Linear, TNet};
use crate::train::ae::floats;
use crate::train::config::TrainConfig;
use crate::train::nets::{Autoencoder, Dense, Gdvae, Mlp, PointNetEncoder};

/// A burn linear layer as plain weights (`[inputs, outputs]` row-major in both).
///
/// # Errors
/// When a tensor cannot be read back.
pub fn linear(l: &BurnLinear) -> Result<Linear> {
    let [inputs, outputs] = l.weight.val().dims();
    let w = floats(l.weight.val())?;
    let b = match &l.bias {
        Some(b) => floats(b.val())?,
        None => vec![0.0; outputs],
    };
    Ok(Linear {
        inputs,
        outputs,
        w,
        b,
    })
}

/// A [`Dense`] layer with its BatchNorm (eval mode) folded in:
/// `γ (xW + b − μ)/√(σ² + ε) + β = x (W s) + ((b − μ) s + β)`, `s = γ/√(σ² + ε)`.
///
/// # Errors
/// When a tensor cannot be read back.
pub fn dense(d: &Dense) -> Result<Linear> {
    let mut l = linear(&d.linear)?;
    if let Some(bn) = &d.norm {
        let gamma = floats(bn.gamma.val())?;
        let beta = floats(bn.beta.val())?;
        let mean = floats(bn.running_mean.value())?;
        let var = floats(bn.running_var.value())?;
        for o in 0..l.outputs {
            let s = gamma[o] / (var[o] + bn.epsilon as f32).sqrt();
            for i in 0..l.inputs {
                l.w[i * l.outputs + o] *= s;
            }
            l.b[o] = (l.b[o] - mean[o]) * s + beta[o];
        }
    }
    Ok(l)
}

fn denses(ds: &[Dense]) -> Result<Vec<Linear>> {
    ds.iter().map(dense).collect()
}

fn head(m: &Mlp) -> Result<Head> {
    Ok(Head {
        hidden: denses(&m.hidden)?,
        out: linear(&m.out)?,
    })
}

/// Per-point layers, T-nets by the layer they follow, FC layers.
type PointNetWeights = (Vec<Linear>, Vec<(usize, TNet)>, Vec<Linear>);

fn pointnet(e: &PointNetEncoder) -> Result<PointNetWeights> {
    let conv = denses(&e.conv)?;
    let mut tnets = Vec::new();
    for (t, &after) in e.tnets.iter().zip(&e.tnet_after) {
        let k = conv
            .get(after)
            .map(|l| l.outputs)
            .ok_or_else(|| Error::invalid("tnet_after", format!("no layer {after}")))?;
        tnets.push((
            after,
            TNet {
                k,
                conv: denses(&t.conv)?,
                fc: dense(&t.fc)?,
                out: linear(&t.out)?,
            },
        ));
    }
    Ok((conv, tnets, denses(&e.fc)?))
}

/// The encoder weights of a trained AE + GDVAE pair.
///
/// # Errors
/// When a tensor cannot be read back.
pub fn encoder_weights(ae: &Autoencoder, vae: &Gdvae) -> Result<EncoderWeights> {
    let (conv, tnets, fc) = pointnet(&ae.encoder)?;
    let mu = head(&vae.encoder.shape_mu)?;
    let lv = head(&vae.encoder.shape_logvar)?;
    let single = |h: Head, what: &str| -> Result<(Linear, Linear)> {
        let mut hidden = h.hidden;
        match (hidden.pop(), hidden.is_empty()) {
            (Some(l), true) => Ok((l, h.out)),
            _ => Err(Error::invalid(
                "vae_head_hidden",
                format!("the {what} head must have exactly one hidden layer"),
            )),
        }
    };
    Ok(EncoderWeights {
        conv,
        tnets,
        fc,
        x_head: linear(&ae.encoder.x_head)?,
        r_head: linear(&ae.encoder.r_head)?,
        rot_shared: denses(&vae.encoder.rot_shared)?,
        rot_mu: linear(&vae.encoder.rot_mu)?,
        rot_logvar: linear(&vae.encoder.rot_logvar)?,
        shape_shared: denses(&vae.encoder.shape_shared)?,
        shape_mu: single(mu, "μ")?,
        shape_logvar: single(lv, "log σ²")?,
    })
}

/// The decoder weights of a trained AE + GDVAE pair.
///
/// # Errors
/// When a tensor cannot be read back.
pub fn decoder_weights(ae: &Autoencoder, vae: &Gdvae) -> Result<DecoderWeights> {
    Ok(DecoderWeights {
        rot: head(&vae.rot_decoder)?,
        shape: head(&vae.shape_decoder)?,
        points: Head {
            hidden: denses(&ae.decoder.hidden)?,
            out: linear(&ae.decoder.out)?,
        },
    })
}

/// The last row of a `metrics.json` as a JSON object (Null when absent).
pub fn last_row(path: &Path) -> serde_json::Value {
    let Ok(text) = std::fs::read_to_string(path) else {
        return serde_json::Value::Null;
    };
    let Ok(log) = serde_json::from_str::<crate::train::metrics::MetricsLog>(&text) else {
        return serde_json::Value::Null;
    };
    let Some((e, v)) = log.rows.last() else {
        return serde_json::Value::Null;
    };
    let mut m = serde_json::Map::new();
    m.insert("epoch".into(), (*e).into());
    for (c, x) in log.columns.iter().zip(v) {
        m.insert(c.clone(), serde_json::json!(x));
    }
    serde_json::Value::Object(m)
}

/// Per-dimension standardisation of the AE code X that the GDVAE was
/// trained on: the VAE sees `(X − mean) / std` and predicts X̂ in those
/// units. Export folds it into the first layer reading X and the decoder's
/// X̂ output, so the graphs stay `X → z → X̂` in AE units.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct XNorm {
    /// Mean of each X dimension over the training codes.
    pub mean: Vec<f32>,
    /// Standard deviation of each X dimension (floored).
    pub std: Vec<f32>,
}

impl XNorm {
    /// The identity (no standardisation) for `d` dimensions.
    pub fn identity(d: usize) -> XNorm {
        XNorm {
            mean: vec![0.0; d],
            std: vec![1.0; d],
        }
    }

    /// Mean and standard deviation of rows of width `d` in `x`.
    pub fn of(x: &[f32], d: usize) -> XNorm {
        let n = (x.len() / d.max(1)).max(1) as f64;
        let mut m = vec![0f64; d];
        let mut v = vec![0f64; d];
        for row in x.chunks_exact(d) {
            for k in 0..d {
                m[k] += row[k] as f64 / n;
            }
        }
        for row in x.chunks_exact(d) {
            for k in 0..d {
                v[k] += (row[k] as f64 - m[k]).powi(2) / n;
            }
        }
        XNorm {
            mean: m.iter().map(|&a| a as f32).collect(),
            std: v.iter().map(|&a| (a.sqrt() as f32).max(1e-6)).collect(),
        }
    }

    /// Standardises rows in place.
    pub fn apply(&self, x: &mut [f32]) {
        let d = self.mean.len();
        for row in x.chunks_exact_mut(d) {
            for k in 0..d {
                row[k] = (row[k] - self.mean[k]) / self.std[k];
            }
        }
    }

    /// A layer reading standardised X, rewritten to read raw X:
    /// `((x − m)/s) W + b = x (W/s) + (b − (m/s) W)`.
    pub fn fold_into_input(&self, l: &mut Linear) {
        for o in 0..l.outputs {
            let mut shift = 0f32;
            for i in 0..l.inputs {
                shift += self.mean[i] / self.std[i] * l.w[i * l.outputs + o];
            }
            l.b[o] -= shift;
        }
        for i in 0..l.inputs {
            for o in 0..l.outputs {
                l.w[i * l.outputs + o] /= self.std[i];
            }
        }
    }

    /// A layer producing standardised X̂, rewritten to produce raw X̂:
    /// `s (h W + b) + m`.
    pub fn fold_into_output(&self, l: &mut Linear) {
        for o in 0..l.outputs {
            for i in 0..l.inputs {
                l.w[i * l.outputs + o] *= self.std[o];
            }
            l.b[o] = l.b[o] * self.std[o] + self.mean[o];
        }
    }
}

/// Writes the model folder into `dir` and re-loads it with tract as a check.
///
/// # Errors
/// When a file cannot be written or tract refuses the result.
pub fn write_model_folder(
    dir: &Path,
    ae: &Autoencoder,
    vae: &Gdvae,
    x_norm: &XNorm,
    cfg: &TrainConfig,
    training_data: String,
    metrics: serde_json::Value,
) -> Result<()> {
    let (ae, vae) = (ae.valid(), vae.valid());
    let mut enc = encoder_weights(&ae, &vae)?;
    let mut dec = decoder_weights(&ae, &vae)?;
    match enc.shape_shared.first_mut() {
        Some(l) => x_norm.fold_into_input(l),
        None => {
            x_norm.fold_into_input(&mut enc.shape_mu.0);
            x_norm.fold_into_input(&mut enc.shape_logvar.0);
        }
    }
    x_norm.fold_into_output(&mut dec.shape.out);
    let card = ModelCard {
        format: "scantag-model".into(),
        version: 1,
        arch: cfg.arch.clone(),
        input_points: cfg.ae.input_points,
        normalization: cfg.ae.normalization,
        trained: true,
        training_data,
        metrics,
        producer: format!("scantag {}", env!("CARGO_PKG_VERSION")),
    };
    crate::model::write_folder(dir, &card, &enc, &dec)?;
    // The folder says what trained it (the effective config, seed and
    // epochs included): `eval retrieval --validation` and `train pick`
    // read it, and an untrained (`--epochs 0`) export has no checkpoint
    // that would.
    let text = toml::to_string(cfg).map_err(|e| Error::invalid("config", e.to_string()))?;
    let text = format!(
        "# The effective config of the run that exported this folder ({}).\n{text}",
        card.producer
    );
    crate::cloud::write_atomically(&dir.join("config.toml"), |w| w.write_all(text.as_bytes()))?;
    crate::model::Encoder::load(dir)?;
    Ok(())
}

//! The GDVAE's training inputs: the frozen AE's codes of (augmented)
//! shapes with their area-scaled spectra as targets, and minibatches of
//! them as tensors. Shared by the training loop (`vae`) and the held-out
//! validation (`validation`), which therefore do not import each other.

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::error::{Error, Result};
use crate::train::ae::{batch_tensor, floats};
use crate::train::config::TrainConfig;
use crate::train::nets::Autoencoder;
use crate::train::samples::Sample;

/// AE codes of shapes with their spectral targets.
#[derive(Debug, Clone, Default)]
pub struct CodeSet {
    /// Quaternions, 4 per code.
    pub r: Vec<f32>,
    /// X, `latent` per code.
    pub x: Vec<f32>,
    /// λ·A targets, `spectrum_len` per code.
    pub spectrum: Vec<f32>,
    /// Codes.
    pub len: usize,
}

/// Encodes `samples` `copies` times each with the AE (augmented), keeping
/// the first `n_lambda` area-scaled eigenvalues as targets.
///
/// # Errors
/// When a shape has fewer eigenvalues than asked, or cannot be normalised.
pub fn encode_codes(
    ae: &Autoencoder,
    samples: &[Sample],
    cfg: &TrainConfig,
    copies: usize,
    max_deg: f64,
    seed: u64,
    device: &Device,
) -> Result<CodeSet> {
    let plain = device.clone().inner();
    let valid = ae.valid();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n_l = cfg.vae.spectrum_len;
    let mut set = CodeSet::default();
    for _ in 0..copies {
        for chunk in samples.chunks(64) {
            let refs: Vec<&Sample> = chunk.iter().collect();
            let x = batch_tensor(
                &refs,
                cfg.ae.input_points,
                max_deg,
                cfg.ae.normalization,
                &mut rng,
                &plain,
            )?;
            let (r, code) = valid.encoder.forward(x);
            set.r.extend(floats(r)?);
            set.x.extend(floats(code)?);
            for s in chunk {
                if s.record.spectrum.len() < n_l {
                    return Err(Error::invalid(
                        "vae.spectrum_len",
                        format!(
                            "shape {} has {} eigenvalues, the config asks for {n_l}",
                            s.record.id,
                            s.record.spectrum.len()
                        ),
                    ));
                }
                set.spectrum.extend(
                    s.record.spectrum[..n_l]
                        .iter()
                        .map(|l| (l * s.record.area) as f32),
                );
            }
            set.len += chunk.len();
        }
    }
    Ok(set)
}

fn rows(idx: &[usize], width: usize, data: &[f32], device: &Device) -> Tensor<2> {
    let mut v = Vec::with_capacity(idx.len() * width);
    for &i in idx {
        v.extend_from_slice(&data[i * width..(i + 1) * width]);
    }
    Tensor::from_data(TensorData::new(v, [idx.len(), width]), device)
}

pub(crate) fn batch(set: &CodeSet, idx: &[usize], cfg: &TrainConfig, d: &Device) -> [Tensor<2>; 3] {
    [
        rows(idx, 4, &set.r, d),
        rows(idx, cfg.arch.latent, &set.x, d),
        rows(idx, cfg.vae.spectrum_len, &set.spectrum, d),
    ]
}

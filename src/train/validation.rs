//! Per-epoch validation of a GDVAE run on bodies held out of the training
//! split (never the test split): held-out `L_V` and spectral loss, and the
//! retrieval protocol's E_β / E_θ via z_E and z_I, combined into the
//! disentanglement score that `select = "disentanglement"` picks epochs by.

use burn::module::Module;
use burn::tensor::Device;

use crate::error::Result;
use crate::train::ae::floats;
use crate::train::codes::{batch, CodeSet};
use crate::train::config::TrainConfig;
use crate::train::eval::RetrievalTruth;
use crate::train::losses::{spectral_loss, vae_reconstruction};
use crate::train::nets::Gdvae;

/// Metric columns a validation adds to the VAE log, in [`ValidationRow::values`] order.
pub const VALIDATION_COLUMNS: [&str; 7] = [
    "val_l_v",
    "val_spectral",
    "val_eb_ze",
    "val_eb_zi",
    "val_et_ze",
    "val_et_zi",
    "val_score",
];

/// Neighbours per query, as in the paper's protocol.
const K: usize = 3;

/// The held-out codes and, for bodies, their ground truth.
#[derive(Debug, Clone)]
pub struct Validation {
    /// AE codes (standardised X), one un-augmented encoding per shape.
    pub codes: CodeSet,
    /// β and joint rotations (None for digits: no retrieval scores).
    pub truth: Option<RetrievalTruth>,
}

/// One epoch's validation figures (NaN where not measurable).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValidationRow {
    /// `L_V` with posterior means.
    pub l_v: f64,
    /// Spectral loss.
    pub spectral: f64,
    /// Normalised E_β retrieving by z_E.
    pub eb_ze: f64,
    /// … by z_I.
    pub eb_zi: f64,
    /// Normalised E_θ retrieving by z_E.
    pub et_ze: f64,
    /// … by z_I.
    pub et_zi: f64,
}

impl ValidationRow {
    /// No validation set: every figure NaN.
    pub const NONE: ValidationRow = ValidationRow {
        l_v: f64::NAN,
        spectral: f64::NAN,
        eb_ze: f64::NAN,
        eb_zi: f64::NAN,
        et_ze: f64::NAN,
        et_zi: f64::NAN,
    };

    /// `E_β(z_I)/E_β(z_E) + E_θ(z_E)/E_θ(z_I)`: 2 when the groups carry
    /// the same information, lower the more z_I holds shape and z_E pose.
    pub fn score(&self) -> f64 {
        self.eb_zi / self.eb_ze + self.et_ze / self.et_zi
    }

    /// The row's values in [`VALIDATION_COLUMNS`] order.
    pub fn values(&self) -> [f64; 7] {
        [
            self.l_v,
            self.spectral,
            self.eb_ze,
            self.eb_zi,
            self.et_ze,
            self.et_zi,
            self.score(),
        ]
    }
}

impl Validation {
    /// Measures `vae` on the held-out codes (posterior means, no sampling).
    ///
    /// # Errors
    /// When a tensor cannot be read back.
    pub fn measure(
        &self,
        vae: &Gdvae,
        cfg: &TrainConfig,
        device: &Device,
    ) -> Result<ValidationRow> {
        let set = &self.codes;
        if set.len == 0 {
            return Ok(ValidationRow::NONE);
        }
        let plain = device.clone().inner();
        let v = vae.valid();
        let a = &cfg.arch;
        let idx: Vec<usize> = (0..set.len).collect();
        let [r, x, l] = batch(set, &idx, cfg, &plain);
        let post = v.encoder.forward(r.clone(), x.clone());
        let mu = post.mu();
        let (r_hat, x_hat) = v.decode(
            mu.clone().narrow(1, 0, a.z_r),
            mu.clone().narrow(1, a.z_r, a.z_e + a.z_i),
        );
        let l_v = floats(vae_reconstruction(x, x_hat, r, r_hat, cfg.vae.w_q).mean())?[0] as f64;
        let pred = v
            .spectrum
            .forward(mu.clone().narrow(1, a.z_r + a.z_e, a.z_i))
            .mul_scalar(cfg.vae.spectrum_scale);
        let spectral = floats(spectral_loss(l, pred).mean())?[0] as f64;
        let mut row = ValidationRow {
            l_v,
            spectral,
            ..ValidationRow::NONE
        };
        if let Some(truth) = &self.truth {
            let mu = floats(mu)?;
            let width = a.z_r + a.z_e + a.z_i;
            let group = |from: usize, len: usize| -> Vec<Vec<f32>> {
                mu.chunks(width)
                    .map(|c| c[from..from + len].to_vec())
                    .collect()
            };
            (row.eb_ze, row.et_ze) = truth.score(&group(a.z_r, a.z_e), K);
            (row.eb_zi, row.et_zi) = truth.score(&group(a.z_r + a.z_e, a.z_i), K);
        }
        Ok(row)
    }
}

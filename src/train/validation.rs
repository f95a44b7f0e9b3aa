//! Per-epoch validation of a GDVAE run on bodies held out of the training
//! split (never the test split): held-out `L_V` and spectral loss, the
//! HFVAE terms computed exactly on the held-out codes, and the retrieval
//! protocol's E_β / E_θ via z_E and z_I, combined into the disentanglement
//! score that `select = "disentanglement"` picks epochs by; for runs on
//! views, the view consistency of z_I on a second encoding of the same
//! held-out bodies (#13: does one view name its body, on bodies not
//! trained on?).
//!
//! Why the exact HFVAE terms (#12): the training log's `tc_inter`,
//! `mutual_info`, … are the stratified *minibatch* estimates the loss
//! optimises (a batch of 250 standing for all training codes). The log of
//! an unbiased sum is biased, differently for the joint and for each group,
//! and the logged TC between groups went negative (−0.28 on
//! `small-views-metric`) though the true one is a KL. With the whole
//! held-out set in one batch the estimator is exact (`hfvae_terms` at B =
//! N), so these columns keep their bounds — TC ≥ 0 and KL ≥ 0 up to one
//! sample's noise, I(x; z) ≤ log N — and show what the training columns
//! estimate, on codes the model did not train on.

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::error::Result;
use crate::gallery::scan_flat;
use crate::train::ae::floats;
use crate::train::codes::{batch, CodeSet};
use crate::train::config::TrainConfig;
use crate::train::eval::RetrievalTruth;
use crate::train::losses::{hfvae_terms, spectral_loss, vae_reconstruction, view_consistency};
use crate::train::nets::Gdvae;

/// Metric columns a validation adds to the VAE log, in [`ValidationRow::values`] order.
pub const VALIDATION_COLUMNS: [&str; 13] = [
    "val_l_v",
    "val_spectral",
    "val_tc_intra",
    "val_kl_dim",
    "val_mutual_info",
    "val_tc_inter",
    "val_eb_ze",
    "val_eb_zi",
    "val_et_ze",
    "val_et_zi",
    "val_score",
    "val_view_consistency",
    "val_view_top1",
];

/// Neighbours per query, as in the paper's protocol.
const K: usize = 3;

/// Held-out codes the exact HFVAE terms use at most (the first ones): the
/// estimator holds a `[n, n, D]` table, 84 MB at 1,000 codes of 21 dims.
pub const EXACT_HF_MAX: usize = 1000;

/// The held-out codes and, for bodies, their ground truth.
#[derive(Debug, Clone)]
pub struct Validation {
    /// AE codes (standardised X), one un-augmented encoding per shape.
    pub codes: CodeSet,
    /// β and joint rotations (None for digits: no retrieval scores).
    pub truth: Option<RetrievalTruth>,
    /// A second encoding of the same shapes, row for row (another view,
    /// subset and seed, each body in another's pose:
    /// `samples::cross_pose_validation_samples`), for runs on views:
    /// `val_view_consistency`, `val_view_top1`.
    pub second_view: Option<CodeSet>,
}

/// One epoch's validation figures (NaN where not measurable).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValidationRow {
    /// `L_V` with posterior means.
    pub l_v: f64,
    /// Spectral loss.
    pub spectral: f64,
    /// HFVAE terms, exact on the held-out codes: Σ_g TC(z_g), Σ KL(q(z_d) ‖
    /// p(z_d)), I(x; z) (≤ log n), TC(z) between groups.
    pub hf: [f64; 4],
    /// Held-out codes the HFVAE terms were computed on (`n` of the bound).
    pub hf_codes: usize,
    /// Normalised E_β retrieving by z_E.
    pub eb_ze: f64,
    /// … by z_I.
    pub eb_zi: f64,
    /// Normalised E_θ retrieving by z_E.
    pub et_ze: f64,
    /// … by z_I.
    pub et_zi: f64,
    /// [`view_consistency`] of μ_I over the pairs (a held-out body's two
    /// encodings): the fraction of z_I's spread within bodies.
    pub views: f64,
    /// The fraction of held-out bodies whose first encoding's nearest μ_I
    /// (Euclidean) among all the second encodings is their own: identity
    /// from one view among n bodies, without labels (chance 1/n).
    pub view_top1: f64,
}

impl ValidationRow {
    /// No validation set: every figure NaN.
    pub const NONE: ValidationRow = ValidationRow {
        l_v: f64::NAN,
        spectral: f64::NAN,
        hf: [f64::NAN; 4],
        hf_codes: 0,
        eb_ze: f64::NAN,
        eb_zi: f64::NAN,
        et_ze: f64::NAN,
        et_zi: f64::NAN,
        views: f64::NAN,
        view_top1: f64::NAN,
    };

    /// `E_β(z_I)/E_β(z_E) + E_θ(z_E)/E_θ(z_I)`: 2 when the groups carry
    /// the same information, lower the more z_I holds shape and z_E pose.
    pub fn score(&self) -> f64 {
        self.eb_zi / self.eb_ze + self.et_ze / self.et_zi
    }

    /// The row's values in [`VALIDATION_COLUMNS`] order.
    pub fn values(&self) -> [f64; 13] {
        [
            self.l_v,
            self.spectral,
            self.hf[0],
            self.hf[1],
            self.hf[2],
            self.hf[3],
            self.eb_ze,
            self.eb_zi,
            self.et_ze,
            self.et_zi,
            self.score(),
            self.views,
            self.view_top1,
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
        let n = set.len.min(EXACT_HF_MAX);
        let hf = exact_hf_terms(
            post.mu().narrow(0, 0, n),
            post.logvar().narrow(0, 0, n),
            &[a.z_r, a.z_e, a.z_i],
            crate::train::samples::VALIDATION_SEED,
        )?;
        let mut row = ValidationRow {
            l_v,
            spectral,
            hf,
            hf_codes: n,
            ..ValidationRow::NONE
        };
        if let Some(second) = self.second_view.as_ref().filter(|b| b.len == set.len) {
            let [r2, x2, _] = batch(second, &idx, cfg, &plain);
            let (from, zi) = (a.z_r + a.z_e, a.z_i);
            let mu_a = mu.clone().narrow(1, from, zi);
            let mu_b = v.encoder.forward(r2, x2).mu().narrow(1, from, zi);
            // Rows a₀, b₀, a₁, b₁, …: each body's two encodings paired.
            let paired = Tensor::cat(vec![mu_a, mu_b], 1).reshape([2 * set.len, zi]);
            let rows = floats(paired.clone())?;
            row.views = floats(view_consistency(paired, 1e-12))?[0] as f64;
            row.view_top1 = paired_top1(&rows, zi);
        }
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

/// For rows a₀, b₀, a₁, b₁, … of width `d`: the fraction of i whose
/// nearest b is bᵢ, by the gallery's exact scan ([`scan_flat`]: squared
/// Euclidean, a tie to the lower index). O(n² d), n = 500 here.
pub fn paired_top1(rows: &[f32], d: usize) -> f64 {
    let n = rows.len().checked_div(2 * d).unwrap_or(0);
    if n == 0 {
        return f64::NAN;
    }
    let row = |k: usize| &rows[k * d..(k + 1) * d];
    let seconds: Vec<f32> = (0..n).flat_map(|j| row(2 * j + 1).to_vec()).collect();
    let hits = (0..n)
        .filter(|&i| {
            let nearest = scan_flat(&seconds, d, row(2 * i), 1, |_| true);
            nearest.first().is_some_and(|h| h.row == i)
        })
        .count();
    hits as f64 / n as f64
}

/// The HFVAE terms of [`hfvae_terms`] with the `n` codes as the whole
/// dataset (B = N: the exact aggregate posterior), one sample `z = μ + σ ε`
/// per code. `ε` comes from its own generator seeded by `seed`, not from the
/// backend's, so validating never moves the training's random stream and
/// every epoch sees the same noise.
///
/// # Errors
/// When a tensor cannot be read back.
pub fn exact_hf_terms(
    mu: Tensor<2>,
    logvar: Tensor<2>,
    groups: &[usize],
    seed: u64,
) -> Result<[f64; 4]> {
    let [n, d] = mu.dims();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x4846_5641_4500);
    let eps: Vec<f32> = (0..n * d)
        .map(|_| StandardNormal.sample(&mut rng))
        .collect();
    let eps = Tensor::<1>::from_floats(eps.as_slice(), &mu.device()).reshape([n, d]);
    let z = mu.clone() + logvar.clone().mul_scalar(0.5).exp() * eps;
    let h = hfvae_terms(z, mu, logvar, groups, n);
    let one = |t: Tensor<1>| -> Result<f64> { Ok(floats(t)?[0] as f64) };
    Ok([
        one(h.tc_intra)?,
        one(h.kl_dim)?,
        one(h.mutual_info)?,
        one(h.tc_inter)?,
    ])
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// Random codes of `n` shapes for `cfg`'s GDVAE.
    fn codes(cfg: &TrainConfig, n: usize, seed: u64) -> CodeSet {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut draw =
            |k: usize| -> Vec<f32> { (0..k).map(|_| StandardNormal.sample(&mut rng)).collect() };
        CodeSet {
            r: draw(4 * n),
            x: draw(cfg.arch.latent * n),
            spectrum: draw(cfg.vae.spectrum_len * n)
                .iter()
                .map(|v| 10.0 + v.abs())
                .collect(),
            pose: Vec::new(),
            len: n,
        }
    }

    /// The held-out view consistency: 0 when the second encoding is the
    /// first (both views of every body one code), `view_consistency` of
    /// the paired means otherwise, NaN without a second encoding; the
    /// other figures do not depend on it.
    #[test]
    fn held_out_view_consistency() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let cfg = TrainConfig::load(&root.join("configs/small-views-booth.toml")).unwrap();
        let device = Device::flex();
        let vae = Gdvae::new(
            &cfg.arch,
            &cfg.vae.spectral_widths,
            cfg.vae.spectrum_len,
            &device,
        );
        let n = 40;
        let (a, b) = (codes(&cfg, n, 1), codes(&cfg, n, 2));
        let measure = |second: Option<CodeSet>| {
            let v = Validation {
                codes: a.clone(),
                truth: None,
                second_view: second,
            };
            v.measure(&vae, &cfg, &device).unwrap()
        };
        let none = measure(None);
        assert!(none.views.is_nan() && none.view_top1.is_nan());
        let same = measure(Some(a.clone()));
        assert!(same.views.abs() < 1e-9, "{}", same.views);
        assert_eq!(same.view_top1, 1.0);
        assert_eq!(same.l_v, none.l_v);
        let other = measure(Some(b.clone()));
        // Independent codes: the ratio near 1 (40 pairs, 5 dimensions).
        assert!(other.views > 0.3 && other.views < 3.0, "{}", other.views);
        // … and one view names its body about as often as chance (1/40).
        assert!(other.view_top1 <= 0.2, "{}", other.view_top1);
        let ar = &cfg.arch;
        let mu = |s: &CodeSet| {
            let idx: Vec<usize> = (0..n).collect();
            let [r, x, _] = batch(s, &idx, &cfg, &device);
            vae.valid()
                .encoder
                .forward(r, x)
                .mu()
                .narrow(1, ar.z_r + ar.z_e, ar.z_i)
        };
        // By loops: body i's two means a_i, b_i; within-pair variance over
        // the unbiased variance of all 2n means (the pairing not rebuilt
        // as the implementation builds it).
        let (ma, mb) = (floats(mu(&a)).unwrap(), floats(mu(&b)).unwrap());
        let d = ar.z_i;
        let within: f64 = (0..n * d)
            .map(|k| (ma[k] as f64 - mb[k] as f64).powi(2) / 2.0)
            .sum::<f64>()
            / (n * d) as f64;
        let total: f64 = (0..d)
            .map(|j| {
                let col: Vec<f64> = (0..n)
                    .flat_map(|i| [ma[i * d + j] as f64, mb[i * d + j] as f64])
                    .collect();
                let m = col.iter().sum::<f64>() / col.len() as f64;
                col.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (col.len() - 1) as f64
            })
            .sum::<f64>()
            / d as f64;
        let want = within / total;
        assert!(
            (other.views - want).abs() < 1e-5 * want.max(1.0),
            "{} vs {want}",
            other.views
        );
    }

    /// `paired_top1` on a hand-made case: bodies 0 and 2 are nearest their
    /// own second view, body 1's first view is nearest body 2's; an exact
    /// tie goes to the lower index.
    #[test]
    fn paired_top1_counts_own_nearest() {
        // d = 1; rows a₀, b₀, a₁, b₁, a₂, b₂.
        let rows = [0.0, 0.1, 5.0, 3.0, 6.0, 5.5];
        assert!((paired_top1(&rows, 1) - 2.0 / 3.0).abs() < 1e-12);
        // a₁ = 2 is 1 from b₀ = 1 and from its own b₁ = 3: b₀ wins the tie.
        let tie = [0.0, 1.0, 2.0, 3.0];
        assert!((paired_top1(&tie, 1) - 0.5).abs() < 1e-12);
        assert!(paired_top1(&[], 1).is_nan());
    }
}

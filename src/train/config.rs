//! Training configuration files (TOML): the architecture, the AE level and
//! the GDVAE level, with the paper's hyper-parameters (appendix C) as the
//! shipped per-dataset files in `configs/` and `small` for a 2-core CPU.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Location, Result};
use crate::model::spec::ArchSpec;
use crate::train::views::is_zero;

/// A whole training configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Name recorded in the model card.
    pub name: String,
    /// Seed for initialisation, shuffling, subsets and augmentation.
    #[serde(default)]
    pub seed: u64,
    /// Layer sizes.
    pub arch: ArchSpec,
    /// AE level.
    pub ae: AeConfig,
    /// GDVAE level.
    pub vae: VaeConfig,
    /// Train on virtual scans instead of whole-body surface samples (#13):
    /// both levels see rendered, preprocessed sensor views; the spectral
    /// target stays the body's. Absent: whole bodies.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub views: Option<crate::train::views::ViewsConfig>,
}

/// The point-cloud autoencoder's settings (appendix C.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AeConfig {
    /// BatchNorm in the encoder's hidden layers (folded on export).
    #[serde(default = "yes")]
    pub batch_norm: bool,
    /// N_T: surface points kept per training shape.
    pub surface_points: usize,
    /// N_S: random subset fed to the network per step.
    pub input_points: usize,
    /// How inputs are normalised (recorded in the exported model.json, so
    /// the runtime does the same): `centroid` (the unit sphere, the
    /// default) or `centroid-metric` (centred, metres kept).
    #[serde(default)]
    pub normalization: crate::preprocess::Centering,
    /// Points of the Chamfer/Hausdorff target per step (#12 item 5): 0 =
    /// the input subset itself (the paper's setting); otherwise an
    /// independent random subset of this many of the N_T surface points,
    /// rotated and normalised with the input's own transform, so the AE
    /// learns the surface rather than the sampling of its input.
    #[serde(default)]
    pub target_points: usize,
    /// S_B.
    pub batch: usize,
    /// N_EP.
    pub epochs: usize,
    /// η_AE,LR (Adam).
    pub lr: f64,
    /// r_C.
    pub r_c: f64,
    /// r_H.
    pub r_h: f64,
    /// α_C.
    #[serde(default = "alpha_c")]
    pub alpha_c: f64,
    /// α_H.
    #[serde(default = "alpha_h")]
    pub alpha_h: f64,
    /// Random rotation about the height axis, ± degrees.
    pub rotation_deg: f64,
    /// Use at most this many training shapes (all when absent).
    #[serde(default)]
    pub max_shapes: Option<usize>,
    /// Weight of a training-only spectral head on X (#13; 0 = none, the
    /// paper's unsupervised AE): an MLP `X → [128] → N_λ` predicts the
    /// body's standardised log spectrum log(λᵢ·A), i < `vae.spectrum_len`,
    /// and its mean squared error joins the AE loss, so the PointNet must
    /// put the body's intrinsic shape into X, where the GDVAE's z_I can
    /// find it. Dropped on export: the runtime graph is unchanged.
    #[serde(default)]
    pub spectral_weight: f64,
    /// Warm start (#13): an AE training folder (`train ae --out`) whose
    /// encoder and decoder weights the run starts from instead of a random
    /// initialisation; its architecture must equal this one's. The spectral
    /// head, when this config has one, starts fresh. Part of the config, so
    /// a `--resume` names the same start. Absent: random initialisation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init: Option<std::path::PathBuf>,
    /// Latent distillation (#13): the weight of `mean (X(view) − X₀(body))²`
    /// in the loss, where X₀ is the code the `ae.init` AE (frozen, as
    /// trained) gives the whole body: `input_points` surface points, the
    /// step's rotation, normalised on their own, the way that AE was
    /// trained. A view's code then learns the whole body's, pose included,
    /// instead of only what completing its surface needs. Needs `ae.init`;
    /// 0 (the default) = off.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub distill: f64,
}

/// The GDVAE's settings (appendix C.2 and §4.3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VaeConfig {
    /// S_V,B.
    pub batch: usize,
    /// N_V,EP.
    pub epochs: usize,
    /// Adam learning rate (paper: 1e-4).
    pub lr: f64,
    /// L2 weight decay (paper: 5e-6 on MNIST and Dyna).
    #[serde(default)]
    pub weight_decay: f64,
    /// S_λ: spectral predictor hidden widths.
    pub spectral_widths: Vec<usize>,
    /// N_λ: eigenvalues predicted (≤ the dataset's).
    pub spectrum_len: usize,
    /// β₁…β₄ (intra-group TC, dimension-wise KL, I(x; z), inter-group TC).
    pub beta: [f64; 4],
    /// γ_I (covariance penalty).
    pub gamma_i: f64,
    /// w_J (Jacobian penalty).
    pub w_j: f64,
    /// w_Q (quaternion term of L_V).
    pub w_q: f64,
    /// η (weight of L_V).
    pub eta: f64,
    /// ζ (spectral loss weight).
    pub zeta: f64,
    /// Random rotation about the height axis, ± degrees.
    pub rotation_deg: f64,
    /// Augmented AE encodings per training shape (rotations × subsets).
    pub augment_copies: usize,
    /// Re-encode the training shapes before every epoch, each copy with a
    /// fresh random rotation and a fresh `N_S`-point subset (AE forward pass
    /// only), instead of encoding them once: 16,000 codes reused for 60
    /// epochs were over-fitted (held-out `l_v` rose after epoch 12, #12).
    /// Off when absent, so configs written before it reproduce their runs.
    #[serde(default)]
    pub fresh_codes: bool,
    /// Fixed output scale of the spectral predictor, `λ̂ = c · f_S(z_I)`:
    /// area-scaled eigenvalues reach the hundreds, far from where a freshly
    /// initialised MLP's outputs start; the loss itself is unchanged.
    #[serde(default = "one")]
    pub spectrum_scale: f64,
    /// Which eigenvalues z_I predicts: `area` (λᵢ·A, scale-free, the
    /// paper's choice for meshes of arbitrary scale; the default) or
    /// `metric` (λᵢ in m⁻² as the mesh has them: with metric clouds the
    /// body's size is intrinsic too, and λ·A throws it away; #13).
    #[serde(default, skip_serializing_if = "SpectrumUnits::is_area")]
    pub spectrum_units: SpectrumUnits,
    /// Central finite-difference step of the Jacobian penalty.
    #[serde(default = "fd_step")]
    pub jacobian_step: f64,
    /// Estimate the Jacobian penalty's block norms from this many random
    /// ±1 directions per block (Hutchinson; #12 item 9) instead of one
    /// finite difference per code dimension: `2·2·k·B` extra decoder rows
    /// per step instead of `2·(|z_E|+|z_I|)·B`. Absent: exact.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub jacobian_probes: Option<usize>,
    /// Bodies of the training split held out from GDVAE training (taken
    /// after the AE's `max_shapes`, so neither level sees them) for
    /// per-epoch validation retrieval; 0 = none.
    #[serde(default)]
    pub validation_shapes: usize,
    /// Which epoch's weights are exported.
    #[serde(default)]
    pub select: EpochSelect,
    /// Pose distillation (#13, session 29): a model folder (a path
    /// relative to the working directory, as `--data` is) whose encoder,
    /// frozen and run by tract, gives each training input its z_E: the
    /// same `input_points` points, rotation and normalisation the AE sees,
    /// so the teacher must take this config's `ae.input_points`,
    /// `ae.normalization` and `arch.z_e`. Why: the whole-body
    /// `models/small-bodies` puts the pose of a rendered view in z_E far
    /// better than any views model (validation E_θ z_E 0.75 booth, 0.73
    /// one sensor, against 0.85 and 0.84) while naming few people; a views
    /// GDVAE that learns its z_E keeps its own z_I. Used when
    /// `pose_distill > 0`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose_teacher: Option<std::path::PathBuf>,
    /// The weight of `mean (μ_E − z_E,teacher)²` (over the batch and the
    /// |z_E| dimensions) in the GDVAE loss; 0 (the default) = off.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub pose_distill: f64,
    /// View consistency (#13, session 32; not in the paper): the weight of
    /// [`crate::train::losses::view_consistency`] of μ_I. Batches are then
    /// made of pairs, two augmented copies (each a view drawn at random,
    /// its own subset and rotation) of one body, and the term is the
    /// fraction of z_I's batch variance that lies within those pairs: one
    /// view should name its body. Needs `augment_copies` even, ≥ 2, and an
    /// even `batch`. Uses no labels (which copies share a body is how the
    /// codes were made). 0 (the default) = off.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub view_consistency: f64,
    /// View contrast (#13, session 33; not in the paper): the weight of
    /// [`crate::train::losses::view_contrast`] of μ_I, an InfoNCE that asks
    /// each view's nearest z_I in the batch to be its own body's other
    /// view. Batches are paired as for `view_consistency` (same needs). 0
    /// (the default) = off.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub view_contrast: f64,
    /// The temperature τ of `view_contrast` (in units of the squared
    /// distance between unrelated codes).
    #[serde(
        default = "default_view_temperature",
        skip_serializing_if = "is_default_view_temperature"
    )]
    pub view_temperature: f64,
}

fn default_view_temperature() -> f64 {
    0.1
}

fn is_default_view_temperature(t: &f64) -> bool {
    *t == default_view_temperature()
}

impl VaeConfig {
    /// Whether batches are built of pairs of views of one body (either
    /// view term on).
    pub fn paired_views(&self) -> bool {
        self.view_consistency > 0.0 || self.view_contrast > 0.0
    }
}

/// The units of the spectrum z_I predicts (`vae.spectrum_units`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SpectrumUnits {
    /// λᵢ·A: invariant to the shape's scale.
    #[default]
    Area,
    /// λᵢ as measured, m⁻² for metric bodies: carries the size.
    Metric,
}

impl SpectrumUnits {
    /// Whether this is the default (not serialised, so configs and
    /// checkpoints made before the key stay the same).
    pub fn is_area(&self) -> bool {
        *self == SpectrumUnits::Area
    }
}

/// Which epoch of a GDVAE run the model folder gets.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EpochSelect {
    /// The last epoch.
    #[default]
    Last,
    /// The epoch with the lowest VAE loss `l_v` on the held-out validation
    /// codes: unsupervised, as the paper's method is (#12). Needs
    /// `validation_shapes`.
    #[serde(rename = "validation_loss")]
    ValidationLoss,
    /// The epoch with the best validation disentanglement score
    /// `E_β(z_I)/E_β(z_E) + E_θ(z_E)/E_θ(z_I)` (lower is better; needs
    /// `validation_shapes` of bodies). A diagnostic only: it picks by
    /// ground-truth labels, the very score reported afterwards, so no
    /// shipped model or README figure may use it (#12). The test split is
    /// never looked at.
    Disentanglement,
}

fn yes() -> bool {
    true
}
fn alpha_c() -> f64 {
    0.75
}
fn alpha_h() -> f64 {
    0.5
}
fn one() -> f64 {
    1.0
}
fn fd_step() -> f64 {
    5e-3
}

impl TrainConfig {
    /// Parses a config file.
    ///
    /// # Errors
    /// [`Error::Parse`] with the line of a bad or unknown key.
    pub fn load(path: &Path) -> Result<TrainConfig> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let cfg: TrainConfig = toml::from_str(&text).map_err(|e| {
            let line = e
                .span()
                .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1)
                .unwrap_or(0);
            Error::parse(path, Location::Line(line), e.message().to_string())
        })?;
        cfg.validate()
            .map_err(|e| Error::parse(path, Location::Header, e.to_string()))?;
        Ok(cfg)
    }

    /// Checks the values make sense.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] naming the field.
    pub fn validate(&self) -> Result<()> {
        self.arch.validate()?;
        let pos = |name: &'static str, v: usize| {
            if v == 0 {
                Err(Error::invalid(name, "must be positive"))
            } else {
                Ok(())
            }
        };
        pos("ae.batch", self.ae.batch)?;
        pos("ae.input_points", self.ae.input_points)?;
        pos("ae.surface_points", self.ae.surface_points)?;
        pos("vae.batch", self.vae.batch)?;
        pos("vae.spectrum_len", self.vae.spectrum_len)?;
        pos("vae.augment_copies", self.vae.augment_copies)?;
        if let Some(k) = self.vae.jacobian_probes {
            pos("vae.jacobian_probes", k)?;
        }
        if self.ae.target_points > self.ae.surface_points {
            return Err(Error::invalid(
                "ae.target_points",
                "must not exceed ae.surface_points",
            ));
        }
        if self.ae.input_points > self.ae.surface_points {
            return Err(Error::invalid(
                "ae.input_points",
                "must not exceed ae.surface_points",
            ));
        }
        for (n, v) in [
            ("ae.lr", self.ae.lr),
            ("vae.lr", self.vae.lr),
            ("vae.jacobian_step", self.vae.jacobian_step),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::invalid(n, "must be a positive number"));
            }
        }
        if !(self.ae.distill.is_finite() && self.ae.distill >= 0.0) {
            return Err(Error::invalid("ae.distill", "must be a number ≥ 0"));
        }
        if !(self.vae.pose_distill.is_finite() && self.vae.pose_distill >= 0.0) {
            return Err(Error::invalid("vae.pose_distill", "must be a number ≥ 0"));
        }
        if !(self.vae.view_consistency.is_finite() && self.vae.view_consistency >= 0.0) {
            return Err(Error::invalid(
                "vae.view_consistency",
                "must be a number ≥ 0",
            ));
        }
        if !(self.vae.view_contrast.is_finite() && self.vae.view_contrast >= 0.0) {
            return Err(Error::invalid("vae.view_contrast", "must be a number ≥ 0"));
        }
        if !(self.vae.view_temperature.is_finite() && self.vae.view_temperature > 0.0) {
            return Err(Error::invalid(
                "vae.view_temperature",
                "must be a positive number",
            ));
        }
        if self.vae.paired_views()
            && (!self.vae.augment_copies.is_multiple_of(2) || !self.vae.batch.is_multiple_of(2))
        {
            let key = if self.vae.view_consistency > 0.0 {
                "vae.view_consistency"
            } else {
                "vae.view_contrast"
            };
            return Err(Error::invalid(
                key,
                format!(
                    "pairs two copies of each body: needs an even vae.augment_copies and vae.batch (have {} and {})",
                    self.vae.augment_copies, self.vae.batch
                ),
            ));
        }
        if self.vae.pose_distill > 0.0 && self.vae.pose_teacher.is_none() {
            return Err(Error::invalid(
                "vae.pose_distill",
                "needs vae.pose_teacher, the model folder whose z_E is learnt",
            ));
        }
        if self.vae.select != EpochSelect::Last && self.vae.validation_shapes < 10 {
            return Err(Error::invalid(
                "vae.validation_shapes",
                "select = \"validation_loss\" or \"disentanglement\" needs at least 10 validation shapes",
            ));
        }
        if self.ae.batch < 2 || self.vae.batch < 2 {
            return Err(Error::invalid(
                "batch",
                "BatchNorm and the minibatch estimators need batches of at least 2",
            ));
        }
        Ok(())
    }
}

/// Disentanglement ablations (paper §5.4): switch penalties off.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Ablation {
    /// Drop the Jacobian penalty (w_J = 0).
    pub no_jacobian: bool,
    /// Drop the covariance penalty (γ_I = 0).
    pub no_covariance: bool,
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn shipped() -> TrainConfig {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        TrainConfig::load(&root.join("configs/small-views-warm.toml")).unwrap()
    }

    /// Distillation's weight must be ≥ 0 (its teacher, `ae.init` or
    /// `--init`, is checked when the AE trains: the GDVAE stage reads the
    /// same file without it); off, it stays out of the recorded config, so
    /// older runs' configs read back unchanged.
    #[test]
    fn distillation_takes_a_sane_weight() {
        let mut c = shipped();
        assert_eq!(c.ae.distill, 0.0);
        assert!(!toml::to_string(&c).unwrap().contains("distill"));
        c.ae.distill = 1.0;
        c.validate().unwrap();
        let back: TrainConfig = toml::from_str(&toml::to_string(&c).unwrap()).unwrap();
        assert_eq!(back.ae.distill, 1.0);
        for bad in [-1.0, f64::NAN] {
            c.ae.distill = bad;
            assert!(c.validate().is_err(), "{bad}");
        }
    }

    /// Pose distillation needs a teacher and a sane weight; off, neither
    /// key is written, so recorded configs of earlier runs read back the same.
    #[test]
    fn pose_distillation_needs_a_teacher() {
        let mut c = shipped();
        assert!(!toml::to_string(&c).unwrap().contains("pose_"));
        c.vae.pose_distill = 100.0;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("vae.pose_teacher"), "{e}");
        c.vae.pose_teacher = Some("models/small-bodies".into());
        c.validate().unwrap();
        let back: TrainConfig = toml::from_str(&toml::to_string(&c).unwrap()).unwrap();
        assert_eq!(back.vae.pose_teacher, c.vae.pose_teacher);
        assert_eq!(back.vae.pose_distill, 100.0);
        for bad in [-1.0, f64::NAN, f64::INFINITY] {
            c.vae.pose_distill = bad;
            assert!(c.validate().is_err(), "{bad}");
        }
    }

    /// View contrast pairs copies as view consistency does, takes a weight
    /// ≥ 0 and a positive temperature; off and at the default temperature,
    /// neither key is written.
    #[test]
    fn view_contrast_needs_pairs_and_a_temperature() {
        let mut c = shipped();
        let text = toml::to_string(&c).unwrap();
        assert!(!text.contains("view_contrast") && !text.contains("view_temperature"));
        assert!(!c.vae.paired_views());
        c.vae.view_contrast = 10.0;
        c.vae.augment_copies = 4;
        c.vae.batch = 250;
        c.validate().unwrap();
        assert!(c.vae.paired_views());
        c.vae.view_temperature = 0.05;
        let back: TrainConfig = toml::from_str(&toml::to_string(&c).unwrap()).unwrap();
        assert_eq!(
            (back.vae.view_contrast, back.vae.view_temperature),
            (10.0, 0.05)
        );
        c.vae.augment_copies = 3;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("vae.view_contrast"), "{e}");
        c.vae.augment_copies = 4;
        for bad in [0.0, -1.0, f64::NAN] {
            c.vae.view_temperature = bad;
            assert!(c.validate().is_err(), "{bad}");
        }
        c.vae.view_temperature = 0.1;
        c.vae.view_contrast = -1.0;
        assert!(c.validate().is_err());
    }

    /// View consistency pairs copies: odd copies or batches are refused
    /// with what is odd; off, the key is not written.
    #[test]
    fn view_consistency_needs_pairs() {
        let mut c = shipped();
        assert!(!toml::to_string(&c).unwrap().contains("view_consistency"));
        c.vae.view_consistency = 1000.0;
        c.vae.augment_copies = 4;
        c.vae.batch = 250;
        c.validate().unwrap();
        let back: TrainConfig = toml::from_str(&toml::to_string(&c).unwrap()).unwrap();
        assert_eq!(back.vae.view_consistency, 1000.0);
        c.vae.augment_copies = 3;
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.contains("vae.view_consistency") && e.contains("have 3 and 250"),
            "{e}"
        );
        c.vae.augment_copies = 4;
        c.vae.batch = 251;
        assert!(c.validate().is_err());
        c.vae.batch = 250;
        for bad in [-1.0, f64::NAN] {
            c.vae.view_consistency = bad;
            assert!(c.validate().is_err(), "{bad}");
        }
    }
}

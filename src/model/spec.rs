//! The architecture of a model folder (sizes of every layer) and the
//! `model.json` card that travels with `encoder.onnx` / `decoder.onnx`.

use serde::{Deserialize, Serialize};

/// Layer sizes of the AE and the GDVAE (paper, appendix C; the table of
/// per-dataset settings maps onto these fields).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArchSpec {
    /// S_AE,C: per-point (1-D convolution) layer widths.
    pub conv: Vec<usize>,
    /// Layers (0-based, into `conv`) followed by a feature T-net.
    pub tnet_after: Vec<usize>,
    /// T-net per-point widths (paper: 64, 128, 512).
    pub tnet_conv: Vec<usize>,
    /// T-net FC hidden width (paper: 256).
    pub tnet_fc: usize,
    /// S_AE,FE: FC hidden widths after max-pooling.
    pub fc_encoder: Vec<usize>,
    /// L_AE: size of X.
    pub latent: usize,
    /// S_AE,FD: decoder FC hidden widths.
    pub fc_decoder: Vec<usize>,
    /// N_AE,OUT: decoded points.
    pub out_points: usize,
    /// GDVAE rotation encoder shared widths (paper: 300, 200).
    pub vae_rot_shared: Vec<usize>,
    /// GDVAE shape encoder shared widths (paper: 1000, 750, 500).
    pub vae_shape_shared: Vec<usize>,
    /// Hidden width of the μ and log σ² heads of the shape branch (250 or 300).
    pub vae_head_hidden: usize,
    /// |z_R|.
    pub z_r: usize,
    /// |z_E|.
    pub z_e: usize,
    /// |z_I|.
    pub z_i: usize,
    /// GDVAE rotation decoder widths (paper: 200, 300).
    pub vae_rot_decoder: Vec<usize>,
    /// GDVAE shape decoder widths (paper: 500, 750, 1000).
    pub vae_shape_decoder: Vec<usize>,
}

impl ArchSpec {
    /// A small CPU-friendly architecture (the `small` training config).
    pub fn small() -> ArchSpec {
        ArchSpec {
            conv: vec![32, 64, 128, 256],
            tnet_after: vec![0],
            tnet_conv: vec![32, 64, 128],
            tnet_fc: 128,
            fc_encoder: vec![256],
            latent: 64,
            fc_decoder: vec![256, 512],
            out_points: 512,
            vae_rot_shared: vec![64, 32],
            vae_shape_shared: vec![256, 128],
            vae_head_hidden: 64,
            z_r: 4,
            z_e: 8,
            z_i: 5,
            vae_rot_decoder: vec![32, 64],
            vae_shape_decoder: vec![128, 256],
        }
    }

    /// Checks the sizes make a network.
    ///
    /// # Errors
    /// [`crate::Error::InvalidParameter`] naming the field.
    pub fn validate(&self) -> crate::Result<()> {
        let bad = |f: &'static str, m: &str| Err(crate::Error::invalid(f, m.to_string()));
        if self.conv.is_empty() {
            return bad("conv", "needs at least one layer");
        }
        if let Some(&t) = self.tnet_after.iter().find(|&&t| t >= self.conv.len()) {
            return bad("tnet_after", &format!("layer {t} does not exist"));
        }
        if self.tnet_conv.is_empty() && !self.tnet_after.is_empty() {
            return bad("tnet_conv", "T-nets need layers");
        }
        for (f, v) in [
            ("latent", self.latent),
            ("out_points", self.out_points),
            ("z_r", self.z_r),
            ("z_e", self.z_e),
            ("z_i", self.z_i),
            ("vae_head_hidden", self.vae_head_hidden),
        ] {
            if v == 0 {
                return bad(f, "must be positive");
            }
        }
        Ok(())
    }
}

/// Names of the encoder's outputs, in order.
pub const ENCODER_OUTPUTS: [&str; 8] = [
    "R", "X", "mu_r", "logvar_r", "mu_e", "logvar_e", "mu_i", "logvar_i",
];

/// `model.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelCard {
    /// Always "scantag-model".
    pub format: String,
    /// Card version (1).
    pub version: u32,
    /// Architecture.
    pub arch: ArchSpec,
    /// Points per input cloud the model was trained on (N_S); any N works.
    pub input_points: usize,
    /// How input clouds are normalised before encoding.
    pub normalization: crate::preprocess::Centering,
    /// Whether the weights are trained (false: a random initialisation
    /// that exercises every path but carries no meaning).
    pub trained: bool,
    /// Free description of the training data.
    pub training_data: String,
    /// Training / evaluation metrics, free JSON.
    #[serde(default)]
    pub metrics: serde_json::Value,
    /// scantag version that wrote it.
    pub producer: String,
}

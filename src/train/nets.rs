//! The two networks of the paper as burn modules: the PointNet autoencoder
//! (appendix C.1) and the GDVAE on its latent space (appendix C.2). Layer
//! sizes come from [`ArchSpec`], the same struct the exported model card
//! carries, so the exported graphs and these modules cannot disagree.
//!
//! burn (0.22, CPU `flex` backend) is the training framework: measured here
//! at ~28 GFLOP/s forward+backward on 2 cores against candle's ~11, with Adam
//! and BatchNorm built in (DEPENDENCIES.md). It only needs first-order
//! gradients: the Jacobian penalty uses central finite differences on the
//! mean path (see `losses::jacobian_penalty`).

use burn::module::Module;
use burn::nn::{BatchNorm, BatchNormConfig, Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

use crate::model::spec::ArchSpec;

/// `relu(bn(x W + b))`, BatchNorm optional (folded into `W, b` on export).
#[derive(Module, Debug)]
pub struct Dense {
    /// The affine map.
    pub linear: Linear,
    /// Optional BatchNorm over the features.
    pub norm: Option<BatchNorm>,
}

impl Dense {
    /// A layer `inputs → outputs`.
    pub fn new(inputs: usize, outputs: usize, batch_norm: bool, device: &Device) -> Dense {
        Dense {
            linear: LinearConfig::new(inputs, outputs).init(device),
            norm: batch_norm.then(|| BatchNormConfig::new(outputs).init(device)),
        }
    }

    /// Applies the layer to rows `[R, inputs]`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let y = self.linear.forward(x);
        let y = match &self.norm {
            Some(bn) => bn.forward(y),
            None => y,
        };
        relu(y)
    }
}

fn stack(input: usize, widths: &[usize], batch_norm: bool, device: &Device) -> (Vec<Dense>, usize) {
    let mut out = Vec::new();
    let mut w = input;
    for &h in widths {
        out.push(Dense::new(w, h, batch_norm, device));
        w = h;
    }
    (out, w)
}

fn run_stack(layers: &[Dense], x: Tensor<2>) -> Tensor<2> {
    layers.iter().fold(x, |h, l| l.forward(h))
}

/// A feature transformer (T-net): per-point MLP, max-pool, FC, → k×k + I.
#[derive(Module, Debug)]
pub struct TNet {
    /// Per-point layers.
    pub conv: Vec<Dense>,
    /// FC hidden layer.
    pub fc: Dense,
    /// Output `k*k` (starts at zero: T = I).
    pub out: Linear,
}

impl TNet {
    fn new(k: usize, spec: &ArchSpec, bn: bool, device: &Device) -> TNet {
        let (conv, cw) = stack(k, &spec.tnet_conv, bn, device);
        let out = LinearConfig::new(spec.tnet_fc, k * k).init(device);
        // Zeros, still trainable: `zeros_like` gives a tensor that does not
        // require a gradient, and until session 20 this layer stayed at
        // zero (T = I, the T-net did nothing) — and became trainable on
        // `--resume`, whose loaded parameters do require one.
        let out = Linear {
            weight: out.weight.map(|w| w.zeros_like().require_grad()),
            bias: out.bias.map(|b| b.map(|t| t.zeros_like().require_grad())),
        };
        TNet {
            conv,
            fc: Dense::new(cw, spec.tnet_fc, bn, device),
            out,
        }
    }

    /// `h` rows `[B*N, k]` → the transform `[B, k, k]`.
    fn forward(&self, h: Tensor<2>, b: usize, n: usize) -> Tensor<3> {
        let k = h.dims()[1];
        let f = run_stack(&self.conv, h);
        let c = f.dims()[1];
        let pooled = f.reshape([b, n, c]).max_dim(1).reshape([b, c]);
        let t = self.out.forward(self.fc.forward(pooled)).reshape([b, k, k]);
        let eye = Tensor::<2>::eye(k, &t.device()).unsqueeze_dim::<3>(0);
        t + eye
    }
}

/// The PointNet encoder `f_E(P) = (R, X)`.
#[derive(Module, Debug)]
pub struct PointNetEncoder {
    /// Per-point layers (1-D convolutions of width 1 = shared linear maps).
    pub conv: Vec<Dense>,
    /// T-nets, one per entry of `tnet_after`, in that order.
    pub tnets: Vec<TNet>,
    /// Which conv layer each T-net follows.
    pub tnet_after: Vec<usize>,
    /// FC layers after max-pooling.
    pub fc: Vec<Dense>,
    /// → X.
    pub x_head: Linear,
    /// → raw quaternion.
    pub r_head: Linear,
}

/// ε inside the quaternion norm (the same constant as the exported graph).
pub const QUAT_EPS: f32 = crate::model::weights::QUAT_EPS;

/// Normalises rows of `[B, 4]` to unit quaternions.
pub fn unit_quaternion(q: Tensor<2>) -> Tensor<2> {
    let norm = (q.clone() * q.clone())
        .sum_dim(1)
        .add_scalar(QUAT_EPS)
        .sqrt();
    q / norm
}

/// Rotation matrices `[B, 3, 3]` of unit quaternions `(w, x, y, z)` `[B, 4]`.
pub fn quaternion_matrix(q: Tensor<2>) -> Tensor<3> {
    let b = q.dims()[0];
    let c = |i: usize| q.clone().narrow(1, i, 1);
    let (w, x, y, z) = (c(0), c(1), c(2), c(3));
    let two = |t: Tensor<2>| t.mul_scalar(2.0);
    let one = |t: Tensor<2>| t.neg().add_scalar(1.0);
    let m = vec![
        one(two(y.clone() * y.clone() + z.clone() * z.clone())),
        two(x.clone() * y.clone() - z.clone() * w.clone()),
        two(x.clone() * z.clone() + y.clone() * w.clone()),
        two(x.clone() * y.clone() + z.clone() * w.clone()),
        one(two(x.clone() * x.clone() + z.clone() * z.clone())),
        two(y.clone() * z.clone() - x.clone() * w.clone()),
        two(x.clone() * z.clone() - y.clone() * w.clone()),
        two(y.clone() * z.clone() + x.clone() * w.clone()),
        one(two(x.clone() * x + y.clone() * y)),
    ];
    Tensor::cat(m, 1).reshape([b, 3, 3])
}

/// Rotates point rows: `p' = R_M p` for every point of `[B, M, 3]`.
pub fn rotate_points(points: Tensor<3>, q: Tensor<2>) -> Tensor<3> {
    points.matmul(quaternion_matrix(q).swap_dims(1, 2))
}

impl PointNetEncoder {
    /// A fresh encoder of `spec` (BatchNorm in every hidden layer if asked).
    pub fn new(spec: &ArchSpec, bn: bool, device: &Device) -> PointNetEncoder {
        let (conv, cw) = stack(3, &spec.conv, bn, device);
        let tnets = spec
            .tnet_after
            .iter()
            .map(|&l| TNet::new(spec.conv[l], spec, bn, device))
            .collect();
        let (fc, fw) = stack(cw, &spec.fc_encoder, bn, device);
        PointNetEncoder {
            conv,
            tnets,
            tnet_after: spec.tnet_after.clone(),
            fc,
            x_head: LinearConfig::new(fw, spec.latent).init(device),
            r_head: LinearConfig::new(fw, 4).init(device),
        }
    }

    /// `points [B, N, 3]` → (unit quaternion `R [B, 4]`, `X [B, L]`).
    pub fn forward(&self, points: Tensor<3>) -> (Tensor<2>, Tensor<2>) {
        let [b, n, _] = points.dims();
        let mut h = points.reshape([b * n, 3]);
        for (li, layer) in self.conv.iter().enumerate() {
            h = layer.forward(h);
            for (t, _) in self
                .tnets
                .iter()
                .zip(&self.tnet_after)
                .filter(|(_, &l)| l == li)
            {
                let k = h.dims()[1];
                let m = t.forward(h.clone(), b, n);
                h = h.reshape([b, n, k]).matmul(m).reshape([b * n, k]);
            }
        }
        let c = h.dims()[1];
        let pooled = h.reshape([b, n, c]).max_dim(1).reshape([b, c]);
        let f = run_stack(&self.fc, pooled);
        let x = self.x_head.forward(f.clone());
        let r = unit_quaternion(self.r_head.forward(f));
        (r, x)
    }
}

/// The AE decoder `f_D(R, X) = g_D(X) R_M` (FC layers, no normalisation, as
/// the paper's SMPL setting).
#[derive(Module, Debug)]
pub struct PointDecoder {
    /// Hidden layers.
    pub hidden: Vec<Dense>,
    /// → `out_points * 3`.
    pub out: Linear,
}

impl PointDecoder {
    /// A fresh decoder of `spec`.
    pub fn new(spec: &ArchSpec, device: &Device) -> PointDecoder {
        let (hidden, w) = stack(spec.latent, &spec.fc_decoder, false, device);
        PointDecoder {
            hidden,
            out: LinearConfig::new(w, spec.out_points * 3).init(device),
        }
    }

    /// `g_D(X)`: unrotated points `[B, M, 3]`.
    pub fn shape(&self, x: Tensor<2>) -> Tensor<3> {
        let b = x.dims()[0];
        let y = self.out.forward(run_stack(&self.hidden, x));
        let m = y.dims()[1] / 3;
        y.reshape([b, m, 3])
    }

    /// `g_D(X)` rotated by `R`.
    pub fn forward(&self, r: Tensor<2>, x: Tensor<2>) -> Tensor<3> {
        rotate_points(self.shape(x), r)
    }
}

/// The point-cloud autoencoder.
#[derive(Module, Debug)]
pub struct Autoencoder {
    /// `f_E`.
    pub encoder: PointNetEncoder,
    /// `f_D`.
    pub decoder: PointDecoder,
    /// Training-only head `X → N_λ` (standardised log spectrum; see
    /// `AeConfig::spectral_weight`); not exported.
    pub spectral: Option<Mlp>,
}

/// Hidden width of the AE's spectral head.
pub const AE_SPECTRAL_HIDDEN: usize = 128;

impl Autoencoder {
    /// A fresh AE; with `spectral = Some(n)` also a spectral head with `n`
    /// outputs.
    pub fn new(spec: &ArchSpec, bn: bool, spectral: Option<usize>, device: &Device) -> Autoencoder {
        Autoencoder {
            encoder: PointNetEncoder::new(spec, bn, device),
            decoder: PointDecoder::new(spec, device),
            spectral: spectral.map(|n| Mlp::new(spec.latent, &[AE_SPECTRAL_HIDDEN], n, device)),
        }
    }
}

/// An MLP: ReLU hidden layers and a linear output.
#[derive(Module, Debug)]
pub struct Mlp {
    /// Hidden layers.
    pub hidden: Vec<Dense>,
    /// Output layer.
    pub out: Linear,
}

impl Mlp {
    /// `input → widths… → output`.
    pub fn new(input: usize, widths: &[usize], output: usize, device: &Device) -> Mlp {
        let (hidden, w) = stack(input, widths, false, device);
        Mlp {
            hidden,
            out: LinearConfig::new(w, output).init(device),
        }
    }

    /// Applies it.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        self.out.forward(run_stack(&self.hidden, x))
    }
}

/// The GDVAE encoder: rotation branch on `R`, shape branch on `X`.
#[derive(Module, Debug)]
pub struct GdvaeEncoder {
    /// Rotation shared layers.
    pub rot_shared: Vec<Dense>,
    /// → μ_R.
    pub rot_mu: Linear,
    /// → log σ²_R.
    pub rot_logvar: Linear,
    /// Shape shared layers.
    pub shape_shared: Vec<Dense>,
    /// → μ of (z_E, z_I) (one hidden layer).
    pub shape_mu: Mlp,
    /// → log σ² of (z_E, z_I).
    pub shape_logvar: Mlp,
}

/// Means and log-variances of the three groups.
#[derive(Debug, Clone)]
pub struct Posterior {
    /// μ_R `[B, |z_R|]`.
    pub mu_r: Tensor<2>,
    /// log σ²_R.
    pub logvar_r: Tensor<2>,
    /// μ of (z_E, z_I) `[B, |z_E|+|z_I|]`.
    pub mu_x: Tensor<2>,
    /// log σ² of (z_E, z_I).
    pub logvar_x: Tensor<2>,
}

impl Posterior {
    /// μ of all groups `[B, |z|]` in the order (z_R, z_E, z_I).
    pub fn mu(&self) -> Tensor<2> {
        Tensor::cat(vec![self.mu_r.clone(), self.mu_x.clone()], 1)
    }
    /// log σ² of all groups.
    pub fn logvar(&self) -> Tensor<2> {
        Tensor::cat(vec![self.logvar_r.clone(), self.logvar_x.clone()], 1)
    }
}

impl GdvaeEncoder {
    fn new(spec: &ArchSpec, device: &Device) -> GdvaeEncoder {
        let (rot_shared, rw) = stack(4, &spec.vae_rot_shared, false, device);
        let (shape_shared, sw) = stack(spec.latent, &spec.vae_shape_shared, false, device);
        let zx = spec.z_e + spec.z_i;
        let h = [spec.vae_head_hidden];
        GdvaeEncoder {
            rot_shared,
            rot_mu: LinearConfig::new(rw, spec.z_r).init(device),
            rot_logvar: LinearConfig::new(rw, spec.z_r).init(device),
            shape_shared,
            shape_mu: Mlp::new(sw, &h, zx, device),
            shape_logvar: Mlp::new(sw, &h, zx, device),
        }
    }

    /// Rotation branch only: (μ_R, log σ²_R).
    pub fn rotation(&self, r: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let hr = run_stack(&self.rot_shared, r);
        (self.rot_mu.forward(hr.clone()), self.rot_logvar.forward(hr))
    }

    /// Shape branch only: μ of (z_E, z_I) — the mean path the Jacobian
    /// penalty differentiates.
    pub fn shape_mu(&self, x: Tensor<2>) -> Tensor<2> {
        self.shape_mu.forward(run_stack(&self.shape_shared, x))
    }

    /// `(R, X)` → the posterior.
    pub fn forward(&self, r: Tensor<2>, x: Tensor<2>) -> Posterior {
        let (mu_r, logvar_r) = self.rotation(r);
        let hs = run_stack(&self.shape_shared, x);
        Posterior {
            mu_r,
            logvar_r,
            mu_x: self.shape_mu.forward(hs.clone()),
            logvar_x: self.shape_logvar.forward(hs),
        }
    }
}

/// The GDVAE: encoder, rotation and shape decoders, spectral predictor.
#[derive(Module, Debug)]
pub struct Gdvae {
    /// `q(z | R, X)`.
    pub encoder: GdvaeEncoder,
    /// z_R → R̂ (raw; normalised on use).
    pub rot_decoder: Mlp,
    /// (z_E, z_I) → X̂.
    pub shape_decoder: Mlp,
    /// z_I → λ̂.
    pub spectrum: Mlp,
}

impl Gdvae {
    /// A fresh GDVAE predicting `spectrum_len` eigenvalues.
    pub fn new(
        spec: &ArchSpec,
        spectral_widths: &[usize],
        spectrum_len: usize,
        device: &Device,
    ) -> Gdvae {
        Gdvae {
            encoder: GdvaeEncoder::new(spec, device),
            rot_decoder: Mlp::new(spec.z_r, &spec.vae_rot_decoder, 4, device),
            shape_decoder: Mlp::new(
                spec.z_e + spec.z_i,
                &spec.vae_shape_decoder,
                spec.latent,
                device,
            ),
            spectrum: Mlp::new(spec.z_i, spectral_widths, spectrum_len, device),
        }
    }

    /// Decodes `(z_R, [z_E, z_I])` → (unit R̂, X̂).
    pub fn decode(&self, z_r: Tensor<2>, z_x: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        (
            unit_quaternion(self.rot_decoder.forward(z_r)),
            self.shape_decoder.forward(z_x),
        )
    }
}

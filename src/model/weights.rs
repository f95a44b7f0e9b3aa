//! Network weights as plain arrays (BatchNorm already folded into the
//! preceding linear layer), with a straightforward reference forward pass.
//! The ONNX graphs are written from these arrays, and the reference pass is
//! the independent twin the tract runtime is held to.

use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use super::spec::ArchSpec;

/// `y = x W + b`, `W` row-major `[inputs, outputs]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Linear {
    /// Input width.
    pub inputs: usize,
    /// Output width.
    pub outputs: usize,
    /// Weights, `inputs × outputs`, row-major.
    pub w: Vec<f32>,
    /// Bias, `outputs`.
    pub b: Vec<f32>,
}

impl Linear {
    /// He-uniform initialisation (for ReLU layers), zero bias.
    pub fn random<R: Rng>(rng: &mut R, inputs: usize, outputs: usize) -> Linear {
        let bound = (6.0 / inputs as f32).sqrt();
        Linear {
            inputs,
            outputs,
            w: (0..inputs * outputs)
                .map(|_| rng.random_range(-bound..bound))
                .collect(),
            b: (0..outputs)
                .map(|_| rng.random_range(-0.05..0.05))
                .collect(),
        }
    }

    /// A zero layer (T-net output heads start at the identity).
    pub fn zeros(inputs: usize, outputs: usize) -> Linear {
        Linear {
            inputs,
            outputs,
            w: vec![0.0; inputs * outputs],
            b: vec![0.0; outputs],
        }
    }

    /// Applies the layer to `rows` row vectors stored back to back.
    pub fn apply(&self, x: &[f32], relu: bool) -> Vec<f32> {
        let rows = x.len() / self.inputs;
        let mut y = vec![0f32; rows * self.outputs];
        for r in 0..rows {
            let xi = &x[r * self.inputs..(r + 1) * self.inputs];
            let yo = &mut y[r * self.outputs..(r + 1) * self.outputs];
            yo.copy_from_slice(&self.b);
            for (i, &xv) in xi.iter().enumerate() {
                let wrow = &self.w[i * self.outputs..(i + 1) * self.outputs];
                for (o, &wv) in yo.iter_mut().zip(wrow) {
                    *o += xv * wv;
                }
            }
            if relu {
                yo.iter_mut().for_each(|v| *v = v.max(0.0));
            }
        }
        y
    }
}

/// A stack of ReLU layers followed (optionally) by a linear output layer.
pub type Mlp = Vec<Linear>;

fn mlp<R: Rng>(rng: &mut R, input: usize, widths: &[usize]) -> Mlp {
    let mut out = Vec::new();
    let mut w = input;
    for &h in widths {
        out.push(Linear::random(rng, w, h));
        w = h;
    }
    out
}

fn last_width(m: &Mlp, input: usize) -> usize {
    m.last().map(|l| l.outputs).unwrap_or(input)
}

/// Runs every layer with ReLU.
pub fn relu_stack(m: &Mlp, x: &[f32]) -> Vec<f32> {
    m.iter().fold(x.to_vec(), |h, l| l.apply(&h, true))
}

/// A feature transformer: per-point MLP, max-pool, FC, FC → k×k (+ I).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TNet {
    /// Feature width k.
    pub k: usize,
    /// Per-point layers.
    pub conv: Mlp,
    /// FC hidden layer.
    pub fc: Linear,
    /// Output layer, `k*k` (identity added).
    pub out: Linear,
}

/// Encoder weights: the AE's PointNet and the GDVAE's encoder heads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EncoderWeights {
    /// Per-point layers.
    pub conv: Mlp,
    /// T-nets by the layer they follow.
    pub tnets: Vec<(usize, TNet)>,
    /// FC layers after pooling.
    pub fc: Mlp,
    /// → X.
    pub x_head: Linear,
    /// → quaternion R (normalised).
    pub r_head: Linear,
    /// GDVAE rotation branch shared layers.
    pub rot_shared: Mlp,
    /// → μ_R, log σ²_R.
    pub rot_mu: Linear,
    /// Rotation log-variance head.
    pub rot_logvar: Linear,
    /// Shape branch shared layers.
    pub shape_shared: Mlp,
    /// μ head (hidden ReLU layer + output) for (z_E, z_I).
    pub shape_mu: (Linear, Linear),
    /// log σ² head for (z_E, z_I).
    pub shape_logvar: (Linear, Linear),
}

/// What the encoder computes for one cloud.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EncoderOutput {
    /// Unit quaternion (w, x, y, z).
    pub r: Vec<f32>,
    /// AE shape code.
    pub x: Vec<f32>,
    /// μ and log σ² of z_R, z_E, z_I.
    pub mu_r: Vec<f32>,
    /// log σ² of z_R.
    pub logvar_r: Vec<f32>,
    /// μ of z_E.
    pub mu_e: Vec<f32>,
    /// log σ² of z_E.
    pub logvar_e: Vec<f32>,
    /// μ of z_I.
    pub mu_i: Vec<f32>,
    /// log σ² of z_I.
    pub logvar_i: Vec<f32>,
}

/// Quaternion normalisation as the graph does it (ε keeps zeros finite).
pub const QUAT_EPS: f32 = 1e-8;

impl EncoderWeights {
    /// A seeded random initialisation of `spec` (untrained: exercises every path).
    pub fn random(spec: &ArchSpec, seed: u64) -> EncoderWeights {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let conv = mlp(&mut rng, 3, &spec.conv);
        let tnets = spec
            .tnet_after
            .iter()
            .map(|&l| {
                let k = spec.conv[l];
                let c = mlp(&mut rng, k, &spec.tnet_conv);
                let cw = last_width(&c, k);
                let fc = Linear::random(&mut rng, cw, spec.tnet_fc);
                // Small random output so T starts near the identity.
                let mut out = Linear::random(&mut rng, spec.tnet_fc, k * k);
                out.w.iter_mut().for_each(|v| *v *= 0.01);
                out.b.iter_mut().for_each(|v| *v = 0.0);
                (
                    l,
                    TNet {
                        k,
                        conv: c,
                        fc,
                        out,
                    },
                )
            })
            .collect();
        let pooled = *spec.conv.last().unwrap_or(&3);
        let fc = mlp(&mut rng, pooled, &spec.fc_encoder);
        let fw = last_width(&fc, pooled);
        let x_head = Linear::random(&mut rng, fw, spec.latent);
        let r_head = Linear::random(&mut rng, fw, 4);
        let rot_shared = mlp(&mut rng, 4, &spec.vae_rot_shared);
        let rw = last_width(&rot_shared, 4);
        let shape_shared = mlp(&mut rng, spec.latent, &spec.vae_shape_shared);
        let sw = last_width(&shape_shared, spec.latent);
        let zx = spec.z_e + spec.z_i;
        let h = spec.vae_head_hidden;
        EncoderWeights {
            conv,
            tnets,
            fc,
            x_head,
            r_head,
            rot_mu: Linear::random(&mut rng, rw, spec.z_r),
            rot_logvar: Linear::random(&mut rng, rw, spec.z_r),
            rot_shared,
            shape_mu: (
                Linear::random(&mut rng, sw, h),
                Linear::random(&mut rng, h, zx),
            ),
            shape_logvar: (
                Linear::random(&mut rng, sw, h),
                Linear::random(&mut rng, h, zx),
            ),
            shape_shared,
        }
    }

    /// Reference forward pass for one cloud of `points` (N×3).
    pub fn forward(&self, points: &[[f32; 3]], z_e: usize) -> EncoderOutput {
        let n = points.len();
        let mut h: Vec<f32> = points.iter().flatten().copied().collect();
        for (li, layer) in self.conv.iter().enumerate() {
            h = layer.apply(&h, true);
            for (_, t) in self.tnets.iter().filter(|(l, _)| *l == li) {
                let k = t.k;
                let g = max_pool(&relu_stack(&t.conv, &h), n);
                let f = t.fc.apply(&g, true);
                let mut m = t.out.apply(&f, false);
                for d in 0..k {
                    m[d * k + d] += 1.0;
                }
                // h ← h · T (row vectors).
                let mut out = vec![0f32; n * k];
                for p in 0..n {
                    for i in 0..k {
                        let hv = h[p * k + i];
                        for j in 0..k {
                            out[p * k + j] += hv * m[i * k + j];
                        }
                    }
                }
                h = out;
            }
        }
        let g = max_pool(&h, n);
        let f = relu_stack(&self.fc, &g);
        let x = self.x_head.apply(&f, false);
        let q = self.r_head.apply(&f, false);
        let norm = (q.iter().map(|v| v * v).sum::<f32>() + QUAT_EPS).sqrt();
        let r: Vec<f32> = q.iter().map(|v| v / norm).collect();
        let hr = relu_stack(&self.rot_shared, &r);
        let hs = relu_stack(&self.shape_shared, &x);
        let mu = self
            .shape_mu
            .1
            .apply(&self.shape_mu.0.apply(&hs, true), false);
        let lv = self
            .shape_logvar
            .1
            .apply(&self.shape_logvar.0.apply(&hs, true), false);
        EncoderOutput {
            mu_r: self.rot_mu.apply(&hr, false),
            logvar_r: self.rot_logvar.apply(&hr, false),
            mu_e: mu[..z_e].to_vec(),
            logvar_e: lv[..z_e].to_vec(),
            mu_i: mu[z_e..].to_vec(),
            logvar_i: lv[z_e..].to_vec(),
            r,
            x,
        }
    }
}

/// Column-wise maximum over `n` rows.
pub fn max_pool(h: &[f32], n: usize) -> Vec<f32> {
    let c = h.len() / n.max(1);
    let mut m = vec![f32::NEG_INFINITY; c];
    for row in h.chunks_exact(c.max(1)) {
        for (a, &b) in m.iter_mut().zip(row) {
            *a = a.max(b);
        }
    }
    m
}

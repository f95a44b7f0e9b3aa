//! The decoder half of a model folder: GDVAE codes `(z_R, z_E, z_I)` →
//! `(R̂, X̂)` → AE points `g_D(X̂)` rotated by `R_M(R̂)`. Plain weights, a
//! reference forward pass, and the `decoder.onnx` graph written from them.

use rand::SeedableRng;
use serde::{Deserialize, Serialize};
#[cfg(feature = "onnx")]
use tract_onnx::pb;

#[cfg(feature = "onnx")]
use super::onnx::{value_info, Dim, GraphBuilder};
use super::spec::ArchSpec;
use super::weights::{relu_stack, Linear, Mlp, QUAT_EPS};

/// Names of the decoder's inputs and outputs.
pub const DECODER_INPUTS: [&str; 3] = ["z_r", "z_e", "z_i"];
/// Outputs: unit quaternion, AE code, points `[B, M, 3]`.
pub const DECODER_OUTPUTS: [&str; 3] = ["R_hat", "X_hat", "points"];

/// ReLU hidden layers and a linear output layer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Head {
    /// Hidden ReLU layers.
    pub hidden: Mlp,
    /// Linear output.
    pub out: Linear,
}

impl Head {
    fn random<R: rand::Rng>(rng: &mut R, input: usize, widths: &[usize], output: usize) -> Head {
        let mut hidden = Vec::new();
        let mut w = input;
        for &h in widths {
            hidden.push(Linear::random(rng, w, h));
            w = h;
        }
        Head {
            hidden,
            out: Linear::random(rng, w, output),
        }
    }

    /// Applies it to row vectors.
    pub fn apply(&self, x: &[f32]) -> Vec<f32> {
        self.out.apply(&relu_stack(&self.hidden, x), false)
    }
}

/// Decoder weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DecoderWeights {
    /// z_R → raw R̂.
    pub rot: Head,
    /// (z_E, z_I) → X̂.
    pub shape: Head,
    /// X̂ → `out_points × 3` (the AE's g_D).
    pub points: Head,
}

/// What the decoder computes for one code.
#[derive(Debug, Clone, PartialEq)]
pub struct DecoderOutput {
    /// Unit quaternion R̂ (w, x, y, z).
    pub r: [f32; 4],
    /// X̂.
    pub x: Vec<f32>,
    /// Decoded points, rotated by R̂.
    pub points: Vec<[f32; 3]>,
}

/// The rotation matrix of a unit quaternion (w, x, y, z), row-major.
pub fn quaternion_matrix(q: [f32; 4]) -> [[f32; 3]; 3] {
    let [w, x, y, z] = q;
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - z * w),
            2.0 * (x * z + y * w),
        ],
        [
            2.0 * (x * y + z * w),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - x * w),
        ],
        [
            2.0 * (x * z - y * w),
            2.0 * (y * z + x * w),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

impl DecoderWeights {
    /// Seeded random weights of `spec` (untrained).
    pub fn random(spec: &ArchSpec, seed: u64) -> DecoderWeights {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0xdec0de);
        DecoderWeights {
            rot: Head::random(&mut rng, spec.z_r, &spec.vae_rot_decoder, 4),
            shape: Head::random(
                &mut rng,
                spec.z_e + spec.z_i,
                &spec.vae_shape_decoder,
                spec.latent,
            ),
            points: Head::random(&mut rng, spec.latent, &spec.fc_decoder, spec.out_points * 3),
        }
    }

    /// Reference forward pass for one code.
    pub fn forward(&self, z_r: &[f32], z_e: &[f32], z_i: &[f32]) -> DecoderOutput {
        let q = self.rot.apply(z_r);
        let n = (q.iter().map(|v| v * v).sum::<f32>() + QUAT_EPS).sqrt();
        let r = [q[0] / n, q[1] / n, q[2] / n, q[3] / n];
        let zx: Vec<f32> = z_e.iter().chain(z_i).copied().collect();
        let x = self.shape.apply(&zx);
        let g = self.points.apply(&x);
        let m = quaternion_matrix(r);
        let points = g
            .chunks_exact(3)
            .map(|p| {
                let mut o = [0f32; 3];
                for (i, row) in m.iter().enumerate() {
                    o[i] = row[0] * p[0] + row[1] * p[1] + row[2] * p[2];
                }
                o
            })
            .collect();
        DecoderOutput { r, x, points }
    }
}

#[cfg(feature = "onnx")]
fn head(g: &mut GraphBuilder, x: &str, h: &Head, output: Option<&str>) -> String {
    let mut cur = x.to_string();
    for l in &h.hidden {
        cur = g.linear(&cur, l, true, None);
    }
    g.linear(&cur, &h.out, false, output)
}

/// The decoder graph: `z_r [B, |z_R|]`, `z_e`, `z_i` → `R_hat [B, 4]`,
/// `X_hat [B, L]`, `points [B, M, 3]`.
#[cfg(feature = "onnx")]
pub fn decoder_model(w: &DecoderWeights, spec: &ArchSpec) -> pb::ModelProto {
    let mut g = GraphBuilder::default();
    let q = head(&mut g, "z_r", &w.rot, None);
    let r = g.unit_rows(&q, QUAT_EPS, "R_hat");
    let zx = g.concat(&["z_e", "z_i"], 1);
    let x = head(&mut g, &zx, &w.shape, Some("X_hat"));
    let flat = head(&mut g, &x, &w.points, None);
    let shape = g.ints("shape", &[0, spec.out_points as i64, 3]);
    let pts = g.node("Reshape", &[&flat, &shape], None, vec![]);
    // R_M from the quaternion's columns, as nine [B, 1] entries.
    let col: Vec<String> = (0..4)
        .map(|i| g.slice_axis(&r, i as i64, i as i64 + 1, 1))
        .collect();
    let (w_, x_, y_, z_) = (&col[0], &col[1], &col[2], &col[3]);
    let mut prod = |a: &str, b: &str| g.node("Mul", &[a, b], None, vec![]);
    let xx = prod(x_, x_);
    let yy = prod(y_, y_);
    let zz = prod(z_, z_);
    let xy = prod(x_, y_);
    let xz = prod(x_, z_);
    let yz = prod(y_, z_);
    let wx = prod(w_, x_);
    let wy = prod(w_, y_);
    let wz = prod(w_, z_);
    let two = g.floats("two", &[1], &[2.0]);
    let one = g.floats("one", &[1], &[1.0]);
    let mut entry = |a: &str, b: &str, op: &str, diag: bool| {
        let s = g.node(op, &[a, b], None, vec![]);
        let t = g.node("Mul", &[&s, &two], None, vec![]);
        if diag {
            g.node("Sub", &[&one, &t], None, vec![])
        } else {
            t
        }
    };
    let m = [
        entry(&yy, &zz, "Add", true),
        entry(&xy, &wz, "Sub", false),
        entry(&xz, &wy, "Add", false),
        entry(&xy, &wz, "Add", false),
        entry(&xx, &zz, "Add", true),
        entry(&yz, &wx, "Sub", false),
        entry(&xz, &wy, "Sub", false),
        entry(&yz, &wx, "Add", false),
        entry(&xx, &yy, "Add", true),
    ];
    let refs: Vec<&str> = m.iter().map(String::as_str).collect();
    let flat_m = g.concat(&refs, 1);
    let s33 = g.ints("shape", &[0, 3, 3]);
    let rm = g.node("Reshape", &[&flat_m, &s33], None, vec![]);
    let rt = g.transpose(&rm, &[0, 2, 1]);
    g.node("MatMul", &[&pts, &rt], Some("points"), vec![]);
    let b = Dim::Symbol("B");
    g.finish(
        "scantag-decoder",
        vec![
            value_info("z_r", &[b, Dim::Fixed(spec.z_r)]),
            value_info("z_e", &[b, Dim::Fixed(spec.z_e)]),
            value_info("z_i", &[b, Dim::Fixed(spec.z_i)]),
        ],
        vec![
            value_info("R_hat", &[b, Dim::Fixed(4)]),
            value_info("X_hat", &[b, Dim::Fixed(spec.latent)]),
            value_info("points", &[b, Dim::Fixed(spec.out_points), Dim::Fixed(3)]),
        ],
    )
}

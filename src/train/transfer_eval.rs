//! Pose transfer measured against ground truth (#12, item 6). The paper
//! could only look at transfers; Anny gives the true answer: the body with
//! B's phenotype in A's pose. For held-out pairs (A, B) the decoded
//! transfer — A's z_E with B's z_R and z_I — is compared (Chamfer) with
//! that true body, and with A's and B's own bodies. A transfer that works is
//! closer to the true combined body than to either source.
//!
//! Every cloud is compared in the model's normalised frame: the sources
//! and the true body are normalised as the encoder normalises its input
//! (its card's normalisation: centre and unit radius, or centre only for
//! `centroid-metric`), the decoder's output already lives there. The
//! Chamfer distance is the mean of the two directed mean nearest-neighbour
//! distances, computed by brute force (512 × N points per pair: small, and
//! obviously right).

use serde::Serialize;

use crate::body::{BodyModel, DEFAULT_MODEL_PATH};
use crate::cloud::{sample_surface, PointCloud};
use crate::model::{latent, Decoder, Encoder};
use crate::preprocess::normalize;
use crate::train::dataset::{Dataset, Split};
use crate::train::samples::load_samples;
use crate::{Error, Result};

/// Mean and standard error of one distance over the pairs.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct MeanSe {
    /// Mean.
    pub mean: f64,
    /// Standard error of the mean.
    pub se: f64,
}

impl MeanSe {
    fn of(v: &[f64]) -> MeanSe {
        let n = v.len().max(1) as f64;
        let mean = v.iter().sum::<f64>() / n;
        let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
        MeanSe {
            mean,
            se: (var / n).sqrt(),
        }
    }
}

/// What [`transfer_eval`] measured.
#[derive(Debug, Clone, Serialize)]
pub struct TransferTable {
    /// Pairs (A, B) of held-out bodies.
    pub pairs: usize,
    /// Points sampled on each true body.
    pub points: usize,
    /// Chamfer(transfer, true body of β_B in θ_A).
    pub to_truth: MeanSe,
    /// Chamfer(transfer, A's body): the pose source.
    pub to_pose_source: MeanSe,
    /// Chamfer(transfer, B's body): the shape source.
    pub to_shape_source: MeanSe,
    /// Chamfer(B reconstructed from its own code, B's body): the decoder's
    /// floor.
    pub reconstruction: MeanSe,
    /// Share of pairs whose transfer is closer to the truth than to both sources.
    pub closer_to_truth: f64,
}

/// Symmetric Chamfer distance: the mean of the directed mean
/// nearest-neighbour distances.
pub fn chamfer(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    let directed = |p: &[[f32; 3]], q: &[[f32; 3]]| {
        p.iter()
            .map(|x| {
                q.iter()
                    .map(|y| {
                        let d = [x[0] - y[0], x[1] - y[1], x[2] - y[2]];
                        d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
                    })
                    .fold(f32::INFINITY, f32::min)
                    .sqrt() as f64
            })
            .sum::<f64>()
            / p.len().max(1) as f64
    };
    0.5 * (directed(a, b) + directed(b, a))
}

/// Runs the protocol on `pairs` pairs of consecutive test-split bodies.
///
/// # Errors
/// When the dataset is not posed bodies, it holds fewer than `2 · pairs`
/// test shapes, or encoding/decoding fails.
pub fn transfer_eval(
    enc: &Encoder,
    dec: &Decoder,
    data: &Dataset,
    pairs: usize,
    seed: u64,
    progress: bool,
) -> Result<TransferTable> {
    let points = 8000.min(data.manifest.params.surface_points);
    let samples = load_samples(
        data,
        Split::Test,
        points,
        0,
        Some(2 * pairs),
        None,
        progress,
    )?;
    if pairs == 0 || samples.len() < 2 * pairs {
        return Err(Error::invalid(
            "data",
            format!(
                "{} test shapes, {pairs} pairs need {}",
                samples.len(),
                2 * pairs
            ),
        ));
    }
    let model = BodyModel::load(std::path::Path::new(DEFAULT_MODEL_PATH))?;
    let centering = enc.card.normalization;
    let norm = |p: &[[f32; 3]]| -> Result<Vec<[f32; 3]>> {
        Ok(normalize(&PointCloud::from_points(p.to_vec()), centering)?
            .0
            .points)
    };
    let (mut truth, mut pose_src, mut shape_src, mut recon) = (vec![], vec![], vec![], vec![]);
    let mut closer = 0usize;
    for i in 0..pairs {
        let (a, b) = (&samples[2 * i], &samples[2 * i + 1]);
        let (Some(pose_a), Some(beta_b)) = (a.record.pose.as_ref(), b.record.phenotype) else {
            return Err(Error::invalid("data", "pose transfer needs posed bodies"));
        };
        let s = seed.wrapping_mul(1_000_003).wrapping_add(i as u64);
        let code_a = enc
            .encode_cloud(&PointCloud::from_points(a.points.clone()), s)?
            .0;
        let code_b = enc
            .encode_cloud(&PointCloud::from_points(b.points.clone()), s ^ 1)?
            .0;
        let t = latent::transfer(&code_a, &code_b);
        let out = dec.decode(&t.z_r, &t.z_e, &t.z_i)?.points;
        let own = dec.decode(&code_b.z_r, &code_b.z_e, &code_b.z_i)?.points;
        let body = model.forward(&beta_b, &pose_a.to_pose(&model)?);
        let true_cloud = sample_surface(&model.mesh(&body.vertices), points, s ^ 2)?;
        let (t_n, a_n, b_n) = (
            norm(&true_cloud.points)?,
            norm(&a.points)?,
            norm(&b.points)?,
        );
        let (dt, da, db) = (
            chamfer(&out, &t_n),
            chamfer(&out, &a_n),
            chamfer(&out, &b_n),
        );
        closer += usize::from(dt < da && dt < db);
        truth.push(dt);
        pose_src.push(da);
        shape_src.push(db);
        recon.push(chamfer(&own, &b_n));
    }
    Ok(TransferTable {
        pairs,
        points,
        to_truth: MeanSe::of(&truth),
        to_pose_source: MeanSe::of(&pose_src),
        to_shape_source: MeanSe::of(&shape_src),
        reconstruction: MeanSe::of(&recon),
        closer_to_truth: closer as f64 / pairs as f64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chamfer_is_zero_on_itself_and_the_offset_for_a_shifted_copy() {
        let a: Vec<[f32; 3]> = (0..50).map(|i| [i as f32, 0.0, 0.0]).collect();
        assert_eq!(chamfer(&a, &a), 0.0);
        // Shifted by 0.25 across the line: every nearest neighbour is 0.25 away.
        let b: Vec<[f32; 3]> = a.iter().map(|p| [p[0], 0.25, 0.0]).collect();
        assert!((chamfer(&a, &b) - 0.25).abs() < 1e-6);
        // Symmetric.
        let c: Vec<[f32; 3]> = a
            .iter()
            .step_by(3)
            .map(|p| [p[0] + 0.5, 0.0, 0.0])
            .collect();
        assert!((chamfer(&a, &c) - chamfer(&c, &a)).abs() < 1e-12);
    }
}

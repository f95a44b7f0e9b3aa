//! The paper's evaluations of a trained model folder, run through the
//! shipped runtime (tract) exactly as tagging would:
//!
//! - retrieval (§5.3): encode held-out bodies, retrieve the top-3 nearest
//!   neighbours by L2 in X, z, z_E and z_I; E_β = MSE of the shape
//!   parameters, E_θ = mean over joints of L_Q between joint quaternions;
//!   both divided by their mean over all pairs (1.0 = random retrieval);
//! - classification (Table 1) is [`super::classify`].

use std::collections::BTreeSet;

use nalgebra::{Rotation3, UnitQuaternion};
use serde::Serialize;

use crate::cloud::PointCloud;
use crate::error::{Error, Result};
use crate::model::{Codes, Encoder};
use crate::train::dataset::{Dataset, Split};
use crate::train::samples::{load_samples, Sample, Scored, TrainingSplit};

/// Encodes every sample `repeats` times (fresh point subsets each time).
///
/// # Errors
/// When a cloud cannot be encoded.
pub fn encode_samples(enc: &Encoder, samples: &[Sample], seed: u64) -> Result<Vec<Codes>> {
    samples
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let c = PointCloud::from_points(s.points.clone());
            Ok(enc
                .encode_cloud(&c, seed.wrapping_mul(1_000_003).wrapping_add(i as u64))?
                .0)
        })
        .collect()
}

/// A latent space of a code.
pub fn space(c: &Codes, name: &str) -> Vec<f32> {
    match name {
        "X" => c.x.clone(),
        "z" => c.z(),
        "z_R" => c.z_r.clone(),
        "z_E" => c.z_e.clone(),
        "z_I" => c.z_i.clone(),
        "z_RE" => [c.z_r.as_slice(), &c.z_e].concat(),
        "z_RI" => [c.z_r.as_slice(), &c.z_i].concat(),
        "z_EI" => [c.z_e.as_slice(), &c.z_i].concat(),
        _ => [c.r.as_slice(), &c.x].concat(), // "S" = (R, X)
    }
}

/// One row of the retrieval table.
#[derive(Debug, Clone, Serialize)]
pub struct RetrievalRow {
    /// Space name.
    pub space: String,
    /// Normalised E_β (1 = random) on standardised phenotype parameters.
    pub e_beta: f64,
    /// E_β of each phenotype parameter alone (gender, age, muscle, weight,
    /// height, proportions), each normalised by its own all-pairs mean.
    pub e_beta_params: [f64; 6],
    /// Normalised E_θ.
    pub e_theta: f64,
    /// Standard error of E_β over repeats (0 with one repeat).
    pub e_beta_se: f64,
    /// Standard error of E_θ.
    pub e_theta_se: f64,
}

/// The retrieval table.
#[derive(Debug, Clone, Serialize)]
pub struct RetrievalTable {
    /// Which held-out bodies: `test` or `validation` ([`Scored`]).
    pub scored: &'static str,
    /// Held-out shapes used.
    pub shapes: usize,
    /// Neighbours per query.
    pub k: usize,
    /// Independent encodings (point subsets) averaged.
    pub repeats: usize,
    /// Rows for X, z, z_E, z_I.
    pub rows: Vec<RetrievalRow>,
    /// The lowest E_β any code could reach here: each body's k nearest by
    /// its true standardised phenotype (same normalisation).
    pub e_beta_floor: f64,
    /// The lowest E_θ: each body's k nearest by its true pose.
    pub e_theta_floor: f64,
}

fn joint_quaternions(s: &Sample, bones: &[String]) -> Result<Vec<UnitQuaternion<f64>>> {
    let pose = s
        .record
        .pose
        .as_ref()
        .ok_or_else(|| Error::invalid("data", format!("shape {} has no pose", s.record.id)))?;
    Ok(pose_quaternions(pose, bones))
}

/// Joint quaternions of `pose` over `bones` (a bone it does not move is at
/// identity): what E_θ compares.
pub(crate) fn pose_quaternions(
    pose: &crate::body::PoseSpec,
    bones: &[String],
) -> Vec<UnitQuaternion<f64>> {
    bones
        .iter()
        .map(|b| {
            let e = pose.bones.get(b).copied().unwrap_or([0.0; 3]);
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
                crate::body::euler_xyz_deg(e),
            ))
        })
        .collect()
}

/// Mean squared difference of two standardised phenotypes.
fn e_beta(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>() / 6.0
}

/// Each phenotype dimension minus its mean over the set, divided by its
/// standard deviation (a constant dimension is left at 0). On raw Anny
/// parameters gender and proportions (variance 0.083) swamped height
/// (0.0055) in E_β (#12); standardised, each counts alike.
fn standardise(betas: &[[f64; 6]]) -> Vec<[f64; 6]> {
    let n = betas.len().max(1) as f64;
    let mut mean = [0.0; 6];
    for b in betas {
        for d in 0..6 {
            mean[d] += b[d] / n;
        }
    }
    let mut sd = [0.0; 6];
    for b in betas {
        for d in 0..6 {
            sd[d] += (b[d] - mean[d]).powi(2) / n;
        }
    }
    betas
        .iter()
        .map(|b| {
            let mut z = [0.0; 6];
            for d in 0..6 {
                let s = sd[d].sqrt();
                z[d] = if s > 1e-12 { (b[d] - mean[d]) / s } else { 0.0 };
            }
            z
        })
        .collect()
}

/// The Table 2 pose error: mean over joints of 1 − |⟨q, q'⟩|.
pub(crate) fn e_theta(a: &[UnitQuaternion<f64>], b: &[UnitQuaternion<f64>]) -> f64 {
    if a.is_empty() {
        return 0.0;
    }
    a.iter()
        .zip(b)
        .map(|(p, q)| 1.0 - p.coords.dot(&q.coords).abs())
        .sum::<f64>()
        / a.len() as f64
}

fn top_k(codes: &[Vec<f32>], q: usize, k: usize) -> Vec<usize> {
    let mut d: Vec<(f32, usize)> = codes
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != q)
        .map(|(i, c)| {
            (
                c.iter()
                    .zip(&codes[q])
                    .map(|(a, b)| (a - b) * (a - b))
                    .sum::<f32>(),
                i,
            )
        })
        .collect();
    d.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    d.into_iter().take(k).map(|(_, i)| i).collect()
}

/// Ground truth of a retrieval set: shape parameters β and joint
/// quaternions per shape, with the all-pairs means that normalise E_β and E_θ.
#[derive(Debug, Clone)]
pub struct RetrievalTruth {
    /// Standardised β per shape.
    betas: Vec<[f64; 6]>,
    quats: Vec<Vec<UnitQuaternion<f64>>>,
    all_beta: f64,
    all_beta_params: [f64; 6],
    all_theta: f64,
}

impl RetrievalTruth {
    /// Reads β (standardised over `samples`) and the pose of every body.
    ///
    /// # Errors
    /// When a sample is not a posed body.
    pub fn of(samples: &[Sample]) -> Result<RetrievalTruth> {
        let betas: Vec<[f64; 6]> = samples
            .iter()
            .map(|s| {
                s.record
                    .phenotype
                    .ok_or_else(|| Error::invalid("data", "retrieval needs bodies (phenotype β)"))
            })
            .collect::<Result<Vec<_>>>()?;
        let bones: Vec<String> = samples
            .iter()
            .filter_map(|s| s.record.pose.as_ref())
            .flat_map(|p| p.bones.keys().cloned())
            .collect::<BTreeSet<_>>()
            .into_iter()
            .collect();
        let quats: Vec<Vec<UnitQuaternion<f64>>> = samples
            .iter()
            .map(|s| joint_quaternions(s, &bones))
            .collect::<Result<_>>()?;
        Ok(RetrievalTruth::from_parts(&betas, quats))
    }

    /// The truth of shapes with raw phenotypes `betas` (standardised here)
    /// and joint quaternions `quats`, in the same order.
    pub fn from_parts(betas: &[[f64; 6]], quats: Vec<Vec<UnitQuaternion<f64>>>) -> RetrievalTruth {
        let betas = standardise(betas);
        let m = betas.len();
        let (mut all_b, mut all_t, mut all_p) = (0.0, 0.0, [0.0; 6]);
        for i in 0..m {
            for j in 0..m {
                if i != j {
                    all_b += e_beta(&betas[i], &betas[j]);
                    all_t += e_theta(&quats[i], &quats[j]);
                    for d in 0..6 {
                        all_p[d] += (betas[i][d] - betas[j][d]).powi(2);
                    }
                }
            }
        }
        let pairs = (m * m.saturating_sub(1)).max(1) as f64;
        RetrievalTruth {
            betas,
            quats,
            all_beta: all_b / pairs,
            all_beta_params: all_p.map(|x| x / pairs),
            all_theta: all_t / pairs,
        }
    }

    /// Shapes in the set.
    pub fn len(&self) -> usize {
        self.betas.len()
    }

    /// Whether the set is empty.
    pub fn is_empty(&self) -> bool {
        self.betas.is_empty()
    }

    /// The floors of E_β and E_θ (normalised as [`RetrievalTruth::score`]):
    /// each shape's `k` others of least true β error, and of least true
    /// pose error, leave-one-out. No code retrieves below them.
    pub fn floors(&self, k: usize) -> (f64, f64) {
        let m = self.len();
        if m <= k || k == 0 {
            return (f64::NAN, f64::NAN);
        }
        let mean_of_k_smallest = |mut d: Vec<f64>| {
            d.sort_by(f64::total_cmp);
            d[..k].iter().sum::<f64>() / k as f64
        };
        let (mut fb, mut ft) = (0.0, 0.0);
        for q in 0..m {
            let others = (0..m).filter(|&r| r != q);
            fb += mean_of_k_smallest(
                others
                    .clone()
                    .map(|r| e_beta(&self.betas[q], &self.betas[r]))
                    .collect(),
            );
            ft += mean_of_k_smallest(
                others
                    .map(|r| e_theta(&self.quats[q], &self.quats[r]))
                    .collect(),
            );
        }
        let mf = m as f64;
        (fb / mf / self.all_beta, ft / mf / self.all_theta)
    }

    /// Normalised (E_β, E_θ) of top-`k` L2 retrieval with one vector per
    /// shape (leave-one-out: a query never retrieves itself).
    pub fn score(&self, vecs: &[Vec<f32>], k: usize) -> (f64, f64) {
        let (b, t, _) = self.score_with_params(vecs, k);
        (b, t)
    }

    /// As [`RetrievalTruth::score`], plus E_β of each phenotype parameter.
    pub fn score_with_params(&self, vecs: &[Vec<f32>], k: usize) -> (f64, f64, [f64; 6]) {
        let m = self.len().min(vecs.len());
        if m <= k || k == 0 {
            return (f64::NAN, f64::NAN, [f64::NAN; 6]);
        }
        let (mut eb, mut et, mut ep) = (0.0, 0.0, [0.0; 6]);
        for q in 0..m {
            let nn = top_k(&vecs[..m], q, k);
            for &r in &nn {
                eb += e_beta(&self.betas[q], &self.betas[r]) / k as f64;
                et += e_theta(&self.quats[q], &self.quats[r]) / k as f64;
                for d in 0..6 {
                    ep[d] += (self.betas[q][d] - self.betas[r][d]).powi(2) / k as f64;
                }
            }
        }
        let mf = m as f64;
        let mut params = [0.0; 6];
        for d in 0..6 {
            params[d] = if self.all_beta_params[d] > 0.0 {
                ep[d] / mf / self.all_beta_params[d]
            } else {
                f64::NAN
            };
        }
        (eb / mf / self.all_beta, et / mf / self.all_theta, params)
    }
}

/// Runs the retrieval protocol on the `scored` held-out bodies of `data`.
///
/// # Errors
/// When the dataset is not bodies, when validation bodies would include
/// bodies the model trained on (by the config in its folder), or when
/// encoding fails.
pub fn retrieval(
    enc: &Encoder,
    data: &Dataset,
    scored: Scored,
    k: usize,
    repeats: usize,
    progress: bool,
) -> Result<RetrievalTable> {
    let (split, skip, n) = scored.selection(data);
    if split == Split::Train {
        let cfg = crate::train::pick::run_config(&enc.dir)?;
        let trained =
            TrainingSplit::of_dataset(data, cfg.ae.max_shapes, cfg.vae.validation_shapes)?.train;
        if trained > skip {
            return Err(Error::invalid(
                "validation",
                format!(
                    "the model trained on the first {trained} training bodies (its config.toml); \
                     the last {n} of {} overlap them",
                    skip + n
                ),
            ));
        }
    }
    let samples = load_samples(
        data,
        split,
        8000.min(data.manifest.params.surface_points),
        skip,
        Some(n),
        None,
        progress,
    )?;
    if samples.len() <= k {
        return Err(Error::invalid(
            "data",
            format!("{} held-out shapes; need more than k = {k}", samples.len()),
        ));
    }
    let truth = RetrievalTruth::of(&samples)?;
    let m = samples.len();
    let spaces = ["X", "z", "z_E", "z_I"];
    let mut per: Vec<Vec<(f64, f64, [f64; 6])>> = vec![Vec::new(); spaces.len()];
    for rep in 0..repeats.max(1) {
        let codes = encode_samples(enc, &samples, 1 + rep as u64)?;
        for (si, sp) in spaces.iter().enumerate() {
            let vecs: Vec<Vec<f32>> = codes.iter().map(|c| space(c, sp)).collect();
            per[si].push(truth.score_with_params(&vecs, k));
        }
    }
    let stats = |v: &[f64]| {
        let n = v.len() as f64;
        let mean = v.iter().sum::<f64>() / n;
        let se = if v.len() > 1 {
            (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt() / n.sqrt()
        } else {
            0.0
        };
        (mean, se)
    };
    let rows = spaces
        .iter()
        .zip(&per)
        .map(|(sp, v)| {
            let (b, bse) = stats(&v.iter().map(|x| x.0).collect::<Vec<_>>());
            let (t, tse) = stats(&v.iter().map(|x| x.1).collect::<Vec<_>>());
            let params =
                std::array::from_fn(|d| stats(&v.iter().map(|x| x.2[d]).collect::<Vec<_>>()).0);
            RetrievalRow {
                space: sp.to_string(),
                e_beta: b,
                e_beta_params: params,
                e_theta: t,
                e_beta_se: bse,
                e_theta_se: tse,
            }
        })
        .collect();
    let (e_beta_floor, e_theta_floor) = truth.floors(k);
    Ok(RetrievalTable {
        scored: scored.name(),
        shapes: m,
        k,
        repeats: repeats.max(1),
        rows,
        e_beta_floor,
        e_theta_floor,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// 300 phenotypes whose dimensions have very different spreads (height
    /// 40× narrower than gender, as in Anny's samplers), no pose.
    fn truth(scale0: f64) -> (RetrievalTruth, Vec<[f64; 6]>) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
        let spread = [0.3 * scale0, 0.2, 0.15, 0.15, 0.0075, 0.3];
        let betas: Vec<[f64; 6]> = (0..300)
            .map(|_| std::array::from_fn(|d| 0.5 + spread[d] * rng.random_range(-1.0..1.0)))
            .collect();
        let quats = vec![Vec::new(); betas.len()];
        (RetrievalTruth::from_parts(&betas, quats), betas)
    }

    #[test]
    fn standardised_dimensions_have_zero_mean_and_unit_variance() {
        let (_, betas) = truth(1.0);
        let z = standardise(&betas);
        for d in 0..6 {
            let m: f64 = z.iter().map(|b| b[d]).sum::<f64>() / z.len() as f64;
            let v: f64 = z.iter().map(|b| (b[d] - m).powi(2)).sum::<f64>() / z.len() as f64;
            assert!(
                m.abs() < 1e-12 && (v - 1.0).abs() < 1e-12,
                "dim {d}: {m} {v}"
            );
        }
        // A constant dimension stays at 0 instead of dividing by zero.
        let flat = standardise(&[[0.5; 6], [0.5; 6]]);
        assert_eq!(flat, vec![[0.0; 6]; 2]);
    }

    #[test]
    fn the_true_phenotype_retrieves_at_the_floor_and_nothing_below_it() {
        let (t, betas) = truth(1.0);
        let (floor, _) = t.floors(3);
        // L2 on the standardised phenotype ranks as E_β does: at the floor.
        let exact: Vec<Vec<f32>> = standardise(&betas)
            .iter()
            .map(|b| b.iter().map(|&v| v as f32).collect())
            .collect();
        let (eb, _) = t.score(&exact, 3);
        assert!((eb - floor).abs() < 1e-6, "{eb} vs floor {floor}");
        assert!(floor > 0.0 && floor < 0.2, "{floor}");
        // Anything else is above it: height alone, and noise.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let noise: Vec<Vec<f32>> = (0..betas.len())
            .map(|_| (0..4).map(|_| rng.random_range(-1.0f32..1.0)).collect())
            .collect();
        let by_height: Vec<Vec<f32>> = betas.iter().map(|b| vec![b[4] as f32]).collect();
        for v in [&noise, &by_height] {
            assert!(t.score(v, 3).0 > floor + 0.1);
        }
    }

    #[test]
    fn retrieval_by_height_alone_shows_in_the_height_error_only() {
        // #12: raw E_β let gender and proportions swamp height. Standardised,
        // a code that is exactly the height finds height (its error ≈ 0) and
        // nothing else (≈ 1), and the overall E_β is about 5/6.
        let (t, betas) = truth(1.0);
        let by_height: Vec<Vec<f32>> = betas.iter().map(|b| vec![b[4] as f32]).collect();
        let (eb, _, p) = t.score_with_params(&by_height, 3);
        assert!(p[4] < 0.01, "height error {}", p[4]);
        for d in [0, 1, 2, 3, 5] {
            assert!((0.75..1.25).contains(&p[d]), "dim {d}: {}", p[d]);
        }
        assert!((0.7..0.95).contains(&eb), "E_β {eb}");
        // Rescaling a parameter does not change E_β.
        let (t2, _) = truth(1000.0);
        let (eb2, _, _) = t2.score_with_params(&by_height, 3);
        assert!((eb - eb2).abs() < 1e-9, "{eb} vs {eb2}");
    }
}

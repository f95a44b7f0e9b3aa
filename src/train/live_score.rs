//! The scores of `scantag eval live` ([`super::live_eval`] collects the
//! frames): identity top-1 / top-3 by the nearest enrolled frame and by the
//! person mean, E_θ of the top-k pose neighbours against its floor, and the
//! ridge read-outs of the phenotype (and, with true spectra, of the log
//! spectrum). The definitions are in [`super::live_eval`]'s module doc.

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::DMatrix;
use serde::Serialize;

use super::live_eval::{posed_bones, LiveFrame};
use crate::body::PHENOTYPE_LABELS;
use crate::gallery::brute_force;
use crate::gallery::people::{person_means, rank_means};
use crate::gallery::whiten::Whitening;
use crate::train::eval::{e_theta, pose_quaternions};
use crate::{Error, Result};

/// Figures of one latent space.
#[derive(Debug, Clone, Serialize)]
pub struct SpaceScore {
    /// `x`, `z`, `z_e`, `z_i`, or `height` (the cloud's vertical extent
    /// alone: a baseline the codes should beat).
    pub space: String,
    /// Identity top-1 rate.
    pub identity_top1: f64,
    /// Identity top-3 rate.
    pub identity_top3: f64,
    /// Identity top-1 rate, people ranked by the mean of their enrolled
    /// frames (the `person` space).
    pub identity_mean_top1: f64,
    /// The same, top-3.
    pub identity_mean_top3: f64,
    /// Identity top-1 by the person mean in the metric of the enrolment's
    /// within-person covariance ([`crate::gallery::whiten`]; rule 20).
    /// Absent where the enrolment cannot estimate it (N − P ≤ width).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub identity_whitened_mean_top1: Option<f64>,
    /// The same, top-3.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub identity_whitened_mean_top3: Option<f64>,
    /// Identity top-1 by the nearest enrolled frame, same metric.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub identity_whitened_top1: Option<f64>,
    /// Normalised E_θ of the top-k neighbours.
    pub e_theta: f64,
}

/// The live evaluation of one query set against one enrolment set.
#[derive(Debug, Clone, Serialize)]
pub struct LiveReport {
    /// Query frames scored.
    pub queries: usize,
    /// Enrolled frames.
    pub enrolled: usize,
    /// Distinct enrolled people.
    pub people: usize,
    /// Neighbours for E_θ.
    pub k: usize,
    /// Chance identity top-1 (1/P) and top-3 (min(3, P)/P).
    pub chance_top1: f64,
    /// See `chance_top1`.
    pub chance_top3: f64,
    /// Per space.
    pub spaces: Vec<SpaceScore>,
    /// The lowest E_θ (top-k, same normalisation) any pose code could reach
    /// against this enrolment: each query's k enrolled frames of least true
    /// pose error. The enrolment holds other poses than the queries, so it
    /// is above 0: the floor a pose bar is to be read against.
    pub e_theta_floor: f64,
    /// Read-out of z_I: normalised MSE per phenotype parameter.
    pub readout: BTreeMap<String, f64>,
    /// Their mean over the parameters that vary among the queries.
    pub readout_mean: f64,
    /// With true spectra: a ridge read-out of the log spectrum from `x`,
    /// `z_e` and `z_i` (same fit as `readout`), normalised MSE averaged
    /// over the eigenvalues — which code still holds the spectrum.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub spectrum_readout: BTreeMap<String, f64>,
}

/// The vector of space `name` (`x`, `z` = z_R ⧺ z_E ⧺ z_I, `z_e`, `z_i`,
/// `height`, `spectrum`).
fn space_of(f: &LiveFrame, name: &str) -> Vec<f32> {
    let c = &f.codes;
    match name {
        "x" => c.x.clone(),
        "z_e" => c.z_e.clone(),
        "z_i" => c.z_i.clone(),
        "height" => vec![f.extent_z_m],
        "spectrum" => f.true_spectrum.clone(),
        _ => c.z(),
    }
}

/// Scores `queries` against `enrolled` (see the module doc).
///
/// # Errors
/// When either set is empty.
pub fn score(enrolled: &[LiveFrame], queries: &[LiveFrame], k: usize) -> Result<LiveReport> {
    if enrolled.is_empty() || queries.is_empty() || k == 0 {
        return Err(Error::invalid(
            "eval live",
            "needs enrolled frames, query frames and k ≥ 1",
        ));
    }
    let people: BTreeSet<&str> = enrolled.iter().map(|f| f.label.as_str()).collect();
    let p = people.len() as f64;
    let bones = posed_bones(enrolled, queries);
    let gq: Vec<_> = enrolled
        .iter()
        .map(|f| pose_quaternions(&f.pose, &bones))
        .collect();
    let qq: Vec<_> = queries
        .iter()
        .map(|f| pose_quaternions(&f.pose, &bones))
        .collect();
    let mut all_pairs = 0.0;
    for a in &qq {
        for b in &gq {
            all_pairs += e_theta(a, b);
        }
    }
    all_pairs /= (qq.len() * gq.len()) as f64;
    let k = k.min(enrolled.len());
    let mut floor = 0.0;
    for a in &qq {
        let mut d: Vec<f64> = gq.iter().map(|b| e_theta(a, b)).collect();
        d.sort_by(f64::total_cmp);
        floor += d[..k].iter().sum::<f64>() / k as f64;
    }
    let e_theta_floor = if all_pairs > 0.0 {
        floor / qq.len() as f64 / all_pairs
    } else {
        f64::NAN
    };
    let mut spaces = Vec::new();
    // The true spectrum is a space only when every frame has one.
    let with_spectrum = enrolled
        .iter()
        .chain(queries)
        .all(|f| !f.true_spectrum.is_empty());
    let names = ["x", "z", "z_e", "z_i", "height", "spectrum"];
    for name in names
        .into_iter()
        .filter(|&n| n != "spectrum" || with_spectrum)
    {
        let g: Vec<Vec<f32>> = enrolled.iter().map(|f| space_of(f, name)).collect();
        let (mut top1, mut top3, mut et) = (0usize, 0usize, 0.0);
        let (mut mean1, mut mean3) = (0usize, 0usize);
        // The people's means, once per space (the enrolment is not empty).
        let means = person_means(
            enrolled
                .iter()
                .zip(&g)
                .map(|(f, v)| (f.label.as_str(), v.as_slice())),
            g.first().map_or(0, Vec::len),
        );
        // Each query's vector, once per space (three rules read it).
        let qv: Vec<Vec<f32>> = queries.iter().map(|q| space_of(q, name)).collect();
        for (qi, (q, v)) in queries.iter().zip(&qv).enumerate() {
            let by_mean = rank_means(&means, v, 3);
            mean1 += usize::from(by_mean.first().is_some_and(|p| p.label == q.label));
            mean3 += usize::from(by_mean.iter().any(|p| p.label == q.label));
            // Every enrolled frame, nearest first (ties by index).
            let order: Vec<usize> = brute_force(&g, v, g.len())
                .into_iter()
                .map(|h| h.row)
                .collect();
            let mut named: Vec<&str> = Vec::new();
            for &i in &order {
                let l = enrolled[i].label.as_str();
                if !named.contains(&l) {
                    named.push(l);
                    if named.len() == 3 {
                        break;
                    }
                }
            }
            top1 += usize::from(named.first() == Some(&q.label.as_str()));
            top3 += usize::from(named.contains(&q.label.as_str()));
            et += order[..k]
                .iter()
                .map(|&i| e_theta(&qq[qi], &gq[i]))
                .sum::<f64>()
                / k as f64;
        }
        let n = queries.len() as f64;
        let whitened = whitened_identity(enrolled, queries, &g, &qv);
        spaces.push(SpaceScore {
            space: name.to_string(),
            identity_top1: top1 as f64 / n,
            identity_top3: top3 as f64 / n,
            identity_mean_top1: mean1 as f64 / n,
            identity_mean_top3: mean3 as f64 / n,
            identity_whitened_mean_top1: whitened.map(|w| w[0]),
            identity_whitened_mean_top3: whitened.map(|w| w[1]),
            identity_whitened_top1: whitened.map(|w| w[2]),
            e_theta: if all_pairs > 0.0 {
                et / n / all_pairs
            } else {
                f64::NAN
            },
        });
    }
    let readout = phenotype_readout(enrolled, queries);
    // Over the parameters that vary among the queries (NaN otherwise).
    let readout_mean = finite_mean(&readout);
    // Where does the spectrum get lost: how well each code predicts it.
    let spectrum_readout = if with_spectrum {
        ["x", "z_e", "z_i"]
            .into_iter()
            .map(|name| {
                let nmse = ridge_readout(
                    enrolled,
                    queries,
                    |f| space_of(f, name),
                    |f| f.true_spectrum.iter().map(|&v| v as f64).collect(),
                );
                (name.to_string(), finite_mean(&nmse))
            })
            .collect()
    } else {
        BTreeMap::new()
    };
    Ok(LiveReport {
        queries: queries.len(),
        enrolled: enrolled.len(),
        people: people.len(),
        k,
        chance_top1: 1.0 / p,
        chance_top3: 3.0f64.min(p) / p,
        spaces,
        e_theta_floor,
        readout: PHENOTYPE_LABELS
            .iter()
            .zip(readout)
            .map(|(l, v)| (l.to_string(), v))
            .collect(),
        readout_mean,
        spectrum_readout,
    })
}

/// Identity top-1 and top-3 by the whitened person mean and top-1 by the
/// whitened nearest frame ([`Whitening`], fitted on the enrolment's rows
/// `g` and labels; `qv` the queries' vectors in the same space); `None`
/// where it cannot be fitted.
fn whitened_identity(
    enrolled: &[LiveFrame],
    queries: &[LiveFrame],
    g: &[Vec<f32>],
    qv: &[Vec<f32>],
) -> Option<[f64; 3]> {
    let dim = g.first().map_or(0, Vec::len);
    let w = Whitening::fit(
        enrolled
            .iter()
            .zip(g)
            .map(|(f, v)| (f.label.as_str(), v.as_slice())),
        dim,
    )?;
    let mapped: Vec<Vec<f32>> = g.iter().map(|v| w.apply(v)).collect();
    let means = person_means(
        enrolled
            .iter()
            .zip(&mapped)
            .map(|(f, v)| (f.label.as_str(), v.as_slice())),
        dim,
    );
    let (mut mean1, mut mean3, mut near1) = (0usize, 0usize, 0usize);
    for (q, v) in queries.iter().zip(qv) {
        let mq = w.apply(v);
        let by_mean = rank_means(&means, &mq, 3);
        mean1 += usize::from(by_mean.first().is_some_and(|p| p.label == q.label));
        mean3 += usize::from(by_mean.iter().any(|p| p.label == q.label));
        let nearest = brute_force(&mapped, &mq, 1);
        near1 += usize::from(
            nearest
                .first()
                .is_some_and(|h| enrolled[h.row].label == q.label),
        );
    }
    let n = queries.len() as f64;
    Some([mean1 as f64 / n, mean3 as f64 / n, near1 as f64 / n])
}

/// Ridge strength, relative to the mean diagonal of the (standardised)
/// Gram matrix: enough to keep a fit on a few people stable.
const RIDGE: f64 = 1e-2;

/// The z_I → phenotype ridge read-out (see the module doc): normalised MSE
/// per parameter on the queries.
fn phenotype_readout(enrolled: &[LiveFrame], queries: &[LiveFrame]) -> [f64; 6] {
    let nmse = ridge_readout(
        enrolled,
        queries,
        |f| f.codes.z_i.clone(),
        |f| f.phenotype.to_vec(),
    );
    let mut out = [f64::NAN; 6];
    for (o, v) in out.iter_mut().zip(nmse) {
        *o = v;
    }
    out
}

/// A ridge regression from `input` to each component of `target`, fitted
/// on `enrolled` (inputs standardised by its statistics, an unshrunk
/// bias), scored on `queries`: MSE / variance per component (1.0 = no
/// better than the queries' mean; NaN where a component does not vary or
/// the fit is singular).
fn ridge_readout(
    enrolled: &[LiveFrame],
    queries: &[LiveFrame],
    input: impl Fn(&LiveFrame) -> Vec<f32>,
    target: impl Fn(&LiveFrame) -> Vec<f64>,
) -> Vec<f64> {
    let xs: Vec<Vec<f32>> = enrolled.iter().map(&input).collect();
    let xq: Vec<Vec<f32>> = queries.iter().map(&input).collect();
    let yg: Vec<Vec<f64>> = enrolled.iter().map(&target).collect();
    let yq: Vec<Vec<f64>> = queries.iter().map(&target).collect();
    let d = xs.first().map_or(0, Vec::len);
    let t = yg.first().map_or(0, Vec::len);
    let n = enrolled.len();
    let mut mean = vec![0.0; d];
    let mut sd = vec![0.0; d];
    for x in &xs {
        for (j, v) in x.iter().take(d).enumerate() {
            mean[j] += *v as f64 / n as f64;
        }
    }
    for x in &xs {
        for (j, v) in x.iter().take(d).enumerate() {
            sd[j] += (*v as f64 - mean[j]).powi(2) / n as f64;
        }
    }
    let sd: Vec<f64> = sd.iter().map(|s| s.sqrt().max(1e-9)).collect();
    let design = |rows: &[Vec<f32>]| {
        DMatrix::from_fn(rows.len(), d + 1, |i, j| {
            if j == d {
                1.0
            } else {
                (rows[i].get(j).copied().unwrap_or(0.0) as f64 - mean[j]) / sd[j]
            }
        })
    };
    let xg = design(&xs);
    let xq = design(&xq);
    let mut gram = xg.transpose() * &xg;
    let lambda = RIDGE * n as f64;
    for j in 0..d {
        gram[(j, j)] += lambda; // the bias is not shrunk
    }
    let Some(chol) = gram.cholesky() else {
        return vec![f64::NAN; t];
    };
    (0..t)
        .map(|c| {
            let y = DMatrix::from_fn(n, 1, |i, _| yg[i].get(c).copied().unwrap_or(0.0));
            let w = chol.solve(&(xg.transpose() * y));
            let pred = &xq * w;
            let m = queries.len() as f64;
            let truth: Vec<f64> = yq
                .iter()
                .map(|y| y.get(c).copied().unwrap_or(0.0))
                .collect();
            let tmean = truth.iter().sum::<f64>() / m;
            let var = truth.iter().map(|t| (t - tmean).powi(2)).sum::<f64>() / m;
            let mse = truth
                .iter()
                .enumerate()
                .map(|(i, t)| (pred[(i, 0)] - t).powi(2))
                .sum::<f64>()
                / m;
            if var > 0.0 {
                mse / var
            } else {
                f64::NAN
            }
        })
        .collect()
}

/// The mean of the finite values (NaN when there are none).
fn finite_mean(v: &[f64]) -> f64 {
    let finite: Vec<f64> = v.iter().copied().filter(|v| v.is_finite()).collect();
    finite.iter().sum::<f64>() / finite.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::{Phenotype, PoseSpec};
    use crate::model::Codes;

    fn frame(label: &str, phen: Phenotype, bend: f64, z_i: Vec<f32>, z_e: Vec<f32>) -> LiveFrame {
        let mut pose = PoseSpec::default();
        pose.bones.insert("upperarm01.L".into(), [bend, 0.0, 0.0]);
        LiveFrame {
            sensor: "s".into(),
            seq: 0,
            extent_z_m: 1.0,
            true_spectrum: Vec::new(),
            codes: Codes {
                r: [1.0, 0.0, 0.0, 0.0],
                x: z_i.clone(),
                z_r: vec![0.0],
                z_e,
                z_i,
                logvar_r: vec![],
                logvar_e: vec![],
                logvar_i: vec![],
            },
            label: label.into(),
            phenotype: phen,
            pose,
        }
    }

    /// Four people; z_I is their height, z_E their arm angle. Queries are
    /// the same people in other poses. z_I names everyone; z_E names
    /// nobody reliably but finds the pose exactly (E_θ of the exact pose
    /// is 0, so the normalised E_θ is 0); the read-out of height is exact
    /// (a linear function of z_I) up to the ridge.
    #[test]
    fn separated_codes_score_as_an_analytic_case_predicts() {
        let heights = [0.2, 0.4, 0.6, 0.8];
        let bends = [0.0, 30.0, 60.0];
        let mut enrolled = Vec::new();
        let mut queries = Vec::new();
        for (p, h) in heights.iter().enumerate() {
            let phen = [0.5, 0.5, 0.5, 0.5, *h, p as f64 / 3.0];
            let l = format!("p{p}");
            for (j, b) in bends.iter().enumerate() {
                enrolled.push(frame(&l, phen, *b, vec![*h as f32], vec![*b as f32]));
                // Queries hold the poses of another person's enrolment.
                let qb = bends[(j + p) % 3];
                queries.push(frame(&l, phen, qb, vec![*h as f32 + 0.01], vec![qb as f32]));
            }
        }
        let r = score(&enrolled, &queries, 1).unwrap();
        assert_eq!(r.people, 4);
        assert!((r.chance_top1 - 0.25).abs() < 1e-12 && (r.chance_top3 - 0.75).abs() < 1e-12);
        let by = |s: &str| r.spaces.iter().find(|x| x.space == s).unwrap().clone();
        assert_eq!(by("z_i").identity_top1, 1.0);
        assert!(by("z_e").e_theta.abs() < 1e-12, "{}", by("z_e").e_theta);
        // Every query pose is enrolled: the floor is 0, and z_E reaches it.
        assert!(r.e_theta_floor.abs() < 1e-12, "{}", r.e_theta_floor);
        // Each z_E value is held by all four people: ties go to the lowest
        // index, person 0, so z_E names a quarter of the queries.
        assert!((by("z_e").identity_top1 - 0.25).abs() < 1e-12);
        assert!(by("z_i").e_theta > 0.5, "{}", by("z_i").e_theta);
        // Height = 0.2 + 0.2·p exactly linear in z_I; proportions = p/3 too.
        assert!(r.readout["height"] < 0.02, "{:?}", r.readout);
        assert!(r.readout["proportions"] < 0.02, "{:?}", r.readout);
        // Constant parameters have no variance: NaN, not a fake figure,
        // and left out of the mean (height and proportions, both ≈ 0).
        assert!(r.readout["gender"].is_nan());
        assert!(r.readout_mean < 0.02, "{}", r.readout_mean);
    }

    /// Queries in poses the enrolment does not hold: the floor is above 0,
    /// and no space, not even the pose code itself, goes below it.
    #[test]
    fn no_space_beats_the_pose_floor() {
        let mut enrolled = Vec::new();
        let mut queries = Vec::new();
        for p in 0..3 {
            let phen = [0.5, 0.5, 0.5, 0.5, 0.2 * p as f64, 0.5];
            let l = format!("p{p}");
            for b in [0.0, 40.0, 80.0] {
                enrolled.push(frame(&l, phen, b, vec![p as f32], vec![b as f32]));
                let qb = b + 15.0;
                queries.push(frame(&l, phen, qb, vec![p as f32], vec![qb as f32]));
            }
        }
        let r = score(&enrolled, &queries, 2).unwrap();
        assert!(r.e_theta_floor > 0.01, "{}", r.e_theta_floor);
        for s in &r.spaces {
            assert!(
                s.e_theta >= r.e_theta_floor - 1e-12,
                "{}: {} < {}",
                s.space,
                s.e_theta,
                r.e_theta_floor
            );
        }
    }

    /// A code that carries nothing (constant) reads out at the queries'
    /// variance or worse, and identity falls to ties (the first person).
    #[test]
    fn a_constant_code_is_no_better_than_chance() {
        let mut enrolled = Vec::new();
        let mut queries = Vec::new();
        for p in 0..5 {
            let phen = [0.5, 0.5, 0.5, 0.5, 0.1 * p as f64, 0.5];
            let l = format!("p{p}");
            enrolled.push(frame(&l, phen, 10.0, vec![0.0], vec![0.0]));
            queries.push(frame(&l, phen, 20.0, vec![0.0], vec![0.0]));
        }
        let r = score(&enrolled, &queries, 1).unwrap();
        let zi = r.spaces.iter().find(|x| x.space == "z_i").unwrap();
        assert!((zi.identity_top1 - 0.2).abs() < 1e-12);
        assert!(r.readout["height"] >= 1.0 - 1e-9, "{:?}", r.readout);
    }

    /// With true spectra on every frame, the spectrum becomes a space and
    /// is read out of each code: a spectrum that is a linear function of
    /// z_I reads out of z_I (almost exactly, the ridge shrinks a little)
    /// and not out of z_E (the pose, which varies within each person).
    /// Without spectra neither appears.
    #[test]
    fn true_spectra_add_a_ceiling_space_and_a_read_out() {
        let mut enrolled = Vec::new();
        let mut queries = Vec::new();
        for p in 0..5 {
            let h = 0.1 * p as f64;
            let phen = [0.5, 0.5, 0.5, 0.5, h, 0.5];
            let l = format!("p{p}");
            for b in [0.0f32, 40.0, 80.0] {
                let mut e = frame(&l, phen, b as f64, vec![h as f32], vec![b]);
                let mut q = frame(&l, phen, b as f64 + 5.0, vec![h as f32], vec![b + 5.0]);
                for f in [&mut e, &mut q] {
                    f.true_spectrum = vec![2.0 * h as f32 + 1.0, -(h as f32)];
                }
                enrolled.push(e);
                queries.push(q);
            }
        }
        let r = score(&enrolled, &queries, 1).unwrap();
        let sp = r.spaces.iter().find(|x| x.space == "spectrum").unwrap();
        assert_eq!(sp.identity_top1, 1.0);
        assert!(r.spectrum_readout["z_i"] < 0.02, "{:?}", r.spectrum_readout);
        assert!(r.spectrum_readout["z_e"] > 0.9, "{:?}", r.spectrum_readout);
        for f in enrolled.iter_mut() {
            f.true_spectrum.clear();
        }
        let r = score(&enrolled, &queries, 1).unwrap();
        assert!(r.spaces.iter().all(|x| x.space != "spectrum"));
        assert!(r.spectrum_readout.is_empty());
    }

    /// A pose leak along (1, 1) in z_I, identity along x at 0.2 a person:
    /// enrolled rows m_p + t·(1, 1), t ∈ {−1, 0, 1}; queries m_p +
    /// 0.5·(1, 1). Euclidean, person p + k's mean is at (0.5 − 0.2k)² +
    /// 0.25 (0.34, 0.26, …) against the own 0.5, so only the last person
    /// is named (1/5). The whitened rule (W = [[1, 1], [1, 1]], W_s =
    /// [[1, 0.9], [0.9, 1]]: 1.9 along the leak, 0.1 across) puts the own
    /// mean at 0.5/1.9 = 0.263, p + 1's at 0.64/3.8 + 0.2 = 0.368 and
    /// p − 1's at 1.44/3.8 + 0.2 = 0.579: 5/5. (At 0.1 a person p + 1's
    /// would tie the own at 0.263.)
    #[test]
    fn whitening_discounts_a_within_person_direction() {
        let mut enrolled = Vec::new();
        let mut queries = Vec::new();
        for p in 0..5 {
            let phen = [0.5, 0.5, 0.5, 0.5, 0.2 * p as f64, 0.5];
            let l = format!("p{p}");
            let m = 0.2 * p as f32;
            for t in [-1.0f32, 0.0, 1.0] {
                enrolled.push(frame(&l, phen, 0.0, vec![m + t, t], vec![0.0]));
            }
            queries.push(frame(&l, phen, 0.0, vec![m + 0.5, 0.5], vec![0.0]));
        }
        let r = score(&enrolled, &queries, 1).unwrap();
        let zi = r.spaces.iter().find(|x| x.space == "z_i").unwrap();
        assert!((zi.identity_mean_top1 - 0.2).abs() < 1e-12, "{zi:?}");
        assert_eq!(zi.identity_whitened_mean_top1, Some(1.0), "{zi:?}");
        // z_E (0) and the height (1 m) are constant: no spread, refused.
        let ze = r.spaces.iter().find(|x| x.space == "z_e").unwrap();
        assert_eq!(ze.identity_whitened_mean_top1, None);
        let height = r.spaces.iter().find(|x| x.space == "height").unwrap();
        assert_eq!(height.identity_whitened_mean_top1, None);
    }

    #[test]
    fn empty_sets_are_an_error() {
        assert!(score(&[], &[], 3).is_err());
    }
}

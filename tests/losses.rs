//! Every training loss term against an independent computation: brute-force
//! loops in f64 for Chamfer/Hausdorff, the HFVAE terms, the covariance
//! penalty and the spectral loss; analytic Jacobians for the finite-difference
//! Jacobian penalty; nalgebra for the quaternion → matrix map.
#![cfg(feature = "train")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use scantag::train::losses::*;
use scantag::train::nets::quaternion_matrix;

fn dev() -> Device {
    Device::flex()
}

fn t2(v: &[f64], r: usize, c: usize) -> Tensor<2> {
    let f: Vec<f32> = v.iter().map(|&x| x as f32).collect();
    Tensor::from_data(TensorData::new(f, [r, c]), &dev())
}

fn t3(v: &[f64], a: usize, b: usize, c: usize) -> Tensor<3> {
    let f: Vec<f32> = v.iter().map(|&x| x as f32).collect();
    Tensor::from_data(TensorData::new(f, [a, b, c]), &dev())
}

fn vals<const D: usize>(t: Tensor<D>) -> Vec<f64> {
    t.into_data()
        .try_to_vec::<f32>()
        .unwrap()
        .into_iter()
        .map(|x| x as f64)
        .collect()
}

fn rand_vec(rng: &mut ChaCha8Rng, n: usize, s: f64) -> Vec<f64> {
    (0..n).map(|_| rng.random_range(-s..s)).collect()
}

fn close(a: f64, b: f64, rel: f64, what: &str) {
    let tol = rel * (1.0 + a.abs().max(b.abs()));
    assert!((a - b).abs() <= tol, "{what}: {a} vs {b} (tol {tol})");
}

fn ma(l1: f64, l2: f64, a: f64) -> f64 {
    a * l1.max(l2) + (1.0 - a) * (l1 + l2) / 2.0
}

#[test]
fn chamfer_and_hausdorff_match_brute_force() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let (b, n, m) = (3, 17, 11);
    let p = rand_vec(&mut rng, b * n * 3, 1.0);
    let q = rand_vec(&mut rng, b * m * 3, 1.0);
    let (lc, lh) = chamfer_hausdorff(t3(&p, b, n, 3), t3(&q, b, m, 3), 0.75, 0.5);
    let (lc, lh) = (vals(lc), vals(lh));
    for s in 0..b {
        let pt = |k: usize| &p[(s * n + k) * 3..(s * n + k) * 3 + 3];
        let qt = |k: usize| &q[(s * m + k) * 3..(s * m + k) * 3 + 3];
        let d2 = |a: &[f64], c: &[f64]| (0..3).map(|i| (a[i] - c[i]).powi(2)).sum::<f64>();
        let to_q: Vec<f64> = (0..n)
            .map(|i| {
                (0..m)
                    .map(|j| d2(pt(i), qt(j)))
                    .fold(f64::INFINITY, f64::min)
            })
            .collect();
        let to_p: Vec<f64> = (0..m)
            .map(|j| {
                (0..n)
                    .map(|i| d2(pt(i), qt(j)))
                    .fold(f64::INFINITY, f64::min)
            })
            .collect();
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
        close(lc[s], ma(mean(&to_q), mean(&to_p), 0.75), 1e-5, "chamfer");
        close(lh[s], ma(max(&to_q), max(&to_p), 0.5), 1e-5, "hausdorff");
    }
    // A cloud against itself costs nothing.
    let (z, _) = chamfer_hausdorff(t3(&p, b, n, 3), t3(&p, b, n, 3), 0.75, 0.5);
    assert!(vals(z).iter().all(|v| v.abs() < 1e-5));
}

fn log_n(x: f64, mu: f64, lv: f64) -> f64 {
    -0.5 * ((x - mu).powi(2) * (-lv).exp() + lv + (2.0 * std::f64::consts::PI).ln())
}

fn lse(v: &[f64]) -> f64 {
    let m = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    m + v.iter().map(|x| (x - m).exp()).sum::<f64>().ln()
}

#[test]
fn hfvae_terms_match_a_direct_computation_and_sum_to_the_kl() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let (b, groups) = (6usize, [2usize, 3, 1]);
    let d: usize = groups.iter().sum();
    let mu = rand_vec(&mut rng, b * d, 1.0);
    let lv = rand_vec(&mut rng, b * d, 0.7);
    let z: Vec<f64> = (0..b * d)
        .map(|k| mu[k] + (0.5 * lv[k]).exp() * rng.random_range(-1.5..1.5))
        .collect();
    let n_data = 1000usize;
    let h = hfvae_terms(t2(&z, b, d), t2(&mu, b, d), t2(&lv, b, d), &groups, n_data);
    // Direct: log q(z_n,d | x_m) table, then the stratified marginals (the
    // own posterior weighted 1/N, the B−1 others (N−1)/(N(B−1)) each).
    let lq = |n: usize, m: usize, k: usize| log_n(z[n * d + k], mu[m * d + k], lv[m * d + k]);
    let nf = n_data as f64;
    let w = |n: usize, m: usize| {
        if n == m {
            (1.0 / nf).ln()
        } else {
            ((nf - 1.0) / (nf * (b as f64 - 1.0))).ln()
        }
    };
    let (mut tc_intra, mut kl, mut mi, mut tc) = (0.0, 0.0, 0.0, 0.0);
    let mut plain_kl = 0.0;
    for n in 0..b {
        let own: f64 = (0..d).map(|k| lq(n, n, k)).sum();
        let prior: f64 = (0..d).map(|k| log_n(z[n * d + k], 0.0, 0.0)).sum();
        let joint = lse(&(0..b)
            .map(|m| (0..d).map(|k| lq(n, m, k)).sum::<f64>() + w(n, m))
            .collect::<Vec<f64>>());
        let dim: Vec<f64> = (0..d)
            .map(|k| lse(&(0..b).map(|m| lq(n, m, k) + w(n, m)).collect::<Vec<f64>>()))
            .collect();
        let mut start = 0;
        let mut sum_groups = 0.0;
        for &g in &groups {
            let lg = lse(&(0..b)
                .map(|m| (start..start + g).map(|k| lq(n, m, k)).sum::<f64>() + w(n, m))
                .collect::<Vec<f64>>());
            sum_groups += lg;
            tc_intra += lg - dim[start..start + g].iter().sum::<f64>();
            start += g;
        }
        kl += dim.iter().sum::<f64>() - prior;
        mi += own - joint;
        tc += joint - sum_groups;
        plain_kl += own - prior;
    }
    let bf = b as f64;
    close(
        vals(h.tc_intra.clone())[0],
        tc_intra / bf,
        1e-4,
        "intra-group TC",
    );
    close(
        vals(h.kl_dim.clone())[0],
        kl / bf,
        1e-4,
        "dimension-wise KL",
    );
    close(
        vals(h.mutual_info.clone())[0],
        mi / bf,
        1e-4,
        "mutual information",
    );
    close(vals(h.tc_inter.clone())[0], tc / bf, 1e-4, "inter-group TC");
    // All β = 1: the decomposition is the plain (single-sample) minibatch KL.
    close(
        vals(h.weighted([1.0; 4]))[0],
        plain_kl / bf,
        1e-4,
        "sum = KL",
    );
    // β₄ weights only the inter-group TC.
    let w = vals(h.weighted([1.0, 1.0, 1.0, 3.0]))[0];
    close(w, plain_kl / bf + 2.0 * tc / bf, 1e-4, "β₄");
}

/// Random posteriors `q(z | x_n) = N(μ_n, σ_n²)` and one draw from each.
fn posteriors(rng: &mut ChaCha8Rng, b: usize, d: usize, spread: f64) -> [Vec<f64>; 3] {
    let mu = rand_vec(rng, b * d, spread);
    let lv: Vec<f64> = rand_vec(rng, b * d, 0.5).iter().map(|v| v - 1.5).collect();
    let z = (0..b * d)
        .map(|k| mu[k] + (0.5 * lv[k]).exp() * rng.random_range(-1.0..1.0))
        .collect();
    [z, mu, lv]
}

#[test]
fn stratified_estimator_is_the_exact_marginal_when_the_batch_is_the_dataset() {
    // #12: with B = N the estimator must be log q(z) = lse_m log q(z|x_m) − log N.
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let (n, groups) = (7usize, [2usize, 3]);
    let d: usize = groups.iter().sum();
    let [z, mu, lv] = posteriors(&mut rng, n, d, 1.0);
    let h = hfvae_terms(t2(&z, n, d), t2(&mu, n, d), t2(&lv, n, d), &groups, n);
    let lq = |i: usize, m: usize, ks: std::ops::Range<usize>| -> f64 {
        ks.map(|k| log_n(z[i * d + k], mu[m * d + k], lv[m * d + k]))
            .sum()
    };
    let exact = |i: usize, ks: std::ops::Range<usize>| -> f64 {
        lse(&(0..n).map(|m| lq(i, m, ks.clone())).collect::<Vec<_>>()) - (n as f64).ln()
    };
    let (mut mi, mut tc, mut kl) = (0.0, 0.0, 0.0);
    for i in 0..n {
        let joint = exact(i, 0..d);
        mi += lq(i, i, 0..d) - joint;
        tc += joint - exact(i, 0..2) - exact(i, 2..5);
        kl += (0..d)
            .map(|k| exact(i, k..k + 1) - log_n(z[i * d + k], 0.0, 0.0))
            .sum::<f64>();
    }
    let nf = n as f64;
    close(vals(h.mutual_info)[0], mi / nf, 1e-4, "I(x; z), exact");
    close(
        vals(h.tc_inter)[0],
        tc / nf,
        1e-4,
        "TC between groups, exact",
    );
    close(vals(h.kl_dim)[0], kl / nf, 1e-4, "dimension-wise KL, exact");
}

#[test]
fn logged_hfvae_terms_respect_their_bounds() {
    // #12: the minibatch-weighted estimator logged I = 14.65 > log N = 9.68
    // and a dimension-wise KL of −188. For the stratified one, I ≤ log N holds
    // for every batch (the own term alone bounds the joint), and TC and the
    // KLs are ≥ 0 up to estimator noise (means over batches of a dataset
    // whose aggregate posterior is far from the prior).
    let mut rng = ChaCha8Rng::seed_from_u64(121);
    let (n_data, b, groups) = (16_000usize, 64usize, [4usize, 12, 5]);
    let d: usize = groups.iter().sum();
    let log_n_data = (n_data as f64).ln();
    let (mut kl, mut tc, mut intra) = (0.0, 0.0, 0.0);
    let batches = 20;
    for _ in 0..batches {
        let [z, mu, lv] = posteriors(&mut rng, b, d, 2.0);
        let h = hfvae_terms(t2(&z, b, d), t2(&mu, b, d), t2(&lv, b, d), &groups, n_data);
        let mi = vals(h.mutual_info)[0];
        assert!(
            mi <= log_n_data + 1e-4,
            "I(x; z) = {mi} > log N = {log_n_data}"
        );
        kl += vals(h.kl_dim)[0] / batches as f64;
        tc += vals(h.tc_inter)[0] / batches as f64;
        intra += vals(h.tc_intra)[0] / batches as f64;
    }
    assert!(kl > 0.0, "dimension-wise KL {kl}");
    assert!(tc > -0.5 && intra > -0.5, "TC between {tc}, within {intra}");
}

#[test]
fn covariance_penalty_matches_loops() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (b, groups) = (9usize, [2usize, 3, 2]);
    let d: usize = groups.iter().sum();
    let mu = rand_vec(&mut rng, b * d, 2.0);
    let got = vals(covariance_penalty(t2(&mu, b, d), &groups))[0];
    let mean: Vec<f64> = (0..d)
        .map(|k| (0..b).map(|n| mu[n * d + k]).sum::<f64>() / b as f64)
        .collect();
    let group_of = |k: usize| {
        let mut s = 0;
        groups.iter().position(|&g| {
            s += g;
            k < s
        })
    };
    let mut want = 0.0;
    for i in 0..d {
        for j in 0..d {
            if group_of(i) != group_of(j) {
                let c: f64 = (0..b)
                    .map(|n| (mu[n * d + i] - mean[i]) * (mu[n * d + j] - mean[j]))
                    .sum::<f64>()
                    / (b - 1) as f64;
                want += c.abs();
            }
        }
    }
    close(got, want, 1e-5, "covariance penalty");
}

#[test]
fn jacobian_penalty_matches_analytic_jacobians() {
    // f(x)_i = sin(Σ_j A_ji x_j): J_ij = cos(Σ_j A_ji x_j) A_ji.
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let (b, groups) = (4usize, [3usize, 2]);
    let d = 5;
    let a = rand_vec(&mut rng, d * d, 1.0); // A[j][i] at j*d+i (x · A)
    let x = rand_vec(&mut rng, b * d, 1.0);
    let at = t2(&a, d, d);
    let f = |v: Tensor<2>| v.matmul(at.clone()).sin();
    let (pen, means) = jacobian_penalty(f, t2(&x, b, d), &groups, 1e-2, None);
    let mut want = [0.0; 4];
    for n in 0..b {
        let pre: Vec<f64> = (0..d)
            .map(|i| (0..d).map(|j| x[n * d + j] * a[j * d + i]).sum())
            .collect();
        let g = |k: usize| if k < 3 { 0 } else { 1 };
        for i in 0..d {
            for j in 0..d {
                let jij = pre[i].cos() * a[j * d + i];
                want[g(i) * 2 + g(j)] += jij * jij / b as f64;
            }
        }
    }
    let got: Vec<f64> = means.into_iter().map(|t| vals(t)[0]).collect();
    for k in 0..4 {
        close(got[k], want[k], 2e-3, &format!("block {k}"));
    }
    close(
        vals(pen)[0],
        want[1].max(want[2]),
        2e-3,
        "max off-diagonal block",
    );
}

/// The Hutchinson estimate (#12 item 9) against the exact block norms: with
/// one row repeated B times, the batch mean averages B independent probes,
/// so it must sit within a few standard errors of the exact value; and a
/// single row's estimate must actually vary (the probes are random).
#[test]
fn probed_jacobian_norms_are_unbiased_estimates_of_the_exact_ones() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let (groups, d) = ([3usize, 4], 7usize);
    let a = rand_vec(&mut rng, d * d, 1.0);
    let x0 = rand_vec(&mut rng, d, 1.0);
    let at = t2(&a, d, d);
    let f = |v: Tensor<2>| v.matmul(at.clone()).sin();
    let exact: Vec<f64> = jacobian_block_norms(f, t2(&x0, 1, d), &groups, 1e-2)
        .into_iter()
        .map(|t| vals(t)[0])
        .collect();
    dev().seed(11);
    let b = 4000;
    let x: Vec<f64> = (0..b).flat_map(|_| x0.iter().copied()).collect();
    let est = jacobian_block_norms_probed(f, t2(&x, b, d), &groups, 1e-2, 1);
    for (k, t) in est.into_iter().enumerate() {
        let v = vals(t);
        let mean = v.iter().sum::<f64>() / b as f64;
        let sd = (v.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / (b - 1) as f64).sqrt();
        let sem = sd / (b as f64).sqrt();
        assert!(sd > 1e-3 * exact[k], "block {k}: the probes did not vary");
        assert!(
            (mean - exact[k]).abs() < 4.0 * sem + 1e-3 * exact[k],
            "block {k}: estimate {mean} ± {sem} against exact {}",
            exact[k]
        );
    }
    // The penalty takes the same path with `probes`.
    let (pen, means) = jacobian_penalty(f, t2(&x, b, d), &groups, 1e-2, Some(2));
    let m: Vec<f64> = means.into_iter().map(|t| vals(t)[0]).collect();
    close(vals(pen)[0], m[1].max(m[2]), 1e-6, "max off-diagonal block");
    for k in 0..4 {
        close(m[k], exact[k], 0.1, &format!("probed block {k}"));
    }
}

#[test]
fn quaternion_terms() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let b = 5;
    let mut q = rand_vec(&mut rng, b * 4, 1.0);
    for r in q.chunks_mut(4) {
        let n = r.iter().map(|v| v * v).sum::<f64>().sqrt();
        r.iter_mut().for_each(|v| *v /= n);
    }
    let m = vals(quaternion_matrix(t2(&q, b, 4)));
    for (k, r) in q.chunks(4).enumerate() {
        let uq = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            r[0], r[1], r[2], r[3],
        ));
        let rm = uq.to_rotation_matrix();
        for i in 0..3 {
            for j in 0..3 {
                close(m[k * 9 + i * 3 + j], rm[(i, j)], 1e-5, "R_M");
            }
        }
    }
    // L_Q: zero for q and −q (double cover), 1 for orthogonal quaternions.
    let neg: Vec<f64> = q.iter().map(|v| -v).collect();
    assert!(vals(quaternion_loss(t2(&q, b, 4), t2(&neg, b, 4)))
        .iter()
        .all(|v| v.abs() < 1e-6));
    let e = t2(&[1.0, 0.0, 0.0, 0.0], 1, 4);
    let f = t2(&[0.0, 0.0, 1.0, 0.0], 1, 4);
    close(vals(quaternion_loss(e, f))[0], 1.0, 1e-6, "orthogonal");
}

#[test]
fn spectral_loss_weights_by_one_over_i() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let (b, n) = (3, 7);
    let l = rand_vec(&mut rng, b * n, 50.0);
    let p = rand_vec(&mut rng, b * n, 50.0);
    let got = vals(spectral_loss(t2(&l, b, n), t2(&p, b, n)));
    for s in 0..b {
        let want: f64 = (0..n)
            .map(|i| (l[s * n + i] - p[s * n + i]).abs() / (i + 1) as f64)
            .sum::<f64>()
            / n as f64;
        close(got[s], want, 1e-5, "L_S");
    }
}

#[test]
fn logsumexp_is_stable() {
    let x = t2(&[1000.0, 1000.0, -1000.0, 0.0], 2, 2);
    let v = vals(logsumexp(x, 1));
    close(v[0], 1000.0 + 2f64.ln(), 1e-6, "large");
    close(v[1], 0.0, 1e-6, "small");
}

/// `n` sharp posteriors in clusters of `copies` near-identical ones (an AE
/// code's augmented copies), the cluster centres far apart.
fn clustered_posteriors(rng: &mut ChaCha8Rng, n: usize, d: usize, copies: usize) -> [Vec<f64>; 2] {
    let centres = rand_vec(rng, n.div_ceil(copies) * d, 3.0);
    let mu: Vec<f64> = (0..n * d)
        .map(|k| centres[(k / d / copies) * d + k % d] + rng.random_range(-0.01..0.01))
        .collect();
    [mu, vec![-6.0; n * d]]
}

#[test]
fn exact_held_out_terms_meet_their_analytic_values() {
    // #12: the validation columns compute the HFVAE terms with every
    // held-out code in one batch, where the estimator is exact.
    use scantag::train::validation::exact_hf_terms;
    let (n, d, groups) = (400usize, 21usize, [4usize, 12, 5]);
    // Every posterior the prior: q(z) = p(z), so all four terms are 0.
    let zeros = vec![0.0; n * d];
    let h = exact_hf_terms(t2(&zeros, n, d), t2(&zeros, n, d), &groups, 3).unwrap();
    for (v, name) in h.iter().zip(["TC within", "KL", "I(x; z)", "TC between"]) {
        close(*v, 0.0, 1e-4, name);
    }
    // 100 sharp, separated clusters of four copies: I(x; z) = log(N/4) in
    // the limit (each code's posterior is shared by exactly its copies),
    // below log N; the TCs are KLs, ≥ 0; the dimension-wise KL is > 0.
    let mut rng = ChaCha8Rng::seed_from_u64(1212);
    let [mu, lv] = clustered_posteriors(&mut rng, n, d, 4);
    let [intra, kl, mi, tc] = exact_hf_terms(t2(&mu, n, d), t2(&lv, n, d), &groups, 7).unwrap();
    close(
        mi,
        (n as f64 / 4.0).ln(),
        0.02,
        "I(x; z) of 100 separated clusters",
    );
    assert!(
        tc >= 0.0 && intra >= 0.0 && kl > 0.0,
        "TC {tc}, within {intra}, KL {kl}"
    );
}

/// The unbiased variance of each of the d columns of `mu` (`b` rows),
/// averaged over the columns, by loops.
fn batch_variance_by_loops(mu: &[f64], b: usize, d: usize) -> f64 {
    let mut total = 0.0;
    for j in 0..d {
        let m: f64 = (0..b).map(|i| mu[i * d + j]).sum::<f64>() / b as f64;
        total += (0..b).map(|i| (mu[i * d + j] - m).powi(2)).sum::<f64>() / (b - 1) as f64;
    }
    total / d as f64
}

/// `mu` with row `2k + 1` replaced by row `2k`: both views of each body
/// one code.
fn pairs_of_one_code(mu: &[f64], b: usize, d: usize) -> Vec<f64> {
    (0..b * d)
        .map(|k| mu[(k / d / 2) * 2 * d + k % d])
        .collect()
}

/// View consistency against loops (within-pair variance over the batch's
/// unbiased variance), its two limits (0 for identical views, about 1 for
/// unrelated ones: 4,000 pairs, within 5 %), and its scale-freedom.
#[test]
fn view_consistency_matches_loops_and_its_limits() {
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let (b, d) = (10usize, 3usize);
    let mu = rand_vec(&mut rng, b * d, 2.0);
    let got = vals(view_consistency(t2(&mu, b, d), 0.0))[0];
    let mut within = 0.0;
    for k in 0..b / 2 {
        for j in 0..d {
            let g = mu[2 * k * d + j] - mu[(2 * k + 1) * d + j];
            within += g * g / 2.0;
        }
    }
    within /= (b / 2 * d) as f64;
    let total = batch_variance_by_loops(&mu, b, d);
    close(got, within / total, 1e-5, "view consistency");
    let scaled: Vec<f64> = mu.iter().map(|v| 10.0 * v).collect();
    close(
        vals(view_consistency(t2(&scaled, b, d), 0.0))[0],
        got,
        1e-5,
        "scale-free",
    );
    // Both views of each body the same code: 0.
    let same = pairs_of_one_code(&mu, b, d);
    assert!(vals(view_consistency(t2(&same, b, d), 0.0))[0].abs() < 1e-10);
    // Unrelated views: the within-pair and the batch variance estimate the same.
    let n = 8000;
    let free = rand_vec(&mut rng, n * d, 1.0);
    close(
        vals(view_consistency(t2(&free, n, d), 0.0))[0],
        1.0,
        0.05,
        "unrelated",
    );
}

/// View contrast against loops (the InfoNCE of naming each view's partner
/// among the other views, both directions, distances in units of 2 d s²),
/// its limits (≈ 0 when both views of every body share a well-separated
/// code; log P when the temperature swamps every distance), and its
/// scale-freedom.
#[test]
fn view_contrast_matches_loops_and_its_limits() {
    let mut rng = ChaCha8Rng::seed_from_u64(33);
    let (b, d, tau) = (12usize, 3usize, 0.3);
    let p = b / 2;
    let mu = rand_vec(&mut rng, b * d, 2.0);
    let got = vals(view_contrast(t2(&mu, b, d), tau, 0.0))[0];
    let total = batch_variance_by_loops(&mu, b, d);
    let logit = |i: usize, j: usize| -> f64 {
        let s: f64 = (0..d)
            .map(|k| (mu[2 * i * d + k] - mu[(2 * j + 1) * d + k]).powi(2))
            .sum();
        -s / (2.0 * d as f64 * total * tau)
    };
    let mut want = 0.0;
    for i in 0..p {
        let rows: f64 = (0..p).map(|j| logit(i, j).exp()).sum();
        let cols: f64 = (0..p).map(|j| logit(j, i).exp()).sum();
        want += (rows.ln() - logit(i, i)) + (cols.ln() - logit(i, i));
    }
    want /= 2.0 * p as f64;
    close(got, want, 1e-4, "view contrast");
    let scaled: Vec<f64> = mu.iter().map(|v| 10.0 * v).collect();
    close(
        vals(view_contrast(t2(&scaled, b, d), tau, 0.0))[0],
        got,
        1e-4,
        "scale-free",
    );
    // Both views of each body the same code: the partner wins by far.
    let same = pairs_of_one_code(&mu, b, d);
    let tight = vals(view_contrast(t2(&same, b, d), 0.001, 0.0))[0];
    assert!((0.0..0.05).contains(&tight), "{tight}");
    // A temperature that swamps every distance: chance, log P.
    close(
        vals(view_contrast(t2(&mu, b, d), 1e4, 0.0))[0],
        (p as f64).ln(),
        1e-3,
        "log P",
    );
    assert!(got > 0.0);
}

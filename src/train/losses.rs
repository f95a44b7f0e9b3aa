//! Every loss term of the paper, on burn tensors: the AE's max-average
//! Chamfer and Hausdorff terms (§3.1), the quaternion metric (§3.2), the
//! HFVAE decomposed KL with the stratified minibatch estimator, the
//! hierarchical covariance penalty, the pairwise Jacobian penalty (§4.1),
//! the spectral loss (§4.2) and the VAE reconstruction loss (§4.3), and
//! one term that is not the paper's: view consistency of a code group
//! across two views of one body (#13).
//! Tests in `tests/losses.rs` hold each to an independent computation.

use burn::tensor::Tensor;

/// `M_α(ℓ₁, ℓ₂) = α max(ℓ₁, ℓ₂) + (1 − α)(ℓ₁ + ℓ₂)/2`, elementwise.
pub fn max_average(l1: Tensor<1>, l2: Tensor<1>, alpha: f64) -> Tensor<1> {
    let mx = l1.clone().max_pair(l2.clone());
    mx.mul_scalar(alpha) + (l1 + l2).mul_scalar((1.0 - alpha) / 2.0)
}

/// Squared distances `[B, N, M]` between the rows of `p [B, N, 3]` and `q [B, M, 3]`.
pub fn pairwise_sq_dist(p: Tensor<3>, q: Tensor<3>) -> Tensor<3> {
    let pp = (p.clone() * p.clone()).sum_dim(2); // [B, N, 1]
    let qq = (q.clone() * q.clone()).sum_dim(2).swap_dims(1, 2); // [B, 1, M]
    let pq = p.matmul(q.swap_dims(1, 2)); // [B, N, M]
    (pp + qq - pq.mul_scalar(2.0)).clamp_min(0.0)
}

/// Per-shape Chamfer `L_C` and Hausdorff `L_H` terms (`[B]` each) between
/// the input `p` and the reconstruction `q`.
pub fn chamfer_hausdorff(
    p: Tensor<3>,
    q: Tensor<3>,
    alpha_c: f64,
    alpha_h: f64,
) -> (Tensor<1>, Tensor<1>) {
    let [b, n, _] = p.dims();
    let m = q.dims()[1];
    let d = pairwise_sq_dist(p, q);
    let to_q = d.clone().min_dim(2).reshape([b, n]); // d̂(p): p → nearest p̂
    let to_p = d.min_dim(1).reshape([b, m]); // d(p̂): p̂ → nearest p
    let lc = max_average(
        to_q.clone().mean_dim(1).reshape([b]),
        to_p.clone().mean_dim(1).reshape([b]),
        alpha_c,
    );
    let lh = max_average(
        to_q.max_dim(1).reshape([b]),
        to_p.max_dim(1).reshape([b]),
        alpha_h,
    );
    (lc, lh)
}

/// `L_Q = 1 − |q · q̃|` per row of two `[B, 4]` unit quaternions.
pub fn quaternion_loss(q: Tensor<2>, q2: Tensor<2>) -> Tensor<1> {
    let b = q.dims()[0];
    (q * q2).sum_dim(1).abs().neg().add_scalar(1.0).reshape([b])
}

/// `L_S = (1/N_λ) Σ_i |λ_i − λ̂_i| / i` per row (`i` from 1).
pub fn spectral_loss(target: Tensor<2>, predicted: Tensor<2>) -> Tensor<1> {
    let [b, n] = target.dims();
    let w: Vec<f32> = (1..=n).map(|i| 1.0 / (i as f32 * n as f32)).collect();
    let w = Tensor::<1>::from_floats(w.as_slice(), &target.device()).reshape([1, n]);
    ((target - predicted).abs() * w).sum_dim(1).reshape([b])
}

/// `log N(x; μ, σ²)` elementwise.
pub fn log_normal(x: Tensor<2>, mu: Tensor<2>, logvar: Tensor<2>) -> Tensor<2> {
    let d = x - mu;
    let half_log_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
    (d.clone() * d * logvar.clone().neg().exp() + logvar)
        .mul_scalar(-0.5)
        .sub_scalar(half_log_2pi)
}

/// `log Σ exp` over `dim` (burn has no logsumexp), keeping the axis.
pub fn logsumexp<const D: usize>(x: Tensor<D>, dim: usize) -> Tensor<D> {
    let m = x.clone().max_dim(dim).detach();
    (x - m.clone()).exp().sum_dim(dim).log() + m
}

/// The HFVAE terms (batch means), each a scalar tensor.
#[derive(Debug, Clone)]
pub struct HfTerms {
    /// Intra-group total correlation Σ_g TC(z_g).
    pub tc_intra: Tensor<1>,
    /// Dimension-wise KL Σ_{g,d} KL(q(z_gd) ‖ p(z_gd)).
    pub kl_dim: Tensor<1>,
    /// Index-code mutual information I(x; z).
    pub mutual_info: Tensor<1>,
    /// Inter-group total correlation TC(z).
    pub tc_inter: Tensor<1>,
}

impl HfTerms {
    /// `β₁ P_intra + β₂ P_KL + β₃ I + β₄ TC`.
    pub fn weighted(&self, beta: [f64; 4]) -> Tensor<1> {
        self.tc_intra.clone().mul_scalar(beta[0])
            + self.kl_dim.clone().mul_scalar(beta[1])
            + self.mutual_info.clone().mul_scalar(beta[2])
            + self.tc_inter.clone().mul_scalar(beta[3])
    }
}

/// The hierarchically factorised KL decomposition of Esmaeili et al. (2018)
/// with the stratified minibatch estimator of the aggregate posterior that
/// their HFVAE uses (ProbTorch; Chen et al. 2018, "minibatch stratified
/// sampling"): for `z_n` drawn from `q(z | x_n)`,
/// `log q(z_S(n)) ≈ logsumexp_m [log q(z_S(n) | x_m) + log w_nm]` with
/// `w_nn = 1/N` (its own posterior) and `w_nm = (N−1)/(N(B−1))` for the
/// `B−1` others, for every subset `S` whose marginal is needed: the whole
/// code, each group, each dimension. With the whole dataset in one batch
/// (`B = N`) it is the exact `logsumexp_m log q(z | x_m) − log N`.
///
/// The minibatch-weighted estimator used before (`w = 1/(N·B)` for every
/// term, #12) gave the own posterior a weight B times too small, so the
/// logged mutual information exceeded its bound `log N` (14.65 > 9.68) and
/// the dimension-wise KL went negative. Here the own term alone bounds the
/// joint below by `log q(z_n | x_n) − log N`: the estimated I(x; z) ≤ log N
/// for every batch.
///
/// `z, mu, logvar`: `[B, D]`; `groups`: widths in column order; prior N(0, I);
/// `dataset_size`: N (taken as at least B).
pub fn hfvae_terms(
    z: Tensor<2>,
    mu: Tensor<2>,
    logvar: Tensor<2>,
    groups: &[usize],
    dataset_size: usize,
) -> HfTerms {
    let [b, d] = z.dims();
    // log q(z_nd | x_m): [B(n), B(m), D].
    let zn = z.clone().reshape([b, 1, d]);
    let mm = mu.clone().reshape([1, b, d]);
    let lm = logvar.clone().reshape([1, b, d]);
    let diff = zn - mm;
    let half_log_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
    let lq = (diff.clone() * diff * lm.clone().neg().exp() + lm)
        .mul_scalar(-0.5)
        .sub_scalar(half_log_2pi);
    let lw = Tensor::<1>::from_floats(
        stratified_log_weights(b, dataset_size).as_slice(),
        &z.device(),
    )
    .reshape([b, b, 1]);
    // Σ_all log q(z_n | x_n) and Σ_all log p(z_n).
    let lq_own = log_normal(z.clone(), mu, logvar).sum_dim(1).reshape([b]);
    let lp = log_normal(z.clone(), z.zeros_like(), z.zeros_like())
        .sum_dim(1)
        .reshape([b]);
    // Marginals.
    let lq_joint = logsumexp(lq.clone().sum_dim(2) + lw.clone(), 1).reshape([b]);
    let lq_dims = logsumexp(lq.clone() + lw.clone(), 1).reshape([b, d]); // [B, D]
    let mut lq_groups = Vec::new();
    let mut lq_dims_by_group = Vec::new();
    let mut start = 0;
    for &g in groups {
        let slab = lq.clone().narrow(2, start, g).sum_dim(2); // [B, B, 1]
        lq_groups.push(logsumexp(slab + lw.clone(), 1).reshape([b]));
        lq_dims_by_group.push(lq_dims.clone().narrow(1, start, g).sum_dim(1).reshape([b]));
        start += g;
    }
    let sum_groups = lq_groups
        .iter()
        .cloned()
        .reduce(|a, c| a + c)
        .unwrap_or_else(|| lq_joint.zeros_like());
    let tc_intra = lq_groups
        .iter()
        .zip(&lq_dims_by_group)
        .map(|(g, dsum)| g.clone() - dsum.clone())
        .reduce(|a, c| a + c)
        .unwrap_or_else(|| lq_joint.zeros_like());
    let kl_dim = lq_dims.sum_dim(1).reshape([b]) - lp;
    HfTerms {
        tc_intra: tc_intra.mean(),
        kl_dim: kl_dim.mean(),
        mutual_info: (lq_own - lq_joint.clone()).mean(),
        tc_inter: (lq_joint - sum_groups).mean(),
    }
}

/// `log w_nm` of the stratified estimator, row-major `[B, B]`: `log(1/N)`
/// on the diagonal, `log((N−1)/(N(B−1)))` off it (`N` taken as at least
/// `B`; a batch of one has only its own term).
pub fn stratified_log_weights(b: usize, dataset_size: usize) -> Vec<f32> {
    let n = dataset_size.max(b).max(1) as f64;
    let own = (1.0 / n).ln();
    // exp(-1e30) is 0 without the NaN risk of −∞ in the max-shift.
    let other = if b > 1 {
        ((n - 1.0) / (n * (b as f64 - 1.0))).ln().max(-1e30)
    } else {
        -1e30
    };
    (0..b * b)
        .map(|k| (if k / b == k % b { own } else { other }) as f32)
        .collect()
}

/// The hierarchical covariance penalty (without γ_I):
/// `Σ_{g≠g̃} Σ_ij |Ĉ(μ_g, μ_g̃)_ij|`, `Ĉ` the unbiased batch covariance
/// (ordered pairs: each off-diagonal block counts twice, as in eq. 3).
pub fn covariance_penalty(mu: Tensor<2>, groups: &[usize]) -> Tensor<1> {
    let [b, d] = mu.dims();
    let centred = mu.clone() - mu.mean_dim(0);
    let cov = centred
        .clone()
        .swap_dims(0, 1)
        .matmul(centred)
        .div_scalar((b.max(2) - 1) as f64);
    let mut mask = vec![1f32; d * d];
    let mut start = 0;
    for &g in groups {
        for i in start..start + g {
            for j in start..start + g {
                mask[i * d + j] = 0.0;
            }
        }
        start += g;
    }
    let mask = Tensor::<1>::from_floats(mask.as_slice(), &cov.device()).reshape([d, d]);
    (cov.abs() * mask).sum()
}

/// Central finite-difference Jacobians of `f: [B, D] → [B, D]` at `at`,
/// returned as squared Frobenius norms of every block `∂f_g / ∂x_g̃`:
/// `[B, G, G]` flattened row-major to `Vec` of `[B]` tensors indexed
/// `g * G + g̃`. One batched call of `f` on `2·D·B` rows.
pub fn jacobian_block_norms(
    f: impl Fn(Tensor<2>) -> Tensor<2>,
    at: Tensor<2>,
    groups: &[usize],
    step: f64,
) -> Vec<Tensor<1>> {
    let [b, d] = at.dims();
    let device = at.device();
    let mut eye = vec![0f32; d * d];
    for i in 0..d {
        eye[i * d + i] = step as f32;
    }
    // Rows: for each perturbed dim j, +h e_j then −h e_j, each a copy of the batch.
    let e = Tensor::<1>::from_floats(eye.as_slice(), &device).reshape([d, 1, d]);
    let base = at.reshape([1, b, d]);
    let plus = base.clone() + e.clone();
    let minus = base - e;
    let rows = Tensor::cat(vec![plus, minus], 0).reshape([2 * d * b, d]);
    let out = f(rows);
    let dout = out.dims()[1];
    let out = out.reshape([2, d, b, dout]);
    let plus = out.clone().narrow(0, 0, 1).reshape([d, b, dout]);
    let minus = out.narrow(0, 1, 1).reshape([d, b, dout]);
    // J[j, n, i] = ∂f_i/∂x_j at row n.
    let jac = (plus - minus).div_scalar(2.0 * step);
    let sq = jac.clone() * jac;
    let mut offsets = Vec::new();
    let mut s = 0;
    for &g in groups {
        offsets.push((s, g));
        s += g;
    }
    let mut norms = Vec::new();
    for &(gs, gw) in &offsets {
        for &(hs, hw) in &offsets {
            // ∂f_g / ∂x_h: outputs in g, inputs in h.
            let block = sq
                .clone()
                .narrow(0, hs, hw)
                .narrow(2, gs, gw)
                .sum_dim(2)
                .sum_dim(0)
                .reshape([b]);
            norms.push(block);
        }
    }
    norms
}

/// Hutchinson estimates of the same block norms as
/// [`jacobian_block_norms`] from `probes` random directions per input
/// block: for `v` with independent ±1 entries on block `g̃` (zero
/// elsewhere), `E‖∂f_g/∂x_g̃ · v‖² = ‖∂f_g/∂x_g̃‖²_F`, and `J·v` is one
/// central difference along `v`. One batched call of `f` on
/// `2·G·probes·B` rows instead of `2·D·B` (#12 item 9): each row's
/// estimate is unbiased but noisy; the batch mean the penalty uses
/// averages `B·probes` of them. The directions come from the device's
/// seeded generator.
pub fn jacobian_block_norms_probed(
    f: impl Fn(Tensor<2>) -> Tensor<2>,
    at: Tensor<2>,
    groups: &[usize],
    step: f64,
    probes: usize,
) -> Vec<Tensor<1>> {
    let [b, d] = at.dims();
    let device = at.device();
    let (g, k) = (groups.len(), probes.max(1));
    // Probe p of input block h is direction h·k + p: ±step on h's dims.
    let mut mask = vec![0f32; g * k * d];
    let mut start = 0;
    for (h, &w) in groups.iter().enumerate() {
        for p in 0..k {
            let row = (h * k + p) * d;
            mask[row + start..row + start + w].fill(step as f32);
        }
        start += w;
    }
    let mask = Tensor::<1>::from_floats(mask.as_slice(), &device).reshape([g * k, 1, d]);
    let signs = Tensor::<3>::random(
        [g * k, b, d],
        burn::tensor::Distribution::Bernoulli(0.5),
        &device,
    )
    .mul_scalar(2.0)
    .sub_scalar(1.0);
    let dirs = signs * mask;
    let base = at.reshape([1, b, d]);
    let rows =
        Tensor::cat(vec![base.clone() + dirs.clone(), base - dirs], 0).reshape([2 * g * k * b, d]);
    let out = f(rows);
    let dout = out.dims()[1];
    let out = out.reshape([2, g * k, b, dout]);
    let plus = out.clone().narrow(0, 0, 1).reshape([g * k, b, dout]);
    let minus = out.narrow(0, 1, 1).reshape([g * k, b, dout]);
    // jv[h·k + p, n, i] = (J v)_i at row n for probe p of block h.
    let jv = (plus - minus).div_scalar(2.0 * step);
    let sq = jv.clone() * jv;
    let mut norms = Vec::new();
    let mut gs = 0;
    for &gw in groups {
        for h in 0..g {
            let block = sq
                .clone()
                .narrow(0, h * k, k)
                .narrow(2, gs, gw)
                .sum_dim(2)
                .mean_dim(0)
                .reshape([b]);
            norms.push(block);
        }
        gs += gw;
    }
    norms
}

/// `L_J = max_{g≠g̃} mean_batch ‖∂μ̂_g / ∂μ_g̃‖²_F` over the given groups,
/// with the per-pair batch means (for logging) in `g * G + g̃` order; the
/// block norms exact ([`jacobian_block_norms`]) or, with `probes`, the
/// Hutchinson estimate ([`jacobian_block_norms_probed`]).
pub fn jacobian_penalty(
    f: impl Fn(Tensor<2>) -> Tensor<2>,
    at: Tensor<2>,
    groups: &[usize],
    step: f64,
    probes: Option<usize>,
) -> (Tensor<1>, Vec<Tensor<1>>) {
    let g = groups.len();
    let norms = match probes {
        Some(k) => jacobian_block_norms_probed(f, at, groups, step, k),
        None => jacobian_block_norms(f, at, groups, step),
    };
    let means: Vec<Tensor<1>> = norms.into_iter().map(|t| t.mean()).collect();
    let off: Vec<Tensor<1>> = (0..g * g)
        .filter(|k| k / g != k % g)
        .map(|k| means[k].clone())
        .collect();
    let pen = if off.is_empty() {
        means[0].zeros_like()
    } else {
        Tensor::cat(off, 0).max()
    };
    (pen, means)
}

/// `L_V = (1/D) ‖X − X̂‖² + w_Q L_Q(R, R̂)` per row.
pub fn vae_reconstruction(
    x: Tensor<2>,
    x_hat: Tensor<2>,
    r: Tensor<2>,
    r_hat: Tensor<2>,
    w_q: f64,
) -> Tensor<1> {
    let [b, _] = x.dims();
    let d = x_hat - x;
    (d.clone() * d).mean_dim(1).reshape([b]) + quaternion_loss(r, r_hat).mul_scalar(w_q)
}

/// View consistency (#13, not in the paper): how much of a code group's
/// spread is *within* bodies when rows `2k` and `2k + 1` of `mu` (`[B, d]`,
/// B even) are two views of one body — the within-pair variance
/// `mean (a − b)² / 2` over the batch's unbiased variance (both averaged
/// over the d dimensions). 0 when both views of every body get one code; about 1
/// when a view's code says no more about its body than a random body's;
/// scale-free, so it cannot be lowered by shrinking the codes (the KL
/// terms set their scale).
pub fn view_consistency(mu: Tensor<2>, eps: f64) -> Tensor<1> {
    let [b, d] = mu.dims();
    let pairs = mu.clone().reshape([b / 2, 2, d]);
    let gap = pairs.clone().narrow(1, 0, 1) - pairs.narrow(1, 1, 1);
    let within = (gap.clone() * gap).mean().div_scalar(2.0);
    within / batch_variance(mu).add_scalar(eps)
}

/// The batch's unbiased variance of `mu` (`[B, d]`), averaged over the d
/// dimensions: the unit both view terms measure distances in.
fn batch_variance(mu: Tensor<2>) -> Tensor<1> {
    let [b, d] = mu.dims();
    let centred = mu.clone() - mu.mean_dim(0);
    (centred.clone() * centred)
        .sum()
        .div_scalar(((b.max(2) - 1) * d) as f64)
}

/// View contrast (#13, session 33; not in the paper): an InfoNCE over the
/// batch's pairs when rows `2k` and `2k + 1` of `mu` (`[B, d]`, B even) are
/// two views of one body. With aₖ, bₖ the pair's rows, P = B/2 and s² the
/// batch's unbiased variance averaged over the d dimensions (as in
/// [`view_consistency`]), the logits are `−‖aᵢ − bⱼ‖² / (2 d s² τ)` (a
/// squared distance in units of its expectation between unrelated codes,
/// over the temperature τ), and the term is the mean cross-entropy of
/// naming each row's partner among the P rows of the other view, averaged
/// over both directions. Where [`view_consistency`] asks only that the
/// pairs be tight, this asks that each view's *nearest* code among the
/// batch be its own body's — what gallery identity asks — so collapsing a
/// dimension buys nothing. ≥ 0; about log P when the codes say nothing
/// about their bodies; scale-free.
pub fn view_contrast(mu: Tensor<2>, temperature: f64, eps: f64) -> Tensor<1> {
    let [b, d] = mu.dims();
    let (p, device) = (b / 2, mu.device());
    let pairs = mu.clone().reshape([p, 2, d]);
    let a = pairs.clone().narrow(1, 0, 1).reshape([p, d]);
    let v = pairs.narrow(1, 1, 1).reshape([p, d]);
    let total = batch_variance(mu);
    // ‖aᵢ − bⱼ‖² = ‖aᵢ‖² + ‖bⱼ‖² − 2 aᵢ·bⱼ, as a [P, P] table.
    let na = (a.clone() * a.clone()).sum_dim(1);
    let nb = (v.clone() * v.clone()).sum_dim(1).reshape([1, p]);
    let dist = (na + nb - a.matmul(v.transpose()).mul_scalar(2.0)).clamp_min(0.0);
    let scale = total
        .add_scalar(eps)
        .mul_scalar(2.0 * d as f64 * temperature)
        .reshape([1, 1]);
    let logits = dist.neg() / scale;
    let own = |l: Tensor<2>| -> Tensor<1> {
        let m = l.clone().max_dim(1).detach();
        let lse = (l.clone() - m.clone()).exp().sum_dim(1).log() + m;
        let diag = (l * Tensor::eye(p, &device)).sum_dim(1);
        (lse - diag).mean()
    };
    (own(logits.clone()) + own(logits.transpose())).div_scalar(2.0)
}

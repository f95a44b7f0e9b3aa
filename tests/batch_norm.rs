//! The fused batch normalisation of the vendored burn-flex
//! (`vendor/burn-flex/src/ops/batch_norm.rs`, #16 item 6) against a second
//! implementation: the same formula written out in burn tensor operations
//! (mean, centred mean of squares, affine), differentiated by burn's
//! autodiff op by op. Outputs, batch statistics and the gradients of `x`,
//! `γ` and `β` for a random linear loss must agree to 2e-5 relative, for
//! rows `[R, C]` (the layers of `train::nets`), a `[B, C, N]` tensor, and
//! rows whose mean is 300 spreads from zero (where an uncentred formula
//! would lose digits). Inference (`eval` mode, running statistics) is
//! checked the same way.
#![cfg(feature = "train")]
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

use burn::module::{Module, Param};
use burn::nn::{BatchNorm, BatchNormConfig};
use burn::tensor::{Device, Distribution, Tensor};

fn max_rel_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-6);
    a.iter()
        .zip(b)
        .fold(0.0f32, |m, (x, y)| m.max((x - y).abs() / scale))
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap_or_default()
}

/// The mean over every dim but 1 of `x`, one value per channel.
fn channel_means<const D: usize>(x: Tensor<D>) -> Tensor<1> {
    let c = x.dims()[1];
    x.swap_dims(0, 1)
        .reshape([c as i64, -1])
        .mean_dim(1)
        .reshape([c])
}

/// `γ (x − μ) / √(σ² + ε) + β` with per-channel `μ, σ², γ, β` broadcast
/// along dim 1 of `x`.
fn normalised<const D: usize>(
    x: Tensor<D>,
    [mean, var, gamma, beta]: [Tensor<1>; 4],
    eps: f64,
) -> Tensor<D> {
    let mut per_channel = [1usize; D];
    per_channel[1] = x.dims()[1];
    (x - mean.reshape(per_channel)) / (var.reshape(per_channel) + eps).sqrt()
        * gamma.reshape(per_channel)
        + beta.reshape(per_channel)
}

/// The reference: batch statistics over every dim but 1 (the biased
/// variance of the centred values), then [`normalised`], in plain tensor ops.
fn reference<const D: usize>(
    x: Tensor<D>,
    gamma: Tensor<1>,
    beta: Tensor<1>,
    eps: f64,
) -> Tensor<D> {
    let mean = channel_means(x.clone());
    let mut per_channel = [1usize; D];
    per_channel[1] = x.dims()[1];
    let centred = x.clone() - mean.clone().reshape(per_channel);
    let var = channel_means(centred.clone() * centred);
    normalised(x, [mean, var, gamma, beta], eps)
}

fn check<const D: usize>(shape: [usize; D], offset: f64) {
    let device = Device::flex().autodiff();
    device.seed(7);
    let c = shape[1];
    let x0 = Tensor::<D>::random(shape, Distribution::Normal(offset, 1.5), &device);
    let w = Tensor::<D>::random(shape, Distribution::Normal(0.0, 1.0), &device);
    let mut bn: BatchNorm = BatchNormConfig::new(c).init(&device);
    let g0 = Tensor::<1>::random([c], Distribution::Uniform(0.5, 1.5), &device);
    let b0 = Tensor::<1>::random([c], Distribution::Uniform(-0.5, 0.5), &device);
    bn.gamma = Param::from_tensor(g0.clone());
    bn.beta = Param::from_tensor(b0.clone());
    let eps = bn.epsilon;

    // Fused: burn's BatchNorm module, training mode.
    let x = x0.clone().detach().require_grad();
    let y = bn.forward(x.clone());
    let grads = (y.clone() * w.clone()).sum().backward();
    let fused = (
        values(y),
        values(x.grad(&grads).expect("x grad")),
        values(bn.gamma.val().grad(&grads).expect("gamma grad")),
        values(bn.beta.val().grad(&grads).expect("beta grad")),
    );

    // Reference: the formula op by op.
    let xr = x0.clone().detach().require_grad();
    let gr = g0.clone().detach().require_grad();
    let br = b0.clone().detach().require_grad();
    let yr = reference(xr.clone(), gr.clone(), br.clone(), eps);
    let grads = (yr.clone() * w).sum().backward();
    let want = (
        values(yr),
        values(xr.grad(&grads).expect("x grad")),
        values(gr.grad(&grads).expect("gamma grad")),
        values(br.grad(&grads).expect("beta grad")),
    );
    // Both sides start from the same f32 inputs but sum the channel mean in
    // different orders (and rayon's split of the sums varies with load), so
    // the centred values x - mean may differ by a few units in the last
    // place of the offset: 2e-5, or four ulps of the offset relative to the
    // spread (1.5) where that is larger (offset 450: 8.1e-5; the naive
    // E[x²] - E[x]² formula would be off by ~5e-3 there, by arithmetic).
    let ulp = (offset as f32).next_up() - offset as f32;
    let tol = 2e-5f32.max(4.0 * ulp / 1.5);
    for (name, a, b) in [
        ("output", &fused.0, &want.0),
        ("x grad", &fused.1, &want.1),
        ("gamma grad", &fused.2, &want.2),
        ("beta grad", &fused.3, &want.3),
    ] {
        let d = max_rel_diff(a, b);
        assert!(
            d < tol,
            "{shape:?} offset {offset}: {name} differs by {d:e} (relative to its max; bound {tol:e})"
        );
    }

    // Running statistics moved towards the batch's (momentum 0.1), and
    // inference with them is the reference formula with those statistics.
    let mean = bn.running_mean.value_sync();
    let var = bn.running_var.value_sync();
    let batch_mean = channel_means(x0.clone());
    let d = max_rel_diff(&values(mean.clone()), &values(batch_mean.mul_scalar(0.1)));
    assert!(d < 2e-5, "{shape:?}: running mean differs by {d:e}");
    let plain = device.clone().inner();
    let on_plain = |t: Tensor<1>| Tensor::<1>::from_data(t.to_data(), &plain);
    let bn = bn.valid();
    let xi = Tensor::<D>::from_data(x0.to_data(), &plain);
    let got = values(bn.forward(xi.clone()));
    let want = normalised(xi, [mean, var, g0, b0].map(on_plain), eps);
    let d = max_rel_diff(&got, &values(want));
    assert!(d < 2e-5, "{shape:?}: inference differs by {d:e}");
}

#[test]
fn fused_batch_norm_matches_the_formula_on_rows() {
    check([2048, 64], 0.0);
    check([7, 5], 0.0);
}

#[test]
fn fused_batch_norm_matches_the_formula_on_channels_in_the_middle() {
    check([4, 6, 33], 0.0);
}

#[test]
fn fused_batch_norm_keeps_its_digits_when_the_mean_is_large() {
    check([1024, 16], 450.0);
}

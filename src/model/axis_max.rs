//! A faster max over one axis for tract plans: PointNet's symmetric max-pool
//! (the T-net's and the encoder's, `[B, N, C] → [B, 1, C]`).
//!
//! tract 0.23 evaluates `Reduce<Max>` one output element at a time: for
//! each of the B·C outputs it slices the input's N-long lane (stride C) and
//! folds it through ndarray's iterator. On the shipped encoder that was
//! 27 % of a frame's encoding samples (`perf`, BENCHMARKS.md "A row-wise
//! max-pool and mimalloc"). [`AxisMax`]
//! does the same reduction row by row instead — for each of the N rows,
//! `acc[c] = max(acc[c], x[n, c])` over the contiguous C values, which the
//! compiler vectorises — and [`use_axis_max`] swaps it in for every
//! single-axis f32 `Reduce<Max>` of an optimised plan.
//!
//! Semantics are tract's, value for value: the accumulator starts at
//! `f32::MIN` and takes `if acc > v { acc } else { v }` in the lane's order
//! (so a NaN is carried only until the next value, as in tract's fold); an
//! empty lane gives `f32::MIN`. The one intended difference: tract reduces
//! a lane that happens to be contiguous (a reduction over the last axis)
//! with its SIMD `ReduceMax` kernel, which can differ from the fold on NaN
//! and on the sign of a zero only. The test oracles (`tests` below):
//! tract's own `Reduce<Max>` on the same tensors, and on the shipped
//! encoders the plan without the swap.

use tract_nnef::internal::*;
use tract_nnef::tract_core::ops::nn::{Reduce, Reducer};

/// Max over `axis`, the axis kept with size 1 (as tract's `Reduce<Max>`).
#[derive(Debug, Clone, Hash, PartialEq, Eq)]
pub struct AxisMax {
    /// The reduced axis.
    pub axis: usize,
}

impl Op for AxisMax {
    fn name(&self) -> StaticName {
        "AxisMax".into()
    }

    fn info(&self) -> TractResult<Vec<String>> {
        Ok(vec![format!("axis: {}", self.axis)])
    }

    op_as_typed_op!();
}

impl EvalOp for AxisMax {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let input = &inputs[0];
        let shape = input.shape();
        ensure!(
            self.axis < shape.len(),
            "AxisMax: axis {} of a rank-{} input",
            self.axis,
            shape.len()
        );
        let outer: usize = shape[..self.axis].iter().product();
        let lane = shape[self.axis];
        let inner: usize = shape[self.axis + 1..].iter().product();
        let x = input.try_as_plain_ram()?.as_slice::<f32>()?;
        let mut out = vec![f32::MIN; outer * inner];
        if inner > 0 {
            for (o, acc) in out.chunks_exact_mut(inner).enumerate() {
                let block = &x[o * lane * inner..(o + 1) * lane * inner];
                for row in block.chunks_exact(inner) {
                    for (a, &v) in acc.iter_mut().zip(row) {
                        *a = if *a > v { *a } else { v };
                    }
                }
            }
        }
        let mut out_shape: TVec<usize> = shape.into();
        out_shape[self.axis] = 1;
        Ok(tvec!(Tensor::from_shape(&out_shape, &out)?.into_tvalue()))
    }
}

impl TypedOp for AxisMax {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        ensure!(
            inputs[0].datum_type == f32::datum_type(),
            "AxisMax takes f32"
        );
        ensure!(
            self.axis < inputs[0].rank(),
            "AxisMax: axis past the input's rank"
        );
        let mut shape: TVec<TDim> = inputs[0].shape.to_tvec();
        shape[self.axis] = 1.to_dim();
        Ok(tvec!(f32::fact(shape)))
    }

    as_op!();
}

/// Replaces every single-axis `Reduce<Max>` on f32 in `model` (an optimised
/// plan's graph: nothing rewrites it afterwards) with [`AxisMax`]; returns
/// how many were replaced.
pub fn use_axis_max(model: &mut TypedModel) -> usize {
    let mut swapped = 0;
    for id in 0..model.nodes().len() {
        let node = model.node(id);
        let Some(reduce) = node.op_as::<Reduce>() else {
            continue;
        };
        let f32_input = node
            .inputs
            .first()
            .and_then(|i| model.outlet_fact(*i).ok())
            .is_some_and(|f| f.datum_type == f32::datum_type());
        if reduce.reducer != Reducer::Max || reduce.axes.len() != 1 || !f32_input {
            continue;
        }
        let axis = reduce.axes[0];
        model.node_mut(id).op = Box::new(AxisMax { axis });
        swapped += 1;
    }
    swapped
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn values(t: &Tensor) -> Vec<f32> {
        t.try_as_plain_ram()
            .unwrap()
            .as_slice::<f32>()
            .unwrap()
            .to_vec()
    }

    fn same_bits(a: &[f32], b: &[f32]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
    }

    fn tract_max(axis: usize, t: &Tensor) -> Tensor {
        Reducer::Max.reduce(&[axis], t).unwrap()
    }

    fn ours(axis: usize, t: &Tensor) -> Tensor {
        let out =
            AxisMax { axis }.eval(&EvalContext::out_of_plan(), tvec!(t.clone().into_tvalue()));
        out.unwrap().remove(0).into_tensor()
    }

    /// Every axis of random tensors of ranks 1–4, some with a zero-length
    /// or unit axis, against tract's own `Reduce<Max>`: bit for bit.
    #[test]
    fn equals_tract_reduce_max_on_every_axis() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let shapes: [&[usize]; 7] = [
            &[7],
            &[3, 5],
            &[2, 37, 19],
            &[1, 1024, 256],
            &[2, 3, 4, 5],
            &[2, 0, 3],
            &[4, 1, 6],
        ];
        for shape in shapes {
            let n: usize = shape.iter().product();
            let draws: Vec<f32> = (0..n).map(|_| rng.random_range(-3.0..3.0)).collect();
            let t = Tensor::from_shape(shape, &draws).unwrap();
            for axis in 0..shape.len() {
                let (want, got) = (tract_max(axis, &t), ours(axis, &t));
                assert_eq!(got.shape(), want.shape(), "{shape:?} axis {axis}");
                assert!(
                    same_bits(&values(&want), &values(&got)),
                    "{shape:?} axis {axis}"
                );
            }
        }
    }

    /// A lane of equal values and one of negatives only: the max is theirs,
    /// not the accumulator's start.
    #[test]
    fn all_negative_lanes_keep_their_max() {
        let t = Tensor::from_shape(&[1, 3, 2], &[-5.0f32, -1.0, -2.0, -1.0, -9.0, -1.0]).unwrap();
        let got = ours(1, &t);
        assert_eq!(values(&got), &[-2.0, -1.0]);
    }

    /// The shipped encoders' plans with and without [`use_axis_max`]: both
    /// max-pools swapped, the same codes bit for bit on a batch of clouds.
    /// `small-views-zeta` is the one whose T-net trained (`small-bodies`
    /// has T = I, its T-net output weights zero, so a wrong T-net pool
    /// could not change its codes).
    #[test]
    fn shipped_encoders_give_the_same_codes_with_axis_max() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let (b, n) = (3usize, 300usize);
        let pts: Vec<f32> = (0..b * n * 3)
            .map(|_| rng.random_range(-0.8..0.8))
            .collect();
        let input = Tensor::from_shape(&[b, n, 3], &pts).unwrap();
        for model in ["small-bodies", "small-views-zeta"] {
            let path = root.join("models").join(model).join("encoder.nnef.tar");
            let typed = crate::model::nnef_reader::nnef_reader()
                .model_for_path(&path)
                .unwrap();
            let plain = typed.clone().into_optimized().unwrap();
            let mut fast = plain.clone();
            assert_eq!(
                use_axis_max(&mut fast),
                2,
                "{model}: the T-net's pool and the encoder's"
            );
            let want = plain
                .into_runnable()
                .unwrap()
                .run(tvec!(input.clone().into_tvalue()))
                .unwrap();
            let got = fast
                .into_runnable()
                .unwrap()
                .run(tvec!(input.clone().into_tvalue()))
                .unwrap();
            assert_eq!(want.len(), got.len());
            for (w, g) in want.iter().zip(&got) {
                assert_eq!(w.shape(), g.shape(), "{model}");
                assert!(same_bits(&values(w), &values(g)), "{model}");
            }
        }
    }
}

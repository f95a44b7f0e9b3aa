//! The AE's optional spectral head (#13, `ae.spectral_weight`): targets and
//! loss. The target of a shape is its log spectrum log(λᵢ·A), i < N_λ (the
//! quantity `eval live --true-spectrum` scores), standardised per index
//! with the training set's mean and deviation, so every eigenvalue counts
//! alike and the loss starts near 1 whatever N_λ. Log rather than the
//! GDVAE's λ·A: the paper's weights 1/i already even out the growth of λᵢ,
//! but not the relative error, which is what tells two bodies apart.

use burn::tensor::{Device, Tensor, TensorData};

use crate::error::{Error, Result};
use crate::train::samples::Sample;

/// Per-index standardisation of the log spectrum, fitted on training shapes.
#[derive(Debug, Clone)]
pub struct SpectrumTargets {
    mean: Vec<f64>,
    std: Vec<f64>,
}

fn log_spectrum(s: &Sample, n: usize) -> Result<Vec<f64>> {
    let r = &s.record;
    r.first_eigenvalues(n)?
        .iter()
        .map(|&l| {
            let v = l * r.area;
            if v > 0.0 && v.is_finite() {
                Ok(v.ln())
            } else {
                Err(Error::invalid(
                    "spectrum",
                    format!("shape {}: eigenvalue × area {v} is not positive", r.id),
                ))
            }
        })
        .collect()
}

impl SpectrumTargets {
    /// Mean and deviation of each of the first `n` log eigenvalues over
    /// `train` (a deviation of 0 is taken as 1).
    ///
    /// # Errors
    /// No shapes, too few eigenvalues, or a non-positive one.
    pub fn fit(train: &[Sample], n: usize) -> Result<SpectrumTargets> {
        if train.is_empty() || n == 0 {
            return Err(Error::invalid(
                "ae.spectral_weight",
                "a spectral head needs training shapes and vae.spectrum_len ≥ 1",
            ));
        }
        let rows = train
            .iter()
            .map(|s| log_spectrum(s, n))
            .collect::<Result<Vec<_>>>()?;
        let m = rows.len() as f64;
        let mean: Vec<f64> = (0..n)
            .map(|i| rows.iter().map(|r| r[i]).sum::<f64>() / m)
            .collect();
        let std = (0..n)
            .map(|i| {
                let v = rows.iter().map(|r| (r[i] - mean[i]).powi(2)).sum::<f64>() / m;
                if v > 0.0 {
                    v.sqrt()
                } else {
                    1.0
                }
            })
            .collect();
        Ok(SpectrumTargets { mean, std })
    }

    /// Standardised targets `[B, N_λ]` of `batch`.
    ///
    /// # Errors
    /// As [`SpectrumTargets::fit`].
    pub fn batch(&self, batch: &[&Sample], device: &Device) -> Result<Tensor<2>> {
        let n = self.mean.len();
        let mut v = Vec::with_capacity(batch.len() * n);
        for s in batch {
            let l = log_spectrum(s, n)?;
            v.extend((0..n).map(|i| ((l[i] - self.mean[i]) / self.std[i]) as f32));
        }
        Ok(Tensor::from_data(
            TensorData::new(v, [batch.len(), n]),
            device,
        ))
    }
}

/// Mean squared error per row, averaged over the batch (a scalar).
pub fn spectral_mse(predicted: Tensor<2>, target: Tensor<2>) -> Tensor<1> {
    let d = predicted - target;
    (d.clone() * d).mean()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn standardised_targets_have_zero_mean_and_unit_deviation() {
        let device = Device::flex();
        let mk = |area: f64, l: [f64; 3]| Sample {
            record: serde_json::from_value(serde_json::json!({
                "id": 0, "split": "train", "label": "body-000000", "sample_seed": 0,
                "vertices": 3, "area": area, "spectrum": l,
            }))
            .unwrap(),
            points: Vec::new(),
            views: Vec::new(),
        };
        let train = vec![
            mk(1.0, [1.0, 2.0, 4.0]),
            mk(2.0, [1.0, 3.0, 4.0]),
            mk(1.5, [2.0, 2.0, 9.0]),
        ];
        let t = SpectrumTargets::fit(&train, 3).unwrap();
        let refs: Vec<&Sample> = train.iter().collect();
        let y: Vec<f32> = t
            .batch(&refs, &device)
            .unwrap()
            .into_data()
            .try_to_vec()
            .unwrap();
        for i in 0..3 {
            let col: Vec<f64> = (0..3).map(|r| y[r * 3 + i] as f64).collect();
            let m = col.iter().sum::<f64>() / 3.0;
            let v = col.iter().map(|c| (c - m).powi(2)).sum::<f64>() / 3.0;
            assert!(
                m.abs() < 1e-6 && (v - 1.0).abs() < 1e-5,
                "index {i}: {m} {v}"
            );
        }
        // The first value by hand: ln(1·1) against the mean of ln 1, ln 2, ln 3.
        let l = [0.0f64, 2f64.ln(), 3f64.ln()];
        let m = l.iter().sum::<f64>() / 3.0;
        let sd = (l.iter().map(|x| (x - m).powi(2)).sum::<f64>() / 3.0).sqrt();
        assert!((y[0] as f64 - (0.0 - m) / sd).abs() < 1e-6);
        let mut bad = mk(1.0, [0.0, 1.0, 1.0]);
        bad.record.id = 7;
        assert!(SpectrumTargets::fit(&[bad], 3).is_err());
        assert!(SpectrumTargets::fit(&train, 4).is_err());
    }
}

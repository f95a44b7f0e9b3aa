//! Table 1's protocol on digits: encode training and held-out digits through
//! the shipped runtime, fit one linear classifier per latent segment on the
//! training digits' codes, report test accuracy.
//!
//! The classifier is multinomial logistic regression on standardised
//! features with an L2 penalty on the weights (not the biases), minimised to
//! convergence by L-BFGS. Intended differences from the paper: it used
//! scikit-learn's `LinearSVC` (hinge loss); `scripts/classify_check.py`
//! fits `LinearSVC` and scikit-learn's `LogisticRegression` on the codes this
//! command writes with `--codes`, as a second implementation. Written here
//! (one convex model, ~120 lines) rather than pulling a machine-learning
//! crate and a second `ndarray` into the training build.

use std::collections::VecDeque;
use std::path::Path;

use serde::Serialize;

use crate::error::{Error, Result};
use crate::model::{Codes, Encoder};
use crate::train::dataset::{Dataset, Split};
use crate::train::eval::{encode_samples, space};
use crate::train::samples::{load_samples, Sample};

/// The segments of Table 1, in its order; `S` is the AE's (R, X).
pub const SEGMENTS: [&str; 8] = ["z_R", "z_E", "z_I", "z_RE", "z_RI", "z_EI", "z", "S"];

/// L2 weight per training sample (sum of cross-entropies / n + λ/2 ‖W‖²).
pub const L2: f64 = 1e-3;

/// Accuracy of a linear classifier per segment.
#[derive(Debug, Clone, Serialize)]
pub struct ClassifyTable {
    /// Training shapes.
    pub train: usize,
    /// Scored shapes.
    pub test: usize,
    /// Which: `test` (the test split) or `validation` (the training
    /// split's last digits).
    pub scored: &'static str,
    /// (segment, accuracy on the scored digits).
    pub rows: Vec<(String, f64)>,
}

/// Codes of the classifier's training and test digits, with their labels.
#[derive(Debug, Clone)]
pub struct DigitCodes {
    /// (digit, codes) of training digits (point subset seed 1).
    pub train: Vec<(usize, Codes)>,
    /// (digit, codes) of the scored digits (point subset seed 2).
    pub test: Vec<(usize, Codes)>,
    /// `test` or `validation` ([`Scored`]).
    pub scored: &'static str,
}

#[derive(Serialize)]
struct CodesLine<'a> {
    split: &'a str,
    digit: usize,
    #[serde(flatten)]
    codes: &'a Codes,
}

pub use crate::train::samples::Scored;

impl DigitCodes {
    /// Encodes up to `n_train` training digits and the `scored` ones.
    ///
    /// # Errors
    /// When the dataset is not digits or is in the old class order, when
    /// the validation digits would overlap the classifier's training
    /// digits, or when encoding fails.
    pub fn encode(
        enc: &Encoder,
        data: &Dataset,
        n_train: usize,
        scored: Scored,
        progress: bool,
    ) -> Result<DigitCodes> {
        if data.manifest.digits_in_class_order() {
            return Err(Error::invalid(
                "data",
                "this digits dataset is in class order (made before session 18): its first \
                 training digits are all low classes; regenerate it with `scantag data digits`",
            ));
        }
        let n_t = data.manifest.params.surface_points;
        let load = |split, skip, n, seed| -> Result<Vec<(usize, Codes)>> {
            let samples = load_samples(data, split, n_t, skip, Some(n), None, progress)?;
            let labels: Vec<usize> = samples.iter().map(digit).collect::<Result<_>>()?;
            Ok(labels
                .into_iter()
                .zip(encode_samples(enc, &samples, seed)?)
                .collect())
        };
        let (split, skip, n) = scored.selection(data);
        if split == Split::Train && n_train > skip {
            return Err(Error::invalid(
                "validation",
                format!(
                    "{n_train} classifier digits + {n} validation digits overlap in a \
                     training split of {}",
                    skip + n
                ),
            ));
        }
        let test = load(split, skip, n, 2)?;
        Ok(DigitCodes {
            train: load(Split::Train, 0, n_train, 1)?,
            test,
            scored: scored.name(),
        })
    }

    /// Writes one JSON object per digit (`split`, `digit`, then the fields
    /// of [`Codes`]), atomically.
    ///
    /// # Errors
    /// When the file cannot be written.
    pub fn write_jsonl(&self, path: &Path) -> Result<()> {
        crate::cloud::write_atomically(path, |w| {
            for (split, rows) in [("train", &self.train), (self.scored, &self.test)] {
                for (d, c) in rows {
                    let line = CodesLine {
                        split,
                        digit: *d,
                        codes: c,
                    };
                    serde_json::to_writer(&mut *w, &line)?;
                    w.write_all(b"\n")?;
                }
            }
            Ok(())
        })
    }

    /// Table 1: one classifier per segment of [`SEGMENTS`].
    pub fn table(&self) -> ClassifyTable {
        let ty: Vec<usize> = self.train.iter().map(|r| r.0).collect();
        let sy: Vec<usize> = self.test.iter().map(|r| r.0).collect();
        let rows = SEGMENTS
            .iter()
            .map(|sp| {
                let a: Vec<Vec<f32>> = self.train.iter().map(|r| space(&r.1, sp)).collect();
                let b: Vec<Vec<f32>> = self.test.iter().map(|r| space(&r.1, sp)).collect();
                (sp.to_string(), linear_classifier(&a, &ty, &b, &sy, 10))
            })
            .collect();
        ClassifyTable {
            train: self.train.len(),
            test: self.test.len(),
            scored: self.scored,
            rows,
        }
    }
}

fn digit(s: &Sample) -> Result<usize> {
    s.record
        .digit
        .map(|d| d as usize)
        .ok_or_else(|| Error::invalid("data", "classification needs digits"))
}

/// Table 1 on a digits dataset: classifiers trained on up to `n_train`
/// training digits' codes, tested on up to `n_test` held-out digits.
///
/// # Errors
/// When the dataset is not digits, or encoding fails.
pub fn classify(
    enc: &Encoder,
    data: &Dataset,
    n_train: usize,
    n_test: usize,
    progress: bool,
) -> Result<ClassifyTable> {
    Ok(DigitCodes::encode(enc, data, n_train, Scored::Test(n_test), progress)?.table())
}

/// Fits the classifier on `train` and returns its accuracy on `test`.
pub fn linear_classifier(
    train: &[Vec<f32>],
    train_y: &[usize],
    test: &[Vec<f32>],
    test_y: &[usize],
    classes: usize,
) -> f64 {
    let fit = Softmax::fit(train, train_y, classes, L2);
    let correct = test
        .iter()
        .zip(test_y)
        .filter(|(v, &y)| fit.predict(v) == y)
        .count();
    correct as f64 / test.len().max(1) as f64
}

/// A fitted multinomial logistic regression.
#[derive(Debug, Clone)]
pub struct Softmax {
    mean: Vec<f64>,
    sd: Vec<f64>,
    /// `classes × (d + 1)`: weights, then the bias, per class.
    w: Vec<f64>,
    classes: usize,
    /// L-BFGS iterations taken.
    pub iterations: usize,
    /// ‖∇f‖_∞ at the returned weights.
    pub grad_norm: f64,
}

/// Stop when every gradient component is below this.
const GRAD_TOL: f64 = 1e-7;
const MAX_ITER: usize = 1000;
const MEMORY: usize = 10;

impl Softmax {
    /// Minimises the penalised cross-entropy on standardised `x`.
    pub fn fit(x: &[Vec<f32>], y: &[usize], classes: usize, l2: f64) -> Softmax {
        let d = x.first().map(|v| v.len()).unwrap_or(0);
        let n = x.len().max(1) as f64;
        let mut mean = vec![0f64; d];
        let mut sd = vec![0f64; d];
        for v in x {
            for k in 0..d {
                mean[k] += v[k] as f64 / n;
            }
        }
        for v in x {
            for k in 0..d {
                sd[k] += (v[k] as f64 - mean[k]).powi(2) / n;
            }
        }
        let sd: Vec<f64> = sd.iter().map(|s| s.sqrt().max(1e-9)).collect();
        let mut fit = Softmax {
            mean,
            sd,
            w: vec![0.0; classes * (d + 1)],
            classes,
            iterations: 0,
            grad_norm: f64::INFINITY,
        };
        let xs: Vec<Vec<f64>> = x.iter().map(|v| fit.standardise(v)).collect();
        let f = |w: &[f64]| objective(w, &xs, y, classes, l2);
        let (w, iterations, grad_norm) = lbfgs(&f, fit.w.clone());
        fit.w = w;
        fit.iterations = iterations;
        fit.grad_norm = grad_norm;
        fit
    }

    fn standardise(&self, v: &[f32]) -> Vec<f64> {
        (0..self.mean.len())
            .map(|k| (v[k] as f64 - self.mean[k]) / self.sd[k])
            .collect()
    }

    /// The most probable class of a raw (unstandardised) feature vector.
    pub fn predict(&self, v: &[f32]) -> usize {
        let z = logits(&self.w, &self.standardise(v), self.classes);
        (0..self.classes)
            .max_by(|&a, &b| z[a].total_cmp(&z[b]))
            .unwrap_or(0)
    }
}

fn logits(w: &[f64], x: &[f64], classes: usize) -> Vec<f64> {
    let d = x.len();
    (0..classes)
        .map(|c| {
            let row = &w[c * (d + 1)..(c + 1) * (d + 1)];
            row[d] + row[..d].iter().zip(x).map(|(a, b)| a * b).sum::<f64>()
        })
        .collect()
}

/// Mean cross-entropy + l2/2 ‖W‖² (biases unpenalised) and its gradient.
fn objective(w: &[f64], xs: &[Vec<f64>], ys: &[usize], classes: usize, l2: f64) -> (f64, Vec<f64>) {
    let n = xs.len().max(1) as f64;
    let d = xs.first().map(|v| v.len()).unwrap_or(0);
    let mut grad = vec![0f64; w.len()];
    let mut loss = 0.0;
    for (x, &y) in xs.iter().zip(ys) {
        let z = logits(w, x, classes);
        let m = z.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let e: Vec<f64> = z.iter().map(|v| (v - m).exp()).collect();
        let s: f64 = e.iter().sum();
        loss += (s.ln() + m - z[y]) / n;
        for c in 0..classes {
            let p = (e[c] / s - if c == y { 1.0 } else { 0.0 }) / n;
            let g = &mut grad[c * (d + 1)..(c + 1) * (d + 1)];
            for k in 0..d {
                g[k] += p * x[k];
            }
            g[d] += p;
        }
    }
    for c in 0..classes {
        for k in 0..d {
            let i = c * (d + 1) + k;
            loss += 0.5 * l2 * w[i] * w[i];
            grad[i] += l2 * w[i];
        }
    }
    (loss, grad)
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// A function's value and gradient.
type Objective<'a> = dyn Fn(&[f64]) -> (f64, Vec<f64>) + 'a;

/// L-BFGS (two-loop recursion, Armijo backtracking) from `w`; returns the
/// weights, the iterations taken and ‖∇f‖_∞ there.
fn lbfgs(f: &Objective, mut w: Vec<f64>) -> (Vec<f64>, usize, f64) {
    let (mut fx, mut g) = f(&w);
    let mut hist: VecDeque<(Vec<f64>, Vec<f64>, f64)> = VecDeque::new();
    let norm = |g: &[f64]| g.iter().fold(0f64, |m, v| m.max(v.abs()));
    let mut it = 0;
    while it < MAX_ITER && norm(&g) > GRAD_TOL {
        it += 1;
        let mut q = g.clone();
        let mut alpha = Vec::with_capacity(hist.len());
        for (s, y, rho) in hist.iter().rev() {
            let a = rho * dot(s, &q);
            q.iter_mut().zip(y).for_each(|(qi, yi)| *qi -= a * yi);
            alpha.push(a);
        }
        let gamma = match hist.back() {
            Some((s, y, _)) => dot(s, y) / dot(y, y),
            None => 1.0 / norm(&g).max(1.0),
        };
        q.iter_mut().for_each(|v| *v *= gamma);
        for ((s, y, rho), a) in hist.iter().zip(alpha.iter().rev()) {
            let b = rho * dot(y, &q);
            q.iter_mut().zip(s).for_each(|(qi, si)| *qi += (a - b) * si);
        }
        let mut dir: Vec<f64> = q.iter().map(|v| -v).collect();
        let mut slope = dot(&g, &dir);
        if slope >= 0.0 {
            hist.clear();
            dir = g.iter().map(|v| -v).collect();
            slope = dot(&g, &dir);
        }
        let mut step = 1.0;
        let (w_new, f_new, g_new) = loop {
            let cand: Vec<f64> = w.iter().zip(&dir).map(|(a, b)| a + step * b).collect();
            let (fc, gc) = f(&cand);
            if fc <= fx + 1e-4 * step * slope || step < 1e-12 {
                break (cand, fc, gc);
            }
            step *= 0.5;
        };
        let s: Vec<f64> = w_new.iter().zip(&w).map(|(a, b)| a - b).collect();
        let y: Vec<f64> = g_new.iter().zip(&g).map(|(a, b)| a - b).collect();
        let sy = dot(&s, &y);
        let stalled = f_new >= fx && step < 1e-12;
        (w, fx, g) = (w_new, f_new, g_new);
        if stalled {
            break;
        }
        if sy > 1e-12 {
            hist.push_back((s, y, 1.0 / sy));
            if hist.len() > MEMORY {
                hist.pop_front();
            }
        }
    }
    let gn = norm(&g);
    (w, it, gn)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    /// Two classes, unit-covariance Gaussians at ±μ·e₁ in 5 dimensions.
    fn blobs(n: usize, mu: f64, seed: u64) -> (Vec<Vec<f32>>, Vec<usize>) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|i| {
                let y = i % 2;
                let v = (0..5)
                    .map(|k| {
                        let e: f64 = StandardNormal.sample(&mut rng);
                        let m = if k == 0 {
                            mu * (2.0 * y as f64 - 1.0)
                        } else {
                            0.0
                        };
                        (m + e) as f32
                    })
                    .collect();
                (v, y)
            })
            .unzip()
    }

    #[test]
    fn the_gradient_matches_finite_differences() {
        let (x, y) = blobs(60, 0.7, 1);
        let xs: Vec<Vec<f64>> = x
            .iter()
            .map(|v| v.iter().map(|&a| a as f64).collect())
            .collect();
        let w: Vec<f64> = (0..3 * 6)
            .map(|i| ((i * 7 % 11) as f64 - 5.0) / 10.0)
            .collect();
        let y3: Vec<usize> = y.iter().enumerate().map(|(i, &c)| (c + i) % 3).collect();
        let (_, g) = objective(&w, &xs, &y3, 3, 0.1);
        let h = 1e-6;
        for i in 0..w.len() {
            let (mut a, mut b) = (w.clone(), w.clone());
            a[i] += h;
            b[i] -= h;
            let fd =
                (objective(&a, &xs, &y3, 3, 0.1).0 - objective(&b, &xs, &y3, 3, 0.1).0) / (2.0 * h);
            assert!((fd - g[i]).abs() < 1e-7, "component {i}: {fd} vs {}", g[i]);
        }
    }

    #[test]
    fn it_converges_and_reaches_the_bayes_accuracy() {
        // The Bayes rule for these blobs is linear (the sign of x₁) with
        // accuracy Φ(μ); μ = 1: 0.8413. 4,000 test points: SE ≈ 0.006.
        let (x, y) = blobs(4000, 1.0, 2);
        let (tx, ty) = blobs(4000, 1.0, 3);
        let fit = Softmax::fit(&x, &y, 2, L2);
        assert!(fit.grad_norm <= GRAD_TOL, "‖g‖ {}", fit.grad_norm);
        assert!(fit.iterations < MAX_ITER, "{}", fit.iterations);
        let acc = linear_classifier(&x, &y, &tx, &ty, 2);
        assert!((acc - 0.8413).abs() < 0.02, "accuracy {acc}");
    }

    #[test]
    fn ten_separable_classes_are_all_found() {
        // Class c at 6·e_c in 10 dimensions, unit noise: nearly separable.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let mut make = |n: usize| -> (Vec<Vec<f32>>, Vec<usize>) {
            (0..n)
                .map(|i| {
                    let c = i % 10;
                    let v = (0..10)
                        .map(|k| {
                            let e: f64 = StandardNormal.sample(&mut rng);
                            (if k == c { 6.0 } else { 0.0 } + e) as f32
                        })
                        .collect();
                    (v, c)
                })
                .unzip()
        };
        let (x, y) = make(2000);
        let (tx, ty) = make(2000);
        let acc = linear_classifier(&x, &y, &tx, &ty, 10);
        assert!(acc > 0.995, "accuracy {acc}");
    }
}

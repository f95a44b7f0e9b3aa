//! Plausible phenotypes (FORWARD.md appendix B, after anny's
//! `SimpleShapeDistribution`, calibrated on WHO height-for-age data):
//! age in years ~ U(0, 90) mapped to anny's age axis, gender ~ U(0, 1),
//! height / weight / muscle each ~ Beta(α(age), β(age)) with α, β
//! interpolated over age anchors (boys' table when gender ≤ 0.5, girls'
//! otherwise), proportions ~ U(0, 1).

use rand::Rng;
use rand_distr::{Beta, Distribution};

use super::Phenotype;

const YEARS: [f64; 8] = [0.0, 1.0, 4.0, 11.0, 16.0, 18.0, 64.0, 110.0];
const AGE_AXIS: [f64; 8] = [0.0, 0.05, 0.215, 0.415, 0.67, 0.77, 0.83, 1.0];
const HEIGHT_AGES: [f64; 5] = [0.0, 0.05, 0.215, 0.415, 0.67];

struct Table {
    alpha: &'static [f64],
    beta: &'static [f64],
}

const HEIGHT_BOYS: Table = Table {
    alpha: &[21.596, 51.978, 22.147, 13.405, 16.496],
    beta: &[58.601, 57.360, 45.859, 22.105, 25.656],
};
const HEIGHT_GIRLS: Table = Table {
    alpha: &[29.521, 66.282, 31.816, 21.264, 13.684],
    beta: &[96.722, 74.540, 59.491, 23.975, 25.748],
};
const WEIGHT_BOYS: Table = Table {
    alpha: &[1.513, 0.273, 0.905, 0.306, 0.234, 0.702, 0.314, 0.251],
    beta: &[0.949, 0.009, 1.203, 0.983, 0.684, 1.237, 0.221, 0.174],
};
const WEIGHT_GIRLS: Table = Table {
    alpha: &[1.560, 0.319, 2.273, 0.703, 0.723, 0.881, 1.892, 1.902],
    beta: &[0.901, 0.011, 0.920, 0.602, 0.557, 0.626, 0.700, 0.681],
};
const MUSCLE_BOYS: Table = Table {
    alpha: &[1.306, 0.010, 0.913, 0.555, 0.627, 0.608, 1.460, 0.980],
    beta: &[1.037, 0.293, 0.984, 2.342, 0.715, 1.192, 1.630, 0.810],
};
const MUSCLE_GIRLS: Table = Table {
    alpha: &[1.000, 0.014, 1.129, 0.512, 0.626, 0.574, 0.460, 0.531],
    beta: &[1.005, 0.395, 0.953, 0.559, 0.643, 0.739, 1.997, 2.278],
};

/// Piecewise-linear interpolation over increasing `xs`, clamped at the ends.
fn interp(x: f64, xs: &[f64], ys: &[f64]) -> f64 {
    if x <= xs[0] {
        return ys[0];
    }
    for i in 1..xs.len() {
        if x <= xs[i] {
            let t = (x - xs[i - 1]) / (xs[i] - xs[i - 1]);
            return ys[i - 1] + t * (ys[i] - ys[i - 1]);
        }
    }
    ys[ys.len() - 1]
}

fn draw_beta<R: Rng + ?Sized>(rng: &mut R, age: f64, ages: &[f64], t: &Table) -> f64 {
    let a = interp(age, ages, t.alpha).max(1e-3);
    let b = interp(age, ages, t.beta).max(1e-3);
    match Beta::new(a, b) {
        Ok(d) => d.sample(rng).clamp(0.0, 1.0),
        Err(_) => 0.5,
    }
}

/// Draws a plausible adult-or-child phenotype. `min_years` restricts the
/// age (e.g. 16 for adults only, whose bodies a scanner booth sees).
pub fn sample_phenotype<R: Rng + ?Sized>(rng: &mut R, min_years: f64) -> Phenotype {
    let years = rng.random_range(min_years.clamp(0.0, 89.0)..90.0);
    let age = interp(years, &YEARS, &AGE_AXIS);
    let gender: f64 = rng.random();
    let girl = gender > 0.5;
    let pick = |boys, girls| if girl { girls } else { boys };
    let height = draw_beta(rng, age, &HEIGHT_AGES, pick(&HEIGHT_BOYS, &HEIGHT_GIRLS));
    let weight = draw_beta(rng, age, &AGE_AXIS, pick(&WEIGHT_BOYS, &WEIGHT_GIRLS));
    let muscle = draw_beta(rng, age, &AGE_AXIS, pick(&MUSCLE_BOYS, &MUSCLE_GIRLS));
    let proportions: f64 = rng.random();
    [gender, age, muscle, weight, height, proportions]
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn adult_heights_follow_the_calibration() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let n = 4000;
        let samples: Vec<Phenotype> = (0..n).map(|_| sample_phenotype(&mut rng, 20.0)).collect();
        assert!(samples
            .iter()
            .all(|p| p.iter().all(|v| (0.0..=1.0).contains(v))));
        // Adults: height ~ Beta(16.5, 25.7) (boys), mean 0.39; girls mean 0.35.
        let mean = |girls: bool| {
            let v: Vec<f64> = samples
                .iter()
                .filter(|p| (p[0] > 0.5) == girls)
                .map(|p| p[4])
                .collect();
            v.iter().sum::<f64>() / v.len() as f64
        };
        assert!((mean(false) - 0.391).abs() < 0.01, "{}", mean(false));
        assert!((mean(true) - 0.347).abs() < 0.01, "{}", mean(true));
        assert!((interp(30.0, &YEARS, &AGE_AXIS) - (0.77 + 12.0 / 46.0 * 0.06)).abs() < 1e-12);
    }
}

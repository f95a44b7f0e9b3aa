//! The GDVAE's training inputs: the frozen AE's codes of (augmented)
//! shapes with their spectra (area-scaled or metric, `vae.spectrum_units`) as targets, and minibatches of
//! them as tensors. Shared by the training loop (`vae`) and the held-out
//! validation (`validation`), which therefore do not import each other.

use std::sync::atomic::{AtomicBool, Ordering};

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::error::Result;
use crate::model::Encoder;
use crate::train::ae::{augmented_clouds, cloud_tensor, floats};
use crate::train::config::{SpectrumUnits, TrainConfig};
use crate::train::dataset::ShapeRecord;
use crate::train::nets::Autoencoder;
use crate::train::samples::Sample;

/// AE codes of shapes with their spectral targets.
#[derive(Debug, Clone, Default)]
pub struct CodeSet {
    /// Quaternions, 4 per code.
    pub r: Vec<f32>,
    /// X, `latent` per code.
    pub x: Vec<f32>,
    /// λ·A targets, `spectrum_len` per code.
    pub spectrum: Vec<f32>,
    /// The pose teacher's z_E of the same input (`vae.pose_teacher`),
    /// `z_e` per code; empty without a teacher.
    pub pose: Vec<f32>,
    /// Codes.
    pub len: usize,
}

/// Encodes `samples` `copies` times each with the AE (augmented), keeping
/// the first `n_lambda` eigenvalues (`vae.spectrum_units`) as targets, and
/// with a `teacher` its z_E of each same augmented input
/// ([`CodeSet::pose`]). With `stop`, the flag is looked at before every
/// chunk of 64 shapes and a set flag returns `None` (a re-encode of a large
/// set under load takes minutes: Ctrl-C should not wait for it).
///
/// # Errors
/// When a shape has fewer eigenvalues than asked, or cannot be normalised,
/// or the teacher fails.
#[allow(clippy::too_many_arguments)] // the augmentation's settings, each named at the call
pub fn encode_codes(
    ae: &Autoencoder,
    samples: &[Sample],
    cfg: &TrainConfig,
    copies: usize,
    max_deg: f64,
    seed: u64,
    teacher: Option<&Encoder>,
    stop: Option<&AtomicBool>,
    device: &Device,
) -> Result<Option<CodeSet>> {
    let plain = device.clone().inner();
    let valid = ae.valid();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n_l = cfg.vae.spectrum_len;
    let mut set = CodeSet::default();
    for _ in 0..copies {
        for chunk in samples.chunks(64) {
            if stop.is_some_and(|s| s.load(Ordering::Relaxed)) {
                return Ok(None);
            }
            let refs: Vec<&Sample> = chunk.iter().collect();
            let clouds = augmented_clouds(
                &refs,
                cfg.ae.input_points,
                max_deg,
                cfg.ae.normalization,
                &mut rng,
            )?;
            if let Some(t) = teacher {
                let inputs: Vec<&[[f32; 3]]> = clouds.iter().map(Vec::as_slice).collect();
                for c in t.encode_batch(&inputs)? {
                    set.pose.extend(c.z_e);
                }
            }
            let (r, code) = valid.encoder.forward(cloud_tensor(&clouds, &plain));
            set.r.extend(floats(r)?);
            set.x.extend(floats(code)?);
            for s in chunk {
                set.spectrum
                    .extend(spectrum_target(&s.record, n_l, cfg.vae.spectrum_units)?);
            }
            set.len += chunk.len();
        }
    }
    Ok(Some(set))
}

/// The first `n_l` eigenvalues of a shape as z_I's target, in `units`.
///
/// # Errors
/// When the record holds fewer than `n_l` eigenvalues.
pub fn spectrum_target(record: &ShapeRecord, n_l: usize, units: SpectrumUnits) -> Result<Vec<f32>> {
    let per_unit = match units {
        SpectrumUnits::Area => record.area,
        SpectrumUnits::Metric => 1.0,
    };
    Ok(record
        .first_eigenvalues(n_l)?
        .iter()
        .map(|l| (l * per_unit) as f32)
        .collect())
}

/// An epoch's order of the codes of [`encode_codes`] (copy-major: code
/// `c · shapes + s` is copy `c` of shape `s`) as pairs for view
/// consistency: entries `2k` and `2k + 1` are two different copies of one
/// shape, every code appears once, and the pairs come in random order
/// (each shape's copies shuffled, then paired). `copies` must be even.
pub(crate) fn paired_order(shapes: usize, copies: usize, rng: &mut impl rand::Rng) -> Vec<usize> {
    use rand::seq::SliceRandom;
    let mut pairs: Vec<[usize; 2]> = Vec::with_capacity(shapes * copies / 2);
    let mut mine: Vec<usize> = Vec::with_capacity(copies);
    for s in 0..shapes {
        mine.clear();
        mine.extend((0..copies).map(|c| c * shapes + s));
        mine.shuffle(rng);
        pairs.extend(mine.chunks_exact(2).map(|p| [p[0], p[1]]));
    }
    pairs.shuffle(rng);
    pairs.into_iter().flatten().collect()
}

fn rows(idx: &[usize], width: usize, data: &[f32], device: &Device) -> Tensor<2> {
    let mut v = Vec::with_capacity(idx.len() * width);
    for &i in idx {
        v.extend_from_slice(&data[i * width..(i + 1) * width]);
    }
    Tensor::from_data(TensorData::new(v, [idx.len(), width]), device)
}

/// The pose teacher's z_E of the codes `idx` (`[B, z_e]`); `None` without
/// a teacher.
pub(crate) fn pose_batch(
    set: &CodeSet,
    idx: &[usize],
    cfg: &TrainConfig,
    d: &Device,
) -> Option<Tensor<2>> {
    (!set.pose.is_empty()).then(|| rows(idx, cfg.arch.z_e, &set.pose, d))
}

pub(crate) fn batch(set: &CodeSet, idx: &[usize], cfg: &TrainConfig, d: &Device) -> [Tensor<2>; 3] {
    [
        rows(idx, 4, &set.r, d),
        rows(idx, cfg.arch.latent, &set.x, d),
        rows(idx, cfg.vae.spectrum_len, &set.spectrum, d),
    ]
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// Every code once; each pair two different copies of one shape; the
    /// pairs not in shape order.
    #[test]
    fn paired_order_pairs_copies_of_one_shape() {
        let (shapes, copies) = (37, 4);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let o = paired_order(shapes, copies, &mut rng);
        let mut seen = o.clone();
        seen.sort_unstable();
        assert_eq!(seen, (0..shapes * copies).collect::<Vec<_>>());
        for p in o.chunks_exact(2) {
            assert_eq!(p[0] % shapes, p[1] % shapes, "{p:?}");
            assert_ne!(p[0], p[1]);
        }
        let firsts: Vec<usize> = o.chunks_exact(2).map(|p| p[0] % shapes).collect();
        assert!(firsts.windows(2).any(|w| w[0] > w[1]), "shuffled");
    }

    /// A training-split body record with only an area and a spectrum.
    fn record(id: usize, area: f64, spectrum: &[f64]) -> ShapeRecord {
        serde_json::from_value(serde_json::json!({
            "id": id, "split": "train", "label": "body", "sample_seed": 0,
            "vertices": 0, "area": area, "spectrum": spectrum
        }))
        .unwrap()
    }

    #[test]
    fn spectrum_targets_scale_by_area_or_stay_metric() {
        let record = record(7, 2.0, &[0.5, 1.5, 4.0]);
        let area = spectrum_target(&record, 2, SpectrumUnits::Area).unwrap();
        assert_eq!(area, vec![1.0, 3.0]);
        let metric = spectrum_target(&record, 3, SpectrumUnits::Metric).unwrap();
        assert_eq!(metric, vec![0.5, 1.5, 4.0]);
        let e = spectrum_target(&record, 4, SpectrumUnits::Area).unwrap_err();
        assert!(e.to_string().contains("shape 7 has 3"), "{e}");
    }

    /// A set stop flag ends the encoding before its next chunk (the
    /// training loop then stops at once instead of after minutes of
    /// re-encoding); an unset one encodes every shape of every copy.
    #[test]
    fn a_stop_request_ends_the_encoding() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let cfg = TrainConfig::load(&root.join("configs/small-views-booth.toml")).unwrap();
        let device = Device::flex();
        let ae = Autoencoder::new(&cfg.arch, cfg.ae.batch_norm, None, &device);
        let spectrum: Vec<f64> = (1..=cfg.vae.spectrum_len + 1).map(|i| i as f64).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let samples: Vec<Sample> = (0..70)
            .map(|id| Sample {
                record: record(id, 1.5, &spectrum),
                points: (0..cfg.ae.input_points * 2)
                    .map(|_| {
                        use rand::Rng;
                        [
                            rng.random_range(-0.3..0.3),
                            rng.random_range(-0.3..0.3),
                            rng.random_range(0.0..1.7),
                        ]
                    })
                    .collect(),
                views: Vec::new(),
            })
            .collect();
        let encode = |stop: Option<&AtomicBool>| {
            encode_codes(&ae, &samples, &cfg, 2, 10.0, 9, None, stop, &device).unwrap()
        };
        let all = encode(Some(&AtomicBool::new(false))).unwrap();
        assert_eq!(all.len, 140);
        assert_eq!(all.x.len(), 140 * cfg.arch.latent);
        assert_eq!(all.spectrum.len(), 140 * cfg.vae.spectrum_len);
        assert_eq!(
            encode(None).unwrap().x,
            all.x,
            "the flag changes nothing else"
        );
        assert!(encode(Some(&AtomicBool::new(true))).is_none());
    }
}

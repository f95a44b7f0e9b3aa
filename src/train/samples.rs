//! Training samples: each dataset shape's N_T surface points held in
//! memory, and the paper's augmentation (a random N_S-point subset, a random
//! rotation about the height axis, then the model's own normalisation —
//! the same steps the runtime applies before encoding).

use rand::seq::index::sample as sample_indices;
use rand::Rng;

use crate::cloud::PointCloud;
use crate::error::Result;
use crate::preprocess::{normalize, Centering};
use crate::train::dataset::{Dataset, ShapeRecord, ShapeSource, Split};

/// The height axis of the training shapes (Anny bodies stand along +z;
/// digits are height fields along z).
pub const HEIGHT_AXIS: usize = 2;

/// One shape's surface points and its ground truth.
#[derive(Debug, Clone)]
pub struct Sample {
    /// Dataset record (phenotype, pose, digit, spectrum, ...).
    pub record: ShapeRecord,
    /// N_T surface points (metres, dataset frame).
    pub points: Vec<[f32; 3]>,
}

/// Loads `split` of a dataset with `n_t` surface points per shape, at most
/// `limit` shapes (in dataset order), showing progress.
///
/// # Errors
/// When the dataset's source or a shape cannot be regenerated.
pub fn load_samples(
    data: &Dataset,
    split: Split,
    n_t: usize,
    limit: Option<usize>,
    progress: bool,
) -> Result<Vec<Sample>> {
    let source = ShapeSource::open(&data.manifest, None)?;
    let records: Vec<&ShapeRecord> = data
        .split(split)
        .take(limit.unwrap_or(usize::MAX))
        .collect();
    let bar = crate::train::progress::bar(records.len() as u64, "sampling shapes", progress);
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let chunk = records.len().div_ceil(threads.max(1)).max(1);
    let parts: Vec<Result<Vec<Sample>>> = std::thread::scope(|s| {
        let handles: Vec<_> = records
            .chunks(chunk)
            .map(|part| {
                let (source, bar) = (&source, &bar);
                s.spawn(move || {
                    part.iter()
                        .map(|rec| {
                            let c = source.surface_points(rec, n_t)?;
                            bar.inc(1);
                            Ok(Sample {
                                record: (*rec).clone(),
                                points: c.points,
                            })
                        })
                        .collect::<Result<Vec<_>>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join().unwrap_or_else(|_| {
                    Err(crate::Error::invalid(
                        "samples",
                        "a sampling thread panicked",
                    ))
                })
            })
            .collect()
    });
    bar.finish_and_clear();
    let mut out = Vec::with_capacity(records.len());
    for p in parts {
        out.extend(p?);
    }
    Ok(out)
}

/// Rotates points about the height axis by `angle` radians.
pub fn rotate_about_height(points: &mut [[f32; 3]], angle: f64) {
    let (s, c) = (angle.sin() as f32, angle.cos() as f32);
    let (a, b) = match HEIGHT_AXIS {
        0 => (1, 2),
        1 => (2, 0),
        _ => (0, 1),
    };
    for p in points {
        let (u, v) = (p[a], p[b]);
        p[a] = c * u - s * v;
        p[b] = s * u + c * v;
    }
}

/// One augmented network input: `n_s` random points of `sample`, rotated by
/// a uniform angle in `±max_deg` about the height axis, normalised.
///
/// # Errors
/// When the subset cannot be normalised (all points coincide).
pub fn augmented_input<R: Rng>(
    sample: &Sample,
    n_s: usize,
    max_deg: f64,
    centering: Centering,
    rng: &mut R,
) -> Result<Vec<[f32; 3]>> {
    Ok(augmented_pair(sample, n_s, 0, max_deg, centering, rng)?.0)
}

fn random_subset<R: Rng>(points: &[[f32; 3]], n: usize, rng: &mut R) -> Vec<[f32; 3]> {
    if n >= points.len() {
        points.to_vec()
    } else {
        sample_indices(rng, points.len(), n)
            .into_iter()
            .map(|i| points[i])
            .collect()
    }
}

/// Points of one cloud.
pub type Points = Vec<[f32; 3]>;

/// An augmented input and its reconstruction target. With `n_target = 0`
/// the target is the input itself (and the random draws are exactly
/// [`augmented_input`]'s); otherwise it is an independent `n_target`-point
/// subset of the same shape, rotated by the same angle and mapped by the
/// input's normalising similarity, so both lie in the frame the network sees.
///
/// # Errors
/// When the subset cannot be normalised (all points coincide).
pub fn augmented_pair<R: Rng>(
    sample: &Sample,
    n_s: usize,
    n_target: usize,
    max_deg: f64,
    centering: Centering,
    rng: &mut R,
) -> Result<(Points, Option<Points>)> {
    let mut pts = random_subset(&sample.points, n_s, rng);
    let angle = if max_deg > 0.0 {
        let a = rng.random_range(-max_deg..=max_deg).to_radians();
        rotate_about_height(&mut pts, a);
        Some(a)
    } else {
        None
    };
    let (c, sim) = normalize(&PointCloud::from_points(pts), centering)?;
    if n_target == 0 {
        return Ok((c.points, None));
    }
    let mut target = random_subset(&sample.points, n_target, rng);
    if let Some(a) = angle {
        rotate_about_height(&mut target, a);
    }
    let target = target.into_iter().map(|p| sim.apply(p)).collect();
    Ok((c.points, Some(target)))
}

/// Flattens clouds of equal size into `[B * N * 3]`.
pub fn flatten(clouds: &[Vec<[f32; 3]>]) -> Vec<f32> {
    clouds.iter().flatten().flatten().copied().collect()
}

//! Training samples: each dataset shape's N_T surface points held in
//! memory, and the paper's augmentation (a random N_S-point subset, a random
//! rotation about the height axis, then the model's own normalisation —
//! the same steps the runtime applies before encoding).

use rand::seq::index::sample as sample_indices;
use rand::Rng;

use crate::cloud::{PointCloud, TriangleMesh};
use crate::error::Result;
use crate::preprocess::{normalize, Centering};
use crate::train::dataset::{surface_points_of, Dataset, ShapeRecord, ShapeSource, Split};
use crate::train::views::ViewsConfig;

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
    /// Virtual scans of the shape (world frame, metres; #13), when the
    /// run trains on views: an input is then drawn from one of them.
    pub views: Vec<Vec<[f32; 3]>>,
}

/// The seed of everything random about the held-out validation set — its
/// rendered views, the input subsets and rotations its codes are drawn
/// with, the noise of the exact HFVAE terms — the same for every run and
/// every `seed`, so that held-out figures of differently seeded runs are
/// measured on one set and `scantag train pick` compares models, not
/// validation sets. (Until session 24 these were seeded by the run's own
/// seed: each seed had its own validation set, the same in every recipe,
/// and `pick` ranked seeds 0, 1, 2 in that order for four recipes running.)
/// The model card records it (`metrics.validation_seed`).
pub const VALIDATION_SEED: u64 = 0x5641_4c49_4441_5445;

/// The held-out validation shapes of `split` (those after its training
/// shapes) with `n_t` surface points each, their views (when the run
/// trains on views) drawn with [`VALIDATION_SEED`], whatever the run's
/// own seed, each in its body's own pose: both levels validate on exactly
/// these.
///
/// # Errors
/// As [`load_samples`].
pub fn validation_samples(
    data: &Dataset,
    split: &TrainingSplit,
    n_t: usize,
    views: Option<&ViewsConfig>,
) -> Result<Vec<Sample>> {
    // Every view in its body's own pose: the ground truth is the record's.
    let own = views.map(ViewsConfig::own_pose);
    held_out(data, split, n_t, own.as_ref().map(|v| (v, VALIDATION_SEED)))
}

/// The validation shapes of `split` (after its training shapes), views as given.
fn held_out(
    data: &Dataset,
    split: &TrainingSplit,
    n_t: usize,
    views: Option<(&ViewsConfig, u64)>,
) -> Result<Vec<Sample>> {
    let (skip, n) = (split.train, Some(split.validation));
    load_samples(data, Split::Train, n_t, skip, n, views, false)
}

/// The held-out validation shapes of `split` once more, each with one view
/// in *another* held-out body's pose (its phenotype kept; `views` with
/// `per_body = 1`, `repose = 1`, its own fixed seed): the second encoding
/// of `val_view_consistency` and `val_view_top1`, so they ask whether one
/// view names its body in a pose it was not enrolled in, as the gallery
/// does (session 33; session 32's logs paired two views in one pose).
///
/// # Errors
/// As [`load_samples`].
pub fn cross_pose_validation_samples(
    data: &Dataset,
    split: &TrainingSplit,
    n_t: usize,
    views: &ViewsConfig,
) -> Result<Vec<Sample>> {
    let one = ViewsConfig {
        per_body: 1,
        repose: 1.0,
        ..views.clone()
    };
    held_out(data, split, n_t, Some((&one, VALIDATION_SEED ^ 0x7e58)))
}

/// Which shapes of a dataset's training split each level uses: the first
/// `train` are trained on (both levels), the next `validation` are held
/// out for per-epoch validation (the AE's held-out Chamfer and spectral
/// error, the GDVAE's held-out `l_v`), and neither level trains on them.
/// The test split is left to `scantag eval`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrainingSplit {
    /// Shapes trained on: `ae.max_shapes`, capped so the validation fits.
    pub train: usize,
    /// Shapes after them held out: `vae.validation_shapes`.
    pub validation: usize,
}

impl TrainingSplit {
    /// Divides a training split of `available` shapes.
    ///
    /// # Errors
    /// When holding out `validation` shapes leaves none to train on.
    pub fn of(available: usize, max_shapes: Option<usize>, validation: usize) -> Result<Self> {
        let room = available.saturating_sub(validation);
        if room == 0 {
            return Err(crate::Error::invalid(
                "vae.validation_shapes",
                format!(
                    "{validation} held out of {available} training shapes leaves none to train on"
                ),
            ));
        }
        Ok(TrainingSplit {
            train: max_shapes.unwrap_or(usize::MAX).min(room),
            validation,
        })
    }

    /// Of `data`'s training split.
    ///
    /// # Errors
    /// As [`TrainingSplit::of`].
    pub fn of_dataset(
        data: &Dataset,
        max_shapes: Option<usize>,
        validation: usize,
    ) -> Result<Self> {
        let available = data.split(Split::Train).count();
        let split = Self::of(available, max_shapes, validation)?;
        if data.manifest.digits_in_class_order() && (split.train < available || validation > 0) {
            return Err(crate::Error::invalid(
                "data",
                format!(
                    "this digits dataset is in class order (made before session 18): the first \
                     {} training digits are the low classes only and the held-out ones the high; \
                     regenerate it with `scantag data digits`",
                    split.train
                ),
            ));
        }
        Ok(split)
    }
}

/// Which shapes an evaluation scores: the test split (what a report
/// quotes), or the training split's last shapes, held out from training,
/// for comparing settings without looking at the test split.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scored {
    /// Up to this many shapes of the test split.
    Test(usize),
    /// The last this many shapes of the training split (a run's held-out
    /// validation shapes when they are the split's last:
    /// `ae.max_shapes + vae.validation_shapes` = the training split).
    Validation(usize),
}

impl Scored {
    /// The split, the shapes skipped in it and the shapes taken.
    pub fn selection(self, data: &Dataset) -> (Split, usize, usize) {
        match self {
            Scored::Test(n) => (Split::Test, 0, n),
            Scored::Validation(n) => {
                let available = data.split(Split::Train).count();
                let n = n.min(available);
                (Split::Train, available - n, n)
            }
        }
    }

    /// `test` or `validation`.
    pub fn name(self) -> &'static str {
        match self {
            Scored::Test(_) => "test",
            Scored::Validation(_) => "validation",
        }
    }
}

/// Loads `split` of a dataset with `n_t` surface points per shape, at most
/// `limit` shapes after the first `skip` (in dataset order), on all cores,
/// showing progress.
/// With `views = Some((cfg, seed))` each shape also gets `cfg.per_body`
/// virtual scans of the same regenerated mesh (see [`crate::train::views`]),
/// deterministic from `seed` and the shape id; a shape no view sees keeps
/// its whole-body points as input.
///
/// # Errors
/// When the dataset's source or a shape cannot be regenerated, or a view
/// cannot be preprocessed.
pub fn load_samples(
    data: &Dataset,
    split: Split,
    n_t: usize,
    skip: usize,
    limit: Option<usize>,
    views: Option<(&ViewsConfig, u64)>,
    progress: bool,
) -> Result<Vec<Sample>> {
    let source = ShapeSource::open(&data.manifest, None)?;
    let records: Vec<&ShapeRecord> = data
        .split(split)
        .skip(skip)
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
            .enumerate()
            .map(|(ci, part)| {
                let (source, bar, records) = (&source, &bar, &records);
                s.spawn(move || {
                    part.iter()
                        .enumerate()
                        .map(|(k, rec)| {
                            let mesh = source.mesh(rec)?;
                            let c = surface_points_of(&mesh, rec, n_t)?;
                            let views = match views {
                                Some((cfg, seed)) => render_views(
                                    cfg,
                                    source,
                                    &mesh,
                                    records,
                                    ci * chunk + k,
                                    seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
                                        .wrapping_add(rec.id as u64),
                                )?,
                                None => Vec::new(),
                            };
                            bar.inc(1);
                            Ok(Sample {
                                record: (*rec).clone(),
                                points: c.points,
                                views,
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

/// The views of `records[at]` (whose own mesh is `mesh`): the reposed
/// ones ([`ViewsConfig::repose`]) take the pose of other bodies of
/// `records`, its phenotype kept.
fn render_views(
    cfg: &ViewsConfig,
    source: &ShapeSource,
    mesh: &TriangleMesh,
    records: &[&ShapeRecord],
    at: usize,
    seed: u64,
) -> Result<Vec<Vec<[f32; 3]>>> {
    let mut reposed = Vec::new();
    for j in cfg.pose_donors(at, records.len(), seed) {
        let mut other = records[at].clone();
        other.pose.clone_from(&records[j].pose);
        reposed.push(source.mesh(&other)?);
    }
    let own = cfg.per_body - reposed.len();
    let meshes: Vec<&TriangleMesh> = std::iter::repeat_n(mesh, own).chain(&reposed).collect();
    cfg.render_each(&meshes, seed)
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
/// A sample with views takes its input from one of them (drawn at random);
/// its target with `n_target > 0` is still the whole body's surface
/// (completion: a view in, the body out).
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
    let a = augmented_example(sample, n_s, n_target, 0, max_deg, centering, rng)?;
    Ok((a.input, a.target))
}

/// One augmented training example ([`augmented_example`]).
#[derive(Debug, Clone)]
pub struct Augmented {
    /// What the encoder sees: `n_s` points of the body or of one view.
    pub input: Points,
    /// The reconstruction target in the input's frame (`n_target > 0`).
    pub target: Option<Points>,
    /// The whole body as a whole-body AE sees it in its own training
    /// (`n_whole > 0`): `n_whole` surface points, the input's rotation, then
    /// normalised on their own (not with the input's similarity). The
    /// distillation teacher's input (`ae.distill`, #13).
    pub whole: Option<Points>,
}

/// [`augmented_pair`] plus, with `n_whole > 0`, the whole body normalised on
/// its own ([`Augmented::whole`]), drawn after the pair so that the pair's
/// random draws do not depend on `n_whole`.
///
/// # Errors
/// When a subset cannot be normalised (all points coincide).
pub fn augmented_example<R: Rng>(
    sample: &Sample,
    n_s: usize,
    n_target: usize,
    n_whole: usize,
    max_deg: f64,
    centering: Centering,
    rng: &mut R,
) -> Result<Augmented> {
    let source = if sample.views.is_empty() {
        &sample.points
    } else {
        &sample.views[rng.random_range(0..sample.views.len())]
    };
    let mut pts = random_subset(source, n_s, rng);
    let angle = if max_deg > 0.0 {
        let a = rng.random_range(-max_deg..=max_deg).to_radians();
        rotate_about_height(&mut pts, a);
        Some(a)
    } else {
        None
    };
    let (c, sim) = normalize(&PointCloud::from_points(pts), centering)?;
    // Another subset of the whole body, turned by the input's angle.
    let mut body_subset = |n: usize| {
        let mut b = random_subset(&sample.points, n, rng);
        if let Some(a) = angle {
            rotate_about_height(&mut b, a);
        }
        b
    };
    let target = (n_target > 0).then(|| {
        body_subset(n_target)
            .into_iter()
            .map(|p| sim.apply(p))
            .collect()
    });
    let whole = match n_whole {
        0 => None,
        n => Some(
            normalize(&PointCloud::from_points(body_subset(n)), centering)?
                .0
                .points,
        ),
    };
    Ok(Augmented {
        input: c.points,
        target,
        whole,
    })
}

/// Flattens clouds of equal size into `[B * N * 3]`.
pub fn flatten(clouds: &[Vec<[f32; 3]>]) -> Vec<f32> {
    clouds.iter().flatten().flatten().copied().collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn sample() -> Sample {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let points = (0..300)
            .map(|_| {
                [
                    rng.random_range(-0.3f32..0.3),
                    rng.random_range(-0.2f32..0.2),
                    rng.random_range(0.0f32..1.8),
                ]
            })
            .collect();
        Sample {
            record: serde_json::from_value(serde_json::json!({
                "id": 0, "split": "train", "label": "box", "sample_seed": 0,
                "vertices": 0, "area": 1.0, "spectrum": []
            }))
            .unwrap(),
            points,
            views: Vec::new(),
        }
    }

    /// With views, the input comes from a view (here a segment on the x
    /// axis: every input point has y = z = 0 after centring) and a
    /// completion target from the whole body (the box: most points off it).
    #[test]
    fn the_validation_shapes_follow_the_training_shapes_and_never_overlap() {
        let s = TrainingSplit::of(9000, Some(4000), 500).unwrap();
        assert_eq!((s.train, s.validation), (4000, 500));
        // No cap: everything but the held-out tail is trained on.
        let s = TrainingSplit::of(9000, None, 500).unwrap();
        assert_eq!((s.train, s.validation), (8500, 500));
        // A cap beyond the data shrinks so the validation still fits.
        let s = TrainingSplit::of(4200, Some(4000), 500).unwrap();
        assert_eq!((s.train, s.validation), (3700, 500));
        assert!(TrainingSplit::of(500, Some(4000), 500).is_err());
        assert_eq!(TrainingSplit::of(10, None, 0).unwrap().train, 10);
    }

    #[test]
    fn views_feed_the_input_and_the_body_the_target() {
        let mut s = sample();
        s.views = vec![(0..100).map(|i| [i as f32 / 100.0, 0.0, 0.0]).collect()];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let (x, t) = augmented_pair(&s, 32, 64, 0.0, Centering::CentroidMetric, &mut rng).unwrap();
        assert!(
            x.iter().all(|p| p[1].abs() < 1e-6 && p[2].abs() < 1e-6),
            "{x:?}"
        );
        let off = t.unwrap().iter().filter(|p| p[2].abs() > 0.05).count();
        assert!(off > 50, "{off} of 64 target points off the view");
    }

    #[test]
    fn target_lies_in_the_inputs_frame() {
        let s = sample();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        // The whole shape as both input and target, rotated: the target must
        // be the input's points in the input's normalised frame, whatever
        // order the subset drew them in.
        let (x, t) = augmented_pair(&s, 300, 300, 30.0, Centering::Centroid, &mut rng).unwrap();
        let t = t.unwrap();
        let key =
            |p: &[f32; 3]| (p[0] * 1e4).round() as i64 * 1_000_003 + (p[2] * 1e4).round() as i64;
        let mut a: Vec<i64> = x.iter().map(key).collect();
        let mut b: Vec<i64> = t.iter().map(key).collect();
        a.sort_unstable();
        b.sort_unstable();
        assert_eq!(a, b);
        // n_target = 0: exactly augmented_input's draws, no target.
        let mut r1 = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let mut r2 = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let (x1, none) = augmented_pair(&s, 64, 0, 30.0, Centering::Centroid, &mut r1).unwrap();
        let x2 = augmented_input(&s, 64, 30.0, Centering::Centroid, &mut r2).unwrap();
        assert!(none.is_none());
        assert_eq!(x1, x2);
        // A subset target of another size is drawn from the same surface.
        let (_, t) = augmented_pair(&s, 64, 128, 0.0, Centering::CentroidMetric, &mut r1).unwrap();
        assert_eq!(t.unwrap().len(), 128);
    }

    /// The teacher's whole body: drawn after the pair (the pair is the
    /// same with or without it), rotated like the input, and normalised on
    /// its own: centred on the body's centroid even when the input is a
    /// view off to one side.
    #[test]
    fn the_whole_body_follows_the_pair_and_is_centred_on_its_own() {
        let mut s = sample();
        s.views = vec![(0..100)
            .map(|i| [0.3, 0.2, 1.0 + i as f32 / 200.0])
            .collect()];
        let c = Centering::CentroidMetric;
        let mut r1 = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let mut r2 = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let plain = augmented_example(&s, 32, 64, 0, 30.0, c, &mut r1).unwrap();
        let with = augmented_example(&s, 32, 64, 300, 30.0, c, &mut r2).unwrap();
        assert_eq!(plain.input, with.input);
        assert_eq!(plain.target, with.target);
        assert!(plain.whole.is_none());
        let w = with.whole.unwrap();
        assert_eq!(w.len(), 300);
        let mean = |k: usize| w.iter().map(|p| p[k] as f64).sum::<f64>() / w.len() as f64;
        for k in 0..3 {
            assert!(mean(k).abs() < 1e-5, "axis {k}: {}", mean(k));
        }
        // All 300 points, rotated about the height axis by the input's
        // angle: heights and radii about the centroid are the body's own.
        let m: Vec<f64> = (0..3)
            .map(|k| s.points.iter().map(|p| p[k] as f64).sum::<f64>() / 300.0)
            .collect();
        let mut a: Vec<(f64, f64)> = s
            .points
            .iter()
            .map(|p| {
                let (x, y) = (p[0] as f64 - m[0], p[1] as f64 - m[1]);
                (p[2] as f64 - m[2], x.hypot(y))
            })
            .collect();
        let mut b: Vec<(f64, f64)> = w
            .iter()
            .map(|p| (p[2] as f64, (p[0] as f64).hypot(p[1] as f64)))
            .collect();
        a.sort_by(|u, v| u.0.total_cmp(&v.0));
        b.sort_by(|u, v| u.0.total_cmp(&v.0));
        for (u, v) in a.iter().zip(&b) {
            assert!(
                (u.0 - v.0).abs() < 1e-5 && (u.1 - v.1).abs() < 1e-5,
                "{u:?} {v:?}"
            );
        }
    }
}

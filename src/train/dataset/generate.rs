//! Dataset generation: parallel over the machine's cores in batches,
//! appended in id order, resumable (see the parent module).

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;
use std::time::Instant;

use super::{
    read_records, shape_rng, shape_seed, DatasetKind, Generator, Manifest, Params, ShapeRecord,
    Split, FORMAT, VERSION,
};
use crate::body::collision::CollisionCheck;
use crate::body::{
    sample_phenotype, sample_pose, sample_pose_without_crossings, BodyModel, PoseSpec,
    POSE_SAMPLER_VERSION,
};
use crate::cloud::write_atomically;
use crate::error::Location;
use crate::train::digits::{height_field_mesh, load_mnist, Digit};
use crate::train::spectrum::lbo_spectrum;
use crate::{Error, Result};

/// What a generation run did.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct GenerateSummary {
    /// Shapes in the dataset now.
    pub total: usize,
    /// Made by this run.
    pub generated: usize,
    /// Found complete from an earlier run.
    pub resumed: usize,
    /// Records marked skipped (all runs).
    pub skipped: usize,
    /// Train / test counts (not skipped).
    pub train: usize,
    /// Held-out count.
    pub test: usize,
    /// Bodies: records (all runs) whose first pose draw crossed itself
    /// and was redrawn.
    pub pose_redrawn: usize,
    /// Wall time of this run, seconds.
    pub seconds: f64,
}

enum Source {
    Bodies(Box<BodyModel>, Box<CollisionCheck>),
    Digits(Vec<Digit>, BTreeMap<u8, usize>),
}

fn body_record(model: &BodyModel, check: &CollisionCheck, p: &Params, id: usize) -> ShapeRecord {
    let mut rng = shape_rng(p.seed, id, 1);
    let phenotype = sample_phenotype(&mut rng, p.min_age_years);
    let (body, angles, draws) = if p.reject_crossings {
        let rest = model.rest(&phenotype);
        let d = sample_pose_without_crossings(model, check, &rest, &mut rng, p.pose_amplitude);
        (d.body, d.angles, Some(d.draws))
    } else {
        let (pose, angles) = sample_pose(model, &mut rng, p.pose_amplitude);
        (model.forward(&phenotype, &pose), angles, None)
    };
    let spec = PoseSpec::from_angles(model, &angles);
    let test_from = p.count - (p.count as f64 * p.test_fraction).round() as usize;
    let mut rec = ShapeRecord {
        id,
        split: if id >= test_from {
            Split::Test
        } else {
            Split::Train
        },
        label: format!("body-{id:06}"),
        skipped: None,
        phenotype: Some(phenotype),
        pose: Some(spec),
        digit: None,
        mnist_index: None,
        pose_draws: draws,
        sample_seed: shape_seed(p.seed, id, 2),
        vertices: model.vertex_count(),
        area: 0.0,
        spectrum: Vec::new(),
    };
    let mesh = model.mesh(&body.vertices);
    match lbo_spectrum(&mesh, p.spectrum_len, p.mass) {
        Ok(s) => {
            rec.area = s.area;
            rec.spectrum = s.raw;
        }
        Err(e) => rec.skipped = Some(e.to_string()),
    }
    rec
}

/// Reorders class-ordered digits as 0, 1, …, 9, 0, 1, … (each class's own
/// order kept; a class that runs out drops out of the cycle), so that the
/// first N shapes of the dataset, or of a split, hold every class.
fn interleave_classes(digits: Vec<Digit>) -> Vec<Digit> {
    let mut by_class: BTreeMap<u8, std::collections::VecDeque<Digit>> = BTreeMap::new();
    for d in digits {
        by_class.entry(d.label).or_default().push_back(d);
    }
    let mut out = Vec::new();
    loop {
        let before = out.len();
        for q in by_class.values_mut() {
            out.extend(q.pop_front());
        }
        if out.len() == before {
            return out;
        }
    }
}

fn digit_record(
    digits: &[Digit],
    per_class: &BTreeMap<u8, usize>,
    p: &Params,
    id: usize,
) -> ShapeRecord {
    let d = &digits[id];
    let n_class = per_class.get(&d.label).copied().unwrap_or(0);
    let test_from = n_class - (n_class as f64 * p.test_fraction).round() as usize;
    let mut rec = ShapeRecord {
        id,
        split: if d.index >= test_from {
            Split::Test
        } else {
            Split::Train
        },
        label: d.label.to_string(),
        skipped: None,
        phenotype: None,
        pose: None,
        digit: Some(d.label),
        mnist_index: Some(d.index),
        pose_draws: None,
        sample_seed: shape_seed(p.seed, id, 2),
        vertices: 0,
        area: 0.0,
        spectrum: Vec::new(),
    };
    match height_field_mesh(&d.pixels).and_then(|m| {
        let s = lbo_spectrum(&m, p.spectrum_len, p.mass)?;
        Ok((m.vertices.len(), s))
    }) {
        Ok((v, s)) => {
            rec.vertices = v;
            rec.area = s.area;
            rec.spectrum = s.raw;
        }
        Err(e) => rec.skipped = Some(e.to_string()),
    }
    rec
}

/// Generates (or resumes) a dataset in `out`.
///
/// # Errors
/// A manifest in `out` with different parameters; I/O errors naming the
/// file; a source that cannot be loaded.
pub fn generate(
    kind: DatasetKind,
    params: Params,
    source: &Path,
    out: &Path,
    progress: bool,
) -> Result<GenerateSummary> {
    let t0 = Instant::now();
    if !(0.0..1.0).contains(&params.test_fraction) {
        return Err(Error::invalid("test-fraction", "must be in [0, 1)"));
    }
    let src = match kind {
        DatasetKind::Bodies => {
            let model = BodyModel::load(source)?;
            let check = CollisionCheck::new(&model);
            Source::Bodies(Box::new(model), Box::new(check))
        }
        DatasetKind::Digits => {
            let digits = interleave_classes(load_mnist(source)?);
            let n = params.count.min(digits.len());
            // Each class's last `test_fraction` of the digits taken is test.
            let mut per_class = BTreeMap::new();
            for d in &digits[..n] {
                *per_class.entry(d.label).or_insert(0) += 1;
            }
            Source::Digits(digits, per_class)
        }
    };
    let mut params = params;
    if let Source::Digits(d, _) = &src {
        params.count = params.count.min(d.len());
    }
    let manifest = Manifest {
        format: FORMAT.into(),
        version: VERSION,
        kind,
        generator: Generator {
            name: "scantag".into(),
            version: env!("CARGO_PKG_VERSION").into(),
            pose_sampler_version: if params.reject_crossings {
                POSE_SAMPLER_VERSION
            } else {
                1
            },
            spectrum: "cotangent Laplacian, lumped mass, λ₀ dropped, raw eigenvalues (× area for the target)".into(),
            digit_order: matches!(kind, DatasetKind::Digits).then(|| "interleaved".into()),
        },
        params: params.clone(),
        source: source.to_path_buf(),
    };
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let mpath = out.join("manifest.json");
    if mpath.exists() {
        let text = std::fs::read_to_string(&mpath).map_err(|e| Error::io(&mpath, e))?;
        let old: Manifest = serde_json::from_str(&text)
            .map_err(|e| Error::parse(&mpath, Location::Line(e.line()), e.to_string()))?;
        if old.kind != manifest.kind
            || old.params != manifest.params
            || old.generator != manifest.generator
        {
            return Err(Error::Unprocessable {
                operation: "dataset generation",
                message: if old.kind == manifest.kind
                    && old.params == manifest.params
                    && old.digits_in_class_order()
                {
                    format!(
                        "{} lists its digits in class order (made before session 18); this \
                         build interleaves the classes: use a new folder",
                        mpath.display()
                    )
                } else {
                    format!(
                        "{} was made with other settings ({:?} {:?}, {:?}); use a new folder or the same settings",
                        mpath.display(),
                        old.kind,
                        old.params,
                        old.generator
                    )
                },
            });
        }
    } else {
        let json = serde_json::to_vec_pretty(&manifest)
            .map_err(|e| Error::invalid("manifest", e.to_string()))?;
        write_atomically(&mpath, |w| w.write_all(&json))?;
    }
    let spath = out.join("shapes.jsonl");
    let (existing, good_len) = read_records(&spath)?;
    let resumed = existing.len().min(params.count);
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&spath)
        .map_err(|e| Error::io(&spath, e))?;
    file.set_len(good_len).map_err(|e| Error::io(&spath, e))?;
    let bar = if progress {
        indicatif::ProgressBar::new(params.count as u64)
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} {per_sec} eta {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_message(format!("{kind:?}").to_lowercase());
    bar.set_position(resumed as u64);
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let batch = threads * 16;
    let mut records = existing;
    let mut next = resumed;
    while next < params.count {
        let end = (next + batch).min(params.count);
        let mut slots: Vec<Option<ShapeRecord>> = (next..end).map(|_| None).collect();
        std::thread::scope(|s| {
            let chunk = slots.len().div_ceil(threads);
            for (ci, part) in slots.chunks_mut(chunk).enumerate() {
                let (src, params) = (&src, &params);
                s.spawn(move || {
                    for (k, slot) in part.iter_mut().enumerate() {
                        let id = next + ci * chunk + k;
                        *slot = Some(match src {
                            Source::Bodies(m, c) => body_record(m, c, params, id),
                            Source::Digits(d, per) => digit_record(d, per, params, id),
                        });
                    }
                });
            }
        });
        let mut buf = Vec::new();
        for rec in slots.into_iter().flatten() {
            serde_json::to_writer(&mut buf, &rec)
                .map_err(|e| Error::invalid("record", e.to_string()))?;
            buf.push(b'\n');
            records.push(rec);
        }
        file.write_all(&buf).map_err(|e| Error::io(&spath, e))?;
        file.sync_data().map_err(|e| Error::io(&spath, e))?;
        bar.set_position(end as u64);
        next = end;
    }
    bar.finish_and_clear();
    let ok = |s: Split| {
        records
            .iter()
            .filter(|r| r.skipped.is_none() && r.split == s)
            .count()
    };
    Ok(GenerateSummary {
        total: records.len(),
        generated: records.len() - resumed,
        resumed,
        skipped: records.iter().filter(|r| r.skipped.is_some()).count(),
        pose_redrawn: records
            .iter()
            .filter(|r| r.pose_draws.is_some_and(|d| d > 1))
            .count(),
        train: ok(Split::Train),
        test: ok(Split::Test),
        seconds: t0.elapsed().as_secs_f64(),
    })
}

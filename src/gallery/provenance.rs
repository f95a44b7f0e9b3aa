//! Which encoder a gallery's codes came from, so that a gallery is never
//! queried with codes of another model. Two models of one architecture
//! make codes of the same sizes, and before this record a gallery built
//! with one loaded silently into a pipeline, a daemon or `gallery query`
//! running the other: every answer was a nearest neighbour in an
//! unrelated space (#13's pose model made this easy to do by accident).
//!
//! What identifies an encoder here is what it *does*: its codes of one
//! fixed probe cloud ([`probe_cloud`]), with the folder names kept for
//! messages. Not a hash of a file: the default build reads `encoder.onnx`
//! and the embedded build `encoder.nnef.tar` (the same weights in two
//! forms, so the same codes), a renamed or copied folder is the same
//! model, and a tag encoder with a pose model is identified as a whole
//! (its z_E is the pose model's). Two loads of one model give the same
//! probe codes bit for bit on one host; [`TOLERANCE`] leaves room for
//! another CPU's kernels, orders of magnitude below what separates two
//! trained models (tested below on the shipped ones).
//!
//! A gallery without the record (written before it, or by `gallery
//! import` from codes made elsewhere) is taken with a warning: nothing can
//! be checked.

use serde::{Deserialize, Serialize};

use crate::model::{Codes, TagEncoder};
use crate::{Error, Result};

/// Largest difference, relative to `1 + |value|`, between two probe codes
/// of the same model.
pub const TOLERANCE: f32 = 1e-3;

/// Points of the probe: 64 on a Fibonacci spiral over an upright ellipsoid
/// (a body-like extent inside the unit sphere, so every normalisation the
/// models use leaves it inside their training range). Fixed forever: a
/// change makes every stored record unreadable as a check.
pub fn probe_cloud() -> Vec<[f32; 3]> {
    const N: usize = 64;
    let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
    (0..N)
        .map(|i| {
            let y = 1.0 - 2.0 * (i as f32 + 0.5) / N as f32;
            let r = (1.0 - y * y).sqrt();
            let t = golden * i as f32;
            [0.35 * r * t.cos(), 0.2 * r * t.sin(), 0.9 * y]
        })
        .collect()
}

/// The encoder a gallery's codes came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// The model folder's name (for messages).
    pub model: String,
    /// The pose model folder's name, when the tag had one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose_model: Option<String>,
    /// The encoder's codes of [`probe_cloud`].
    pub probe: Codes,
}

fn folder_name(p: &std::path::Path) -> String {
    p.file_name().map_or_else(
        || p.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    )
}

impl Provenance {
    /// The record of an encoder.
    ///
    /// # Errors
    /// When the encoder fails on the probe (it did not at load time).
    pub fn of(enc: &TagEncoder) -> Result<Provenance> {
        Ok(Provenance {
            model: folder_name(enc.dir()),
            pose_model: enc.pose_dir().map(|p| folder_name(p)),
            probe: enc.encode(&probe_cloud())?,
        })
    }

    /// "model M" or "model M with pose model P".
    pub fn describe(&self) -> String {
        match &self.pose_model {
            None => format!("model {}", self.model),
            Some(p) => format!("model {} with pose model {p}", self.model),
        }
    }

    /// The first code field whose probe values differ by more than
    /// [`TOLERANCE`], with the largest difference there; `None` when the
    /// two records name encoders that make the same codes.
    pub fn first_difference(&self, other: &Provenance) -> Option<(&'static str, f32)> {
        let (a, b) = (&self.probe, &other.probe);
        for (name, u, v) in [
            ("z_i", a.z_i.as_slice(), b.z_i.as_slice()),
            ("z_e", &a.z_e, &b.z_e),
            ("z_r", &a.z_r, &b.z_r),
            ("x", &a.x, &b.x),
            ("r", &a.r, &b.r),
        ] {
            if u.len() != v.len() {
                return Some((name, f32::INFINITY));
            }
            let worst = u
                .iter()
                .zip(v)
                .map(|(p, q)| (p - q).abs() / (1.0 + p.abs()))
                .fold(0.0f32, f32::max);
            // A NaN counts as a difference (the fold drops NaNs, so check).
            let nan = u.iter().chain(v).any(|x| x.is_nan());
            if nan || worst > TOLERANCE {
                let largest = u
                    .iter()
                    .zip(v)
                    .map(|(p, q)| (p - q).abs())
                    .fold(0.0, f32::max);
                return Some((name, largest));
            }
        }
        None
    }
}

/// Checks that a gallery's codes came from the encoder `now` (described by
/// `user` in the message: "the model of pipelines/replay.toml", say).
///
/// # Errors
/// [`Error::InvalidParameter`] (`gallery`) naming both encoders, the
/// first differing code and what to do.
pub fn check_gallery(
    gallery: &std::path::Path,
    built: Option<&Provenance>,
    now: &Provenance,
) -> Result<()> {
    let Some(built) = built else {
        tracing::warn!(
            gallery = %gallery.display(),
            "the gallery does not record the model its codes came from (written before \
             gallery format v3, or imported): cannot check it matches {}; rebuild it with \
             `scantag gallery build` to have it checked",
            now.describe()
        );
        return Ok(());
    };
    match built.first_difference(now) {
        None => Ok(()),
        Some((field, diff)) => Err(Error::invalid(
            "gallery",
            format!(
                "{} was built with {}; this run encodes with {}, whose codes differ \
                 ({field} by up to {diff:.3} on the same points): its matches would be \
                 meaningless. Rebuild the gallery with this model (`scantag gallery \
                 build`) or run the one it was built with",
                gallery.display(),
                built.describe(),
                now.describe()
            ),
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn load(model: &str, pose: Option<&str>) -> TagEncoder {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
        TagEncoder::load(&root.join(model), pose.map(|p| root.join(p)).as_deref()).unwrap()
    }

    /// Two loads of one model (and a copy under another name) agree; the
    /// shipped models, alone or paired, all differ from each other by far
    /// more than the tolerance, in the field that tells them apart.
    #[test]
    fn the_probe_tells_the_shipped_encoders_apart() {
        let views = Provenance::of(&load("small-views-sw30", None)).unwrap();
        let again = Provenance::of(&load("small-views-sw30", None)).unwrap();
        assert_eq!(views.first_difference(&again), None);
        assert_eq!(views.probe, again.probe, "bit for bit on one host");

        let copy = tempfile::tempdir().unwrap();
        let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/small-views-sw30");
        for f in ["model.json", "encoder.onnx", "encoder.nnef.tar"] {
            std::fs::copy(src.join(f), copy.path().join(f)).unwrap();
        }
        let copied = Provenance::of(&TagEncoder::load(copy.path(), None).unwrap()).unwrap();
        assert_eq!(views.first_difference(&copied), None);
        assert_ne!(views.model, copied.model, "the name is for messages only");

        // The embedded build reads encoder.nnef.tar: the same model, so
        // the shipped galleries (built from encoder.onnx) serve it too.
        let nnef =
            crate::model::Encoder::load_format(&src, crate::model::ModelFormat::Nnef).unwrap();
        assert!(nnef.graph.ends_with("encoder.nnef.tar"));
        let nnef = Provenance::of(&TagEncoder::single(nnef)).unwrap();
        assert_eq!(views.first_difference(&nnef), None);

        let bodies = Provenance::of(&load("small-bodies", None)).unwrap();
        let paired = Provenance::of(&load("small-views-sw30", Some("small-bodies"))).unwrap();
        let (field, diff) = views.first_difference(&bodies).unwrap();
        assert!(diff > 100.0 * TOLERANCE, "{field}: {diff}");
        // The pair shares z_I (and X, z_R) with the views model: only z_E
        // can tell them apart, and does.
        let (field, diff) = views.first_difference(&paired).unwrap();
        assert_eq!(field, "z_e");
        assert!(diff > 100.0 * TOLERANCE, "{diff}");
        assert_eq!(
            paired.describe(),
            "model small-views-sw30 with pose model small-bodies"
        );
    }

    #[test]
    fn a_mismatch_is_refused_naming_both_and_a_missing_record_is_allowed() {
        let views = Provenance::of(&load("small-views-sw30", None)).unwrap();
        let bodies = Provenance::of(&load("small-bodies", None)).unwrap();
        let g = Path::new("people.gallery");
        let e = check_gallery(g, Some(&views), &bodies)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("people.gallery was built with model small-views-sw30")
                && e.contains("encodes with model small-bodies"),
            "{e}"
        );
        check_gallery(g, Some(&views), &views).unwrap();
        check_gallery(g, None, &views).unwrap();
        // A NaN in a stored probe is a difference, not a match.
        let mut broken = views.clone();
        broken.probe.z_i[0] = f32::NAN;
        assert!(check_gallery(g, Some(&broken), &views).is_err());
    }
}

//! The encoder a tag is made by: one model folder, or one model and a
//! *pose model* whose z_E replaces the first one's (`[model] pose_path`,
//! `--pose-model`; #13, docs/rule-log.md rule 28).
//!
//! Why two models: on rendered views the whole-body model's z_E finds
//! poses far better than any views model's (validation E_θ 0.73 against
//! 0.84 with one sensor), while its z_I names few people; distilling that
//! z_E into one views model (`vae.pose_teacher`) cost one-sensor identity
//! on every AE tried. A tag of two encoders keeps each code from the
//! model that is good at it, for a second encoder run per frame.
//!
//! What comes from where: X, the rotation, z_R and z_I (and their
//! variances) are the shape model's; z_E and its log σ² the pose model's.
//! Both read the same prepared points, so the pose model must take the
//! same input steps (point count, normalisation) — refused otherwise,
//! since its codes of other inputs would mean something else.

use std::path::{Path, PathBuf};

use super::encoder::{Codes, Encoder};
use super::spec::{ArchSpec, ModelCard};
use crate::{Error, Result};

/// The shape model and, optionally, the pose model.
#[derive(Clone)]
pub struct TagEncoder {
    shape: Encoder,
    pose: Option<Encoder>,
}

impl From<Encoder> for TagEncoder {
    fn from(e: Encoder) -> TagEncoder {
        TagEncoder::single(e)
    }
}

impl TagEncoder {
    /// One model for every code.
    pub fn single(shape: Encoder) -> TagEncoder {
        TagEncoder { shape, pose: None }
    }

    /// `shape` for X, z_R and z_I; `pose` for z_E.
    ///
    /// # Errors
    /// [`Error::Model`] when the pose model takes other inputs (point
    /// count or normalisation) than the shape model.
    pub fn with_pose(shape: Encoder, pose: Encoder) -> Result<TagEncoder> {
        let (a, b) = (&shape.card, &pose.card);
        if a.input_points != b.input_points || a.normalization != b.normalization {
            // The names model.json spells them with.
            let name = |c| serde_json::to_value(c).map_or_else(|_| "?".into(), |v| v.to_string());
            return Err(Error::Model {
                path: pose.dir.clone(),
                message: format!(
                    "as a pose model it must take the inputs of {}: {} points, {} \
                     normalisation; it takes {} points, {}",
                    shape.dir.display(),
                    a.input_points,
                    name(a.normalization),
                    b.input_points,
                    name(b.normalization)
                ),
            });
        }
        Ok(TagEncoder {
            shape,
            pose: Some(pose),
        })
    }

    /// Loads `shape` and, if named, `pose` (see [`TagEncoder::with_pose`]).
    ///
    /// # Errors
    /// As [`Encoder::load`] and [`TagEncoder::with_pose`].
    pub fn load(shape: &Path, pose: Option<&Path>) -> Result<TagEncoder> {
        let s = Encoder::load(shape)?;
        match pose {
            None => Ok(TagEncoder::single(s)),
            Some(p) => TagEncoder::with_pose(s, Encoder::load(p)?),
        }
    }

    /// The shape model's card: the input steps both models take.
    pub fn card(&self) -> &ModelCard {
        &self.shape.card
    }

    /// The shape model's folder.
    pub fn dir(&self) -> &Path {
        &self.shape.dir
    }

    /// The pose model's folder, if there is one.
    pub fn pose_dir(&self) -> Option<&PathBuf> {
        self.pose.as_ref().map(|p| &p.dir)
    }

    /// The shape model's architecture with the pose model's |z_E|: the
    /// code sizes the tags have (`gallery::Dims::of_model` of it).
    pub fn arch(&self) -> ArchSpec {
        let mut a = self.shape.card.arch.clone();
        if let Some(p) = &self.pose {
            a.z_e = p.card.arch.z_e;
        }
        a
    }

    /// Both models trained (a random pose model would make every pose
    /// answer noise).
    pub fn trained(&self) -> bool {
        self.shape.card.trained && self.pose.as_ref().is_none_or(|p| p.card.trained)
    }

    /// [`Encoder::encode_batch`] of each model, z_E taken from the pose model.
    ///
    /// # Errors
    /// As [`Encoder::encode_batch`].
    pub fn encode_batch(&self, clouds: &[&[[f32; 3]]]) -> Result<Vec<Codes>> {
        let mut codes = self.shape.encode_batch(clouds)?;
        if let Some(p) = &self.pose {
            let poses = p.encode_batch(clouds)?;
            for (c, q) in codes.iter_mut().zip(poses) {
                c.z_e = q.z_e;
                c.logvar_e = q.logvar_e;
            }
        }
        Ok(codes)
    }

    /// Encodes one model-ready cloud.
    ///
    /// # Errors
    /// As [`Encoder::encode_batch`].
    pub fn encode(&self, cloud: &[[f32; 3]]) -> Result<Codes> {
        let mut v = self.encode_batch(&[cloud])?;
        v.pop().ok_or_else(|| Error::Model {
            path: self.shape.dir.clone(),
            message: "no output".into(),
        })
    }

    /// The shape model's input steps, then [`TagEncoder::encode`].
    ///
    /// # Errors
    /// When nothing is left to encode, or inference fails.
    pub fn encode_cloud(
        &self,
        cloud: &crate::cloud::PointCloud,
        seed: u64,
    ) -> Result<(Codes, crate::preprocess::StepsReport)> {
        let (c, report) = Encoder::input_steps(&self.shape.card, seed).run(cloud)?;
        Ok((self.encode(&c.points)?, report))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud(n: usize, phase: f32) -> Vec<[f32; 3]> {
        (0..n)
            .map(|i| {
                let t = i as f32 * 0.37 + phase;
                [t.sin() * 0.4, (t * 1.3).cos() * 0.3, (t * 0.7).sin() * 0.8]
            })
            .collect()
    }

    fn models() -> (PathBuf, PathBuf) {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
        (root.join("small-views-sw30"), root.join("small-bodies"))
    }

    /// The oracle is each model run alone: z_E (and its variance) must be
    /// the pose model's, bit for bit, and everything else the shape
    /// model's, for every cloud of a batch.
    #[test]
    fn codes_come_from_the_model_that_owns_them() {
        let (s, p) = models();
        let shape = Encoder::load(&s).unwrap();
        let pose = Encoder::load(&p).unwrap();
        let both = TagEncoder::with_pose(shape.clone(), pose.clone()).unwrap();
        let a = cloud(256, 0.0);
        let b = cloud(256, 1.7);
        let got = both.encode_batch(&[&a, &b]).unwrap();
        let want_s = shape.encode_batch(&[&a, &b]).unwrap();
        let want_p = pose.encode_batch(&[&a, &b]).unwrap();
        for k in 0..2 {
            assert_eq!(got[k].z_e, want_p[k].z_e);
            assert_eq!(got[k].logvar_e, want_p[k].logvar_e);
            assert_eq!(got[k].z_i, want_s[k].z_i);
            assert_eq!(got[k].logvar_i, want_s[k].logvar_i);
            assert_eq!(got[k].z_r, want_s[k].z_r);
            assert_eq!(got[k].x, want_s[k].x);
            assert_eq!(got[k].r, want_s[k].r);
            // The two models' z_E differ, so the test can fail.
            assert_ne!(want_s[k].z_e, want_p[k].z_e);
        }
        assert_eq!(both.arch(), shape.card.arch);
        assert_eq!(both.pose_dir(), Some(&p));
        let single = TagEncoder::single(shape.clone());
        assert_eq!(single.encode(&a).unwrap().z_e, want_s[0].z_e);
    }

    #[test]
    fn a_pose_model_of_other_inputs_is_refused() {
        let (s, p) = models();
        let shape = Encoder::load(&s).unwrap();
        let mut pose = Encoder::load(&p).unwrap();
        pose.card.input_points = 512;
        let e = TagEncoder::with_pose(shape, pose)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("512 points") && e.contains("256 points"), "{e}");
    }
}

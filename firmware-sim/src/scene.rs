//! What the simulated sensor looks at: a static mesh file, or Anny bodies
//! following a scripted sequence (a `.toml`/`.json` body sequence, or a
//! built-in one of seeded people), each frame's truth ready to emit.

use std::path::Path;

use anyhow::Context;
use rand::SeedableRng;

use scantag::body::{sample_phenotype, sample_pose, BodyFrame, BodyModel, BodySequence, PoseSpec};
use scantag::cloud::TriangleMesh;

pub enum Scene {
    Mesh(TriangleMesh),
    Bodies {
        model: Box<BodyModel>,
        frames: Vec<BodyFrame>,
        hold: usize,
    },
}

/// `count` people, each holding `keyframes` poses (gentle, amplitude 0.5).
/// With `pose_seed`, the same people (those of `seed`) hold other poses,
/// drawn from `pose_seed`: an enrolment recording for a query recording.
fn builtin_sequence(
    model: &BodyModel,
    seed: u64,
    pose_seed: Option<u64>,
    people: usize,
    keyframes: usize,
) -> Vec<BodyFrame> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut pose_rng = pose_seed.map(rand_chacha::ChaCha8Rng::seed_from_u64);
    let mut out = Vec::new();
    for p in 0..people {
        let phenotype = sample_phenotype(&mut rng, 18.0);
        for _ in 0..keyframes {
            // The people's stream draws its poses either way, so `seed` alone fixes the people.
            let (_, angles) = sample_pose(model, &mut rng, 0.5);
            let angles = match pose_rng.as_mut() {
                Some(r) => sample_pose(model, r, 0.5).1,
                None => angles,
            };
            out.push(BodyFrame {
                label: format!("person-{p}"),
                phenotype,
                pose: PoseSpec::from_angles(model, &angles),
            });
        }
    }
    out
}

impl Scene {
    pub fn open(
        mesh: Option<&Path>,
        bodies: Option<&Path>,
        model: &Path,
        seed: u64,
        pose_seed: Option<u64>,
        people: usize,
        hold: usize,
    ) -> anyhow::Result<Scene> {
        if let Some(m) = mesh {
            return Ok(Scene::Mesh(
                scantag::cloud::read_mesh(m).context("reading --mesh")?,
            ));
        }
        let model = BodyModel::load(model).context("loading the body model")?;
        let frames = match bodies {
            Some(p) => BodySequence::load(p)?.frames,
            None => builtin_sequence(&model, seed, pose_seed, people, 3),
        };
        anyhow::ensure!(!frames.is_empty(), "the body sequence has no frames");
        Ok(Scene::Bodies {
            model: Box::new(model),
            frames,
            hold: hold.max(1),
        })
    }

    /// The mesh at device frame `k` and its ground truth (JSON object without camera).
    pub fn at(&self, k: u64) -> anyhow::Result<(TriangleMesh, serde_json::Value)> {
        match self {
            Scene::Mesh(m) => Ok((m.clone(), serde_json::json!({"label": "mesh"}))),
            Scene::Bodies {
                model,
                frames,
                hold,
            } => {
                let f = &frames[(k as usize / hold) % frames.len()];
                let out = model.forward(&f.phenotype, &f.pose.to_pose(model)?);
                Ok((
                    model.mesh(&out.vertices),
                    serde_json::json!({"label": f.label, "phenotype": f.phenotype, "pose": f.pose}),
                ))
            }
        }
    }
}

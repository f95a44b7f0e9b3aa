//! The preprocess stage: every piece of geometry between the world-frame
//! capture and the model — the pipeline's crop, voxel grid and outlier
//! removal, then the model's own resampling and normalisation — so the
//! encoder takes a model-ready cloud and the normalising similarity
//! travels on to the tag.

use super::envelope::{Capture, Header, Prepared};
use super::stage::Stage;
use super::stats::StageId;
use crate::model::{Encoder, ModelCard};
use crate::preprocess::Steps;
use crate::{Error, Result};

/// Which seed the model's random resampling takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResampleSeed {
    /// The frame's sequence number: a replay resamples every frame as the
    /// run before it did (`scantag run`, `scantag gallery build`, `eval live`).
    Sequence,
    /// The same seed for every frame (galleries built before session 16
    /// used seed 0; their codes differ from a run's by the subsets drawn).
    Fixed(u64),
}

/// Crop, voxel grid, outliers, then the model's point count and normalisation.
pub struct PreprocessStage {
    geometry: Steps,
    card: ModelCard,
    seed: ResampleSeed,
    subsets: usize,
}

/// The seed of random subset `j` of a frame whose first subset has `seed`
/// (subset 0 keeps the seed itself, so one subset resamples as before).
fn subset_seed(seed: u64, j: usize) -> u64 {
    seed.wrapping_add((j as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

impl PreprocessStage {
    /// `geometry`: the pipeline's `[preprocess]` steps (no resampling or
    /// normalisation of their own); `card`: the model the output is for.
    pub fn new(geometry: Steps, card: &ModelCard, seed: ResampleSeed) -> PreprocessStage {
        PreprocessStage {
            geometry,
            card: card.clone(),
            seed,
            subsets: 1,
        }
    }

    /// Draws `subsets` (at least 1) random subsets of every frame for the
    /// encoder to average (`[model] subsets`).
    pub fn with_subsets(mut self, subsets: usize) -> PreprocessStage {
        self.subsets = subsets.max(1);
        self
    }
}

impl Stage for PreprocessStage {
    type In = Capture;
    type Out = Prepared;
    const ID: StageId = StageId::Preprocess;

    fn process(&mut self, header: &Header, mut capture: Capture) -> Result<Option<Prepared>> {
        let (cloud, _) = self.geometry.run(&capture.frame.cloud)?;
        if cloud.is_empty() {
            tracing::debug!(seq = header.seq, "nothing left after preprocessing");
            return Ok(None);
        }
        let seed = match self.seed {
            ResampleSeed::Sequence => header.seq,
            ResampleSeed::Fixed(s) => s,
        };
        let (input, report) = Encoder::input_steps(&self.card, seed).run(&cloud)?;
        let similarity = report.transform.ok_or_else(|| {
            Error::invalid(
                "preprocess",
                "the model's steps did not normalise the cloud",
            )
        })?;
        let more_points = (1..self.subsets)
            .map(|j| {
                let steps = Encoder::input_steps(&self.card, subset_seed(seed, j));
                steps.run(&cloud).map(|(c, _)| c.points)
            })
            .collect::<Result<Vec<_>>>()?;
        capture.frame.cloud = cloud;
        Ok(Some(Prepared {
            capture,
            points: input.points,
            more_points,
            similarity,
        }))
    }
}

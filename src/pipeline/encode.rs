//! The encode stage: a model-ready cloud in, its codes out (tract; z_E
//! from the pipeline's pose model where it names one).

use std::time::Duration;

use super::envelope::{Encoded, Header, Prepared};
use super::stage::Stage;
use super::stats::StageId;
use crate::model::{Codes, TagEncoder};
use crate::Result;

/// Runs the encoder on the prepared points.
pub struct EncodeStage {
    encoder: TagEncoder,
    delay: Duration,
}

impl EncodeStage {
    /// `delay` slows every frame down on purpose (tests of the live queue
    /// policy, `pipeline.encoder_delay_ms`).
    pub fn new(encoder: impl Into<TagEncoder>, delay: Duration) -> EncodeStage {
        EncodeStage {
            encoder: encoder.into(),
            delay,
        }
    }
}

impl Stage for EncodeStage {
    type In = Prepared;
    type Out = Encoded;
    const ID: StageId = StageId::Encode;

    fn process(&mut self, _: &Header, p: Prepared) -> Result<Option<Encoded>> {
        if !self.delay.is_zero() {
            std::thread::sleep(self.delay);
        }
        let codes = if p.more_points.is_empty() {
            self.encoder.encode(&p.points)?
        } else {
            let mut inputs: Vec<&[[f32; 3]]> = vec![&p.points];
            inputs.extend(p.more_points.iter().map(Vec::as_slice));
            let all = self.encoder.encode_batch(&inputs)?;
            Codes::mean(&all)
                .ok_or_else(|| crate::Error::invalid("encode", "the encoder returned no codes"))?
        };
        Ok(Some(Encoded {
            capture: p.capture,
            similarity: p.similarity,
            codes,
        }))
    }
}

//! What a sink is ([`Sink`]) and what its writes report: the contract
//! between the sink stage and every sink, kept apart from the sinks
//! themselves (`sinks.rs`, `nats_sink.rs`) so that each depends on it and
//! not on the others.

use super::envelope::Capture;
use super::tag::Tag;
use crate::Result;

/// What a write did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Written {
    /// The tag was written.
    Stored,
    /// The sink already had it (a daemon sink seeing a replay again).
    Duplicate,
}

/// What the pipeline does after a sink's write failed, when its failure
/// policy allows a restart.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Recovery {
    /// Close it and open it again from its configuration (after the backoff).
    Reopen,
    /// Keep it: the next write is the retry (a stateless network client).
    Retry,
}

/// A tag consumer.
pub trait Sink: Send {
    /// Writes one tag (and, where the sink keeps them, the frame it was made
    /// from).
    ///
    /// # Errors
    /// When the write fails; the pipeline counts it and applies its policy.
    fn write(&mut self, tag: &Tag, capture: &Capture) -> Result<Written>;
    /// How this sink recovers from a failed write.
    fn recovery(&self) -> Recovery {
        Recovery::Reopen
    }
    /// Tags this sink took and then had to drop (a full buffer), so far.
    fn dropped(&self) -> u64 {
        0
    }
    /// Waits until what the sink buffered is delivered (bounded by the
    /// sink's own timeout); called before [`Sink::finish`] at the end of
    /// a run.
    ///
    /// # Errors
    /// When something could not be delivered in time (it is then counted
    /// in [`Sink::dropped`]).
    fn flush(&mut self) -> Result<()> {
        Ok(())
    }
    /// Flushes and closes.
    ///
    /// # Errors
    /// When the final flush fails.
    fn finish(self: Box<Self>) -> Result<()>;
}

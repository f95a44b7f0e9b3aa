//! Models: the architecture and weights of the GDVAE encoder, the ONNX
//! graphs written from them, and the tract runtime that turns clouds into
//! codes. This is the only module that imports tract.

pub mod decoder;
pub mod decoder_runtime;
pub mod latent;
pub mod onnx;
pub mod runtime;
pub mod spec;
pub mod weights;

pub use decoder::DecoderWeights;
pub use decoder_runtime::Decoder;
pub use runtime::{read_card, write_folder, Codes, Encoder};
pub use spec::{ArchSpec, ModelCard};
pub use weights::EncoderWeights;

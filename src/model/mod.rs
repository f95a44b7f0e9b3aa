//! Models: the architecture ([`spec`]), plain weights with reference forward
//! passes ([`weights`]: layers and the encoder; [`decoder_weights`]), the
//! ONNX graphs written from them (`onnx`, behind the `onnx` feature), the
//! loading of a graph in either of its forms, ONNX or NNEF ([`plan`]), and
//! the tract runtimes that load a model folder: [`encoder`] (clouds →
//! codes; [`tag_encoder`]: one model, or z_E from a second) and [`decoder`] (codes → points), and one operator of our own
//! for their plans ([`axis_max`]: PointNet's max-pool). This is the only module that
//! imports tract.

pub mod axis_max;
pub mod decoder;
pub mod decoder_weights;
pub mod encoder;
mod kernels;
pub mod latent;
pub mod nnef_reader;
#[cfg(feature = "onnx")]
pub mod onnx;
pub mod plan;
pub mod spec;
pub mod tag_encoder;
pub mod weights;

pub use decoder::Decoder;
pub use decoder_weights::DecoderWeights;
#[cfg(feature = "onnx")]
pub use encoder::write_folder;
pub use encoder::{read_card, Codes, Encoder, POINTS_PER_RUN};
pub use plan::ModelFormat;
pub use spec::{ArchSpec, ModelCard};
pub use tag_encoder::TagEncoder;
pub use weights::EncoderWeights;

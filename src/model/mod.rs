//! Models: the architecture ([`spec`]), plain weights with reference forward
//! passes ([`weights`]: layers and the encoder; [`decoder_weights`]), the
//! ONNX graphs written from them ([`onnx`]), and the tract runtimes that
//! load a model folder: [`encoder`] (clouds → codes) and [`decoder`] (codes
//! → points). This is the only module that imports tract.

pub mod decoder;
pub mod decoder_weights;
pub mod encoder;
pub mod latent;
pub mod onnx;
pub mod spec;
pub mod weights;

pub use decoder::Decoder;
pub use decoder_weights::DecoderWeights;
pub use encoder::{read_card, write_folder, Codes, Encoder};
pub use spec::{ArchSpec, ModelCard};
pub use weights::EncoderWeights;

//! Offline work that builds models: training data (Anny bodies, MNIST
//! height fields), Laplace–Beltrami spectra, datasets. The networks, losses
//! and export land here with issue #4, behind the `train` feature.

pub mod dataset;
pub mod digits;
pub mod spectrum;

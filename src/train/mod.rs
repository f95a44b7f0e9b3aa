//! Offline work that builds models: training data (Anny bodies, MNIST
//! height fields), Laplace–Beltrami spectra, datasets, and — behind the
//! `train` feature — the networks, losses, training loops, export and the
//! paper's evaluations.

pub mod dataset;
pub mod digits;
pub mod spectrum;

#[cfg(feature = "train")]
pub mod ae;
#[cfg(feature = "train")]
pub mod ae_spectrum;
#[cfg(feature = "mimalloc")]
pub mod allocator;
#[cfg(feature = "train")]
pub mod checkpoint;
#[cfg(feature = "train")]
pub mod classify;
#[cfg(feature = "train")]
pub mod codes;
#[cfg(feature = "train")]
pub mod config;
#[cfg(feature = "train")]
pub mod eval;
#[cfg(feature = "train")]
pub mod export;
#[cfg(feature = "train")]
pub mod live_eval;
#[cfg(feature = "train")]
pub mod live_score;
#[cfg(feature = "train")]
pub mod live_spectrum;
#[cfg(feature = "train")]
pub mod losses;
#[cfg(feature = "train")]
pub mod metrics;
#[cfg(feature = "train")]
pub mod nets;
#[cfg(feature = "train")]
pub mod objective;
#[cfg(feature = "train")]
pub mod pick;
#[cfg(feature = "train")]
pub mod plot;
#[cfg(feature = "train")]
pub mod progress;
#[cfg(feature = "train")]
pub mod samples;
#[cfg(feature = "train")]
pub mod transfer_eval;
#[cfg(feature = "train")]
pub mod vae;
#[cfg(feature = "train")]
pub mod validation;
#[cfg(feature = "train")]
pub mod views;

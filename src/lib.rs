//! # scantag
//!
//! Pose and shape tags from 3D depth-sensor point clouds, after the GDVAE of
//! "Geometric Disentanglement for Generative Latent Shape Models" (ICCV 2019).
//!
//! This crate is the library behind the `scantag` binary. Modules follow the
//! data flow: [`cloud`] (types and file formats) → [`preprocess`] (the
//! Open3D-equivalent steps every frame goes through) → sensors, recordings,
//! the tract encoder, the gallery and the pipeline (landing with their issues).
//!
//! ```
//! use scantag::cloud::PointCloud;
//! use scantag::preprocess::voxel_downsample;
//!
//! let cloud = PointCloud::from_points(vec![[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [1.0, 1.0, 1.0]]);
//! let down = voxel_downsample(&cloud, 0.1).unwrap();
//! assert_eq!(down.len(), 2);
//! ```
#![warn(missing_docs)]

#[cfg(feature = "bodies")]
pub mod body;
pub mod cloud;
#[cfg(feature = "daemon")]
pub mod daemon;
pub mod error;
pub mod gallery;
pub mod model;
pub mod pipeline;
pub mod preprocess;
pub mod recording;
pub mod sensor;
#[cfg(feature = "bodies")]
pub mod train;

pub use error::{Error, Result};

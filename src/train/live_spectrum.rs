//! The ceiling of a spectral shape code on live frames (#13): each
//! recorded frame's *true* body — its ground-truth phenotype and pose
//! through the Anny model — and that body's Laplace–Beltrami spectrum, the
//! quantity the GDVAE ties z_I to. Identity by the nearest spectrum says
//! how far a code that predicted the spectrum exactly could go; z_I's own
//! figure says how much of that the model keeps from a depth view.
//!
//! The spectrum is scale-free (λᵢ · area) and taken as logarithms, so each
//! eigenvalue counts by its relative change. Bodies repeat across frames
//! (a person holds a pose for many frames): each distinct (phenotype,
//! pose) is computed once.

use std::collections::HashMap;

use super::live_eval::LiveFrame;
use super::spectrum::{lbo_spectrum, MassKind};
use crate::body::BodyModel;
use crate::Result;

/// Fills every frame's `true_spectrum` with log(λᵢ·A), i = 1..=`n`, of its
/// true body; returns how many distinct bodies were computed.
///
/// # Errors
/// A pose the model cannot take, or a spectrum that does not converge.
pub fn add_true_spectra(frames: &mut [LiveFrame], model: &BodyModel, n: usize) -> Result<usize> {
    let mut cache: HashMap<String, Vec<f32>> = HashMap::new();
    for f in frames.iter_mut() {
        // The truth as recorded, serialised: equal bodies give equal keys.
        let key = serde_json::to_string(&(&f.phenotype, &f.pose)).unwrap_or_default();
        if let Some(s) = cache.get(&key) {
            f.true_spectrum = s.clone();
            continue;
        }
        let body = model.forward(&f.phenotype, &f.pose.to_pose(model)?);
        let s = lbo_spectrum(&model.mesh(&body.vertices), n, MassKind::Voronoi)?;
        let log: Vec<f32> = s
            .area_normalized()
            .iter()
            .map(|v| v.max(f64::MIN_POSITIVE).ln() as f32)
            .collect();
        f.true_spectrum = log.clone();
        cache.insert(key, log);
    }
    Ok(cache.len())
}

//! Latent manipulation on a model's codes (paper §5.2): pose transfer
//! (the `z_E` of one shape with the `z_R`, `z_I` of another), interpolation
//! in one group at a time, and sampling with groups held fixed.

use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

use super::encoder::Codes;
use crate::{Error, Result};

/// A latent group.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Group {
    /// Rotation z_R.
    R,
    /// Extrinsic pose z_E.
    E,
    /// Intrinsic shape z_I.
    I,
}

impl std::str::FromStr for Group {
    type Err = Error;
    fn from_str(s: &str) -> Result<Group> {
        match s {
            "r" | "R" | "z_r" | "rotation" => Ok(Group::R),
            "e" | "E" | "z_e" | "pose" => Ok(Group::E),
            "i" | "I" | "z_i" | "shape" => Ok(Group::I),
            _ => Err(Error::invalid(
                "group",
                format!("`{s}` is not one of r, e, i"),
            )),
        }
    }
}

/// A code to decode: `(z_R, z_E, z_I)`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Latent {
    /// z_R.
    pub z_r: Vec<f32>,
    /// z_E.
    pub z_e: Vec<f32>,
    /// z_I.
    pub z_i: Vec<f32>,
}

impl Latent {
    /// The posterior means of encoded codes.
    pub fn of(c: &Codes) -> Latent {
        Latent {
            z_r: c.z_r.clone(),
            z_e: c.z_e.clone(),
            z_i: c.z_i.clone(),
        }
    }

    fn group_mut(&mut self, g: Group) -> &mut Vec<f32> {
        match g {
            Group::R => &mut self.z_r,
            Group::E => &mut self.z_e,
            Group::I => &mut self.z_i,
        }
    }

    fn group(&self, g: Group) -> &[f32] {
        match g {
            Group::R => &self.z_r,
            Group::E => &self.z_e,
            Group::I => &self.z_i,
        }
    }
}

/// Pose transfer: `pose`'s z_E with `shape`'s z_R and z_I.
pub fn transfer(pose: &Codes, shape: &Codes) -> Latent {
    Latent {
        z_r: shape.z_r.clone(),
        z_e: pose.z_e.clone(),
        z_i: shape.z_i.clone(),
    }
}

/// `steps` codes from `a` to `b` (both ends included) moving only `groups`;
/// the other groups keep `a`'s values.
///
/// # Errors
/// [`Error::InvalidParameter`] for fewer than two steps or mismatched widths.
pub fn interpolate(a: &Latent, b: &Latent, groups: &[Group], steps: usize) -> Result<Vec<Latent>> {
    if steps < 2 {
        return Err(Error::invalid("steps", "needs at least 2 (both ends)"));
    }
    for g in [Group::R, Group::E, Group::I] {
        if a.group(g).len() != b.group(g).len() {
            return Err(Error::invalid(
                "codes",
                "the two codes come from different models",
            ));
        }
    }
    Ok((0..steps)
        .map(|s| {
            let t = s as f32 / (steps - 1) as f32;
            let mut c = a.clone();
            for &g in groups {
                let (x, y) = (a.group(g), b.group(g));
                *c.group_mut(g) = x.iter().zip(y).map(|(u, v)| u + t * (v - u)).collect();
            }
            c
        })
        .collect())
}

/// The paper's interpolation grid: row r moves z_I from `a`'s to `b`'s,
/// column c moves z_E likewise (`steps` each, both ends included); z_R
/// stays `a`'s. Corner (0, 0) is `a`; (last, last) is `b` but for z_R.
///
/// # Errors
/// As [`interpolate`].
pub fn grid(a: &Latent, b: &Latent, steps: usize) -> Result<Vec<Vec<Latent>>> {
    interpolate(a, b, &[Group::I], steps)?
        .iter()
        .map(|row| {
            let mut end = row.clone();
            end.z_e = b.z_e.clone();
            interpolate(row, &end, &[Group::E], steps)
        })
        .collect()
}

/// `n` codes keeping `base`'s `fixed` groups and drawing the others from the
/// prior N(0, I), seeded.
pub fn sample(base: &Latent, fixed: &[Group], n: usize, seed: u64) -> Vec<Latent> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let mut c = base.clone();
            for g in [Group::R, Group::E, Group::I] {
                if !fixed.contains(&g) {
                    for v in c.group_mut(g).iter_mut() {
                        *v = StandardNormal.sample(&mut rng);
                    }
                }
            }
            c
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lat(v: f32) -> Latent {
        Latent {
            z_r: vec![v; 2],
            z_e: vec![v; 3],
            z_i: vec![v; 1],
        }
    }

    #[test]
    fn interpolation_moves_only_the_named_group() {
        let p = interpolate(&lat(0.0), &lat(1.0), &[Group::E], 5).unwrap();
        assert_eq!(p.len(), 5);
        assert_eq!(p[2].z_e, vec![0.5; 3]);
        assert_eq!(p[4].z_e, vec![1.0; 3]);
        assert!(p
            .iter()
            .all(|c| c.z_r == vec![0.0; 2] && c.z_i == vec![0.0]));
        assert!(interpolate(&lat(0.0), &lat(1.0), &[Group::E], 1).is_err());
    }

    #[test]
    fn the_grid_moves_z_i_down_and_z_e_across() {
        let g = grid(&lat(0.0), &lat(1.0), 3).unwrap();
        assert_eq!((g.len(), g[0].len()), (3, 3));
        for (r, row) in g.iter().enumerate() {
            for (c, z) in row.iter().enumerate() {
                assert_eq!(z.z_i, vec![r as f32 / 2.0], "row {r} col {c}");
                assert_eq!(z.z_e, vec![c as f32 / 2.0; 3], "row {r} col {c}");
                assert_eq!(z.z_r, vec![0.0; 2], "z_R stays the first code's");
            }
        }
        assert!(grid(&lat(0.0), &lat(1.0), 1).is_err());
    }

    #[test]
    fn sampling_keeps_fixed_groups_and_is_seeded() {
        let s = sample(&lat(7.0), &[Group::I, Group::R], 4, 3);
        assert!(s
            .iter()
            .all(|c| c.z_i == vec![7.0] && c.z_r == vec![7.0; 2]));
        assert!(s.iter().all(|c| c.z_e != vec![7.0; 3]));
        assert_eq!(s, sample(&lat(7.0), &[Group::I, Group::R], 4, 3));
        assert_ne!(s[0].z_e, s[1].z_e);
    }
}

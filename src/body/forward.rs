//! The forward pass of FORWARD.md: phenotype → compact coefficients (§3),
//! rest state (§4), forward kinematics in the "local-ref" parameterisation
//! (§5) and linear blend skinning (§6). All in f64.

use nalgebra::{Matrix3, Matrix4, Vector3};

use super::{BodyModel, Phenotype, Pose};

/// Interpolation anchors per variation group (FORWARD.md §3.2).
const AGE: [f64; 5] = [-1.0 / 3.0, 0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0];
const TWO: [f64; 2] = [0.0, 1.0];
const THREE: [f64; 3] = [0.0, 0.5, 1.0];

/// Piecewise-linear hat weights of `v` over increasing `anchors`, clamped
/// (§3.1), appended to `out`.
fn hat(v: f64, anchors: &[f64], out: &mut Vec<f64>) {
    let n = anchors.len();
    let v = v.clamp(anchors[0], anchors[n - 1]);
    let i = anchors
        .iter()
        .position(|&a| a >= v)
        .unwrap_or(n - 1)
        .clamp(1, n - 1);
    let a = (v - anchors[i - 1]) / (anchors[i] - anchors[i - 1]);
    let start = out.len();
    out.resize(start + n, 0.0);
    out[start + i - 1] = 1.0 - a;
    out[start + i] = a;
}

/// The shape-only state of a body (FORWARD.md §4).
#[derive(Debug, Clone)]
pub struct RestState {
    /// Compact coefficients c (§3.4).
    pub coeffs: Vec<f64>,
    /// Rest vertices v̄ (4.1), metres.
    pub vertices: Vec<[f64; 3]>,
    /// Rest bone heads h (4.2).
    pub heads: Vec<Vector3<f64>>,
    /// Rest bone orientations R (4.4).
    pub orientations: Vec<Matrix3<f64>>,
}

impl RestState {
    /// Rest bone poses P_j = [R_j | h_j] (4.5).
    pub fn bone_poses(&self) -> Vec<Matrix4<f64>> {
        self.orientations
            .iter()
            .zip(&self.heads)
            .map(|(r, h)| rigid(r, h))
            .collect()
    }
}

/// A posed body: the outputs anny calls `vertices` and `bone_poses`.
#[derive(Debug, Clone)]
pub struct BodyOutput {
    /// Rest state it was posed from.
    pub rest: RestState,
    /// Posed vertices v (6.1), metres, pelvis-centred for an identity root.
    pub vertices: Vec<[f64; 3]>,
    /// Posed world bone poses W_j (5.4).
    pub bone_poses: Vec<Matrix4<f64>>,
}

fn rigid(r: &Matrix3<f64>, t: &Vector3<f64>) -> Matrix4<f64> {
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(r);
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(t);
    m
}

/// argmax over R in SO(3) of tr(Rᵀ M): SVD with the determinant fix (4.4).
pub(crate) fn nearest_rotation(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = m.svd(true, true);
    let (Some(mut u), Some(vt)) = (svd.u, svd.v_t) else {
        return Matrix3::identity();
    };
    // nalgebra does not sort singular values: flip the smallest one's column.
    if u.determinant() * vt.determinant() < 0.0 {
        let s = svd.singular_values;
        let imin = (0..3).min_by(|&a, &b| s[a].total_cmp(&s[b])).unwrap_or(2);
        for r in 0..3 {
            u[(r, imin)] = -u[(r, imin)];
        }
    }
    u * vt
}

impl BodyModel {
    /// Compact shape coefficients c of a phenotype (§3).
    pub fn coefficients(&self, phenotype: &Phenotype) -> Vec<f64> {
        let [gender, age, muscle, weight, height, proportions] = *phenotype;
        let mut x = Vec::with_capacity(26);
        x.extend([1.0 / 3.0; 3]);
        hat(gender, &TWO, &mut x);
        hat(age, &AGE, &mut x);
        hat(muscle, &THREE, &mut x);
        hat(weight, &THREE, &mut x);
        hat(height, &TWO, &mut x);
        hat(proportions, &TWO, &mut x);
        hat(0.5, &THREE, &mut x); // cup size, fixed
        hat(0.5, &THREE, &mut x); // firmness, fixed
        let c = self.n_coeffs;
        let mut coeffs = vec![0.0; c];
        for k in 0..self.n_blend {
            let row = &self.mask[k * 26..(k + 1) * 26];
            let w: f64 = row
                .iter()
                .zip(&x)
                .map(|(&m, &xj)| m * xj + 1.0 - m)
                .product();
            if w != 0.0 {
                for (a, &p) in coeffs.iter_mut().zip(&self.projection[k * c..(k + 1) * c]) {
                    *a += w * p;
                }
            }
        }
        coeffs
    }

    /// The rest state of a phenotype (§4).
    pub fn rest(&self, phenotype: &Phenotype) -> RestState {
        let coeffs = self.coefficients(phenotype);
        let v = self.vertex_count();
        let j = self.bone_count();
        let mut flat: Vec<f64> = self.template_vertices.iter().flatten().copied().collect();
        let mut heads: Vec<f64> = self.template_bone_heads.iter().flatten().copied().collect();
        let mut orient = self.orient_template.clone();
        for (a, &ca) in coeffs.iter().enumerate() {
            if ca == 0.0 {
                continue;
            }
            let axpy = |dst: &mut [f64], src: &[f64]| {
                for (d, s) in dst.iter_mut().zip(src) {
                    *d += ca * s;
                }
            };
            axpy(&mut flat, &self.blendshapes[a * v * 3..(a + 1) * v * 3]);
            axpy(
                &mut heads,
                &self.bone_heads_blendshapes[a * j * 3..(a + 1) * j * 3],
            );
            axpy(
                &mut orient,
                &self.orient_blendshapes[a * j * 9..(a + 1) * j * 9],
            );
        }
        RestState {
            coeffs,
            vertices: flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
            heads: heads
                .chunks_exact(3)
                .map(|c| Vector3::new(c[0], c[1], c[2]))
                .collect(),
            orientations: orient
                .chunks_exact(9)
                .map(|m| nearest_rotation(&Matrix3::from_row_slice(m)))
                .collect(),
        }
    }

    /// Poses a rest state (§5, §6).
    ///
    /// # Panics
    /// If `pose` has a different bone count than the model (construct poses
    /// with [`Pose::identity`] or [`super::PoseSpec::to_pose`]).
    pub fn pose(&self, rest: RestState, pose: &Pose) -> BodyOutput {
        let j = self.bone_count();
        assert_eq!(pose.deltas.len(), j, "pose has the wrong bone count");
        let u = &self.reference_orientations;
        let (r, h) = (&rest.orientations, &rest.heads);
        let mut g = vec![Matrix3::identity(); j];
        let mut q = vec![Vector3::zeros(); j];
        let mut world_rot = vec![Matrix3::identity(); j];
        for c in 0..j {
            let delta = &pose.deltas[c];
            let dm: Matrix3<f64> = delta.fixed_view::<3, 3>(0, 0).into_owned();
            let dv: Vector3<f64> = delta.fixed_view::<3, 1>(0, 3).into_owned();
            match self.parents[c] {
                None => {
                    g[c] = u[c].transpose() * dm;
                    q[c] = u[c].transpose() * dv;
                }
                Some(p) => {
                    let a_p = if p == 0 {
                        Matrix3::identity()
                    } else {
                        u[p] * r[p].transpose()
                    };
                    let offset = a_p * (h[c] - h[p]);
                    g[c] = g[p] * dm;
                    q[c] = q[p] + g[p] * (dv + offset);
                }
            }
            world_rot[c] = g[c] * u[c];
        }
        let bone_poses: Vec<Matrix4<f64>> = (0..j).map(|c| rigid(&world_rot[c], &q[c])).collect();
        // Skinning transforms T_j = [V_j R_jᵀ | q_j − V_j R_jᵀ h_j] (5.7).
        let skin: Vec<(Matrix3<f64>, Vector3<f64>)> = (0..j)
            .map(|c| {
                let l = world_rot[c] * r[c].transpose();
                (l, q[c] - l * h[c])
            })
            .collect();
        let vertices = rest
            .vertices
            .iter()
            .zip(self.vertex_bones.iter().zip(&self.vertex_weights))
            .map(|(v, (bones, weights))| {
                let v = Vector3::new(v[0], v[1], v[2]);
                let mut acc = Vector3::zeros();
                for k in 0..9 {
                    if weights[k] != 0.0 {
                        let (l, t) = &skin[bones[k] as usize];
                        acc += weights[k] * (l * v + t);
                    }
                }
                [acc.x, acc.y, acc.z]
            })
            .collect();
        BodyOutput {
            rest,
            vertices,
            bone_poses,
        }
    }

    /// Phenotype and pose → posed body.
    pub fn forward(&self, phenotype: &Phenotype, pose: &Pose) -> BodyOutput {
        self.pose(self.rest(phenotype), pose)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hat_weights_interpolate_and_clamp() {
        let mut v = Vec::new();
        hat(0.25, &THREE, &mut v);
        assert_eq!(v, vec![0.5, 0.5, 0.0]);
        v.clear();
        hat(2.0, &THREE, &mut v);
        assert_eq!(v, vec![0.0, 0.0, 1.0]);
        v.clear();
        hat(-1.0, &AGE, &mut v);
        assert_eq!(v, vec![1.0, 0.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn nearest_rotation_matches_horn_and_fixes_reflections() {
        let m = Matrix3::new(0.9, 0.2, -0.1, -0.3, 1.5, 0.05, 0.2, 0.1, -0.002);
        let r = nearest_rotation(&m);
        assert!((r.determinant() - 1.0).abs() < 1e-12);
        assert!((r * r.transpose() - Matrix3::identity()).norm() < 1e-12);
        // Horn's quaternion method (FORWARD.md 4.4) as the independent twin.
        let n = nalgebra::Matrix4::new(
            m[(0, 0)] + m[(1, 1)] + m[(2, 2)],
            m[(2, 1)] - m[(1, 2)],
            m[(0, 2)] - m[(2, 0)],
            m[(1, 0)] - m[(0, 1)],
            m[(2, 1)] - m[(1, 2)],
            m[(0, 0)] - m[(1, 1)] - m[(2, 2)],
            m[(0, 1)] + m[(1, 0)],
            m[(0, 2)] + m[(2, 0)],
            m[(0, 2)] - m[(2, 0)],
            m[(0, 1)] + m[(1, 0)],
            -m[(0, 0)] + m[(1, 1)] - m[(2, 2)],
            m[(1, 2)] + m[(2, 1)],
            m[(1, 0)] - m[(0, 1)],
            m[(0, 2)] + m[(2, 0)],
            m[(1, 2)] + m[(2, 1)],
            -m[(0, 0)] - m[(1, 1)] + m[(2, 2)],
        );
        let eig = n.symmetric_eigen();
        let imax = (0..4)
            .max_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]))
            .unwrap();
        let qv = eig.eigenvectors.column(imax);
        let (w, x, y, z) = (qv[0], qv[1], qv[2], qv[3]);
        let horn = Matrix3::new(
            w * w + x * x - y * y - z * z,
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
            2.0 * (x * y + w * z),
            w * w - x * x + y * y - z * z,
            2.0 * (y * z - w * x),
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            w * w - x * x - y * y + z * z,
        );
        assert!((r - horn).norm() < 1e-10, "{r} vs {horn}");
    }
}

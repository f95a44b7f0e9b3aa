//! Sensor poses: 4×4 rigid transforms between a sensor's camera frame
//! (OpenCV axes: x right, y down, z forward) and the world (Z up), stored
//! row-major as `[f64; 16]` in configs and recordings.

use nalgebra::{Matrix3, Matrix4, Vector3};

/// World → camera for a sensor at `eye` looking at `target`, world Z up.
/// (If the view is vertical, world X is taken as the camera's right.)
pub fn camera_from_world_look_at(eye: [f64; 3], target: [f64; 3]) -> Matrix4<f64> {
    let f = (Vector3::from(target) - Vector3::from(eye)).normalize();
    let mut r = f.cross(&Vector3::z());
    if r.norm() < 1e-9 {
        r = Vector3::x();
    }
    let r = r.normalize();
    let d = f.cross(&r);
    let rot = Matrix3::from_rows(&[r.transpose(), d.transpose(), f.transpose()]);
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&rot);
    m.fixed_view_mut::<3, 1>(0, 3)
        .copy_from(&(-rot * Vector3::from(eye)));
    m
}

/// World ← camera (the extrinsic a booth config stores) for a sensor at
/// `eye` looking at `target`.
pub fn world_from_camera_look_at(eye: [f64; 3], target: [f64; 3]) -> [f64; 16] {
    to_row_major(&rigid_inverse(&camera_from_world_look_at(eye, target)))
}

/// Inverse of a rigid transform.
pub fn rigid_inverse(m: &Matrix4<f64>) -> Matrix4<f64> {
    let r = m.fixed_view::<3, 3>(0, 0).transpose();
    let t = -(r * m.fixed_view::<3, 1>(0, 3));
    let mut out = Matrix4::identity();
    out.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    out.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
    out
}

/// Row-major array of a matrix.
pub fn to_row_major(m: &Matrix4<f64>) -> [f64; 16] {
    std::array::from_fn(|i| m[(i / 4, i % 4)])
}

/// Applies a row-major 4×4 rigid transform to points in place (f64 math).
pub fn transform_points(m: &[f64; 16], points: &mut [[f32; 3]]) {
    for p in points {
        let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
        for r in 0..3 {
            p[r] = (m[r * 4] * x + m[r * 4 + 1] * y + m[r * 4 + 2] * z + m[r * 4 + 3]) as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_maps_target_onto_the_optical_axis() {
        let (eye, target) = ([1.0, -2.0, 0.5], [0.0, 0.0, 0.2]);
        let m = camera_from_world_look_at(eye, target);
        let t = m * nalgebra::Vector4::new(target[0], target[1], target[2], 1.0);
        assert!(t.x.abs() < 1e-12 && t.y.abs() < 1e-12 && t.z > 0.0);
        // World up maps to camera −y (image up).
        let up = m.fixed_view::<3, 3>(0, 0) * Vector3::z();
        assert!(up.y < 0.0);
        let w = world_from_camera_look_at(eye, target);
        let mut p = [[0.0f32, 0.0, 0.0]];
        transform_points(&w, &mut p);
        for k in 0..3 {
            assert!((p[0][k] as f64 - eye[k]).abs() < 1e-6);
        }
    }
}

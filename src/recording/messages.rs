//! The Foxglove messages scantag publishes, built in one place: recordings
//! (`writer.rs`) and the live view (`pipeline/foxglove_sink.rs`) send the
//! same depth images, calibrations, clouds and transforms, so what a viewer
//! shows live is what it shows from the file.
//!
//! - depth: `foxglove.RawImage`, encoding `16UC1`, the sensor's raw depth
//!   units (its `depth_scale_m` metres each; lossless);
//! - calibration: `foxglove.CameraCalibration`, pinhole without distortion
//!   (`plumb_bob`, D = 0), K and P from the intrinsics;
//! - cloud: `foxglove.PointCloud`, x, y, z float32, stride 12;
//! - transform: `foxglove.FrameTransform`, parent `world`, the child frame
//!   the sensor's messages name, from a row-major world ← sensor 4×4.

use foxglove::messages::{
    packed_element_field::NumericType, CameraCalibration, FrameTransform, PackedElementField,
    PointCloud, Quaternion, RawImage, Timestamp, Vector3,
};

use crate::sensor::depth::Intrinsics;
use crate::sensor::protocol::DepthImage;

/// The parent frame of every transform.
pub const WORLD_FRAME: &str = "world";

/// A time in ns as a Foxglove timestamp.
pub fn stamp(ns: u64) -> Option<Timestamp> {
    Some(Timestamp::new(
        (ns / 1_000_000_000) as u32,
        (ns % 1_000_000_000) as u32,
    ))
}

/// The pinhole calibration of `img`'s camera.
pub fn calibration(
    frame_id: &str,
    t_ns: u64,
    img: &DepthImage,
    k: &Intrinsics,
) -> CameraCalibration {
    let (fx, fy, cx, cy) = (k.fx as f64, k.fy as f64, k.cx as f64, k.cy as f64);
    CameraCalibration {
        timestamp: stamp(t_ns),
        frame_id: frame_id.into(),
        width: img.width as u32,
        height: img.height as u32,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: vec![fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    }
}

/// A depth image, little-endian 16-bit in the sensor's units.
pub fn depth_image(frame_id: &str, t_ns: u64, img: &DepthImage) -> RawImage {
    let mut data = Vec::with_capacity(img.depth.len() * 2);
    for v in &img.depth {
        data.extend_from_slice(&v.to_le_bytes());
    }
    RawImage {
        timestamp: stamp(t_ns),
        frame_id: frame_id.into(),
        width: img.width as u32,
        height: img.height as u32,
        encoding: "16UC1".into(),
        step: img.width as u32 * 2,
        data: data.into(),
    }
}

/// A cloud in `frame_id`'s frame.
pub fn cloud(frame_id: &str, t_ns: u64, points: &[[f32; 3]]) -> PointCloud {
    let mut data = Vec::with_capacity(points.len() * 12);
    for p in points {
        for c in p {
            data.extend_from_slice(&c.to_le_bytes());
        }
    }
    let field = |name: &str, offset: u32| PackedElementField {
        name: name.into(),
        offset,
        r#type: NumericType::Float32 as i32,
    };
    PointCloud {
        timestamp: stamp(t_ns),
        frame_id: frame_id.into(),
        pose: None,
        point_stride: 12,
        fields: vec![field("x", 0), field("y", 4), field("z", 8)],
        data: data.into(),
    }
}

/// World ← `child` from a row-major 4×4 (its rotation block made a unit
/// quaternion).
pub fn transform(child: &str, t_ns: u64, m: &[f64; 16]) -> FrameTransform {
    let r = nalgebra::Rotation3::from_matrix(&nalgebra::Matrix3::new(
        m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10],
    ));
    let q = nalgebra::UnitQuaternion::from_rotation_matrix(&r);
    FrameTransform {
        timestamp: stamp(t_ns),
        parent_frame_id: WORLD_FRAME.into(),
        child_frame_id: child.into(),
        translation: Some(Vector3 {
            x: m[3],
            y: m[7],
            z: m[11],
        }),
        rotation: Some(Quaternion {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The quaternion rebuilds the rotation it came from (the matrix a
    /// reader makes from x, y, z, w: the textbook formula, written out).
    #[test]
    fn a_transform_rebuilds_its_extrinsic() {
        let (a, b) = (0.7_f64, -0.4_f64);
        // Rz(a) · Rx(b), translation (1, -2, 0.5).
        let (ca, sa, cb, sb) = (a.cos(), a.sin(), b.cos(), b.sin());
        let rot = [
            [ca, -sa * cb, sa * sb],
            [sa, ca * cb, -ca * sb],
            [0.0, sb, cb],
        ];
        let mut m = [0.0; 16];
        for i in 0..3 {
            for j in 0..3 {
                m[i * 4 + j] = rot[i][j];
            }
        }
        m[3] = 1.0;
        m[7] = -2.0;
        m[11] = 0.5;
        m[15] = 1.0;
        let t = transform("front", 0, &m);
        let q = t.rotation.unwrap();
        let (x, y, z, w) = (q.x, q.y, q.z, q.w);
        let back = [
            [
                1.0 - 2.0 * (y * y + z * z),
                2.0 * (x * y - z * w),
                2.0 * (x * z + y * w),
            ],
            [
                2.0 * (x * y + z * w),
                1.0 - 2.0 * (x * x + z * z),
                2.0 * (y * z - x * w),
            ],
            [
                2.0 * (x * z - y * w),
                2.0 * (y * z + x * w),
                1.0 - 2.0 * (x * x + y * y),
            ],
        ];
        for i in 0..3 {
            for j in 0..3 {
                assert!((back[i][j] - rot[i][j]).abs() < 1e-12, "{i},{j}");
            }
        }
        let v = t.translation.unwrap();
        assert_eq!((v.x, v.y, v.z), (1.0, -2.0, 0.5));
        assert_eq!(
            (t.parent_frame_id.as_str(), t.child_frame_id.as_str()),
            ("world", "front")
        );
    }

    #[test]
    fn clouds_and_images_are_little_endian_and_strided() {
        let c = cloud(
            "world",
            1_500_000_000,
            &[[1.0, -2.0, 3.5], [0.0, 0.25, -1.0]],
        );
        assert_eq!(c.data.len(), 24);
        assert_eq!(&c.data[4..8], &(-2.0f32).to_le_bytes());
        assert_eq!(&c.data[20..24], &(-1.0f32).to_le_bytes());
        let ts = c.timestamp.unwrap();
        assert_eq!((ts.sec(), ts.nsec()), (1, 500_000_000));
        let img = DepthImage {
            seq: 0,
            device_time_us: 0,
            width: 2,
            height: 1,
            depth: vec![0x0102, 0xfffe],
        };
        let r = depth_image("front", 0, &img);
        assert_eq!(&r.data[..], &[0x02, 0x01, 0xfe, 0xff]);
        assert_eq!(r.step, 4);
    }
}

//! The serial source against the real firmware simulator on a real pty
//! (issue #5): ≥ 100 frames whose points lie on the rendered body's surface
//! within the noise model's bound, and survival of every injected fault.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

mod common;

use std::path::Path;
use std::process::{Command, Stdio};

use common::{start_sim, Sim};

use nalgebra::{Matrix4, Vector3, Vector4};
use scantag::body::{BodyModel, PoseSpec, DEFAULT_MODEL_PATH};
use scantag::sensor::serial::{SerialConfig, SerialSource};
use scantag::sensor::Source;

fn point_triangle_distance(
    p: Vector3<f64>,
    a: Vector3<f64>,
    b: Vector3<f64>,
    c: Vector3<f64>,
) -> f64 {
    // Ericson, Real-Time Collision Detection, 5.1.5.
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(&ap), ac.dot(&ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return (p - a).norm();
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(&bp), ac.dot(&bp));
    if d3 >= 0.0 && d4 <= d3 {
        return (p - b).norm();
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return (p - (a + ab * v)).norm();
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(&cp), ac.dot(&cp));
    if d6 >= 0.0 && d5 <= d6 {
        return (p - c).norm();
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return (p - (a + ac * w)).norm();
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return (p - (b + (c - b) * w)).norm();
    }
    let denom = 1.0 / (va + vb + vc);
    let (v, w) = (vb * denom, vc * denom);
    (p - (a + ab * v + ac * w)).norm()
}

/// Distance from `p` to the nearest triangle of a mesh (brute force).
fn distance_to_mesh(p: Vector3<f64>, verts: &[Vector3<f64>], faces: &[[u32; 3]]) -> f64 {
    faces
        .iter()
        .map(|t| {
            point_triangle_distance(
                p,
                verts[t[0] as usize],
                verts[t[1] as usize],
                verts[t[2] as usize],
            )
        })
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn frames_from_the_simulator_lie_on_the_rendered_surface() {
    let sim = start_sim(&[
        "--frames", "400", "--seed", "1", "--flying", "0", "--hold", "20", "--fps", "60",
    ]);
    let mut src = SerialSource::open(
        SerialConfig::from_url(&format!("serial://{}?id=front", sim.port)).unwrap(),
    )
    .unwrap();
    let info = src.info().unwrap().clone();
    assert_eq!((info.width, info.height), (320, 240));
    let model = BodyModel::load(Path::new(DEFAULT_MODEL_PATH)).unwrap();
    let noise_k = 0.0015;
    let (mut checked, mut worst_ratio) = (0usize, 0.0f64);
    for i in 0..110 {
        let f = src.next_frame().unwrap().expect("a frame");
        assert_eq!(f.sensor, "front");
        assert!(
            f.cloud.len() > 3000,
            "frame {i}: only {} points",
            f.cloud.len()
        );
        let truth: serde_json::Value =
            serde_json::from_str(f.ground_truth.as_deref().expect("ground truth")).unwrap();
        assert_eq!(truth["seq"].as_u64(), Some(f.seq));
        if i % 10 != 0 {
            continue;
        }
        let phen: [f64; 6] = serde_json::from_value(truth["phenotype"].clone()).unwrap();
        let pose: PoseSpec = serde_json::from_value(truth["pose"].clone()).unwrap();
        let cam: Vec<f64> = serde_json::from_value(truth["camera_from_world"].clone()).unwrap();
        let cam = Matrix4::from_row_slice(&cam);
        let out = model.forward(&phen, &pose.to_pose(&model).unwrap());
        let tri: Vec<Vector3<f64>> = out
            .vertices
            .iter()
            .map(|v| {
                let p = cam * Vector4::new(v[0], v[1], v[2], 1.0);
                Vector3::new(p.x, p.y, p.z)
            })
            .collect();
        for p in f.cloud.points.iter().step_by(f.cloud.len() / 60) {
            let p = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            let d = distance_to_mesh(p, &tri, model.faces());
            // Noise is along the ray, so the distance to the surface is at most
            // |Δz|: 5σ(z) plus half a depth unit (0.25 mm) of quantisation.
            let bound = 5.0 * noise_k * p.z * p.z + 0.00025 + 1e-6;
            worst_ratio = worst_ratio.max(d / bound);
            checked += 1;
        }
    }
    println!("checked {checked} points; worst distance / bound = {worst_ratio:.3}");
    assert!(
        worst_ratio <= 1.0,
        "a point is off the surface: {worst_ratio:.3} × the bound"
    );
    let s = src.stats();
    assert_eq!(
        (s.frames, s.bad_frames, s.missing_frames),
        (110, 0, 0),
        "{s:?}"
    );
}

/// Reads `n` frames through a fault; returns the stats.
fn survive(extra: &[&str], n: u64) -> scantag::sensor::SourceStats {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("sensor");
    let link_s = link.to_string_lossy().to_string();
    let mut args = vec![
        "--seed",
        "2",
        "--fps",
        "60",
        "--width",
        "160",
        "--height",
        "120",
        "--link",
        link_s.as_str(),
    ];
    args.extend_from_slice(extra);
    let sim = start_sim(&args);
    let mut src = SerialSource::open(
        SerialConfig::from_url(&format!("serial://{}?reconnect_s=10", sim.port)).unwrap(),
    )
    .unwrap();
    for _ in 0..n {
        let f = src.next_frame().unwrap().expect("frames keep coming");
        assert!(f
            .cloud
            .points
            .iter()
            .all(|p| p.iter().all(|c| c.is_finite())));
    }
    src.stats()
}

#[test]
fn byte_flips_are_counted_and_skipped() {
    let s = survive(&["--flip-rate", "0.00002"], 120);
    assert!(s.bad_frames > 0 && s.missing_frames > 0, "{s:?}");
}

#[test]
fn byte_drops_are_counted_and_skipped() {
    let s = survive(&["--drop-rate", "0.00002"], 120);
    assert!(s.bad_frames > 0, "{s:?}");
}

#[test]
fn truncated_frames_are_counted_and_skipped() {
    let s = survive(&["--truncate-every", "7"], 100);
    assert!(s.bad_frames >= 10 && s.missing_frames >= 10, "{s:?}");
}

#[test]
fn stalls_are_survived_and_counted() {
    let s = survive(&["--stall-every", "40", "--stall-ms", "1500"], 100);
    assert!(s.stalls >= 1, "{s:?}");
    assert_eq!(s.bad_frames, 0, "{s:?}");
}

#[test]
fn disconnects_are_followed_by_reconnects() {
    let s = survive(&["--disconnect-every", "30", "--down-ms", "400"], 100);
    assert!(s.reconnects >= 2, "{s:?}");
}

#[test]
fn a_recorder_killed_mid_way_leaves_a_readable_file() {
    use scantag::recording::{inspect, ReplaySource};
    let sim = start_sim(&["--seed", "3", "--fps", "30"]);
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("killed.mcap");
    let mut rec = Command::new(env!("CARGO_BIN_EXE_scantag"))
        .args([
            "record",
            "--source",
            &format!("serial://{}?id=front", sim.port),
            "--out",
        ])
        .arg(&out)
        .args(["--frames", "100000"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(2500));
    rec.kill().unwrap(); // SIGKILL: no destructor, no summary, no footer
    rec.wait().unwrap();
    let info = inspect(&out).unwrap();
    let mut src = ReplaySource::open(&out, false).unwrap();
    let mut seqs = Vec::new();
    while let Ok(Some(f)) = src.next_frame() {
        assert!(!f.cloud.is_empty());
        seqs.push(f.seq);
    }
    println!(
        "killed recorder: {} frames recovered; damage: {:?}",
        seqs.len(),
        info.damage
    );
    assert!(seqs.len() >= 20, "only {} frames recovered", seqs.len());
    assert!(!info.finished && info.damage.is_some());
    assert_eq!(
        seqs,
        (0..seqs.len() as u64).collect::<Vec<_>>(),
        "a consecutive prefix"
    );
}

#[test]
fn a_three_sensor_booth_fuses_into_one_world_cloud_on_the_body() {
    use scantag::sensor::extrinsic::world_from_camera_look_at;
    use scantag::sensor::fusion::{BoothSensor, FusedSource, TimeBase};
    let eyes = [[0.0, -2.6, 0.1], [2.2, 1.4, 0.3], [-2.2, 1.4, -0.2]];
    let sims: Vec<Sim> = eyes
        .iter()
        .map(|e| {
            let eye = format!("{},{},{}", e[0], e[1], e[2]);
            start_sim(&[
                "--seed", "4", "--fps", "30", "--width", "160", "--height", "120", "--flying", "0",
                "--hold", "1000", "--eye", &eye,
            ])
        })
        .collect();
    let sensors = sims
        .iter()
        .zip(&eyes)
        .enumerate()
        .map(|(i, (s, e))| BoothSensor {
            source: Box::new(
                SerialSource::open(
                    SerialConfig::from_url(&format!("serial://{}?id=s{i}", s.port)).unwrap(),
                )
                .unwrap(),
            ),
            extrinsic: world_from_camera_look_at(*e, [0.0, 0.0, 0.0]),
        })
        .collect();
    // Free-running sensors (each device clock starts at its own START): match
    // on arrival, within a little more than one 30 fps period.
    let mut booth = FusedSource::new("booth", sensors, 40_000_000, TimeBase::Arrival).unwrap();
    let model = BodyModel::load(Path::new(DEFAULT_MODEL_PATH)).unwrap();
    let mut fused = 0;
    for _ in 0..30 {
        let f = booth.next_frame().unwrap().expect("fused frame");
        fused += 1;
        if fused % 10 != 1 {
            continue;
        }
        let truth: serde_json::Value =
            serde_json::from_str(f.ground_truth.as_deref().unwrap()).unwrap();
        let phen: [f64; 6] = serde_json::from_value(truth["phenotype"].clone()).unwrap();
        let pose: PoseSpec = serde_json::from_value(truth["pose"].clone()).unwrap();
        let verts = model
            .forward(&phen, &pose.to_pose(&model).unwrap())
            .vertices;
        let tri: Vec<Vector3<f64>> = verts
            .iter()
            .map(|v| Vector3::new(v[0], v[1], v[2]))
            .collect();
        // World-frame points from all three sensors lie on the one body, and
        // the views cover its front, left-back and right-back (x of both signs, y of both signs).
        let (mut neg_y, mut pos_y) = (0, 0);
        for p in f.cloud.points.iter().step_by(f.cloud.len() / 80) {
            let p = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            let d = distance_to_mesh(p, &tri, model.faces());
            assert!(d < 0.06, "fused point {p:?} is {d:.3} m off the body");
            if p.y < -0.05 {
                neg_y += 1
            } else if p.y > 0.05 {
                pos_y += 1
            }
        }
        assert!(
            neg_y > 5 && pos_y > 5,
            "views do not cover front and back: {neg_y} {pos_y}"
        );
    }
    assert_eq!(fused, 30);
}

#[test]
fn a_refused_command_is_a_protocol_error_not_an_io_error() {
    // #15: the simulator refuses a rate above its maximum (60 fps by default).
    let sim = start_sim(&["--frames", "100"]);
    let err = SerialSource::open(
        SerialConfig::from_url(&format!("serial://{}?rate=500", sim.port)).unwrap(),
    )
    .err()
    .expect("a rate of 500 fps is refused");
    match &err {
        scantag::Error::Protocol { device, message } => {
            assert_eq!(device.display().to_string(), sim.port);
            assert!(
                message.contains("refused command") && message.contains("rate 500"),
                "{message}"
            );
        }
        other => panic!("{other:?}"),
    }
}

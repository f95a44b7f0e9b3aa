//! Recordings (issue #5): record → replay is lossless (every point and
//! timestamp), a damaged file replays up to the damage and says where, and
//! a recorder killed with SIGKILL leaves a file readable up to its last
//! complete chunk.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

use std::sync::Arc;

use scantag::cloud::PointCloud;
use scantag::recording::{inspect, RecordingWriter, ReplaySource, SensorMeta, IDENTITY};
use scantag::sensor::depth::{unproject, Intrinsics};
use scantag::sensor::protocol::DepthImage;
use scantag::sensor::{SensorFrame, Source};

const K: Intrinsics = Intrinsics {
    fx: 150.0,
    fy: 152.0,
    cx: 31.5,
    cy: 23.5,
    depth_scale_m: 0.0005,
};

fn depth_frame(sensor: &str, seq: u64) -> SensorFrame {
    let (w, h) = (64u16, 48u16);
    let depth: Vec<u16> = (0..w as u32 * h as u32)
        .map(|i| {
            if (i + seq as u32).is_multiple_of(7) {
                0
            } else {
                (3000 + (i * 13 + seq as u32 * 101) % 2000) as u16
            }
        })
        .collect();
    let img = DepthImage {
        seq: seq as u32,
        device_time_us: seq * 33_333,
        width: w,
        height: h,
        depth,
    };
    SensorFrame {
        sensor: sensor.into(),
        seq,
        stamp_ns: seq * 33_333_000,
        width: w,
        height: h,
        cloud: unproject(&img, &K),
        ground_truth: Some(format!("{{\"seq\":{seq}}}")),
        depth: Some(Arc::new(img)),
        intrinsics: Some(K),
        members: Vec::new(),
        member_depth: Vec::new(),
    }
}

fn cloud_frame(sensor: &str, seq: u64) -> SensorFrame {
    SensorFrame {
        sensor: sensor.into(),
        seq,
        stamp_ns: 5 + seq * 50_000_000,
        width: 0,
        height: 0,
        cloud: PointCloud::from_points(
            (0..100)
                .map(|i| [i as f32 * 0.1, -(seq as f32), 1e-3 * i as f32])
                .collect(),
        ),
        ground_truth: None,
        depth: None,
        intrinsics: None,
        members: Vec::new(),
        member_depth: Vec::new(),
    }
}

fn write(path: &std::path::Path, n: u64) -> Vec<SensorFrame> {
    let mut w = RecordingWriter::create(path).unwrap();
    w.add_sensor(SensorMeta {
        id: "a".into(),
        extrinsic: IDENTITY,
        intrinsics: Some(K),
    })
    .unwrap();
    w.add_sensor(SensorMeta {
        id: "b".into(),
        extrinsic: IDENTITY,
        intrinsics: None,
    })
    .unwrap();
    let mut frames = Vec::new();
    for s in 0..n {
        for f in [depth_frame("a", s), cloud_frame("b", s)] {
            w.write_frame(&f).unwrap();
            frames.push(f);
        }
    }
    w.finish().unwrap();
    frames
}

fn replay_all(path: &std::path::Path) -> (Vec<SensorFrame>, Option<String>) {
    let mut src = ReplaySource::open(path, false).unwrap();
    let mut out = Vec::new();
    loop {
        match src.next_frame() {
            Ok(Some(f)) => out.push(f),
            Ok(None) => return (out, None),
            Err(e) => return (out, Some(e.to_string())),
        }
    }
}

#[test]
fn record_replay_round_trip_is_lossless() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("x.mcap");
    let frames = write(&p, 25);
    let (back, err) = replay_all(&p);
    assert_eq!(err, None);
    assert_eq!(back.len(), frames.len());
    for (a, b) in frames.iter().zip(&back) {
        assert_eq!(
            (&a.sensor, a.seq, a.stamp_ns),
            (&b.sensor, b.seq, b.stamp_ns)
        );
        assert_eq!(a.cloud.points, b.cloud.points, "every point equal");
        assert_eq!(a.ground_truth, b.ground_truth);
        assert_eq!(a.depth, b.depth);
    }
    let info = inspect(&p).unwrap();
    assert_eq!(info.damage, None);
    assert!(info.finished);
    let depth = info
        .channels
        .iter()
        .find(|c| c.topic == "/a/depth")
        .unwrap();
    assert_eq!(
        (depth.count, depth.schema.as_str(), depth.gaps),
        (25, "foxglove.RawImage", 0)
    );
    assert!((depth.rate_hz - 30.0).abs() < 0.01, "{}", depth.rate_hz);
    assert_eq!(info.sensors.len(), 2);
}

#[test]
fn damaged_recording_replays_up_to_the_damage_and_says_where() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("x.mcap");
    let frames = write(&p, 60);
    let bytes = std::fs::read(&p).unwrap();
    let cut = d.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();
    let (back, err) = replay_all(&cut);
    let err = err.expect("damage reported");
    assert!(
        err.contains("recording damaged") && err.contains("cut.mcap"),
        "{err}"
    );
    // A typed error (#15), placed after the last frame replayed.
    assert!(
        err.contains(&format!("frame {}: ", back.len())),
        "{err} ({} frames back)",
        back.len()
    );
    assert!(
        back.len() >= 40 && back.len() < frames.len(),
        "{} frames recovered",
        back.len()
    );
    for (a, b) in frames.iter().zip(&back) {
        assert_eq!(a.cloud.points, b.cloud.points);
    }
    assert!(inspect(&cut).unwrap().damage.is_some());
    // Not an MCAP file at all.
    std::fs::write(&cut, b"hello").unwrap();
    let (back, err) = replay_all(&cut);
    assert!(back.is_empty() && err.is_some());
}

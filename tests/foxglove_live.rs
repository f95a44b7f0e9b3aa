//! The `foxglove` live sink (#17) seen by a client that shares no code with
//! it: `tests/foxglove/live_client.py`, a plain `websockets` client
//! speaking the Foxglove WebSocket protocol, decoding protobuf with the
//! descriptors the server advertises. One sensor and a three-sensor booth
//! replayed: every tag arrives in order and valid against the published
//! schema, every cloud holds the tag's points, every depth image is the
//! recorded one byte for byte, every transform the declared extrinsic. A
//! viewer that stops reading never slows the pipeline; a taken port is a
//! clear error.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

mod common;

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;

use common::nats::free_port;
use serde_json::Value;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// A replay pipeline of `recordings` (one: a sensor; three: a booth fused on
/// device time) with a foxglove sink (`sink` lines added to it) and a
/// JSON-lines sink into `dir`.
fn pipeline(dir: &Path, recordings: &[&str], port: u16, sink: &str) -> PathBuf {
    let crop = "{ min = [-1.0, -1.0, -1.2], max = [1.0, 1.0, 1.2] }";
    let sources: String = recordings
        .iter()
        .map(|r| format!("[[source]]\nurl = \"{ROOT}/recordings/{r}\"\n"))
        .collect();
    let (fusion, voxel, gallery) = if recordings.len() > 1 {
        (
            "[fusion]\ntolerance_ms = 40\ntime_base = \"device\"\n",
            0.02,
            "ten-enrolled",
        )
    } else {
        ("", 0.01, "3people-enrolled")
    };
    let t = format!(
        "[pipeline]\nmode = \"replay\"\nqueue = 4\n{sources}{fusion}\
         [preprocess]\ncrop = {crop}\nvoxel = {voxel}\noutliers = {{ neighbors = 20, std_ratio = 2.0 }}\n\
         [model]\npath = \"{ROOT}/models/small-views-sw30\"\npose_path = \"{ROOT}/models/small-bodies\"\n\
         [gallery]\npath = \"{ROOT}/recordings/{gallery}.gallery\"\nspaces = [\"shape\", \"pose\"]\nk = 3\n\
         [[sink]]\nkind = \"jsonl\"\npath = \"{jsonl}\"\n\
         [[sink]]\nkind = \"foxglove\"\nlisten = \"127.0.0.1:{port}\"\n{sink}\n",
        jsonl = dir.join("tags.jsonl").display(),
    );
    let p = dir.join("pipeline.toml");
    std::fs::write(&p, t).unwrap();
    p
}

fn scantag_run(p: &Path, frames: u32) -> Child {
    Command::new(env!("CARGO_BIN_EXE_scantag"))
        .arg("run")
        .arg(p)
        .args(["--frames", &frames.to_string()])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// The viewer: connects (retrying while the pipeline starts), subscribes
/// to every channel, checks what it decodes; its summary.
fn viewer(port: u16, frames: u32, recordings: &[(&str, &str)], extra: &[&str]) -> Child {
    let mut cmd = Command::new("python3");
    cmd.arg(Path::new(ROOT).join("tests/foxglove/live_client.py"))
        .args(["--url", &format!("ws://127.0.0.1:{port}")])
        .args(["--frames", &frames.to_string(), "--timeout", "120"]);
    for (id, r) in recordings {
        cmd.arg("--recording")
            .arg(format!("{id}={ROOT}/recordings/{r}"));
    }
    cmd.args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3 with websockets, protobuf, mcap, jsonschema (.ci/run installs them)")
}

fn viewer_summary(child: Child) -> Value {
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "viewer failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn jsonl(dir: &Path) -> Vec<Value> {
    std::fs::read_to_string(dir.join("tags.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn a_viewer_decodes_one_sensors_images_clouds_transforms_and_tags() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let rec = "front-3people.mcap";
    let p = pipeline(
        tmp.path(),
        &[rec],
        port,
        "wait_for_viewer_ms = 60000\nlinger_ms = 1000",
    );
    let run = scantag_run(&p, 12);
    let v = viewer_summary(viewer(port, 12, &[("front", rec)], &[]));
    let (_, summary) = common::run_summary(run);
    assert_eq!(summary["tags"], 12);
    // Everything, in order: the viewer subscribed before the first frame.
    let seqs: Vec<u64> = jsonl(tmp.path())
        .iter()
        .map(|t| t["seq"].as_u64().unwrap())
        .collect();
    assert_eq!(v["seqs"], serde_json::json!(seqs));
    for topic in [
        "/tags",
        "/world/points",
        "/front/depth",
        "/front/calibration",
        "/tf",
    ] {
        assert_eq!(v["counts"][topic], 12, "{topic}: {v}");
    }
    assert_eq!(v["clouds_matched"], 12);
    assert_eq!(v["depth_checked"], 12);
    assert_eq!(v["transforms"], serde_json::json!(["front"]));
}

#[test]
fn a_viewer_sees_every_booth_sensor_in_one_world_frame() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let recs = [
        ("front", "ten-query-front.mcap"),
        ("back-left", "ten-query-back-left.mcap"),
        ("back-right", "ten-query-back-right.mcap"),
    ];
    let files: Vec<&str> = recs.iter().map(|r| r.1).collect();
    let p = pipeline(
        tmp.path(),
        &files,
        port,
        "wait_for_viewer_ms = 60000\nlinger_ms = 1000",
    );
    let run = scantag_run(&p, 6);
    let v = viewer_summary(viewer(port, 6, &recs, &[]));
    let (_, summary) = common::run_summary(run);
    assert_eq!(summary["tags"], 6);
    assert_eq!(v["counts"]["/tags"], 6);
    assert_eq!(v["counts"]["/world/points"], 6);
    assert_eq!(v["counts"]["/tf"], 18, "{v}");
    for (id, _) in recs {
        assert_eq!(v["counts"][format!("/{id}/depth")], 6, "{id}: {v}");
    }
    assert_eq!(v["depth_checked"], 18);
    assert_eq!(v["clouds_matched"], 6);
    assert_eq!(
        v["transforms"],
        serde_json::json!(["back-left", "back-right", "front"])
    );
}

#[test]
fn a_viewer_that_stops_reading_does_not_slow_the_pipeline() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let rec = "front-3people.mcap";
    // A queue of 8 messages per viewer; 60 frames send 300.
    let p = pipeline(
        tmp.path(),
        &[rec],
        port,
        "wait_for_viewer_ms = 60000\nlinger_ms = 0\nbacklog = 8",
    );
    let run = scantag_run(&p, 60);
    let stalled = viewer(port, 60, &[], &["--stall", "30"]);
    let (_, summary) = common::run_summary(run);
    // Every frame tagged and written by the other sink, no failures, while
    // the viewer still sleeps (it reads nothing for 30 s).
    assert_eq!(summary["tags"], 60);
    assert_eq!(jsonl(tmp.path()).len(), 60);
    assert_eq!(summary["failed"]["sink"], 0);
    let mut stalled = stalled;
    assert!(
        stalled.try_wait().unwrap().is_none(),
        "the viewer was still asleep"
    );
    let _ = stalled.kill();
    let _ = stalled.wait();
}

#[test]
fn without_a_viewer_the_pipeline_goes_on_and_a_taken_port_is_named() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    // No viewer, no waiting: the run is as it would be without the sink.
    let p = pipeline(tmp.path(), &["front-3people.mcap"], free_port(), "");
    let (_, summary) = common::run_summary(scantag_run(&p, 20));
    assert_eq!(summary["tags"], 20);
    assert_eq!(jsonl(tmp.path()).len(), 20);

    let taken = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let p = pipeline(tmp.path(), &["front-3people.mcap"], port, "");
    let out = scantag_run(&p, 5).wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains(&format!("cannot serve on 127.0.0.1:{port}")) && err.contains("in use"),
        "{err}"
    );
}

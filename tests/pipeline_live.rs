//! The pipeline live (issue #7): firmware-sim on a real pty → `scantag run`
//! (the shipped binary) → tags. At the simulator's 30 fps: ≥ 300 frames,
//! one tag each, none dropped, for one sensor and for a 3-sensor booth; with
//! the encoder slowed on purpose every frame is a tag, a drop or a failure;
//! disconnects, corrupted bytes and a blocking sink during a run are
//! survived and counted; resident memory stays flat over a long run.
//!
//! The tests share the two cores of a CI machine, so they run one at a time.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

mod common;

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use common::start_sim;
use serde_json::Value;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// World ← sensor of firmware-sim's default pose (--eye 0,-2.6,0.1 looking at the origin).
fn front_extrinsic() -> Option<String> {
    let m = scantag::sensor::extrinsic::world_from_camera_look_at([0.0, -2.6, 0.1], [0.0; 3]);
    Some(format!("{:?}", m.to_vec()))
}

/// A live pipeline file for `sources` (url, optional extrinsic) writing JSON lines to `out`.
fn pipeline_file(
    dir: &Path,
    sources: &[(String, Option<String>)],
    out: &Path,
    extra: &str,
) -> PathBuf {
    // A gallery of this model's own codes (the shipped one is refused: its
    // z_E is small-bodies'). One encoder a frame, as these tests' budgets
    // (RSS growth, drops) were set with; the enrolment is the shipped
    // recording's 45 frames by the model's own input steps.
    let gallery = dir.join("enrolled.gallery");
    let o = Command::new(env!("CARGO_BIN_EXE_scantag"))
        .args(["gallery", "build", "--model"])
        .arg(Path::new(ROOT).join("models/small-views-sw30"))
        .arg("--from")
        .arg(Path::new(ROOT).join("recordings/enrol-3people.mcap"))
        .arg("--out")
        .arg(&gallery)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // A 6-frame jitter buffer (200 ms at 30 fps): a stage that stalls on
    // the shared cores catches up instead of dropping.
    let mut t = format!("[pipeline]\nmode = \"live\"\nqueue = 6\n{extra}\n");
    for (url, ex) in sources {
        t.push_str(&format!("[[source]]\nurl = \"{url}\"\n"));
        if let Some(e) = ex {
            t.push_str(&format!("extrinsic = {e}\n"));
        }
    }
    if sources.len() > 1 {
        t.push_str("[fusion]\ntolerance_ms = 40\ntime_base = \"arrival\"\n");
    }
    // World frame (Z up) for one sensor as for a booth: the model's frame.
    let crop = "{ min = [-1.0, -1.0, -1.2], max = [1.0, 1.0, 1.2] }";
    t.push_str(&format!(
        "[preprocess]\ncrop = {crop}\nvoxel = 0.01\noutliers = {{ neighbors = 20, std_ratio = 2.0 }}\n\
         [model]\npath = \"{ROOT}/models/small-views-sw30\"\n\
         [gallery]\npath = \"{}\"\nspaces = [\"shape\", \"pose\"]\nk = 3\n\
         [[sink]]\nkind = \"jsonl\"\npath = \"{}\"\n",
        gallery.display(),
        out.display()
    ));
    let p = dir.join("live.toml");
    std::fs::write(&p, t).unwrap();
    p
}

/// Inserts `delay_ms` under `[model]`.
fn with_encoder_delay(p: &Path, ms: u64) {
    let t = std::fs::read_to_string(p).unwrap();
    std::fs::write(
        p,
        t.replace("[model]\n", &format!("[model]\ndelay_ms = {ms}\n")),
    )
    .unwrap();
}

struct Finished {
    summary: Value,
    stderr: String,
    rss_kib: Vec<u64>,
}

/// Runs `scantag run FILE --frames N`, sampling its resident memory; panics past `timeout`.
fn scantag_run(file: &Path, frames: u64, timeout: Duration) -> Finished {
    let mut child = Command::new(env!("CARGO_BIN_EXE_scantag"))
        .args([
            "run",
            &file.to_string_lossy(),
            "--frames",
            &frames.to_string(),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut err = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        err.read_to_string(&mut s).unwrap();
        s
    });
    let status_path = format!("/proc/{}/status", child.id());
    let t0 = Instant::now();
    let mut rss = Vec::new();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > timeout {
            let _ = child.kill();
            panic!("scantag run did not finish in {timeout:?}");
        }
        if let Ok(s) = std::fs::read_to_string(&status_path) {
            if let Some(kb) = s
                .lines()
                .find_map(|l| l.strip_prefix("VmRSS:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
            {
                rss.push(kb);
            }
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    let stderr = reader.join().unwrap();
    assert!(status.success(), "scantag run failed: {stderr}");
    let line = stderr
        .lines()
        .find_map(|l| l.strip_prefix("summary: "))
        .unwrap_or_else(|| panic!("no summary line: {stderr}"));
    Finished {
        summary: serde_json::from_str(line).unwrap(),
        stderr,
        rss_kib: rss,
    }
}

fn total(v: &Value) -> u64 {
    v.as_object()
        .unwrap()
        .values()
        .map(|x| x.as_u64().unwrap())
        .sum()
}

/// Every frame read is a tag, a drop or a failure.
fn assert_accounted(r: &Finished, frames: u64) {
    let s = &r.summary;
    let (tags, dropped, failed) = (
        s["tags"].as_u64().unwrap(),
        total(&s["dropped"]),
        total(&s["failed"]),
    );
    assert_eq!(s["frames_in"].as_u64().unwrap(), frames, "{}", r.stderr);
    assert_eq!(
        tags + dropped + failed,
        frames,
        "tags + drops + failures = frames in: {}",
        r.stderr
    );
}

fn tags_of(path: &Path) -> Vec<Value> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// Median spacing of consecutive capture stamps, ms.
fn median_period_ms(tags: &[Value]) -> f64 {
    let mut d: Vec<f64> = tags
        .windows(2)
        .map(|w| {
            (w[1]["stamp_ns"].as_u64().unwrap() as f64 - w[0]["stamp_ns"].as_u64().unwrap() as f64)
                / 1e6
        })
        .collect();
    d.sort_by(f64::total_cmp);
    d[d.len() / 2]
}

#[test]
fn one_sensor_at_30_fps_gives_a_tag_for_every_frame() {
    let _g = one_at_a_time();
    // 160×120 like the booth: on a 2-core CI machine the simulator's ray
    // casting (test profile) shares the cores with the pipeline under test.
    let sim = start_sim(&[
        "--seed", "7", "--people", "3", "--hold", "20", "--fps", "30", "--width", "160",
        "--height", "120",
    ]);
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("tags.jsonl");
    let url = format!("serial://{}?id=front", sim.port);
    let file = pipeline_file(d.path(), &[(url, front_extrinsic())], &out, "");
    let r = scantag_run(&file, 300, Duration::from_secs(90));
    let s = &r.summary;
    assert_eq!(s["frames_in"], 300, "{}", r.stderr);
    assert_eq!(s["tags"], 300, "{}", r.stderr);
    assert_eq!(total(&s["dropped"]), 0, "no drops at 30 fps: {}", r.stderr);
    assert_eq!(total(&s["failed"]), 0, "{}", r.stderr);
    assert_eq!(s["source"]["missing_frames"], 0, "{}", r.stderr);
    let tags = tags_of(&out);
    assert_eq!(tags.len(), 300);
    for w in tags.windows(2) {
        assert_eq!(
            w[1]["seq"].as_u64().unwrap(),
            w[0]["seq"].as_u64().unwrap() + 1,
            "consecutive device frames"
        );
    }
    let period = median_period_ms(&tags);
    assert!(
        (period - 33.3).abs() < 2.0,
        "tagged at the sensor's 30 fps: {period:.2} ms apart"
    );
    for t in &tags {
        assert!(t["truth_label"].as_str().unwrap().starts_with("person-"));
        assert_eq!(t["matches"]["shape"].as_array().unwrap().len(), 3);
        assert!(t["timing"]["total_ms"].as_f64().unwrap() > 0.0);
    }
}

#[test]
fn a_three_sensor_booth_at_30_fps_gives_a_tag_for_every_fused_frame() {
    use scantag::sensor::extrinsic::world_from_camera_look_at;
    let _g = one_at_a_time();
    let eyes = [[0.0, -2.6, 0.1], [2.2, 1.4, 0.3], [-2.2, 1.4, -0.2]];
    let sims: Vec<_> = eyes
        .iter()
        .map(|e| {
            let eye = format!("{},{},{}", e[0], e[1], e[2]);
            start_sim(&[
                "--seed", "7", "--fps", "30", "--width", "160", "--height", "120", "--hold", "20",
                "--eye", &eye,
            ])
        })
        .collect();
    let sources: Vec<(String, Option<String>)> = sims
        .iter()
        .zip(&eyes)
        .enumerate()
        .map(|(i, (s, e))| {
            let m = world_from_camera_look_at(*e, [0.0, 0.0, 0.0]);
            (
                format!("serial://{}?id=s{i}", s.port),
                Some(format!("{:?}", m.to_vec())),
            )
        })
        .collect();
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("tags.jsonl");
    let file = pipeline_file(d.path(), &sources, &out, "");
    let r = scantag_run(&file, 300, Duration::from_secs(120));
    let s = &r.summary;
    assert_eq!(s["tags"], 300, "{}", r.stderr);
    assert_eq!(total(&s["dropped"]), 0, "no drops at 30 fps: {}", r.stderr);
    assert_eq!(total(&s["failed"]), 0, "{}", r.stderr);
    let tags = tags_of(&out);
    assert!(tags.iter().all(|t| t["sensor"] == "booth"));
    let period = median_period_ms(&tags);
    assert!(
        (period - 33.3).abs() < 3.0,
        "fused at 30 fps: {period:.2} ms apart"
    );
}

#[test]
fn a_slowed_encoder_drops_frames_and_every_frame_is_accounted_for() {
    let _g = one_at_a_time();
    let sim = start_sim(&[
        "--seed", "7", "--fps", "30", "--width", "160", "--height", "120",
    ]);
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("tags.jsonl");
    let file = pipeline_file(
        d.path(),
        &[(format!("serial://{}", sim.port), front_extrinsic())],
        &out,
        "",
    );
    with_encoder_delay(&file, 80);
    let r = scantag_run(&file, 150, Duration::from_secs(60));
    assert_accounted(&r, 150);
    let s = &r.summary;
    let (n, tags) = (150, s["tags"].as_u64().unwrap());
    assert!(
        s["dropped"]["encode"].as_u64().unwrap() > 0,
        "drops are counted where they happen: {}",
        r.stderr
    );
    // An 80 ms encoder keeps up with at most 12.5 of 30 frames a second.
    assert!(
        tags * 2 < n && tags * 5 > n,
        "{tags} of {n} tagged: {}",
        r.stderr
    );
    assert_eq!(tags_of(&out).len() as u64, tags);
}

#[test]
fn disconnects_corrupted_bytes_and_a_blocking_sink_are_survived_and_counted() {
    let _g = one_at_a_time();
    let d = tempfile::tempdir().unwrap();
    let link = d.path().join("sensor");
    let _sim = start_sim(&[
        "--seed",
        "7",
        "--fps",
        "30",
        "--link",
        &link.to_string_lossy(),
        "--disconnect-every",
        "120",
        "--down-ms",
        "400",
        "--flip-rate",
        "0.000001",
    ]);
    // The sink writes into a FIFO whose reader stops reading for 6 s mid-run.
    let fifo = d.path().join("tags.fifo");
    assert!(Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    let reader = {
        let fifo = fifo.clone();
        std::thread::spawn(move || {
            let mut lines = BufReader::new(std::fs::File::open(&fifo).unwrap()).lines();
            let mut n = 0u64;
            for l in lines.by_ref() {
                l.unwrap();
                n += 1;
                if n == 30 {
                    std::thread::sleep(Duration::from_secs(6));
                }
            }
            n
        })
    };
    let url = format!("serial://{}?reconnect_s=10", link.display());
    let file = pipeline_file(
        d.path(),
        &[(url, front_extrinsic())],
        &fifo,
        "on_failure = \"restart\"\n",
    );
    let r = scantag_run(&file, 400, Duration::from_secs(120));
    let read = reader.join().unwrap();
    assert_accounted(&r, 400);
    let s = &r.summary;
    let tags = s["tags"].as_u64().unwrap();
    assert!(
        s["source"]["reconnects"].as_u64().unwrap() >= 2,
        "{}",
        r.stderr
    );
    assert!(
        s["source"]["bad_frames"].as_u64().unwrap() >= 1,
        "{}",
        r.stderr
    );
    assert!(
        s["dropped"]["sink"].as_u64().unwrap() > 0,
        "the blocked sink's input drops: {}",
        r.stderr
    );
    assert_eq!(
        read, tags,
        "every tag reached the reader once it read again"
    );
}

#[test]
fn resident_memory_stays_flat_over_a_long_run() {
    let _g = one_at_a_time();
    let sim = start_sim(&[
        "--seed",
        "7",
        "--fps",
        "60",
        "--max-fps",
        "60",
        "--width",
        "160",
        "--height",
        "120",
    ]);
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("tags.jsonl");
    let file = pipeline_file(
        d.path(),
        &[(format!("serial://{}", sim.port), front_extrinsic())],
        &out,
        "",
    );
    let r = scantag_run(&file, 1200, Duration::from_secs(120));
    assert_accounted(&r, 1200);
    let rss = &r.rss_kib;
    assert!(rss.len() > 40, "sampled {} times", rss.len());
    // After warm-up (the first quarter), memory must not grow with frames.
    let q = rss.len() / 4;
    let settled = rss[q..2 * q].iter().copied().max().unwrap();
    let end = rss[3 * q..].iter().copied().max().unwrap();
    assert!(
        end <= settled + 8 * 1024,
        "RSS grew from {settled} KiB to {end} KiB over the run"
    );
    let peak = r.summary["peak_rss_kib"].as_u64().unwrap();
    eprintln!("peak RSS {peak} KiB over 1200 frames; samples {settled}→{end} KiB");
    assert!(peak < 512 * 1024, "peak RSS {peak} KiB");
}

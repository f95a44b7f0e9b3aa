//! The retrieval daemon over real HTTP on loopback (a `scantag serve`
//! process, the ureq client): every endpoint, 4xx with a message for bad
//! input, concurrent writers and readers, and durability across `kill -9`.
#![cfg(feature = "daemon")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::{json, Value};

mod common;
use common::daemon::*;

#[test]
fn every_endpoint_over_http() {
    let d = tempfile::tempdir().unwrap();
    let srv = spawn(&d.path().join("g.gallery"), &["--token", "s3cret"]);
    let a = agent();
    let (s, h) = get(&a, &format!("{}/v1/health", srv.url));
    assert_eq!(s, 200);
    let h: Value = serde_json::from_str(&h).unwrap();
    assert_eq!(h["entries"], 0);
    // Add by points and by codes.
    let (s, v) = post(
        &a,
        &format!("{}/v1/entries", srv.url),
        &json!({"id": "alice", "label": "alice", "points": cloud(1, 300), "metadata": {"height": 1.7}}),
        Some("s3cret"),
    );
    assert_eq!(s, 201, "{v}");
    assert_eq!(v["id"], "alice");
    let (s, q) = post(
        &a,
        &format!("{}/v1/query", srv.url),
        &json!({"points": cloud(2, 300), "space": "shape", "k": 1}),
        None,
    );
    assert_eq!(s, 200, "{q}");
    let codes = q["codes"].clone();
    let (s, v) = post(
        &a,
        &format!("{}/v1/entries", srv.url),
        &json!({"label": "bob", "codes": codes}),
        Some("s3cret"),
    );
    assert_eq!(s, 201, "{v}");
    let bob = v["id"].as_str().unwrap().to_string();
    // Querying with bob's own codes finds bob at distance 0 in every space.
    for space in ["pose", "shape", "full", "ae"] {
        let (s, r) = post(
            &a,
            &format!("{}/v1/query", srv.url),
            &json!({"codes": codes, "space": space, "k": 2}),
            None,
        );
        assert_eq!(s, 200, "{r}");
        assert_eq!(r["matches"][0]["id"], bob.as_str(), "{space}: {r}");
        assert!(r["matches"][0]["distance"].as_f64().unwrap() < 1e-6);
        assert_eq!(r["matches"].as_array().unwrap().len(), 2);
    }
    // People: a second entry of bob's, then the `person` space at the
    // mean of bob's two z_I finds bob at distance 0, two entries averaged,
    // and alice after him.
    let (s, q3) = post(
        &a,
        &format!("{}/v1/query", srv.url),
        &json!({"points": cloud(3, 300), "space": "shape", "k": 1}),
        None,
    );
    assert_eq!(s, 200, "{q3}");
    let (s, v) = post(
        &a,
        &format!("{}/v1/entries", srv.url),
        &json!({"label": "bob", "codes": q3["codes"]}),
        Some("s3cret"),
    );
    assert_eq!(s, 201, "{v}");
    let mean: Vec<f64> = codes["z_i"]
        .as_array()
        .unwrap()
        .iter()
        .zip(q3["codes"]["z_i"].as_array().unwrap())
        .map(|(a, b)| (a.as_f64().unwrap() + b.as_f64().unwrap()) / 2.0)
        .collect();
    let (s, r) = post(
        &a,
        &format!("{}/v1/query", srv.url),
        &json!({"vector": mean, "space": "person", "k": 5}),
        None,
    );
    assert_eq!(s, 200, "{r}");
    let people = r["matches"].as_array().unwrap();
    assert_eq!(people.len(), 2, "{r}");
    assert_eq!(
        (people[0]["id"].as_str(), people[0]["label"].as_str()),
        (Some("bob"), Some("bob"))
    );
    assert!(people[0]["distance"].as_f64().unwrap() < 1e-5, "{r}");
    assert_eq!(people[0]["metadata"]["entries"], 2);
    assert_eq!(people[1]["label"], "alice");
    // A PLY body, parameters in the query string; metadata comes back.
    let (s, r) = post_raw(
        &a,
        &format!("{}/v1/query?space=full&k=1", srv.url),
        "application/x-ply",
        &ply(&cloud(1, 300)),
    );
    assert_eq!(s, 200, "{r}");
    let r: Value = serde_json::from_str(&r).unwrap();
    assert_eq!(r["matches"][0]["id"], "alice", "{r}");
    assert_eq!(r["matches"][0]["metadata"]["height"], 1.7);
    // A vector in the space.
    let z_e = codes["z_e"].clone();
    let (s, r) = post(
        &a,
        &format!("{}/v1/query", srv.url),
        &json!({"vector": z_e, "space": "pose", "k": 1}),
        None,
    );
    assert_eq!(
        (s, r["matches"][0]["id"].as_str()),
        (200, Some(bob.as_str()))
    );
    // Get, delete, delete again.
    assert_eq!(get(&a, &format!("{}/v1/entries/alice", srv.url)).0, 200);
    let mut resp = a
        .delete(&format!("{}/v1/entries/alice", srv.url))
        .header("Authorization", "Bearer s3cret")
        .call()
        .unwrap();
    assert_eq!(
        resp.status().as_u16(),
        200,
        "{}",
        resp.body_mut().read_to_string().unwrap()
    );
    let resp = a
        .delete(&format!("{}/v1/entries/alice", srv.url))
        .header("Authorization", "Bearer s3cret")
        .call()
        .unwrap();
    assert_eq!(resp.status().as_u16(), 404);
    assert_eq!(get(&a, &format!("{}/v1/entries/alice", srv.url)).0, 404);
    let (s, m) = get(&a, &format!("{}/metrics", srv.url));
    assert_eq!(s, 200);
    assert!(m.contains("scantag_gallery_entries 2"), "{m}");
    assert!(
        m.contains("scantag_requests_total{route=\"/v1/query\",status=\"200\"}"),
        "{m}"
    );
    assert!(m.contains("scantag_query_seconds_count"), "{m}");
}

#[test]
fn bad_requests_get_4xx_with_a_message() {
    let d = tempfile::tempdir().unwrap();
    let srv = spawn(
        &d.path().join("g.gallery"),
        &["--token", "t0k", "--max-body", "20000"],
    );
    let a = agent();
    let q = format!("{}/v1/query", srv.url);
    let e = format!("{}/v1/entries", srv.url);
    let cases: Vec<(u16, (u16, String))> = vec![
        (
            400,
            post_raw(&a, &q, "application/json", b"{\"points\": [[1,2,3],"),
        ),
        (
            400,
            post_raw(
                &a,
                &q,
                "application/json",
                b"{\"points\": [[1,2,3]], \"bogus\": 1}",
            ),
        ),
        (
            400,
            post_raw(&a, &q, "application/json", b"{\"points\": [[1e999,0,0]]}"),
        ),
        (
            422,
            post_raw(
                &a,
                &q,
                "application/json",
                b"{\"vector\": [1,2], \"space\": \"pose\"}",
            ),
        ),
        (
            422,
            post_raw(
                &a,
                &q,
                "application/json",
                b"{\"points\": [[1,2,3]], \"k\": 0}",
            ),
        ),
        (
            422,
            post_raw(
                &a,
                &q,
                "application/json",
                b"{\"points\": [[1,2,3]], \"space\": \"colour\"}",
            ),
        ),
        (
            422,
            post_raw(&a, &q, "application/json", b"{\"points\": []}"),
        ),
        (422, post_raw(&a, &q, "application/json", b"{}")),
        (
            422,
            post_raw(
                &a,
                &q,
                "application/x-ply",
                &ply(&[[0.0, f32::NAN, 0.0], [1.0, 1.0, 1.0]]),
            ),
        ),
        (
            400,
            post_raw(
                &a,
                &q,
                "application/x-ply",
                b"ply\nformat binary_little_endian 1.0\nelement vertex 9\n",
            ),
        ),
        (
            413,
            post_raw(&a, &q, "application/json", &vec![b' '; 30000]),
        ),
        (
            401,
            post_raw(
                &a,
                &e,
                "application/json",
                b"{\"label\": \"x\", \"points\": [[1,2,3]]}",
            ),
        ),
    ];
    for (want, (got, body)) in cases {
        assert_eq!(got, want, "body: {body}");
        assert!(!body.trim().is_empty(), "a {got} must say why");
    }
    let (s, v) = post(
        &a,
        &e,
        &json!({"label": "x", "points": [[1, 2, 3]]}),
        Some("wrong"),
    );
    assert_eq!(s, 401);
    assert!(v["error"].as_str().unwrap().contains("token"));
    let (s, v) = post(
        &a,
        &e,
        &json!({"id": "dup", "label": "x", "points": [[1, 2, 3], [0, 1, 0]]}),
        Some("t0k"),
    );
    assert_eq!(s, 201, "{v}");
    let (s, v) = post(
        &a,
        &e,
        &json!({"id": "dup", "label": "x", "points": [[1, 2, 3], [0, 1, 0]]}),
        Some("t0k"),
    );
    assert_eq!(s, 409, "{v}");
    // The daemon is still healthy after all that.
    assert_eq!(get(&a, &format!("{}/v1/health", srv.url)).0, 200);
}

#[test]
fn concurrent_writers_and_readers_lose_nothing() {
    let d = tempfile::tempdir().unwrap();
    let g = d.path().join("g.gallery");
    let srv = spawn(&g, &[]);
    let url = srv.url.clone();
    let mut handles = Vec::new();
    for w in 0..4u64 {
        let url = url.clone();
        handles.push(std::thread::spawn(move || {
            let a = agent();
            for i in 0..20u64 {
                let (s, v) = post(&a, &format!("{url}/v1/entries"), &json!({"id": format!("w{w}-{i}"), "label": format!("w{w}"), "points": cloud(w * 100 + i, 64)}), None);
                assert_eq!(s, 201, "{v}");
            }
        }));
    }
    for r in 0..2u64 {
        let url = url.clone();
        handles.push(std::thread::spawn(move || {
            let a = agent();
            for i in 0..30u64 {
                let (s, v) = post(
                    &a,
                    &format!("{url}/v1/query"),
                    &json!({"points": cloud(r * 7 + i, 64), "k": 3}),
                    None,
                );
                assert_eq!(s, 200, "{v}");
            }
        }));
    }
    for h in handles {
        h.join().unwrap();
    }
    let a = agent();
    let (_, h) = get(&a, &format!("{url}/v1/health"));
    let h: Value = serde_json::from_str(&h).unwrap();
    assert_eq!(h["entries"], 80);
    for w in 0..4 {
        for i in 0..20 {
            assert_eq!(get(&a, &format!("{url}/v1/entries/w{w}-{i}")).0, 200);
        }
    }
    // SIGTERM: drains, saves, exits 0; a restart serves all 80.
    let mut srv = srv;
    let pid = srv.child.id().to_string();
    assert!(Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .unwrap()
        .success());
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = srv.child.try_wait().unwrap() {
            break s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "no exit after SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(status.success());
    assert_eq!(
        std::fs::metadata(scantag::daemon::state::wal_path(&g))
            .unwrap()
            .len(),
        0,
        "the log is folded into the gallery"
    );
    let srv2 = spawn(&g, &[]);
    let (_, h) = get(&a, &format!("{}/v1/health", srv2.url));
    assert_eq!(serde_json::from_str::<Value>(&h).unwrap()["entries"], 80);
}

#[test]
fn kill_9_keeps_every_acknowledged_write() {
    let d = tempfile::tempdir().unwrap();
    let g = d.path().join("g.gallery");
    let mut srv = spawn(&g, &[]);
    let acked = Arc::new(Mutex::new(Vec::<String>::new()));
    let mut handles = Vec::new();
    for w in 0..3u64 {
        let (url, acked) = (srv.url.clone(), acked.clone());
        handles.push(std::thread::spawn(move || {
            let a = agent();
            for i in 0..10_000u64 {
                let id = format!("k{w}-{i}");
                let r = a
                    .post(&format!("{url}/v1/entries"))
                    .send_json(json!({"id": id, "label": "k", "points": cloud(i, 32)}));
                match r {
                    Ok(resp) if resp.status().as_u16() == 201 => acked.lock().unwrap().push(id),
                    _ => return,
                }
            }
        }));
    }
    std::thread::sleep(Duration::from_millis(1500));
    let pid = srv.child.id().to_string();
    assert!(Command::new("kill")
        .args(["-KILL", &pid])
        .status()
        .unwrap()
        .success());
    let _ = srv.child.wait();
    for h in handles {
        h.join().unwrap();
    }
    let acked = acked.lock().unwrap().clone();
    assert!(
        acked.len() >= 10,
        "only {} writes acknowledged before the kill",
        acked.len()
    );
    let srv2 = spawn(&g, &[]);
    let a = agent();
    for id in &acked {
        assert_eq!(
            get(&a, &format!("{}/v1/entries/{id}", srv2.url)).0,
            200,
            "acknowledged {id} lost"
        );
    }
    let (_, h) = get(&a, &format!("{}/v1/health", srv2.url));
    let n = serde_json::from_str::<Value>(&h).unwrap()["entries"]
        .as_u64()
        .unwrap() as usize;
    // At most one write per writer was in flight (logged but not acknowledged).
    assert!(
        n >= acked.len() && n <= acked.len() + 3,
        "{n} entries after restart, {} acknowledged",
        acked.len()
    );
}

/// `scantag run` with a daemon sink and with daemon-backed retrieval
/// (pipelines/gallery-daemon.toml's two halves), against a real daemon.
#[test]
fn a_pipeline_pushes_its_tags_into_the_daemon_and_queries_it() {
    let d = tempfile::tempdir().unwrap();
    let srv = spawn(&d.path().join("g.gallery"), &["--token", "p1pe"]);
    let root = env!("CARGO_MANIFEST_DIR");
    let common = format!(
        "[pipeline]\nmode = \"replay\"\nmax_frames = 24\n\
         [[source]]\nurl = \"{root}/recordings/front-3people.mcap\"\n\
         [preprocess]\ncrop = {{ min = [-1.0, -1.0, -1.2], max = [1.0, 1.0, 1.2] }}\nvoxel = 0.01\n\
         [model]\npath = \"{}\"\n",
        model().display()
    );
    let push = d.path().join("push.toml");
    std::fs::write(
        &push,
        format!(
            "{common}[[sink]]\nkind = \"daemon\"\nurl = \"{}\"\ntoken_env = \"PIPE_TOKEN\"\n",
            srv.url
        ),
    )
    .unwrap();
    let run_expecting = |file: &Path, token: Option<&str>, ok: bool| -> Value {
        let mut c = Command::new(BIN);
        c.args(["run", &file.to_string_lossy()])
            .env_remove("PIPE_TOKEN");
        if let Some(t) = token {
            c.env("PIPE_TOKEN", t);
        }
        let out = c.output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        assert_eq!(out.status.success(), ok, "{err}");
        let line = err
            .lines()
            .find_map(|l| l.strip_prefix("summary: "))
            .unwrap();
        serde_json::from_str(line).unwrap()
    };
    let run = |file: &Path, token: Option<&str>| -> Value { run_expecting(file, token, true) };
    let a = agent();
    let s = run(&push, Some("p1pe"));
    assert_eq!(s["tags"], 24, "{s}");
    let (_, h) = get(&a, &format!("{}/v1/health", srv.url));
    assert!(h.contains("\"entries\":24"), "{h}");
    // A second push of the same replay is idempotent: duplicates, no new entries.
    let s = run(&push, Some("p1pe"));
    assert_eq!(s["sink_duplicates"], 24, "{s}");
    let (_, h) = get(&a, &format!("{}/v1/health", srv.url));
    assert!(h.contains("\"entries\":24"), "{h}");
    let (_, e) = get(&a, &format!("{}/v1/entries/front-5", srv.url));
    assert!(
        e.contains("person-0"),
        "labelled with the ground truth: {e}"
    );
    // A wrong token: every push refused (401), counted, and the run stops
    // with the reason and a non-zero exit (#14).
    let s = run_expecting(&push, Some("wrong"), false);
    assert_eq!(s["tags"], 0, "{s}");
    assert!(s["sink_error"].as_str().unwrap().contains("401"), "{s}");
    // Retrieval through the daemon: each frame finds its own entry at distance 0.
    let query = d.path().join("query.toml");
    let tags = d.path().join("tags.jsonl");
    std::fs::write(
        &query,
        format!(
            "{common}[gallery]\nurl = \"{}\"\nspaces = [\"shape\", \"pose\"]\nk = 2\n\
             [[sink]]\nkind = \"jsonl\"\npath = \"{}\"\nno_timing = true\n",
            srv.url,
            tags.display()
        ),
    )
    .unwrap();
    let s = run(&query, None);
    assert_eq!(s["tags"], 24, "{s}");
    assert_eq!(s["lookup_failures"], 0, "{s}");
    for l in std::fs::read_to_string(&tags).unwrap().lines() {
        let t: Value = serde_json::from_str(l).unwrap();
        let m = &t["matches"]["pose"][0];
        assert_eq!(m["id"], format!("front-{}", t["seq"]), "{t}");
        assert!(m["distance"].as_f64().unwrap() < 1e-5, "{t}");
    }
    // The daemon gone: every frame is still tagged, each failed lookup
    // counted, and the run exits non-zero: no lookup succeeded (#14).
    drop(srv);
    let s = run_expecting(&query, None, false);
    assert_eq!(s["tags"], 24, "{s}");
    assert_eq!(s["lookup_failures"], 48, "two spaces × 24 frames: {s}");
}

/// `serve --pose-model` (#13): the codes the daemon makes of a posted cloud
/// take z_E from the pose model and z_R, z_I from the model — checked
/// against two daemons of one model each — and `/v1/health` names both.
#[test]
fn a_pose_model_gives_the_daemons_codes_their_z_e() {
    let d = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let (shape, pose) = (
        root.join("models/small-views-sw30"),
        root.join("models/small-bodies"),
    );
    let pose_arg = pose.to_str().unwrap();
    let both = spawn_with_model(
        &shape,
        &d.path().join("a.gallery"),
        &["--pose-model", pose_arg],
    );
    let alone = spawn_with_model(&shape, &d.path().join("b.gallery"), &[]);
    let posed = spawn_with_model(&pose, &d.path().join("c.gallery"), &[]);
    let a = agent();
    let codes = |srv: &Daemon| -> Value {
        let (s, q) = post(
            &a,
            &format!("{}/v1/query", srv.url),
            &json!({"points": cloud(5, 400), "space": "shape", "k": 1}),
            None,
        );
        assert_eq!(s, 200, "{q}");
        q["codes"].clone()
    };
    let (b, s, p) = (codes(&both), codes(&alone), codes(&posed));
    assert_eq!(b["z_e"], p["z_e"]);
    assert_eq!(b["z_i"], s["z_i"]);
    assert_eq!(b["z_r"], s["z_r"]);
    assert_ne!(s["z_e"], p["z_e"]);
    let (_, h) = get(&a, &format!("{}/v1/health", both.url));
    let h: Value = serde_json::from_str(&h).unwrap();
    assert_eq!(h["pose_model"], pose_arg);
    assert_eq!(h["trained"], true);
    let (_, h) = get(&a, &format!("{}/v1/health", alone.url));
    let h: Value = serde_json::from_str(&h).unwrap();
    assert!(h.get("pose_model").is_none(), "{h}");
}

/// A daemon's gallery records the encoder that made its codes: one started
/// on a new gallery by one model refuses, at its next start, another model
/// of the same code sizes (which would answer every query silently wrong),
/// and so does one given the shipped gallery without its pose model.
#[test]
fn serve_refuses_a_gallery_another_encoder_made() {
    let d = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let g = d.path().join("new.gallery");
    drop(spawn_with_model(
        &root.join("models/small-views-sw30"),
        &g,
        &[],
    ));
    let stats = Command::new(BIN)
        .args(["gallery", "stats"])
        .arg(&g)
        .output()
        .unwrap();
    let stats: Value = serde_json::from_slice(&stats.stdout).unwrap();
    assert_eq!(stats["model"], "small-views-sw30", "{stats}");
    assert_eq!(stats["pose_model"], Value::Null, "{stats}");
    let refused = |model: &str, gallery: &Path, needle: &str| {
        let mut child = Command::new(BIN)
            .args(["serve", "--model"])
            .arg(root.join("models").join(model))
            .arg("--gallery")
            .arg(gallery)
            .args(["--listen", "127.0.0.1:0"])
            .env_remove("SCANTAG_TOKEN")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        // Bounded: a daemon that starts instead is killed and fails the test.
        let t0 = Instant::now();
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break Some(s);
            }
            if t0.elapsed() > Duration::from_secs(60) {
                let _ = child.kill();
                break None;
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        let mut err = String::new();
        std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
        assert_eq!(status.and_then(|s| s.code()), Some(1), "{err}");
        assert!(err.contains(needle) && !err.contains("panicked"), "{err}");
    };
    refused(
        "small-views-booth",
        &g,
        "was built with model small-views-sw30; this run encodes with model small-views-booth",
    );
    let shipped = d.path().join("shipped.gallery");
    std::fs::copy(root.join("recordings/3people-enrolled.gallery"), &shipped).unwrap();
    refused(
        "small-views-sw30",
        &shipped,
        "was built with model small-views-sw30 with pose model small-bodies",
    );
}

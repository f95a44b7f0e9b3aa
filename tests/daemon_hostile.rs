//! The daemon against an attacker (#14): the requests that crashed, froze
//! or corrupted it, each answered by a JSON 4xx with the daemon still
//! healthy; slow clients cut off by the header and request deadlines; and
//! `kill -9` amid the entries that used to poison the log.
#![cfg(feature = "daemon")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{Read, Write};
use std::net::TcpStream;
use std::process::Command;
use std::time::{Duration, Instant};

use serde_json::{json, Value};

mod common;
use common::daemon::*;

fn healthy(a: &ureq::Agent, url: &str) {
    let t0 = Instant::now();
    let (s, _) = get(a, &format!("{url}/v1/health"));
    assert_eq!(s, 200);
    assert!(
        t0.elapsed() < Duration::from_secs(2),
        "health took {:?}",
        t0.elapsed()
    );
}

fn json_error(status: u16, body: &str, want: u16) -> String {
    assert_eq!(status, want, "{body}");
    let v: Value = serde_json::from_str(body).unwrap_or_else(|_| panic!("not JSON: {body:?}"));
    v["error"]
        .as_str()
        .unwrap_or_else(|| panic!("{v}"))
        .to_string()
}

#[test]
fn issue_14_1_and_4_crafted_ply_bodies_are_400_and_the_daemon_lives() {
    let d = tempfile::tempdir().unwrap();
    let srv = spawn(&d.path().join("g.gallery"), &["--token", "t"]);
    let a = agent();
    let q = format!("{}/v1/query", srv.url);
    // The 70-byte body that killed the daemon (no token needed for queries).
    let z = b"ply\nformat binary_little_endian 1.0\nelement vertex 2147483648\nend_header\n";
    let (s, b) = post_raw(&a, &q, "application/x-ply", z);
    assert!(json_error(s, &b, 400).contains("no properties"));
    healthy(&a, &srv.url);
    // Four empty elements of 2^31 rows, two requests at once: each used to
    // spin ~20 s on the request threads.
    let mut foo = String::from("ply\nformat binary_little_endian 1.0\n");
    for _ in 0..4 {
        foo.push_str("element foo 2147483648\n");
    }
    foo.push_str("end_header\n");
    let handles: Vec<_> = (0..2)
        .map(|_| {
            let (q, body) = (q.clone(), foo.clone().into_bytes());
            std::thread::spawn(move || post_raw(&agent(), &q, "application/x-ply", &body))
        })
        .collect();
    healthy(&a, &srv.url);
    for h in handles {
        let (s, b) = h.join().unwrap();
        json_error(s, &b, 400);
    }
    healthy(&a, &srv.url);
}

#[test]
fn issue_14_9_every_refusal_is_json() {
    let d = tempfile::tempdir().unwrap();
    let srv = spawn(&d.path().join("g.gallery"), &["--max-body", "4096"]);
    let a = agent();
    // A bad query string (axum's own rejection used to be plain text).
    let (s, b) = post_raw(
        &a,
        &format!("{}/v1/query?k=many", srv.url),
        "application/x-ply",
        &ply(&cloud(1, 8)),
    );
    assert!(json_error(s, &b, 400).contains("k"), "{b}");
    // An unknown route and a wrong method.
    let (s, b) = get(&a, &format!("{}/v2/nothing", srv.url));
    assert!(json_error(s, &b, 404).contains("/v2/nothing"));
    let mut r = a.delete(&format!("{}/v1/health", srv.url)).call().unwrap();
    let (s, b) = (r.status().as_u16(), r.body_mut().read_to_string().unwrap());
    json_error(s, &b, 405);
    // A body over --max-body.
    let (s, b) = post_raw(
        &a,
        &format!("{}/v1/query", srv.url),
        "application/json",
        &vec![b' '; 10_000],
    );
    json_error(s, &b, 413);
    healthy(&a, &srv.url);
}

#[test]
fn issue_14_4_slow_clients_are_cut_off() {
    let d = tempfile::tempdir().unwrap();
    let srv = spawn(
        &d.path().join("g.gallery"),
        &["--header-timeout-ms", "500", "--request-timeout-ms", "1500"],
    );
    let a = agent();
    let addr = srv.url.strip_prefix("http://").unwrap().to_string();
    // Slow headers: half a request line, then nothing.
    let mut slow_head = TcpStream::connect(&addr).unwrap();
    slow_head
        .write_all(b"POST /v1/query HTTP/1.1\r\nHost: x\r\n")
        .unwrap();
    // Slow body: a complete head promising 1000 bytes, 10 of them sent.
    let mut slow_body = TcpStream::connect(&addr).unwrap();
    slow_body
        .write_all(b"POST /v1/query HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 1000\r\n\r\n{\"codes\":")
        .unwrap();
    healthy(&a, &srv.url);
    let t0 = Instant::now();
    for s in [&mut slow_head, &mut slow_body] {
        s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    }
    // The head deadline closes the first connection without an answer.
    let mut buf = Vec::new();
    let _ = slow_head.read_to_end(&mut buf);
    assert!(t0.elapsed() < Duration::from_secs(5), "{:?}", t0.elapsed());
    // The request deadline answers the second with a JSON 408.
    let mut buf = [0u8; 4096];
    let n = slow_body.read(&mut buf).unwrap();
    let text = String::from_utf8_lossy(&buf[..n]);
    assert!(text.starts_with("HTTP/1.1 408"), "{text}");
    assert!(text.contains("\"error\""), "{text}");
    assert!(t0.elapsed() < Duration::from_secs(5), "{:?}", t0.elapsed());
    healthy(&a, &srv.url);
}

fn codes(seed: u64) -> Value {
    let v = |n: usize| -> Vec<f32> {
        (0..n)
            .map(|i| ((seed as usize * 7 + i) % 13) as f32 * 0.1)
            .collect()
    };
    // models/untrained-small: |X| 64, z_R 4, z_E 8, z_I 5 (model.json).
    json!({"r": [1.0, 0.0, 0.0, 0.0], "x": v(64), "z_r": v(4), "z_e": v(8), "z_i": v(5),
           "logvar_r": [], "logvar_e": [], "logvar_i": []})
}

fn nested(levels: usize) -> Value {
    serde_json::from_str(&("[".repeat(levels) + &"]".repeat(levels))).unwrap()
}

#[test]
fn issue_14_2_and_3_kill_9_amid_poisonous_entries_loses_no_acknowledged_write() {
    let d = tempfile::tempdir().unwrap();
    let g = d.path().join("g.gallery");
    let mut srv = spawn(&g, &[]);
    let a = agent();
    let url = format!("{}/v1/entries", srv.url);
    let mut acked = Vec::new();
    let mut wide = codes(0);
    wide["logvar_i"] = json!(vec![0.0; 5000]);
    // The issue's 5 MB body: a million `1e15`, written short (serde_json
    // would print each as 1000000000000000.0, the 19 MB it re-serialised to).
    let huge = format!(
        "{{\"label\": \"p\", \"codes\": {}, \"metadata\": [{}1e15]}}",
        codes(2),
        "1e15,".repeat(999_999)
    );
    assert!(huge.len() < 8 << 20, "under the default --max-body");
    let poison: [(&str, String); 3] = [
        (
            "deep",
            json!({"label": "p", "metadata": nested(126), "codes": codes(1)}).to_string(),
        ),
        ("huge", huge),
        ("wide", json!({"label": "p", "codes": wide}).to_string()),
    ];
    for i in 0..60u64 {
        let (s, v) = post(
            &a,
            &url,
            &json!({"id": format!("n{i}"), "label": "n", "metadata": nested(20), "codes": codes(i)}),
            None,
        );
        assert_eq!(s, 201, "{v}");
        acked.push(format!("n{i}"));
        if i % 20 == 5 {
            for (name, body) in &poison {
                let (s, v) = post_raw(&a, &url, "application/json", body.as_bytes());
                assert!(
                    json_error(s, &v, 422).contains(match *name {
                        "deep" => "nests",
                        "huge" => "bytes as stored",
                        _ => "logvar_i",
                    }),
                    "{name}: {v}"
                );
            }
        }
    }
    let pid = srv.child.id().to_string();
    assert!(Command::new("kill")
        .args(["-KILL", &pid])
        .status()
        .unwrap()
        .success());
    let _ = srv.child.wait();
    // The log replays whole; every acknowledged entry is back.
    let srv2 = spawn(&g, &[]);
    for id in &acked {
        assert_eq!(
            get(&a, &format!("{}/v1/entries/{id}", srv2.url)).0,
            200,
            "{id} lost"
        );
    }
    let (_, h) = get(&a, &format!("{}/v1/health", srv2.url));
    assert_eq!(
        serde_json::from_str::<Value>(&h).unwrap()["entries"],
        json!(acked.len())
    );
    drop(srv2);
    // And the gallery file opens with the CLI.
    let out = Command::new(BIN)
        .args(["gallery", "stats"])
        .arg(&g)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["entries"], json!(acked.len()));
}

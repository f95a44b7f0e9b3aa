//! Helpers for the tests that drive a `scantag serve` process over real
//! HTTP (the ureq client): spawn on a loopback port, requests, test clouds.

#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)] // shared test code: each binary uses a subset; a panic is the failure report

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use serde_json::Value;

pub const BIN: &str = env!("CARGO_BIN_EXE_scantag");

pub fn model() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models/untrained-small")
}

pub struct Daemon {
    pub child: Child,
    pub url: String,
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

pub fn spawn(gallery: &Path, extra: &[&str]) -> Daemon {
    spawn_with_model(&model(), gallery, extra)
}

/// [`spawn`] with another model folder.
pub fn spawn_with_model(model: &Path, gallery: &Path, extra: &[&str]) -> Daemon {
    let mut child = Command::new(BIN)
        .args(["serve", "--model"])
        .arg(model)
        .arg("--gallery")
        .arg(gallery)
        .args(["--listen", "127.0.0.1:0", "--threads", "2"])
        .args(extra)
        .env_remove("SCANTAG_TOKEN")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr = line
        .trim()
        .strip_prefix("LISTEN ")
        .unwrap_or_else(|| panic!("no LISTEN line: {line:?}"))
        .to_string();
    Daemon {
        child,
        url: format!("http://{addr}"),
    }
}

pub fn agent() -> ureq::Agent {
    ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(30)))
        .build()
        .into()
}

pub fn post(a: &ureq::Agent, url: &str, body: &Value, token: Option<&str>) -> (u16, Value) {
    let mut r = a.post(url);
    if let Some(t) = token {
        r = r.header("Authorization", &format!("Bearer {t}"));
    }
    let mut resp = r.send_json(body).unwrap();
    let s = resp.status().as_u16();
    let v = resp.body_mut().read_json::<Value>().unwrap_or(Value::Null);
    (s, v)
}

pub fn post_raw(a: &ureq::Agent, url: &str, ct: &str, body: &[u8]) -> (u16, String) {
    let mut resp = a.post(url).header("Content-Type", ct).send(body).unwrap();
    (
        resp.status().as_u16(),
        resp.body_mut().read_to_string().unwrap_or_default(),
    )
}

pub fn get(a: &ureq::Agent, url: &str) -> (u16, String) {
    let mut resp = a.get(url).call().unwrap();
    (
        resp.status().as_u16(),
        resp.body_mut().read_to_string().unwrap_or_default(),
    )
}

pub fn cloud(seed: u64, n: usize) -> Vec<[f32; 3]> {
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            let mut v = [0f32; 3];
            for x in v.iter_mut() {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1);
                *x = ((s >> 33) as f32 / (1u64 << 31) as f32 - 0.5) * (1.0 + (seed % 5) as f32);
            }
            v
        })
        .collect()
}

pub fn ply(points: &[[f32; 3]]) -> Vec<u8> {
    let mut b = format!(
        "ply\nformat binary_little_endian 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
        points.len()
    )
    .into_bytes();
    for p in points {
        for v in p {
            b.extend_from_slice(&v.to_le_bytes());
        }
    }
    b
}

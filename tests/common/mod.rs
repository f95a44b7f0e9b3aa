//! Helpers shared by the integration tests that drive firmware-sim (and,
//! in [`daemon`], a `scantag serve` process).

#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)] // shared test code: each binary uses a subset; a panic is the failure report

pub mod daemon;
pub mod nats;

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Output, Stdio};

/// The firmware-sim binary next to this test's target dir. `cargo test
/// --workspace` builds it; when it is missing (`cargo test -p scantag`), it
/// is built here with the workspace's feature set, so scantag is not rebuilt
/// with other features on the way.
pub fn sim_binary() -> PathBuf {
    // `cargo test --workspace` builds it for firmware-sim/tests/cli.rs.
    let exe = std::env::current_exe().unwrap();
    let dir = exe.parent().unwrap().parent().unwrap().to_path_buf();
    let bin = dir.join("firmware-sim");
    if bin.exists() {
        return bin;
    }
    let profile = dir.file_name().unwrap().to_string_lossy().to_string();
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.args(["build", "-q", "--workspace", "--bins"]);
    if profile == "release" {
        cmd.arg("--release");
    }
    assert!(cmd.status().unwrap().success(), "building firmware-sim");
    bin
}

pub struct Sim {
    pub child: Child,
    pub port: String,
}

impl Drop for Sim {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

pub fn start_sim(args: &[&str]) -> Sim {
    let mut child = Command::new(sim_binary())
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let port = line
        .trim()
        .strip_prefix("PORT ")
        .expect("PORT line")
        .to_string();
    Sim { child, port }
}

/// Waits for a `scantag run` child (stderr piped) and returns its output
/// and the run summary line it printed, parsed; panics with its stderr when
/// it failed or printed none.
pub fn run_summary(child: Child) -> (Output, serde_json::Value) {
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "scantag run failed:\n{err}");
    let line = err
        .lines()
        .find_map(|l| l.strip_prefix("summary: "))
        .unwrap_or_else(|| panic!("no summary line:\n{err}"));
    (out, serde_json::from_str(line).unwrap())
}

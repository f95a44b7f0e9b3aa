//! firmware-sim's command line, run as a process: bad arguments are refused
//! with a message and a failing exit status before any port is opened; a
//! good start prints the `PORT` line hosts wait for. (Building this test is
//! also what puts the simulator binary beside the scantag tests that drive it.)

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

const SIM: &str = env!("CARGO_BIN_EXE_firmware-sim");

#[test]
fn a_malformed_eye_is_refused_with_a_message() {
    let out = Command::new(SIM).args(["--eye", "1,2"]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--eye and --target take x,y,z"), "{err}");
}

#[test]
fn a_good_start_names_its_port() {
    let mut child = Command::new(SIM)
        .args(["--frames", "1", "--width", "32", "--height", "24"])
        // The default body model path is relative to the repository root.
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let _ = child.kill();
    let _ = child.wait();
    let port = line.trim().strip_prefix("PORT ").expect("a PORT line");
    assert!(port.starts_with("/dev/"), "{line}");
}

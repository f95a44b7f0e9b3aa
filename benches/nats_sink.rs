//! Tags/s through the `nats` sink (#17): a real `nats-server -js` on a
//! loopback port (started here, store in a temporary folder), the sink
//! writing 20,000 tags (two spaces of three matches, 646 B of JSON each),
//! the clock stopped when the server has acknowledged the last one. Three
//! runs into three fresh streams; prints each and the median.
//!
//!   cargo bench --bench nats_sink          (needs `nats-server` on PATH)

#![allow(clippy::unwrap_used, clippy::expect_used)] // bench code

use std::collections::BTreeMap;
use std::net::{TcpListener, TcpStream};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use scantag::gallery::Match;
use scantag::pipeline::config::NatsSinkConfig;
use scantag::pipeline::nats_sink::NatsSink;
use scantag::pipeline::sinks::Sink;
use scantag::pipeline::{Capture, Tag, Timing};
use scantag::sensor::SensorFrame;

const TAGS: u64 = 20_000;

fn tag(seq: u64) -> Tag {
    let m = |i: usize| Match {
        id: format!("front-{i}"),
        label: format!("person-{}", i % 3),
        distance: 0.1 * i as f32,
        metadata: serde_json::Value::Null,
    };
    let mut matches = BTreeMap::new();
    matches.insert("shape".to_string(), (0..3).map(m).collect());
    matches.insert("pose".to_string(), (3..6).map(m).collect());
    Tag {
        sensor: "front".into(),
        seq,
        stamp_ns: seq * 33_333_333,
        points_in: 4217,
        points_out: 4072,
        similarity: None,
        z_r: vec![0.5; 4],
        z_e: vec![0.25; 12],
        z_i: vec![0.125; 5],
        members: Vec::new(),
        matches,
        truth_label: Some("person-1".into()),
        timing: Some(Timing::default()),
        codes: None,
    }
}

fn main() {
    let dir = tempfile::tempdir().unwrap();
    let port = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mut server = Command::new("nats-server")
        .args(["-js", "-a", "127.0.0.1", "-p", &port.to_string(), "-sd"])
        .arg(dir.path())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("nats-server on PATH (Debian package nats-server)");
    let t0 = Instant::now();
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(t0.elapsed() < Duration::from_secs(10));
        std::thread::sleep(Duration::from_millis(50));
    }
    let capture = Capture {
        frame: SensorFrame {
            sensor: "front".into(),
            seq: 0,
            stamp_ns: 0,
            width: 0,
            height: 0,
            cloud: Default::default(),
            ground_truth: None,
            depth: None,
            intrinsics: None,
            members: Vec::new(),
            member_depth: Vec::new(),
        },
        world_from_camera: None,
        points_in: 0,
    };
    let bytes = tag(0).to_json(true).len();
    let mut rates = Vec::new();
    for run in 0..3 {
        let cfg: NatsSinkConfig = toml::from_str(&format!(
            "url = \"nats://127.0.0.1:{port}\"\nstream = \"BENCH{run}\"\nsubject = \"bench{run}.{{site}}.{{sensor}}\"\nbuffer = 100000\nflush_timeout_ms = 120000\n"
        ))
        .unwrap();
        let mut sink = Box::new(NatsSink::open(&cfg).unwrap());
        // Connected and the stream made before the clock starts.
        sink.write(&tag(0), &capture).unwrap();
        sink.flush().unwrap();
        let t = Instant::now();
        for seq in 1..=TAGS {
            sink.write(&tag(seq), &capture).unwrap();
        }
        sink.flush().unwrap();
        let s = t.elapsed().as_secs_f64();
        assert_eq!(sink.acknowledged(), TAGS + 1);
        assert_eq!(sink.dropped(), 0);
        sink.finish().unwrap();
        let rate = TAGS as f64 / s;
        println!("run {run}: {TAGS} tags of {bytes} B acknowledged in {s:.2} s: {rate:.0} tags/s");
        rates.push(rate);
    }
    rates.sort_by(f64::total_cmp);
    println!(
        "nats sink: median {:.0} tags/s (one tag in flight, loopback)",
        rates[1]
    );
    let _ = server.kill();
    let _ = server.wait();
}

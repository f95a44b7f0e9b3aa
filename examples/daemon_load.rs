//! A closed-loop load generator for `scantag serve` (no `wrk`/`oha` on the
//! build machines): T client threads, each sending `POST /v1/query` back to
//! back for S seconds; prints queries/s and p50/p99 latency as JSON.
//!
//!     cargo run --release --example daemon_load -- URL THREADS SECONDS (codes|points)

#![allow(clippy::unwrap_used, clippy::expect_used)] // a measuring tool

use std::time::{Duration, Instant};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let url = args
        .get(1)
        .cloned()
        .unwrap_or_else(|| "http://127.0.0.1:7878".into());
    let threads: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(4);
    let secs: f64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(10.0);
    let kind = args.get(4).cloned().unwrap_or_else(|| "codes".into());
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .timeout_global(Some(Duration::from_secs(30)))
        .build()
        .into();
    // One encoded query gives codes for the codes-only load.
    let points: Vec<[f32; 3]> = (0..1024)
        .map(|i| {
            let t = i as f32 * 0.37;
            [0.3 * t.sin(), 0.2 * t.cos(), (i as f32 / 512.0) - 1.0]
        })
        .collect();
    let first: serde_json::Value = agent
        .post(&format!("{url}/v1/query"))
        .send_json(serde_json::json!({"points": points, "space": "shape", "k": 5}))
        .unwrap()
        .body_mut()
        .read_json()
        .unwrap();
    let body = if kind == "points" {
        serde_json::json!({"points": points, "space": "shape", "k": 5})
    } else {
        serde_json::json!({"codes": first["codes"], "space": "full", "k": 5})
    };
    let t_end = Instant::now() + Duration::from_secs_f64(secs);
    let handles: Vec<_> = (0..threads)
        .map(|_| {
            let (agent, body, url) = (agent.clone(), body.clone(), url.clone());
            std::thread::spawn(move || {
                let mut lat = Vec::new();
                while Instant::now() < t_end {
                    let t0 = Instant::now();
                    let r = agent
                        .post(&format!("{url}/v1/query"))
                        .send_json(&body)
                        .unwrap();
                    assert_eq!(r.status().as_u16(), 200);
                    lat.push(t0.elapsed().as_secs_f64());
                }
                lat
            })
        })
        .collect();
    let mut all: Vec<f64> = handles
        .into_iter()
        .flat_map(|h| h.join().unwrap())
        .collect();
    all.sort_by(|a, b| a.total_cmp(b));
    let q = |p: f64| all[((all.len() as f64 - 1.0) * p) as usize] * 1e3;
    println!(
        "{}",
        serde_json::json!({"kind": kind, "threads": threads, "seconds": secs, "queries": all.len(),
            "qps": all.len() as f64 / secs, "p50_ms": q(0.5), "p99_ms": q(0.99)})
    );
}

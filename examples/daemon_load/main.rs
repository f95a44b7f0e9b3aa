//! A closed-loop load generator for `scantag serve` (no `wrk`/`oha` on the
//! build machines). Modes, each printing one JSON line:
//!
//!     daemon_load URL THREADS SECONDS (codes|points)
//!         T clients sending `POST /v1/query` back to back: queries/s, p50/p99.
//!     daemon_load adds URL N
//!         one client adding N entries by codes, one request at a time: each
//!         acknowledged (durable) before the next is sent; adds/s.
//!     daemon_load mixed URL THREADS SECONDS WRITE_EVERY [raw|ureq]
//!         T clients, each sending WRITE_EVERY−1 queries (a random shape or
//!         pose vector, k = 5) then one add by codes, back to back; query and
//!         write p50/p99, writes/s; afterwards every acknowledged id is
//!         fetched (`GET /v1/entries/{id}`) and the missing ones counted.
//!         `raw` (the default) sends bodies serialised before the clock
//!         starts over a minimal keep-alive connection (`raw_http.rs`), so
//!         the clients take little of the cores they share with the daemon;
//!         `ureq` builds each body as a `serde_json::Value` and sends it
//!         with ureq (the client of the figures before 2026-12-23). With
//!         `raw`, `LOOKUP_SPACES=shape,pose` (the default) sets the spaces
//!         the lookups cycle through (`shape`, `pose` or both).
//!     daemon_load gen N X,Z_R,Z_E,Z_I SEED > entries.jsonl
//!         N synthetic entries (random codes of these sizes) for `scantag
//!         gallery import`, to build a large gallery without a model run.
//!
//! Build it with `cargo build --release --example daemon_load`.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a measuring tool

use std::io::Write;
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};

mod raw_http;
use raw_http::RawConn;

fn agent() -> ureq::Agent {
    ureq::Agent::config_builder()
        .timeout_global(Some(Duration::from_secs(30)))
        .http_status_as_error(false)
        .build()
        .into()
}

fn quantile_ms(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() as f64 - 1.0) * p) as usize] * 1e3
}

/// Random codes of the given sizes (standard normal-ish, as a VAE gives).
fn codes(rng: &mut ChaCha8Rng, d: [usize; 4]) -> Value {
    let mut v = |n: usize| -> Vec<f32> {
        (0..n)
            .map(|_| rng.random_range(-2.0f32..2.0) * rng.random_range(0.2f32..1.0))
            .collect()
    };
    let q = v(4);
    let lv = |n: usize| vec![-2.0f32; n];
    json!({"r": q, "x": v(d[0]), "z_r": v(d[1]), "z_e": v(d[2]), "z_i": v(d[3]),
        "logvar_r": lv(d[1]), "logvar_e": lv(d[2]), "logvar_i": lv(d[3])})
}

/// A fixed 1,024-point helix: a cloud any model encodes.
fn probe_points() -> Vec<[f32; 3]> {
    (0..1024)
        .map(|i| {
            let t = i as f32 * 0.37;
            [0.3 * t.sin(), 0.2 * t.cos(), (i as f32 / 512.0) - 1.0]
        })
        .collect()
}

/// The daemon's code sizes, read from one point query's answer.
fn dims_of(agent: &ureq::Agent, url: &str) -> [usize; 4] {
    let points = probe_points();
    let r: Value = agent
        .post(&format!("{url}/v1/query"))
        .send_json(json!({"points": points, "space": "shape", "k": 1}))
        .unwrap()
        .body_mut()
        .read_json()
        .unwrap();
    let n = |k: &str| r["codes"][k].as_array().map_or(0, |a| a.len());
    [n("x"), n("z_r"), n("z_e"), n("z_i")]
}

fn queries(url: &str, threads: usize, secs: f64, kind: &str) {
    let agent = agent();
    let points = probe_points();
    let first: Value = agent
        .post(&format!("{url}/v1/query"))
        .send_json(json!({"points": points, "space": "shape", "k": 5}))
        .unwrap()
        .body_mut()
        .read_json()
        .unwrap();
    let body = if kind == "points" {
        json!({"points": points, "space": "shape", "k": 5})
    } else {
        json!({"codes": first["codes"], "space": "full", "k": 5})
    };
    let t_end = Instant::now() + Duration::from_secs_f64(secs);
    let handles: Vec<_> = (0..threads)
        .map(|_| {
            let (agent, body, url) = (agent.clone(), body.clone(), url.to_string());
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
    println!(
        "{}",
        json!({"kind": kind, "threads": threads, "seconds": secs, "queries": all.len(),
            "qps": all.len() as f64 / secs, "p50_ms": quantile_ms(&all, 0.5), "p99_ms": quantile_ms(&all, 0.99)})
    );
}

fn add(agent: &ureq::Agent, url: &str, id: &str, codes: Value) -> Result<(), String> {
    let mut r = agent
        .post(&format!("{url}/v1/entries"))
        .send_json(json!({"id": id, "label": "load", "codes": codes}))
        .map_err(|e| e.to_string())?;
    if r.status().as_u16() == 201 {
        Ok(())
    } else {
        Err(format!(
            "{}: {}",
            r.status(),
            r.body_mut().read_to_string().unwrap_or_default()
        ))
    }
}

fn adds(url: &str, n: usize) {
    let agent = agent();
    let d = dims_of(&agent, url);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let run = format!("{:x}", rng.random::<u32>() ^ std::process::id());
    let bodies: Vec<Value> = (0..n).map(|_| codes(&mut rng, d)).collect();
    let mut lat = Vec::with_capacity(n);
    let t0 = Instant::now();
    for (i, c) in bodies.into_iter().enumerate() {
        let t = Instant::now();
        add(&agent, url, &format!("a{run}-{i}"), c).unwrap();
        lat.push(t.elapsed().as_secs_f64());
    }
    let secs = t0.elapsed().as_secs_f64();
    lat.sort_by(|a, b| a.total_cmp(b));
    println!(
        "{}",
        json!({"mode": "adds", "adds": n, "seconds": secs, "adds_per_s": n as f64 / secs,
            "p50_ms": quantile_ms(&lat, 0.5), "p99_ms": quantile_ms(&lat, 0.99)})
    );
}

fn mixed(url: &str, threads: usize, secs: f64, write_every: usize) {
    let agent = agent();
    let d = dims_of(&agent, url);
    let t_end = Instant::now() + Duration::from_secs_f64(secs);
    let run = format!("{:x}", std::process::id());
    let handles: Vec<_> = (0..threads)
        .map(|t| {
            let (agent, url, run) = (agent.clone(), url.to_string(), run.clone());
            std::thread::spawn(move || {
                let mut rng = ChaCha8Rng::seed_from_u64(t as u64 + 7);
                let (mut ql, mut wl, mut acked, mut failed) =
                    (Vec::new(), Vec::new(), Vec::new(), 0usize);
                let mut i = 0usize;
                while Instant::now() < t_end {
                    let c = codes(&mut rng, d);
                    let t0 = Instant::now();
                    if i % write_every == write_every - 1 {
                        let id = format!("m{run}-{t}-{i}");
                        match add(&agent, &url, &id, c) {
                            Ok(()) => {
                                wl.push(t0.elapsed().as_secs_f64());
                                acked.push(id);
                            }
                            Err(_) => failed += 1,
                        }
                    } else {
                        // A lookup by one space's vector, as a client holding
                        // tags does (`codes` would send all 110 values).
                        let (space, field) = if i.is_multiple_of(2) {
                            ("shape", "z_i")
                        } else {
                            ("pose", "z_e")
                        };
                        let r = agent
                            .post(&format!("{url}/v1/query"))
                            .send_json(json!({"vector": c[field], "space": space, "k": 5}))
                            .unwrap();
                        assert_eq!(r.status().as_u16(), 200);
                        ql.push(t0.elapsed().as_secs_f64());
                    }
                    i += 1;
                }
                (ql, wl, acked, failed)
            })
        })
        .collect();
    report_mixed(&agent, url, threads, secs, write_every, "ureq", handles);
}

/// `mixed` with pre-serialised bodies over [`RawConn`]s.
fn mixed_raw(url: &str, threads: usize, secs: f64, write_every: usize) {
    let agent = agent();
    let d = dims_of(&agent, url);
    let run = format!("{:x}", std::process::id());
    let spaces_list = std::env::var("LOOKUP_SPACES").unwrap_or_else(|_| "shape,pose".into());
    let spaces: Vec<String> = spaces_list.split(',').map(str::to_string).collect();
    // Bodies made before the clock starts: 4,096 lookups and 512 code sets
    // per client, cycled.
    let pools: Vec<(Vec<Vec<u8>>, Vec<String>)> = (0..threads)
        .map(|t| {
            let mut rng = ChaCha8Rng::seed_from_u64(t as u64 + 7);
            let lookups = (0..4096)
                .map(|i| {
                    let c = codes(&mut rng, d);
                    let space = spaces[i % spaces.len()].as_str();
                    let field = match space {
                        "shape" => "z_i",
                        "pose" => "z_e",
                        other => panic!("LOOKUP_SPACES: shape or pose, not {other}"),
                    };
                    serde_json::to_vec(&json!({"vector": c[field], "space": space, "k": 5}))
                        .unwrap()
                })
                .collect();
            let writes = (0..512).map(|_| codes(&mut rng, d).to_string()).collect();
            (lookups, writes)
        })
        .collect();
    let t_end = Instant::now() + Duration::from_secs_f64(secs);
    let handles: Vec<_> = pools
        .into_iter()
        .enumerate()
        .map(|(t, (lookups, writes))| {
            let (url, run) = (url.to_string(), run.clone());
            std::thread::spawn(move || {
                let mut conn = RawConn::connect(&url).unwrap();
                let (mut ql, mut wl, mut acked, mut failed) =
                    (Vec::new(), Vec::new(), Vec::new(), 0usize);
                let mut i = 0usize;
                while Instant::now() < t_end {
                    let t0 = Instant::now();
                    if i % write_every == write_every - 1 {
                        let id = format!("m{run}-{t}-{i}");
                        let body = format!(
                            r#"{{"id":"{id}","label":"load","codes":{}}}"#,
                            writes[(i / write_every) % writes.len()]
                        );
                        match conn.request("POST", "/v1/entries", body.as_bytes()) {
                            Ok((201, _)) => {
                                wl.push(t0.elapsed().as_secs_f64());
                                acked.push(id);
                            }
                            Ok(_) => failed += 1,
                            Err(_) => {
                                failed += 1;
                                conn = RawConn::connect(&url).unwrap();
                            }
                        }
                    } else {
                        let (status, _) = conn
                            .request("POST", "/v1/query", &lookups[i % lookups.len()])
                            .unwrap();
                        assert_eq!(status, 200);
                        ql.push(t0.elapsed().as_secs_f64());
                    }
                    i += 1;
                }
                (ql, wl, acked, failed)
            })
        })
        .collect();
    report_mixed(
        &agent,
        url,
        threads,
        secs,
        write_every,
        &format!("raw {spaces_list}"),
        handles,
    );
}

type MixedRun = (Vec<f64>, Vec<f64>, Vec<String>, usize);

fn report_mixed(
    agent: &ureq::Agent,
    url: &str,
    threads: usize,
    secs: f64,
    write_every: usize,
    client: &str,
    handles: Vec<std::thread::JoinHandle<MixedRun>>,
) {
    let (mut ql, mut wl, mut acked, mut failed) = (Vec::new(), Vec::new(), Vec::new(), 0);
    for h in handles {
        let (q, w, a, f) = h.join().unwrap();
        ql.extend(q);
        wl.extend(w);
        acked.extend(a);
        failed += f;
    }
    ql.sort_by(|a, b| a.total_cmp(b));
    wl.sort_by(|a, b| a.total_cmp(b));
    let missing = acked
        .iter()
        .filter(|id| {
            agent
                .get(&format!("{url}/v1/entries/{id}"))
                .call()
                .map_or(true, |r| r.status().as_u16() != 200)
        })
        .count();
    println!(
        "{}",
        json!({"mode": "mixed", "client": client, "threads": threads, "seconds": secs, "write_every": write_every,
            "queries": ql.len(), "qps": ql.len() as f64 / secs,
            "query_p50_ms": quantile_ms(&ql, 0.5), "query_p99_ms": quantile_ms(&ql, 0.99),
            "writes": wl.len(), "writes_per_s": wl.len() as f64 / secs,
            "write_p50_ms": quantile_ms(&wl, 0.5), "write_p99_ms": quantile_ms(&wl, 0.99),
            "failed_writes": failed, "acknowledged_missing_after": missing})
    );
}

fn gen(n: usize, d: [usize; 4], seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let out = std::io::stdout();
    let mut out = std::io::BufWriter::new(out.lock());
    for i in 0..n {
        let e = json!({"id": format!("g{i}"), "label": format!("person{}", i % 1000), "codes": codes(&mut rng, d)});
        writeln!(out, "{e}").unwrap();
    }
    out.flush().unwrap();
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let arg = |i: usize| args.get(i).cloned().unwrap_or_default();
    let num = |i: usize, default: f64| args.get(i).and_then(|s| s.parse().ok()).unwrap_or(default);
    match arg(1).as_str() {
        "adds" => adds(&arg(2), num(3, 20_000.0) as usize),
        "mixed" => {
            let run = if arg(6) == "ureq" { mixed } else { mixed_raw };
            run(
                &arg(2),
                num(3, 4.0) as usize,
                num(4, 30.0),
                num(5, 10.0).max(1.0) as usize,
            )
        }
        "gen" => {
            let d: Vec<usize> = arg(3).split(',').filter_map(|s| s.parse().ok()).collect();
            assert_eq!(d.len(), 4, "sizes as X,Z_R,Z_E,Z_I");
            gen(
                num(2, 1e6) as usize,
                [d[0], d[1], d[2], d[3]],
                num(4, 0.0) as u64,
            );
        }
        _ => {
            let url = if args.len() > 1 {
                arg(1)
            } else {
                "http://127.0.0.1:7878".into()
            };
            queries(
                &url,
                num(2, 4.0) as usize,
                num(3, 10.0),
                &args.get(4).cloned().unwrap_or_else(|| "codes".into()),
            );
        }
    }
}

//! A replicated gallery (#17): `scantag serve --gallery nats://…/NAME`
//! processes over real HTTP, their log a JetStream stream on real
//! `nats-server` processes (loopback ports, own store folders). Writes go
//! through any replica; afterwards every acknowledged write is in every
//! replica, their answers are identical, and a replica started late catches
//! up — on one server, and on a three-node cluster with one node killed and
//! restarted while enrolments go on; a pipeline whose `[gallery]` is the
//! fleet tags as it does with the gallery file.

#![cfg(all(feature = "daemon", feature = "nats"))]
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

mod common;

use std::ffi::OsStr;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use common::daemon::{agent, cloud, get, model, post, Daemon, BIN};
use common::nats::free_port;
use serde_json::{json, Value};

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// One `nats-server` node: a config file in `dir`, client port `port`.
struct Node {
    child: Option<Child>,
    conf: PathBuf,
    port: u16,
}

impl Node {
    fn start(conf: &Path, port: u16) -> Node {
        let child = common::nats::start([OsStr::new("-c"), conf.as_os_str()], port);
        Node {
            child: Some(child),
            conf: conf.to_path_buf(),
            port,
        }
    }

    fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    fn restart(&mut self) {
        self.kill();
        *self = Node::start(&self.conf.clone(), self.port);
    }
}

impl Drop for Node {
    fn drop(&mut self) {
        self.kill();
    }
}

/// `n` nodes (1: a lone server; 3: a JetStream cluster) and their URLs.
fn nodes(dir: &Path, n: usize) -> Vec<Node> {
    let ports: Vec<(u16, u16)> = (0..n).map(|_| (free_port(), free_port())).collect();
    (0..n)
        .map(|i| {
            let store = dir.join(format!("n{i}"));
            let mut conf = format!(
                "server_name: n{i}\nlisten: 127.0.0.1:{}\njetstream {{ store_dir: \"{}\" }}\n",
                ports[i].0,
                store.display()
            );
            if n > 1 {
                let routes: Vec<String> = (0..n)
                    .filter(|j| *j != i)
                    .map(|j| format!("nats://127.0.0.1:{}", ports[j].1))
                    .collect();
                conf.push_str(&format!(
                    "cluster {{ name: c, listen: 127.0.0.1:{}, routes: [{}] }}\n",
                    ports[i].1,
                    routes.join(", ")
                ));
            }
            let p = dir.join(format!("n{i}.conf"));
            std::fs::write(&p, conf).unwrap();
            p
        })
        .zip(&ports)
        .collect::<Vec<_>>()
        .into_iter()
        .map(|(p, (port, _))| Node::start(&p, *port))
        .collect()
}

fn gallery_url(nodes: &[&Node], name: &str) -> String {
    let hosts: Vec<String> = nodes
        .iter()
        .map(|n| format!("127.0.0.1:{}", n.port))
        .collect();
    format!("nats://{}/{name}", hosts.join(","))
}

/// A `scantag serve` on the replicated gallery `url`; its log goes to
/// `log` and is shown when it does not start.
fn replica(url: &str, replicas: &str, log: &Path) -> Daemon {
    replica_of(&model(), url, replicas, log)
}

/// [`replica`] with another model.
fn replica_of(model: &Path, url: &str, replicas: &str, log: &Path) -> Daemon {
    let mut child = Command::new(BIN)
        .args(["serve", "--model"])
        .arg(model)
        .args(["--gallery", url, "--gallery-replicas", replicas])
        .args(["--listen", "127.0.0.1:0", "--threads", "2"])
        .env_remove("SCANTAG_TOKEN")
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(log).unwrap())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let Some(addr) = line.trim().strip_prefix("LISTEN ") else {
        let _ = child.wait();
        panic!(
            "replica on {url} did not start:\n{}",
            std::fs::read_to_string(log).unwrap_or_default()
        );
    };
    Daemon {
        url: format!("http://{addr}"),
        child,
    }
}

/// Codes for entry `i`: a real encoding with its shape code moved by `i`.
fn codes(base: &Value, i: usize) -> Value {
    let mut c = base.clone();
    let zi = c["z_i"].as_array_mut().unwrap();
    zi[0] = json!(zi[0].as_f64().unwrap() + 0.01 * i as f64);
    zi[1] = json!(zi[1].as_f64().unwrap() - 0.003 * (i % 17) as f64);
    c
}

fn base_codes(d: &Daemon) -> Value {
    let (s, q) = post(
        &agent(),
        &format!("{}/v1/query", d.url),
        &json!({"points": cloud(7, 300), "space": "shape", "k": 1}),
        None,
    );
    assert_eq!(s, 200, "{q}");
    q["codes"].clone()
}

fn entries(d: &Daemon) -> u64 {
    let (s, h) = get(&agent(), &format!("{}/v1/health", d.url));
    assert_eq!(s, 200, "{h}");
    serde_json::from_str::<Value>(&h).unwrap()["entries"]
        .as_u64()
        .unwrap()
}

/// Waits (bounded) until the replica holds `n` entries.
fn wait_for(d: &Daemon, n: u64) {
    let t0 = Instant::now();
    while entries(d) != n {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "{} holds {} entries, want {n}",
            d.url,
            entries(d)
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Top-5 answers to a few queries in two spaces.
fn answers(d: &Daemon, base: &Value) -> Vec<Value> {
    [0usize, 13, 250, 499, 777]
        .iter()
        .flat_map(|i| ["shape", "full"].map(|space| (*i, space)))
        .map(|(i, space)| {
            let (s, r) = post(
                &agent(),
                &format!("{}/v1/query", d.url),
                &json!({"codes": codes(base, i), "space": space, "k": 5}),
                None,
            );
            assert_eq!(s, 200, "{r}");
            r["matches"].clone()
        })
        .collect()
}

fn add(d: &Daemon, id: &str, c: &Value) -> (u16, Value) {
    post(
        &agent(),
        &format!("{}/v1/entries", d.url),
        &json!({"id": id, "label": format!("person-{}", id.len()), "codes": c}),
        None,
    )
}

#[test]
fn two_replicas_on_one_server_agree_and_a_late_one_catches_up() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let ns = nodes(tmp.path(), 1);
    let url = gallery_url(&[&ns[0]], "site1");
    let log = |n: &str| tmp.path().join(format!("{n}.log"));
    let (a, b) = (replica(&url, "1", &log("a")), replica(&url, "1", &log("b")));
    let base = base_codes(&a);
    for i in 0..200 {
        let via = if i % 2 == 0 { &a } else { &b };
        let (s, v) = add(via, &format!("e{i}"), &codes(&base, i));
        assert_eq!(s, 201, "entry {i}: {v}");
    }
    // A write is applied on the replica that took it before it is
    // acknowledged; the other follows the stream.
    wait_for(&a, 200);
    wait_for(&b, 200);
    // An id the stream already holds is refused through either replica.
    let (s, v) = add(&b, "e0", &codes(&base, 0));
    assert_eq!(s, 409, "{v}");
    // Removal through one replica reaches the other.
    let s = agent()
        .delete(&format!("{}/v1/entries/e1", a.url))
        .call()
        .unwrap()
        .status()
        .as_u16();
    assert_eq!(s, 200);
    wait_for(&b, 199);
    let (s, _) = get(&agent(), &format!("{}/v1/entries/e1", b.url));
    assert_eq!(s, 404);
    assert_eq!(answers(&a, &base), answers(&b, &base));
    // Health says where each replica stands: 200 adds and one removal
    // applied (the add of a taken id was refused before it was published),
    // still following.
    for d in [&a, &b] {
        let (_, h) = get(&agent(), &format!("{}/v1/health", d.url));
        let h: Value = serde_json::from_str(&h).unwrap();
        assert_eq!(h["status"], "ok", "{h}");
        assert_eq!(h["replication"]["stream"], "SCANTAG_GALLERY_site1", "{h}");
        assert_eq!(h["replication"]["applied"], 201, "{h}");
        assert_eq!(h["replication"]["following"], true, "{h}");
    }
    // A third replica started now replays the stream to the same state.
    let c = replica(&url, "1", &log("c"));
    assert_eq!(entries(&c), 199);
    assert_eq!(answers(&c, &base), answers(&a, &base));

    // Queries over NATS (request/reply, queue group): the same answers as
    // over HTTP, and they keep coming while a replica is killed.
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let server = format!("nats://127.0.0.1:{}", ns[0].port);
    let (replies, after_kill) = rt.block_on(async {
        let nc = async_nats::connect(server).await.unwrap();
        let ask = |i: usize| {
            let nc = nc.clone();
            let body = json!({"codes": codes(&base, i), "space": "shape", "k": 5}).to_string();
            async move {
                // One retry: a request in flight to a replica that dies
                // gets no answer, the next goes to one that is up.
                for _ in 0..2 {
                    let r = tokio::time::timeout(
                        Duration::from_secs(2),
                        nc.request("scantag.query.site1", body.clone().into()),
                    )
                    .await;
                    if let Ok(Ok(m)) = r {
                        return serde_json::from_slice::<Value>(&m.payload).unwrap();
                    }
                }
                panic!("query {i} not answered")
            }
        };
        let mut replies = Vec::new();
        let mut a = Some(a);
        let mut after_kill = std::collections::BTreeSet::new();
        for i in 0..100 {
            if i == 30 {
                drop(a.take()); // kills replica A
            }
            let r = ask(i).await;
            if i >= 30 {
                after_kill.insert(r["replica"].as_str().unwrap().to_string());
            }
            replies.push(r);
        }
        (replies, after_kill)
    });
    assert_eq!(replies.len(), 100, "every query answered");
    assert!(
        !after_kill.is_empty() && after_kill.len() <= 2,
        "{after_kill:?}"
    );
    for (i, r) in replies.iter().enumerate().step_by(9) {
        let (s, h) = post(
            &agent(),
            &format!("{}/v1/query", b.url),
            &json!({"codes": codes(&base, i), "space": "shape", "k": 5}),
            None,
        );
        assert_eq!(s, 200);
        // The same matches (distances compared as the f32 they are: HTTP
        // writes them widened to f64).
        let norm = |m: &Value| -> Vec<(String, String, f32)> {
            m.as_array()
                .unwrap()
                .iter()
                .map(|x| {
                    (
                        x["id"].as_str().unwrap().to_string(),
                        x["label"].as_str().unwrap().to_string(),
                        x["distance"].as_f64().unwrap() as f32,
                    )
                })
                .collect()
        };
        assert_eq!(norm(&r["matches"]), norm(&h["matches"]), "query {i}");
        assert_eq!(r["applied"], 201, "200 adds and one removal");
    }
}

#[test]
fn a_three_node_cluster_keeps_every_acknowledged_enrolment_through_a_node_restart() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let mut ns = nodes(tmp.path(), 3);
    // Replica A knows nodes 0 and 1, replica B nodes 1 and 2: each keeps a
    // server when node 1 goes.
    let log = |n: &str| tmp.path().join(format!("{n}.log"));
    let (a, b) = (
        replica(&gallery_url(&[&ns[0], &ns[1]], "fleet"), "3", &log("a")),
        replica(&gallery_url(&[&ns[1], &ns[2]], "fleet"), "3", &log("b")),
    );
    let base = base_codes(&a);
    let acked = Mutex::new(Vec::new());
    let retried = std::sync::atomic::AtomicUsize::new(0);
    std::thread::scope(|s| {
        let writers: Vec<_> = [(&a, 0usize), (&b, 1usize)]
            .into_iter()
            .map(|(d, parity)| {
                let (acked, base, retried) = (&acked, &base, &retried);
                s.spawn(move || {
                    for i in (parity..1000).step_by(2) {
                        let id = format!("e{i}");
                        // A write that was not acknowledged (node going
                        // down) is retried: an add with an explicit id is
                        // safe to repeat (409 = it was stored after all).
                        // Retried for up to 30 s: a client rides out the
                        // re-election, however often a try fails fast.
                        let t0 = Instant::now();
                        while t0.elapsed() < Duration::from_secs(30) {
                            let (st, _) = add(d, &id, &codes(base, i));
                            if st == 201 || st == 409 {
                                acked.lock().unwrap().push(id.clone());
                                break;
                            }
                            retried.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                            std::thread::sleep(Duration::from_millis(100));
                        }
                    }
                })
            })
            .collect();
        // Node 1 goes down after 300 enrolments and stays down 2 s.
        let t0 = Instant::now();
        while acked.lock().unwrap().len() < 300 && t0.elapsed() < Duration::from_secs(60) {
            std::thread::sleep(Duration::from_millis(5));
        }
        ns[1].kill();
        let at_kill = acked.lock().unwrap().len();
        std::thread::sleep(Duration::from_millis(2000));
        let at_restart = acked.lock().unwrap().len();
        ns[1].restart();
        eprintln!("enrolments acknowledged: {at_kill} at the kill, {at_restart} at the restart");
        assert!(at_kill < 1000, "the node went down mid-load");
        for w in writers {
            w.join().unwrap();
        }
    });
    let acked = acked.into_inner().unwrap();
    // What the outage cost the clients (shown with --nocapture).
    eprintln!(
        "writes retried during the node restart: {}",
        retried.into_inner()
    );
    assert_eq!(acked.len(), 1000, "every enrolment acknowledged in the end");
    wait_for(&a, 1000);
    wait_for(&b, 1000);
    for id in acked.iter().step_by(37) {
        for d in [&a, &b] {
            let (s, e) = get(&agent(), &format!("{}/v1/entries/{id}", d.url));
            assert_eq!(s, 200, "{id} on {}: {e}", d.url);
        }
    }
    assert_eq!(answers(&a, &base), answers(&b, &base));
    let c = replica(&gallery_url(&[&ns[2]], "fleet"), "3", &log("c"));
    assert_eq!(entries(&c), 1000);
    assert_eq!(answers(&c, &base), answers(&a, &base));
}

/// The tags of `pipelines/replay.toml` with its `[gallery]` replaced by
/// `gallery` (TOML lines), as JSON values.
fn replay_tags(dir: &Path, name: &str, gallery: &str) -> Vec<Value> {
    let root = env!("CARGO_MANIFEST_DIR");
    let crop = "{ min = [-1.0, -1.0, -1.2], max = [1.0, 1.0, 1.2] }";
    let out = dir.join(format!("{name}.jsonl"));
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(
        &p,
        format!(
            "[[source]]\nurl = \"{root}/recordings/front-3people.mcap\"\n\
             [preprocess]\ncrop = {crop}\nvoxel = 0.01\noutliers = {{ neighbors = 20, std_ratio = 2.0 }}\n\
             [model]\npath = \"{root}/models/small-views-sw30\"\npose_path = \"{root}/models/small-bodies\"\nsubsets = 8\n\
             [gallery]\n{gallery}\nspaces = [\"shape\", \"pose\"]\nk = 3\n\
             [[sink]]\nkind = \"jsonl\"\npath = \"{}\"\nno_timing = true\n",
            out.display()
        ),
    )
    .unwrap();
    let o = Command::new(BIN).arg("run").arg(&p).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::read_to_string(&out)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn a_pipeline_asks_the_fleet_and_tags_as_with_the_file() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let ns = nodes(tmp.path(), 1);
    let url = gallery_url(&[&ns[0]], "three");
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let d = replica_of(
        &root.join("models/small-views-sw30"),
        &url,
        "1",
        &tmp.path().join("d.log"),
    );
    // The shipped gallery's 45 entries, enrolled through the replica.
    let g =
        scantag::gallery::store::load(&root.join("recordings/3people-enrolled.gallery")).unwrap();
    for e in g.entries() {
        let (s, v) = post(
            &agent(),
            &format!("{}/v1/entries", d.url),
            &json!({"id": e.id, "label": e.label, "codes": e.codes}),
            None,
        );
        assert_eq!(s, 201, "{v}");
    }
    let file = replay_tags(
        tmp.path(),
        "file",
        &format!(
            "path = \"{}\"",
            root.join("recordings/3people-enrolled.gallery").display()
        ),
    );
    let fleet = replay_tags(
        tmp.path(),
        "fleet",
        &format!("url = \"{url}\"\ntimeout_ms = 5000"),
    );
    assert_eq!(fleet.len(), 180);
    assert_eq!(file.len(), 180);
    for (a, b) in file.iter().zip(&fleet) {
        for space in ["shape", "pose"] {
            let (ma, mb) = (
                a["matches"][space].as_array().unwrap(),
                b["matches"][space].as_array().unwrap(),
            );
            assert_eq!(ma.len(), 3, "{space} of {}", a["seq"]);
            for (x, y) in ma.iter().zip(mb) {
                assert_eq!(
                    (&x["id"], &x["label"]),
                    (&y["id"], &y["label"]),
                    "{space} of {}",
                    a["seq"]
                );
                let (dx, dy) = (
                    x["distance"].as_f64().unwrap(),
                    y["distance"].as_f64().unwrap(),
                );
                assert!(
                    (dx - dy).abs() <= 1e-5,
                    "{space} of {}: {dx} vs {dy}",
                    a["seq"]
                );
            }
        }
    }
}

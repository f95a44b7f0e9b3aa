//! The `nats` sink (#17) against real `nats-server` processes (Debian's
//! package; `.ci/run` installs it) on loopback ports: a pipeline's tags
//! arrive in the JetStream stream in order, read back by nats-py (an
//! independent client, `tests/nats/read_stream.py`) and valid against
//! `docs/tag.schema.json`; the server stopped for seconds mid-run → a
//! replay loses nothing (backpressure), a live pipeline drops only what
//! its buffer cannot hold and counts every drop; nothing is stored twice.
//!
//! Each test starts its own server (own port, own store folder) and stops
//! it when done; they run one at a time (two cores).

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is the failure report

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::Duration;

use common::nats::free_port;
use serde_json::Value;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// A `nats-server -js` on a loopback port, its store in `dir`.
struct Server {
    child: Child,
    port: u16,
    dir: PathBuf,
}

impl Server {
    fn start(dir: &Path, port: u16) -> Server {
        let child = common::nats::start(
            [
                "-js".as_ref(),
                "-a".as_ref(),
                "127.0.0.1".as_ref(),
                "-p".as_ref(),
                port.to_string().as_ref(),
                "-sd".as_ref(),
                dir.as_os_str(),
            ],
            port,
        );
        Server {
            child,
            port,
            dir: dir.to_path_buf(),
        }
    }

    fn url(&self) -> String {
        format!("nats://127.0.0.1:{}", self.port)
    }

    fn stop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    fn restart(&mut self) {
        self.stop();
        *self = Server::start(&self.dir.clone(), self.port);
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.stop();
    }
}

/// The shipped replay pipeline on `url` (a recording), tags to `jsonl` and
/// to the server at `nats`, with `extra` lines in `[pipeline]` and
/// `[model]` and in the nats sink.
fn pipeline(dir: &Path, url: &str, mode: &str, delay_ms: u64, nats: &str, sink: &str) -> PathBuf {
    let crop = "{ min = [-1.0, -1.0, -1.2], max = [1.0, 1.0, 1.2] }";
    let t = format!(
        "[pipeline]\nmode = \"{mode}\"\nqueue = 4\n\
         [[source]]\nurl = \"{url}\"\n\
         [preprocess]\ncrop = {crop}\nvoxel = 0.01\noutliers = {{ neighbors = 20, std_ratio = 2.0 }}\n\
         [model]\npath = \"{ROOT}/models/small-views-sw30\"\npose_path = \"{ROOT}/models/small-bodies\"\ndelay_ms = {delay_ms}\n\
         [gallery]\npath = \"{ROOT}/recordings/3people-enrolled.gallery\"\nspaces = [\"shape\", \"pose\"]\nk = 3\n\
         [[sink]]\nkind = \"jsonl\"\npath = \"{jsonl}\"\n\
         [[sink]]\nkind = \"nats\"\nurl = \"{nats}\"\nsite = \"lab\"\n{sink}\n",
        jsonl = dir.join("tags.jsonl").display(),
    );
    let p = dir.join("pipeline.toml");
    std::fs::write(&p, t).unwrap();
    p
}

fn scantag_run(p: &Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_scantag"))
        .args(["run"])
        .arg(p)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// The stream's messages as nats-py reads them (each validated against
/// the published schema by the script).
fn read_stream(url: &str, stream: &str) -> std::result::Result<Vec<Value>, String> {
    let out = Command::new("python3")
        .arg(Path::new(ROOT).join("tests/nats/read_stream.py"))
        .args(["--url", url, "--stream", stream, "--schema"])
        .arg(Path::new(ROOT).join("docs/tag.schema.json"))
        .output()
        .expect("python3 with nats-py and jsonschema (.ci/run installs them)");
    if !out.status.success() {
        return Err(String::from_utf8_lossy(&out.stderr).into_owned());
    }
    Ok(String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect())
}

fn jsonl(dir: &Path) -> Vec<Value> {
    std::fs::read_to_string(dir.join("tags.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// The tag without its per-run latencies.
fn untimed(t: &Value) -> Value {
    let mut t = t.clone();
    t.as_object_mut().unwrap().remove("timing");
    t
}

#[test]
fn tags_arrive_in_order_and_match_the_published_schema() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let server = Server::start(&tmp.path().join("store"), free_port());
    let rec = format!("{ROOT}/recordings/front-3people.mcap");
    let p = pipeline(tmp.path(), &rec, "replay", 0, &server.url(), "");
    let (_, summary) = common::run_summary(scantag_run(&p));
    assert_eq!(summary["tags"], 180);
    assert_eq!(summary["sink_dropped"], 0);

    let msgs = read_stream(&server.url(), "SCANTAG_TAGS").unwrap();
    let local = jsonl(tmp.path());
    assert_eq!(msgs.len(), 180, "one message per tag");
    for (i, (m, t)) in msgs.iter().zip(&local).enumerate() {
        // In order, the stream's own sequence and the tags' both.
        assert_eq!(m["stream_seq"], i as u64 + 1);
        assert_eq!(m["subject"], "scantag.tags.lab.front");
        assert_eq!(
            m["msg_id"],
            format!("lab.front.{}.{}", t["seq"], t["stamp_ns"])
        );
        // The same tag the JSON-lines sink wrote (latencies aside: each
        // sink is handed the tag with the run's own timing).
        assert_eq!(untimed(&m["tag"]), untimed(t), "message {i}");
    }

    // The schema check can fail: a message that is not a tag is named.
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let c = async_nats::connect(server.url()).await.unwrap();
        let js = async_nats::jetstream::new(c);
        js.publish("scantag.tags.lab.bad", r#"{"sensor": 3}"#.into())
            .await
            .unwrap()
            .await
            .unwrap();
    });
    let e = read_stream(&server.url(), "SCANTAG_TAGS").unwrap_err();
    assert!(e.contains("#181") && e.contains("lab.bad"), "{e}");
}

#[test]
fn a_replay_waits_out_a_server_outage_and_loses_nothing() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let mut server = Server::start(&tmp.path().join("store"), free_port());
    let rec = format!("{ROOT}/recordings/front-3people.mcap");
    // 25 ms a frame: 180 frames take ~4.5 s; the server is down for ~2 s
    // in the middle. A 16-tag buffer fills during the outage, so the
    // replay's writes wait (backpressure) rather than drop.
    let p = pipeline(tmp.path(), &rec, "replay", 25, &server.url(), "buffer = 16");
    let run = scantag_run(&p);
    std::thread::sleep(Duration::from_millis(1200));
    server.stop();
    std::thread::sleep(Duration::from_millis(2000));
    server.restart();
    let (_, summary) = common::run_summary(run);
    assert_eq!(summary["tags"], 180);
    assert_eq!(summary["sink_dropped"], 0);
    let msgs = read_stream(&server.url(), "SCANTAG_TAGS").unwrap();
    let seqs: Vec<u64> = msgs
        .iter()
        .map(|m| m["tag"]["seq"].as_u64().unwrap())
        .collect();
    assert_eq!(
        seqs,
        (0..180).collect::<Vec<_>>(),
        "every tag once, in order"
    );
}

#[test]
fn a_live_pipeline_drops_the_oldest_while_the_server_is_away_and_counts_them() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let mut server = Server::start(&tmp.path().join("store"), free_port());
    // The recording paced at its own 30 fps (6 s), a live pipeline, a
    // buffer of 10 tags; the server is away for 2.5 s (~75 tags).
    let rec = format!("{ROOT}/recordings/front-3people.mcap?realtime=1");
    let p = pipeline(tmp.path(), &rec, "live", 0, &server.url(), "buffer = 10");
    let run = scantag_run(&p);
    std::thread::sleep(Duration::from_millis(1500));
    server.stop();
    std::thread::sleep(Duration::from_millis(2500));
    server.restart();
    let (_, summary) = common::run_summary(run);
    let tags = summary["tags"].as_u64().unwrap();
    let dropped = summary["sink_dropped"].as_u64().unwrap();
    let msgs = read_stream(&server.url(), "SCANTAG_TAGS").unwrap();
    // Every tag the sink took is in the stream or counted as dropped.
    assert_eq!(msgs.len() as u64 + dropped, tags, "{dropped} dropped");
    assert!(dropped > 0, "a 2.5 s outage at 30 fps overflows 10 tags");
    assert!(
        dropped <= 90,
        "only the outage's tags may go: {dropped} dropped"
    );
    // In order, none twice, and each is a tag the pipeline made.
    let local: Vec<u64> = jsonl(tmp.path())
        .iter()
        .map(|t| t["seq"].as_u64().unwrap())
        .collect();
    let seqs: Vec<u64> = msgs
        .iter()
        .map(|m| m["tag"]["seq"].as_u64().unwrap())
        .collect();
    assert!(seqs.windows(2).all(|w| w[0] < w[1]), "{seqs:?}");
    assert!(seqs.iter().all(|s| local.contains(s)));
    // What was dropped is the outage's middle: the first and the last
    // tags of the run are there.
    assert_eq!(seqs.first(), local.first());
    assert_eq!(seqs.last(), local.last());
}

//! A gallery whose log is a NATS JetStream stream (#17): `scantag serve
//! --gallery nats://HOST:PORT[,HOST:PORT…]/NAME`. Every change (the WAL's
//! [`Op`], as JSON) is a message on `scantag.gallery.NAME` in the stream
//! `SCANTAG_GALLERY_NAME`; the stream's order is the gallery's order, and
//! every replica applies the same ops in the same order, so replicas that
//! have applied the same sequence number hold the same gallery.
//!
//! - **Start**: replay the stream from its first message up to the last one
//!   stored at start, then serve.
//! - **Follow**: an ordered consumer delivers every later message (the
//!   client re-creates it after a reconnect or a gap, from the last
//!   sequence applied).
//! - **Write** (through any replica): publish the op and wait for
//!   JetStream's acknowledgement (stored, and replicated when the stream
//!   is), then for this replica to have applied that sequence; the answer
//!   is what applying it did (added, or refused: an id that an earlier
//!   message took). Two replicas adding one id at once: the first in the
//!   stream wins on every replica, the other write is answered 409.
//! - **Queries over NATS**: every replica also answers request/reply
//!   queries on `scantag.query.NAME` in the queue group `scantag-replicas`,
//!   so a booth asks the fleet and whichever replica is up answers
//!   ([`QueryRequest`], [`QueryReply`]).

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use futures_util::StreamExt;

use super::wal::Op;
use crate::{Error, Result};

/// The queue group every replica's query subscription joins.
pub const QUERY_GROUP: &str = "scantag-replicas";

/// A query over NATS: a vector of one space, or full codes.
#[derive(Debug, Clone, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct QueryRequest {
    /// pose | shape | full | ae (default full).
    #[serde(default)]
    pub space: Option<String>,
    /// Neighbours (default 5, at most 1000).
    #[serde(default)]
    pub k: Option<usize>,
    /// A vector in the chosen space…
    #[serde(default)]
    pub vector: Option<Vec<f32>>,
    /// …or full codes (as `scantag encode --json` prints them).
    #[serde(default)]
    pub codes: Option<crate::model::Codes>,
}

/// The answer: matches, or why not.
#[derive(Debug, Clone, serde::Deserialize, serde::Serialize)]
pub struct QueryReply {
    /// Nearest entries, nearest first.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub matches: Vec<crate::gallery::Match>,
    /// Which replica answered (random at its start).
    pub replica: String,
    /// The stream sequence it had applied.
    pub applied: u64,
    /// What was wrong with the request.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// How a replica answers a query: space, vector, k → matches.
pub trait QueryFn:
    Fn(crate::gallery::Space, &[f32], usize) -> Result<Vec<crate::gallery::Match>> + Send + Sync
{
}
impl<F> QueryFn for F where
    F: Fn(crate::gallery::Space, &[f32], usize) -> Result<Vec<crate::gallery::Match>> + Send + Sync
{
}

/// Answers one request with `query`.
fn answer(
    payload: &[u8],
    query: &dyn QueryFn,
) -> std::result::Result<Vec<crate::gallery::Match>, String> {
    let r: QueryRequest =
        serde_json::from_slice(payload).map_err(|e| format!("bad request: {e}"))?;
    let space = crate::gallery::Space::parse(r.space.as_deref().unwrap_or("full"))
        .map_err(|e| e.to_string())?;
    let k = r.k.unwrap_or(5);
    if k == 0 || k > 1000 {
        return Err(format!("k must be in 1..=1000, got {k}"));
    }
    let v = match (r.vector, r.codes) {
        (Some(v), None) => v,
        (None, Some(c)) => space.vector(&c),
        _ => return Err("give exactly one of `vector`, `codes`".into()),
    };
    query(space, &v, k).map_err(|e| e.to_string())
}

/// Outcomes kept for writers to collect (older ones are pruned).
const KEEP_OUTCOMES: usize = 100_000;

/// Where a replicated gallery lives.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GalleryUrl {
    /// `nats://HOST:PORT` of each server.
    pub servers: Vec<String>,
    /// The gallery's name (stream `SCANTAG_GALLERY_<NAME>`).
    pub name: String,
}

impl GalleryUrl {
    /// Parses `nats://HOST:PORT[,HOST:PORT…]/NAME`; `None` when `s` is not
    /// a `nats://` URL (a gallery file).
    ///
    /// # Errors
    /// A `nats://` URL without a name, or a name that is not letters,
    /// digits, `_` and `-`.
    pub fn parse(s: &str) -> Option<Result<GalleryUrl>> {
        let rest = s.strip_prefix("nats://")?;
        let bad = |m: &str| Some(Err(Error::invalid("gallery", format!("`{s}`: {m}"))));
        let Some((hosts, name)) = rest.rsplit_once('/') else {
            return bad("expected nats://HOST:PORT[,HOST:PORT…]/NAME");
        };
        if name.is_empty()
            || !name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return bad("the gallery name must be letters, digits, `_` and `-`");
        }
        let servers: Vec<String> = hosts
            .split(',')
            .map(|h| format!("nats://{}", h.trim()))
            .collect();
        if hosts.trim().is_empty() || servers.iter().any(|h| h.len() <= "nats://".len()) {
            return bad("expected nats://HOST:PORT[,HOST:PORT…]/NAME");
        }
        Some(Ok(GalleryUrl {
            servers,
            name: name.to_string(),
        }))
    }

    /// The stream's name.
    pub fn stream(&self) -> String {
        format!("SCANTAG_GALLERY_{}", self.name)
    }

    /// The stream's one subject.
    pub fn subject(&self) -> String {
        format!("scantag.gallery.{}", self.name)
    }
}

/// What applying one message did: `Err` with the reason it was refused.
type Outcome = std::result::Result<(), String>;

/// The replica's side of the stream.
pub struct GalleryLog {
    url: GalleryUrl,
    js: async_nats::jetstream::Context,
    applied: tokio::sync::watch::Receiver<u64>,
    outcomes: Arc<Mutex<BTreeMap<u64, Outcome>>>,
    rt: tokio::runtime::Handle,
    /// False once the follower has stopped (the stream is gone): the
    /// replica no longer sees other replicas' writes (`/v1/health` says so).
    following: Arc<std::sync::atomic::AtomicBool>,
    /// How long a write waits for the acknowledgement and its own apply.
    pub write_timeout: Duration,
}

impl GalleryLog {
    /// Connects, creates the stream when absent (`replicas` copies, file
    /// storage), and starts following it from the first message: `apply`
    /// gets every op in stream order (on the runtime's threads; it must not
    /// block for long). Returns once everything stored at start is applied.
    ///
    /// # Errors
    /// No server reachable within `timeout`, a stream that cannot be
    /// created, or a replay that does not finish within `timeout`.
    pub async fn open(
        url: GalleryUrl,
        replicas: usize,
        timeout: Duration,
        apply: impl Fn(&Op) -> Outcome + Send + Sync + 'static,
        query: impl QueryFn + 'static,
    ) -> Result<GalleryLog> {
        let nats = |what: &str, e: &dyn std::fmt::Display| {
            Error::invalid("gallery", format!("nats {:?}: {what}: {e}", url.servers))
        };
        let client = tokio::time::timeout(
            timeout,
            async_nats::ConnectOptions::new()
                .retry_on_initial_connect()
                .connect(url.servers.clone()),
        )
        .await
        .map_err(|e| nats("connecting", &e))?
        .map_err(|e| nats("connecting", &e))?;
        let mut js = async_nats::jetstream::new(client.clone());
        js.set_timeout(Duration::from_secs(5));
        // A cluster that has just started elects its JetStream leaders
        // first, and one that lost a node re-elects them: retry the
        // setup until `timeout`.
        let deadline = tokio::time::Instant::now() + timeout;
        let (last, mut messages) = loop {
            let setup = async {
                let mut stream = js
                    .get_or_create_stream(async_nats::jetstream::stream::Config {
                        name: url.stream(),
                        subjects: vec![url.subject()],
                        num_replicas: replicas,
                        ..Default::default()
                    })
                    .await
                    .map_err(|e| format!("the gallery stream: {e}"))?;
                let last = stream
                    .info()
                    .await
                    .map_err(|e| format!("the gallery stream: {e}"))?
                    .state
                    .last_sequence;
                let consumer = stream
                    .create_consumer(async_nats::jetstream::consumer::push::OrderedConfig {
                        deliver_subject: client.new_inbox(),
                        filter_subject: url.subject(),
                        ..Default::default()
                    })
                    .await
                    .map_err(|e| format!("following the stream: {e}"))?;
                let messages = consumer
                    .messages()
                    .await
                    .map_err(|e| format!("following the stream: {e}"))?;
                Ok::<_, String>((last, messages))
            };
            match setup.await {
                Ok(r) => break r,
                Err(e) if tokio::time::Instant::now() < deadline => {
                    tracing::debug!(error = %e, "gallery stream not ready; retrying");
                    tokio::time::sleep(Duration::from_millis(250)).await;
                }
                Err(e) => return Err(nats("setting up", &e)),
            }
        };
        let (tx, applied) = tokio::sync::watch::channel(0u64);
        let outcomes = Arc::new(Mutex::new(BTreeMap::new()));
        let kept = outcomes.clone();
        let name = url.name.clone();
        let following = Arc::new(std::sync::atomic::AtomicBool::new(true));
        let still = following.clone();
        tokio::spawn(async move {
            while let Some(m) = messages.next().await {
                let m = match m {
                    Ok(m) => m,
                    Err(e) => {
                        // The ordered consumer resumes after this by itself.
                        tracing::warn!(gallery = %name, error = %e, "gallery stream interrupted");
                        continue;
                    }
                };
                let Ok(seq) = m.info().map(|i| i.stream_sequence) else {
                    continue;
                };
                let outcome = match serde_json::from_slice::<Op>(&m.payload) {
                    Ok(op) => apply(&op),
                    Err(e) => {
                        tracing::error!(gallery = %name, seq, error = %e, "skipping a gallery message that is not an op");
                        Err(format!("message {seq} is not a gallery op: {e}"))
                    }
                };
                if let Ok(mut k) = kept.lock() {
                    k.insert(seq, outcome);
                    if k.len() > KEEP_OUTCOMES {
                        let cut = seq.saturating_sub(KEEP_OUTCOMES as u64 / 2);
                        *k = k.split_off(&cut);
                    }
                }
                let _ = tx.send(seq);
            }
            still.store(false, std::sync::atomic::Ordering::Relaxed);
            tracing::error!(gallery = %name, "gallery stream ended: no longer following");
        });
        let replica_id = format!("{:08x}", rand::random::<u32>());
        let mut requests = client
            .queue_subscribe(format!("scantag.query.{}", url.name), QUERY_GROUP.into())
            .await
            .map_err(|e| nats("subscribing to queries", &e))?;
        let (qc, qa, qid) = (client.clone(), applied.clone(), replica_id.clone());
        tokio::spawn(async move {
            while let Some(m) = requests.next().await {
                let Some(reply_to) = m.reply else { continue };
                let (matches, error) = match answer(&m.payload, &query) {
                    Ok(v) => (v, None),
                    Err(e) => (Vec::new(), Some(e)),
                };
                let reply = QueryReply {
                    matches,
                    replica: qid.clone(),
                    applied: *qa.borrow(),
                    error,
                };
                let body = serde_json::to_vec(&reply).unwrap_or_default();
                if let Err(e) = qc.publish(reply_to, body.into()).await {
                    tracing::warn!(error = %e, "could not send a query reply");
                }
            }
        });
        tracing::info!(replica = %replica_id, subject = %format!("scantag.query.{}", url.name), "answering NATS queries");
        let log = GalleryLog {
            url,
            js,
            applied,
            outcomes,
            rt: tokio::runtime::Handle::current(),
            following,
            write_timeout: timeout,
        };
        let mut rx = log.applied.clone();
        tokio::time::timeout(timeout, rx.wait_for(|a| *a >= last))
            .await
            .map_err(|_| {
                Error::invalid(
                    "gallery",
                    format!("replaying {} messages took longer than {timeout:?}", last),
                )
            })?
            .map_err(|e| Error::invalid("gallery", e.to_string()))?;
        tracing::info!(gallery = %log.url.name, replayed = last, "gallery stream replayed");
        Ok(log)
    }

    /// The last sequence number applied here.
    pub fn applied(&self) -> u64 {
        *self.applied.borrow()
    }

    /// Whether this replica still follows the stream.
    pub fn following(&self) -> bool {
        self.following.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// The stream's name.
    pub fn stream(&self) -> String {
        self.url.stream()
    }

    /// Publishes `op`, waits until JetStream stored it and this replica
    /// applied it, and returns what applying it did. Call from a blocking
    /// thread (not from the runtime's own tasks).
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] with the reason when the op was refused
    /// when applied (e.g. an id that exists); [`Error::Remote`] naming the
    /// servers when it was not acknowledged (the write may or may not be
    /// stored: retrying it is safe for an add with an explicit id).
    pub fn write(&self, op: &Op) -> Result<()> {
        let payload =
            serde_json::to_vec(op).map_err(|e| Error::invalid("gallery", e.to_string()))?;
        let t = self.write_timeout;
        let seq = self.rt.block_on(async {
            let ack = self
                .js
                .publish(self.url.subject(), payload.into())
                .await
                .map_err(|e| e.to_string())?;
            tokio::time::timeout(t, ack)
                .await
                .map_err(|_| format!("no acknowledgement within {t:?}"))?
                .map(|a| a.sequence)
                .map_err(|e| e.to_string())
        });
        let seq = seq.map_err(|e| Error::Remote {
            url: self.url.servers.join(","),
            message: format!("gallery write not acknowledged (it may or may not be stored): {e}"),
        })?;
        let mut rx = self.applied.clone();
        self.rt
            .block_on(async { tokio::time::timeout(t, rx.wait_for(|a| *a >= seq)).await })
            .map_err(|_| Error::Remote {
                url: self.url.servers.join(","),
                message: format!("gallery write {seq} stored but not applied here within {t:?}"),
            })?
            .map_err(|e| Error::invalid("gallery", e.to_string()))?;
        let outcome = self
            .outcomes
            .lock()
            .map_err(|_| Error::invalid("gallery", "outcomes lock poisoned"))?
            .remove(&seq);
        match outcome {
            Some(Ok(())) => Ok(()),
            Some(Err(why)) => Err(Error::invalid("entry", why)),
            None => Err(Error::invalid(
                "gallery",
                format!("write {seq} applied, its outcome pruned"),
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gallery_urls_name_servers_and_a_gallery() {
        assert!(GalleryUrl::parse("g.gallery").is_none());
        let u = GalleryUrl::parse("nats://a:4222,b:4223/site_1")
            .unwrap()
            .unwrap();
        assert_eq!(u.servers, ["nats://a:4222", "nats://b:4223"]);
        assert_eq!(
            (u.stream().as_str(), u.subject().as_str()),
            ("SCANTAG_GALLERY_site_1", "scantag.gallery.site_1")
        );
        for bad in [
            "nats://a:4222",
            "nats://a:4222/",
            "nats:///x",
            "nats://a:1/x.y",
        ] {
            assert!(GalleryUrl::parse(bad).unwrap().is_err(), "{bad}");
        }
    }
}

//! The `nats` sink (#17): every tag published to a NATS JetStream stream
//! and kept until the server has acknowledged storing it.
//!
//! The pipeline's sink stage is synchronous; the NATS client (async-nats,
//! the official one) runs on a small tokio runtime on a thread of its own.
//! Between them sits a bounded buffer: [`NatsSink::write`] appends, the
//! publisher takes the oldest tag into its one in-flight slot, sends it and
//! keeps it until the server acknowledges it — one tag in flight, so the
//! stream holds the tags in the order they were written, and a dropped tag
//! is never one the server may already have stored. While the server is unreachable the publisher
//! retries the same tag (async-nats reconnects by itself); a full buffer
//! drops its oldest tag in live pipelines (counted: [`Sink::dropped`]) and
//! makes a replay wait (backpressure, up to `block_timeout_ms`).
//!
//! A retry after a lost acknowledgement could store a tag twice; every
//! message carries `Nats-Msg-Id: <site>.<sensor>.<seq>.<stamp_ns>`, which
//! JetStream de-duplicates within its duplicate window (2 minutes by
//! default), so a reconnect stores each tag once.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use super::config::NatsSinkConfig;
use super::envelope::Capture;
use super::sink::{Recovery, Sink, Written};
use super::tag::Tag;
use crate::{Error, Result};

/// One tag waiting for the server.
#[derive(Debug, Clone)]
struct Pending {
    subject: String,
    msg_id: String,
    payload: bytes::Bytes,
}

/// The tags not yet acknowledged: waiting, and the one being sent.
#[derive(Debug, Default)]
struct Buffer {
    queue: VecDeque<Pending>,
    in_flight: Option<Pending>,
}

impl Buffer {
    fn is_empty(&self) -> bool {
        self.queue.is_empty() && self.in_flight.is_none()
    }
    fn len(&self) -> usize {
        self.queue.len() + usize::from(self.in_flight.is_some())
    }
}

/// The buffer and the counters both sides share.
#[derive(Debug, Default)]
struct Shared {
    buffer: Mutex<Buffer>,
    /// Signalled when a tag leaves the queue (room for a waiting writer,
    /// progress for a flush).
    room: Condvar,
    /// Woken when a tag arrives (or the sink closes).
    arrived: tokio::sync::Notify,
    closing: AtomicBool,
    dropped: AtomicU64,
    acked: AtomicU64,
    duplicates: AtomicU64,
}

impl Shared {
    fn buffer(&self) -> MutexGuard<'_, Buffer> {
        // A panic while holding the lock cannot leave the buffer invalid.
        self.buffer.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// A sensor id as one NATS subject token.
pub fn subject_token(s: &str) -> String {
    let t: String = s
        .chars()
        .map(|c| {
            if c == '.' || c == '*' || c == '>' || c.is_whitespace() {
                '_'
            } else {
                c
            }
        })
        .collect();
    if t.is_empty() {
        "_".into()
    } else {
        t
    }
}

/// The stream subjects that cover `subject`: each placeholder a wildcard.
pub fn stream_subject(subject: &str) -> String {
    subject.replace("{site}", "*").replace("{sensor}", "*")
}

/// The sink: the writer's side of the buffer and the publisher thread.
pub struct NatsSink {
    cfg: NatsSinkConfig,
    shared: Arc<Shared>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl NatsSink {
    /// Starts the publisher; connecting happens in the background (a
    /// server that is down at start is retried, tags buffer meanwhile).
    ///
    /// # Errors
    /// When the runtime or its thread cannot be started.
    pub fn open(cfg: &NatsSinkConfig) -> Result<NatsSink> {
        let shared = Arc::new(Shared::default());
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| Error::invalid("sink", format!("nats: starting its runtime: {e}")))?;
        let (c, s) = (cfg.clone(), shared.clone());
        let thread = std::thread::Builder::new()
            .name("nats-sink".into())
            .spawn(move || rt.block_on(publish_loop(c, s)))
            .map_err(|e| Error::invalid("sink", format!("nats: starting its thread: {e}")))?;
        Ok(NatsSink {
            cfg: cfg.clone(),
            shared,
            thread: Some(thread),
        })
    }

    /// Tags the server has acknowledged so far (duplicates included).
    pub fn acknowledged(&self) -> u64 {
        self.shared.acked.load(Ordering::Relaxed)
    }

    fn pending(&self, tag: &Tag) -> Pending {
        let sensor = subject_token(&tag.sensor);
        Pending {
            subject: self
                .cfg
                .subject
                .replace("{site}", &self.cfg.site)
                .replace("{sensor}", &sensor),
            msg_id: format!("{}.{sensor}.{}.{}", self.cfg.site, tag.seq, tag.stamp_ns),
            payload: tag.to_json(true).into_bytes().into(),
        }
    }
}

impl Sink for NatsSink {
    fn write(&mut self, tag: &Tag, _: &Capture) -> Result<Written> {
        let p = self.pending(tag);
        let mut q = self.shared.buffer();
        // `buffer` tags wait; the one in flight is not among them.
        if q.queue.len() >= self.cfg.buffer {
            if self.cfg.drop_oldest {
                q.queue.pop_front();
                let n = self.shared.dropped.fetch_add(1, Ordering::Relaxed) + 1;
                if n.is_power_of_two() {
                    tracing::warn!(
                        dropped = n,
                        buffer = self.cfg.buffer,
                        "nats sink: buffer full, oldest tag dropped"
                    );
                }
            } else {
                let deadline = Instant::now() + Duration::from_millis(self.cfg.block_timeout_ms);
                while q.queue.len() >= self.cfg.buffer {
                    let left = deadline.saturating_duration_since(Instant::now());
                    if left.is_zero() {
                        return Err(Error::invalid(
                            "sink",
                            format!(
                                "nats {}: {} tags unacknowledged for {} ms (server unreachable?)",
                                self.cfg.url,
                                q.len(),
                                self.cfg.block_timeout_ms
                            ),
                        ));
                    }
                    q = self
                        .shared
                        .room
                        .wait_timeout(q, left)
                        .map(|(g, _)| g)
                        .unwrap_or_else(|p| p.into_inner().0);
                }
            }
        }
        q.queue.push_back(p);
        drop(q);
        self.shared.arrived.notify_one();
        Ok(Written::Stored)
    }

    fn recovery(&self) -> Recovery {
        // The buffer and the client's reconnects are the recovery: keep it.
        Recovery::Retry
    }

    fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }

    fn flush(&mut self) -> Result<()> {
        let deadline = Instant::now() + Duration::from_millis(self.cfg.flush_timeout_ms);
        let mut q = self.shared.buffer();
        while !q.is_empty() {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                // The waiting tags are certainly lost (counted); the one in
                // flight may yet have been stored, so it is named, not
                // counted.
                let n = q.queue.len() as u64;
                q.queue.clear();
                self.shared.dropped.fetch_add(n, Ordering::Relaxed);
                let unsure = if q.in_flight.is_some() {
                    " and 1 in flight, unacknowledged (it may be stored)"
                } else {
                    ""
                };
                return Err(Error::invalid(
                    "sink",
                    format!(
                        "nats {}: within flush_timeout_ms = {}, {n} tags not sent (counted as dropped){unsure}",
                        self.cfg.url, self.cfg.flush_timeout_ms
                    ),
                ));
            }
            q = self
                .shared
                .room
                .wait_timeout(q, left.min(Duration::from_millis(50)))
                .map(|(g, _)| g)
                .unwrap_or_else(|p| p.into_inner().0);
        }
        Ok(())
    }

    fn finish(mut self: Box<Self>) -> Result<()> {
        let flushed = self.flush();
        self.shared.closing.store(true, Ordering::Relaxed);
        self.shared.arrived.notify_one();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        tracing::info!(
            acknowledged = self.shared.acked.load(Ordering::Relaxed),
            duplicates = self.shared.duplicates.load(Ordering::Relaxed),
            dropped = self.shared.dropped.load(Ordering::Relaxed),
            "nats sink closed"
        );
        flushed
    }
}

impl Drop for NatsSink {
    /// Without [`Sink::finish`] (an unwinding pipeline): what is left is
    /// counted as dropped and the publisher told to stop.
    fn drop(&mut self) {
        if self.thread.is_some() {
            let n = {
                let mut q = self.shared.buffer();
                let n = q.queue.len() as u64;
                q.queue.clear();
                n
            };
            self.shared.dropped.fetch_add(n, Ordering::Relaxed);
        }
        self.shared.closing.store(true, Ordering::Relaxed);
        self.shared.arrived.notify_one();
    }
}

/// Connects (retrying), makes sure the stream exists, then publishes the
/// buffer's oldest tag until acknowledged, for as long as the sink is open.
async fn publish_loop(cfg: NatsSinkConfig, shared: Arc<Shared>) {
    let servers: Vec<String> = cfg.url.split(',').map(|u| u.trim().to_string()).collect();
    let client = loop {
        let opts = async_nats::ConnectOptions::new()
            .retry_on_initial_connect()
            .connection_timeout(Duration::from_millis(cfg.ack_timeout_ms))
            .reconnect_delay_callback(|n| Duration::from_millis((50 * (n as u64 + 1)).min(1000)));
        match opts.connect(servers.clone()).await {
            Ok(c) => break c,
            Err(e) => {
                tracing::warn!(error = %e, url = %cfg.url, "nats sink: connect failed; retrying");
                if shared.closing.load(Ordering::Relaxed) {
                    return;
                }
                tokio::time::sleep(Duration::from_millis(500)).await;
            }
        }
    };
    let mut js = async_nats::jetstream::new(client);
    js.set_timeout(Duration::from_millis(cfg.ack_timeout_ms));
    let mut stream_ready = false;
    let mut backoff = Duration::from_millis(20);
    loop {
        if shared.closing.load(Ordering::Relaxed) && shared.buffer().queue.is_empty() {
            return;
        }
        if !stream_ready {
            let want = async_nats::jetstream::stream::Config {
                name: cfg.stream.clone(),
                subjects: vec![stream_subject(&cfg.subject)],
                num_replicas: cfg.replicas,
                ..Default::default()
            };
            match js.get_or_create_stream(want).await {
                Ok(_) => stream_ready = true,
                Err(e) => {
                    tracing::warn!(error = %e, stream = %cfg.stream, "nats sink: stream not ready; retrying");
                    if shared.closing.load(Ordering::Relaxed) {
                        return;
                    }
                    tokio::time::sleep(backoff).await;
                    backoff = (backoff * 2).min(Duration::from_secs(1));
                    continue;
                }
            }
        }
        let next = {
            let mut b = shared.buffer();
            if b.in_flight.is_none() {
                b.in_flight = b.queue.pop_front();
            }
            b.in_flight.clone()
        };
        let Some(p) = next else {
            // Nothing to send: wait for a tag (bounded, to see `closing`).
            let _ =
                tokio::time::timeout(Duration::from_millis(100), shared.arrived.notified()).await;
            continue;
        };
        let msg = async_nats::jetstream::message::PublishMessage::build()
            .payload(p.payload.clone())
            .message_id(&p.msg_id);
        let acked = match js.send_publish(p.subject.clone(), msg).await {
            Ok(fut) => fut.await,
            Err(e) => Err(e),
        };
        match acked {
            Ok(ack) => {
                backoff = Duration::from_millis(20);
                shared.acked.fetch_add(1, Ordering::Relaxed);
                if ack.duplicate {
                    shared.duplicates.fetch_add(1, Ordering::Relaxed);
                }
                shared.buffer().in_flight = None;
                shared.room.notify_all();
            }
            Err(e) => {
                tracing::debug!(error = %e, subject = %p.subject, "nats sink: publish not acknowledged; retrying");
                tokio::time::sleep(backoff).await;
                backoff = (backoff * 2).min(Duration::from_millis(500));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sensor_ids_become_one_subject_token_and_placeholders_wildcards() {
        assert_eq!(subject_token("front"), "front");
        assert_eq!(subject_token("booth.a b*>"), "booth_a_b__");
        assert_eq!(subject_token(""), "_");
        assert_eq!(
            stream_subject("scantag.tags.{site}.{sensor}"),
            "scantag.tags.*.*"
        );
        assert_eq!(stream_subject("t.{sensor}.x"), "t.*.x");
    }

    #[test]
    fn the_buffer_counts_the_tag_in_flight_apart_from_the_waiting_ones() {
        let p = |id: &str| Pending {
            subject: "s".into(),
            msg_id: id.into(),
            payload: bytes::Bytes::new(),
        };
        let mut b = Buffer::default();
        assert!(b.is_empty());
        b.queue.push_back(p("a"));
        b.in_flight = b.queue.pop_front();
        assert_eq!((b.len(), b.queue.len(), b.is_empty()), (1, 0, false));
        b.queue.push_back(p("b"));
        assert_eq!(b.len(), 2);
        b.in_flight = None;
        assert_eq!((b.len(), b.is_empty()), (1, false));
    }
}

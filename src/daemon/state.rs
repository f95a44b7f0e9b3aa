//! The daemon's shared state: the encoder, the gallery's published
//! [`Snapshot`] (queries load it without waiting for anyone), and the write
//! path — validate → log to the WAL and fsync → apply → publish — serialised
//! by one mutex so the log order is the apply order. With a replicated
//! gallery (`replica.rs`, feature `nats`) the log is a JetStream stream
//! instead: a write is published, and applied — here as on every replica —
//! when the stream delivers it back. A write costs O(log n)
//! plus the fsync; folding the writes into an indexed segment (a merge:
//! minor into the small recent segment, full into the base) runs on its
//! own thread, and its result is installed under the writer lock in
//! O(pending writes).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use arc_swap::ArcSwap;

use super::metrics::Metrics;
use super::wal::{self, Op, Wal};
use crate::gallery::{store, Dims, Entry, Gallery, Match, Snapshot, Space};
use crate::model::{Codes, TagEncoder};
use crate::{Error, Result};

/// Compact (save the gallery, empty the log) after this many logged
/// writes, or half the gallery's size when that is more (a save writes
/// every entry, so its cost is spread over as many writes).
pub const COMPACT_EVERY: usize = 1000;

/// Everything the handlers share.
pub struct State {
    /// The model.
    pub encoder: TagEncoder,
    core: Arc<Core>,
    /// Gallery file.
    pub gallery_path: PathBuf,
    /// Bearer token required for writes (None: writes are open).
    pub token: Option<String>,
    /// Counters for /metrics.
    pub metrics: Metrics,
    /// Start time.
    pub started: Instant,
    next_id: AtomicU64,
    /// The replicated gallery's stream, when the gallery is one.
    #[cfg(feature = "nats")]
    log: Option<Arc<super::replica::GalleryLog>>,
}

/// What the merge thread shares with the handlers.
struct Core {
    published: ArcSwap<Snapshot>,
    writer: Mutex<Writer>,
    merging: AtomicBool,
}

/// The write side: the gallery and its log (none for a replicated
/// gallery: its stream is the log).
struct Writer {
    gallery: Gallery,
    wal: Option<Wal>,
}

/// The WAL path of a gallery file.
pub fn wal_path(gallery: &Path) -> PathBuf {
    let mut p = gallery.as_os_str().to_owned();
    p.push(".wal");
    PathBuf::from(p)
}

fn apply(g: &mut Gallery, op: &Op) -> Result<()> {
    match op {
        Op::Add { entry } => g.add((**entry).clone()),
        Op::Remove { id } => g
            .remove(id)
            .map(|_| ())
            .ok_or_else(|| Error::invalid("id", format!("no entry `{id}`"))),
    }
}

/// Whether `op` would apply to `g` (checked before it is logged).
fn check(g: &Gallery, op: &Op) -> Result<()> {
    match op {
        Op::Add { entry } => g.check_new(entry),
        Op::Remove { id } if !g.contains(id) => {
            Err(Error::invalid("id", format!("no entry `{id}`")))
        }
        Op::Remove { .. } => Ok(()),
    }
}

fn poisoned(what: &str) -> Error {
    Error::invalid(
        "daemon",
        format!("{what} lock poisoned (a handler panicked)"),
    )
}

impl Core {
    fn lock_writer(&self) -> Result<std::sync::MutexGuard<'_, Writer>> {
        self.writer.lock().map_err(|_| poisoned("writer"))
    }

    fn publish(&self, g: &Gallery) {
        self.published.store(Arc::new(g.snapshot()));
    }

    /// Starts a merge on its own thread when the gallery has enough
    /// pending writes and none is running.
    fn merge_in_background(self: &Arc<Core>, g: &Gallery) {
        if !g.needs_merge() || self.merging.swap(true, Ordering::AcqRel) {
            return;
        }
        let job = g.merge_job();
        let kind = job.kind();
        let core = self.clone();
        let spawned = std::thread::Builder::new()
            .name("gallery-merge".into())
            .spawn(move || {
                let t0 = Instant::now();
                let merged = job.run();
                let built_s = t0.elapsed().as_secs_f64();
                match core.lock_writer() {
                    Ok(mut w) => {
                        let installed = w.gallery.install(merged);
                        core.publish(&w.gallery);
                        tracing::debug!(
                            ?kind,
                            entries = w.gallery.len(),
                            built_s,
                            installed,
                            pending = w.gallery.pending(),
                            "gallery merge"
                        );
                    }
                    Err(e) => tracing::error!(error = %e, "gallery merge dropped"),
                }
                core.merging.store(false, Ordering::Release);
            });
        if let Err(e) = spawned {
            tracing::warn!(error = %e, "cannot start a merge thread; writes stay pending");
            self.merging.store(false, Ordering::Release);
        }
    }
}

impl State {
    fn lock_writer(&self) -> Result<std::sync::MutexGuard<'_, Writer>> {
        self.core.lock_writer()
    }

    /// The gallery as of the last acknowledged write.
    pub fn snapshot(&self) -> Arc<Snapshot> {
        self.core.published.load_full()
    }

    /// Loads the gallery (or starts an empty one for the model's codes),
    /// replays its WAL, compacts, and opens the log for writes.
    ///
    /// # Errors
    /// A damaged gallery file, a gallery made for other code sizes, or I/O.
    pub fn open(encoder: TagEncoder, gallery_path: &Path, token: Option<String>) -> Result<State> {
        let dims = Dims::of_model(&encoder.arch());
        let mut g = if gallery_path.exists() {
            store::load(gallery_path)?
        } else {
            Gallery::for_encoder(&encoder)?
        };
        if g.dims() != dims {
            return Err(Error::invalid(
                "gallery",
                format!(
                    "{} holds codes of sizes {:?}, the model makes {:?}",
                    gallery_path.display(),
                    g.dims(),
                    dims
                ),
            ));
        }
        // Codes of another model of these sizes would be answered silently.
        g.check_encoder(gallery_path, &encoder)?;
        let wp = wal_path(gallery_path);
        let r = wal::replay(&wp)?;
        if let Some(d) = &r.damage {
            tracing::warn!(wal = %wp.display(), dropped_bytes = r.dropped_bytes, damage = %d, "cut the log's torn tail (an unacknowledged write)");
        }
        for s in &r.skipped {
            tracing::error!(wal = %wp.display(), record = %s, "skipped a damaged log record; the records after it are replayed");
        }
        for op in &r.ops {
            // A record that no longer applies (e.g. re-adding after an
            // earlier crash between save and clear) is skipped, not fatal.
            if let Err(e) = apply(&mut g, op) {
                tracing::debug!(error = %e, "skipping a log record already in the gallery");
            }
        }
        let mut w = Wal::open(&wp, r.ops.len())?;
        if !r.ops.is_empty() || !gallery_path.exists() {
            store::save(&g, gallery_path)?;
            w.clear()?;
        }
        tracing::info!(entries = g.len(), replayed = r.ops.len(), gallery = %gallery_path.display(), "gallery ready");
        g.build_indexes();
        g.set_auto_merge(false);
        let n = g.len() as u64;
        let core = Core {
            published: ArcSwap::from_pointee(g.snapshot()),
            writer: Mutex::new(Writer {
                gallery: g,
                wal: Some(w),
            }),
            merging: AtomicBool::new(false),
        };
        Ok(State {
            encoder,
            core: Arc::new(core),
            gallery_path: gallery_path.to_path_buf(),
            token,
            metrics: Metrics::default(),
            started: Instant::now(),
            next_id: AtomicU64::new(n),
            #[cfg(feature = "nats")]
            log: None,
        })
    }

    /// A replicated gallery (`replica.rs`): an empty gallery for the
    /// model's codes, filled by replaying the stream, then following it.
    /// Call on the runtime that will serve.
    ///
    /// # Errors
    /// As [`super::replica::GalleryLog::open`].
    #[cfg(feature = "nats")]
    pub async fn open_replicated(
        encoder: TagEncoder,
        url: super::replica::GalleryUrl,
        replicas: usize,
        token: Option<String>,
    ) -> Result<State> {
        let mut g = Gallery::for_encoder(&encoder)?;
        g.build_indexes();
        g.set_auto_merge(false);
        let core = Arc::new(Core {
            published: ArcSwap::from_pointee(g.snapshot()),
            writer: Mutex::new(Writer {
                gallery: g,
                wal: None,
            }),
            merging: AtomicBool::new(false),
        });
        let c = core.clone();
        let apply_op = move |op: &Op| -> std::result::Result<(), String> {
            let mut w = c.lock_writer().map_err(|e| e.to_string())?;
            // `Gallery::add` refuses a taken id itself.
            let r = apply(&mut w.gallery, op);
            if r.is_ok() {
                c.publish(&w.gallery);
                c.merge_in_background(&w.gallery);
            }
            r.map_err(|e| e.to_string())
        };
        let where_ = format!("nats://{}", url.name);
        let q = core.clone();
        let query = move |space: Space, v: &[f32], k: usize| q.published.load().query(space, v, k);
        let log = super::replica::GalleryLog::open(
            url,
            replicas,
            std::time::Duration::from_secs(30),
            apply_op,
            query,
        )
        .await?;
        let n = core.published.load().len();
        tracing::info!(
            entries = n,
            applied = log.applied(),
            "replicated gallery ready"
        );
        Ok(State {
            encoder,
            core,
            gallery_path: PathBuf::from(where_),
            token,
            metrics: Metrics::default(),
            started: Instant::now(),
            next_id: AtomicU64::new(rand::random::<u32>() as u64 * 1_000_000),
            log: Some(Arc::new(log)),
        })
    }

    fn write(&self, op: Op) -> Result<()> {
        #[cfg(feature = "nats")]
        if let Some(log) = &self.log {
            // Checked here first so that a request that cannot apply is
            // refused without a message; the stream's order decides races.
            check(&self.lock_writer()?.gallery, &op)?;
            return log.write(&op);
        }
        let mut guard = self.lock_writer()?;
        let w = &mut *guard;
        // Validate against the current gallery before logging.
        check(&w.gallery, &op)?;
        let wal = w
            .wal
            .as_mut()
            .ok_or_else(|| Error::invalid("daemon", "no log to write to"))?;
        wal.append(&op)?;
        apply(&mut w.gallery, &op)?;
        self.core.publish(&w.gallery);
        if wal.records() >= COMPACT_EVERY.max(w.gallery.len() / 2) {
            store::save(&w.gallery, &self.gallery_path)?;
            wal.clear()?;
        }
        self.core.merge_in_background(&w.gallery);
        Ok(())
    }

    /// Adds an entry (id generated when empty); durable when it returns.
    ///
    /// # Errors
    /// Duplicate id, wrong code sizes, or a failed log write.
    pub fn add(&self, mut entry: Entry) -> Result<String> {
        if entry.id.is_empty() {
            entry.id = format!("e{:08}", self.next_id.fetch_add(1, Ordering::Relaxed));
            while self.snapshot().get(&entry.id).is_some() {
                entry.id = format!("e{:08}", self.next_id.fetch_add(1, Ordering::Relaxed));
            }
        }
        let id = entry.id.clone();
        self.write(Op::Add {
            entry: Box::new(entry),
        })?;
        Ok(id)
    }

    /// Removes an entry; durable when it returns.
    ///
    /// # Errors
    /// No such entry, or a failed log write.
    pub fn remove(&self, id: &str) -> Result<()> {
        self.write(Op::Remove { id: id.to_string() })
    }

    /// An entry by id.
    pub fn get(&self, id: &str) -> Option<Entry> {
        self.snapshot().get(id).cloned()
    }

    /// Nearest entries to a space vector, on the last published snapshot.
    ///
    /// # Errors
    /// Wrong width, non-finite values, k = 0.
    pub fn query(&self, space: Space, v: &[f32], k: usize) -> Result<Vec<Match>> {
        self.snapshot().query(space, v, k)
    }

    /// Encodes a cloud with the model's own preprocessing.
    ///
    /// # Errors
    /// Empty or non-finite clouds.
    pub fn encode(&self, points: Vec<[f32; 3]>, seed: u64) -> Result<Codes> {
        let c = crate::cloud::PointCloud::from_points(points);
        Ok(self.encoder.encode_cloud(&c, seed)?.0)
    }

    /// Saves the gallery and empties the log (shutdown, compaction).
    ///
    /// # Errors
    /// I/O.
    pub fn persist(&self) -> Result<()> {
        let mut guard = self.lock_writer()?;
        let w = &mut *guard;
        // A replicated gallery's stream is its durable form.
        let Some(wal) = w.wal.as_mut() else {
            return Ok(());
        };
        store::save(&w.gallery, &self.gallery_path)?;
        wal.clear()
    }

    /// A replicated gallery's state for `/v1/health`: its stream, the last
    /// sequence applied, whether it still follows (`None` for a file).
    pub fn replication(&self) -> Option<serde_json::Value> {
        #[cfg(feature = "nats")]
        if let Some(log) = &self.log {
            return Some(serde_json::json!({
                "stream": log.stream(),
                "applied": log.applied(),
                "following": log.following(),
            }));
        }
        None
    }

    /// Entries now.
    pub fn len(&self) -> usize {
        self.snapshot().len()
    }

    /// True when the gallery is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

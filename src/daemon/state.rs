//! The daemon's shared state: the encoder, the gallery behind a read-write
//! lock, and the write path (validate → log to the WAL and fsync → apply),
//! serialised by one mutex so the log order is the apply order.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, RwLock};
use std::time::Instant;

use super::metrics::Metrics;
use super::wal::{self, Op, Wal};
use crate::gallery::{store, Dims, Entry, Gallery, Match, Space};
use crate::model::{Codes, Encoder};
use crate::{Error, Result};

/// Compact (save the gallery, empty the log) after this many logged writes.
pub const COMPACT_EVERY: usize = 1000;

/// Everything the handlers share.
pub struct State {
    /// The model.
    pub encoder: Encoder,
    /// The gallery.
    pub gallery: RwLock<Gallery>,
    /// The write path.
    writer: Mutex<Wal>,
    /// Gallery file.
    pub gallery_path: PathBuf,
    /// Bearer token required for writes (None: writes are open).
    pub token: Option<String>,
    /// Counters for /metrics.
    pub metrics: Metrics,
    /// Start time.
    pub started: Instant,
    next_id: AtomicU64,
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

fn poisoned(what: &str) -> Error {
    Error::invalid(
        "daemon",
        format!("{what} lock poisoned (a handler panicked)"),
    )
}

impl State {
    fn lock_writer(&self) -> Result<std::sync::MutexGuard<'_, Wal>> {
        self.writer.lock().map_err(|_| poisoned("writer"))
    }

    fn read_gallery(&self) -> Result<std::sync::RwLockReadGuard<'_, Gallery>> {
        self.gallery.read().map_err(|_| poisoned("gallery"))
    }

    fn write_gallery(&self) -> Result<std::sync::RwLockWriteGuard<'_, Gallery>> {
        self.gallery.write().map_err(|_| poisoned("gallery"))
    }

    /// Loads the gallery (or starts an empty one for the model's codes),
    /// replays its WAL, compacts, and opens the log for writes.
    ///
    /// # Errors
    /// A damaged gallery file, a gallery made for other code sizes, or I/O.
    pub fn open(encoder: Encoder, gallery_path: &Path, token: Option<String>) -> Result<State> {
        let dims = Dims::of_model(&encoder.card.arch);
        let mut g = if gallery_path.exists() {
            store::load(gallery_path)?
        } else {
            Gallery::new(dims)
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
        let n = g.len() as u64;
        Ok(State {
            encoder,
            gallery: RwLock::new(g),
            writer: Mutex::new(w),
            gallery_path: gallery_path.to_path_buf(),
            token,
            metrics: Metrics::default(),
            started: Instant::now(),
            next_id: AtomicU64::new(n),
        })
    }

    fn write(&self, op: Op) -> Result<()> {
        let mut w = self.lock_writer()?;
        {
            // Validate against the current gallery before logging.
            let g = self.read_gallery()?;
            match &op {
                Op::Add { entry } => {
                    if g.contains(&entry.id) {
                        return Err(Error::invalid(
                            "id",
                            format!("an entry `{}` exists", entry.id),
                        ));
                    }
                    g.dims().check(&entry.codes)?;
                    entry.check_limits()?;
                }
                Op::Remove { id } => {
                    if !g.contains(id) {
                        return Err(Error::invalid("id", format!("no entry `{id}`")));
                    }
                }
            }
        }
        w.append(&op)?;
        let mut g = self.write_gallery()?;
        apply(&mut g, &op)?;
        g.build_indexes();
        if w.records() >= COMPACT_EVERY {
            store::save(&g, &self.gallery_path)?;
            w.clear()?;
        }
        Ok(())
    }

    /// Adds an entry (id generated when empty); durable when it returns.
    ///
    /// # Errors
    /// Duplicate id, wrong code sizes, or a failed log write.
    pub fn add(&self, mut entry: Entry) -> Result<String> {
        if entry.id.is_empty() {
            entry.id = format!("e{:08}", self.next_id.fetch_add(1, Ordering::Relaxed));
            while self
                .gallery
                .read()
                .map(|g| g.contains(&entry.id))
                .unwrap_or(false)
            {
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
        let g = self.gallery.read().ok()?;
        g.entries().iter().find(|e| e.id == id).cloned()
    }

    /// Nearest entries to a space vector.
    ///
    /// # Errors
    /// Wrong width, non-finite values, k = 0.
    pub fn query(&self, space: Space, v: &[f32], k: usize) -> Result<Vec<Match>> {
        if let Ok(g) = self.gallery.read() {
            if let Some(r) = g.query_ready(space, v, k) {
                return r;
            }
        }
        let mut g = self.write_gallery()?;
        g.query(space, v, k)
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
        let mut w = self.lock_writer()?;
        let g = self.read_gallery()?;
        store::save(&g, &self.gallery_path)?;
        w.clear()
    }

    /// Entries now.
    pub fn len(&self) -> usize {
        self.gallery.read().map(|g| g.len()).unwrap_or(0)
    }

    /// True when the gallery is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

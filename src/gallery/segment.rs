//! The gallery's two kinds of storage, both immutable once shared:
//!
//! - [`Segment`]: the bulk of the entries, indexed per space
//!   ([`SpaceIndex`]: kd-trees for the small spaces, flat rows for the wide
//!   ones). Built once per merge, off the request path in the daemon.
//! - [`Delta`]: the entries added since the last merge, in chunks of
//!   [`CHUNK`] that are shared between snapshots; an add copies only the
//!   last, partly filled chunk (copy-on-write), so publishing a snapshot
//!   after every write costs O(`CHUNK` + chunks), not O(n).
//!
//! Every entry carries a key: a number given at insertion, increasing, so
//! key order is insertion order and a segment holds every key up to the
//! point it was merged at.

use std::collections::{BinaryHeap, HashMap};
use std::sync::Arc;

use super::hit::dist_sq_within;
use super::index::{Hit, SpaceIndex};
use super::people::SegmentPeople;
use super::{Dims, Entry, Space};

/// Entries per delta chunk.
pub const CHUNK: usize = 64;

/// Indexed, immutable entries in key order.
pub struct Segment {
    pub(super) keys: Vec<u64>,
    pub(super) entries: Vec<Arc<Entry>>,
    pub(super) by_id: HashMap<Arc<str>, usize>,
    indexes: Vec<SpaceIndex>,
    pub(super) people: SegmentPeople,
}

fn space_slot(s: Space) -> usize {
    match s {
        Space::Pose => 0,
        Space::Shape | Space::Person => 1,
        Space::Full => 2,
        Space::Ae => 3,
    }
}

fn push_row(flat: &mut Vec<f32>, space: Space, e: &Entry) {
    match space {
        Space::Pose => flat.extend_from_slice(&e.codes.z_e),
        Space::Shape | Space::Person => flat.extend_from_slice(&e.codes.z_i),
        Space::Full => {
            flat.extend_from_slice(&e.codes.z_r);
            flat.extend_from_slice(&e.codes.z_e);
            flat.extend_from_slice(&e.codes.z_i);
        }
        Space::Ae => flat.extend_from_slice(&e.codes.x),
    }
}

impl Segment {
    /// Indexes `items` (in ascending key order; codes already checked
    /// against `dims`).
    pub fn build(dims: Dims, items: Vec<(u64, Arc<Entry>)>) -> Segment {
        let _span = tracing::debug_span!("gallery_segment_build", entries = items.len()).entered();
        let (keys, entries): (Vec<u64>, Vec<Arc<Entry>>) = items.into_iter().unzip();
        debug_assert!(keys.windows(2).all(|w| w[0] < w[1]));
        let by_id = entries
            .iter()
            .enumerate()
            .map(|(row, e)| (Arc::<str>::from(e.id.as_str()), row))
            .collect();
        // The four spaces are independent: build them side by side.
        let indexes = std::thread::scope(|s| {
            let handles: Vec<_> = Space::ALL
                .iter()
                .map(|&space| {
                    let entries = &entries;
                    s.spawn(move || {
                        let dim = dims.of(space);
                        let mut flat = Vec::with_capacity(entries.len() * dim);
                        for e in entries {
                            push_row(&mut flat, space, e);
                        }
                        SpaceIndex::build(dim, flat)
                    })
                })
                .collect();
            handles
                .into_iter()
                .zip(Space::ALL)
                .map(|(h, space)| {
                    // A panic while indexing is a bug; fall back to a flat
                    // scan rather than losing the segment.
                    h.join().unwrap_or_else(|_| {
                        let mut flat = Vec::new();
                        for e in &entries {
                            push_row(&mut flat, space, e);
                        }
                        SpaceIndex::flat_only(dims.of(space), flat)
                    })
                })
                .collect()
        });
        let people = SegmentPeople::build(&entries, dims.z_i);
        Segment {
            keys,
            entries,
            by_id,
            indexes,
            people,
        }
    }

    /// An empty segment.
    pub fn empty(dims: Dims) -> Segment {
        Segment::build(dims, Vec::new())
    }

    /// Entries held (dead ones included).
    pub fn len(&self) -> usize {
        self.keys.len()
    }

    /// The index of a space.
    pub fn index(&self, s: Space) -> &SpaceIndex {
        &self.indexes[space_slot(s)]
    }

    /// Every entry with its key, in key order (dead ones included).
    pub fn keyed(&self) -> impl Iterator<Item = (u64, &Arc<Entry>)> {
        self.keys.iter().copied().zip(self.entries.iter())
    }

    /// Key of the row holding `id`.
    pub fn find(&self, id: &str) -> Option<(u64, &Arc<Entry>)> {
        let row = *self.by_id.get(id)?;
        Some((self.keys[row], &self.entries[row]))
    }
}

/// Up to [`CHUNK`] recent entries with their rows in every space.
#[derive(Clone)]
pub struct Chunk {
    keys: Vec<u64>,
    entries: Vec<Arc<Entry>>,
    rows: [Vec<f32>; 4],
}

/// Entries added since the last merge.
#[derive(Clone, Default)]
pub struct Delta {
    chunks: Vec<Arc<Chunk>>,
    len: usize,
}

impl Delta {
    /// Entries held (dead ones included).
    pub fn len(&self) -> usize {
        self.len
    }

    /// Appends an entry (its key above every key held).
    pub fn push(&mut self, key: u64, e: Arc<Entry>) {
        let need_new = self.chunks.last().is_none_or(|c| c.keys.len() >= CHUNK);
        if need_new {
            self.chunks.push(Arc::new(Chunk {
                keys: Vec::with_capacity(CHUNK),
                entries: Vec::with_capacity(CHUNK),
                rows: Default::default(),
            }));
        }
        let Some(last) = self.chunks.last_mut() else {
            return;
        };
        // Shared with a published snapshot: copies this one chunk.
        let c = Arc::make_mut(last);
        for s in Space::ALL {
            push_row(&mut c.rows[space_slot(s)], s, &e);
        }
        c.keys.push(key);
        c.entries.push(e);
        self.len += 1;
    }

    /// Every entry with its key, in key order.
    pub fn iter(&self) -> impl Iterator<Item = (u64, &Arc<Entry>)> {
        self.chunks
            .iter()
            .flat_map(|c| c.keys.iter().copied().zip(c.entries.iter()))
    }

    /// The entry holding `id` (the newest, should a dead one share it).
    pub fn find(&self, id: &str, live: impl Fn(u64) -> bool) -> Option<(u64, &Arc<Entry>)> {
        self.chunks.iter().rev().find_map(|c| {
            c.keys
                .iter()
                .zip(&c.entries)
                .rev()
                .find(|(k, e)| e.id == id && live(**k))
                .map(|(k, e)| (*k, e))
        })
    }

    /// The `k` nearest live entries in `space`: `(dist², key, entry)`,
    /// nearest first, ties by key.
    pub fn nearest(
        &self,
        space: Space,
        dim: usize,
        q: &[f32],
        k: usize,
        live: impl Fn(u64) -> bool,
    ) -> Vec<(f32, u64, &Arc<Entry>)> {
        if k == 0 || dim == 0 {
            return Vec::new();
        }
        // One bounded max-heap over every chunk, so a chunk's rows are only
        // kept when nearer than the worst of the k kept so far. A hit's row
        // is `chunk · CHUNK + row in chunk`: chunks hold at most CHUNK rows
        // and come in key order, so rows order as keys do (ties by key).
        let mut best: BinaryHeap<Hit> = BinaryHeap::with_capacity(k + 1);
        for (ci, c) in self.chunks.iter().enumerate() {
            let rows = &c.rows[space_slot(space)];
            for (r, row) in rows.chunks_exact(dim).enumerate() {
                let worst = if best.len() == k {
                    best.peek().map_or(f32::INFINITY, |h| h.dist_sq)
                } else {
                    f32::INFINITY
                };
                // Keys ascend, so an equal distance loses the tie.
                let Some(d) = dist_sq_within(row, q, worst) else {
                    continue;
                };
                if !live(c.keys[r]) {
                    continue;
                }
                best.push(Hit {
                    row: ci * CHUNK + r,
                    dist_sq: d,
                });
                if best.len() > k {
                    best.pop();
                }
            }
        }
        best.into_sorted_vec()
            .into_iter()
            .map(|h| {
                let c = &self.chunks[h.row / CHUNK];
                let r = h.row % CHUNK;
                (h.dist_sq, c.keys[r], &c.entries[r])
            })
            .collect()
    }

    /// The entries with keys from `key` on (what a merge of the keys
    /// below `key` left pending).
    pub fn keys_from(&self, key: u64) -> Delta {
        let mut d = Delta::default();
        for c in &self.chunks {
            if c.keys.first().is_some_and(|&k| k >= key) {
                d.len += c.keys.len();
                d.chunks.push(c.clone());
            } else if c.keys.last().is_some_and(|&k| k >= key) {
                for (k, e) in c.keys.iter().zip(&c.entries) {
                    if *k >= key {
                        d.push(*k, e.clone());
                    }
                }
            }
        }
        d
    }
}

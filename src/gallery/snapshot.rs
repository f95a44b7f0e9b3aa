//! A gallery as readers see it: two indexed [`Segment`]s — the base, and
//! the *recent* segment of entries added since the base was built, small
//! and rebuilt often — the [`Delta`] of entries added since the recent
//! segment was built, and the keys removed since the base (dead).
//! Cloning one is cheap (a few `Arc`s and the delta's chunk list), so the
//! daemon publishes a fresh snapshot after every write and queries never
//! wait for a writer. Queries are exact: each segment's index is asked for
//! more neighbours until enough live ones are found, the delta is scanned,
//! and the three lists are merged. Keys order the tiers: every base key is
//! below `recent_from`, every recent key below every delta key.

use std::collections::{HashMap, HashSet};
use std::sync::Arc;

use super::hit::dist_sq;
use super::index::KD_MAX_DIM;
use super::people::{rank, Person};
use super::segment::{Delta, Segment};
use super::{Dims, Entry, Match, Space};
use crate::{Error, Result};

/// An immutable view of a gallery.
#[derive(Clone)]
pub struct Snapshot {
    pub(super) dims: Dims,
    pub(super) base: Arc<Segment>,
    /// Entries added since the base, indexed (keys ≥ `recent_from`).
    pub(super) recent: Arc<Segment>,
    /// The first key not in the base (the base's merge point).
    pub(super) recent_from: u64,
    pub(super) delta: Delta,
    pub(super) dead: Arc<HashSet<u64>>,
    pub(super) live: usize,
}

impl Snapshot {
    pub(super) fn empty(dims: Dims) -> Snapshot {
        Snapshot {
            dims,
            base: Arc::new(Segment::empty(dims)),
            recent: Arc::new(Segment::empty(dims)),
            recent_from: 0,
            delta: Delta::default(),
            dead: Arc::default(),
            live: 0,
        }
    }

    /// Code sizes.
    pub fn dims(&self) -> Dims {
        self.dims
    }

    /// Live entries.
    pub fn len(&self) -> usize {
        self.live
    }

    /// True when no entry is live.
    pub fn is_empty(&self) -> bool {
        self.live == 0
    }

    pub(super) fn is_live(&self, key: u64) -> bool {
        self.dead.is_empty() || !self.dead.contains(&key)
    }

    /// Live entries with their keys, in insertion order.
    pub(super) fn keyed(&self) -> impl Iterator<Item = (u64, &Arc<Entry>)> {
        self.base
            .keyed()
            .chain(self.recent.keyed())
            .chain(self.delta.iter())
            .filter(|(k, _)| self.is_live(*k))
    }

    /// Live entries in insertion order.
    pub fn entries(&self) -> impl Iterator<Item = &Entry> {
        self.keyed().map(|(_, e)| e.as_ref())
    }

    /// The live entry with this id and its key.
    pub(super) fn find(&self, id: &str) -> Option<(u64, &Arc<Entry>)> {
        for seg in [&self.base, &self.recent] {
            if let Some((k, e)) = seg.find(id) {
                if self.is_live(k) {
                    return Some((k, e));
                }
            }
        }
        self.delta.find(id, |k| self.is_live(k))
    }

    /// The live entry with this id.
    pub fn get(&self, id: &str) -> Option<&Entry> {
        self.find(id).map(|(_, e)| e.as_ref())
    }

    /// Whether a space is served by a kd-tree (else a flat scan).
    pub fn uses_kd_tree(&self, s: Space) -> bool {
        (1..=KD_MAX_DIM).contains(&self.dims.of(s))
    }

    /// About how many floats a query in `space` reads: the rows it scans
    /// (the delta, plus the segment where it has no kd-tree) times the
    /// width, and for a kd-tree an allowance for its leaves. Callers use it
    /// to decide where to run the query. A wide space served by a
    /// principal-component kd-tree counts as a full scan: an upper bound
    /// (it takes 11–44 % of a scan's time on real codes, BENCHMARKS.md), so such a
    /// query may leave the executor when it did not have to, never the
    /// other way round.
    pub fn scan_floats(&self, space: Space) -> usize {
        let dim = self.dims.of(space);
        // Exact kd search visits a growing share of the leaves as the
        // width grows (measured, random codes, 1M rows: 5-d 5.6 µs, 12-d
        // 291 µs ≈ 1 % of a 25.6 ms scan): n^(1 − 4/d) rows.
        let seg_rows = |seg: &Segment| {
            let n = seg.len();
            if seg.index(space).uses_kd_tree() {
                (n as f64).powf((1.0 - 4.0 / dim as f64).max(0.0)) as usize
            } else {
                n
            }
        };
        let kd = seg_rows(&self.base) + seg_rows(&self.recent);
        // `person` also reads the tombstones (their labels' sums are
        // corrected) and searches the means, fewer than the entries.
        let dead = if space == Space::Person {
            self.dead.len()
        } else {
            0
        };
        (self.delta.len() + dead + kd).saturating_mul(dim)
    }

    pub(super) fn check_query(&self, space: Space, q: &[f32], k: usize) -> Result<()> {
        let want = self.dims.of(space);
        if q.len() != want {
            return Err(Error::invalid(
                "query",
                format!("{space:?} vectors have {want} values, got {}", q.len()),
            ));
        }
        if q.iter().any(|v| !v.is_finite()) {
            return Err(Error::invalid(
                "query",
                "non-finite value in the query vector",
            ));
        }
        if k == 0 {
            return Err(Error::invalid("k", "k must be at least 1"));
        }
        Ok(())
    }

    /// The `k` nearest live entries to `q` in `space`, nearest first
    /// (exact; which of several equidistant entries make the cut may differ
    /// from a plain scan).
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for a query of the wrong width or with NaN, or `k = 0`.
    pub fn query(&self, space: Space, q: &[f32], k: usize) -> Result<Vec<Match>> {
        self.check_query(space, q, k)?;
        if space == Space::Person {
            return Ok(self
                .people_near(q, k)
                .into_iter()
                .map(|p| Match {
                    id: p.label.clone(),
                    label: p.label,
                    distance: p.dist_sq.max(0.0).sqrt(),
                    metadata: serde_json::json!({ "entries": p.entries }),
                })
                .collect());
        }
        let mut found = self.segment_nearest(&self.base, space, q, k);
        found.extend(self.segment_nearest(&self.recent, space, q, k));
        found.extend(
            self.delta
                .nearest(space, self.dims.of(space), q, k, |key| self.is_live(key)),
        );
        found.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        found.truncate(k);
        Ok(found
            .into_iter()
            .map(|(d, _, e)| Match {
                id: e.id.clone(),
                label: e.label.clone(),
                distance: d.max(0.0).sqrt(),
                metadata: e.metadata.clone(),
            })
            .collect())
    }

    /// The `k` nearest live entries of one segment: `(dist², key, entry)`.
    fn segment_nearest<'a>(
        &self,
        seg: &'a Segment,
        space: Space,
        q: &[f32],
        k: usize,
    ) -> Vec<(f32, u64, &'a Arc<Entry>)> {
        let index = seg.index(space);
        // Ask the segment for more neighbours until k of them are live (or
        // it has no more): removed entries stay in its index until a merge.
        let mut want = k;
        loop {
            let hits = index.nearest(q, want);
            let exhausted = hits.len() < want || want >= index.len();
            let mut found: Vec<(f32, u64, &Arc<Entry>)> = hits
                .iter()
                .map(|h| (h.dist_sq, seg.keys[h.row], &seg.entries[h.row]))
                .filter(|(_, key, _)| self.is_live(*key))
                .collect();
            if found.len() >= k || exhausted {
                found.truncate(k);
                return found;
            }
            want = want.saturating_mul(2).min(index.len());
        }
    }

    /// The `k` people whose live entries' mean `z_I` is nearest to `q`,
    /// nearest first (see [`super::people`]; `q` already checked).
    fn people_near(&self, q: &[f32], k: usize) -> Vec<Person> {
        let dim = self.dims.z_i;
        let seg = &self.base.people;
        // People the pending writes touched: their sums are corrected here.
        let mut touched: HashMap<&str, (Vec<f64>, usize)> = HashMap::new();
        let entry_of = |label| {
            seg.sum_of(label, dim)
                .map_or((vec![0.0; dim], 0), |(s, n)| (s.to_vec(), n))
        };
        // The recent segment's people: its sums added to the base's (it
        // is small, but a person query must not walk its entries).
        let rp = &self.recent.people;
        for (row, label) in rp.labels.iter().enumerate() {
            let t = touched
                .entry(&**label)
                .or_insert_with(|| entry_of(&**label));
            for (s, v) in t.0.iter_mut().zip(&rp.sums[row * dim..(row + 1) * dim]) {
                *s += v;
            }
            t.1 += rp.counts[row];
        }
        for key in self.dead.iter() {
            // A base or recent row, summed above; a delta entry is skipped
            // below as not live.
            let e = if let Ok(row) = self.base.keys.binary_search(key) {
                &self.base.entries[row]
            } else if let Ok(row) = self.recent.keys.binary_search(key) {
                &self.recent.entries[row]
            } else {
                continue;
            };
            let t = touched
                .entry(e.label.as_str())
                .or_insert_with(|| entry_of(e.label.as_str()));
            for (s, v) in t.0.iter_mut().zip(&e.codes.z_i) {
                *s -= f64::from(*v);
            }
            t.1 = t.1.saturating_sub(1);
        }
        for (key, e) in self.delta.iter() {
            let t = touched
                .entry(e.label.as_str())
                .or_insert_with(|| entry_of(e.label.as_str()));
            if self.is_live(key) {
                for (s, v) in t.0.iter_mut().zip(&e.codes.z_i) {
                    *s += f64::from(*v);
                }
                t.1 += 1;
            }
        }
        let mut people: Vec<Person> = touched
            .iter()
            .filter(|(_, (_, n))| *n > 0)
            .map(|(label, (sum, n))| {
                let mean: Vec<f32> = sum.iter().map(|s| (s / *n as f64) as f32).collect();
                Person {
                    label: (*label).to_string(),
                    dist_sq: dist_sq(q, &mean),
                    entries: *n,
                }
            })
            .collect();
        // Every other person from the index of means: at most
        // `touched.len()` of the nearest k + touched are skipped.
        let want = (k + touched.len()).min(seg.len());
        if want > 0 {
            people.extend(seg.means.nearest(q, want).into_iter().filter_map(|h| {
                let label = &seg.labels[h.row];
                (!touched.contains_key(&**label)).then(|| Person {
                    label: label.to_string(),
                    dist_sq: h.dist_sq,
                    entries: seg.counts[h.row],
                })
            }));
        }
        rank(people, k)
    }
}

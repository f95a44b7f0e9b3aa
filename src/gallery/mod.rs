//! The gallery: known shapes with their codes, searched exactly by pose
//! (`z_E`), shape (`z_I`), both (`z`) or the AE code (`X`), and people by
//! the mean `z_I` of their entries (`person`, [`people`]). Writes go to a
//! small delta and tombstones beside an indexed segment (`segment.rs`) and
//! are folded in by merges; readers hold cheap immutable [`Snapshot`]s.
//! The store is one versioned, checksummed file written atomically
//! ([`store`]).

mod hit;
mod index;
mod kd;
mod pca;
pub mod people;
pub mod provenance;
mod segment;
mod snapshot;
pub mod store;
pub mod whiten;

use std::collections::{HashMap, HashSet};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

pub use index::{brute_force, scan_flat, Hit, SpaceIndex, KD_MAX_DIM, PCA_MIN_ROWS};
pub use pca::{PcaIndex, MAX_RESIDUAL_SHARE};
pub use provenance::Provenance;
use segment::Segment;
pub use snapshot::Snapshot;

use crate::model::Codes;
use crate::{Error, Result};

/// A latent space to search.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Space {
    /// Extrinsic pose `z_E`.
    Pose,
    /// Intrinsic shape `z_I`.
    Shape,
    /// The full code `z = (z_R, z_E, z_I)`.
    #[serde(alias = "z")]
    Full,
    /// The AE code `X`.
    #[serde(alias = "x")]
    Ae,
    /// People: labels ranked by the mean `z_I` of their entries
    /// ([`people`]); a match's id is the label.
    Person,
}

impl Space {
    /// The spaces entries are stored and indexed in (`person` is derived
    /// from `shape`).
    pub const ALL: [Space; 4] = [Space::Pose, Space::Shape, Space::Full, Space::Ae];

    /// Parses `pose`, `shape`, `full`, `ae`, `person`.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for another name.
    pub fn parse(s: &str) -> Result<Space> {
        Ok(match s {
            "pose" => Space::Pose,
            "shape" => Space::Shape,
            "full" | "z" => Space::Full,
            "ae" | "x" => Space::Ae,
            "person" => Space::Person,
            other => {
                return Err(Error::invalid(
                    "space",
                    format!("`{other}` (expected pose, shape, full, ae or person)"),
                ))
            }
        })
    }

    /// The space's name in files and tags: `pose`, `shape`, `full`, `ae`,
    /// `person`.
    pub fn name(self) -> &'static str {
        match self {
            Space::Pose => "pose",
            Space::Shape => "shape",
            Space::Full => "full",
            Space::Ae => "ae",
            Space::Person => "person",
        }
    }

    /// The vector of `codes` in this space.
    pub fn vector(self, c: &Codes) -> Vec<f32> {
        match self {
            Space::Pose => c.z_e.clone(),
            Space::Shape | Space::Person => c.z_i.clone(),
            Space::Full => c.z(),
            Space::Ae => c.x.clone(),
        }
    }
}

/// Code sizes every entry of a gallery shares (from the model it was built with).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Dims {
    /// |X|.
    pub x: usize,
    /// |z_R|.
    pub z_r: usize,
    /// |z_E|.
    pub z_e: usize,
    /// |z_I|.
    pub z_i: usize,
}

impl Dims {
    /// The code sizes a model makes.
    pub fn of_model(a: &crate::model::ArchSpec) -> Dims {
        Dims {
            x: a.latent,
            z_r: a.z_r,
            z_e: a.z_e,
            z_i: a.z_i,
        }
    }

    /// Width of a space.
    pub fn of(&self, s: Space) -> usize {
        match s {
            Space::Pose => self.z_e,
            Space::Shape | Space::Person => self.z_i,
            Space::Full => self.z_r + self.z_e + self.z_i,
            Space::Ae => self.x,
        }
    }

    /// Checks a code has these sizes and no NaN.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] naming the field.
    pub fn check(&self, c: &Codes) -> Result<()> {
        for (name, v, want) in [
            ("x", &c.x, self.x),
            ("z_r", &c.z_r, self.z_r),
            ("z_e", &c.z_e, self.z_e),
            ("z_i", &c.z_i, self.z_i),
        ] {
            if v.len() != want {
                return Err(Error::invalid(
                    "codes",
                    format!(
                        "{name} has {} values, the gallery's model has {want}",
                        v.len()
                    ),
                ));
            }
            if v.iter().any(|x| !x.is_finite()) {
                return Err(Error::invalid(
                    "codes",
                    format!("{name} holds a non-finite value"),
                ));
            }
        }
        // log σ² is optional (codes typed by hand leave it out) but, when
        // given, as wide as its mean (#14: any width was accepted).
        for (name, v, want) in [
            ("logvar_r", &c.logvar_r, self.z_r),
            ("logvar_e", &c.logvar_e, self.z_e),
            ("logvar_i", &c.logvar_i, self.z_i),
        ] {
            if !v.is_empty() && v.len() != want {
                return Err(Error::invalid(
                    "codes",
                    format!(
                        "{name} has {} values, the gallery's model has {want} (or leave it empty)",
                        v.len()
                    ),
                ));
            }
            if v.iter().any(|x| !x.is_finite()) {
                return Err(Error::invalid(
                    "codes",
                    format!("{name} holds a non-finite value"),
                ));
            }
        }
        if c.r.iter().any(|x| !x.is_finite()) {
            return Err(Error::invalid("codes", "r holds a non-finite value"));
        }
        Ok(())
    }
}

/// Longest entry id, label or source, bytes.
pub const MAX_NAME_BYTES: usize = 1024;
/// Largest entry metadata, bytes of its stored (re-serialised) JSON.
pub const MAX_METADATA_BYTES: usize = 64 << 10;
/// Deepest nesting of entry metadata (arrays and objects). serde_json reads
/// 128 levels; the WAL record wraps an entry in two more, so the limit sits
/// well below (#14: 126 levels were accepted and then refused on replay).
pub const MAX_METADATA_DEPTH: usize = 32;

fn json_depth(v: &serde_json::Value) -> usize {
    // Iterative: the input may be deep.
    let mut deepest = 0;
    let mut stack = vec![(v, 1usize)];
    while let Some((v, d)) = stack.pop() {
        deepest = deepest.max(d);
        match v {
            serde_json::Value::Array(a) => stack.extend(a.iter().map(|x| (x, d + 1))),
            serde_json::Value::Object(o) => stack.extend(o.values().map(|x| (x, d + 1))),
            _ => {}
        }
    }
    deepest
}

impl Entry {
    /// Checks what every stored entry must satisfy for its record to be
    /// read back: names and metadata within the limits above. Run before a
    /// write is logged or acknowledged.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] naming the field and the limit.
    pub fn check_limits(&self) -> Result<()> {
        for (name, v) in [
            ("id", &self.id),
            ("label", &self.label),
            ("source", &self.source),
        ] {
            if v.len() > MAX_NAME_BYTES {
                return Err(Error::invalid(
                    "entry",
                    format!("`{name}` has {} bytes, at most {MAX_NAME_BYTES}", v.len()),
                ));
            }
        }
        let depth = json_depth(&self.metadata);
        if depth > MAX_METADATA_DEPTH {
            return Err(Error::invalid(
                "metadata",
                format!("nests {depth} levels, at most {MAX_METADATA_DEPTH}"),
            ));
        }
        let bytes = serde_json::to_vec(&self.metadata).map_or(usize::MAX, |b| b.len());
        if bytes > MAX_METADATA_BYTES {
            return Err(Error::invalid(
                "metadata",
                format!("is {bytes} bytes as stored, at most {MAX_METADATA_BYTES}"),
            ));
        }
        Ok(())
    }
}

/// One known shape.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Entry {
    /// Unique id.
    pub id: String,
    /// Label (a person, a part number, a class).
    pub label: String,
    /// Free metadata.
    #[serde(default)]
    pub metadata: serde_json::Value,
    /// Where it came from (file, recording frame, dataset record).
    #[serde(default)]
    pub source: String,
    /// Its codes.
    pub codes: Codes,
}

/// A gallery match.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Match {
    /// Entry id.
    pub id: String,
    /// Entry label.
    pub label: String,
    /// Euclidean distance in the queried space.
    pub distance: f32,
    /// Entry metadata (left out when null).
    #[serde(default, skip_serializing_if = "serde_json::Value::is_null")]
    pub metadata: serde_json::Value,
}

/// Entries and their indexes: the writer's side of a gallery. Writes cost
/// O(log n) — an id map update and an append to the delta (or a tombstone)
/// — and the delta is folded into a freshly indexed segment by a *merge*:
/// inline once the delta is as large as the segment ([`Gallery::add`],
/// amortised O(log n) per write), or off the request path where the owner
/// runs [`MergeJob`]s itself (the daemon, see [`Gallery::set_auto_merge`]).
pub struct Gallery {
    snap: Snapshot,
    ids: HashMap<Arc<str>, u64>,
    next_key: u64,
    auto_merge: bool,
    provenance: Option<Provenance>,
}

/// Entries pending (delta + dead) before [`Gallery::needs_merge`] says a
/// background merge pays: a 32nd of the segment, at least this many.
pub const MIN_MERGE_PENDING: usize = 1024;

/// Unindexed entries (the delta) before a *minor* merge folds them into
/// the recent segment: a quarter of that segment, at least this many. The
/// delta is scanned by every query, so it is kept to a few hundred rows
/// where the base's 32nd would let it grow to 31,250 at 1M (#16: at 22k
/// pending writes the scan, its heaps and sorts took 71 % of the daemon's
/// samples under a lookup load).
pub const MIN_MINOR_DELTA: usize = 256;

/// What a merge folds, and into what.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MergeKind {
    /// Every live entry into a new base segment (the recent one emptied).
    Full,
    /// The recent segment's live entries and the delta into a new recent
    /// segment: O(entries since the base), the base untouched.
    Minor,
}

/// A merge captured from a gallery, to run anywhere ([`MergeJob::run`]) and
/// hand back with [`Gallery::install`].
pub struct MergeJob {
    snap: Snapshot,
    through: u64,
    kind: MergeKind,
}

/// A finished merge.
pub struct Merged {
    base_was: Arc<Segment>,
    recent_was: Arc<Segment>,
    seg: Segment,
    through: u64,
    kind: MergeKind,
    dead_at_start: Arc<HashSet<u64>>,
}

impl MergeJob {
    /// What this job folds.
    pub fn kind(&self) -> MergeKind {
        self.kind
    }

    /// Builds the segment of every entry the job folds that was live when
    /// it was taken.
    pub fn run(self) -> Merged {
        let items: Vec<(u64, Arc<Entry>)> = match self.kind {
            MergeKind::Full => self.snap.keyed().map(|(k, e)| (k, e.clone())).collect(),
            MergeKind::Minor => self
                .snap
                .recent
                .keyed()
                .chain(self.snap.delta.iter())
                .filter(|(k, _)| self.snap.is_live(*k))
                .map(|(k, e)| (k, e.clone()))
                .collect(),
        };
        Merged {
            base_was: self.snap.base.clone(),
            recent_was: self.snap.recent.clone(),
            seg: Segment::build(self.snap.dims, items),
            through: self.through,
            kind: self.kind,
            dead_at_start: self.snap.dead.clone(),
        }
    }
}

/// The checks of [`Gallery::add`] against a set of ids.
fn check_entry(dims: Dims, ids: &HashMap<Arc<str>, u64>, e: &Entry) -> Result<()> {
    if e.id.is_empty() {
        return Err(Error::invalid("id", "entry ids must not be empty"));
    }
    e.check_limits()?;
    if ids.contains_key(e.id.as_str()) {
        return Err(Error::invalid("id", format!("an entry `{}` exists", e.id)));
    }
    dims.check(&e.codes)
}

/// Entries gathered for one index build (a file being loaded, an import),
/// checked as [`Gallery::add`] checks them and indexed once by
/// [`BulkLoad::finish`] straight into the base segment. Adding them one by
/// one would first copy every entry's rows into the delta: at 1M entries
/// of 256-d X, 1.1 GB written and thrown away during a daemon start (#16).
pub struct BulkLoad {
    dims: Dims,
    ids: HashMap<Arc<str>, u64>,
    items: Vec<(u64, Arc<Entry>)>,
    provenance: Option<Provenance>,
}

impl BulkLoad {
    /// Nothing gathered yet, for codes of these sizes.
    pub fn new(dims: Dims) -> BulkLoad {
        BulkLoad {
            dims,
            ids: HashMap::new(),
            items: Vec::new(),
            provenance: None,
        }
    }

    /// Records the encoder the entries came from ([`Gallery::provenance`]).
    pub fn set_provenance(&mut self, p: Option<Provenance>) {
        self.provenance = p;
    }

    /// Code sizes.
    pub fn dims(&self) -> Dims {
        self.dims
    }

    /// Entries gathered.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// True when none are.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Gathers an entry.
    ///
    /// # Errors
    /// As [`Gallery::add`].
    pub fn push(&mut self, e: Entry) -> Result<()> {
        check_entry(self.dims, &self.ids, &e)?;
        let key = self.items.len() as u64;
        self.ids.insert(Arc::from(e.id.as_str()), key);
        self.items.push((key, Arc::new(e)));
        Ok(())
    }

    /// The gallery of the gathered entries, in their order, indexed.
    pub fn finish(self) -> Gallery {
        let n = self.items.len();
        let mut snap = Snapshot::empty(self.dims);
        snap.base = Arc::new(Segment::build(self.dims, self.items));
        snap.recent_from = n as u64;
        snap.live = n;
        Gallery {
            snap,
            ids: self.ids,
            next_key: n as u64,
            auto_merge: true,
            provenance: self.provenance,
        }
    }
}

impl Gallery {
    /// An empty gallery for codes of these sizes.
    pub fn new(dims: Dims) -> Gallery {
        Gallery {
            snap: Snapshot::empty(dims),
            ids: HashMap::new(),
            next_key: 0,
            auto_merge: true,
            provenance: None,
        }
    }

    /// An empty gallery for the codes of `enc`, recording it.
    ///
    /// # Errors
    /// As [`Provenance::of`].
    pub fn for_encoder(enc: &crate::model::TagEncoder) -> Result<Gallery> {
        let mut g = Gallery::new(Dims::of_model(&enc.arch()));
        g.provenance = Some(Provenance::of(enc)?);
        Ok(g)
    }

    /// The encoder the entries came from, when the gallery records it
    /// ([`provenance`]): saved with the gallery and checked by whoever
    /// queries it with codes of their own.
    pub fn provenance(&self) -> Option<&Provenance> {
        self.provenance.as_ref()
    }

    /// Refuses codes of `enc` when the gallery (read from `path`) records
    /// another encoder ([`provenance::check_gallery`]).
    ///
    /// # Errors
    /// As [`provenance::check_gallery`] and [`Provenance::of`].
    pub fn check_encoder(
        &self,
        path: &std::path::Path,
        enc: &crate::model::TagEncoder,
    ) -> Result<()> {
        provenance::check_gallery(path, self.provenance(), &Provenance::of(enc)?)
    }

    /// Sets (or clears) [`Gallery::provenance`].
    pub fn set_provenance(&mut self, p: Option<Provenance>) {
        self.provenance = p;
    }

    /// A gallery of `entries` (in this order), indexed once.
    ///
    /// # Errors
    /// As [`Gallery::add`], for the first entry that fails.
    pub fn from_entries(dims: Dims, entries: impl IntoIterator<Item = Entry>) -> Result<Gallery> {
        let mut bulk = BulkLoad::new(dims);
        for e in entries {
            bulk.push(e)?;
        }
        Ok(bulk.finish())
    }

    /// Code sizes.
    pub fn dims(&self) -> Dims {
        self.snap.dims
    }

    /// Live entries in insertion order.
    pub fn entries(&self) -> impl Iterator<Item = &Entry> {
        self.snap.entries()
    }

    /// Number of entries.
    pub fn len(&self) -> usize {
        self.snap.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.snap.is_empty()
    }

    /// Checks that `e` could be added now, without adding it.
    ///
    /// # Errors
    /// As [`Gallery::add`].
    pub fn check_new(&self, e: &Entry) -> Result<()> {
        check_entry(self.snap.dims, &self.ids, e)
    }

    /// Adds an entry.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for a duplicate id, an empty id, codes
    /// of the wrong size, or an entry over [`Entry::check_limits`].
    pub fn add(&mut self, e: Entry) -> Result<()> {
        self.check_new(&e)?;
        let key = self.next_key;
        self.next_key += 1;
        self.ids.insert(Arc::from(e.id.as_str()), key);
        self.snap.delta.push(key, Arc::new(e));
        self.snap.live += 1;
        self.merge_if_due();
        Ok(())
    }

    /// Removes an entry by id; returns it.
    pub fn remove(&mut self, id: &str) -> Option<Entry> {
        let key = self.ids.remove(id)?;
        let e = self.snap.find(id).map(|(_, e)| Entry::clone(e));
        // Copies the tombstone set when a published snapshot shares it;
        // it holds at most the removes since the last merge.
        Arc::make_mut(&mut self.snap.dead).insert(key);
        self.snap.live -= 1;
        self.merge_if_due();
        e
    }

    fn merge_if_due(&mut self) {
        if self.auto_merge && self.pending() >= MIN_MERGE_PENDING.max(self.snap.base.len()) {
            self.build_indexes();
        }
    }

    /// Whether an id is present.
    pub fn contains(&self, id: &str) -> bool {
        self.ids.contains_key(id)
    }

    /// The entry with this id.
    pub fn get(&self, id: &str) -> Option<&Entry> {
        self.snap.get(id)
    }

    /// Writes not yet folded into the base segment (adds + removes).
    pub fn pending(&self) -> usize {
        self.snap.recent.len() + self.snap.delta.len() + self.snap.dead.len()
    }

    /// Whether a background merge is worth starting ([`Gallery::merge_job`]
    /// then says which): a full one when the writes since the base exceed
    /// a 32nd of it (at least [`MIN_MERGE_PENDING`]), so a merge of n
    /// entries runs once per n/32 writes; a minor one when the unindexed
    /// delta exceeds a quarter of the recent segment (at least
    /// [`MIN_MINOR_DELTA`]), so a query scans at most that many rows and
    /// the recent segment is rebuilt a bounded number of times per full
    /// merge (each 1.25× the last: about five times its final size in all).
    pub fn needs_merge(&self) -> bool {
        self.full_merge_due() || self.minor_merge_due()
    }

    fn full_merge_due(&self) -> bool {
        self.pending() >= MIN_MERGE_PENDING.max(self.snap.base.len() / 32)
    }

    fn minor_merge_due(&self) -> bool {
        self.snap.delta.len() >= MIN_MINOR_DELTA.max(self.snap.recent.len() / 4)
    }

    /// Off: writes never merge inline; the owner runs [`Gallery::merge_job`]
    /// where it likes (the daemon: on its own thread). On (the default):
    /// a write merges inline once the delta is as large as the segment.
    pub fn set_auto_merge(&mut self, on: bool) {
        self.auto_merge = on;
    }

    /// Captures the merge due now: full when [`Gallery::needs_merge`]'s
    /// full condition holds, else minor.
    pub fn merge_job(&self) -> MergeJob {
        let kind = if self.full_merge_due() {
            MergeKind::Full
        } else {
            MergeKind::Minor
        };
        self.merge_job_of(kind)
    }

    /// Captures a merge of this kind of the gallery as it is now.
    pub fn merge_job_of(&self, kind: MergeKind) -> MergeJob {
        MergeJob {
            snap: self.snap.clone(),
            through: self.next_key,
            kind,
        }
    }

    /// Installs a finished merge: the new segment replaces the old (the
    /// base, or the recent one), writes made since the job was taken stay
    /// pending. Returns false (and changes nothing) for a merge taken
    /// before another was installed.
    pub fn install(&mut self, m: Merged) -> bool {
        if !Arc::ptr_eq(&m.base_was, &self.snap.base)
            || !Arc::ptr_eq(&m.recent_was, &self.snap.recent)
        {
            return false;
        }
        // Tombstones the merge dropped with their entries: all of them
        // for a full merge; for a minor one, those of entries after the
        // base (a base entry stays in the base's index, and dead).
        let recent_from = self.snap.recent_from;
        let dropped = |k: &u64| match m.kind {
            MergeKind::Full => m.dead_at_start.contains(k),
            MergeKind::Minor => *k >= recent_from && m.dead_at_start.contains(k),
        };
        let seg = Arc::new(m.seg);
        match m.kind {
            MergeKind::Full => {
                self.snap.base = seg;
                self.snap.recent = Arc::new(Segment::empty(self.snap.dims));
                self.snap.recent_from = m.through;
            }
            MergeKind::Minor => self.snap.recent = seg,
        }
        self.snap.delta = self.snap.delta.keys_from(m.through);
        if self.snap.dead.iter().any(dropped) {
            let dead: HashSet<u64> = self
                .snap
                .dead
                .iter()
                .filter(|k| !dropped(k))
                .copied()
                .collect();
            self.snap.dead = Arc::new(dead);
        }
        true
    }

    /// Folds every pending write into the indexed segment now.
    pub fn build_indexes(&mut self) {
        if self.pending() == 0 {
            return;
        }
        let m = self.merge_job_of(MergeKind::Full).run();
        self.install(m);
    }

    /// A snapshot for readers (cheap: shares the segment and delta chunks).
    pub fn snapshot(&self) -> Snapshot {
        self.snap.clone()
    }

    /// The `k` nearest entries to `q` in `space`, nearest first (exact).
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for a query of the wrong width or with NaN, or `k = 0`.
    pub fn query(&self, space: Space, q: &[f32], k: usize) -> Result<Vec<Match>> {
        self.snap.query(space, q, k)
    }

    /// Whether a space is served by a kd-tree (else a flat scan).
    pub fn uses_kd_tree(&self, s: Space) -> bool {
        self.snap.uses_kd_tree(s)
    }
}

//! The gallery: known shapes with their codes, searched exactly by pose
//! (`z_E`), shape (`z_I`), both (`z`) or the AE code (`X`). Indexes are
//! rebuilt lazily after changes; the store is one versioned, checksummed
//! file written atomically ([`store`]).

mod index;
pub mod store;

use std::collections::HashMap;

use serde::{Deserialize, Serialize};

pub use index::{brute_force, Hit, SpaceIndex, KD_MAX_DIM};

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
    Full,
    /// The AE code `X`.
    Ae,
}

impl Space {
    /// Every space.
    pub const ALL: [Space; 4] = [Space::Pose, Space::Shape, Space::Full, Space::Ae];

    /// Parses `pose`, `shape`, `full`, `ae`.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for another name.
    pub fn parse(s: &str) -> Result<Space> {
        Ok(match s {
            "pose" => Space::Pose,
            "shape" => Space::Shape,
            "full" | "z" => Space::Full,
            "ae" | "x" => Space::Ae,
            other => {
                return Err(Error::invalid(
                    "space",
                    format!("`{other}` (expected pose, shape, full or ae)"),
                ))
            }
        })
    }

    /// The vector of `codes` in this space.
    pub fn vector(self, c: &Codes) -> Vec<f32> {
        match self {
            Space::Pose => c.z_e.clone(),
            Space::Shape => c.z_i.clone(),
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
            Space::Shape => self.z_i,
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

/// Entries and their indexes.
pub struct Gallery {
    dims: Dims,
    entries: Vec<Entry>,
    by_id: HashMap<String, usize>,
    indexes: HashMap<Space, SpaceIndex>,
}

impl Gallery {
    /// An empty gallery for codes of these sizes.
    pub fn new(dims: Dims) -> Gallery {
        Gallery {
            dims,
            entries: Vec::new(),
            by_id: HashMap::new(),
            indexes: HashMap::new(),
        }
    }

    /// Code sizes.
    pub fn dims(&self) -> Dims {
        self.dims
    }

    /// Entries in insertion order.
    pub fn entries(&self) -> &[Entry] {
        &self.entries
    }

    /// Number of entries.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Adds an entry.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for a duplicate id, an empty id, codes
    /// of the wrong size, or an entry over [`Entry::check_limits`].
    pub fn add(&mut self, e: Entry) -> Result<()> {
        if e.id.is_empty() {
            return Err(Error::invalid("id", "entry ids must not be empty"));
        }
        e.check_limits()?;
        if self.by_id.contains_key(&e.id) {
            return Err(Error::invalid("id", format!("an entry `{}` exists", e.id)));
        }
        self.dims.check(&e.codes)?;
        self.by_id.insert(e.id.clone(), self.entries.len());
        self.entries.push(e);
        self.indexes.clear();
        Ok(())
    }

    /// Removes an entry by id; returns it.
    pub fn remove(&mut self, id: &str) -> Option<Entry> {
        let i = self.by_id.remove(id)?;
        let e = self.entries.remove(i);
        for (k, v) in self.entries.iter().enumerate().skip(i) {
            self.by_id.insert(v.id.clone(), k);
        }
        self.indexes.clear();
        Some(e)
    }

    /// Whether an id is present.
    pub fn contains(&self, id: &str) -> bool {
        self.by_id.contains_key(id)
    }

    /// Builds every index now (queries build them lazily otherwise).
    pub fn build_indexes(&mut self) {
        for s in Space::ALL {
            self.index(s);
        }
    }

    fn index(&mut self, s: Space) -> &SpaceIndex {
        let (dims, entries) = (self.dims, &self.entries);
        self.indexes.entry(s).or_insert_with(|| {
            SpaceIndex::build(
                dims.of(s),
                entries.iter().map(|e| s.vector(&e.codes)).collect(),
            )
        })
    }

    fn check_query(&self, space: Space, q: &[f32], k: usize) -> Result<()> {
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

    fn matches(&self, hits: Vec<Hit>) -> Vec<Match> {
        hits.into_iter()
            .map(|h| {
                let e = &self.entries[h.row];
                Match {
                    id: e.id.clone(),
                    label: e.label.clone(),
                    distance: h.dist_sq.max(0.0).sqrt(),
                    metadata: e.metadata.clone(),
                }
            })
            .collect()
    }

    /// The `k` nearest entries to `q` in `space`, nearest first (exact).
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for a query of the wrong width or with NaN, or `k = 0`.
    pub fn query(&mut self, space: Space, q: &[f32], k: usize) -> Result<Vec<Match>> {
        self.check_query(space, q, k)?;
        let hits = self.index(space).nearest(q, k);
        Ok(self.matches(hits))
    }

    /// As [`Gallery::query`] through a shared reference, when the space's
    /// index is built (`None` otherwise: call `query` or `build_indexes`).
    pub fn query_ready(&self, space: Space, q: &[f32], k: usize) -> Option<Result<Vec<Match>>> {
        if let Err(e) = self.check_query(space, q, k) {
            return Some(Err(e));
        }
        let idx = self.indexes.get(&space)?;
        Some(Ok(self.matches(idx.nearest(q, k))))
    }

    /// Whether a space is served by a kd-tree (else brute force).
    pub fn uses_kd_tree(&mut self, s: Space) -> bool {
        self.index(s).uses_kd_tree()
    }
}

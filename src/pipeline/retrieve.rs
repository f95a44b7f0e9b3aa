//! The retrieve stage: the top-k gallery matches per configured space,
//! and the frame's [`Tag`]. Where it looks: a gallery file loaded into the
//! process (kd-trees built once), a `scantag serve` daemon over HTTP, or
//! the fleet of replicated-gallery daemons over NATS (`fleet_client.rs`).

use std::collections::BTreeMap;
use std::sync::atomic::Ordering;
use std::sync::Arc;

use super::config::{GalleryConfig, GallerySource};
use super::daemon_client::DaemonClient;
use super::envelope::{Encoded, Header, Tagged};
use super::stage::Stage;
use super::stats::{Counters, StageId};
use super::tag::Tag;
use crate::gallery::{store, Gallery, Match, Space};
use crate::model::Codes;
use crate::Result;

/// A gallery to query.
pub enum Retriever {
    /// In process.
    Local(Box<Gallery>),
    /// Remote.
    Daemon(DaemonClient),
    /// The fleet: any replica of a replicated gallery, over NATS.
    #[cfg(feature = "nats")]
    Fleet(Box<super::fleet_client::FleetClient>),
}

impl Retriever {
    /// Opens what the `[gallery]` section names (loads and indexes a file;
    /// a daemon is only contacted on the first query).
    ///
    /// # Errors
    /// A missing or damaged gallery file.
    pub fn open(cfg: &GalleryConfig) -> Result<Retriever> {
        Ok(match &cfg.source {
            GallerySource::File(p) => Retriever::Local(Box::new(store::load(p)?)),
            GallerySource::Daemon { url, timeout_ms } => {
                Retriever::Daemon(DaemonClient::new(url, *timeout_ms, None))
            }
            #[cfg(feature = "nats")]
            GallerySource::Fleet {
                servers,
                name,
                timeout_ms,
            } => Retriever::Fleet(Box::new(super::fleet_client::FleetClient::new(
                servers,
                name,
                *timeout_ms,
            )?)),
            #[cfg(not(feature = "nats"))]
            GallerySource::Fleet { .. } => {
                return Err(crate::Error::invalid(
                    "gallery",
                    "url = \"nats://…\" needs a build with the `nats` feature",
                ))
            }
        })
    }

    /// The `k` nearest entries to `codes` in `space`.
    ///
    /// # Errors
    /// Dimension mismatch (local) or a failed request (daemon).
    pub fn query(&self, space: Space, codes: &Codes, k: usize) -> Result<Vec<Match>> {
        match self {
            Retriever::Local(g) => g.query(space, &space.vector(codes), k),
            Retriever::Daemon(d) => d.query(space, codes, k),
            #[cfg(feature = "nats")]
            Retriever::Fleet(f) => f.query(space, codes, k),
        }
    }
}

/// Looks up every configured space and writes the tag. A failed lookup
/// leaves that space out of the tag (counted in `lookup_failures`) but
/// keeps the tag.
pub struct RetrieveStage {
    retriever: Option<Retriever>,
    spaces: Vec<Space>,
    k: usize,
    counters: Arc<Counters>,
}

impl RetrieveStage {
    /// Without a retriever, tags carry codes and no matches.
    pub fn new(
        retriever: Option<Retriever>,
        spaces: Vec<Space>,
        k: usize,
        counters: Arc<Counters>,
    ) -> RetrieveStage {
        RetrieveStage {
            retriever,
            spaces,
            k,
            counters,
        }
    }

    fn matches(&self, codes: &Codes) -> BTreeMap<String, Vec<Match>> {
        let mut all = BTreeMap::new();
        let Some(r) = &self.retriever else {
            return all;
        };
        for &space in &self.spaces {
            match r.query(space, codes, self.k) {
                Ok(mut m) => {
                    // Tags carry id, label and distance; metadata stays in the gallery.
                    m.iter_mut()
                        .for_each(|x| x.metadata = serde_json::Value::Null);
                    all.insert(space.name().to_string(), m);
                }
                Err(e) => {
                    tracing::warn!(error = %e, ?space, "gallery query failed");
                    self.counters
                        .lookup_failures
                        .fetch_add(1, Ordering::Relaxed);
                }
            }
        }
        all
    }
}

impl Stage for RetrieveStage {
    type In = Encoded;
    type Out = Tagged;
    const ID: StageId = StageId::Retrieve;

    fn process(&mut self, h: &Header, e: Encoded) -> Result<Option<Tagged>> {
        let frame = &e.capture.frame;
        let tag = Tag {
            sensor: h.sensor.clone(),
            seq: h.seq,
            stamp_ns: h.stamp_ns,
            points_in: e.capture.points_in,
            points_out: frame.cloud.len(),
            similarity: Some(e.similarity),
            z_r: e.codes.z_r.clone(),
            z_e: e.codes.z_e.clone(),
            z_i: e.codes.z_i.clone(),
            members: frame.members.clone(),
            matches: self.matches(&e.codes),
            truth_label: frame.truth_label(),
            // The sink stage adds the timing: this stage's own is not known yet.
            timing: None,
            codes: Some(e.codes),
        };
        Ok(Some(Tagged {
            capture: e.capture,
            tag,
        }))
    }
}

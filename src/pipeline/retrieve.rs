//! Where the retrieve stage looks: a gallery file loaded into the process
//! (kd-trees built once), or a `scantag serve` daemon over HTTP.

use super::config::{GalleryConfig, GallerySource};
use super::daemon_client::DaemonClient;
use crate::gallery::{store, Gallery, Match, Space};
use crate::model::Codes;
use crate::Result;

/// A gallery to query.
pub enum Retriever {
    /// In process.
    Local(Box<Gallery>),
    /// Remote.
    Daemon(DaemonClient),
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
        }
    }
}

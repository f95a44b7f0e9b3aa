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
            GallerySource::File(p) => {
                let mut g = store::load(p)?;
                g.build_indexes();
                Retriever::Local(Box::new(g))
            }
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
            // Indexes are built in `open`, so `query_ready` always answers.
            Retriever::Local(g) => g
                .query_ready(space, &space.vector(codes), k)
                .unwrap_or_else(|| Err(crate::Error::invalid("gallery", "index not built"))),
            Retriever::Daemon(d) => d.query(space, codes, k),
        }
    }
}

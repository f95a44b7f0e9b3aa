//! `scantag serve`: the retrieval daemon. HTTP/JSON on loopback by default
//! (tokio + axum), queries by points, codes or vectors in any space, writes
//! guarded by a bearer token and made durable in a write-ahead log before
//! they are acknowledged, graceful shutdown (Ctrl-C / SIGTERM) that drains
//! requests and saves the gallery. API: `docs/daemon-openapi.yaml`.

pub mod api;
pub mod http;
pub mod metrics;
#[cfg(feature = "nats")]
pub mod replica;
pub mod state;
pub mod wal;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use crate::model::TagEncoder;
use crate::{Error, Result};

pub use state::State;

/// How to serve.
#[derive(Debug, Clone)]
pub struct ServeConfig {
    /// Model folder.
    pub model: PathBuf,
    /// A model whose z_E replaces the model's (`--pose-model`).
    pub pose_model: Option<PathBuf>,
    /// Gallery file (created empty when missing; its WAL sits beside it),
    /// or a replicated gallery `nats://HOST:PORT[,…]/NAME` (feature `nats`).
    pub gallery: PathBuf,
    /// Copies JetStream keeps of a replicated gallery's stream it creates.
    pub gallery_replicas: usize,
    /// Listen address (default 127.0.0.1:7878; port 0 picks one).
    pub listen: SocketAddr,
    /// Bearer token for writes (None: writes are open — loopback use).
    pub token: Option<String>,
    /// Largest request body, bytes.
    pub max_body: usize,
    /// Worker threads (0: one per core).
    pub threads: usize,
    /// Connection and request limits.
    pub limits: http::ConnLimits,
}

/// Serves until Ctrl-C or SIGTERM; prints `LISTEN <addr>` on stdout once bound.
///
/// # Errors
/// When the model or gallery cannot be opened, the address cannot be bound,
/// or the final save fails.
pub fn serve(cfg: &ServeConfig) -> Result<()> {
    let encoder = TagEncoder::load(&cfg.model, cfg.pose_model.as_deref())?;
    let mut rt = tokio::runtime::Builder::new_multi_thread();
    if cfg.threads > 0 {
        rt.worker_threads(cfg.threads);
    }
    let rt = rt
        .enable_all()
        .build()
        .map_err(|e| Error::invalid("runtime", e.to_string()))?;
    let state = Arc::new(open_state(&rt, encoder, cfg)?);
    let app = api::router(state.clone(), cfg.max_body, cfg.limits.request_timeout);
    rt.block_on(async {
        let listener = tokio::net::TcpListener::bind(cfg.listen)
            .await
            .map_err(|e| Error::invalid("listen", format!("cannot bind {}: {e}", cfg.listen)))?;
        let addr = listener
            .local_addr()
            .map_err(|e| Error::invalid("listen", e.to_string()))?;
        println!("LISTEN {addr}");
        tracing::info!(%addr, entries = state.len(), "serving");
        http::serve_http(listener, app, cfg.limits, shutdown_signal()).await;
        Ok::<(), Error>(())
    })?;
    state.persist()?;
    tracing::info!(entries = state.len(), gallery = %cfg.gallery.display(), "saved; bye");
    Ok(())
}

/// The gallery file's state, or a replicated gallery's (on `rt`).
fn open_state(
    rt: &tokio::runtime::Runtime,
    encoder: TagEncoder,
    cfg: &ServeConfig,
) -> Result<State> {
    let named = cfg.gallery.to_string_lossy();
    if named.starts_with("nats://") {
        #[cfg(feature = "nats")]
        {
            let url = replica::GalleryUrl::parse(&named)
                .unwrap_or_else(|| Err(Error::invalid("gallery", "not a nats:// URL")))?;
            return rt.block_on(State::open_replicated(
                encoder,
                url,
                cfg.gallery_replicas,
                cfg.token.clone(),
            ));
        }
        #[cfg(not(feature = "nats"))]
        {
            let _ = rt;
            return Err(Error::invalid(
                "gallery",
                format!("{named}: a replicated gallery needs a build with the `nats` feature"),
            ));
        }
    }
    State::open(encoder, &cfg.gallery, cfg.token.clone())
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
    tracing::info!("shutting down: draining requests");
}

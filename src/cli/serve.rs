//! `scantag serve`: the retrieval daemon (feature `daemon`).

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::Args;

/// `scantag serve`.
#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Model folder.
    #[arg(long)]
    pub model: PathBuf,
    /// A second model whose z_E the daemon's codes of posted clouds take
    /// (a pipeline's `[model] pose_path`; X, z_R and z_I stay `--model`'s).
    #[arg(long)]
    pub pose_model: Option<PathBuf>,
    /// Gallery file (created empty when missing; `G.wal` beside it is its
    /// write-ahead log), or a replicated gallery on NATS JetStream,
    /// `nats://HOST:PORT[,HOST:PORT…]/NAME` (docs/fleet.md).
    #[arg(long)]
    pub gallery: PathBuf,
    /// Copies JetStream keeps of a replicated gallery's stream, when this
    /// daemon creates it (3 on a three-node cluster).
    #[arg(long, default_value_t = 1)]
    pub gallery_replicas: usize,
    /// Address to listen on (port 0 picks a free port; printed as `LISTEN addr`).
    #[arg(long, default_value = "127.0.0.1:7878")]
    pub listen: SocketAddr,
    /// Bearer token required for writes (default: $SCANTAG_TOKEN; unset = open writes).
    #[arg(long, env = "SCANTAG_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Largest request body in bytes.
    #[arg(long, default_value_t = 8 << 20)]
    pub max_body: usize,
    /// Worker threads (0: one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Time a client has to send a request's head, ms (slow-header clients
    /// are dropped after it).
    #[arg(long, default_value_t = 10_000)]
    pub header_timeout_ms: u64,
    /// Time one request may take, reading its body included, ms (answered
    /// 408 after it).
    #[arg(long, default_value_t = 30_000)]
    pub request_timeout_ms: u64,
    /// Connections served at once (more wait in the listen backlog).
    #[arg(long, default_value_t = 512)]
    pub max_connections: usize,
}

pub fn run_serve(a: ServeArgs) -> anyhow::Result<()> {
    if !a.listen.ip().is_loopback() && a.token.is_none() {
        tracing::warn!(listen = %a.listen, "listening beyond loopback without a write token");
    }
    scantag::daemon::serve(&scantag::daemon::ServeConfig {
        model: a.model,
        pose_model: a.pose_model,
        gallery: a.gallery,
        gallery_replicas: a.gallery_replicas.clamp(1, 5),
        listen: a.listen,
        token: a.token,
        max_body: a.max_body,
        threads: a.threads,
        limits: scantag::daemon::http::ConnLimits {
            header_timeout: std::time::Duration::from_millis(a.header_timeout_ms.max(1)),
            request_timeout: std::time::Duration::from_millis(a.request_timeout_ms.max(1)),
            max_connections: a.max_connections.max(1),
            ..Default::default()
        },
    })?;
    Ok(())
}

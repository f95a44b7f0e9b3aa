//! Gallery lookups from the fleet (#17): `[gallery] url =
//! "nats://HOST:PORT[,HOST:PORT…]/NAME"` asks whichever replicated-gallery
//! daemon is up (`scantag serve --gallery nats://…/NAME`) over NATS
//! request/reply on `scantag.query.NAME`; the queue group hands each
//! request to one replica (docs/fleet.md). The retrieve stage is
//! synchronous: the client runs on a small tokio runtime of its own and
//! connects on the first query (a fleet that is down at start is retried
//! by the client; a query that gets no answer within the timeout fails,
//! and the tag goes out without that space, counted).

use std::time::Duration;

use crate::gallery::{Match, Space};
use crate::model::Codes;
use crate::{Error, Result};

/// A client of a replicated gallery's query subject.
pub struct FleetClient {
    servers: Vec<String>,
    subject: String,
    timeout: Duration,
    rt: tokio::runtime::Runtime,
    client: std::sync::OnceLock<async_nats::Client>,
}

impl FleetClient {
    /// A client for gallery `name` on `servers` (not yet connected).
    ///
    /// # Errors
    /// When its runtime cannot be started.
    pub fn new(servers: &[String], name: &str, timeout_ms: u64) -> Result<FleetClient> {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| Error::invalid("gallery", format!("nats: starting its runtime: {e}")))?;
        Ok(FleetClient {
            servers: servers.to_vec(),
            subject: format!("scantag.query.{name}"),
            timeout: Duration::from_millis(timeout_ms.max(1)),
            rt,
            client: std::sync::OnceLock::new(),
        })
    }

    fn remote(&self, message: String) -> Error {
        Error::Remote {
            url: format!("{} ({})", self.servers.join(","), self.subject),
            message,
        }
    }

    fn client(&self) -> Result<&async_nats::Client> {
        if let Some(c) = self.client.get() {
            return Ok(c);
        }
        let c = self
            .rt
            .block_on(async {
                tokio::time::timeout(
                    self.timeout,
                    async_nats::ConnectOptions::new()
                        .retry_on_initial_connect()
                        .connect(self.servers.clone()),
                )
                .await
            })
            .map_err(|_| self.remote(format!("no server reachable within {:?}", self.timeout)))?
            .map_err(|e| self.remote(e.to_string()))?;
        Ok(self.client.get_or_init(|| c))
    }

    /// The `k` nearest entries to `codes` in `space`, as one replica
    /// answers them.
    ///
    /// # Errors
    /// [`Error::Remote`]: no replica answered within the timeout, or it
    /// refused the request.
    pub fn query(&self, space: Space, codes: &Codes, k: usize) -> Result<Vec<Match>> {
        let client = self.client()?;
        let body =
            serde_json::json!({"space": space.name(), "k": k, "vector": space.vector(codes)})
                .to_string();
        let reply = self
            .rt
            .block_on(async {
                tokio::time::timeout(
                    self.timeout,
                    client.request(self.subject.clone(), body.into()),
                )
                .await
            })
            .map_err(|_| self.remote(format!("no replica answered within {:?}", self.timeout)))?
            .map_err(|e| self.remote(e.to_string()))?;
        #[derive(serde::Deserialize)]
        struct Reply {
            #[serde(default)]
            matches: Vec<Match>,
            #[serde(default)]
            error: Option<String>,
        }
        let r: Reply = serde_json::from_slice(&reply.payload)
            .map_err(|e| self.remote(format!("unreadable reply: {e}")))?;
        match r.error {
            Some(e) => Err(self.remote(format!("refused: {e}"))),
            None => Ok(r.matches),
        }
    }
}

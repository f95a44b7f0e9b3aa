//! A blocking HTTP client of `scantag serve` for the pipeline: push tagged
//! frames into its gallery, or query it instead of a local gallery file.
//! Plain ureq on the stage's own thread (no async runtime: one request at a
//! time per stage is what a pipeline stage does anyway).

use std::time::Duration;

use serde_json::{json, Value};

use crate::error::{Error, Result};
use crate::gallery::{Match, Space};
use crate::model::Codes;

/// What a push did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pushed {
    /// The entry was added.
    Added,
    /// An entry with this id was already there (a replay pushed twice).
    AlreadyThere,
}

/// A client of one daemon.
#[derive(Clone)]
pub struct DaemonClient {
    agent: ureq::Agent,
    base: String,
    token: Option<String>,
}

impl std::fmt::Debug for DaemonClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DaemonClient")
            .field("base", &self.base)
            .field("token", &self.token.as_ref().map(|_| "<set>"))
            .finish()
    }
}

impl DaemonClient {
    /// A client of the daemon at `base` (`http://host:port`).
    pub fn new(base: &str, timeout_ms: u64, token: Option<String>) -> DaemonClient {
        let agent = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .timeout_global(Some(Duration::from_millis(timeout_ms.max(1))))
            .build()
            .into();
        DaemonClient {
            agent,
            base: base.trim_end_matches('/').to_string(),
            token,
        }
    }

    fn post(&self, path: &str, body: &Value) -> Result<(u16, Value)> {
        let url = format!("{}{path}", self.base);
        let mut req = self.agent.post(&url);
        if let Some(t) = &self.token {
            req = req.header("Authorization", &format!("Bearer {t}"));
        }
        let mut resp = req.send_json(body).map_err(|e| Error::Remote {
            url: url.clone(),
            message: e.to_string(),
        })?;
        let status = resp.status().as_u16();
        let v = resp.body_mut().read_json::<Value>().unwrap_or(Value::Null);
        Ok((status, v))
    }

    fn refused(&self, path: &str, status: u16, v: &Value) -> Error {
        Error::Remote {
            url: format!("{}{path}", self.base),
            message: format!(
                "HTTP {status}: {}",
                v.get("error")
                    .and_then(Value::as_str)
                    .unwrap_or("no message")
            ),
        }
    }

    /// `POST /v1/entries` with codes.
    ///
    /// # Errors
    /// [`Error::Remote`] when the daemon cannot be reached or refuses.
    pub fn push(
        &self,
        id: &str,
        label: &str,
        source: &str,
        metadata: Value,
        codes: &Codes,
    ) -> Result<Pushed> {
        let body = json!({
            "id": id, "label": label, "source": source, "metadata": metadata, "codes": codes,
        });
        match self.post("/v1/entries", &body)? {
            (200..=299, _) => Ok(Pushed::Added),
            (409, _) => Ok(Pushed::AlreadyThere),
            (s, v) => Err(self.refused("/v1/entries", s, &v)),
        }
    }

    /// `POST /v1/query` with codes: the `k` nearest entries in `space`.
    ///
    /// # Errors
    /// [`Error::Remote`] when the daemon cannot be reached, refuses, or
    /// answers something that is not a match list.
    pub fn query(&self, space: Space, codes: &Codes, k: usize) -> Result<Vec<Match>> {
        let body = json!({ "space": space.name(), "k": k, "codes": codes });
        match self.post("/v1/query", &body)? {
            (200..=299, v) => v
                .get("matches")
                .cloned()
                .ok_or_else(|| self.refused("/v1/query", 200, &json!({"error": "no `matches`"})))
                .and_then(|m| {
                    serde_json::from_value::<Vec<Match>>(m).map_err(|e| Error::Remote {
                        url: format!("{}/v1/query", self.base),
                        message: format!("unexpected answer: {e}"),
                    })
                }),
            (s, v) => Err(self.refused("/v1/query", s, &v)),
        }
    }
}

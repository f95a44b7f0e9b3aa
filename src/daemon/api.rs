//! The HTTP API (documented in `docs/daemon-openapi.yaml`): routes, request
//! validation and JSON error bodies. Every 4xx carries `{"error": "..."}`
//! saying what was wrong, including axum's own rejections (bad query
//! strings, oversized bodies, unknown routes): a middleware (`json_errors`)
//! rewrites them.
//! Each request has a deadline (body read included, answered 408);
//! parsing and encoding run on the blocking pool, never on the executor.

use std::sync::Arc;
use std::time::Instant;

use axum::body::Bytes;
use axum::extract::{DefaultBodyLimit, Path, Query, State as AxState};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Deserialize;
use serde_json::{json, Value};

use super::state::State;
use crate::gallery::{Entry, Space};
use crate::model::Codes;

type Shared = Arc<State>;

/// An error response.
#[derive(Debug)]
pub struct ApiError {
    status: StatusCode,
    message: String,
}

impl ApiError {
    fn new(status: StatusCode, message: impl Into<String>) -> ApiError {
        ApiError {
            status,
            message: message.into(),
        }
    }
    fn bad(message: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::BAD_REQUEST, message)
    }
    fn invalid(message: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, message)
    }
}

impl From<crate::Error> for ApiError {
    fn from(e: crate::Error) -> ApiError {
        match e {
            crate::Error::Io { .. } | crate::Error::Model { .. } => {
                tracing::error!(error = %e, "internal error");
                ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string())
            }
            // A replicated gallery's stream did not take the write.
            crate::Error::Remote { .. } => {
                tracing::warn!(error = %e, "write not acknowledged by the gallery stream");
                ApiError::new(StatusCode::SERVICE_UNAVAILABLE, e.to_string())
            }
            other => ApiError::invalid(other.to_string()),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.status, Json(json!({ "error": self.message }))).into_response()
    }
}

/// `POST /v1/query` body (JSON). Exactly one of `points`, `vector`, `codes`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QueryRequest {
    /// pose | shape | full | ae (default full).
    #[serde(default)]
    pub space: Option<String>,
    /// Neighbours (default 5, at most 1000).
    #[serde(default)]
    pub k: Option<usize>,
    /// A point cloud, `[[x, y, z], ...]`, encoded with the model's preprocessing.
    #[serde(default)]
    pub points: Option<Vec<[f32; 3]>>,
    /// A vector in the chosen space.
    #[serde(default)]
    pub vector: Option<Vec<f32>>,
    /// Full codes (as `scantag encode --json` prints them).
    #[serde(default)]
    pub codes: Option<Codes>,
    /// Seed of the resampling when `points` are given (default 0).
    #[serde(default)]
    pub seed: Option<u64>,
}

/// `POST /v1/entries` body. Exactly one of `points`, `codes`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AddRequest {
    /// Id (generated when absent).
    #[serde(default)]
    pub id: Option<String>,
    /// Label.
    pub label: String,
    /// Free metadata.
    #[serde(default)]
    pub metadata: Value,
    /// Where it came from.
    #[serde(default)]
    pub source: Option<String>,
    /// A point cloud to encode.
    #[serde(default)]
    pub points: Option<Vec<[f32; 3]>>,
    /// Codes.
    #[serde(default)]
    pub codes: Option<Codes>,
}

/// Query-string parameters of a PLY-body query.
#[derive(Debug, Deserialize)]
pub struct QueryParams {
    space: Option<String>,
    k: Option<usize>,
    seed: Option<u64>,
}

const MAX_K: usize = 1000;

async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?
}

/// Bodies up to this size are parsed on the executor thread: a thread
/// handoff costs more than parsing a few KiB (#16: with two hand-offs per
/// query, 44 % of the daemon's samples were in the kernel, mostly futex
/// wake/wait and task switches).
const INLINE_PARSE_BYTES: usize = 16 << 10;

/// Searches that read fewer floats than this run on the executor thread
/// (about 100 µs of work at most: a kd-tree query in a few dimensions, a
/// small scan); larger searches go
/// to the blocking pool so they never stall other connections.
const INLINE_SCAN_FLOATS: usize = 1 << 16;

/// Parses a JSON body: inline when small, on the blocking pool otherwise.
async fn parse_json<T: serde::de::DeserializeOwned + Send + 'static>(
    body: Bytes,
) -> Result<T, ApiError> {
    if body.len() <= INLINE_PARSE_BYTES {
        json_body(&body)
    } else {
        blocking(move || json_body(&body)).await
    }
}

fn json_body<T: serde::de::DeserializeOwned>(body: &Bytes) -> Result<T, ApiError> {
    serde_json::from_slice(body).map_err(|e| ApiError::bad(format!("malformed JSON: {e}")))
}

fn check_points(p: &[[f32; 3]]) -> Result<(), ApiError> {
    if p.is_empty() {
        return Err(ApiError::invalid("`points` is empty"));
    }
    if let Some(i) = p.iter().position(|q| !q.iter().all(|v| v.is_finite())) {
        return Err(ApiError::invalid(format!("point {i} is not finite")));
    }
    Ok(())
}

fn check_codes(c: &Codes) -> Result<(), ApiError> {
    let all =
        c.x.iter()
            .chain(&c.z_r)
            .chain(&c.z_e)
            .chain(&c.z_i)
            .chain(&c.r);
    if all.clone().any(|v| !v.is_finite()) {
        return Err(ApiError::invalid("`codes` has a non-finite value"));
    }
    Ok(())
}

fn authorize(st: &State, headers: &HeaderMap) -> Result<(), ApiError> {
    let Some(token) = &st.token else {
        return Ok(());
    };
    let given = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "));
    match given {
        Some(t) if t == token => Ok(()),
        Some(_) => Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "wrong bearer token",
        )),
        None => Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "writes need `Authorization: Bearer <token>`",
        )),
    }
}

async fn encode(st: &Shared, points: Vec<[f32; 3]>, seed: u64) -> Result<Codes, ApiError> {
    let st = st.clone();
    tokio::task::spawn_blocking(move || st.encode(points, seed))
        .await
        .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?
        .map_err(ApiError::from)
}

fn is_ply(headers: &HeaderMap, body: &Bytes) -> bool {
    let ct = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    ct.starts_with("application/x-ply")
        || ct.starts_with("application/octet-stream")
        || body.starts_with(b"ply\n")
        || body.starts_with(b"ply\r\n")
}

async fn query(
    AxState(st): AxState<Shared>,
    Query(params): Query<QueryParams>,
    headers: HeaderMap,
    body: Bytes,
) -> Result<Json<Value>, ApiError> {
    let t0 = Instant::now();
    let (space, k, source) = if is_ply(&headers, &body) {
        let cloud = blocking(move || {
            crate::cloud::ply::parse_cloud(std::path::Path::new("<request body>"), &body)
                .map_err(|e| ApiError::bad(format!("bad PLY body: {e}")))
        })
        .await?;
        (
            params.space,
            params.k,
            Source::Points(cloud.points, params.seed.unwrap_or(0)),
        )
    } else {
        let r: QueryRequest = parse_json(body).await?;
        let src = match (r.points, r.vector, r.codes) {
            (Some(p), None, None) => Source::Points(p, r.seed.unwrap_or(0)),
            (None, Some(v), None) => Source::Vector(v),
            (None, None, Some(c)) => Source::Codes(c),
            _ => {
                return Err(ApiError::invalid(
                    "give exactly one of `points`, `vector`, `codes`",
                ))
            }
        };
        (r.space, r.k, src)
    };
    let space = Space::parse(space.as_deref().unwrap_or("full")).map_err(ApiError::from)?;
    let k = k.unwrap_or(5);
    if k == 0 || k > MAX_K {
        return Err(ApiError::invalid(format!(
            "k must be in 1..={MAX_K}, got {k}"
        )));
    }
    let (vector, codes) = match source {
        Source::Points(p, seed) => {
            check_points(&p)?;
            let c = encode(&st, p, seed).await?;
            (space.vector(&c), Some(c))
        }
        Source::Vector(v) => (v, None),
        Source::Codes(c) => {
            check_codes(&c)?;
            (space.vector(&c), None)
        }
    };
    let snap = st.snapshot();
    let matches = if snap.scan_floats(space) <= INLINE_SCAN_FLOATS {
        snap.query(space, &vector, k)?
    } else {
        // A long scan: off the executor's threads.
        blocking(move || snap.query(space, &vector, k).map_err(ApiError::from)).await?
    };
    st.metrics.query_seconds(t0.elapsed().as_secs_f64());
    Ok(Json(
        json!({ "space": space, "k": k, "matches": matches, "codes": codes }),
    ))
}

enum Source {
    Points(Vec<[f32; 3]>, u64),
    Vector(Vec<f32>),
    Codes(Codes),
}

async fn add_entry(
    AxState(st): AxState<Shared>,
    headers: HeaderMap,
    body: Bytes,
) -> Result<(StatusCode, Json<Value>), ApiError> {
    authorize(&st, &headers)?;
    let r: AddRequest = parse_json(body).await?;
    let codes = match (r.points, r.codes) {
        (Some(p), None) => {
            check_points(&p)?;
            encode(&st, p, 0).await?
        }
        (None, Some(c)) => {
            check_codes(&c)?;
            c
        }
        _ => return Err(ApiError::invalid("give exactly one of `points`, `codes`")),
    };
    if r.label.is_empty() {
        return Err(ApiError::invalid("`label` must not be empty"));
    }
    let entry = Entry {
        id: r.id.unwrap_or_default(),
        label: r.label,
        metadata: r.metadata,
        source: r.source.unwrap_or_else(|| "daemon".into()),
        codes,
    };
    let st2 = st.clone();
    let result = tokio::task::spawn_blocking(move || st2.add(entry))
        .await
        .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?;
    match result {
        Ok(id) => Ok((StatusCode::CREATED, Json(json!({ "id": id })))),
        Err(e) if e.to_string().contains("exists") => {
            Err(ApiError::new(StatusCode::CONFLICT, e.to_string()))
        }
        Err(e) => Err(e.into()),
    }
}

async fn delete_entry(
    AxState(st): AxState<Shared>,
    Path(id): Path<String>,
    headers: HeaderMap,
) -> Result<Json<Value>, ApiError> {
    authorize(&st, &headers)?;
    if st.get(&id).is_none() {
        return Err(ApiError::new(
            StatusCode::NOT_FOUND,
            format!("no entry `{id}`"),
        ));
    }
    let st2 = st.clone();
    let id2 = id.clone();
    tokio::task::spawn_blocking(move || st2.remove(&id2))
        .await
        .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?
        .map_err(|e| match e {
            crate::Error::Remote { .. } => ApiError::from(e),
            other => ApiError::new(StatusCode::NOT_FOUND, other.to_string()),
        })?;
    Ok(Json(json!({ "removed": id })))
}

async fn get_entry(
    AxState(st): AxState<Shared>,
    Path(id): Path<String>,
) -> Result<Json<Entry>, ApiError> {
    st.get(&id)
        .map(Json)
        .ok_or_else(|| ApiError::new(StatusCode::NOT_FOUND, format!("no entry `{id}`")))
}

async fn health(AxState(st): AxState<Shared>) -> Json<Value> {
    let replication = st.replication();
    // A replica that lost its stream still answers, from a gallery that
    // no longer sees the other replicas' writes.
    let following = replication
        .as_ref()
        .is_none_or(|r| r["following"].as_bool().unwrap_or(false));
    let mut h = json!({
        "status": if following { "ok" } else { "degraded" },
        "entries": st.len(),
        "model": st.encoder.dir(),
        "trained": st.encoder.trained(),
        "uptime_s": st.started.elapsed().as_secs_f64(),
    });
    if let Some(p) = st.encoder.pose_dir() {
        h["pose_model"] = json!(p);
    }
    if let Some(r) = replication {
        h["replication"] = r;
    }
    Json(h)
}

async fn metrics(AxState(st): AxState<Shared>) -> impl IntoResponse {
    (
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        st.metrics
            .render(st.len(), st.started.elapsed().as_secs_f64()),
    )
}

async fn count_requests(
    AxState(st): AxState<Shared>,
    req: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    let route = req
        .extensions()
        .get::<axum::extract::MatchedPath>()
        .map(|p| p.as_str().to_string())
        .unwrap_or_else(|| "unmatched".into());
    let resp = next.run(req).await;
    st.metrics.request(&route, resp.status().as_u16());
    resp
}

/// Rewrites a 4xx/5xx response whose body is not JSON (axum's rejections:
/// query strings, body limits, unknown routes and methods) into
/// `{"error": "<its text>"}`, as the OpenAPI document promises.
async fn json_errors(req: axum::extract::Request, next: axum::middleware::Next) -> Response {
    let resp = next.run(req).await;
    let status = resp.status();
    let is_json = resp
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/json"));
    if !(status.is_client_error() || status.is_server_error()) || is_json {
        return resp;
    }
    let text = match axum::body::to_bytes(resp.into_body(), 64 << 10).await {
        Ok(b) if !b.is_empty() => String::from_utf8_lossy(&b).into_owned(),
        _ => status
            .canonical_reason()
            .unwrap_or("request refused")
            .to_string(),
    };
    ApiError::new(status, text).into_response()
}

async fn not_found(uri: axum::http::Uri) -> ApiError {
    ApiError::new(StatusCode::NOT_FOUND, format!("no route `{}`", uri.path()))
}

/// Answers 408 when a request (body read included) takes longer than the
/// router's request timeout.
async fn deadline(
    AxState(limit): AxState<std::time::Duration>,
    req: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    match tokio::time::timeout(limit, next.run(req)).await {
        Ok(r) => r,
        Err(_) => ApiError::new(
            StatusCode::REQUEST_TIMEOUT,
            format!("request not completed within {} ms", limit.as_millis()),
        )
        .into_response(),
    }
}

/// The router over shared state, with a request-body limit of `max_body`
/// bytes and a deadline of `request_timeout` per request (body read
/// included).
pub fn router(state: Shared, max_body: usize, request_timeout: std::time::Duration) -> Router {
    Router::new()
        .route("/v1/query", post(query))
        .route("/v1/entries", post(add_entry))
        .route("/v1/entries/{id}", get(get_entry).delete(delete_entry))
        .route("/v1/health", get(health))
        .route("/metrics", get(metrics))
        .fallback(not_found)
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
            count_requests,
        ))
        .layer(DefaultBodyLimit::max(max_body))
        .layer(axum::middleware::from_fn_with_state(
            request_timeout,
            deadline,
        ))
        .layer(axum::middleware::from_fn(json_errors))
        .with_state(state)
}

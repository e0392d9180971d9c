//! The routes and their handlers. Every answer is JSON, errors included
//! (`{"error": message, "status": code}`), except the panel's files, the downloads and the
//! event stream.

use super::assets::ASSETS;
use super::curves;
use super::logs::LOG_RING;
use super::state::{RECORDING, RESULTS, RunRecord, RunStatus};
use super::{Shared, auth, openapi, sse};
use axum::Json;
use axum::Router;
use axum::body::{Body, Bytes};
use axum::extract::rejection::{BytesRejection, QueryRejection};
use axum::extract::{DefaultBodyLimit, Path, Query, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{MethodRouter, delete, get, post};
use kovacs_run::protocol::AnyProtocol;
use serde::Deserialize;
use std::sync::Arc;

/// The largest request body accepted (a protocol file is a few KiB).
pub const MAX_BODY: usize = 256 * 1024;

type AppState = Arc<Shared>;

/// An error answer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ApiError {
    pub status: StatusCode,
    pub message: String,
}

impl ApiError {
    pub fn new(status: StatusCode, message: impl Into<String>) -> Self {
        ApiError {
            status,
            message: message.into(),
        }
    }

    fn not_found(what: impl Into<String>) -> Self {
        Self::new(StatusCode::NOT_FOUND, what)
    }

    fn no_run(id: &str) -> Self {
        Self::not_found(format!("no run {id}"))
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (
            self.status,
            Json(serde_json::json!({"error": self.message, "status": self.status.as_u16()})),
        )
            .into_response()
    }
}

type ApiResult<T> = Result<T, ApiError>;

/// Routes recorded as they are added, so that the OpenAPI test can compare them.
struct Routes {
    router: Router<AppState>,
    table: Vec<(&'static str, &'static str)>,
}

impl Routes {
    fn add(mut self, method: &'static str, path: &'static str, mr: MethodRouter<AppState>) -> Self {
        self.table.push((method, path));
        self.router = self.router.route(path, mr);
        self
    }
}

fn routes() -> Routes {
    let mut r = Routes {
        router: Router::new(),
        table: Vec::new(),
    };
    for asset in ASSETS {
        let a = *asset;
        r = r.add("get", a.path, get(move || async move { a }));
    }
    r.add("get", "/api/openapi.json", get(openapi_doc))
        .add("get", "/api/status", get(status))
        .add("get", "/api/protocols", get(protocols))
        .add("get", "/api/runs", get(list_runs))
        .add("post", "/api/runs", post(submit))
        .add("get", "/api/runs/{id}", get(get_run))
        .add("delete", "/api/runs/{id}", delete(abort))
        .add("post", "/api/runs/{id}/pause", post(pause))
        .add("post", "/api/runs/{id}/resume", post(resume))
        .add("post", "/api/runs/{id}/abort", post(abort))
        .add("get", "/api/runs/{id}/results.json", get(results))
        .add("get", "/api/runs/{id}/recording.mcap", get(recording))
        .add("get", "/api/runs/{id}/curves", get(run_curves))
        .add("get", "/api/runs/{id}/table", get(table))
        .add("get", "/api/events", get(sse::events))
        .add("get", "/api/logs", get(logs))
}

/// (method, path) of every route, as the router has them.
pub fn route_table() -> Vec<(&'static str, &'static str)> {
    routes().table
}

/// The whole API over `shared`.
pub(super) fn router(shared: AppState) -> Router {
    routes()
        .router
        .fallback(|| async { ApiError::not_found("no such path") })
        .method_not_allowed_fallback(|| async {
            ApiError::new(StatusCode::METHOD_NOT_ALLOWED, "method not allowed here")
        })
        .layer(DefaultBodyLimit::max(MAX_BODY))
        .with_state(shared)
}

fn require_token(shared: &Shared, headers: &HeaderMap) -> ApiResult<()> {
    let header = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok());
    if auth::is_authorized(header, &shared.token) {
        Ok(())
    } else if header.is_none() {
        Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "this endpoint needs the control token: Authorization: Bearer <token>",
        ))
    } else {
        Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "wrong control token",
        ))
    }
}

async fn openapi_doc() -> Json<serde_json::Value> {
    Json(openapi::document())
}

async fn status(State(shared): State<AppState>) -> Json<serde_json::Value> {
    let live = shared.lock().live();
    Json(serde_json::json!({
        "rig": {
            "name": shared.rig.name(),
            "kind": if shared.rig.is_lab() { "lab" } else { "simulated" },
            "instruments": *shared.health.lock().unwrap_or_else(|p| p.into_inner()),
        },
        "live": live,
    }))
}

async fn protocols(State(shared): State<AppState>) -> Json<serde_json::Value> {
    Json(serde_json::Value::Array(
        shared
            .protocols
            .iter()
            .map(|p| {
                serde_json::json!({"name": p.name, "kind": p.protocol.kind().as_str(), "description": p.description})
            })
            .collect(),
    ))
}

async fn list_runs(State(shared): State<AppState>) -> Json<Vec<RunRecord>> {
    Json(shared.lock().list())
}

fn record_of(shared: &Shared, id: &str) -> ApiResult<RunRecord> {
    shared
        .lock()
        .records
        .get(id)
        .cloned()
        .ok_or_else(|| ApiError::no_run(id))
}

async fn get_run(
    State(shared): State<AppState>,
    Path(id): Path<String>,
) -> ApiResult<Json<RunRecord>> {
    record_of(&shared, &id).map(Json)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Submit {
    protocol: Option<String>,
    protocol_toml: Option<String>,
}

fn body_error(rejection: BytesRejection) -> ApiError {
    let status = rejection.status();
    if status == StatusCode::PAYLOAD_TOO_LARGE {
        ApiError::new(
            status,
            format!(
                "the request body is over the limit of {} KiB",
                MAX_BODY / 1024
            ),
        )
    } else {
        ApiError::new(status, format!("cannot read the request body: {rejection}"))
    }
}

async fn submit(
    State(shared): State<AppState>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> ApiResult<(StatusCode, Json<RunRecord>)> {
    require_token(&shared, &headers)?;
    let body = body.map_err(body_error)?;
    let submit: Submit = serde_json::from_slice(&body).map_err(|e| {
        ApiError::new(
            StatusCode::BAD_REQUEST,
            format!(
                "the body must be JSON {{\"protocol\": name}} or {{\"protocol_toml\": text}}: {e}"
            ),
        )
    })?;
    let protocol = match (submit.protocol, submit.protocol_toml) {
        (Some(name), None) => shared
            .protocols
            .iter()
            .find(|p| p.name == name)
            .map(|p| p.protocol.clone())
            .ok_or_else(|| {
                let known: Vec<&str> = shared.protocols.iter().map(|p| p.name.as_str()).collect();
                ApiError::not_found(format!(
                    "no protocol named {name:?}; known protocols: {}",
                    known.join(", ")
                ))
            })?,
        (None, Some(text)) => AnyProtocol::from_toml(&text, "protocol_toml")
            .map_err(|e| ApiError::new(StatusCode::BAD_REQUEST, e.to_string()))?,
        _ => {
            return Err(ApiError::new(
                StatusCode::BAD_REQUEST,
                "give exactly one of \"protocol\" (a name) and \"protocol_toml\" (a protocol file's text)",
            ));
        }
    };
    let record = shared.enqueue(protocol).map_err(|e| {
        ApiError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            format!("cannot queue the run: {e}"),
        )
    })?;
    Ok((StatusCode::CREATED, Json(record)))
}

async fn pause(
    State(shared): State<AppState>,
    headers: HeaderMap,
    Path(id): Path<String>,
) -> ApiResult<Json<RunRecord>> {
    require_token(&shared, &headers)?;
    let record = record_of(&shared, &id)?;
    let runs = shared.lock();
    match &runs.active {
        Some(a) if a.id == id && !a.aborting => {
            if a.progress.pause_requested() {
                return Err(ApiError::new(
                    StatusCode::CONFLICT,
                    format!("run {id} is already pausing or paused"),
                ));
            }
            a.progress.request_pause();
            tracing::info!("run {id}: pause asked for; it stops at the next step boundary");
            Ok(Json(runs.records.get(&id).cloned().unwrap_or(record)))
        }
        _ => Err(ApiError::new(
            StatusCode::CONFLICT,
            format!(
                "run {id} is {}: only a running run can pause",
                status_word(record.status)
            ),
        )),
    }
}

async fn resume(
    State(shared): State<AppState>,
    headers: HeaderMap,
    Path(id): Path<String>,
) -> ApiResult<Json<RunRecord>> {
    require_token(&shared, &headers)?;
    let record = record_of(&shared, &id)?;
    let runs = shared.lock();
    match &runs.active {
        Some(a) if a.id == id && a.progress.pause_requested() && !a.aborting => {
            a.progress.resume();
            tracing::info!("run {id}: resumed");
            Ok(Json(runs.records.get(&id).cloned().unwrap_or(record)))
        }
        _ => Err(ApiError::new(
            StatusCode::CONFLICT,
            format!(
                "run {id} is {}: only a paused or pausing run can resume",
                status_word(record.status)
            ),
        )),
    }
}

fn status_word(s: RunStatus) -> &'static str {
    match s {
        RunStatus::Queued => "queued",
        RunStatus::Running => "running",
        RunStatus::Paused => "paused",
        RunStatus::Finished => "finished",
        RunStatus::Aborted => "aborted",
        RunStatus::Failed => "failed",
        RunStatus::Interrupted => "interrupted",
    }
}

async fn abort(
    State(shared): State<AppState>,
    headers: HeaderMap,
    Path(id): Path<String>,
) -> ApiResult<Json<RunRecord>> {
    require_token(&shared, &headers)?;
    record_of(&shared, &id)?;
    shared.abort(&id).map(Json)
}

fn json_file(bytes: Vec<u8>) -> Response {
    ([(header::CONTENT_TYPE, "application/json")], bytes).into_response()
}

async fn results(State(shared): State<AppState>, Path(id): Path<String>) -> ApiResult<Response> {
    record_of(&shared, &id)?;
    let path = shared.data.file(&id, RESULTS);
    match tokio::fs::read(&path).await {
        Ok(bytes) => Ok(json_file(bytes)),
        Err(_) => Err(ApiError::not_found(format!("run {id} has no results"))),
    }
}

async fn recording(State(shared): State<AppState>, Path(id): Path<String>) -> ApiResult<Response> {
    record_of(&shared, &id)?;
    let path = shared.data.file(&id, RECORDING);
    let file = tokio::fs::File::open(&path)
        .await
        .map_err(|_| ApiError::not_found(format!("run {id} has no recording")))?;
    let len = file.metadata().await.map(|m| m.len()).ok();
    let mut response = Body::from_stream(tokio_util::io::ReaderStream::new(file)).into_response();
    let h = response.headers_mut();
    h.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/octet-stream"),
    );
    if let Some(len) = len {
        h.insert(header::CONTENT_LENGTH, HeaderValue::from(len));
    }
    if let Ok(v) = HeaderValue::from_str(&format!("attachment; filename=\"{id}.mcap\"")) {
        h.insert(header::CONTENT_DISPOSITION, v);
    }
    Ok(response)
}

#[derive(Deserialize)]
struct PointsQuery {
    points: Option<usize>,
}

fn query_error(e: QueryRejection) -> ApiError {
    ApiError::new(
        StatusCode::BAD_REQUEST,
        format!("bad query: {}", e.body_text()),
    )
}

async fn read_results(shared: &Shared, id: &str) -> Option<serde_json::Value> {
    let bytes = tokio::fs::read(shared.data.file(id, RESULTS)).await.ok()?;
    serde_json::from_slice(&bytes).ok()
}

async fn run_curves(
    State(shared): State<AppState>,
    Path(id): Path<String>,
    query: Result<Query<PointsQuery>, QueryRejection>,
) -> ApiResult<Json<curves::Curves>> {
    let Query(q) = query.map_err(query_error)?;
    let points = curves::clamp_points(q.points);
    record_of(&shared, &id)?;
    let progress = shared.lock().progress_of(&id);
    if let Some(p) = progress {
        return Ok(Json(curves::from_progress(&p, points)));
    }
    Ok(Json(match read_results(&shared, &id).await {
        Some(r) => curves::from_results(&r, points),
        None => curves::Curves::default(),
    }))
}

async fn table(
    State(shared): State<AppState>,
    Path(id): Path<String>,
) -> ApiResult<Json<Vec<kovacs_run::progress::KovacsRow>>> {
    record_of(&shared, &id)?;
    let progress = shared.lock().progress_of(&id);
    if let Some(p) = progress {
        return Ok(Json(curves::table_from_progress(&p)));
    }
    Ok(Json(match read_results(&shared, &id).await {
        Some(r) => curves::table_from_results(&r),
        None => Vec::new(),
    }))
}

#[derive(Deserialize)]
struct LogsQuery {
    n: Option<usize>,
}

async fn logs(
    State(shared): State<AppState>,
    query: Result<Query<LogsQuery>, QueryRejection>,
) -> ApiResult<Json<Vec<super::logs::LogLine>>> {
    let Query(q) = query.map_err(query_error)?;
    let n = q.n.unwrap_or(200).clamp(1, LOG_RING);
    Ok(Json(shared.logs.last(n)))
}

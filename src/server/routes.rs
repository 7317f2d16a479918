//! The HTTP API (every route is in openapi/openapi.yaml; a test compares the two).

use std::sync::Arc;
use std::time::Duration;

use crate::store::{self, jobs, scans, JobRow, JobStatus, ScanRow, ScanStatus};
use axum::body::Body;
use axum::extract::{DefaultBodyLimit, Multipart, Path, Query, Request, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json, Router};
use futures_util::StreamExt;
use serde::Deserialize;
use serde_json::{json, Value};
use sha2::{Digest, Sha256};
use tokio::io::AsyncWriteExt;

use super::error::{ApiError, ApiResult, Code};
use super::ids::{JobId, ScanId};
use super::{now_ms, sha256_hex, AppState};

/// The OpenAPI document, embedded.
pub const OPENAPI_YAML: &str = include_str!("../../openapi/openapi.yaml");

/// Most bytes of an upload read and discarded after it was refused mid-body, so that the
/// client reads the refusal; beyond this the connection is closed.
const DRAIN_LIMIT: u64 = 64 << 20;

/// Largest multipart body of POST /v1/jobs (a view-0 mask PNG and parameters).
const JOB_BODY_LIMIT: usize = 64 << 20;

/// The owner of a request: an API key id, or "" when the service has no keys.
#[derive(Clone)]
struct Owner(String);

/// How a route is served: its body limit and timeout.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Group {
    /// Uploads and downloads: stream for as long as they need, no body limit, API-key auth.
    Streaming,
    /// The rest of /v1: request timeout, the job body limit, API-key auth.
    Api,
    /// Health, metrics, the OpenAPI document: request timeout, no auth.
    Open,
}

/// One route: the single source of both the router and the OpenAPI drift test.
struct Route {
    group: Group,
    // Read by the OpenAPI drift test; the router gets the method through `handler`.
    #[cfg_attr(not(test), allow(dead_code))]
    method: &'static str,
    path: &'static str,
    handler: axum::routing::MethodRouter<Arc<AppState>>,
}

fn route<H, T>(group: Group, method: &'static str, path: &'static str, handler: H) -> Route
where
    H: axum::handler::Handler<T, Arc<AppState>>,
    T: 'static,
{
    let m: axum::http::Method = method.to_uppercase().parse().expect("an HTTP method");
    let filter = axum::routing::MethodFilter::try_from(m).expect("a routable method");
    Route { group, method, path, handler: axum::routing::on(filter, handler) }
}

/// Every route the service serves (the OpenAPI document must list exactly these).
fn routes() -> Vec<Route> {
    use Group::*;
    vec![
        route(Streaming, "post", "/v1/scans", upload_scan),
        route(Streaming, "get", "/v1/scans", list_scans),
        route(Streaming, "get", "/v1/jobs/{id}/result.ply", |s, o, p| result_file(s, o, p, "ply")),
        route(Streaming, "get", "/v1/jobs/{id}/result.las", |s, o, p| result_file(s, o, p, "las")),
        route(Streaming, "get", "/v1/jobs/{id}/result.laz", |s, o, p| result_file(s, o, p, "laz")),
        route(Api, "get", "/v1/scans/{id}", get_scan),
        route(Api, "delete", "/v1/scans/{id}", delete_scan),
        route(Api, "get", "/v1/scans/{id}/views", scan_views),
        route(Api, "get", "/v1/scans/{id}/views/{k}/image.png", |s, o, p| view_file(s, o, p, "png")),
        route(Api, "get", "/v1/scans/{id}/views/{k}/index.npy", |s, o, p| view_file(s, o, p, "npy")),
        route(Api, "post", "/v1/jobs", create_job),
        route(Api, "get", "/v1/jobs", list_jobs),
        route(Api, "get", "/v1/jobs/{id}", get_job),
        route(Api, "post", "/v1/jobs/{id}/cancel", cancel_job),
        route(Api, "get", "/v1/jobs/{id}/views/{k}/mask.png", job_mask),
        route(Api, "get", "/v1/jobs/{id}/summary", job_summary),
        route(Open, "get", "/healthz", healthz),
        route(Open, "get", "/readyz", readyz),
        route(Open, "get", "/metrics", metrics),
        route(Open, "get", "/openapi.json", openapi),
    ]
}

/// Build the router from [`routes`].
pub fn router(state: Arc<AppState>) -> Router {
    let timeout = Duration::from_secs(state.config.request_timeout_secs);
    let timed = |r: Router<Arc<AppState>>| r.layer(tower_http::timeout::TimeoutLayer::with_status_code(StatusCode::REQUEST_TIMEOUT, timeout));
    let (mut streaming, mut api, mut open) = (Router::new(), Router::new(), Router::new());
    for r in routes() {
        let g = match r.group {
            Group::Streaming => &mut streaming,
            Group::Api => &mut api,
            Group::Open => &mut open,
        };
        // Two methods on one path merge into one method router.
        *g = std::mem::take(g).route(r.path, r.handler);
    }
    // Uploads and downloads stream for as long as they need; everything else has a timeout.
    let streaming = streaming.layer(DefaultBodyLimit::disable());
    let api = timed(api.layer(DefaultBodyLimit::max(JOB_BODY_LIMIT + DRAIN_LIMIT as usize)));
    let v1 = streaming.merge(api).layer(axum::middleware::from_fn_with_state(state.clone(), auth));
    v1.merge(timed(open))
        .fallback(|| async { ApiError::not_found("route") })
        .method_not_allowed_fallback(|| async { ApiError::new(Code::MethodNotAllowed, "this route does not take that method") })
        .layer(axum::middleware::from_fn(super::error::envelope))
        .layer(tower_http::request_id::PropagateRequestIdLayer::x_request_id())
        .layer(tower_http::trace::TraceLayer::new_for_http().make_span_with(request_span as fn(&Request) -> tracing::Span))
        .layer(tower_http::request_id::SetRequestIdLayer::x_request_id(tower_http::request_id::MakeRequestUuid))
        .with_state(state)
}

/// The tracing span of a request: method, path and the `x-request-id` that
/// [`router`]'s layers set (the client's, or a new UUID) and answer back, so that a 5xx cause
/// logged inside the handler names its request.
fn request_span(req: &Request) -> tracing::Span {
    let id = req.headers().get("x-request-id").and_then(|v| v.to_str().ok()).unwrap_or("");
    tracing::info_span!("request", method = %req.method(), uri = %req.uri().path(), request_id = %id)
}

async fn auth(State(st): State<Arc<AppState>>, mut req: Request, next: Next) -> Response {
    let owner = if st.keys.is_empty() {
        String::new()
    } else {
        let key = req.headers().get(header::AUTHORIZATION).and_then(|v| v.to_str().ok()).and_then(|v| v.strip_prefix("Bearer ")).map(str::trim);
        match key.and_then(|k| st.keys.get(&sha256_hex(k.as_bytes()))) {
            Some(id) => id.clone(),
            None => {
                let msg = if key.is_none() { "missing Authorization: Bearer KEY" } else { "unknown API key" };
                return ApiError::new(Code::Unauthorized, msg).into_response();
            }
        }
    };
    req.extensions_mut().insert(Owner(owner));
    next.run(req).await
}

async fn healthz() -> Json<Value> {
    Json(json!({"status": "up"}))
}

async fn readyz(State(st): State<Arc<AppState>>) -> Response {
    let db_ok = store::ping(&st.db).await;
    let workers = st.workers_alive.load(std::sync::atomic::Ordering::SeqCst);
    let ready = db_ok && workers as usize == st.config.workers;
    let code = if ready { StatusCode::OK } else { StatusCode::SERVICE_UNAVAILABLE };
    (code, Json(json!({"ready": ready, "database": db_ok, "workers_alive": workers, "workers": st.config.workers}))).into_response()
}

async fn metrics(State(st): State<Arc<AppState>>) -> ApiResult<Response> {
    let mut out = String::new();
    out += "# HELP bridgeseg_jobs Jobs by status.\n# TYPE bridgeseg_jobs gauge\n";
    let mut queued = 0i64;
    for (s, n) in jobs::status_counts(&st.db).await? {
        if s == JobStatus::Queued.as_str() {
            queued = n;
        }
        out += &format!("bridgeseg_jobs{{status=\"{s}\"}} {n}\n");
    }
    out += &format!("# HELP bridgeseg_queue_depth Jobs waiting for a worker.\n# TYPE bridgeseg_queue_depth gauge\nbridgeseg_queue_depth {queued}\n");
    let preparing = scans::count_preparing(&st.db, None).await?;
    out += &format!("# HELP bridgeseg_scans_preparing Scans being parsed.\n# TYPE bridgeseg_scans_preparing gauge\nbridgeseg_scans_preparing {preparing}\n");
    out += "# HELP bridgeseg_stage_seconds Seconds spent per pipeline stage by finished jobs.\n# TYPE bridgeseg_stage_seconds summary\n";
    let stages = st.stage_seconds.lock().expect("metrics lock").clone();
    let mut names: Vec<_> = stages.keys().cloned().collect();
    names.sort();
    for n in names {
        let (sum, count) = stages[&n];
        out += &format!("bridgeseg_stage_seconds_sum{{stage=\"{n}\"}} {sum}\nbridgeseg_stage_seconds_count{{stage=\"{n}\"}} {count}\n");
    }
    Ok(([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], out).into_response())
}

async fn openapi() -> Response {
    // Parsed once: the document is embedded and does not change.
    static DOC: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    let doc = DOC
        .get_or_init(|| serde_json::to_string(&serde_yaml_ng::from_str::<Value>(OPENAPI_YAML).expect("the embedded OpenAPI document parses")).expect("JSON"));
    ([(header::CONTENT_TYPE, "application/json")], doc.clone()).into_response()
}

// ---------------------------------------------------------------------------------------
// Scans

#[derive(Deserialize)]
struct UploadQuery {
    format: Option<String>,
}

/// Format hint from `?format=` or Content-Type.
fn format_hint(q: &UploadQuery, headers: &HeaderMap) -> ApiResult<Option<String>> {
    let known = ["ply", "las", "laz", "e57", "xyz", "txt", "csv", "pts"];
    if let Some(f) = &q.format {
        let f = f.to_lowercase();
        if !known.contains(&f.as_str()) {
            return Err(ApiError::new(Code::UnknownFormat, format!("format {f:?} is not one of {}", known.join(", "))));
        }
        return Ok(Some(f));
    }
    let ct = headers.get(header::CONTENT_TYPE).and_then(|v| v.to_str().ok()).unwrap_or("").to_lowercase();
    Ok(match ct.split(';').next().unwrap_or("").trim() {
        "application/ply" | "application/x-ply" | "model/x-ply" => Some("ply".into()),
        "application/vnd.las" | "application/x-las" => Some("las".into()),
        "application/vnd.laszip" | "application/x-laz" => Some("laz".into()),
        "application/e57" | "model/e57" | "application/x-e57" => Some("e57".into()),
        "text/csv" => Some("csv".into()),
        _ => None,
    })
}

/// Removes a partial upload unless it was moved into place (also when the handler is
/// dropped: a client that went away, or a shutdown that cut the request).
struct PartFile(Option<std::path::PathBuf>);

impl Drop for PartFile {
    fn drop(&mut self) {
        if let Some(p) = self.0.take() {
            let _ = std::fs::remove_file(p);
        }
    }
}

/// One tenant's upload slot; released on drop.
struct TenantUpload<'a>(&'a AppState, String);

impl Drop for TenantUpload<'_> {
    fn drop(&mut self) {
        let mut m = self.0.tenant_uploads.lock().expect("tenant uploads lock");
        if let Some(n) = m.get_mut(&self.1) {
            *n -= 1;
            if *n == 0 {
                m.remove(&self.1);
            }
        }
    }
}

/// Bytes a tenant stores: uploads, rendered views, results.
async fn stored_bytes(st: &AppState, owner: &str) -> ApiResult<u64> {
    Ok(scans::stored_bytes(&st.db, owner).await?.max(0) as u64)
}

async fn upload_scan(
    State(st): State<Arc<AppState>>,
    Extension(Owner(owner)): Extension<Owner>,
    Query(q): Query<UploadQuery>,
    headers: HeaderMap,
    body: Body,
) -> ApiResult<Response> {
    // Every refusal before the body is read says Connection: close (see ApiError::close).
    let format = format_hint(&q, &headers).map_err(ApiError::closing)?;
    let max = st.config.max_upload_bytes;
    let too_big = || ApiError::new(Code::UploadTooLarge, format!("the upload exceeds the limit of {max} bytes")).closing();
    let declared_len = headers.get(header::CONTENT_LENGTH).and_then(|v| v.to_str().ok()).and_then(|v| v.parse::<u64>().ok());
    if declared_len.is_some_and(|len| len > max) {
        return Err(too_big());
    }
    let _permit = st.uploads.try_acquire().map_err(|_| ApiError::busy(Code::TooManyUploads, "too many uploads in progress; retry later", 5).closing())?;
    let _slot = {
        let mut m = st.tenant_uploads.lock().expect("tenant uploads lock");
        let n = m.entry(owner.clone()).or_insert(0);
        if *n >= st.config.tenant_max_uploads {
            return Err(ApiError::busy(Code::TooManyUploads, format!("this API key already streams {} uploads; retry when one is done", *n), 5).closing());
        }
        *n += 1;
        TenantUpload(&st, owner.clone())
    };
    let preparing = scans::count_preparing(&st.db, Some(&owner)).await?;
    if preparing >= st.config.tenant_max_preparing {
        return Err(ApiError::busy(
            Code::TooManyScansPreparing,
            format!("{preparing} scans of this API key are waiting for preparation; retry when some are ready"),
            10,
        )
        .closing());
    }
    let quota = st.config.tenant_max_stored_bytes;
    let used = stored_bytes(&st, &owner).await?;
    let over_quota =
        || ApiError::new(Code::QuotaExceeded, format!("this API key stores {used} bytes; its quota is {quota} bytes: delete scans or jobs")).closing();
    if used.saturating_add(declared_len.unwrap_or(0)) > quota {
        return Err(over_quota());
    }
    let id = ScanId::random().to_string();
    let mut part = PartFile(Some(st.path(&format!("uploads/{id}.part"))));
    let part_path = part.0.clone().expect("set");
    let mut stream = body.into_data_stream();
    let result: ApiResult<(u64, String)> = async {
        let mut file = tokio::fs::File::create(&part_path).await.map_err(|e| ApiError::io(e).closing())?;
        let mut hasher = Sha256::new();
        let mut n = 0u64;
        while let Some(chunk) = stream.next().await {
            let chunk = chunk.map_err(|e| ApiError::new(Code::UploadInterrupted, format!("the upload broke off: {e}")))?;
            n += chunk.len() as u64;
            if n > max {
                return Err(too_big());
            }
            if used + n > quota {
                return Err(over_quota());
            }
            hasher.update(&chunk);
            file.write_all(&chunk).await.map_err(|e| ApiError::io(e).closing())?;
        }
        if n == 0 {
            return Err(ApiError::new(Code::EmptyUpload, "the request body is empty; send the scan file as the body"));
        }
        file.sync_all().await.map_err(ApiError::io)?;
        Ok((n, hex::encode(hasher.finalize())))
    }
    .await;
    if let Err(e) = &result {
        // Refused mid-body (disk full, quota, size): read and discard the rest, up to
        // DRAIN_LIMIT more bytes, so that the client can read the answer instead of finding
        // its connection reset while it still sends.
        if e.close {
            let mut drained = 0u64;
            while drained < DRAIN_LIMIT {
                match stream.next().await {
                    Some(Ok(chunk)) => drained += chunk.len() as u64,
                    _ => break,
                }
            }
        }
    }
    let (bytes, sha) = result?;
    if let Some(declared) = declared_points(&part_path).await {
        if declared > st.config.max_points {
            return Err(ApiError::new(
                Code::TooManyPoints,
                format!("the file declares {declared} points, more than this server's limit of {}", st.config.max_points),
            ));
        }
    }
    let rel = format!("scans/{id}/scan.{}", format.as_deref().unwrap_or("bin"));
    let dest = st.path(&rel);
    tokio::fs::create_dir_all(dest.parent().expect("has parent")).await.map_err(ApiError::io)?;
    tokio::fs::rename(&part_path, &dest).await.map_err(ApiError::io)?;
    part.0 = None;
    let now = now_ms();
    let new = scans::NewScan { id: &id, owner: &owner, format: format.as_deref(), file: &rel, bytes: bytes as i64, sha256: &sha };
    let inserted = scans::insert(&st.db, &new, now).await;
    if let Err(e) = inserted {
        let _ = tokio::fs::remove_dir_all(st.path(&format!("scans/{id}"))).await;
        return Err(e.into());
    }
    Ok((StatusCode::CREATED, [(header::LOCATION, format!("/v1/scans/{id}"))], Json(json!({"id": id, "status": "preparing", "bytes": bytes, "sha256": sha})))
        .into_response())
}

/// The point count a PLY or LAS header declares, read from the file's first 4 KiB, so that
/// an upload beyond `max_points` is refused at once (other formats are checked while parsing).
async fn declared_points(path: &std::path::Path) -> Option<u64> {
    use tokio::io::AsyncReadExt;
    let mut head = vec![0u8; 4096];
    let mut f = tokio::fs::File::open(path).await.ok()?;
    let n = f.read(&mut head).await.ok()?;
    let head = &head[..n];
    if head.starts_with(b"ply") {
        let text = String::from_utf8_lossy(head);
        let line = text.lines().take_while(|l| l.trim() != "end_header").find(|l| l.starts_with("element vertex "))?;
        return line["element vertex ".len()..].trim().parse().ok();
    }
    if head.starts_with(b"LASF") && head.len() >= 255 {
        let legacy = u32::from_le_bytes(head[107..111].try_into().ok()?) as u64;
        let minor = head[25];
        let long = if minor >= 4 { u64::from_le_bytes(head[247..255].try_into().ok()?) } else { 0 };
        return Some(legacy.max(long));
    }
    None
}

fn scan_json(r: &ScanRow) -> Value {
    let views = store::parse_json(&r.views);
    json!({
        "id": r.id,
        "status": r.status.as_str(),
        "format": r.format,
        "bytes": r.bytes,
        "sha256": r.sha256,
        "points": r.points,
        "info": store::parse_json(&r.info),
        "views": views.as_ref().and_then(|v| v["views"].as_array()).map(|a| a.len()),
        "error": store::parse_json(&r.error),
        "created_at": r.created_at,
        "updated_at": r.updated_at,
    })
}

async fn fetch_scan(st: &AppState, owner: &str, id: &ScanId) -> ApiResult<ScanRow> {
    scans::get(&st.db, owner, &id.to_string()).await?.ok_or_else(|| ApiError::not_found("scan"))
}

async fn get_scan(State(st): State<Arc<AppState>>, Extension(Owner(owner)): Extension<Owner>, Path(id): Path<String>) -> ApiResult<Json<Value>> {
    Ok(Json(scan_json(&fetch_scan(&st, &owner, &ScanId::parse(&id)?).await?)))
}

#[derive(Deserialize)]
struct Page {
    limit: Option<i64>,
    offset: Option<i64>,
    status: Option<String>,
    scan_id: Option<String>,
}

async fn list_scans(State(st): State<Arc<AppState>>, Extension(Owner(owner)): Extension<Owner>, Query(p): Query<Page>) -> ApiResult<Json<Value>> {
    let limit = p.limit.unwrap_or(50).clamp(1, 500);
    let offset = p.offset.unwrap_or(0).max(0);
    let (rows, total) = scans::list(&st.db, &owner, limit, offset).await?;
    Ok(Json(json!({"items": rows.iter().map(scan_json).collect::<Vec<_>>(), "total": total, "limit": limit, "offset": offset})))
}

async fn delete_scan(State(st): State<Arc<AppState>>, Extension(Owner(owner)): Extension<Owner>, Path(id): Path<String>) -> ApiResult<StatusCode> {
    let id = ScanId::parse(&id)?;
    fetch_scan(&st, &owner, &id).await?;
    let id = id.to_string();
    let active = jobs::active_on_scan(&st.db, &id).await?;
    if active > 0 {
        return Err(ApiError::new(Code::ScanBusy, "a job on this scan is queued or running; cancel it first"));
    }
    let job_ids = scans::delete(&st.db, &id).await?;
    // A scan still being prepared: stop its task and let the worker clean up first, so
    // that nothing recreates its files after they are removed.
    if let Some(task) = st.running.get(&id) {
        task.cancel();
        task.wait_done(Duration::from_secs(10)).await;
    }
    let _ = tokio::fs::remove_dir_all(st.path(&format!("scans/{id}"))).await;
    for j in job_ids {
        let _ = tokio::fs::remove_dir_all(st.path(&format!("jobs/{j}"))).await;
    }
    Ok(StatusCode::NO_CONTENT)
}

async fn ready_views(st: &AppState, owner: &str, id: &ScanId) -> ApiResult<(String, Value)> {
    let row = fetch_scan(st, owner, id).await?;
    if row.status != ScanStatus::Ready {
        return Err(ApiError::new(Code::ScanNotReady, format!("the scan is {}", row.status.as_str())));
    }
    let views: Value = serde_json::from_str(row.views.as_deref().unwrap_or("")).map_err(ApiError::internal)?;
    Ok((row.id, views))
}

async fn scan_views(State(st): State<Arc<AppState>>, Extension(Owner(owner)): Extension<Owner>, Path(id): Path<String>) -> ApiResult<Json<Value>> {
    Ok(Json(ready_views(&st, &owner, &ScanId::parse(&id)?).await?.1))
}

async fn view_file(
    State(st): State<Arc<AppState>>,
    Extension(Owner(owner)): Extension<Owner>,
    Path((id, k)): Path<(String, String)>,
    kind: &'static str,
) -> ApiResult<Response> {
    let (id, views) = ready_views(&st, &owner, &ScanId::parse(&id)?).await?;
    let n = views["views"].as_array().map_or(0, |a| a.len());
    let k: usize = k.parse().ok().filter(|&k| k < n).ok_or_else(|| ApiError::not_found("view"))?;
    let (name, ct) = if kind == "png" { (format!("view_{k:03}.png"), "image/png") } else { (format!("view_{k:03}_index.npy"), "application/octet-stream") };
    let bytes = tokio::fs::read(st.path(&format!("scans/{id}/views/{name}"))).await.map_err(ApiError::internal)?;
    Ok(([(header::CONTENT_TYPE, ct)], bytes).into_response())
}

// ---------------------------------------------------------------------------------------
// Jobs

async fn create_job(
    State(st): State<Arc<AppState>>,
    Extension(Owner(owner)): Extension<Owner>,
    headers: HeaderMap,
    mp: Result<Multipart, axum::extract::multipart::MultipartRejection>,
) -> ApiResult<Response> {
    let mut mp = mp.map_err(|e| {
        ApiError::new(Code::InvalidMultipart, format!("{e}; send multipart/form-data with scan_id, prompt, prompt_view, params, classes")).closing()
    })?;
    let idem = headers.get("idempotency-key").and_then(|v| v.to_str().ok()).map(str::to_string);
    if let Some(key) = &idem {
        if key.is_empty() || key.len() > 200 {
            return Err(ApiError::new(Code::InvalidIdempotencyKey, "Idempotency-Key must be 1 to 200 characters").closing());
        }
    }
    let multipart_error = |e: axum::extract::multipart::MultipartError| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::new(Code::PayloadTooLarge, format!("the job request exceeds {JOB_BODY_LIMIT} bytes")).closing()
        } else {
            ApiError::new(Code::InvalidMultipart, e.body_text())
        }
    };
    let (mut scan_id, mut prompt, mut params_text, mut classes, mut prompt_view) = (None, None, None, None, None::<String>);
    // Past JOB_BODY_LIMIT the rest is read and discarded (up to the route's layer limit,
    // DRAIN_LIMIT more), so that the client reads the 413 instead of a reset connection.
    let (mut total, mut too_large) = (0usize, false);
    while let Some(mut field) = mp.next_field().await.map_err(multipart_error)? {
        let name = field.name().unwrap_or("").to_string();
        let mut data = Vec::new();
        while let Some(chunk) = field.chunk().await.map_err(multipart_error)? {
            total += chunk.len();
            too_large |= total > JOB_BODY_LIMIT;
            if !too_large {
                data.extend_from_slice(&chunk);
            }
        }
        if too_large {
            continue;
        }
        let text = || String::from_utf8(data.to_vec()).map_err(|_| ApiError::new(Code::InvalidMultipart, format!("field {name} is not UTF-8")));
        match name.as_str() {
            "scan_id" => scan_id = Some(text()?.trim().to_string()),
            "prompt" => prompt = Some(data.to_vec()),
            "params" => params_text = Some(text()?),
            "classes" => classes = Some(text()?),
            "prompt_view" => prompt_view = Some(text()?),
            other => {
                return Err(ApiError::new(
                    Code::UnknownField,
                    format!("unknown multipart field {other:?}; expected scan_id, prompt, prompt_view, params, classes"),
                ))
            }
        }
    }
    if too_large {
        return Err(ApiError::new(Code::PayloadTooLarge, format!("the job request exceeds {JOB_BODY_LIMIT} bytes")));
    }
    let scan_id = scan_id.ok_or_else(|| ApiError::new(Code::MissingField, "multipart field scan_id is required"))?;
    let prompt_png =
        prompt.ok_or_else(|| ApiError::new(Code::MissingField, "multipart field prompt (the mask PNG of view 0, or of prompt_view) is required"))?;
    let prompt_view: usize = match prompt_view.as_deref().map(str::trim) {
        None | Some("") => 0,
        Some(t) => t.parse().map_err(|_| ApiError::new(Code::InvalidPrompt, format!("prompt_view must be a view number (0, 1, ...), got {t:?}")))?,
    };
    // What the request asks for: the same Idempotency-Key must come with the same request.
    let request_sha = {
        let mut h = Sha256::new();
        for part in [scan_id.as_bytes(), params_text.as_deref().unwrap_or("").as_bytes(), classes.as_deref().unwrap_or("").as_bytes(), &prompt_png] {
            h.update((part.len() as u64).to_le_bytes());
            h.update(part);
        }
        // Only when set, so that requests for view 0 hash as they did before the field existed.
        if prompt_view != 0 {
            h.update((prompt_view as u64).to_le_bytes());
        }
        hex::encode(h.finalize())
    };
    if let Some(key) = &idem {
        if let Some(r) = jobs::by_idempotency_key(&st.db, &owner, key).await? {
            return same_request(&r, &request_sha);
        }
    }
    let (scan_id, views) = ready_views(&st, &owner, &ScanId::parse(&scan_id)?).await?;
    let n_views = views["views"].as_array().map_or(1, |a| a.len());
    if prompt_view >= n_views {
        return Err(ApiError::new(
            Code::InvalidPrompt,
            format!("prompt_view {prompt_view} does not exist: the scan has {n_views} views, 0 to {}", n_views - 1),
        ));
    }
    let v0 = &views["views"][prompt_view];
    let (width, height) = (v0["width"].as_u64().unwrap_or(0) as u32, v0["height"].as_u64().unwrap_or(0) as u32);
    // Parsing and checking the request (the prompt's decoding included) is CPU work: off
    // the async threads. The prompt's declared size is checked before any pixel is decoded.
    let index_path = st.path(&format!("scans/{scan_id}/views/view_{prompt_view:03}_index.npy"));
    let (st2, png) = (st.clone(), prompt_png.clone());
    let (pt, ct) = (params_text.clone(), classes.clone());
    let checked = tokio::task::spawn_blocking(move || {
        let index = || {
            let npy = std::fs::read(&index_path).map_err(ApiError::io)?;
            crate::imageio::decode_npy_i32(&npy).map(|(_, _, index)| index).ok_or_else(|| ApiError::internal("view 0 index map unreadable"))
        };
        super::jobreq::check_job_request(&st2.config, pt.as_deref(), ct.as_deref(), &png, width, height, index)
    })
    .await
    .map_err(ApiError::internal)??;
    let super::jobreq::CheckedJob { settings: super::JobSettings { params, segmenter, callback_url: callback }, allowed, prompt: prompt_report } = checked;
    let points = scans::points(&st.db, &scan_id).await?;
    let cost = pipeline::budget::estimate(points as u64, Some(n_views), &params);
    let mem_limit = st.config.job_memory_limit_bytes;
    if mem_limit > 0 && cost.bytes > mem_limit as f64 {
        return Err(ApiError::new(
            Code::OverBudget,
            format!(
                "these parameters need about {:.1} GB on this scan, more than this server's job limit of {:.1} GB",
                cost.bytes / 1e9,
                mem_limit as f64 / 1e9
            ),
        ));
    }
    if cost.seconds > st.config.job_timeout_secs as f64 {
        return Err(ApiError::new(
            Code::OverBudget,
            format!("these parameters take about {:.0} s on this scan, more than this server's job limit of {} s", cost.seconds, st.config.job_timeout_secs),
        ));
    }
    let active = jobs::active_of_owner(&st.db, &owner).await?;
    if active >= st.config.tenant_max_queued_jobs {
        return Err(ApiError::busy(Code::TooManyJobs, format!("this API key has {active} jobs queued or running; retry when some are done"), 10));
    }
    let id = JobId::random().to_string();
    let now = now_ms();
    let mut stored = serde_json::to_value(&params).map_err(ApiError::internal)?;
    stored["segmenter"] = json!(segmenter.name());
    if let Some(url) = callback {
        stored["callback_url"] = json!(url);
    }
    let (params_json, classes_json) = (stored.to_string(), allowed.map(|a| json!(a).to_string()));
    let new = jobs::NewJob {
        id: &id,
        owner: &owner,
        scan_id: &scan_id,
        idempotency_key: idem.as_deref(),
        params: &params_json,
        classes: classes_json.as_deref(),
        prompt: &prompt_png,
        prompt_view: prompt_view as i64,
        request_sha256: &request_sha,
    };
    let res = jobs::insert(&st.db, &new, now).await;
    if let Err(sqlx::Error::Database(e)) = &res {
        if e.is_unique_violation() {
            // A concurrent retry with the same key won the race: answer with its job.
            let key = idem.as_deref().unwrap_or_default();
            let r = jobs::by_idempotency_key(&st.db, &owner, key).await?.ok_or_else(|| ApiError::internal("the job of a unique violation is gone"))?;
            return same_request(&r, &request_sha);
        }
    }
    res?;
    Ok((StatusCode::ACCEPTED, [(header::LOCATION, format!("/v1/jobs/{id}"))], Json(json!({"id": id, "status": "queued", "prompt": prompt_report})))
        .into_response())
}

/// The job an Idempotency-Key already made: 200 with it when `request_sha` is the same
/// request, else 422.
fn same_request(r: &JobRow, request_sha: &str) -> ApiResult<Response> {
    if r.request_sha256.as_deref() != Some(request_sha) {
        return Err(ApiError::new(
            Code::IdempotencyKeyReused,
            "this Idempotency-Key was used for a different request (scan, prompt, params or classes); use a new key",
        ));
    }
    Ok((StatusCode::OK, Json(job_json(r))).into_response())
}

pub(super) fn job_json(r: &JobRow) -> Value {
    json!({
        "id": r.id,
        "scan_id": r.scan_id,
        "status": r.status.as_str(),
        "prompt_view": r.prompt_view,
        "stage": r.stage,
        "progress": r.progress,
        "attempts": r.attempts,
        "crashes": r.crashes,
        "interruptions": r.interruptions,
        "created_at": r.created_at,
        "started_at": r.started_at,
        "finished_at": r.finished_at,
        "timings": store::parse_json(&r.timings),
        "error": store::parse_json(&r.error),
        "summary": store::parse_json(&r.summary),
    })
}

async fn fetch_job(st: &AppState, owner: &str, id: &JobId) -> ApiResult<JobRow> {
    jobs::get(&st.db, owner, &id.to_string()).await?.ok_or_else(|| ApiError::not_found("job"))
}

async fn get_job(State(st): State<Arc<AppState>>, Extension(Owner(owner)): Extension<Owner>, Path(id): Path<String>) -> ApiResult<Json<Value>> {
    Ok(Json(job_json(&fetch_job(&st, &owner, &JobId::parse(&id)?).await?)))
}

async fn list_jobs(State(st): State<Arc<AppState>>, Extension(Owner(owner)): Extension<Owner>, Query(p): Query<Page>) -> ApiResult<Json<Value>> {
    let limit = p.limit.unwrap_or(50).clamp(1, 500);
    let offset = p.offset.unwrap_or(0).max(0);
    let status = match &p.status {
        Some(s) => Some(JobStatus::parse(s).ok_or_else(|| ApiError::new(Code::InvalidStatus, format!("unknown status {s:?}")))?),
        None => None,
    };
    let scan = p.scan_id.as_deref().map(ScanId::parse).transpose()?.map(|s| s.to_string());
    let rows = jobs::list(&st.db, &owner, status, scan.as_deref(), limit, offset).await?;
    Ok(Json(json!({"items": rows.iter().map(job_json).collect::<Vec<_>>(), "limit": limit, "offset": offset})))
}

async fn cancel_job(State(st): State<Arc<AppState>>, Extension(Owner(owner)): Extension<Owner>, Path(id): Path<String>) -> ApiResult<Response> {
    let job = JobId::parse(&id)?;
    let row = fetch_job(&st, &owner, &job).await?;
    let id = job.to_string();
    let now = now_ms();
    if !jobs::cancel_queued(&st.db, &id, now).await? {
        if !jobs::request_cancel(&st.db, &id, now).await? {
            return Err(ApiError::new(Code::JobFinished, format!("the job is already {}", row.status.as_str())));
        }
        // The worker also reads the flag every second; this stops the task at once.
        if let Some(task) = st.running.get(&id) {
            task.cancel();
        }
    }
    let row = fetch_job(&st, &owner, &job).await?;
    Ok((StatusCode::ACCEPTED, Json(job_json(&row))).into_response())
}

async fn succeeded_job(st: &AppState, owner: &str, id: &JobId) -> ApiResult<String> {
    let row = fetch_job(st, owner, id).await?;
    if row.status != JobStatus::Succeeded {
        return Err(ApiError::new(Code::JobNotDone, format!("the job is {}; results exist once it has succeeded", row.status.as_str())));
    }
    Ok(row.id)
}

async fn result_file(
    State(st): State<Arc<AppState>>,
    Extension(Owner(owner)): Extension<Owner>,
    Path(id): Path<String>,
    ext: &'static str,
) -> ApiResult<Response> {
    let id = succeeded_job(&st, &owner, &JobId::parse(&id)?).await?;
    let files = jobs::result_files(&st.db, &id).await?;
    let files: Value = serde_json::from_str(&files).map_err(ApiError::internal)?;
    let rel = files[ext]["path"].as_str().ok_or_else(|| ApiError::internal("result file missing"))?;
    let file = tokio::fs::File::open(st.path(rel)).await.map_err(ApiError::internal)?;
    let len = file.metadata().await.map_err(ApiError::internal)?.len();
    let ct = match ext {
        "ply" => "application/ply",
        "las" => "application/vnd.las",
        _ => "application/vnd.laszip",
    };
    let body = Body::from_stream(tokio_util::io::ReaderStream::with_capacity(file, 1 << 16));
    Ok((
        [
            (header::CONTENT_TYPE, ct.to_string()),
            (header::CONTENT_LENGTH, len.to_string()),
            (header::CONTENT_DISPOSITION, format!("attachment; filename=\"{id}.{ext}\"")),
        ],
        body,
    )
        .into_response())
}

async fn job_mask(State(st): State<Arc<AppState>>, Extension(Owner(owner)): Extension<Owner>, Path((id, k)): Path<(String, String)>) -> ApiResult<Response> {
    let id = succeeded_job(&st, &owner, &JobId::parse(&id)?).await?;
    let k: i64 = k.parse().map_err(|_| ApiError::not_found("view"))?;
    let png = jobs::mask(&st.db, &id, k).await?.ok_or_else(|| ApiError::not_found("view"))?;
    Ok(([(header::CONTENT_TYPE, "image/png")], png).into_response())
}

async fn job_summary(State(st): State<Arc<AppState>>, Extension(Owner(owner)): Extension<Owner>, Path(id): Path<String>) -> ApiResult<Response> {
    let id = succeeded_job(&st, &owner, &JobId::parse(&id)?).await?;
    let inv = jobs::inventory(&st.db, &id).await?;
    Ok(([(header::CONTENT_TYPE, "application/json")], inv).into_response())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_openapi_document_lists_exactly_the_routes_the_router_serves() {
        let doc: Value = serde_yaml_ng::from_str(OPENAPI_YAML).unwrap();
        assert_eq!(doc["openapi"].as_str(), Some("3.1.0"));
        let mut in_doc: Vec<(String, String)> = Vec::new();
        for (path, item) in doc["paths"].as_object().unwrap() {
            for method in item.as_object().unwrap().keys() {
                if ["get", "post", "put", "delete", "patch"].contains(&method.as_str()) {
                    in_doc.push((method.clone(), path.clone()));
                }
            }
        }
        in_doc.sort();
        // The router is built from routes(): the same list, in both directions.
        let mut in_code: Vec<(String, String)> = routes().iter().map(|r| (r.method.to_string(), r.path.to_string())).collect();
        in_code.sort();
        assert_eq!(in_doc, in_code);
    }

    #[test]
    fn the_openapi_document_names_every_failure_code_of_scans_and_jobs() {
        // The error code's description lists the stable codes; a failed scan's or job's code
        // is a FailureCode.
        let doc: Value = serde_yaml_ng::from_str(OPENAPI_YAML).unwrap();
        fn find(v: &Value) -> Option<String> {
            match v {
                Value::String(s) if s.contains("stable:") => Some(s.clone()),
                Value::Object(m) => m.values().find_map(find),
                Value::Array(a) => a.iter().find_map(find),
                _ => None,
            }
        }
        let text = find(&doc).expect("the error code's description");
        let listed = &text[text.find("stable:").unwrap()..];
        let codes: Vec<&str> = listed.split(|c: char| !(c.is_ascii_lowercase() || c == '_')).filter(|w| w.contains('_') || w.len() > 3).collect();
        for code in super::super::task::FailureCode::ALL {
            assert!(codes.contains(&code.as_str()), "{} is not listed in the OpenAPI document's error codes", code.as_str());
        }
    }
}

//! `/v1/scans`: uploads, their preparation state, their rendered views, deletion.

use std::sync::Arc;
use std::time::Duration;

use crate::store::{self, jobs, scans, ScanRow, ScanStatus};
use axum::body::Body;
use axum::extract::{Path, Query, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json};
use futures_util::StreamExt;
use serde::Deserialize;
use serde_json::{json, Value};
use sha2::{Digest, Sha256};

use crate::server::error::{ApiError, ApiResult, Code};
use crate::server::ids::ScanId;
use crate::server::{now_ms, AppState};

use super::{Owner, Page, DRAIN_LIMIT};

#[derive(Deserialize)]
pub(super) struct UploadQuery {
    format: Option<String>,
    /// The file name to show for the scan (at most 200 characters).
    name: Option<String>,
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

/// Removes a partial upload unless it was finished (also when the handler is dropped: a
/// client that went away, or a shutdown that cut the request): a part file is removed at
/// once, a multipart upload aborted on the runtime.
struct PartUpload(Option<crate::storage::Upload>);

impl Drop for PartUpload {
    fn drop(&mut self) {
        match self.0.take() {
            Some(crate::storage::Upload::Local { file, part, .. }) => {
                drop(file);
                let _ = std::fs::remove_file(part);
            }
            Some(up) => {
                if let Ok(rt) = tokio::runtime::Handle::try_current() {
                    rt.spawn(up.abort());
                }
            }
            None => {}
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
pub(super) async fn stored_bytes(st: &AppState, owner: &str) -> ApiResult<u64> {
    Ok(scans::stored_bytes(&st.db, owner).await?.max(0) as u64)
}

pub(super) async fn upload_scan(
    State(st): State<Arc<AppState>>,
    Extension(Owner(owner)): Extension<Owner>,
    Query(q): Query<UploadQuery>,
    headers: HeaderMap,
    body: Body,
) -> ApiResult<Response> {
    // Every refusal before the body is read says Connection: close (see ApiError::close).
    let format = format_hint(&q, &headers).map_err(ApiError::closing)?;
    let name = q.name.as_deref().map(str::trim).filter(|n| !n.is_empty()).map(str::to_string);
    if name.as_ref().is_some_and(|n| n.chars().count() > 200 || n.chars().any(char::is_control)) {
        return Err(ApiError::new(Code::InvalidRequest, "name must be at most 200 printable characters").closing());
    }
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
    let rel = format!("scans/{id}/scan.{}", format.as_deref().unwrap_or("bin"));
    // The upload streams to its key: a part file renamed into place on disk, a multipart
    // upload in a bucket. Dropped unfinished (an error, a client gone, a shutdown that cut
    // the request), it is removed or aborted.
    let upload = st.storage.upload(&rel, &st.path(&format!("uploads/{id}.part"))).await.map_err(|e| ApiError::io(e).closing())?;
    let mut part = PartUpload(Some(upload));
    let mut head: Vec<u8> = Vec::with_capacity(HEAD_BYTES);
    let mut stream = body.into_data_stream();
    let result: ApiResult<(u64, String)> = async {
        let file = part.0.as_mut().expect("set");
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
            if head.len() < HEAD_BYTES {
                head.extend_from_slice(&chunk[..chunk.len().min(HEAD_BYTES - head.len())]);
            }
            file.write(&chunk).await.map_err(|e| ApiError::io(e).closing())?;
        }
        if n == 0 {
            return Err(ApiError::new(Code::EmptyUpload, "the request body is empty; send the scan file as the body"));
        }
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
    if let Some(declared) = declared_points(&head) {
        if declared > st.config.max_points {
            return Err(ApiError::new(
                Code::TooManyPoints,
                format!("the file declares {declared} points, more than this server's limit of {}", st.config.max_points),
            ));
        }
    }
    part.0.take().expect("set").finish().await.map_err(ApiError::io)?;
    // The row points at the file only now that it is complete.
    let now = now_ms();
    let new = scans::NewScan { id: &id, owner: &owner, format: format.as_deref(), file: &rel, name: name.as_deref(), bytes: bytes as i64, sha256: &sha };
    let inserted = scans::insert(&st.db, &new, now).await;
    if let Err(e) = inserted {
        let _ = st.storage.delete_dir(&format!("scans/{id}")).await;
        return Err(e.into());
    }
    Ok((StatusCode::CREATED, [(header::LOCATION, format!("/v1/scans/{id}"))], Json(json!({"id": id, "status": "preparing", "bytes": bytes, "sha256": sha})))
        .into_response())
}

/// Bytes of an upload's start kept for [`declared_points`].
const HEAD_BYTES: usize = 4096;

/// The point count a PLY or LAS header declares, read from the file's first 4 KiB (`head`),
/// so that an upload beyond `max_points` is refused at once (other formats are checked while
/// parsing).
pub(super) fn declared_points(head: &[u8]) -> Option<u64> {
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
        "name": r.name,
        "stage": r.stage,
        "progress": if r.status == ScanStatus::Ready { 1.0 } else { r.progress },
        "created_at": r.created_at,
        "updated_at": r.updated_at,
    })
}

pub(super) async fn fetch_scan(st: &AppState, owner: &str, id: &ScanId) -> ApiResult<ScanRow> {
    scans::get(&st.db, owner, &id.to_string()).await?.ok_or_else(|| ApiError::not_found("scan"))
}

pub(super) async fn get_scan(State(st): State<Arc<AppState>>, Extension(Owner(owner)): Extension<Owner>, Path(id): Path<String>) -> ApiResult<Json<Value>> {
    Ok(Json(scan_json(&fetch_scan(&st, &owner, &ScanId::parse(&id)?).await?)))
}

pub(super) async fn list_scans(State(st): State<Arc<AppState>>, Extension(Owner(owner)): Extension<Owner>, Query(p): Query<Page>) -> ApiResult<Json<Value>> {
    let limit = p.limit.unwrap_or(50).clamp(1, 500);
    let offset = p.offset.unwrap_or(0).max(0);
    let (rows, total) = scans::list(&st.db, &owner, limit, offset).await?;
    Ok(Json(json!({"items": rows.iter().map(scan_json).collect::<Vec<_>>(), "total": total, "limit": limit, "offset": offset})))
}

pub(super) async fn delete_scan(State(st): State<Arc<AppState>>, Extension(Owner(owner)): Extension<Owner>, Path(id): Path<String>) -> ApiResult<StatusCode> {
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
    // The rows are gone: what is left are files nothing points at. A failed removal is
    // logged (an orphan for the operator), not the client's error.
    for dir in std::iter::once(format!("scans/{id}")).chain(job_ids.iter().map(|j| format!("jobs/{j}"))) {
        if let Err(e) = st.storage.delete_dir(&dir).await {
            tracing::error!("deleting scan {id}: cannot remove {dir}: {e:#}");
        }
    }
    Ok(StatusCode::NO_CONTENT)
}

pub(super) async fn ready_views(st: &AppState, owner: &str, id: &ScanId) -> ApiResult<(String, Value)> {
    let row = fetch_scan(st, owner, id).await?;
    if row.status != ScanStatus::Ready {
        return Err(ApiError::new(Code::ScanNotReady, format!("the scan is {}", row.status.as_str())));
    }
    let views: Value = serde_json::from_str(row.views.as_deref().unwrap_or("")).map_err(ApiError::internal)?;
    Ok((row.id, views))
}

pub(super) async fn scan_views(State(st): State<Arc<AppState>>, Extension(Owner(owner)): Extension<Owner>, Path(id): Path<String>) -> ApiResult<Json<Value>> {
    Ok(Json(ready_views(&st, &owner, &ScanId::parse(&id)?).await?.1))
}

pub(super) async fn view_file(
    State(st): State<Arc<AppState>>,
    Extension(Owner(owner)): Extension<Owner>,
    Path((id, k)): Path<(String, String)>,
    kind: &'static str,
) -> ApiResult<Response> {
    let (id, views) = ready_views(&st, &owner, &ScanId::parse(&id)?).await?;
    let n = views["views"].as_array().map_or(0, |a| a.len());
    let k: usize = k.parse().ok().filter(|&k| k < n).ok_or_else(|| ApiError::not_found("view"))?;
    let (name, ct) = if kind == "png" { (format!("view_{k:03}.png"), "image/png") } else { (format!("view_{k:03}_index.npy"), "application/octet-stream") };
    let bytes = st.storage.read(&format!("scans/{id}/views/{name}")).await.map_err(ApiError::internal)?;
    Ok(([(header::CONTENT_TYPE, ct)], bytes).into_response())
}

/// Where the painter's fill-surface tool was clicked.
#[derive(serde::Deserialize)]
pub(super) struct FillAt {
    x: u32,
    y: u32,
}

/// The connected surface under pixel (x, y) of view k ([`crate::surface::fill`]), as a
/// grayscale PNG (255 inside) with its pixel count in `X-Fill-Pixels`.
pub(super) async fn view_fill(
    State(st): State<Arc<AppState>>,
    Extension(Owner(owner)): Extension<Owner>,
    Path((id, k)): Path<(String, String)>,
    at: Result<axum::extract::Query<FillAt>, axum::extract::rejection::QueryRejection>,
) -> ApiResult<Response> {
    let at = at.map_err(|e| ApiError::new(Code::InvalidRequest, format!("give the pixel as ?x=COLUMN&y=ROW: {}", e.body_text())))?;
    let (id, views) = ready_views(&st, &owner, &ScanId::parse(&id)?).await?;
    let n = views["views"].as_array().map_or(0, |a| a.len());
    let k: usize = k.parse().ok().filter(|&k| k < n).ok_or_else(|| ApiError::not_found("view"))?;
    // A scan prepared before the file existed has none.
    let bytes = st
        .storage
        .read(&format!("scans/{id}/views/view_{k:03}_surface.bin"))
        .await
        .map_err(|_| ApiError::not_found("surface of this view (the scan was prepared by an older bridgeseg: upload it again)"))?;
    let (x, y) = (at.x, at.y);
    let (png, count) = tokio::task::spawn_blocking(move || -> ApiResult<(Vec<u8>, usize)> {
        let s = crate::surface::Surface::decode(&bytes).map_err(ApiError::internal)?;
        if x >= s.width || y >= s.height {
            return Err(ApiError::new(Code::InvalidRequest, format!("pixel ({x}, {y}) is outside the {}x{} view", s.width, s.height)));
        }
        let m = crate::surface::fill(&s, x, y, &crate::surface::FillParams::default());
        let count = m.iter().filter(|&&v| v != 0).count();
        Ok((crate::imageio::encode_png(s.width, s.height, 1, &m).map_err(ApiError::internal)?, count))
    })
    .await
    .map_err(ApiError::internal)??;
    Ok(([(header::CONTENT_TYPE, "image/png".to_string()), (header::HeaderName::from_static("x-fill-pixels"), count.to_string())], png).into_response())
}

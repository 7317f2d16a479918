//! `/v1/jobs`: job submission (prompt and parameters checked off the async threads),
//! status, cancellation, results, masks and the component inventory.

use std::sync::Arc;

use crate::store::{self, jobs, scans, JobRow, JobStatus};
use axum::body::Body;
use axum::extract::{Multipart, Path, Query, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json};
use serde_json::{json, Value};
use sha2::{Digest, Sha256};

use crate::server::error::{ApiError, ApiResult, Code};
use crate::server::ids::{JobId, ScanId};
use crate::server::{now_ms, AppState};

use super::{Owner, Page, JOB_BODY_LIMIT};

pub(super) async fn create_job(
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
    let (mut scan_id, mut params_text, mut classes) = (None, None, None);
    // `prompt` and `prompt_view` may repeat: the i-th view number goes with the i-th mask.
    let (mut prompts, mut prompt_views) = (Vec::<Vec<u8>>::new(), Vec::<String>::new());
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
            "prompt" => prompts.push(data.to_vec()),
            "params" => params_text = Some(text()?),
            "classes" => classes = Some(text()?),
            "prompt_view" => prompt_views.push(text()?),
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
    if prompts.is_empty() {
        return Err(ApiError::new(Code::MissingField, "multipart field prompt (the mask PNG of view 0, or of prompt_view) is required"));
    }
    let prompt_views = parse_prompt_views(&prompt_views, prompts.len())?;
    // What the request asks for: the same Idempotency-Key must come with the same request.
    let request_sha = {
        let mut h = Sha256::new();
        for part in [scan_id.as_bytes(), params_text.as_deref().unwrap_or("").as_bytes(), classes.as_deref().unwrap_or("").as_bytes(), &prompts[0]] {
            h.update((part.len() as u64).to_le_bytes());
            h.update(part);
        }
        // Only when set, so that requests for view 0 hash as they did before the field existed.
        if prompt_views[0] != 0 {
            h.update((prompt_views[0] as u64).to_le_bytes());
        }
        for (v, png) in prompt_views.iter().zip(&prompts).skip(1) {
            h.update((*v as u64).to_le_bytes());
            h.update((png.len() as u64).to_le_bytes());
            h.update(png);
        }
        hex::encode(h.finalize())
    };
    if let Some(key) = &idem {
        if let Some(r) = jobs::by_idempotency_key(&st.db, &owner, key).await? {
            return same_request(&r, &request_sha);
        }
    }
    let (scan_id, views) = super::scans::ready_views(&st, &owner, &ScanId::parse(&scan_id)?).await?;
    let n_views = views["views"].as_array().map_or(1, |a| a.len());
    let mut inputs = Vec::with_capacity(prompts.len());
    for (&v, png) in prompt_views.iter().zip(&prompts) {
        if v >= n_views {
            return Err(ApiError::new(Code::InvalidPrompt, format!("prompt_view {v} does not exist: the scan has {n_views} views, 0 to {}", n_views - 1)));
        }
        let view = &views["views"][v];
        let (width, height) = (view["width"].as_u64().unwrap_or(0) as u32, view["height"].as_u64().unwrap_or(0) as u32);
        inputs.push((v, png.clone(), width, height, format!("scans/{scan_id}/views/view_{v:03}_index.npy")));
    }
    // Parsing and checking the request (the prompts' decoding included) is CPU work: off
    // the async threads. Each prompt's declared size is checked before any pixel is decoded.
    let st2 = st.clone();
    let rt = tokio::runtime::Handle::current();
    let (pt, ct) = (params_text.clone(), classes.clone());
    let checked = tokio::task::spawn_blocking(move || -> ApiResult<_> {
        let (settings, allowed) = crate::server::jobreq::check_settings(&st2.config, pt.as_deref(), ct.as_deref())?;
        let mut checked = Vec::with_capacity(inputs.len());
        for (v, png, width, height, index_key) in &inputs {
            // Read only when the check needs it (from this blocking thread, on the runtime).
            let index = || {
                let npy = rt.block_on(st2.storage.read(index_key)).map_err(ApiError::internal)?;
                crate::imageio::decode_npy_i32(&npy).map(|(_, _, index)| index).ok_or_else(|| ApiError::internal("a view's index map is unreadable"))
            };
            checked.push(crate::server::jobreq::check_prompt(png, &format!("view {v}"), *width, *height, index, allowed.as_deref())?);
        }
        let refs: Vec<(&pipeline::infer::Mask, &[i32])> = checked.iter().map(|(m, i)| (m, i.as_slice())).collect();
        let report = pipeline::run::prompt_report_views(&refs, allowed.as_deref());
        Ok((settings, allowed, report))
    })
    .await
    .map_err(ApiError::internal)??;
    let (crate::server::JobSettings { params, segmenter, callback_url: callback }, allowed, prompt_report) = checked;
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
    let extra: Vec<(i64, Vec<u8>)> = prompt_views.iter().zip(&prompts).skip(1).map(|(&v, p)| (v as i64, p.clone())).collect();
    let new = jobs::NewJob {
        id: &id,
        owner: &owner,
        scan_id: &scan_id,
        idempotency_key: idem.as_deref(),
        params: &params_json,
        classes: classes_json.as_deref(),
        prompt: &prompts[0],
        prompt_view: prompt_views[0] as i64,
        extra_prompts: &extra,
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

/// The view numbers of a request's `count` prompts from its `prompt_view` fields: none (one
/// prompt, of view 0) or one per prompt, each a view at most once.
fn parse_prompt_views(fields: &[String], count: usize) -> ApiResult<Vec<usize>> {
    if fields.is_empty() && count == 1 {
        return Ok(vec![0]);
    }
    if fields.len() != count {
        return Err(ApiError::new(
            Code::InvalidPrompt,
            format!("{count} prompt fields but {} prompt_view fields: with more than one prompt, give each its view, in the same order", fields.len()),
        ));
    }
    let mut views = Vec::with_capacity(count);
    for t in fields.iter().map(|t| t.trim()) {
        let v: usize = match t {
            "" if count == 1 => 0,
            _ => t.parse().map_err(|_| ApiError::new(Code::InvalidPrompt, format!("prompt_view must be a view number (0, 1, ...), got {t:?}")))?,
        };
        if views.contains(&v) {
            return Err(ApiError::new(Code::InvalidPrompt, format!("two prompts annotate view {v}: merge them into one mask")));
        }
        views.push(v);
    }
    Ok(views)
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

pub(crate) fn job_json(r: &JobRow) -> Value {
    json!({
        "id": r.id,
        "scan_id": r.scan_id,
        "status": r.status.as_str(),
        "prompt_view": r.prompt_view,
        "prompt_views": std::iter::once(r.prompt_view)
            .chain(r.extra_prompt_views.as_deref().unwrap_or("").split(',').filter_map(|v| v.parse::<i64>().ok()))
            .collect::<Vec<_>>(),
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

pub(super) async fn fetch_job(st: &AppState, owner: &str, id: &JobId) -> ApiResult<JobRow> {
    jobs::get(&st.db, owner, &id.to_string()).await?.ok_or_else(|| ApiError::not_found("job"))
}

pub(super) async fn get_job(State(st): State<Arc<AppState>>, Extension(Owner(owner)): Extension<Owner>, Path(id): Path<String>) -> ApiResult<Json<Value>> {
    Ok(Json(job_json(&fetch_job(&st, &owner, &JobId::parse(&id)?).await?)))
}

pub(super) async fn list_jobs(State(st): State<Arc<AppState>>, Extension(Owner(owner)): Extension<Owner>, Query(p): Query<Page>) -> ApiResult<Json<Value>> {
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

pub(super) async fn cancel_job(State(st): State<Arc<AppState>>, Extension(Owner(owner)): Extension<Owner>, Path(id): Path<String>) -> ApiResult<Response> {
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

pub(super) async fn succeeded_job(st: &AppState, owner: &str, id: &JobId) -> ApiResult<String> {
    let row = fetch_job(st, owner, id).await?;
    if row.status != JobStatus::Succeeded {
        return Err(ApiError::new(Code::JobNotDone, format!("the job is {}; results exist once it has succeeded", row.status.as_str())));
    }
    Ok(row.id)
}

/// A result file, streamed from the storage; one byte range (`Range: bytes=A-B`, `A-`, `-N`)
/// is answered 206 with its `Content-Range`, so that a broken download resumes where it
/// stopped.
pub(super) async fn result_file(
    State(st): State<Arc<AppState>>,
    Extension(Owner(owner)): Extension<Owner>,
    Path(id): Path<String>,
    headers: axum::http::HeaderMap,
    ext: &'static str,
) -> ApiResult<Response> {
    let id = succeeded_job(&st, &owner, &JobId::parse(&id)?).await?;
    let files = jobs::result_files(&st.db, &id).await?;
    let files: Value = serde_json::from_str(&files).map_err(ApiError::internal)?;
    // A job finished before a format existed has no such file.
    let rel = files[ext]["path"]
        .as_str()
        .ok_or_else(|| ApiError::not_found(&format!("{ext} file for this job (it ran before bridgeseg wrote them; run it again)")))?;
    let range = crate::storage::parse_range(headers.get(header::RANGE).and_then(|v| v.to_str().ok()))
        .map_err(|_| ApiError::new(Code::InvalidRequest, "the Range header is not one byte range (bytes=FIRST-LAST, bytes=FIRST- or bytes=-COUNT)"))?;
    let download = match st.storage.download(rel, range).await.map_err(ApiError::internal)? {
        Ok(d) => d,
        Err(total) => {
            let mut r = ApiError::new(Code::RangeNotSatisfiable, format!("the range is outside the file's {total} bytes")).into_response();
            r.headers_mut().insert(header::CONTENT_RANGE, format!("bytes */{total}").parse().expect("a header value"));
            return Ok(r);
        }
    };
    let ct = match ext {
        "ply" => "application/ply",
        "las" => "application/vnd.las",
        "laz" => "application/vnd.laszip",
        "ifc" => "application/x-step",
        "preview" => "application/octet-stream",
        _ => "application/geo+json",
    };
    let span = download.span;
    let mut headers = vec![
        (header::CONTENT_TYPE, ct.to_string()),
        (header::CONTENT_LENGTH, (span.end - span.start).to_string()),
        (header::ACCEPT_RANGES, "bytes".to_string()),
        (
            header::CONTENT_DISPOSITION,
            match ext {
                "ifc" | "geojson" => format!("attachment; filename=\"{id}.inventory.{ext}\""),
                "preview" => format!("attachment; filename=\"{id}.preview.bin\""),
                _ => format!("attachment; filename=\"{id}.{ext}\""),
            },
        ),
    ];
    let status = if range.is_some() {
        headers.push((header::CONTENT_RANGE, format!("bytes {}-{}/{}", span.start, span.end.saturating_sub(1), span.total)));
        StatusCode::PARTIAL_CONTENT
    } else {
        StatusCode::OK
    };
    let mut r = Body::from_stream(download.body).into_response();
    *r.status_mut() = status;
    for (k, v) in headers {
        r.headers_mut().insert(k, v.parse().expect("a header value"));
    }
    Ok(r)
}

pub(super) async fn job_mask(
    State(st): State<Arc<AppState>>,
    Extension(Owner(owner)): Extension<Owner>,
    Path((id, k)): Path<(String, String)>,
) -> ApiResult<Response> {
    let id = succeeded_job(&st, &owner, &JobId::parse(&id)?).await?;
    let k: i64 = k.parse().map_err(|_| ApiError::not_found("view"))?;
    let png = jobs::mask(&st.db, &id, k).await?.ok_or_else(|| ApiError::not_found("view"))?;
    Ok(([(header::CONTENT_TYPE, "image/png")], png).into_response())
}

pub(super) async fn job_summary(State(st): State<Arc<AppState>>, Extension(Owner(owner)): Extension<Owner>, Path(id): Path<String>) -> ApiResult<Response> {
    let id = succeeded_job(&st, &owner, &JobId::parse(&id)?).await?;
    let inv = jobs::inventory(&st.db, &id).await?;
    Ok(([(header::CONTENT_TYPE, "application/json")], inv).into_response())
}

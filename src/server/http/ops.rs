//! The service's own routes: health, readiness, Prometheus metrics, the OpenAPI document.

use std::sync::Arc;

use crate::server::worker::ALIVE_WITHIN_MS;
use crate::store::{self, jobs, scans, workers, JobStatus};
use axum::extract::State;
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde_json::{json, Value};

use crate::server::error::ApiResult;
use crate::server::AppState;

use super::OPENAPI_YAML;

pub(super) async fn healthz() -> Json<Value> {
    Json(json!({"status": "up"}))
}

/// Ready when the database and the storage answer and, in a process that runs workers, all of its workers
/// run. Every role reports the live worker processes on the database (any replica's view of
/// the whole fleet) and the queue depth.
pub(super) async fn readyz(State(st): State<Arc<AppState>>) -> Response {
    let db_ok = store::ping(&st.db).await;
    let role = st.config.role;
    let local = st.workers_alive.load(std::sync::atomic::Ordering::SeqCst);
    let local_ok = !role.runs_workers() || local as usize == st.config.workers;
    let now = crate::server::now_ms();
    let fleet = if db_ok { workers::live(&st.db, now - ALIVE_WITHIN_MS).await.ok() } else { None };
    let depth = if db_ok { workers::queue_depth(&st.db).await.ok() } else { None };
    let storage_ok = st.storage.ping().await;
    let ready = db_ok && storage_ok && local_ok;
    let code = if ready { StatusCode::OK } else { StatusCode::SERVICE_UNAVAILABLE };
    let body = json!({
        "ready": ready,
        "role": role.as_str(),
        "database": db_ok,
        "backend": st.db.backend(),
        "storage": {"backend": st.storage.backend(), "ok": storage_ok},
        "worker_id": role.runs_workers().then_some(&st.worker_id),
        "workers_alive": local,
        "workers": if role.runs_workers() { st.config.workers } else { 0 },
        "live_workers": fleet,
        "queue": depth.map(|(jobs, scans)| json!({"jobs_queued": jobs, "scans_preparing": scans})),
    });
    (code, Json(body)).into_response()
}

pub(super) async fn metrics(State(st): State<Arc<AppState>>) -> ApiResult<Response> {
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

pub(super) async fn openapi() -> Response {
    // Parsed once: the document is embedded and does not change.
    static DOC: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    let doc = DOC
        .get_or_init(|| serde_json::to_string(&serde_yaml_ng::from_str::<Value>(OPENAPI_YAML).expect("the embedded OpenAPI document parses")).expect("JSON"));
    ([(header::CONTENT_TYPE, "application/json")], doc.clone()).into_response()
}

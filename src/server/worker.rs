//! Workers: scan preparation and segmentation jobs, claimed from SQLite with one atomic
//! `UPDATE … RETURNING`, held by a lease that a heartbeat renews. A server that dies leaves
//! its leases to expire; [`recover`] (at startup and periodically) puts expired jobs back in
//! the queue, or fails them after `max_attempts`. The pipeline runs in `spawn_blocking` on the
//! dedicated rayon pool, never on the async runtime.

use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context, Result};
use pipeline::io::{ReadOptions, WriteOptions};
use pipeline::params::Params;
use pipeline::progress::Progress;
use serde_json::{json, Value};
use sqlx::Row;
use tokio::task::JoinHandle;

use super::{now_ms, sha256_hex, AppState};

/// Jobs whose lease expired go back to the queue (or fail after `max_attempts`); scans
/// whose preparation was interrupted are retried the same way.
pub async fn recover(st: &AppState) -> Result<()> {
    let now = now_ms();
    let failed = json!({"code": "worker_lost", "message": format!("the worker running this job stopped {} times", st.config.max_attempts)}).to_string();
    sqlx::query("UPDATE jobs SET status = 'failed', error = ?, finished_at = ?, updated_at = ? WHERE status = 'running' AND lease_until < ? AND attempts >= ?")
        .bind(&failed)
        .bind(now)
        .bind(now)
        .bind(now)
        .bind(st.config.max_attempts)
        .execute(&st.db)
        .await?;
    let r = sqlx::query(
        "UPDATE jobs SET status = 'queued', stage = NULL, progress = 0, lease_until = NULL, updated_at = ? WHERE status = 'running' AND lease_until < ?",
    )
    .bind(now)
    .bind(now)
    .execute(&st.db)
    .await?;
    if r.rows_affected() > 0 {
        eprintln!("re-queued {} job(s) whose worker stopped", r.rows_affected());
    }
    let scan_failed = json!({"code": "worker_lost", "message": "preparing this scan stopped the worker repeatedly"}).to_string();
    sqlx::query("UPDATE scans SET status = 'failed', error = ?, updated_at = ? WHERE status = 'preparing' AND lease_until < ? AND attempts >= ?")
        .bind(&scan_failed)
        .bind(now)
        .bind(now)
        .bind(st.config.max_attempts)
        .execute(&st.db)
        .await?;
    Ok(())
}

/// Start the workers and the lease reaper.
pub fn spawn(st: Arc<AppState>) -> Vec<JoinHandle<()>> {
    let mut out = Vec::new();
    for _ in 0..st.config.workers {
        let st = st.clone();
        out.push(tokio::spawn(async move {
            st.workers_alive.fetch_add(1, Ordering::SeqCst);
            while !st.stopping.load(Ordering::SeqCst) {
                match step(&st).await {
                    Ok(true) => {}
                    Ok(false) => tokio::time::sleep(Duration::from_millis(200)).await,
                    Err(e) => {
                        eprintln!("worker: {e:#}");
                        tokio::time::sleep(Duration::from_secs(1)).await;
                    }
                }
            }
            st.workers_alive.fetch_sub(1, Ordering::SeqCst);
        }));
    }
    let reaper = st.clone();
    out.push(tokio::spawn(async move {
        let period = Duration::from_millis((reaper.config.lease_secs * 500).max(200));
        while !reaper.stopping.load(Ordering::SeqCst) {
            tokio::time::sleep(period).await;
            if let Err(e) = recover(&reaper).await {
                eprintln!("lease reaper: {e:#}");
            }
        }
    }));
    out
}

/// After the listener stopped: give running jobs the grace period, then re-queue them.
pub async fn shutdown(st: &AppState, workers: Vec<JoinHandle<()>>) {
    let grace = Duration::from_secs(st.config.shutdown_grace_secs);
    let all = futures_util::future::join_all(workers);
    if tokio::time::timeout(grace, all).await.is_err() {
        let now = now_ms();
        let _ = sqlx::query("UPDATE jobs SET status = 'queued', stage = NULL, progress = 0, lease_until = NULL, attempts = MAX(attempts - 1, 0), updated_at = ? WHERE status = 'running'")
            .bind(now)
            .execute(&st.db)
            .await;
        eprintln!("grace period over: running jobs re-queued");
    }
}

/// One unit of work; false when there was none.
async fn step(st: &Arc<AppState>) -> Result<bool> {
    let lease = now_ms() + (st.config.lease_secs * 1000) as i64;
    let now = now_ms();
    if let Some(r) = sqlx::query(
        "UPDATE scans SET lease_until = ?, attempts = attempts + 1, updated_at = ? \
         WHERE id = (SELECT id FROM scans WHERE status = 'preparing' AND (lease_until IS NULL OR lease_until < ?) AND attempts < ? ORDER BY created_at LIMIT 1) \
         RETURNING id, file, format",
    )
    .bind(lease)
    .bind(now)
    .bind(now)
    .bind(st.config.max_attempts)
    .fetch_optional(&st.db)
    .await?
    {
        prepare_scan(st, r.get("id"), r.get("file"), r.get("format")).await?;
        return Ok(true);
    }
    if let Some(r) = sqlx::query(
        "UPDATE jobs SET status = 'running', attempts = attempts + 1, lease_until = ?, started_at = COALESCE(started_at, ?), stage = 'starting', progress = 0, updated_at = ? \
         WHERE id = (SELECT id FROM jobs WHERE status = 'queued' ORDER BY created_at LIMIT 1) \
         RETURNING id, scan_id, params, classes, prompt",
    )
    .bind(lease)
    .bind(now)
    .bind(now)
    .fetch_optional(&st.db)
    .await?
    {
        run_job(st, r).await?;
        return Ok(true);
    }
    Ok(false)
}

/// Renew `table`'s lease on `id` every third of the lease while `work` runs.
async fn with_heartbeat<T: Send + 'static>(
    st: &Arc<AppState>,
    table: &'static str,
    id: &str,
    progress: Arc<JobProgress>,
    work: impl FnOnce() -> T + Send + 'static,
) -> Result<T> {
    let pool = st.pool.clone();
    let handle = tokio::task::spawn_blocking(move || pool.install(work));
    tokio::pin!(handle);
    let period = Duration::from_millis((st.config.lease_secs * 1000 / 3).max(100));
    loop {
        tokio::select! {
            r = &mut handle => return r.map_err(|e| anyhow!("worker task panicked: {e}")),
            _ = tokio::time::sleep(period) => {
                let lease = now_ms() + (st.config.lease_secs * 1000) as i64;
                if table == "jobs" {
                    let (stage, frac) = progress.get();
                    let cancel: Option<i64> = sqlx::query_scalar("UPDATE jobs SET lease_until = ?, stage = ?, progress = ?, updated_at = ? WHERE id = ? AND status = 'running' RETURNING cancel_requested")
                        .bind(lease).bind(stage).bind(frac).bind(now_ms()).bind(id).fetch_optional(&st.db).await?;
                    if cancel != Some(0) {
                        progress.cancel.store(true, Ordering::SeqCst);
                    }
                } else {
                    sqlx::query("UPDATE scans SET lease_until = ? WHERE id = ?").bind(lease).bind(id).execute(&st.db).await?;
                }
            }
        }
    }
}

/// Stage and fraction of a running job, written by the pipeline, read by the heartbeat.
#[derive(Default)]
pub struct JobProgress {
    state: Mutex<(String, u64, u64)>,
    /// Set when the job is to stop.
    pub cancel: AtomicBool,
}

/// Overall progress: the stages' shares of a typical run (bench/segment, Table 7).
const STAGES: [(&str, f64, f64); 7] = [
    ("reading", 0.0, 0.05),
    ("voxelising", 0.05, 0.07),
    ("visibility", 0.07, 0.2),
    ("rendering", 0.2, 0.3),
    ("segmenting views", 0.3, 0.45),
    ("voting", 0.45, 0.6),
    ("refining", 0.6, 0.95),
];

impl JobProgress {
    fn get(&self) -> (String, f64) {
        let s = self.state.lock().expect("progress lock");
        let frac = if s.1 == 0 { 0.0 } else { (s.2 as f64 / s.1 as f64).min(1.0) };
        let (lo, hi) = STAGES.iter().find(|x| x.0 == s.0).map_or((0.95, 1.0), |x| (x.1, x.2));
        (s.0.clone(), lo + (hi - lo) * frac)
    }
}

impl pipeline::progress::Progress for JobProgress {
    fn start(&self, stage: &str, total: u64) {
        *self.state.lock().expect("progress lock") = (stage.to_string(), total, 0);
    }
    fn advance(&self, n: u64) {
        self.state.lock().expect("progress lock").2 += n;
    }
}

fn read_scan(st: &AppState, file: &str, format: Option<&str>) -> Result<pipeline::cloud::PointCloud> {
    let path = st.path(file);
    let f = std::fs::File::open(&path).with_context(|| format!("cannot open {}", path.display()))?;
    let name = format.map(|f| format!("scan.{f}"));
    Ok(pipeline::io::read_file(f, name.as_deref(), &ReadOptions { max_points: st.config.max_points, ..Default::default() })?)
}

fn error_json(code: &str, e: &anyhow::Error) -> String {
    json!({"code": code, "message": format!("{e:#}")}).to_string()
}

async fn prepare_scan(st: &Arc<AppState>, id: String, file: String, format: Option<String>) -> Result<()> {
    let st2 = st.clone();
    let id2 = id.clone();
    let out = with_heartbeat(st, "scans", &id, Arc::new(JobProgress::default()), move || -> Result<(usize, Value, Value)> {
        let cloud = read_scan(&st2, &file, format.as_deref())?;
        let params = Params::default();
        let mv = pipeline::run::multiview(&cloud, &params, &pipeline::progress::Silent)?;
        let dir = st2.path(&format!("scans/{id2}/views"));
        let tmp = st2.path(&format!("scans/{id2}/views.tmp"));
        let _ = std::fs::remove_dir_all(&tmp);
        crate::views::write_views(&tmp, &cloud, &mv, &params)?;
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::rename(&tmp, &dir)?;
        let (lo, hi) = cloud.world_bounds();
        let info = json!({
            "format": cloud.source.format.name(),
            "detail": cloud.source.detail,
            "bounds": {"min": lo.to_array(), "max": hi.to_array()},
            "properties": cloud.attributes.iter().map(|a| a.name.clone()).collect::<Vec<_>>(),
            "has_color": cloud.color.is_some(),
            "warnings": cloud.source.warnings,
        });
        Ok((cloud.len(), info, crate::views::views_json(&cloud, &mv, &params)))
    })
    .await?;
    let now = now_ms();
    match out {
        Ok((points, info, views)) => {
            sqlx::query("UPDATE scans SET status = 'ready', points = ?, info = ?, views = ?, lease_until = NULL, updated_at = ? WHERE id = ?")
                .bind(points as i64)
                .bind(info.to_string())
                .bind(views.to_string())
                .bind(now)
                .bind(&id)
                .execute(&st.db)
                .await?;
        }
        Err(e) => {
            let code = if e.downcast_ref::<pipeline::io::IoError>().is_some_and(|e| matches!(e, pipeline::io::IoError::TooManyPoints { .. })) {
                "too_many_points"
            } else {
                "invalid_scan"
            };
            sqlx::query("UPDATE scans SET status = 'failed', error = ?, lease_until = NULL, updated_at = ? WHERE id = ?")
                .bind(error_json(code, &e))
                .bind(now)
                .bind(&id)
                .execute(&st.db)
                .await?;
        }
    }
    Ok(())
}

/// What a finished job leaves behind.
struct JobOutput {
    summary: Value,
    timings: Value,
    masks: Vec<Vec<u8>>,
    labels_deflate: Vec<u8>,
    points: usize,
    files: Value,
    inventory: Value,
}

async fn run_job(st: &Arc<AppState>, r: sqlx::sqlite::SqliteRow) -> Result<()> {
    let id: String = r.get("id");
    let scan_id: String = r.get("scan_id");
    let params_text: String = r.get("params");
    let classes: Option<String> = r.get("classes");
    let prompt: Vec<u8> = r.get("prompt");
    let scan = sqlx::query("SELECT file, format FROM scans WHERE id = ?").bind(&scan_id).fetch_one(&st.db).await?;
    let (file, format): (String, Option<String>) = (scan.get("file"), scan.get("format"));
    let progress = Arc::new(JobProgress::default());
    let (st2, id2, pr) = (st.clone(), id.clone(), progress.clone());
    let t0 = Instant::now();
    let out = with_heartbeat(st, "jobs", &id, progress.clone(), move || -> Result<JobOutput> {
        let super::JobSettings { params, segmenter, .. } = super::JobSettings::from_value(serde_json::from_str(&params_text)?).map_err(|e| anyhow!(e))?;
        let allowed: Option<Vec<u8>> = classes.map(|c| serde_json::from_str(&c)).transpose()?;
        let mask = crate::segment::prompt_from_png(&prompt)?;
        pr.start("reading", 1);
        let t_read = Instant::now();
        let cloud = read_scan(&st2, &file, format.as_deref())?;
        let t_read = t_read.elapsed().as_secs_f64();
        let kind = if segmenter == "seggpt" { crate::segment::SegmenterKind::Seggpt } else { crate::segment::SegmenterKind::Builtin };
        let t_all = Instant::now();
        let mv = pipeline::run::multiview(&cloud, &params, pr.as_ref())?;
        pipeline::run::validate_prompt(&mask, &mv.views[0], allowed.as_deref())?;
        let threads = rayon::current_num_threads();
        let seg = crate::segment::make_segmenter(kind, st2.config.seggpt_model.as_deref(), None, threads, &cloud, &mv, &params)?;
        let cancel = || pr.cancel.load(Ordering::SeqCst);
        let result = pipeline::run::segment(&cloud, &mv, seg.as_ref(), &mask, &params, &cancel, pr.as_ref())?;
        let summary = crate::segment::summary_json(&cloud, &mv, &result, &params, seg.name(), t_all.elapsed().as_secs_f64());
        pr.start("writing", 3);
        let dir = st2.path(&format!("jobs/{id2}"));
        std::fs::create_dir_all(&dir)?;
        let mut files = json!({});
        for ext in ["ply", "las", "laz"] {
            let rel = format!("jobs/{id2}/result.{ext}");
            crate::files::write_cloud(&st2.path(&rel), &cloud, Some(&result.labels), &WriteOptions::default())?;
            let bytes = std::fs::read(st2.path(&rel))?;
            files[ext] = json!({"path": rel, "bytes": bytes.len(), "sha256": sha256_hex(&bytes)});
            pr.advance(1);
        }
        let masks = result.masks.iter().map(|m| crate::imageio::encode_png(m.width, m.height, 1, &m.data)).collect::<Result<Vec<_>>>()?;
        let mut enc = flate2::write::DeflateEncoder::new(Vec::new(), flate2::Compression::fast());
        enc.write_all(&result.labels)?;
        let labels_deflate = enc.finish()?;
        let mut timings = summary["timings"].clone();
        timings["reading"] = json!(t_read);
        Ok(JobOutput { inventory: super::inventory::inventory(&cloud, &result.labels), summary, timings, masks, labels_deflate, points: cloud.len(), files })
    })
    .await?;
    let now = now_ms();
    let outcome = match out {
        Ok(o) => {
            let mut tx = st.db.begin().await?;
            sqlx::query("DELETE FROM masks WHERE job_id = ?").bind(&id).execute(&mut *tx).await?;
            for (k, png) in o.masks.iter().enumerate() {
                sqlx::query("INSERT INTO masks (job_id, view, png) VALUES (?, ?, ?)").bind(&id).bind(k as i64).bind(png).execute(&mut *tx).await?;
            }
            sqlx::query("INSERT OR REPLACE INTO results (job_id, points, labels, files, inventory) VALUES (?, ?, ?, ?, ?)")
                .bind(&id)
                .bind(o.points as i64)
                .bind(&o.labels_deflate)
                .bind(o.files.to_string())
                .bind(o.inventory.to_string())
                .execute(&mut *tx)
                .await?;
            sqlx::query("UPDATE jobs SET status = 'succeeded', stage = 'done', progress = 1, summary = ?, timings = ?, lease_until = NULL, finished_at = ?, updated_at = ? WHERE id = ? AND status = 'running'")
                .bind(o.summary.to_string())
                .bind(o.timings.to_string())
                .bind(now)
                .bind(now)
                .bind(&id)
                .execute(&mut *tx)
                .await?;
            tx.commit().await?;
            let mut m = st.stage_seconds.lock().expect("metrics lock");
            for (stage, key) in [
                ("multiview_projection", "multiview_projection"),
                ("inference_2d", "inference_2d"),
                ("segmentation_3d", "segmentation_3d"),
                ("reading", "reading"),
            ] {
                if let Some(s) = o.timings[key].as_f64() {
                    let e = m.entry(stage.to_string()).or_insert((0.0, 0));
                    e.0 += s;
                    e.1 += 1;
                }
            }
            "succeeded"
        }
        Err(e)
            if progress.cancel.load(Ordering::SeqCst)
                || e.downcast_ref::<pipeline::error::Error>().is_some_and(|e| matches!(e, pipeline::error::Error::Cancelled)) =>
        {
            sqlx::query("UPDATE jobs SET status = 'cancelled', lease_until = NULL, finished_at = ?, updated_at = ? WHERE id = ?")
                .bind(now)
                .bind(now)
                .bind(&id)
                .execute(&st.db)
                .await?;
            let _ = std::fs::remove_dir_all(st.path(&format!("jobs/{id}")));
            "cancelled"
        }
        Err(e) => {
            let code = if e.downcast_ref::<pipeline::error::Error>().is_some_and(|e| matches!(e, pipeline::error::Error::Prompt(_))) {
                "invalid_prompt"
            } else {
                "pipeline_failed"
            };
            sqlx::query("UPDATE jobs SET status = 'failed', error = ?, lease_until = NULL, finished_at = ?, updated_at = ? WHERE id = ?")
                .bind(error_json(code, &e))
                .bind(now)
                .bind(now)
                .bind(&id)
                .execute(&st.db)
                .await?;
            "failed"
        }
    };
    eprintln!("job {id}: {outcome} after {:.1} s", t0.elapsed().as_secs_f64());
    notify(st, &id).await;
    Ok(())
}

/// Whether a callback URL may be used: plain http to a host in `webhook_hosts`.
pub fn check_callback(config: &super::Config, url: &str) -> Result<(), String> {
    let rest = url.strip_prefix("http://").ok_or("callback_url must be an http:// URL")?;
    let hostport = rest.split('/').next().unwrap_or("");
    let host = hostport.rsplit_once(':').map_or(hostport, |(h, _)| h);
    if !config.webhook_hosts.iter().any(|h| h.eq_ignore_ascii_case(host)) {
        return Err(format!("host {host:?} is not in the server's webhook_hosts"));
    }
    Ok(())
}

/// POST the finished job's JSON to its callback_url, signed with HMAC-SHA256 of the body in
/// `X-Bridgeseg-Signature: sha256=HEX`; 5 attempts with exponential backoff from 1 s.
async fn notify(st: &Arc<AppState>, id: &str) {
    let Ok(Some(r)) = sqlx::query("SELECT * FROM jobs WHERE id = ?").bind(id).fetch_optional(&st.db).await else { return };
    let params: Value = serde_json::from_str(&r.get::<String, _>("params")).unwrap_or_default();
    let Some(url) = params["callback_url"].as_str().map(String::from) else { return };
    if check_callback(&st.config, &url).is_err() {
        return;
    }
    let body = json!({"id": id, "status": r.get::<String, _>("status"), "scan_id": r.get::<String, _>("scan_id"), "finished_at": r.get::<Option<i64>, _>("finished_at")}).to_string();
    let sig = {
        use hmac::Mac;
        let mut mac = hmac::Hmac::<sha2::Sha256>::new_from_slice(st.config.webhook_secret.as_deref().unwrap_or("").as_bytes()).expect("any key length");
        mac.update(body.as_bytes());
        hex::encode(mac.finalize().into_bytes())
    };
    let st = st.clone();
    tokio::spawn(async move {
        let mut wait = Duration::from_secs(1);
        for attempt in 1..=5 {
            match post(&url, &body, &sig).await {
                Ok(code) if (200..300).contains(&code) => return,
                Ok(code) => eprintln!("webhook {url}: HTTP {code} (attempt {attempt})"),
                Err(e) => eprintln!("webhook {url}: {e:#} (attempt {attempt})"),
            }
            if st.stopping.load(Ordering::SeqCst) {
                return;
            }
            tokio::time::sleep(wait).await;
            wait *= 2;
        }
    });
}

/// A minimal HTTP/1.1 POST (plain http only); returns the status code.
async fn post(url: &str, body: &str, sig: &str) -> Result<u16> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let rest = url.strip_prefix("http://").context("http only")?;
    let (hostport, path) = rest.split_once('/').map_or((rest, "/".to_string()), |(h, p)| (h, format!("/{p}")));
    let addr = if hostport.contains(':') { hostport.to_string() } else { format!("{hostport}:80") };
    let mut s = tokio::time::timeout(Duration::from_secs(10), tokio::net::TcpStream::connect(&addr)).await??;
    let req = format!(
        "POST {path} HTTP/1.1\r\nHost: {hostport}\r\nContent-Type: application/json\r\nX-Bridgeseg-Signature: sha256={sig}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    s.write_all(req.as_bytes()).await?;
    let mut head = vec![0u8; 64];
    let n = tokio::time::timeout(Duration::from_secs(10), s.read(&mut head)).await??;
    let line = String::from_utf8_lossy(&head[..n]);
    line.split_whitespace().nth(1).and_then(|c| c.parse().ok()).context("no HTTP status line")
}

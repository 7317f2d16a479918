//! Workers: scan preparation and segmentation jobs, claimed from SQLite with one atomic
//! `UPDATE … RETURNING`, held by a lease that a heartbeat renews every second.
//!
//! Each claimed unit runs as a task process ([`super::task`]): cancelling it, its wall-clock
//! limit and a server shutdown kill the process, so every stage stops within a tick; a task
//! that panics or runs out of its memory limit fails with its own code and is not retried;
//! a task that crashes (a signal) is retried once and quarantined when it crashes again.
//! A server that dies leaves its leases to expire; [`recover`] (at startup and periodically)
//! puts those jobs back in the queue: such an interruption says nothing about the job, so its
//! attempt is given back and it is counted apart (`interruptions`).
//!
//! Scheduling policy (one per worker, documented in the README): a waiting job is taken
//! before a waiting scan preparation, except that after [`JOBS_PER_SCAN`] jobs in a row a
//! waiting scan goes first, so neither kind starves. Within a kind, the tenant whose last
//! claim is oldest goes first (round-robin between tenants), then the oldest item.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use serde_json::{json, Value};
use sqlx::Row;
use tokio::io::{AsyncBufReadExt, AsyncReadExt};
use tokio::task::JoinHandle;

use super::task::{scrub_paths, TaskKind, TaskSpec, EXIT_ERROR};
use super::{now_ms, AppState};

/// Jobs a worker takes in a row while scans wait, before it prepares one scan.
pub const JOBS_PER_SCAN: u32 = 2;

/// How often a running task's lease, progress and cancel flag are written and read.
const TICK: Duration = Duration::from_millis(1000);

/// A task whose disk filled up waits this long before it is claimed again.
const STORAGE_RETRY_MS: i64 = 30_000;

/// Crashes (task process ended by a signal) after which a job or scan is quarantined.
const MAX_CRASHES: i64 = 2;

/// What one call of [`try_execute_next`] did.
#[derive(Debug, PartialEq, Eq)]
pub enum Outcome {
    /// A scan preparation or a job ran (to any end).
    Ran,
    /// Nothing was waiting.
    Empty,
}

/// Cancellation of one running task, shared between the worker and the routes.
#[derive(Default)]
pub struct TaskControl {
    cancel: AtomicBool,
    notify: tokio::sync::Notify,
    done: tokio::sync::Notify,
    finished: AtomicBool,
}

impl TaskControl {
    /// Ask the task to stop; the worker kills its process at once.
    pub fn cancel(&self) {
        self.cancel.store(true, Ordering::SeqCst);
        self.notify.notify_waiters();
        self.notify.notify_one();
    }
    /// Wait (at most `limit`) until the worker has finished with the task and cleaned up.
    pub async fn wait_done(&self, limit: Duration) {
        let deadline = tokio::time::Instant::now() + limit;
        loop {
            // Registered before the flag is read, so a finish in between is not missed.
            let done = self.done.notified();
            tokio::pin!(done);
            done.as_mut().enable();
            if self.finished.load(Ordering::SeqCst) || tokio::time::timeout_at(deadline, done).await.is_err() {
                return;
            }
        }
    }
}

/// Running tasks by scan or job id.
#[derive(Default)]
pub struct Running(Mutex<HashMap<String, Arc<TaskControl>>>);

impl Running {
    /// The control of a running task.
    pub fn get(&self, id: &str) -> Option<Arc<TaskControl>> {
        self.0.lock().expect("running lock").get(id).cloned()
    }
    fn insert(&self, id: &str) -> Arc<TaskControl> {
        let c = Arc::new(TaskControl::default());
        self.0.lock().expect("running lock").insert(id.to_string(), c.clone());
        c
    }
    fn remove(&self, id: &str) {
        if let Some(c) = self.0.lock().expect("running lock").remove(id) {
            c.finished.store(true, Ordering::SeqCst);
            c.done.notify_waiters();
        }
    }
}

/// The stage a job is in while the server stores its results (the only work of a job that
/// runs in the server's own process).
const STORING: &str = "storing results";

/// Jobs and scans whose lease expired (their server stopped) go back to the queue.
///
/// An interrupted attempt is given back and counted in `interruptions`: the task ran in its
/// own process, so a server that stopped says nothing about the job, and a job killed in
/// every one of 30 random `kill -9` rounds must not fail (bench/crashloop). Only a server
/// that stopped while storing the job's results, the one step in its own process, counts as
/// the job's crash (retried once, then quarantined). After `max_interruptions` the job fails
/// `worker_lost`, a bound for what no rule foresaw.
pub async fn recover(st: &AppState) -> Result<()> {
    let now = now_ms();
    let quarantined =
        json!({"code": "quarantined", "message": "the server stopped twice while storing this job's results: quarantined, not retried"}).to_string();
    sqlx::query(
        "UPDATE jobs SET status = 'failed', error = ?, crashes = crashes + 1, lease_until = NULL, finished_at = ?, updated_at = ? \
         WHERE status = 'running' AND lease_until < ? AND stage = ? AND crashes + 1 >= ?",
    )
    .bind(&quarantined)
    .bind(now)
    .bind(now)
    .bind(now)
    .bind(STORING)
    .bind(MAX_CRASHES)
    .execute(&st.db)
    .await?;
    sqlx::query(
        "UPDATE jobs SET status = 'queued', stage = NULL, progress = 0, lease_until = NULL, crashes = crashes + 1, updated_at = ? \
         WHERE status = 'running' AND lease_until < ? AND stage = ?",
    )
    .bind(now)
    .bind(now)
    .bind(STORING)
    .execute(&st.db)
    .await?;
    let failed = json!({"code": "worker_lost", "message": format!("the server running this job stopped {} times while it ran", st.config.max_interruptions)})
        .to_string();
    sqlx::query(
        "UPDATE jobs SET status = 'failed', error = ?, interruptions = interruptions + 1, lease_until = NULL, finished_at = ?, updated_at = ? \
         WHERE status = 'running' AND lease_until < ? AND interruptions + 1 >= ?",
    )
    .bind(&failed)
    .bind(now)
    .bind(now)
    .bind(now)
    .bind(st.config.max_interruptions)
    .execute(&st.db)
    .await?;
    let r = sqlx::query(
        "UPDATE jobs SET status = 'queued', stage = NULL, progress = 0, lease_until = NULL, attempts = MAX(attempts - 1, 0), \
         interruptions = interruptions + 1, updated_at = ? WHERE status = 'running' AND lease_until < ?",
    )
    .bind(now)
    .bind(now)
    .execute(&st.db)
    .await?;
    if r.rows_affected() > 0 {
        tracing::info!("re-queued {} job(s) whose server stopped", r.rows_affected());
    }
    let scan_failed = json!({"code": "worker_lost", "message": "the server preparing this scan stopped repeatedly"}).to_string();
    sqlx::query(
        "UPDATE scans SET status = 'failed', error = ?, lease_until = NULL, updated_at = ? \
         WHERE status = 'preparing' AND lease_until < ? AND interruptions + 1 >= ?",
    )
    .bind(&scan_failed)
    .bind(now)
    .bind(now)
    .bind(st.config.max_interruptions)
    .execute(&st.db)
    .await?;
    sqlx::query(
        "UPDATE scans SET lease_until = NULL, attempts = MAX(attempts - 1, 0), interruptions = interruptions + 1, updated_at = ? \
         WHERE status = 'preparing' AND lease_until < ?",
    )
    .bind(now)
    .bind(now)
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
            let mut sched = Scheduler::default();
            while !st.stopping.load(Ordering::SeqCst) {
                match try_execute_next(&st, &mut sched).await {
                    Ok(Outcome::Ran) => {}
                    Ok(Outcome::Empty) => tokio::time::sleep(Duration::from_millis(200)).await,
                    Err(e) => {
                        tracing::error!("worker: {e:#}");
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
                tracing::error!("lease reaper: {e:#}");
            }
        }
    }));
    out
}

/// After the listener stopped: give running jobs what is left of the grace period, then
/// re-queue them (their task processes are killed when the runtime drops them, and exit by
/// themselves when the server is gone).
pub async fn shutdown(st: &AppState, workers: Vec<JoinHandle<()>>, deadline: tokio::time::Instant) {
    let all = futures_util::future::join_all(workers);
    if tokio::time::timeout_at(deadline, all).await.is_err() {
        let now = now_ms();
        let _ = sqlx::query("UPDATE jobs SET status = 'queued', stage = NULL, progress = 0, lease_until = NULL, attempts = MAX(attempts - 1, 0), updated_at = ? WHERE status = 'running'")
            .bind(now)
            .execute(&st.db)
            .await;
        let _ = sqlx::query("UPDATE scans SET lease_until = NULL, attempts = MAX(attempts - 1, 0) WHERE status = 'preparing' AND lease_until IS NOT NULL")
            .execute(&st.db)
            .await;
        tracing::warn!("grace period over: running jobs re-queued");
    }
}

/// A worker's scheduling state (see the module docs).
#[derive(Default)]
pub struct Scheduler {
    jobs_in_a_row: u32,
}

/// Claim and run the next unit of work by the scheduling policy.
pub async fn try_execute_next(st: &Arc<AppState>, sched: &mut Scheduler) -> Result<Outcome> {
    let scan_first = sched.jobs_in_a_row >= JOBS_PER_SCAN;
    for kind in if scan_first { [TaskKind::Prepare, TaskKind::Job] } else { [TaskKind::Job, TaskKind::Prepare] } {
        match kind {
            TaskKind::Prepare => {
                if let Some(r) = claim_scan(st).await? {
                    sched.jobs_in_a_row = 0;
                    prepare_scan(st, r.get("id"), r.get("file"), r.get("format")).await?;
                    return Ok(Outcome::Ran);
                }
            }
            TaskKind::Job => {
                if let Some(r) = claim_job(st).await? {
                    sched.jobs_in_a_row += 1;
                    run_job(st, r).await?;
                    return Ok(Outcome::Ran);
                }
            }
        }
    }
    sched.jobs_in_a_row = 0;
    Ok(Outcome::Empty)
}

async fn claim_scan(st: &AppState) -> Result<Option<sqlx::sqlite::SqliteRow>> {
    let now = now_ms();
    let lease = now + (st.config.lease_secs * 1000) as i64;
    Ok(sqlx::query(
        "UPDATE scans SET lease_until = ?1, attempts = attempts + 1, claimed_at = ?2, updated_at = ?2 \
         WHERE id = (SELECT s.id FROM scans s WHERE s.status = 'preparing' AND (s.lease_until IS NULL OR s.lease_until < ?2) \
                     AND COALESCE(s.not_before, 0) <= ?2 \
                     ORDER BY (SELECT COALESCE(MAX(t.claimed_at), 0) FROM scans t WHERE t.owner = s.owner), s.created_at LIMIT 1) \
         RETURNING id, file, format",
    )
    .bind(lease)
    .bind(now)
    .fetch_optional(&st.db)
    .await?)
}

async fn claim_job(st: &AppState) -> Result<Option<sqlx::sqlite::SqliteRow>> {
    let now = now_ms();
    let lease = now + (st.config.lease_secs * 1000) as i64;
    Ok(sqlx::query(
        "UPDATE jobs SET status = 'running', attempts = attempts + 1, lease_until = ?1, started_at = COALESCE(started_at, ?2), claimed_at = ?2, \
                stage = 'starting', progress = 0, updated_at = ?2 \
         WHERE id = (SELECT j.id FROM jobs j WHERE j.status = 'queued' AND COALESCE(j.not_before, 0) <= ?2 \
                     ORDER BY (SELECT COALESCE(MAX(k.claimed_at), 0) FROM jobs k WHERE k.owner = j.owner), j.created_at LIMIT 1) \
         RETURNING id, scan_id, params, classes, prompt, prompt_view, crashes",
    )
    .bind(lease)
    .bind(now)
    .fetch_optional(&st.db)
    .await?)
}

/// Stage and fraction of a running task, from its progress lines, read by the heartbeat.
#[derive(Default)]
pub struct JobProgress {
    state: Mutex<(String, u64, u64)>,
    changed_stage: AtomicBool,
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
    /// Apply one `progress STAGE TOTAL DONE` line.
    fn line(&self, line: &str) {
        let mut it = line.split(' ');
        if it.next() != Some("progress") {
            return;
        }
        let (Some(stage), Some(total), Some(done)) = (it.next(), it.next(), it.next()) else { return };
        let stage = stage.replace('_', " ");
        let mut s = self.state.lock().expect("progress lock");
        if s.0 != stage {
            self.changed_stage.store(true, Ordering::SeqCst);
        }
        *s = (stage, total.parse().unwrap_or(0), done.parse().unwrap_or(0));
    }
}

/// Why the server ended a task.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Stopped {
    Cancelled,
    TimedOut,
    Shutdown,
}

/// How a task process ended.
struct Ended {
    status: std::process::ExitStatus,
    stopped: Option<Stopped>,
    stderr: String,
}

impl Ended {
    fn signal(&self) -> Option<i32> {
        std::os::unix::process::ExitStatusExt::signal(&self.status)
    }
}

/// Run `spec` as a task process while renewing the lease of `table`/`id` every [`TICK`]
/// (with the progress, for jobs), until it exits, is cancelled, times out or the server
/// stops.
async fn run_task(
    st: &Arc<AppState>,
    table: &'static str,
    id: &str,
    spec: &TaskSpec,
    control: &TaskControl,
    limit: Duration,
    progress: &JobProgress,
) -> Result<Ended> {
    let spec_path = spec.out_dir.join("spec.json");
    tokio::fs::write(&spec_path, serde_json::to_vec(spec)?).await.context("cannot write the task spec")?;
    let mut cmd = tokio::process::Command::new(&st.task_exe);
    match &st.config.task_fault {
        Some(f) => cmd.env("BRIDGESEG_TASK_FAULT", f),
        None => cmd.env_remove("BRIDGESEG_TASK_FAULT"),
    };
    let mut child = cmd
        .arg("--quiet")
        .arg("run-task")
        .arg(&spec_path)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .context("cannot start the task process")?;
    let mut lines = tokio::io::BufReader::new(child.stdout.take().expect("piped")).lines();
    let mut stderr = child.stderr.take().expect("piped");
    let stderr_task = tokio::spawn(async move {
        // The last 16 KB of the task's stderr: a panic message or an allocation failure.
        let mut tail: Vec<u8> = Vec::new();
        let mut buf = [0u8; 4096];
        while let Ok(n) = stderr.read(&mut buf).await {
            if n == 0 {
                break;
            }
            tail.extend_from_slice(&buf[..n]);
            if tail.len() > 16 << 10 {
                tail.drain(..tail.len() - (16 << 10));
            }
        }
        String::from_utf8_lossy(&tail).to_string()
    });
    let deadline = tokio::time::Instant::now() + limit;
    let mut tick = tokio::time::interval(TICK);
    let mut stopped = None;
    let mut stdout_open = true;
    let status = loop {
        tokio::select! {
            status = child.wait() => break status?,
            line = lines.next_line(), if stdout_open => match line {
                Ok(Some(l)) => {
                    progress.line(&l);
                    if progress.changed_stage.swap(false, Ordering::SeqCst) && table == "jobs" {
                        heartbeat(st, table, id, progress).await?;
                    }
                }
                _ => stdout_open = false,
            },
            _ = tick.tick() => {
                if heartbeat(st, table, id, progress).await? {
                    control.cancel();
                }
                if st.stopping.load(Ordering::SeqCst) && st.shutdown_deadline().is_some_and(|d| tokio::time::Instant::now() >= d) && stopped.is_none() {
                    stopped = Some(Stopped::Shutdown);
                    let _ = child.start_kill();
                }
            }
            _ = control.notify.notified(), if stopped.is_none() => {
                if control.cancel.load(Ordering::SeqCst) {
                    stopped = Some(Stopped::Cancelled);
                    let _ = child.start_kill();
                }
            }
            _ = tokio::time::sleep_until(deadline), if stopped.is_none() => {
                stopped = Some(Stopped::TimedOut);
                let _ = child.start_kill();
            }
        }
    };
    // A cancel that arrived while the task was already exiting still counts as a cancel.
    if stopped.is_none() && control.cancel.load(Ordering::SeqCst) && !status.success() {
        stopped = Some(Stopped::Cancelled);
    }
    let stderr = stderr_task.await.unwrap_or_default();
    Ok(Ended { status, stopped, stderr })
}

/// Renew the lease (and for jobs write the progress); true when a cancel was requested.
async fn heartbeat(st: &AppState, table: &'static str, id: &str, progress: &JobProgress) -> Result<bool> {
    let lease = now_ms() + (st.config.lease_secs * 1000) as i64;
    if table == "jobs" {
        let (stage, frac) = progress.get();
        let cancel: Option<i64> = sqlx::query_scalar(
            "UPDATE jobs SET lease_until = ?, stage = ?, progress = ?, updated_at = ? WHERE id = ? AND status = 'running' RETURNING cancel_requested",
        )
        .bind(lease)
        .bind(stage)
        .bind(frac)
        .bind(now_ms())
        .bind(id)
        .fetch_optional(&st.db)
        .await?;
        Ok(cancel != Some(0))
    } else {
        let r = sqlx::query("UPDATE scans SET lease_until = ? WHERE id = ? AND status = 'preparing'").bind(lease).bind(id).execute(&st.db).await?;
        Ok(r.rows_affected() == 0)
    }
}

/// `{code, message}` of a failed task, with server paths cut from the message.
fn error_json(code: &str, message: &str) -> String {
    json!({"code": code, "message": scrub_paths(message)}).to_string()
}

/// How a task ended, as the row sees it.
enum Verdict {
    /// outcome.json `ok`.
    Ok(Value),
    /// Failed for good with this code and message.
    Failed(String, String),
    /// Back to the queue: the disk was full (after a delay), or the task crashed once.
    Retry { delay_ms: i64, crashed: bool, reason: String },
    /// Cancelled by the client.
    Cancelled,
    /// The server is stopping; the row is re-queued by the shutdown.
    Shutdown,
}

/// Read the verdict of an ended task.
async fn verdict(ended: &Ended, out_dir: &Path, crashes_before: i64, what: &str, limit: Duration) -> Verdict {
    match ended.stopped {
        Some(Stopped::Cancelled) => return Verdict::Cancelled,
        Some(Stopped::Shutdown) => return Verdict::Shutdown,
        Some(Stopped::TimedOut) => {
            return Verdict::Failed("timeout".into(), format!("the {what} ran longer than this server's limit of {} s", limit.as_secs()));
        }
        None => {}
    }
    let outcome: Option<Value> = tokio::fs::read(out_dir.join("outcome.json")).await.ok().and_then(|b| serde_json::from_slice(&b).ok());
    if ended.status.success() {
        if let Some(v) = outcome.as_ref().and_then(|o| o.get("ok")) {
            return Verdict::Ok(v.clone());
        }
        return Verdict::Failed("internal".into(), format!("the {what} ended without a result"));
    }
    if ended.status.code() == Some(EXIT_ERROR) {
        if let Some(e) = outcome.as_ref().and_then(|o| o.get("error")) {
            let code = e["code"].as_str().unwrap_or("pipeline_failed").to_string();
            let message = e["message"].as_str().unwrap_or("").to_string();
            if code == "insufficient_storage" {
                return Verdict::Retry { delay_ms: STORAGE_RETRY_MS, crashed: false, reason: message };
            }
            return Verdict::Failed(code, message);
        }
    }
    let last_line = |pat: &str| ended.stderr.lines().rev().find(|l| l.contains(pat)).map(str::trim).map(String::from);
    if let Some(line) = last_line("memory allocation of") {
        return Verdict::Failed("out_of_memory".into(), format!("the {what} needed more memory than this server's limit allows ({line})"));
    }
    if ended.status.code() == Some(101) {
        let why = last_line("panicked at").map(|l| ended.stderr.lines().skip_while(|x| x.trim() != l).nth(1).unwrap_or(&l).trim().to_string());
        return Verdict::Failed("pipeline_panicked".into(), format!("the {what} hit an internal error: {}", why.unwrap_or_else(|| "panic".into())));
    }
    let reason = match (ended.signal(), ended.status.code()) {
        (Some(sig), _) => format!("the {what}'s process was ended by signal {sig}"),
        (None, Some(c)) => format!("the {what}'s process exited with code {c}"),
        (None, None) => format!("the {what}'s process ended"),
    };
    if crashes_before + 1 >= MAX_CRASHES {
        return Verdict::Failed("quarantined".into(), format!("{reason}, {} times: quarantined, not retried", crashes_before + 1));
    }
    Verdict::Retry { delay_ms: 0, crashed: true, reason }
}

/// An empty task output directory at `dir` (what a crashed attempt left there is removed).
async fn fresh_dir(dir: PathBuf) -> Result<PathBuf> {
    let _ = tokio::fs::remove_dir_all(&dir).await;
    tokio::fs::create_dir_all(&dir).await?;
    Ok(dir)
}

/// The spec of a task on the scan file `file` (relative to the data directory) with this
/// server's limits; a job adds its params, classes, prompt and model.
fn task_spec(st: &AppState, kind: TaskKind, file: &str, format: Option<String>, out_dir: &Path) -> TaskSpec {
    TaskSpec {
        kind,
        scan_file: st.path(file),
        format,
        out_dir: out_dir.to_path_buf(),
        max_points: st.config.max_points,
        max_extent: st.config.max_extent_m,
        threads: st.config.threads,
        memory_limit: st.config.job_memory_limit_bytes,
        params: None,
        classes: None,
        prompt_file: None,
        prompt_view: 0,
        seggpt_model: None,
    }
}

async fn prepare_scan(st: &Arc<AppState>, id: String, file: String, format: Option<String>) -> Result<()> {
    let control = st.running.insert(&id);
    let out = prepare_scan_inner(st, &id, &file, format, &control).await;
    st.running.remove(&id);
    out
}

async fn prepare_scan_inner(st: &Arc<AppState>, id: &str, file: &str, format: Option<String>, control: &TaskControl) -> Result<()> {
    let out_dir = fresh_dir(st.path(&format!("scans/{id}/prepare.tmp"))).await?;
    let spec = task_spec(st, TaskKind::Prepare, file, format, &out_dir);
    let limit = Duration::from_secs(st.config.prepare_timeout_secs);
    let ended = run_task(st, "scans", id, &spec, control, limit, &JobProgress::default()).await;
    let crashes: i64 = sqlx::query_scalar("SELECT crashes FROM scans WHERE id = ?").bind(id).fetch_optional(&st.db).await?.unwrap_or(0);
    let verdict = match &ended {
        Ok(e) => verdict(e, &out_dir, crashes, "scan preparation", limit).await,
        Err(e) => Verdict::Retry { delay_ms: STORAGE_RETRY_MS, crashed: false, reason: format!("{e:#}") },
    };
    let now = now_ms();
    let updated = match verdict {
        Verdict::Ok(v) => {
            let views_dir = st.path(&format!("scans/{id}/views"));
            let _ = tokio::fs::remove_dir_all(&views_dir).await;
            tokio::fs::rename(out_dir.join("views"), &views_dir).await.context("cannot move the views into place")?;
            let views_bytes = v["views_bytes"].as_i64().unwrap_or(0);
            sqlx::query("UPDATE scans SET status = 'ready', points = ?, info = ?, views = ?, views_bytes = ?, lease_until = NULL, updated_at = ? WHERE id = ? AND status = 'preparing'")
                .bind(v["points"].as_i64().unwrap_or(0))
                .bind(v["info"].to_string())
                .bind(v["views"].to_string())
                .bind(views_bytes)
                .bind(now)
                .bind(id)
                .execute(&st.db)
                .await?
                .rows_affected()
        }
        Verdict::Failed(code, message) => {
            sqlx::query("UPDATE scans SET status = 'failed', error = ?, lease_until = NULL, updated_at = ? WHERE id = ? AND status = 'preparing'")
                .bind(error_json(&code, &message))
                .bind(now)
                .bind(id)
                .execute(&st.db)
                .await?
                .rows_affected()
        }
        Verdict::Retry { delay_ms, crashed, reason } => {
            tracing::info!("scan {id}: {reason}; retried");
            sqlx::query(
                "UPDATE scans SET lease_until = NULL, not_before = ?, crashes = crashes + ?, attempts = MAX(attempts - ?, 0), updated_at = ? WHERE id = ? AND status = 'preparing'",
            )
            .bind(now + delay_ms)
            .bind(crashed as i64)
            .bind((!crashed) as i64)
            .bind(now)
            .bind(id)
            .execute(&st.db)
            .await?
            .rows_affected()
        }
        // Its attempt is given back: the scan did nothing wrong.
        Verdict::Shutdown => sqlx::query("UPDATE scans SET lease_until = NULL, attempts = MAX(attempts - 1, 0) WHERE id = ? AND status = 'preparing'")
            .bind(id)
            .execute(&st.db)
            .await?
            .rows_affected(),
        // Deleted while preparing: the route cancelled it.
        Verdict::Cancelled => 1,
    };
    let _ = tokio::fs::remove_dir_all(&out_dir).await;
    if updated == 0 || control.cancel.load(Ordering::SeqCst) {
        // The scan was deleted while it was being prepared: nothing may stay behind.
        let gone: Option<i64> = sqlx::query_scalar("SELECT 1 FROM scans WHERE id = ?").bind(id).fetch_optional(&st.db).await?;
        if gone.is_none() {
            let _ = tokio::fs::remove_dir_all(st.path(&format!("scans/{id}"))).await;
        }
    }
    Ok(())
}

async fn run_job(st: &Arc<AppState>, r: sqlx::sqlite::SqliteRow) -> Result<()> {
    let id: String = r.get("id");
    let control = st.running.insert(&id);
    let out = run_job_inner(st, &r, &id, &control).await;
    st.running.remove(&id);
    out
}

async fn run_job_inner(st: &Arc<AppState>, r: &sqlx::sqlite::SqliteRow, id: &str, control: &TaskControl) -> Result<()> {
    let t0 = Instant::now();
    let scan_id: String = r.get("scan_id");
    let params: Value = serde_json::from_str(&r.get::<String, _>("params"))?;
    let classes: Option<Vec<u8>> = r.get::<Option<String>, _>("classes").map(|c| serde_json::from_str(&c)).transpose()?;
    let prompt: Vec<u8> = r.get("prompt");
    let prompt_view: i64 = r.get("prompt_view");
    let crashes: i64 = r.get("crashes");
    let scan = sqlx::query("SELECT file, format FROM scans WHERE id = ?").bind(&scan_id).fetch_one(&st.db).await?;
    let (file, format): (String, Option<String>) = (scan.get("file"), scan.get("format"));
    let out_dir = fresh_dir(st.path(&format!("jobs/{id}.tmp"))).await?;
    tokio::fs::write(out_dir.join("prompt.png"), &prompt).await?;
    let spec = TaskSpec {
        params: Some(params),
        classes,
        prompt_file: Some(out_dir.join("prompt.png")),
        prompt_view: prompt_view.max(0) as usize,
        seggpt_model: st.config.seggpt_model.clone(),
        ..task_spec(st, TaskKind::Job, &file, format, &out_dir)
    };
    let limit = Duration::from_secs(st.config.job_timeout_secs);
    let ended = run_task(st, "jobs", id, &spec, control, limit, &JobProgress::default()).await;
    let verdict = match &ended {
        Ok(e) => verdict(e, &out_dir, crashes, "job", limit).await,
        Err(e) => Verdict::Retry { delay_ms: STORAGE_RETRY_MS, crashed: false, reason: format!("{e:#}") },
    };
    let now = now_ms();
    let outcome = match verdict {
        Verdict::Ok(o) => match commit_job(st, id, &out_dir, &o).await {
            // (commit_job first marks the job STORING: see recover.)
            Ok(()) => "succeeded",
            Err(e) => {
                let full = e.chain().any(|c| c.downcast_ref::<std::io::Error>().is_some_and(super::task::is_storage_full)) || is_sqlite_full(&e);
                let (delay, reason) = (STORAGE_RETRY_MS, format!("{e:#}"));
                if !full {
                    return Err(e);
                }
                requeue(st, id, delay, false, &reason).await?;
                "re-queued (disk full)"
            }
        },
        Verdict::Cancelled => {
            sqlx::query("UPDATE jobs SET status = 'cancelled', lease_until = NULL, finished_at = ?, updated_at = ? WHERE id = ? AND status = 'running'")
                .bind(now)
                .bind(now)
                .bind(id)
                .execute(&st.db)
                .await?;
            "cancelled"
        }
        Verdict::Failed(code, message) => {
            sqlx::query(
                "UPDATE jobs SET status = 'failed', error = ?, lease_until = NULL, finished_at = ?, updated_at = ? WHERE id = ? AND status = 'running'",
            )
            .bind(error_json(&code, &message))
            .bind(now)
            .bind(now)
            .bind(id)
            .execute(&st.db)
            .await?;
            "failed"
        }
        Verdict::Retry { delay_ms, crashed, reason } => {
            requeue(st, id, delay_ms, crashed, &reason).await?;
            "re-queued"
        }
        Verdict::Shutdown => {
            // Its attempt is given back: the job did nothing wrong.
            requeue(st, id, 0, false, "the server is shutting down").await?;
            "re-queued by the shutdown"
        }
    };
    let _ = tokio::fs::remove_dir_all(&out_dir).await;
    tracing::info!("job {id}: {outcome} after {:.1} s", t0.elapsed().as_secs_f64());
    if matches!(outcome, "succeeded" | "failed" | "cancelled") {
        super::webhook::notify(st, id).await;
    }
    Ok(())
}

fn is_sqlite_full(e: &anyhow::Error) -> bool {
    e.chain().any(|c| c.downcast_ref::<sqlx::Error>().is_some_and(|e| matches!(e, sqlx::Error::Database(d) if d.code().as_deref() == Some("13"))))
}

/// Put a running job back in the queue after `delay_ms`; a crash is counted, a full disk
/// gives its attempt back.
async fn requeue(st: &AppState, id: &str, delay_ms: i64, crashed: bool, reason: &str) -> Result<()> {
    tracing::info!("job {id}: {reason}; re-queued");
    let now = now_ms();
    sqlx::query(
        "UPDATE jobs SET status = 'queued', stage = NULL, progress = 0, lease_until = NULL, not_before = ?, crashes = crashes + ?, \
         attempts = MAX(attempts - ?, 0), updated_at = ? WHERE id = ? AND status = 'running'",
    )
    .bind(now + delay_ms)
    .bind(crashed as i64)
    .bind((!crashed) as i64)
    .bind(now)
    .bind(id)
    .execute(&st.db)
    .await?;
    Ok(())
}

/// Move a finished job's outputs into place, then point the rows at them in one transaction.
async fn commit_job(st: &AppState, id: &str, out_dir: &Path, o: &Value) -> Result<()> {
    sqlx::query("UPDATE jobs SET stage = ?, updated_at = ? WHERE id = ? AND status = 'running'").bind(STORING).bind(now_ms()).bind(id).execute(&st.db).await?;
    let n_masks = o["masks"].as_u64().unwrap_or(0) as usize;
    let mut masks = Vec::with_capacity(n_masks);
    for k in 0..n_masks {
        masks.push(tokio::fs::read(out_dir.join(format!("mask_{k:03}.png"))).await?);
    }
    let labels = tokio::fs::read(out_dir.join("labels.deflate")).await?;
    let dir: PathBuf = st.path(&format!("jobs/{id}"));
    let _ = tokio::fs::remove_dir_all(&dir).await;
    tokio::fs::create_dir_all(&dir).await?;
    let mut files = o["files"].clone();
    let mut bytes = 0i64;
    for ext in ["ply", "las", "laz"] {
        let rel = format!("jobs/{id}/result.{ext}");
        tokio::fs::rename(out_dir.join(format!("result.{ext}")), st.path(&rel)).await?;
        files[ext]["path"] = json!(rel);
        bytes += files[ext]["bytes"].as_i64().unwrap_or(0);
    }
    let mut tx = st.db.begin().await?;
    sqlx::query("DELETE FROM masks WHERE job_id = ?").bind(id).execute(&mut *tx).await?;
    for (k, png) in masks.iter().enumerate() {
        sqlx::query("INSERT INTO masks (job_id, view, png) VALUES (?, ?, ?)").bind(id).bind(k as i64).bind(png).execute(&mut *tx).await?;
    }
    sqlx::query("INSERT OR REPLACE INTO results (job_id, points, labels, files, inventory, bytes) VALUES (?, ?, ?, ?, ?, ?)")
        .bind(id)
        .bind(o["points"].as_i64().unwrap_or(0))
        .bind(&labels)
        .bind(files.to_string())
        .bind(o["inventory"].to_string())
        .bind(bytes)
        .execute(&mut *tx)
        .await?;
    let now = now_ms();
    sqlx::query("UPDATE jobs SET status = 'succeeded', stage = 'done', progress = 1, summary = ?, timings = ?, lease_until = NULL, finished_at = ?, updated_at = ? WHERE id = ? AND status = 'running'")
        .bind(o["summary"].to_string())
        .bind(o["timings"].to_string())
        .bind(now)
        .bind(now)
        .bind(id)
        .execute(&mut *tx)
        .await?;
    tx.commit().await?;
    let mut m = st.stage_seconds.lock().expect("metrics lock");
    for stage in ["multiview_projection", "inference_2d", "segmentation_3d", "reading"] {
        if let Some(s) = o["timings"][stage].as_f64() {
            let e = m.entry(stage.to_string()).or_insert((0.0, 0));
            e.0 += s;
            e.1 += 1;
        }
    }
    Ok(())
}

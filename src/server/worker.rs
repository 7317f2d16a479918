//! Workers: scan preparation and segmentation jobs, claimed from the database (SQLite, or
//! PostgreSQL with `SKIP LOCKED` when several worker processes share it) with one atomic
//! `UPDATE … RETURNING`, held by a lease that a heartbeat renews every second. The lease
//! names its holder, this process's `worker_id`, and every write of the task's outcome
//! checks it, so a worker that lost its lease unseen changes nothing. Each worker process
//! renews its row in the `workers` table ([`announce`]) and removes the scratch directories
//! of workers long gone.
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

use crate::store::{jobs, queue, scans, workers};
use anyhow::{Context, Result};
use serde_json::{json, Value};
use tokio::io::{AsyncBufReadExt, AsyncReadExt};
use tokio::task::JoinHandle;

use super::task::{scrub_paths, FailureCode, TaskKind, TaskSpec, EXIT_ERROR};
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
    /// Tasks running now.
    pub fn len(&self) -> usize {
        self.0.lock().expect("running lock").len()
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
    let quarantined = error_json(FailureCode::Quarantined, "the server stopped twice while storing this job's results: quarantined, not retried");
    let job_lost = error_json(FailureCode::WorkerLost, &format!("the server running this job stopped {} times while it ran", st.config.max_interruptions));
    let scan_lost = error_json(FailureCode::WorkerLost, "the server preparing this scan stopped repeatedly");
    let rules = queue::Recovery {
        storing_stage: STORING,
        max_crashes: MAX_CRASHES,
        max_interruptions: st.config.max_interruptions,
        quarantined: &quarantined,
        job_lost: &job_lost,
        scan_lost: &scan_lost,
    };
    let requeued = queue::recover(&st.db, now_ms(), &rules).await?;
    if requeued > 0 {
        tracing::info!("re-queued {requeued} job(s) whose server stopped");
    }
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
    let beat = st.clone();
    out.push(tokio::spawn(async move {
        let mut last_sweep: Option<Instant> = None;
        while !beat.stopping.load(Ordering::SeqCst) {
            if let Err(e) = announce(&beat).await {
                tracing::error!("worker registry: {e:#}");
            }
            // Dead workers' scratch directories, four times per forget period.
            if last_sweep.is_none_or(|t| t.elapsed() >= Duration::from_secs(beat.config.worker_forget_secs) / 4) {
                last_sweep = Some(Instant::now());
                if let Err(e) = sweep_scratch(&beat).await {
                    tracing::error!("scratch sweep: {e:#}");
                }
            }
            tokio::time::sleep(BEAT).await;
        }
        let _ = workers::remove(&beat.db, &beat.worker_id).await;
    }));
    out
}

/// How often a worker process renews its row in the `workers` table.
pub const BEAT: Duration = Duration::from_secs(2);

/// A worker row not renewed for this long is no longer listed as alive (three missed beats).
pub const ALIVE_WITHIN_MS: i64 = 3 * BEAT.as_millis() as i64;

/// A worker row not renewed for `worker_forget_secs` is deleted, and its scratch directory
/// with it: its process is gone (killed, or its machine lost), and no lease it held is still
/// valid. Returns the unix ms before which a row is forgotten.
fn forget_before(st: &AppState, now: i64) -> i64 {
    now - (st.config.worker_forget_secs * 1000) as i64
}

/// Renew this worker's row: alive now, with the tasks it runs.
pub async fn announce(st: &AppState) -> Result<()> {
    let running = st.running.len() as i64;
    workers::beat(&st.db, &st.worker_id, &super::host_name(), st.config.workers as i64, running, now_ms()).await?;
    Ok(())
}

/// Remove the scratch directories (`DATA_DIR/work/ID`) of workers that have no row any more:
/// what a killed worker's tasks were writing. Live workers' and recently dead ones' stay.
async fn sweep_scratch(st: &AppState) -> Result<()> {
    workers::forget(&st.db, forget_before(st, now_ms())).await?;
    let known: std::collections::HashSet<String> = workers::live(&st.db, 0).await?.into_iter().map(|w| w.id).collect();
    let mut rd = match tokio::fs::read_dir(st.path("work")).await {
        Ok(rd) => rd,
        Err(_) => return Ok(()),
    };
    while let Some(e) = rd.next_entry().await? {
        let name = e.file_name().to_string_lossy().to_string();
        if name != st.worker_id && !known.contains(&name) {
            tracing::info!("removing the scratch directory of worker {name}, gone");
            let _ = tokio::fs::remove_dir_all(e.path()).await;
        }
    }
    Ok(())
}

/// After the listener stopped: give running jobs what is left of the grace period, then
/// re-queue them (their task processes are killed when the runtime drops them, and exit by
/// themselves when the server is gone).
pub async fn shutdown(st: &AppState, workers: Vec<JoinHandle<()>>, deadline: tokio::time::Instant) {
    let all = futures_util::future::join_all(workers);
    if tokio::time::timeout_at(deadline, all).await.is_err() {
        let _ = queue::release_all(&st.db, &st.worker_id, now_ms()).await;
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
                if let Some(r) = queue::claim_scan(&st.db, &st.worker_id, now_ms(), lease_until(st)).await? {
                    sched.jobs_in_a_row = 0;
                    prepare_scan(st, r.id, r.file, r.format).await?;
                    return Ok(Outcome::Ran);
                }
            }
            TaskKind::Job => {
                if let Some(r) = queue::claim_job(&st.db, &st.worker_id, now_ms(), lease_until(st)).await? {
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

/// The end of a lease taken now.
fn lease_until(st: &AppState) -> i64 {
    now_ms() + (st.config.lease_secs * 1000) as i64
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

/// The same for a scan's preparation (reading and the views' visibility dominate).
const PREPARE_STAGES: [(&str, f64, f64); 5] =
    [("reading", 0.0, 0.2), ("voxelising", 0.2, 0.3), ("visibility", 0.3, 0.75), ("rendering", 0.75, 0.9), ("writing views", 0.9, 1.0)];

impl JobProgress {
    fn get(&self, stages: &[(&str, f64, f64)]) -> (String, f64) {
        let s = self.state.lock().expect("progress lock");
        let frac = if s.1 == 0 { 0.0 } else { (s.2 as f64 / s.1 as f64).min(1.0) };
        let (lo, hi) = stages.iter().find(|x| x.0 == s.0).map_or((0.95, 1.0), |x| (x.1, x.2));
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
    let lease = lease_until(st);
    if table == "jobs" {
        let (stage, frac) = progress.get(&STAGES);
        Ok(queue::job_heartbeat(&st.db, id, &st.worker_id, lease, &stage, frac, now_ms()).await?)
    } else {
        let (stage, frac) = progress.get(&PREPARE_STAGES);
        Ok(queue::scan_heartbeat(&st.db, id, &st.worker_id, lease, &stage, frac).await?)
    }
}

/// `{code, message}` of a failed task, with server paths cut from the message.
fn error_json(code: FailureCode, message: &str) -> String {
    json!({"code": code.as_str(), "message": scrub_paths(message)}).to_string()
}

/// How a task ended, as the row sees it.
enum Verdict {
    /// outcome.json `ok`.
    Ok(Value),
    /// Failed for good with this code and message.
    Failed(FailureCode, String),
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
            return Verdict::Failed(FailureCode::Timeout, format!("the {what} ran longer than this server's limit of {} s", limit.as_secs()));
        }
        None => {}
    }
    let outcome: Option<Value> = tokio::fs::read(out_dir.join("outcome.json")).await.ok().and_then(|b| serde_json::from_slice(&b).ok());
    if ended.status.success() {
        if let Some(v) = outcome.as_ref().and_then(|o| o.get("ok")) {
            return Verdict::Ok(v.clone());
        }
        return Verdict::Failed(FailureCode::Internal, format!("the {what} ended without a result"));
    }
    if ended.status.code() == Some(EXIT_ERROR) {
        if let Some(e) = outcome.as_ref().and_then(|o| o.get("error")) {
            let code = e["code"].as_str().and_then(FailureCode::parse).unwrap_or(FailureCode::PipelineFailed);
            let message = e["message"].as_str().unwrap_or("").to_string();
            if code == FailureCode::InsufficientStorage {
                return Verdict::Retry { delay_ms: STORAGE_RETRY_MS, crashed: false, reason: message };
            }
            return Verdict::Failed(code, message);
        }
    }
    let last_line = |pat: &str| ended.stderr.lines().rev().find(|l| l.contains(pat)).map(str::trim).map(String::from);
    if let Some(line) = last_line("memory allocation of") {
        return Verdict::Failed(FailureCode::OutOfMemory, format!("the {what} needed more memory than this server's limit allows ({line})"));
    }
    if ended.status.code() == Some(101) {
        let why = last_line("panicked at").map(|l| ended.stderr.lines().skip_while(|x| x.trim() != l).nth(1).unwrap_or(&l).trim().to_string());
        return Verdict::Failed(FailureCode::PipelinePanicked, format!("the {what} hit an internal error: {}", why.unwrap_or_else(|| "panic".into())));
    }
    let reason = match (ended.signal(), ended.status.code()) {
        (Some(sig), _) => format!("the {what}'s process was ended by signal {sig}"),
        (None, Some(c)) => format!("the {what}'s process exited with code {c}"),
        (None, None) => format!("the {what}'s process ended"),
    };
    if crashes_before + 1 >= MAX_CRASHES {
        return Verdict::Failed(FailureCode::Quarantined, format!("{reason}, {} times: quarantined, not retried", crashes_before + 1));
    }
    Verdict::Retry { delay_ms: 0, crashed: true, reason }
}

/// The local name of a fetched scan: its key's file name (`scan.EXT`: the format is sniffed
/// from content, then from the extension).
fn scan_name(key: &str) -> String {
    key.rsplit('/').next().unwrap_or("scan.bin").to_string()
}

/// An empty task output directory at `dir` (what a crashed attempt left there is removed).
async fn fresh_dir(dir: PathBuf) -> Result<PathBuf> {
    let _ = tokio::fs::remove_dir_all(&dir).await;
    tokio::fs::create_dir_all(&dir).await?;
    Ok(dir)
}

/// The spec of a task on the local scan file `scan_file` with this server's limits; a job
/// adds its params, classes, prompt and model.
fn task_spec(st: &AppState, kind: TaskKind, scan_file: PathBuf, format: Option<String>, out_dir: &Path) -> TaskSpec {
    TaskSpec {
        kind,
        scan_file,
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
        extra_prompts: Vec::new(),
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
    let out_dir = fresh_dir(st.work_dir(&format!("scan-{id}"))).await?;
    let local = st.storage.local_copy(file, &out_dir.join(scan_name(file))).await?;
    let spec = task_spec(st, TaskKind::Prepare, local, format, &out_dir);
    let limit = Duration::from_secs(st.config.prepare_timeout_secs);
    let ended = run_task(st, "scans", id, &spec, control, limit, &JobProgress::default()).await;
    let crashes = scans::crashes(&st.db, id).await?;
    let verdict = match &ended {
        Ok(e) => verdict(e, &out_dir, crashes, "scan preparation", limit).await,
        Err(e) => Verdict::Retry { delay_ms: STORAGE_RETRY_MS, crashed: false, reason: format!("{e:#}") },
    };
    let now = now_ms();
    let updated = match verdict {
        Verdict::Ok(v) => {
            // Another worker may hold the scan now (this one's lease expired unseen): its views
            // are not replaced. The renewal here leaves a window of one move; the views of
            // one scan are the same whoever renders them.
            if queue::scan_heartbeat(&st.db, id, &st.worker_id, lease_until(st), "writing views", 1.0).await? {
                let _ = tokio::fs::remove_dir_all(&out_dir).await;
                return Ok(());
            }
            st.storage.move_dir_in(&out_dir.join("views"), &format!("scans/{id}/views")).await.context("cannot move the views into place")?;
            let views_bytes = v["views_bytes"].as_i64().unwrap_or(0);
            scans::mark_ready(&st.db, id, &st.worker_id, v["points"].as_i64().unwrap_or(0), &v["info"].to_string(), &v["views"].to_string(), views_bytes, now)
                .await?
        }
        Verdict::Failed(code, message) => scans::mark_failed(&st.db, id, &st.worker_id, &error_json(code, &message), now).await?,
        Verdict::Retry { delay_ms, crashed, reason } => {
            tracing::info!("scan {id}: {reason}; retried");
            scans::retry(&st.db, id, &st.worker_id, now + delay_ms, crashed, now).await?
        }
        // Its attempt is given back: the scan did nothing wrong.
        Verdict::Shutdown => scans::give_back(&st.db, id, &st.worker_id).await?,
        // Deleted while preparing: the route cancelled it.
        Verdict::Cancelled => 1,
    };
    let _ = tokio::fs::remove_dir_all(&out_dir).await;
    if updated == 0 || control.cancel.load(Ordering::SeqCst) {
        // The scan was deleted while it was being prepared: nothing may stay behind.
        if !scans::exists(&st.db, id).await? {
            st.storage.delete_dir(&format!("scans/{id}")).await?;
        }
    }
    Ok(())
}

async fn run_job(st: &Arc<AppState>, r: queue::ClaimedJob) -> Result<()> {
    let id = r.id.clone();
    let control = st.running.insert(&id);
    let out = run_job_inner(st, &r, &id, &control).await;
    st.running.remove(&id);
    out
}

async fn run_job_inner(st: &Arc<AppState>, r: &queue::ClaimedJob, id: &str, control: &TaskControl) -> Result<()> {
    let t0 = Instant::now();
    let params: Value = serde_json::from_str(&r.params)?;
    let classes: Option<Vec<pipeline::labels::Label>> = r.classes.as_deref().map(serde_json::from_str).transpose()?;
    let (prompt, prompt_view, crashes) = (&r.prompt, r.prompt_view, r.crashes);
    let (file, format) = scans::file(&st.db, &r.scan_id).await?;
    let out_dir = fresh_dir(st.work_dir(&format!("job-{id}"))).await?;
    tokio::fs::write(out_dir.join("prompt.png"), prompt).await?;
    let mut extra_prompts = Vec::new();
    for (k, (view, png)) in jobs::extra_prompts(&st.db, id).await?.into_iter().enumerate() {
        let file = out_dir.join(format!("prompt_{}.png", k + 1));
        tokio::fs::write(&file, png).await?;
        extra_prompts.push((view.max(0) as usize, file));
    }
    let spec = TaskSpec {
        params: Some(params),
        classes,
        prompt_file: Some(out_dir.join("prompt.png")),
        prompt_view: prompt_view.max(0) as usize,
        extra_prompts,
        seggpt_model: st.config.seggpt_model.clone(),
        ..task_spec(st, TaskKind::Job, st.storage.local_copy(&file, &out_dir.join(scan_name(&file))).await?, format, &out_dir)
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
            Ok(true) => "succeeded",
            Ok(false) => "dropped: another worker holds it now",
            Err(e) => {
                let full = e.chain().any(|c| c.downcast_ref::<std::io::Error>().is_some_and(super::task::is_storage_full)) || is_db_full(&e);
                let (delay, reason) = (STORAGE_RETRY_MS, format!("{e:#}"));
                if !full {
                    return Err(e);
                }
                requeue(st, id, delay, false, &reason).await?;
                "re-queued (disk full)"
            }
        },
        Verdict::Cancelled => {
            jobs::mark_cancelled(&st.db, id, &st.worker_id, now).await?;
            "cancelled"
        }
        Verdict::Failed(code, message) => {
            jobs::mark_failed(&st.db, id, &st.worker_id, &error_json(code, &message), now).await?;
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

fn is_db_full(e: &anyhow::Error) -> bool {
    e.chain().any(|c| c.downcast_ref::<sqlx::Error>().is_some_and(crate::store::is_full))
}

/// Put a running job back in the queue after `delay_ms`; a crash is counted, a full disk
/// gives its attempt back.
async fn requeue(st: &AppState, id: &str, delay_ms: i64, crashed: bool, reason: &str) -> Result<()> {
    tracing::info!("job {id}: {reason}; re-queued");
    let now = now_ms();
    jobs::requeue(&st.db, id, &st.worker_id, now + delay_ms, crashed, now).await?;
    Ok(())
}

/// Move a finished job's outputs into place, then point the rows at them in one transaction.
///
/// The files go under a key of this attempt, `jobs/ID/r-TOKEN/`, that no other attempt
/// writes: a worker whose lease expired unseen and that was taken over cannot overwrite the
/// new holder's files, and its commit changes no row (false; its files are removed). A
/// successful commit removes earlier attempts' leftovers.
async fn commit_job(st: &AppState, id: &str, out_dir: &Path, o: &Value) -> Result<bool> {
    if !jobs::set_stage(&st.db, id, &st.worker_id, STORING, now_ms()).await? {
        return Ok(false);
    }
    let n_masks = o["masks"].as_u64().unwrap_or(0) as usize;
    let mut masks = Vec::with_capacity(n_masks);
    for k in 0..n_masks {
        masks.push(tokio::fs::read(out_dir.join(format!("mask_{k:03}.png"))).await?);
    }
    let labels = tokio::fs::read(out_dir.join("labels.deflate")).await?;
    let attempt = format!("r-{}", &uuid::Uuid::new_v4().simple().to_string()[..12]);
    let dir = format!("jobs/{id}/{attempt}");
    let mut files = o["files"].clone();
    let mut bytes = 0i64;
    for (ext, name) in [
        ("ply", "result.ply"),
        ("las", "result.las"),
        ("laz", "result.laz"),
        ("ifc", "inventory.ifc"),
        ("geojson", "inventory.geojson"),
        ("preview", "preview.bin"),
    ] {
        let rel = format!("{dir}/{name}");
        if let Err(e) = st.storage.move_in(&out_dir.join(name), &rel).await {
            let _ = st.storage.delete_dir(&dir).await;
            return Err(e);
        }
        files[ext]["path"] = json!(rel);
        bytes += files[ext]["bytes"].as_i64().unwrap_or(0);
    }
    let (files, inventory, summary, timings) = (files.to_string(), o["inventory"].to_string(), o["summary"].to_string(), o["timings"].to_string());
    let outputs = jobs::Outputs {
        masks: &masks,
        points: o["points"].as_i64().unwrap_or(0),
        labels: &labels,
        files: &files,
        inventory: &inventory,
        bytes,
        summary: &summary,
        timings: &timings,
    };
    match jobs::commit(&st.db, id, &st.worker_id, &outputs, now_ms()).await {
        Ok(true) => {}
        Ok(false) => {
            st.storage.delete_dir(&dir).await?;
            return Ok(false);
        }
        // Kept: on PostgreSQL a commit whose answer was lost may have been made, and then the
        // row points at these files. If it was not, the next attempt's commit removes them
        // (below), or deleting the scan does.
        Err(e) => return Err(e.into()),
    }
    // Earlier attempts' files (a worker killed between its upload and its commit).
    for other in st.storage.children(&format!("jobs/{id}")).await.unwrap_or_default() {
        if other != attempt {
            let _ = st.storage.delete_dir(&format!("jobs/{id}/{other}")).await;
        }
    }
    let mut m = st.stage_seconds.lock().expect("metrics lock");
    for stage in ["multiview_projection", "inference_2d", "segmentation_3d", "reading"] {
        if let Some(s) = o["timings"][stage].as_f64() {
            let e = m.entry(stage.to_string()).or_insert((0.0, 0));
            e.0 += s;
            e.1 += 1;
        }
    }
    Ok(true)
}

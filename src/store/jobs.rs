//! The `jobs` table and what a finished job leaves in `masks` and `results`.

use super::{Db, UnknownStatus};

/// Where a job is in its life.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JobStatus {
    /// Waiting for a worker.
    Queued,
    /// A worker runs it.
    Running,
    /// Finished; its results can be downloaded.
    Succeeded,
    /// Failed for good (`error` says why).
    Failed,
    /// Cancelled by its owner.
    Cancelled,
}

impl JobStatus {
    /// Every status.
    pub const ALL: [JobStatus; 5] = [JobStatus::Queued, JobStatus::Running, JobStatus::Succeeded, JobStatus::Failed, JobStatus::Cancelled];

    /// The text stored in the database and shown by the API.
    pub fn as_str(self) -> &'static str {
        match self {
            JobStatus::Queued => "queued",
            JobStatus::Running => "running",
            JobStatus::Succeeded => "succeeded",
            JobStatus::Failed => "failed",
            JobStatus::Cancelled => "cancelled",
        }
    }

    /// The status of a text, if it is one.
    pub fn parse(s: &str) -> Option<JobStatus> {
        JobStatus::ALL.into_iter().find(|j| j.as_str() == s)
    }
}

impl TryFrom<String> for JobStatus {
    type Error = UnknownStatus;
    fn try_from(s: String) -> Result<Self, UnknownStatus> {
        JobStatus::parse(&s).ok_or(UnknownStatus(s))
    }
}

/// A job as the API shows it (the prompt PNG is not read).
#[derive(Clone, Debug, sqlx::FromRow)]
pub struct JobRow {
    /// Job id.
    pub id: String,
    /// The scan it segments.
    pub scan_id: String,
    /// Status.
    #[sqlx(try_from = "String")]
    pub status: JobStatus,
    /// The view the prompt annotates.
    pub prompt_view: i64,
    /// The views of its further prompts, comma-separated in order (None: one prompt).
    pub extra_prompt_views: Option<String>,
    /// Current stage while running.
    pub stage: Option<String>,
    /// Progress, 0 to 1.
    pub progress: f64,
    /// Attempts so far.
    pub attempts: i64,
    /// Crashes of its task so far.
    pub crashes: i64,
    /// Times its server stopped while it ran.
    pub interruptions: i64,
    /// JSON of the job's parameters (with `segmenter` and `callback_url`).
    pub params: String,
    /// SHA-256 of the request that made it (for Idempotency-Key replays).
    pub request_sha256: Option<String>,
    /// Created, unix ms.
    pub created_at: i64,
    /// First started, unix ms.
    pub started_at: Option<i64>,
    /// Finished, unix ms.
    pub finished_at: Option<i64>,
    /// JSON per-stage seconds.
    pub timings: Option<String>,
    /// JSON `{code, message}` when failed.
    pub error: Option<String>,
    /// JSON summary of the run.
    pub summary: Option<String>,
}

const COLUMNS: &str = "id, scan_id, status, prompt_view, \
                       (SELECT group_concat(p.view, ',') FROM (SELECT view FROM job_prompts WHERE job_id = jobs.id ORDER BY ord) p) AS extra_prompt_views, stage, progress, attempts, crashes, interruptions, params, request_sha256, \
                       created_at, started_at, finished_at, timings, error, summary";

/// A new job, stored as `queued`.
pub struct NewJob<'a> {
    /// Job id.
    pub id: &'a str,
    /// Owner (API key id).
    pub owner: &'a str,
    /// The scan.
    pub scan_id: &'a str,
    /// Idempotency-Key of the request.
    pub idempotency_key: Option<&'a str>,
    /// JSON parameters.
    pub params: &'a str,
    /// JSON array of allowed label ids.
    pub classes: Option<&'a str>,
    /// The prompt PNG.
    pub prompt: &'a [u8],
    /// The view it annotates.
    pub prompt_view: i64,
    /// Further prompts: (view, PNG), in the request's order.
    pub extra_prompts: &'a [(i64, Vec<u8>)],
    /// SHA-256 of the request.
    pub request_sha256: &'a str,
}

/// Insert a job. A unique violation means a concurrent request with the same
/// Idempotency-Key won (see [`by_idempotency_key`]).
pub async fn insert(db: &Db, j: &NewJob<'_>, now: i64) -> sqlx::Result<()> {
    let mut tx = db.begin().await?;
    sqlx::query(
        "INSERT INTO jobs (id, owner, scan_id, idempotency_key, status, params, classes, prompt, prompt_view, request_sha256, created_at, updated_at) \
         VALUES (?, ?, ?, ?, 'queued', ?, ?, ?, ?, ?, ?, ?)",
    )
    .bind(j.id)
    .bind(j.owner)
    .bind(j.scan_id)
    .bind(j.idempotency_key)
    .bind(j.params)
    .bind(j.classes)
    .bind(j.prompt)
    .bind(j.prompt_view)
    .bind(j.request_sha256)
    .bind(now)
    .bind(now)
    .execute(&mut *tx)
    .await?;
    for (ord, (view, png)) in j.extra_prompts.iter().enumerate() {
        sqlx::query("INSERT INTO job_prompts (job_id, ord, view, png) VALUES (?, ?, ?, ?)")
            .bind(j.id)
            .bind(ord as i64)
            .bind(view)
            .bind(png)
            .execute(&mut *tx)
            .await?;
    }
    tx.commit().await
}

/// The prompts of job `id` after its first: (view, PNG) in the request's order.
pub async fn extra_prompts(db: &Db, id: &str) -> sqlx::Result<Vec<(i64, Vec<u8>)>> {
    sqlx::query_as("SELECT view, png FROM job_prompts WHERE job_id = ? ORDER BY ord").bind(id).fetch_all(db).await
}

/// The job `id` of `owner`.
pub async fn get(db: &Db, owner: &str, id: &str) -> sqlx::Result<Option<JobRow>> {
    sqlx::query_as(&format!("SELECT {COLUMNS} FROM jobs WHERE id = ? AND owner = ?")).bind(id).bind(owner).fetch_optional(db).await
}

/// The job `id`, whoever owns it (for the webhook after the job ended).
pub async fn get_any(db: &Db, id: &str) -> sqlx::Result<Option<JobRow>> {
    sqlx::query_as(&format!("SELECT {COLUMNS} FROM jobs WHERE id = ?")).bind(id).fetch_optional(db).await
}

/// The job an Idempotency-Key of `owner` made.
pub async fn by_idempotency_key(db: &Db, owner: &str, key: &str) -> sqlx::Result<Option<JobRow>> {
    sqlx::query_as(&format!("SELECT {COLUMNS} FROM jobs WHERE owner = ? AND idempotency_key = ?")).bind(owner).bind(key).fetch_optional(db).await
}

/// A page of `owner`'s jobs, newest first, optionally of one status and one scan.
pub async fn list(db: &Db, owner: &str, status: Option<JobStatus>, scan_id: Option<&str>, limit: i64, offset: i64) -> sqlx::Result<Vec<JobRow>> {
    sqlx::query_as(&format!(
        "SELECT {COLUMNS} FROM jobs WHERE owner = ?1 AND (?2 IS NULL OR status = ?2) AND (?3 IS NULL OR scan_id = ?3) ORDER BY created_at DESC, id LIMIT ?4 OFFSET ?5"
    ))
    .bind(owner)
    .bind(status.map(JobStatus::as_str))
    .bind(scan_id)
    .bind(limit)
    .bind(offset)
    .fetch_all(db)
    .await
}

/// Jobs per status (for /metrics).
pub async fn status_counts(db: &Db) -> sqlx::Result<Vec<(String, i64)>> {
    sqlx::query_as("SELECT status, COUNT(*) AS n FROM jobs GROUP BY status").fetch_all(db).await
}

/// Jobs of `owner` queued or running.
pub async fn active_of_owner(db: &Db, owner: &str) -> sqlx::Result<i64> {
    sqlx::query_scalar("SELECT COUNT(*) FROM jobs WHERE owner = ? AND status IN ('queued', 'running')").bind(owner).fetch_one(db).await
}

/// Jobs on scan `scan_id` queued or running.
pub async fn active_on_scan(db: &Db, scan_id: &str) -> sqlx::Result<i64> {
    sqlx::query_scalar("SELECT COUNT(*) FROM jobs WHERE scan_id = ? AND status IN ('queued', 'running')").bind(scan_id).fetch_one(db).await
}

/// Cancel a queued job; false when it is not queued.
pub async fn cancel_queued(db: &Db, id: &str, now: i64) -> sqlx::Result<bool> {
    let r = sqlx::query("UPDATE jobs SET status = 'cancelled', finished_at = ?, updated_at = ? WHERE id = ? AND status = 'queued'")
        .bind(now)
        .bind(now)
        .bind(id)
        .execute(db)
        .await?;
    Ok(r.rows_affected() > 0)
}

/// Ask a running job to stop (its worker reads the flag); false when it is not running.
pub async fn request_cancel(db: &Db, id: &str, now: i64) -> sqlx::Result<bool> {
    let r = sqlx::query("UPDATE jobs SET cancel_requested = 1, updated_at = ? WHERE id = ? AND status = 'running'").bind(now).bind(id).execute(db).await?;
    Ok(r.rows_affected() > 0)
}

/// A running job ended by its owner's cancel.
pub async fn mark_cancelled(db: &Db, id: &str, now: i64) -> sqlx::Result<()> {
    sqlx::query("UPDATE jobs SET status = 'cancelled', lease_until = NULL, finished_at = ?, updated_at = ? WHERE id = ? AND status = 'running'")
        .bind(now)
        .bind(now)
        .bind(id)
        .execute(db)
        .await?;
    Ok(())
}

/// A running job failed for good with `error` (JSON `{code, message}`).
pub async fn mark_failed(db: &Db, id: &str, error: &str, now: i64) -> sqlx::Result<()> {
    sqlx::query("UPDATE jobs SET status = 'failed', error = ?, lease_until = NULL, finished_at = ?, updated_at = ? WHERE id = ? AND status = 'running'")
        .bind(error)
        .bind(now)
        .bind(now)
        .bind(id)
        .execute(db)
        .await?;
    Ok(())
}

/// A running job back to the queue from `not_before`: a crash is counted, otherwise the
/// attempt is given back.
pub async fn requeue(db: &Db, id: &str, not_before: i64, crashed: bool, now: i64) -> sqlx::Result<()> {
    sqlx::query(
        "UPDATE jobs SET status = 'queued', stage = NULL, progress = 0, lease_until = NULL, not_before = ?, crashes = crashes + ?, \
         attempts = MAX(attempts - ?, 0), updated_at = ? WHERE id = ? AND status = 'running'",
    )
    .bind(not_before)
    .bind(crashed as i64)
    .bind((!crashed) as i64)
    .bind(now)
    .bind(id)
    .execute(db)
    .await?;
    Ok(())
}

/// Set a running job's stage.
pub async fn set_stage(db: &Db, id: &str, stage: &str, now: i64) -> sqlx::Result<()> {
    sqlx::query("UPDATE jobs SET stage = ?, updated_at = ? WHERE id = ? AND status = 'running'").bind(stage).bind(now).bind(id).execute(db).await?;
    Ok(())
}

/// What a succeeded job stores.
pub struct Outputs<'a> {
    /// Per-view predicted masks (PNG), in view order.
    pub masks: &'a [Vec<u8>],
    /// Points labelled.
    pub points: i64,
    /// One label per point, deflated.
    pub labels: &'a [u8],
    /// JSON `{ply|las|laz: {path, bytes, sha256}}`.
    pub files: &'a str,
    /// JSON component inventory.
    pub inventory: &'a str,
    /// Bytes of the result files.
    pub bytes: i64,
    /// JSON summary.
    pub summary: &'a str,
    /// JSON per-stage seconds.
    pub timings: &'a str,
}

/// Store a job's outputs and mark it succeeded, in one transaction (the files are already in
/// place: the row points at them only now).
pub async fn commit(db: &Db, id: &str, o: &Outputs<'_>, now: i64) -> sqlx::Result<()> {
    let mut tx = db.begin().await?;
    sqlx::query("DELETE FROM masks WHERE job_id = ?").bind(id).execute(&mut *tx).await?;
    for (k, png) in o.masks.iter().enumerate() {
        sqlx::query("INSERT INTO masks (job_id, view, png) VALUES (?, ?, ?)").bind(id).bind(k as i64).bind(png).execute(&mut *tx).await?;
    }
    sqlx::query("INSERT OR REPLACE INTO results (job_id, points, labels, files, inventory, bytes) VALUES (?, ?, ?, ?, ?, ?)")
        .bind(id)
        .bind(o.points)
        .bind(o.labels)
        .bind(o.files)
        .bind(o.inventory)
        .bind(o.bytes)
        .execute(&mut *tx)
        .await?;
    sqlx::query(
        "UPDATE jobs SET status = 'succeeded', stage = 'done', progress = 1, summary = ?, timings = ?, lease_until = NULL, finished_at = ?, updated_at = ? \
         WHERE id = ? AND status = 'running'",
    )
    .bind(o.summary)
    .bind(o.timings)
    .bind(now)
    .bind(now)
    .bind(id)
    .execute(&mut *tx)
    .await?;
    tx.commit().await
}

/// A succeeded job's result files (JSON).
pub async fn result_files(db: &Db, id: &str) -> sqlx::Result<String> {
    sqlx::query_scalar("SELECT files FROM results WHERE job_id = ?").bind(id).fetch_one(db).await
}

/// A succeeded job's component inventory (JSON).
pub async fn inventory(db: &Db, id: &str) -> sqlx::Result<String> {
    sqlx::query_scalar("SELECT inventory FROM results WHERE job_id = ?").bind(id).fetch_one(db).await
}

/// A succeeded job's predicted mask of view `view` (PNG).
pub async fn mask(db: &Db, id: &str, view: i64) -> sqlx::Result<Option<Vec<u8>>> {
    sqlx::query_scalar("SELECT png FROM masks WHERE job_id = ? AND view = ?").bind(id).bind(view).fetch_optional(db).await
}

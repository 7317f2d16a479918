//! The `jobs` table and what a finished job leaves in `masks` and `results`.

use super::{on, Db, UnknownStatus};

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

/// The columns of a [`JobRow`]; the further prompts' views are aggregated by each
/// backend's own function.
fn columns(db: &Db) -> String {
    let extra = if db.is_postgres() {
        "(SELECT string_agg(CAST(view AS TEXT), ',' ORDER BY ord) FROM job_prompts WHERE job_id = jobs.id)"
    } else {
        "(SELECT group_concat(p.view, ',') FROM (SELECT view FROM job_prompts WHERE job_id = jobs.id ORDER BY ord) p)"
    };
    format!(
        "id, scan_id, status, prompt_view, {extra} AS extra_prompt_views, stage, progress, attempts, crashes, interruptions, params, request_sha256, \
         created_at, started_at, finished_at, timings, error, summary"
    )
}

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
    let job_sql =
        "INSERT INTO jobs (id, owner, scan_id, idempotency_key, status, params, classes, prompt, prompt_view, request_sha256, created_at, updated_at) \
                   VALUES ($1, $2, $3, $4, 'queued', $5, $6, $7, $8, $9, $10, $10)";
    let prompt_sql = "INSERT INTO job_prompts (job_id, ord, view, png) VALUES ($1, $2, $3, $4)";
    on!(db, p => {
        let mut tx = p.begin().await?;
        sqlx::query(job_sql)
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
            .execute(&mut *tx)
            .await?;
        for (ord, (view, png)) in j.extra_prompts.iter().enumerate() {
            sqlx::query(prompt_sql).bind(j.id).bind(ord as i64).bind(view).bind(png).execute(&mut *tx).await?;
        }
        tx.commit().await
    })
}

/// The prompts of job `id` after its first: (view, PNG) in the request's order.
pub async fn extra_prompts(db: &Db, id: &str) -> sqlx::Result<Vec<(i64, Vec<u8>)>> {
    on!(db, p => sqlx::query_as("SELECT view, png FROM job_prompts WHERE job_id = $1 ORDER BY ord").bind(id).fetch_all(p).await)
}

/// The job `id` of `owner`.
pub async fn get(db: &Db, owner: &str, id: &str) -> sqlx::Result<Option<JobRow>> {
    let sql = format!("SELECT {} FROM jobs WHERE id = $1 AND owner = $2", columns(db));
    on!(db, p => sqlx::query_as(&sql).bind(id).bind(owner).fetch_optional(p).await)
}

/// The job `id`, whoever owns it (for the webhook after the job ended).
pub async fn get_any(db: &Db, id: &str) -> sqlx::Result<Option<JobRow>> {
    let sql = format!("SELECT {} FROM jobs WHERE id = $1", columns(db));
    on!(db, p => sqlx::query_as(&sql).bind(id).fetch_optional(p).await)
}

/// The job an Idempotency-Key of `owner` made.
pub async fn by_idempotency_key(db: &Db, owner: &str, key: &str) -> sqlx::Result<Option<JobRow>> {
    let sql = format!("SELECT {} FROM jobs WHERE owner = $1 AND idempotency_key = $2", columns(db));
    on!(db, p => sqlx::query_as(&sql).bind(owner).bind(key).fetch_optional(p).await)
}

/// A page of `owner`'s jobs, newest first, optionally of one status and one scan.
pub async fn list(db: &Db, owner: &str, status: Option<JobStatus>, scan_id: Option<&str>, limit: i64, offset: i64) -> sqlx::Result<Vec<JobRow>> {
    let sql = format!(
        "SELECT {} FROM jobs WHERE owner = $1 AND ($2 IS NULL OR status = $2) AND ($3 IS NULL OR scan_id = $3) ORDER BY created_at DESC, id LIMIT $4 OFFSET $5",
        columns(db)
    );
    on!(db, p => sqlx::query_as(&sql).bind(owner).bind(status.map(JobStatus::as_str)).bind(scan_id).bind(limit).bind(offset).fetch_all(p).await)
}

/// Jobs per status (for /metrics).
pub async fn status_counts(db: &Db) -> sqlx::Result<Vec<(String, i64)>> {
    on!(db, p => sqlx::query_as("SELECT status, COUNT(*) AS n FROM jobs GROUP BY status").fetch_all(p).await)
}

/// Jobs of `owner` queued or running.
pub async fn active_of_owner(db: &Db, owner: &str) -> sqlx::Result<i64> {
    on!(db, p => sqlx::query_scalar("SELECT COUNT(*) FROM jobs WHERE owner = $1 AND status IN ('queued', 'running')").bind(owner).fetch_one(p).await)
}

/// Jobs on scan `scan_id` queued or running.
pub async fn active_on_scan(db: &Db, scan_id: &str) -> sqlx::Result<i64> {
    on!(db, p => sqlx::query_scalar("SELECT COUNT(*) FROM jobs WHERE scan_id = $1 AND status IN ('queued', 'running')").bind(scan_id).fetch_one(p).await)
}

/// Cancel a queued job; false when it is not queued.
pub async fn cancel_queued(db: &Db, id: &str, now: i64) -> sqlx::Result<bool> {
    let sql = "UPDATE jobs SET status = 'cancelled', finished_at = $1, updated_at = $1 WHERE id = $2 AND status = 'queued'";
    let n = on!(db, p => sqlx::query(sql).bind(now).bind(id).execute(p).await.map(|r| r.rows_affected()))?;
    Ok(n > 0)
}

/// Ask a running job to stop (its worker reads the flag); false when it is not running.
pub async fn request_cancel(db: &Db, id: &str, now: i64) -> sqlx::Result<bool> {
    let sql = "UPDATE jobs SET cancel_requested = 1, updated_at = $1 WHERE id = $2 AND status = 'running'";
    let n = on!(db, p => sqlx::query(sql).bind(now).bind(id).execute(p).await.map(|r| r.rows_affected()))?;
    Ok(n > 0)
}

/// A running job held by worker `by` ended by its owner's cancel.
pub async fn mark_cancelled(db: &Db, id: &str, by: &str, now: i64) -> sqlx::Result<()> {
    let sql =
        "UPDATE jobs SET status = 'cancelled', lease_until = NULL, finished_at = $1, updated_at = $1 WHERE id = $2 AND status = 'running' AND claimed_by = $3";
    on!(db, p => sqlx::query(sql).bind(now).bind(id).bind(by).execute(p).await.map(|_| ()))?;
    Ok(())
}

/// A running job held by worker `by` failed for good with `error` (JSON `{code, message}`).
pub async fn mark_failed(db: &Db, id: &str, by: &str, error: &str, now: i64) -> sqlx::Result<()> {
    let sql = "UPDATE jobs SET status = 'failed', error = $1, lease_until = NULL, finished_at = $2, updated_at = $2 WHERE id = $3 AND status = 'running' AND claimed_by = $4";
    on!(db, p => sqlx::query(sql).bind(error).bind(now).bind(id).bind(by).execute(p).await.map(|_| ()))?;
    Ok(())
}

/// A running job held by worker `by` back to the queue from `not_before`: a crash is
/// counted, otherwise the attempt is given back.
pub async fn requeue(db: &Db, id: &str, by: &str, not_before: i64, crashed: bool, now: i64) -> sqlx::Result<()> {
    let sql = "UPDATE jobs SET status = 'queued', stage = NULL, progress = 0, lease_until = NULL, claimed_by = NULL, not_before = $1, crashes = crashes + $2, \
               attempts = CASE WHEN attempts > $3 THEN attempts - $3 ELSE 0 END, updated_at = $4 WHERE id = $5 AND status = 'running' AND claimed_by = $6";
    on!(db, p => sqlx::query(sql).bind(not_before).bind(crashed as i64).bind((!crashed) as i64).bind(now).bind(id).bind(by).execute(p).await.map(|_| ()))?;
    Ok(())
}

/// Set the stage of a running job held by worker `by`; false when it is no longer its.
pub async fn set_stage(db: &Db, id: &str, by: &str, stage: &str, now: i64) -> sqlx::Result<bool> {
    let sql = "UPDATE jobs SET stage = $1, updated_at = $2 WHERE id = $3 AND status = 'running' AND claimed_by = $4";
    let n = on!(db, p => sqlx::query(sql).bind(stage).bind(now).bind(id).bind(by).execute(p).await.map(|r| r.rows_affected()))?;
    Ok(n > 0)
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
/// place under keys of this attempt: the row points at them only now). Returns false, and
/// changes nothing, when the job is no longer running under worker `by` (its lease expired
/// and another worker took it over, or it was deleted): the caller then removes its files.
pub async fn commit(db: &Db, id: &str, by: &str, o: &Outputs<'_>, now: i64) -> sqlx::Result<bool> {
    let done_sql = "UPDATE jobs SET status = 'succeeded', stage = 'done', progress = 1, summary = $1, timings = $2, lease_until = NULL, finished_at = $3, updated_at = $3 \
                    WHERE id = $4 AND status = 'running' AND claimed_by = $5";
    let result_sql = "INSERT INTO results (job_id, points, labels, files, inventory, bytes) VALUES ($1, $2, $3, $4, $5, $6) \
                      ON CONFLICT (job_id) DO UPDATE SET points = excluded.points, labels = excluded.labels, files = excluded.files, \
                      inventory = excluded.inventory, bytes = excluded.bytes";
    on!(db, p => {
        let mut tx = p.begin().await?;
        // The status first: on PostgreSQL it locks the row, so a concurrent recovery or
        // claim waits for this transaction and then sees it succeeded.
        let n = sqlx::query(done_sql).bind(o.summary).bind(o.timings).bind(now).bind(id).bind(by).execute(&mut *tx).await?.rows_affected();
        if n == 0 {
            tx.rollback().await?;
            return Ok(false);
        }
        sqlx::query("DELETE FROM masks WHERE job_id = $1").bind(id).execute(&mut *tx).await?;
        for (k, png) in o.masks.iter().enumerate() {
            sqlx::query("INSERT INTO masks (job_id, view, png) VALUES ($1, $2, $3)").bind(id).bind(k as i64).bind(png).execute(&mut *tx).await?;
        }
        sqlx::query(result_sql).bind(id).bind(o.points).bind(o.labels).bind(o.files).bind(o.inventory).bind(o.bytes).execute(&mut *tx).await?;
        tx.commit().await?;
        Ok(true)
    })
}

/// A succeeded job's result files (JSON).
pub async fn result_files(db: &Db, id: &str) -> sqlx::Result<String> {
    on!(db, p => sqlx::query_scalar("SELECT files FROM results WHERE job_id = $1").bind(id).fetch_one(p).await)
}

/// A succeeded job's component inventory (JSON).
pub async fn inventory(db: &Db, id: &str) -> sqlx::Result<String> {
    on!(db, p => sqlx::query_scalar("SELECT inventory FROM results WHERE job_id = $1").bind(id).fetch_one(p).await)
}

/// A succeeded job's predicted mask of view `view` (PNG).
pub async fn mask(db: &Db, id: &str, view: i64) -> sqlx::Result<Option<Vec<u8>>> {
    on!(db, p => sqlx::query_scalar("SELECT png FROM masks WHERE job_id = $1 AND view = $2").bind(id).bind(view).fetch_optional(p).await)
}

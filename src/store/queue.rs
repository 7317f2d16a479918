//! The queue: what workers claim, the leases they hold while a task runs, and the recovery
//! of work whose server stopped (see `server::worker` for the policy these statements carry
//! out).

use super::{on, Db};

/// A scan a worker claimed for preparation.
#[derive(Clone, Debug, sqlx::FromRow)]
pub struct ClaimedScan {
    /// Scan id.
    pub id: String,
    /// The upload's path relative to the data directory.
    pub file: String,
    /// Format hint.
    pub format: Option<String>,
}

/// A job a worker claimed.
#[derive(Clone, Debug, sqlx::FromRow)]
pub struct ClaimedJob {
    /// Job id.
    pub id: String,
    /// The scan.
    pub scan_id: String,
    /// JSON parameters.
    pub params: String,
    /// JSON array of allowed label ids.
    pub classes: Option<String>,
    /// The prompt PNG.
    pub prompt: Vec<u8>,
    /// The view it annotates.
    pub prompt_view: i64,
    /// Crashes of its task so far.
    pub crashes: i64,
}

/// `FOR UPDATE SKIP LOCKED` on PostgreSQL: concurrent workers each lock a different row
/// instead of waiting for one another. SQLite serialises writers, so it needs none.
fn skip_locked(db: &Db, table: &str) -> String {
    if db.is_postgres() {
        format!(" FOR UPDATE OF {table} SKIP LOCKED")
    } else {
        String::new()
    }
}

/// The claim's tenant order: each tenant with work waiting and its last claim, computed once
/// per tenant (an index seek on `(owner, claimed_at)`) and materialised, not once per
/// waiting row, before the waiting rows are sorted by it. `table`'s rows that are `waiting`.
fn tenants(table: &str, waiting: &str) -> String {
    format!(
        "WITH o AS MATERIALIZED (SELECT w.owner, (SELECT COALESCE(MAX(t.claimed_at), 0) FROM {table} t WHERE t.owner = w.owner) AS last \
                                FROM (SELECT DISTINCT owner FROM {table} WHERE {waiting}) w) "
    )
}

/// Claim the next scan to prepare for worker `by`, holding it until `lease`: the owner whose
/// last claim is oldest first (fair across tenants), then the oldest upload.
pub async fn claim_scan(db: &Db, by: &str, now: i64, lease: i64) -> sqlx::Result<Option<ClaimedScan>> {
    let sql = format!(
        "UPDATE scans SET lease_until = $1, claimed_by = $3, attempts = attempts + 1, claimed_at = $2, updated_at = $2 \
         WHERE id = ({}SELECT s.id FROM scans s JOIN o ON o.owner = s.owner WHERE s.status = 'preparing' AND (s.lease_until IS NULL OR s.lease_until < $2) \
                     AND COALESCE(s.not_before, 0) <= $2 ORDER BY o.last, s.created_at LIMIT 1{}) \
         RETURNING id, file, format",
        tenants("scans", "status = 'preparing'"),
        skip_locked(db, "s")
    );
    on!(db, p => sqlx::query_as(&sql).bind(lease).bind(now).bind(by).fetch_optional(p).await)
}

/// Claim the next queued job for worker `by`, holding it until `lease`, by the same
/// fairness as scans.
pub async fn claim_job(db: &Db, by: &str, now: i64, lease: i64) -> sqlx::Result<Option<ClaimedJob>> {
    let sql = format!(
        "UPDATE jobs SET status = 'running', attempts = attempts + 1, lease_until = $1, claimed_by = $3, started_at = COALESCE(started_at, $2), claimed_at = $2, \
                stage = 'starting', progress = 0, updated_at = $2 \
         WHERE id = ({}SELECT j.id FROM jobs j JOIN o ON o.owner = j.owner WHERE j.status = 'queued' AND COALESCE(j.not_before, 0) <= $2 \
                     ORDER BY o.last, j.created_at LIMIT 1{}) \
         RETURNING id, scan_id, params, classes, prompt, prompt_view, crashes",
        tenants("jobs", "status = 'queued'"),
        skip_locked(db, "j")
    );
    on!(db, p => sqlx::query_as(&sql).bind(lease).bind(now).bind(by).fetch_optional(p).await)
}

/// Renew the lease of a running job held by worker `by` and write its progress; true when
/// its owner asked to cancel it, or it is no longer running under `by` (the lease expired
/// and the job went back to the queue, or it was deleted): the task then stops.
pub async fn job_heartbeat(db: &Db, id: &str, by: &str, lease: i64, stage: &str, progress: f64, now: i64) -> sqlx::Result<bool> {
    let sql = "UPDATE jobs SET lease_until = $1, stage = $2, progress = $3, updated_at = $4 WHERE id = $5 AND status = 'running' AND claimed_by = $6 RETURNING cancel_requested";
    let cancel: Option<i64> = on!(db, p => sqlx::query_scalar(sql).bind(lease).bind(stage).bind(progress).bind(now).bind(id).bind(by).fetch_optional(p).await)?;
    Ok(cancel != Some(0))
}

/// Renew the lease of a preparing scan held by worker `by` and write its progress; true when
/// it is gone (deleted), no longer preparing, or no longer `by`'s.
pub async fn scan_heartbeat(db: &Db, id: &str, by: &str, lease: i64, stage: &str, progress: f64) -> sqlx::Result<bool> {
    let sql = "UPDATE scans SET lease_until = $1, stage = $2, progress = $3 WHERE id = $4 AND status = 'preparing' AND claimed_by = $5";
    let n = on!(db, p => sqlx::query(sql).bind(lease).bind(stage).bind(progress).bind(id).bind(by).execute(p).await.map(|r| r.rows_affected()))?;
    Ok(n == 0)
}

/// What [`recover`] writes and how far it lets work go.
pub struct Recovery<'a> {
    /// The stage of a job whose results the server itself stores.
    pub storing_stage: &'a str,
    /// Crashes while storing after which a job is quarantined.
    pub max_crashes: i64,
    /// Interruptions after which a job or scan fails.
    pub max_interruptions: i64,
    /// Error JSON of a quarantined job.
    pub quarantined: &'a str,
    /// Error JSON of a job whose server stopped too often.
    pub job_lost: &'a str,
    /// Error JSON of a scan whose server stopped too often.
    pub scan_lost: &'a str,
}

/// Work whose lease expired goes back to the queue, or fails once it has been interrupted
/// too often; returns the jobs re-queued. Each statement is one atomic update of the rows
/// it matches, so several workers may run this at once: a row another one already moved no
/// longer matches.
pub async fn recover(db: &Db, now: i64, r: &Recovery<'_>) -> sqlx::Result<u64> {
    let quarantine =
        "UPDATE jobs SET status = 'failed', error = $1, crashes = crashes + 1, lease_until = NULL, claimed_by = NULL, finished_at = $2, updated_at = $2 \
                      WHERE status = 'running' AND lease_until < $2 AND stage = $3 AND crashes + 1 >= $4";
    let retry_storing =
        "UPDATE jobs SET status = 'queued', stage = NULL, progress = 0, lease_until = NULL, claimed_by = NULL, crashes = crashes + 1, updated_at = $1 \
                         WHERE status = 'running' AND lease_until < $1 AND stage = $2";
    let job_lost = "UPDATE jobs SET status = 'failed', error = $1, interruptions = interruptions + 1, lease_until = NULL, claimed_by = NULL, finished_at = $2, updated_at = $2 \
                    WHERE status = 'running' AND lease_until < $2 AND interruptions + 1 >= $3";
    let job_back = "UPDATE jobs SET status = 'queued', stage = NULL, progress = 0, lease_until = NULL, claimed_by = NULL, \
                    attempts = CASE WHEN attempts > 0 THEN attempts - 1 ELSE 0 END, interruptions = interruptions + 1, updated_at = $1 \
                    WHERE status = 'running' AND lease_until < $1";
    let scan_lost = "UPDATE scans SET status = 'failed', error = $1, lease_until = NULL, claimed_by = NULL, updated_at = $2 \
                     WHERE status = 'preparing' AND lease_until < $2 AND interruptions + 1 >= $3";
    let scan_back = "UPDATE scans SET lease_until = NULL, claimed_by = NULL, attempts = CASE WHEN attempts > 0 THEN attempts - 1 ELSE 0 END, \
                     interruptions = interruptions + 1, updated_at = $1 WHERE status = 'preparing' AND lease_until < $1";
    on!(db, p => {
        sqlx::query(quarantine).bind(r.quarantined).bind(now).bind(r.storing_stage).bind(r.max_crashes).execute(p).await?;
        sqlx::query(retry_storing).bind(now).bind(r.storing_stage).execute(p).await?;
        sqlx::query(job_lost).bind(r.job_lost).bind(now).bind(r.max_interruptions).execute(p).await?;
        let requeued = sqlx::query(job_back).bind(now).execute(p).await?.rows_affected();
        sqlx::query(scan_lost).bind(r.scan_lost).bind(now).bind(r.max_interruptions).execute(p).await?;
        sqlx::query(scan_back).bind(now).execute(p).await?;
        Ok(requeued)
    })
}

/// At the end of a shutdown's grace period: every job worker `by` runs back to the queue
/// and every scan lease it holds released, their attempts given back. Other workers' work
/// is not touched.
pub async fn release_all(db: &Db, by: &str, now: i64) -> sqlx::Result<()> {
    let jobs_sql = "UPDATE jobs SET status = 'queued', stage = NULL, progress = 0, lease_until = NULL, claimed_by = NULL, \
                    attempts = CASE WHEN attempts > 0 THEN attempts - 1 ELSE 0 END, updated_at = $1 WHERE status = 'running' AND claimed_by = $2";
    let scans_sql = "UPDATE scans SET lease_until = NULL, claimed_by = NULL, attempts = CASE WHEN attempts > 0 THEN attempts - 1 ELSE 0 END \
                     WHERE status = 'preparing' AND claimed_by = $1";
    on!(db, p => {
        sqlx::query(jobs_sql).bind(now).bind(by).execute(p).await?;
        sqlx::query(scans_sql).bind(by).execute(p).await?;
        Ok(())
    })
}

//! The queue: what workers claim, the leases they hold while a task runs, and the recovery
//! of work whose server stopped (see `server::worker` for the policy these statements carry
//! out).

use super::Db;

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

/// Claim the next scan to prepare, holding it until `lease`: the owner whose last claim is
/// oldest first (fair across tenants), then the oldest upload.
pub async fn claim_scan(db: &Db, now: i64, lease: i64) -> sqlx::Result<Option<ClaimedScan>> {
    sqlx::query_as(
        "UPDATE scans SET lease_until = ?1, attempts = attempts + 1, claimed_at = ?2, updated_at = ?2 \
         WHERE id = (SELECT s.id FROM scans s WHERE s.status = 'preparing' AND (s.lease_until IS NULL OR s.lease_until < ?2) \
                     AND COALESCE(s.not_before, 0) <= ?2 \
                     ORDER BY (SELECT COALESCE(MAX(t.claimed_at), 0) FROM scans t WHERE t.owner = s.owner), s.created_at LIMIT 1) \
         RETURNING id, file, format",
    )
    .bind(lease)
    .bind(now)
    .fetch_optional(db)
    .await
}

/// Claim the next queued job, holding it until `lease`, by the same fairness as scans.
pub async fn claim_job(db: &Db, now: i64, lease: i64) -> sqlx::Result<Option<ClaimedJob>> {
    sqlx::query_as(
        "UPDATE jobs SET status = 'running', attempts = attempts + 1, lease_until = ?1, started_at = COALESCE(started_at, ?2), claimed_at = ?2, \
                stage = 'starting', progress = 0, updated_at = ?2 \
         WHERE id = (SELECT j.id FROM jobs j WHERE j.status = 'queued' AND COALESCE(j.not_before, 0) <= ?2 \
                     ORDER BY (SELECT COALESCE(MAX(k.claimed_at), 0) FROM jobs k WHERE k.owner = j.owner), j.created_at LIMIT 1) \
         RETURNING id, scan_id, params, classes, prompt, prompt_view, crashes",
    )
    .bind(lease)
    .bind(now)
    .fetch_optional(db)
    .await
}

/// Renew a running job's lease and write its progress; true when its owner asked to cancel
/// it or it is no longer running.
pub async fn job_heartbeat(db: &Db, id: &str, lease: i64, stage: &str, progress: f64, now: i64) -> sqlx::Result<bool> {
    let cancel: Option<i64> = sqlx::query_scalar(
        "UPDATE jobs SET lease_until = ?, stage = ?, progress = ?, updated_at = ? WHERE id = ? AND status = 'running' RETURNING cancel_requested",
    )
    .bind(lease)
    .bind(stage)
    .bind(progress)
    .bind(now)
    .bind(id)
    .fetch_optional(db)
    .await?;
    Ok(cancel != Some(0))
}

/// Renew a preparing scan's lease and write its progress; true when it is gone (deleted) or
/// no longer preparing.
pub async fn scan_heartbeat(db: &Db, id: &str, lease: i64, stage: &str, progress: f64) -> sqlx::Result<bool> {
    let r = sqlx::query("UPDATE scans SET lease_until = ?, stage = ?, progress = ? WHERE id = ? AND status = 'preparing'")
        .bind(lease)
        .bind(stage)
        .bind(progress)
        .bind(id)
        .execute(db)
        .await?;
    Ok(r.rows_affected() == 0)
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
/// too often; returns the jobs re-queued.
pub async fn recover(db: &Db, now: i64, r: &Recovery<'_>) -> sqlx::Result<u64> {
    sqlx::query(
        "UPDATE jobs SET status = 'failed', error = ?, crashes = crashes + 1, lease_until = NULL, finished_at = ?, updated_at = ? \
         WHERE status = 'running' AND lease_until < ? AND stage = ? AND crashes + 1 >= ?",
    )
    .bind(r.quarantined)
    .bind(now)
    .bind(now)
    .bind(now)
    .bind(r.storing_stage)
    .bind(r.max_crashes)
    .execute(db)
    .await?;
    sqlx::query(
        "UPDATE jobs SET status = 'queued', stage = NULL, progress = 0, lease_until = NULL, crashes = crashes + 1, updated_at = ? \
         WHERE status = 'running' AND lease_until < ? AND stage = ?",
    )
    .bind(now)
    .bind(now)
    .bind(r.storing_stage)
    .execute(db)
    .await?;
    sqlx::query(
        "UPDATE jobs SET status = 'failed', error = ?, interruptions = interruptions + 1, lease_until = NULL, finished_at = ?, updated_at = ? \
         WHERE status = 'running' AND lease_until < ? AND interruptions + 1 >= ?",
    )
    .bind(r.job_lost)
    .bind(now)
    .bind(now)
    .bind(now)
    .bind(r.max_interruptions)
    .execute(db)
    .await?;
    let requeued = sqlx::query(
        "UPDATE jobs SET status = 'queued', stage = NULL, progress = 0, lease_until = NULL, attempts = MAX(attempts - 1, 0), \
         interruptions = interruptions + 1, updated_at = ? WHERE status = 'running' AND lease_until < ?",
    )
    .bind(now)
    .bind(now)
    .execute(db)
    .await?
    .rows_affected();
    sqlx::query(
        "UPDATE scans SET status = 'failed', error = ?, lease_until = NULL, updated_at = ? \
         WHERE status = 'preparing' AND lease_until < ? AND interruptions + 1 >= ?",
    )
    .bind(r.scan_lost)
    .bind(now)
    .bind(now)
    .bind(r.max_interruptions)
    .execute(db)
    .await?;
    sqlx::query(
        "UPDATE scans SET lease_until = NULL, attempts = MAX(attempts - 1, 0), interruptions = interruptions + 1, updated_at = ? \
         WHERE status = 'preparing' AND lease_until < ?",
    )
    .bind(now)
    .bind(now)
    .execute(db)
    .await?;
    Ok(requeued)
}

/// At the end of a shutdown's grace period: every running job back to the queue and every
/// scan's lease released, their attempts given back.
pub async fn release_all(db: &Db, now: i64) -> sqlx::Result<()> {
    sqlx::query("UPDATE jobs SET status = 'queued', stage = NULL, progress = 0, lease_until = NULL, attempts = MAX(attempts - 1, 0), updated_at = ? WHERE status = 'running'")
        .bind(now)
        .execute(db)
        .await?;
    sqlx::query("UPDATE scans SET lease_until = NULL, attempts = MAX(attempts - 1, 0) WHERE status = 'preparing' AND lease_until IS NOT NULL")
        .execute(db)
        .await?;
    Ok(())
}

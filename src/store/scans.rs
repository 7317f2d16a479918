//! The `scans` table: uploads, their preparation (views rendered by a task) and deletion.

use super::{on, Db, UnknownStatus};

/// Where a scan is in its life.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScanStatus {
    /// Uploaded; a worker parses it and renders its views.
    Preparing,
    /// Views rendered; jobs may use it.
    Ready,
    /// Preparation failed for good (`error` says why).
    Failed,
}

impl ScanStatus {
    /// The text stored in the database and shown by the API.
    pub fn as_str(self) -> &'static str {
        match self {
            ScanStatus::Preparing => "preparing",
            ScanStatus::Ready => "ready",
            ScanStatus::Failed => "failed",
        }
    }
}

impl TryFrom<String> for ScanStatus {
    type Error = UnknownStatus;
    fn try_from(s: String) -> Result<Self, UnknownStatus> {
        Ok(match s.as_str() {
            "preparing" => ScanStatus::Preparing,
            "ready" => ScanStatus::Ready,
            "failed" => ScanStatus::Failed,
            _ => return Err(UnknownStatus(s)),
        })
    }
}

/// A scan as the API shows it.
#[derive(Clone, Debug, sqlx::FromRow)]
pub struct ScanRow {
    /// Scan id (UUID).
    pub id: String,
    /// Status.
    #[sqlx(try_from = "String")]
    pub status: ScanStatus,
    /// Format hint of the upload.
    pub format: Option<String>,
    /// The upload's path relative to the data directory.
    pub file: String,
    /// Upload size.
    pub bytes: i64,
    /// SHA-256 of the upload, hex.
    pub sha256: String,
    /// Points, once prepared.
    pub points: Option<i64>,
    /// JSON: bounds, properties, CRS.
    pub info: Option<String>,
    /// JSON of the rendered views.
    pub views: Option<String>,
    /// JSON `{code, message}` when failed.
    pub error: Option<String>,
    /// Created, unix ms.
    pub created_at: i64,
    /// Last change, unix ms.
    pub updated_at: i64,
    /// Preparation stage while preparing.
    pub stage: Option<String>,
    /// Preparation progress, 0 to 1.
    pub progress: f64,
    /// The file name it was uploaded as (`?name=`), if given.
    pub name: Option<String>,
}

const COLUMNS: &str = "id, status, format, file, bytes, sha256, points, info, views, error, created_at, updated_at, stage, progress, name";

/// A new upload, stored as `preparing`.
pub struct NewScan<'a> {
    /// Scan id.
    pub id: &'a str,
    /// Owner (API key id).
    pub owner: &'a str,
    /// Format hint.
    pub format: Option<&'a str>,
    /// Path relative to the data directory.
    pub file: &'a str,
    /// The file name it was uploaded as.
    pub name: Option<&'a str>,
    /// Size.
    pub bytes: i64,
    /// SHA-256, hex.
    pub sha256: &'a str,
}

/// Insert an upload.
pub async fn insert(db: &Db, s: &NewScan<'_>, now: i64) -> sqlx::Result<()> {
    let sql = "INSERT INTO scans (id, owner, status, format, file, name, bytes, sha256, created_at, updated_at) \
               VALUES ($1, $2, 'preparing', $3, $4, $5, $6, $7, $8, $8)";
    on!(db, p => sqlx::query(sql).bind(s.id).bind(s.owner).bind(s.format).bind(s.file).bind(s.name).bind(s.bytes).bind(s.sha256).bind(now).execute(p).await.map(|_| ()))?;
    Ok(())
}

/// The scan `id` of `owner`.
pub async fn get(db: &Db, owner: &str, id: &str) -> sqlx::Result<Option<ScanRow>> {
    let sql = format!("SELECT {COLUMNS} FROM scans WHERE id = $1 AND owner = $2");
    on!(db, p => sqlx::query_as(&sql).bind(id).bind(owner).fetch_optional(p).await)
}

/// A page of `owner`'s scans, newest first, and how many there are.
pub async fn list(db: &Db, owner: &str, limit: i64, offset: i64) -> sqlx::Result<(Vec<ScanRow>, i64)> {
    let sql = format!("SELECT {COLUMNS} FROM scans WHERE owner = $1 ORDER BY created_at DESC, id LIMIT $2 OFFSET $3");
    let rows = on!(db, p => sqlx::query_as(&sql).bind(owner).bind(limit).bind(offset).fetch_all(p).await)?;
    let total: i64 = on!(db, p => sqlx::query_scalar("SELECT COUNT(*) FROM scans WHERE owner = $1").bind(owner).fetch_one(p).await)?;
    Ok((rows, total))
}

/// Scans being prepared, of `owner` or of everyone.
pub async fn count_preparing(db: &Db, owner: Option<&str>) -> sqlx::Result<i64> {
    let sql = "SELECT COUNT(*) FROM scans WHERE ($1 IS NULL OR owner = $1) AND status = 'preparing'";
    on!(db, p => sqlx::query_scalar(sql).bind(owner).fetch_one(p).await)
}

/// Bytes `owner` stores: uploads, rendered views and results. (PostgreSQL's SUM of BIGINT
/// is NUMERIC: the casts keep both backends' column a 64-bit integer.)
pub async fn stored_bytes(db: &Db, owner: &str) -> sqlx::Result<i64> {
    let scans_sql = "SELECT CAST(COALESCE(SUM(bytes + views_bytes), 0) AS BIGINT) FROM scans WHERE owner = $1";
    let results_sql = "SELECT CAST(COALESCE(SUM(r.bytes), 0) AS BIGINT) FROM results r JOIN jobs j ON j.id = r.job_id WHERE j.owner = $1";
    let scans: i64 = on!(db, p => sqlx::query_scalar(scans_sql).bind(owner).fetch_one(p).await)?;
    let results: i64 = on!(db, p => sqlx::query_scalar(results_sql).bind(owner).fetch_one(p).await)?;
    Ok(scans + results)
}

/// The scan's point count (0 before it is prepared).
pub async fn points(db: &Db, id: &str) -> sqlx::Result<i64> {
    on!(db, p => sqlx::query_scalar("SELECT COALESCE(points, 0) FROM scans WHERE id = $1").bind(id).fetch_one(p).await)
}

/// Delete the scan (its jobs, masks and results cascade); returns the ids of its jobs, whose
/// files the caller removes.
pub async fn delete(db: &Db, id: &str) -> sqlx::Result<Vec<String>> {
    let jobs: Vec<String> = on!(db, p => sqlx::query_scalar("SELECT id FROM jobs WHERE scan_id = $1").bind(id).fetch_all(p).await)?;
    on!(db, p => sqlx::query("DELETE FROM scans WHERE id = $1").bind(id).execute(p).await.map(|_| ()))?;
    Ok(jobs)
}

/// Whether the scan still exists.
pub async fn exists(db: &Db, id: &str) -> sqlx::Result<bool> {
    let one: Option<String> = on!(db, p => sqlx::query_scalar("SELECT id FROM scans WHERE id = $1").bind(id).fetch_optional(p).await)?;
    Ok(one.is_some())
}

/// The upload's path and format hint.
pub async fn file(db: &Db, id: &str) -> sqlx::Result<(String, Option<String>)> {
    on!(db, p => sqlx::query_as("SELECT file, format FROM scans WHERE id = $1").bind(id).fetch_one(p).await)
}

/// Crashes of the scan's preparation so far (0 for a deleted scan).
pub async fn crashes(db: &Db, id: &str) -> sqlx::Result<i64> {
    let n: Option<i64> = on!(db, p => sqlx::query_scalar("SELECT crashes FROM scans WHERE id = $1").bind(id).fetch_optional(p).await)?;
    Ok(n.unwrap_or(0))
}

/// A prepared scan: ready with its points, info and views. Returns the rows changed (0: it
/// was deleted, is no longer preparing, or another worker `by` took it over).
#[allow(clippy::too_many_arguments)]
pub async fn mark_ready(db: &Db, id: &str, by: &str, points: i64, info: &str, views: &str, views_bytes: i64, now: i64) -> sqlx::Result<u64> {
    let sql = "UPDATE scans SET status = 'ready', points = $1, info = $2, views = $3, views_bytes = $4, lease_until = NULL, updated_at = $5 \
               WHERE id = $6 AND status = 'preparing' AND claimed_by = $7";
    let r = on!(db, p => sqlx::query(sql).bind(points).bind(info).bind(views).bind(views_bytes).bind(now).bind(id).bind(by).execute(p).await.map(|r| r.rows_affected()))?;
    Ok(r)
}

/// A preparation failed for good with `error` (JSON `{code, message}`).
pub async fn mark_failed(db: &Db, id: &str, by: &str, error: &str, now: i64) -> sqlx::Result<u64> {
    let sql = "UPDATE scans SET status = 'failed', error = $1, lease_until = NULL, updated_at = $2 WHERE id = $3 AND status = 'preparing' AND claimed_by = $4";
    on!(db, p => sqlx::query(sql).bind(error).bind(now).bind(id).bind(by).execute(p).await.map(|r| r.rows_affected()))
}

/// Back to the queue from `not_before`: a crash is counted, otherwise the attempt is given
/// back.
pub async fn retry(db: &Db, id: &str, by: &str, not_before: i64, crashed: bool, now: i64) -> sqlx::Result<u64> {
    let sql = "UPDATE scans SET lease_until = NULL, claimed_by = NULL, not_before = $1, crashes = crashes + $2, \
               attempts = CASE WHEN attempts > $3 THEN attempts - $3 ELSE 0 END, updated_at = $4 \
               WHERE id = $5 AND status = 'preparing' AND claimed_by = $6";
    on!(db, p => sqlx::query(sql).bind(not_before).bind(crashed as i64).bind((!crashed) as i64).bind(now).bind(id).bind(by).execute(p).await.map(|r| r.rows_affected()))
}

/// Release the lease and give the attempt back (the server is stopping).
pub async fn give_back(db: &Db, id: &str, by: &str) -> sqlx::Result<u64> {
    let sql = "UPDATE scans SET lease_until = NULL, claimed_by = NULL, attempts = CASE WHEN attempts > 0 THEN attempts - 1 ELSE 0 END \
               WHERE id = $1 AND status = 'preparing' AND claimed_by = $2";
    on!(db, p => sqlx::query(sql).bind(id).bind(by).execute(p).await.map(|r| r.rows_affected()))
}

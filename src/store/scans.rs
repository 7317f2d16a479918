//! The `scans` table: uploads, their preparation (views rendered by a task) and deletion.

use super::{Db, UnknownStatus};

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
    sqlx::query(
        "INSERT INTO scans (id, owner, status, format, file, name, bytes, sha256, created_at, updated_at) VALUES (?, ?, 'preparing', ?, ?, ?, ?, ?, ?, ?)",
    )
    .bind(s.id)
    .bind(s.owner)
    .bind(s.format)
    .bind(s.file)
    .bind(s.name)
    .bind(s.bytes)
    .bind(s.sha256)
    .bind(now)
    .bind(now)
    .execute(db)
    .await?;
    Ok(())
}

/// The scan `id` of `owner`.
pub async fn get(db: &Db, owner: &str, id: &str) -> sqlx::Result<Option<ScanRow>> {
    sqlx::query_as(&format!("SELECT {COLUMNS} FROM scans WHERE id = ? AND owner = ?")).bind(id).bind(owner).fetch_optional(db).await
}

/// A page of `owner`'s scans, newest first, and how many there are.
pub async fn list(db: &Db, owner: &str, limit: i64, offset: i64) -> sqlx::Result<(Vec<ScanRow>, i64)> {
    let rows = sqlx::query_as(&format!("SELECT {COLUMNS} FROM scans WHERE owner = ? ORDER BY created_at DESC, id LIMIT ? OFFSET ?"))
        .bind(owner)
        .bind(limit)
        .bind(offset)
        .fetch_all(db)
        .await?;
    let total: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM scans WHERE owner = ?").bind(owner).fetch_one(db).await?;
    Ok((rows, total))
}

/// Scans being prepared, of `owner` or of everyone.
pub async fn count_preparing(db: &Db, owner: Option<&str>) -> sqlx::Result<i64> {
    match owner {
        Some(o) => sqlx::query_scalar("SELECT COUNT(*) FROM scans WHERE owner = ? AND status = 'preparing'").bind(o).fetch_one(db).await,
        None => sqlx::query_scalar("SELECT COUNT(*) FROM scans WHERE status = 'preparing'").fetch_one(db).await,
    }
}

/// Bytes `owner` stores: uploads, rendered views and results.
pub async fn stored_bytes(db: &Db, owner: &str) -> sqlx::Result<i64> {
    let scans: i64 = sqlx::query_scalar("SELECT COALESCE(SUM(bytes + views_bytes), 0) FROM scans WHERE owner = ?").bind(owner).fetch_one(db).await?;
    let results: i64 = sqlx::query_scalar("SELECT COALESCE(SUM(r.bytes), 0) FROM results r JOIN jobs j ON j.id = r.job_id WHERE j.owner = ?")
        .bind(owner)
        .fetch_one(db)
        .await?;
    Ok(scans + results)
}

/// The scan's point count (0 before it is prepared).
pub async fn points(db: &Db, id: &str) -> sqlx::Result<i64> {
    sqlx::query_scalar("SELECT COALESCE(points, 0) FROM scans WHERE id = ?").bind(id).fetch_one(db).await
}

/// Delete the scan (its jobs, masks and results cascade); returns the ids of its jobs, whose
/// files the caller removes.
pub async fn delete(db: &Db, id: &str) -> sqlx::Result<Vec<String>> {
    let jobs: Vec<String> = sqlx::query_scalar("SELECT id FROM jobs WHERE scan_id = ?").bind(id).fetch_all(db).await?;
    sqlx::query("DELETE FROM scans WHERE id = ?").bind(id).execute(db).await?;
    Ok(jobs)
}

/// Whether the scan still exists.
pub async fn exists(db: &Db, id: &str) -> sqlx::Result<bool> {
    let one: Option<i64> = sqlx::query_scalar("SELECT 1 FROM scans WHERE id = ?").bind(id).fetch_optional(db).await?;
    Ok(one.is_some())
}

/// The upload's path and format hint.
pub async fn file(db: &Db, id: &str) -> sqlx::Result<(String, Option<String>)> {
    sqlx::query_as("SELECT file, format FROM scans WHERE id = ?").bind(id).fetch_one(db).await
}

/// Crashes of the scan's preparation so far (0 for a deleted scan).
pub async fn crashes(db: &Db, id: &str) -> sqlx::Result<i64> {
    Ok(sqlx::query_scalar("SELECT crashes FROM scans WHERE id = ?").bind(id).fetch_optional(db).await?.unwrap_or(0))
}

/// A prepared scan: ready with its points, info and views. Returns the rows changed (0: it
/// was deleted or is no longer preparing).
pub async fn mark_ready(db: &Db, id: &str, points: i64, info: &str, views: &str, views_bytes: i64, now: i64) -> sqlx::Result<u64> {
    Ok(sqlx::query("UPDATE scans SET status = 'ready', points = ?, info = ?, views = ?, views_bytes = ?, lease_until = NULL, updated_at = ? WHERE id = ? AND status = 'preparing'")
        .bind(points)
        .bind(info)
        .bind(views)
        .bind(views_bytes)
        .bind(now)
        .bind(id)
        .execute(db)
        .await?
        .rows_affected())
}

/// A preparation failed for good with `error` (JSON `{code, message}`).
pub async fn mark_failed(db: &Db, id: &str, error: &str, now: i64) -> sqlx::Result<u64> {
    Ok(sqlx::query("UPDATE scans SET status = 'failed', error = ?, lease_until = NULL, updated_at = ? WHERE id = ? AND status = 'preparing'")
        .bind(error)
        .bind(now)
        .bind(id)
        .execute(db)
        .await?
        .rows_affected())
}

/// Back to the queue from `not_before`: a crash is counted, otherwise the attempt is given
/// back.
pub async fn retry(db: &Db, id: &str, not_before: i64, crashed: bool, now: i64) -> sqlx::Result<u64> {
    Ok(sqlx::query(
        "UPDATE scans SET lease_until = NULL, not_before = ?, crashes = crashes + ?, attempts = MAX(attempts - ?, 0), updated_at = ? WHERE id = ? AND status = 'preparing'",
    )
    .bind(not_before)
    .bind(crashed as i64)
    .bind((!crashed) as i64)
    .bind(now)
    .bind(id)
    .execute(db)
    .await?
    .rows_affected())
}

/// Release the lease and give the attempt back (the server is stopping).
pub async fn give_back(db: &Db, id: &str) -> sqlx::Result<u64> {
    Ok(sqlx::query("UPDATE scans SET lease_until = NULL, attempts = MAX(attempts - 1, 0) WHERE id = ? AND status = 'preparing'")
        .bind(id)
        .execute(db)
        .await?
        .rows_affected())
}

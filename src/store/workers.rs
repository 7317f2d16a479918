//! The `workers` table: the worker processes on this database, each renewing its row while it
//! lives, so that any API replica can say which workers are alive and how deep the queue is.

use super::{on, Db};

/// A worker process as /readyz shows it.
#[derive(Clone, Debug, sqlx::FromRow, serde::Serialize)]
pub struct WorkerRow {
    /// Its id (host, pid, random suffix).
    pub id: String,
    /// Its host name.
    pub host: String,
    /// Jobs it runs at once.
    pub slots: i64,
    /// Jobs and scans it runs now.
    pub running: i64,
    /// Started, unix ms.
    pub started_at: i64,
    /// Last renewal, unix ms.
    pub seen_at: i64,
}

/// Record (or renew) worker `id`: alive at `now`, running `running` tasks.
pub async fn beat(db: &Db, id: &str, host: &str, slots: i64, running: i64, now: i64) -> sqlx::Result<()> {
    let sql = "INSERT INTO workers (id, host, slots, running, started_at, seen_at) VALUES ($1, $2, $3, $4, $5, $5) \
               ON CONFLICT (id) DO UPDATE SET running = excluded.running, seen_at = excluded.seen_at";
    on!(db, p => sqlx::query(sql).bind(id).bind(host).bind(slots).bind(running).bind(now).execute(p).await.map(|_| ()))?;
    Ok(())
}

/// Workers seen at or after `since`, oldest first (a read: /readyz calls it).
pub async fn live(db: &Db, since: i64) -> sqlx::Result<Vec<WorkerRow>> {
    let sql = "SELECT id, host, slots, running, started_at, seen_at FROM workers WHERE seen_at >= $1 ORDER BY started_at, id";
    on!(db, p => sqlx::query_as(sql).bind(since).fetch_all(p).await)
}

/// Delete the rows of workers last seen before `before` (a worker killed with `kill -9`
/// leaves its row behind).
pub async fn forget(db: &Db, before: i64) -> sqlx::Result<()> {
    on!(db, p => sqlx::query("DELETE FROM workers WHERE seen_at < $1").bind(before).execute(p).await.map(|_| ()))
}

/// Worker `id` stopped cleanly.
pub async fn remove(db: &Db, id: &str) -> sqlx::Result<()> {
    on!(db, p => sqlx::query("DELETE FROM workers WHERE id = $1").bind(id).execute(p).await.map(|_| ()))?;
    Ok(())
}

/// Jobs waiting for a worker and scans waiting for or in preparation.
pub async fn queue_depth(db: &Db) -> sqlx::Result<(i64, i64)> {
    let jobs: i64 = on!(db, p => sqlx::query_scalar("SELECT COUNT(*) FROM jobs WHERE status = 'queued'").fetch_one(p).await)?;
    let scans: i64 = on!(db, p => sqlx::query_scalar("SELECT COUNT(*) FROM scans WHERE status = 'preparing'").fetch_one(p).await)?;
    Ok((jobs, scans))
}

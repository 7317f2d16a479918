//! The `api_keys` table: the hashes of the configured keys (keys themselves are never stored).

use super::Db;

/// Record key `id` with its SHA-256 `hash` (hex) unless it is there.
pub async fn insert(db: &Db, id: &str, hash: &str, now: i64) -> sqlx::Result<()> {
    sqlx::query("INSERT OR IGNORE INTO api_keys (id, hash, created_at) VALUES (?, ?, ?)").bind(id).bind(hash).bind(now).execute(db).await?;
    Ok(())
}

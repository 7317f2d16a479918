//! The `api_keys` table: the hashes of the configured keys (keys themselves are never stored).

use super::{on, Db};

/// Record key `id` with its SHA-256 `hash` (hex) unless it is there.
pub async fn insert(db: &Db, id: &str, hash: &str, now: i64) -> sqlx::Result<()> {
    on!(db, p => sqlx::query("INSERT INTO api_keys (id, hash, created_at) VALUES ($1, $2, $3) ON CONFLICT DO NOTHING").bind(id).bind(hash).bind(now).execute(p).await.map(|_| ()))?;
    Ok(())
}

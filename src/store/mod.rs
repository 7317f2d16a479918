//! The service's storage: every SQL statement of the service lives in this module, one
//! submodule per table group, each a function over the pool with typed rows.
//!
//! - [`scans`]: uploads and their preparation ([`ScanRow`], [`ScanStatus`]).
//! - [`jobs`]: jobs, their cancellation and their results ([`JobRow`], [`JobStatus`]).
//! - [`queue`]: what workers claim, the leases they renew and the recovery of expired ones.
//! - [`keys`]: API keys.
//!
//! Status strings appear only here: in the SQL text and in the enums' `as_str`. Times are
//! unix milliseconds. Nothing here knows HTTP; handlers turn rows into responses.

pub mod jobs;
pub mod keys;
pub mod queue;
pub mod scans;

pub use jobs::{JobRow, JobStatus};
pub use scans::{ScanRow, ScanStatus};

/// The database.
pub type Db = sqlx::SqlitePool;

/// Open (creating) the database at `path` and run the embedded migrations (`migrations/`):
/// WAL, synchronous writes, foreign keys, a 10 s busy timeout.
pub async fn open(path: &std::path::Path) -> anyhow::Result<Db> {
    use anyhow::Context;
    use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
    let opts = SqliteConnectOptions::new()
        .filename(path)
        .create_if_missing(true)
        .journal_mode(SqliteJournalMode::Wal)
        .synchronous(SqliteSynchronous::Full)
        .busy_timeout(std::time::Duration::from_secs(10))
        .foreign_keys(true);
    let db = SqlitePoolOptions::new().max_connections(8).connect_with(opts).await.with_context(|| format!("cannot open database {}", path.display()))?;
    sqlx::migrate!("./migrations").run(&db).await.context("database migration failed")?;
    Ok(db)
}

/// Whether the database answers.
pub async fn ping(db: &Db) -> bool {
    sqlx::query("SELECT 1").execute(db).await.is_ok()
}

/// Unknown status text in a row (a database written by another version).
#[derive(Debug)]
pub struct UnknownStatus(pub String);

impl std::fmt::Display for UnknownStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "unknown status {:?} in the database", self.0)
    }
}

impl std::error::Error for UnknownStatus {}

/// Parse a JSON text column, `None` when absent or not JSON.
pub fn parse_json(text: &Option<String>) -> Option<serde_json::Value> {
    text.as_deref().and_then(|s| serde_json::from_str(s).ok())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statuses_round_trip_and_unknown_text_is_an_error() {
        for s in JobStatus::ALL {
            assert_eq!(JobStatus::try_from(s.as_str().to_string()).unwrap(), s);
        }
        for s in [ScanStatus::Preparing, ScanStatus::Ready, ScanStatus::Failed] {
            assert_eq!(ScanStatus::try_from(s.as_str().to_string()).unwrap(), s);
        }
        assert!(JobStatus::parse("done").is_none());
        assert_eq!(ScanStatus::try_from("gone".to_string()).unwrap_err().to_string(), "unknown status \"gone\" in the database");
    }

    #[tokio::test]
    async fn a_job_is_claimed_once_cancelled_only_while_queued_and_listed_by_status() {
        let dir = tempfile::tempdir().unwrap();
        let db = open(&dir.path().join("t.db")).await.unwrap();
        let scan = scans::NewScan { id: "s1", owner: "k", format: Some("ply"), file: "scans/s1/scan.ply", name: None, bytes: 10, sha256: "ab" };
        scans::insert(&db, &scan, 1).await.unwrap();
        assert_eq!(scans::get(&db, "k", "s1").await.unwrap().unwrap().status, ScanStatus::Preparing);
        assert!(scans::get(&db, "other", "s1").await.unwrap().is_none(), "another owner does not see it");
        for (id, t) in [("j1", 2), ("j2", 3)] {
            let job = jobs::NewJob {
                id,
                owner: "k",
                scan_id: "s1",
                idempotency_key: None,
                params: "{}",
                classes: None,
                prompt: b"png",
                prompt_view: 0,
                extra_prompts: &[],
                request_sha256: "x",
            };
            jobs::insert(&db, &job, t).await.unwrap();
        }
        // The oldest job first; a claimed job is not claimed again.
        let first = queue::claim_job(&db, 10, 100).await.unwrap().unwrap();
        assert_eq!((first.id.as_str(), first.prompt.as_slice()), ("j1", b"png".as_slice()));
        assert_eq!(queue::claim_job(&db, 10, 100).await.unwrap().unwrap().id, "j2");
        assert!(queue::claim_job(&db, 10, 100).await.unwrap().is_none());
        // Running: not cancellable as queued, but a cancel can be requested and the heartbeat
        // reports it.
        assert!(!jobs::cancel_queued(&db, "j1", 11).await.unwrap());
        assert!(!queue::job_heartbeat(&db, "j1", 200, "voting", 0.5, 11).await.unwrap());
        assert!(jobs::request_cancel(&db, "j1", 12).await.unwrap());
        assert!(queue::job_heartbeat(&db, "j1", 200, "voting", 0.5, 12).await.unwrap());
        jobs::mark_cancelled(&db, "j1", 13).await.unwrap();
        // An expired lease goes back to the queue.
        let rules = queue::Recovery { storing_stage: "storing", max_crashes: 2, max_interruptions: 5, quarantined: "{}", job_lost: "{}", scan_lost: "{}" };
        assert_eq!(queue::recover(&db, 1_000, &rules).await.unwrap(), 1);
        let running = jobs::list(&db, "k", Some(JobStatus::Queued), Some("s1"), 10, 0).await.unwrap();
        assert_eq!(running.iter().map(|j| j.id.as_str()).collect::<Vec<_>>(), ["j2"]);
        let cancelled = jobs::get(&db, "k", "j1").await.unwrap().unwrap();
        assert_eq!((cancelled.status, cancelled.stage.as_deref(), cancelled.progress), (JobStatus::Cancelled, Some("voting"), 0.5));
        assert_eq!(jobs::active_on_scan(&db, "s1").await.unwrap(), 1);
        let mut gone = scans::delete(&db, "s1").await.unwrap();
        gone.sort();
        assert_eq!(gone, ["j1", "j2"]);
        assert!(jobs::get_any(&db, "j2").await.unwrap().is_none(), "jobs cascade with their scan");
    }
}

//! The service's storage: every SQL statement of the service lives in this module, one
//! submodule per table group, each a function over the pool with typed rows.
//!
//! - [`scans`]: uploads and their preparation ([`ScanRow`], [`ScanStatus`]).
//! - [`jobs`]: jobs, their cancellation and their results ([`JobRow`], [`JobStatus`]).
//! - [`queue`]: what workers claim, the leases they renew and the recovery of expired ones.
//! - [`keys`]: API keys.
//! - [`workers`]: the live worker processes.
//!
//! One text per statement serves SQLite and PostgreSQL ([`Db`]); the schemas are
//! `migrations/` and `migrations-postgres/`, and the same contract test runs on both.
//!
//! Status strings appear only here: in the SQL text and in the enums' `as_str`. Times are
//! unix milliseconds. Nothing here knows HTTP; handlers turn rows into responses.

pub mod jobs;
pub mod keys;
pub mod queue;
pub mod scans;
pub mod workers;

pub use jobs::{JobRow, JobStatus};
pub use scans::{ScanRow, ScanStatus};

/// The database: SQLite (the embedded default, one file) or PostgreSQL (several API and
/// worker processes on several machines). Every statement is written once, in the SQL both
/// accept (`$N` parameters, `ON CONFLICT`, `CASE` instead of two-argument `MAX`); the few
/// that differ ([`Db::is_postgres`]) say so where they are built.
#[derive(Clone, Debug)]
pub enum Db {
    /// One SQLite file.
    Sqlite(sqlx::SqlitePool),
    /// A PostgreSQL database.
    Postgres(sqlx::PgPool),
}

impl Db {
    /// Whether this is PostgreSQL.
    pub fn is_postgres(&self) -> bool {
        matches!(self, Db::Postgres(_))
    }
    /// The backend's name, for logs and /readyz.
    pub fn backend(&self) -> &'static str {
        if self.is_postgres() {
            "postgres"
        } else {
            "sqlite"
        }
    }
}

/// Run `$body` with `$p` bound to the backend's pool: the body is compiled once per backend,
/// so one statement text serves both.
macro_rules! on {
    ($db:expr, $p:ident => $body:expr) => {
        match $db {
            $crate::store::Db::Sqlite($p) => $body,
            $crate::store::Db::Postgres($p) => $body,
        }
    };
}
pub(crate) use on;

/// Whether `target` names a PostgreSQL database (`postgres://` or `postgresql://`).
pub fn is_postgres_url(target: &str) -> bool {
    target.starts_with("postgres://") || target.starts_with("postgresql://")
}

/// Open the database `target` and run its embedded migrations: a `postgres://` URL
/// (`migrations-postgres/`), else a SQLite file path, created if missing (`migrations/`:
/// WAL, synchronous writes, foreign keys, a 10 s busy timeout).
pub async fn open(target: &str) -> anyhow::Result<Db> {
    use anyhow::Context;
    if is_postgres_url(target) {
        let db = sqlx::postgres::PgPoolOptions::new()
            .max_connections(8)
            .acquire_timeout(std::time::Duration::from_secs(10))
            .connect(target)
            .await
            .with_context(|| format!("cannot connect to the database {}", redact(target)))?;
        sqlx::migrate!("./migrations-postgres").run(&db).await.context("database migration failed")?;
        return Ok(Db::Postgres(db));
    }
    use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
    let path = target.strip_prefix("sqlite://").unwrap_or(target);
    let opts = SqliteConnectOptions::new()
        .filename(path)
        .create_if_missing(true)
        .journal_mode(SqliteJournalMode::Wal)
        .synchronous(SqliteSynchronous::Full)
        .busy_timeout(std::time::Duration::from_secs(10))
        .foreign_keys(true);
    let db = SqlitePoolOptions::new().max_connections(8).connect_with(opts).await.with_context(|| format!("cannot open database {path}"))?;
    sqlx::migrate!("./migrations").run(&db).await.context("database migration failed")?;
    Ok(Db::Sqlite(db))
}

/// `url` without its password, for messages.
pub fn redact(url: &str) -> String {
    match url::Url::parse(url) {
        Ok(mut u) if u.password().is_some() => {
            let _ = u.set_password(Some("***"));
            u.to_string()
        }
        _ => url.to_string(),
    }
}

/// Whether the database answers.
pub async fn ping(db: &Db) -> bool {
    on!(db, p => sqlx::query("SELECT 1").execute(p).await.is_ok())
}

/// Whether `e` says the database cannot grow: SQLite's SQLITE_FULL (13) or PostgreSQL's
/// disk_full (53100).
pub fn is_full(e: &sqlx::Error) -> bool {
    matches!(e, sqlx::Error::Database(d) if matches!(d.code().as_deref(), Some("13") | Some("53100")))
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
    async fn sqlite_a_job_is_claimed_once_cancelled_only_while_queued_and_listed_by_status() {
        let dir = tempfile::tempdir().unwrap();
        let db = open(dir.path().join("t.db").to_str().unwrap()).await.unwrap();
        claims_leases_and_cascades(&db).await;
    }

    #[tokio::test]
    async fn postgres_a_job_is_claimed_once_cancelled_only_while_queued_and_listed_by_status() {
        let Some(url) = crate::testing::fresh_postgres().await else {
            eprintln!("BRIDGESEG_TEST_POSTGRES is unset: scripts/test sets it");
            return;
        };
        let db = open(&url).await.unwrap();
        assert!(db.is_postgres());
        claims_leases_and_cascades(&db).await;
    }

    /// The store's contract, the same on both backends.
    async fn claims_leases_and_cascades(db: &Db) {
        let db = db.clone();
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
        let first = queue::claim_job(&db, "w1", 10, 100).await.unwrap().unwrap();
        assert_eq!((first.id.as_str(), first.prompt.as_slice()), ("j1", b"png".as_slice()));
        assert_eq!(queue::claim_job(&db, "w2", 10, 100).await.unwrap().unwrap().id, "j2");
        assert!(queue::claim_job(&db, "w1", 10, 100).await.unwrap().is_none());
        // Running: not cancellable as queued, but a cancel can be requested and the heartbeat
        // reports it. Only the holder renews the lease.
        assert!(!jobs::cancel_queued(&db, "j1", 11).await.unwrap());
        assert!(!queue::job_heartbeat(&db, "j1", "w1", 200, "voting", 0.5, 11).await.unwrap());
        assert!(queue::job_heartbeat(&db, "j1", "w2", 300, "voting", 0.5, 11).await.unwrap(), "w2 does not hold j1");
        assert!(!jobs::set_stage(&db, "j2", "w1", "voting", 11).await.unwrap());
        assert!(jobs::request_cancel(&db, "j1", 12).await.unwrap());
        assert!(queue::job_heartbeat(&db, "j1", "w1", 200, "voting", 0.5, 12).await.unwrap());
        jobs::mark_cancelled(&db, "j1", "w1", 13).await.unwrap();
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
        assert_eq!(scans::stored_bytes(&db, "k").await.unwrap(), 0);

        // A worker whose lease expired cannot store its result over the new holder's.
        scans::insert(&db, &scans::NewScan { id: "s2", ..scan }, 20).await.unwrap();
        let claimed = queue::claim_scan(&db, "w1", 20, 30).await.unwrap().unwrap();
        assert_eq!(claimed.id, "s2");
        assert_eq!(queue::recover(&db, 31, &rules).await.unwrap(), 0);
        assert_eq!(queue::claim_scan(&db, "w2", 32, 100).await.unwrap().unwrap().id, "s2", "the expired lease is claimed again");
        assert_eq!(scans::mark_ready(&db, "s2", "w1", 5, "{}", "{}", 0, 33).await.unwrap(), 0, "w1 lost it");
        assert!(queue::scan_heartbeat(&db, "s2", "w1", 200, "reading", 0.5).await.unwrap());
        assert_eq!(scans::mark_ready(&db, "s2", "w2", 5, "{}", "{}", 7, 34).await.unwrap(), 1);
        assert_eq!(scans::points(&db, "s2").await.unwrap(), 5);
        assert_eq!(scans::stored_bytes(&db, "k").await.unwrap(), 17);
        let extra = [(3, b"p3".to_vec()), (1, b"p1".to_vec())];
        let job = |id| jobs::NewJob {
            id,
            owner: "k",
            scan_id: "s2",
            idempotency_key: Some(id),
            params: "{}",
            classes: None,
            prompt: b"png",
            prompt_view: 0,
            extra_prompts: &extra,
            request_sha256: "x",
        };
        jobs::insert(&db, &job("j3"), 40).await.unwrap();
        assert!(jobs::insert(&db, &job("j3"), 41).await.is_err(), "an id is unique");
        let row = jobs::by_idempotency_key(&db, "k", "j3").await.unwrap().unwrap();
        assert_eq!(row.extra_prompt_views.as_deref(), Some("3,1"), "the further prompts' views, in order");
        assert_eq!(jobs::extra_prompts(&db, "j3").await.unwrap(), [(3, b"p3".to_vec()), (1, b"p1".to_vec())]);
        queue::claim_job(&db, "w1", 50, 60).await.unwrap().unwrap();
        assert_eq!(queue::recover(&db, 61, &rules).await.unwrap(), 1);
        queue::claim_job(&db, "w2", 62, 200).await.unwrap().unwrap();
        let outputs = jobs::Outputs { masks: &[b"m0".to_vec()], points: 5, labels: b"l", files: "{}", inventory: "[]", bytes: 3, summary: "{}", timings: "{}" };
        assert!(!jobs::commit(&db, "j3", "w1", &outputs, 63).await.unwrap(), "the stale worker's commit changes nothing");
        assert!(jobs::mask(&db, "j3", 0).await.unwrap().is_none());
        assert!(jobs::commit(&db, "j3", "w2", &outputs, 64).await.unwrap());
        assert_eq!(jobs::mask(&db, "j3", 0).await.unwrap().as_deref(), Some(b"m0".as_slice()));
        assert_eq!(jobs::get(&db, "k", "j3").await.unwrap().unwrap().status, JobStatus::Succeeded);
        assert_eq!(scans::stored_bytes(&db, "k").await.unwrap(), 20);
        let counts = jobs::status_counts(&db).await.unwrap();
        assert_eq!(counts, [("succeeded".to_string(), 1)]);

        // Shutdown gives back only this worker's work.
        scans::insert(&db, &scans::NewScan { id: "s3", ..scan }, 70).await.unwrap();
        queue::claim_scan(&db, "w1", 70, 1_000).await.unwrap().unwrap();
        queue::release_all(&db, "w2", 71).await.unwrap();
        assert!(queue::claim_scan(&db, "w2", 72, 1_000).await.unwrap().is_none(), "w1's lease stands");
        queue::release_all(&db, "w1", 73).await.unwrap();
        assert_eq!(queue::claim_scan(&db, "w2", 74, 1_000).await.unwrap().unwrap().id, "s3");

        // The worker registry.
        workers::beat(&db, "w1", "h", 1, 0, 100).await.unwrap();
        workers::beat(&db, "w2", "h", 2, 1, 100).await.unwrap();
        workers::beat(&db, "w1", "h", 1, 1, 200).await.unwrap();
        workers::forget(&db, 50).await.unwrap();
        let live = workers::live(&db, 150).await.unwrap();
        assert_eq!(live.iter().map(|w| (w.id.as_str(), w.running)).collect::<Vec<_>>(), [("w1", 1)]);
        workers::forget(&db, 150).await.unwrap();
        assert_eq!(workers::live(&db, 0).await.unwrap().len(), 1, "w2's old row is forgotten");
        workers::remove(&db, "w1").await.unwrap();
        assert!(workers::live(&db, 0).await.unwrap().is_empty());
        assert_eq!(workers::queue_depth(&db).await.unwrap(), (0, 1));
        keys::insert(&db, "key-1", "abc", 1).await.unwrap();
        keys::insert(&db, "key-1", "abc", 2).await.unwrap();
    }
}

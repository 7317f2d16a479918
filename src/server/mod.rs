//! `bridgeseg serve`: the HTTP service. axum + tokio for the edge, SQLite (sqlx) for jobs,
//! per-view masks and results, files under the data directory for scans and outputs, and a
//! worker pool that runs the pipeline in `spawn_blocking` on a dedicated rayon pool.
//!
//! Crash safety: every artefact is written under a temporary name, fsynced and renamed, and a
//! row points at it only after that; a job's lease expires when its server dies, and the job
//! goes back to the queue (see [`worker`]).

pub mod config;
mod error;
mod inventory;
mod routes;
mod worker;

use std::collections::HashMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use sha2::{Digest, Sha256};
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous};

pub use config::Config;

/// Shared state of the handlers and workers.
pub struct AppState {
    /// Settings.
    pub config: Config,
    /// The database.
    pub db: SqlitePool,
    /// Key hash -> key id.
    pub keys: HashMap<String, String>,
    /// Uploads in flight.
    pub uploads: tokio::sync::Semaphore,
    /// The pipeline's thread pool.
    pub pool: Arc<rayon::ThreadPool>,
    /// Set on SIGTERM/SIGINT: workers take no new work.
    pub stopping: AtomicBool,
    /// Workers alive (for /readyz).
    pub workers_alive: AtomicU64,
    /// Stage durations of finished jobs, for /metrics: (stage, seconds sum, count).
    pub stage_seconds: std::sync::Mutex<HashMap<String, (f64, u64)>>,
}

impl AppState {
    /// Absolute path of a data-directory relative path.
    pub fn path(&self, rel: &str) -> PathBuf {
        self.config.data_dir.join(rel)
    }
}

/// Milliseconds since the Unix epoch.
/// A job's `params` JSON split into its parts: the pipeline's [`pipeline::params::Params`],
/// plus the two service-level keys `segmenter` (default "builtin") and `callback_url`.
/// The route validates a job's params with it and the worker reads the stored ones back
/// with it, so both see the same keys.
pub(crate) struct JobSettings {
    pub params: pipeline::params::Params,
    pub segmenter: String,
    pub callback_url: Option<String>,
}

impl JobSettings {
    pub fn from_value(mut v: serde_json::Value) -> std::result::Result<JobSettings, String> {
        let obj = v.as_object_mut().ok_or("params must be a JSON object")?;
        let callback_url = match obj.remove("callback_url") {
            None | Some(serde_json::Value::Null) => None,
            Some(serde_json::Value::String(s)) => Some(s),
            Some(_) => return Err("callback_url must be a string".into()),
        };
        let segmenter = match obj.remove("segmenter") {
            None => "builtin".to_string(),
            Some(serde_json::Value::String(s)) => s,
            Some(_) => return Err("segmenter must be a string".into()),
        };
        let params = pipeline::params::Params::from_json(&v.to_string())?;
        Ok(JobSettings { params, segmenter, callback_url })
    }
}

pub fn now_ms() -> i64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis() as i64)
}

/// Hex SHA-256.
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

/// Open (creating) the database and run the embedded migrations.
pub async fn open_db(path: &std::path::Path) -> Result<SqlitePool> {
    let opts = SqliteConnectOptions::new()
        .filename(path)
        .create_if_missing(true)
        .journal_mode(SqliteJournalMode::Wal)
        .synchronous(SqliteSynchronous::Full)
        .busy_timeout(Duration::from_secs(10))
        .foreign_keys(true);
    let db = SqlitePoolOptions::new().max_connections(8).connect_with(opts).await.with_context(|| format!("cannot open database {}", path.display()))?;
    sqlx::migrate!("./migrations").run(&db).await.context("database migration failed")?;
    Ok(db)
}

/// Run the service until SIGTERM/SIGINT.
pub fn serve(config: Config) -> Result<()> {
    let addr: SocketAddr = config.bind.parse().with_context(|| format!("bind address {:?} is not host:port", config.bind))?;
    if !addr.ip().is_loopback() && config.api_keys.is_empty() && !config.insecure {
        bail!("refusing to serve on {addr} without API keys: set api_keys (or BRIDGESEG_API_KEYS), or pass --insecure");
    }
    std::fs::create_dir_all(&config.data_dir).with_context(|| format!("cannot create {}", config.data_dir.display()))?;
    for d in ["uploads", "scans", "jobs"] {
        std::fs::create_dir_all(config.data_dir.join(d))?;
    }
    let threads = if config.threads == 0 { std::thread::available_parallelism().map_or(2, |n| n.get()) } else { config.threads };
    let pool = Arc::new(rayon::ThreadPoolBuilder::new().num_threads(threads).thread_name(|i| format!("pipeline-{i}")).build()?);
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    let out = rt.block_on(async move {
        let db = open_db(&config.database_path()).await?;
        let mut keys = HashMap::new();
        for k in &config.api_keys {
            let hash = k.strip_prefix("sha256:").map(str::to_lowercase).unwrap_or_else(|| sha256_hex(k.as_bytes()));
            let id = format!("key-{}", &hash[..12.min(hash.len())]);
            sqlx::query("INSERT OR IGNORE INTO api_keys (id, hash, created_at) VALUES (?, ?, ?)").bind(&id).bind(&hash).bind(now_ms()).execute(&db).await?;
            keys.insert(hash, id);
        }
        let state = Arc::new(AppState {
            uploads: tokio::sync::Semaphore::new(config.max_concurrent_uploads),
            config,
            db,
            keys,
            pool,
            stopping: AtomicBool::new(false),
            workers_alive: AtomicU64::new(0),
            stage_seconds: Default::default(),
        });
        // Remove upload leftovers of a crash: nothing references them.
        if let Ok(rd) = std::fs::read_dir(state.path("uploads")) {
            for e in rd.flatten() {
                let _ = std::fs::remove_file(e.path());
            }
        }
        worker::recover(&state).await?;
        let listener = tokio::net::TcpListener::bind(addr).await.with_context(|| format!("cannot bind {addr}"))?;
        let local = listener.local_addr()?;
        // Tests and scripts read this line to find the port.
        println!("listening on http://{local}");
        let workers = worker::spawn(state.clone());
        let app = routes::router(state.clone());
        let st = state.clone();
        axum::serve(listener, app)
            .with_graceful_shutdown(async move {
                shutdown_signal().await;
                eprintln!("shutting down: no new work; running jobs get {} s", st.config.shutdown_grace_secs);
                st.stopping.store(true, Ordering::SeqCst);
            })
            .await?;
        worker::shutdown(&state, workers).await;
        Ok(())
    });
    // A job still computing after the grace period was re-queued; do not wait for it.
    rt.shutdown_timeout(Duration::from_secs(1));
    out
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    tokio::select! { _ = ctrl_c => {}, _ = term => {} }
}

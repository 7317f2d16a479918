//! `bridgeseg serve`: the HTTP service. axum + tokio for the edge, SQLite or PostgreSQL
//! (sqlx, [`crate::store`]) for jobs, per-view masks and results, files under the data
//! directory or in an S3 bucket ([`crate::storage`]) for scans and outputs, and workers that
//! run each task as a process of its own. `Config::role` splits one process into API
//! replicas and worker replicas on a shared database and bucket.
//!
//! Crash safety: every artefact is written completely (a temporary name, fsync and rename on
//! disk; a complete PUT or multipart upload in a bucket) before a row points at it; a job's
//! lease expires when its server dies, and the job goes back to the queue (see the `worker`
//! module).

pub mod config;
pub mod error;
mod http;
pub mod ids;
pub mod jobreq;
pub mod task;
mod webhook;
pub(crate) mod worker;

use std::collections::HashMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use sha2::{Digest, Sha256};

pub use config::Config;

/// Shared state of the handlers and workers.
pub struct AppState {
    /// Settings.
    pub config: Config,
    /// The database.
    pub db: crate::store::Db,
    /// Where scans, views and results live: the data directory or a bucket.
    pub storage: crate::storage::Storage,
    /// This process's id as a worker: the holder of the leases it takes, the key of its row
    /// in the `workers` table and of its scratch directory (`DATA_DIR/work/ID`).
    pub worker_id: String,
    /// Key hash -> key id.
    pub keys: HashMap<String, String>,
    /// Uploads in flight.
    pub uploads: tokio::sync::Semaphore,
    /// Uploads in flight per tenant.
    pub tenant_uploads: std::sync::Mutex<HashMap<String, usize>>,
    /// Running tasks, to cancel them.
    pub running: worker::Running,
    /// The executable started for each task (`bridgeseg run-task`): this binary.
    pub task_exe: PathBuf,
    /// The webhook client.
    pub http: reqwest::Client,
    /// Set on SIGTERM/SIGINT: workers take no new work.
    pub stopping: AtomicBool,
    /// When the shutdown's grace period ends (set with `stopping`).
    pub shutdown_at: std::sync::Mutex<Option<tokio::time::Instant>>,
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
    /// `name` in this worker's scratch directory, where its tasks write before their outputs
    /// move into place (no other worker writes there).
    pub fn work_dir(&self, name: &str) -> PathBuf {
        self.config.data_dir.join("work").join(&self.worker_id).join(name)
    }
    /// The end of the shutdown's grace period, once a shutdown began.
    pub fn shutdown_deadline(&self) -> Option<tokio::time::Instant> {
        *self.shutdown_at.lock().expect("shutdown lock")
    }
}

/// The segmenter a job asked for (`"segmenter"` in its params; default builtin).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SegmenterChoice {
    Builtin,
    Seggpt,
}

impl SegmenterChoice {
    pub fn name(self) -> &'static str {
        match self {
            SegmenterChoice::Builtin => "builtin",
            SegmenterChoice::Seggpt => "seggpt",
        }
    }
    pub fn kind(self) -> crate::segment::SegmenterKind {
        match self {
            SegmenterChoice::Builtin => crate::segment::SegmenterKind::Builtin,
            SegmenterChoice::Seggpt => crate::segment::SegmenterKind::Seggpt,
        }
    }
}

/// A job's `params` JSON split into its parts: the pipeline's [`pipeline::params::Params`],
/// plus the two service-level keys `segmenter` (default "builtin") and `callback_url`.
/// The route validates a job's params with it and the task reads the stored ones back
/// with it, so both see the same keys.
pub struct JobSettings {
    pub params: pipeline::params::Params,
    pub segmenter: SegmenterChoice,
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
            None => SegmenterChoice::Builtin,
            Some(serde_json::Value::String(s)) if s == "builtin" => SegmenterChoice::Builtin,
            Some(serde_json::Value::String(s)) if s == "seggpt" => SegmenterChoice::Seggpt,
            Some(other) => return Err(format!("segmenter must be \"builtin\" or \"seggpt\", got {other}")),
        };
        let params = pipeline::params::Params::from_json(&v.to_string())?;
        Ok(JobSettings { params, segmenter, callback_url })
    }
}

/// A new worker id: host name, process id and a random suffix (a restarted process, or one
/// on another machine with the same pid, gets another).
fn worker_id() -> String {
    format!("{}-{}-{}", host_name(), std::process::id(), &uuid::Uuid::new_v4().simple().to_string()[..8])
}

/// This machine's host name, cut to letters, digits, '-' and '.' ("host" when unknown).
pub fn host_name() -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname").map(|h| h.trim().to_string()).unwrap_or_default();
    let host: String = host.chars().filter(|c| c.is_ascii_alphanumeric() || *c == '-' || *c == '.').take(40).collect();
    if host.is_empty() {
        "host".into()
    } else {
        host
    }
}

/// Milliseconds since the Unix epoch.
pub fn now_ms() -> i64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis() as i64)
}

/// Hex SHA-256.
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

/// Log to stderr: JSON lines when `BRIDGESEG_LOG_FORMAT=json`, else human-readable lines;
/// the level from `RUST_LOG` (default `info`).
fn init_logging() {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr);
    let _ = if std::env::var("BRIDGESEG_LOG_FORMAT").is_ok_and(|v| v == "json") { builder.json().try_init() } else { builder.try_init() };
}

/// The service, built and bound but not yet serving: [`Application::build`] binds first and
/// exposes the port (tests bind port 0 and read it), [`Application::run_until_stopped`]
/// serves until `stop` resolves (SIGTERM/SIGINT for `bridgeseg serve`).
pub struct Application {
    listener: tokio::net::TcpListener,
    state: Arc<AppState>,
}

impl Application {
    /// Open the database, recover interrupted work, bind the listener.
    pub async fn build(config: Config) -> Result<Application> {
        let addr: SocketAddr = config.bind.parse().with_context(|| format!("bind address {:?} is not host:port", config.bind))?;
        if !addr.ip().is_loopback() && config.api_keys.is_empty() && !config.insecure {
            bail!("refusing to serve on {addr} without API keys: set api_keys (or BRIDGESEG_API_KEYS), or pass --insecure");
        }
        std::fs::create_dir_all(&config.data_dir).with_context(|| format!("cannot create {}", config.data_dir.display()))?;
        for d in ["uploads", "scans", "jobs", "work"] {
            std::fs::create_dir_all(config.data_dir.join(d))?;
        }
        let task_exe = match &config.task_exe {
            Some(p) => p.clone(),
            None => std::env::current_exe().context("cannot find this executable (it runs each task)")?,
        };
        let db = crate::store::open(&config.database_target()).await?;
        let storage = crate::storage::Storage::open(config.storage.as_deref(), &config.data_dir)?;
        if storage.is_bucket() && !storage.ping().await {
            bail!("the storage {} does not answer (check the bucket and the AWS_* settings)", config.storage.as_deref().unwrap_or_default());
        }
        let mut keys = HashMap::new();
        for k in &config.api_keys {
            let hash = k.strip_prefix("sha256:").map(str::to_lowercase).unwrap_or_else(|| sha256_hex(k.as_bytes()));
            let id = format!("key-{}", &hash[..12.min(hash.len())]);
            crate::store::keys::insert(&db, &id, &hash, now_ms()).await?;
            keys.insert(hash, id);
        }
        let state = Arc::new(AppState {
            uploads: tokio::sync::Semaphore::new(config.max_concurrent_uploads),
            tenant_uploads: Default::default(),
            running: Default::default(),
            task_exe,
            http: webhook::client(),
            config,
            db,
            storage,
            worker_id: worker_id(),
            keys,
            stopping: AtomicBool::new(false),
            shutdown_at: Default::default(),
            workers_alive: AtomicU64::new(0),
            stage_seconds: Default::default(),
        });
        // Remove upload leftovers of a crash: nothing references them. Several API processes
        // may share the data directory, so only parts older than an upload could take are
        // another process's (none is: `upload_stale_secs`).
        if let Ok(rd) = std::fs::read_dir(state.path("uploads")) {
            let stale = Duration::from_secs(state.config.upload_stale_secs);
            for e in rd.flatten() {
                if e.metadata().and_then(|m| m.modified()).ok().and_then(|t| t.elapsed().ok()).is_some_and(|age| age >= stale) {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
        tracing::info!(role = state.config.role.as_str(), database = state.db.backend(), storage = state.storage.backend(), worker = %state.worker_id, "starting");
        if state.config.role.runs_workers() {
            // The row first: another worker's scratch sweep then keeps this one's directory.
            worker::announce(&state).await?;
            worker::recover(&state).await?;
        }
        let listener = tokio::net::TcpListener::bind(addr).await.with_context(|| format!("cannot bind {addr}"))?;
        Ok(Application { listener, state })
    }

    /// The bound address (its port is the one the OS chose for port 0).
    pub fn local_addr(&self) -> Result<SocketAddr> {
        Ok(self.listener.local_addr()?)
    }

    /// Serve with the workers until `stop` resolves, then shut down: no new work, running
    /// jobs and requests get `shutdown_grace_secs`, then requests are cut and jobs re-queued.
    pub async fn run_until_stopped(self, stop: impl std::future::Future<Output = ()> + Send + 'static) -> Result<()> {
        let Application { listener, state } = self;
        let workers = if state.config.role.runs_workers() { worker::spawn(state.clone()) } else { Vec::new() };
        let app = http::router(state.clone());
        let st = state.clone();
        let stopped = Arc::new(tokio::sync::Notify::new());
        let stopped2 = stopped.clone();
        let server = axum::serve(listener, app).with_graceful_shutdown(async move {
            stop.await;
            tracing::info!(grace_secs = st.config.shutdown_grace_secs, "shutting down: no new work; running jobs and uploads get the grace period");
            *st.shutdown_at.lock().expect("shutdown lock") = Some(tokio::time::Instant::now() + Duration::from_secs(st.config.shutdown_grace_secs));
            st.stopping.store(true, Ordering::SeqCst);
            stopped2.notify_one();
        });
        // Requests still in flight at the end of the grace period (a slow upload) are cut:
        // the server future is dropped, and the runtime's shutdown drops their handlers,
        // whose guards remove partial uploads.
        let st = state.clone();
        let cut = async move {
            stopped.notified().await;
            if let Some(d) = st.shutdown_deadline() {
                tokio::time::sleep_until(d).await;
            }
            tracing::warn!("grace period over: requests still in flight are cut");
        };
        tokio::select! {
            r = server => r?,
            _ = cut => {}
        }
        let deadline = state.shutdown_deadline().unwrap_or_else(tokio::time::Instant::now);
        worker::shutdown(&state, workers, deadline).await;
        Ok(())
    }
}

/// Run the service until SIGTERM/SIGINT.
pub fn serve(config: Config) -> Result<()> {
    init_logging();
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    let out = rt.block_on(async move {
        let app = Application::build(config).await?;
        // Tests and scripts read this line to find the port.
        println!("listening on http://{}", app.local_addr()?);
        app.run_until_stopped(shutdown_signal()).await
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

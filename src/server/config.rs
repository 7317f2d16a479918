//! Service settings: defaults, then a TOML file (`--config`), then `BRIDGESEG_*` variables.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use serde::Deserialize;

/// Every setting of `bridgeseg serve`.
#[derive(Clone, Debug, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Address to listen on (`BRIDGESEG_BIND`); port 0 picks a free port.
    pub bind: String,
    /// Directory for the database, uploads and results (`BRIDGESEG_DATA_DIR`).
    pub data_dir: PathBuf,
    /// The database (`BRIDGESEG_DATABASE`): a SQLite file path (default
    /// `DATA_DIR/bridgeseg.db`), or a `postgres://user:password@host:port/db` URL, on which
    /// several API and worker processes (`role`) share one queue.
    pub database: Option<String>,
    /// Where scans, views and results live (`BRIDGESEG_STORAGE`): unset, files under the data
    /// directory; `s3://bucket/prefix`, objects in an S3 or S3-compatible bucket (credentials,
    /// region and endpoint from the standard `AWS_*` variables), so that processes on several
    /// machines share them. The data directory then holds only scratch files.
    pub storage: Option<String>,
    /// What this process does (`--role`, `BRIDGESEG_ROLE`): `api` serves the HTTP API and
    /// runs no work; `worker` runs scans and jobs from the queue and serves only /healthz,
    /// /readyz and /metrics; `all` (default) does both, the embedded single-process service.
    pub role: Role,
    /// Jobs run at once (`BRIDGESEG_WORKERS`); each uses the whole rayon pool.
    pub workers: usize,
    /// Threads of the pipeline's rayon pool (`BRIDGESEG_THREADS`; 0: all cores).
    pub threads: usize,
    /// API keys (`BRIDGESEG_API_KEYS`, comma-separated). Each entry is a key, or
    /// `sha256:HEX` of one so that the file holds no secret. Only hashes are stored.
    pub api_keys: Vec<String>,
    /// Largest accepted upload, bytes (`BRIDGESEG_MAX_UPLOAD_BYTES`).
    pub max_upload_bytes: u64,
    /// Most points a scan may have (`BRIDGESEG_MAX_POINTS`).
    pub max_points: u64,
    /// Longest extent a scan may have along any axis, metres (`BRIDGESEG_MAX_EXTENT_M`);
    /// a larger one is a stray point and the scan fails `invalid_scan`.
    pub max_extent_m: f64,
    /// Address-space limit of each task process (scan preparation, job), bytes
    /// (`BRIDGESEG_JOB_MEMORY_LIMIT_BYTES`; 0: none). A job whose parameters are estimated
    /// to need more is refused with 400 before it is queued; one that needs more at run time
    /// fails `out_of_memory`. Default: three quarters of the machine's memory.
    pub job_memory_limit_bytes: u64,
    /// Wall-clock limit of a job, seconds (`BRIDGESEG_JOB_TIMEOUT_SECS`); a job estimated to
    /// take longer is refused with 400, one that does fails `timeout`.
    pub job_timeout_secs: u64,
    /// Wall-clock limit of a scan's preparation, seconds (`BRIDGESEG_PREPARE_TIMEOUT_SECS`).
    pub prepare_timeout_secs: u64,
    /// Uploads one tenant may stream at once (`BRIDGESEG_TENANT_MAX_UPLOADS`); 429.
    pub tenant_max_uploads: usize,
    /// Scans of one tenant waiting for or in preparation (`BRIDGESEG_TENANT_MAX_PREPARING`); 429.
    pub tenant_max_preparing: i64,
    /// Jobs of one tenant queued or running (`BRIDGESEG_TENANT_MAX_QUEUED_JOBS`); 429.
    pub tenant_max_queued_jobs: i64,
    /// Bytes one tenant may store: uploads, rendered views, results
    /// (`BRIDGESEG_TENANT_MAX_STORED_BYTES`); 507 `quota_exceeded`.
    pub tenant_max_stored_bytes: u64,
    /// Age after which an upload's partial file, left by a process that died mid-upload, is
    /// removed when a server starts, seconds (`BRIDGESEG_UPLOAD_STALE_SECS`). Several API
    /// processes may share the data directory, so a younger part may be another's upload.
    pub upload_stale_secs: u64,
    /// A worker process not heard from for this long is forgotten, seconds
    /// (`BRIDGESEG_WORKER_FORGET_SECS`): its row leaves the `workers` table and its scratch
    /// directory (`DATA_DIR/work/ID`, what a killed worker's tasks were writing) is removed.
    /// Longer than any pause of a live worker: a lease it held has long expired by then.
    pub worker_forget_secs: u64,
    /// Uploads streamed at once; more get 429 (`BRIDGESEG_MAX_CONCURRENT_UPLOADS`).
    pub max_concurrent_uploads: usize,
    /// Timeout of every request except uploads and downloads, seconds
    /// (`BRIDGESEG_REQUEST_TIMEOUT_SECS`).
    pub request_timeout_secs: u64,
    /// A running task's lease, seconds; renewed every second, so a job of a server that died
    /// goes back to the queue this long after its last renewal (`BRIDGESEG_LEASE_SECS`).
    pub lease_secs: u64,
    /// Times a job or scan may be interrupted by a server that stopped (killed, power loss)
    /// before it fails `worker_lost` (`BRIDGESEG_MAX_INTERRUPTIONS`; `max_attempts` is read
    /// as an old name of it). Interrupted attempts are given back; a task that itself crashes
    /// is counted apart: retried once, then quarantined.
    #[serde(alias = "max_attempts")]
    pub max_interruptions: i64,
    /// Grace period for running jobs on SIGTERM/SIGINT before they are re-queued, seconds
    /// (`BRIDGESEG_SHUTDOWN_GRACE_SECS`).
    pub shutdown_grace_secs: u64,
    /// Hosts a job's `callback_url` may point at (`BRIDGESEG_WEBHOOK_HOSTS`); none by default.
    pub webhook_hosts: Vec<String>,
    /// Ports a `callback_url` may use (`BRIDGESEG_WEBHOOK_PORTS`; default 80 and 443).
    pub webhook_ports: Vec<u16>,
    /// Secret of the webhook HMAC-SHA256 signature (`BRIDGESEG_WEBHOOK_SECRET`); required
    /// when `webhook_hosts` is set.
    pub webhook_secret: Option<String>,
    /// SegGPT ONNX model (`BRIDGESEG_SEGGPT_MODEL`); jobs may then ask for
    /// `"segmenter": "seggpt"` (ONNX Runtime from `ORT_DYLIB_PATH`).
    pub seggpt_model: Option<PathBuf>,
    /// Serve on a non-loopback address without API keys (`--insecure`).
    #[serde(skip)]
    pub insecure: bool,
    /// The executable started for each task (`bridgeseg run-task`); `None`: this one. Tests
    /// that run the service in-process point it at the built binary.
    #[serde(skip)]
    pub task_exe: Option<PathBuf>,
    /// Fault injection for the crash tests (`BRIDGESEG_TASK_FAULT`, see
    /// `server::task`): passed to every task process. Unset in production.
    #[serde(skip)]
    pub task_fault: Option<String>,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            bind: "127.0.0.1:8080".into(),
            data_dir: PathBuf::from("./data"),
            database: None,
            role: Role::All,
            storage: None,
            workers: 1,
            threads: 0,
            api_keys: Vec::new(),
            max_upload_bytes: 4 << 30,
            upload_stale_secs: 86_400,
            worker_forget_secs: 600,
            max_points: 100_000_000,
            max_extent_m: pipeline::io::DEFAULT_MAX_EXTENT,
            job_memory_limit_bytes: default_memory_limit(),
            job_timeout_secs: 3600,
            prepare_timeout_secs: 900,
            tenant_max_uploads: 2,
            tenant_max_preparing: 8,
            tenant_max_queued_jobs: 16,
            tenant_max_stored_bytes: 50 << 30,
            max_concurrent_uploads: 4,
            request_timeout_secs: 30,
            lease_secs: 10,
            max_interruptions: 50,
            shutdown_grace_secs: 30,
            webhook_hosts: Vec::new(),
            webhook_ports: vec![80, 443],
            webhook_secret: None,
            seggpt_model: None,
            insecure: false,
            task_exe: None,
            task_fault: None,
        }
    }
}

impl Config {
    /// Defaults, then `file`, then the environment.
    pub fn load(file: Option<&std::path::Path>) -> Result<Config> {
        let mut c = match file {
            Some(p) => {
                let text = std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
                toml::from_str(&text).with_context(|| format!("invalid config {}", p.display()))?
            }
            None => Config::default(),
        };
        c.apply_env(|k| std::env::var(k).ok())?;
        c.validate()?;
        Ok(c)
    }

    /// Defaults, then the variables `get` answers for (as `BRIDGESEG_*` would), validated:
    /// what an in-process test builds its settings with.
    pub fn from_vars(get: impl Fn(&str) -> Option<String>) -> Result<Config> {
        let mut c = Config::default();
        c.apply_env(get)?;
        c.validate()?;
        Ok(c)
    }

    fn apply_env(&mut self, get: impl Fn(&str) -> Option<String>) -> Result<()> {
        fn num<T: std::str::FromStr>(name: &str, v: String) -> Result<T> {
            v.trim().parse().map_err(|_| anyhow::anyhow!("{name}={v:?} is not a valid number"))
        }
        let list = |v: String| v.split(',').map(str::trim).filter(|s| !s.is_empty()).map(String::from).collect::<Vec<_>>();
        if let Some(v) = get("BRIDGESEG_BIND") {
            self.bind = v;
        }
        if let Some(v) = get("BRIDGESEG_DATA_DIR") {
            self.data_dir = v.into();
        }
        if let Some(v) = get("BRIDGESEG_DATABASE") {
            self.database = Some(v);
        }
        if let Some(v) = get("BRIDGESEG_STORAGE") {
            self.storage = Some(v).filter(|v| !v.is_empty());
        }
        if let Some(v) = get("BRIDGESEG_ROLE") {
            self.role = v.parse()?;
        }
        if let Some(v) = get("BRIDGESEG_WORKERS") {
            self.workers = num("BRIDGESEG_WORKERS", v)?;
        }
        if let Some(v) = get("BRIDGESEG_THREADS") {
            self.threads = num("BRIDGESEG_THREADS", v)?;
        }
        if let Some(v) = get("BRIDGESEG_API_KEYS") {
            self.api_keys = list(v);
        }
        if let Some(v) = get("BRIDGESEG_MAX_UPLOAD_BYTES") {
            self.max_upload_bytes = num("BRIDGESEG_MAX_UPLOAD_BYTES", v)?;
        }
        if let Some(v) = get("BRIDGESEG_MAX_POINTS") {
            self.max_points = num("BRIDGESEG_MAX_POINTS", v)?;
        }
        if let Some(v) = get("BRIDGESEG_WORKER_FORGET_SECS") {
            self.worker_forget_secs = num("BRIDGESEG_WORKER_FORGET_SECS", v)?;
        }
        if let Some(v) = get("BRIDGESEG_UPLOAD_STALE_SECS") {
            self.upload_stale_secs = num("BRIDGESEG_UPLOAD_STALE_SECS", v)?;
        }
        if let Some(v) = get("BRIDGESEG_MAX_CONCURRENT_UPLOADS") {
            self.max_concurrent_uploads = num("BRIDGESEG_MAX_CONCURRENT_UPLOADS", v)?;
        }
        if let Some(v) = get("BRIDGESEG_LEASE_SECS") {
            self.lease_secs = num("BRIDGESEG_LEASE_SECS", v)?;
        }
        for name in ["BRIDGESEG_MAX_ATTEMPTS", "BRIDGESEG_MAX_INTERRUPTIONS"] {
            if let Some(v) = get(name) {
                self.max_interruptions = num(name, v)?;
            }
        }
        if let Some(v) = get("BRIDGESEG_SHUTDOWN_GRACE_SECS") {
            self.shutdown_grace_secs = num("BRIDGESEG_SHUTDOWN_GRACE_SECS", v)?;
        }
        if let Some(v) = get("BRIDGESEG_REQUEST_TIMEOUT_SECS") {
            self.request_timeout_secs = num("BRIDGESEG_REQUEST_TIMEOUT_SECS", v)?;
        }
        if let Some(v) = get("BRIDGESEG_TASK_FAULT") {
            self.task_fault = Some(v);
        }
        if let Some(v) = get("BRIDGESEG_SEGGPT_MODEL") {
            self.seggpt_model = Some(v.into());
        }
        if let Some(v) = get("BRIDGESEG_WEBHOOK_HOSTS") {
            self.webhook_hosts = list(v);
        }
        for (name, slot) in [
            ("BRIDGESEG_JOB_MEMORY_LIMIT_BYTES", &mut self.job_memory_limit_bytes),
            ("BRIDGESEG_TENANT_MAX_STORED_BYTES", &mut self.tenant_max_stored_bytes),
            ("BRIDGESEG_JOB_TIMEOUT_SECS", &mut self.job_timeout_secs),
            ("BRIDGESEG_PREPARE_TIMEOUT_SECS", &mut self.prepare_timeout_secs),
        ] {
            if let Some(v) = get(name) {
                *slot = num(name, v)?;
            }
        }
        for (name, slot) in
            [("BRIDGESEG_TENANT_MAX_PREPARING", &mut self.tenant_max_preparing), ("BRIDGESEG_TENANT_MAX_QUEUED_JOBS", &mut self.tenant_max_queued_jobs)]
        {
            if let Some(v) = get(name) {
                *slot = num(name, v)?;
            }
        }
        if let Some(v) = get("BRIDGESEG_TENANT_MAX_UPLOADS") {
            self.tenant_max_uploads = num("BRIDGESEG_TENANT_MAX_UPLOADS", v)?;
        }
        if let Some(v) = get("BRIDGESEG_MAX_EXTENT_M") {
            self.max_extent_m = num("BRIDGESEG_MAX_EXTENT_M", v)?;
        }
        if let Some(v) = get("BRIDGESEG_WEBHOOK_PORTS") {
            self.webhook_ports = list(v).iter().map(|p| num("BRIDGESEG_WEBHOOK_PORTS", p.clone())).collect::<Result<_>>()?;
        }
        if let Some(v) = get("BRIDGESEG_WEBHOOK_SECRET") {
            self.webhook_secret = Some(v);
        }
        Ok(())
    }

    fn validate(&self) -> Result<()> {
        if self.workers == 0 || self.max_concurrent_uploads == 0 || self.max_interruptions < 1 {
            bail!("workers, max_concurrent_uploads and max_interruptions must be at least 1");
        }
        if self.worker_forget_secs < 3 * self.lease_secs {
            bail!("worker_forget_secs must be at least three leases (3 × lease_secs): a worker is forgotten only after its leases expired");
        }
        if self.lease_secs < 2 {
            bail!("lease_secs must be at least 2 (a lease is renewed every second)");
        }
        if self.tenant_max_uploads == 0
            || self.tenant_max_preparing < 1
            || self.tenant_max_queued_jobs < 1
            || self.job_timeout_secs == 0
            || self.prepare_timeout_secs == 0
        {
            bail!("tenant_max_uploads, tenant_max_preparing, tenant_max_queued_jobs, job_timeout_secs and prepare_timeout_secs must be at least 1");
        }
        if !(self.max_extent_m > 0.0 && self.max_extent_m.is_finite()) {
            bail!("max_extent_m must be a positive number of metres");
        }
        if !self.webhook_hosts.is_empty() && self.webhook_secret.as_deref().is_none_or(str::is_empty) {
            bail!("webhook_hosts is set but webhook_secret is not: callbacks would be unsigned; set webhook_secret (BRIDGESEG_WEBHOOK_SECRET)");
        }
        Ok(())
    }

    /// The database: a `postgres://` URL or a SQLite file path.
    pub fn database_target(&self) -> String {
        self.database.clone().unwrap_or_else(|| self.data_dir.join("bridgeseg.db").to_string_lossy().into_owned())
    }
}

/// What a `serve` process does (see [`Config::role`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// The HTTP API only.
    Api,
    /// Workers only (with /healthz, /readyz, /metrics).
    Worker,
    /// Both, in one process.
    All,
}

impl Role {
    /// Whether this process serves the API routes.
    pub fn serves_api(self) -> bool {
        matches!(self, Role::Api | Role::All)
    }
    /// Whether this process runs workers.
    pub fn runs_workers(self) -> bool {
        matches!(self, Role::Worker | Role::All)
    }
    /// The role's name.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Api => "api",
            Role::Worker => "worker",
            Role::All => "all",
        }
    }
}

impl std::str::FromStr for Role {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Role> {
        match s.trim() {
            "api" => Ok(Role::Api),
            "worker" => Ok(Role::Worker),
            "all" => Ok(Role::All),
            other => bail!("role {other:?} is not one of api, worker, all"),
        }
    }
}

/// Three quarters of the memory this process may use: the machine's (/proc/meminfo), or
/// the container's cgroup limit when that is smaller (/sys/fs/cgroup/memory.max); else 8 GiB.
fn default_memory_limit() -> u64 {
    let total = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|t| t.lines().find(|l| l.starts_with("MemTotal:")).and_then(|l| l.split_whitespace().nth(1)).and_then(|n| n.parse::<u64>().ok()))
        .map(|kib| kib * 1024);
    let cgroup = std::fs::read_to_string("/sys/fs/cgroup/memory.max").ok().and_then(|t| t.trim().parse::<u64>().ok());
    let usable = match (total, cgroup) {
        (Some(t), Some(c)) => t.min(c),
        (Some(t), None) => t,
        (None, Some(c)) => c,
        (None, None) => return 8 << 30,
    };
    usable / 4 * 3
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_setting_the_deployment_files_set_is_one_the_service_reads() {
        let asked = std::cell::RefCell::new(std::collections::HashSet::new());
        Config::default()
            .apply_env(|k| {
                asked.borrow_mut().insert(k.to_string());
                None
            })
            .unwrap();
        let mut asked = asked.into_inner();
        // Read by the logger before the settings exist.
        asked.insert("BRIDGESEG_LOG_FORMAT".to_string());
        for (name, text) in
            [("compose.yaml", include_str!("../../deploy/compose.yaml")), ("bridgeseg.yaml", include_str!("../../deploy/kubernetes/bridgeseg.yaml"))]
        {
            let names: Vec<&str> = text
                .match_indices("BRIDGESEG_")
                .map(|(i, _)| &text[i..])
                .map(|t| &t[..t.find(|c: char| !(c.is_ascii_uppercase() || c == '_')).unwrap_or(t.len())])
                .collect();
            assert!(names.len() >= 3, "{name} sets the database, the storage and the keys");
            for n in names {
                assert!(asked.contains(n), "{name} sets {n}, which the service does not read");
            }
            for role in ["api", "worker"] {
                assert!(text.contains(&format!("\"--role\", \"{role}\"")), "{name} runs no {role}");
                role.parse::<Role>().unwrap();
            }
        }
    }

    #[test]
    fn file_then_environment_override_the_defaults() {
        let mut c: Config = toml::from_str("bind = \"0.0.0.0:9000\"\nworkers = 2\n").unwrap();
        assert_eq!((c.bind.as_str(), c.workers, c.lease_secs), ("0.0.0.0:9000", 2, 10));
        c.apply_env(|k| (k == "BRIDGESEG_WORKERS").then(|| "3".to_string())).unwrap();
        assert_eq!(c.workers, 3);
        assert!(c.apply_env(|k| (k == "BRIDGESEG_MAX_POINTS").then(|| "many".to_string())).unwrap_err().to_string().contains("BRIDGESEG_MAX_POINTS"));
        assert!(toml::from_str::<Config>("bnid = 1").is_err(), "unknown keys are refused");
    }
}

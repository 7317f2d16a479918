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
    /// SQLite file (`BRIDGESEG_DATABASE`; default `DATA_DIR/bridgeseg.db`).
    pub database: Option<PathBuf>,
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
    /// Uploads streamed at once; more get 429 (`BRIDGESEG_MAX_CONCURRENT_UPLOADS`).
    pub max_concurrent_uploads: usize,
    /// Timeout of every request except uploads and downloads, seconds
    /// (`BRIDGESEG_REQUEST_TIMEOUT_SECS`).
    pub request_timeout_secs: u64,
    /// A running job's lease, seconds; renewed every third of it (`BRIDGESEG_LEASE_SECS`).
    pub lease_secs: u64,
    /// Attempts before a job whose worker died is failed (`BRIDGESEG_MAX_ATTEMPTS`).
    pub max_attempts: i64,
    /// Grace period for running jobs on SIGTERM/SIGINT before they are re-queued, seconds
    /// (`BRIDGESEG_SHUTDOWN_GRACE_SECS`).
    pub shutdown_grace_secs: u64,
    /// Hosts a job's `callback_url` may point at (`BRIDGESEG_WEBHOOK_HOSTS`); none by default.
    pub webhook_hosts: Vec<String>,
    /// Secret of the webhook HMAC-SHA256 signature (`BRIDGESEG_WEBHOOK_SECRET`).
    pub webhook_secret: Option<String>,
    /// SegGPT ONNX model (`BRIDGESEG_SEGGPT_MODEL`); jobs may then ask for
    /// `"segmenter": "seggpt"` (ONNX Runtime from `ORT_DYLIB_PATH`).
    pub seggpt_model: Option<PathBuf>,
    /// Serve on a non-loopback address without API keys (`--insecure`).
    #[serde(skip)]
    pub insecure: bool,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            bind: "127.0.0.1:8080".into(),
            data_dir: PathBuf::from("./data"),
            database: None,
            workers: 1,
            threads: 0,
            api_keys: Vec::new(),
            max_upload_bytes: 4 << 30,
            max_points: 100_000_000,
            max_concurrent_uploads: 4,
            request_timeout_secs: 30,
            lease_secs: 30,
            max_attempts: 3,
            shutdown_grace_secs: 30,
            webhook_hosts: Vec::new(),
            webhook_secret: None,
            seggpt_model: None,
            insecure: false,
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
            self.database = Some(v.into());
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
        if let Some(v) = get("BRIDGESEG_MAX_CONCURRENT_UPLOADS") {
            self.max_concurrent_uploads = num("BRIDGESEG_MAX_CONCURRENT_UPLOADS", v)?;
        }
        if let Some(v) = get("BRIDGESEG_LEASE_SECS") {
            self.lease_secs = num("BRIDGESEG_LEASE_SECS", v)?;
        }
        if let Some(v) = get("BRIDGESEG_MAX_ATTEMPTS") {
            self.max_attempts = num("BRIDGESEG_MAX_ATTEMPTS", v)?;
        }
        if let Some(v) = get("BRIDGESEG_SHUTDOWN_GRACE_SECS") {
            self.shutdown_grace_secs = num("BRIDGESEG_SHUTDOWN_GRACE_SECS", v)?;
        }
        if let Some(v) = get("BRIDGESEG_REQUEST_TIMEOUT_SECS") {
            self.request_timeout_secs = num("BRIDGESEG_REQUEST_TIMEOUT_SECS", v)?;
        }
        if let Some(v) = get("BRIDGESEG_SEGGPT_MODEL") {
            self.seggpt_model = Some(v.into());
        }
        if let Some(v) = get("BRIDGESEG_WEBHOOK_HOSTS") {
            self.webhook_hosts = list(v);
        }
        if let Some(v) = get("BRIDGESEG_WEBHOOK_SECRET") {
            self.webhook_secret = Some(v);
        }
        Ok(())
    }

    fn validate(&self) -> Result<()> {
        if self.workers == 0 || self.max_concurrent_uploads == 0 || self.lease_secs == 0 || self.max_attempts < 1 {
            bail!("workers, max_concurrent_uploads, lease_secs and max_attempts must be at least 1");
        }
        Ok(())
    }

    /// The database file.
    pub fn database_path(&self) -> PathBuf {
        self.database.clone().unwrap_or_else(|| self.data_dir.join("bridgeseg.db"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn file_then_environment_override_the_defaults() {
        let mut c: Config = toml::from_str("bind = \"0.0.0.0:9000\"\nworkers = 2\n").unwrap();
        assert_eq!((c.bind.as_str(), c.workers, c.lease_secs), ("0.0.0.0:9000", 2, 30));
        c.apply_env(|k| (k == "BRIDGESEG_WORKERS").then(|| "3".to_string())).unwrap();
        assert_eq!(c.workers, 3);
        assert!(c.apply_env(|k| (k == "BRIDGESEG_MAX_POINTS").then(|| "many".to_string())).unwrap_err().to_string().contains("BRIDGESEG_MAX_POINTS"));
        assert!(toml::from_str::<Config>("bnid = 1").is_err(), "unknown keys are refused");
    }
}

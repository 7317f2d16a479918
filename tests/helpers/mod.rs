//! Shared by the service's integration tests: the real binary on 127.0.0.1:0, a real HTTP
//! client, synthetic scans and oracle prompts.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

pub const BIN: &str = env!("CARGO_BIN_EXE_bridgeseg");

/// A running server; killed on drop.
pub struct Server {
    pub child: Child,
    pub url: String,
    pub data: PathBuf,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// What the tests need of a running service, in-process or a real process.
pub trait App {
    /// Base URL.
    fn url(&self) -> &str;
    /// The process whose children are the service's task processes.
    fn pid(&self) -> u32;
}

impl App for Server {
    fn url(&self) -> &str {
        &self.url
    }
    fn pid(&self) -> u32 {
        self.child.id()
    }
}

/// The service running in this test's process and runtime (`Application::build` on port 0),
/// its tasks started from the built binary. Stopped with the test's runtime.
pub struct TestApp {
    pub url: String,
    pub data: PathBuf,
}

impl App for TestApp {
    fn url(&self) -> &str {
        &self.url
    }
    fn pid(&self) -> u32 {
        std::process::id()
    }
}

/// The backend settings of the servers on data directory `data`: none (SQLite and files in
/// the data directory) unless `BRIDGESEG_TEST_BACKEND` lists `postgres` (each data directory
/// gets its own new database on the server `BRIDGESEG_TEST_POSTGRES` names) and `s3` (its
/// own new bucket on `BRIDGESEG_TEST_S3`). scripts/test runs the service tests a second time
/// so. A restarted server on the same data directory gets the same database and bucket.
pub fn backend_env(data: &Path) -> Vec<(&'static str, String)> {
    use std::collections::HashMap;
    use std::sync::Mutex;
    type Settings = Vec<(&'static str, String)>;
    static ENVS: Mutex<Option<HashMap<PathBuf, Settings>>> = Mutex::new(None);
    let backend = std::env::var("BRIDGESEG_TEST_BACKEND").unwrap_or_default();
    let mut envs = ENVS.lock().unwrap();
    let envs = envs.get_or_insert_with(HashMap::new);
    envs.entry(data.to_path_buf())
        .or_insert_with(|| {
            let mut out = Vec::new();
            if backend.split(',').any(|b| b == "postgres") {
                out.push(("BRIDGESEG_DATABASE", fresh_postgres()));
            }
            if backend.split(',').any(|b| b == "s3") {
                out.push(("BRIDGESEG_STORAGE", fresh_bucket()));
            }
            out
        })
        .clone()
}

/// Run `f` to completion on a runtime of its own (the sync helpers' way to the async
/// fixtures of `bridgeseg::testing`, also from inside a test's runtime).
fn on_own_runtime<T: Send + 'static>(f: impl std::future::Future<Output = T> + Send + 'static) -> T {
    std::thread::spawn(|| tokio::runtime::Runtime::new().unwrap().block_on(f)).join().unwrap()
}

/// A new, empty database on the test PostgreSQL server (`BRIDGESEG_TEST_POSTGRES`).
pub fn fresh_postgres() -> String {
    on_own_runtime(bridgeseg::testing::fresh_postgres()).expect("BRIDGESEG_TEST_POSTGRES names the test PostgreSQL server (scripts/test starts one)")
}

/// A new, empty bucket on the test S3 server (`BRIDGESEG_TEST_S3`), as `s3://BUCKET/PREFIX`.
pub fn fresh_bucket() -> String {
    on_own_runtime(bridgeseg::testing::fresh_bucket("bridgeseg")).expect("BRIDGESEG_TEST_S3 names the test S3 server (scripts/test starts one)")
}

/// Start the service in-process with `data` as its data directory and `env` as its
/// `BRIDGESEG_*` settings (the same defaults as [`start`]).
pub async fn spawn_app(data: &Path, env: &[(&str, &str)]) -> TestApp {
    let mut vars: std::collections::HashMap<String, String> =
        [("BRIDGESEG_BIND", "127.0.0.1:0"), ("BRIDGESEG_LEASE_SECS", "2")].iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
    vars.insert("BRIDGESEG_DATA_DIR".into(), data.to_string_lossy().to_string());
    for (k, v) in backend_env(data) {
        vars.insert(k.into(), v);
    }
    for (k, v) in env {
        vars.insert(k.to_string(), v.to_string());
    }
    let mut config = bridgeseg::server::Config::from_vars(|k| vars.get(k).cloned()).expect("valid test settings");
    config.task_exe = Some(BIN.into());
    let app = bridgeseg::server::Application::build(config).await.expect("the service builds");
    let url = format!("http://{}", app.local_addr().unwrap());
    tokio::spawn(app.run_until_stopped(std::future::pending()));
    TestApp { url, data: data.to_path_buf() }
}

/// Start `bridgeseg serve` on a free port with `data` as its data directory.
pub fn start(data: &Path, env: &[(&str, &str)]) -> Server {
    let mut cmd = Command::new(BIN);
    cmd.args(["serve", "--bind", "127.0.0.1:0", "--data-dir"]).arg(data).env("BRIDGESEG_LEASE_SECS", "2").stdout(Stdio::piped()).stderr(Stdio::null());
    for (k, v) in backend_env(data) {
        cmd.env(k, v);
    }
    for (k, v) in env {
        cmd.env(k, v);
    }
    let mut child = cmd.spawn().expect("spawn bridgeseg serve");
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
    let url = line.trim().strip_prefix("listening on ").unwrap_or_else(|| panic!("unexpected first line {line:?}")).to_string();
    Server { child, url, data: data.to_path_buf() }
}

pub fn client() -> reqwest::Client {
    reqwest::Client::builder().timeout(Duration::from_secs(60)).build().unwrap()
}

/// Synthesise a labelled beam scan with `points` points.
pub fn synth(dir: &Path, points: u64) -> PathBuf {
    let out = dir.join(format!("scan_{points}.ply"));
    let st =
        Command::new(BIN).args(["--quiet", "synth", "--kind", "beam", "--seed", "1", "--points", &points.to_string(), "--out"]).arg(&out).output().unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    out
}

pub async fn json(r: reqwest::Response) -> (u16, Value) {
    let s = r.status().as_u16();
    (s, r.json().await.unwrap_or(Value::Null))
}

pub async fn upload(c: &reqwest::Client, url: &str, key: Option<&str>, body: Vec<u8>) -> (u16, Value) {
    let mut rq = c.post(format!("{url}/v1/scans?format=ply")).body(body);
    if let Some(k) = key {
        rq = rq.bearer_auth(k);
    }
    json(rq.send().await.unwrap()).await
}

/// Poll `path` until its status is not one of `pending`.
pub async fn wait_for(c: &reqwest::Client, url: &str, path: &str, key: Option<&str>, pending: &[&str]) -> Value {
    let t0 = Instant::now();
    loop {
        let mut rq = c.get(format!("{url}{path}"));
        if let Some(k) = key {
            rq = rq.bearer_auth(k);
        }
        let (code, v) = json(rq.send().await.unwrap()).await;
        assert_eq!(code, 200, "{v}");
        if !pending.contains(&v["status"].as_str().unwrap_or("")) {
            return v;
        }
        assert!(t0.elapsed() < Duration::from_secs(240), "still {} after 4 min: {v}", v["status"]);
        tokio::time::sleep(Duration::from_millis(150)).await;
    }
}

/// The view-0 prompt a careful annotator paints: each pixel's point's true label.
pub fn oracle_prompt(scan: &Path, npy: &[u8]) -> Vec<u8> {
    let cloud = pipeline::io::read_file(std::fs::File::open(scan).unwrap(), Some("scan.ply"), &Default::default()).unwrap();
    let labels = cloud.labels_from("label").unwrap();
    let hl = u16::from_le_bytes([npy[8], npy[9]]) as usize;
    let header = std::str::from_utf8(&npy[10..10 + hl]).unwrap();
    let shape = header.split("'shape': (").nth(1).unwrap().split(')').next().unwrap();
    let dims: Vec<u32> = shape.split(',').filter_map(|s| s.trim().parse().ok()).collect();
    let mask: Vec<u8> = npy[10 + hl..]
        .chunks_exact(4)
        .map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .map(|i| if i < 0 { 255 } else { labels[i as usize].id() })
        .collect();
    png_gray(dims[1], dims[0], &mask)
}

pub fn png_gray(w: u32, h: u32, data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Eight);
        enc.write_header().unwrap().write_image_data(data).unwrap();
    }
    out
}

pub fn job_form(scan_id: &str, prompt: Vec<u8>) -> reqwest::multipart::Form {
    reqwest::multipart::Form::new().text("scan_id", scan_id.to_string()).part("prompt", reqwest::multipart::Part::bytes(prompt).file_name("prompt.png"))
}

/// Upload `scan`, wait until ready, return (scan id, oracle prompt PNG).
pub async fn ready_scan(c: &reqwest::Client, s: &impl App, scan: &Path, key: Option<&str>) -> (String, Vec<u8>) {
    let (code, v) = upload(c, s.url(), key, std::fs::read(scan).unwrap()).await;
    assert_eq!(code, 201, "{v}");
    let id = v["id"].as_str().unwrap().to_string();
    let v = wait_for(c, s.url(), &format!("/v1/scans/{id}"), key, &["preparing"]).await;
    assert_eq!(v["status"], "ready", "{v}");
    let mut rq = c.get(format!("{}/v1/scans/{id}/views/0/index.npy", s.url()));
    if let Some(k) = key {
        rq = rq.bearer_auth(k);
    }
    let npy = rq.send().await.unwrap().bytes().await.unwrap();
    (id.clone(), oracle_prompt(scan, &npy))
}

pub fn labels_of(bytes: &[u8]) -> Vec<pipeline::labels::Label> {
    let cloud = pipeline::io::read_file(std::io::Cursor::new(bytes.to_vec()), Some("x.ply"), &Default::default()).unwrap();
    cloud.labels_from("label").unwrap()
}

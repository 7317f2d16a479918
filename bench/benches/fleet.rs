//! The service on more than one process (issue 17), three measurements:
//!
//! - `queue BACKEND_URL JOBS CLAIMERS...`: claim latency (p50/p99 of one claim statement) and
//!   jobs per second through the queue with many tiny jobs: JOBS queued, then CLAIMERS
//!   concurrent claimers (one connection pool, as one worker process per claimer would have
//!   one) claim and finish them until none is left. BACKEND_URL is a SQLite file path or a
//!   `postgres://` URL (a new database each run).
//! - `upload POINTS STORAGE`: upload throughput (MB/s, median of 3) of a synthetic PLY to one
//!   `serve` process whose storage is the data directory (`local`) or an S3 bucket (`s3://…`).
//! - `throughput POINTS JOBS WORKERS...`: jobs per hour with 1 API and W worker processes on
//!   one PostgreSQL database and one bucket: JOBS jobs on one prepared scan, from the first
//!   submission to the last success.
//!
//! bench/fleet starts PostgreSQL and moto (scripts/engines) and runs all three.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use bridgeseg::store::{self, jobs, queue, scans};

fn bin() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/release/bridgeseg")
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let rt = tokio::runtime::Runtime::new().unwrap();
    match args.first().map(String::as_str) {
        Some("queue") => rt.block_on(queue_bench(&args[1], args[2].parse().unwrap(), args[3..].iter().map(|a| a.parse().unwrap()).collect())),
        Some("upload") => rt.block_on(upload_bench(args[1].parse().unwrap(), &args[2])),
        Some("throughput") => {
            rt.block_on(throughput_bench(args[1].parse().unwrap(), args[2].parse().unwrap(), args[3..].iter().map(|a| a.parse().unwrap()).collect()))
        }
        _ => panic!("usage: fleet queue URL JOBS CLAIMERS... | upload POINTS STORAGE | throughput POINTS JOBS WORKERS..."),
    }
}

/// A new database on the PostgreSQL server `target` names, or a new SQLite file in `dir`.
async fn fresh_db(target: &str, dir: &Path) -> String {
    if !store::is_postgres_url(target) {
        let t = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos();
        return dir.join(format!("q{t:x}.db")).to_string_lossy().into_owned();
    }
    bridgeseg::testing::fresh_postgres_on(target).await.unwrap()
}

fn pct(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

async fn queue_bench(target: &str, n_jobs: usize, claimers: Vec<usize>) {
    let dir = tempfile::tempdir().unwrap();
    for &k in &claimers {
        let url = fresh_db(target, dir.path()).await;
        let db = store::open(&url).await.unwrap();
        let scan = scans::NewScan { id: "s", owner: "o", format: Some("ply"), file: "scans/s/scan.ply", name: None, bytes: 1, sha256: "x" };
        scans::insert(&db, &scan, 1).await.unwrap();
        for i in 0..n_jobs {
            let id = format!("j{i:06}");
            let owner = format!("o{}", i % 4);
            let j = jobs::NewJob {
                id: &id,
                owner: &owner,
                scan_id: "s",
                idempotency_key: None,
                params: "{}",
                classes: None,
                prompt: b"p",
                prompt_view: 0,
                extra_prompts: &[],
                request_sha256: "x",
            };
            jobs::insert(&db, &j, i as i64).await.unwrap();
        }
        let t0 = Instant::now();
        let mut tasks = Vec::new();
        for w in 0..k {
            let db = db.clone();
            tasks.push(tokio::spawn(async move {
                let me = format!("w{w}");
                let mut lat = Vec::new();
                loop {
                    let now = bridgeseg::server::now_ms();
                    let t = Instant::now();
                    let Some(job) = queue::claim_job(&db, &me, now, now + 10_000).await.unwrap() else { break };
                    lat.push(t.elapsed().as_secs_f64() * 1e3);
                    jobs::mark_failed(&db, &job.id, &me, "{}", now).await.unwrap();
                }
                lat
            }));
        }
        let mut lat = Vec::new();
        for t in tasks {
            lat.extend(t.await.unwrap());
        }
        let wall = t0.elapsed().as_secs_f64();
        assert_eq!(lat.len(), n_jobs, "every job claimed exactly once");
        let counts = jobs::status_counts(&db).await.unwrap();
        assert_eq!(counts, [("failed".to_string(), n_jobs as i64)]);
        println!(
            "{{\"bench\":\"queue\",\"backend\":\"{}\",\"jobs\":{n_jobs},\"claimers\":{k},\"claim_p50_ms\":{:.3},\"claim_p99_ms\":{:.3},\"jobs_per_s\":{:.0}}}",
            db.backend(),
            pct(&mut lat, 0.5),
            pct(&mut lat, 0.99),
            n_jobs as f64 / wall
        );
    }
}

/// One `bridgeseg serve` process; killed on drop.
struct Proc(Child, String);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn serve(role: &str, data: &Path, env: &[(&str, &str)]) -> Proc {
    let mut cmd = Command::new(bin());
    cmd.args(["serve", "--bind", "127.0.0.1:0", "--role", role, "--data-dir"]).arg(data).stdout(Stdio::piped()).stderr(Stdio::null());
    for (k, v) in env {
        cmd.env(k, v);
    }
    let mut child = cmd.spawn().unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
    let url = line.trim().strip_prefix("listening on ").unwrap_or_else(|| panic!("{line:?}")).to_string();
    Proc(child, url)
}

fn scan_of(points: u64) -> PathBuf {
    let scan = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../target/bench-data/beam_{points}.ply"));
    if !scan.exists() {
        std::fs::create_dir_all(scan.parent().unwrap()).unwrap();
        let st = Command::new(bin())
            .args(["--quiet", "synth", "--kind", "beam", "--seed", "1", "--points", &points.to_string(), "--out"])
            .arg(&scan)
            .status()
            .unwrap();
        assert!(st.success());
    }
    scan
}

async fn new_bucket() -> String {
    bridgeseg::testing::fresh_bucket("bench").await.expect("BRIDGESEG_TEST_S3 (bench/fleet starts moto)")
}

async fn upload_bench(points: u64, storage: &str) {
    let scan = scan_of(points);
    let dir = tempfile::tempdir().unwrap();
    let bucket = if storage == "local" { None } else { Some(new_bucket().await) };
    let mut env = vec![];
    if let Some(b) = &bucket {
        env.push(("BRIDGESEG_STORAGE", b.as_str()));
    }
    let api = serve("api", dir.path(), &env);
    let c = reqwest::Client::builder().timeout(Duration::from_secs(600)).build().unwrap();
    let body = std::fs::read(&scan).unwrap();
    let mb = body.len() as f64 / 1e6;
    let mut rates = Vec::new();
    for _ in 0..3 {
        let t = Instant::now();
        let r = c.post(format!("{}/v1/scans?format=ply", api.1)).body(body.clone()).send().await.unwrap();
        assert_eq!(r.status(), 201, "{}", r.text().await.unwrap());
        rates.push(mb / t.elapsed().as_secs_f64());
    }
    println!(
        "{{\"bench\":\"upload\",\"storage\":\"{}\",\"points\":{points},\"mb\":{mb:.1},\"mb_per_s_median\":{:.0},\"mb_per_s\":{:?}}}",
        if bucket.is_some() { "s3" } else { "local" },
        pct(&mut rates.clone(), 0.5),
        rates.iter().map(|r| r.round()).collect::<Vec<_>>()
    );
}

async fn wait(c: &reqwest::Client, url: &str, pending: &[&str]) -> serde_json::Value {
    loop {
        let v: serde_json::Value = c.get(url).send().await.unwrap().json().await.unwrap();
        if !pending.contains(&v["status"].as_str().unwrap_or("")) {
            return v;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

async fn throughput_bench(points: u64, n_jobs: usize, workers: Vec<usize>) {
    let admin = std::env::var("BRIDGESEG_TEST_POSTGRES").expect("BRIDGESEG_TEST_POSTGRES (bench/fleet starts PostgreSQL)");
    let scan = scan_of(points);
    let c = reqwest::Client::builder().timeout(Duration::from_secs(600)).build().unwrap();
    for &w in &workers {
        let dir = tempfile::tempdir().unwrap();
        let db = fresh_db(&admin, dir.path()).await;
        let bucket = new_bucket().await;
        let env = [("BRIDGESEG_DATABASE", db.as_str()), ("BRIDGESEG_STORAGE", bucket.as_str()), ("BRIDGESEG_TENANT_MAX_QUEUED_JOBS", "1000")];
        let api = serve("api", &dir.path().join("api"), &env);
        let _workers: Vec<Proc> = (0..w).map(|k| serve("worker", &dir.path().join(format!("w{k}")), &env)).collect();
        let r = c.post(format!("{}/v1/scans?format=ply", api.1)).body(std::fs::read(&scan).unwrap()).send().await.unwrap();
        let v: serde_json::Value = r.json().await.unwrap();
        let scan_id = v["id"].as_str().unwrap().to_string();
        let v = wait(&c, &format!("{}/v1/scans/{scan_id}", api.1), &["preparing"]).await;
        assert_eq!(v["status"], "ready", "{v}");
        let npy = c.get(format!("{}/v1/scans/{scan_id}/views/0/index.npy", api.1)).send().await.unwrap().bytes().await.unwrap();
        std::fs::write(dir.path().join("index.npy"), &npy).unwrap();
        let prompt = dir.path().join("prompt.png");
        let st = Command::new(bin()).args(["--quiet", "prompt"]).arg(&scan).arg(dir.path().join("index.npy")).arg("--out").arg(&prompt).status().unwrap();
        assert!(st.success());
        let png = std::fs::read(&prompt).unwrap();
        let t0 = Instant::now();
        let mut ids = Vec::new();
        for _ in 0..n_jobs {
            let form = reqwest::multipart::Form::new()
                .text("scan_id", scan_id.clone())
                .part("prompt", reqwest::multipart::Part::bytes(png.clone()).file_name("prompt.png"));
            let v: serde_json::Value = c.post(format!("{}/v1/jobs", api.1)).multipart(form).send().await.unwrap().json().await.unwrap();
            ids.push(v["id"].as_str().unwrap_or_else(|| panic!("{v}")).to_string());
        }
        for id in &ids {
            let v = wait(&c, &format!("{}/v1/jobs/{id}", api.1), &["queued", "running"]).await;
            assert_eq!(v["status"], "succeeded", "{v}");
        }
        let wall = t0.elapsed().as_secs_f64();
        println!(
            "{{\"bench\":\"throughput\",\"points\":{points},\"jobs\":{n_jobs},\"workers\":{w},\"wall_s\":{wall:.1},\"jobs_per_hour\":{:.0},\"jobs_per_hour_per_worker\":{:.0}}}",
            n_jobs as f64 / wall * 3600.0,
            n_jobs as f64 / wall * 3600.0 / w as f64
        );
    }
}

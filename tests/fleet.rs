//! Several processes as on several machines: API replicas and worker replicas started with
//! `serve --role`, each with its own data directory, sharing only one PostgreSQL database
//! and one S3 bucket; workers killed with `kill -9` at random moments and restarted. Needs
//! the PostgreSQL and S3-compatible servers scripts/test starts (`BRIDGESEG_TEST_POSTGRES`,
//! `BRIDGESEG_TEST_S3`); skipped without them unless `BRIDGESEG_REQUIRE_POSTGRES` is set.

mod helpers;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use helpers::*;

/// One `bridgeseg serve` process of the fleet, its log in `log`; killed on drop.
struct Proc {
    child: Child,
    url: String,
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn serve(role: &str, data: &Path, db: &str, bucket: &str, log: PathBuf) -> Proc {
    let err = std::fs::OpenOptions::new().create(true).append(true).open(&log).unwrap();
    let mut child = Command::new(BIN)
        .args(["serve", "--bind", "127.0.0.1:0", "--role", role, "--data-dir"])
        .arg(data)
        .env("BRIDGESEG_DATABASE", db)
        .env("BRIDGESEG_STORAGE", bucket)
        .env("BRIDGESEG_LEASE_SECS", "2")
        .env("BRIDGESEG_WORKER_FORGET_SECS", "8")
        .env("BRIDGESEG_TENANT_MAX_QUEUED_JOBS", "64")
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped())
        .stderr(err)
        .spawn()
        .expect("spawn bridgeseg serve");
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
    let url = line.trim().strip_prefix("listening on ").unwrap_or_else(|| panic!("unexpected first line {line:?}")).to_string();
    Proc { child, url }
}

/// xorshift64: the test's random moments, reproducible from the printed seed.
fn next(state: &mut u64) -> u64 {
    *state ^= *state << 13;
    *state ^= *state >> 7;
    *state ^= *state << 17;
    *state
}

#[tokio::test(flavor = "multi_thread")]
async fn two_apis_and_three_workers_on_one_database_and_bucket_killed_at_random_run_every_job_once() {
    if std::env::var_os("BRIDGESEG_TEST_POSTGRES").is_none() || std::env::var_os("BRIDGESEG_TEST_S3").is_none() {
        assert!(std::env::var_os("BRIDGESEG_REQUIRE_POSTGRES").is_none(), "BRIDGESEG_REQUIRE_POSTGRES is set but the test engines are not");
        eprintln!("SKIPPED: BRIDGESEG_TEST_POSTGRES or BRIDGESEG_TEST_S3 is unset (scripts/test starts both)");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let logs = dir.path().join("logs");
    std::fs::create_dir_all(&logs).unwrap();
    let db = fresh_postgres();
    let bucket = fresh_bucket();
    // Every process its own data directory (a restarted worker keeps its slot's, as a pod
    // keeps its volume): nothing is shared but the database and the bucket.
    let slot = |name: &str| dir.path().join(format!("data_{name}"));
    let apis = [serve("api", &slot("api0"), &db, &bucket, logs.join("api0.log")), serve("api", &slot("api1"), &db, &bucket, logs.join("api1.log"))];
    let mut workers: Vec<Proc> = (0..3).map(|k| serve("worker", &slot(&format!("w{k}")), &db, &bucket, logs.join(format!("worker{k}_0.log")))).collect();
    let c = client();

    // An API replica runs no work and serves no page to a worker's port.
    let (code, v) = json(c.get(format!("{}/v1/jobs", workers[0].url)).send().await.unwrap()).await;
    assert_eq!((code, v["error"]["code"].as_str()), (404, Some("not_found")), "{v}");
    assert!(v["error"]["message"].as_str().unwrap().contains("worker"), "{v}");

    // Two scans, uploaded through different APIs and prepared by whichever worker claims them.
    let scans: Vec<PathBuf> = [(20_000u64, "1"), (30_000, "2")]
        .iter()
        .map(|(n, seed)| {
            let out = dir.path().join(format!("scan_{seed}.ply"));
            let st =
                Command::new(BIN).args(["--quiet", "synth", "--kind", "beam", "--seed", seed, "--points", &n.to_string(), "--out"]).arg(&out).output().unwrap();
            assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
            out
        })
        .collect();
    let mut ready = Vec::new();
    for (k, scan) in scans.iter().enumerate() {
        let api = Server2 { url: apis[k % 2].url.clone() };
        ready.push(ready_scan(&c, &api, scan, None).await);
    }

    // /readyz on an API replica sees the three workers.
    let t0 = Instant::now();
    loop {
        let (code, v) = json(c.get(format!("{}/readyz", apis[1].url)).send().await.unwrap()).await;
        assert_eq!(code, 200, "{v}");
        assert_eq!((v["role"].as_str(), v["backend"].as_str()), (Some("api"), Some("postgres")), "{v}");
        if v["live_workers"].as_array().unwrap().len() == 3 {
            assert!(v["queue"]["jobs_queued"].is_i64(), "{v}");
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(20), "three live workers expected: {v}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }

    // 30 jobs through both APIs.
    let mut jobs = Vec::new();
    for k in 0..30 {
        let (scan_id, prompt) = &ready[k % 2];
        let api = &apis[(k / 2) % 2].url;
        let (code, v) = json(c.post(format!("{api}/v1/jobs")).multipart(job_form(scan_id, prompt.clone())).send().await.unwrap()).await;
        assert_eq!(code, 202, "{v}");
        jobs.push((v["id"].as_str().unwrap().to_string(), k % 2));
    }

    // Kill a random worker every 1-4 s and start a new one in its place, until every job ended.
    let mut seed = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64 | 1;
    eprintln!("kill schedule seed {seed}");
    let mut kills = 0;
    let t0 = Instant::now();
    loop {
        let mut pending = 0;
        for (id, _) in &jobs {
            let (code, v) = json(c.get(format!("{}/v1/jobs/{id}", apis[0].url)).send().await.unwrap()).await;
            assert_eq!(code, 200, "{v}");
            match v["status"].as_str().unwrap() {
                "queued" | "running" => pending += 1,
                "succeeded" => {}
                other => panic!("job {id} ended {other}: {v}"),
            }
        }
        if pending == 0 {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(600), "{pending} jobs still pending after 10 min");
        tokio::time::sleep(Duration::from_millis(1000 + next(&mut seed) % 3000)).await;
        if kills < 12 {
            let k = (next(&mut seed) % 3) as usize;
            workers[k].child.kill().unwrap(); // SIGKILL
            workers[k].child.wait().unwrap();
            kills += 1;
            workers[k] = serve("worker", &slot(&format!("w{k}")), &db, &bucket, logs.join(format!("worker{k}_{kills}.log")));
        }
    }
    eprintln!("{kills} workers killed in {:.0} s", t0.elapsed().as_secs_f64());

    // Every result is intact, through either API, and equals a single-process run.
    let mut expected = Vec::new();
    for (k, scan) in scans.iter().enumerate() {
        let prompt = dir.path().join(format!("prompt_{k}.png"));
        std::fs::write(&prompt, &ready[k].1).unwrap();
        let out = dir.path().join(format!("cli_{k}.ply"));
        let st = Command::new(BIN).args(["--quiet", "segment"]).arg(scan).arg("--prompt").arg(&prompt).arg("--out").arg(&out).output().unwrap();
        assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
        expected.push(labels_of(&std::fs::read(&out).unwrap()));
    }
    let mut interrupted = 0;
    for (n, (id, k)) in jobs.iter().enumerate() {
        let (_, v) = json(c.get(format!("{}/v1/jobs/{id}", apis[n % 2].url)).send().await.unwrap()).await;
        interrupted += v["interruptions"].as_i64().unwrap();
        let ply = c.get(format!("{}/v1/jobs/{id}/result.ply", apis[n % 2].url)).send().await.unwrap();
        assert_eq!(ply.status(), 200);
        assert_eq!(labels_of(&ply.bytes().await.unwrap()), expected[*k], "job {id}: labels differ from the single-process run");
    }

    eprintln!("{interrupted} job attempts were interrupted by the kills");

    // Exactly once: every job succeeded (above), and no job was stored by two workers.
    let mut log = String::new();
    for e in std::fs::read_dir(&logs).unwrap().flatten() {
        log += &std::fs::read_to_string(e.path()).unwrap();
    }
    for (id, _) in &jobs {
        // (At most once in the logs: a worker killed between its commit and its log line
        // logs nothing; the status says it was stored.)
        let n = log.matches(&format!("job {id}: succeeded")).count();
        assert!(n <= 1, "job {id} was stored {n} times");
    }

    // The bucket holds each scan's upload and views and each job's one result attempt.
    let store = bridgeseg::storage::Storage::open(Some(&bucket), dir.path()).unwrap();
    let keys = store.keys_under("").await.unwrap();
    assert!(keys.iter().all(|k| k.starts_with("scans/") || k.starts_with("jobs/")), "{keys:?}");
    for (id, _) in &jobs {
        let attempts = store.children(&format!("jobs/{id}")).await.unwrap();
        assert_eq!(attempts.len(), 1, "job {id}: one result attempt is kept, not {attempts:?}");
    }
    // Deleting the scans leaves no object of theirs; dead workers' scratch directories go
    // too, and live workers' hold nothing.
    for (k, (scan_id, _)) in ready.iter().enumerate() {
        let r = c.delete(format!("{}/v1/scans/{scan_id}", apis[k % 2].url)).send().await.unwrap();
        assert_eq!(r.status(), 204);
    }
    let left = store.keys_under("").await.unwrap();
    assert!(left.is_empty(), "objects left after the deletes: {left:?}");
    let t0 = Instant::now();
    loop {
        let (_, v) = json(c.get(format!("{}/readyz", apis[0].url)).send().await.unwrap()).await;
        assert_eq!(v["storage"]["backend"], "s3", "{v}");
        let live: Vec<String> = v["live_workers"].as_array().unwrap().iter().map(|w| w["id"].as_str().unwrap().to_string()).collect();
        let dirs: Vec<(PathBuf, String)> = (0..3)
            .flat_map(|k| {
                std::fs::read_dir(slot(&format!("w{k}")).join("work")).unwrap().flatten().map(|e| (e.path(), e.file_name().to_string_lossy().to_string()))
            })
            .collect();
        if live.len() == 3 && dirs.iter().all(|(_, d)| live.contains(d)) {
            for (path, d) in &dirs {
                assert_eq!(std::fs::read_dir(path).unwrap().count(), 0, "worker {d} keeps scratch files");
            }
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(30), "dead workers' scratch directories remain: {dirs:?}, live {live:?}");
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    // The API replicas' data directories hold no scan or result: they are all in the bucket.
    for name in ["api0", "api1"] {
        for sub in ["scans", "jobs"] {
            assert_eq!(std::fs::read_dir(slot(name).join(sub)).unwrap().count(), 0, "{name}/{sub}");
        }
    }
}

/// The helpers' view of one API replica.
struct Server2 {
    url: String,
}

impl App for Server2 {
    fn url(&self) -> &str {
        &self.url
    }
    fn pid(&self) -> u32 {
        0
    }
}

//! The service under repeated `kill -9` (issue 13): default settings, one data directory,
//! ROUNDS rounds of (start the server, submit jobs, kill -9 it at a random moment), then one
//! last start that drains the queue. Reports jobs lost, corrupt results and attempts per job.
//! Goal: 0 lost, 0 corrupt, no healthy job failed.
//!
//! `cargo bench --bench crashloop -- [rounds] [points] [seed]` (bench/crashloop wraps it).
//! Every job segments the same scan with the same prompt, so every result must carry the
//! labels of one `bridgeseg segment` run of the same inputs: a result that differs, or that
//! does not read, is corrupt. Each submission carries an Idempotency-Key, so a submission
//! that a kill interrupted is sent again without making a second job.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A server killed when dropped (also when the bench panics).
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn start(bin: &Path, data: &Path) -> (Killed, String) {
    let mut child =
        Command::new(bin).args(["serve", "--bind", "127.0.0.1:0", "--data-dir"]).arg(data).stdout(Stdio::piped()).stderr(Stdio::null()).spawn().unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
    let url = line.trim().strip_prefix("listening on ").unwrap_or_else(|| panic!("unexpected first line {line:?}")).to_string();
    (Killed(child), url)
}

fn labels_of(bytes: &[u8]) -> Option<Vec<pipeline::labels::Label>> {
    let cloud = pipeline::io::read_file(std::io::Cursor::new(bytes.to_vec()), Some("x.ply"), &Default::default()).ok()?;
    cloud.labels_from("label")
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let rounds: usize = args.first().and_then(|s| s.parse().ok()).unwrap_or(30);
    let points: u64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(100_000);
    let mut rng = Lcg(args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1));
    let bin = Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/release/bridgeseg");
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let scan: PathBuf = dir.path().join("scan.ply");
    let run = |args: &[&str]| {
        let st = Command::new(&bin).arg("--quiet").args(args).output().unwrap();
        assert!(st.status.success(), "{args:?}: {}", String::from_utf8_lossy(&st.stderr));
    };
    run(&["synth", "--kind", "beam", "--seed", "3", "--points", &points.to_string(), "--out", scan.to_str().unwrap()]);
    let rt = tokio::runtime::Runtime::new().unwrap();
    let c = reqwest::Client::builder().timeout(Duration::from_secs(20)).build().unwrap();

    // The scan and its prompt, on a server that is not killed.
    let (server, url) = start(&bin, &data);
    let scan_id = rt.block_on(async {
        let v: Value = c.post(format!("{url}/v1/scans?format=ply")).body(std::fs::read(&scan).unwrap()).send().await.unwrap().json().await.unwrap();
        let id = v["id"].as_str().unwrap().to_string();
        loop {
            let v: Value = c.get(format!("{url}/v1/scans/{id}")).send().await.unwrap().json().await.unwrap();
            if v["status"] != "preparing" {
                assert_eq!(v["status"], "ready", "{v}");
                break;
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        let npy = c.get(format!("{url}/v1/scans/{id}/views/0/index.npy")).send().await.unwrap().bytes().await.unwrap();
        std::fs::write(dir.path().join("index.npy"), &npy).unwrap();
        id
    });
    drop(server);
    let prompt_png = dir.path().join("prompt.png");
    run(&["prompt", scan.to_str().unwrap(), dir.path().join("index.npy").to_str().unwrap(), "--out", prompt_png.to_str().unwrap()]);
    let reference_out = dir.path().join("reference.ply");
    run(&["segment", scan.to_str().unwrap(), "--prompt", prompt_png.to_str().unwrap(), "--out", reference_out.to_str().unwrap()]);
    let reference = labels_of(&std::fs::read(&reference_out).unwrap()).unwrap();
    let prompt = std::fs::read(&prompt_png).unwrap();

    // Rounds: submit two jobs (keys k{round}-{i}), kill -9 after a random 0.2-6 s.
    let mut keys: Vec<String> = Vec::new();
    let mut refused = 0usize;
    let t_all = Instant::now();
    for round in 0..rounds {
        let (server, url) = start(&bin, &data);
        let wait = Duration::from_secs_f64(0.2 + 5.8 * rng.next());
        let t0 = Instant::now();
        rt.block_on(async {
            for i in 0..2 {
                let key = format!("k{round}-{i}");
                let form = reqwest::multipart::Form::new()
                    .text("scan_id", scan_id.clone())
                    .part("prompt", reqwest::multipart::Part::bytes(prompt.clone()).file_name("p.png"));
                match c.post(format!("{url}/v1/jobs")).header("Idempotency-Key", &key).multipart(form).send().await {
                    Ok(r) if r.status().is_success() => keys.push(key),
                    // The tenant's queue is full (tenant_max_queued_jobs): a client waits.
                    Ok(r) if r.status() == reqwest::StatusCode::TOO_MANY_REQUESTS => refused += 1,
                    Ok(r) => panic!("submission refused: {} {}", r.status(), r.text().await.unwrap_or_default()),
                    Err(e) => eprintln!("round {round}: submission {key} interrupted: {e}"),
                }
            }
            while t0.elapsed() < wait {
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        });
        drop(server);
        eprintln!("round {round}: killed after {:.2} s", wait.as_secs_f64());
    }
    // Drain: one last start; wait until no job is queued or running.
    let (server, url) = start(&bin, &data);
    let report = rt.block_on(async {
        let t0 = Instant::now();
        loop {
            let v: Value = c.get(format!("{url}/v1/jobs?limit=500")).send().await.unwrap().json().await.unwrap();
            let items = v["items"].as_array().unwrap().clone();
            if items.iter().all(|j| !matches!(j["status"].as_str(), Some("queued" | "running"))) {
                break items;
            }
            assert!(t0.elapsed() < Duration::from_secs(1800), "the queue did not drain in 30 min");
            tokio::time::sleep(Duration::from_millis(500)).await;
        }
    });
    let mut by_status: BTreeMap<String, usize> = BTreeMap::new();
    let mut attempts: BTreeMap<i64, usize> = BTreeMap::new();
    let mut interruptions: BTreeMap<i64, usize> = BTreeMap::new();
    let mut corrupt = 0;
    for j in &report {
        *by_status.entry(j["status"].as_str().unwrap_or("?").to_string()).or_default() += 1;
        *attempts.entry(j["attempts"].as_i64().unwrap_or(-1)).or_default() += 1;
        *interruptions.entry(j["interruptions"].as_i64().unwrap_or(-1)).or_default() += 1;
        if j["status"] == "succeeded" {
            let id = j["id"].as_str().unwrap();
            let bytes = rt.block_on(async { c.get(format!("{url}/v1/jobs/{id}/result.ply")).send().await.unwrap().bytes().await.unwrap() });
            if labels_of(&bytes).as_ref() != Some(&reference) {
                corrupt += 1;
                eprintln!("job {id}: result differs from the reference run");
            }
        } else {
            eprintln!("job {} ended {}: {}", j["id"], j["status"], j["error"]);
        }
    }
    drop(server);
    // Accepted submissions without a succeeded job (a submission a kill interrupted may
    // still have made its job: the store can hold more jobs than were acknowledged).
    let succeeded = report.iter().filter(|j| j["status"] == "succeeded").count();
    let failed = report.len() - succeeded;
    let lost = keys.len().saturating_sub(succeeded) + failed;
    println!("rounds: {rounds} kill -9 at random moments (0.2-6 s after start), {points} points per job, default settings");
    println!("jobs accepted: {}, refused with 429 (queue full): {refused}, jobs in the store: {}, by status: {by_status:?}", keys.len(), report.len());
    println!("attempts per job (counted runs): {attempts:?}; interruptions per job (server killed while it ran): {interruptions:?}");
    println!("lost (accepted but not succeeded, or failed): {lost}; corrupt results: {corrupt}");
    println!("wall time: {:.0} s", t_all.elapsed().as_secs_f64());
    assert!(lost == 0 && corrupt == 0, "jobs were lost or corrupt");
}

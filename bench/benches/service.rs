//! The service under load (issue: HTTP service; issue: benchmarks item 7): upload throughput
//! of a large PLY, and status-poll latency p50/p99 while a job runs (goal p99 <= 50 ms).
//!
//! `cargo bench --bench service -- [points] [polls]` (bench/service wraps it). Spawns the
//! release binary on 127.0.0.1:0 with a temporary data directory.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let points: u64 = args.first().and_then(|s| s.parse().ok()).unwrap_or(5_000_000);
    let polls: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(400);
    let bin = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/release/bridgeseg");
    let dir = tempfile::tempdir().unwrap();
    let scan = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("target/bench-data/beam_{points}.ply"));
    if !scan.exists() {
        std::fs::create_dir_all(scan.parent().unwrap()).unwrap();
        let st = Command::new(&bin)
            .args(["--quiet", "synth", "--kind", "beam", "--seed", "1", "--points", &points.to_string(), "--out"])
            .arg(&scan)
            .status()
            .unwrap();
        assert!(st.success());
    }
    let mut child =
        Command::new(&bin).args(["serve", "--bind", "127.0.0.1:0", "--data-dir"]).arg(dir.path()).stdout(Stdio::piped()).stderr(Stdio::null()).spawn().unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
    let url = line.trim().strip_prefix("listening on ").unwrap().to_string();
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let c = reqwest::Client::builder().timeout(Duration::from_secs(600)).build().unwrap();
        let body = std::fs::read(&scan).unwrap();
        let mb = body.len() as f64 / 1e6;
        let mut rates = Vec::new();
        let mut scan_id = String::new();
        for _ in 0..3 {
            let t = Instant::now();
            let r = c.post(format!("{url}/v1/scans?format=ply")).body(body.clone()).send().await.unwrap();
            assert_eq!(r.status(), 201);
            rates.push(mb / t.elapsed().as_secs_f64());
            let v: serde_json::Value = r.json().await.unwrap();
            scan_id = v["id"].as_str().unwrap().to_string();
        }
        rates.sort_by(f64::total_cmp);
        println!("upload: {points} points, {mb:.1} MB; MB/s over 3 uploads: {:.0} / {:.0} / {:.0} (median {:.0})", rates[0], rates[1], rates[2], rates[1]);
        let t = Instant::now();
        loop {
            let v: serde_json::Value = c.get(format!("{url}/v1/scans/{scan_id}")).send().await.unwrap().json().await.unwrap();
            if v["status"] == "ready" {
                break;
            }
            assert_eq!(v["status"], "preparing", "{v}");
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        let prep_s = t.elapsed().as_secs_f64();
        println!("preparation of the 3 uploads, one after another (parse + view selection + rendering): {prep_s:.1} s");
        let npy = c.get(format!("{url}/v1/scans/{scan_id}/views/0/index.npy")).send().await.unwrap().bytes().await.unwrap();
        let npy_path = dir.path().join("v0.npy");
        std::fs::write(&npy_path, &npy).unwrap();
        let prompt = dir.path().join("prompt.png");
        let st = Command::new(&bin).args(["--quiet", "prompt"]).arg(&scan).arg(&npy_path).arg("--out").arg(&prompt).stdout(Stdio::null()).status().unwrap();
        assert!(st.success());
        let form = reqwest::multipart::Form::new()
            .text("scan_id", scan_id.clone())
            .part("prompt", reqwest::multipart::Part::bytes(std::fs::read(&prompt).unwrap()).file_name("p.png"));
        let v: serde_json::Value = c.post(format!("{url}/v1/jobs")).multipart(form).send().await.unwrap().json().await.unwrap();
        let job = v["id"].as_str().unwrap().to_string();
        let t_job = Instant::now();
        let mut lat = Vec::new();
        let status = loop {
            let t = Instant::now();
            let v: serde_json::Value = c.get(format!("{url}/v1/jobs/{job}")).send().await.unwrap().json().await.unwrap();
            let s = v["status"].as_str().unwrap().to_string();
            if s == "running" && lat.len() < polls {
                lat.push(t.elapsed().as_secs_f64() * 1000.0);
            }
            if s != "queued" && s != "running" {
                break s;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        };
        let job_s = t_job.elapsed().as_secs_f64();
        lat.sort_by(f64::total_cmp);
        let q = |p: f64| lat[((lat.len() as f64 - 1.0) * p).round() as usize];
        println!(
            "job: {status} in {job_s:.1} s; status polls while running: {} polls, p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms (goal p99 <= 50 ms)",
            lat.len(),
            q(0.5),
            q(0.99),
            lat[lat.len() - 1]
        );
        // One machine-readable line for bench/run.
        println!(
            "{}",
            serde_json::json!({"op": "service", "points": points, "upload_mb": mb, "upload_mb_s": rates, "upload_mb_s_median": rates[1],
                "preparation_s": prep_s, "job_status": status, "job_s": job_s, "polls": lat.len(), "poll_p50_ms": q(0.5), "poll_p99_ms": q(0.99)})
        );
    });
    let _ = child.kill();
    let _ = child.wait();
}

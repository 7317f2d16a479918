//! The service under load (issue: HTTP service; issue: benchmarks item 7; issue 16): upload
//! throughput of a large PLY, and status-poll latency p50/p99 while a job runs, from
//! `clients` concurrent clients each polling every `interval_ms` (goal, issue 16: p99 <= 10 ms
//! and no error with 100 clients while a 5M job runs), with the CPU the load client process
//! and the server took while the job ran.
//!
//! `cargo bench --bench service -- [points] [polls] [clients] [interval_ms]` (bench/service
//! wraps it; defaults 5000000 400 100 100). `polls` caps the latencies kept per client.
//! Spawns the release binary on 127.0.0.1:0 with a temporary data directory; this process is
//! the load client.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let points: u64 = args.first().and_then(|s| s.parse().ok()).unwrap_or(5_000_000);
    let polls: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(400);
    let clients: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(100);
    let interval_ms: u64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(100);
    let bin = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/release/bridgeseg");
    let dir = tempfile::tempdir().unwrap();
    let scan = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../target/bench-data/beam_{points}.ply"));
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
    let server_pid = child.id();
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
        let (cpu_client0, cpu_server0) = (cpu_seconds("self"), cpu_seconds(&server_pid.to_string()));
        // Every client polls on its own connection pool, as separate browsers would.
        let tasks: Vec<_> = (0..clients)
            .map(|k| {
                let (url, job) = (url.clone(), job.clone());
                tokio::spawn(async move {
                    let c = reqwest::Client::builder().timeout(Duration::from_secs(60)).build().unwrap();
                    // Spread the clients' phases over one interval.
                    tokio::time::sleep(Duration::from_millis(interval_ms * k as u64 / clients.max(1) as u64)).await;
                    let (mut lat, mut errors) = (Vec::new(), 0usize);
                    loop {
                        let t = Instant::now();
                        let status = match c.get(format!("{url}/v1/jobs/{job}")).send().await {
                            Ok(r) if r.status() == 200 => r.json::<serde_json::Value>().await.ok().and_then(|v| v["status"].as_str().map(String::from)),
                            _ => None,
                        };
                        let ms = t.elapsed().as_secs_f64() * 1000.0;
                        match status.as_deref() {
                            None => errors += 1,
                            Some("running") if lat.len() < polls => lat.push(ms),
                            Some("queued" | "running") => {}
                            Some(s) => return (lat, errors, s.to_string()),
                        }
                        tokio::time::sleep(Duration::from_millis(interval_ms)).await;
                    }
                })
            })
            .collect();
        let mut lat = Vec::new();
        let (mut errors, mut status) = (0usize, String::new());
        for t in tasks {
            let (l, e, s) = t.await.unwrap();
            lat.extend(l);
            errors += e;
            status = s;
        }
        let job_s = t_job.elapsed().as_secs_f64();
        let (cpu_client, cpu_server) = (cpu_seconds("self") - cpu_client0, cpu_seconds(&server_pid.to_string()) - cpu_server0);
        lat.sort_by(f64::total_cmp);
        let q = |p: f64| lat[((lat.len() as f64 - 1.0) * p).round() as usize];
        println!(
            "job: {status} in {job_s:.1} s; {clients} clients polling every {interval_ms} ms while it ran: {} polls, {errors} errors, p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms (goal p99 <= 10 ms, no error)",
            lat.len(),
            q(0.5),
            q(0.99),
            lat[lat.len() - 1]
        );
        println!(
            "CPU while the job ran: load client {cpu_client:.1} s ({:.2} of the cores' {:.0} core-seconds), server with its task process {cpu_server:.1} s",
            cpu_client / (job_s * std::thread::available_parallelism().map_or(1, |n| n.get()) as f64),
            job_s * std::thread::available_parallelism().map_or(1, |n| n.get()) as f64
        );
        // One machine-readable line for bench/run.
        println!(
            "{}",
            serde_json::json!({"op": "service", "points": points, "upload_mb": mb, "upload_mb_s": rates, "upload_mb_s_median": rates[1],
                "preparation_s": prep_s, "job_status": status, "job_s": job_s, "clients": clients, "interval_ms": interval_ms, "polls": lat.len(), "poll_errors": errors,
                "poll_p50_ms": q(0.5), "poll_p99_ms": q(0.99), "client_cpu_s": cpu_client, "server_cpu_s": cpu_server})
        );
    });
    let _ = child.kill();
    let _ = child.wait();
}

/// User + system CPU seconds of process `pid` ("self": this one) and of its children that
/// have exited and been waited for (the server runs each task in a child process, reaped when
/// it ends), from /proc/PID/stat.
fn cpu_seconds(pid: &str) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    // Fields after the command name (which is in parentheses and may hold spaces).
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<f64> = rest.split_whitespace().map(|x| x.parse().unwrap_or(0.0)).collect();
    // utime, stime, cutime, cstime are fields 14-17 of the whole line: 12-15 after the name.
    // Clock ticks: 100 per second on Linux (sysconf(_SC_CLK_TCK) on every supported kernel).
    f.get(11..15).map_or(0.0, |t| t.iter().sum::<f64>()) / 100.0
}

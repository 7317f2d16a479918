//! A hostile but careful client: one test per way a single request could stop the service
//! for everyone (issue 13). Real server on 127.0.0.1:0; every loop is bounded in count and time.

mod helpers;

use std::io::{Read, Write};
use std::process::Command;
use std::sync::Arc;
use std::time::{Duration, Instant};

use helpers::*;
use serde_json::Value;

async fn upload_as(c: &reqwest::Client, url: &str, key: Option<&str>, format: &str, body: Vec<u8>) -> (u16, Value) {
    let mut rq = c.post(format!("{url}/v1/scans?format={format}")).body(body);
    if let Some(k) = key {
        rq = rq.bearer_auth(k);
    }
    json(rq.send().await.unwrap()).await
}

/// Submit a job; (status code, body).
async fn submit(c: &reqwest::Client, s: &impl App, scan_id: &str, prompt: &[u8], params: &str) -> (u16, Value) {
    json(c.post(format!("{}/v1/jobs", s.url())).multipart(job_form(scan_id, prompt.to_vec()).text("params", params.to_string())).send().await.unwrap()).await
}

/// The service's child processes (its running tasks).
fn children(s: &impl App) -> Vec<String> {
    let pid = s.pid();
    std::fs::read_dir(format!("/proc/{pid}/task"))
        .map(|rd| {
            rd.flatten()
                .filter_map(|t| std::fs::read_to_string(t.path().join("children")).ok())
                .flat_map(|c| c.split_whitespace().map(String::from).collect::<Vec<_>>())
                .collect()
        })
        .unwrap_or_default()
}

fn peak_rss_kib(s: &Server) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{}/status", s.child.id())).unwrap();
    status.lines().find_map(|l| l.strip_prefix("VmHWM:")).and_then(|v| v.split_whitespace().next()).and_then(|v| v.parse().ok()).unwrap()
}

#[tokio::test(flavor = "multi_thread")]
async fn poison_scans_fail_fast_and_the_next_tenant_is_served() {
    let dir = tempfile::tempdir().unwrap();
    let s = spawn_app(&dir.path().join("data"), &[("BRIDGESEG_API_KEYS", "ka,kb")]).await;
    let c = client();
    let overflow_xyz: String = (0..50).map(|i| if i % 2 == 0 { "1e308 1e308 1e308\n" } else { "-1e308 0 0\n" }).collect();
    let big_ply = "ply\nformat ascii 1.0\nelement vertex 50\nproperty float x\nproperty float y\nproperty float z\nend_header\n".to_string()
        + &(0..50).map(|i| if i % 2 == 0 { "3e38 0 0\n" } else { "-3e38 1 1\n" }).collect::<String>();
    let stray_xyz: String =
        (0..4999).map(|i| format!("{} {} {}\n", (i % 17) as f32 / 17.0, (i % 13) as f32 / 13.0, (i % 7) as f32 / 7.0)).collect::<String>() + "1e30 0 0\n";
    for (name, format, body) in [("overflow xyz", "xyz", overflow_xyz), ("±3e38 ply", "ply", big_ply), ("stray point", "xyz", stray_xyz)] {
        let t0 = Instant::now();
        let (code, v) = upload_as(&c, &s.url, Some("ka"), format, body.into_bytes()).await;
        assert_eq!(code, 201, "{name}: {v}");
        let v = wait_for(&c, &s.url, &format!("/v1/scans/{}", v["id"].as_str().unwrap()), Some("ka"), &["preparing"]).await;
        assert_eq!((v["status"].as_str(), v["error"]["code"].as_str()), (Some("failed"), Some("invalid_scan")), "{name}: {v}");
        assert!(t0.elapsed() < Duration::from_secs(5), "{name} took {:?} to fail", t0.elapsed());
    }
    let scan = synth(dir.path(), 60_000);
    let (scan_id, prompt) = ready_scan(&c, &s, &scan, Some("kb")).await;
    let (code, j) = json(c.post(format!("{}/v1/jobs", s.url)).bearer_auth("kb").multipart(job_form(&scan_id, prompt)).send().await.unwrap()).await;
    assert_eq!(code, 202, "{j}");
    let v = wait_for(&c, &s.url, &format!("/v1/jobs/{}", j["id"].as_str().unwrap()), Some("kb"), &["queued", "running"]).await;
    assert_eq!(v["status"], "succeeded", "{v}");
}

#[tokio::test(flavor = "multi_thread")]
async fn absurd_parameters_are_refused_before_queueing() {
    let dir = tempfile::tempdir().unwrap();
    let s = spawn_app(&dir.path().join("data"), &[("BRIDGESEG_JOB_MEMORY_LIMIT_BYTES", "2000000000")]).await;
    let c = client();
    let (scan_id, prompt) = ready_scan(&c, &s, &synth(dir.path(), 60_000), None).await;
    for (params, code) in [
        (r#"{"refine":{"plane_iterations":1000000000000}}"#, "invalid_params"),
        (r#"{"builtin":{"trees":1000000}}"#, "invalid_params"),
        (r#"{"builtin":{"smooth_radius":100000}}"#, "invalid_params"),
        (r#"{"builtin":{"features_per_split":1000000000}}"#, "invalid_params"),
        (r#"{"vote":{"propagate_max_dist":1e30}}"#, "invalid_params"),
        (r#"{"refine":{"line_radius":-1}}"#, "invalid_params"),
        (r#"{"segmenter":"gpt5"}"#, "invalid_params"),
        // Within every range, but more than this server's budget: work, then memory.
        (r#"{"refine":{"plane_iterations":100000,"max_planes":256}}"#, "over_budget"),
        (r#"{"builtin":{"trees":256,"max_depth":32,"min_leaf":1,"samples_per_class":100000}}"#, "over_budget"),
    ] {
        let (status, v) = submit(&c, &s, &scan_id, &prompt, params).await;
        assert_eq!((status, v["error"]["code"].as_str()), (400, Some(code)), "{params}: {v}");
    }
    let (_, list) = json(c.get(format!("{}/v1/jobs", s.url)).send().await.unwrap()).await;
    assert_eq!(list["items"].as_array().unwrap().len(), 0, "nothing was queued: {list}");
}

#[tokio::test(flavor = "multi_thread")]
async fn slow_jobs_are_cancelled_within_a_second() {
    let dir = tempfile::tempdir().unwrap();
    let s = spawn_app(&dir.path().join("data"), &[]).await;
    let c = client();
    let (scan_id, prompt) = ready_scan(&c, &s, &synth(dir.path(), 60_000), None).await;
    // The slowest settings each range allows, each cancelled in the stage it slows down.
    for (params, stage) in [
        (r#"{"builtin":{"trees":256,"max_depth":32,"min_leaf":1,"samples_per_class":100000}}"#, "segmenting views"),
        (r#"{"builtin":{"smooth_radius":16,"trees":64}}"#, "segmenting views"),
        (r#"{"refine":{"plane_iterations":100000,"max_planes":64}}"#, "refining"),
    ] {
        let (code, j) = submit(&c, &s, &scan_id, &prompt, params).await;
        assert_eq!(code, 202, "{params}: {j}");
        let id = j["id"].as_str().unwrap().to_string();
        let t0 = Instant::now();
        loop {
            let (_, v) = json(c.get(format!("{}/v1/jobs/{id}", s.url)).send().await.unwrap()).await;
            assert_ne!(v["status"], "succeeded", "{params} finished before it could be cancelled: {v}");
            if v["stage"] == stage {
                break;
            }
            assert!(t0.elapsed() < Duration::from_secs(180), "{params} never reached {stage}: {v}");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let t_cancel = Instant::now();
        let (code, v) = json(c.post(format!("{}/v1/jobs/{id}/cancel", s.url)).send().await.unwrap()).await;
        assert_eq!(code, 202, "{v}");
        let v = wait_for(&c, &s.url, &format!("/v1/jobs/{id}"), None, &["queued", "running"]).await;
        let took = t_cancel.elapsed();
        assert_eq!(v["status"], "cancelled", "{params}: {v}");
        assert!(took < Duration::from_secs(1), "{params}: cancelled after {took:?}");
        assert!(children(&s).is_empty(), "{params}: the task process outlived its cancel");
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn a_panicking_job_fails_once_and_a_crashing_one_is_quarantined() {
    for (fault, code, attempts) in [("job:panic", "pipeline_panicked", 1), ("job:abort", "quarantined", 2)] {
        let dir = tempfile::tempdir().unwrap();
        let s = spawn_app(&dir.path().join("data"), &[("BRIDGESEG_TASK_FAULT", fault)]).await;
        let c = client();
        let (scan_id, prompt) = ready_scan(&c, &s, &synth(dir.path(), 20_000), None).await;
        let (_, j) = submit(&c, &s, &scan_id, &prompt, "{}").await;
        let v = wait_for(&c, &s.url, &format!("/v1/jobs/{}", j["id"].as_str().unwrap()), None, &["queued", "running"]).await;
        assert_eq!((v["status"].as_str(), v["error"]["code"].as_str(), v["attempts"].as_i64()), (Some("failed"), Some(code), Some(attempts)), "{fault}: {v}");
        let (h, _) = json(c.get(format!("{}/healthz", s.url)).send().await.unwrap()).await;
        assert_eq!(h, 200, "{fault}: the server stays up");
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn a_job_that_never_ends_fails_at_its_wall_clock_limit() {
    let dir = tempfile::tempdir().unwrap();
    let s = spawn_app(&dir.path().join("data"), &[("BRIDGESEG_TASK_FAULT", "job:spin"), ("BRIDGESEG_JOB_TIMEOUT_SECS", "2")]).await;
    let c = client();
    let (scan_id, prompt) = ready_scan(&c, &s, &synth(dir.path(), 20_000), None).await;
    let t0 = Instant::now();
    let (_, j) = submit(&c, &s, &scan_id, &prompt, "{}").await;
    let v = wait_for(&c, &s.url, &format!("/v1/jobs/{}", j["id"].as_str().unwrap()), None, &["queued", "running"]).await;
    assert_eq!((v["status"].as_str(), v["error"]["code"].as_str()), (Some("failed"), Some("timeout")), "{v}");
    assert!(t0.elapsed() < Duration::from_secs(6), "{:?}", t0.elapsed());
    assert!(children(&s).is_empty(), "the task process was killed");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_preparation_that_never_ends_times_out_and_deleting_one_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let s = spawn_app(&data, &[("BRIDGESEG_TASK_FAULT", "prepare:spin"), ("BRIDGESEG_PREPARE_TIMEOUT_SECS", "2")]).await;
    let c = client();
    let body = std::fs::read(synth(dir.path(), 5_000)).unwrap();
    let (_, v) = upload(&c, &s.url, None, body.clone()).await;
    let v = wait_for(&c, &s.url, &format!("/v1/scans/{}", v["id"].as_str().unwrap()), None, &["preparing"]).await;
    assert_eq!(v["error"]["code"], "timeout", "{v}");
    // A scan deleted while its preparation runs: the task is stopped, its files removed,
    // and nothing recreates them.
    let (_, v) = upload(&c, &s.url, None, body).await;
    let id = v["id"].as_str().unwrap().to_string();
    tokio::time::sleep(Duration::from_millis(600)).await;
    assert!(!children(&s).is_empty(), "the preparation is running");
    let r = c.delete(format!("{}/v1/scans/{id}", s.url)).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 204);
    assert!(children(&s).is_empty(), "the preparation was stopped before DELETE answered");
    tokio::time::sleep(Duration::from_millis(1500)).await;
    assert!(!data.join("scans").join(&id).exists(), "files of the deleted scan are gone");
}

/// A receiver that records every request for `secs` seconds, answering `status`.
fn listener(status: &'static str, secs: u64) -> (u16, std::thread::JoinHandle<Vec<String>>) {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.set_nonblocking(true).unwrap();
    let port = l.local_addr().unwrap().port();
    let h = std::thread::spawn(move || {
        let mut got = Vec::new();
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(secs) {
            match l.accept() {
                Ok((mut s, _)) => {
                    s.set_nonblocking(false).unwrap();
                    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
                    let mut buf = Vec::new();
                    let mut chunk = [0u8; 8192];
                    // Head, then Content-Length bytes of body.
                    loop {
                        let n = s.read(&mut chunk).unwrap_or(0);
                        if n == 0 {
                            break;
                        }
                        buf.extend_from_slice(&chunk[..n]);
                        let text = String::from_utf8_lossy(&buf).to_string();
                        if let Some((head, body)) = text.split_once("\r\n\r\n") {
                            let len = head
                                .lines()
                                .find_map(|l| {
                                    l.split_once(": ")
                                        .filter(|(k, _)| k.eq_ignore_ascii_case("content-length"))
                                        .and_then(|(_, v)| v.trim().parse::<usize>().ok())
                                })
                                .unwrap_or(0);
                            if body.len() >= len {
                                break;
                            }
                        }
                    }
                    got.push(String::from_utf8_lossy(&buf).to_string());
                    let _ = s.write_all(
                        format!("HTTP/1.1 {status}\r\nLocation: http://127.0.0.1:1/elsewhere\r\nContent-Length: 0\r\nConnection: close\r\n\r\n").as_bytes(),
                    );
                }
                Err(_) => std::thread::sleep(Duration::from_millis(20)),
            }
        }
        got
    });
    (port, h)
}

#[tokio::test(flavor = "multi_thread")]
async fn webhooks_take_only_clean_urls_and_deliver_exactly_one_request() {
    // Callbacks without a secret are refused at startup.
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(BIN)
        .args(["serve", "--bind", "127.0.0.1:0", "--data-dir"])
        .arg(dir.path().join("nosecret"))
        .env("BRIDGESEG_WEBHOOK_HOSTS", "127.0.0.1")
        .output()
        .unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("webhook_secret"), "{}", String::from_utf8_lossy(&out.stderr));

    let (redirecting, got_redirect) = listener("302 Found", 20);
    let (accepting, got_ok) = listener("204 No Content", 20);
    let ports = format!("{redirecting},{accepting}");
    let s =
        start(&dir.path().join("data"), &[("BRIDGESEG_WEBHOOK_HOSTS", "127.0.0.1"), ("BRIDGESEG_WEBHOOK_PORTS", &ports), ("BRIDGESEG_WEBHOOK_SECRET", "k")]);
    let c = client();
    let (scan_id, prompt) = ready_scan(&c, &s, &synth(dir.path(), 20_000), None).await;
    for bad in [
        format!("http://127.0.0.1:{accepting}/a\r\nHost: evil.example"),
        format!("http://127.0.0.1:{accepting}@evil.example/"),
        format!("http://u:p@127.0.0.1:{accepting}/"),
        "http://127.0.0.1:22/".to_string(),
        "http://localhost.evil.example/".to_string(),
    ] {
        let params = serde_json::json!({"callback_url": bad}).to_string();
        let (code, v) = submit(&c, &s, &scan_id, &prompt, &params).await;
        assert_eq!((code, v["error"]["code"].as_str()), (400, Some("callback_not_allowed")), "{bad:?}: {v}");
    }
    let mut ids = Vec::new();
    for port in [redirecting, accepting] {
        let params = serde_json::json!({"callback_url": format!("http://127.0.0.1:{port}/hook")}).to_string();
        let (code, j) = submit(&c, &s, &scan_id, &prompt, &params).await;
        assert_eq!(code, 202, "{j}");
        let id = j["id"].as_str().unwrap().to_string();
        let v = wait_for(&c, &s.url, &format!("/v1/jobs/{id}"), None, &["queued", "running"]).await;
        assert_eq!(v["status"], "succeeded", "{v}");
        ids.push(id);
    }
    let (redirect_reqs, ok_reqs) = tokio::task::spawn_blocking(move || (got_redirect.join().unwrap(), got_ok.join().unwrap())).await.unwrap();
    for (reqs, id, what) in [(redirect_reqs, &ids[0], "302, not followed or retried"), (ok_reqs, &ids[1], "204")] {
        assert_eq!(reqs.len(), 1, "{what}: exactly one request: {reqs:?}");
        let (head, body) = reqs[0].split_once("\r\n\r\n").unwrap();
        assert!(head.starts_with("POST /hook HTTP/1.1"), "{head}");
        assert_eq!(head.lines().filter(|l| l.to_ascii_lowercase().starts_with("host:")).count(), 1, "{head}");
        let v: Value = serde_json::from_str(body).unwrap_or_else(|e| panic!("{what}: body is the job JSON: {e}: {body}"));
        assert_eq!((v["id"].as_str(), v["status"].as_str()), (Some(id.as_str()), Some("succeeded")), "{body}");
        assert!(v["summary"].is_object(), "the job JSON the README promises: {body}");
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn huge_prompts_are_refused_before_decoding_and_health_stays_fast() {
    let dir = tempfile::tempdir().unwrap();
    let s = start(&dir.path().join("data"), &[]);
    let c = client();
    let (scan_id, _) = ready_scan(&c, &s, &synth(dir.path(), 20_000), None).await;
    let huge = Arc::new(png_gray(10_000, 10_000, &vec![0u8; 100_000_000]));
    let before = peak_rss_kib(&s);
    let mut tasks = Vec::new();
    for _ in 0..8 {
        let (c, url, huge, scan_id) = (c.clone(), s.url.clone(), huge.clone(), scan_id.clone());
        tasks.push(tokio::spawn(async move {
            let r = c.post(format!("{url}/v1/jobs")).multipart(job_form(&scan_id, huge.to_vec())).send().await.unwrap();
            json(r).await
        }));
    }
    let mut lat = Vec::new();
    let t0 = Instant::now();
    while lat.len() < 100 && t0.elapsed() < Duration::from_secs(30) {
        let t = Instant::now();
        let r = c.get(format!("{}/healthz", s.url)).send().await.unwrap();
        assert_eq!(r.status().as_u16(), 200);
        lat.push(t.elapsed());
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    for t in tasks {
        let (code, v) = t.await.unwrap();
        assert_eq!((code, v["error"]["code"].as_str()), (400, Some("invalid_prompt")), "{v}");
        assert!(v["error"]["message"].as_str().unwrap().contains("10000x10000"), "{v}");
    }
    lat.sort();
    let p99 = lat[lat.len() * 99 / 100 - 1];
    let peak = peak_rss_kib(&s);
    assert!(peak < 300 * 1024, "peak RSS {peak} KiB (before: {before} KiB)");
    assert!(p99 < Duration::from_millis(50), "/healthz p99 {p99:?}");
}

#[tokio::test(flavor = "multi_thread")]
async fn idempotency_key_with_another_request_is_422() {
    let dir = tempfile::tempdir().unwrap();
    let s = spawn_app(&dir.path().join("data"), &[]).await;
    let c = client();
    let (scan_id, prompt) = ready_scan(&c, &s, &synth(dir.path(), 20_000), None).await;
    let send = |params: &str, scan: &str| {
        c.post(format!("{}/v1/jobs", s.url)).header("Idempotency-Key", "k1").multipart(job_form(scan, prompt.clone()).text("params", params.to_string())).send()
    };
    let (code, first) = json(send("{}", &scan_id).await.unwrap()).await;
    assert_eq!(code, 202, "{first}");
    let (code, again) = json(send("{}", &scan_id).await.unwrap()).await;
    assert_eq!((code, again["id"].as_str()), (200, first["id"].as_str()), "the same request: the same job");
    for (params, scan) in [(r#"{"vote":{"propagate_k":4}}"#, scan_id.as_str()), ("{}", "00000000-0000-0000-0000-000000000000")] {
        let (code, v) = json(send(params, scan).await.unwrap()).await;
        assert_eq!((code, v["error"]["code"].as_str()), (422, Some("idempotency_key_reused")), "{v}");
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn every_error_is_the_json_envelope_and_refusals_keep_the_connection_usable() {
    let dir = tempfile::tempdir().unwrap();
    let s = spawn_app(&dir.path().join("data"), &[("BRIDGESEG_TENANT_MAX_UPLOADS", "1")]).await;
    let c = client();
    let big = vec![b'x'; 65 << 20];
    let cases: Vec<(&str, reqwest::RequestBuilder, u16)> = vec![
        ("limit=abc", c.get(format!("{}/v1/scans?limit=abc", s.url)), 400),
        ("duplicate format", c.post(format!("{}/v1/scans?format=ply&format=las", s.url)).body("x"), 400),
        ("JSON body to /v1/jobs", c.post(format!("{}/v1/jobs", s.url)).json(&serde_json::json!({"scan_id": "x"})), 400),
        ("405", c.put(format!("{}/v1/scans", s.url)), 405),
        (
            "65 MiB multipart",
            c.post(format!("{}/v1/jobs", s.url)).multipart(reqwest::multipart::Form::new().part("prompt", reqwest::multipart::Part::bytes(big))),
            413,
        ),
        ("unknown route", c.get(format!("{}/v2/nothing", s.url)), 404),
    ];
    for (what, rq, status) in cases {
        let r = rq.send().await.unwrap();
        assert_eq!(r.status().as_u16(), status, "{what}");
        let v: Value = r.json().await.unwrap_or_else(|e| panic!("{what}: not JSON: {e}"));
        assert!(v["error"]["code"].is_string() && v["error"]["message"].is_string(), "{what}: {v}");
    }
    // One slow upload holds this tenant's only slot; the next one is refused with 429,
    // Retry-After and Connection: close, and the client's later requests all work.
    let (tx, rx) = tokio::sync::mpsc::channel::<Result<Vec<u8>, std::io::Error>>(1);
    let slow = c.post(format!("{}/v1/scans?format=ply", s.url)).body(reqwest::Body::wrap_stream(tokio_stream(rx))).send();
    let slow = tokio::spawn(slow);
    tx.send(Ok(b"ply\n".to_vec())).await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut errors = 0;
    for _ in 0..20 {
        match c.post(format!("{}/v1/scans?format=ply", s.url)).body(vec![b'p'; 200_000]).send().await {
            Ok(r) => {
                assert_eq!(r.status().as_u16(), 429);
                assert_eq!(r.headers().get("connection").and_then(|v| v.to_str().ok()), Some("close"));
                assert!(r.headers().get("retry-after").is_some());
                let v: Value = r.json().await.unwrap();
                assert_eq!(v["error"]["code"], "too_many_uploads");
            }
            Err(e) => {
                eprintln!("connection error after a 429: {e}");
                errors += 1;
            }
        }
        let r = c.get(format!("{}/healthz", s.url)).send().await;
        assert!(r.is_ok_and(|r| r.status().as_u16() == 200));
    }
    assert_eq!(errors, 0, "no connection errors");
    drop(tx);
    let _ = slow.await;
}

/// A stream of the chunks sent to `rx`.
fn tokio_stream(mut rx: tokio::sync::mpsc::Receiver<Result<Vec<u8>, std::io::Error>>) -> impl futures_util::Stream<Item = Result<Vec<u8>, std::io::Error>> {
    futures_util::stream::poll_fn(move |cx| rx.poll_recv(cx))
}

#[tokio::test(flavor = "multi_thread")]
async fn a_slow_upload_does_not_hold_the_shutdown() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let mut s = start(&data, &[("BRIDGESEG_SHUTDOWN_GRACE_SECS", "1")]);
    let c = client();
    let (tx, rx) = tokio::sync::mpsc::channel::<Result<Vec<u8>, std::io::Error>>(1);
    let slow = tokio::spawn(c.post(format!("{}/v1/scans?format=ply", s.url)).body(reqwest::Body::wrap_stream(tokio_stream(rx))).send());
    tx.send(Ok(vec![b'p'; 100_000])).await.unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert_eq!(std::fs::read_dir(data.join("uploads")).unwrap().count(), 1, "the upload is in progress");
    let t0 = Instant::now();
    assert!(Command::new("kill").args(["-TERM", &s.child.id().to_string()]).status().unwrap().success());
    let code = loop {
        if let Some(code) = s.child.try_wait().unwrap() {
            break code;
        }
        assert!(t0.elapsed() < Duration::from_secs(6), "the server still runs {:?} after SIGTERM with 1 s grace", t0.elapsed());
        let _ = tx.try_send(Ok(vec![b'p'; 1000]));
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert!(code.success(), "{code:?}");
    assert_eq!(std::fs::read_dir(data.join("uploads")).unwrap().count(), 0, "the cut upload was removed");
    drop(tx);
    let _ = slow.await;
}

#[tokio::test(flavor = "multi_thread")]
async fn progress_moves_through_the_stages_of_a_short_job() {
    let dir = tempfile::tempdir().unwrap();
    let s = spawn_app(&dir.path().join("data"), &[]).await;
    let c = client();
    let (scan_id, prompt) = ready_scan(&c, &s, &synth(dir.path(), 60_000), None).await;
    let (_, j) = submit(&c, &s, &scan_id, &prompt, "{}").await;
    let id = j["id"].as_str().unwrap();
    let mut seen: Vec<(String, f64)> = Vec::new();
    let t0 = Instant::now();
    loop {
        let (_, v) = json(c.get(format!("{}/v1/jobs/{id}", s.url)).send().await.unwrap()).await;
        let stage = v["stage"].as_str().unwrap_or("").to_string();
        if seen.last().is_none_or(|l| l.0 != stage) {
            seen.push((stage, v["progress"].as_f64().unwrap_or(0.0)));
        }
        if v["status"] == "succeeded" {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(120), "{v}");
        tokio::time::sleep(Duration::from_millis(40)).await;
    }
    let middle: Vec<_> = seen.iter().filter(|(s, _)| !["", "starting", "done"].contains(&s.as_str())).collect();
    assert!(middle.len() >= 3, "stages seen: {seen:?}");
    assert!(seen.windows(2).all(|w| w[1].1 >= w[0].1), "progress never goes back: {seen:?}");
}

#[tokio::test(flavor = "multi_thread")]
async fn tenants_share_the_worker_and_quotas_hold() {
    let dir = tempfile::tempdir().unwrap();
    let s = spawn_app(
        &dir.path().join("data"),
        &[("BRIDGESEG_API_KEYS", "ka,kb,kc"), ("BRIDGESEG_TENANT_MAX_PREPARING", "6"), ("BRIDGESEG_TENANT_MAX_STORED_BYTES", "30000000")],
    )
    .await;
    let c = client();
    let scan = synth(dir.path(), 60_000);
    let (b_scan, b_prompt) = ready_scan(&c, &s, &scan, Some("kb")).await;
    // Tenant A floods the preparation queue; the 7th upload is refused.
    let small = std::fs::read(synth(dir.path(), 20_000)).unwrap();
    let mut a_scans = Vec::new();
    for _ in 0..6 {
        let (code, v) = upload_as(&c, &s.url, Some("ka"), "ply", small.clone()).await;
        assert_eq!(code, 201, "{v}");
        a_scans.push(v["id"].as_str().unwrap().to_string());
    }
    let r = c.post(format!("{}/v1/scans?format=ply", s.url)).bearer_auth("ka").body(small.clone()).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 429);
    assert!(r.headers().get("retry-after").is_some());
    assert_eq!(json(r).await.1["error"]["code"], "too_many_scans_preparing");
    // B's job, queued behind A's six preparations, runs before they are all done.
    let (_, j) = json(c.post(format!("{}/v1/jobs", s.url)).bearer_auth("kb").multipart(job_form(&b_scan, b_prompt)).send().await.unwrap()).await;
    let v = wait_for(&c, &s.url, &format!("/v1/jobs/{}", j["id"].as_str().unwrap()), Some("kb"), &["queued"]).await;
    assert_ne!(v["status"], "failed", "{v}");
    let mut waiting = 0;
    for id in &a_scans {
        let (_, v) = json(c.get(format!("{}/v1/scans/{id}", s.url)).bearer_auth("ka").send().await.unwrap()).await;
        waiting += (v["status"] == "preparing") as usize;
    }
    assert!(waiting >= 3, "B's job started while {waiting} of A's scans waited: jobs go first");
    // Tenant C's stored bytes (upload + views) reach its quota: 507 quota_exceeded.
    let mut last = 0;
    for _ in 0..10 {
        let (code, v) = upload_as(&c, &s.url, Some("kc"), "ply", std::fs::read(&scan).unwrap()).await;
        last = code;
        if code != 201 {
            assert_eq!((code, v["error"]["code"].as_str()), (507, Some("quota_exceeded")), "{v}");
            break;
        }
        wait_for(&c, &s.url, &format!("/v1/scans/{}", v["id"].as_str().unwrap()), Some("kc"), &["preparing"]).await;
    }
    assert_eq!(last, 507, "the quota was reached within 10 uploads");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_full_disk_gives_507_and_preparation_resumes_when_space_returns() {
    if !Command::new("id").arg("-u").output().is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "0") {
        eprintln!("SKIPPED: mounting a tmpfs needs root (CI runs as root)");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let mnt = dir.path().join("small");
    std::fs::create_dir_all(&mnt).unwrap();
    let mount = |opts: &str| Command::new("mount").args(["-t", "tmpfs", "-o", opts, "tmpfs"]).arg(&mnt).status().unwrap().success();
    assert!(mount("size=6m"), "mount tmpfs");
    struct Unmount(std::path::PathBuf);
    impl Drop for Unmount {
        fn drop(&mut self) {
            let _ = Command::new("umount").arg("-l").arg(&self.0).status();
        }
    }
    let _guard = Unmount(mnt.clone());
    let data = mnt.join("data");
    let db = dir.path().join("db.sqlite");
    let s = spawn_app(&data, &[("BRIDGESEG_DATABASE", db.to_str().unwrap())]).await;
    let c = client();
    // An upload larger than the disk: 507, nothing left behind.
    let (code, v) = upload_as(&c, &s.url, None, "ply", vec![b'p'; 8 << 20]).await;
    assert_eq!((code, v["error"]["code"].as_str()), (507, Some("insufficient_storage")), "{v}");
    assert!(!v["error"]["message"].as_str().unwrap().contains('/'), "no server paths: {v}");
    assert_eq!(std::fs::read_dir(data.join("uploads")).unwrap().count(), 0);
    // A scan that fits but whose views do not: it waits (preparing, no error) and leaves no
    // temporary files; with space back, it becomes ready.
    let scan = synth(dir.path(), 60_000);
    let (code, v) = upload(&c, &s.url, None, std::fs::read(&scan).unwrap()).await;
    assert_eq!(code, 201, "{v}");
    let id = v["id"].as_str().unwrap().to_string();
    tokio::time::sleep(Duration::from_secs(4)).await;
    let (_, v) = json(c.get(format!("{}/v1/scans/{id}", s.url)).send().await.unwrap()).await;
    assert_eq!((v["status"].as_str(), v["error"].is_null()), (Some("preparing"), true), "{v}");
    let leftovers: Vec<_> =
        std::fs::read_dir(data.join("scans").join(&id)).unwrap().flatten().map(|e| e.file_name()).filter(|n| n.to_string_lossy().contains("tmp")).collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    assert!(Command::new("mount").args(["-o", "remount,size=256m"]).arg(&mnt).status().unwrap().success());
    let v = wait_for(&c, &s.url, &format!("/v1/scans/{id}"), None, &["preparing"]).await;
    assert_eq!(v["status"], "ready", "{v}");
    drop(s);
}

#[test]
fn the_task_protocol_reports_what_the_pipeline_says() {
    // run-task is the hidden entry point the server starts; a bad spec is a clear error.
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("spec.json");
    std::fs::write(&spec, "{}").unwrap();
    let out = Command::new(BIN).args(["run-task"]).arg(&spec).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("invalid task spec"), "{}", String::from_utf8_lossy(&out.stderr));
}

//! The HTTP service end to end: in-process (`Application::build` on port 0) where a test does not
//! need the process, the real binary where it kills or signals it; a real HTTP client.

mod helpers;

use std::process::Command;
use std::time::{Duration, Instant};

use helpers::*;
use serde_json::Value;

#[tokio::test(flavor = "multi_thread")]
async fn full_flow_gives_the_labels_of_the_cli_and_every_documented_route_is_routed() {
    let dir = tempfile::tempdir().unwrap();
    let s = start(&dir.path().join("data"), &[]);
    let c = client();
    let scan = synth(dir.path(), 60_000);
    let (scan_id, prompt) = ready_scan(&c, &s, &scan, None).await;
    let (code, views) = json(c.get(format!("{}/v1/scans/{scan_id}/views", s.url)).send().await.unwrap()).await;
    assert_eq!(code, 200);
    assert!(views["views"].as_array().unwrap().len() >= 3);
    let img = c.get(format!("{}/v1/scans/{scan_id}/views/0/image.png", s.url)).send().await.unwrap();
    assert_eq!(img.headers()["content-type"], "image/png");

    let (code, job) = json(c.post(format!("{}/v1/jobs", s.url)).multipart(job_form(&scan_id, prompt.clone())).send().await.unwrap()).await;
    assert_eq!(code, 202, "{job}");
    let id = job["id"].as_str().unwrap();
    let done = wait_for(&c, &s.url, &format!("/v1/jobs/{id}"), None, &["queued", "running"]).await;
    assert_eq!(done["status"], "succeeded", "{done}");
    assert!(done["timings"]["inference_2d"].as_f64().unwrap() > 0.0 && done["timings"]["segmenter_setup"].as_f64().unwrap() > 0.0, "{done}");
    let ply = c.get(format!("{}/v1/jobs/{id}/result.ply", s.url)).send().await.unwrap().bytes().await.unwrap();
    let served = labels_of(&ply);
    // A broken download resumes with a byte range.
    for (range, want) in [("bytes=100-199", &ply[100..200]), ("bytes=1000-", &ply[1000..]), ("bytes=-64", &ply[ply.len() - 64..])] {
        let r = c.get(format!("{}/v1/jobs/{id}/result.ply", s.url)).header("Range", range).send().await.unwrap();
        assert_eq!(r.status(), 206, "{range}");
        let cr = r.headers()["content-range"].to_str().unwrap().to_string();
        assert!(cr.starts_with("bytes ") && cr.ends_with(&format!("/{}", ply.len())), "{cr}");
        assert_eq!(r.bytes().await.unwrap(), want, "{range}");
    }
    let r = c.get(format!("{}/v1/jobs/{id}/result.ply", s.url)).header("Range", format!("bytes={}-", ply.len())).send().await.unwrap();
    assert_eq!((r.status().as_u16(), r.headers()["content-range"].to_str().unwrap()), (416, format!("bytes */{}", ply.len()).as_str()));
    let r = c.get(format!("{}/v1/jobs/{id}/result.ply", s.url)).header("Range", "lines=1-2").send().await.unwrap();
    assert_eq!(r.status(), 400);

    // The same input through the CLI.
    std::fs::write(dir.path().join("prompt.png"), &prompt).unwrap();
    let out = Command::new(BIN)
        .current_dir(dir.path())
        .args(["--quiet", "segment"])
        .arg(&scan)
        .args(["--prompt", "prompt.png", "--out", "cli.ply"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(served, labels_of(&std::fs::read(dir.path().join("cli.ply")).unwrap()), "service and CLI disagree");

    for ext in ["las", "laz"] {
        let r = c.get(format!("{}/v1/jobs/{id}/result.{ext}", s.url)).send().await.unwrap();
        assert_eq!(r.status(), 200);
        assert!(r.bytes().await.unwrap().starts_with(b"LASF"));
    }
    let m = c.get(format!("{}/v1/jobs/{id}/views/1/mask.png", s.url)).send().await.unwrap();
    assert_eq!(m.status(), 200);
    let (_, inv) = json(c.get(format!("{}/v1/jobs/{id}/summary", s.url)).send().await.unwrap()).await;
    let deck = inv["classes"].as_array().unwrap().iter().find(|c| c["name"] == "deck").expect("deck in the inventory").clone();
    assert!(deck["dimensions"]["length"].as_f64().unwrap() > 20.0, "{deck}");
    // The instance inventory: the same as the CLI's for the same labels, and its exports.
    let (_, by_instance) = json(c.get(format!("{}/v1/jobs/{id}/inventory", s.url)).send().await.unwrap()).await;
    assert_eq!(by_instance, inv);
    let cli_inv: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.path().join("cli.inventory.json")).unwrap()).unwrap();
    let ids = |v: &serde_json::Value| v["instances"].as_array().unwrap().iter().map(|i| i["id"].as_str().unwrap().to_string()).collect::<Vec<_>>();
    assert_eq!(ids(&inv), ids(&cli_inv));
    assert!(ids(&inv).iter().any(|i| i == "S1") && !inv["pier_lines"].as_array().unwrap().is_empty(), "{:?}", ids(&inv));
    let r = c.get(format!("{}/v1/jobs/{id}/inventory.ifc", s.url)).send().await.unwrap();
    assert_eq!(r.headers()["content-type"], "application/x-step");
    let ifc = r.text().await.unwrap();
    assert!(ifc.starts_with("ISO-10303-21;") && ifc.contains("FILE_SCHEMA(('IFC4X3_ADD2'))") && ifc.contains("IFCBRIDGE("), "{}", &ifc[..200.min(ifc.len())]);
    let (status, gj) = json(c.get(format!("{}/v1/jobs/{id}/inventory.geojson", s.url)).send().await.unwrap()).await;
    assert_eq!(status, 200);
    assert_eq!(gj["features"].as_array().unwrap().len(), ids(&inv).len());
    let (_, list) = json(c.get(format!("{}/v1/jobs?status=succeeded&scan_id={scan_id}", s.url)).send().await.unwrap()).await;
    assert_eq!(list["items"].as_array().unwrap().len(), 1);
    let metrics = c.get(format!("{}/metrics", s.url)).send().await.unwrap().text().await.unwrap();
    assert!(metrics.contains("bridgeseg_jobs{status=\"succeeded\"} 1"), "{metrics}");
    assert_eq!(c.get(format!("{}/readyz", s.url)).send().await.unwrap().status(), 200);

    // Every route of openapi.json reaches a handler (not the fallback, not 405).
    let (_, doc) = json(c.get(format!("{}/openapi.json", s.url)).send().await.unwrap()).await;
    for (path, item) in doc["paths"].as_object().unwrap() {
        for method in item.as_object().unwrap().keys().filter(|m| ["get", "post", "delete"].contains(&m.as_str())) {
            let p = path.replace("{id}", "00000000-0000-4000-8000-000000000000").replace("{k}", "0");
            let rq = c.request(method.to_uppercase().parse().unwrap(), format!("{}{p}", s.url));
            let r = rq.send().await.unwrap();
            let status = r.status().as_u16();
            let body = r.text().await.unwrap();
            assert!(status != 405 && !body.contains("no such route"), "{method} {path}: {status} {body}");
        }
    }
    // Deleting the scan removes its jobs and files.
    assert_eq!(c.delete(format!("{}/v1/scans/{scan_id}", s.url)).send().await.unwrap().status(), 204);
    assert_eq!(c.get(format!("{}/v1/jobs/{id}", s.url)).send().await.unwrap().status(), 404);
    assert!(!s.data.join(format!("scans/{scan_id}")).exists());
}

#[tokio::test(flavor = "multi_thread")]
async fn a_job_reports_what_its_prompt_annotates() {
    let dir = tempfile::tempdir().unwrap();
    let s = spawn_app(&dir.path().join("data"), &[]).await;
    let c = client();
    let (scan_id, prompt) = ready_scan(&c, &s, &synth(dir.path(), 20_000), None).await;
    let form = job_form(&scan_id, prompt).text("classes", "deck,parapet,pier,pier_cap,light");
    let (code, j) = json(c.post(format!("{}/v1/jobs", s.url)).multipart(form).send().await.unwrap()).await;
    assert_eq!(code, 202, "{j}");
    assert_eq!(j["prompt"]["missing"], serde_json::json!(["light"]), "{j}");
    assert!(j["prompt"]["warnings"][0].as_str().unwrap().contains("light"), "{j}");
    let v = wait_for(&c, &s.url, &format!("/v1/jobs/{}", j["id"].as_str().unwrap()), None, &["queued", "running"]).await;
    assert_eq!(v["status"], "succeeded", "{v}");
    assert_eq!(v["summary"]["prompt"]["missing"], serde_json::json!(["light"]), "the job's JSON keeps the report: {v}");
    assert_eq!(v["prompt_view"], 0, "{v}");

    // The prompt may annotate another view: checked against that view, reported, used.
    let npy = c.get(format!("{}/v1/scans/{scan_id}/views/1/index.npy", s.url)).send().await.unwrap().bytes().await.unwrap();
    let prompt1 = oracle_prompt(&dir.path().join("scan_20000.ply"), &npy);
    let (code, j) =
        json(c.post(format!("{}/v1/jobs", s.url)).multipart(job_form(&scan_id, prompt1.clone()).text("prompt_view", "1")).send().await.unwrap()).await;
    assert_eq!(code, 202, "{j}");
    let v = wait_for(&c, &s.url, &format!("/v1/jobs/{}", j["id"].as_str().unwrap()), None, &["queued", "running"]).await;
    assert_eq!((v["status"].as_str(), v["prompt_view"].as_i64()), (Some("succeeded"), Some(1)), "{v}");
    assert_eq!(v["summary"]["prompt_views"], serde_json::json!([1]), "{v}");
    for (view, want) in [("99", "prompt_view 99 does not exist"), ("one", "prompt_view must be a view number")] {
        let (code, e) =
            json(c.post(format!("{}/v1/jobs", s.url)).multipart(job_form(&scan_id, prompt1.clone()).text("prompt_view", view)).send().await.unwrap()).await;
        assert_eq!((code, e["error"]["code"].as_str()), (400, Some("invalid_prompt")), "{e}");
        assert!(e["error"]["message"].as_str().unwrap().contains(want), "{e}");
    }

    // Several prompts (the web page's "correct and rerun"): each checked against its view,
    // reported together, stored, used; the same pipeline as the CLI's --prompt-view.
    let npy0 = c.get(format!("{}/v1/scans/{scan_id}/views/0/index.npy", s.url)).send().await.unwrap().bytes().await.unwrap();
    let prompt0 = oracle_prompt(&dir.path().join("scan_20000.ply"), &npy0);
    let two = |views: &[&str]| {
        let mut f = reqwest::multipart::Form::new().text("scan_id", scan_id.clone());
        for (k, v) in views.iter().enumerate() {
            let png = if k == 0 { prompt0.clone() } else { prompt1.clone() };
            f = f.part("prompt", reqwest::multipart::Part::bytes(png).file_name("p.png")).text("prompt_view", v.to_string());
        }
        f
    };
    let (code, j) = json(c.post(format!("{}/v1/jobs", s.url)).multipart(two(&["0", "1"])).send().await.unwrap()).await;
    assert_eq!(code, 202, "{j}");
    let v = wait_for(&c, &s.url, &format!("/v1/jobs/{}", j["id"].as_str().unwrap()), None, &["queued", "running"]).await;
    assert_eq!(v["status"], "succeeded", "{v}");
    assert_eq!((v["prompt_view"].clone(), v["prompt_views"].clone()), (serde_json::json!(0), serde_json::json!([0, 1])), "{v}");
    assert_eq!(v["summary"]["prompt_views"], serde_json::json!([0, 1]), "{v}");
    let (code, e) = json(c.post(format!("{}/v1/jobs", s.url)).multipart(two(&["1", "1"])).send().await.unwrap()).await;
    assert_eq!((code, e["error"]["code"].as_str()), (400, Some("invalid_prompt")), "{e}");
    assert!(e["error"]["message"].as_str().unwrap().contains("two prompts annotate view 1"), "{e}");
    // A second prompt without its view number is ambiguous.
    let form = job_form(&scan_id, prompt0.clone()).part("prompt", reqwest::multipart::Part::bytes(prompt1.clone()).file_name("p.png"));
    let (code, e) = json(c.post(format!("{}/v1/jobs", s.url)).multipart(form).send().await.unwrap()).await;
    assert_eq!((code, e["error"]["code"].as_str()), (400, Some("invalid_prompt")), "{e}");
    assert!(e["error"]["message"].as_str().unwrap().contains("2 prompt fields but 0 prompt_view fields"), "{e}");
    // The second prompt is checked against its own view: view 0's mask as view 1's is refused
    // only when it does not fit; a wrong-sized one names its view.
    let small = png_gray(8, 8, &[1; 64]);
    let form = two(&["0"]).part("prompt", reqwest::multipart::Part::bytes(small).file_name("p.png")).text("prompt_view", "1");
    let (code, e) = json(c.post(format!("{}/v1/jobs", s.url)).multipart(form).send().await.unwrap()).await;
    assert_eq!((code, e["error"]["code"].as_str()), (400, Some("invalid_prompt")), "{e}");
    assert!(e["error"]["message"].as_str().unwrap().contains("view 1 is"), "{e}");
}

#[tokio::test(flavor = "multi_thread")]
async fn the_web_page_its_fill_tool_and_its_preview_are_served() {
    let dir = tempfile::tempdir().unwrap();
    let s = spawn_app(&dir.path().join("data"), &[]).await;
    let c = client();
    // The page with the label table filled in, its files, no CDN.
    let page = c.get(format!("{}/", s.url)).send().await.unwrap();
    assert_eq!(page.headers()["content-type"], "text/html; charset=utf-8");
    let html = page.text().await.unwrap();
    assert!(html.contains(r#"{"color":[0,158,115],"id":4,"name":"pier_cap"}"#) && !html.contains("__LABELS__"), "{html}");
    assert!(!html.contains("http://") && !html.contains("https://"), "the page loads nothing from elsewhere");
    for (f, ct) in [("app.js", "text/javascript; charset=utf-8"), ("viewer.js", "text/javascript; charset=utf-8"), ("app.css", "text/css; charset=utf-8")] {
        let r = c.get(format!("{}/assets/{f}", s.url)).send().await.unwrap();
        assert_eq!((r.status().as_u16(), r.headers()["content-type"].to_str().unwrap()), (200, ct));
    }
    assert_eq!(c.get(format!("{}/assets/../Cargo.toml", s.url)).send().await.unwrap().status(), 404);

    // A named upload reports its preparation.
    let scan = synth(dir.path(), 100_000);
    let r = c.post(format!("{}/v1/scans?format=ply&name=my%20bridge.ply", s.url)).body(std::fs::read(&scan).unwrap()).send().await.unwrap();
    let (code, up) = json(r).await;
    assert_eq!(code, 201, "{up}");
    let scan_id = up["id"].as_str().unwrap().to_string();
    let v = wait_for(&c, &s.url, &format!("/v1/scans/{scan_id}"), None, &["preparing"]).await;
    assert_eq!((v["status"].as_str(), v["name"].as_str(), v["progress"].as_f64()), (Some("ready"), Some("my bridge.ply"), Some(1.0)), "{v}");
    let r = c.post(format!("{}/v1/scans?name={}", s.url, "x".repeat(201))).body(vec![1u8; 10]).send().await.unwrap();
    assert_eq!(r.status(), 400);

    // Fill: the surface under a pixel with a point, nothing under an empty one, 400 outside.
    let npy = c.get(format!("{}/v1/scans/{scan_id}/views/0/index.npy", s.url)).send().await.unwrap().bytes().await.unwrap();
    let (h, w, index) = bridgeseg::imageio::decode_npy_i32(&npy).unwrap();
    let labels = pipeline::io::read_file(std::fs::File::open(&scan).unwrap(), Some("s.ply"), &Default::default()).unwrap().labels_from("label").unwrap();
    // The first deck pixel with the most deck pixels within 12 px (a road pixel: the deck's
    // fascia is a thin band, and coplanar with the parapet's outer face).
    let is_deck = |i: usize| index[i] >= 0 && labels[index[i] as usize] == pipeline::labels::DECK;
    let seed = (0..index.len())
        .filter(|&i| is_deck(i))
        .min_by_key(|&i| {
            let (x, y) = ((i % w as usize) as i64, (i / w as usize) as i64);
            let n = (-12..=12)
                .flat_map(|dy| (-12..=12).map(move |dx| (x + dx, y + dy)))
                .filter(|&(x, y)| x >= 0 && y >= 0 && x < w as i64 && y < h as i64 && is_deck((y * w as i64 + x) as usize))
                .count();
            (std::cmp::Reverse(n), i)
        })
        .unwrap();
    let (x, y) = (seed % w as usize, seed / w as usize);
    let r = c.get(format!("{}/v1/scans/{scan_id}/views/0/fill?x={x}&y={y}", s.url)).send().await.unwrap();
    assert_eq!(r.status(), 200);
    let count: usize = r.headers()["x-fill-pixels"].to_str().unwrap().parse().unwrap();
    let img = bridgeseg::imageio::decode_png(&r.bytes().await.unwrap()).unwrap();
    assert_eq!((img.width, img.height, img.channels), (w, h, 1));
    let inside: Vec<usize> = (0..img.data.len()).filter(|&i| img.data[i] == 255).collect();
    assert_eq!(inside.len(), count);
    let deck_share = inside.iter().filter(|&&i| is_deck(i)).count() as f64 / count as f64;
    assert!(count > 500 && deck_share > 0.9, "a click on the road at ({x}, {y}) fills the road: {count} px, {:.0} % deck", 100.0 * deck_share);
    let empty = index.iter().position(|&i| i < 0).unwrap();
    let r = c.get(format!("{}/v1/scans/{scan_id}/views/0/fill?x={}&y={}", s.url, empty % w as usize, empty / w as usize)).send().await.unwrap();
    assert_eq!(r.headers()["x-fill-pixels"], "0");
    for q in [format!("x={w}&y=0"), "x=1".to_string(), "x=-1&y=2".to_string()] {
        let (code, e) = json(c.get(format!("{}/v1/scans/{scan_id}/views/0/fill?{q}", s.url)).send().await.unwrap()).await;
        assert_eq!((code, e["error"]["code"].as_str()), (400, Some("invalid_request")), "{q}: {e}");
    }

    // The preview: every point (fewer than its limit), with the result's labels.
    let prompt = oracle_prompt(&scan, &npy);
    let (_, j) = json(c.post(format!("{}/v1/jobs", s.url)).multipart(job_form(&scan_id, prompt)).send().await.unwrap()).await;
    let id = j["id"].as_str().unwrap();
    let v = wait_for(&c, &s.url, &format!("/v1/jobs/{id}"), None, &["queued", "running"]).await;
    assert_eq!(v["status"], "succeeded", "{v}");
    let ply = c.get(format!("{}/v1/jobs/{id}/result.ply", s.url)).send().await.unwrap().bytes().await.unwrap();
    let result = labels_of(&ply);
    let r = c.get(format!("{}/v1/jobs/{id}/preview.bin", s.url)).send().await.unwrap();
    assert_eq!(r.headers()["content-type"], "application/octet-stream");
    let b = r.bytes().await.unwrap();
    let u32_at = |o: usize| u32::from_le_bytes(b[o..o + 4].try_into().unwrap()) as usize;
    let n = u32_at(8);
    assert_eq!((&b[..4], u32_at(4), n, u32_at(12), u32_at(16)), (&b"BSPV"[..], 1, result.len(), result.len(), 1));
    assert_eq!(b.len(), 48 + 16 * n);
    // In its shuffled order: the same labels, as many of each.
    let histogram = |ids: &[u8]| {
        ids.iter().fold([0usize; 256], |mut h, &c| {
            h[c as usize] += 1;
            h
        })
    };
    assert_eq!(histogram(&b[48 + 12 * n..48 + 13 * n]), histogram(&pipeline::labels::Label::ids(&result)));
}

#[tokio::test(flavor = "multi_thread")]
async fn idempotency_keys_and_cancellation() {
    let dir = tempfile::tempdir().unwrap();
    let s = spawn_app(&dir.path().join("data"), &[]).await;
    let c = client();
    let scan = synth(dir.path(), 200_000);
    let (scan_id, prompt) = ready_scan(&c, &s, &scan, None).await;
    let post = |key: &'static str| c.post(format!("{}/v1/jobs", s.url)).header("Idempotency-Key", key).multipart(job_form(&scan_id, prompt.clone())).send();
    let (c1, a) = json(post("retry-1").await.unwrap()).await;
    let (c2, b) = json(post("retry-1").await.unwrap()).await;
    assert_eq!((c1, c2), (202, 200));
    assert_eq!(a["id"], b["id"], "same key, same job");
    let (_, other) = json(post("retry-2").await.unwrap()).await;
    assert_ne!(other["id"], a["id"]);
    // Cancel the first while it runs (or before), and the second while queued.
    for j in [&a, &other] {
        let id = j["id"].as_str().unwrap();
        let (code, v) = json(c.post(format!("{}/v1/jobs/{id}/cancel", s.url)).send().await.unwrap()).await;
        assert_eq!(code, 202, "{v}");
        let v = wait_for(&c, &s.url, &format!("/v1/jobs/{id}"), None, &["queued", "running"]).await;
        assert_eq!(v["status"], "cancelled", "{v}");
        let (code, v) = json(c.post(format!("{}/v1/jobs/{id}/cancel", s.url)).send().await.unwrap()).await;
        assert_eq!((code, v["error"]["code"].as_str()), (409, Some("job_finished")));
        let (code, _) = json(c.get(format!("{}/v1/jobs/{id}/result.ply", s.url)).send().await.unwrap()).await;
        assert_eq!(code, 409);
    }
    // The queue still works after cancellations.
    let (_, j) = json(post("retry-3").await.unwrap()).await;
    let v = wait_for(&c, &s.url, &format!("/v1/jobs/{}", j["id"].as_str().unwrap()), None, &["queued", "running"]).await;
    assert_eq!(v["status"], "succeeded", "{v}");
}

#[tokio::test(flavor = "multi_thread")]
async fn api_keys_separate_tenants() {
    let dir = tempfile::tempdir().unwrap();
    let hashed = format!("sha256:{}", sha256_hex(b"key-two"));
    let keys = format!("key-one,{hashed}");
    let s = start(&dir.path().join("data"), &[("BRIDGESEG_API_KEYS", &keys)]);
    let c = client();
    let (code, v) = upload(&c, &s.url, None, b"ply".to_vec()).await;
    assert_eq!((code, v["error"]["code"].as_str()), (401, Some("unauthorized")));
    let (code, _) = upload(&c, &s.url, Some("wrong"), b"ply".to_vec()).await;
    assert_eq!(code, 401);
    let scan = synth(dir.path(), 30_000);
    let (code, v) = upload(&c, &s.url, Some("key-one"), std::fs::read(&scan).unwrap()).await;
    assert_eq!(code, 201, "{v}");
    let id = v["id"].as_str().unwrap();
    let get = |k: &'static str| c.get(format!("{}/v1/scans/{id}", s.url)).bearer_auth(k).send();
    assert_eq!(get("key-one").await.unwrap().status(), 200);
    assert_eq!(get("key-two").await.unwrap().status(), 404, "another tenant's scan is not found");
    let (_, list) = json(c.get(format!("{}/v1/scans", s.url)).bearer_auth("key-two").send().await.unwrap()).await;
    assert_eq!(list["total"], 0);
    // Health endpoints need no key.
    assert_eq!(c.get(format!("{}/healthz", s.url)).send().await.unwrap().status(), 200);
    // A public address without keys is refused.
    let out = Command::new(BIN).args(["serve", "--bind", "0.0.0.0:0", "--data-dir"]).arg(dir.path().join("d2")).output().unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--insecure"));
}

fn sha256_hex(b: &[u8]) -> String {
    use sha2::Digest;
    hex::encode(sha2::Sha256::digest(b))
}

#[tokio::test(flavor = "multi_thread")]
async fn bad_input_gets_4xx_json_and_the_server_keeps_serving() {
    let dir = tempfile::tempdir().unwrap();
    let s = spawn_app(&dir.path().join("data"), &[("BRIDGESEG_MAX_UPLOAD_BYTES", "3000000")]).await;
    let c = client();
    let scan = synth(dir.path(), 60_000);
    let bytes = std::fs::read(&scan).unwrap();
    // Truncated PLY: accepted, then the scan fails with a reason.
    let (code, v) = upload(&c, &s.url, None, bytes[..bytes.len() / 2].to_vec()).await;
    assert_eq!(code, 201);
    let v = wait_for(&c, &s.url, &format!("/v1/scans/{}", v["id"].as_str().unwrap()), None, &["preparing"]).await;
    assert_eq!((v["status"].as_str(), v["error"]["code"].as_str()), (Some("failed"), Some("invalid_scan")), "{v}");
    // 10^12 declared points: refused at once.
    let huge =
        b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000000\nproperty float x\nproperty float y\nproperty float z\nend_header\n".to_vec();
    let (code, v) = upload(&c, &s.url, None, huge).await;
    assert_eq!((code, v["error"]["code"].as_str()), (413, Some("too_many_points")), "{v}");
    // Oversized body: refused from its Content-Length, before the body is sent (a client
    // that keeps sending after the answer sees the connection close).
    {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let mut tcp = tokio::net::TcpStream::connect(s.url.strip_prefix("http://").unwrap()).await.unwrap();
        tcp.write_all(b"POST /v1/scans HTTP/1.1\r\nHost: x\r\nContent-Length: 3500000\r\n\r\n").await.unwrap();
        let mut buf = vec![0u8; 4096];
        let n = tcp.read(&mut buf).await.unwrap();
        let text = String::from_utf8_lossy(&buf[..n]);
        assert!(text.starts_with("HTTP/1.1 413") && text.contains("upload_too_large"), "{text}");
    }
    // Masks.
    let (scan_id, prompt) = ready_scan(&c, &s, &scan, None).await;
    let post = |form: reqwest::multipart::Form| c.post(format!("{}/v1/jobs", s.url)).multipart(form).send();
    let (code, v) = json(post(job_form(&scan_id, png_gray(10, 10, &[1; 100]))).await.unwrap()).await;
    assert_eq!((code, v["error"]["code"].as_str()), (400, Some("invalid_prompt")), "{v}");
    assert!(v["error"]["message"].as_str().unwrap().contains("10x10"), "{v}");
    let (code, v) = json(post(job_form(&scan_id, b"GIF89a not a png".to_vec())).await.unwrap()).await;
    assert_eq!((code, v["error"]["code"].as_str()), (400, Some("invalid_prompt")), "{v}");
    let (code, v) = json(post(job_form(&scan_id, prompt.clone()).text("classes", "deck,bogus")).await.unwrap()).await;
    assert_eq!((code, v["error"]["code"].as_str()), (400, Some("unknown_class")), "{v}");
    let (code, v) = json(post(job_form(&scan_id, prompt.clone()).text("classes", "deck")).await.unwrap()).await;
    assert_eq!((code, v["error"]["code"].as_str()), (400, Some("invalid_prompt")), "a prompt using classes outside --classes: {v}");
    let (code, v) = json(post(job_form(&scan_id, prompt.clone()).text("params", "{\"vote\": {\"propagate_k\": 0}}")).await.unwrap()).await;
    assert_eq!((code, v["error"]["code"].as_str()), (400, Some("invalid_params")), "{v}");
    let (code, v) = json(post(job_form(&scan_id, prompt.clone()).text("params", "{\"callback_url\": \"http://169.254.169.254/\"}")).await.unwrap()).await;
    assert_eq!((code, v["error"]["code"].as_str()), (400, Some("callback_not_allowed")), "{v}");
    let (code, v) = json(c.get(format!("{}/v1/scans/not-a-uuid", s.url)).send().await.unwrap()).await;
    assert_eq!((code, v["error"]["code"].as_str()), (400, Some("invalid_id")));
    assert_eq!(c.get(format!("{}/healthz", s.url)).send().await.unwrap().status(), 200);
}

#[tokio::test(flavor = "multi_thread")]
async fn a_job_survives_kill_9_of_the_server() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let c = client();
    let scan = synth(dir.path(), 400_000);
    let (job_id, finished_before) = {
        let mut s = start(&data, &[]);
        let (scan_id, prompt) = ready_scan(&c, &s, &scan, None).await;
        // One job that finishes, then one that is killed mid-run.
        let (_, j1) = json(c.post(format!("{}/v1/jobs", s.url)).multipart(job_form(&scan_id, prompt.clone())).send().await.unwrap()).await;
        let j1 = j1["id"].as_str().unwrap().to_string();
        let v = wait_for(&c, &s.url, &format!("/v1/jobs/{j1}"), None, &["queued", "running"]).await;
        assert_eq!(v["status"], "succeeded");
        let (_, j2) = json(c.post(format!("{}/v1/jobs", s.url)).multipart(job_form(&scan_id, prompt)).send().await.unwrap()).await;
        let j2 = j2["id"].as_str().unwrap().to_string();
        wait_for(&c, &s.url, &format!("/v1/jobs/{j2}"), None, &["queued"]).await;
        tokio::time::sleep(Duration::from_millis(700)).await;
        s.child.kill().unwrap(); // SIGKILL
        s.child.wait().unwrap();
        (j2, j1)
    };
    let s = start(&data, &[]);
    let v = wait_for(&c, &s.url, &format!("/v1/jobs/{job_id}"), None, &["queued", "running"]).await;
    assert_eq!(v["status"], "succeeded", "{v}");
    // The interrupted attempt was given back and counted as an interruption.
    assert_eq!((v["attempts"].as_i64(), v["interruptions"].as_i64()), (Some(1), Some(1)), "{v}");
    let r = c.get(format!("{}/v1/jobs/{finished_before}/result.ply", s.url)).send().await.unwrap();
    assert_eq!(r.status(), 200, "results of before the crash stay readable");
    assert_eq!(
        labels_of(&r.bytes().await.unwrap()).len(),
        labels_of(&c.get(format!("{}/v1/jobs/{job_id}/result.ply", s.url)).send().await.unwrap().bytes().await.unwrap()).len()
    );
}

#[tokio::test(flavor = "multi_thread")]
async fn parallel_uploads_and_polls_while_a_job_runs() {
    let dir = tempfile::tempdir().unwrap();
    let s = spawn_app(
        &dir.path().join("data"),
        &[("BRIDGESEG_MAX_CONCURRENT_UPLOADS", "32"), ("BRIDGESEG_TENANT_MAX_UPLOADS", "32"), ("BRIDGESEG_TENANT_MAX_PREPARING", "32")],
    )
    .await;
    let c = client();
    let scan = synth(dir.path(), 200_000);
    let (scan_id, prompt) = ready_scan(&c, &s, &scan, None).await;
    let (_, j) = json(c.post(format!("{}/v1/jobs", s.url)).multipart(job_form(&scan_id, prompt)).send().await.unwrap()).await;
    let job = j["id"].as_str().unwrap().to_string();
    let small = std::fs::read(synth(dir.path(), 5_000)).unwrap();
    let mut tasks = Vec::new();
    for _ in 0..20 {
        let (c, url, body, job) = (c.clone(), s.url.clone(), small.clone(), job.clone());
        tasks.push(tokio::spawn(async move {
            let (code, v) = upload(&c, &url, None, body).await;
            assert_eq!(code, 201, "{v}");
            let (code, v) = json(c.get(format!("{url}/v1/jobs/{job}")).send().await.unwrap()).await;
            assert_eq!(code, 200, "{v}");
        }));
    }
    for t in tasks {
        t.await.unwrap();
    }
    let v = wait_for(&c, &s.url, &format!("/v1/jobs/{job}"), None, &["queued", "running"]).await;
    assert_eq!(v["status"], "succeeded", "{v}");
}

#[tokio::test(flavor = "multi_thread")]
async fn webhooks_are_signed_and_sigterm_requeues_a_running_job() {
    use hmac::Mac;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    // A receiver that records one request.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let got = std::thread::spawn(move || {
        use std::io::{Read, Write};
        let (mut s, _) = listener.accept().unwrap();
        let mut buf = Vec::new();
        let mut chunk = [0u8; 4096];
        // The head, then Content-Length bytes of body.
        let complete = |buf: &[u8]| {
            let text = String::from_utf8_lossy(buf);
            text.split_once("\r\n\r\n").is_some_and(|(head, body)| {
                let len = head
                    .lines()
                    .find_map(|l| l.split_once(": ").filter(|(k, _)| k.eq_ignore_ascii_case("content-length")).and_then(|(_, v)| v.trim().parse().ok()));
                len.is_some_and(|n: usize| body.len() >= n)
            })
        };
        while !complete(&buf) {
            let n = s.read(&mut chunk).unwrap();
            if n == 0 {
                break;
            }
            buf.extend_from_slice(&chunk[..n]);
        }
        s.write_all(b"HTTP/1.1 204 No Content\r\nContent-Length: 0\r\n\r\n").unwrap();
        String::from_utf8(buf).unwrap()
    });
    let port_text = port.to_string();
    let env = [
        ("BRIDGESEG_WEBHOOK_HOSTS", "127.0.0.1"),
        ("BRIDGESEG_WEBHOOK_PORTS", port_text.as_str()),
        ("BRIDGESEG_WEBHOOK_SECRET", "s3cret"),
        ("BRIDGESEG_SHUTDOWN_GRACE_SECS", "0"),
    ];
    let c = client();
    let scan = synth(dir.path(), 400_000);
    let mut s = start(&data, &env);
    let (scan_id, prompt) = ready_scan(&c, &s, &scan, None).await;
    let params = format!("{{\"callback_url\": \"http://127.0.0.1:{port}/hook\"}}");
    let (code, j) = json(c.post(format!("{}/v1/jobs", s.url)).multipart(job_form(&scan_id, prompt).text("params", params)).send().await.unwrap()).await;
    assert_eq!(code, 202, "{j}");
    let id = j["id"].as_str().unwrap().to_string();
    wait_for(&c, &s.url, &format!("/v1/jobs/{id}"), None, &["queued"]).await;
    // SIGTERM mid-job: the server exits cleanly and the job goes back to the queue.
    let st = Command::new("kill").args(["-TERM", &s.child.id().to_string()]).status().unwrap();
    assert!(st.success());
    let t0 = Instant::now();
    let code = loop {
        if let Some(code) = s.child.try_wait().unwrap() {
            break code;
        }
        assert!(t0.elapsed() < Duration::from_secs(20), "the server did not exit after SIGTERM");
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(code.success(), "{code:?}");
    drop(s);
    let s = start(&data, &env);
    let v = wait_for(&c, &s.url, &format!("/v1/jobs/{id}"), None, &["queued", "running"]).await;
    assert_eq!(v["status"], "succeeded", "{v}");
    let req = tokio::task::spawn_blocking(move || got.join().unwrap()).await.unwrap();
    let (head, body) = req.split_once("\r\n\r\n").unwrap();
    assert!(head.starts_with("POST /hook HTTP/1.1"), "{head}");
    let header = |name: &str| head.lines().find_map(|l| l.split_once(": ").filter(|(k, _)| k.eq_ignore_ascii_case(name)).map(|(_, v)| v.to_string()));
    let sig = header("x-bridgeseg-signature").expect("signature header");
    let ts = header("x-bridgeseg-timestamp").expect("timestamp header");
    let mut mac = hmac::Hmac::<sha2::Sha256>::new_from_slice(b"s3cret").unwrap();
    mac.update(format!("{ts}.{body}").as_bytes());
    let sig = sig.strip_prefix("sha256=").expect("sha256= prefix");
    assert_eq!(sig, hex::encode(mac.finalize().into_bytes()));
    let v: Value = serde_json::from_str(body).unwrap();
    assert_eq!((v["id"].as_str(), v["status"].as_str()), (Some(id.as_str()), Some("succeeded")));
}

#[tokio::test(flavor = "multi_thread")]
async fn an_e57_scan_uploads_and_its_info_says_so() {
    let e57 = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/e57/bunnyFloat.e57");
    if !e57.exists() {
        eprintln!("SKIPPED: {} not found (CI has ../shared/data beside the clone)", e57.display());
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let s = spawn_app(&dir.path().join("data"), &[]).await;
    let c = client();
    let (code, v) = upload(&c, &s.url, None, std::fs::read(&e57).unwrap()).await;
    assert_eq!(code, 201, "{v}");
    let v = wait_for(&c, &s.url, &format!("/v1/scans/{}", v["id"].as_str().unwrap()), None, &["preparing"]).await;
    assert_eq!((v["status"].as_str(), v["points"].as_i64()), (Some("ready"), Some(30_571)), "{v}");
    assert_eq!(v["info"]["format"], "e57", "{v}");
}

//! The binary as a user runs it: synth -> info -> convert, and the errors a user sees.

use std::path::Path;
use std::process::{Command, Output};

use pipeline::cloud::AttrData;

fn bridgeseg(args: &[&str], dir: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bridgeseg")).args(args).current_dir(dir).output().expect("run bridgeseg")
}

fn ok(out: &Output, what: &str) -> String {
    assert!(out.status.success(), "{what} failed: {}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout.clone()).expect("utf-8 stdout")
}

fn info_json(file: &str, dir: &Path) -> serde_json::Value {
    serde_json::from_str(&ok(&bridgeseg(&["info", file, "--json"], dir), "info")).expect("info --json is JSON")
}

#[test]
fn synth_info_convert_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let out =
        ok(&bridgeseg(&["synth", "--kind", "beam", "--seed", "5", "--points", "40000", "--georef", "--clutter", "--out", "scan.ply", "--json"], d), "synth");
    let summary: serde_json::Value = serde_json::from_str(&out).unwrap();
    let n = summary["points"].as_u64().unwrap();
    assert!((30_000..50_000).contains(&n), "{n} points");

    let info = info_json("scan.ply", d);
    assert_eq!(info["points"].as_u64(), Some(n));
    assert_eq!(info["format"], "ply");
    assert_eq!(info["coordinate_type"], "f64", "georeferenced output uses doubles");
    let min = info["bounds"]["min"].as_array().unwrap();
    assert!(min[0].as_f64().unwrap().abs() > 1e5, "georeferenced x: {min:?}");
    let classes = info["classes"].as_object().unwrap();
    for c in ["other", "deck", "parapet", "pier", "pier_cap"] {
        assert!(classes.get(c).and_then(|v| v.as_u64()).unwrap_or(0) > 0, "class {c} missing: {classes:?}");
    }
    let total: u64 = classes.values().map(|v| v.as_u64().unwrap()).sum();
    assert_eq!(total, n);

    // PLY -> LAZ -> PLY keeps counts, classes (through the LAS code table) and bounds.
    ok(&bridgeseg(&["convert", "scan.ply", "scan.laz"], d), "convert to laz");
    let laz = info_json("scan.laz", d);
    assert_eq!(laz["format"], "laz");
    assert_eq!(laz["points"].as_u64(), Some(n));
    let las_classes = laz["las_classification"].as_object().expect("LAS classification counts");
    assert_eq!(las_classes.get("deck"), classes.get("deck"), "deck -> code 17 -> deck");
    assert_eq!(las_classes.get("pier_cap"), classes.get("pier_cap"));
    ok(&bridgeseg(&["convert", "scan.laz", "back.xyz"], d), "convert to xyz");
    let xyz = info_json("back.xyz", d);
    assert_eq!(xyz["points"].as_u64(), Some(n));
    for axis in 0..3 {
        let a = info["bounds"]["max"][axis].as_f64().unwrap();
        let b = xyz["bounds"]["max"][axis].as_f64().unwrap();
        assert!((a - b).abs() < 1e-3, "axis {axis}: {a} vs {b}");
    }
}

#[test]
fn text_info_is_readable() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("p.csv"), "x,y,z,label\n1,2,3,1\n4,5,6,3\n").unwrap();
    let out = ok(&bridgeseg(&["info", "p.csv"], dir.path()), "info");
    assert!(out.contains("points      2"), "{out}");
    assert!(out.contains("deck") && out.contains("pier"), "{out}");
}

#[test]
fn user_errors_exit_non_zero_with_a_message_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mut huge =
        b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000000\nproperty float x\nproperty float y\nproperty float z\nend_header\n".to_vec();
    huge.extend_from_slice(&[0u8; 16]);
    std::fs::write(d.join("huge.ply"), huge).unwrap();
    let mut short = b"ply\nformat binary_little_endian 1.0\nelement vertex 1000\nproperty float x\nproperty float y\nproperty float z\nend_header\n".to_vec();
    short.extend_from_slice(&[0u8; 30]);
    std::fs::write(d.join("short.ply"), short).unwrap();
    std::fs::write(d.join("bad.xyz"), "1 2 3\n4 5 six\n").unwrap();
    std::fs::write(d.join("image.png"), b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR\0\0").unwrap();

    for (args, want) in [
        (vec!["info", "huge.ply"], "declares 1000000000000 points"),
        (vec!["info", "short.ply"], "declares 1000 vertices but the body holds 2"),
        (vec!["info", "bad.xyz"], "line 2"),
        (vec!["info", "image.png"], "unsupported point-cloud format"),
        (vec!["info", "missing.ply"], "cannot open"),
        (vec!["convert", "short.ply", "out.ply"], "body holds 2"),
        (vec!["convert", "bad.xyz", "out.obj"], "unknown output extension"),
        (vec!["synth", "--points", "10", "--out", "s.ply"], "at least 100"),
        (vec!["synth", "--skew", "50", "--out", "s.ply"], "between -45 and 45"),
        (vec!["synth", "--kind", "suspension", "--skew", "10", "--out", "s.ply"], "shape beam bridges"),
        (vec!["synth", "--kind", "cable_stayed", "--abutment", "integral", "--out", "s.ply"], "shape beam bridges"),
        (vec!["synth", "--profile", "hilly", "--out", "s.ply"], "expected flat, grade, crest or sag"),
    ] {
        let out = bridgeseg(&args, d);
        assert!(!out.status.success(), "{args:?} should fail");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(want), "{args:?}: stderr {err:?} lacks {want:?}");
    }
    assert!(!d.join("out.ply").exists(), "failed convert left an output file");
    let leftovers: Vec<_> = std::fs::read_dir(d).unwrap().filter_map(|e| e.ok()).filter(|e| e.file_name().to_string_lossy().contains(".tmp-")).collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
}

#[test]
fn help_lists_subcommands_and_defaults() {
    let dir = tempfile::tempdir().unwrap();
    let top = ok(&bridgeseg(&["--help"], dir.path()), "help");
    for c in ["synth", "info", "convert"] {
        assert!(top.contains(c), "{top}");
    }
    let synth = ok(&bridgeseg(&["synth", "--help"], dir.path()), "synth help");
    assert!(synth.contains("[default: 1000000]") && synth.contains("[default: beam]"), "{synth}");
}

fn read_npy_i32(bytes: &[u8]) -> (usize, usize, Vec<i32>) {
    assert_eq!(&bytes[..6], b"\x93NUMPY");
    let hl = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let header = std::str::from_utf8(&bytes[10..10 + hl]).unwrap();
    assert!(header.contains("'descr': '<i4'"), "{header}");
    let shape = header.split("'shape': (").nth(1).unwrap().split(')').next().unwrap();
    let dims: Vec<usize> = shape.split(',').filter(|s| !s.trim().is_empty()).map(|s| s.trim().parse().unwrap()).collect();
    let data = bytes[10 + hl..].chunks_exact(4).map(|c| i32::from_le_bytes(c.try_into().unwrap())).collect();
    (dims[0], dims[1], data)
}

#[test]
fn views_are_deterministic_and_index_maps_match_the_cameras() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    ok(&bridgeseg(&["synth", "--seed", "4", "--points", "80000", "--georef", "--out", "scan.ply"], d), "synth");
    ok(&bridgeseg(&["views", "scan.ply", "--out", "a"], d), "views a");
    let out = ok(&bridgeseg(&["views", "scan.ply", "--out", "b", "--json"], d), "views b");
    let printed: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(printed["timings"]["visibility"].as_f64().is_some());
    let mut names: Vec<String> = std::fs::read_dir(d.join("a")).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().to_string()).collect();
    names.sort();
    assert!(
        names.contains(&"views.json".to_string())
            && names.contains(&"candidates.json".to_string())
            && names.contains(&"view_000.png".to_string())
            && names.contains(&"view_000_index.npy".to_string()),
        "{names:?}"
    );
    for n in &names {
        assert!(std::fs::read(d.join("a").join(n)).unwrap() == std::fs::read(d.join("b").join(n)).unwrap(), "{n} differs between two runs");
    }

    let views: serde_json::Value = serde_json::from_slice(&std::fs::read(d.join("a/views.json")).unwrap()).unwrap();
    let vs = views["views"].as_array().unwrap();
    assert!(vs.len() >= 3, "at least 3 views");
    let cands: serde_json::Value = serde_json::from_slice(&std::fs::read(d.join("a/candidates.json")).unwrap()).unwrap();
    // The 20 candidates of the ring, then the underside camera (views.underside).
    assert_eq!(cands.as_array().unwrap().len(), 21);
    assert_eq!(cands[20]["underside"], true);
    assert!(cands[0]["underside"] == false && cands[20]["visibility_rate"].is_null(), "{}", cands[20]);
    assert_eq!(cands.as_array().unwrap().iter().filter(|c| c["selected"] == true).count(), vs.len());

    let cloud = pipeline::io::read_file(std::fs::File::open(d.join("scan.ply")).unwrap(), Some("scan.ply"), &Default::default()).unwrap();
    let mut rng = pipeline::geometry::Rng::new(7);
    for v in vs {
        let (h, w, idx) = read_npy_i32(&std::fs::read(d.join("a").join(v["index_map"].as_str().unwrap())).unwrap());
        assert_eq!((w as u64, h as u64), (v["width"].as_u64().unwrap(), v["height"].as_u64().unwrap()));
        let m: Vec<Vec<f64>> = serde_json::from_value(v["world_to_camera"].clone()).unwrap();
        let k: Vec<Vec<f64>> = serde_json::from_value(v["K"].clone()).unwrap();
        let filled: Vec<usize> = (0..idx.len()).filter(|&i| idx[i] >= 0).collect();
        assert!(filled.len() > 1000, "view {} has {} filled pixels", v["index"], filled.len());
        for _ in 0..200 {
            let px = filled[rng.int(0, filled.len() as i64 - 1) as usize];
            let p = cloud.world(idx[px] as usize);
            let c: Vec<f64> = (0..3).map(|r| m[r][0] * p.x + m[r][1] * p.y + m[r][2] * p.z + m[r][3]).collect();
            assert!(c[2] > 0.0, "point behind the camera");
            let u = k[0][0] * c[0] / c[2] + k[0][2];
            let vv = k[1][1] * c[1] / c[2] + k[1][2];
            let (x, y) = ((px % w) as f64 + 0.5, (px / w) as f64 + 0.5);
            // Splats are at most 6 px in radius (render.max_splat_px).
            assert!((u - x).abs() <= 7.0 && (vv - y).abs() <= 7.0, "view {}: pixel ({x},{y}) holds a point projecting to ({u:.1},{vv:.1})", v["index"]);
        }
    }
}

#[test]
fn views_rejects_bad_params_and_tiny_clouds() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("p.json"), r#"{"views": {"candidates": 2}}"#).unwrap();
    std::fs::write(d.join("tiny.xyz"), "1 2 3\n4 5 6\n7 8 9\n").unwrap();
    for (args, want) in [
        (vec!["views", "tiny.xyz", "--out", "o", "--params", "p.json"], "candidates must be in 3..=360"),
        (vec!["views", "tiny.xyz", "--out", "o", "--up", "0,0"], "--up must be three numbers"),
        (vec!["views", "tiny.xyz", "--out", "o"], "at least 100 are needed"),
    ] {
        let out = bridgeseg(&args, d);
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(want), "{args:?}: {err}");
    }
    assert!(!d.join("o").exists());
}

#[test]
fn eval_reports_the_paper_metrics_and_refuses_mismatched_clouds() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("gt.csv"), "x,y,z,label\n0,0,0,1\n1,0,0,1\n2,0,0,1\n3,0,0,1\n4,0,0,3\n5,0,0,3\n6,0,0,0\n7,0,0,0\n").unwrap();
    std::fs::write(d.join("pred.csv"), "x,y,z,label\n0,0,0,1\n1,0,0,1\n2,0,0,1\n3,0,0,3\n4,0,0,3\n5,0,0,1\n6,0,0,0\n7,0,0,0\n").unwrap();
    std::fs::write(d.join("short.csv"), "x,y,z,label\n0,0,0,1\n").unwrap();
    std::fs::write(d.join("moved.csv"), "x,y,z,label\n0,0,0,1\n1,0,0,1\n2,0,0,1\n3,0,0,1\n4,0,0,3\n5,0,0,3\n7,0,0,0\n6,0,0,0\n").unwrap();
    let out = ok(&bridgeseg(&["eval", "pred.csv", "gt.csv", "--json"], d), "eval");
    let r: serde_json::Value = serde_json::from_str(&out).unwrap();
    let deck = r["classes"].as_array().unwrap().iter().find(|c| c["name"] == "deck").unwrap();
    assert!((deck["iou"].as_f64().unwrap() - 0.6).abs() < 1e-9, "{deck}");
    assert!((r["mean_iou"].as_f64().unwrap() - (0.6 + 1.0 / 3.0) / 2.0).abs() < 1e-9, "{r}");
    let table = ok(&bridgeseg(&["eval", "pred.csv", "gt.csv"], d), "eval table");
    assert!(table.contains("deck") && table.contains("mean"), "{table}");
    for (args, want) in [
        (vec!["eval", "short.csv", "gt.csv"], "same points in the same order"),
        (vec!["eval", "moved.csv", "gt.csv"], "point 6 differs"),
        (vec!["eval", "pred.csv", "gt.csv", "--field", "nope"], "no integer attribute"),
    ] {
        let out = bridgeseg(&args, d);
        assert!(!out.status.success(), "{args:?}");
        assert!(String::from_utf8_lossy(&out.stderr).contains(want), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
    }
}

fn write_gray_png(path: &Path, w: u32, h: u32, data: &[u8]) {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Eight);
        enc.write_header().unwrap().write_image_data(data).unwrap();
    }
    std::fs::write(path, out).unwrap();
}

#[test]
fn segment_labels_every_point_from_one_annotated_view() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    ok(&bridgeseg(&["synth", "--seed", "6", "--points", "120000", "--out", "scan.ply"], d), "synth");
    std::fs::write(d.join("p.json"), r#"{"views": {"width": 512, "height": 384}}"#).unwrap();
    ok(&bridgeseg(&["views", "scan.ply", "--out", "v", "--params", "p.json"], d), "views");
    // The annotator paints view 0 from the ground truth.
    let cloud = pipeline::io::read_file(std::fs::File::open(d.join("scan.ply")).unwrap(), Some("scan.ply"), &Default::default()).unwrap();
    let truth = cloud.labels_from("label").unwrap();
    let (h, w, idx) = read_npy_i32(&std::fs::read(d.join("v/view_000_index.npy")).unwrap());
    let mask: Vec<u8> = idx.iter().map(|&i| if i >= 0 { truth[i as usize].id() } else { 255 }).collect();
    write_gray_png(&d.join("prompt.png"), w as u32, h as u32, &mask);
    let run = bridgeseg(
        &[
            "segment",
            "scan.ply",
            "--prompt",
            "prompt.png",
            "--out",
            "out.ply",
            "--params",
            "p.json",
            "--dump",
            "dump",
            "--json",
            "--classes",
            "deck,parapet,pier,pier_cap,light",
        ],
        d,
    );
    let out = ok(&run, "segment");
    let summary: serde_json::Value = serde_json::from_str(&out).unwrap();
    // The scan has no light: the prompt report says the result cannot contain one, on stderr too.
    assert_eq!(summary["prompt"]["missing"], serde_json::json!(["light"]), "{}", summary["prompt"]);
    assert!(summary["prompt"]["can_contain"].as_array().unwrap().iter().any(|c| c == "deck"), "{}", summary["prompt"]);
    assert_eq!(summary["prompt_grown_pixels"], 0, "a full mask leaves nothing to grow");
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("warning: not annotated in the prompt") && stderr.contains("light"), "{stderr}");
    assert!(summary["timings"]["inference_2d"].as_f64().is_some() && summary["timings"]["segmenter_setup"].as_f64().is_some_and(|s| s > 0.0), "{summary}");
    assert!(d.join("out.json").exists() && d.join("dump/prompt_000.png").exists() && d.join("dump/mask_001.png").exists());
    let labelled = pipeline::io::read_file(std::fs::File::open(d.join("out.ply")).unwrap(), Some("out.ply"), &Default::default()).unwrap();
    assert_eq!(labelled.len(), cloud.len());
    for i in (0..cloud.len()).step_by(997) {
        assert!((labelled.world(i) - cloud.world(i)).abs().max_element() < 1e-3, "point {i} moved: order kept");
    }
    let r: serde_json::Value = serde_json::from_str(&ok(&bridgeseg(&["eval", "out.ply", "scan.ply", "--json"], d), "eval")).unwrap();
    let miou = r["mean_iou"].as_f64().unwrap();
    // Everything "other" scores 0 here, one class everywhere at most 1/4.
    assert!(miou > 0.6, "mean IoU {miou}: {r}");

    // The inventory beside OUT, the `instance` column indexing it, and the same inventory
    // from the labelled file alone (`bridgeseg inventory`, e.g. after hand corrections).
    let inv: serde_json::Value = serde_json::from_slice(&std::fs::read(d.join("out.inventory.json")).unwrap()).unwrap();
    let instances = inv["instances"].as_array().unwrap();
    assert!(instances.iter().any(|i| i["class"] == "deck") && !inv["pier_lines"].as_array().unwrap().is_empty(), "{inv}");
    let AttrData::I32(instance) = &labelled.attribute("instance").expect("instance column").data else { panic!("instance is int") };
    for (k, i) in instances.iter().enumerate() {
        assert_eq!(instance.iter().filter(|&&x| x == k as i32).count() as u64, i["points"].as_u64().unwrap(), "{}", i["id"]);
    }
    assert!(d.join("out.inventory.ifc").exists() && d.join("out.inventory.geojson").exists());
    std::fs::write(d.join("inv.json"), r#"{"views": {"width": 512, "height": 384}}"#).unwrap();
    ok(&bridgeseg(&["inventory", "out.ply", "--out", "again.json", "--params", "inv.json"], d), "inventory");
    let again: serde_json::Value = serde_json::from_slice(&std::fs::read(d.join("again.json")).unwrap()).unwrap();
    assert_eq!(again, inv, "the inventory of the labelled file is the segment run's");
    assert!(std::fs::read_to_string(d.join("again.ifc")).unwrap().starts_with("ISO-10303-21;") && d.join("again.geojson").exists());

    // Bad prompts: a clear error, non-zero exit, nothing written.
    write_gray_png(&d.join("small.png"), 10, 10, &[1u8; 100]);
    write_gray_png(&d.join("unknown.png"), w as u32, h as u32, &vec![42u8; w * h]);
    write_gray_png(&d.join("empty.png"), w as u32, h as u32, &vec![255u8; w * h]);
    std::fs::write(d.join("notpng.png"), b"hello").unwrap();
    for (prompt, want) in [
        ("small.png", "10x10 but view 0 is 512x384"),
        ("unknown.png", "unknown class ids [42]"),
        ("empty.png", "no annotated pixel"),
        ("notpng.png", "not a PNG"),
    ] {
        let out = bridgeseg(&["segment", "scan.ply", "--prompt", prompt, "--out", "bad.ply", "--params", "p.json"], d);
        assert!(!out.status.success(), "{prompt}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(want), "{prompt}: {err}");
        assert!(!d.join("bad.ply").exists() && !d.join("bad.json").exists(), "{prompt}: output written");
    }
    let out = bridgeseg(&["segment", "scan.ply", "--prompt", "prompt.png", "--out", "bad.ply", "--params", "p.json", "--classes", "deck"], d);
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown class ids"), "--classes restricts the mask");
    let out = bridgeseg(&["segment", "scan.ply", "--prompt", "prompt.png", "--out", "bad.ply", "--segmenter", "seggpt"], d);
    assert!(String::from_utf8_lossy(&out.stderr).contains("needs --model"), "{}", String::from_utf8_lossy(&out.stderr));

    // A sparse prompt (one pixel in 36, on a grid) is grown over its surfaces before inference
    // and still labels the scan.
    let sparse: Vec<u8> = mask.iter().enumerate().map(|(p, &c)| if (p % w) % 6 == 0 && (p / w) % 6 == 0 { c } else { 255 }).collect();
    write_gray_png(&d.join("sparse.png"), w as u32, h as u32, &sparse);
    let s: serde_json::Value = serde_json::from_str(&ok(
        &bridgeseg(
            &[
                "segment",
                "scan.ply",
                "--prompt",
                "sparse.png",
                "--out",
                "sparse.ply",
                "--params",
                "p.json",
                "--json",
                "--classes",
                "deck,parapet,pier,pier_cap",
            ],
            d,
        ),
        "segment with a sparse prompt",
    ))
    .unwrap();
    let annotated: u64 = s["prompt"]["pixels"].as_object().unwrap().values().map(|v| v.as_u64().unwrap()).sum();
    assert!(s["prompt_grown_pixels"].as_u64().unwrap() > annotated / 2, "the clicks grew: {} grown, {annotated} clicked", s["prompt_grown_pixels"]);
    let r: serde_json::Value = serde_json::from_str(&ok(&bridgeseg(&["eval", "sparse.ply", "scan.ply", "--json"], d), "eval")).unwrap();
    assert!(r["mean_iou"].as_f64().unwrap() > 0.6, "sparse prompt: {r}");

    // Another view annotated, and two views annotated: the chain starts after the first
    // prompt view, the prompt report sums both, and both prompts are in the dump.
    let n_views = std::fs::read_dir(d.join("v")).unwrap().filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().ends_with("_index.npy")).count();
    assert!(n_views >= 3, "{n_views} views");
    let (h2, w2, idx2) = read_npy_i32(&std::fs::read(d.join("v/view_002_index.npy")).unwrap());
    let mask2: Vec<u8> = idx2.iter().map(|&i| if i >= 0 { truth[i as usize].id() } else { 255 }).collect();
    write_gray_png(&d.join("prompt2.png"), w2 as u32, h2 as u32, &mask2);
    let common = ["segment", "scan.ply", "--out", "k.ply", "--params", "p.json", "--json", "--dump", "dump2"];
    let one: serde_json::Value =
        serde_json::from_str(&ok(&bridgeseg(&[&common[..], &["--prompt", "prompt2.png", "--prompt-view", "2"]].concat(), d), "segment --prompt-view 2"))
            .unwrap();
    assert_eq!(one["prompt_views"], serde_json::json!([2]));
    let r: serde_json::Value = serde_json::from_str(&ok(&bridgeseg(&["eval", "k.ply", "scan.ply", "--json"], d), "eval")).unwrap();
    assert!(r["mean_iou"].as_f64().unwrap() > 0.6, "prompt on view 2: {r}");
    let both: serde_json::Value = serde_json::from_str(&ok(
        &bridgeseg(&[&common[..], &["--prompt", "prompt.png", "--prompt-view", "0", "--prompt", "prompt2.png", "--prompt-view", "2"]].concat(), d),
        "segment with two prompts",
    ))
    .unwrap();
    assert_eq!(both["prompt_views"], serde_json::json!([0, 2]));
    let deck = |s: &serde_json::Value| s["prompt"]["pixels"]["deck"].as_u64().unwrap();
    assert!(deck(&both) > deck(&summary) && deck(&both) > deck(&one), "pixels summed over both prompts");
    assert!(d.join("dump2/prompt_000.png").exists() && d.join("dump2/prompt_002.png").exists() && d.join("dump2/mask_001.png").exists());
    // Mismatched or bad prompt views: clear errors.
    for (args, want) in [
        (vec!["--prompt", "prompt2.png", "--prompt-view", "99"], "--prompt-view 99: there are"),
        (vec!["--prompt", "prompt.png", "--prompt", "prompt2.png"], "give one --prompt-view per --prompt"),
        (vec!["--prompt", "prompt.png", "--prompt-view", "1", "--prompt", "prompt2.png", "--prompt-view", "1"], "--prompt-view 1 is given twice"),
    ] {
        let out = bridgeseg(&[&common[..], &args[..]].concat(), d);
        assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains(want), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
    }
}

#[test]
fn demo_runs_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let out = ok(&bridgeseg(&["demo", "--points", "60000", "--out", "demo"], dir.path()), "demo");
    assert!(out.contains("mean") && out.contains("deck"), "{out}");
    for f in ["scan.ply", "prompt.png", "labelled.ply", "labelled.json", "metrics.json", "views/views.json"] {
        assert!(dir.path().join("demo").join(f).exists(), "{f} missing");
    }
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.path().join("demo/metrics.json")).unwrap()).unwrap();
    // Measured 0.949 (deterministic per seed); voting alone gives 0.861, a broken stage far less.
    assert!(m["mean_iou"].as_f64().unwrap() > 0.9, "{m}");
}

#[test]
fn segment_runs_the_seggpt_backend_from_a_model_file() {
    let Some(lib) = std::env::var_os("ORT_DYLIB_PATH") else {
        assert!(std::env::var_os("BRIDGESEG_REQUIRE_ORT").is_none(), "BRIDGESEG_REQUIRE_ORT is set but ORT_DYLIB_PATH is not");
        eprintln!("SKIPPED: ORT_DYLIB_PATH is not set (scripts/test sets it)");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    ok(&bridgeseg(&["synth", "--seed", "8", "--points", "20000", "--out", "scan.ply"], d), "synth");
    std::fs::write(d.join("p.json"), r#"{"views": {"width": 256, "height": 192, "candidates": 8}}"#).unwrap();
    ok(&bridgeseg(&["views", "scan.ply", "--out", "v", "--params", "p.json"], d), "views");
    let cloud = pipeline::io::read_file(std::fs::File::open(d.join("scan.ply")).unwrap(), Some("scan.ply"), &Default::default()).unwrap();
    let truth = cloud.labels_from("label").unwrap();
    let (h, w, idx) = read_npy_i32(&std::fs::read(d.join("v/view_000_index.npy")).unwrap());
    write_gray_png(&d.join("prompt.png"), w as u32, h as u32, &idx.iter().map(|&i| if i >= 0 { truth[i as usize].id() } else { 255 }).collect::<Vec<u8>>());
    let model = concat!(env!("CARGO_MANIFEST_DIR"), "/crates/seggpt/tests/fixtures/seggpt-tiny.onnx");
    let lib = lib.to_string_lossy().to_string();
    let seggpt_args = [
        "segment",
        "scan.ply",
        "--prompt",
        "prompt.png",
        "--out",
        "out.ply",
        "--params",
        "p.json",
        "--segmenter",
        "seggpt",
        "--model",
        model,
        "--ort-lib",
        lib.as_str(),
        "--ort-threads",
        "1",
        "--json",
    ];
    let out = ok(&bridgeseg(&seggpt_args, d), "segment seggpt");
    let summary: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(summary["segmenter"], "seggpt");
    let labelled = pipeline::io::read_file(std::fs::File::open(d.join("out.ply")).unwrap(), Some("out.ply"), &Default::default()).unwrap();
    assert_eq!(labelled.labels_from("label").unwrap().len(), cloud.len());
    let bad_args: Vec<&str> = seggpt_args
        .iter()
        .map(|a| {
            if *a == lib.as_str() {
                "/nonexistent/libonnxruntime.so"
            } else if *a == "out.ply" {
                "bad.ply"
            } else {
                a
            }
        })
        .filter(|a| *a != "--json")
        .collect();
    let bad = bridgeseg(&bad_args, d);
    assert!(String::from_utf8_lossy(&bad.stderr).contains("cannot load ONNX Runtime"), "{}", String::from_utf8_lossy(&bad.stderr));
    assert!(!d.join("bad.ply").exists());
}

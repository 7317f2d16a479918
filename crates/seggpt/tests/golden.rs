//! The Rust path on the tiny SegGPT fixture reproduces what PyTorch computed through the
//! Hugging Face PIL image processor (tools/export_seggpt.py --tiny-random): preprocessed
//! tensors, raw predictions (max |diff| <= 1e-3) and decoded masks (identical).
//!
//! Needs ONNX Runtime: ORT_DYLIB_PATH points at libonnxruntime.so.* (scripts/test installs the
//! wheel and sets it, with BRIDGESEG_REQUIRE_ORT=1 so that a missing library fails the run).

use std::path::{Path, PathBuf};

use pipeline::labels::{Label, UNANNOTATED};
use seggpt::preprocess::{image_tensor, mask_tensor, palette, SIDE};
use seggpt::{RawPrompt, SegGpt, NUM_LABELS};

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

fn png(path: &Path) -> (usize, usize, usize, Vec<u8>) {
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut r = dec.read_info().unwrap();
    let mut buf = vec![0; r.output_buffer_size().unwrap()];
    let info = r.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    let ch = match info.color_type {
        png::ColorType::Grayscale => 1,
        png::ColorType::Rgb => 3,
        c => panic!("unexpected {c:?}"),
    };
    (info.width as usize, info.height as usize, ch, buf)
}

fn npy_f32(path: &Path) -> (Vec<usize>, Vec<f32>) {
    let b = std::fs::read(path).unwrap();
    let hl = u16::from_le_bytes([b[8], b[9]]) as usize;
    let h = std::str::from_utf8(&b[10..10 + hl]).unwrap();
    assert!(h.contains("'<f4'"), "{h}");
    let shape: Vec<usize> = h
        .split("'shape': (")
        .nth(1)
        .unwrap()
        .split(')')
        .next()
        .unwrap()
        .split(',')
        .filter(|s| !s.trim().is_empty())
        .map(|s| s.trim().parse().unwrap())
        .collect();
    (shape, b[10 + hl..].chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect())
}

/// Largest |ours - want| where `want` is `ours` (CHW, 448 x 448) subsampled by `step`.
fn max_diff_sub(ours: &[f32], want: &[f32], step: usize) -> f32 {
    let n = SIDE / step;
    let mut worst = 0f32;
    for ch in 0..3 {
        for y in 0..n {
            for x in 0..n {
                worst = worst.max((ours[ch * SIDE * SIDE + (y * step) * SIDE + x * step] - want[(ch * n + y) * n + x]).abs());
            }
        }
    }
    worst
}

fn library() -> Option<PathBuf> {
    match std::env::var_os("ORT_DYLIB_PATH") {
        Some(p) => Some(PathBuf::from(p)),
        None => {
            assert!(std::env::var_os("BRIDGESEG_REQUIRE_ORT").is_none(), "BRIDGESEG_REQUIRE_ORT is set but ORT_DYLIB_PATH is not");
            eprintln!("SKIPPED: ORT_DYLIB_PATH is not set (scripts/test sets it)");
            None
        }
    }
}

struct Case {
    dir: PathBuf,
    target: (usize, usize, Vec<u8>),
    prompts: Vec<(usize, usize, Vec<u8>, Vec<u8>)>,
}

fn cases() -> Vec<Case> {
    let g: serde_json::Value = serde_json::from_slice(&std::fs::read(fixtures().join("golden.json")).unwrap()).unwrap();
    assert_eq!(g["num_labels"].as_u64(), Some(NUM_LABELS as u64));
    g["cases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            let dir = fixtures().join(c["name"].as_str().unwrap());
            let (w, h, _, t) = png(&dir.join("target.png"));
            let prompts = (0..c["prompts"].as_u64().unwrap() as usize)
                .map(|k| {
                    let (pw, ph, _, img) = png(&dir.join(format!("prompt{k}.png")));
                    let (_, _, _, cls) = png(&dir.join(format!("prompt{k}_mask.png")));
                    let idx = cls.iter().map(|&c| if c == 255 { 0 } else { c + 1 }).collect();
                    (pw, ph, img, idx)
                })
                .collect();
            Case { dir, target: (w, h, t), prompts }
        })
        .collect()
}

#[test]
fn preprocessing_matches_the_hf_pil_processor() {
    for c in cases() {
        let (w, h, t) = &c.target;
        let ours = image_tensor(t, *w, *h);
        let (shape, want) = npy_f32(&c.dir.join("pixel_values_sub4.npy"));
        assert_eq!(shape, vec![3, SIDE / 4, SIDE / 4]);
        let worst = max_diff_sub(&ours, &want, 4);
        assert!(worst < 1e-5, "{}: image tensor differs by {worst} (PIL bicubic not reproduced)", c.dir.display());
        let (pw, ph, _, idx) = &c.prompts[0];
        let ours = mask_tensor(idx, *pw, *ph, &palette(NUM_LABELS));
        let (_, want) = npy_f32(&c.dir.join("prompt_masks_sub4.npy"));
        let worst = max_diff_sub(&ours, &want, 4);
        assert!(worst < 1e-5, "{}: mask tensor differs by {worst}", c.dir.display());
    }
}

#[test]
fn tiny_model_reproduces_pytorch_outputs() {
    let Some(lib) = library() else { return };
    let model = SegGpt::load(&lib, &fixtures().join("seggpt-tiny.onnx"), 2).expect("load the tiny model");
    for c in cases() {
        let (w, h, t) = &c.target;
        let raw: Vec<RawPrompt> = c.prompts.iter().map(|(pw, ph, img, idx)| RawPrompt { rgb: img, mask: idx, width: *pw, height: *ph }).collect();
        let (bottom, decoded) = model.infer(t, *w, *h, &raw).unwrap();
        let (shape, want) = npy_f32(&c.dir.join("pred_bottom_sub2.npy"));
        assert_eq!(shape, vec![3, SIDE / 2, SIDE / 2]);
        let worst = max_diff_sub(&bottom, &want, 2);
        assert!(worst <= 1e-3, "{}: raw output differs by {worst}", c.dir.display());
        let (dw, dh, _, want_mask) = png(&c.dir.join("decoded.png"));
        assert_eq!((dw, dh), (*w, *h));
        let diff = decoded.iter().zip(&want_mask).filter(|(a, b)| a != b).count();
        assert_eq!(diff, 0, "{}: {diff} decoded pixels differ", c.dir.display());
        eprintln!("{}: max |raw diff| {worst:.2e}, decoded masks identical", c.dir.display());
    }
}

#[test]
fn decoding_matches_hf_post_processing_on_a_multi_class_prediction() {
    let dir = fixtures().join("case0");
    let (shape, bottom) = npy_f32(&dir.join("crafted_bottom.npy"));
    assert_eq!(shape, vec![3, SIDE, SIDE]);
    let (w, h, _, want) = png(&dir.join("crafted_decoded.png"));
    let got = seggpt::preprocess::decode(&bottom, w, h, &palette(NUM_LABELS));
    let mut classes: Vec<u8> = want.clone();
    classes.sort_unstable();
    classes.dedup();
    assert!(classes.len() >= 4, "the crafted prediction has several classes: {classes:?}");
    let diff = got.iter().zip(&want).filter(|(a, b)| a != b).count();
    assert_eq!(diff, 0, "{diff} of {} decoded pixels differ", want.len());
}

#[test]
fn missing_library_or_model_is_a_clear_error() {
    let e = SegGpt::load(Path::new("/nonexistent/libonnxruntime.so"), &fixtures().join("seggpt-tiny.onnx"), 1).err().unwrap();
    assert!(e.to_string().contains("cannot load ONNX Runtime"), "{e}");
    if let Some(lib) = library() {
        let e = SegGpt::load(&lib, Path::new("/nonexistent/model.onnx"), 1).err().unwrap();
        assert!(e.to_string().contains("cannot load the SegGPT model"), "{e}");
        let bogus = std::env::temp_dir().join("bridgeseg-not-a-model.onnx");
        std::fs::write(&bogus, b"not onnx").unwrap();
        let e = SegGpt::load(&lib, &bogus, 1).err().unwrap();
        assert!(e.to_string().contains("cannot load the SegGPT model"), "{e}");
    }
}

#[test]
fn segmenter_trait_maps_classes_through_the_palette() {
    use pipeline::infer::{Mask, Prompt, Segmenter};
    let Some(lib) = library() else { return };
    let model = SegGpt::load(&lib, &fixtures().join("seggpt-tiny.onnx"), 1).unwrap();
    let (w, h) = (64u32, 48u32);
    let cam =
        pipeline::views::Camera { position: Default::default(), target: glam_target(), up: pipeline::geometry::Vec3::Z, fov_deg: 60.0, width: w, height: h };
    let n = (w * h) as usize;
    let view = pipeline::views::render::View {
        camera: cam,
        width: w,
        height: h,
        rgb: (0..n * 3).map(|i| (i * 13 % 251) as u8).collect(),
        depth: vec![1.0; n],
        index: (0..n as i32).map(|i| if i % 7 == 0 { -1 } else { i }).collect(),
        visible: Default::default(),
    };
    let mask = Mask { width: w, height: h, data: (0..n).map(|i| Label::from_id(if i % 5 == 0 { 255 } else { (i % 9) as u8 })).collect() };
    let out = model.segment(&view, &[Prompt { view: &view, mask: &mask, annotated: true }]).unwrap();
    assert_eq!((out.width, out.height, out.data.len()), (w, h, n));
    for (i, &c) in out.data.iter().enumerate() {
        assert!(c.class().is_some() || c == UNANNOTATED, "pixel {i}: class {c}");
        if view.index[i] < 0 {
            assert_eq!(c, UNANNOTATED, "empty pixels stay unannotated");
        }
    }
    let empty = Mask::empty(w, h);
    assert!(model.segment(&view, &[Prompt { view: &view, mask: &empty, annotated: true }]).unwrap_err().to_string().contains("no annotated pixel"));
    assert_eq!(model.name(), "seggpt");
}

fn glam_target() -> pipeline::geometry::Vec3 {
    pipeline::geometry::Vec3::X
}

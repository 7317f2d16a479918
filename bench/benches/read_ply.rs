//! Binary PLY read speed: bridgeseg's fixed-stride decoder vs ply-rs's generic
//! property-map reader, on a 5M-point binary little-endian PLY (xyz float + rgb uchar).
//!
//! `cargo bench -p bridgeseg-pipeline --bench read_ply -- [ours|plyrs] [points] [runs]`
//! bench/read_ply runs both in separate processes so that peak RSS is per reader.

use std::io::{BufReader, Write};
use std::path::PathBuf;
use std::time::Instant;

fn data_file(n: usize) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-data");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(format!("xyzrgb_{n}.ply"));
    if !path.exists() {
        let tmp = path.with_extension("tmp");
        let mut w = std::io::BufWriter::new(std::fs::File::create(&tmp).unwrap());
        write!(w, "ply\nformat binary_little_endian 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n").unwrap();
        let mut rng = pipeline::geometry::Rng::new(1);
        for _ in 0..n {
            for _ in 0..3 {
                w.write_all(&(rng.range(-100.0, 100.0) as f32).to_le_bytes()).unwrap();
            }
            w.write_all(&[rng.int(0, 255) as u8, rng.int(0, 255) as u8, rng.int(0, 255) as u8]).unwrap();
        }
        w.flush().unwrap();
        drop(w);
        std::fs::rename(&tmp, &path).unwrap();
    }
    path
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).collect();
    let which = args.first().map(String::as_str).unwrap_or("ours").to_string();
    let n: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(5_000_000);
    let runs: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(5);
    let path = data_file(n);
    let mut times = Vec::new();
    for _ in 0..runs {
        let t = Instant::now();
        let count = match which.as_str() {
            "ours" => {
                let f = std::fs::File::open(&path).unwrap();
                let c = pipeline::io::read_file(f, Some("x.ply"), &Default::default()).unwrap();
                assert!(c.color.is_some());
                c.len()
            }
            "plyrs" => {
                use ply_rs::parser::Parser;
                use ply_rs::ply::DefaultElement;
                let mut f = BufReader::new(std::fs::File::open(&path).unwrap());
                let ply = Parser::<DefaultElement>::new().read_ply(&mut f).unwrap();
                ply.payload["vertex"].len()
            }
            other => panic!("unknown reader {other}; use ours or plyrs"),
        };
        assert_eq!(count, n);
        times.push(t.elapsed().as_secs_f64());
    }
    println!(
        "read_ply reader={which} points={n} runs={runs} median_s={:.4} min_s={:.4}",
        median(times.clone()),
        times.iter().cloned().fold(f64::INFINITY, f64::min)
    );
}

//! PLY reader on arbitrary bytes: must return Ok or an error, never panic, never allocate
//! by a declared count.
#![no_main]
use libfuzzer_sys::fuzz_target;
use pipeline::io::ReadOptions;

fuzz_target!(|data: &[u8]| {
    let opts = ReadOptions { max_points: 1_000_000, ..Default::default() };
    // Force the PLY path: prefix the magic so the fuzzer explores headers and bodies.
    let mut bytes = b"ply\n".to_vec();
    bytes.extend_from_slice(data);
    let _ = pipeline::io::ply::read(std::io::Cursor::new(bytes), &opts);
    let _ = pipeline::io::read(std::io::Cursor::new(data), Some("f.ply"), &opts);
});

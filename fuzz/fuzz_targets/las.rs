//! LAS/LAZ reader on arbitrary bytes (with the LASF signature forced).
#![no_main]
use libfuzzer_sys::fuzz_target;
use pipeline::io::ReadOptions;

fuzz_target!(|data: &[u8]| {
    let opts = ReadOptions { max_points: 100_000 };
    let mut bytes = b"LASF".to_vec();
    bytes.extend_from_slice(data);
    let _ = pipeline::io::las::read(std::io::Cursor::new(bytes), &opts);
});

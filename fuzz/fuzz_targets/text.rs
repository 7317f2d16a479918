//! XYZ/CSV and PTS readers on arbitrary bytes.
#![no_main]
use libfuzzer_sys::fuzz_target;
use pipeline::io::ReadOptions;

fuzz_target!(|data: &[u8]| {
    let opts = ReadOptions { max_points: 100_000, ..Default::default() };
    let _ = pipeline::io::text::read_xyz(std::io::Cursor::new(data), &opts);
    let _ = pipeline::io::text::read_pts(std::io::Cursor::new(data), &opts);
});

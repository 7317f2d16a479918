//! E57 reader on arbitrary bytes (with the ASTM-E57 signature forced).
#![no_main]
use libfuzzer_sys::fuzz_target;
use pipeline::io::ReadOptions;

fuzz_target!(|data: &[u8]| {
    // The reader catches decoder panics and returns an error; libfuzzer's panic hook would
    // abort before the catch, so use a silent hook. A panic that escapes the reader still
    // fails the target.
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| std::panic::set_hook(Box::new(|_| {})));
    let opts = ReadOptions { max_points: 100_000, ..Default::default() };
    let mut bytes = b"ASTM-E57".to_vec();
    bytes.extend_from_slice(data);
    let r = std::panic::catch_unwind(|| pipeline::io::e57::read(std::io::Cursor::new(bytes), &opts));
    assert!(r.is_ok(), "a panic escaped the E57 reader");
});

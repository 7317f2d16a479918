//! The job request path of `POST /v1/jobs`: params JSON, classes and the prompt PNG checked
//! against a view 0, on arbitrary bytes. Must answer Ok or an `ApiError`, never panic, and
//! never decode a PNG whose declared size is not view 0's.
#![no_main]
use libfuzzer_sys::fuzz_target;

const W: u32 = 64;
const H: u32 = 48;

fuzz_target!(|data: &[u8]| {
    // Layout: [params len u8][params][classes len u8][classes][png...]; a PNG whose header
    // the fuzzer leaves intact gets view 0's size written in, so decoding is explored too.
    let (pl, rest) = match data.split_first() {
        Some((&n, r)) => (n as usize, r),
        None => return,
    };
    let (params, rest) = rest.split_at(pl.min(rest.len()));
    let (cl, rest) = match rest.split_first() {
        Some((&n, r)) => (n as usize, r),
        None => (0, rest),
    };
    let (classes, png) = rest.split_at(cl.min(rest.len()));
    let mut png = png.to_vec();
    if png.len() >= 24 && &png[12..16] == b"IHDR" && data.len() % 2 == 0 {
        png[..8].copy_from_slice(b"\x89PNG\r\n\x1a\n");
        png[16..20].copy_from_slice(&W.to_be_bytes());
        png[20..24].copy_from_slice(&H.to_be_bytes());
    }
    let params = std::str::from_utf8(params).ok();
    let classes = std::str::from_utf8(classes).ok();
    let config = bridgeseg::server::Config::default();
    let index = || Ok((0..(W * H) as i32).map(|i| if i % 3 == 0 { -1 } else { i }).collect());
    let _ = bridgeseg::server::jobreq::check_job_request(&config, params, classes, &png, W, H, index);
});

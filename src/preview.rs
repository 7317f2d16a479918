//! The decimated labelled cloud the web page's 3D viewer draws (`GET /v1/jobs/{id}/preview.bin`):
//! a few bytes per point instead of the result PLY, so that a 5 M-point scan stays interactive.
//!
//! Layout, little endian (also in openapi/openapi.yaml):
//!
//! | bytes | field |
//! |---|---|
//! | 4 | magic `BSPV` |
//! | 4 | version, u32 = 1 |
//! | 4 | `n`, points in the preview, u32 |
//! | 4 | points in the scan, u32 |
//! | 4 | flags, u32: bit 0 set when the RGB block is present |
//! | 4 | reserved, 0 |
//! | 24 | centre, 3 x f64: add it to a point to get the scan's coordinates |
//! | 12 n | positions, 3 x f32 per point, relative to the centre |
//! | n | class id per point (the label table's ids) |
//! | 3 n | RGB per point, only when flags bit 0 is set |
//!
//! Which points: every `ceil(points / max)`-th of the scan, in a fixed pseudo-random order
//! (a hash of the point's index; the same for every preview of a job), so that any prefix of
//! the preview is a uniform sample of the whole bridge: the viewer draws a prefix while the
//! user orbits and everything when the view rests.

use pipeline::cloud::PointCloud;
use pipeline::labels::Label;

/// Most points of a preview: ~25 MB with colour, which a laptop GPU draws at interactive rates.
pub const MAX_POINTS: usize = 1_500_000;

/// Bytes before the positions.
pub const HEADER_BYTES: usize = 48;

/// The preview of `cloud` labelled `labels`, at most `max_points` points.
pub fn encode(cloud: &PointCloud, labels: &[Label], max_points: usize) -> Vec<u8> {
    assert_eq!(labels.len(), cloud.len(), "one label per point");
    let n_all = cloud.len();
    let step = n_all.div_ceil(max_points.max(1)).max(1);
    let mut picked: Vec<usize> = (0..n_all).step_by(step).collect();
    picked.sort_by_key(|&i| splitmix64(i as u64));
    let n = picked.len();
    let (lo, hi) = cloud.world_bounds();
    let centre = (lo + hi) * 0.5;
    // Local coordinates are f32 about the cloud's origin; the centre is in world units.
    let shift = (centre - cloud.origin).as_vec3();
    let has_rgb = cloud.color.is_some();
    let mut out = Vec::with_capacity(HEADER_BYTES + n * (13 + if has_rgb { 3 } else { 0 }));
    out.extend_from_slice(b"BSPV");
    for v in [1u32, n as u32, n_all.min(u32::MAX as usize) as u32, has_rgb as u32, 0] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    for c in centre.to_array() {
        out.extend_from_slice(&c.to_le_bytes());
    }
    for &i in &picked {
        let p = cloud.points[i] - shift;
        for c in p.to_array() {
            out.extend_from_slice(&c.to_le_bytes());
        }
    }
    out.extend(picked.iter().map(|&i| labels[i].id()));
    if let Some(rgb) = &cloud.color {
        out.extend(picked.iter().flat_map(|&i| rgb[i]));
    }
    out
}

/// SplitMix64's finaliser: a fixed bijective scramble of the point index.
fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{DVec3, Vec3};

    #[test]
    fn a_preview_keeps_every_kth_point_with_its_label_and_colour_about_the_centre() {
        let cloud = PointCloud {
            origin: DVec3::new(1000.0, 0.0, 0.0),
            points: (0..10).map(|i| Vec3::new(i as f32, 2.0, 0.0)).collect(),
            color: Some((0..10).map(|i| [i as u8, 0, 255]).collect()),
            intensity: None,
            attributes: Vec::new(),
            source: pipeline::cloud::SourceInfo::generated(pipeline::cloud::ScalarType::F32),
        };
        let labels: Vec<Label> = (0..10).map(|i| Label::from_id((i % 3) as u8)).collect();
        let b = encode(&cloud, &labels, 4);
        let u32_at = |o: usize| u32::from_le_bytes(b[o..o + 4].try_into().unwrap());
        let f64_at = |o: usize| f64::from_le_bytes(b[o..o + 8].try_into().unwrap());
        let f32_at = |o: usize| f32::from_le_bytes(b[o..o + 4].try_into().unwrap());
        assert_eq!(&b[..4], b"BSPV");
        // 10 points, at most 4: every 3rd, so 0, 3, 6, 9.
        assert_eq!((u32_at(4), u32_at(8), u32_at(12), u32_at(16)), (1, 4, 10, 1));
        assert_eq!((f64_at(24), f64_at(32), f64_at(40)), (1004.5, 2.0, 0.0));
        assert_eq!(b.len(), HEADER_BYTES + 4 * 16);
        // Each preview point carries its own position, label and colour, in the hashed order.
        let labels_at = HEADER_BYTES + 12 * 4;
        let mut seen: Vec<usize> = (0..4)
            .map(|k| {
                let i = (f32_at(HEADER_BYTES + 12 * k) + 4.5) as usize;
                assert_eq!(f32_at(HEADER_BYTES + 12 * k + 4), 0.0, "y about the centre");
                assert_eq!(b[labels_at + k], (i % 3) as u8);
                assert_eq!(&b[labels_at + 4 + 3 * k..labels_at + 7 + 3 * k], &[i as u8, 0, 255]);
                i
            })
            .collect();
        assert_ne!(seen, vec![0, 3, 6, 9], "not in scan order");
        seen.sort();
        assert_eq!(seen, vec![0, 3, 6, 9], "every 3rd point");
    }
}

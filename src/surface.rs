//! The web painter's "fill surface" tool: one click labels the connected surface under the
//! cursor. A view's depth and normals are kept beside its image at upload
//! (`view_NNN_surface.bin`, [`encode`]) and [`fill`] grows a region from the clicked pixel
//! over neighbours that continue its surface.
//!
//! Continuity, between neighbours p and q (both with a point, at most
//! [`FillParams::max_gap_px`] apart in x and y): q lies within [`FillParams::max_offset_px`]
//! pixel footprints (times their distance in pixels) of p's tangent plane (camera-space points
//! from depth and the focal length, so a road seen at a grazing angle still continues), and
//! their normals differ by at most [`FillParams::max_angle_deg`] (so a railing standing on
//! the deck, or a pier under it, stops the fill). Where a normal is unknown the depth step
//! alone decides. Curved members (round columns, cables) are followed because the test is
//! between neighbours, not against the seed.
//!
//! File layout, little endian: magic `BSSF`, version u32 = 1, width u32, height u32, focal
//! length in pixels f32, then deflate-compressed (the splats of one point repeat their depth
//! and normal: a 1024 x 768 view's 5.5 MB become 0.5-0.7 MB, measured on a 150 000-point beam)
//! depth f32 per pixel (+inf where empty), then the camera-frame normal fitted to the depth map
//! ([`encode`]) as 3 x i8 (x right, y down, z forward, scaled by 127; zero where unknown) per
//! pixel.

use anyhow::{bail, Result};
use pipeline::views::render::{pixel_window, View};

const HEADER_BYTES: usize = 20;

/// How strict the continuity test is.
#[derive(Clone, Copy, Debug)]
pub struct FillParams {
    /// Most distance of a neighbour from the tangent plane, in pixel footprints (the splats
    /// of one point are flat at its depth, so a tilted plane steps by up to a splat's radius).
    pub max_offset_px: f32,
    /// Most angle between neighbouring normals, degrees.
    pub max_angle_deg: f32,
    /// Most angle between a pixel's normal and the clicked pixel's, degrees: the fill labels
    /// one face (a deck top, a pier's side), not whatever curves smoothly away from it.
    pub max_seed_angle_deg: f32,
    /// Most 3D distance between neighbours, in pixel footprints per pixel between them: a
    /// surface seen at a grazing angle of 6 degrees still continues (1 / sin 6° ≈ 10), a
    /// depth jump to the ground behind a deck edge does not even where an edge pixel's normal
    /// is off (measured: a deck edge pixel 20 degrees off let the fill jump 20 m to the ground).
    pub max_step_px: f32,
    /// Neighbours are the pixels within this many pixels (a square), so that the fill crosses
    /// the empty pixels between a sparse scan's splats.
    pub max_gap_px: u32,
}

impl Default for FillParams {
    fn default() -> Self {
        // 3 footprints: the renderer's splats are up to 2 px in radius at the defaults.
        // 20 degrees: a deck's crossfall and a soffit's curvature pass; a 90-degree railing
        // or a pier face does not.
        // 3 px of gap: a 150 000-point scan's views leave up to 2 empty pixels between splats
        // on the road (measured on `synth --seed 7 --points 150000`, view 0).
        FillParams { max_offset_px: 3.0, max_angle_deg: 20.0, max_seed_angle_deg: 35.0, max_step_px: 10.0, max_gap_px: 3 }
    }
}

/// Half-size of the window of the depth-map plane fit that gives each pixel its normal.
const NORMAL_WINDOW: i64 = 2;
/// A window pixel joins the fit when its depth is within this many pixel footprints per pixel
/// of distance (a road seen at a grazing angle steps by about 3 per pixel; a railing in front
/// of the ground, by hundreds).
const NORMAL_BAND_FOOTPRINTS: f32 = 4.0;

/// A view's surface file. The normals are fitted to the depth map itself (a plane through the
/// camera-space points of a 5 x 5 window), not the points' own normals: on a sparse or noisy
/// scan those flip from splat to splat (measured on a 150 000-point beam: neighbours on the
/// road 90 degrees apart), while the depth map's surface is what the user sees and clicks.
pub fn encode(view: &View) -> Vec<u8> {
    use rayon::prelude::*;
    let (w, h) = (view.width as usize, view.height as usize);
    let n = w * h;
    let focal = view.camera.focal();
    let point = |i: usize| {
        let (u, v) = ((i % w) as f32 + 0.5 - w as f32 * 0.5, (i / w) as f32 + 0.5 - h as f32 * 0.5);
        let z = view.depth[i];
        glam::Vec3::new(u * z / focal, v * z / focal, z)
    };
    let normals: Vec<[i8; 3]> = (0..n)
        .into_par_iter()
        .map(|i| {
            let z = view.depth[i];
            if !z.is_finite() {
                return [0; 3];
            }
            let footprint = z / focal;
            let mut pts = Vec::with_capacity(25);
            for (dx, dy, j) in pixel_window(w, h, i % w, i / w, NORMAL_WINDOW) {
                let zq = view.depth[j];
                if zq.is_finite() && (zq - z).abs() <= NORMAL_BAND_FOOTPRINTS * footprint * dx.abs().max(dy.abs()).max(1) as f32 {
                    pts.push(point(j));
                }
            }
            match pipeline::geometry::pca::fit_plane_nondegenerate(&pts) {
                // Facing the camera (negative z), as the renderer's normals do.
                Some((nrm, _)) => {
                    let nrm = if nrm.z > 0.0 { -nrm } else { nrm };
                    nrm.to_array().map(|c| (c.clamp(-1.0, 1.0) * 127.0).round() as i8)
                }
                None => [0; 3],
            }
        })
        .collect();
    let mut body = Vec::with_capacity(7 * n);
    for &z in &view.depth {
        body.extend_from_slice(&z.to_le_bytes());
    }
    body.extend(normals.iter().flat_map(|n| n.map(|c| c as u8)));
    pack(view.width, view.height, focal, &body)
}

/// The file of a `width` x `height` view: the header, then `body` (depths, normals) deflated.
fn pack(width: u32, height: u32, focal: f32, body: &[u8]) -> Vec<u8> {
    use std::io::Write;
    let mut out = Vec::with_capacity(HEADER_BYTES + body.len() / 8);
    out.extend_from_slice(b"BSSF");
    for v in [1u32, width, height] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&focal.to_le_bytes());
    let mut enc = flate2::write::DeflateEncoder::new(out, flate2::Compression::fast());
    enc.write_all(body).expect("writing to memory");
    enc.finish().expect("writing to memory")
}

/// A decoded surface file.
pub struct Surface {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    focal: f32,
    /// Depths (4 bytes per pixel), then normals (3 per pixel).
    body: Vec<u8>,
}

impl Surface {
    /// Read a surface file.
    pub fn decode(bytes: &[u8]) -> Result<Surface> {
        use std::io::Read;
        if bytes.len() < HEADER_BYTES || &bytes[..4] != b"BSSF" {
            bail!("not a surface file");
        }
        let u = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().expect("4 bytes"));
        let (version, width, height) = (u(4), u(8), u(12));
        let focal = f32::from_le_bytes(bytes[16..20].try_into().expect("4 bytes"));
        let n = width as usize * height as usize;
        if version != 1 || n > 100_000_000 {
            bail!("surface file of version {version} for {width}x{height} pixels is not readable here");
        }
        // At most the expected size plus one byte is inflated, so a corrupt file cannot grow
        // without bound.
        let mut body = Vec::with_capacity(7 * n);
        flate2::read::DeflateDecoder::new(&bytes[HEADER_BYTES..]).take(7 * n as u64 + 1).read_to_end(&mut body)?;
        if body.len() != 7 * n {
            bail!("surface file holds {} bytes of pixels, not the {} of {width}x{height}", body.len(), 7 * n);
        }
        Ok(Surface { width, height, focal, body })
    }

    fn depth(&self, i: usize) -> f32 {
        f32::from_le_bytes(self.body[4 * i..4 * i + 4].try_into().expect("4 bytes"))
    }

    fn normal(&self, i: usize) -> [f32; 3] {
        let o = 4 * (self.width as usize * self.height as usize) + 3 * i;
        let n = &self.body[o..o + 3];
        [n[0] as i8 as f32 / 127.0, n[1] as i8 as f32 / 127.0, n[2] as i8 as f32 / 127.0]
    }

    /// Camera-space point of pixel `i` (its centre) at its depth.
    fn point(&self, i: usize) -> [f32; 3] {
        let (w, h) = (self.width as usize, self.height as usize);
        let (u, v) = ((i % w) as f32 + 0.5 - w as f32 * 0.5, (i / w) as f32 + 0.5 - h as f32 * 0.5);
        let z = self.depth(i);
        [u * z / self.focal, v * z / self.focal, z]
    }
}

/// Pixels around a click that may stand for it (a cursor is a few pixels wide).
const SNAP_RADIUS: i64 = 2;

/// The pixel a click at (x, y) starts from: the pixel within [`SNAP_RADIUS`] that has a normal
/// and the depth nearest the window's median, so that a click on a stray point (a noise
/// return in front of the road, whose window fit fails) fills the surface around it. None
/// when no pixel there has a point.
fn snap_seed(s: &Surface, x: usize, y: usize) -> Option<usize> {
    let window: Vec<usize> =
        pixel_window(s.width as usize, s.height as usize, x, y, SNAP_RADIUS).map(|(_, _, j)| j).filter(|&j| s.depth(j).is_finite()).collect();
    let centre = y * s.width as usize + x;
    if !s.depth(centre).is_finite() {
        // A click between splats still counts, but not one on the empty sky.
        window.first()?;
    }
    let mut depths: Vec<f32> = window.iter().map(|&j| s.depth(j)).collect();
    depths.sort_by(f32::total_cmp);
    let median = *depths.get(depths.len() / 2)?;
    let has_normal = |j: usize| s.normal(j).iter().map(|c| c * c).sum::<f32>() > 0.25;
    window.iter().copied().filter(|&j| has_normal(j)).min_by(|&a, &b| (s.depth(a) - median).abs().total_cmp(&(s.depth(b) - median).abs()))
}

/// The pixels of the surface through pixel (`x`, `y`): one byte per pixel, 255 inside, 0
/// outside; all 0 when no point is there.
pub fn fill(s: &Surface, x: u32, y: u32, p: &FillParams) -> Vec<u8> {
    let (w, h) = (s.width as usize, s.height as usize);
    let mut out = vec![0u8; w * h];
    if x >= s.width || y >= s.height {
        return out;
    }
    let Some(seed) = snap_seed(s, x as usize, y as usize) else { return out };
    let cos_max = p.max_angle_deg.to_radians().cos();
    let cos_seed = p.max_seed_angle_deg.to_radians().cos();
    let n_seed = s.normal(seed);
    let l_seed = (n_seed[0] * n_seed[0] + n_seed[1] * n_seed[1] + n_seed[2] * n_seed[2]).sqrt();
    let len = |n: [f32; 3]| (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    let mut stack = vec![seed];
    out[seed] = 255;
    while let Some(i) = stack.pop() {
        let (xi, yi) = (i % w, i / w);
        let (pi, ni) = (s.point(i), s.normal(i));
        let li = len(ni);
        let footprint = pi[2] / s.focal;
        for (dx, dy, j) in pixel_window(w, h, xi, yi, p.max_gap_px as i64) {
            if (dx == 0 && dy == 0) || out[j] != 0 || !s.depth(j).is_finite() {
                continue;
            }
            let (pj, nj) = (s.point(j), s.normal(j));
            let lj = len(nj);
            let delta = [pj[0] - pi[0], pj[1] - pi[1], pj[2] - pi[2]];
            let sep = dx.abs().max(dy.abs()) as f32;
            let tol = p.max_offset_px * footprint * sep;
            let dist2 = delta[0] * delta[0] + delta[1] * delta[1] + delta[2] * delta[2];
            let continues = if dist2 > (p.max_step_px * footprint * sep).powi(2) {
                false
            } else if li > 0.5 && lj > 0.5 {
                let offset = (ni[0] * delta[0] + ni[1] * delta[1] + ni[2] * delta[2]).abs() / li;
                let cos = (ni[0] * nj[0] + ni[1] * nj[1] + ni[2] * nj[2]) / (li * lj);
                let cos_s = if l_seed > 0.5 { (n_seed[0] * nj[0] + n_seed[1] * nj[1] + n_seed[2] * nj[2]) / (l_seed * lj) } else { 1.0 };
                offset <= tol && cos >= cos_max && cos_s >= cos_seed
            } else {
                delta[2].abs() <= tol
            };
            if continues {
                out[j] = 255;
                stack.push(j);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A surface file of `w` x `h` pixels from per-pixel (depth, camera-frame normal).
    fn surface_file(w: u32, h: u32, focal: f32, px: impl Fn(u32, u32) -> (f32, [f32; 3])) -> Vec<u8> {
        let all: Vec<(f32, [f32; 3])> = (0..h).flat_map(|y| (0..w).map(move |x| (x, y))).map(|(x, y)| px(x, y)).collect();
        let mut body: Vec<u8> = all.iter().flat_map(|(d, _)| d.to_le_bytes()).collect();
        body.extend(all.iter().flat_map(|(_, n)| n.map(|c| (c * 127.0).round() as i8 as u8)));
        pack(w, h, focal, &body)
    }

    #[test]
    fn a_fill_covers_a_tilted_plane_and_stops_at_a_face_at_right_angles_and_at_a_depth_jump() {
        // 50 x 20 px. Columns 0-19: a plane seen at 60 degrees (depth grows along x); columns
        // 20-29: a wall facing the camera at the same depth where they meet (normal 60
        // degrees away); columns 30-39: a surface 5 m behind; columns 40-49: nothing. Row 10
        // has no points at x 5-8.
        let (w, h, f) = (50, 20, 100.0);
        let tilt = 60f32.to_radians();
        let file = surface_file(w, h, f, |x, y| {
            if (y == 10 && (5..=8).contains(&x)) || x >= 40 {
                return (f32::INFINITY, [0.0; 3]);
            }
            // On the plane through (0, 0, 10) with normal (-sin, 0, -cos), stepped like splats (2 px).
            let u = (x - x % 2) as f32 + 0.5 - 25.0;
            if x < 20 {
                let z = 10.0 / (1.0 - u / f * tilt.tan());
                (z, [-tilt.sin(), 0.0, -tilt.cos()])
            } else if x < 30 {
                (10.0 / (1.0 - (19.5 - 25.0) / f * tilt.tan()), [0.0, 0.0, -1.0])
            } else {
                (15.0, [0.0, 0.0, -1.0])
            }
        });
        let s = Surface::decode(&file).unwrap();
        let p = FillParams::default();
        let m = fill(&s, 2, 2, &p);
        let inside = |m: &[u8], x: u32, y: u32| m[(y * w + x) as usize] == 255;
        assert!((0..20).all(|x| (0..20).all(|y| inside(&m, x, y) != (y == 10 && (5..=8).contains(&x)))), "the whole tilted plane, not the holes");
        assert!((20..50).all(|x| (0..20).all(|y| !inside(&m, x, y))), "not the wall at right angles, nor the surface behind");
        let wall = fill(&s, 25, 5, &p);
        assert_eq!(wall.iter().filter(|&&v| v == 255).count(), 10 * 20, "the wall alone");
        // A click between splats counts (it snaps to a pixel with a point); one far from any does not.
        assert_eq!(fill(&s, 6, 10, &p), m);
        assert!(fill(&s, 45, 10, &p).iter().all(|&v| v == 0), "nothing under an empty pixel");
        assert!(Surface::decode(&file[..file.len() - 1]).is_err());
    }

    #[test]
    fn a_click_on_a_stray_point_fills_the_surface_around_it() {
        // A flat wall facing the camera at 10 m, one noise return 2 m in front at (10, 10)
        // without a normal (its window fit failed).
        let file = surface_file(20, 20, 100.0, |x, y| if (x, y) == (10, 10) { (8.0, [0.0; 3]) } else { (10.0, [0.0, 0.0, -1.0]) });
        let s = Surface::decode(&file).unwrap();
        let m = fill(&s, 10, 10, &FillParams::default());
        assert_eq!(m.iter().filter(|&&v| v == 255).count(), 20 * 20 - 1);
    }
}

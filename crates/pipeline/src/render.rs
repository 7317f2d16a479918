//! Rendering with pixel <-> point index maps (end of §3.2).
//!
//! Entry point: [`render`]. A perspective pinhole camera ([`Camera`]); every point is a
//! z-buffered square splat whose radius in pixels is `splat_scale * spacing * f / depth`
//! (clamped to [0.5, max_splat_px]). The z-buffer and the front-most point per pixel are
//! the minimum of `(depth bits << 32) | point index` per pixel, from one parallel pass
//! (slices of the points into private buffers, merged by minimum): independent of thread
//! scheduling (ties go to the lower point index), so renders are deterministic.
//!
//! Outputs, per view ([`View`]): RGB (the point's colour when the scan has colour, otherwise
//! a height colour map shaded by the surface normal, on a uniform background), depth, the
//! pixel -> front-most point index map (-1 for empty), per-pixel world normals estimated from
//! the neighbouring pixels' points, and the point -> pixel map of the points that are
//! visible: a point is visible at its centre pixel when its depth is within the tolerance
//! of the z-buffer there, so points hidden behind a surface are never labelled from it.

use rayon::prelude::*;

use crate::cloud::PointCloud;
use crate::math::Vec3;
use crate::params::RenderParams;
use crate::viewpoints::{BridgeFrame, Camera};

/// A rendered view and its G-buffer.
#[derive(Clone, Debug)]
pub struct View {
    /// The camera.
    pub camera: Camera,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// RGB8, row-major.
    pub rgb: Vec<u8>,
    /// Camera-space depth per pixel (+inf where empty).
    pub depth: Vec<f32>,
    /// Front-most point per pixel (-1 where empty); indexes the input cloud.
    pub index: Vec<i32>,
    /// Unit world-frame normal per pixel (zero where empty or unknown), facing the camera.
    pub normal: Vec<Vec3>,
    /// (point, pixel) for every point visible in this view (in processing order).
    pub visible: Vec<(u32, u32)>,
}

impl View {
    /// Pixel count.
    pub fn pixels(&self) -> usize {
        (self.width * self.height) as usize
    }
}

const EMPTY: u64 = u64::MAX;

/// Render `cloud` through `camera`. `spacing` is the cloud's point spacing (metres), `frame`
/// gives the height axis for the pseudo-colour.
pub fn render(cloud: &PointCloud, camera: &Camera, spacing: f32, frame: &BridgeFrame, p: &RenderParams) -> View {
    render_with(cloud, camera, spacing, frame, p, None, &mut Vec::new())
}

/// [`render`] with a processing order and a caller-owned projection buffer.
///
/// `order` = (points, their indices in the cloud): the points in a spatially coherent order,
/// such as the voxel grid's members. Splatting a scan in acquisition order writes pixels all
/// over the z-buffer; in voxel order neighbouring points hit neighbouring pixels and stay in
/// cache. The result does not depend on the order (ties break on the cloud index). The
/// projection buffer has one entry per point and is reused across views.
pub fn render_with(
    cloud: &PointCloud,
    camera: &Camera,
    spacing: f32,
    frame: &BridgeFrame,
    p: &RenderParams,
    order: Option<(&[Vec3], &[u32])>,
    proj: &mut Vec<(u32, f32)>,
) -> View {
    let (pts, ids): (&[Vec3], Option<&[u32]>) = match order {
        Some((pts, ids)) => (pts, Some(ids)),
        None => (&cloud.points, None),
    };
    let id_of = |k: usize| ids.map_or(k, |ids| ids[k] as usize);
    let (w, h) = (camera.width as i64, camera.height as i64);
    let npx = (w * h) as usize;
    let [r, d, fw] = camera.basis();
    let f = camera.focal();
    let (cx, cy) = (camera.width as f32 * 0.5, camera.height as f32 * 0.5);
    let pos = camera.position;
    let project = |q: Vec3| -> Option<(f32, f32, f32)> {
        let v = q - pos;
        let z = v.dot(fw);
        if z <= 1e-3 {
            return None;
        }
        Some((f * v.dot(r) / z + cx, f * v.dot(d) / z + cy, z))
    };
    let world_r = p.splat_scale * spacing.max(1e-4) * f;
    // One pass: project, splat, and remember each point's centre pixel and depth for the
    // visibility pass (u32::MAX: not in the image). The points are cut into a few slices per
    // thread, each splatted into its own z-buffer without atomics; the buffers are merged by
    // minimum, which does not depend on the order.
    proj.resize(pts.len(), (u32::MAX, 0.0));
    let slices = (2 * rayon::current_num_threads()).clamp(1, pts.len().div_ceil(1 << 16).max(1));
    let per = pts.len().div_ceil(slices).max(1);
    let buffers: Vec<Vec<u64>> = proj
        .par_chunks_mut(per)
        .zip(pts.par_chunks(per))
        .enumerate()
        .map(|(s, (proj, pts))| {
            let mut zbuf = vec![EMPTY; npx];
            for (j, (o, &q)) in proj.iter_mut().zip(pts).enumerate() {
                *o = (u32::MAX, 0.0);
                let Some((u, v, z)) = project(q) else { continue };
                let key = ((z.to_bits() as u64) << 32) | id_of(s * per + j) as u64;
                let (cxp, cyp) = (ifloor(u), ifloor(v));
                let inside = cxp >= 0 && cyp >= 0 && cxp < w && cyp < h;
                let rad = world_r / z;
                if rad <= 0.5 && u != cxp as f32 && v != cyp as f32 {
                    // The common case of a dense scan: the splat is the centre pixel alone
                    // (a half-pixel splat at an integer coordinate also touches the pixel
                    // before it, below).
                    if inside {
                        let px = (cyp * w + cxp) as usize;
                        *o = (px as u32, z);
                        zbuf[px] = zbuf[px].min(key);
                    }
                    continue;
                }
                // Pixels whose centres lie within `rad` of (u, v) (Chebyshev), at least the
                // pixel that holds (u, v) itself.
                let rad = rad.clamp(0.5, p.max_splat_px);
                let x0 = iceil(u - rad - 0.5).min(cxp);
                let x1 = ifloor(u + rad - 0.5).max(cxp);
                let y0 = iceil(v - rad - 0.5).min(cyp);
                let y1 = ifloor(v + rad - 0.5).max(cyp);
                if x1 < 0 || y1 < 0 || x0 >= w || y0 >= h {
                    continue;
                }
                if inside {
                    *o = ((cyp * w + cxp) as u32, z);
                }
                for y in y0.max(0)..=y1.min(h - 1) {
                    let row = &mut zbuf[(y * w) as usize..((y + 1) * w) as usize];
                    for cell in &mut row[x0.max(0) as usize..=x1.min(w - 1) as usize] {
                        *cell = (*cell).min(key);
                    }
                }
            }
            zbuf
        })
        .collect();
    let mut keys = buffers.into_iter().reduce(|mut a, b| {
        a.par_iter_mut().zip(&b).for_each(|(x, &y)| *x = (*x).min(y));
        a
    });
    let keys = keys.take().unwrap_or_else(|| vec![EMPTY; npx]);
    let index: Vec<i32> = keys.iter().map(|&k| if k == EMPTY { -1 } else { (k & 0xFFFF_FFFF) as i32 }).collect();
    let depth: Vec<f32> = keys.iter().map(|&k| if k == EMPTY { f32::INFINITY } else { f32::from_bits((k >> 32) as u32) }).collect();

    // Normals from neighbouring pixels' points (central differences where available).
    // Per-pixel positions first: neighbour lookups then stay in a cache-friendly buffer
    // instead of jumping around the cloud.
    let position: Vec<Vec3> = index.par_iter().map(|&i| if i >= 0 { cloud.points[i as usize] } else { Vec3::NAN }).collect();
    let at = |x: i64, y: i64| -> Option<Vec3> {
        if x < 0 || y < 0 || x >= w || y >= h {
            return None;
        }
        let q = position[(y * w + x) as usize];
        (!q.x.is_nan()).then_some(q)
    };
    let normal: Vec<Vec3> = (0..npx)
        .into_par_iter()
        .map(|px| {
            let (x, y) = (px as i64 % w, px as i64 / w);
            let Some(c) = at(x, y) else { return Vec3::ZERO };
            let mut best = Vec3::ZERO;
            for s in [1i64, 2, 3] {
                let dx = match (at(x + s, y), at(x - s, y)) {
                    (Some(a), Some(b)) => a - b,
                    (Some(a), None) => a - c,
                    (None, Some(b)) => c - b,
                    _ => continue,
                };
                let dy = match (at(x, y + s), at(x, y - s)) {
                    (Some(a), Some(b)) => a - b,
                    (Some(a), None) => a - c,
                    (None, Some(b)) => c - b,
                    _ => continue,
                };
                let n = dx.cross(dy);
                if n.length_squared() > 1e-12 {
                    best = n.normalize();
                    break;
                }
            }
            // Face the camera.
            if best.dot(c - pos) > 0.0 {
                best = -best;
            }
            best
        })
        .collect();

    // Colour.
    let (zmin, zmax) = {
        let c = frame.center.dot(frame.up);
        (c + frame.height_range.0, c + frame.height_range.1.max(frame.height_range.0 + 1e-3))
    };
    let light = (-fw + frame.up * 0.6).normalize();
    let mut rgb = vec![0u8; npx * 3];
    rgb.par_chunks_mut(3).enumerate().for_each(|(px, out)| {
        let i = index[px];
        if i < 0 {
            out.copy_from_slice(&p.background);
            return;
        }
        if let Some(c) = &cloud.color {
            out.copy_from_slice(&c[i as usize]);
            return;
        }
        let q = position[px];
        let t = ((q.dot(frame.up) - zmin) / (zmax - zmin)).clamp(0.0, 1.0);
        let base = height_colour(t);
        let n = normal[px];
        let shade = if n == Vec3::ZERO { 0.8 } else { 0.35 + 0.65 * n.dot(light).abs() };
        // Vertical surfaces slightly cooler, so walls read apart from decks.
        let vert = 1.0 - n.dot(frame.up).abs();
        for k in 0..3 {
            let tint = if k == 2 { 1.0 + 0.15 * vert } else { 1.0 - 0.05 * vert };
            out[k] = (base[k] * shade * tint * 255.0).clamp(0.0, 255.0) as u8;
        }
    });

    // Point -> pixel for visible points.
    let tol_abs = p.depth_tolerance;
    let tol_rel = p.depth_tolerance_rel;
    // In a few large slices, concatenated in order (a plain parallel filter-collect of
    // millions of pairs goes through rayon's linked list of small chunks and was slower
    // than one sequential pass).
    let per = proj.len().div_ceil(2 * rayon::current_num_threads()).max(1 << 16);
    let parts: Vec<Vec<(u32, u32)>> = proj
        .par_chunks(per)
        .enumerate()
        .map(|(s, part)| {
            part.iter()
                .enumerate()
                .filter_map(|(j, &(px, z))| (px != u32::MAX && z <= depth[px as usize] + tol_abs + tol_rel * z).then_some((id_of(s * per + j) as u32, px)))
                .collect()
        })
        .collect();
    let visible = parts.concat();

    View { camera: *camera, width: camera.width, height: camera.height, rgb, depth, index, normal, visible }
}

/// floor(x) as an integer without a libm call (baseline x86-64 has no SSE4.1 `roundss`, so
/// `f32::floor` is a function call; it was 7 % of a 5M-point render). Exact for |x| < 2^31.
#[inline(always)]
fn ifloor(x: f32) -> i64 {
    let i = x as i64;
    if (i as f32) > x {
        i - 1
    } else {
        i
    }
}

/// ceil(x) as an integer, see [`ifloor`].
#[inline(always)]
fn iceil(x: f32) -> i64 {
    let i = x as i64;
    if (i as f32) < x {
        i + 1
    } else {
        i
    }
}

/// A perceptually ordered blue -> green -> yellow -> red ramp.
fn height_colour(t: f32) -> [f32; 3] {
    const STOPS: [[f32; 3]; 5] = [[0.23, 0.30, 0.75], [0.20, 0.62, 0.80], [0.45, 0.75, 0.35], [0.93, 0.80, 0.30], [0.85, 0.35, 0.25]];
    let x = t * (STOPS.len() - 1) as f32;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f32;
    [0, 1, 2].map(|k| STOPS[i][k] * (1.0 - f) + STOPS[i + 1][k] * f)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::{ScalarType, SourceInfo};
    use crate::math::Rng;

    fn plane_cloud() -> PointCloud {
        let mut pts = Vec::new();
        // A wall at x = 5 (y, z in [-3, 3] x [0, 6]) and a pier behind it at x = 8.
        for i in 0..120 {
            for j in 0..120 {
                pts.push(Vec3::new(5.0, -3.0 + i as f32 * 0.05, j as f32 * 0.05));
            }
        }
        for j in 0..100 {
            for a in 0..12 {
                let t = a as f32 / 12.0 * std::f32::consts::TAU;
                pts.push(Vec3::new(8.0 + 0.3 * t.cos(), 0.3 * t.sin(), j as f32 * 0.05));
            }
        }
        PointCloud { origin: Default::default(), points: pts, color: None, intensity: None, attributes: vec![], source: SourceInfo::generated(ScalarType::F32) }
    }

    fn frame() -> BridgeFrame {
        BridgeFrame {
            center: Vec3::new(6.0, 0.0, 3.0),
            up: Vec3::Z,
            axis: Vec3::X,
            across: Vec3::Y,
            box_lo: Vec3::splat(-3.0),
            box_hi: Vec3::splat(3.0),
            height_range: (-3.0, 3.0),
        }
    }

    #[test]
    fn index_map_pixels_hold_points_that_project_there() {
        let c = plane_cloud();
        let cam = Camera { position: Vec3::new(-10.0, 1.0, 4.0), target: Vec3::new(6.0, 0.0, 3.0), up: Vec3::Z, fov_deg: 60.0, width: 320, height: 240 };
        let p = RenderParams::default();
        let v = render(&c, &cam, 0.05, &frame(), &p);
        let filled: Vec<usize> = (0..v.pixels()).filter(|&i| v.index[i] >= 0).collect();
        assert!(filled.len() > 1000, "{} pixels filled", filled.len());
        let mut rng = Rng::new(4);
        let f = cam.focal();
        for _ in 0..500 {
            let px = filled[rng.int(0, filled.len() as i64 - 1) as usize];
            let (x, y) = ((px % 320) as f32, (px / 320) as f32);
            let pt = c.points[v.index[px] as usize];
            let (u, vv, z) = cam.project(pt).unwrap();
            let rad = (p.splat_scale * 0.05 * f / z).clamp(0.5, p.max_splat_px);
            assert!(
                u >= x - rad - 1.0 && u <= x + 1.0 + rad && vv >= y - rad - 1.0 && vv <= y + 1.0 + rad,
                "pixel ({x},{y}) holds a point projecting to ({u},{vv}), splat radius {rad}"
            );
            assert!((v.depth[px] - z).abs() < 1e-4);
        }
        // Visible points sit in their own pixel.
        for &(i, px) in v.visible.iter().step_by(97) {
            let (u, vv, _) = cam.project(c.points[i as usize]).unwrap();
            assert_eq!((vv.floor() as u32) * 320 + u.floor() as u32, px);
        }
    }

    #[test]
    fn points_behind_a_wall_are_not_visible() {
        let c = plane_cloud();
        let p = RenderParams::default();
        let n_wall = 120 * 120;
        let front = Camera { position: Vec3::new(-10.0, 0.0, 3.0), target: Vec3::new(6.0, 0.0, 3.0), up: Vec3::Z, fov_deg: 60.0, width: 320, height: 240 };
        let v = render(&c, &front, 0.05, &frame(), &p);
        let pier_seen = v.visible.iter().filter(|&&(i, _)| i as usize >= n_wall).count();
        let wall_seen = v.visible.iter().filter(|&&(i, _)| (i as usize) < n_wall).count();
        assert_eq!(pier_seen, 0, "pier behind the wall labelled from the wall's pixels");
        assert!(wall_seen > 5000, "wall visible: {wall_seen}");
        assert!(v.index.iter().all(|&i| i < 0 || (i as usize) < n_wall), "pier in front-most index map");
        let back = Camera { position: Vec3::new(25.0, 0.0, 3.0), ..front };
        let v = render(&c, &back, 0.05, &frame(), &p);
        assert!(v.visible.iter().filter(|&&(i, _)| i as usize >= n_wall).count() > 200, "pier visible from behind");
    }

    #[test]
    fn integer_floor_and_ceil_match_libm() {
        for x in [-2.5f32, -2.0, -1.0e-7, 0.0, 1.0e-7, 0.5, 1.0, 3.999, 1023.5, -1023.5] {
            assert_eq!(ifloor(x), x.floor() as i64, "floor {x}");
            assert_eq!(iceil(x), x.ceil() as i64, "ceil {x}");
        }
    }

    #[test]
    fn renders_are_deterministic_and_shaded() {
        let c = plane_cloud();
        let cam = Camera { position: Vec3::new(-10.0, 4.0, 6.0), target: Vec3::new(6.0, 0.0, 3.0), up: Vec3::Z, fov_deg: 60.0, width: 200, height: 150 };
        let a = render(&c, &cam, 0.05, &frame(), &RenderParams::default());
        let b = render(&c, &cam, 0.05, &frame(), &RenderParams::default());
        assert_eq!(a.rgb, b.rgb);
        assert_eq!(a.index, b.index);
        assert_eq!(a.visible, b.visible);
        let wall_px = (0..a.pixels()).find(|&i| a.index[i] >= 0).unwrap();
        assert!(a.normal[wall_px].x < -0.9, "wall normal faces the camera: {}", a.normal[wall_px]);
        assert_ne!(&a.rgb[wall_px * 3..wall_px * 3 + 3], &[255, 255, 255]);
    }
}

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
use crate::geometry::Vec3;
use crate::views::camera::ifloor;
use crate::views::{BridgeFrame, Camera};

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
    /// The points visible in this view (see [`View::visible_pixels`]).
    pub visible: Visible,
}

impl View {
    /// Pixel count.
    pub fn pixels(&self) -> usize {
        (self.width * self.height) as usize
    }

    /// Unit world-frame normal per pixel (zero where empty or unknown), facing the camera,
    /// from the front-most points of the neighbouring pixels ([`pixel_normals`]) of the cloud
    /// the view was rendered from (`points` = its local coordinates): the same values the
    /// renderer shades with. Computed when asked for, not kept: 12 bytes a pixel, 170 MB over
    /// 18 views, was a third of a 1M-point run's peak memory.
    pub fn normals(&self, points: &[Vec3]) -> Vec<Vec3> {
        let position: Vec<Vec3> = self.index.par_iter().map(|&i| if i >= 0 { points[i as usize] } else { Vec3::NAN }).collect();
        pixel_normals(&position, self.width as i64, self.height as i64, self.camera.position)
    }

    /// (point, pixel) for every point visible in this view, in point order, for the cloud
    /// the view was rendered from (`points` = its local coordinates). The pixel is the
    /// point's centre pixel, recomputed with the renderer's own projection.
    pub fn visible_pixels<'a>(&'a self, points: &'a [Vec3], range: std::ops::Range<usize>) -> impl Iterator<Item = (u32, u32)> + 'a {
        let proj = self.camera.projector();
        self.visible.iter_range(range).filter_map(move |i| proj.pixel_of(points[i as usize]).map(|px| (i, px)))
    }
}

/// A set of point indices as a bitset over the cloud: 1 bit per point and view where a list
/// of (point, pixel) pairs took 64 (18 views of a 5M-point scan: 11 MB instead of 390 MB,
/// and the time the kernel took to hand out those pages was most of the rendering time).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Visible {
    words: Vec<u64>,
    count: usize,
}

impl Visible {
    /// Number of points in the set.
    pub fn len(&self) -> usize {
        self.count
    }

    /// Whether the set is empty.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Whether point `i` is in the set.
    pub fn contains(&self, i: usize) -> bool {
        self.words.get(i / 64).is_some_and(|w| w >> (i % 64) & 1 == 1)
    }

    /// Add this set's points to the bitset `words` (one bit per point, grown as needed).
    pub fn add_to(&self, words: &mut Vec<u64>) {
        if words.len() < self.words.len() {
            words.resize(self.words.len(), 0);
        }
        for (w, &m) in words.iter_mut().zip(&self.words) {
            *w |= m;
        }
    }

    /// Remove the points of the bitset `words` from this set.
    pub fn remove(&mut self, words: &[u64]) {
        for (m, &w) in self.words.iter_mut().zip(words) {
            *m &= !w;
        }
        self.count = self.words.iter().map(|w| w.count_ones() as usize).sum();
    }

    /// Points of this set that are not in the bitset `words`.
    pub fn count_outside(&self, words: &[u64]) -> usize {
        self.words.iter().enumerate().map(|(k, &m)| (m & !words.get(k).copied().unwrap_or(0)).count_ones() as usize).sum()
    }

    /// The points in increasing order.
    pub fn iter(&self) -> impl Iterator<Item = u32> + '_ {
        self.iter_range(0..self.words.len() * 64)
    }

    /// The points of `range` in increasing order (`range.start` a multiple of 64).
    pub fn iter_range(&self, range: std::ops::Range<usize>) -> impl Iterator<Item = u32> + '_ {
        debug_assert_eq!(range.start % 64, 0);
        let end = range.end.div_ceil(64).min(self.words.len());
        let start = (range.start / 64).min(end);
        self.words[start..end].iter().enumerate().flat_map(move |(k, &w)| {
            let base = ((start + k) * 64) as u32;
            BitIter(w).map(move |b| base + b).filter(move |&i| (i as usize) < range.end)
        })
    }
}

/// The set bits of a word, lowest first.
struct BitIter(u64);

impl Iterator for BitIter {
    type Item = u32;
    #[inline]
    fn next(&mut self) -> Option<u32> {
        if self.0 == 0 {
            return None;
        }
        let b = self.0.trailing_zeros();
        self.0 &= self.0 - 1;
        Some(b)
    }
}

const EMPTY: u64 = u64::MAX;

/// The window of [`pixel_window`] as one range of row-major pixel indices per row, top to
/// bottom (the same pixels in the same order), for filters that need no offsets and read
/// whole rows of their buffers (the builtin segmenter's smoothing).
pub fn pixel_rows(width: usize, height: usize, x: usize, y: usize, r: i64) -> impl Iterator<Item = std::ops::RangeInclusive<usize>> {
    let (x, y) = (x as i64, y as i64);
    let (x0, x1) = ((x - r).max(0) as usize, (x + r).min(width as i64 - 1) as usize);
    let (y0, y1) = ((y - r).max(0) as usize, (y + r).min(height as i64 - 1) as usize);
    (y0..=y1).map(move |row| row * width + x0..=row * width + x1)
}

/// The pixels of a `width` x `height` image within `r` of pixel (`x`, `y`) in x and in y (a
/// square, clipped at the borders), as (dx, dy, row-major index): the window walk of the
/// image-space filters (the web painter's normals and fill; by rows, [`pixel_rows`]).
pub fn pixel_window(width: usize, height: usize, x: usize, y: usize, r: i64) -> impl Iterator<Item = (i64, i64, usize)> {
    let (x, y) = (x as i64, y as i64);
    (-r..=r).flat_map(move |dy| {
        (-r..=r).filter_map(move |dx| {
            let (xq, yq) = (x + dx, y + dy);
            (xq >= 0 && yq >= 0 && xq < width as i64 && yq < height as i64).then(|| (dx, dy, yq as usize * width + xq as usize))
        })
    })
}

/// Unit normal per pixel from the per-pixel positions `position` (NaN where empty) of a
/// `w` x `h` view seen from `pos`: the cross product of central differences of the pixels 1,
/// 2 or 3 apart (one-sided at an edge), the first scale that spans a plane, turned to face
/// the camera; zero where empty or unknown.
fn pixel_normals(position: &[Vec3], w: i64, h: i64, pos: Vec3) -> Vec<Vec3> {
    let npx = (w * h) as usize;
    let at = |x: i64, y: i64| -> Option<Vec3> {
        if x < 0 || y < 0 || x >= w || y >= h {
            return None;
        }
        let q = position[(y * w + x) as usize];
        (!q.x.is_nan()).then_some(q)
    };
    (0..npx)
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
        .collect()
}

/// Render `cloud` through `camera`. `spacing` is the cloud's point spacing (metres), `frame`
/// gives the height axis for the pseudo-colour.
pub fn render(cloud: &PointCloud, camera: &Camera, spacing: f32, frame: &BridgeFrame, p: &RenderParams) -> View {
    render_with(cloud, camera, spacing, frame, p, None, &mut Scratch::default())
}

/// Working buffers of [`render_with`], kept between the views of one cloud.
///
/// A view's working set (one z-buffer per slice of points, per-pixel positions, each point's
/// centre pixel and depth) is tens of megabytes; allocating it afresh for every view had the
/// kernel zero new pages for a third of the rendering time.
#[derive(Default)]
pub struct Scratch {
    /// Per point (in processing order): centre pixel (u32::MAX: not in the image) and depth.
    proj: Vec<(u32, f32)>,
    /// One z-buffer of `(depth bits << 32) | point` keys per slice of points.
    zbufs: Vec<Vec<u64>>,
    /// World position of each pixel's front-most point (NaN where empty).
    position: Vec<Vec3>,
    /// One visible-point bitset per slice of points.
    bits: Vec<Vec<u64>>,
}

/// [`render`] with a processing order and a caller-owned projection buffer.
///
/// `order` = (points, their indices in the cloud): the points in a spatially coherent order,
/// such as the voxel grid's members. Splatting a scan in acquisition order writes pixels all
/// over the z-buffer; in voxel order neighbouring points hit neighbouring pixels and stay in
/// cache. The result does not depend on the order (ties break on the cloud index). `scratch`
/// is reused across views.
pub fn render_with(
    cloud: &PointCloud,
    camera: &Camera,
    spacing: f32,
    frame: &BridgeFrame,
    p: &RenderParams,
    order: Option<(&[Vec3], &[u32])>,
    scratch: &mut Scratch,
) -> View {
    let Scratch { proj, zbufs, position, bits } = scratch;
    let (pts, ids): (&[Vec3], Option<&[u32]>) = match order {
        Some((pts, ids)) => (pts, Some(ids)),
        None => (&cloud.points, None),
    };
    let id_of = |k: usize| ids.map_or(k, |ids| ids[k] as usize);
    let (w, h) = (camera.width as i64, camera.height as i64);
    let npx = (w * h) as usize;
    let [_, _, fw] = camera.basis();
    let f = camera.focal();
    let pos = camera.position;
    let projector = camera.projector();
    let project = |q: Vec3| projector.project(q);
    let world_r = p.splat_scale * spacing.max(1e-4) * f;
    // One pass: project, splat, and remember each point's centre pixel and depth for the
    // visibility pass (u32::MAX: not in the image). The points are cut into a few slices per
    // thread, each splatted into its own z-buffer without atomics; the buffers are merged by
    // minimum, which does not depend on the order.
    proj.resize(pts.len(), (u32::MAX, 0.0));
    let slices = (2 * rayon::current_num_threads()).clamp(1, pts.len().div_ceil(1 << 16).max(1));
    let per = pts.len().div_ceil(slices).max(1);
    let used = pts.len().div_ceil(per).max(1);
    zbufs.resize_with(used, Vec::new);
    for z in zbufs.iter_mut() {
        z.clear();
        z.resize(npx, EMPTY);
    }
    proj.par_chunks_mut(per).zip(pts.par_chunks(per)).zip(zbufs.par_iter_mut()).enumerate().for_each(|(s, ((proj, pts), zbuf))| {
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
    });
    // Merge into the first buffer.
    let (keys, rest) = zbufs.split_first_mut().expect("at least one slice");
    merge_into(keys, rest, |x, y| x.min(y));
    let keys: &[u64] = keys;
    let index: Vec<i32> = keys.par_iter().map(|&k| if k == EMPTY { -1 } else { (k & 0xFFFF_FFFF) as i32 }).collect();
    let depth: Vec<f32> = keys.par_iter().map(|&k| if k == EMPTY { f32::INFINITY } else { f32::from_bits((k >> 32) as u32) }).collect();

    // Shading (a cloud without colour only): normals from neighbouring pixels' points
    // (central differences where available). Per-pixel positions first: neighbour lookups
    // then stay in a cache-friendly buffer instead of jumping around the cloud.
    position.clear();
    if cloud.color.is_none() {
        position.resize(npx, Vec3::NAN);
        position.par_iter_mut().zip(&index).for_each(|(q, &i)| {
            if i >= 0 {
                *q = cloud.points[i as usize];
            }
        });
    }
    let position: &[Vec3] = position;
    let normal = if cloud.color.is_none() { pixel_normals(position, w, h, pos) } else { Vec::new() };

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
    // Each slice of points marks its visible points in its own bitset over the cloud (the
    // slices' cloud indices interleave), and the bitsets are merged by OR.
    let nwords = cloud.len().div_ceil(64);
    let per = proj.len().div_ceil(2 * rayon::current_num_threads()).max(1 << 16);
    bits.resize_with(proj.len().div_ceil(per).max(1), Vec::new);
    bits.par_iter_mut().for_each(|b| {
        b.clear();
        b.resize(nwords, 0);
    });
    proj.par_chunks(per).zip(bits.par_iter_mut()).enumerate().for_each(|(s, (part, b))| {
        for (j, &(px, z)) in part.iter().enumerate() {
            if px != u32::MAX && z <= depth[px as usize] + tol_abs + tol_rel * z {
                let i = id_of(s * per + j);
                b[i / 64] |= 1 << (i % 64);
            }
        }
    });
    let mut words = vec![0u64; nwords];
    merge_into(&mut words, bits, |x, y| x | y);
    let count = words.par_iter().map(|w| w.count_ones() as usize).sum();
    let visible = Visible { words, count };

    View { camera: *camera, width: camera.width, height: camera.height, rgb, depth, index, visible }
}

/// `out[i] = f(out[i], other[i])` for every buffer in `others` (each at least as long as
/// `out`), in parallel blocks: the merge of the per-slice z-buffers and visibility bitsets.
fn merge_into(out: &mut [u64], others: &[Vec<u64>], f: impl Fn(u64, u64) -> u64 + Sync) {
    const BLOCK: usize = 1 << 14;
    out.par_chunks_mut(BLOCK).enumerate().for_each(|(b, out)| {
        let (at, len) = (b * BLOCK, out.len());
        for other in others {
            for (x, &y) in out.iter_mut().zip(&other[at..at + len]) {
                *x = f(*x, y);
            }
        }
    });
}

/// ceil(x) as an integer, see [`ifloor`](crate::views::camera::ifloor).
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
    use crate::geometry::Rng;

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
        assert!(v.visible.len() > 5000);
        for (i, px) in v.visible_pixels(&c.points, 0..c.len()).step_by(97) {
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
        let pier_seen = v.visible.iter().filter(|&i| i as usize >= n_wall).count();
        let wall_seen = v.visible.iter().filter(|&i| (i as usize) < n_wall).count();
        assert_eq!(pier_seen, 0, "pier behind the wall labelled from the wall's pixels");
        assert!(wall_seen > 5000, "wall visible: {wall_seen}");
        assert!(v.index.iter().all(|&i| i < 0 || (i as usize) < n_wall), "pier in front-most index map");
        let back = Camera { position: Vec3::new(25.0, 0.0, 3.0), ..front };
        let v = render(&c, &back, 0.05, &frame(), &p);
        assert!(v.visible.iter().filter(|&i| i as usize >= n_wall).count() > 200, "pier visible from behind");
    }

    #[test]
    fn visible_sets_list_their_points_by_range() {
        let mut rng = Rng::new(9);
        let n = 1000;
        let members: Vec<u32> = (0..n).filter(|_| rng.chance(0.3)).collect();
        let mut words = vec![0u64; (n as usize).div_ceil(64)];
        for &i in &members {
            words[i as usize / 64] |= 1 << (i % 64);
        }
        let set = Visible { words, count: members.len() };
        assert_eq!(set.iter().collect::<Vec<_>>(), members);
        for (a, b) in [(0, 0), (0, 1), (64, 65), (128, 999), (192, 1000), (960, 5000)] {
            let want: Vec<u32> = members.iter().copied().filter(|&i| i as usize >= a && (i as usize) < b).collect();
            assert_eq!(set.iter_range(a..b).collect::<Vec<_>>(), want, "{a}..{b}");
        }
        assert!(members.iter().all(|&i| set.contains(i as usize)));
        assert!(!set.contains(5000));

        // Against another set over a shorter cloud prefix: what is outside it, and removing it.
        let other: Vec<u32> = (0..700).filter(|_| rng.chance(0.5)).collect();
        let mut other_words = vec![0u64; 11];
        for &i in &other {
            other_words[i as usize / 64] |= 1 << (i % 64);
        }
        let mut seen = Vec::new();
        Visible { words: other_words.clone(), count: other.len() }.add_to(&mut seen);
        assert_eq!(seen, other_words);
        set.add_to(&mut seen);
        assert_eq!(seen.len(), (n as usize).div_ceil(64), "grown to the longer set");
        let outside: Vec<u32> = members.iter().copied().filter(|i| !other.contains(i)).collect();
        assert_eq!(set.count_outside(&other_words), outside.len());
        let mut rest = set.clone();
        rest.remove(&other_words);
        assert_eq!(rest.iter().collect::<Vec<_>>(), outside);
        assert_eq!(rest.len(), outside.len());
        assert_eq!(set.count_outside(&seen), 0);
    }

    #[test]
    fn the_window_by_rows_is_the_window_pixel_by_pixel() {
        for (x, y, r) in [(0, 0, 2), (5, 3, 2), (9, 6, 3), (4, 0, 0), (2, 6, 16)] {
            let rows: Vec<usize> = pixel_rows(10, 7, x, y, r).flatten().collect();
            let window: Vec<usize> = pixel_window(10, 7, x, y, r).map(|(_, _, j)| j).collect();
            assert_eq!(rows, window, "({x}, {y}) r {r}");
        }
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
        let normal = a.normals(&c.points);
        assert!(normal[wall_px].x < -0.9, "wall normal faces the camera: {}", normal[wall_px]);
        assert_ne!(&a.rgb[wall_px * 3..wall_px * 3 + 3], &[255, 255, 255]);
    }
}

/// Rasterisation and index maps.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RenderParams {
    /// Splat radius in units of the point spacing projected at the point's depth.
    pub splat_scale: f32,
    /// Largest splat radius in pixels.
    pub max_splat_px: f32,
    /// A point is visible in a pixel when its depth is within this many metres of the
    /// z-buffer there (plus `depth_tolerance_rel` times the depth).
    pub depth_tolerance: f32,
    /// Depth-proportional part of the tolerance (range noise grows with distance).
    pub depth_tolerance_rel: f32,
    /// Background colour of empty pixels.
    pub background: [u8; 3],
}

impl Default for RenderParams {
    fn default() -> Self {
        RenderParams { splat_scale: 1.0, max_splat_px: 6.0, depth_tolerance: 0.08, depth_tolerance_rel: 0.003, background: [255, 255, 255] }
    }
}

impl RenderParams {
    /// Check ranges; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        use crate::checks::{check_range, MAX_LENGTH_M};
        let r = self;
        check_range("render.splat_scale", r.splat_scale, 0.01, 100.0)?;
        check_range("render.max_splat_px", r.max_splat_px, 0.5, 64.0)?;
        check_range("render.depth_tolerance", r.depth_tolerance, 0.0, MAX_LENGTH_M)?;
        check_range("render.depth_tolerance_rel", r.depth_tolerance_rel, 0.0, 1.0)?;
        Ok(())
    }
}

//! The component visibility rate r_k (§3.2.2, Eqs. 2-5).
//!
//! Reading of the paper, in the bridge frame (horizontal = normal to up): Eq. 2 assigns each
//! point to a segment by the *signed horizontal* angle in [0, 2π) between the viewpoint ->
//! centroid vector n_c and the viewpoint -> point vector n_i (the paper says the angle range
//! is [0, 2π] and divides "according to x and y"), in steps of Δα. Within a segment, points
//! are binned by horizontal distance to the viewpoint (width `bin_width`); each bin's lowest
//! point (Eq. 4, in the (horizontal distance, height) plane) is its prototype; a least-squares
//! line is fitted per segment through the prototypes (a horizontal line through a single
//! prototype). Points within `d_threshold` (perpendicular, in that plane) of their segment's
//! line are the cues P_kg; r_k = |P_kg| / |P_k|. An empty view has rate 0.
//!
//! Two ways to compute it:
//! - [`visibility_rate`] places every visible point (the reference, and the sampled rate of
//!   `views.rate_sample_points`);
//! - [`visibility_rate_voxels`] reads the visible points voxel by voxel and places a voxel's
//!   points only where its bounding box does not decide for all of them at once. A box that
//!   lies in one segment and one distance bin (a cell) and whose bottom is above another box
//!   of the cell entirely holds no prototype (with up +z, above that box's lowest point, which
//!   its bottom gives exactly), and of the boxes that may, only the points not above it are
//!   placed; a box wholly within (or wholly beyond) `d_threshold` of its segment's line holds
//!   only cues (or none). The bounds are widened by
//!   more than the rounding of the per-point arithmetic, so the prototypes, the distance-bin
//!   count and the cues are exactly the reference's for the same centroid direction (tested).
//!   The centroid is the one difference: it comes from each voxel's sum of its points (f64)
//!   instead of a sum of per-point f32 coordinates, so it agrees to about 1e-7 m. On a 5M-point
//!   300 m suspension bridge with 60 ring candidates (110 points a voxel) the view selection
//!   took 3.6-3.8 s point by point and 0.84-0.89 s by voxel, with the same rates to the last
//!   bit (docs/views.md).

use rayon::prelude::*;

use crate::geometry::spatial::voxel::VoxelGrid;
use crate::geometry::{Aabb, DVec3, Vec3};
use crate::views::frame::BridgeFrame;

/// Where a point falls for one viewpoint: its segment, horizontal distance and height.
#[derive(Clone, Copy)]
struct Placer {
    eye: Vec3,
    axis: Vec3,
    across: Vec3,
    up: Vec3,
    /// Horizontal direction to the centroid n_c, (along the axis, across).
    nc: (f32, f32),
    da: f32,
    n_seg: usize,
    /// Up is +z exactly: a point's height from the eye is then its z minus the eye's, rounded
    /// once, so a box's lowest corner gives its lowest point's height exactly.
    up_is_z: bool,
}

impl Placer {
    fn new(eye: Vec3, frame: &BridgeFrame, nc: (f32, f32), delta_alpha_deg: f32) -> Placer {
        let da = delta_alpha_deg.to_radians();
        let n_seg = (std::f32::consts::TAU / da).ceil() as usize;
        Placer { eye, axis: frame.axis, across: frame.across, up: frame.up, nc, da, n_seg, up_is_z: frame.up == Vec3::Z }
    }

    /// (along the axis, across, up) from the eye.
    #[inline]
    fn h2(&self, p: Vec3) -> (f32, f32, f32) {
        let q = p - self.eye;
        (q.dot(self.axis), q.dot(self.across), q.dot(self.up))
    }

    /// Signed horizontal angle from n_c, in [0, 2π).
    #[inline]
    fn angle(&self, x: f32, y: f32) -> f32 {
        let cross = self.nc.0 * y - self.nc.1 * x;
        let dot = self.nc.0 * x + self.nc.1 * y;
        let th = atan2_fast(cross, dot);
        if th < 0.0 {
            th + std::f32::consts::TAU
        } else {
            th
        }
    }

    /// Horizontal distance (the same arithmetic as [`Placer::place`]'s).
    #[inline]
    fn dist(&self, p: Vec3) -> f32 {
        let (x, y, _) = self.h2(p);
        (x * x + y * y).sqrt()
    }

    /// (segment, horizontal distance, height).
    #[inline]
    fn place(&self, p: Vec3) -> (usize, f32, f32) {
        let (x, y, z) = self.h2(p);
        (((self.angle(x, y) / self.da) as usize).min(self.n_seg - 1), (x * x + y * y).sqrt(), z)
    }
}

/// The distance bins and the per-point arithmetic shared by both ways of computing the rate.
struct Bins {
    bw: f32,
    n_bins: usize,
}

impl Bins {
    fn new(max_h: f32, bw: f32) -> Bins {
        Bins { bw, n_bins: ((max_h / bw) as usize + 1).min(1 << 16) }
    }

    #[inline]
    fn of(&self, h: f32) -> usize {
        ((h / self.bw) as usize).min(self.n_bins - 1)
    }
}

/// A prototype table entry: (horizontal distance, height) of the lowest point so far.
type Proto = (f32, f32);
const NO_PROTO: Proto = (0.0, f32::INFINITY);

/// The lower of two prototypes (ties broken by the smaller distance, so the table does not
/// depend on the order points are seen in).
#[inline]
fn lower(a: Proto, b: Proto) -> Proto {
    if b.1 < a.1 || (b.1 == a.1 && b.0 < a.0) {
        b
    } else {
        a
    }
}

/// Per-thread prototype tables over `items`, each adding its points with `add`, merged.
fn prototypes<T: Sync>(items: &[T], len: usize, add: impl Fn(&T, &mut [Proto]) + Sync) -> Vec<Proto> {
    // One table per thread: a table is as long as the segments times the bins (up to
    // hundreds of kilobytes), filling and merging more of them cost more than the points.
    let per_thread = items.len().div_ceil(rayon::current_num_threads()).max(1);
    items
        .par_chunks(per_thread)
        .map(|part| {
            let mut t = vec![NO_PROTO; len];
            for it in part {
                add(it, &mut t);
            }
            t
        })
        .reduce_with(|mut a, b| {
            for (x, y) in a.iter_mut().zip(b) {
                *x = lower(*x, y);
            }
            a
        })
        .unwrap_or_else(|| vec![NO_PROTO; len])
}

/// The least-squares line z = a h + b of each segment's prototypes, and 1 / sqrt(a² + 1).
fn lines(protos: &[Proto], n_seg: usize, n_bins: usize) -> Vec<Option<(f64, f64, f64)>> {
    let mut acc = vec![(0f64, 0f64, 0f64, 0f64, 0usize); n_seg];
    for (k, &(h, z)) in protos.iter().enumerate() {
        if z == f32::INFINITY {
            continue;
        }
        let (h, z) = (h as f64, z as f64);
        let a = &mut acc[k / n_bins];
        a.0 += h;
        a.1 += z;
        a.2 += h * h;
        a.3 += h * z;
        a.4 += 1;
    }
    acc.iter()
        .map(|a| {
            if a.4 == 0 {
                return None;
            }
            let m = a.4 as f64;
            let den = m * a.2 - a.0 * a.0;
            let (slope, icpt) = if a.4 >= 2 && den.abs() > 1e-9 {
                let slope = (m * a.3 - a.0 * a.1) / den;
                (slope, (a.1 - slope * a.0) / m)
            } else {
                (0.0, a.1 / m)
            };
            Some((slope, icpt, (slope * slope + 1.0).sqrt()))
        })
        .collect()
}

/// Whether a placed point is a cue of its segment's line.
// A segment without a line had no finite prototype (only possible for non-finite heights,
// which the readers refuse): its points are no cues.
#[inline]
fn is_cue(lines: &[Option<(f64, f64, f64)>], s: usize, h: f32, z: f32, dt: f64) -> bool {
    lines[s].is_some_and(|(a, b, norm)| (a * h as f64 - z as f64 + b).abs() / norm <= dt)
}

/// What a rate computation found: the parts the tests compare between the two ways.
#[derive(Debug, PartialEq)]
struct RateParts {
    points: usize,
    n_bins: usize,
    protos: Vec<Proto>,
    cues: usize,
}

impl RateParts {
    fn rate(&self) -> f64 {
        if self.points == 0 {
            0.0
        } else {
            self.cues as f64 / self.points as f64
        }
    }
}

/// Component visibility rate r_k (Eqs. 2-5, module documentation) of the visible points
/// `visible` seen from `eye`, every point placed.
pub fn visibility_rate(visible: &[Vec3], eye: Vec3, frame: &BridgeFrame, delta_alpha_deg: f32, bin_width: f32, d_threshold: f32) -> f64 {
    if visible.is_empty() {
        return 0.0;
    }
    let pl = Placer::new(eye, frame, (0.0, 0.0), delta_alpha_deg);
    let (sx, sy) = visible
        .par_chunks(4096)
        .map(|ch| {
            ch.iter().fold((0f64, 0f64), |acc, &p| {
                let (x, y, _) = pl.h2(p);
                (acc.0 + x as f64, acc.1 + y as f64)
            })
        })
        .collect::<Vec<_>>()
        .iter()
        .fold((0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
    let n = visible.len() as f64;
    let pl = Placer { nc: ((sx / n) as f32, (sy / n) as f32), ..pl };
    rate_per_point(visible, &pl, bin_width, d_threshold as f64).rate()
}

fn rate_per_point(visible: &[Vec3], pl: &Placer, bw: f32, dt: f64) -> RateParts {
    const CHUNK: usize = 1 << 15;
    let max_h = visible.par_chunks(CHUNK).map(|ch| ch.iter().fold(0f32, |m, &p| m.max(pl.dist(p)))).reduce(|| 0.0, f32::max);
    let bins = Bins::new(max_h, bw);
    let chunks: Vec<&[Vec3]> = visible.chunks(CHUNK).collect();
    let protos = prototypes(&chunks, pl.n_seg * bins.n_bins, |ch, t| {
        for &p in ch.iter() {
            let (s, h, z) = pl.place(p);
            let e = &mut t[s * bins.n_bins + bins.of(h)];
            *e = lower(*e, (h, z));
        }
    });
    let lines = lines(&protos, pl.n_seg, bins.n_bins);
    let cues = chunks
        .par_iter()
        .map(|ch| {
            ch.iter()
                .filter(|&&p| {
                    let (s, h, z) = pl.place(p);
                    is_cue(&lines, s, h, z, dt)
                })
                .count()
        })
        .sum();
    RateParts { points: visible.len(), n_bins: bins.n_bins, protos, cues }
}

/// Per occupied voxel of a grid: the bounding box of its points and their sum, for
/// [`visibility_rate_voxels`]. Built once per scan (40 bytes a voxel).
pub struct VoxelBounds {
    boxes: Vec<Aabb>,
    sum: Vec<DVec3>,
}

impl VoxelBounds {
    /// The bounds of every occupied voxel of `grid`.
    pub fn new(grid: &VoxelGrid) -> VoxelBounds {
        let (boxes, sum) = (0..grid.len())
            .into_par_iter()
            .map(|v| {
                let pts = grid.member_points(v);
                (Aabb::of_points(pts), pts.iter().map(|p| p.as_dvec3()).sum::<DVec3>())
            })
            .unzip();
        VoxelBounds { boxes, sum }
    }
}

/// What a voxel's bounding box says about its points for one viewpoint.
#[derive(Clone, Copy)]
struct BoxPlace {
    /// The segment of all its points, or `None` when they may fall in several.
    seg: Option<u32>,
    /// Bounds on its points' horizontal distances and heights, widened by the rounding slack
    /// (heights exact when up is +z: the lowest is its lowest point's).
    h: (f32, f32),
    z: (f32, f32),
}

/// Relative slack on a bound, per metre of the corners' distance from the eye. The per-point
/// arithmetic (a subtraction and a dot product in f32) errs by a few 1e-7 of that distance;
/// the slack is 25 times more.
const SLACK_PER_M: f32 = 1e-5;
/// Slack on a bounding angle beyond the coordinates' rounding: `atan2_fast`'s error (2e-4 rad)
/// at the point and at the corner, five times over.
const ANGLE_SLACK: f32 = 1e-3;

impl Placer {
    /// Bounds on where the points of the box `b` fall.
    fn bound(&self, b: &Aabb) -> BoxPlace {
        let (lo, hi) = (b.min, b.max);
        let (mut xr, mut yr, mut zr) = ((f32::INFINITY, f32::NEG_INFINITY), (f32::INFINITY, f32::NEG_INFINITY), (f32::INFINITY, f32::NEG_INFINITY));
        let (mut h_hi, mut th_lo, mut th_hi) = (0f32, f32::INFINITY, f32::NEG_INFINITY);
        let mut far = 0f32;
        for k in 0..8 {
            let c = Vec3::new(if k & 1 == 0 { lo.x } else { hi.x }, if k & 2 == 0 { lo.y } else { hi.y }, if k & 4 == 0 { lo.z } else { hi.z });
            let (x, y, z) = self.h2(c);
            xr = (xr.0.min(x), xr.1.max(x));
            yr = (yr.0.min(y), yr.1.max(y));
            zr = (zr.0.min(z), zr.1.max(z));
            h_hi = h_hi.max((x * x + y * y).sqrt());
            let th = self.angle(x, y);
            th_lo = th_lo.min(th);
            th_hi = th_hi.max(th);
            far = far.max(x.abs() + y.abs() + z.abs());
        }
        let sl = SLACK_PER_M * (far + 1.0);
        // The horizontal distance is convex, so the corners bound it from above; from below,
        // the nearest point of the (x, y) ranges.
        let gap = |r: (f32, f32)| {
            if r.0 > 0.0 {
                r.0
            } else if r.1 < 0.0 {
                -r.1
            } else {
                0.0
            }
        };
        let h_lo = (gap(xr).powi(2) + gap(yr).powi(2)).sqrt() - sl;
        // A box that the eye does not see within a half turn spans the corners' angles
        // (the (x, y) map is linear, so the box's footprint is the corners' convex hull).
        let seg = if h_lo > 0.0 {
            let eps = ANGLE_SLACK + sl / h_lo;
            let (a, b) = (th_lo - eps, th_hi + eps);
            let (s0, s1) = ((a / self.da).floor(), (b / self.da).floor());
            (th_hi - th_lo < std::f32::consts::PI && a >= 0.0 && b < std::f32::consts::TAU && s0 == s1).then_some((s0 as usize).min(self.n_seg - 1) as u32)
        } else {
            None
        };
        let z = if self.up_is_z { zr } else { (zr.0 - sl, zr.1 + sl) };
        BoxPlace { seg, h: (h_lo.max(0.0), h_hi + sl), z }
    }
}

/// [`visibility_rate`] of the points of the voxels `visible` of `grid`, placing a voxel's
/// points only where its bounding box does not decide (module documentation).
#[allow(clippy::too_many_arguments)]
pub fn visibility_rate_voxels(
    grid: &VoxelGrid,
    bounds: &VoxelBounds,
    visible: &[u32],
    eye: Vec3,
    frame: &BridgeFrame,
    delta_alpha_deg: f32,
    bin_width: f32,
    d_threshold: f32,
) -> f64 {
    let n: usize = visible.iter().map(|&v| grid.members(v as usize).len()).sum();
    if n == 0 {
        return 0.0;
    }
    let (e, ax, ac) = (eye.as_dvec3(), frame.axis.as_dvec3(), frame.across.as_dvec3());
    let (sx, sy) = visible.iter().fold((0f64, 0f64), |(sx, sy), &v| {
        let q = bounds.sum[v as usize] - e * grid.members(v as usize).len() as f64;
        (sx + q.dot(ax), sy + q.dot(ac))
    });
    let pl = Placer::new(eye, frame, ((sx / n as f64) as f32, (sy / n as f64) as f32), delta_alpha_deg);
    rate_by_voxels(grid, bounds, visible, &pl, bin_width, d_threshold as f64).rate()
}

fn rate_by_voxels(grid: &VoxelGrid, bounds: &VoxelBounds, visible: &[u32], pl: &Placer, bw: f32, dt: f64) -> RateParts {
    let pts = |v: u32| grid.member_points(v as usize);
    let boxes: Vec<BoxPlace> = visible.par_iter().with_min_len(256).map(|&v| pl.bound(&bounds.boxes[v as usize])).collect();
    // The farthest point, exactly: only a box reaching beyond every box's nearest bound can
    // hold it.
    let reach = boxes.iter().fold(0f32, |m, b| m.max(b.h.0));
    let far: Vec<u32> = visible.iter().zip(&boxes).filter(|(_, b)| b.h.1 >= reach).map(|(&v, _)| v).collect();
    let max_h = far.par_iter().map(|&v| pts(v).iter().fold(0f32, |m, &p| m.max(pl.dist(p)))).reduce(|| 0.0, f32::max);
    let bins = Bins::new(max_h, bw);
    let nb = bins.n_bins;
    // A box in one (segment, bin) cell; its points' bin is that of any of its bounds.
    let cell = |b: &BoxPlace| b.seg.filter(|_| bins.of(b.h.0) == bins.of(b.h.1)).map(|s| s as usize * nb + bins.of(b.h.0));
    // Each cell's lowest box top (with up +z, its lowest box bottom, which is a point's
    // height): a point of the cell above it is not the prototype, and a box of the cell whose
    // bottom is above it holds none. Boxes in one segment but several bins are judged by
    // their bins' highest such top; boxes in several segments are placed point by point.
    let mut top = vec![f32::INFINITY; pl.n_seg * nb];
    for b in &boxes {
        if let Some(c) = cell(b) {
            top[c] = top[c].min(if pl.up_is_z { b.z.0 } else { b.z.1 });
        }
    }
    let low: Vec<(u32, f32)> = visible
        .iter()
        .zip(&boxes)
        .filter_map(|(&v, b)| {
            let cut = match (cell(b), b.seg) {
                (Some(c), _) => top[c],
                (None, Some(s)) => top[s as usize * nb..][bins.of(b.h.0)..=bins.of(b.h.1)].iter().copied().fold(f32::NEG_INFINITY, f32::max),
                (None, None) => f32::INFINITY,
            };
            (b.z.0 <= cut).then_some((v, cut))
        })
        .collect();
    let protos = prototypes(&low, pl.n_seg * nb, |&(v, cut), t| {
        for &p in pts(v) {
            if pl.h2(p).2 > cut {
                continue;
            }
            let (s, h, z) = pl.place(p);
            let e = &mut t[s * nb + bins.of(h)];
            *e = lower(*e, (h, z));
        }
    });
    let lines = lines(&protos, pl.n_seg, nb);
    let cues = visible
        .par_iter()
        .zip(&boxes)
        .with_min_len(256)
        .map(|(&v, b)| {
            let members = pts(v);
            if let Some(s) = b.seg {
                let Some((a, c, norm)) = lines[s as usize] else { return 0 };
                // a h - z + c over the box's corners in the (distance, height) plane.
                let f = [(b.h.0, b.z.0), (b.h.0, b.z.1), (b.h.1, b.z.0), (b.h.1, b.z.1)].map(|(h, z)| a * h as f64 - z as f64 + c);
                let (f_lo, f_hi) = (f.iter().copied().fold(f64::INFINITY, f64::min), f.iter().copied().fold(f64::NEG_INFINITY, f64::max));
                let tiny = 1e-9 * (1.0 + a.abs() * b.h.1 as f64 + (b.z.0 as f64).abs().max((b.z.1 as f64).abs()) + c.abs());
                let d = dt * norm;
                if f_lo.abs().max(f_hi.abs()) + tiny < d {
                    return members.len();
                }
                if f_lo - tiny > d || f_hi + tiny < -d {
                    return 0;
                }
            }
            members
                .iter()
                .filter(|&&p| {
                    let (s, h, z) = pl.place(p);
                    is_cue(&lines, s, h, z, dt)
                })
                .count()
        })
        .sum();
    RateParts { points: visible.iter().map(|&v| pts(v).len()).sum(), n_bins: nb, protos, cues }
}

/// atan2 to about 2e-4 rad (a polynomial on [0, 1] with octant reduction), several times
/// cheaper than `f32::atan2`; only segment membership (5° wide) depends on it.
#[inline]
pub(crate) fn atan2_fast(y: f32, x: f32) -> f32 {
    let (ax, ay) = (x.abs(), y.abs());
    let (mx, mn) = (ax.max(ay), ax.min(ay));
    if mx == 0.0 {
        return 0.0;
    }
    let a = mn / mx;
    let s = a * a;
    let mut r = ((-0.046_496_475 * s + 0.159_314_22) * s - 0.327_622_76) * s * a + a;
    if ay > ax {
        r = std::f32::consts::FRAC_PI_2 - r;
    }
    if x < 0.0 {
        r = std::f32::consts::PI - r;
    }
    if y < 0.0 {
        -r
    } else {
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A frame with its axis `axis_deg` from x and up tilted `tilt_deg` from +z (a scan
    /// whose up is not its z).
    fn frame(axis_deg: f32, tilt_deg: f32) -> BridgeFrame {
        let (s, c) = axis_deg.to_radians().sin_cos();
        let up = Vec3::new(tilt_deg.to_radians().sin(), 0.0, tilt_deg.to_radians().cos());
        let axis = (Vec3::new(c, s, 0.0) - up * up.dot(Vec3::new(c, s, 0.0))).normalize();
        BridgeFrame { center: Vec3::ZERO, up, axis, across: up.cross(axis), box_lo: Vec3::splat(-50.0), box_hi: Vec3::splat(50.0), height_range: (0.0, 20.0) }
    }

    /// A deterministic jumble of a bridge: ground, a deck, piers, a tower, cables, and noise.
    fn scene(n: usize, seed: u64) -> Vec<Vec3> {
        let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let mut r = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 40) as f32 / (1u64 << 24) as f32
        };
        (0..n)
            .map(|i| {
                let (u, v, w) = (r(), r(), r());
                match i % 6 {
                    0 => Vec3::new(-60.0 + 120.0 * u, -30.0 + 60.0 * v, 0.3 * w),
                    1 => Vec3::new(-50.0 + 100.0 * u, -5.0 + 10.0 * v, 10.0 + 0.5 * w),
                    2 => Vec3::new(-20.0 + 40.0 * (u * 3.0).floor() / 3.0 + v, -1.0 + 2.0 * w, 10.0 * r()),
                    3 => Vec3::new(-1.0 + 2.0 * u, -4.0 + 8.0 * v, 40.0 * w),
                    4 => Vec3::new(-50.0 + 100.0 * u, 4.5, 10.5 + 30.0 * (1.0 - (2.0 * u - 1.0).abs())),
                    _ => Vec3::new(-80.0 + 160.0 * u, -80.0 + 160.0 * v, -2.0 + 60.0 * w),
                }
            })
            .collect()
    }

    #[test]
    fn by_voxels_equals_every_point_placed() {
        for (seed, voxel, eye, axis_deg, tilt_deg, da, bw, dt) in [
            (1, 1.0, Vec3::new(-120.0, -40.0, 30.0), 0.0, 0.0, 5.0, 4.0, 2.0),
            (2, 0.3, Vec3::new(0.0, -90.0, 15.0), 30.0, 0.0, 5.0, 1.2, 0.6),
            (3, 2.5, Vec3::new(5.0, 3.0, 12.0), 0.0, 0.0, 5.0, 10.0, 5.0),
            (4, 0.7, Vec3::new(200.0, 10.0, 60.0), 75.0, 0.0, 2.0, 2.8, 1.4),
            (5, 1.0, Vec3::new(0.0, 0.0, -30.0), 0.0, 0.0, 5.0, 4.0, 2.0),
            (6, 1.0, Vec3::new(-120.0, -40.0, 30.0), 10.0, 3.0, 5.0, 4.0, 2.0),
            (7, 0.5, Vec3::new(30.0, 100.0, 20.0), 0.0, 20.0, 5.0, 2.0, 1.0),
        ] {
            // The eye inside the scene (3), below it (5), far at a low angle (4); up not the
            // scan's z (6, 7).
            let points = scene(60_000, seed);
            let grid = VoxelGrid::build(&points, voxel);
            let bounds = VoxelBounds::new(&grid);
            let fr = frame(axis_deg, tilt_deg);
            let visible: Vec<u32> = (0..grid.len() as u32).filter(|v| v % 7 != 3).collect();
            let seen: Vec<Vec3> = visible.iter().flat_map(|&v| grid.member_points(v as usize).iter().copied()).collect();
            // The same centroid direction for both, with n_c pointing at the scene.
            let c = seen.iter().fold(DVec3::ZERO, |a, p| a + (*p - eye).as_dvec3()) / seen.len() as f64;
            let nc = (c.dot(fr.axis.as_dvec3()) as f32, c.dot(fr.across.as_dvec3()) as f32);
            let pl = Placer::new(eye, &fr, nc, da);
            let want = rate_per_point(&seen, &pl, bw, dt as f64);
            let got = rate_by_voxels(&grid, &bounds, &visible, &pl, bw, dt as f64);
            assert!(want.cues > 0 && want.cues < want.points, "seed {seed}: a rate strictly between 0 and 1: {} of {}", want.cues, want.points);
            assert_eq!(got, want, "seed {seed}");
            // The public entry points agree to the centroid's rounding.
            let (a, b) = (visibility_rate(&seen, eye, &fr, da, bw, dt), visibility_rate_voxels(&grid, &bounds, &visible, eye, &fr, da, bw, dt));
            assert!((a - b).abs() < 1e-4, "seed {seed}: {a} vs {b}");
        }
    }

    #[test]
    fn most_voxels_are_decided_by_their_box() {
        // Far from a 1 m grid, a box seldom straddles a 5° segment.
        let points = scene(60_000, 9);
        let grid = VoxelGrid::build(&points, 1.0);
        let bounds = VoxelBounds::new(&grid);
        let pl = Placer::new(Vec3::new(-120.0, -40.0, 30.0), &frame(0.0, 0.0), (1.0, 0.3), 5.0);
        let one = (0..grid.len()).filter(|&v| pl.bound(&bounds.boxes[v]).seg.is_some()).count();
        assert!(one * 10 > grid.len() * 7, "{one} of {} voxels in one segment", grid.len());
    }
}

//! Candidate viewpoints, component visibility rate and view-consensus selection (§3.2.2).
//!
//! Entry points: [`BridgeFrame::estimate`], [`candidates`], [`visibility_rate`] (Eqs. 2-5),
//! [`select`] (Eq. 6 with the paper's 0.2 threshold and [0.2, 5] band).
//!
//! Frame: up is +z of the scan unless `views.up` says otherwise; the longitudinal axis is the
//! principal direction of the occupied voxel centres projected on the plane normal to up;
//! the centre is the bounding-box centre; cameras look at the centre of the structure box.
//!
//! Candidates sit on horizontal ellipses (one ring per elevation) around the centre of the
//! structure box (see [`BridgeFrame::estimate`]), aligned with the bridge axis, semi-axes
//! `half_length + d` and `half_width + d`, `d` the smallest distance for which every candidate
//! sees the whole structure box in its field of view, times `distance_factor`. Candidate k of a ring has azimuth 90° + 360°·k/N from the axis
//! (candidate 0 looks at the side of the bridge); cameras look at the centre with up = +z.

use rayon::prelude::*;

use crate::math::{Aabb, DVec3, Vec3};
use crate::params::{FirstView, ViewParams};
use crate::voxel::VoxelGrid;

/// The bridge's own frame.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BridgeFrame {
    /// Bounding-box centre of the cloud, local frame.
    pub center: Vec3,
    /// Unit up.
    pub up: Vec3,
    /// Unit longitudinal axis (normal to up).
    pub axis: Vec3,
    /// Unit transverse axis, `up x axis`.
    pub across: Vec3,
    /// Structure box, minimum corner in (axis, across, up) coordinates relative to `center`.
    pub box_lo: Vec3,
    /// Structure box, maximum corner.
    pub box_hi: Vec3,
    /// Lowest and highest `up` coordinate of the whole cloud (relative to `center`).
    pub height_range: (f32, f32),
}

/// Occupied voxel centres in (axis, across, up) coordinates relative to `center`.
fn frame_coords(grid: &VoxelGrid, center: Vec3, axis: Vec3, across: Vec3, up: Vec3) -> Vec<Vec3> {
    (0..grid.len())
        .map(|v| {
            let p = grid.center(v) - center;
            Vec3::new(p.dot(axis), p.dot(across), p.dot(up))
        })
        .collect()
}

/// The local ground of a cloud in frame coordinates: the lowest occupied voxel per
/// [`GROUND_CELL`] cell of the horizontal plane; the ground under a point is the minimum over
/// the 3x3 cells around it (so a pier standing in its own cell still finds the ground).
pub struct Ground {
    lo: (f32, f32),
    cells: std::collections::HashMap<(i64, i64), f32>,
}

impl Ground {
    /// From voxel centres in frame coordinates.
    pub fn new(local: &[Vec3]) -> Ground {
        let lo = local.iter().fold((f32::INFINITY, f32::INFINITY), |a, q| (a.0.min(q.x), a.1.min(q.y)));
        let mut g = Ground { lo, cells: std::collections::HashMap::new() };
        for q in local {
            let e = g.cells.entry(g.cell(*q)).or_insert(f32::INFINITY);
            *e = e.min(q.z);
        }
        g
    }

    fn cell(&self, q: Vec3) -> (i64, i64) {
        (((q.x - self.lo.0) / GROUND_CELL) as i64, ((q.y - self.lo.1) / GROUND_CELL) as i64)
    }

    /// Ground height under `q` (frame coordinates).
    pub fn at(&self, q: Vec3) -> f32 {
        let (cx, cy) = self.cell(q);
        let mut g = f32::INFINITY;
        for dx in -1..=1 {
            for dy in -1..=1 {
                if let Some(&z) = self.cells.get(&(cx + dx, cy + dy)) {
                    g = g.min(z);
                }
            }
        }
        g
    }
}

impl BridgeFrame {
    /// Occupied voxel centres of `grid` in this frame's coordinates.
    pub fn voxel_coords(&self, grid: &VoxelGrid) -> Vec<Vec3> {
        frame_coords(grid, self.center, self.axis, self.across, self.up)
    }
}

/// Ground cells for the structure box, metres.
const GROUND_CELL: f32 = 2.0;
/// Voxels at least this high above the local ground belong to the structure box.
const ABOVE_GROUND: f32 = 1.0;

impl BridgeFrame {
    /// Estimate from the occupied voxels of `grid` (centres, so dense near-scanner ground
    /// does not dominate) and the cloud's bounds.
    ///
    /// The structure box is what the cameras must keep in view ("the whole bridge"): the
    /// 0.5-99.5 percentile extents of the voxels standing at least 1 m above the local
    /// ground (lowest voxel within a 3x3 neighbourhood of 2 m cells), down to the ground
    /// beneath them. Scans carry wide margins of ground around a bridge; fitting the views
    /// to the whole cloud would make the bridge small in every image. When fewer than 1% of
    /// the voxels are elevated the whole cloud is the box.
    pub fn estimate(grid: &VoxelGrid, bounds: &Aabb, up: Vec3) -> BridgeFrame {
        Self::estimate_with_structure(grid, bounds, up).0
    }

    /// [`BridgeFrame::estimate`], also returning which occupied voxels stand at least 1 m
    /// above the local ground (the "structure" voxels).
    pub fn estimate_with_structure(grid: &VoxelGrid, bounds: &Aabb, up: Vec3) -> (BridgeFrame, Vec<bool>) {
        let up = up.normalize();
        let center = bounds.center();
        // A horizontal basis.
        let helper = if up.z.abs() < 0.9 { Vec3::Z } else { Vec3::X };
        let e1 = up.cross(helper).normalize();
        let e2 = up.cross(e1).normalize();
        let pts: Vec<(f64, f64)> = (0..grid.len())
            .map(|v| {
                let p = grid.center(v) - center;
                (p.dot(e1) as f64, p.dot(e2) as f64)
            })
            .collect();
        // Principal direction of the 2x2 covariance.
        let (_, theta) = crate::math::principal_axis_2d(&pts);
        let mut axis = (e1 * theta.cos() as f32 + e2 * theta.sin() as f32).normalize();
        // Deterministic sign: the axis points to positive x (or y) of the scan.
        if axis.x < -1e-6 || (axis.x.abs() <= 1e-6 && axis.y < 0.0) {
            axis = -axis;
        }
        let across = up.cross(axis).normalize();
        let local = frame_coords(grid, center, axis, across, up);
        let half_voxel = Vec3::splat(grid.size * 0.5);
        let mut lo = Vec3::splat(f32::INFINITY);
        let mut hi = Vec3::splat(f32::NEG_INFINITY);
        for q in &local {
            lo = lo.min(*q);
            hi = hi.max(*q);
        }
        let height_range = (lo.z - grid.size * 0.5, hi.z + grid.size * 0.5);
        let ground = Ground::new(&local);
        let mut flags = vec![false; local.len()];
        let mut elevated: Vec<(Vec3, f32)> = Vec::new();
        for (q, f) in local.iter().zip(flags.iter_mut()) {
            let g = ground.at(*q);
            if q.z - g >= ABOVE_GROUND {
                *f = true;
                elevated.push((*q, g));
            }
        }
        let (box_lo, box_hi) = if elevated.len() * 100 >= local.len().max(1) {
            let pct = |mut v: Vec<f32>, f: f64| {
                v.sort_by(f32::total_cmp);
                v[((v.len() - 1) as f64 * f).round() as usize]
            };
            let xs: Vec<f32> = elevated.iter().map(|e| e.0.x).collect();
            let ys: Vec<f32> = elevated.iter().map(|e| e.0.y).collect();
            let zs: Vec<f32> = elevated.iter().map(|e| e.0.z).collect();
            let gs: Vec<f32> = elevated.iter().map(|e| e.1).collect();
            (
                Vec3::new(pct(xs.clone(), 0.005), pct(ys.clone(), 0.005), pct(gs, 0.005)) - half_voxel,
                Vec3::new(pct(xs, 0.995), pct(ys, 0.995), pct(zs, 0.995)) + half_voxel,
            )
        } else {
            (lo - half_voxel, hi + half_voxel)
        };
        (BridgeFrame { center, up, axis, across, box_lo, box_hi, height_range }, flags)
    }

    /// The 8 corners of the structure box, local frame.
    pub fn corners(&self) -> [Vec3; 8] {
        let mut out = [Vec3::ZERO; 8];
        for (i, o) in out.iter_mut().enumerate() {
            let pick = |b: usize, k: usize| {
                if i & b != 0 {
                    self.box_hi[k]
                } else {
                    self.box_lo[k]
                }
            };
            *o = self.center + self.axis * pick(1, 0) + self.across * pick(2, 1) + self.up * pick(4, 2);
        }
        out
    }

    /// Centre of the structure box, local frame (what the cameras look at).
    pub fn target(&self) -> Vec3 {
        let m = (self.box_lo + self.box_hi) * 0.5;
        self.center + self.axis * m.x + self.across * m.y + self.up * m.z
    }
}

/// [`Camera::project`] prepared for many points. The renderer and everything that looks a
/// point's pixel up again (the voting) go through this one function, so they agree to the bit.
#[derive(Clone, Copy, Debug)]
pub struct Projector {
    position: Vec3,
    right: Vec3,
    down: Vec3,
    forward: Vec3,
    focal: f32,
    cx: f32,
    cy: f32,
    width: i64,
    height: i64,
}

impl Projector {
    /// Pixel coordinates (u, v) and depth of a local point, when in front of the camera
    /// (depth > 1 mm).
    #[inline(always)]
    pub fn project(&self, q: Vec3) -> Option<(f32, f32, f32)> {
        let v = q - self.position;
        let z = v.dot(self.forward);
        if z <= 1e-3 {
            return None;
        }
        Some((self.focal * v.dot(self.right) / z + self.cx, self.focal * v.dot(self.down) / z + self.cy, z))
    }

    /// The pixel (row-major index) that holds (u, v), when inside the image.
    #[inline(always)]
    pub fn pixel(&self, u: f32, v: f32) -> Option<u32> {
        let (x, y) = (ifloor(u), ifloor(v));
        (x >= 0 && y >= 0 && x < self.width && y < self.height).then_some((y * self.width + x) as u32)
    }

    /// The pixel that holds a local point's projection, when in front and inside.
    #[inline(always)]
    pub fn pixel_of(&self, q: Vec3) -> Option<u32> {
        self.project(q).and_then(|(u, v, _)| self.pixel(u, v))
    }
}

/// floor(x) as an integer without a libm call (baseline x86-64 has no SSE4.1 `roundss`, so
/// `f32::floor` is a function call; it was 7 % of a 5M-point render). Exact for |x| < 2^31.
#[inline(always)]
pub(crate) fn ifloor(x: f32) -> i64 {
    let i = x as i64;
    if (i as f32) > x {
        i - 1
    } else {
        i
    }
}

/// A pinhole camera (OpenCV convention: x right, y down, z forward), local frame.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Camera {
    /// Position.
    pub position: Vec3,
    /// Look-at point.
    pub target: Vec3,
    /// World up used to orient the image.
    pub up: Vec3,
    /// Horizontal field of view, degrees.
    pub fov_deg: f32,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
}

impl Camera {
    /// Rows of the world -> camera rotation: right, down, forward.
    pub fn basis(&self) -> [Vec3; 3] {
        let f = (self.target - self.position).normalize();
        let mut r = f.cross(self.up);
        if r.length_squared() < 1e-10 {
            r = f.cross(Vec3::X);
        }
        let r = r.normalize();
        let down = f.cross(r).normalize();
        [r, down, f]
    }

    /// Focal length in pixels (square pixels).
    pub fn focal(&self) -> f32 {
        self.width as f32 * 0.5 / (self.fov_deg.to_radians() * 0.5).tan()
    }

    /// Intrinsics K (row-major 3x3).
    pub fn intrinsics(&self) -> [[f64; 3]; 3] {
        let f = self.focal() as f64;
        [[f, 0.0, self.width as f64 * 0.5], [0.0, f, self.height as f64 * 0.5], [0.0, 0.0, 1.0]]
    }

    /// Camera coordinates of a local point.
    pub fn to_camera(&self, p: Vec3) -> Vec3 {
        let [r, d, f] = self.basis();
        let q = p - self.position;
        Vec3::new(q.dot(r), q.dot(d), q.dot(f))
    }

    /// Pixel coordinates (u, v) and depth of a local point, when in front of the camera.
    pub fn project(&self, p: Vec3) -> Option<(f32, f32, f32)> {
        self.projector().project(p)
    }

    /// The projection with its basis and focal length worked out once, for many points.
    pub fn projector(&self) -> Projector {
        let [right, down, forward] = self.basis();
        Projector {
            position: self.position,
            right,
            down,
            forward,
            focal: self.focal(),
            cx: self.width as f32 * 0.5,
            cy: self.height as f32 * 0.5,
            width: self.width as i64,
            height: self.height as i64,
        }
    }

    /// World -> camera 4x4 (row-major) in the scan's world coordinates, given the cloud origin.
    pub fn world_to_camera(&self, origin: DVec3) -> [[f64; 4]; 4] {
        let [r, d, f] = self.basis().map(|v| v.as_dvec3());
        let c = origin + self.position.as_dvec3();
        [[r.x, r.y, r.z, -r.dot(c)], [d.x, d.y, d.z, -d.dot(c)], [f.x, f.y, f.z, -f.dot(c)], [0.0, 0.0, 0.0, 1.0]]
    }

    /// True when every point projects inside the image with `margin` (fraction) to spare.
    fn sees_all(&self, pts: &[Vec3], margin: f32) -> bool {
        let tx = (self.fov_deg.to_radians() * 0.5).tan() * (1.0 - margin);
        let ty = tx * self.height as f32 / self.width as f32;
        pts.iter().all(|&p| {
            let c = self.to_camera(p);
            c.z > 0.0 && c.x.abs() <= tx * c.z && c.y.abs() <= ty * c.z
        })
    }
}

/// One candidate viewpoint and what was learnt about it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Candidate {
    /// Index among all candidates (ring-major).
    pub index: usize,
    /// Elevation ring.
    pub ring: usize,
    /// Position in the ring (0..candidates).
    pub k: usize,
    /// Azimuth from the bridge axis, degrees.
    pub azimuth_deg: f32,
    /// Elevation above the horizon, degrees.
    pub elevation_deg: f32,
    /// The camera.
    pub camera: Camera,
    /// Visible occupied voxels.
    pub visible_voxels: usize,
    /// Visible points |P_k|.
    pub visible_points: usize,
    /// Visible voxels standing at least 1 m above the local ground.
    pub structure_voxels: usize,
    /// Component visibility rate r_k (Eq. 5).
    pub rate: f64,
    /// View consensus c (Eq. 6), when computed (r > r_threshold); `null` in JSON for x/0.
    pub consensus: Option<f64>,
    /// Selected for rendering.
    pub selected: bool,
    /// Why it was (not) selected.
    pub reason: String,
}

/// Candidate cameras for `frame`: one ring per elevation, `p.candidates` per ring.
pub fn candidates(frame: &BridgeFrame, p: &ViewParams) -> Vec<Candidate> {
    let n = p.candidates;
    let corners = frame.corners();
    let target = frame.target();
    let half = (frame.box_hi - frame.box_lo) * 0.5;
    let make = |d: f32| -> Vec<Candidate> {
        let (a, b) = (half.x + d, half.y + d);
        let mut out = Vec::new();
        for (ring, &el) in p.elevations_deg.iter().enumerate() {
            for k in 0..n {
                let az = 90.0 + 360.0 * k as f32 / n as f32;
                let (s, c) = az.to_radians().sin_cos();
                let horiz = frame.axis * (a * c) + frame.across * (b * s);
                let h = horiz.length();
                let position = target + horiz + frame.up * (h * el.to_radians().tan());
                let camera = Camera { position, target, up: frame.up, fov_deg: p.fov_deg, width: p.width, height: p.height };
                out.push(Candidate {
                    index: out.len(),
                    ring,
                    k,
                    azimuth_deg: az % 360.0,
                    elevation_deg: el,
                    camera,
                    visible_voxels: 0,
                    visible_points: 0,
                    structure_voxels: 0,
                    rate: 0.0,
                    consensus: None,
                    selected: false,
                    reason: String::new(),
                });
            }
        }
        out
    };
    // Smallest d that keeps the whole box in every candidate's view (bisection).
    let size = half.length().max(1.0);
    let (mut lo, mut hi) = (0.0f32, size);
    while !make(hi).iter().all(|c| c.camera.sees_all(&corners, 0.03)) && hi < size * 1e4 {
        hi *= 2.0;
    }
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if make(mid).iter().all(|c| c.camera.sees_all(&corners, 0.03)) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    make(hi * p.distance_factor)
}

/// Component visibility rate r_k (Eqs. 2-5) of the visible points `visible` seen from `eye`.
///
/// Reading of the paper, in the bridge frame (horizontal = normal to up): Eq. 2 assigns each
/// point to a segment by the *signed horizontal* angle in [0, 2π) between the viewpoint ->
/// centroid vector n_c and the viewpoint -> point vector n_i (the paper says the angle range
/// is [0, 2π] and divides "according to x and y"), in steps of Δα. Within a segment, points
/// are binned by horizontal distance to the viewpoint (width `bin_width`); each bin's lowest
/// point (Eq. 4, in the (horizontal distance, height) plane) is its prototype; a least-squares
/// line is fitted per segment through the prototypes (a horizontal line through a single
/// prototype). Points within `d_threshold` (perpendicular, in that plane) of their segment's
/// line are the cues P_kg; r_k = |P_kg| / |P_k|. An empty view has rate 0.
pub fn visibility_rate(visible: &[Vec3], eye: Vec3, frame: &BridgeFrame, delta_alpha_deg: f32, bin_width: f32, d_threshold: f32) -> f64 {
    let chunks: Vec<&[Vec3]> = visible.chunks(4096).collect();
    visibility_rate_chunks(&chunks, eye, frame, delta_alpha_deg, bin_width, d_threshold)
}

/// [`visibility_rate`] over the visible points given as slices (one per visible voxel, read
/// in place from the voxel grid, so nothing is gathered or copied).
pub fn visibility_rate_chunks(chunks: &[&[Vec3]], eye: Vec3, frame: &BridgeFrame, delta_alpha_deg: f32, bin_width: f32, d_threshold: f32) -> f64 {
    let n: usize = chunks.iter().map(|c| c.len()).sum();
    if n == 0 {
        return 0.0;
    }
    let h2 = |p: Vec3| -> (f32, f32, f32) {
        let q = p - eye;
        (q.dot(frame.axis), q.dot(frame.across), q.dot(frame.up))
    };
    // Centroid, as per-chunk sums added in chunk order: deterministic under rayon.
    let sums: Vec<(f64, f64, f32)> = chunks
        .par_iter()
        .map(|ch| {
            ch.iter().fold((0f64, 0f64, 0f32), |acc, &p| {
                let (x, y, _) = h2(p);
                (acc.0 + x as f64, acc.1 + y as f64, acc.2.max((x * x + y * y).sqrt()))
            })
        })
        .collect();
    let (sx, sy, max_h) = sums.iter().fold((0f64, 0f64, 0f32), |a, b| (a.0 + b.0, a.1 + b.1, a.2.max(b.2)));
    let nc = ((sx / n as f64) as f32, (sy / n as f64) as f32);
    let da = delta_alpha_deg.to_radians();
    let n_seg = (std::f32::consts::TAU / da).ceil() as usize;
    let bw = bin_width;
    let n_bins = ((max_h / bw) as usize + 1).min(1 << 16);
    // (segment, horizontal distance, height) of a point.
    let place = |p: Vec3| -> (usize, f32, f32) {
        let (x, y, z) = h2(p);
        let cross = nc.0 * y - nc.1 * x;
        let dot = nc.0 * x + nc.1 * y;
        let mut th = atan2_fast(cross, dot);
        if th < 0.0 {
            th += std::f32::consts::TAU;
        }
        (((th / da) as usize).min(n_seg - 1), (x * x + y * y).sqrt(), z)
    };
    // Every point placed once, into a flat buffer in chunk order (the prototypes and the
    // cues both read it).
    // (segment, horizontal distance, height) per point.
    type Placed = (u32, f32, f32);
    let mut placed: Vec<Placed> = vec![(0, 0.0, 0.0); n];
    {
        let mut parts: Vec<(&[Vec3], &mut [Placed])> = Vec::with_capacity(chunks.len());
        let mut rest = placed.as_mut_slice();
        for ch in chunks {
            let (a, b) = rest.split_at_mut(ch.len());
            parts.push((ch, a));
            rest = b;
        }
        parts.into_par_iter().with_min_len(64).for_each(|(ch, out)| {
            for (o, &p) in out.iter_mut().zip(ch.iter()) {
                let (s, h, z) = place(p);
                *o = (s as u32, h, z);
            }
        });
    }
    // Prototypes: lowest point per (segment, bin); per-thread tables merged (min is
    // order-independent, ties broken by the smaller distance, so the result is deterministic).
    let lower = |a: (f32, f32), b: (f32, f32)| if b.1 < a.1 || (b.1 == a.1 && b.0 < a.0) { b } else { a };
    let protos = placed
        .par_chunks(1 << 15)
        .fold(
            || vec![(0f32, f32::INFINITY); n_seg * n_bins],
            |mut t, ch| {
                for &(s, h, z) in ch {
                    let b = ((h / bw) as usize).min(n_bins - 1);
                    let e = &mut t[s as usize * n_bins + b];
                    *e = lower(*e, (h, z));
                }
                t
            },
        )
        .reduce(
            || vec![(0f32, f32::INFINITY); n_seg * n_bins],
            |mut a, b| {
                for (x, y) in a.iter_mut().zip(b) {
                    *x = lower(*x, y);
                }
                a
            },
        );
    // Least-squares line z = a h + b per segment.
    let mut lines = vec![None::<(f64, f64)>; n_seg];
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
    for (s, a) in acc.iter().enumerate() {
        if a.4 == 0 {
            continue;
        }
        let m = a.4 as f64;
        let den = m * a.2 - a.0 * a.0;
        lines[s] = Some(if a.4 >= 2 && den.abs() > 1e-9 {
            let slope = (m * a.3 - a.0 * a.1) / den;
            (slope, (a.1 - slope * a.0) / m)
        } else {
            (0.0, a.1 / m)
        });
    }
    let dt = d_threshold as f64;
    let norm: Vec<f64> = lines.iter().map(|l| l.map_or(1.0, |(a, _)| (a * a + 1.0).sqrt())).collect();
    let cues: usize = placed
        .par_chunks(1 << 15)
        .map(|ch| {
            ch.iter()
                // A segment without a line had no finite prototype (only possible for
                // non-finite heights, which the readers refuse): its points are no cues.
                .filter(|&&(s, h, z)| lines[s as usize].is_some_and(|(a, b)| (a * h as f64 - z as f64 + b).abs() / norm[s as usize] <= dt))
                .count()
        })
        .sum();
    cues as f64 / n as f64
}

/// atan2 to about 2e-4 rad (a polynomial on [0, 1] with octant reduction), several times
/// cheaper than `f32::atan2`; only segment membership (5° wide) depends on it.
#[inline]
fn atan2_fast(y: f32, x: f32) -> f32 {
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

/// How the selection was made.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SelectionRule {
    /// Rates were similar: every other candidate.
    Uniform,
    /// Eq. 6: rate above the threshold and consensus in the band.
    Consensus,
    /// The rule left fewer than `min_views`: the highest-rate candidates spread around the ring.
    Fallback,
}

/// The outcome of view selection.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Selection {
    /// Selected candidate indices in view order (view 0 first, the clearest view by
    /// `views.first_view`, then around the ring).
    pub order: Vec<usize>,
    /// Which rule produced it.
    pub rule: SelectionRule,
    /// Coefficient of variation of the rates.
    pub rate_cv: f64,
    /// True when the fallback was used.
    pub fallback: bool,
}

/// View consensus of Eq. 6 for r_i with cyclic neighbours: |r_i - r_prev| / |r_i - r_next|.
/// 0/0 (equal to both neighbours) is 1: perfect consensus; x/0 with x > 0 is +inf (None).
pub fn consensus(prev: f64, r: f64, next: f64) -> Option<f64> {
    let num = (r - prev).abs();
    let den = (r - next).abs();
    const EPS: f64 = 1e-12;
    if den < EPS {
        if num < EPS {
            Some(1.0)
        } else {
            None
        }
    } else {
        Some(num / den)
    }
}

/// Select views from candidates whose `rate` is set (marks `selected`, `consensus`, `reason`).
pub fn select(cands: &mut [Candidate], p: &ViewParams) -> Selection {
    let n = p.candidates;
    let rates: Vec<f64> = cands.iter().map(|c| c.rate).collect();
    let mean = rates.iter().sum::<f64>() / rates.len().max(1) as f64;
    let var = rates.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / rates.len().max(1) as f64;
    let cv = if mean > 0.0 { var.sqrt() / mean } else { 0.0 };
    let mut rule = SelectionRule::Consensus;
    if cv < p.similar_cv as f64 {
        rule = SelectionRule::Uniform;
        for c in cands.iter_mut() {
            c.selected = c.k % 2 == 0;
            c.reason = format!("rates similar (cv {cv:.3} < {}): uniform, every other candidate", p.similar_cv);
        }
    } else {
        for i in 0..cands.len() {
            let (ring, k) = (cands[i].ring, cands[i].k);
            let at = |kk: usize| rates[ring * n + kk];
            let r = rates[i];
            if r <= p.r_threshold as f64 {
                cands[i].reason = format!("rate {r:.3} <= r_threshold {}", p.r_threshold);
                continue;
            }
            let c = consensus(at((k + n - 1) % n), r, at((k + 1) % n));
            cands[i].consensus = c;
            match c {
                Some(c) if c >= p.consensus_min as f64 && c <= p.consensus_max as f64 => {
                    cands[i].selected = true;
                    cands[i].reason = format!("rate {r:.3} > {} and consensus {c:.3} in [{}, {}]", p.r_threshold, p.consensus_min, p.consensus_max);
                }
                Some(c) => cands[i].reason = format!("consensus {c:.3} outside [{}, {}]", p.consensus_min, p.consensus_max),
                None => cands[i].reason = "consensus infinite (equal to the next view, not the previous)".into(),
            }
        }
    }
    let mut chosen: Vec<usize> = cands.iter().filter(|c| c.selected).map(|c| c.index).collect();
    let mut fallback = false;
    if chosen.len() < p.min_views {
        fallback = true;
        rule = SelectionRule::Fallback;
        // Highest rates first, keeping them spread around the ring; relax the spacing
        // until enough are found.
        let mut by_rate: Vec<usize> = (0..cands.len()).collect();
        by_rate.sort_by(|&a, &b| rates[b].total_cmp(&rates[a]).then(a.cmp(&b)));
        let mut sep = (n / p.min_views.max(1)).max(1);
        loop {
            chosen.clear();
            for &i in &by_rate {
                let ok = chosen.iter().all(|&j: &usize| {
                    let d = (cands[i].k as i64 - cands[j].k as i64).rem_euclid(n as i64);
                    d.min(n as i64 - d) as usize >= sep || cands[i].ring != cands[j].ring && sep <= 1
                });
                if ok {
                    chosen.push(i);
                }
                if chosen.len() == p.min_views {
                    break;
                }
            }
            if chosen.len() >= p.min_views || sep == 0 {
                break;
            }
            sep -= 1;
        }
        for c in cands.iter_mut() {
            c.selected = chosen.contains(&c.index);
            if c.selected {
                c.reason = format!("fallback: the rule left fewer than {} views; taken by rate, spread around the ring", p.min_views);
            }
        }
    }
    // View order: around the ring, starting at the clearest selected view.
    let score = |i: usize| match p.first_view {
        FirstView::Rate => rates[i],
        FirstView::Structure => cands[i].structure_voxels as f64,
    };
    let best = *chosen.iter().max_by(|&&a, &&b| score(a).total_cmp(&score(b)).then(b.cmp(&a))).expect("at least one view");
    let bk = cands[best].k;
    chosen.sort_by_key(|&i| (((cands[i].k + n - bk) % n), cands[i].ring));
    Selection { order: chosen, rule, rate_cv: cv, fallback }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cands_with(rates: &[f64]) -> Vec<Candidate> {
        let cam = Camera { position: Vec3::ZERO, target: Vec3::X, up: Vec3::Z, fov_deg: 60.0, width: 100, height: 100 };
        rates
            .iter()
            .enumerate()
            .map(|(i, &r)| Candidate {
                index: i,
                ring: 0,
                k: i,
                azimuth_deg: 0.0,
                elevation_deg: 0.0,
                camera: cam,
                visible_voxels: 0,
                visible_points: 0,
                structure_voxels: i,
                rate: r,
                consensus: None,
                selected: false,
                reason: String::new(),
            })
            .collect()
    }

    #[test]
    fn fast_atan2_is_accurate_everywhere() {
        let mut worst = 0f32;
        for i in 0..100_000 {
            let t = i as f32 / 100_000.0 * std::f32::consts::TAU;
            for r in [1e-3f32, 1.0, 1e4] {
                let (y, x) = (t.sin() * r, t.cos() * r);
                worst = worst.max((atan2_fast(y, x) - y.atan2(x)).abs());
            }
        }
        assert!(worst < 3e-4, "max error {worst}");
        assert_eq!(atan2_fast(0.0, 0.0), 0.0);
    }

    #[test]
    fn consensus_edge_cases() {
        assert_eq!(consensus(0.5, 0.5, 0.5), Some(1.0));
        assert_eq!(consensus(0.4, 0.5, 0.5), None);
        assert_eq!(consensus(0.5, 0.5, 0.7), Some(0.0));
        assert!((consensus(0.3, 0.5, 0.6).unwrap() - 2.0).abs() < 1e-12);
    }

    #[test]
    fn similar_rates_select_every_other() {
        let p = ViewParams { candidates: 8, ..Default::default() };
        let mut c = cands_with(&[0.5, 0.51, 0.5, 0.49, 0.5, 0.5, 0.52, 0.5]);
        let s = select(&mut c, &p);
        assert_eq!(s.rule, SelectionRule::Uniform);
        assert_eq!(s.order.len(), 4);
        assert!(s.order.iter().all(|&i| i % 2 == 0));
    }

    #[test]
    fn consensus_rule_and_order_start_at_the_best_view() {
        let p = ViewParams { candidates: 8, first_view: FirstView::Rate, ..Default::default() };
        //            0    1    2    3    4    5    6    7
        let rates = [0.1, 0.5, 0.6, 0.7, 0.65, 0.3, 0.05, 0.1];
        let mut c = cands_with(&rates);
        let s = select(&mut c, &p);
        assert_eq!(s.rule, SelectionRule::Consensus);
        // 1: |.5-.1|/|.5-.6| = 4 in band; 2: .1/.1 = 1; 3: .1/.05 = 2; 4: .05/.35 = .14 out; 5: .35/.25 = 1.4.
        assert_eq!(s.order, vec![3, 5, 1, 2], "highest rate first, then around the ring");
        assert!(c[4].reason.contains("outside"));
        assert!(c[0].reason.contains("r_threshold"));
        // Starting at the view that sees the most structure instead (here: the highest index).
        let mut c = cands_with(&rates);
        let s = select(&mut c, &ViewParams { first_view: FirstView::Structure, ..p });
        assert_eq!(s.order, vec![5, 1, 2, 3]);
    }

    #[test]
    fn too_few_views_fall_back_to_spread_high_rates() {
        let p = ViewParams { candidates: 12, first_view: FirstView::Rate, ..Default::default() };
        let rates = [0.9, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.8];
        let mut c = cands_with(&rates);
        let s = select(&mut c, &p);
        assert!(s.fallback);
        assert_eq!(s.order.len(), 3);
        assert_eq!(s.order[0], 0, "view 0 is the clearest");
        let ks: Vec<usize> = s.order.clone();
        for a in &ks {
            for b in &ks {
                if a != b {
                    let d = (*a as i64 - *b as i64).rem_euclid(12);
                    assert!(d.min(12 - d) >= 3, "views {ks:?} are not spread");
                }
            }
        }
    }

    #[test]
    fn cameras_project_their_target_to_the_image_centre_and_see_the_box() {
        let frame = BridgeFrame {
            center: Vec3::new(10.0, 5.0, 3.0),
            up: Vec3::Z,
            axis: Vec3::X,
            across: Vec3::Y,
            box_lo: Vec3::new(-40.0, -6.0, -4.0),
            box_hi: Vec3::new(40.0, 6.0, 4.0),
            height_range: (-4.0, 4.0),
        };
        let p = ViewParams::default();
        let cs = candidates(&frame, &p);
        assert_eq!(cs.len(), 20);
        for c in &cs {
            let (u, v, _) = c.camera.project(frame.center).unwrap();
            assert!((u - 512.0).abs() < 0.01 && (v - 384.0).abs() < 0.01, "{u} {v}");
            for corner in frame.corners() {
                let (u, v, _) = c.camera.project(corner).expect("in front");
                assert!((0.0..1024.0).contains(&u) && (0.0..768.0).contains(&v), "candidate {} misses corner: {u} {v}", c.index);
            }
            // Up in the world is up in the image.
            let (_, v_top, _) = c.camera.project(frame.center + Vec3::Z).unwrap();
            assert!(v_top < 384.0);
        }
        // Side views are on the ellipse's minor axis, end views on its major axis.
        let d0 = (cs[0].camera.position - frame.center).truncate().length();
        let d5 = (cs[5].camera.position - frame.center).truncate().length();
        assert!(d5 > d0, "end view {d5} farther than side view {d0}");
    }

    #[test]
    fn visibility_rate_counts_points_on_the_lowest_envelope() {
        let frame = BridgeFrame {
            center: Vec3::ZERO,
            up: Vec3::Z,
            axis: Vec3::X,
            across: Vec3::Y,
            box_lo: Vec3::splat(-20.0),
            box_hi: Vec3::splat(20.0),
            height_range: (0.0, 5.0),
        };
        let mut pts = Vec::new();
        for i in 0..100 {
            for j in 0..100 {
                pts.push(Vec3::new(-10.0 + i as f32 * 0.2, -10.0 + j as f32 * 0.2, 0.0));
                // ground
            }
        }
        let n_ground = pts.len();
        for i in 0..50 {
            for j in 0..50 {
                pts.push(Vec3::new(5.0, -5.0 + i as f32 * 0.2, 1.0 + j as f32 * 0.1));
                // a wall standing on it
            }
        }
        let eye = Vec3::new(-40.0, 0.0, 10.0);
        let r = visibility_rate(&pts[..n_ground], eye, &frame, 5.0, 1.0, 0.3);
        assert!((r - 1.0).abs() < 1e-9, "flat ground is all cues: {r}");
        let r = visibility_rate(&pts, eye, &frame, 5.0, 1.0, 0.3);
        let want = n_ground as f64 / pts.len() as f64;
        assert!((r - want).abs() < 0.02, "wall points are not cues: {r} vs {want}");
        assert_eq!(visibility_rate(&[], eye, &frame, 5.0, 1.0, 0.3), 0.0);
    }

    #[test]
    fn world_to_camera_matches_local_projection() {
        let cam = Camera { position: Vec3::new(-30.0, 2.0, 10.0), target: Vec3::new(5.0, 0.0, 1.0), up: Vec3::Z, fov_deg: 60.0, width: 640, height: 480 };
        let origin = DVec3::new(551234.0, 5412345.0, 10.0);
        let m = cam.world_to_camera(origin);
        let p = Vec3::new(3.0, -1.0, 2.0);
        let w = origin + p.as_dvec3();
        let c: Vec<f64> = (0..3).map(|r| m[r][0] * w.x + m[r][1] * w.y + m[r][2] * w.z + m[r][3]).collect();
        let local = cam.to_camera(p);
        for a in 0..3 {
            assert!((c[a] - local[a] as f64).abs() < 1e-4, "{c:?} vs {local}");
        }
    }
}

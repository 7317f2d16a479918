//! Candidate viewpoints and the component visibility rate (§3.2.2, Eqs. 2-5).
//!
//! Candidates sit on horizontal ellipses (one ring per elevation) around the centre of the
//! structure box (see [`BridgeFrame::estimate`]), aligned with the bridge axis, semi-axes
//! `half_length + d` and `half_width + d`, `d` the smallest distance for which every candidate
//! sees the whole structure box in its field of view, times `distance_factor`. Candidate k of a
//! ring has azimuth 90° + 360°·k/N from the axis (candidate 0 looks at the side of the bridge);
//! cameras look at the centre with up = +z.

use rayon::prelude::*;

use crate::geometry::Vec3;
use crate::views::camera::Camera;
use crate::views::frame::BridgeFrame;
use crate::views::ViewParams;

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
    /// Component visibility rate r_k (Eq. 5). NaN for a coverage planner's tile camera
    /// ([`crate::views::coverage::tile_candidates`]): tiles are not on a ring, so neither the
    /// consensus test nor view 0's choice reads their rate, and it is not computed (it was a
    /// fifth of the selection time on a 5M-point suspension bridge).
    pub rate: f64,
    /// View consensus c (Eq. 6), when computed (r > r_threshold); `null` in JSON for x/0.
    pub consensus: Option<f64>,
    /// Selected for rendering.
    pub selected: bool,
    /// Why it was (not) selected.
    pub reason: String,
    /// For a tile camera of the coverage planner: the stretch of the structure box it frames,
    /// along the bridge axis (box coordinates, metres); `None` for a ring candidate.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tile: Option<[f32; 2]>,
    /// The underside camera ([`crate::views::underside`]): below the bridge, looking up, at
    /// the structure voxels only; not on a ring (`ring` is `usize::MAX`, its rate NaN).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub underside: bool,
}

impl Candidate {
    /// A candidate not yet evaluated (no visibility, rate or selection).
    pub fn new(index: usize, ring: usize, k: usize, azimuth_deg: f32, elevation_deg: f32, camera: Camera, tile: Option<[f32; 2]>) -> Candidate {
        Candidate {
            index,
            ring,
            k,
            azimuth_deg,
            elevation_deg,
            camera,
            visible_voxels: 0,
            visible_points: 0,
            structure_voxels: 0,
            rate: 0.0,
            consensus: None,
            selected: false,
            reason: String::new(),
            tile,
            underside: false,
        }
    }
}

/// Candidate cameras for `frame`: one ring per elevation of `p.elevations_deg`,
/// `p.candidates` per ring.
pub fn candidates(frame: &BridgeFrame, p: &ViewParams) -> Vec<Candidate> {
    rings(frame, p, &p.elevations_deg)
}

/// Candidate rings at the elevations `elevations` (degrees).
pub fn rings(frame: &BridgeFrame, p: &ViewParams, elevations: &[f32]) -> Vec<Candidate> {
    let n = p.candidates;
    let corners = frame.corners();
    let target = frame.target();
    let half = (frame.box_hi - frame.box_lo) * 0.5;
    let make = |d: f32| -> Vec<Candidate> {
        let (a, b) = (half.x + d, half.y + d);
        let mut out = Vec::new();
        for (ring, &el) in elevations.iter().enumerate() {
            for k in 0..n {
                let az = 90.0 + 360.0 * k as f32 / n as f32;
                let (s, c) = az.to_radians().sin_cos();
                let horiz = frame.axis * (a * c) + frame.across * (b * s);
                let h = horiz.length();
                let position = target + horiz + frame.up * (h * el.to_radians().tan());
                let camera = Camera { position, target, up: frame.up, fov_deg: p.fov_deg, width: p.width, height: p.height };
                out.push(Candidate::new(out.len(), ring, k, az % 360.0, el, camera, None));
            }
        }
        out
    };
    // Smallest d that keeps the whole box in every candidate's view.
    let size = half.length().max(1.0);
    let d = smallest_fitting(size, size * 1e4, 40, |d| make(d).iter().all(|c| c.camera.sees_all(&corners, 0.03)));
    make(d * p.distance_factor)
}

/// The smallest distance for which `fits` holds, by doubling from `start` (up to `limit`) and
/// then `iterations` bisection steps; `fits` must be monotone (false, then true, as the
/// camera backs away).
pub(crate) fn smallest_fitting(start: f32, limit: f32, iterations: usize, fits: impl Fn(f32) -> bool) -> f32 {
    let (mut lo, mut hi) = (0.0f32, start);
    while !fits(hi) && hi < limit {
        hi *= 2.0;
    }
    for _ in 0..iterations {
        let mid = 0.5 * (lo + hi);
        if fits(mid) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    hi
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
    visibility_rate_chunks(&chunks, eye, frame, delta_alpha_deg, bin_width, d_threshold, &mut RateScratch::default())
}

/// The per-point placements of [`visibility_rate_chunks`], kept between candidates: a fresh
/// buffer of 12 bytes a point for each candidate is touched page by page every time (on a
/// 5M-point scan's 76 coverage candidates, reusing it took selection from 6.5-7.4 s to
/// 5.3-6.0 s, 2026-12-17).
#[derive(Default)]
pub struct RateScratch(Vec<(u32, f32, f32)>);

/// [`visibility_rate`] over the visible points given as slices (one per visible voxel, read
/// in place from the voxel grid, so nothing is gathered or copied), with `scratch` reused
/// from the previous candidate.
pub fn visibility_rate_chunks(
    chunks: &[&[Vec3]],
    eye: Vec3,
    frame: &BridgeFrame,
    delta_alpha_deg: f32,
    bin_width: f32,
    d_threshold: f32,
    scratch: &mut RateScratch,
) -> f64 {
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
    scratch.0.clear();
    scratch.0.resize(n, (0, 0.0, 0.0));
    let placed: &mut [Placed] = &mut scratch.0;
    {
        let mut parts: Vec<(&[Vec3], &mut [Placed])> = Vec::with_capacity(chunks.len());
        let mut rest = &mut *placed;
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

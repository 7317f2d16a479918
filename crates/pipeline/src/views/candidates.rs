//! Candidate viewpoints and the component visibility rate (§3.2.2, Eqs. 2-5).
//!
//! Candidates sit on horizontal ellipses (one ring per elevation) around the centre of the
//! structure box (see [`BridgeFrame::estimate`]), aligned with the bridge axis, semi-axes
//! `half_length + d` and `half_width + d`, `d` the smallest distance for which every candidate
//! sees the whole structure box in its field of view, times `distance_factor`. Candidate k of a
//! ring has azimuth 90° + 360°·k/N from the axis (candidate 0 looks at the side of the bridge);
//! cameras look at the centre with up = +z. Their visibility rates are [`crate::views::rate`]'s.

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

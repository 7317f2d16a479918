//! The underside view (`views.underside`): a camera under the bridge looking straight up.
//!
//! Every ring and tile camera looks from above the horizon, so the underside of a deck (the
//! soffit and the girders' bottom flanges, a few metres above the ground) is seen by none of
//! them: on the tuning beams 3.7-10.5 % of the points were seen by no view, 99.3-99.4 % of
//! them deck (docs/quality.md), and propagation filled them from their nearest labelled
//! neighbours (1.3 s of a 5M-point beam's 4.3 s of 3D segmentation).
//!
//! A camera below the bridge would see only the ground in front of it, so this view renders
//! the structure voxels alone: those standing at least 1 m above the local ground
//! ([`crate::views::frame::BridgeFrame::estimate_with_structure`]). Ground, low clutter and
//! the bottom metre of each pier are left out of its image, so they get no vote from it; its
//! other points are voted on like any view's.
//!
//! Assumption and check: the view earns its rendering and inference only where the structure
//! has a side the other views miss. It is rendered after them and kept only when it sees at
//! least `views.underside_min_gain` of the cloud's points that no other view sees; on a
//! cable-supported bridge planned by coverage (every point seen) it steps aside, and is not
//! even rendered when the other views miss fewer points than it would have to see.

use crate::cloud::PointCloud;
use crate::geometry::spatial::voxel::VoxelGrid;
use crate::geometry::Vec3;
use crate::views::camera::Camera;
use crate::views::candidates::{smallest_fitting, Candidate};
use crate::views::coverage::frame_tightly;
use crate::views::frame::BridgeFrame;
use crate::views::render::{render_with, RenderParams, Scratch, View};
use crate::views::ViewParams;

/// Elevation of the underside camera, degrees (straight up).
pub const ELEVATION_DEG: f32 = -90.0;

/// The underside camera: below the centre of the structure box, looking straight up, image
/// x along the bridge axis, at the smallest distance that keeps the structure box in view,
/// then turned and zoomed onto the structure voxels ([`frame_tightly`]).
pub fn camera(frame: &BridgeFrame, p: &ViewParams, grid: &VoxelGrid, structure: &[bool]) -> Camera {
    let corners = frame.corners();
    let target = frame.target();
    let half_height = 0.5 * (frame.box_hi.z - frame.box_lo.z);
    // `up` across the bridge: the image's long side then runs along it.
    let place =
        |d: f32| Camera { position: target - frame.up * (half_height + d), target, up: frame.across, fov_deg: p.fov_deg, width: p.width, height: p.height };
    let size = (frame.box_hi - frame.box_lo).length().max(1.0);
    let d = smallest_fitting(size, size * 1e4, 30, |d| place(d).sees_all(&corners, 0.03));
    let cam = place(d * p.distance_factor);
    let pts: Vec<Vec3> = (0..grid.len()).filter(|&v| structure[v]).map(|v| grid.center(v)).collect();
    frame_tightly(&cam, &pts)
}

/// The points of the structure voxels and their indices in the cloud, in voxel order (the
/// only points the underside view renders; see the module notes).
pub fn structure_points(grid: &VoxelGrid, structure: &[bool]) -> (Vec<Vec3>, Vec<u32>) {
    let (mut pts, mut ids) = (Vec::new(), Vec::new());
    for v in (0..grid.len()).filter(|&v| structure[v]) {
        pts.extend_from_slice(grid.member_points(v));
        ids.extend_from_slice(grid.members(v));
    }
    (pts, ids)
}

/// The underside view for a cloud whose other views are `views`: (its candidate, numbered
/// `index`, and the view when it is kept). The candidate records why it was or was not kept.
#[allow(clippy::too_many_arguments)]
pub fn plan(
    cloud: &PointCloud,
    grid: &VoxelGrid,
    structure: &[bool],
    frame: &BridgeFrame,
    spacing: f32,
    views: &[View],
    index: usize,
    p: &ViewParams,
    render_params: &RenderParams,
    scratch: &mut Scratch,
) -> (Candidate, Option<View>) {
    let cam = camera(frame, p, grid, structure);
    let mut c = Candidate::new(index, usize::MAX, 0, 0.0, ELEVATION_DEG, cam, None);
    c.underside = true;
    c.rate = f64::NAN;
    c.visible_voxels = structure.iter().filter(|&&s| s).count();
    c.structure_voxels = c.visible_voxels;
    c.visible_points = (0..grid.len()).filter(|&v| structure[v]).map(|v| grid.members(v).len()).sum();
    let mut seen = Vec::new();
    for o in views {
        o.visible.add_to(&mut seen);
    }
    let n = cloud.len().max(1) as f64;
    let min_gain = format!("views.underside_min_gain {:.2} %", 100.0 * p.underside_min_gain);
    // The view can see at most the points the others miss: when they are too few, it is not
    // rendered (on a bridge planned by coverage, every time).
    let unseen = cloud.len() - seen.iter().map(|w| w.count_ones() as usize).sum::<usize>();
    if unseen == 0 || (unseen as f64 / n) < p.underside_min_gain as f64 {
        c.reason = format!("underside: the other views miss only {unseen} points ({:.2} %); not kept, not rendered ({min_gain})", 100.0 * unseen as f64 / n);
        return (c, None);
    }
    let (pts, ids) = structure_points(grid, structure);
    let mut view = render_with(cloud, &cam, spacing, frame, render_params, Some((&pts, &ids)), scratch);
    drop((pts, ids));
    let gain = view.visible.count_outside(&seen);
    if p.underside_fill_only {
        view.visible.remove(&seen);
    }
    let share = gain as f64 / n;
    let keep = share >= p.underside_min_gain as f64 && gain > 0;
    c.selected = keep;
    c.reason = format!("underside: sees {gain} points ({:.2} %) no other view sees; {} ({min_gain})", 100.0 * share, if keep { "kept" } else { "not kept" });
    (c, keep.then_some(view))
}

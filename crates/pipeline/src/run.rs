//! The pipeline's stages put together.
//!
//! [`multiview`]: voxelise, candidate viewpoints, visible voxels (DDA), visibility rates,
//! view-consensus selection and rendering of the selected views (§3.2). The `views` command,
//! the `segment` command and the service all call this one function, so they see the same
//! views for the same cloud and parameters.

use std::time::Instant;

use crate::cloud::PointCloud;
use crate::error::{Error, Result};
use crate::geometry::spatial::kdtree::estimate_spacing;
use crate::geometry::spatial::voxel::VoxelGrid;
use crate::params::Params;
use crate::progress::Progress;
use crate::views::auto_voxel_size;
use crate::views::render::{render_with, View};
use crate::views::visibility::visible_voxels;
use crate::views::{candidates, select, visibility_rate, visibility_rate_chunks, BridgeFrame, Candidate, Selection};

/// Fewest points the pipeline accepts.
pub const MIN_POINTS: usize = 100;

/// Timings of the multi-view projection, seconds.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MultiviewTimings {
    /// Spacing estimate and voxelisation.
    pub voxelise: f64,
    /// DDA visibility for all candidates.
    pub visibility: f64,
    /// Visibility rates and selection.
    pub selection: f64,
    /// Rendering the selected views.
    pub render: f64,
}

/// Result of the multi-view projection.
#[derive(Clone, Debug)]
pub struct Multiview {
    /// Median point spacing, metres.
    pub spacing: f32,
    /// Voxel size used, metres.
    pub voxel_size: f32,
    /// Occupied voxels.
    pub occupied_voxels: usize,
    /// The bridge frame.
    pub frame: BridgeFrame,
    /// Every candidate with its rate, consensus and selection.
    pub candidates: Vec<Candidate>,
    /// The selection (view order).
    pub selection: Selection,
    /// Per candidate, the DDA-visible flag of every voxel (the points of a voxel are
    /// `grid.members(v)`; [`crate::views::visibility::visible_points`] lists them), for studies and
    /// coverage.
    pub visible: Vec<Vec<bool>>,
    /// Rendered selected views, in view order.
    pub views: Vec<View>,
    /// The voxel grid (the segmenter's features and the voting use it).
    pub grid: VoxelGrid,
    /// Stage timings.
    pub timings: MultiviewTimings,
}

/// Run the multi-view projection on `cloud`.
pub fn multiview(cloud: &PointCloud, params: &Params, progress: &dyn Progress) -> Result<Multiview> {
    params.validate().map_err(Error::InvalidParams)?;
    if cloud.len() < MIN_POINTS {
        return Err(Error::TooFewPoints { points: cloud.len(), min: MIN_POINTS });
    }
    let vp = &params.views;
    let t0 = Instant::now();
    progress.start("voxelising", 1);
    let bounds = cloud.bounds();
    if !bounds.size().is_finite() {
        return Err(Error::Degenerate("the points' extent is not finite".into()));
    }
    if bounds.size().max_element() <= 0.0 {
        return Err(Error::Degenerate("all points coincide".into()));
    }
    let spacing = estimate_spacing(&cloud.points, 200_000).max(bounds.size().length() * 1e-5);
    let l = auto_voxel_size(&bounds, spacing, vp);
    let grid = VoxelGrid::build(&cloud.points, l);
    let (frame, structure) = BridgeFrame::estimate_with_structure(&grid, &bounds, glam::Vec3::from_array(vp.up));
    progress.advance(1);
    let t_vox = t0.elapsed().as_secs_f64();

    let t1 = Instant::now();
    let mut cands = candidates(&frame, vp);
    progress.start("visibility", cands.len() as u64);
    let mut visible = Vec::with_capacity(cands.len());
    let bin = vp.bin_width.unwrap_or(4.0 * l);
    let dth = vp.d_threshold.unwrap_or(2.0 * l);
    let mut t_rate = 0.0;
    for c in cands.iter_mut() {
        let vis = visible_voxels(&grid, c.camera.position, vp.visibility_skip_voxels);
        c.visible_voxels = vis.iter().filter(|&&v| v).count();
        c.structure_voxels = vis.iter().zip(&structure).filter(|(&v, &s)| v && s).count();
        let chunks: Vec<&[glam::Vec3]> = vis.iter().enumerate().filter(|(_, &v)| v).map(|(v, _)| grid.member_points(v)).collect();
        c.visible_points = chunks.iter().map(|c| c.len()).sum();
        let tr = Instant::now();
        let n_vis = c.visible_points;
        c.rate = if vp.rate_sample_points > 0 && n_vis > vp.rate_sample_points {
            let stride = n_vis.div_ceil(vp.rate_sample_points);
            let sample: Vec<glam::Vec3> = chunks.iter().flat_map(|c| c.iter().copied()).step_by(stride).collect();
            visibility_rate(&sample, c.camera.position, &frame, vp.delta_alpha_deg, bin, dth)
        } else {
            visibility_rate_chunks(&chunks, c.camera.position, &frame, vp.delta_alpha_deg, bin, dth)
        };
        visible.push(vis);
        t_rate += tr.elapsed().as_secs_f64();
        progress.advance(1);
    }
    let t_vis = t1.elapsed().as_secs_f64() - t_rate;

    let t2 = Instant::now();
    let selection = select(&mut cands, vp);
    let t_sel = t2.elapsed().as_secs_f64() + t_rate;

    let t3 = Instant::now();
    progress.start("rendering", selection.order.len() as u64);
    let mut views = Vec::with_capacity(selection.order.len());
    let mut scratch = crate::views::render::Scratch::default();
    for &ci in &selection.order {
        views.push(render_with(cloud, &cands[ci].camera, spacing, &frame, &params.render, Some(grid.ordered()), &mut scratch));
        progress.advance(1);
    }
    let t_ren = t3.elapsed().as_secs_f64();
    Ok(Multiview {
        spacing,
        voxel_size: l,
        occupied_voxels: grid.len(),
        frame,
        candidates: cands,
        selection,
        visible,
        views,
        grid,
        timings: MultiviewTimings { voxelise: t_vox, visibility: t_vis, selection: t_sel, render: t_ren },
    })
}

/// Check a user's prompt mask against view 0: its size, its values (class ids of the
/// vocabulary, or `allowed` when given, and 255), and that it annotates at least one pixel
/// with a point behind it.
pub fn validate_prompt(mask: &crate::infer::Mask, view0: &View, allowed: Option<&[u8]>) -> Result<()> {
    validate_prompt_against(mask, view0.width, view0.height, &view0.index, allowed)
}

/// [`validate_prompt`] against view 0's size and pixel -> point index map (-1: no point).
pub fn validate_prompt_against(mask: &crate::infer::Mask, width: u32, height: u32, index: &[i32], allowed: Option<&[u8]>) -> Result<()> {
    use crate::labels::{Class, UNANNOTATED};
    if mask.width != width || mask.height != height {
        return Err(Error::Prompt(format!("the mask is {}x{} but view 0 is {width}x{height} (render it with the same parameters)", mask.width, mask.height)));
    }
    let mut bad: Vec<u8> =
        mask.data.iter().copied().filter(|&c| c != UNANNOTATED && Class::from_id(c).is_none_or(|cl| allowed.is_some_and(|a| !a.contains(&cl.id())))).collect();
    bad.sort_unstable();
    bad.dedup();
    if !bad.is_empty() {
        let known = match allowed {
            Some(a) => a.iter().map(|&c| format!("{c} {}", Class::from_id(c).map_or("?", |c| c.name()))).collect::<Vec<_>>().join(", "),
            None => crate::labels::CLASS_NAMES.iter().enumerate().map(|(i, n)| format!("{i} {n}")).collect::<Vec<_>>().join(", "),
        };
        return Err(Error::Prompt(format!("unknown class ids {bad:?}; allowed: {known}, 255 not annotated")));
    }
    if !mask.data.iter().zip(index).any(|(&c, &i)| c != UNANNOTATED && i >= 0) {
        return Err(Error::Prompt("no annotated pixel lies on a point of view 0".into()));
    }
    Ok(())
}

/// Timings of the 2D inference and 3D segmentation, seconds.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SegmentTimings {
    /// 2D inference over all views.
    pub inference: f64,
    /// Voting and propagation.
    pub voting: f64,
    /// Refinement (§3.4.2).
    pub refine: f64,
}

/// Result of [`segment`].
#[derive(Clone, Debug)]
pub struct Segmentation {
    /// One label per input point, in input order.
    pub labels: Vec<u8>,
    /// Per-view masks (view 0: the prompt).
    pub masks: Vec<crate::infer::Mask>,
    /// Points decided by the votes.
    pub decided: usize,
    /// How the rest were labelled.
    pub propagation: crate::segment3d::vote::Propagation,
    /// What the refinement changed.
    pub refine: crate::segment3d::refine::RefineReport,
    /// The labels after voting and propagation, before refinement (for before/after reports).
    pub voted: Vec<u8>,
    /// Stage timings.
    pub timings: SegmentTimings,
}

/// 2D inference with cross-view self-prompt fusion, then back-projection, hard voting and
/// propagation, then refinement: every point of `cloud` gets a label. `prompt` is the user's mask of view 0.
pub fn segment(
    cloud: &PointCloud,
    mv: &Multiview,
    seg: &dyn crate::infer::Segmenter,
    prompt: &crate::infer::Mask,
    params: &Params,
    cancelled: &dyn Fn() -> bool,
    progress: &dyn Progress,
) -> Result<Segmentation> {
    params.validate().map_err(Error::InvalidParams)?;
    let view0 = mv.views.first().ok_or_else(|| Error::Degenerate("no views".into()))?;
    validate_prompt(prompt, view0, None)?;
    let t0 = Instant::now();
    progress.start("segmenting views", mv.views.len() as u64);
    progress.advance(1);
    let masks = crate::infer::fusion::propagate(seg, &mv.views, prompt, params.fusion, cancelled, &mut |_| progress.advance(1)).map_err(|e| match e {
        crate::infer::fusion::FusionError::Segment { view, source } => Error::Segmenter { view, message: source.to_string() },
        crate::infer::fusion::FusionError::Pipeline(e) => e,
    })?;
    let t_inf = t0.elapsed().as_secs_f64();
    if cancelled() {
        return Err(Error::Cancelled);
    }
    let t1 = Instant::now();
    progress.start("voting", 1);
    let votes = crate::segment3d::vote::count(&cloud.points, &mv.views, &masks);
    let decided = crate::segment3d::vote::decide(&votes, params.vote.rule);
    let n_decided = decided.iter().filter(|d| d.is_some()).count();
    let cap = params.vote.cap(mv.voxel_size);
    let (mut labels, propagation) = crate::segment3d::vote::propagate(&cloud.points, &decided, params.vote.propagate_k, cap);
    progress.advance(1);
    let t_vote = t1.elapsed().as_secs_f64();
    if cancelled() {
        return Err(Error::Cancelled);
    }
    let t2 = Instant::now();
    progress.start("refining", 1);
    let voted = labels.clone();
    let refine = crate::segment3d::refine::refine(&cloud.points, &mut labels, mv.frame.up, mv.voxel_size, &params.refine);
    progress.advance(1);
    let timings = SegmentTimings { inference: t_inf, voting: t_vote, refine: t2.elapsed().as_secs_f64() };
    Ok(Segmentation { labels, masks, decided: n_decided, propagation, refine, voted, timings })
}

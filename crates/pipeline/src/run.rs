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
use crate::labels::Label;
use crate::params::Params;
use crate::progress::Progress;
use crate::segment3d::{timed, StepTimings};
use crate::views::auto_voxel_size;
use crate::views::candidates::rings;
use crate::views::coverage::{frame_tightly, in_view, select_coverage, tile_candidates};
use crate::views::render::{render_with, View};
use crate::views::visibility::visible_voxels;
use crate::views::{candidates, select, visibility_rate, visibility_rate_voxels, BridgeFrame, Candidate, Selection, SelectionMode, VoxelBounds};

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
    /// coverage; for the underside camera, the structure voxels it renders.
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
    let coverage_mode = vp.selection.resolve(frame.box_hi.x - frame.box_lo.x, vp) == SelectionMode::Coverage;
    let mut cands = if coverage_mode {
        let mut c = rings(&frame, vp, &vp.coverage_elevations_deg);
        let size = frame.box_hi - frame.box_lo;
        let tiles = tile_candidates(&frame, vp, vp.tile_length_for(size.y, size.z), c.len());
        c.extend(tiles);
        c
    } else {
        candidates(&frame, vp)
    };
    progress.start("visibility", cands.len() as u64);
    let mut visible = Vec::with_capacity(cands.len());
    let mut seen = Vec::new();
    let bin = vp.bin_width.unwrap_or(4.0 * l);
    let dth = vp.d_threshold.unwrap_or(2.0 * l);
    let mut t_rate = 0.0;
    // Only ring candidates' rates are computed.
    let vbounds = cands.iter().any(|c| c.tile.is_none()).then(|| VoxelBounds::new(&grid));
    for c in cands.iter_mut() {
        let vis = visible_voxels(&grid, c.camera.position, vp.visibility_skip_voxels);
        c.visible_voxels = vis.iter().filter(|&&v| v).count();
        c.structure_voxels = vis.iter().zip(&structure).filter(|(&v, &s)| v && s).count();
        let vis_idx: Vec<u32> = (0..grid.len() as u32).filter(|&v| vis[v as usize]).collect();
        c.visible_points = vis_idx.iter().map(|&v| grid.members(v as usize).len()).sum();
        let tr = Instant::now();
        let n_vis = c.visible_points;
        c.rate = if c.tile.is_some() {
            f64::NAN
        } else if vp.rate_sample_points > 0 && n_vis > vp.rate_sample_points {
            let stride = n_vis.div_ceil(vp.rate_sample_points);
            let sample: Vec<glam::Vec3> = vis_idx.iter().flat_map(|&v| grid.member_points(v as usize).iter().copied()).step_by(stride).collect();
            visibility_rate(&sample, c.camera.position, &frame, vp.delta_alpha_deg, bin, dth)
        } else {
            let vb = vbounds.as_ref().expect("bounds when rates are computed by voxel");
            visibility_rate_voxels(&grid, vb, &vis_idx, c.camera.position, &frame, vp.delta_alpha_deg, bin, dth)
        };
        t_rate += tr.elapsed().as_secs_f64();
        if coverage_mode {
            if vp.tight_framing {
                let stretch = c.tile.map(|[a, b]| (a - l, b + l));
                let pts: Vec<glam::Vec3> = (0..grid.len())
                    .filter(|&v| vis[v] && structure[v])
                    .map(|v| grid.center(v))
                    .filter(|&q| stretch.is_none_or(|(a, b)| (a..=b).contains(&(q - frame.center).dot(frame.axis))))
                    .collect();
                c.camera = frame_tightly(&c.camera, &pts);
            }
            seen.push(in_view(&grid, &c.camera, &vis, vp.coverage_max_m_per_px.unwrap_or(f32::INFINITY)));
        }
        visible.push(vis);
        progress.advance(1);
    }
    let t_vis = t1.elapsed().as_secs_f64() - t_rate;

    let t2 = Instant::now();
    let selection = if coverage_mode {
        let weight: Vec<u32> = (0..grid.len()).map(|v| if structure[v] { grid.members(v).len() as u32 } else { 0 }).collect();
        select_coverage(&mut cands, &seen, &weight, vp)
    } else {
        select(&mut cands, vp)
    };
    drop(seen);
    let t_sel = t2.elapsed().as_secs_f64() + t_rate;

    let t3 = Instant::now();
    progress.start("rendering", (selection.order.len() + vp.underside as usize) as u64);
    let mut views = Vec::with_capacity(selection.order.len());
    let mut scratch = crate::views::render::Scratch::default();
    for &ci in &selection.order {
        views.push(render_with(cloud, &cands[ci].camera, spacing, &frame, &params.render, Some(grid.ordered()), &mut scratch));
        progress.advance(1);
    }
    let mut selection = selection;
    if vp.underside {
        let (c, view) = crate::views::underside::plan(cloud, &grid, &structure, &frame, spacing, &views, cands.len(), vp, &params.render, &mut scratch);
        if let Some(view) = view {
            selection.order.push(c.index);
            views.push(view);
        }
        cands.push(c);
        visible.push(structure);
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
pub fn validate_prompt(mask: &crate::infer::Mask, view0: &View, allowed: Option<&[Label]>) -> Result<()> {
    validate_prompt_against(mask, view0.width, view0.height, &view0.index, allowed)
}

/// [`validate_prompt`] against view 0's size and pixel -> point index map (-1: no point).
pub fn validate_prompt_against(mask: &crate::infer::Mask, width: u32, height: u32, index: &[i32], allowed: Option<&[Label]>) -> Result<()> {
    use crate::labels::UNANNOTATED;
    if mask.width != width || mask.height != height {
        return Err(Error::Prompt(format!("the mask is {}x{} but view 0 is {width}x{height} (render it with the same parameters)", mask.width, mask.height)));
    }
    let mut bad: Vec<u8> = mask
        .data
        .iter()
        .copied()
        .filter(|&c| c != UNANNOTATED && c.class().is_none_or(|cl| allowed.is_some_and(|a| !a.contains(&cl.label()))))
        .map(Label::id)
        .collect();
    bad.sort_unstable();
    bad.dedup();
    if !bad.is_empty() {
        let known = match allowed {
            Some(a) => a.iter().map(|&c| format!("{} {c}", c.id())).collect::<Vec<_>>().join(", "),
            None => crate::labels::CLASS_NAMES.iter().enumerate().map(|(i, n)| format!("{i} {n}")).collect::<Vec<_>>().join(", "),
        };
        return Err(Error::Prompt(format!("unknown class ids {bad:?}; allowed: {known}, 255 not annotated")));
    }
    if !mask.data.iter().zip(index).any(|(&c, &i)| c != UNANNOTATED && i >= 0) {
        return Err(Error::Prompt("no annotated pixel lies on a point of view 0".into()));
    }
    Ok(())
}

/// A class annotated on fewer pixels (with a point behind them) than this is reported as
/// sparse. 50 pixels is a few brush dots at 1024 x 768; the builtin segmenter samples up to
/// `builtin.samples_per_class` (4000) pixels per class, and measured on the synthetic suite a
/// class with a few dozen training pixels is often confused with its neighbour (docs/quality.md).
pub const FEW_PROMPT_PIXELS: usize = 50;

/// What a prompt annotates, for the user to see before trusting the result: the 2D
/// segmenters predict only the classes the prompt annotates, so a class left unpainted
/// cannot appear in the result (refinement only moves points between classes it already has,
/// and to other).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct PromptReport {
    /// Annotated pixels on a point, per class name (annotated classes only).
    pub pixels: std::collections::BTreeMap<String, usize>,
    /// Share of view 0's pixels with a point that are annotated.
    pub annotated_share: f64,
    /// The classes the result can contain: those annotated.
    pub can_contain: Vec<String>,
    /// Classes of the vocabulary (or of `classes`, when given) not annotated at all.
    pub missing: Vec<String>,
    /// Annotated classes with fewer than [`FEW_PROMPT_PIXELS`] pixels.
    pub few: Vec<String>,
    /// One sentence per missing or sparse class.
    pub warnings: Vec<String>,
}

/// The [`PromptReport`] of `mask` over view 0's index map `index` (-1: no point).
pub fn prompt_report(mask: &crate::infer::Mask, index: &[i32], allowed: Option<&[Label]>) -> PromptReport {
    prompt_report_views(&[(mask, index)], allowed)
}

/// The [`PromptReport`] of several prompts, each a mask over its view's index map: pixels
/// are summed over the views.
pub fn prompt_report_views(prompts: &[(&crate::infer::Mask, &[i32])], allowed: Option<&[Label]>) -> PromptReport {
    use crate::labels::{CLASS_NAMES, NUM_CLASSES, UNANNOTATED};
    let mut counts = [0usize; NUM_CLASSES];
    let mut on_points = 0usize;
    for (mask, index) in prompts {
        for (&c, &i) in mask.data.iter().zip(index.iter()) {
            if i < 0 {
                continue;
            }
            on_points += 1;
            if c != UNANNOTATED && c.class().is_some() {
                counts[c.index()] += 1;
            }
        }
    }
    let considered: Vec<usize> = match allowed {
        Some(a) => a.iter().filter(|c| c.class().is_some()).map(|c| c.index()).collect(),
        None => (0..NUM_CLASSES).collect(),
    };
    let pixels = (0..NUM_CLASSES).filter(|&c| counts[c] > 0).map(|c| (CLASS_NAMES[c].to_string(), counts[c])).collect();
    let can_contain: Vec<String> = (0..NUM_CLASSES).filter(|&c| counts[c] > 0).map(|c| CLASS_NAMES[c].to_string()).collect();
    let missing: Vec<String> = considered.iter().filter(|&&c| counts[c] == 0).map(|&c| CLASS_NAMES[c].to_string()).collect();
    let few: Vec<String> = (0..NUM_CLASSES).filter(|&c| counts[c] > 0 && counts[c] < FEW_PROMPT_PIXELS).map(|c| CLASS_NAMES[c].to_string()).collect();
    let mut warnings: Vec<String> = Vec::new();
    if !missing.is_empty() {
        warnings.push(format!(
            "not annotated in the prompt, so the result cannot contain them: {} (paint each where it is visible, if the scan has any)",
            missing.join(", ")
        ));
    }
    warnings.extend(few.iter().map(|c| {
        let n = counts[CLASS_NAMES.iter().position(|x| x == c).expect("a class name")];
        format!("class {c} has only {n} annotated pixels (fewer than {FEW_PROMPT_PIXELS}): expect it to be confused with its neighbours")
    }));
    let annotated: usize = counts.iter().sum();
    PromptReport { pixels, annotated_share: if on_points == 0 { 0.0 } else { annotated as f64 / on_points as f64 }, can_contain, missing, few, warnings }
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
    /// Voting's steps: `count` (back-projection), `decide`, `unseen` (the segmenter's own
    /// prediction, when `vote.unseen` asks for it), `propagate`, in wall seconds.
    pub voting_steps: StepTimings,
    /// Refinement's steps ([`crate::segment3d::refine::refine_timed`]).
    pub refine_steps: StepTimings,
}

/// Result of [`segment`].
#[derive(Clone, Debug)]
pub struct Segmentation {
    /// One label per input point, in input order.
    pub labels: Vec<Label>,
    /// Per-view masks (the prompt views: their prompts).
    pub masks: Vec<crate::infer::Mask>,
    /// The views the user annotated (view 0 unless told otherwise).
    pub prompt_views: Vec<usize>,
    /// Points decided by the votes.
    pub decided: usize,
    /// Points no view saw labelled by the segmenter's own prediction (`vote.unseen`).
    pub classified_unseen: usize,
    /// Pixels of the prompt views' masks that the user left unannotated and `prompt_grow`
    /// filled (summed over the prompt views; 0 for a full mask).
    pub prompt_grown: usize,
    /// How the rest were labelled.
    pub propagation: crate::segment3d::vote::Propagation,
    /// Share of points seen by no view, one, two or more.
    pub coverage: crate::views::Coverage,
    /// What the refinement changed.
    pub refine: crate::segment3d::refine::RefineReport,
    /// The labels after voting and propagation, before refinement (for before/after reports).
    pub voted: Vec<Label>,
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
    segment_with_prompts(cloud, mv, seg, &[(0, prompt.clone())], params, cancelled, progress)
}

/// [`segment`] from one or more annotated views: `prompts` holds (view index, the user's mask
/// of that view), distinct views (see [`crate::infer::fusion::propagate_from`]).
pub fn segment_with_prompts(
    cloud: &PointCloud,
    mv: &Multiview,
    seg: &dyn crate::infer::Segmenter,
    prompts: &[(usize, crate::infer::Mask)],
    params: &Params,
    cancelled: &dyn Fn() -> bool,
    progress: &dyn Progress,
) -> Result<Segmentation> {
    params.validate().map_err(Error::InvalidParams)?;
    if mv.views.is_empty() {
        return Err(Error::Degenerate("no views".into()));
    }
    if prompts.is_empty() {
        return Err(Error::Prompt("no prompt".into()));
    }
    for (v, mask) in prompts {
        let view = mv
            .views
            .get(*v)
            .ok_or_else(|| Error::Prompt(format!("prompt view {v} does not exist (there are {} views, 0 to {})", mv.views.len(), mv.views.len() - 1)))?;
        validate_prompt(mask, view, None).map_err(|e| match e {
            Error::Prompt(m) if *v != 0 => Error::Prompt(format!("prompt of view {v}: {m}")),
            e => e,
        })?;
    }
    let t0 = Instant::now();
    let grown: Vec<(usize, crate::infer::Mask)> = prompts
        .iter()
        .map(|(v, m)| {
            let view = &mv.views[*v];
            let g = crate::infer::prompts::grow(m, view, &cloud.points, &params.prompt_grow);
            if g == *m {
                return Ok((*v, g));
            }
            let own = seg
                .segment(view, &[crate::infer::Prompt { view, mask: m, annotated: true }])
                .map_err(|e| Error::Segmenter { view: *v, message: e.to_string() })?;
            Ok((*v, crate::infer::prompts::keep_agreeing(m, &g, &own)))
        })
        .collect::<Result<_>>()?;
    let prompt_grown: usize = prompts
        .iter()
        .zip(&grown)
        .map(|((_, user), (_, g))| user.data.iter().zip(&g.data).filter(|(&u, &c)| u == crate::labels::UNANNOTATED && c != crate::labels::UNANNOTATED).count())
        .sum();
    let prompts = &grown[..];
    progress.start("segmenting views", mv.views.len() as u64);
    progress.advance(prompts.len() as u64);
    let masks = crate::infer::fusion::propagate_from(seg, &mv.views, prompts, params.fusion, cancelled, &mut |_| progress.advance(1)).map_err(|e| match e {
        crate::infer::fusion::FusionError::Segment { view, source } => Error::Segmenter { view, message: source.to_string() },
        crate::infer::fusion::FusionError::Pipeline(e) => e,
    })?;
    let t_inf = t0.elapsed().as_secs_f64();
    if cancelled() {
        return Err(Error::Cancelled);
    }
    let t1 = Instant::now();
    progress.start("voting", 1);
    let mut vsteps = StepTimings::new();
    let votes = timed(&mut vsteps, "count", || crate::segment3d::vote::count(&cloud.points, &mv.views, &masks));
    let mut decided = timed(&mut vsteps, "decide", || crate::segment3d::vote::decide(&votes, params.vote.rule));
    let mut classified = 0;
    if params.vote.unseen == crate::segment3d::vote::UnseenRule::Classifier {
        timed(&mut vsteps, "unseen", || -> Result<()> {
            let unseen: Vec<u32> = (0..cloud.len() as u32).filter(|&i| votes.visible[i as usize] == 0).collect();
            let annotated: Vec<crate::infer::Prompt> =
                prompts.iter().map(|(v, m)| crate::infer::Prompt { view: &mv.views[*v], mask: m, annotated: true }).collect();
            if !unseen.is_empty() {
                if let Some(labels) = seg.classify_points(&annotated, &unseen).map_err(|e| Error::Segmenter { view: prompts[0].0, message: e.to_string() })? {
                    for (&i, l) in unseen.iter().zip(labels) {
                        decided[i as usize] = Some(l);
                    }
                    classified = unseen.len();
                }
            }
            Ok(())
        })?;
    }
    let n_decided = decided.iter().filter(|d| d.is_some()).count() - classified;
    let coverage = crate::views::Coverage::from_counts(&votes.visible);
    // Refinement needs of the votes only their summary (3 bytes a point), and only for the
    // rules that read it.
    let reads_votes = params.refine.reexamine_votes || params.refine.outlier_keep_views.is_some();
    let summary = (params.refine.enabled && reads_votes).then(|| crate::segment3d::refine::context::VoteSummary::of(&votes));
    // The vote counts (18 bytes a point) are needed later only to protect votes; freed
    // before propagation otherwise, which is where a run's memory peaks.
    let votes = params.refine.protect_share.is_some().then_some(votes);
    let cap = params.vote.cap(mv.voxel_size);
    // One k-d tree over every point, for propagation and then refinement.
    let needs_tree = params.refine.enabled || decided.iter().any(|d| d.is_none());
    let tree = needs_tree.then(|| timed(&mut vsteps, "tree", || crate::geometry::spatial::kdtree::KdTree::build(&cloud.points)));
    let (mut labels, propagation) = timed(&mut vsteps, "propagate", || match &tree {
        Some(tree) => crate::segment3d::vote::propagate_with(&cloud.points, tree, &decided, params.vote.propagate_k, cap),
        None => crate::segment3d::vote::propagate(&cloud.points, &decided, params.vote.propagate_k, cap),
    });
    progress.advance(1);
    let t_vote = t1.elapsed().as_secs_f64();
    if cancelled() {
        return Err(Error::Cancelled);
    }
    let t2 = Instant::now();
    progress.start("refining", 1);
    let voted = labels.clone();
    let (mut refine, refine_steps) =
        crate::segment3d::refine::refine_timed_with(&cloud.points, tree, summary.as_ref(), &mut labels, mv.frame.up, mv.voxel_size, &params.refine);
    if let (Some(share), Some(votes)) = (params.refine.protect_share, &votes) {
        refine.protected = crate::segment3d::refine::protect(&mut labels, &voted, votes, share, params.refine.protect_min_views);
        refine.changed = refine.changed.saturating_sub(refine.protected);
    }
    progress.advance(1);
    let timings = SegmentTimings { inference: t_inf, voting: t_vote, refine: t2.elapsed().as_secs_f64(), voting_steps: vsteps, refine_steps };
    Ok(Segmentation {
        labels,
        masks,
        prompt_views: prompts.iter().map(|p| p.0).collect(),
        decided: n_decided,
        classified_unseen: classified,
        prompt_grown,
        propagation,
        coverage,
        refine,
        voted,
        timings,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::infer::Mask;
    use crate::labels::{DECK, OTHER, PARAPET, PIER, UNANNOTATED};

    #[test]
    fn the_prompt_report_names_missing_and_sparse_classes() {
        // 200 pixels with points: 120 deck, 10 pier, the rest unannotated; 50 without points.
        let mut data = vec![UNANNOTATED; 250];
        let index: Vec<i32> = (0..250).map(|i| if i < 200 { i } else { -1 }).collect();
        data[..120].fill(DECK);
        data[120..130].fill(PIER);
        data[210] = PARAPET; // a parapet pixel without a point does not count
        let mask = Mask { width: 25, height: 10, data };
        let r = prompt_report(&mask, &index, Some(&[OTHER, DECK, PARAPET, PIER]));
        assert_eq!(r.can_contain, vec!["deck", "pier"]);
        assert_eq!(r.missing, vec!["other", "parapet"]);
        assert_eq!(r.few, vec!["pier"]);
        assert!((r.annotated_share - 130.0 / 200.0).abs() < 1e-12);
        assert_eq!(r.warnings.len(), 2, "{:?}", r.warnings);
        assert!(r.warnings[0].contains("other, parapet"), "{:?}", r.warnings);
        assert!(r.warnings.iter().any(|w| w.contains("pier has only 10")));
        // Without a class list, the whole vocabulary counts.
        assert_eq!(prompt_report(&mask, &index, None).missing.len(), 7);
    }
}

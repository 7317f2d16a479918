//! Refinement of the voted labels by the geometry of each class (§3.4.2).
//!
//! The paper refines planar components with RANSAC planes, linear components with PCA line
//! region growing, and removes outliers; it gives no numbers. Our reading is a sequence of
//! **passes**, one module each, every number a field of [`RefineParams`]:
//!
//! | stage | pass (its counter in [`RefineReport`]) | rule |
//! |---|---|---|
//! | 1 | [`outliers`] | points isolated from their class but not from the scan |
//! | 2 | [`deck_top`] | nothing of the deck above the road; parapets and lights not below it; road voted parapet |
//! | 2 | [`deck_bottom`] | the deck ends at its bottom (girder undersides, soffit) and the cap begins |
//! | 2 | [`cap_bottom`] | a pier ends under its cap's bottom face |
//! | 2 | [`off_deck`] | a parapet stands on the deck's footprint |
//! | 2 | [`far_from_planes`] | a planar class's point lies on one of its planes |
//! | 2 | [`pier_horizontal`] | pier faces are upright |
//! | 2 | [`seam`] | a parapet's foot voted deck just above the road |
//! | 2b | [`face_foot`] | a parapet face's foot at the road's height |
//! | 3 | [`short_lines`] | short linear fragments of cables, suspenders, lights (off by default) |
//! | 4 | [`pole_extended`] | light poles grown down to the road |
//! | 4 | [`suspender_top`] | hangers grown up to the cable |
//! | 4 | [`stay_ends`] | a stay's end voted parapet is cable |
//! | 5 | [`low_piers`] | piers rise from the ground to their cap |
//! | 5 | [`off_deck_piers`] | a pier stands under the deck |
//! | 5 | [`thick_hangers`] | a hanger is a thin line; a thick one beside a tower is tower |
//! | 6 | [`columns`] | pier columns as prisms: the pier/cap boundary from the cap's overhang |
//! | 7 | [`compact_parapets`] | parapets are long and thin; a compact one is a vehicle |
//! | 8 | [`small_components`] | tiny components |
//! | 8 | [`unsupported`] | a component touches the class that carries it |
//!
//! **The contract.** A pass is a function from the shared [`context::Context`] (points, one
//! k-d tree, up, the voxel-derived lengths), the current labels and, for the plane passes,
//! the [`planes::PlaneModel`], to [`context::Proposals`]: per point, re-examine (own class
//! allowed or not) or set a label. It counts what it proposed in its own counter and can be
//! switched off by name (`refine.off`, [`PASSES`]). It never writes labels: one place,
//! [`context::Proposals::apply`], does, after every pass of a stage has proposed; within a
//! stage the first pass (in the order above) to claim a point has it. A re-examined point
//! takes the majority label of its `reexamine_k` nearest points that are not re-examined,
//! within `reexamine_max_dist`, excluding the class that rejected it unless the pass allows
//! it; with none, it becomes `other`. Each stage sees the labels the previous one left.
//!
//! A pass that assumes a shape states the assumption in its module documentation and checks
//! it on the data before it acts; where it does not hold the pass steps aside (a deck with no
//! road plane, a class not made of planes, a pier component that is not free-standing
//! columns, a light component that is not a vertical pole). [`protect`] (off by default)
//! undoes relabels where the vote was stronger than any pass's evidence; the quality suite's
//! per-pass ablation (`eval/quality --passes`) is how a pass earns its place
//! (docs/quality.md).

pub mod cap_bottom;
pub mod cells;
pub mod columns;
pub mod compact_parapets;
pub mod context;
pub mod deck_bottom;
pub mod deck_top;
pub mod face_foot;
pub mod far_from_planes;
pub mod low_piers;
pub mod off_deck;
pub mod off_deck_piers;
pub mod outliers;
mod params;
pub mod pier_horizontal;
pub mod plane;
pub mod planes;
pub mod pole_extended;
mod protect;
mod report;
pub mod road;
pub mod seam;
pub mod short_lines;
pub mod small_components;
pub mod stay_ends;
pub mod suspender_top;
pub mod thick_hangers;
pub mod unsupported;

pub use params::{RefineParams, PASSES};
pub use protect::protect;
pub use report::RefineReport;

use crate::geometry::spatial::kdtree::KdTree;
use crate::geometry::Vec3;
use crate::labels::Label;
use crate::segment3d::{timed, StepTimings};
use context::{Context, Proposals};

/// A pass as the driver runs it: it reads the labels and proposes.
type Pass<'a> = (&'static str, &'a dyn Fn(&[Label], &mut Proposals, &mut RefineReport));

/// Run one stage: every pass that is on proposes, in order, then the proposals are applied.
fn stage(ctx: &Context, labels: &mut [Label], rep: &mut RefineReport, t: &mut StepTimings, passes: &[Pass]) {
    let mut props = Proposals::new(labels.len());
    for (name, pass) in passes {
        debug_assert!(PASSES.contains(name), "{name} is not in PASSES");
        if ctx.on(name) {
            timed(t, name, || pass(labels, &mut props, rep));
        }
    }
    rep.changed += timed(t, &format!("apply:{}", passes[0].0), || props.apply(ctx, labels));
}

/// Refine `labels` in place (see the module documentation for the passes and their order).
pub fn refine(points: &[Vec3], labels: &mut [Label], up: Vec3, voxel: f32, p: &RefineParams) -> RefineReport {
    refine_timed(points, labels, up, voxel, p).0
}

/// [`refine`], also returning how long each step took: every pass's proposing by its name,
/// each stage's applying as `apply:<first pass>`, and the shared structures (`context`: the
/// k-d tree, unless one is handed in; `planes`: the plane model; `cells`: the component cells). Not part of
/// [`RefineReport`], which is deterministic.
pub fn refine_timed(points: &[Vec3], labels: &mut [Label], up: Vec3, voxel: f32, p: &RefineParams) -> (RefineReport, StepTimings) {
    refine_timed_with(points, None, None, labels, up, voxel, p)
}

/// [`refine`] with the summary of the views' votes ([`context::VoteSummary`]): the classes a
/// re-examined point with no neighbour to follow takes, and the support that keeps a point
/// from the outlier filter.
pub fn refine_with_votes(points: &[Vec3], votes: Option<&context::VoteSummary>, labels: &mut [Label], up: Vec3, voxel: f32, p: &RefineParams) -> RefineReport {
    refine_timed_with(points, None, votes, labels, up, voxel, p).0
}

/// [`refine_timed`] with a k-d tree over all of `points` when one was built before (the
/// run's propagation builds it); `context` then times only the rest of the context.
pub fn refine_timed_with(
    points: &[Vec3],
    tree: Option<KdTree>,
    votes: Option<&context::VoteSummary>,
    labels: &mut [Label],
    up: Vec3,
    voxel: f32,
    p: &RefineParams,
) -> (RefineReport, StepTimings) {
    let mut rep = RefineReport::default();
    let mut t = StepTimings::new();
    if !p.enabled || points.is_empty() {
        return (rep, t);
    }
    let mut ctx = timed(&mut t, "context", || Context::with_tree(points, tree.unwrap_or_else(|| KdTree::build(points)), up, voxel, p));
    ctx.votes = votes;
    let ctx = &ctx;
    stage(ctx, labels, &mut rep, &mut t, &[("outliers", &|l, props, r| outliers::propose(ctx, l, props, r))]);
    let model = timed(&mut t, "planes", || planes::PlaneModel::build(ctx, labels));
    rep.planes = model.counts.clone();
    let model = &model;
    stage(
        ctx,
        labels,
        &mut rep,
        &mut t,
        &[
            ("deck_top", &|l, props, r| deck_top::propose(ctx, model, l, props, r)),
            ("deck_bottom", &|l, props, r| deck_bottom::propose(ctx, model, l, props, r)),
            ("cap_bottom", &|l, props, r| cap_bottom::propose(ctx, model, l, props, r)),
            ("off_deck", &|l, props, r| off_deck::propose(ctx, model, l, props, r)),
            ("far_from_planes", &|l, props, r| far_from_planes::propose(ctx, model, l, props, r)),
            ("pier_horizontal", &|l, props, r| pier_horizontal::propose(ctx, l, props, r)),
            ("seam", &|l, props, r| seam::propose(ctx, model, l, props, r)),
        ],
    );
    // Its own stage: the face over a road-level point is read from the labels the seam and
    // deck-top passes left.
    stage(ctx, labels, &mut rep, &mut t, &[("face_foot", &|l, props, r| face_foot::propose(ctx, model, l, props, r))]);
    stage(ctx, labels, &mut rep, &mut t, &[("short_lines", &|l, props, r| short_lines::propose(ctx, l, props, r))]);
    // The road is the deck top found before the plane passes relabelled.
    stage(
        ctx,
        labels,
        &mut rep,
        &mut t,
        &[
            ("pole_extended", &|l, props, r| pole_extended::propose(ctx, model, l, props, r)),
            ("suspender_top", &|l, props, r| suspender_top::propose(ctx, l, props, r)),
            ("stay_ends", &|l, props, r| stay_ends::propose(ctx, l, props, r)),
        ],
    );
    stage(
        ctx,
        labels,
        &mut rep,
        &mut t,
        &[
            ("low_piers", &|l, props, r| low_piers::propose(ctx, l, props, r)),
            ("off_deck_piers", &|l, props, r| off_deck_piers::propose(ctx, model, l, props, r)),
            ("thick_hangers", &|l, props, r| thick_hangers::propose(ctx, l, props, r)),
        ],
    );
    if p.columns {
        stage(ctx, labels, &mut rep, &mut t, &[("columns", &|l, props, r| columns::propose(ctx, l, props, r))]);
    }
    stage(ctx, labels, &mut rep, &mut t, &[("compact_parapets", &|l, props, r| compact_parapets::propose(ctx, l, props, r))]);
    // One cell index and one set of components for both component passes.
    // (Classes neither pass judges, other and cables, get none.)
    let judged = |c: Label| c != crate::labels::OTHER && (!context::LINEAR.contains(&c) || !unsupported::carriers(c).is_empty());
    let (cells, components) = timed(&mut t, "cells", || {
        let cells = cells::CellIndex::new(points, labels, ctx.adjacency);
        let components: Vec<Vec<Vec<cells::Cell>>> = Label::all().map(|c| if judged(c) { cells.components(c) } else { Vec::new() }).collect();
        (cells, components)
    });
    let (cells, components) = (&cells, &components);
    stage(
        ctx,
        labels,
        &mut rep,
        &mut t,
        &[
            ("small_components", &|_, props, r| small_components::propose(cells, components, p.min_component_points, props, r)),
            ("unsupported", &|l, props, r| unsupported::propose(cells, components, l, p.support_reach, p.support_min_share, props, r)),
        ],
    );
    (rep, t)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::segment3d::refine::context::{DECK, PARAPET};

    /// A grid of points on an axis-aligned rectangle.
    pub fn patch(out: &mut Vec<Vec3>, lo: Vec3, du: Vec3, dv: Vec3, nu: usize, nv: usize) {
        for a in 0..nu {
            for b in 0..nv {
                out.push(lo + du * a as f32 + dv * b as f32);
            }
        }
    }

    /// Road (deck) at z 0, 20 x 4 m, with a parapet wall rising from y = 4.
    pub fn road_and_wall() -> (Vec<Vec3>, Vec<Label>) {
        let mut pts = Vec::new();
        patch(&mut pts, Vec3::new(0.0, 0.0, 0.0), Vec3::X * 0.1, Vec3::Y * 0.1, 200, 40);
        let n_road = pts.len();
        patch(&mut pts, Vec3::new(0.0, 4.0, 0.1), Vec3::X * 0.1, Vec3::Z * 0.1, 200, 10);
        let lab = (0..pts.len()).map(|i| if i < n_road { DECK } else { PARAPET }).collect();
        (pts, lab)
    }

    /// The default parameters with only `pass` on.
    pub fn only(pass: &str) -> RefineParams {
        RefineParams { off: PASSES.iter().filter(|&&p| p != pass).map(|s| s.to_string()).collect(), ..RefineParams::default() }
    }

    #[test]
    fn a_pass_switched_off_does_nothing_and_unknown_names_are_refused() {
        // A deck slab of 40 x 10 m at 0.1 m spacing with deck-labelled points 3 m above it.
        let mut points = Vec::new();
        for i in 0..400 {
            for j in 0..100 {
                points.push(Vec3::new(i as f32 * 0.1, j as f32 * 0.1, 5.0));
            }
        }
        for k in 0..20 {
            points.push(Vec3::new(2.0 * k as f32, 5.0, 8.0));
        }
        let labels = vec![DECK; points.len()];
        let p = RefineParams { columns: false, ..RefineParams::default() };
        let mut on = labels.clone();
        let r = refine(&points, &mut on, Vec3::Z, 0.3, &p);
        assert_eq!(r.deck_top, 20, "deck points above the deck top: {r:?}");
        assert!(on[points.len() - 20..].iter().all(|&l| l != DECK));
        let mut off = labels.clone();
        let r = refine(&points, &mut off, Vec3::Z, 0.3, &RefineParams { off: vec!["deck_top".into()], ..p.clone() });
        // The next pass in line (far from every deck plane) takes them instead.
        assert_eq!((r.deck_top, r.far_from_planes), (0, 20), "{r:?}");
        let mut off = labels.clone();
        let all_off = RefineParams { off: PASSES.iter().map(|s| s.to_string()).collect(), ..p.clone() };
        let r = refine(&points, &mut off, Vec3::Z, 0.3, &all_off);
        assert_eq!(r.changed, 0, "every pass off: nothing changes: {r:?}");
        assert_eq!(off, labels);
        let e = RefineParams { off: vec!["outlier".into()], ..RefineParams::default() }.validate().unwrap_err();
        assert!(e.contains("unknown pass \"outlier\"") && e.contains("outliers"), "{e}");
    }
}

//! Pass `cap_bottom`: a pier ends under its cap.
//!
//! Assumption: a cap has a horizontal bottom face, found as a horizontal pier-cap plane of the
//! [`PlaneModel`] with most of the cap's points (within its footprint) above it; a cap
//! without one (a sloped or curved soffit) gives no such plane and the pass does nothing
//! there. Within such a face's footprint (its cells and their neighbours), pier points more
//! than `deck_top_tol` above it and cap points more than that below it are re-examined, own
//! class excluded.
//!
//! Off by default since 2026-12-17 (`refine.off`): in the tuning set's per-pass ablation at
//! that day's defaults it moved no family's mean by more than 0.01 points (docs/quality.md,
//! "the passes at 2026-12-17's defaults"); it stays for scans that make the error it fixes.

use crate::labels::Label;
use crate::segment3d::refine::context::{Context, Proposal, Proposals, PIER, PIER_CAP};
use crate::segment3d::refine::planes::{height_at, near_cells, PlaneModel};
use crate::segment3d::refine::report::RefineReport;

/// Propose re-examining pier points above a cap's bottom and cap points below it.
pub fn propose(ctx: &Context, model: &PlaneModel, labels: &[Label], props: &mut Proposals, rep: &mut RefineReport) {
    if model.cap_bottoms.is_empty() {
        return;
    }
    for (i, &l) in labels.iter().enumerate() {
        if (l != PIER && l != PIER_CAP) || props.is_claimed(i as u32) {
            continue;
        }
        let q = ctx.points[i];
        let key = model.grid.key(q);
        let h = ctx.height(q);
        let wrong_side = model.cap_bottoms.iter().any(|b| {
            near_cells(&b.cells, key) && {
                let dh = h - height_at(b, q, ctx.up);
                (l == PIER_CAP && dh < -ctx.tol) || (l == PIER && dh > ctx.tol)
            }
        });
        if wrong_side && props.claim(i as u32, Proposal::Reexamine { own: false }) {
            rep.cap_bottom += 1;
        }
    }
}

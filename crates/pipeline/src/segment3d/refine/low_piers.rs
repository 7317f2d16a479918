//! Pass `low_piers`: piers rise from the ground to their cap.
//!
//! A pier component (cells of `adjacency`, 26-connected) spanning less height than
//! `pier_min_height` is a patch of something else (ground at a pier's foot, an abutment):
//! re-examined, own class excluded. A short pier that is genuinely short (a stub column on a
//! pile cap) is lost only when it is lower than `pier_min_height` (1.5 m by default).

use crate::labels::Label;
use crate::segment3d::refine::cells::CellIndex;
use crate::segment3d::refine::context::{Context, Proposal, Proposals, PIER};
use crate::segment3d::refine::report::RefineReport;

/// Propose re-examining pier components that are too low.
pub fn propose(ctx: &Context, labels: &[Label], props: &mut Proposals, rep: &mut RefineReport) {
    let cells = CellIndex::of_class(ctx.points, labels, ctx.adjacency, PIER);
    for comp in cells.components(PIER) {
        let (lo, hi) = cells.points_of(&comp).fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), i| {
            let h = ctx.height(ctx.points[i as usize]);
            (lo.min(h), hi.max(h))
        });
        if hi - lo < ctx.p.pier_min_height {
            for i in cells.points_of(&comp) {
                if props.claim(i, Proposal::Reexamine { own: false }) {
                    rep.low_piers += 1;
                }
            }
        }
    }
}

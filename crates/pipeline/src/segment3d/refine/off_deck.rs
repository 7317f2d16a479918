//! Pass `off_deck`: a parapet stands on a deck.
//!
//! Assumption: the scan has deck points. Parapet points with no deck point in their
//! footprint cell or its 8 neighbours (`footprint_cell` metres) are re-examined, own class
//! excluded (wing walls beside the approaches, a fence on the bank). Without any deck the
//! pass steps aside.

use crate::labels::Label;
use crate::segment3d::refine::context::{Context, Proposal, Proposals, PARAPET};
use crate::segment3d::refine::planes::PlaneModel;
use crate::segment3d::refine::report::RefineReport;

/// Propose re-examining parapet points off the deck's footprint.
pub fn propose(ctx: &Context, model: &PlaneModel, labels: &[Label], props: &mut Proposals, rep: &mut RefineReport) {
    if !model.has_deck() {
        return;
    }
    for (i, &l) in labels.iter().enumerate() {
        if l == PARAPET && !props.is_claimed(i as u32) && !model.on_deck(ctx.points[i]) && props.claim(i as u32, Proposal::Reexamine { own: false }) {
            rep.off_deck += 1;
        }
    }
}

//! Pass `small_components`: components of fewer than `min_component_points` points (cells of
//! `adjacency`, 26-connected) are re-examined, own class allowed. Not the linear classes: a
//! sparsely sampled suspender is a string of tiny pieces, whole nonetheless.
//!
//! Off by default since 2026-12-17 (`refine.off`): in the tuning set's per-pass ablation at
//! that day's defaults it moved no family's mean by more than 0.01 points (docs/quality.md,
//! "the passes at 2026-12-17's defaults"); it stays for scans that make the error it fixes.

use crate::labels::Label;
use crate::segment3d::refine::cells::{Cell, CellIndex};
use crate::segment3d::refine::context::{Proposal, Proposals, LINEAR};
use crate::segment3d::refine::report::RefineReport;

/// Propose re-examining the points of small components; `cells` indexes every point and
/// `components[c]` are class `c`'s components in it.
pub fn propose(cells: &CellIndex, components: &[Vec<Vec<Cell>>], min_points: usize, props: &mut Proposals, rep: &mut RefineReport) {
    for c in Label::components().filter(|c| !LINEAR.contains(c)) {
        for comp in &components[c.index()] {
            let n: usize = comp.iter().map(|cell| cells.members[cell].len()).sum();
            if n < min_points {
                for i in cells.points_of(comp) {
                    props.claim(i, Proposal::Reexamine { own: true });
                }
                rep.small_components += n;
            }
        }
    }
}

//! Pass `off_deck_piers`: a pier stands under the deck.
//!
//! A wall beside the deck is not a pier: an abutment's wing wall runs out from the deck's end
//! into the bank, and the views, which show it as an upright plane from the ground to about
//! the cap's height, vote it pier (tuning beam 51: a wing wall of 1 536 points, `other`,
//! voted pier, 1.5-6 m beyond the deck's edge, 21 % of the scan's pier label).
//!
//! Assumption: a pier carries the deck from below, so its points lie in the deck's footprint
//! (the deck's cells of `footprint_cell` and their 8 neighbours, as for `off_deck`), unless it
//! carries a tower: a suspension or cable-stayed bridge's tower legs stand beside the deck, on
//! piers of their own. Checked per pier component (cells of `adjacency`, 26-connected): one
//! that touches no tower (within `support_reach` cells, as `unsupported` judges touching) and
//! has more than [`MAX_OFF_SHARE`] of its points off the footprint is set to `other`, as
//! `unsupported` sets a component that touches no carrier (re-examined instead, the points of
//! an anchorage's block voted pier took the main cable's label beside them: 36 on tuning
//! suspension 6 with clicks). A column at the deck's edge, or a wall pier a little wider than the deck, has
//! most of its points under the footprint and is left alone; so is a piece split off a pier
//! under the deck by a scan gap (within `support_reach` cells of it: on the tuning set, slivers
//! of 9-18 points of an end pier's face beyond the deck's end). Without any deck point the pass
//! steps aside. Not handled: a straddle bent, whose columns stand beside the deck and carry it
//! through a cap beam; its columns would become `other` (the generator builds none).

use crate::geometry::spatial::cells::within;
use crate::geometry::spatial::hash::FastSet;
use crate::labels::{Label, OTHER};
use crate::segment3d::refine::cells::{Cell, CellIndex};
use crate::segment3d::refine::context::{Context, Proposal, Proposals, PIER, TOWER};
use crate::segment3d::refine::planes::PlaneModel;
use crate::segment3d::refine::report::RefineReport;

/// Largest share of a pier component's points that may lie off the deck's footprint: a half,
/// so that the pass acts only on a component that is mostly beside the deck.
pub const MAX_OFF_SHARE: f32 = 0.5;

/// Propose setting to other the pier components that stand mostly off the deck's footprint.
pub fn propose(ctx: &Context, model: &PlaneModel, labels: &[Label], props: &mut Proposals, rep: &mut RefineReport) {
    if !model.has_deck() {
        return;
    }
    let cells = CellIndex::of_classes(ctx.points, labels, ctx.adjacency, &[PIER, TOWER]);
    let reach = ctx.p.support_reach as i64;
    let comps = cells.components(PIER);
    let off: Vec<bool> = comps
        .iter()
        .map(|comp| {
            let (mut n, mut off) = (0usize, 0usize);
            for i in cells.points_of(comp) {
                n += 1;
                off += usize::from(!model.on_deck(ctx.points[i as usize]));
            }
            off as f32 > MAX_OFF_SHARE * n as f32
        })
        .collect();
    // The cells of the pier components under the deck.
    let under: FastSet<Cell> = comps.iter().zip(&off).filter(|(_, &o)| !o).flat_map(|(c, _)| c.iter().copied()).collect();
    let near_under = |(c, x, y, z): Cell| within((x, y, z), reach).any(|(a, b, d)| under.contains(&(c, a, b, d)));
    for (comp, _) in comps.iter().zip(&off).filter(|(_, &o)| o) {
        if comp.iter().any(|&cell| cells.touches(cell, &[TOWER], reach) || near_under(cell)) {
            continue;
        }
        for i in cells.points_of(comp) {
            if props.claim(i, Proposal::Set(OTHER)) {
                rep.off_deck_piers += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::geometry::Vec3;
    use crate::labels::{Label, OTHER};
    use crate::segment3d::refine::context::{DECK, PIER, TOWER};
    use crate::segment3d::refine::refine;
    use crate::segment3d::refine::tests::{only, patch};

    /// A deck slab at z 6 (0..30 x 0..10 m at 0.2 m), a wall pier under it at x 15 (y 1-9, z
    /// 0-5.8) and, beside the deck's end, a wing wall (y -2 to -8 at x 1, z 0-5) that the views
    /// voted pier; the ground (other) around both.
    fn deck_pier_and_wing_wall() -> (Vec<Vec3>, Vec<Label>, std::ops::Range<usize>, std::ops::Range<usize>) {
        let mut pts = Vec::new();
        patch(&mut pts, Vec3::new(0.0, 0.0, 6.0), Vec3::X * 0.2, Vec3::Y * 0.2, 150, 50);
        let n_deck = pts.len();
        patch(&mut pts, Vec3::new(15.0, 1.0, 0.2), Vec3::Y * 0.1, Vec3::Z * 0.1, 80, 56);
        let pier = n_deck..pts.len();
        patch(&mut pts, Vec3::new(1.0, -8.0, 0.2), Vec3::Y * 0.1, Vec3::Z * 0.1, 60, 48);
        let wing = pier.end..pts.len();
        let n_walls = pts.len();
        patch(&mut pts, Vec3::new(-5.0, -12.0, 0.0), Vec3::X * 0.5, Vec3::Y * 0.5, 80, 50);
        let labels = (0..pts.len())
            .map(|i| {
                if i < n_deck {
                    DECK
                } else if i < n_walls {
                    PIER
                } else {
                    OTHER
                }
            })
            .collect();
        (pts, labels, pier, wing)
    }

    #[test]
    fn a_wing_wall_beside_the_deck_voted_pier_is_reexamined_and_the_pier_under_it_stays() {
        let (pts, mut labels, pier, wing) = deck_pier_and_wing_wall();
        let r = refine(&pts, &mut labels, Vec3::Z, 0.3, &only("off_deck_piers"));
        assert_eq!(r.off_deck_piers, wing.len(), "{r:?}");
        assert!(labels[wing].iter().all(|&l| l == OTHER), "the wing wall is other");
        assert!(labels[pier].iter().all(|&l| l == PIER), "the pier under the deck is left alone");
    }

    #[test]
    fn a_pier_across_the_decks_edge_is_left_alone() {
        // The pier moved across the deck's edge: its points from y -4.5 to 3.5, 44 % of them
        // off the deck's footprint (which reaches one cell, 1 m, beyond the edge at y 0).
        let (mut pts, mut labels, pier, wing) = deck_pier_and_wing_wall();
        for p in &mut pts[pier.clone()] {
            p.y -= 5.5;
        }
        let r = refine(&pts, &mut labels, Vec3::Z, 0.3, &only("off_deck_piers"));
        assert_eq!(r.off_deck_piers, wing.len(), "{r:?}");
        assert!(labels[pier].iter().all(|&l| l == PIER));
    }

    #[test]
    fn a_sliver_split_off_a_pier_under_the_deck_beyond_its_edge_is_left_alone() {
        // The pier moved to start at y 0.2, and a sliver of its face (y -1.9 to -1.1) beyond
        // the deck's edge and its footprint, split from it by a 1.3 m scan gap (two cells).
        let (mut pts, mut labels, pier, wing) = deck_pier_and_wing_wall();
        for p in &mut pts[pier.clone()] {
            p.y -= 0.8;
        }
        let n = pts.len();
        patch(&mut pts, Vec3::new(15.0, -1.9, 0.2), Vec3::Y * 0.1, Vec3::Z * 0.1, 9, 56);
        labels.resize(pts.len(), PIER);
        let r = refine(&pts, &mut labels, Vec3::Z, 0.3, &only("off_deck_piers"));
        assert_eq!(r.off_deck_piers, wing.len(), "only the wing wall: {r:?}");
        assert!(labels[pier].iter().chain(&labels[n..]).all(|&l| l == PIER));
    }

    #[test]
    fn a_pier_under_a_tower_leg_beside_the_deck_and_a_scan_without_deck_are_left_alone() {
        // Tower points (3 m of a leg) on the wing wall's top: it carries the tower.
        let (mut pts, labels, _, wing) = deck_pier_and_wing_wall();
        let n = pts.len();
        patch(&mut pts, Vec3::new(1.0, -8.0, 5.0), Vec3::Y * 0.1, Vec3::Z * 0.1, 60, 30);
        let mut with_tower = labels.clone();
        with_tower.resize(pts.len(), TOWER);
        let r = refine(&pts, &mut with_tower, Vec3::Z, 0.3, &only("off_deck_piers"));
        assert_eq!(r.off_deck_piers, 0, "{r:?}");
        assert!(with_tower[wing].iter().all(|&l| l == PIER) && with_tower[n..].iter().all(|&l| l == TOWER));
        // No deck in the scan: nothing to stand under, the pass steps aside.
        let mut no_deck: Vec<Label> = labels.iter().map(|&l| if l == DECK { OTHER } else { l }).collect();
        let r = refine(&pts[..n], &mut no_deck, Vec3::Z, 0.3, &only("off_deck_piers"));
        assert_eq!(r.off_deck_piers, 0, "{r:?}");
    }
}

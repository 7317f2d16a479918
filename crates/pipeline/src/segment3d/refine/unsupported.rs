//! Pass `unsupported`: a component rests on what carries it.
//!
//! A component (cells of `adjacency`, 26-connected) of a class must touch, within
//! `support_reach` cells, a class that carries it, when that class is in the result: pier cap
//! on pier; parapet on deck; pier on pier cap, deck or tower; light on deck, parapet or tower;
//! suspender on cable or deck. One that does not is set to `other` (a pier cap with no pier
//! under it is an abutment). When no carrier of a class is in the result (a scan of piers
//! alone) the class is left alone. Cables have no such rule: a backstay broken by a scan gap
//! has a piece that touches only its anchorage. Components another pass of the stage has
//! claimed (small components) are not judged.

use crate::labels::{Class, NUM_CLASSES, OTHER};
use crate::segment3d::refine::cells::{Cell, CellIndex};
use crate::segment3d::refine::context::{Proposal, Proposals};
use crate::segment3d::refine::report::RefineReport;

/// The classes one of which a component of `c` must touch.
pub fn carriers(c: u8) -> &'static [u8] {
    use Class::*;
    const PIER_CAP: &[u8] = &[Pier.id()];
    const PARAPET: &[u8] = &[Deck.id()];
    const PIER: &[u8] = &[PierCap.id(), Deck.id(), Tower.id()];
    const LIGHT: &[u8] = &[Deck.id(), Parapet.id(), Tower.id()];
    const SUSPENDER: &[u8] = &[Cable.id(), Deck.id()];
    match Class::from_id(c) {
        Some(PierCap) => PIER_CAP,
        Some(Parapet) => PARAPET,
        Some(Pier) => PIER,
        Some(Light) => LIGHT,
        Some(Suspender) => SUSPENDER,
        _ => &[],
    }
}

/// Propose setting unsupported components to other; `cells` indexes every point of `labels`
/// and `components[c]` are class `c`'s components in it.
pub fn propose(cells: &CellIndex, components: &[Vec<Vec<Cell>>], labels: &[u8], reach: u32, props: &mut Proposals, rep: &mut RefineReport) {
    let mut present = [false; NUM_CLASSES];
    for &l in labels {
        if (l as usize) < NUM_CLASSES {
            present[l as usize] = true;
        }
    }
    for c in 1..NUM_CLASSES as u8 {
        let carriers: Vec<u8> = carriers(c).iter().copied().filter(|&s| present[s as usize]).collect();
        if carriers.is_empty() {
            continue;
        }
        for comp in &components[c as usize] {
            if cells.points_of(comp).any(|i| props.is_claimed(i)) {
                continue;
            }
            if !comp.iter().any(|cell| cells.touches(*cell, &carriers, reach as i64)) {
                for i in cells.points_of(comp) {
                    props.claim(i, Proposal::Set(OTHER));
                    rep.unsupported += 1;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::geometry::Vec3;
    use crate::labels::OTHER;
    use crate::segment3d::refine::context::{DECK, PIER, PIER_CAP};
    use crate::segment3d::refine::tests::patch;
    use crate::segment3d::refine::{refine, RefineParams};

    #[test]
    fn a_pier_cap_with_no_pier_becomes_other_and_one_on_a_pier_stays() {
        // Deck slab at z 5; a cap block under it on a pier column, a second block on nothing.
        let mut pts = Vec::new();
        let mut lab = Vec::new();
        let add = |pts: &mut Vec<Vec3>, lab: &mut Vec<u8>, from: usize, c: u8| lab.extend(std::iter::repeat_n(c, pts.len() - from));
        let n = pts.len();
        patch(&mut pts, Vec3::new(0.0, 0.0, 5.0), Vec3::X * 0.1, Vec3::Y * 0.1, 300, 40);
        add(&mut pts, &mut lab, n, DECK);
        for (x, with_pier) in [(5.0, true), (20.0, false)] {
            let n = pts.len();
            patch(&mut pts, Vec3::new(x, 0.0, 4.0), Vec3::X * 0.1, Vec3::Z * 0.1, 10, 10);
            add(&mut pts, &mut lab, n, PIER_CAP);
            if with_pier {
                let n = pts.len();
                patch(&mut pts, Vec3::new(x + 0.3, 0.0, 0.0), Vec3::X * 0.1, Vec3::Z * 0.1, 4, 40);
                add(&mut pts, &mut lab, n, PIER);
            }
        }
        let before = lab.clone();
        let rep = refine(&pts, &mut lab, Vec3::Z, 0.1, &RefineParams::default());
        let cap_at =
            |x: f32| pts.iter().zip(&lab).filter(|(q, _)| (q.z - 4.45).abs() < 0.5 && (q.x - x - 0.45).abs() < 0.5).map(|(_, &l)| l).collect::<Vec<_>>();
        assert!(cap_at(5.0).iter().all(|&l| l == PIER_CAP), "{rep:?}");
        assert!(cap_at(20.0).iter().all(|&l| l == OTHER), "{rep:?}");
        assert_eq!(rep.unsupported, 100);
        // The deck is untouched.
        assert!(before.iter().zip(&lab).filter(|(b, _)| **b == DECK).all(|(b, a)| a == b));
    }
}

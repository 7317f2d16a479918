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
//!
//! A carrier is a component, not a few points: the touching component of the carrier class
//! must hold at least `support_min_share` of the carried component's points. Without this a
//! few mislabelled points carry a whole wrong component, and two wrong components carry each
//! other (measured on tuning beam 17, integral abutments: an abutment's face voted pier cap,
//! 1 612 points, stood on 25 of its own points voted pier, which stood on the "cap").

use crate::geometry::spatial::cells::within;
use crate::labels::{Class, Label, NUM_CLASSES, OTHER};
use crate::segment3d::refine::cells::{Cell, CellIndex};
use crate::segment3d::refine::context::{Proposal, Proposals};
use crate::segment3d::refine::report::RefineReport;

/// The classes one of which a component of `c` must touch.
pub fn carriers(c: Label) -> &'static [Label] {
    use Class::*;
    const PIER_CAP: &[Label] = &[Pier.label()];
    const PARAPET: &[Label] = &[Deck.label()];
    const PIER: &[Label] = &[PierCap.label(), Deck.label(), Tower.label()];
    const LIGHT: &[Label] = &[Deck.label(), Parapet.label(), Tower.label()];
    const SUSPENDER: &[Label] = &[Cable.label(), Deck.label()];
    match c.class() {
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
pub fn propose(cells: &CellIndex, components: &[Vec<Vec<Cell>>], labels: &[Label], reach: u32, min_share: f32, props: &mut Proposals, rep: &mut RefineReport) {
    let mut present = [false; NUM_CLASSES];
    for &l in labels {
        if l.class().is_some() {
            present[l.index()] = true;
        }
    }
    // Every cell of a component -> that component's points.
    let mut size_of: std::collections::HashMap<Cell, usize> = std::collections::HashMap::new();
    if min_share > 0.0 {
        for comps in components {
            for comp in comps {
                let n = cells.points_of(comp).count();
                size_of.extend(comp.iter().map(|&cell| (cell, n)));
            }
        }
    }
    let r = reach as i64;
    let mut removed: std::collections::HashSet<Cell> = std::collections::HashSet::new();
    // With the share, a component set to other stops carrying: judged again until nothing
    // changes (a fragment carried only by a wrong component goes with it).
    let rounds = if min_share > 0.0 { MAX_ROUNDS } else { 1 };
    for _ in 0..rounds {
        let mut changed = false;
        for c in Label::components() {
            let carriers: Vec<Label> = carriers(c).iter().copied().filter(|&s| present[s.index()]).collect();
            if carriers.is_empty() {
                continue;
            }
            for comp in &components[c.index()] {
                if cells.points_of(comp).any(|i| props.is_claimed(i)) {
                    continue;
                }
                let supported = if min_share > 0.0 {
                    let need = (min_share * cells.points_of(comp).count() as f32).ceil() as usize;
                    comp.iter().any(|&(_, x, y, z)| {
                        carriers.iter().any(|&s| {
                            within((x, y, z), r).any(|(a, b, d)| {
                                let cell = (s, a, b, d);
                                // A class without components (cables) carries by any cell.
                                cells.members.contains_key(&cell) && !removed.contains(&cell) && size_of.get(&cell).is_none_or(|&n| n >= need)
                            })
                        })
                    })
                } else {
                    comp.iter().any(|cell| cells.touches(*cell, &carriers, r))
                };
                if !supported {
                    for i in cells.points_of(comp) {
                        props.claim(i, Proposal::Set(OTHER));
                        rep.unsupported += 1;
                    }
                    removed.extend(comp.iter().copied());
                    changed = true;
                }
            }
        }
        if !changed {
            break;
        }
    }
}

/// Rounds of the support judgement with `support_min_share` (a chain of wrong components is
/// rarely longer than a cap, its fragment and a fragment of that).
const MAX_ROUNDS: usize = 4;

#[cfg(test)]
mod tests {
    use crate::geometry::Vec3;
    use crate::labels::{Label, OTHER};
    use crate::segment3d::refine::context::{DECK, PIER, PIER_CAP};
    use crate::segment3d::refine::tests::patch;
    use crate::segment3d::refine::{refine, RefineParams};

    /// `patch` into `pts`, its points labelled `c` in `lab`.
    #[allow(clippy::too_many_arguments)]
    fn labelled(pts: &mut Vec<Vec3>, lab: &mut Vec<Label>, c: Label, lo: Vec3, du: Vec3, dv: Vec3, nu: usize, nv: usize) {
        let from = pts.len();
        patch(pts, lo, du, dv, nu, nv);
        lab.extend(std::iter::repeat_n(c, pts.len() - from));
    }

    #[test]
    fn a_pier_cap_with_no_pier_becomes_other_and_one_on_a_pier_stays() {
        // Deck slab at z 5; a cap block under it on a pier column, a second block on nothing.
        let mut pts = Vec::new();
        let mut lab = Vec::new();
        labelled(&mut pts, &mut lab, DECK, Vec3::new(0.0, 0.0, 5.0), Vec3::X * 0.1, Vec3::Y * 0.1, 300, 40);
        for (x, with_pier) in [(5.0, true), (20.0, false)] {
            labelled(&mut pts, &mut lab, PIER_CAP, Vec3::new(x, 0.0, 4.0), Vec3::X * 0.1, Vec3::Z * 0.1, 10, 10);
            if with_pier {
                labelled(&mut pts, &mut lab, PIER, Vec3::new(x + 0.3, 0.0, 0.0), Vec3::X * 0.1, Vec3::Z * 0.1, 4, 40);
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

    #[test]
    fn a_bent_cap_on_slender_columns_stays_and_one_on_a_strip_of_six_percent_goes() {
        // A 12 m bent cap (1 m deep face) on three slender columns, each a fifth of the cap's
        // points: valid, and each column carries it. Beside it a 10 m abutment face voted cap
        // with a strip of 6 % of its points voted pier at its foot: the error of tuning beam 17.
        let (mut pts, mut lab) = (Vec::new(), Vec::new());
        labelled(&mut pts, &mut lab, DECK, Vec3::new(0.0, 0.0, 5.0), Vec3::X * 0.1, Vec3::Y * 0.1, 600, 40);
        labelled(&mut pts, &mut lab, PIER_CAP, Vec3::new(10.0, 0.0, 4.0), Vec3::X * 0.1, Vec3::Z * 0.1, 120, 10);
        for x in [10.5, 15.5, 20.5] {
            labelled(&mut pts, &mut lab, PIER, Vec3::new(x, 0.0, 0.0), Vec3::X * 0.1, Vec3::Z * 0.1, 6, 40);
        }
        labelled(&mut pts, &mut lab, PIER_CAP, Vec3::new(40.0, -0.5, 0.5), Vec3::Y * 0.1, Vec3::Z * 0.1, 50, 40);
        labelled(&mut pts, &mut lab, PIER, Vec3::new(40.0, -0.7, 0.1), Vec3::Y * 0.1, Vec3::Z * 0.1, 6, 20);
        let only = crate::segment3d::refine::tests::only("unsupported");
        let mut out = lab.clone();
        refine(&pts, &mut out, Vec3::Z, 0.1, &only);
        let bent = |i: usize| pts[i].x > 9.0 && pts[i].x < 23.0 && pts[i].z < 4.95;
        assert!((0..pts.len()).filter(|&i| bent(i)).all(|i| out[i] == lab[i]), "the bent's cap and columns stay");
        let face = |i: usize| pts[i].x > 39.0 && pts[i].z < 4.8 && lab[i] == PIER_CAP;
        assert!((0..pts.len()).filter(|&i| face(i)).all(|i| out[i] == OTHER), "the face on its 6 % strip goes");
        // At the old floor (5 %) the strip carried it.
        let mut old = lab.clone();
        refine(&pts, &mut old, Vec3::Z, 0.1, &RefineParams { support_min_share: 0.05, ..only });
        assert!((0..pts.len()).filter(|&i| face(i)).all(|i| old[i] == PIER_CAP));
    }

    #[test]
    fn a_wall_voted_pier_cap_on_a_few_points_voted_pier_is_not_carried() {
        // An abutment face (4 m high, 10 m long) voted pier cap beside a 2 m strip of 20 of its
        // points voted pier; they touch only each other. A real cap on a real column stays.
        let (mut pts, mut lab) = (Vec::new(), Vec::new());
        labelled(&mut pts, &mut lab, DECK, Vec3::new(0.0, 0.0, 5.0), Vec3::X * 0.1, Vec3::Y * 0.1, 400, 40);
        labelled(&mut pts, &mut lab, PIER_CAP, Vec3::new(0.0, -0.5, 0.5), Vec3::Y * 0.1, Vec3::Z * 0.1, 50, 40);
        labelled(&mut pts, &mut lab, PIER, Vec3::new(0.0, -0.7, 0.1), Vec3::Y * 0.1, Vec3::Z * 0.1, 1, 20);
        // The real pier line at x 30: cap block on a column.
        labelled(&mut pts, &mut lab, PIER_CAP, Vec3::new(30.0, 0.0, 4.0), Vec3::X * 0.1, Vec3::Z * 0.1, 10, 10);
        labelled(&mut pts, &mut lab, PIER, Vec3::new(30.3, 0.0, 0.0), Vec3::X * 0.1, Vec3::Z * 0.1, 4, 40);
        let only = crate::segment3d::refine::tests::only("unsupported");
        let mut with = lab.clone();
        refine(&pts, &mut with, Vec3::Z, 0.1, &only);
        let wall: Vec<Label> = (0..pts.len()).filter(|&i| pts[i].x < 1.0 && pts[i].z < 4.8).map(|i| with[i]).collect();
        assert!(wall.iter().all(|&l| l == OTHER), "{:?}", wall.iter().filter(|&&l| l != OTHER).count());
        assert!((0..pts.len()).filter(|&i| pts[i].x > 29.0 && pts[i].z < 5.0).all(|i| with[i] == lab[i]), "the real cap and column stay");
        // Without the share the two carry each other.
        let mut without = lab.clone();
        refine(&pts, &mut without, Vec3::Z, 0.1, &RefineParams { support_min_share: 0.0, ..only });
        assert!((0..pts.len()).filter(|&i| pts[i].x < 1.0 && pts[i].z < 4.8).all(|i| without[i] == lab[i]));
    }
}

//! Pass `deck_bottom`: the deck ends at its bottom and what carries it begins there.
//!
//! Assumption: the deck has bottoms, the [`PlaneModel`]'s horizontal deck planes below the
//! road with (almost) all of the deck above them (girder undersides, a slab's soffit); a
//! curved soffit has none in the model, and then the pass does nothing there. Deck points
//! more than `deck_bottom_tol` below the lowest bottom over their footprint cell, and
//! pier-cap points more than that above it, are re-examined, own class excluded (a cap's top
//! voted deck under a girder; a girder's underside voted cap). Pier-cap points *on* a bottom
//! (within the tolerance) are either the deck's underside or the cap's top face beside it (on
//! girder decks, between the girders). The cap's top has the cap under it; the deck's
//! underside has air: with `bottom_on_plane`, one with no cap point straight below it (within
//! a voxel horizontally, [`CAP_TOP_MAX_DEPTH`] down) is re-examined with its own class allowed
//! (a box girder's bottom slab beside the cap, voted cap).
//!
//! The assumption is checked per footprint cell: where deck points below the bottom form an
//! underside of their own (their local surface faces up or down, within
//! [`UNDERSIDE_MAX_DEG`] of up, on at least [`UNDERSIDE_MIN_POINTS`] points of a cell), the deck
//! goes deeper there than the bottom (a haunched girder near its pier, a dropped slab), and
//! the pass steps aside in that cell and its 8 neighbours (`bottom_stepped_aside` counts the
//! points left alone). What a cap voted deck leaves below the bottom are the cap's upright
//! faces, which do not trigger it, and its top face, which would: a deck's underside has air
//! below it, a cap's top has the cap, so with `underside_over_air` a facing point with cap
//! points straight below it (as for `bottom_on_plane`) does not count. A haunch deepest over
//! its cap still counts in the cells beside the cap, whose 8 neighbours cover the cap's. A
//! cap's *bottom* face voted deck has air below it too; what tells it from a haunch is where
//! it starts: a haunch leaves the bottom and descends, so with `haunch_from_bottom` a
//! connected region of such cells counts only when its shallowest underside point lies within
//! a voxel of the bottom, and a cap's bottom face lies a cap's depth below.

use crate::geometry::spatial::cells::{connected_components, neighbours_8};
use crate::geometry::spatial::hash::{FastMap, FastSet};
use crate::labels::Label;

use rayon::prelude::*;

use crate::geometry::Vec3;
use crate::segment3d::refine::context::{Context, Proposal, Proposals, DECK, PIER_CAP};
use crate::segment3d::refine::planes::{dilated, Footprint, PlaneModel};
use crate::segment3d::refine::report::RefineReport;

/// A surface faces up or down when its normal is within this angle of up: steeper than any
/// haunch or dropped soffit is sloped (a parabolic haunch reaches about 30°), flatter than an
/// upright face (90°).
pub const UNDERSIDE_MAX_DEG: f32 = 45.0;

/// Points of a footprint cell on a lower underside before the cell counts as one where the
/// deck goes deeper: more than noise at a cap's corners, fewer than a metre of haunch holds
/// at any scan density the pipeline runs at.
pub const UNDERSIDE_MIN_POINTS: usize = 5;

/// How far below a cap-labelled point on a deck bottom the cap's own points are looked for,
/// metres: deeper than the caps the generator builds (hammerheads reach about 2 m).
pub const CAP_TOP_MAX_DEPTH: f32 = 3.0;

/// Propose re-examining deck points below the deck's bottom and cap points above it.
pub fn propose(ctx: &Context, model: &PlaneModel, labels: &[Label], props: &mut Proposals, rep: &mut RefineReport) {
    let tol = ctx.p.deck_bottom_tol;
    let mut below = Vec::new();
    // Per point of `below`: how far below the bottom it lies.
    let mut below_depth = Vec::new();
    let mut on_plane = Vec::new();
    for (i, &l) in labels.iter().enumerate() {
        if (l != DECK && l != PIER_CAP) || props.is_claimed(i as u32) {
            continue;
        }
        let q = ctx.points[i];
        let Some(b) = model.bottom_at(q) else { continue };
        let dh = ctx.height(q) - b;
        if l == PIER_CAP && dh > tol {
            if props.claim(i as u32, Proposal::Reexamine { own: false }) {
                rep.deck_bottom += 1;
            }
        } else if l == PIER_CAP && dh >= -tol && ctx.p.bottom_on_plane {
            on_plane.push(i as u32);
        } else if l == DECK && dh < -tol {
            below.push(i as u32);
            below_depth.push(-dh);
        }
    }
    // Cap points on a bottom: the cap's top face has the cap under it (its bottom face, within
    // CAP_TOP_MAX_DEPTH, straight below); the deck's underside has air. Cap points are pooled
    // in footprint cells of `under` so each lookup reads its 3 x 3 cells only.
    let under = ctx.p.deck_bottom_tol.max(ctx.voxel);
    let grid = Footprint::new(ctx.up, under);
    let mut caps: FastMap<(i64, i64), Vec<u32>> = FastMap::default();
    if !on_plane.is_empty() || (ctx.p.underside_over_air && !below.is_empty()) {
        for (j, &l) in labels.iter().enumerate() {
            if l == PIER_CAP {
                caps.entry(grid.key(ctx.points[j])).or_default().push(j as u32);
            }
        }
    }
    let cap_straight_below = |i: u32| {
        let q = ctx.points[i as usize];
        let h = ctx.height(q);
        let (cx, cy) = grid.key(q);
        let straight_below = |j: &u32| {
            let p = ctx.points[*j as usize];
            let d = p - q;
            let dz = d.dot(ctx.up);
            ctx.height(p) < h - tol && (d - ctx.up * dz).length_squared() <= under * under && d.length_squared() <= CAP_TOP_MAX_DEPTH * CAP_TOP_MAX_DEPTH
        };
        (-1..=1).any(|dx| (-1..=1).any(|dy| caps.get(&(cx + dx, cy + dy)).is_some_and(|v| v.iter().any(straight_below))))
    };
    let cap_below: Vec<bool> = on_plane.par_iter().map(|&i| cap_straight_below(i)).collect();
    for (&i, cap) in on_plane.iter().zip(cap_below) {
        if !cap && props.claim(i, Proposal::Reexamine { own: true }) {
            rep.bottom_on_plane += 1;
        }
    }
    // Cells where the deck goes deeper than its bottom: a lower underside of deck points, not
    // a cap's top voted deck (with `underside_over_air`: the cap straight below it).
    let cos = UNDERSIDE_MAX_DEG.to_radians().cos();
    let up = ctx.up;
    let facing = ctx.local_normals(&below, |j| labels[j as usize] == DECK, |n: Vec3| n.dot(up).abs() >= cos);
    let over_cap: Vec<bool> = below.par_iter().zip(&facing).map(|(&i, &f)| f && ctx.p.underside_over_air && cap_straight_below(i)).collect();
    // Per footprint cell: its facing points, and the shallowest one's depth below the bottom.
    // A haunch leaves the bottom: its underside starts at the bottom and descends, so the
    // shallowest facing point of a region of such cells lies within a voxel (the facing
    // test's own neighbourhood) of the bottom. A cap's bottom face voted deck, with air below
    // it, faces down too, but a whole cap's depth below the bottom (0.57-1.05 m on tuning
    // beams 14 and 42, where the pass had stepped aside for it); it is not the deck going deeper.
    let mut per_cell: FastMap<(i64, i64), (usize, f32)> = FastMap::default();
    for (((&i, &depth), f), cap) in below.iter().zip(&below_depth).zip(&facing).zip(&over_cap) {
        if *f && !cap {
            let e = per_cell.entry(model.grid.key(ctx.points[i as usize])).or_insert((0, f32::INFINITY));
            *e = (e.0 + 1, e.1.min(depth));
        }
    }
    let cells: Vec<(i64, i64)> = per_cell.iter().filter(|(_, &(n, _))| n >= UNDERSIDE_MIN_POINTS).map(|(&c, _)| c).collect();
    let leaving: FastSet<(i64, i64)> = connected_components(&cells, neighbours_8)
        .into_iter()
        .filter(|comp| !ctx.p.haunch_from_bottom || comp.iter().any(|c| per_cell[c].1 <= ctx.voxel))
        .flatten()
        .collect();
    let deeper: FastSet<(i64, i64)> = dilated(&leaving);
    for i in below {
        if deeper.contains(&model.grid.key(ctx.points[i as usize])) {
            rep.bottom_stepped_aside += 1;
        } else if props.claim(i, Proposal::Reexamine { own: false }) {
            rep.deck_bottom += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::geometry::Vec3;
    use crate::labels::Label;
    use crate::segment3d::refine::context::{DECK, PIER, PIER_CAP};
    use crate::segment3d::refine::tests::{only, patch};
    use crate::segment3d::refine::{refine, RefineParams};

    #[test]
    fn a_cap_top_voted_deck_below_the_girder_goes_back_to_the_cap() {
        // Road at z 2 (20 x 8 m), one girder under it (bottom z 1, y in [-0.3, 0.3]), a cap
        // under the girder (z 0.2..1, x 9..11, y -3..3) on a pier column (x 9.5..10.5,
        // y -0.5..0.5, down to z -3). The cap's upper 0.4 m is voted deck.
        let mut pts = Vec::new();
        let mut truth = Vec::new();
        let mut add = |pts: &mut Vec<Vec3>, lo: Vec3, du: Vec3, dv: Vec3, nu: usize, nv: usize, c: Label| {
            let n = pts.len();
            patch(pts, lo, du, dv, nu, nv);
            truth.resize(truth.len() + pts.len() - n, c);
        };
        let s = 0.1;
        add(&mut pts, Vec3::new(0.0, -4.0, 2.0), Vec3::X * s, Vec3::Y * s, 200, 80, DECK);
        add(&mut pts, Vec3::new(0.0, -0.3, 1.0), Vec3::X * s, Vec3::Y * s, 200, 7, DECK);
        for y in [-0.3, 0.3] {
            add(&mut pts, Vec3::new(0.0, y, 1.0 + s), Vec3::X * s, Vec3::Z * s, 200, 9, DECK);
        }
        for x in [9.0, 11.0] {
            add(&mut pts, Vec3::new(x, -3.0, 0.2), Vec3::Y * s, Vec3::Z * s, 61, 8, PIER_CAP);
        }
        for y in [-3.0, 3.0] {
            add(&mut pts, Vec3::new(9.0 + s, y, 0.2), Vec3::X * s, Vec3::Z * s, 19, 8, PIER_CAP);
        }
        for x in [9.5, 10.5] {
            add(&mut pts, Vec3::new(x, -0.5, -3.0), Vec3::Y * s, Vec3::Z * s, 11, 32, PIER);
        }
        for y in [-0.5, 0.5] {
            add(&mut pts, Vec3::new(9.5 + s, y, -3.0), Vec3::X * s, Vec3::Z * s, 9, 32, PIER);
        }
        let mut lab = truth.clone();
        for (i, q) in pts.iter().enumerate() {
            if truth[i] == PIER_CAP && q.z > 0.6 {
                lab[i] = DECK;
            }
        }
        let wrong = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        let rep = refine(&pts, &mut lab, Vec3::Z, 0.1, &RefineParams::default());
        let left = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        assert!(wrong > 200 && left * 5 < wrong && rep.deck_bottom > 0, "wrong {wrong} -> {left}: {rep:?}");
        let girder_bottom_kept = (0..pts.len()).filter(|&i| truth[i] == DECK && pts[i].z < 1.01).all(|i| lab[i] == DECK);
        assert!(girder_bottom_kept, "{rep:?}");
    }

    #[test]
    fn a_cap_top_face_voted_deck_is_not_taken_for_a_deeper_deck() {
        // A slab: road at z 2 and soffit at z 1 (20 x 8 m, the soffit hidden over the cap); a
        // cap under it (x 9..11, y -3..3, z 0.2..0.9) whose top and bottom faces are scanned.
        // The cap's upper 0.35 m is voted deck on its third at y < -1.5, top face included:
        // the face, horizontal and below the soffit, looks like a deeper underside, but it has
        // the cap (its bottom face) under it.
        let s = 0.1;
        let (mut pts, mut truth) = (Vec::new(), Vec::new());
        let mut add = |lo: Vec3, du: Vec3, dv: Vec3, nu: usize, nv: usize, c: Label| {
            let n = pts.len();
            patch(&mut pts, lo, du, dv, nu, nv);
            truth.resize(truth.len() + pts.len() - n, c);
        };
        add(Vec3::new(0.0, -4.0, 2.0), Vec3::X * s, Vec3::Y * s, 200, 80, DECK);
        add(Vec3::new(0.0, -4.0, 1.0), Vec3::X * s, Vec3::Y * s, 90, 80, DECK);
        add(Vec3::new(11.1, -4.0, 1.0), Vec3::X * s, Vec3::Y * s, 89, 80, DECK);
        for x in [9.0, 11.0] {
            add(Vec3::new(x, -3.0, 0.2), Vec3::Y * s, Vec3::Z * s, 61, 8, PIER_CAP);
        }
        for y in [-3.0, 3.0] {
            add(Vec3::new(9.0 + s, y, 0.2), Vec3::X * s, Vec3::Z * s, 19, 8, PIER_CAP);
        }
        for z in [0.2, 0.9] {
            add(Vec3::new(9.1, -2.9, z), Vec3::X * s, Vec3::Y * s, 19, 59, PIER_CAP);
        }
        for y in [-0.5, 0.5] {
            add(Vec3::new(9.5, y, -3.0), Vec3::X * s, Vec3::Z * s, 11, 32, PIER);
        }
        let mut lab = truth.clone();
        for (i, q) in pts.iter().enumerate() {
            if truth[i] == PIER_CAP && q.z > 0.55 && q.y < -1.5 {
                lab[i] = DECK;
            }
        }
        let wrong = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        let mut fixed = lab.clone();
        let rep = refine(&pts, &mut fixed, Vec3::Z, 0.1, &only("deck_bottom"));
        let left = fixed.iter().zip(&truth).filter(|(a, b)| a != b).count();
        // What is left: the top face's middle, farther than the re-examination's reach (5
        // voxels) from any cap point not re-examined, becomes other; none stays deck.
        let still_deck = (0..pts.len()).filter(|&i| truth[i] == PIER_CAP && fixed[i] == DECK).count();
        assert!(wrong > 300 && left * 3 < wrong && still_deck == 0, "wrong {wrong} -> {left} ({still_deck} deck): {rep:?}");
        // Counting the cap's top as an underside steps aside over the whole cap (with
        // `haunch_from_bottom` off too: the face, 0.1 m under the soffit, is within a voxel of
        // it, so that check alone is not sure to catch it).
        let mut old = lab.clone();
        let r = refine(&pts, &mut old, Vec3::Z, 0.1, &RefineParams { underside_over_air: false, haunch_from_bottom: false, ..only("deck_bottom") });
        let left_old = old.iter().zip(&truth).filter(|(a, b)| a != b).count();
        assert!(left_old * 2 > wrong && r.bottom_stepped_aside > 0, "wrong {wrong} -> {left_old} without: {r:?}");
    }
}

#[cfg(test)]
mod unusual_tests {
    use crate::geometry::Vec3;
    use crate::labels::Label;
    use crate::segment3d::refine::context::{DECK, PIER, PIER_CAP};
    use crate::segment3d::refine::tests::{only, patch};
    use crate::segment3d::refine::{refine, RefineParams};

    /// Road at z 2 (40 x 8 m, pier line at x 20) over five girders whose underside is at z 1
    /// and, with `haunch`, deepens linearly to z 0.5 over the 4 m either side of the pier; a cap under them (a box from the girders' bottom at the pier down 0.8 m, x 19..21)
    /// on two wall piers. Correctly labelled.
    fn bridge(haunch: bool) -> (Vec<Vec3>, Vec<Label>) {
        let s = 0.1;
        let (mut pts, mut lab) = (Vec::new(), Vec::new());
        let add = |pts: &mut Vec<Vec3>, lab: &mut Vec<Label>, new: Vec<Vec3>, c: Label| {
            lab.extend(std::iter::repeat_n(c, new.len()));
            pts.extend(new);
        };
        let mut road = Vec::new();
        patch(&mut road, Vec3::new(0.0, -4.0, 2.0), Vec3::X * s, Vec3::Y * s, 400, 80);
        add(&mut pts, &mut lab, road, DECK);
        let bottom = |x: f32| if haunch { 1.0 - 0.5 * (1.0 - (x - 20.0).abs() / 4.0).max(0.0) } else { 1.0 };
        // Five girders; the middle one 1 m wide, the others 0.2 m (their undersides too small
        // for a plane of their own). Over the cap the undersides are hidden.
        for (y0, hw) in [(-3.0f32, 0.1f32), (-1.5, 0.1), (0.0, 0.5), (1.5, 0.1), (3.0, 0.1)] {
            let mut g = Vec::new();
            for i in 0..400 {
                let x = i as f32 * s;
                let zb = bottom(x);
                if !(19.0..=21.0).contains(&x) {
                    let mut y = y0 - hw;
                    while y <= y0 + hw + 1e-3 {
                        g.push(Vec3::new(x, y, zb));
                        y += s;
                    }
                }
                let mut z = zb + s;
                while z < 2.0 {
                    g.push(Vec3::new(x, y0 - hw, z));
                    g.push(Vec3::new(x, y0 + hw, z));
                    z += s;
                }
            }
            add(&mut pts, &mut lab, g, DECK);
        }
        let (cap, pier) = cap_on_piers(20.0, bottom(20.0), 8, -4.0);
        add(&mut pts, &mut lab, cap, PIER_CAP);
        add(&mut pts, &mut lab, pier, PIER);
        (pts, lab)
    }

    /// A cap under a deck at `x` (x ± 1, y ± 3.5 m, `layers` rows of 0.1 m down from `top`;
    /// its faces and bottom) on two wall piers (x ± 0.4, y ± 2.5) from `ground` up to it.
    fn cap_on_piers(x: f32, top: f32, layers: usize, ground: f32) -> (Vec<Vec3>, Vec<Vec3>) {
        let s = 0.1;
        let bottom = top - s * layers as f32;
        let mut cap = Vec::new();
        for xf in [x - 1.0, x + 1.0] {
            patch(&mut cap, Vec3::new(xf, -3.5, bottom), Vec3::Y * s, Vec3::Z * s, 71, layers);
        }
        for y in [-3.5f32, 3.5] {
            patch(&mut cap, Vec3::new(x - 1.0 + s, y, bottom), Vec3::X * s, Vec3::Z * s, 19, layers);
        }
        patch(&mut cap, Vec3::new(x - 1.0 + s, -3.5 + s, bottom), Vec3::X * s, Vec3::Y * s, 19, 69);
        let mut pier = Vec::new();
        for xp in [x - 0.4, x + 0.4] {
            patch(&mut pier, Vec3::new(xp, -2.5, ground), Vec3::Y * s, Vec3::Z * s, 51, (10.0 * (bottom - ground)) as usize);
        }
        (cap, pier)
    }

    #[test]
    fn on_a_grade_a_soffit_is_as_deep_as_it_is_below_the_road_over_it() {
        // A slab on a 4 % grade: road z = 6 - 0.04 x (60 x 8 m), its soffit 0.8 m below it,
        // seen only over x 40..60 (the rest hidden), a cap under the soffit at x 49..51 (0.9 m
        // deep) on a pier; correctly labelled. The soffit strip's mean height is the road's at
        // x 50 less 0.8, 1.6 m below the road's mean (at x 30): measured against that mean, a
        // bottom 1.6 m below the road would cut through the cap, whose upper half would be
        // re-examined as cap above the deck's bottom.
        let s = 0.1;
        let road = |x: f32| 6.0 - 0.04 * x;
        let (mut pts, mut lab) = (Vec::new(), Vec::new());
        let add = |pts: &mut Vec<Vec3>, lab: &mut Vec<Label>, new: Vec<Vec3>, c: Label| {
            lab.extend(std::iter::repeat_n(c, new.len()));
            pts.extend(new);
        };
        let deck: Vec<Vec3> = (0..600)
            .flat_map(|i| (0..80).map(move |j| (i as f32 * s, -4.0 + j as f32 * s)))
            .flat_map(|(x, y)| {
                let under = (40.0..=60.0).contains(&x) && !(49.0..=51.0).contains(&x);
                let mut v = vec![Vec3::new(x, y, road(x))];
                if under {
                    v.push(Vec3::new(x, y, road(x) - 0.8));
                }
                v
            })
            .collect();
        add(&mut pts, &mut lab, deck, DECK);
        let (cap, pier) = cap_on_piers(50.0, road(50.0) - 0.8, 9, 0.0);
        let n_cap = cap.len();
        add(&mut pts, &mut lab, cap, PIER_CAP);
        add(&mut pts, &mut lab, pier, PIER);
        let truth = lab.clone();
        let rep = refine(&pts, &mut lab, Vec3::Z, 0.1, &only("deck_bottom"));
        let moved = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        assert_eq!(moved, 0, "{n_cap} cap points; {rep:?}");
    }

    #[test]
    fn a_cap_voted_deck_under_girders_of_one_depth_goes_back_to_the_cap() {
        let (pts, truth) = bridge(false);
        let mut lab = truth.clone();
        for (i, q) in pts.iter().enumerate() {
            if truth[i] == PIER_CAP && q.z > 0.6 {
                lab[i] = DECK;
            }
        }
        // Under the narrow girders (|y| > 0.8) only the wide one's bottom, taken by its depth,
        // reaches them.
        let under_narrow = |lab: &[Label]| (0..pts.len()).filter(|&i| truth[i] == PIER_CAP && pts[i].y.abs() > 0.8 && lab[i] != PIER_CAP).count();
        let wrong = under_narrow(&lab);
        let mut by_piece = lab.clone();
        refine(&pts, &mut by_piece, Vec3::Z, 0.1, &RefineParams { bottom_by_depth: false, ..RefineParams::default() });
        let r = refine(&pts, &mut lab, Vec3::Z, 0.1, &RefineParams::default());
        let (left, left_by_piece) = (under_narrow(&lab), under_narrow(&by_piece));
        assert!(wrong > 100 && left * 5 < wrong && r.deck_bottom > 0, "wrong {wrong} -> {left}: {r:?}");
        assert!(left * 2 < left_by_piece, "by the fitted piece alone {left_by_piece} of {wrong} stay wrong, by depth {left}");
    }

    #[test]
    fn girder_undersides_voted_cap_beside_the_cap_go_back_to_the_deck_and_the_cap_top_stays() {
        // The cap's top face is scanned between the girders, on the girders' bottom plane;
        // the girders' undersides within 0.5 m of the cap are voted cap.
        let (mut pts, mut truth) = bridge(false);
        let mut y = -3.4f32;
        while y <= 3.4 {
            let between = [(-3.0f32, 0.1f32), (-1.5, 0.1), (0.0, 0.5), (1.5, 0.1), (3.0, 0.1)].iter().all(|&(y0, hw)| (y - y0).abs() > hw + 0.05);
            if between {
                for k in 1..20 {
                    pts.push(Vec3::new(19.0 + 0.1 * k as f32, y, 1.0));
                    truth.push(PIER_CAP);
                }
            }
            y += 0.1;
        }
        let mut lab = truth.clone();
        let beside = |q: Vec3| q.z < 1.01 && ((18.5..19.0).contains(&q.x) || (21.0..21.5).contains(&q.x));
        let voted: Vec<usize> = (0..pts.len()).filter(|&i| truth[i] == DECK && beside(pts[i])).collect();
        for &i in &voted {
            lab[i] = PIER_CAP;
        }
        let cap_top: Vec<usize> = (0..pts.len()).filter(|&i| truth[i] == PIER_CAP && pts[i].z > 0.99).collect();
        let mut off = lab.clone();
        refine(&pts, &mut off, Vec3::Z, 0.1, &RefineParams { bottom_on_plane: false, ..RefineParams::default() });
        let r = refine(&pts, &mut lab, Vec3::Z, 0.1, &RefineParams::default());
        let wrong = |l: &[Label], set: &[usize]| set.iter().filter(|&&i| l[i] != truth[i]).count();
        assert!(voted.len() > 40 && cap_top.len() > 200, "{} {}", voted.len(), cap_top.len());
        assert!(wrong(&off, &voted) * 2 > voted.len(), "without the rule the undersides stay cap: {}", wrong(&off, &voted));
        assert!(wrong(&lab, &voted) * 5 < voted.len() && r.bottom_on_plane > 0, "{} of {} still cap: {r:?}", wrong(&lab, &voted), voted.len());
        assert!(wrong(&lab, &cap_top) * 20 < cap_top.len(), "{} of {} cap-top points lost", wrong(&lab, &cap_top), cap_top.len());
    }

    #[test]
    fn a_haunched_girder_is_left_alone() {
        // Valid but unusual: the girders deepen by 0.5 m towards the pier.
        let (pts, truth) = bridge(true);
        let mut lab = truth.clone();
        let r = refine(&pts, &mut lab, Vec3::Z, 0.1, &RefineParams::default());
        let haunch = (0..pts.len()).filter(|&i| truth[i] == DECK && pts[i].z < 0.99).count();
        let lost = (0..pts.len()).filter(|&i| truth[i] == DECK && pts[i].z < 0.99 && lab[i] != DECK).count();
        assert!(haunch > 500 && lost * 50 <= haunch, "{lost} of {haunch} haunch points lost: {r:?}");
    }

    #[test]
    fn a_cap_bottom_voted_deck_a_caps_depth_below_the_girders_goes_back_to_the_cap() {
        // The cap's lower half (its bottom face, with air below it, and the faces above it up
        // to 0.4 m) voted deck, 0.4-0.8 m under the girders' bottom: it faces down like a
        // haunch, but starts nowhere near the bottom. With `haunch_from_bottom` off the pass
        // takes it for the deck going deeper and steps aside.
        let (pts, truth) = bridge(false);
        let mut lab = truth.clone();
        for (i, q) in pts.iter().enumerate() {
            if truth[i] == PIER_CAP && q.z < 0.6 {
                lab[i] = DECK;
            }
        }
        let wrong = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        let run = |p: &RefineParams| {
            let mut l = lab.clone();
            let r = refine(&pts, &mut l, Vec3::Z, 0.1, p);
            let still_deck = (0..pts.len()).filter(|&i| truth[i] == PIER_CAP && l[i] == DECK).count();
            (still_deck, r)
        };
        // Every one is re-examined, none left deck (those beside the pier's top go to the pier,
        // the re-examination's nearest labels).
        let (still_deck, r) = run(&only("deck_bottom"));
        assert!(wrong > 500 && r.deck_bottom == wrong && r.bottom_stepped_aside == 0 && still_deck == 0, "{wrong} wrong: {r:?}");
        let (still_deck, r) = run(&RefineParams { haunch_from_bottom: false, ..only("deck_bottom") });
        assert!(r.bottom_stepped_aside * 2 > wrong && still_deck * 2 > wrong, "without the check, {still_deck} of {wrong} stay deck: {r:?}");
    }
}

//! Pass `thick_hangers`: a hanger is a thin line.
//!
//! A suspension bridge's tower leg is upright and long, as a hanger is, and in a view of a long
//! bridge it is a few pixels wide, as a hanger is: on tuning suspension 10 (600 m span) with a
//! prompt of clicks, 45 % of the towers' points were voted suspender, in components up to 70 m
//! high.
//!
//! Assumption: a hanger is a cable or rod, a few centimetres thick, so the points of a
//! suspender component (cells of `adjacency`, 26-connected) lie close to one line. Checked per
//! component of at least [`MIN_POINTS`]: the root mean square distance of its points from their
//! principal axis. Measured there, the hangers' components (with their stray points) lie within
//! 0.53 m RMS of their axis and the tower pieces voted suspender 0.80-6.7 m; a component beyond
//! [`MAX_RMS_POLE_RADII`] `pole_radius` that touches a tower (within `support_reach` cells) is
//! that tower's. One that touches no tower is left alone: thick suspender components away from
//! the towers are hangers joined through stray labels at the cable or the road, and re-examined
//! they were lost (tuning suspensions 5 and 10 with the full mask, 96.09 -> 92.89 and 95.37 ->
//! 90.76, when such components were re-examined).

use crate::geometry::eigen::symmetric_eigen;
use crate::geometry::pca::covariance;
use crate::labels::Label;
use crate::segment3d::refine::cells::CellIndex;
use crate::segment3d::refine::context::{Context, Proposal, Proposals, SUSPENDER, TOWER};
use crate::segment3d::refine::report::RefineReport;

/// Fewest points of a component judged: fewer do not make a line's fit.
pub const MIN_POINTS: usize = 10;

/// Thickest hanger component, in `pole_radius` (0.25 m by default): 3, so 0.75 m RMS, between the
/// hangers' 0.53 m and the tower pieces' 0.80 m above.
pub const MAX_RMS_POLE_RADII: f32 = 3.0;

/// Propose setting to tower the suspender components too thick for a hanger that touch a tower.
pub fn propose(ctx: &Context, labels: &[Label], props: &mut Proposals, rep: &mut RefineReport) {
    let cells = CellIndex::of_classes(ctx.points, labels, ctx.adjacency, &[SUSPENDER, TOWER]);
    let reach = ctx.p.support_reach as i64;
    let max_rms = MAX_RMS_POLE_RADII * ctx.p.pole_radius;
    for comp in cells.components(SUSPENDER) {
        let pts: Vec<_> = cells.points_of(&comp).map(|i| ctx.points[i as usize]).collect();
        if pts.len() < MIN_POINTS {
            continue;
        }
        let (_, cov) = covariance(pts.iter().copied());
        let (vals, _) = symmetric_eigen(cov);
        // Off the principal axis: the two smaller variances.
        if (vals[1].max(0.0) + vals[2].max(0.0)).sqrt() <= max_rms {
            continue;
        }
        if !comp.iter().any(|&cell| cells.touches(cell, &[TOWER], reach)) {
            continue;
        }
        for i in cells.points_of(&comp) {
            if props.claim(i, Proposal::Set(TOWER)) {
                rep.thick_hangers += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::geometry::Vec3;
    use crate::labels::Label;
    use crate::segment3d::refine::context::{CABLE, DECK, SUSPENDER, TOWER};
    use crate::segment3d::refine::refine;
    use crate::segment3d::refine::tests::{only, patch};

    /// A road (deck, 40 x 6 m at z 0), a main cable along y 3 at z 15 (cable), hangers every 8 m
    /// from the road to it (suspender, 0.1 m apart), and a tower leg at x 38: 3 x 2 m, 0-30 m
    /// high, its upper 10 m tower and its lower 20 m voted suspender.
    fn hangers_and_leg() -> (Vec<Vec3>, Vec<Label>, std::ops::Range<usize>, std::ops::Range<usize>) {
        let mut pts = Vec::new();
        let mut labels = Vec::new();
        let mut add = |pts: &mut Vec<Vec3>, from: usize, l: Label| labels.resize(labels.len() + pts.len() - from, l);
        patch(&mut pts, Vec3::ZERO, Vec3::X * 0.2, Vec3::Y * 0.2, 180, 30);
        add(&mut pts, 0, DECK);
        let n = pts.len();
        patch(&mut pts, Vec3::new(0.0, 3.0, 15.0), Vec3::X * 0.1, Vec3::Z * 0.05, 380, 3);
        add(&mut pts, n, CABLE);
        let hangers = pts.len();
        for k in 0..4 {
            let n = pts.len();
            patch(&mut pts, Vec3::new(4.0 + 8.0 * k as f32, 3.0, 0.2), Vec3::X * 0.02, Vec3::Z * 0.1, 2, 146);
            add(&mut pts, n, SUSPENDER);
        }
        let leg = pts.len();
        for (lo, du, dv, nu) in [
            (Vec3::new(38.0, 2.0, 0.0), Vec3::X * 0.2, 15),
            (Vec3::new(38.0, 4.0, 0.0), Vec3::X * 0.2, 15),
            (Vec3::new(38.0, 2.0, 0.0), Vec3::Y * 0.2, 10),
            (Vec3::new(41.0, 2.0, 0.0), Vec3::Y * 0.2, 10),
        ]
        .map(|(lo, du, nu)| (lo, du, Vec3::Z * 0.2, nu))
        {
            patch(&mut pts, lo, du, dv, nu, 150);
        }
        let voted: Vec<Label> = pts[leg..].iter().map(|p| if p.z < 20.0 { SUSPENDER } else { TOWER }).collect();
        labels.extend(voted);
        (pts, labels, hangers..leg, leg..usize::MAX)
    }

    #[test]
    fn a_tower_leg_voted_suspender_becomes_tower_and_the_hangers_stay() {
        let (pts, mut labels, hangers, leg) = hangers_and_leg();
        let leg = leg.start..pts.len();
        let r = refine(&pts, &mut labels, Vec3::Z, 0.3, &only("thick_hangers"));
        assert!(r.thick_hangers > 0, "{r:?}");
        assert!(labels[leg].iter().all(|&l| l == TOWER), "the whole leg is tower");
        assert!(labels[hangers].iter().all(|&l| l == SUSPENDER), "every hanger stays");
    }

    #[test]
    fn a_thick_suspender_component_touching_no_tower_is_left_alone() {
        // The same leg voted suspender from top to bottom: nothing says what it is instead.
        let (pts, mut labels, _, leg) = hangers_and_leg();
        for l in &mut labels[leg.start..] {
            *l = SUSPENDER;
        }
        let before = labels.clone();
        let r = refine(&pts, &mut labels, Vec3::Z, 0.3, &only("thick_hangers"));
        assert_eq!((r.thick_hangers, &labels), (0, &before), "{r:?}");
    }

    #[test]
    fn hangers_with_stray_points_and_one_beside_the_tower_are_left_alone() {
        // Each hanger with a stray point every 10th, 0.4 m off it; the leg all tower, and one
        // more hanger 0.8 m from its face, so that it touches the tower.
        let (mut pts, mut labels, hangers, leg) = hangers_and_leg();
        for (k, p) in pts[hangers.clone()].iter_mut().enumerate() {
            if k % 10 == 0 {
                p.y += 0.4;
            }
        }
        for l in &mut labels[leg.start..] {
            *l = TOWER;
        }
        let n = pts.len();
        patch(&mut pts, Vec3::new(37.2, 3.0, 0.2), Vec3::X * 0.02, Vec3::Z * 0.1, 2, 146);
        labels.resize(pts.len(), SUSPENDER);
        let before = labels.clone();
        let r = refine(&pts, &mut labels, Vec3::Z, 0.3, &only("thick_hangers"));
        assert_eq!(r.thick_hangers, 0, "{r:?}");
        assert!(labels[n..].iter().all(|&l| l == SUSPENDER) && labels == before);
    }
}

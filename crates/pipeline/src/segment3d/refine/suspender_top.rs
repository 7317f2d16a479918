//! Pass `suspender_top`: suspenders grown up to the cable that carries them.
//!
//! Seen from a few hundred metres, the last metre or two of a suspender below the main cable
//! falls in the cable's pixels and is voted cable (tuning suspension seed 3: 193 of 1 473
//! suspender points, 0.2-2.3 m from the cable, median 0.9 m). Assumption, checked per
//! suspender component (cells of `adjacency`): its top is a near-vertical line (linearity ≥
//! `min_linearity`, within `line_angle_deg` of up), a hanger ([`hanger_top`] says which points
//! are its top). Components that are not (an inclined stay, a fragment too short to fit) are
//! left alone.
//! From the component's highest point the pass walks up the line's axis in steps of
//! `pole_radius`, at most `suspender_reach` metres: in each step, cable points within
//! `pole_radius` of the axis become suspender, and the walk stops at the first step with any
//! point that is not suspender between one and three `pole_radius` from the axis — where
//! something wider than the hanger begins, the cable itself (whose points there stay cable).

use crate::geometry::Vec3;
use crate::labels::Label;
use crate::segment3d::refine::cells::CellIndex;
use crate::segment3d::refine::context::{Context, Proposal, Proposals, CABLE, SUSPENDER};
use crate::segment3d::refine::pole_extended::{line_end, vertical_line};
use crate::segment3d::refine::report::RefineReport;

/// Outer radius of the ring that tells the cable has begun, in `pole_radius`: 3, the
/// hanger's own radius is 1, and the main cable (tens of centimetres thick and inclined)
/// fills the ring where the axis meets it.
const RING_OUTER: f32 = 3.0;

/// The points of a suspender component (`members`, highest at height `hi`) its hanger's line
/// is fitted to: [`line_end`] downwards from its highest, its highest 10 however far down they
/// reach. A hanger is straight from the deck to the cable, and seen from a few hundred metres
/// has a point every 0.3-1.6 m: on tuning suspensions 9 and 10 (450 and 600 m spans) 45 of 47
/// and 49 of 49 hanger components had fewer than 10 points in their top 2 m (their highest 10
/// spanned 5-6 m at the median, up to 12 m), and the hanger points voted cable above them (100
/// of 125 and 112 of 161) were left cable.
fn hanger_top(members: &[u32], points: &[Vec3], up: Vec3, hi: f32, fit_height: f32) -> Vec<Vec3> {
    line_end(members, points, -up, -hi, fit_height, None)
}

/// Propose setting to suspender the cable points on each hanger's axis below the cable.
pub fn propose(ctx: &Context, labels: &[Label], props: &mut Proposals, rep: &mut RefineReport) {
    let (points, up, p) = (ctx.points, ctx.up, ctx.p);
    if !labels.contains(&CABLE) {
        return;
    }
    let cells = CellIndex::of_class(points, labels, ctx.adjacency, SUSPENDER);
    let cos_a = p.line_angle_deg.to_radians().cos();
    let step = p.pole_radius;
    let mut grow: Vec<u32> = Vec::new();
    let mut buf = Vec::new();
    for comp in cells.components(SUSPENDER) {
        let members: Vec<u32> = cells.points_of(&comp).collect();
        let hi = members.iter().map(|&i| points[i as usize].dot(up)).fold(f32::NEG_INFINITY, f32::max);
        let top = hanger_top(&members, points, up, hi, p.pole_fit_height);
        let Some((c, d)) = vertical_line(&top, up, p.min_linearity, cos_a) else { continue };
        let mut found = Vec::new();
        let mut h = hi;
        'walk: while h < hi + p.suspender_reach {
            let a = c + d * ((h + 0.5 * step - c.dot(up)) / d.dot(up));
            ctx.tree.radius(a, RING_OUTER * step, &mut buf);
            found.clear();
            for &j in &buf {
                let q = points[j as usize];
                let qh = q.dot(up);
                if qh <= h || qh > h + step {
                    continue;
                }
                let off = q - a;
                let radial = (off - d * off.dot(d)).length();
                let l = labels[j as usize];
                if radial > step && l != SUSPENDER {
                    break 'walk;
                }
                if radial <= step && l == CABLE {
                    found.push(j);
                }
            }
            grow.extend_from_slice(&found);
            h += step;
        }
    }
    grow.sort_unstable();
    grow.dedup();
    for j in grow {
        if props.claim(j, Proposal::Set(SUSPENDER)) {
            rep.suspender_top += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::geometry::Vec3;
    use crate::labels::OTHER;
    use crate::segment3d::refine::context::{CABLE, SUSPENDER};
    use crate::segment3d::refine::refine;
    use crate::segment3d::refine::tests::only;

    /// A main cable along x at z 20 (a tube of 0.3 m radius) and hangers at x = 5, 15 from
    /// z 5 up to its underside, every 0.1 m.
    fn cable_and_hangers() -> (Vec<Vec3>, Vec<crate::labels::Label>) {
        let mut pts = Vec::new();
        let mut lab = Vec::new();
        for i in 0..200 {
            for k in 0..12 {
                let t = k as f32 / 12.0 * std::f32::consts::TAU;
                pts.push(Vec3::new(i as f32 * 0.1, 0.3 * t.cos(), 20.0 + 0.3 * t.sin()));
                lab.push(CABLE);
            }
        }
        for x in [5.0, 15.0] {
            for k in 0..147 {
                pts.push(Vec3::new(x, 0.0, 5.0 + k as f32 * 0.1));
                lab.push(SUSPENDER);
            }
        }
        // Ground far below, so the scan has other too.
        pts.push(Vec3::new(0.0, 0.0, 0.0));
        lab.push(OTHER);
        (pts, lab)
    }

    #[test]
    fn a_hangers_top_voted_cable_goes_back_to_the_suspender() {
        let (pts, truth) = cable_and_hangers();
        let mut lab = truth.clone();
        // The top 1.5 m of each hanger voted cable.
        let wrong: Vec<usize> = (0..pts.len()).filter(|&i| truth[i] == SUSPENDER && pts[i].z > 18.15).collect();
        for &i in &wrong {
            lab[i] = CABLE;
        }
        let r = refine(&pts, &mut lab, Vec3::Z, 0.3, &only("suspender_top"));
        let back = wrong.iter().filter(|&&i| lab[i] == SUSPENDER).count();
        assert!(back * 10 >= wrong.len() * 9, "{back} of {} back: {r:?}", wrong.len());
        let cable_lost = (0..pts.len()).filter(|&i| truth[i] == CABLE && lab[i] != CABLE).count();
        assert!(cable_lost <= 4, "{cable_lost} cable points taken: {r:?}");
    }

    #[test]
    fn a_sparse_hangers_top_is_fitted_to_its_highest_points() {
        // A hanger seen from afar: a point every 0.6 m, so its top 2 m hold 4 points, too few
        // for a line; its highest 10 (5.4 m of it) are one. The top 1.5 m voted cable.
        let (mut pts, mut lab) = cable_and_hangers();
        let n = pts.len();
        for k in 0..25 {
            pts.push(Vec3::new(25.0, 0.0, 5.0 + k as f32 * 0.6));
            lab.push(if k < 23 { SUSPENDER } else { CABLE });
        }
        assert!(lab[n..].contains(&CABLE));
        refine(&pts, &mut lab, Vec3::Z, 0.3, &only("suspender_top"));
        assert!(lab[n..].iter().all(|&l| l == SUSPENDER), "{:?}", &lab[n..]);
    }

    #[test]
    fn an_inclined_stay_is_left_alone() {
        // Valid but unusual: a "suspender" that is an inclined stay (45°) ending at the cable,
        // its top voted cable: not a hanger, so the pass steps aside.
        let (mut pts, mut lab) = cable_and_hangers();
        let n = pts.len();
        for k in 0..100 {
            pts.push(Vec3::new(10.0, 10.0 - k as f32 * 0.097, 10.0 + k as f32 * 0.097));
            lab.push(if k < 85 { SUSPENDER } else { CABLE });
        }
        let before = lab.clone();
        refine(&pts, &mut lab, Vec3::Z, 0.3, &only("suspender_top"));
        assert_eq!(lab[n..], before[n..]);
    }
}

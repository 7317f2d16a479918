//! Pass `stay_ends`: an inclined cable's end voted parapet is cable.
//!
//! A cable-stayed bridge's stays are anchored at the deck's edge, a metre or less from the
//! railing, and the views (a fifth of a metre per pixel) put a stay's last metre or two in the
//! railing: on the tuning set's cable-stayed bridges 840 cable points ended parapet, 0.3-1.7 m
//! above the road, most within 0.7 m of the stay's cable-labelled points.
//!
//! Assumption: a parapet has no inclined member that lines up with a cable. Railings are posts
//! (upright) and rails (along the road, whose grade is a few per cent); a stay comes down at
//! 20-60°. Checked per parapet point: the cable points within `pole_fit_height` of it (the
//! length a pole's or hanger's end is fitted over), at least [`MIN_LINE_POINTS`], are a line
//! (linearity ≥ `min_linearity`) more than `line_angle_deg` from both upright and horizontal,
//! and the point lies within `pole_radius` of that line. Where the nearest cable points are no
//! such line (a suspension bridge's main cable at mid-span, level and beside the railing; no
//! cable near) the pass steps aside for the point.

use rayon::prelude::*;

use crate::geometry::pca::{covariance, linearity};
use crate::geometry::spatial::kdtree::KdTree;
use crate::labels::Label;
use crate::segment3d::refine::context::{class_points, Context, Proposal, Proposals, CABLE, PARAPET};
use crate::segment3d::refine::report::RefineReport;

/// Fewest cable points within reach for a fit: as for a pole's end.
const MIN_LINE_POINTS: usize = 10;

/// Propose setting to cable the parapet points on an inclined cable's line.
pub fn propose(ctx: &Context, labels: &[Label], props: &mut Proposals, rep: &mut RefineReport) {
    let cables = class_points(labels, CABLE);
    if cables.len() < MIN_LINE_POINTS {
        return;
    }
    let (points, up, p) = (ctx.points, ctx.up, ctx.p);
    let tree = KdTree::build_subset(points, &cables);
    let parapets = class_points(labels, PARAPET);
    let sin_a = p.line_angle_deg.to_radians().sin();
    let cos_a = p.line_angle_deg.to_radians().cos();
    let on_line: Vec<bool> = parapets
        .par_iter()
        .map_init(Vec::new, |buf, &i| {
            let q = points[i as usize];
            tree.radius(q, p.pole_fit_height, buf);
            if buf.len() < MIN_LINE_POINTS {
                return false;
            }
            let (c, cov) = covariance(buf.iter().map(|&k| points[cables[k as usize] as usize]));
            let (lin, d) = linearity(cov);
            if lin < p.min_linearity {
                return false;
            }
            let rise = d.dot(up).abs();
            if rise < sin_a || rise > cos_a {
                return false;
            }
            let off = q - c;
            (off - d * off.dot(d)).length() <= p.pole_radius
        })
        .collect();
    for (&i, on) in parapets.iter().zip(on_line) {
        if on && props.claim(i, Proposal::Set(CABLE)) {
            rep.stay_ends += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::geometry::Vec3;
    use crate::labels::{Label, OTHER};
    use crate::segment3d::refine::context::{CABLE, DECK, PARAPET};
    use crate::segment3d::refine::refine;
    use crate::segment3d::refine::tests::{only, patch};

    /// A deck edge: road (deck) at z 0, 30 x 4 m at 0.1 m; a railing (parapet) at y 4, posts
    /// every 2 m and rails at 0.5 and 1 m; a stay (cable, radius 0.1 m) coming down at 30° in
    /// the plane y = 4.8 to an anchorage 0.3 m above the road at x 15.
    fn deck_edge_with_stay() -> (Vec<Vec3>, Vec<Label>) {
        let mut pts = Vec::new();
        patch(&mut pts, Vec3::ZERO, Vec3::X * 0.1, Vec3::Y * 0.1, 300, 40);
        let n_road = pts.len();
        for z in [0.5, 1.0] {
            patch(&mut pts, Vec3::new(0.0, 4.0, z), Vec3::X * 0.05, Vec3::Y, 600, 1);
        }
        for k in 0..15 {
            patch(&mut pts, Vec3::new(k as f32 * 2.0, 4.0, 0.05), Vec3::X, Vec3::Z * 0.05, 1, 20);
        }
        let n_rail = pts.len();
        let dir = Vec3::new(-(30f32.to_radians().cos()), 0.0, 30f32.to_radians().sin());
        let foot = Vec3::new(15.0, 4.8, 0.3);
        for s in 0..300 {
            let a = foot + dir * (s as f32 * 0.05);
            for k in 0..6 {
                let t = k as f32 / 6.0 * std::f32::consts::TAU;
                pts.push(a + Vec3::new(0.0, 0.1 * t.cos(), 0.1 * t.sin()));
            }
        }
        let lab = (0..pts.len())
            .map(|i| {
                if i < n_road {
                    DECK
                } else if i < n_rail {
                    PARAPET
                } else {
                    CABLE
                }
            })
            .collect();
        (pts, lab)
    }

    #[test]
    fn a_stays_end_voted_parapet_goes_back_to_the_cable_and_the_railing_stays() {
        let (pts, truth) = deck_edge_with_stay();
        let mut lab = truth.clone();
        // The stay's lowest 1.5 m (along it) voted parapet.
        let wrong: Vec<usize> = (0..pts.len()).filter(|&i| truth[i] == CABLE && pts[i].z < 0.3 + 0.75).collect();
        for &i in &wrong {
            lab[i] = PARAPET;
        }
        let r = refine(&pts, &mut lab, Vec3::Z, 0.3, &only("stay_ends"));
        let back = wrong.iter().filter(|&&i| lab[i] == CABLE).count();
        assert!(back * 10 >= wrong.len() * 9, "{back} of {} back: {r:?}", wrong.len());
        let rail_lost = (0..pts.len()).filter(|&i| truth[i] == PARAPET && lab[i] != PARAPET).count();
        assert_eq!(rail_lost, 0, "{r:?}");
    }

    #[test]
    fn a_level_cable_beside_the_railing_and_a_railings_diagonals_are_left_alone() {
        // Valid but unusual: a suspension bridge's main cable at mid-span, level and 1 m above
        // the railing's line (its points beside the railing), and a railing with diagonal
        // braces (parapet, inclined) with no cable near them.
        let (mut pts, mut truth) = (Vec::new(), Vec::new());
        patch(&mut pts, Vec3::new(0.0, 4.0, 0.5), Vec3::X * 0.05, Vec3::Y, 600, 1);
        for k in 0..14 {
            for s in 0..20 {
                pts.push(Vec3::new(k as f32 * 2.0 + s as f32 * 0.1, 4.0, s as f32 * 0.05));
            }
        }
        truth.resize(pts.len(), PARAPET);
        for i in 0..300 {
            for k in 0..8 {
                let t = k as f32 / 8.0 * std::f32::consts::TAU;
                pts.push(Vec3::new(i as f32 * 0.1, 4.3 + 0.25 * t.cos(), 1.5 + 0.25 * t.sin()));
                truth.push(CABLE);
            }
        }
        pts.push(Vec3::new(0.0, 0.0, -10.0));
        truth.push(OTHER);
        let mut lab = truth.clone();
        let r = refine(&pts, &mut lab, Vec3::Z, 0.3, &only("stay_ends"));
        assert_eq!(r.stay_ends, 0, "{r:?}");
        assert_eq!(lab, truth);
    }
}

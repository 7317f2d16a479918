//! Pass `pole_extended`: light poles grown down to the road.
//!
//! The 2D segmenter sees a pole's foot beside the railing and votes it parapet or deck
//! (suspension tuning scan seed 1: 207 of 1577 light points). Assumption, checked per light
//! component (cells of `adjacency`): its lowest `pole_fit_height` metres are a near-vertical
//! line (linearity ≥ `min_linearity`, within `line_angle_deg` of up) — a pole. Components that
//! are not (a lantern alone, a gantry) are left alone, and so is everything when the deck has
//! no road surface. Every point within `pole_radius` of the pole's axis between the road
//! (plus `deck_bottom_tol`) and the component's lowest point becomes light.

use crate::geometry::eigen::symmetric_eigen;
use crate::geometry::pca::covariance;
use crate::geometry::Vec3;
use crate::labels::Label;
use crate::segment3d::refine::cells::CellIndex;
use crate::segment3d::refine::context::{Context, Proposal, Proposals, LIGHT};
use crate::segment3d::refine::planes::PlaneModel;
use crate::segment3d::refine::report::RefineReport;

/// The centroid and upward axis of `pts` when they are a near-vertical line: at least 10
/// points, linearity ≥ `min_linearity`, the axis within `acos(cos_a)` of `up`. The end of a
/// pole here, the top of a hanger in [`super::suspender_top`].
pub(super) fn vertical_line(pts: &[Vec3], up: Vec3, min_linearity: f32, cos_a: f32) -> Option<(Vec3, Vec3)> {
    if pts.len() < POLE_MIN_POINTS {
        return None;
    }
    let (c, cov) = covariance(pts.iter().copied());
    let (vals, vecs) = symmetric_eigen(cov);
    let d = vecs[0];
    if vals[0] <= 0.0 || (vals[0] - vals[1]) / vals[0] < min_linearity || d.dot(up).abs() < cos_a {
        return None;
    }
    Some((c, if d.dot(up) < 0.0 { -d } else { d }))
}

/// Fewest points a pole's line is fitted to ([`vertical_line`]'s minimum).
const POLE_MIN_POINTS: usize = 10;

/// The points at one end of a line-like component (`members`) that its line is fitted to:
/// heights measured along `along` (up for a pole's foot, down for a hanger's top), the end at
/// height `start` (the members' lowest along `along`), those within `fit_height` of it; where
/// those are fewer than [`POLE_MIN_POINTS`] (a thin member on a long bridge, seen from afar:
/// a point every 0.3-1.6 m), its [`POLE_MIN_POINTS`] nearest the end, when they lie within
/// `reach` of it (`None`: however far). [`vertical_line`] still decides whether they are one.
pub(super) fn line_end(members: &[u32], points: &[Vec3], along: Vec3, start: f32, fit_height: f32, reach: Option<f32>) -> Vec<Vec3> {
    let pts: Vec<Vec3> = members.iter().map(|&i| points[i as usize]).collect();
    let mut cut = start + fit_height;
    if pts.len() >= POLE_MIN_POINTS && pts.iter().filter(|q| q.dot(along) <= cut).count() < POLE_MIN_POINTS {
        let mut h: Vec<f32> = pts.iter().map(|q| q.dot(along)).collect();
        let nearest = *h.select_nth_unstable_by(POLE_MIN_POINTS - 1, f32::total_cmp).1;
        if reach.is_none_or(|r| nearest <= start + r) {
            cut = nearest;
        }
    }
    pts.into_iter().filter(|q| q.dot(along) <= cut).collect()
}

/// A pole's foot: [`line_end`] at a light component's lowest (`lo`), its lowest 10 points taken
/// only within twice `fit_height`, so the fit stays on the pole's shaft, below a lantern's arm.
/// On the tuning set, sparse poles had been left voted parapet at their feet: suspension 96.18
/// → 96.31, cable-stayed 96.10 → 96.16 (docs/quality.md, "2026-12-24 (ninth)").
fn pole_base(members: &[u32], points: &[Vec3], up: Vec3, lo: f32, fit_height: f32) -> Vec<Vec3> {
    line_end(members, points, up, lo, fit_height, Some(2.0 * fit_height))
}

/// Propose setting to light the points around each pole's axis below its lowest light point.
pub fn propose(ctx: &Context, model: &PlaneModel, labels: &[Label], props: &mut Proposals, rep: &mut RefineReport) {
    if model.top.is_none() {
        return;
    }
    let (points, up, p) = (ctx.points, ctx.up, ctx.p);
    let cells = CellIndex::of_class(points, labels, ctx.adjacency, LIGHT);
    let cos_a = p.line_angle_deg.to_radians().cos();
    let mut grow: Vec<u32> = Vec::new();
    let mut buf = Vec::new();
    for comp in cells.components(LIGHT) {
        let members: Vec<u32> = cells.points_of(&comp).collect();
        let lo = members.iter().map(|&i| points[i as usize].dot(up)).fold(f32::INFINITY, f32::min);
        let base = pole_base(&members, points, up, lo, p.pole_fit_height);
        let Some((c, d)) = vertical_line(&base, up, p.min_linearity, cos_a) else { continue };
        let Some(road) = model.road_at(c) else { continue };
        let bottom = road + p.deck_bottom_tol;
        if bottom >= lo {
            continue;
        }
        // Walk down the axis from the component's lowest point to the road.
        let mut h = lo;
        while h > bottom - p.pole_radius {
            let a = c + d * ((h - c.dot(up)) / d.dot(up));
            ctx.tree.radius(a, 2.0 * p.pole_radius, &mut buf);
            for &j in &buf {
                let q = points[j as usize];
                let off = q - c;
                let radial = off - d * off.dot(d);
                let qh = q.dot(up);
                if labels[j as usize] != LIGHT && radial.length() <= p.pole_radius && qh > bottom && qh < lo {
                    grow.push(j);
                }
            }
            h -= p.pole_radius;
        }
    }
    grow.sort_unstable();
    grow.dedup();
    for j in grow {
        if props.claim(j, Proposal::Set(LIGHT)) {
            rep.pole_extended += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::geometry::Vec3;
    use crate::labels::Label;
    use crate::segment3d::refine::context::{LIGHT, PARAPET};
    use crate::segment3d::refine::tests::road_and_wall;
    use crate::segment3d::refine::{refine, RefineParams};

    /// The road and wall with a light pole of `pole` points added, its lowest 1.5 m voted
    /// parapet: (points, truth, voted labels, the pole's first index, points voted wrong).
    fn pole_with_its_foot_voted_parapet(pole: impl IntoIterator<Item = Vec3>) -> (Vec<Vec3>, Vec<Label>, Vec<Label>, usize, usize) {
        let (mut pts, mut truth) = road_and_wall();
        let n0 = pts.len();
        pts.extend(pole);
        truth.resize(pts.len(), LIGHT);
        let lab: Vec<Label> = (0..pts.len()).map(|i| if i >= n0 && pts[i].z < 1.5 { PARAPET } else { truth[i] }).collect();
        let wrong = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        (pts, truth, lab, n0, wrong)
    }

    #[test]
    fn a_light_pole_foot_voted_parapet_grows_back_to_the_light() {
        // A pole of radius 0.1 at (10, 3.4), 0.6 m in front of the wall, 8 m tall.
        let pole = (1..160).flat_map(|k| {
            (0..8).map(move |a| {
                let t = a as f32 / 8.0 * std::f32::consts::TAU;
                Vec3::new(10.0 + 0.1 * t.cos(), 3.4 + 0.1 * t.sin(), k as f32 * 0.05)
            })
        });
        let (pts, truth, mut lab, n0, wrong) = pole_with_its_foot_voted_parapet(pole);
        let rep = refine(&pts, &mut lab, Vec3::Z, 0.1, &RefineParams::default());
        let left = (n0..pts.len()).filter(|&i| lab[i] != truth[i]).count();
        assert!(wrong > 200 && left * 10 < wrong && rep.pole_extended > 0, "wrong {wrong} -> {left}: {rep:?}");
        let wall_kept = (0..n0).filter(|&i| truth[i] == PARAPET).all(|i| lab[i] == PARAPET);
        assert!(wall_kept, "{rep:?}");
    }

    #[test]
    fn a_sparse_pole_is_fitted_to_its_lowest_points_and_grown_down() {
        // The same pole seen from afar: one point every 0.35 m up its shaft (alternating sides).
        // Its lowest 2 m of light hold 6 points, too few for a line; its lowest 10 span 3.2 m,
        // within twice that.
        let pole = (1..23).map(|k| Vec3::new(10.0 + if k % 2 == 0 { 0.1 } else { -0.1 }, 3.4, k as f32 * 0.35));
        let (pts, truth, mut lab, n0, wrong) = pole_with_its_foot_voted_parapet(pole);
        let p = RefineParams { adjacency: Some(0.8), ..RefineParams::default() };
        let rep = refine(&pts, &mut lab, Vec3::Z, 0.1, &p);
        let left = (n0..pts.len()).filter(|&i| lab[i] != truth[i]).count();
        assert!(wrong == 4 && left == 0 && rep.pole_extended == 4, "wrong {wrong} -> {left}: {rep:?}");
        assert!((0..n0).filter(|&i| truth[i] == PARAPET).all(|i| lab[i] == PARAPET), "{rep:?}");
    }
}

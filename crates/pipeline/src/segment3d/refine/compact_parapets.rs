//! Pass `compact_parapets`: parapets are long and thin.
//!
//! Parapet components over cells of `parapet_cell` metres (finer than `adjacency`, which at
//! 400k points on a 250 m bridge is 1.3 m and joins a vehicle in the lane to the railing 2 m
//! away) at least `parapet_max_width` wide across their horizontal principal axis and at most
//! `parapet_min_elongation` times as long as wide are something standing on the deck (a
//! vehicle, a kiosk), and become `other`. A curved parapet is wide across its chord but many
//! times longer, so it stays.
//!
//! Off by default since 2026-12-17 (`refine.off`): in the tuning set's per-pass ablation at
//! that day's defaults it moved no family's mean by more than 0.01 points (docs/quality.md,
//! "the passes at 2026-12-17's defaults"); it stays for scans that make the error it fixes.

use crate::geometry::Vec3;
use crate::labels::{Label, OTHER};
use crate::segment3d::refine::cells::CellIndex;
use crate::segment3d::refine::context::{Context, Proposal, Proposals, PARAPET};
use crate::segment3d::refine::report::RefineReport;

/// Propose setting compact parapet components to other.
pub fn propose(ctx: &Context, labels: &[Label], props: &mut Proposals, rep: &mut RefineReport) {
    let p = ctx.p;
    let cells = CellIndex::of_class(ctx.points, labels, p.parapet_cell, PARAPET);
    for comp in cells.components(PARAPET) {
        let members: Vec<u32> = cells.points_of(&comp).collect();
        let (length, width) = horizontal_extents(ctx.points, &members, ctx.up);
        if width >= p.parapet_max_width && length <= p.parapet_min_elongation * width {
            for i in members {
                if props.claim(i, Proposal::Set(OTHER)) {
                    rep.compact_parapets += 1;
                }
            }
        }
    }
}

/// Extents of `idx` in the horizontal plane along its principal axis and across it, metres
/// (2nd to 98th percentile of the projections, so a stray point does not widen a parapet).
fn horizontal_extents(points: &[Vec3], idx: &[u32], up: Vec3) -> (f32, f32) {
    if idx.len() < 3 {
        return (0.0, 0.0);
    }
    let (e1, e2) = crate::geometry::basis(up);
    let stride = idx.len().div_ceil(20_000);
    let xy: Vec<(f64, f64)> = idx.iter().step_by(stride).map(|&i| (points[i as usize].dot(e1) as f64, points[i as usize].dot(e2) as f64)).collect();
    let ((mx, my), angle) = crate::geometry::principal_axis_2d(&xy);
    let (c, s) = (angle.cos(), angle.sin());
    let spread = |f: &dyn Fn(f64, f64) -> f64| {
        let mut v: Vec<f64> = xy.iter().map(|&(x, y)| f(x - mx, y - my)).collect();
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
        (at(0.98) - at(0.02)) as f32
    };
    (spread(&|x, y| x * c + y * s), spread(&|x, y| -x * s + y * c))
}

#[cfg(test)]
mod tests {
    use crate::geometry::Vec3;
    use crate::labels::OTHER;
    use crate::segment3d::refine::context::PARAPET;
    use crate::segment3d::refine::tests::{only, patch, road_and_wall};
    use crate::segment3d::refine::{refine, RefineParams};

    #[test]
    fn a_vehicle_voted_parapet_becomes_other_and_the_parapet_stays() {
        let (mut pts, mut truth) = road_and_wall();
        // A 4.5 x 1.8 x 1.5 m box standing in the lane, 0.2 m above the road.
        let n0 = pts.len();
        let (lo, hi) = (Vec3::new(8.0, 1.0, 0.2), Vec3::new(12.5, 2.8, 1.7));
        patch(&mut pts, lo, Vec3::X * 0.1, Vec3::Z * 0.1, 45, 15);
        patch(&mut pts, Vec3::new(lo.x, hi.y, lo.z), Vec3::X * 0.1, Vec3::Z * 0.1, 45, 15);
        patch(&mut pts, lo, Vec3::Y * 0.1, Vec3::Z * 0.1, 18, 15);
        patch(&mut pts, Vec3::new(hi.x, lo.y, lo.z), Vec3::Y * 0.1, Vec3::Z * 0.1, 18, 15);
        patch(&mut pts, Vec3::new(lo.x, lo.y, hi.z), Vec3::X * 0.1, Vec3::Y * 0.1, 45, 18);
        truth.resize(pts.len(), OTHER);
        let mut lab = truth.clone();
        lab[n0..].fill(PARAPET);
        // Every pass but short_lines (the pass is off by default since 2026-12-17: the suite never
        // made this error).
        let every = RefineParams { off: vec!["short_lines".into()], ..RefineParams::default() };
        let rep = refine(&pts, &mut lab, Vec3::Z, 0.1, &every);
        let vehicle_parapet = lab[n0..].iter().filter(|&&l| l == PARAPET).count();
        let wall_kept = (0..n0).filter(|&i| truth[i] == PARAPET && lab[i] == PARAPET).count();
        let wall = truth[..n0].iter().filter(|&&l| l == PARAPET).count();
        assert!(vehicle_parapet * 20 < pts.len() - n0 && rep.compact_parapets > 0, "{vehicle_parapet} vehicle points still parapet: {rep:?}");
        assert!(wall_kept * 100 >= 99 * wall, "{wall_kept} of {wall} wall points kept");
    }

    #[test]
    fn a_curved_parapet_is_left_alone() {
        // Valid but unusual: a parapet on a curve, a quarter circle of 12 m radius (its chord
        // is 17 m and it bows 3.5 m from it, wider than parapet_max_width), 1 m tall.
        let mut pts = Vec::new();
        for k in 0..400 {
            let t = k as f32 / 400.0 * std::f32::consts::FRAC_PI_2;
            for j in 0..10 {
                pts.push(Vec3::new(12.0 * t.cos(), 12.0 * t.sin(), j as f32 * 0.1));
            }
        }
        let mut lab = vec![PARAPET; pts.len()];
        let r = refine(&pts, &mut lab, Vec3::Z, 0.1, &only("compact_parapets"));
        assert!(lab.iter().all(|&l| l == PARAPET) && r.compact_parapets == 0, "{r:?}");
    }
}

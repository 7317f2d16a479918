//! Pass `outliers` (every component class): statistical outliers of each class.
//!
//! Assumption: a class's points are about as dense among themselves as the scan is around
//! them. The mean distance of a point to its `outlier_k` nearest points of the same class,
//! divided by the same over all points, measures that: a component far from the scanner,
//! sampled sparsely, has ratio ≈ 1 and is no outlier; only a point isolated from its class but
//! not from the scan is. Points whose ratio exceeds max(μ + α·σ, `outlier_min_ratio`) of their
//! class are re-examined, their own class allowed (a point its neighbours agree with keeps it).
//!
//! The ratio cannot tell a stray label from a thin member sampled sparsely beside a dense
//! surface: a railing or hanger on a long span, a few points across, lies as far from its own
//! class next to the road. The views can: a stray label is one view's (a silhouette pixel's
//! class on the point behind it; on the tuning beams the points this pass fixes were seen by
//! a median of one view), a sparse railing was voted railing from several sides (on the
//! tuning suspension bridges, the correct points it flagged by a median of five to six). But
//! several views also agree on some errors (an approach road beside a beam bridge voted deck
//! by 12 of 16 views), so the votes alone are not enough: a point is not judged when it lies on
//! the line of its own class's nearest points ([`on_own_line`]: the thin member the ratio's
//! assumption fails for) and at least `outlier_keep_views` views voted its class.
//!
//! That is an option, off by default: on the tuning set (400 000 points a scan) it raised every
//! suspension bridge, but it lowered the 5M-point suspension scan of `bench/` (denser: its thin
//! members are not sparse) and tipped tuning beams into the plane model's marginal decisions
//! with another RANSAC seed (docs/quality.md, "2026-12-24 (nineteenth)").

use rayon::prelude::*;

use crate::geometry::Vec3;
use crate::labels::Label;
use crate::segment3d::refine::context::{class_points, Context, Proposal, Proposals};
use crate::segment3d::refine::report::RefineReport;

/// Propose re-examining each class's outliers.
pub fn propose(ctx: &Context, labels: &[Label], props: &mut Proposals, rep: &mut RefineReport) {
    let (points, p) = (ctx.points, ctx.p);
    let mean_dist = |buf: &[(f32, u32)]| buf.iter().skip(1).map(|e| e.0.sqrt()).sum::<f32>() / p.outlier_k as f32;
    let pure = pure_points(ctx, labels, p.outlier_k + 1);
    for c in Label::components() {
        let idx = class_points(labels, c);
        if idx.len() <= p.outlier_k + 1 {
            continue;
        }
        // Own-class neighbours by a filtered query of the one tree; a point whose nearest
        // points are all of its class has the same neighbours in both, ratio 1 (known without
        // a query for most points: `pure`).
        let ratio: Vec<f32> = idx
            .par_iter()
            .map_init(Vec::new, |buf, &i| {
                if pure[i as usize] {
                    return 1.0;
                }
                let q = points[i as usize];
                ctx.tree.knn(q, p.outlier_k + 1, buf);
                if buf.iter().all(|e| labels[e.1 as usize] == c) {
                    return 1.0;
                }
                let d_all = mean_dist(buf).max(1e-6);
                ctx.tree.knn_filtered(q, p.outlier_k + 1, f32::INFINITY, |j| labels[j as usize] == c, buf);
                mean_dist(buf) / d_all
            })
            .collect();
        let mu = ratio.iter().map(|&m| m as f64).sum::<f64>() / ratio.len() as f64;
        let var = ratio.iter().map(|&m| (m as f64 - mu).powi(2)).sum::<f64>() / ratio.len() as f64;
        let limit = (mu + p.outlier_alpha as f64 * var.sqrt()).max(p.outlier_min_ratio as f64) as f32;
        // A thin member its views agree on (see the module documentation) is not judged; the
        // line test only for the few points over the limit.
        let kept = |k: usize, buf: &mut Vec<(f32, u32)>| match (p.outlier_keep_views, ctx.votes) {
            (Some(n), Some(v)) if u16::from(v.views_voting(idx[k] as usize, c)) >= n => {
                let q = points[idx[k] as usize];
                ctx.tree.knn_filtered(q, p.outlier_k + 1, f32::INFINITY, |j| labels[j as usize] == c, buf);
                on_own_line(points, q, &buf[1..], mean_dist(buf))
            }
            _ => false,
        };
        let mut buf = Vec::new();
        for (k, &m) in ratio.iter().enumerate() {
            if m > limit && !kept(k, &mut buf) && props.claim(idx[k], Proposal::Reexamine { own: true }) {
                rep.outliers += 1;
            }
        }
    }
}

/// Whether `q` lies on the line of its own-class neighbours `own` (their mean distance from it
/// `d_own`): they are collinear (linearity at least [`LINE_MIN_LINEARITY`]), `q` is within
/// [`LINE_MAX_OFF`] × `d_own` of their line, and they and `q` run along it without a gap of
/// more than [`LINE_MAX_GAP`] of the run (two clusters, a few points of a stray patch and a
/// part of the class far away, are collinear too). A sparsely sampled railing, hanger or pole
/// passes; a stray label does not, its own class's nearest points lying off to one side of it
/// (on the tuning beams' strays the nearest points were often an edge of the class, collinear,
/// with the stray beside the line, not on it).
fn on_own_line(points: &[Vec3], q: Vec3, own: &[(f32, u32)], d_own: f32) -> bool {
    if own.len() < 2 {
        return false;
    }
    let (c, cov) = crate::geometry::pca::covariance(own.iter().map(|e| points[e.1 as usize]));
    let (lin, dir) = crate::geometry::pca::linearity(cov);
    let d = q - c;
    if lin < LINE_MIN_LINEARITY || (d - dir * d.dot(dir)).length() > LINE_MAX_OFF * d_own {
        return false;
    }
    let mut along: Vec<f32> = own.iter().map(|e| (points[e.1 as usize] - c).dot(dir)).collect();
    along.push(d.dot(dir));
    along.sort_unstable_by(f32::total_cmp);
    let run = along[along.len() - 1] - along[0];
    along.windows(2).all(|w| w[1] - w[0] <= LINE_MAX_GAP * run)
}

/// Largest gap between consecutive points along a line, as a share of the run: a half. Evenly
/// sampled, 9 points have gaps of an eighth; a missing point or two leave a quarter or so; a
/// stray patch and a far part of its class, a gap of nearly the whole run.
const LINE_MAX_GAP: f32 = 0.5;

/// Linearity `(λ1 − λ2) / λ1` of the own-class neighbours for a line: 0.84 is a spread across
/// the line of 0.4 of that along it (square roots of the eigenvalues), a row of points a few
/// across, not a patch.
const LINE_MIN_LINEARITY: f32 = 0.84;

/// Farthest `q` lies off its neighbours' line, in their mean distance from it: 0.3. On the
/// tuning suspension bridges 4 and 5, with [`LINE_MIN_LINEARITY`] and three views, this kept
/// 354 of the 522 correct points the ratio flagged there and 23 of the 161 wrong ones; on
/// beams 14, 49 and 50, 25 of the 837 wrong ones and none of the 32 correct (docs/quality.md,
/// "2026-12-24 (nineteenth)").
const LINE_MAX_OFF: f32 = 0.3;

/// Per point, whether its `k` nearest points (itself included) are certainly all of its
/// class, found without a query for most points: the tree's points in groups of at least `k`
/// (at most [`GROUP_MAX`]); each point of a group has its `k` nearest within `d`, the largest
/// distance of a group point to its `k`-th nearest in the group ([`kth_within`]), so when
/// every point in the group's box widened by `d` has the group's one label, so have every
/// group point's `k` nearest. Where that does not hold the point is queried as before: the
/// answer is the same.
fn pure_points(ctx: &Context, labels: &[Label], k: usize) -> Vec<bool> {
    let mut pure = vec![false; labels.len()];
    let order = ctx.tree.order();
    // The labels in the tree's order: the box test reads them sequentially.
    let by_pos: Vec<Label> = order.par_iter().map(|&i| labels[i as usize]).collect();
    let flags: Vec<(std::ops::Range<usize>, bool)> = ctx
        .tree
        .groups(GROUP_MAX.max(2 * k))
        .into_par_iter()
        .map(|(r, lo, hi)| {
            let l0 = by_pos[r.start];
            let ok = r.len() >= k
                && l0 != crate::labels::OTHER
                && l0.class().is_some()
                && by_pos[r.clone()].iter().all(|&l| l == l0)
                && ctx.tree.all_near_box(lo, hi, kth_within(ctx.tree.points_at(r.clone()), k), |pos| by_pos[pos] == l0);
            (r, ok)
        })
        .collect();
    for (r, ok) in flags {
        if ok {
            for &i in &order[r] {
                pure[i as usize] = true;
            }
        }
    }
    pure
}

/// The largest over `pts` of each point's distance to its `k`-th nearest among `pts` (itself
/// the first): a bound on every point's distance to its `k`-th nearest in the whole scan.
fn kth_within(pts: &[Vec3], k: usize) -> f32 {
    let mut d = Vec::with_capacity(pts.len());
    let mut worst = 0.0f32;
    for &q in pts {
        d.clear();
        d.extend(pts.iter().map(|&p| (p - q).length_squared()));
        // The k-th smallest is at most `worst` exactly when k of them are: then it cannot
        // raise the maximum and needs no selection (most points of a group, once one has
        // set `worst`).
        if d.iter().filter(|&&x| x <= worst).count() >= k {
            continue;
        }
        let (_, kth, _) = d.select_nth_unstable_by(k - 1, f32::total_cmp);
        worst = worst.max(*kth);
    }
    worst.sqrt()
}

/// Most points in a group of [`pure_points`]: small groups have small boxes (fewer points
/// to check around them), large ones fewer walks down the tree. The pass on a 5M-point beam
/// scan (bench/segment, 2026-12-17): 16: 1.22 s, 32: 1.02, 64: 0.89, 128: 1.06, 256: 1.43;
/// without groups 2.4 s.
const GROUP_MAX: usize = 64;

#[cfg(test)]
mod tests {
    use super::pure_points;
    use crate::geometry::Vec3;
    use crate::segment3d::refine::context::{Context, VoteSummary, DECK, PARAPET, PIER};
    use crate::segment3d::refine::tests::{only, patch};
    use crate::segment3d::refine::{refine, refine_with_votes, RefineParams};

    #[test]
    fn a_point_taken_as_pure_has_only_its_own_class_among_its_nearest() {
        // A jittered slab, deck with a parapet band across it and scattered parapet points in
        // one corner (mixed neighbourhoods), in scan-like rows.
        let mut pts = Vec::new();
        let mut labels = Vec::new();
        let mut r = crate::geometry::Rng::new(3);
        for i in 0..240 {
            for j in 0..60 {
                let q = Vec3::new(i as f32 * 0.05, j as f32 * 0.2, r.range(-0.01, 0.01) as f32);
                let l = if (5.0..5.3).contains(&q.x) || (q.x < 1.5 && q.y < 2.0 && r.f64() < 0.1) { PARAPET } else { DECK };
                pts.push(q);
                labels.push(l);
            }
        }
        let p = RefineParams::default();
        let ctx = Context::new(&pts, Vec3::Z, 0.1, &p);
        let k = p.outlier_k + 1;
        let pure = pure_points(&ctx, &labels, k);
        let mut buf = Vec::new();
        for (i, &is) in pure.iter().enumerate() {
            if is {
                ctx.tree.knn(pts[i], k, &mut buf);
                assert!(buf.iter().all(|e| labels[e.1 as usize] == labels[i]), "point {i} at {:?}", pts[i]);
            }
        }
        let share = pure.iter().filter(|&&b| b).count() as f64 / pts.len() as f64;
        assert!(share > 0.5, "most of the slab is one class: {share}");
        let corner = (0..pts.len()).filter(|&i| pts[i].x < 1.0 && pts[i].y < 1.5);
        assert!(corner.clone().all(|i| !pure[i]), "the mixed corner needs its searches");
    }

    #[test]
    fn a_few_pier_points_inside_the_deck_are_relabelled_and_a_sparse_far_pier_is_not() {
        // A deck slab at 0.1 m spacing with a 2 x 2 patch voted pier in its middle; a pier
        // wall 30 m away sampled at 0.5 m (sparse, but alone: its own neighbours are its
        // neighbours in the scan).
        let mut pts = Vec::new();
        patch(&mut pts, Vec3::ZERO, Vec3::X * 0.1, Vec3::Y * 0.1, 100, 100);
        let mut labels = vec![DECK; pts.len()];
        for (i, q) in pts.iter().enumerate() {
            if (4.95..5.15).contains(&q.x) && (4.95..5.15).contains(&q.y) {
                labels[i] = PIER;
            }
        }
        let n = pts.len();
        patch(&mut pts, Vec3::new(40.0, 0.0, -8.0), Vec3::Y * 0.5, Vec3::Z * 0.5, 20, 16);
        labels.resize(pts.len(), PIER);
        let r = refine(&pts, &mut labels, Vec3::Z, 0.1, &only("outliers"));
        assert!(labels[..n].iter().all(|&l| l == DECK), "{r:?}");
        assert!(labels[n..].iter().all(|&l| l == PIER), "the sparse wall is no outlier: {r:?}");
        assert_eq!(r.outliers, 4, "{r:?}");
    }

    #[test]
    fn a_sparse_rail_several_views_voted_keeps_its_class_and_one_views_does_not() {
        // A deck slab at 0.1 m spacing; a parapet wall 20 m away (the class's dense part); a
        // rail of 15 parapet points 0.6 m apart lying 5 cm over the road (its own class far,
        // the road near: ratio about 12).
        let mut pts = Vec::new();
        patch(&mut pts, Vec3::ZERO, Vec3::X * 0.1, Vec3::Y * 0.1, 100, 100);
        let n_deck = pts.len();
        patch(&mut pts, Vec3::new(30.0, 0.0, 0.0), Vec3::Y * 0.1, Vec3::Z * 0.1, 50, 10);
        let rail = pts.len();
        pts.extend((0..15).map(|k| Vec3::new(5.03, 0.6 * k as f32 + 0.5, 0.05)));
        let mut voted = vec![DECK; n_deck];
        voted.resize(pts.len(), PARAPET);
        let run = |support: u8, p: &RefineParams| {
            let votes = VoteSummary {
                ranked: voted.iter().map(|&l| [l, crate::labels::OTHER]).collect(),
                support: (0..pts.len()).map(|i| if i >= rail { support } else { 5 }).collect(),
            };
            let mut labels = voted.clone();
            let r = refine_with_votes(&pts, Some(&votes), &mut labels, Vec3::Z, 0.1, p);
            (labels[rail..].to_vec(), r.outliers)
        };
        let p = RefineParams { outlier_keep_views: Some(3), ..only("outliers") };
        assert_eq!(run(5, &p), (vec![PARAPET; 15], 0), "five views saw the rail as railing");
        let (rail_labels, flagged) = run(1, &p);
        assert_eq!(rail_labels, vec![DECK; 15], "one view's railing over the road is the road's");
        assert_eq!(flagged, 15);
        let judge_all = RefineParams { outlier_keep_views: None, ..p.clone() };
        assert_eq!(run(5, &judge_all).0, vec![DECK; 15], "without the rule the votes are not read");

        // A 2 x 2 patch voted parapet in the road by five views: its own class's nearest
        // points are the patch and the wall 25 m away, collinear but two clusters, not a
        // line; still re-examined.
        let pts2 = pts[..rail].to_vec();
        let mut voted2 = voted[..rail].to_vec();
        for (i, q) in pts2.iter().enumerate() {
            if (6.95..7.15).contains(&q.x) && (4.95..5.15).contains(&q.y) {
                voted2[i] = PARAPET;
            }
        }
        let votes = VoteSummary { ranked: voted2.iter().map(|&l| [l, crate::labels::OTHER]).collect(), support: vec![5; pts2.len()] };
        let mut labels = voted2.clone();
        let r = refine_with_votes(&pts2, Some(&votes), &mut labels, Vec3::Z, 0.1, &p);
        assert_eq!(r.outliers, 4, "{r:?}");
        assert!(labels[..n_deck].iter().all(|&l| l == DECK), "the patch is the road's");
    }
}

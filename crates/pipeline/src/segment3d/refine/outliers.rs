//! Pass `outliers` (every component class): statistical outliers of each class.
//!
//! Assumption: a class's points are about as dense among themselves as the scan is around
//! them. The mean distance of a point to its `outlier_k` nearest points of the same class,
//! divided by the same over all points, measures that: a component far from the scanner,
//! sampled sparsely, has ratio ≈ 1 and is no outlier; only a point isolated from its class but
//! not from the scan is. Points whose ratio exceeds max(μ + α·σ, `outlier_min_ratio`) of their
//! class are re-examined, their own class allowed (a point its neighbours agree with keeps it).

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
        for (k, &m) in ratio.iter().enumerate() {
            if m > limit && props.claim(idx[k], Proposal::Reexamine { own: true }) {
                rep.outliers += 1;
            }
        }
    }
}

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
    use crate::segment3d::refine::context::{Context, DECK, PARAPET, PIER};
    use crate::segment3d::refine::tests::{only, patch};
    use crate::segment3d::refine::{refine, RefineParams};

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
}

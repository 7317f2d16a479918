//! Pass `outliers` (every component class): statistical outliers of each class.
//!
//! Assumption: a class's points are about as dense among themselves as the scan is around
//! them. The mean distance of a point to its `outlier_k` nearest points of the same class,
//! divided by the same over all points, measures that: a component far from the scanner,
//! sampled sparsely, has ratio ≈ 1 and is no outlier; only a point isolated from its class but
//! not from the scan is. Points whose ratio exceeds max(μ + α·σ, `outlier_min_ratio`) of their
//! class are re-examined, their own class allowed (a point its neighbours agree with keeps it).

use rayon::prelude::*;

use crate::labels::Label;
use crate::segment3d::refine::context::{class_points, Context, Proposal, Proposals};
use crate::segment3d::refine::report::RefineReport;

/// Propose re-examining each class's outliers.
pub fn propose(ctx: &Context, labels: &[Label], props: &mut Proposals, rep: &mut RefineReport) {
    let (points, p) = (ctx.points, ctx.p);
    let mean_dist = |buf: &[(f32, u32)]| buf.iter().skip(1).map(|e| e.0.sqrt()).sum::<f32>() / p.outlier_k as f32;
    for c in Label::components() {
        let idx = class_points(labels, c);
        if idx.len() <= p.outlier_k + 1 {
            continue;
        }
        // Own-class neighbours by a filtered query of the one tree; a point whose nearest
        // points are all of its class has the same neighbours in both, ratio 1.
        let ratio: Vec<f32> = idx
            .par_iter()
            .map_init(Vec::new, |buf, &i| {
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

#[cfg(test)]
mod tests {
    use crate::geometry::Vec3;
    use crate::segment3d::refine::context::{DECK, PIER};
    use crate::segment3d::refine::refine;
    use crate::segment3d::refine::tests::{only, patch};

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

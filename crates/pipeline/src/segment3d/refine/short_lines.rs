//! Pass `short_lines` (cable, suspender, light; off by default): PCA line region growing.
//!
//! Class points are pooled into cells of `line_cell` metres; per cell, PCA of the cell
//! centres within `line_radius` gives a linearity (λ1 − λ2) / λ1 and a direction; region
//! growing joins adjacent linear cells (≥ `min_linearity`) whose directions differ by less
//! than `line_angle_deg`; regions shorter than `min_line_length` along their direction, and
//! not attached to a longer region (a lantern on its pole), are re-examined, own class
//! excluded. Non-linear cells are left to the component passes.
//!
//! Off by default: it never raised a scan's mean IoU in the tuning set's per-pass ablation
//! and lowered suspension bridges' by 0.15 on average (docs/quality.md).

use crate::geometry::spatial::hash::FastMap;
use crate::labels::Label;

use rayon::prelude::*;

use crate::geometry::pca::{covariance, linearity};
use crate::geometry::spatial::kdtree::KdTree;
use crate::geometry::Vec3;
use crate::segment3d::refine::context::{class_points, Context, Proposal, Proposals, LINEAR};
use crate::segment3d::refine::params::RefineParams;
use crate::segment3d::refine::report::RefineReport;

/// Propose re-examining the points of short linear fragments.
pub fn propose(ctx: &Context, labels: &[Label], props: &mut Proposals, rep: &mut RefineReport) {
    let cell = ctx.p.line_cell.unwrap_or(2.0 * ctx.voxel);
    for &c in &LINEAR {
        let idx = class_points(labels, c);
        if idx.is_empty() {
            continue;
        }
        for k in short_line_points(ctx.points, &idx, cell, ctx.p) {
            if props.claim(k, Proposal::Reexamine { own: false }) {
                rep.short_lines += 1;
            }
        }
    }
}

/// Points of `idx` in linear regions shorter than `min_line_length`.
pub fn short_line_points(points: &[Vec3], idx: &[u32], cell: f32, p: &RefineParams) -> Vec<u32> {
    // Pool into cells.
    let mut cells: FastMap<(i64, i64, i64), Vec<u32>> = FastMap::default();
    for &i in idx {
        let q = points[i as usize] / cell;
        cells.entry((q.x.floor() as i64, q.y.floor() as i64, q.z.floor() as i64)).or_default().push(i);
    }
    let mut keys: Vec<(i64, i64, i64)> = cells.keys().copied().collect();
    keys.sort_unstable();
    let centres: Vec<Vec3> = keys.iter().map(|k| cells[k].iter().map(|&i| points[i as usize]).sum::<Vec3>() / cells[k].len() as f32).collect();
    let tree = KdTree::build(&centres);
    // Linearity and direction per cell.
    let shape: Vec<(f32, Vec3)> = centres
        .par_iter()
        .map_init(Vec::new, |buf, &q| {
            tree.radius(q, p.line_radius, buf);
            if buf.len() < 3 {
                return (0.0, Vec3::ZERO);
            }
            linearity(covariance(buf.iter().map(|&j| centres[j as usize])).1)
        })
        .collect();
    // Region growing over linear cells, neighbours within 1.75 cells (the 26-neighbourhood
    // of a cell, measured between centres that sit anywhere in their cells).
    let cos_a = p.line_angle_deg.to_radians().cos();
    let mut region = vec![usize::MAX; centres.len()];
    let mut regions: Vec<Vec<usize>> = Vec::new();
    let mut buf = Vec::new();
    for s in 0..centres.len() {
        if region[s] != usize::MAX || shape[s].0 < p.min_linearity {
            continue;
        }
        let r = regions.len();
        region[s] = r;
        let mut members = vec![s];
        let mut stack = vec![s];
        while let Some(a) = stack.pop() {
            tree.radius(centres[a], 1.75 * cell, &mut buf);
            for &b in &buf {
                let b = b as usize;
                if region[b] == usize::MAX && shape[b].0 >= p.min_linearity && shape[a].1.dot(shape[b].1).abs() >= cos_a {
                    region[b] = r;
                    members.push(b);
                    stack.push(b);
                }
            }
        }
        regions.push(members);
    }
    let short: Vec<bool> = regions
        .iter()
        .map(|m| {
            let (c, cov) = covariance(m.iter().map(|&j| centres[j]));
            let (_, dir) = linearity(cov);
            let (lo, hi) = m.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &j| {
                let t = (centres[j] - c).dot(dir);
                (lo.min(t), hi.max(t))
            });
            hi - lo + cell < p.min_line_length
        })
        .collect();
    // A short region touching a long one (a lantern on its pole) stays; so do non-linear
    // cells (the component passes cover them).
    let mut out = Vec::new();
    for (r, m) in regions.iter().enumerate() {
        if !short[r] {
            continue;
        }
        let attached = m.iter().any(|&a| {
            tree.radius(centres[a], 1.75 * cell, &mut buf);
            buf.iter().any(|&b| region[b as usize] != usize::MAX && !short[region[b as usize]])
        });
        if attached {
            continue;
        }
        for &j in m {
            out.extend_from_slice(&cells[&keys[j]]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_linear_fragments_are_rejected_and_long_ones_kept() {
        let mut pts = Vec::new();
        for k in 0..400 {
            pts.push(Vec3::new(k as f32 * 0.05, 0.0, 10.0));
        }
        for k in 0..10 {
            pts.push(Vec3::new(5.0, 5.0, 10.0 + k as f32 * 0.05));
        }
        let idx: Vec<u32> = (0..pts.len() as u32).collect();
        let short = short_line_points(&pts, &idx, 0.2, &RefineParams::default());
        assert_eq!(short, (400..410).collect::<Vec<u32>>());
    }
}

//! Eigen-decomposition of symmetric 3x3 matrices (covariances): the one solver the
//! features, RANSAC plane fits and refinement share.

use crate::geometry::{Mat3, Vec3};

/// Eigen-decomposition of a symmetric 3x3 matrix by cyclic Jacobi rotations; eigenvalues
/// descending (clamped at 0), unit eigenvectors in the same order.
#[allow(clippy::needless_range_loop)] // index form mirrors the textbook rotation formulas
pub fn symmetric_eigen(m: Mat3) -> ([f32; 3], [Vec3; 3]) {
    let mut a = [
        [m.x_axis.x as f64, m.y_axis.x as f64, m.z_axis.x as f64],
        [m.x_axis.y as f64, m.y_axis.y as f64, m.z_axis.y as f64],
        [m.x_axis.z as f64, m.y_axis.z as f64, m.z_axis.z as f64],
    ];
    let mut v = [[1.0f64, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _ in 0..20 {
        let off = a[0][1].abs() + a[0][2].abs() + a[1][2].abs();
        if off < 1e-15 {
            break;
        }
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            if a[p][q].abs() < 1e-18 {
                continue;
            }
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            for k in 0..3 {
                let (akp, akq) = (a[k][p], a[k][q]);
                a[k][p] = c * akp - s * akq;
                a[k][q] = s * akp + c * akq;
            }
            for k in 0..3 {
                let (apk, aqk) = (a[p][k], a[q][k]);
                a[p][k] = c * apk - s * aqk;
                a[q][k] = s * apk + c * aqk;
            }
            for k in 0..3 {
                let (vkp, vkq) = (v[k][p], v[k][q]);
                v[k][p] = c * vkp - s * vkq;
                v[k][q] = s * vkp + c * vkq;
            }
        }
    }
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&i, &j| a[j][j].total_cmp(&a[i][i]));
    let vals = idx.map(|i| a[i][i].max(0.0) as f32);
    let vecs = idx.map(|i| Vec3::new(v[0][i] as f32, v[1][i] as f32, v[2][i] as f32).normalize_or_zero());
    (vals, vecs)
}

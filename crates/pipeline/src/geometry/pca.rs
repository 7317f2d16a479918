//! Principal component analysis of 3D point sets: centroid and covariance, and the
//! least-squares plane. The one home of these fits: RANSAC's refits
//! ([`crate::geometry::ransac`]) and the refinement's passes (local surface orientation, line
//! linearity, pole axes, plane refits) all use them.
//!
//! Sums are accumulated in f64 (a fit over a whole deck adds up millions of squares; f32 sums
//! lose digits there), the results are f32 like the points.

use crate::geometry::eigen::symmetric_eigen;
use crate::geometry::{Mat3, Vec3};

/// Centroid and covariance (divided by n) of `pts`; an empty set gives zeros.
pub fn covariance(pts: impl Iterator<Item = Vec3> + Clone) -> (Vec3, Mat3) {
    let mut n = 0usize;
    let mut s = glam::DVec3::ZERO;
    for q in pts.clone() {
        s += q.as_dvec3();
        n += 1;
    }
    let c = s / n.max(1) as f64;
    let mut m = [[0f64; 3]; 3];
    for q in pts {
        let d = q.as_dvec3() - c;
        for (r, row) in m.iter_mut().enumerate() {
            for (k, v) in row.iter_mut().enumerate() {
                *v += d[r] * d[k];
            }
        }
    }
    let n = n.max(1) as f64;
    (c.as_vec3(), Mat3::from_cols_array_2d(&m.map(|r| r.map(|v| (v / n) as f32))))
}

/// The least-squares plane and the covariance's eigenvalues (descending).
fn fit(pts: &[Vec3]) -> Option<(Vec3, f32, [f32; 3])> {
    if pts.len() < 3 {
        return None;
    }
    let (c, cov) = covariance(pts.iter().copied());
    let (vals, vecs) = symmetric_eigen(cov);
    let n = vecs[2].normalize();
    n.is_finite().then(|| (n, n.dot(c), vals))
}

/// Least-squares plane `n·p = d` through `pts` (|n| = 1): the normal is the covariance's
/// smallest-eigenvalue eigenvector. None for fewer than 3 points. A collinear set still
/// gets a normal (some direction across the line): callers use it as a local orientation,
/// where that is harmless.
pub fn fit_plane(pts: &[Vec3]) -> Option<(Vec3, f32)> {
    fit(pts).map(|(n, d, _)| (n, d))
}

/// [`fit_plane`], but None for a line or a point (two near-zero eigenvalues), whose normal
/// would be arbitrary: for fits whose plane is reported or extended.
pub fn fit_plane_nondegenerate(pts: &[Vec3]) -> Option<(Vec3, f32)> {
    fit(pts).filter(|(_, _, vals)| vals[1] > 1e-12 * vals[0].max(1e-30)).map(|(n, d, _)| (n, d))
}

/// Linearity `(λ1 − λ2) / λ1` of a covariance's eigenvalues and its principal direction
/// (unit); 0 and the zero vector for a point-like set.
pub fn linearity(cov: Mat3) -> (f32, Vec3) {
    let (vals, vecs) = symmetric_eigen(cov);
    if vals[0] > 0.0 {
        ((vals[0] - vals[1]) / vals[0], vecs[0].normalize())
    } else {
        (0.0, vecs[0].normalize())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tilted_plane_and_a_line_are_recognised() {
        let plane: Vec<Vec3> = (0..100).map(|k| Vec3::new((k % 10) as f32, (k / 10) as f32, 0.5 * (k % 10) as f32)).collect();
        let (n, d) = fit_plane(&plane).unwrap();
        let expect = Vec3::new(-0.5, 0.0, 1.0).normalize();
        assert!(n.dot(expect).abs() > 0.9999 && d.abs() < 1e-4, "{n:?} {d}");
        assert_eq!(fit_plane(&plane[..2]), None);
        assert_eq!(fit_plane_nondegenerate(&plane), fit_plane(&plane));
        let line: Vec<Vec3> = (0..20).map(|k| Vec3::new(k as f32, 2.0 * k as f32, 0.0)).collect();
        assert!(fit_plane(&line).is_some() && fit_plane_nondegenerate(&line).is_none(), "a line has no plane");
        let (lin, dir) = linearity(covariance(line.iter().copied()).1);
        assert!(lin > 0.999 && dir.dot(Vec3::new(1.0, 2.0, 0.0).normalize()).abs() > 0.9999);
        let (c, cov) = covariance(std::iter::empty());
        assert_eq!((c, cov), (Vec3::ZERO, Mat3::ZERO));
    }
}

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

/// Robust standard deviations a point's residual may reach and still be kept by
/// [`fit_plane_trimmed`]'s last fit: 3, the usual bound that keeps 99.7 % of a Gaussian
/// surface's points.
const TRIM_SIGMAS: f32 = 3.0;
/// The share of the points the last band must keep for [`fit_plane_trimmed`] to take its fit:
/// 90 %, "one surface and a few outliers". A set the band cuts deeper is not that (a thick
/// wall's two faces, a face and its top, a curved piece), and its plain fit, through the middle
/// of it all, is the plane the caller's piece has.
const TRIM_MIN_KEPT: f32 = 0.9;
/// Concentration steps [`fit_plane_trimmed`] makes at most: each one lowers the half's sum of
/// squared residuals or stops, and they settle in two or three; the cap only bounds the time.
const TRIM_ROUNDS: usize = 8;

/// The plane of the surface most of `pts` lie on: a least-trimmed-squares fit (refits on the
/// half of the points nearest the last fit, Rousseeuw and Van Driessen's concentration steps,
/// from whichever of the plain [`fit_plane`] and `start`, a plane the caller has (RANSAC's
/// hypothesis), leaves the nearer half closer), then one refit on every point within [`TRIM_SIGMAS`] robust
/// standard deviations (1.4826 x the median absolute residual) of it.
///
/// RANSAC's inliers are every point within its band of a hypothesis, and a band of half a
/// metre about a 500 m road holds kerb tops, railing feet and vehicles' wheels too. The plain
/// least-squares plane through them is pulled off the road by a few thousandths, which over
/// 250 m is decimetres. On one surface with noise and no outliers the result is the plain fit's
/// plane (the band keeps nearly every point); where the band keeps fewer than
/// [`TRIM_MIN_KEPT`] of the points, it is the plain fit too (the assumption of one surface with
/// outliers does not hold).
pub fn fit_plane_trimmed(pts: &[Vec3], start: Option<(Vec3, f32)>) -> Option<(Vec3, f32)> {
    let plain = fit_plane(pts)?;
    let residuals = |(n, d): (Vec3, f32)| -> Vec<f32> { pts.iter().map(|q| (n.dot(*q) - d).abs()).collect() };
    let half = (pts.len() / 2).max(3);
    // The sum of the squared residuals of the nearer half.
    let trimmed = |res: &[f32]| -> f64 {
        let mut sq: Vec<f64> = res.iter().map(|&r| r as f64 * r as f64).collect();
        sq.select_nth_unstable_by(half - 1, f64::total_cmp).0.iter().sum()
    };
    // Each fit's residuals are computed once: for its score and, when it is kept, for the
    // next half.
    let (mut best, mut fit, mut res) = std::iter::once(plain)
        .chain(start)
        .map(|f| {
            let r = residuals(f);
            (trimmed(&r), f, r)
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .expect("the plain fit");
    let mut order: Vec<u32> = Vec::with_capacity(pts.len());
    for _ in 0..TRIM_ROUNDS {
        order.clear();
        order.extend(0..pts.len() as u32);
        order.select_nth_unstable_by(half - 1, |&a, &b| res[a as usize].total_cmp(&res[b as usize]));
        let sel: Vec<Vec3> = order[..half].iter().map(|&k| pts[k as usize]).collect();
        let Some(next) = fit_plane(&sel) else { break };
        let next_res = residuals(next);
        let score = trimmed(&next_res);
        if score >= best {
            break;
        }
        (best, fit, res) = (score, next, next_res);
    }
    let band = TRIM_SIGMAS * 1.4826 * *res.select_nth_unstable_by(pts.len() / 2, f32::total_cmp).1;
    let (n, d) = fit;
    let sel: Vec<Vec3> = pts.iter().copied().filter(|q| (n.dot(*q) - d).abs() <= band).collect();
    Some(if sel.len() as f32 >= TRIM_MIN_KEPT * pts.len() as f32 { fit_plane(&sel).unwrap_or(plain) } else { plain })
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

    #[test]
    fn the_trimmed_fit_keeps_a_long_road_level_under_a_kerb_at_one_end() {
        // A level road 400 m x 10 m and, over its last 100 m, a kerb top 0.2 m up along one
        // edge, 5 % of the points: inside a half-metre RANSAC band, so among the inliers.
        let mut pts: Vec<Vec3> = (0..4000).map(|k| Vec3::new((k / 10) as f32, (k % 10) as f32, 0.0)).collect();
        pts.extend((0..200).map(|k| Vec3::new(300.0 + (k / 2) as f32, 10.0 + (k % 2) as f32 * 0.2, 0.2)));
        let tilt = |n: Vec3| (n.x / n.z).abs().max((n.y / n.z).abs());
        let (plain, _) = fit_plane(&pts).unwrap();
        let (n, d) = fit_plane_trimmed(&pts, None).unwrap();
        assert!(tilt(plain) * 200.0 > 0.01, "the plain fit is pulled off level by centimetres over 200 m: {plain:?}");
        assert!(tilt(n) * 200.0 < 1e-3 && (d / n.z).abs() < 1e-3, "{n:?} {d}");
        // One surface, no outliers: the same plane as the plain fit.
        let plane: Vec<Vec3> = (0..100).map(|k| Vec3::new((k % 10) as f32, (k / 10) as f32, 0.5 * (k % 10) as f32 + 0.01 * ((k * 7919) % 13) as f32)).collect();
        let (a, b) = (fit_plane(&plane).unwrap(), fit_plane_trimmed(&plane, None).unwrap());
        assert!(a.0.dot(b.0) > 0.999, "{a:?} {b:?}");
        // Two parallel surfaces, 60 % of the points on one: not one surface with outliers, so
        // the plain fit, between them.
        let mut two: Vec<Vec3> = (0..120).map(|k| Vec3::new((k % 10) as f32, (k / 10) as f32, 0.0)).collect();
        two.extend((0..80).map(|k| Vec3::new((k % 10) as f32, (k / 10) as f32 * 1.5, 1.0)));
        assert_eq!(fit_plane_trimmed(&two, None), fit_plane(&two));
        // 95 % on one: that one, also from a start on the other.
        let mut two: Vec<Vec3> = (0..190).map(|k| Vec3::new((k % 10) as f32, (k / 10) as f32, 0.0)).collect();
        two.extend((0..10).map(|k| Vec3::new(k as f32, 9.0, 1.0)));
        for start in [None, Some((Vec3::Z, 1.0))] {
            let (n, d) = fit_plane_trimmed(&two, start).unwrap();
            assert!(n.z.abs() > 0.9999 && (d / n.z).abs() < 1e-4, "{start:?}: {n:?} {d}");
        }
    }
}

//! One plane by RANSAC over a whole point set, and the blocked inlier counter that
//! [`crate::segment3d::refine`]'s multi-plane detection also scores its hypotheses with.
//!
//! Entry points: [`segment_plane`] (the operation Open3D calls `segment_plane`: sample
//! `ransac_n` points per iteration, fit a plane, count the points within `distance`, keep the
//! hypothesis with most inliers, refit it by least squares on its inliers) and
//! [`count_inliers`] (and [`msac_scores`], the same pass weighing each inlier by how close it lies).
//!
//! Speed: the textbook loop scores each hypothesis with its own pass over the cloud, so
//! 1000 iterations on 5M points stream 60 GB through memory. Here every hypothesis is drawn
//! first and the cloud is walked once, in blocks of [`BLOCK`] points copied into
//! structure-of-arrays form that stay in cache while all hypotheses are scored against
//! them (a compute-bound, auto-vectorised inner loop). The result is the same as the
//! textbook loop with the same samples: RANSAC's hypotheses are independent of each other
//! unless the iteration count adapts to the inlier ratio, which this function does not do
//! (it runs exactly `iterations`, so two runs with one seed are identical).

use rayon::prelude::*;

use crate::geometry::pca::fit_plane_nondegenerate;
use crate::geometry::{Rng, Vec3};

/// Points per block of the inlier counter: 3 x 4 KiB of coordinates, in L1 beside the counts.
pub const BLOCK: usize = 1024;

/// Settings of [`segment_plane`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RansacParams {
    /// Inlier distance to the plane, metres.
    pub distance: f32,
    /// Points sampled per hypothesis (>= 3; more than 3 are fitted by least squares).
    pub ransac_n: usize,
    /// Hypotheses drawn (all are scored; there is no early stop).
    pub iterations: usize,
    /// Seed of the sampler.
    pub seed: u64,
}

impl Default for RansacParams {
    fn default() -> Self {
        RansacParams { distance: 0.05, ransac_n: 3, iterations: 1000, seed: 1 }
    }
}

/// A fitted plane `normal . p = d` (unit normal) and its inliers.
#[derive(Clone, Debug, PartialEq)]
pub struct PlaneFit {
    /// Unit normal.
    pub normal: Vec3,
    /// Offset: `normal . p = d` on the plane.
    pub d: f32,
    /// Indices of the points within `distance` of the refitted plane, ascending.
    pub inliers: Vec<u32>,
    /// Inliers of the best hypothesis before the refit.
    pub hypothesis_inliers: usize,
    /// Root mean square distance of the inliers to the plane.
    pub rmse: f32,
}

/// Why [`segment_plane`] found no plane.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RansacError {
    /// Fewer points than one sample needs.
    #[error("RANSAC needs at least {need} points, the cloud has {have}")]
    TooFewPoints {
        /// ransac_n.
        need: usize,
        /// Points given.
        have: usize,
    },
    /// A setting out of range.
    #[error("invalid RANSAC setting: {0}")]
    Invalid(&'static str),
    /// Every sample was degenerate (collinear or repeated points).
    #[error("every RANSAC sample was degenerate (all points collinear or repeated)")]
    Degenerate,
}

/// The plane with most points within `p.distance`, from `p.iterations` random samples.
pub fn segment_plane(points: &[Vec3], p: &RansacParams) -> Result<PlaneFit, RansacError> {
    if p.ransac_n < 3 {
        return Err(RansacError::Invalid("ransac_n must be at least 3"));
    }
    if !(p.distance > 0.0 && p.distance.is_finite()) {
        return Err(RansacError::Invalid("distance must be positive"));
    }
    if p.iterations == 0 {
        return Err(RansacError::Invalid("iterations must be at least 1"));
    }
    if points.len() < p.ransac_n {
        return Err(RansacError::TooFewPoints { need: p.ransac_n, have: points.len() });
    }
    let mut rng = Rng::new(p.seed);
    let last = points.len() as i64 - 1;
    let mut sample = Vec::with_capacity(p.ransac_n);
    let planes: Vec<(Vec3, f32)> = (0..p.iterations)
        .map(|_| {
            sample.clear();
            sample.extend((0..p.ransac_n).map(|_| points[rng.int(0, last) as usize]));
            fit_sample(&sample).unwrap_or((Vec3::ZERO, f32::INFINITY))
        })
        .collect();
    let counts = count_inliers(points, &planes, p.distance);
    // Most inliers; the earliest hypothesis on ties. Degenerate samples count 0.
    let (best, &hyp_count) = counts.iter().enumerate().max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(&a.0))).expect("iterations >= 1");
    if hyp_count == 0 {
        return Err(RansacError::Degenerate);
    }
    let (n0, d0) = planes[best];
    let first = inliers_of(points, n0, d0, p.distance);
    let sel: Vec<Vec3> = first.iter().map(|&i| points[i as usize]).collect();
    let (normal, d) = fit_plane_nondegenerate(&sel).unwrap_or((n0, d0));
    let inliers = inliers_of(points, normal, d, p.distance);
    let sq: f64 = inliers.iter().map(|&i| ((normal.dot(points[i as usize]) - d) as f64).powi(2)).sum();
    let rmse = (sq / inliers.len().max(1) as f64).sqrt() as f32;
    Ok(PlaneFit { normal, d, inliers, hypothesis_inliers: hyp_count as usize, rmse })
}

/// For every plane `(n, d)`, the number of `points` with `|n . p - d| <= distance`.
///
/// One parallel pass over the points in blocks of [`BLOCK`] (see the module docs). A plane
/// with a non-finite `d` counts nothing (the marker of a degenerate sample).
pub fn count_inliers(points: &[Vec3], planes: &[(Vec3, f32)], distance: f32) -> Vec<u32> {
    let zero = || vec![0u32; planes.len()];
    points
        .par_chunks(BLOCK * 8)
        .fold(zero, |mut acc, chunk| {
            in_blocks(chunk, |xs, ys, zs| {
                for (c, &(n, d)) in acc.iter_mut().zip(planes) {
                    let mut k = 0u32;
                    for j in 0..xs.len() {
                        let e = n.x * xs[j] + n.y * ys[j] + n.z * zs[j] - d;
                        k += (e.abs() <= distance) as u32;
                    }
                    *c += k;
                }
            });
            acc
        })
        .reduce(zero, |mut a, b| {
            for (x, y) in a.iter_mut().zip(b) {
                *x += y;
            }
            a
        })
}

/// Call `f` with the coordinates of each block of [`BLOCK`] points of `chunk` in
/// structure-of-arrays form (x, y and z slices of one length).
fn in_blocks(chunk: &[Vec3], mut f: impl FnMut(&[f32], &[f32], &[f32])) {
    let (mut xs, mut ys, mut zs) = ([0f32; BLOCK], [0f32; BLOCK], [0f32; BLOCK]);
    for block in chunk.chunks(BLOCK) {
        let m = block.len();
        for (k, q) in block.iter().enumerate() {
            xs[k] = q.x;
            ys[k] = q.y;
            zs[k] = q.z;
        }
        f(&xs[..m], &ys[..m], &zs[..m]);
    }
}

/// For every plane `(n, d)`, its inlier count (as [`count_inliers`]) and its MSAC score over
/// `points`: the sum over the points within `distance` of `1 - (e / distance)²` (`e` a point's
/// distance to the plane), the truncated quadratic loss of Torr and Zisserman's MSAC turned
/// into a gain. A plane whose inliers lie on it scores about its inlier count; one cutting at
/// a slant through parallel surfaces (a road and a slab's underside a few decimetres below)
/// gathers as many points spread evenly across its band and scores two thirds of them. Same
/// blocked pass as [`count_inliers`]; a non-finite `d` counts and scores nothing.
pub fn msac_scores(points: &[Vec3], planes: &[(Vec3, f32)], distance: f32) -> Vec<(u32, f32)> {
    let inv2 = 1.0 / (distance * distance);
    // Each chunk's sums, added in chunk order: a float sum must not depend on how the work
    // was split between threads (the same scan gives the same planes on every run).
    let per_chunk: Vec<Vec<(u32, f32)>> = points
        .par_chunks(BLOCK * 8)
        .map(|chunk| {
            let mut acc = vec![(0u32, 0f32); planes.len()];
            in_blocks(chunk, |xs, ys, zs| {
                for (c, &(n, d)) in acc.iter_mut().zip(planes) {
                    let (mut k, mut w) = (0u32, 0f32);
                    for j in 0..xs.len() {
                        let e = n.x * xs[j] + n.y * ys[j] + n.z * zs[j] - d;
                        k += (e.abs() <= distance) as u32;
                        w += msac_weight(e, inv2);
                    }
                    c.0 += k;
                    c.1 += w;
                }
            });
            acc
        })
        .collect();
    let mut out = vec![(0u32, 0f32); planes.len()];
    for acc in per_chunk {
        for (x, y) in out.iter_mut().zip(acc) {
            x.0 += y.0;
            x.1 += y.1;
        }
    }
    out
}

/// MSAC weight of a point at signed distance `e` from a plane, with `inv2` = 1 / distance²:
/// `1 - (e / distance)²` within the distance, 0 beyond ([`msac_scores`]).
#[inline]
pub fn msac_weight(e: f32, inv2: f32) -> f32 {
    (1.0 - e * e * inv2).max(0.0)
}

/// Indices of the points within `distance` of `n . p = d`, ascending.
pub fn inliers_of(points: &[Vec3], n: Vec3, d: f32, distance: f32) -> Vec<u32> {
    points.par_iter().enumerate().filter_map(|(i, q)| ((n.dot(*q) - d).abs() <= distance).then_some(i as u32)).collect()
}

/// The plane through three points; None when they are (nearly) collinear: the triangle's
/// doubled area is at most 1e-6 of its longest edge squared (a relative test, so it means
/// the same at any scale).
pub fn plane_through(a: Vec3, b: Vec3, c: Vec3) -> Option<(Vec3, f32)> {
    let n = (b - a).cross(c - a);
    let len = n.length();
    let scale = (b - a).length_squared().max((c - a).length_squared()).max((c - b).length_squared());
    if len.is_nan() || len <= 1e-6 * scale {
        return None;
    }
    let n = n / len;
    Some((n, n.dot(a)))
}

/// The plane through a sample: exact through three points, least squares through more.
fn fit_sample(s: &[Vec3]) -> Option<(Vec3, f32)> {
    if s.len() == 3 {
        return plane_through(s[0], s[1], s[2]);
    }
    fit_plane_nondegenerate(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn noisy_scene(seed: u64) -> (Vec<Vec3>, usize) {
        let mut rng = Rng::new(seed);
        let mut pts = Vec::new();
        // A tilted plane z = 0.1 x + 2 with +-1 cm noise, 6000 points ...
        for _ in 0..6000 {
            let (x, y) = ((rng.range(-10.0, 10.0) as f32), (rng.range(-5.0, 5.0) as f32));
            pts.push(Vec3::new(x, y, 0.1 * x + 2.0 + (rng.range(-0.01, 0.01) as f32)));
        }
        // ... and 4000 points scattered in the box around it.
        for _ in 0..4000 {
            pts.push(Vec3::new(rng.range(-10.0, 10.0) as f32, rng.range(-5.0, 5.0) as f32, rng.range(-3.0, 7.0) as f32));
        }
        (pts, 6000)
    }

    #[test]
    fn the_dominant_plane_is_found_with_its_inliers() {
        let (pts, on_plane) = noisy_scene(3);
        let fit = segment_plane(&pts, &RansacParams { distance: 0.03, ..Default::default() }).unwrap();
        let expect = Vec3::new(-0.1, 0.0, 1.0).normalize();
        assert!(fit.normal.dot(expect).abs() > 0.9999, "normal {:?}", fit.normal);
        assert!((fit.d / fit.normal.z - 2.0).abs() < 0.01, "offset {}", fit.d);
        // Every plane point is an inlier; the scattered points add about 0.6 % of the box.
        let plane_hits = fit.inliers.iter().filter(|&&i| (i as usize) < on_plane).count();
        assert_eq!(plane_hits, on_plane);
        assert!(fit.inliers.len() < on_plane + 60, "{} inliers", fit.inliers.len());
        assert!(fit.rmse < 0.012);
    }

    #[test]
    fn msac_prefers_a_surface_to_a_slant_through_two_layers_that_counting_prefers() {
        // A road at z 0 and a slab's underside 0.3 m below, 10 x 10 m each; a plane sloping
        // 6 % cuts a strip out of each, together more than the road.
        let mut pts = Vec::new();
        for i in 0..200 {
            for j in 0..100 {
                let (x, y) = (i as f32 * 0.05, j as f32 * 0.1);
                pts.push(Vec3::new(x, y, 0.0));
                pts.push(Vec3::new(x, y, -0.3));
            }
        }
        let level = (Vec3::Z, 0.0);
        let n = Vec3::new(0.06, 0.0, 1.0).normalize();
        let slant = (n, n.dot(Vec3::new(0.0, 0.0, 0.15)));
        let t = 0.176;
        let counts = count_inliers(&pts, &[level, slant], t);
        assert!(counts[1] > counts[0], "counting prefers the slant: {counts:?}");
        let both = msac_scores(&pts, &[level, slant, (Vec3::Z, f32::INFINITY)], t);
        assert_eq!(both.iter().map(|b| b.0).collect::<Vec<_>>(), [counts[0], counts[1], 0], "the same counts");
        let scores: Vec<f32> = both.iter().map(|b| b.1).collect();
        assert!((scores[0] - counts[0] as f32).abs() < 1.0, "points on the plane weigh 1: {scores:?}");
        assert!(scores[1] < 0.8 * scores[0], "MSAC prefers the road: {scores:?}");
        assert_eq!(scores[2], 0.0, "a degenerate hypothesis scores nothing");
        // A point half the band off weighs 3/4.
        let half = msac_scores(&[Vec3::new(0.0, 0.0, 0.5 * t)], &[level], t)[0].1;
        assert!((half - 0.75).abs() < 1e-6, "{half}");
    }

    #[test]
    fn blocked_counts_equal_one_pass_per_plane() {
        let (pts, _) = noisy_scene(5);
        // A count that crosses block and chunk boundaries: 10000 points, uneven tail.
        let mut rng = Rng::new(9);
        let planes: Vec<(Vec3, f32)> = (0..37)
            .map(|_| {
                let n = Vec3::new(rng.range(-1.0, 1.0) as f32, rng.range(-1.0, 1.0) as f32, rng.range(-1.0, 1.0) as f32).normalize();
                (n, (rng.range(-3.0, 3.0) as f32))
            })
            .chain([(Vec3::Z, f32::INFINITY)])
            .collect();
        let blocked = count_inliers(&pts, &planes, 0.2);
        for (&(n, d), &c) in planes.iter().zip(&blocked) {
            assert_eq!(c as usize, pts.iter().filter(|q| (n.dot(**q) - d).abs() <= 0.2).count());
        }
        assert_eq!(*blocked.last().unwrap(), 0);
    }

    #[test]
    fn same_seed_same_plane_and_bad_input_is_an_error() {
        let (pts, _) = noisy_scene(7);
        let p = RansacParams { distance: 0.03, iterations: 200, ..Default::default() };
        assert_eq!(segment_plane(&pts, &p).unwrap(), segment_plane(&pts, &p).unwrap());
        assert_eq!(segment_plane(&pts[..2], &p), Err(RansacError::TooFewPoints { need: 3, have: 2 }));
        assert!(matches!(segment_plane(&pts, &RansacParams { ransac_n: 2, ..p }), Err(RansacError::Invalid(_))));
        let line: Vec<Vec3> = (0..50).map(|i| Vec3::new(i as f32, 2.0 * i as f32, 0.0)).collect();
        assert_eq!(segment_plane(&line, &p), Err(RansacError::Degenerate));
    }
}

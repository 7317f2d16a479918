//! Shared geometry, used by every stage and owned by none: the scalar and vector types,
//! the PRNG, boxes, 2D principal axes ([`principal_axis_2d`]), the horizontal basis of an up
//! direction ([`basis`]), the symmetric eigen-solver ([`eigen`]), covariance, plane fits and
//! linearity ([`pca`]), convex hulls in the plane ([`hull`]), RANSAC planes ([`ransac`]),
//! and the spatial indexes ([`spatial`]).
//!
//! Invariant: pipeline geometry is `Real` (f32) in a scan's *local* frame, metres,
//! relative to the cloud's f64 origin (see [`crate::cloud`]). World coordinates only
//! appear as f64 (`DVec3`), at the edges (readers, writers, reports).

pub mod eigen;
pub mod hull;
pub mod pca;
pub mod ransac;
pub mod spatial;

pub use glam::{DVec3, Mat3, Vec2, Vec3};

/// The scalar of all local-frame geometry.
pub type Real = f32;

/// A small, fast, seedable PRNG (SplitMix64).
///
/// Used instead of a general RNG crate because determinism across platforms and across
/// rayon schedules matters more than statistical quality: every parallel task derives its
/// own stream with [`Rng::derive`], so results never depend on thread timing.
#[derive(Clone, Debug)]
pub struct Rng {
    state: u64,
}

impl Rng {
    /// A generator seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        Rng { state: seed ^ 0x9E37_79B9_7F4A_7C15 }
    }

    /// An independent stream for sub-task `key` (station, ray block, ...).
    pub fn derive(seed: u64, key: u64) -> Self {
        let mut r = Rng::new(seed);
        r.state ^= key.wrapping_mul(0xD1B5_4A32_D192_ED03);
        r.next_u64();
        r
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.f64()
    }

    /// Uniform integer in [lo, hi] (inclusive).
    pub fn int(&mut self, lo: i64, hi: i64) -> i64 {
        debug_assert!(hi >= lo);
        lo + (self.next_u64() % ((hi - lo + 1) as u64)) as i64
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.f64() < p
    }

    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.f64().max(1e-300);
        let u2 = self.f64();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// Axis-aligned box in the local frame.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Aabb {
    /// Minimum corner.
    pub min: Vec3,
    /// Maximum corner.
    pub max: Vec3,
}

impl Aabb {
    /// The empty box (min = +inf, max = -inf); grows with [`Aabb::grow`].
    pub fn empty() -> Self {
        Aabb { min: Vec3::splat(f32::INFINITY), max: Vec3::splat(f32::NEG_INFINITY) }
    }

    /// The smallest box holding every point.
    pub fn of_points(points: &[Vec3]) -> Self {
        let mut b = Aabb::empty();
        for &p in points {
            b.grow(p);
        }
        b
    }

    /// Extend to hold `p`.
    pub fn grow(&mut self, p: Vec3) {
        self.min = self.min.min(p);
        self.max = self.max.max(p);
    }

    /// True when no point was ever added.
    pub fn is_empty(&self) -> bool {
        self.min.x > self.max.x
    }

    /// Edge lengths.
    pub fn size(&self) -> Vec3 {
        if self.is_empty() {
            Vec3::ZERO
        } else {
            self.max - self.min
        }
    }

    /// Centre point.
    pub fn center(&self) -> Vec3 {
        (self.min + self.max) * 0.5
    }
}

/// Two unit vectors orthogonal to `up` (unit) and to each other, `(e1, up × e1)`: the axes of
/// the horizontal plane, for footprints.
pub fn basis(up: Vec3) -> (Vec3, Vec3) {
    let a = if up.x.abs() < 0.9 { Vec3::X } else { Vec3::Y };
    let e1 = (a - a.dot(up) * up).normalize();
    (e1, up.cross(e1))
}

/// Mean and principal direction (angle from the first axis, radians, in (-π/2, π/2]) of 2D
/// points, from their 2x2 covariance. Empty input: mean (0, 0), angle 0.
pub fn principal_axis_2d(pts: &[(f64, f64)]) -> ((f64, f64), f64) {
    let n = pts.len().max(1) as f64;
    let (mut sx, mut sy) = (0f64, 0f64);
    for &(x, y) in pts {
        sx += x;
        sy += y;
    }
    let (mx, my) = (sx / n, sy / n);
    let (mut cxx, mut cxy, mut cyy) = (0f64, 0f64, 0f64);
    for &(x, y) in pts {
        cxx += (x - mx) * (x - mx);
        cxy += (x - mx) * (y - my);
        cyy += (y - my) * (y - my);
    }
    ((mx, my), 0.5 * (2.0 * cxy).atan2(cxx - cyy))
}

#[cfg(test)]
mod tests {
    use super::principal_axis_2d;

    #[test]
    fn principal_axis_of_a_tilted_line_of_points() {
        let pts: Vec<(f64, f64)> = (0..50).map(|k| (3.0 + k as f64 * 0.6, -1.0 + k as f64 * 0.8 + if k % 2 == 0 { 0.01 } else { -0.01 })).collect();
        let ((mx, my), angle) = principal_axis_2d(&pts);
        assert!((mx - (3.0 + 24.5 * 0.6)).abs() < 1e-9 && (my - (-1.0 + 24.5 * 0.8)).abs() < 1e-9);
        assert!((angle - (0.8f64).atan2(0.6)).abs() < 1e-3, "{angle}");
        assert_eq!(principal_axis_2d(&[]), ((0.0, 0.0), 0.0));
    }
    use super::*;

    #[test]
    fn rng_is_deterministic_and_streams_differ() {
        let a: Vec<u64> = (0..5).map(|_| Rng::new(7).next_u64()).collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]));
        let mut s1 = Rng::derive(7, 1);
        let mut s2 = Rng::derive(7, 2);
        assert_ne!(s1.next_u64(), s2.next_u64());
    }

    #[test]
    fn rng_normal_has_unit_moments() {
        let mut r = Rng::new(42);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| r.normal()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.02, "variance {var}");
    }

    #[test]
    fn rng_int_covers_inclusive_range() {
        let mut r = Rng::new(3);
        let mut seen = [false; 4];
        for _ in 0..1000 {
            seen[r.int(1, 4) as usize - 1] = true;
        }
        assert!(seen.iter().all(|&s| s), "{seen:?}");
    }
}

//! What a run will cost, estimated before it starts from the point count and the parameters,
//! so that a service can refuse a job it cannot afford instead of finding out mid-run.
//!
//! The model is deliberately simple and conservative: a fixed cost per point measured at
//! the default parameters, plus the terms that parameters scale (forest size, smoothing
//! window, RANSAC work, views). Constants were fitted to `bench/run` on the 2-core reference
//! machine (2026-12-15: `segment` 17 s and 976 MB peak for 4.97 M points at the defaults,
//! inference 0.22 s, refinement 3-4 s) and rounded up; an estimate is a bound to refuse
//! absurd requests, not a prediction to show users.

use crate::labels::NUM_CLASSES;
use crate::params::Params;

/// Seconds per point of a whole run at the default parameters (17 s / 4.97 M, 2 cores).
const SECONDS_PER_POINT: f64 = 3.5e-6;
/// Bytes per point at the default parameters, views excluded (976 MB / 4.97 M = 196 B
/// including 18 views of 1024 x 768; the views' ~340 MB are counted apart).
const BYTES_PER_POINT: f64 = 130.0;
/// Bytes per rendered pixel: index (4), colour (3), depth (4), normal (12), mask (1).
const BYTES_PER_PIXEL: f64 = 24.0;
/// Seconds per (pixel x tree x depth level) of forest prediction (0.22 s for 18 views at
/// 16 trees of depth 16).
const SECONDS_PER_TREE_STEP: f64 = 6e-11;
/// Seconds per (sample x depth level x feature tried) of forest training.
const SECONDS_PER_SPLIT_TEST: f64 = 3e-9;
/// Seconds per (pixel x window pixel) of the edge-aware smoothing.
const SECONDS_PER_SMOOTH_STEP: f64 = 1e-9;
/// Seconds per (RANSAC iteration x sampled point) of the plane search.
const SECONDS_PER_RANSAC_TEST: f64 = 1e-9;
/// Bytes per forest node.
const BYTES_PER_NODE: f64 = 16.0;
/// Views a run renders at most with these parameters (candidates are the upper bound, and
/// the underside view).
fn max_views(p: &Params) -> f64 {
    (p.views.candidates * p.views.elevations_deg.len() + p.views.underside as usize) as f64
}

/// Estimated cost of one run.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Estimate {
    /// Peak memory, bytes.
    pub bytes: f64,
    /// Wall-clock seconds on the reference 2-core machine.
    pub seconds: f64,
}

/// Estimate a segmentation run of `points` points with `params`, each of `views` views of
/// `width x height` pixels (`views: None`: as many as the candidates allow).
pub fn estimate(points: u64, views: Option<usize>, params: &Params) -> Estimate {
    let n = points as f64;
    let views = views.map_or_else(|| max_views(params), |v| v as f64);
    let pixels = (params.views.width as f64) * (params.views.height as f64);
    let b = &params.builtin;
    // Training pixels: per class from the initial prompt and, weighted, from the previous view.
    let samples = (b.samples_per_class as f64) * (NUM_CLASSES as f64) * (1.0 + b.secondary_weight as f64);
    let leaves = samples / (b.min_leaf as f64);
    let nodes = (2f64.powi(b.max_depth as i32)).min(2.0 * leaves) * (b.trees as f64);
    let depth = (b.max_depth as f64).min(leaves.log2().max(1.0));
    let train = views * (b.trees as f64) * samples * depth * (b.features_per_split as f64) * SECONDS_PER_SPLIT_TEST;
    let predict = views * pixels * (b.trees as f64) * depth * SECONDS_PER_TREE_STEP;
    let window = (2.0 * b.smooth_radius as f64 + 1.0).powi(2);
    let smooth = views * pixels * window * SECONDS_PER_SMOOTH_STEP;
    let r = &params.refine;
    let ransac = if r.enabled {
        (NUM_CLASSES as f64) * (r.max_planes as f64) * (r.plane_iterations as f64) * (r.plane_sample_points as f64).min(n) * SECONDS_PER_RANSAC_TEST
    } else {
        0.0
    };
    let defaults = Params::default();
    let db = &defaults.builtin;
    let dr = &defaults.refine;
    // The per-point constant already holds these terms at the defaults: subtract those.
    let default_terms = {
        let s = (db.samples_per_class as f64) * (NUM_CLASSES as f64) * (1.0 + db.secondary_weight as f64);
        let d = (db.max_depth as f64).min((s / db.min_leaf as f64).log2());
        let v = max_views(&defaults).min(18.0);
        v * (db.trees as f64) * s * d * (db.features_per_split as f64) * SECONDS_PER_SPLIT_TEST
            + v * pixels * (db.trees as f64) * d * SECONDS_PER_TREE_STEP
            + v * pixels * (2.0 * db.smooth_radius as f64 + 1.0).powi(2) * SECONDS_PER_SMOOTH_STEP
            + (NUM_CLASSES as f64) * (dr.max_planes as f64) * (dr.plane_iterations as f64) * (dr.plane_sample_points as f64).min(n) * SECONDS_PER_RANSAC_TEST
    };
    let seconds = n * SECONDS_PER_POINT + (train + predict + smooth + ransac - default_terms).max(0.0);
    let bytes = n * BYTES_PER_POINT + views * pixels * BYTES_PER_PIXEL + nodes * BYTES_PER_NODE + samples * 64.0;
    Estimate { bytes, seconds }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_cost_what_the_bench_measured_and_big_forests_cost_more() {
        let p = Params::default();
        let e = estimate(5_000_000, Some(18), &p);
        assert!((10.0..40.0).contains(&e.seconds), "{e:?}");
        assert!((0.5e9..2.0e9).contains(&e.bytes), "{e:?}");
        let mut big = p.clone();
        big.builtin.trees = 256;
        big.builtin.max_depth = 32;
        big.builtin.min_leaf = 1;
        big.builtin.samples_per_class = 100_000;
        let b = estimate(5_000_000, Some(18), &big);
        assert!(b.seconds > 10.0 * e.seconds && b.bytes > 4.0 * e.bytes, "{b:?} vs {e:?}");
        let mut ransac = p.clone();
        ransac.refine.plane_iterations = 100_000;
        ransac.refine.max_planes = 256;
        assert!(estimate(5_000_000, Some(18), &ransac).seconds > 3600.0);
    }
}

//! The road's vertical profile: the deck top as its RANSAC plane plus a height correction
//! per station along the bridge ([`RoadProfile`]).
//!
//! Assumption checked: the deck top is one plane. Roads on bridges follow vertical curves
//! (crests, sags: parabolas of a few percent grade change) and a 70 m beam bridge on a ±5 %
//! crest rises 0.9 m in its middle, far outside a plane's inlier band, so every pass that
//! measures "above the road" or "at the road's height" would misread half the deck. The
//! profile is fitted along the deck's principal horizontal axis, station bin by station bin,
//! starting from the bin where the plane fits best and tracking the road into its neighbours:
//! in each bin the road is the highest dense layer of deck heights within the inlier distance
//! of the height predicted by the line through the bins before (a road's grade changes by
//! hundredths of a percent per metre, so the prediction is good to millimetres and a soffit
//! below never enters the band; the deck's other horizontal faces within the band, a box's
//! top beside the surfacing, outrigger beams, are below the road). Where every fitted bin lies
//! within the inlier distance of the plane the assumption holds and the profile steps aside
//! (the plane alone is the road, labels as before); it also steps aside unless it holds a
//! fifth more of the deck within the inlier distance of the road than the plane does, with no
//! more of the deck above the road.
//!
//! The cross-fall is the plane's (one tilt across the whole deck); a superelevation that
//! changes along the bridge is not modelled.

use crate::geometry::{principal_axis_2d, Vec3};
use crate::labels::Label;
use crate::segment3d::refine::context::{Context, DECK};
use crate::segment3d::refine::planes::{height_at, Plane};

/// Steepest grade a road's profile is tracked with: highways stay under 6-8 %, and a bin whose
/// deck heights would imply more is noise or something that is not the road.
pub const MAX_GRADE: f32 = 0.15;

/// Deck points drawn (stride) for the fit: the profile has one value per bin of metres, and
/// 200 000 points give hundreds per bin on a 600 m bridge.
const SAMPLE_POINTS: usize = 200_000;

/// Fewest sampled deck points inside a bin's band for the bin to be fitted; fewer (a gap in
/// the scan, the deck's end) carry the prediction.
const MIN_BIN_POINTS: usize = 8;

/// Sub-bins of the band for the road's layer.
const LAYERS: usize = 10;

/// A layer holding at least this share of the fullest layer's heights counts as dense: the
/// road is the highest dense layer (the deck's other horizontal faces, a box's top strip
/// beside the surfacing, outrigger beams, the soffit, are all below it).
const DENSE_SHARE: f32 = 0.5;

/// The profile is used only where it holds this many times the plane's deck points within the
/// inlier distance of the road.
const MIN_GAIN: f32 = 1.2;

/// Fitted bins the prediction's line is fitted to (the last ones, within twice as many bins).
/// Few, because a line extrapolated from the middle of its window misses a curve by half the
/// curvature times the square of the distance: a ±5 % crest over 60 m curves by 0.17 % per
/// metre, and a line through the last 3 bins of 2 m is off by about 1.5 cm one bin ahead
/// (through the last 8, by 25 cm).
const PREDICT_BINS: usize = 3;

/// The road's height as the deck-top plane plus `r[k]` at station bin `k`.
#[derive(Clone, Debug)]
pub struct RoadProfile {
    /// Horizontal unit vector along the deck.
    axis: Vec3,
    /// Station of the first bin's start, metres.
    s0: f32,
    /// Bin length, metres.
    bin: f32,
    /// Correction per bin, metres (added to the plane's height).
    r: Vec<f32>,
}

impl RoadProfile {
    /// Fit the profile of the deck points of `labels` about the plane `top` in bins of `bin`
    /// metres; `None` when the plane is the road everywhere (within `ctx.inlier`) or the deck
    /// is too small to say.
    pub fn fit(ctx: &Context, labels: &[Label], top: &Plane, bin: f32) -> Option<RoadProfile> {
        let (points, up) = (ctx.points, ctx.up);
        let deck: Vec<usize> = labels.iter().enumerate().filter(|(_, &l)| l == DECK).map(|(i, _)| i).collect();
        if deck.len() < 100 || bin <= 0.0 {
            return None;
        }
        let stride = deck.len().div_ceil(SAMPLE_POINTS);
        let sample: Vec<Vec3> = deck.iter().step_by(stride).map(|&i| points[i]).collect();
        let (e1, e2) = crate::geometry::basis(up);
        let flat: Vec<(f64, f64)> = sample.iter().map(|q| (q.dot(e1) as f64, q.dot(e2) as f64)).collect();
        let (_, angle) = principal_axis_2d(&flat);
        let axis = (e1 * angle.cos() as f32 + e2 * angle.sin() as f32).normalize();
        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for q in &sample {
            lo = lo.min(q.dot(axis));
            hi = hi.max(q.dot(axis));
        }
        let n_bins = (((hi - lo) / bin).floor() as usize + 1).min(1_000_000);
        // Per bin: (station from the bin's centre, height above the plane).
        let mut bins: Vec<Vec<(f32, f32)>> = vec![Vec::new(); n_bins];
        for q in &sample {
            let k = (((q.dot(axis) - lo) / bin) as usize).min(n_bins - 1);
            bins[k].push((q.dot(axis) - lo - (k as f32 + 0.5) * bin, q.dot(up) - height_at(top, *q, up)));
        }
        let band = ctx.inlier;
        // A bin's heights about the predicted line (so a grade does not spread the road over the
        // bin's height range), its layer, back at the bin's centre.
        let fit_bin = |pts: &[(f32, f32)], (pred, grade): (f32, f32)| -> Option<f32> {
            let dh: Vec<f32> = pts.iter().map(|&(ds, dh)| dh - grade * ds).collect();
            road_layer(&dh, pred, band)
        };
        // Seed: the bin with the most points on the plane.
        let seed = (0..n_bins).max_by_key(|&k| bins[k].iter().filter(|d| d.1.abs() <= band).count())?;
        let mut r = vec![0f32; n_bins];
        let mut fitted = vec![false; n_bins];
        r[seed] = fit_bin(&bins[seed], (0.0, 0.0))?;
        fitted[seed] = true;
        for dir in [1isize, -1] {
            let mut k = seed as isize + dir;
            while k >= 0 && (k as usize) < n_bins {
                let ku = k as usize;
                let pred = predict(&r, &fitted, ku, dir, bin);
                match fit_bin(&bins[ku], pred) {
                    Some(v) => {
                        r[ku] = v;
                        fitted[ku] = true;
                    }
                    None => r[ku] = pred.0,
                }
                k += dir;
            }
        }
        // The seed was fitted level; refit it on the line of the bins on its longer side.
        let side = if seed + 1 < n_bins - seed { -1 } else { 1 };
        if let Some(v) = fit_bin(&bins[seed], predict(&r, &fitted, seed, side, bin)) {
            r[seed] = v;
        }
        let departs = r.iter().zip(&fitted).any(|(v, &f)| f && v.abs() > band);
        if !departs {
            return None;
        }
        let profile = RoadProfile { axis, s0: lo, bin, r };
        // Evidence: the profile must hold more of the deck on the road than the plane does
        // (a fifth more, [`MIN_GAIN`]) without putting more of it above the road (more than a
        // band above): a profile that tracked its way down to a soffit holds many points too,
        // with the whole deck above it.
        let (mut on_plane, mut on_profile, mut above_plane, mut above_profile) = (0usize, 0usize, 0usize, 0usize);
        for q in &sample {
            let dh = q.dot(up) - height_at(top, *q, up);
            let dp = dh - profile.at(*q);
            on_plane += (dh.abs() <= band) as usize;
            on_profile += (dp.abs() <= band) as usize;
            above_plane += (dh > band) as usize;
            above_profile += (dp > band) as usize;
        }
        (on_profile as f32 >= MIN_GAIN * on_plane as f32 && above_profile <= above_plane).then_some(profile)
    }

    /// The correction at `q`: linear between bin centres, the end bins' values beyond.
    pub fn at(&self, q: Vec3) -> f32 {
        let x = (q.dot(self.axis) - self.s0) / self.bin - 0.5;
        let last = self.r.len() - 1;
        if x <= 0.0 {
            return self.r[0];
        }
        let k = x.floor() as usize;
        if k >= last {
            return self.r[last];
        }
        let f = x - k as f32;
        self.r[k] * (1.0 - f) + self.r[k + 1] * f
    }
}

/// The height predicted for bin `k` from the fitted bins before it (in direction `dir`): the
/// least-squares line through the last [`PREDICT_BINS`] fitted bins within twice as many bins,
/// its grade clamped at [`MAX_GRADE`]; one fitted bin: its value; none: the last value.
/// Returns (height at the bin's centre, grade along the axis).
fn predict(r: &[f32], fitted: &[bool], k: usize, dir: isize, bin: f32) -> (f32, f32) {
    let pts: Vec<(f32, f32)> = (1..=2 * PREDICT_BINS as isize)
        .filter_map(|j| {
            let i = k as isize - dir * j;
            (i >= 0 && (i as usize) < r.len() && fitted[i as usize]).then(|| (-(j as f32) * bin, r[i as usize]))
        })
        .take(PREDICT_BINS)
        .collect();
    match pts.len() {
        0 => {
            let i = k as isize - dir;
            if i >= 0 && (i as usize) < r.len() {
                (r[i as usize], 0.0)
            } else {
                (0.0, 0.0)
            }
        }
        1 => (pts[0].1, 0.0),
        n => {
            let (mx, my) = (pts.iter().map(|p| p.0).sum::<f32>() / n as f32, pts.iter().map(|p| p.1).sum::<f32>() / n as f32);
            let sxx: f32 = pts.iter().map(|p| (p.0 - mx) * (p.0 - mx)).sum();
            let sxy: f32 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
            // The line's slope is per metre of `-j * bin`, i.e. against the walk: along the
            // axis it is that times `dir`.
            let grade = if sxx > 0.0 { (sxy / sxx).clamp(-MAX_GRADE, MAX_GRADE) } else { 0.0 };
            (my - grade * mx, grade * dir as f32)
        }
    }
}

/// The road's layer among heights `dh` within `band` of `pred`: the band cut into [`LAYERS`]
/// sub-bins, the highest one holding [`DENSE_SHARE`] of the fullest one's heights, and the
/// median of it and its neighbours. `None` with fewer than [`MIN_BIN_POINTS`] heights in the
/// band.
fn road_layer(dh: &[f32], pred: f32, band: f32) -> Option<f32> {
    let inside: Vec<f32> = dh.iter().copied().filter(|d| (d - pred).abs() <= band).collect();
    if inside.len() < MIN_BIN_POINTS {
        return None;
    }
    let w = 2.0 * band / LAYERS as f32;
    let layer = |d: f32| (((d - (pred - band)) / w) as usize).min(LAYERS - 1);
    let mut count = [0usize; LAYERS];
    for &d in &inside {
        count[layer(d)] += 1;
    }
    let full = *count.iter().max()? as f32;
    let best = (0..LAYERS).rev().find(|&k| count[k] as f32 >= DENSE_SHARE * full)?;
    let mut near: Vec<f32> = inside.into_iter().filter(|&d| layer(d).abs_diff(best) <= 1).collect();
    let mid = near.len() / 2;
    Some(*near.select_nth_unstable_by(mid, f32::total_cmp).1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::segment3d::refine::planes::Plane;
    use crate::segment3d::refine::RefineParams;

    fn flat_plane() -> Plane {
        Plane { n: Vec3::Z, d: 0.0, support: 1000, height: 0.0, cells: Default::default() }
    }

    /// A 70 m road along x on `h(x)` with a soffit 0.4 m below and a fascia between them.
    fn deck(h: impl Fn(f32) -> f32) -> Vec<Vec3> {
        let mut pts = Vec::new();
        for i in 0..700 {
            let x = i as f32 * 0.1;
            for j in 0..10 {
                let y = -4.0 + j as f32 * 0.8;
                pts.push(Vec3::new(x, y, h(x)));
                pts.push(Vec3::new(x, y + 0.4, h(x) - 0.4));
            }
            for k in 0..4 {
                pts.push(Vec3::new(x, 4.5, h(x) - k as f32 * 0.1));
            }
        }
        pts
    }

    #[test]
    fn a_crest_is_tracked_and_a_flat_road_steps_aside() {
        let p = RefineParams::default();
        // A ±5 % crest: 0.875 m higher in the middle than at the ends.
        let crest = |x: f32| 0.05 * 70.0 * (x / 70.0) * (1.0 - x / 70.0);
        let pts = deck(crest);
        let labels = vec![DECK; pts.len()];
        let ctx = Context::new(&pts, Vec3::Z, 0.2, &p);
        let prof = RoadProfile::fit(&ctx, &labels, &flat_plane(), 2.0).expect("a crest departs from the plane");
        for x in [1.0f32, 10.0, 35.0, 60.0, 69.0] {
            let got = prof.at(Vec3::new(x, 0.0, 0.0));
            assert!((got - crest(x)).abs() < 0.03, "x {x}: {got} vs {}", crest(x));
        }
        // Level road: no profile, the plane is the road.
        let pts = deck(|_| 0.0);
        let ctx = Context::new(&pts, Vec3::Z, 0.2, &p);
        assert!(RoadProfile::fit(&ctx, &vec![DECK; pts.len()], &flat_plane(), 2.0).is_none());
    }

    #[test]
    fn the_road_layer_is_the_highest_dense_one_not_the_fascia() {
        // 30 road heights at 0.01, 12 fascia heights spread below, and a denser horizontal
        // face (40 heights) 7 cm below the road.
        let mut dh: Vec<f32> = (0..30).map(|k| 0.01 + (k % 3) as f32 * 0.001).collect();
        dh.extend((0..12).map(|k| -0.02 * k as f32));
        dh.extend((0..40).map(|k| -0.06 - (k % 2) as f32 * 0.001));
        let v = road_layer(&dh, 0.0, 0.1).unwrap();
        assert!((v - 0.011).abs() < 0.003, "{v}");
        assert!(road_layer(&dh[..5], 0.0, 0.1).is_none());
    }
}

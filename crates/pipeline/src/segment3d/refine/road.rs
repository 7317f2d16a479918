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
//! (the plane alone is the road, labels as before).
//!
//! A second candidate is one parabola along the whole deck (a vertical curve is one), grown
//! from the plane by least squares on the deck points within the band, round after round: the
//! tracking needs road points in most bins, and a long deck scanned from the ground has a few
//! per bin among its soffit's. A third is the same growth from the parabola most of the deck
//! lies on (RANSAC over parabolas through a point of each third of the deck, none leaving more
//! of the deck above it than a candidate may): from the plane the growth follows the plane's
//! tilt, and where the road is seen densely in a few stretches far apart it fits the first
//! stretch's noise and may never reach the next. Of the candidates that depart from the plane,
//! the one holding most of the deck on the road is used, and only with evidence: a fifth more of the deck
//! within the inlier distance of the road than the plane holds, and no more of it above the
//! road than the plane leaves or 2 % of the deck (a candidate that tracked its way down to a
//! soffit holds many points too, with the whole deck above it).
//!
//! The cross-fall is the plane's (one tilt across the whole deck); a superelevation that
//! changes along the bridge is not modelled.

use crate::geometry::{principal_axis_2d, Vec3};
use crate::labels::Label;
use crate::segment3d::refine::context::{Context, DECK};
use crate::segment3d::refine::plane::{height_at, Plane};

/// Steepest grade a road's profile is tracked with: highways stay under 6-8 %, and a bin whose
/// deck heights would imply more is noise or something that is not the road.
pub const MAX_GRADE: f32 = 0.15;

/// Deck points drawn (stride) for the fit: the profile has one value per bin of metres, and
/// 200 000 points give hundreds per bin on a 600 m bridge.
const SAMPLE_POINTS: usize = 200_000;

/// Fewest sampled deck points inside a bin's band for the bin to be fitted; fewer (a gap in
/// the scan, the deck's end) carry the prediction.
const MIN_BIN_POINTS: usize = 8;

/// Deck points a bin holds on average at least (it grows beyond `road_bin` where the deck is
/// sparse): with a tenth of them on the road, enough for [`MIN_BIN_POINTS`].
const POINTS_PER_BIN: usize = 200;

/// Sub-bins of the band for the road's layer.
const LAYERS: usize = 10;

/// A layer holding at least this share of the fullest layer's heights counts as dense: the
/// road is the highest dense layer (the deck's other horizontal faces, a box's top strip
/// beside the surfacing, outrigger beams, the soffit, are all below it).
const DENSE_SHARE: f32 = 0.5;

/// The profile is used only where it holds this many times the plane's deck points within the
/// inlier distance of the road.
const MIN_GAIN: f32 = 1.2;

/// Share of the deck a profile may leave above the road (what the votes put on the deck that
/// stands on it: a railing's foot, a lamp's base); a soffit taken for the road leaves most of
/// the deck above it.
const MAX_ABOVE_SHARE: f32 = 0.02;

/// Share of what a profile leaves above the road that may lie on flat surfaces: noise and
/// the tops of small things voted deck, far less than road left above a sunken profile (22-36 %
/// of it on the tuning scans; at most 5 % under the profiles kept there).
const MAX_FLAT_ABOVE_SHARE: f32 = 0.1;

/// Share of the deck on a flat surface above the plane for the plane not to be the road's top
/// (a few metres of road on any deck; on a flat road the plane leaves 0-0.06 % of the deck
/// flat above it on the tuning scans).
const PLANE_FLAT_SHARE: f32 = 0.005;

/// Share of the deck on flat surfaces above a road that is noise (a few dozen points in
/// 100 000).
const FLAT_NOISE_SHARE: f32 = 0.0005;

/// Points above a candidate road checked for a flat surface (a stride subsample: the share is
/// what is used, and a few thousand points give it to a percent).
const FLAT_CHECKED: usize = 4000;

/// The sampled deck points on a candidate road, above it, and of those above, on a flat
/// surface (counted on a subsample, scaled back).
pub(crate) struct Counts {
    on: usize,
    above: usize,
    flat: usize,
}

/// The deck points of `labels` the road's evidence is counted on: every n-th, at most
/// [`SAMPLE_POINTS`].
pub(crate) fn deck_sample(labels: &[Label]) -> Vec<u32> {
    let deck: Vec<u32> = (0..labels.len() as u32).filter(|&i| labels[i as usize] == DECK).collect();
    let stride = deck.len().div_ceil(SAMPLE_POINTS).max(1);
    deck.into_iter().step_by(stride).collect()
}

/// [`Counts`] of the deck points `sample` about the road surface of height `road(q)`: on it
/// (within the inlier distance), above it, and of those above, on a flat surface (the
/// least-squares plane of a point's `reexamine_k` nearest deck points within the horizontal
/// tolerance of level).
pub(crate) fn counts_about(ctx: &Context, labels: &[Label], sample: &[u32], road: impl Fn(Vec3) -> f32) -> Counts {
    let (up, band) = (ctx.up, ctx.inlier);
    let (mut on, mut above) = (0usize, Vec::new());
    for &i in sample {
        let q = ctx.points[i as usize];
        let dh = q.dot(up) - road(q);
        on += (dh.abs() <= band) as usize;
        if dh > band {
            above.push(i);
        }
    }
    let step = above.len().div_ceil(FLAT_CHECKED).max(1);
    let checked: Vec<u32> = above.iter().step_by(step).copied().collect();
    let flat = ctx.local_normals(&checked, |j| labels[j as usize] == DECK, |n: Vec3| n.dot(up).abs() >= ctx.cos_h).iter().filter(|&&f| f).count() * step;
    Counts { on, above: above.len(), flat }
}

/// Whether a road surface with counts `c` over a sample of `n` deck points leaves a flat
/// surface of [`PLANE_FLAT_SHARE`] of the deck above it: it is not the deck's top everywhere.
pub(crate) fn leaves_flat_above(c: &Counts, n: usize) -> bool {
    c.flat >= (PLANE_FLAT_SHARE * n as f32) as usize
}

/// The deck top below a road (`top`'s counts are `at_top`): where `top` leaves a flat surface
/// of [`PLANE_FLAT_SHARE`] of the deck above it, the higher horizontal plane of `higher` (their
/// counts) that leaves at most a quarter of that and no more of the deck above it than `top`
/// does or [`MAX_ABOVE_SHARE`], holding at least half as much on its height; of those, the one
/// leaving the least flat deck above. `None`: `top` stays.
pub(crate) fn higher_top(at_top: &Counts, higher: &[Counts], n: usize) -> Option<usize> {
    let share = |s: f32| (s * n as f32) as usize;
    if !leaves_flat_above(at_top, n) {
        return None;
    }
    (0..higher.len())
        .filter(|&k| {
            let c = &higher[k];
            4 * c.flat <= at_top.flat && 2 * c.on >= at_top.on && c.above <= at_top.above.max(share(MAX_ABOVE_SHARE))
        })
        .min_by(|&a, &b| higher[a].flat.cmp(&higher[b].flat).then(higher[b].on.cmp(&higher[a].on)))
}

/// Fitted bins the prediction's line is fitted to (the last ones, within [`PREDICT_REACH`]
/// bins).
/// Few, because a line extrapolated from the middle of its window misses a curve by half the
/// curvature times the square of the distance: a ±5 % crest over 60 m curves by 0.17 % per
/// metre, and a line through the last 3 bins of 2 m is off by about 1.5 cm one bin ahead
/// (through the last 8, by 25 cm).
const PREDICT_BINS: usize = 3;

/// Farthest bin back the prediction looks for fitted bins: across a stretch where the road was
/// not seen (a bin with too few road points) the grade is carried on, not lost.
const PREDICT_REACH: usize = 12;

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
        let sample = deck_sample(labels);
        let at_top = counts_about(ctx, labels, &sample, |q| height_at(top, q, ctx.up));
        Self::fit_with(ctx, labels, top, bin, &sample, &at_top)
    }

    /// [`RoadProfile::fit`] on the deck sample [`deck_sample`] and the plane's [`Counts`] about
    /// it (`at_top`), as the plane model has them from choosing the top.
    pub(crate) fn fit_with(ctx: &Context, labels: &[Label], top: &Plane, bin: f32, sample_idx: &[u32], at_top: &Counts) -> Option<RoadProfile> {
        let (points, up) = (ctx.points, ctx.up);
        // The sample is every deck point up to SAMPLE_POINTS, so this is the deck's size.
        if sample_idx.len() < 100 || bin <= 0.0 {
            return None;
        }
        let sample: Vec<Vec3> = sample_idx.iter().map(|&i| points[i as usize]).collect();
        let (e1, e2) = crate::geometry::basis(up);
        let flat: Vec<(f64, f64)> = sample.iter().map(|q| (q.dot(e1) as f64, q.dot(e2) as f64)).collect();
        let (_, angle) = principal_axis_2d(&flat);
        let axis = (e1 * angle.cos() as f32 + e2 * angle.sin() as f32).normalize();
        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for q in &sample {
            lo = lo.min(q.dot(axis));
            hi = hi.max(q.dot(axis));
        }
        // Bins long enough to hold [`POINTS_PER_BIN`] deck points on average: a long bridge
        // scanned from the ground has a few road points per metre among its soffit's.
        let bin = bin.max((hi - lo) * POINTS_PER_BIN as f32 / sample.len() as f32);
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
        let departs = |r: &[f32], fitted: &[bool]| r.iter().zip(fitted).any(|(v, &f)| f && v.abs() > band);
        let mut candidates = Vec::new();
        if departs(&r, &fitted) {
            candidates.push(RoadProfile { axis, s0: lo, bin, r });
        }
        // The second candidate, for decks whose road is seen in few places (a long bridge
        // scanned from the ground): one parabola along the whole deck (a vertical curve is
        // one), grown from the plane.
        let all: Vec<(f32, f32)> = bins.iter().enumerate().flat_map(|(k, b)| b.iter().map(move |&(ds, dh)| ((k as f32 + 0.5) * bin + ds, dh))).collect();
        let half = (hi - lo) * 0.5;
        // And grown from the parabola most of the deck lies on without leaving more of it above
        // than a candidate may: growing from the plane follows the plane's tilt, and on a crest
        // seen densely in a few places (tuning suspension 7: four stretches of road 120 m
        // apart) whether it reaches the next stretch turned on millimetres of that tilt.
        let max_above = at_top.above.max((MAX_ABOVE_SHARE * sample.len() as f32) as usize);
        let starts = [Some(Parabola::flat(half)), consensus_parabola(&all, half, band, max_above, ctx.p.seed)];
        for c in starts.into_iter().flatten().filter_map(|start| grow_parabola(&all, start, band)) {
            let r: Vec<f32> = (0..n_bins).map(|k| c.at((k as f32 + 0.5) * bin)).collect();
            if departs(&r, &vec![true; n_bins]) {
                candidates.push(RoadProfile { axis, s0: lo, bin, r });
            }
        }
        // Evidence, from three counts of the sampled deck points: on the road (within a band),
        // above it (more than a band), and of those above, the ones on a flat (horizontal)
        // surface. What stands on a road and is voted deck (a railing's foot, a lamp's base, a
        // kerb's face) is upright; a flat surface above a road is road, seen where the
        // candidate is not.
        // - A profile may not put more of the deck above the road than the plane does or
        //   [`MAX_ABOVE_SHARE`] of the deck (one that tracked its way down to a soffit holds
        //   many points too, with the whole deck above it), nor leave more flat deck above it
        //   than the plane does or [`MAX_FLAT_ABOVE_SHARE`] of what it leaves above (one that
        //   sank to the slab's underside between the girders where the road was seen less
        //   than the underside: tuning beam 48, few stations).
        // - And it must do better than the plane: hold a fifth more of the deck on the road
        //   ([`MIN_GAIN`]), or, where the plane leaves a flat surface of [`PLANE_FLAT_SHARE`]
        //   of the deck above it (the plane is not the top: a crest's middle, a sag's ends),
        //   leave at most a quarter of that, and no flat surface above itself (at most
        //   [`MAX_FLAT_ABOVE_SHARE`] of what it leaves above, or [`FLAT_NOISE_SHARE`] of the
        //   deck), while holding at least half as much on the road (the plane also holds the
        //   slab's and girders' upright faces it cuts through, so on a crest a true profile
        //   can hold fewer points than the plane: tuning beam 47).
        // Of those that pass, the one leaving the least flat deck above, then the one holding
        // most on the road.
        let counts: Vec<Counts> = candidates.iter().map(|c| counts_about(ctx, labels, sample_idx, |q| height_at(top, q, up) + c.at(q))).collect();
        choose(at_top, &counts, sample.len()).map(|k| candidates.swap_remove(k))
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

/// Which of the candidates whose counts are `cands` replaces the plane (counts `plane`), by
/// the evidence rule of [`RoadProfile::fit`], over a sample of `n` deck points.
fn choose(plane: &Counts, cands: &[Counts], n: usize) -> Option<usize> {
    let share = |s: f32| (s * n as f32) as usize;
    let plane_not_top = leaves_flat_above(plane, n);
    let flat_allowed = |c: &Counts| (MAX_FLAT_ABOVE_SHARE * c.above as f32) as usize;
    (0..cands.len())
        .filter(|&k| {
            let c = &cands[k];
            let sound = c.above <= plane.above.max(share(MAX_ABOVE_SHARE)) && c.flat <= plane.flat.max(flat_allowed(c));
            let gains = c.on as f32 >= MIN_GAIN * plane.on as f32;
            let clears = plane_not_top && 4 * c.flat <= plane.flat && 2 * c.on >= plane.on && c.flat <= share(FLAT_NOISE_SHARE).max(flat_allowed(c));
            sound && (gains || clears)
        })
        .min_by(|&a, &b| cands[a].flat.cmp(&cands[b].flat).then(cands[b].on.cmp(&cands[a].on)))
}

/// A parabola in station: `a + b t + c t²` with `t` the station from the deck's middle over its
/// half-length.
#[derive(Clone, Copy, Debug)]
struct Parabola {
    coef: [f64; 3],
    mid: f32,
    half: f32,
}

impl Parabola {
    /// `dh = 0` along a deck of half-length `half` (the plane itself).
    fn flat(half: f32) -> Parabola {
        Parabola { coef: [0.0; 3], mid: half, half: half.max(1e-3) }
    }

    fn at(&self, s: f32) -> f32 {
        let t = ((s - self.mid) / self.half) as f64;
        (self.coef[0] + self.coef[1] * t + self.coef[2] * t * t) as f32
    }
}

/// Rounds of [`grow_parabola`]: each takes the points within the band of the last fit.
const GROW_ROUNDS: usize = 12;

/// The parabola through heights `(station, dh)` grown from `start`: least squares on the points
/// within `band` of the current curve, round after round while that set grows. `None` with fewer
/// than 30 points.
fn grow_parabola(pts: &[(f32, f32)], start: Parabola, band: f32) -> Option<Parabola> {
    let mut c = start;
    let mut last = 0usize;
    for _ in 0..GROW_ROUNDS {
        let (mut m, mut v, mut n) = ([[0f64; 3]; 3], [0f64; 3], 0usize);
        for &(s, dh) in pts {
            if (dh - c.at(s)).abs() > band {
                continue;
            }
            let t = ((s - c.mid) / c.half) as f64;
            let f = [1.0, t, t * t];
            for i in 0..3 {
                for j in 0..3 {
                    m[i][j] += f[i] * f[j];
                }
                v[i] += f[i] * dh as f64;
            }
            n += 1;
        }
        if n < 30 || n <= last {
            break;
        }
        last = n;
        c.coef = solve3(m, v)?;
    }
    (last >= 30).then_some(c)
}

/// Parabolas drawn by [`consensus_parabola`]: with a road holding a quarter of the deck's
/// points, a draw of three road points is 1 in 64, so 256 draws miss it once in 60 000.
const CONSENSUS_DRAWS: usize = 256;

/// Points [`consensus_parabola`] scores a draw on (a stride subsample).
const CONSENSUS_POINTS: usize = 20_000;

/// The parabola through heights `(station, dh)` (stations from 0 to `2 half`) holding most points
/// within `band` with at most `max_above` of `pts` more than `band` above it (a soffit holds many
/// points too, with the road above it): RANSAC over parabolas through one point of each third of
/// the deck's length, scored on a subsample. `None` when a third is empty or no draw qualifies.
fn consensus_parabola(pts: &[(f32, f32)], half: f32, band: f32, max_above: usize, seed: u64) -> Option<Parabola> {
    let third = |s: f32| ((s / (2.0 * half).max(1e-3) * 3.0) as usize).min(2);
    let mut thirds: [Vec<(f32, f32)>; 3] = Default::default();
    for &q in pts {
        thirds[third(q.0)].push(q);
    }
    if thirds.iter().any(|t| t.is_empty()) {
        return None;
    }
    let stride = pts.len().div_ceil(CONSENSUS_POINTS).max(1);
    let scored: Vec<(f32, f32)> = pts.iter().step_by(stride).copied().collect();
    let max_above = max_above * scored.len() / pts.len().max(1);
    let base = Parabola::flat(half);
    let mut rng = crate::geometry::Rng::derive(seed, 0x524f_4144);
    let mut best: Option<(usize, Parabola)> = None;
    for _ in 0..CONSENSUS_DRAWS {
        let (mut m, mut v) = ([[0f64; 3]; 3], [0f64; 3]);
        for (row, t) in thirds.iter().enumerate() {
            let (s, dh) = t[rng.int(0, t.len() as i64 - 1) as usize];
            let x = ((s - base.mid) / base.half) as f64;
            m[row] = [1.0, x, x * x];
            v[row] = dh as f64;
        }
        let Some(coef) = solve3(m, v) else { continue };
        let c = Parabola { coef, ..base };
        let (mut on, mut above) = (0usize, 0usize);
        for &(s, dh) in &scored {
            let e = dh - c.at(s);
            on += (e.abs() <= band) as usize;
            above += (e > band) as usize;
        }
        if above <= max_above && best.as_ref().is_none_or(|b| on > b.0) {
            best = Some((on, c));
        }
    }
    best.map(|b| b.1)
}

/// Solve the 3x3 system `m x = v` (Cramer's rule; `None` when singular).
fn solve3(m: [[f64; 3]; 3], v: [f64; 3]) -> Option<[f64; 3]> {
    let det = |a: [[f64; 3]; 3]| {
        a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1]) - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
            + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0])
    };
    let d = det(m);
    if d.abs() < 1e-12 {
        return None;
    }
    let mut x = [0f64; 3];
    for (k, xk) in x.iter_mut().enumerate() {
        let mut a = m;
        for i in 0..3 {
            a[i][k] = v[i];
        }
        *xk = det(a) / d;
    }
    Some(x)
}

/// The height predicted for bin `k` from the fitted bins before it (in direction `dir`): the
/// least-squares line through the last [`PREDICT_BINS`] fitted bins within [`PREDICT_REACH`],
/// its grade clamped at [`MAX_GRADE`]; one fitted bin: its value; none: the last value.
/// Returns (height at the bin's centre, grade along the axis).
fn predict(r: &[f32], fitted: &[bool], k: usize, dir: isize, bin: f32) -> (f32, f32) {
    let pts: Vec<(f32, f32)> = (1..=PREDICT_REACH as isize)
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
    use crate::segment3d::refine::plane::Plane;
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
    fn a_crest_seen_in_a_few_stretches_is_found_whatever_the_plane() {
        // A 500 m deck on a 3 m crest, the road seen in four 8 m stretches 120-140 m apart with
        // ±8 cm of noise, a soffit 2 m below it seen all along with twice the points; heights
        // about a plane tangent to the road at station 100 (`dh`), as `fit_with` measures them.
        let h = |s: f32| 3.0 * (1.0 - ((s - 250.0) / 250.0).powi(2));
        let tangent = |s: f32| h(100.0) + 3.0 * -2.0 * (100.0 - 250.0) / (250.0 * 250.0) * (s - 100.0);
        let mut rng = crate::geometry::Rng::new(5);
        let mut pts = Vec::new();
        for start in [60.0f32, 180.0, 320.0, 440.0] {
            for i in 0..2000 {
                let s = start + i as f32 * 0.004;
                pts.push((s, h(s) - tangent(s) + rng.range(-0.08, 0.08) as f32));
            }
        }
        let road = pts.len();
        for i in 0..16_000 {
            let s = i as f32 * 500.0 / 16_000.0;
            pts.push((s, h(s) - 2.0 - tangent(s) + rng.range(-0.02, 0.02) as f32));
        }
        let (half, band) = (250.0, 0.2);
        let on_road = |c: &Parabola| pts[..road].iter().filter(|&&(s, dh)| (dh - c.at(s)).abs() <= band).count();
        let max_above = road / 50;
        // Grown from the plane, the parabola fits the first stretch's noise and misses the rest.
        let flat = grow_parabola(&pts, Parabola::flat(half), band);
        assert!(flat.is_none_or(|c| on_road(&c) < road / 2), "grown from the plane: {:?} of {road}", flat.map(|c| on_road(&c)));
        for seed in [1, 7, 11] {
            let start = consensus_parabola(&pts, half, band, max_above, seed).expect("a parabola with the deck below it");
            let c = grow_parabola(&pts, start, band).expect("grown");
            assert!(on_road(&c) >= road * 95 / 100, "seed {seed}: {} of {road} road points", on_road(&c));
            for s in [0.0f32, 125.0, 250.0, 400.0, 500.0] {
                assert!((c.at(s) - (h(s) - tangent(s))).abs() < 0.1, "seed {seed}, station {s}: {} vs {}", c.at(s), h(s) - tangent(s));
            }
        }
        // The soffit holds more points but leaves the road above it: with no room above, only
        // the road's parabola qualifies (or none).
        assert!(consensus_parabola(&pts, half, band, 0, 1).is_none_or(|c| on_road(&c) >= road * 9 / 10));
    }

    #[test]
    fn the_evidence_rule_on_the_counts_of_the_tuning_scans() {
        let c = |on, above, flat| Counts { on, above, flat };
        // Tuning beam 48 (few stations, a level road): a parabola sank to the slab's underside
        // where the road was seen less. It holds more on its "road" and leaves 0.3 % of the
        // deck above, but 36 % of that is flat: road. The plane stays.
        let plane = c(53158, 40, 2);
        assert_eq!(choose(&plane, &[c(88118, 479, 173)], 160862), None);
        // Without the flat surface above it the same counts would pass (the rule before).
        assert_eq!(choose(&plane, &[c(88118, 479, 20)], 160862), Some(0));
        // Tuning beam 47 (a crest): the plane cuts the road near both ends and runs through the
        // slab's upright faces between, holding more points than the road; the crest's middle
        // lies flat above it. The tracked crest leaves nothing flat above and holds 72 % as
        // much; the parabola, grown partly onto the faces, leaves a flat 22 % of what it leaves
        // above. The tracked profile is taken.
        let plane = c(68976, 6252, 4558);
        assert_eq!(choose(&plane, &[c(49960, 15, 2), c(71785, 2004, 450)], 150301), Some(0));
        // Tuning beam 42 (georeferenced, a level road): the top plane is tilted through the road
        // and the underside and leaves a flat surface above it; a ragged tracked profile
        // leaves less, but most of what it leaves above is flat (73 %): not taken.
        assert_eq!(choose(&c(73756, 13473, 11716), &[c(44281, 773, 563)], 160317), None);
        // A crest whose plane touches the crest's top leaves nothing above it: the profile holds
        // twice as much (tuning beam 14); and a sag's ends above the plane (tuning beam 16).
        assert_eq!(choose(&c(25925, 0, 0), &[c(52312, 0, 0), c(52315, 0, 0)], 142854), Some(1));
        assert_eq!(choose(&c(40438, 40849, 40381), &[c(80575, 0, 0), c(80576, 0, 0)], 162350), Some(1));
        // A profile tracked down to a soffit leaves the deck above it (tuning suspension 5).
        assert_eq!(choose(&c(145282, 1076, 5), &[c(75028, 73503, 71193), c(146599, 1209, 12)], 159164), None);
    }

    #[test]
    fn a_top_plane_below_a_flat_deck_surface_gives_way_to_the_road_above() {
        let c = |on, above, flat| Counts { on, above, flat };
        // Tuning beam 42 (georeferenced, span 35 m): the plane with the most support is tilted
        // through the road and the slab's underside 0.3 m below and leaves the road flat above
        // it; the road's own pieces are under `deck_top_share` each. The higher piece leaving
        // nothing flat above and holding most on its height becomes the top.
        let top = c(73756, 13473, 11716);
        assert_eq!(higher_top(&top, &[c(52131, 27, 2), c(52130, 27, 2)], 160317), Some(0));
        // A higher plane holding little on its height (a parapet's top) does not.
        assert_eq!(higher_top(&top, &[c(3000, 20, 2)], 160317), None);
        // A top that leaves no flat surface above it stays, whatever lies higher.
        assert_eq!(higher_top(&c(79185, 0, 0), &[c(80000, 0, 0)], 156926), None);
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

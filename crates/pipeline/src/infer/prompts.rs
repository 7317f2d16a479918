//! Imperfect prompts, as people paint them, made from a full mask: for measuring how the
//! pipeline degrades (eval/quality `--prompt`) and for tests.
//!
//! - [`sparse_clicks`]: a few small dots inside every connected region of every class (about
//!   `share` of the annotated pixels), the rest unannotated: a quick annotator who clicks.
//! - [`bleed`]: every boundary moved by up to `radius` pixels either way (each pixel takes the
//!   label of a random pixel within `radius`): an annotator with a wide brush who paints over
//!   the boundaries.
//!
//! And what the pipeline does with a sparse prompt before inference: [`grow`] spreads each
//! annotated pixel's class over the surface it lies on, up to a few pixels.

use std::collections::VecDeque;

use crate::geometry::Rng;
use crate::infer::Mask;
use crate::labels::UNANNOTATED;
use crate::views::render::View;

/// How a sparse prompt is grown over its surfaces before inference ([`grow`]).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PromptGrow {
    /// Largest growth from an annotated pixel: the grown pixel's point within this distance of
    /// the clicked pixel's point, metres (0: off; default 1.5). In metres, not pixels, because what a click
    /// implies is a patch of the member's surface: on a long bridge, where a member is a few
    /// pixels wide, a radius in pixels would cross whole members.
    pub radius_m: f32,
    /// A step joins two pixels whose points lie within this many pixel footprints (depth /
    /// focal length) of each other's tangent plane and of the plane of the seed's normal
    /// through the step: a smooth surface's next pixel is on its plane whatever the viewing
    /// angle, a step onto another member (an overhang, a face behind) leaves it by much more
    /// than a footprint, and the seed's normal holds where a crease blurs the pixel normals.
    pub plane_px: f32,
    /// ... and whose normals, and the grown pixel's and its seed's, have a dot product at
    /// least this.
    pub normal_dot: f32,
}

impl Default for PromptGrow {
    fn default() -> Self {
        // 1.5 m: chosen on the tuning set with clicks (1.5 m: beams 84.00 -> 90.28, suspension
        // 91.98 -> 91.29, cable-stayed 88.14 -> 88.04; 3 m: 91.68, 90.06, 87.70; docs/quality.md).
        // The normal test is the builtin segmenter's majority filter's (0.8: ~37 degrees).
        PromptGrow { radius_m: 1.5, plane_px: 1.0, normal_dot: 0.8 }
    }
}

impl PromptGrow {
    /// Check ranges; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        crate::checks::check_range("prompt_grow.radius_m", self.radius_m, 0.0, 100.0)?;
        crate::checks::check_range("prompt_grow.plane_px", self.plane_px, 0.0, 100.0)?;
        crate::checks::check_range("prompt_grow.normal_dot", self.normal_dot, -1.0, 1.0)
    }
}

/// `mask` (a prompt of `view` of the cloud `points`) with every annotated pixel's class spread over the pixels of
/// its own surface within `g.radius_m` of the annotated pixel's point. The assumption: a person who clicks a dot on a
/// surface means the whole smooth, unbroken patch around it, and stops where the surface
/// folds (a crease: the normals differ) or breaks (a depth jump: another object in front or
/// behind). Growth is breadth-first from every annotated pixel at once, so where two classes'
/// growth meet on one surface each keeps the pixels nearer its own dots. Only pixels with a
/// point and without an annotation are grown into; a full mask has none and comes back equal.
pub fn grow(mask: &Mask, view: &View, points: &[glam::Vec3], g: &PromptGrow) -> Mask {
    let mut out = mask.clone();
    if g.radius_m <= 0.0 || mask.width != view.width || mask.height != view.height {
        return out;
    }
    let (w, h) = (view.width as i64, view.height as i64);
    let focal = view.camera.focal();
    let normal = view.normals(points);
    // Per pixel: its seed pixel (u32::MAX: not reached).
    let mut seed = vec![u32::MAX; mask.data.len()];
    let mut queue = VecDeque::new();
    for (p, &c) in mask.data.iter().enumerate() {
        if c != UNANNOTATED && view.index[p] >= 0 {
            seed[p] = p as u32;
            queue.push_back(p);
        }
    }
    while let Some(p) = queue.pop_front() {
        let (x, y) = ((p as i64) % w, (p as i64) / w);
        let (xp, np, ns) = (points[view.index[p] as usize], normal[p], normal[seed[p] as usize]);
        let xs = points[view.index[seed[p] as usize] as usize];
        for (dx, dy) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
            let (nx, ny) = (x + dx, y + dy);
            if nx < 0 || ny < 0 || nx >= w || ny >= h {
                continue;
            }
            let q = (ny * w + nx) as usize;
            if seed[q] != u32::MAX || view.index[q] < 0 || mask.data[q] != UNANNOTATED {
                continue;
            }
            let nq = normal[q];
            let xq = points[view.index[q] as usize];
            let tol = g.plane_px * view.depth[p].min(view.depth[q]) / focal;
            let same_surface = (xq - xs).length() <= g.radius_m
                && np.dot(xq - xp).abs() <= tol
                && nq.dot(xp - xq).abs() <= tol
                && ns.dot(xq - xp).abs() <= tol
                && np.dot(nq) >= g.normal_dot
                && ns.dot(nq) >= g.normal_dot;
            if same_surface {
                seed[q] = seed[p];
                out.data[q] = out.data[p];
                queue.push_back(q);
            }
        }
    }
    out
}

/// Radius of one click, pixels (a dot of 13 pixels).
pub const DOT_RADIUS: i64 = 2;

/// Sparse clicks from `full`: for each 4-connected region of one class, dots of radius
/// [`DOT_RADIUS`] at `max(1, share * region / 13)` pixels drawn inside it (deterministic per
/// `seed`); a dot keeps only its pixels inside the region.
pub fn sparse_clicks(full: &Mask, share: f64, seed: u64) -> Mask {
    let (w, h) = (full.width as i64, full.height as i64);
    let mut region = vec![u32::MAX; full.data.len()];
    let mut out = Mask::empty(full.width, full.height);
    let mut rng = Rng::derive(seed, 0xC11C);
    let mut stack = Vec::new();
    let mut members = Vec::new();
    let mut next = 0u32;
    for start in 0..full.data.len() {
        let c = full.data[start];
        if c == UNANNOTATED || region[start] != u32::MAX {
            continue;
        }
        // Flood fill one region.
        members.clear();
        region[start] = next;
        stack.push(start);
        while let Some(p) = stack.pop() {
            members.push(p);
            let (x, y) = ((p as i64) % w, (p as i64) / w);
            for (dx, dy) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
                let (nx, ny) = (x + dx, y + dy);
                if nx < 0 || ny < 0 || nx >= w || ny >= h {
                    continue;
                }
                let q = (ny * w + nx) as usize;
                if region[q] == u32::MAX && full.data[q] == c {
                    region[q] = next;
                    stack.push(q);
                }
            }
        }
        let dots = ((share * members.len() as f64 / 13.0).round() as usize).max(1);
        for _ in 0..dots {
            let p = members[(rng.f64() * members.len() as f64) as usize % members.len()];
            let (x, y) = ((p as i64) % w, (p as i64) / w);
            for dy in -DOT_RADIUS..=DOT_RADIUS {
                for dx in -DOT_RADIUS..=DOT_RADIUS {
                    let (nx, ny) = (x + dx, y + dy);
                    if dx * dx + dy * dy > DOT_RADIUS * DOT_RADIUS || nx < 0 || ny < 0 || nx >= w || ny >= h {
                        continue;
                    }
                    let q = (ny * w + nx) as usize;
                    if region[q] == next {
                        out.data[q] = c;
                    }
                }
            }
        }
        next += 1;
    }
    out
}

/// `full` with its boundaries bled by up to `radius` pixels: every annotated pixel takes the
/// label of the annotated pixel at a random offset within `radius` (deterministic per `seed`),
/// so near a boundary each side spills onto the other by up to `radius` and regions narrower
/// than the offset are partly overpainted; unannotated pixels stay unannotated.
pub fn bleed(full: &Mask, radius: u32, seed: u64) -> Mask {
    let (w, h, r) = (full.width as i64, full.height as i64, radius as i64);
    let mut out = full.clone();
    let mut rng = Rng::derive(seed, 0xB1EED);
    for y in 0..h {
        for x in 0..w {
            let p = (y * w + x) as usize;
            if full.data[p] == UNANNOTATED {
                continue;
            }
            let dx = (rng.f64() * (2 * r + 1) as f64) as i64 - r;
            let dy = (rng.f64() * (2 * r + 1) as f64) as i64 - r;
            let (nx, ny) = ((x + dx).clamp(0, w - 1), (y + dy).clamp(0, h - 1));
            let q = full.data[(ny * w + nx) as usize];
            if q != UNANNOTATED {
                out.data[p] = q;
            }
        }
    }
    out
}

/// `mask` plus the pixels `grown` added to it where the segmenter's own prediction of the
/// prompt view from `mask` alone (`own`) gives the same class: growth is kept only where the
/// features agree with it, so a click's growth onto a neighbouring member (which the
/// segmenter, trained on the clicks, labels as that member) is dropped.
pub fn keep_agreeing(mask: &Mask, grown: &Mask, own: &Mask) -> Mask {
    let mut all = mask.clone();
    for (px, o) in all.data.iter_mut().enumerate() {
        if *o == UNANNOTATED && grown.data[px] != UNANNOTATED && own.data.get(px) == Some(&grown.data[px]) {
            *o = grown.data[px];
        }
    }
    // Each class keeps as many pixels as it was clicked with, spread evenly (in raster order)
    // over its clicks and its growth: growth moves where the samples are, not how many.
    let mut clicked = [0usize; 256];
    let mut total = [0usize; 256];
    for (&m, &a) in mask.data.iter().zip(&all.data) {
        if m != UNANNOTATED {
            clicked[m.index()] += 1;
        }
        if a != UNANNOTATED {
            total[a.index()] += 1;
        }
    }
    let mut seen = [0usize; 256];
    let mut out = Mask::empty(mask.width, mask.height);
    for (o, &a) in out.data.iter_mut().zip(&all.data) {
        if a == UNANNOTATED {
            continue;
        }
        let c = a.index();
        // The k-th pixel of the class is kept when it crosses the next multiple of the stride.
        let (k, keep, n) = (seen[c], clicked[c], total[c]);
        if (k + 1) * keep / n > k * keep / n {
            *o = a;
        }
        seen[c] += 1;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::labels::{DECK, PIER, PIER_CAP};

    /// 40 x 20: class 1 on the left half, class 3 on the right, a 2-pixel class-4 stripe at
    /// x = 10..12, and unannotated row 0.
    fn full() -> Mask {
        let mut m = Mask::empty(40, 20);
        for y in 1..20 {
            for x in 0..40 {
                m.data[y * 40 + x] = if (10..12).contains(&x) {
                    PIER_CAP
                } else if x < 20 {
                    DECK
                } else {
                    PIER
                };
            }
        }
        m
    }

    /// A floor (z = 0, 10 x 10 m) with a wall standing on it (x = 5, 2 m wide, 3 m high),
    /// rendered from the front and above, and its cloud.
    fn floor_and_wall() -> (crate::cloud::PointCloud, View) {
        use crate::cloud::{PointCloud, ScalarType, SourceInfo};
        use crate::views::camera::Camera;
        use crate::views::render::{render, RenderParams};
        use glam::Vec3;
        let mut pts = Vec::new();
        for i in 0..=100 {
            for j in 0..=100 {
                pts.push(Vec3::new(i as f32 * 0.1, -5.0 + j as f32 * 0.1, 0.0));
            }
        }
        for j in 0..=40 {
            for k in 1..=60 {
                pts.push(Vec3::new(5.0, -1.0 + j as f32 * 0.05, k as f32 * 0.05));
            }
        }
        let cloud = PointCloud {
            origin: Default::default(),
            points: pts,
            color: None,
            intensity: None,
            attributes: vec![],
            source: SourceInfo::generated(ScalarType::F32),
        };
        let frame = crate::views::BridgeFrame {
            center: Vec3::new(5.0, 0.0, 1.0),
            up: Vec3::Z,
            axis: Vec3::Y,
            across: Vec3::NEG_X,
            box_lo: Vec3::new(-5.0, -5.0, -1.0),
            box_hi: Vec3::new(5.0, 5.0, 2.0),
            height_range: (-1.0, 2.0),
        };
        let cam = Camera { position: Vec3::new(-6.0, 0.5, 6.0), target: Vec3::new(5.0, 0.0, 1.0), up: Vec3::Z, fov_deg: 60.0, width: 320, height: 240 };
        let view = render(&cloud, &cam, 0.1, &frame, &RenderParams::default());
        (cloud, view)
    }

    /// The pixel whose point is nearest `q`.
    fn pixel_near(view: &View, pts: &[glam::Vec3], q: glam::Vec3) -> usize {
        (0..view.pixels())
            .filter(|&p| view.index[p] >= 0)
            .min_by(|&a, &b| pts[view.index[a] as usize].distance(q).total_cmp(&pts[view.index[b] as usize].distance(q)))
            .unwrap()
    }

    #[test]
    fn a_click_grows_over_its_own_surface_and_stops_at_the_crease_and_the_radius() {
        let (cloud, view) = floor_and_wall();
        let pts = &cloud.points;
        let mut clicks = Mask::empty(view.width, view.height);
        let floor_seed = pixel_near(&view, pts, glam::Vec3::new(3.5, 0.0, 0.0));
        let wall_seed = pixel_near(&view, pts, glam::Vec3::new(5.0, 0.0, 1.5));
        clicks.data[floor_seed] = DECK;
        clicks.data[wall_seed] = PIER;
        let g = PromptGrow { radius_m: 2.5, ..PromptGrow::default() };
        let grown = grow(&clicks, &view, pts, &g);
        let (mut deck, mut pier) = (0, 0);
        for px in 0..view.pixels() {
            if clicks.data[px] != UNANNOTATED || grown.data[px] == UNANNOTATED {
                continue;
            }
            let q = pts[view.index[px] as usize];
            if grown.data[px] == DECK {
                deck += 1;
                assert!(q.z.abs() < 1e-3, "floor growth stays on the floor, not on the wall: {q}");
                assert!(q.distance(pts[view.index[floor_seed] as usize]) <= 2.5 + 1e-4, "within the radius: {q}");
            } else {
                pier += 1;
                assert_eq!(grown.data[px], PIER);
                assert!((q.x - 5.0).abs() < 1e-3 && q.z > 0.0, "wall growth stays on the wall, not on the floor: {q}");
            }
        }
        assert!(deck > 200 && pier > 200, "both clicks grew: deck {deck}, pier {pier}");
        // A full mask has nothing to grow into; off means off.
        let full = Mask { width: view.width, height: view.height, data: view.index.iter().map(|&i| if i >= 0 { DECK } else { UNANNOTATED }).collect() };
        assert_eq!(grow(&full, &view, pts, &g), full);
        assert_eq!(grow(&clicks, &view, pts, &PromptGrow { radius_m: 0.0, ..g }), clicks, "radius 0 is off");
    }

    #[test]
    fn growth_is_kept_only_where_the_segmenter_agrees_and_each_class_keeps_its_click_count() {
        // 10 x 1: clicks at 0 (deck) and 9 (pier); growth over 1..=4 (deck) and 5..=8 (pier);
        // the segmenter's own prediction agrees on 1..=3 and says deck on 5..=8.
        let mut clicks = Mask::empty(10, 1);
        clicks.data[0] = DECK;
        clicks.data[9] = PIER;
        let mut grown = clicks.clone();
        for x in 1..9 {
            grown.data[x] = if x <= 4 { DECK } else { PIER };
        }
        let mut own = Mask::empty(10, 1);
        for x in 0..10 {
            own.data[x] = if x == 4 || x == 9 { PIER } else { DECK };
        }
        let out = keep_agreeing(&clicks, &grown, &own);
        assert!((5..9).all(|x| out.data[x] == UNANNOTATED), "pier growth the segmenter calls deck is dropped: {:?}", out.data);
        assert_eq!(out.data[4], UNANNOTATED, "deck growth the segmenter calls pier is dropped");
        assert_eq!(out.data.iter().filter(|&&c| c == DECK).count(), 1, "deck keeps one pixel, as clicked");
        assert_eq!(out.data.iter().filter(|&&c| c == PIER).count(), 1, "pier keeps one pixel, as clicked");
        assert!(out.data.iter().all(|&c| c == UNANNOTATED || c == DECK || c == PIER));
    }

    #[test]
    fn clicks_touch_every_region_sparsely_and_never_cross_a_boundary() {
        let f = full();
        let c = sparse_clicks(&f, 0.05, 1);
        let annotated: Vec<usize> = (0..c.data.len()).filter(|&p| c.data[p] != UNANNOTATED).collect();
        assert!(annotated.iter().all(|&p| c.data[p] == f.data[p]), "a click keeps the true class");
        // Regions: class 1 left of the stripe, class 1 right of it, the stripe, class 3.
        for (x0, x1, class) in [(0, 10, DECK), (12, 20, DECK), (10, 12, PIER_CAP), (20, 40, PIER)] {
            assert!(annotated.iter().any(|&p| (x0..x1).contains(&(p % 40)) && c.data[p] == class), "region {x0}..{x1} clicked");
        }
        let share = annotated.len() as f64 / f.data.iter().filter(|&&v| v != UNANNOTATED).count() as f64;
        assert!(share > 0.02 && share < 0.15, "share {share}");
        assert_eq!(sparse_clicks(&f, 0.05, 1), c, "deterministic");
    }

    #[test]
    fn bleeding_moves_boundaries_by_at_most_the_radius() {
        let f = full();
        let b = bleed(&f, 3, 1);
        let changed: Vec<usize> = (0..f.data.len()).filter(|&p| b.data[p] != f.data[p]).collect();
        assert!(!changed.is_empty(), "some boundary pixels change");
        for &p in &changed {
            let x = (p % 40) as i64;
            // Boundaries at x = 10, 12 and 20: every change lies within 3 px of one.
            assert!([10i64, 12, 20].iter().any(|&e| (x - e).abs() <= 3 || (x - (e - 1)).abs() <= 3), "pixel {p} (x {x}) changed");
        }
        assert_eq!(b.data[5 * 40 + 30], PIER, "far from a boundary nothing changes");
        assert_eq!(b.data[0], UNANNOTATED, "unannotated stays so");
        assert_eq!(bleed(&f, 3, 1), b, "deterministic");
    }
}

//! Coverage-driven view planning (`views.selection = "coverage"`).
//!
//! The paper's selection (§3.2.2, [`crate::views::selection::select`]) keeps views whose
//! component visibility rate exceeds 0.2. That rate is the share of visible points lying near
//! a line fitted through the lowest points of angular segments, so it falls with the length
//! of the bridge: measured on 300 m suspension bridges every one of 20 candidates had a rate of
//! 0.03-0.06, the 3-view fallback ran and 27-30 % of the points were seen by no view. The rate
//! measures how much of a view is "component", not how much of the bridge the set of views
//! shows. This planner keeps the paper's candidates and consensus test and chooses by the
//! quantity the later stages need: every structure point seen, preferably twice (the vote of
//! §3.4.1 needs two views to outvote one wrong mask).
//!
//! 1. Candidates ([`crate::views::candidates::rings`], [`tile_candidates`]): the paper's rings at several elevations
//!    (`views.coverage_elevations_deg`, default 20°, 45°, 70°: the steep ring sees the road
//!    surface, which a 20° ring sees only at a grazing angle) and, on a long bridge, tiles:
//!    closer cameras on both sides of the bridge, one per stretch of `views.tile_length` along
//!    the axis, at `views.tile_elevations_deg`.
//! 2. Each candidate is framed tightly ([`frame_tightly`]) on the structure voxels it sees (a
//!    tile: inside its stretch), so the bridge fills the image instead of a band of it.
//! 3. The consensus filter of Eq. 6 is applied to each ring (not the rate threshold: see
//!    above); tiles are not on a ring and are always eligible.
//! 4. View 0 is the ring view chosen by `views.first_view` (it must show the whole bridge, as
//!    the user annotates it). Then views are added greedily by new coverage of structure
//!    points in their image ([`gain`]): a point's first view counts 1, its second 0.5, later
//!    ones 0, each in proportion to how finely the view resolves it (in full at
//!    `views.coverage_max_m_per_px` or finer, [`in_view`]), so that whole-bridge views of a
//!    long bridge do not stand in for the close tiles. The planner stops when the best gain is below `views.coverage_min_gain` of the
//!    structure's points, or at `views.max_views`.
//! 5. The views are ordered as a tour (each next view the one looking from the direction
//!    closest to the previous one's), because view i is prompted with view i-1's mask
//!    (Eq. 7) and neighbouring views see the same surfaces alike.

use rayon::prelude::*;

use crate::geometry::spatial::voxel::VoxelGrid;
use crate::geometry::Vec3;
use crate::views::camera::Camera;
use crate::views::candidates::{smallest_fitting, Candidate};
use crate::views::frame::BridgeFrame;
use crate::views::selection::{consensus, rate_cv, Selection, SelectionRule};
use crate::views::{FirstView, ViewParams};

/// Margin left around the framed structure, as a share of the half image.
pub const FRAME_MARGIN: f32 = 0.04;
/// Narrowest field of view a tight framing may produce, degrees (a far camera framing a
/// small structure; below this the perspective is nearly orthographic and nothing is gained).
pub const MIN_FOV_DEG: f32 = 10.0;

/// Tile cameras for a long bridge: for each stretch of `tile_length` along the axis (when the
/// structure box is longer than 1.5 tiles), one camera per side and per tile elevation, at the
/// smallest distance that keeps the stretch's part of the box in view. Indices continue from
/// `first_index`; `ring` is `usize::MAX` (no ring) and `k` the tile number.
pub fn tile_candidates(frame: &BridgeFrame, p: &ViewParams, tile_length: f32, first_index: usize) -> Vec<Candidate> {
    let len = frame.box_hi.x - frame.box_lo.x;
    if tile_length.is_nan() || tile_length <= 0.0 || len < 1.5 * tile_length {
        return Vec::new();
    }
    let n = ((len / tile_length).ceil() as usize).min(p.max_tiles.max(1));
    let step = len / n as f32;
    let mut out = Vec::new();
    for t in 0..n {
        let (x0, x1) = (frame.box_lo.x + step * t as f32, frame.box_lo.x + step * (t + 1) as f32);
        let (lo, hi) = (frame.box_lo, frame.box_hi);
        let corners: Vec<Vec3> = (0..8)
            .map(|i| {
                let x = if i & 1 != 0 { x1 } else { x0 };
                let y = if i & 2 != 0 { hi.y } else { lo.y };
                let z = if i & 4 != 0 { hi.z } else { lo.z };
                frame.center + frame.axis * x + frame.across * y + frame.up * z
            })
            .collect();
        let mid = 0.5 * (frame.box_lo + frame.box_hi);
        let target = frame.center + frame.axis * (0.5 * (x0 + x1)) + frame.across * mid.y + frame.up * mid.z;
        let half_w = 0.5 * (frame.box_hi.y - frame.box_lo.y);
        for side in [1.0f32, -1.0] {
            for &el in &p.tile_elevations_deg {
                let place = |d: f32| {
                    let horiz = frame.across * (side * (half_w + d));
                    let position = target + horiz + frame.up * (horiz.length() * el.to_radians().tan());
                    Camera { position, target, up: frame.up, fov_deg: p.fov_deg, width: p.width, height: p.height }
                };
                let d = smallest_fitting(step.max(1.0), 1e5, 30, |d| place(d).sees_all(&corners, 0.03));
                let azimuth = if side > 0.0 { 90.0 } else { 270.0 };
                out.push(Candidate::new(first_index + out.len(), usize::MAX, t, azimuth, el, place(d * p.distance_factor), Some([x0, x1])));
            }
        }
    }
    out
}

/// `camera` turned and zoomed so that the points `pts` fill its image with [`FRAME_MARGIN`]
/// to spare (position and up unchanged; the field of view never grows beyond the original's
/// nor drops below [`MIN_FOV_DEG`]). Points behind the camera are ignored; with none in front
/// the camera is returned unchanged.
pub fn frame_tightly(camera: &Camera, pts: &[Vec3]) -> Camera {
    let mut cam = *camera;
    let aspect = cam.width as f32 / cam.height as f32;
    for _ in 0..3 {
        let [r, d, f] = cam.basis();
        let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
        for &p in pts {
            let q = p - cam.position;
            let z = q.dot(f);
            if z <= 1e-3 {
                continue;
            }
            let (x, y) = (q.dot(r) / z, q.dot(d) / z);
            lo = [lo[0].min(x), lo[1].min(y)];
            hi = [hi[0].max(x), hi[1].max(y)];
        }
        if !lo[0].is_finite() {
            return *camera;
        }
        let (cx, cy) = (0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]));
        let dir = (f + r * cx + d * cy).normalize();
        cam.target = cam.position + dir * (camera.target - camera.position).length();
        // Half extents in tangent space after re-centring (recomputed on the next pass; this
        // pass's estimate is exact up to the rotation's second-order change).
        let tx = (0.5 * (hi[0] - lo[0])).max(0.5 * (hi[1] - lo[1]) * aspect) * (1.0 + FRAME_MARGIN);
        let fov = (2.0 * tx.atan()).to_degrees();
        cam.fov_deg = fov.clamp(MIN_FOV_DEG, camera.fov_deg);
    }
    cam
}

/// Share of points seen by no view, by exactly one, and by two or more.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Coverage {
    /// Points visible in no view.
    pub none: f64,
    /// Points visible in exactly one view.
    pub one: f64,
    /// Points visible in two views or more.
    pub two_or_more: f64,
}

impl Coverage {
    /// Coverage from per-point counts of the views a point is visible in.
    pub fn from_counts(counts: &[u16]) -> Coverage {
        let n = counts.len().max(1) as f64;
        let none = counts.iter().filter(|&&c| c == 0).count() as f64;
        let one = counts.iter().filter(|&&c| c == 1).count() as f64;
        Coverage { none: none / n, one: one / n, two_or_more: (counts.len() as f64 - none - one) / n }
    }
}

impl Coverage {
    /// Coverage of `n_points` points by the rendered `views` (their visible-point sets).
    pub fn of_views(n_points: usize, views: &[crate::views::render::View]) -> Coverage {
        let mut counts = vec![0u16; n_points];
        for v in views {
            for i in v.visible.iter() {
                counts[i as usize] = counts[i as usize].saturating_add(1);
            }
        }
        Coverage::from_counts(&counts)
    }
}

/// Per voxel: what the candidate's sighting of it is worth ([`sighting`]; 0 where it is not in
/// `visible` or falls outside the image): 255 where a pixel spans at most `max_m_per_px` at the
/// voxel, in proportion beyond (`f32::INFINITY`: every sighting in full).
pub fn in_view(grid: &VoxelGrid, camera: &Camera, visible: &[bool], max_m_per_px: f32) -> Vec<u8> {
    let proj = camera.projector();
    // A pixel spans depth / focal metres at a point's depth.
    let limit = max_m_per_px * camera.focal();
    (0..grid.len())
        .into_par_iter()
        .with_min_len(4096)
        .map(|v| {
            if !visible[v] {
                return 0;
            }
            match proj.project(grid.center(v)) {
                Some((u, w, z)) if proj.pixel(u, w).is_some() => sighting(limit / z),
                _ => 0,
            }
        })
        .collect()
}

/// A sighting's worth quantised to a byte (1..=255 for (0, 1]; 0 is "not seen").
fn sighting(worth: f32) -> u8 {
    (worth.min(1.0) * 255.0).round().clamp(1.0, 255.0) as u8
}

/// The worth of a quantised sighting, in full sightings.
fn full_sightings(s: u8) -> f32 {
    s as f32 / 255.0
}

/// The coverage a voxel's accumulated sightings are worth (`c`, in units of a full
/// sighting): the first full sighting counts 1, the second 0.5, later ones nothing.
fn covered(c: f32) -> f32 {
    c.min(1.0) + 0.5 * (c - 1.0).clamp(0.0, 1.0)
}

/// Coverage gain of a view whose sightings are `seen` (per voxel, 0: not seen, 255: seen at
/// full resolution; [`in_view`]), given the sightings chosen views already add up to per
/// voxel (`cover`, in full sightings) and each voxel's weight (its points if a structure
/// voxel, else 0). With full-resolution sightings a first view counts 1, a second 0.5.
pub fn gain(seen: &[u8], cover: &[f32], weight: &[u32]) -> f64 {
    seen.par_iter()
        .with_min_len(4096)
        .zip(cover)
        .zip(weight)
        .map(|((&s, &c), &w)| if s == 0 || w == 0 { 0.0 } else { w as f64 * (covered(c + full_sightings(s)) - covered(c)) as f64 })
        .sum()
}

/// Choose views from `cands` (rates set) by coverage; `seen[i]` is candidate i's sightings per
/// voxel ([`in_view`]), `weight` the structure weight per voxel. Marks `selected`, `consensus` and
/// `reason`.
pub fn select_coverage(cands: &mut [Candidate], seen: &[Vec<u8>], weight: &[u32], p: &ViewParams) -> Selection {
    let n = p.candidates;
    let rates: Vec<f64> = cands.iter().map(|c| c.rate).collect();
    // Over the ring candidates (tiles have no rate).
    let cv = rate_cv(&rates.iter().copied().filter(|r| r.is_finite()).collect::<Vec<_>>());
    // Eq. 6 on each ring.
    let mut eligible = vec![true; cands.len()];
    for i in 0..cands.len() {
        if cands[i].ring == usize::MAX {
            cands[i].reason = "tile".into();
            continue;
        }
        let (ring, k) = (cands[i].ring, cands[i].k);
        let at = |kk: usize| rates[ring * n + kk];
        let c = consensus(at((k + n - 1) % n), rates[i], at((k + 1) % n));
        cands[i].consensus = c;
        let ok = c.is_some_and(|c| c >= p.consensus_min as f64 && c <= p.consensus_max as f64);
        eligible[i] = ok;
        cands[i].reason = match c {
            Some(c) if ok => format!("consensus {c:.3} in [{}, {}]", p.consensus_min, p.consensus_max),
            Some(c) => format!("consensus {c:.3} outside [{}, {}]", p.consensus_min, p.consensus_max),
            None => "consensus infinite (equal to the next view, not the previous)".into(),
        };
    }
    let rings: Vec<usize> = (0..cands.len()).filter(|&i| cands[i].ring != usize::MAX).collect();
    if !rings.iter().any(|&i| eligible[i]) {
        // Every ring view failed the filter (constant rates): the filter says nothing.
        for &i in &rings {
            eligible[i] = true;
        }
    }
    let score = |i: usize| match p.first_view {
        FirstView::Rate => rates[i],
        FirstView::Structure => cands[i].structure_voxels as f64,
    };
    // View 0 comes from the first ring (the lowest elevation by default): the user annotates
    // it, and steeper views hide the piers under the deck.
    let first_ring: Vec<usize> = rings.iter().copied().filter(|&i| cands[i].ring == 0).collect();
    let pool: Vec<usize> = if first_ring.iter().any(|&i| eligible[i]) { first_ring.into_iter().filter(|&i| eligible[i]).collect() } else { first_ring };
    let first = pool.iter().copied().max_by(|&a, &b| score(a).total_cmp(&score(b)).then(b.cmp(&a))).expect("at least one ring candidate");
    let total: f64 = weight.iter().map(|&w| w as f64).sum::<f64>().max(1.0);
    // Per voxel, the chosen views' sightings added up, in full sightings.
    let mut cover = vec![0f32; weight.len()];
    let mut chosen = Vec::new();
    let add = |i: usize, cover: &mut Vec<f32>, chosen: &mut Vec<usize>| {
        for (c, &s) in cover.iter_mut().zip(&seen[i]) {
            *c += full_sightings(s);
        }
        chosen.push(i);
    };
    add(first, &mut cover, &mut chosen);
    cands[first].reason = format!("view 0 ({:?} rule among the ring views); {}", p.first_view, cands[first].reason).to_lowercase();
    while chosen.len() < p.max_views {
        let gains: Vec<f64> = (0..cands.len()).map(|i| if eligible[i] && !chosen.contains(&i) { gain(&seen[i], &cover, weight) } else { -1.0 }).collect();
        let best = (0..cands.len()).max_by(|&a, &b| gains[a].total_cmp(&gains[b]).then(b.cmp(&a))).expect("candidates");
        if gains[best] < p.coverage_min_gain as f64 * total {
            break;
        }
        cands[best].reason = format!("coverage gain {:.4} of the structure's points; {}", gains[best] / total, cands[best].reason);
        add(best, &mut cover, &mut chosen);
    }
    for &i in &chosen {
        cands[i].selected = true;
    }
    // Tour from view 0: next, the unvisited view whose viewing direction is closest.
    let dir = |i: usize| (cands[i].camera.position - cands[i].camera.target).normalize_or_zero();
    let mut order = vec![chosen[0]];
    let mut left: Vec<usize> = chosen[1..].to_vec();
    while !left.is_empty() {
        let last = dir(*order.last().expect("view 0"));
        let (k, _) = left.iter().enumerate().max_by(|a, b| last.dot(dir(*a.1)).total_cmp(&last.dot(dir(*b.1))).then(b.1.cmp(a.1))).expect("left");
        order.push(left.remove(k));
    }
    Selection { order, rule: SelectionRule::Coverage, rate_cv: cv, fallback: false }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> Camera {
        Camera { position: Vec3::new(0.0, -30.0, 10.0), target: Vec3::new(20.0, 0.0, 0.0), up: Vec3::Z, fov_deg: 60.0, width: 400, height: 300 }
    }

    #[test]
    fn tight_framing_fills_the_image_with_the_margin() {
        // A small structure off the image centre.
        let pts: Vec<Vec3> = (0..=10).flat_map(|i| (0..=4).map(move |k| Vec3::new(i as f32, 0.0, k as f32))).collect();
        let cam = frame_tightly(&camera(), &pts);
        assert!(cam.fov_deg < 30.0 && cam.fov_deg > MIN_FOV_DEG, "fov {}", cam.fov_deg);
        let (mut lo, mut hi) = ([f32::MAX; 2], [f32::MIN; 2]);
        for &p in &pts {
            let (u, v, _) = cam.project(p).expect("in front");
            lo = [lo[0].min(u), lo[1].min(v)];
            hi = [hi[0].max(u), hi[1].max(v)];
        }
        // Centred, inside, and the limiting axis spans the image up to the margin.
        assert!(lo[0] >= 0.0 && lo[1] >= 0.0 && hi[0] <= 400.0 && hi[1] <= 300.0, "{lo:?} {hi:?}");
        assert!(((lo[0] + hi[0]) * 0.5 - 200.0).abs() < 4.0 && ((lo[1] + hi[1]) * 0.5 - 150.0).abs() < 4.0, "{lo:?} {hi:?}");
        let fill = ((hi[0] - lo[0]) / 400.0).max((hi[1] - lo[1]) / 300.0);
        assert!(fill > 0.9 && fill <= 1.0, "fill {fill}");
        // Nothing in front: unchanged.
        assert_eq!(frame_tightly(&camera(), &[Vec3::new(0.0, -60.0, 10.0)]), camera());
    }

    fn frame(len: f32) -> BridgeFrame {
        BridgeFrame {
            center: Vec3::ZERO,
            up: Vec3::Z,
            axis: Vec3::X,
            across: Vec3::Y,
            box_lo: Vec3::new(-len / 2.0, -6.0, 0.0),
            box_hi: Vec3::new(len / 2.0, 6.0, 12.0),
            height_range: (0.0, 12.0),
        }
    }

    #[test]
    fn long_bridges_get_tiles_on_both_sides_and_short_ones_none() {
        let p = ViewParams::default();
        assert!(tile_candidates(&frame(50.0), &p, 40.0, 0).is_empty());
        let t = tile_candidates(&frame(400.0), &p, 40.0, 60);
        // 10 stretches x 2 sides x 2 elevations, but at most max_tiles stretches.
        assert_eq!(t.len(), p.max_tiles * 2 * p.tile_elevations_deg.len());
        assert_eq!(t[0].index, 60);
        for c in &t {
            let [a, b] = c.tile.expect("a tile");
            assert!((b - a - 50.0).abs() < 1e-3, "8 tiles of 50 m: {a}..{b}");
            // The camera looks at its stretch from the side, closer than the bridge is long.
            let along = (c.camera.target - frame(400.0).center).dot(Vec3::X);
            assert!(along > a && along < b && c.camera.position.y.abs() < 200.0, "{c:?}");
        }
    }

    fn cand(index: usize, ring: usize, k: usize, rate: f64, azimuth: f32) -> Candidate {
        let (s, c) = azimuth.to_radians().sin_cos();
        let camera = Camera { position: Vec3::new(100.0 * c, 100.0 * s, 30.0), target: Vec3::ZERO, up: Vec3::Z, fov_deg: 60.0, width: 64, height: 48 };
        Candidate { rate, ..Candidate::new(index, ring, k, azimuth, 20.0, camera, None) }
    }

    #[test]
    fn greedy_selection_adds_complementary_views_and_stops_when_nothing_is_gained() {
        // 4 candidates on one ring over 6 voxels of 10 points each: 0 sees {0,1,2}, 1 the
        // same, 2 sees {3,4}, 3 sees {5}. The ground voxel 5 weighs nothing.
        let p = ViewParams { candidates: 4, coverage_min_gain: 0.1, max_views: 4, ..ViewParams::default() };
        let mut cands: Vec<Candidate> = (0..4).map(|k| cand(k, 0, k, 0.3 + 0.01 * k as f64, 90.0 * k as f32)).collect();
        cands[0].structure_voxels = 3;
        let seen =
            [[1, 1, 1, 0, 0, 0], [1, 1, 1, 0, 0, 0], [0, 0, 0, 1, 1, 0], [0, 0, 0, 0, 0, 1]].map(|r| r.iter().map(|&x| x * 255).collect::<Vec<u8>>()).to_vec();
        let weight = [10, 10, 10, 10, 10, 0];
        let s = select_coverage(&mut cands, &seen, &weight, &p);
        assert_eq!(s.rule, SelectionRule::Coverage);
        // View 0 by structure; then 2 (first sightings, 20 of 50 points), then 1 (second
        // sightings, 15 of 50 = 0.3 > 0.1); 3 adds nothing.
        assert_eq!(s.order[0], 0);
        let mut chosen = s.order.clone();
        chosen.sort();
        assert_eq!(chosen, vec![0, 1, 2]);
        assert!(!cands[3].selected && cands[2].reason.contains("coverage gain 0.4"), "{}", cands[2].reason);
        // The tour: 1 (90°) is the nearest direction to 0 (0°), then 2 (180°).
        assert_eq!(s.order, vec![0, 1, 2]);
        // A tighter budget stops earlier.
        let mut c2: Vec<Candidate> = (0..4).map(|k| cand(k, 0, k, 0.3 + 0.01 * k as f64, 90.0 * k as f32)).collect();
        c2[0].structure_voxels = 3;
        assert_eq!(select_coverage(&mut c2, &seen, &weight, &ViewParams { max_views: 2, ..p.clone() }).order.len(), 2);
    }

    #[test]
    fn a_sighting_is_worth_less_the_coarser_the_view_resolves_it() {
        // Points along x at depth 10, 20 and 40 m in front of a camera looking down +x: the
        // camera's focal is 200 px (400 px wide, 90°), so a pixel spans z / 200 m.
        let pts = [Vec3::new(10.0, 0.0, 0.0), Vec3::new(20.0, 0.0, 0.0), Vec3::new(40.0, 0.0, 0.0), Vec3::new(10.0, 0.0, 100.0)];
        let grid = VoxelGrid::build(&pts, 0.5);
        let cam = Camera { position: Vec3::ZERO, target: Vec3::X, up: Vec3::Z, fov_deg: 90.0, width: 400, height: 300 };
        let worth = |q: Vec3| {
            let seen = in_view(&grid, &cam, &vec![true; grid.len()], 0.1);
            seen[(0..grid.len()).find(|&v| grid.center(v).distance(q) < 0.5).expect("voxel")]
        };
        // 0.1 m per pixel resolves up to 20 m (20 / 200) in full, 40 m at half (the voxels'
        // centres lie up to a quarter metre behind the points), and the point above the image
        // not at all.
        assert_eq!((worth(pts[0]), worth(pts[3])), (255, 0));
        assert!(worth(pts[1]) >= 250 && (125..=129).contains(&worth(pts[2])), "{} {}", worth(pts[1]), worth(pts[2]));
        // Without a limit every sighting counts in full.
        let all = in_view(&grid, &cam, &vec![true; grid.len()], f32::INFINITY);
        assert_eq!(all.iter().filter(|&&w| w == 255).count(), 3);
    }

    #[test]
    fn close_views_that_resolve_the_bridge_win_over_whole_bridge_views_that_do_not() {
        // Six voxels of 10 points along a bridge. Ring views 0 and 1 each see all six at a
        // quarter of the resolution asked for; tiles 2 and 3 each see one half in full.
        let p = ViewParams { candidates: 2, coverage_min_gain: 0.01, max_views: 3, ..ViewParams::default() };
        let make = || {
            let mut c: Vec<Candidate> = (0..2).map(|k| cand(k, 0, k, 0.3, 180.0 * k as f32)).collect();
            c.extend((0..2).map(|k| Candidate { rate: f64::NAN, ..Candidate::new(2 + k, usize::MAX, k, 0.0, 15.0, camera(), Some([0.0, 1.0])) }));
            c[0].structure_voxels = 6;
            c
        };
        let weight = [10; 6];
        let quarter = [64u8; 6].to_vec();
        let resolved = vec![quarter.clone(), quarter, vec![255, 255, 255, 0, 0, 0], vec![0, 0, 0, 255, 255, 255]];
        let mut cands = make();
        let s = select_coverage(&mut cands, &resolved, &weight, &p);
        // After view 0 the other ring adds a quarter sighting (15 of 60); a tile adds 0.87 of
        // one on its half (26).
        assert_eq!(s.order[0], 0);
        let mut chosen = s.order.clone();
        chosen.sort();
        assert_eq!(chosen, vec![0, 2, 3], "{:?}", cands.iter().map(|c| &c.reason).collect::<Vec<_>>());
        // Counting every sighting in full (the planner without a resolution limit), the
        // second ring is a second sighting of everything (30) and beats a tile (15).
        let full: Vec<Vec<u8>> = resolved.iter().map(|r| r.iter().map(|&w| if w > 0 { 255 } else { 0 }).collect()).collect();
        let mut cands = make();
        let s = select_coverage(&mut cands, &full, &weight, &p);
        assert_eq!(s.order[..2], [0, 1]);
    }

    #[test]
    fn coverage_shares() {
        let c = Coverage::from_counts(&[0, 1, 2, 5]);
        assert_eq!(c, Coverage { none: 0.25, one: 0.25, two_or_more: 0.5 });
    }
}

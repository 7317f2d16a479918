//! Pier columns as vertical prisms: each column's footprint and the height at which the
//! pier ends and its cap begins. A rule of the refinement ([`crate::segment3d::refine`], stage 4).
//!
//! The 2D segmenter sees voxel-scale features, and a pier cap overhangs its column by as
//! little as 10 cm, under the voxel length of a 400k-point scan (17 cm): the cap's lower band
//! is voted pier, or the column's top is voted cap, and a column face that few views saw can
//! be voted `other`. Geometry settles all three:
//!
//! 1. Per connected pier component (cells of `adjacency`) of height H from `lo` to `hi`, its
//!    *core* is the points between `lo + 0.1 H` and `hi − 0.25 H` (away from the foot and
//!    from the disputed top), and below the height where the component stops being a prism:
//!    the first slice (`slice` high) of the band's upper half with more than
//!    `prism_outside` of its points more than `margin` outside the convex hull of the band's
//!    lower half (a deep cap voted pier above its column, as on a hammerhead, would otherwise
//!    put the cap's underside into the footprint, and the column would be left alone). The
//!    core is split into columns by 2D connectivity (cells of
//!    `adjacency`, 8-neighbourhood), and each column's footprint is the convex hull of its
//!    core in the horizontal plane. A scan samples a column's surface, so its points lie on
//!    that hull's boundary (within noise) whatever the column's shape (wall, round or
//!    rectangular), and a face that is missing from the labels is still a hull edge.
//! 2. The pier/cap boundary is found, not voted: above the core, in slices of `slice`
//!    metres, the pier- and cap-labelled points within `reach` of the footprint are counted;
//!    the first slice where at least half of them lie more than `margin` outside the
//!    footprint holds the cap's bottom `z_b`, the height of its lowest point outside (a cap
//!    is wider than its column). It is only
//!    accepted when at least a quarter of the pier/cap points above it are labelled cap, so a
//!    pier with no cap is left alone.
//! 3. Relabelling: every point within `margin` of the footprint's boundary at heights from
//!    the core's bottom up to `z_b` (or `hi` when there is no cap) is pier, whatever it was
//!    voted (deep inside the footprint is not the column's surface: a soffit over it); pier
//!    points near the column at or above `z_b` are cap. Pier points of the component that
//!    lie outside every footprint (ground at the foot, a patch of something else) are
//!    returned for the refinement to re-examine, pier excluded.
//!
//! Limits, by construction: a cap face flush with its column face (no overhang) still gets a
//! boundary from the cap's other sides, but the flush face's points above `z_b` become cap
//! only if they were voted pier, which is right; a column whose footprint is not convex (an
//! L-shaped wall) has its hull fill the re-entrant corner, so a point of another class
//! standing in that corner within the column's height would become pier. A pier component is
//! left alone when one of its footprints is larger than `max_area`, narrower than
//! `min_width` (one face of a wall voted pier: its footprint is a sliver), not free (more
//! than `max_interior` as many points as its core within `clearance` outside it at the
//! core's heights: two faces of an abutment voted pier make a triangle with the rest of
//! the abutment beside it), or has more than
//! `max_interior` of its core points well inside it rather than on its boundary (a column
//! with a patch of an abutment wall beside it voted pier, two columns merged, an L-shaped
//! wall).

use crate::geometry::spatial::cells::{connected_components, neighbours_8};
use crate::geometry::spatial::hash::FastMap;
use crate::labels::Label;

use rayon::prelude::*;

use crate::geometry::hull::Hull;
use crate::geometry::Vec3;
use crate::segment3d::refine::cells::CellIndex;
use crate::segment3d::refine::context::{Context, Proposal, Proposals, PIER, PIER_CAP};
use crate::segment3d::refine::report::RefineReport;

/// Pass `columns`: propose the column rule's relabels. The rule works component by
/// component and each reads the labels the previous ones left (columns side by side share
/// points near their prisms), so it runs on a copy of the labels and proposes the
/// differences, and its outside points for re-examination, pier excluded.
pub fn propose(ctx: &Context, labels: &[Label], props: &mut Proposals, rep: &mut RefineReport) {
    let p = ctx.p;
    let cells = CellIndex::of_class(ctx.points, labels, ctx.adjacency, PIER);
    let comps: Vec<Vec<u32>> = cells.components(PIER).iter().map(|comp| cells.points_of(comp).collect()).collect();
    let settings = ColumnSettings {
        up: ctx.up,
        adjacency: ctx.adjacency,
        margin: p.column_margin,
        slice: p.column_slice.unwrap_or(0.5 * ctx.voxel),
        reach: p.column_reach,
        max_area: p.column_max_area,
        max_interior: p.column_max_interior,
        min_width: p.column_min_width,
        clearance: p.column_clearance,
        min_height: p.pier_min_height,
        prism_outside: p.column_prism_outside,
    };
    let mut after = labels.to_vec();
    let (r, outside) = apply(ctx.points, &mut after, &comps, &settings);
    rep.column_to_pier = r.to_pier;
    rep.column_to_cap = r.to_cap;
    rep.column_outside = outside.len();
    for (i, (&a, &b)) in after.iter().zip(labels).enumerate() {
        if a != b {
            props.claim(i as u32, Proposal::Set(a));
        }
    }
    for i in outside {
        props.claim(i, Proposal::Reexamine { own: false });
    }
}

/// The top of the core band `core_lo..core_hi` of a component's points (horizontal position,
/// height): the convex hull of the band's lower half is the column's footprint (the column
/// is a prism), and the band ends at the bottom of the first slice (`slice` high) of its upper
/// half with at least 10 points of which more than `share` lie more than `margin` outside
/// that footprint; `core_hi` when none does (a prism all the way).
fn prism_top(pts: &[([f32; 2], f32)], core_lo: f32, core_hi: f32, s: &ColumnSettings, share: f32) -> f32 {
    let mid = 0.5 * (core_lo + core_hi);
    let lower: Vec<[f32; 2]> = pts.iter().filter(|(_, h)| *h >= core_lo && *h < mid).map(|(f, _)| *f).collect();
    let Some(hull) = Hull::of(&lower) else { return core_hi };
    let n = ((core_hi - mid) / s.slice).ceil().max(1.0) as usize;
    let (mut count, mut outside) = (vec![0usize; n], vec![0usize; n]);
    for &(f, h) in pts {
        if h >= mid && h <= core_hi {
            let k = (((h - mid) / s.slice) as usize).min(n - 1);
            count[k] += 1;
            outside[k] += (hull.distance(f) > s.margin) as usize;
        }
    }
    (0..n).find(|&k| count[k] >= 10 && outside[k] as f32 > share * count[k] as f32).map_or(core_hi, |k| mid + k as f32 * s.slice)
}

/// Settings of the column rule (fields of [`crate::segment3d::refine::RefineParams`]).
#[derive(Clone, Copy, Debug)]
pub struct ColumnSettings {
    /// Up, unit.
    pub up: Vec3,
    /// Cell size for connectivity, metres.
    pub adjacency: f32,
    /// Tolerance around a footprint, metres.
    pub margin: f32,
    /// Slice thickness for the boundary search, metres.
    pub slice: f32,
    /// Horizontal reach of the boundary search around a footprint, metres.
    pub reach: f32,
    /// Largest footprint treated as a column, square metres.
    pub max_area: f32,
    /// Largest share of a column's core points deeper than 2 margins inside its footprint.
    pub max_interior: f32,
    /// Narrowest footprint treated as a column, metres.
    pub min_width: f32,
    /// Free space around a column, metres: at the core's heights, at most `max_interior`
    /// as many points as the core has may lie between `margin` and this outside it.
    pub clearance: f32,
    /// Shortest pier component considered, metres.
    pub min_height: f32,
    /// The core ends at the first slice of its upper half with more than this share of its
    /// points outside the lower half's footprint (`None`: the fixed band only).
    pub prism_outside: Option<f32>,
}

/// What the rule found and changed.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ColumnReport {
    /// Columns analysed.
    pub columns: usize,
    /// Of those, with a cap bottom found.
    pub with_cap: usize,
    /// Points set to pier.
    pub to_pier: usize,
    /// Points set to pier cap.
    pub to_cap: usize,
}

/// Apply the column rule to `labels` in place; `components` are the pier components (point
/// indices), as the refinement's component stage finds them. Returns what changed, and the
/// pier points of analysed components that lie outside every footprint of their component
/// (ground at a column's foot, a patch of something else), for the caller to re-examine.
pub fn apply(points: &[Vec3], labels: &mut [Label], components: &[Vec<u32>], s: &ColumnSettings) -> (ColumnReport, Vec<u32>) {
    let (pier, cap) = (PIER, PIER_CAP);
    let (e1, e2) = crate::geometry::basis(s.up);
    let flat = |q: Vec3| [q.dot(e1), q.dot(e2)];
    let mut rep = ColumnReport::default();
    let mut outside = Vec::new();
    for comp in components {
        let (lo, hi) = comp.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &i| {
            let h = points[i as usize].dot(s.up);
            (lo.min(h), hi.max(h))
        });
        let height = hi - lo;
        if height < s.min_height {
            continue;
        }
        let (core_lo, core_hi) = (lo + 0.1 * height, hi - 0.25 * height);
        let core_hi = match s.prism_outside {
            Some(share) => {
                let pts: Vec<([f32; 2], f32)> = comp.iter().map(|&i| points[i as usize]).map(|q| (flat(q), q.dot(s.up))).collect();
                prism_top(&pts, core_lo, core_hi, s, share)
            }
            None => core_hi,
        };
        let core: Vec<[f32; 2]> = comp
            .iter()
            .map(|&i| points[i as usize])
            .filter(|q| {
                let h = q.dot(s.up);
                h >= core_lo && h <= core_hi
            })
            .map(flat)
            .collect();
        let clusters = clusters_2d(&core, s.adjacency);
        let hulls: Vec<(Hull, usize)> = clusters.iter().filter_map(|c| Hull::of(c).map(|h| (h, c.len()))).collect();
        // Not a column: too large, too thin (a patch of a wall voted pier: its hull is a
        // sliver along the wall, and the rest of the wall would follow), or points inside the
        // footprint rather than on its boundary (a column and a patch of a wall beside it,
        // two columns merged, a concave shape).
        let clean = |(h, c): (&Hull, &Vec<[f32; 2]>)| {
            h.area() <= s.max_area
                && h.width() >= s.min_width
                && c.iter().filter(|&&q| h.distance(q) < -2.0 * s.margin).count() as f32 <= s.max_interior * c.len() as f32
        };
        if hulls.is_empty() || hulls.len() != clusters.len() || !hulls.iter().map(|h| &h.0).zip(&clusters).all(clean) {
            continue;
        }
        // Every point near each column's prism, with its height and distance outside the
        // footprint.
        let top = hi + 2.0 * height.min(3.0);
        let nears: Vec<Vec<(u32, f32, f32)>> = hulls
            .iter()
            .map(|(hull, _)| {
                // The footprint's box grown by the reach rejects most points cheaply.
                let (lo2, hi2) = hull.bounds();
                let (lo2, hi2) = ([lo2[0] - s.reach, lo2[1] - s.reach], [hi2[0] + s.reach, hi2[1] + s.reach]);
                points
                    .par_iter()
                    .enumerate()
                    .filter_map(|(i, &q)| {
                        let h = q.dot(s.up);
                        if h < core_lo || h > top {
                            return None;
                        }
                        let f = flat(q);
                        if f[0] < lo2[0] || f[1] < lo2[1] || f[0] > hi2[0] || f[1] > hi2[1] {
                            return None;
                        }
                        let d = hull.distance(f);
                        (d <= s.reach).then_some((i as u32, h, d))
                    })
                    .collect()
            })
            .collect();
        // A column stands free: at the core's heights, little lies just outside its footprint.
        // A patch of a wall voted pier has the rest of the wall there.
        let free = nears.iter().zip(&hulls).all(|(near, (_, n))| {
            let beside = near.iter().filter(|&&(_, h, d)| h <= core_hi && d > s.margin && d <= s.clearance).count();
            beside as f32 <= s.max_interior * *n as f32
        });
        if !free {
            continue;
        }
        for ((_, n), near) in hulls.iter().zip(&nears) {
            if *n < 20 {
                continue;
            }
            rep.columns += 1;
            let z_b = cap_bottom(near, labels, core_hi, s);
            if z_b.is_some() {
                rep.with_cap += 1;
            }
            let upper = z_b.unwrap_or(hi);
            for &(i, h, d) in near {
                let l = &mut labels[i as usize];
                if h < upper && d.abs() <= s.margin {
                    if *l != pier {
                        *l = pier;
                        rep.to_pier += 1;
                    }
                } else if z_b.is_some() && h >= upper && *l == pier {
                    *l = cap;
                    rep.to_cap += 1;
                }
            }
        }
        if rep.columns > 0 {
            outside.extend(
                comp.iter().copied().filter(|&i| labels[i as usize] == pier && hulls.iter().all(|h| h.0.distance(flat(points[i as usize])) > s.margin)),
            );
        }
    }
    (rep, outside)
}

/// The height where the cap begins above a column: see the module documentation.
fn cap_bottom(near: &[(u32, f32, f32)], labels: &[Label], from: f32, s: &ColumnSettings) -> Option<f32> {
    let (pier, cap) = (PIER, PIER_CAP);
    let mut slices: FastMap<i64, (usize, usize)> = FastMap::default();
    for &(i, h, d) in near {
        let l = labels[i as usize];
        if h >= from && (l == pier || l == cap) {
            let e = slices.entry(((h - from) / s.slice).floor() as i64).or_default();
            e.0 += 1;
            e.1 += (d > s.margin) as usize;
        }
    }
    let mut keys: Vec<i64> = slices.keys().copied().collect();
    keys.sort_unstable();
    let k = keys.into_iter().find(|k| {
        let (n, out) = slices[k];
        n >= 8 && 2 * out >= n
    })?;
    // The lowest point outside the footprint in that slice, so the boundary is not rounded
    // down to the slice grid.
    let z_b = near
        .iter()
        .filter(|&&(i, h, d)| {
            let l = labels[i as usize];
            h >= from && (l == pier || l == cap) && d > s.margin && ((h - from) / s.slice).floor() as i64 == k
        })
        .map(|e| e.1)
        .fold(f32::INFINITY, f32::min);
    let (mut n, mut caps) = (0usize, 0usize);
    for &(i, h, _) in near {
        let l = labels[i as usize];
        if h >= z_b && (l == pier || l == cap) {
            n += 1;
            caps += (l == cap) as usize;
        }
    }
    (4 * caps >= n).then_some(z_b)
}

/// Connected groups of 2D points over cells of `cell` (8-neighbourhood), in a deterministic
/// order.
fn clusters_2d(pts: &[[f32; 2]], cell: f32) -> Vec<Vec<[f32; 2]>> {
    let key = |p: [f32; 2]| ((p[0] / cell).floor() as i64, (p[1] / cell).floor() as i64);
    let mut cells: FastMap<(i64, i64), Vec<usize>> = FastMap::default();
    for (i, &p) in pts.iter().enumerate() {
        cells.entry(key(p)).or_default().push(i);
    }
    let keys: Vec<(i64, i64)> = cells.keys().copied().collect();
    connected_components(&keys, neighbours_8).into_iter().map(|comp| comp.iter().flat_map(|k| cells[k].iter().map(|&i| pts[i])).collect()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::labels::OTHER;

    /// A wall pier (2 x 0.8 m, 5 m tall) under a cap (3 x 1.0 m, 1 m tall) as surface
    /// samples; returns points and ground truth.
    fn pier_and_cap() -> (Vec<Vec3>, Vec<Label>) {
        column_under_cap(5.0, 6.0)
    }

    /// A 2 x 0.8 m column from 0 to `top` under a 3 x 1 m cap from `top` to `cap_top`, 4 cm
    /// sampling, the cap's overhanging bottom face included.
    fn column_under_cap(top: f32, cap_top: f32) -> (Vec<Vec3>, Vec<Label>) {
        let mut pts = Vec::new();
        let mut lab = Vec::new();
        let mut boxes = |hx: f32, hy: f32, z0: f32, z1: f32, class: Label, bottom: bool| {
            let step = 0.04;
            let mut z = z0;
            while z <= z1 {
                let mut t = -hx;
                while t <= hx {
                    for y in [-hy, hy] {
                        pts.push(Vec3::new(t, y, z));
                        lab.push(class);
                    }
                    t += step;
                }
                let mut t = -hy;
                while t <= hy {
                    for x in [-hx, hx] {
                        pts.push(Vec3::new(x, t, z));
                        lab.push(class);
                    }
                    t += step;
                }
                z += step;
            }
            if bottom {
                let mut x = -hx;
                while x <= hx {
                    let mut y = -hy;
                    while y <= hy {
                        if x.abs() > 1.0 + 0.02 || y.abs() > 0.4 + 0.02 {
                            pts.push(Vec3::new(x, y, z0));
                            lab.push(class);
                        }
                        y += step;
                    }
                    x += step;
                }
            }
        };
        boxes(1.0, 0.4, 0.0, top, PIER, false);
        boxes(1.5, 0.5, top, cap_top, PIER_CAP, true);
        (pts, lab)
    }

    fn settings() -> ColumnSettings {
        ColumnSettings {
            up: Vec3::Z,
            adjacency: 0.3,
            margin: 0.05,
            slice: 0.1,
            reach: 1.0,
            max_area: 60.0,
            max_interior: 0.1,
            min_width: 0.2,
            clearance: 0.5,
            min_height: 1.5,
            prism_outside: Some(0.25),
        }
    }

    fn pier_components(labels: &[Label]) -> Vec<Vec<u32>> {
        vec![(0..labels.len() as u32).filter(|&i| labels[i as usize] == PIER).collect()]
    }

    #[test]
    fn a_deep_cap_voted_pier_far_above_its_column_goes_back_to_the_cap() {
        // A hammerhead-like cap 2 m deep on a 4 m column, its lower 1.4 m voted pier: the
        // pier component reaches 5.4 m, so the fixed core band (up to hi - 0.25 H = 4.05 m)
        // takes in the cap's bottom face and no cap bottom is found above it.
        let (pts, truth) = column_under_cap(4.0, 6.0);
        let mut lab: Vec<Label> = truth.iter().zip(&pts).map(|(&l, q)| if l == PIER_CAP && q.z < 5.4 { PIER } else { l }).collect();
        let wrong = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        let comps = pier_components(&lab);
        let fixed_band = ColumnSettings { prism_outside: None, ..settings() };
        let mut by_band = lab.clone();
        let (rep, _) = apply(&pts, &mut by_band, &comps, &fixed_band);
        let left = by_band.iter().zip(&truth).filter(|(a, b)| a != b).count();
        assert!(rep.with_cap == 0 && left * 2 > wrong, "the fixed band's footprint holds the cap's underside: {left} of {wrong} wrong, {rep:?}");
        let (rep, _) = apply(&pts, &mut lab, &comps, &settings());
        assert_eq!((rep.columns, rep.with_cap), (1, 1), "{rep:?}");
        let left = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        assert!(left * 20 < wrong, "{left} of {wrong} still wrong: {rep:?}");
    }

    #[test]
    fn a_cap_band_voted_pier_goes_back_to_the_cap() {
        let (pts, truth) = pier_and_cap();
        // Votes: the lower 0.4 m of the cap is pier.
        let mut lab: Vec<Label> = truth.iter().zip(&pts).map(|(&l, q)| if l == PIER_CAP && q.z < 5.4 { PIER } else { l }).collect();
        let wrong = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        assert!(wrong > 300);
        let comps = pier_components(&lab);
        let (rep, _) = apply(&pts, &mut lab, &comps, &settings());
        assert_eq!((rep.columns, rep.with_cap), (1, 1), "{rep:?}");
        let left = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        assert!(left * 20 < wrong, "{left} of {wrong} still wrong: {rep:?}");
    }

    #[test]
    fn a_column_top_voted_cap_and_a_face_voted_other_go_back_to_the_pier() {
        let (pts, truth) = pier_and_cap();
        let mut lab: Vec<Label> = truth
            .iter()
            .zip(&pts)
            .map(|(&l, q)| match l {
                l if l == PIER && q.z > 4.6 => PIER_CAP,
                l if l == PIER && q.y < -0.39 && q.z > 1.0 && q.z < 4.0 => OTHER,
                l => l,
            })
            .collect();
        let wrong = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        let comps = pier_components(&lab);
        let (rep, _) = apply(&pts, &mut lab, &comps, &settings());
        let left = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        assert!(left * 20 < wrong, "{left} of {wrong} still wrong: {rep:?}");
    }

    #[test]
    fn a_pier_without_a_cap_keeps_its_top() {
        let (pts, truth) = pier_and_cap();
        let keep: Vec<usize> = (0..pts.len()).filter(|&i| truth[i] == PIER).collect();
        let pts: Vec<Vec3> = keep.iter().map(|&i| pts[i]).collect();
        let mut lab: Vec<Label> = keep.iter().map(|&i| truth[i]).collect();
        let comps = pier_components(&lab);
        let (rep, _) = apply(&pts, &mut lab, &comps, &settings());
        assert_eq!(rep.with_cap, 0);
        assert!(lab.iter().all(|&l| l == PIER), "{rep:?}");
    }

    #[test]
    fn a_tapered_column_is_left_alone() {
        // Valid but unusual: a battered pier, its half-widths shrinking from 0.8 x 0.6 m at the
        // foot to 0.5 x 0.35 m at 8 m, under a cap. Its points are not on one prism's
        // boundary (the core's hull is the foot's footprint and the upper core lies inside
        // it), so the rule's assumption fails and it must change nothing.
        let mut pts = Vec::new();
        let mut truth = Vec::new();
        let step = 0.04;
        let mut z = 0.0f32;
        while z <= 8.0 {
            let f = z / 8.0;
            let (hx, hy) = (0.8 - 0.3 * f, 0.6 - 0.25 * f);
            let mut t = -1.0f32;
            while t <= 1.0 {
                for q in [Vec3::new(t * hx, -hy, z), Vec3::new(t * hx, hy, z), Vec3::new(-hx, t * hy, z), Vec3::new(hx, t * hy, z)] {
                    pts.push(q);
                    truth.push(PIER);
                }
                t += step / hx.max(hy);
            }
            z += step;
        }
        let (pier_cap, _) = pier_and_cap();
        for q in pier_cap.iter().filter(|q| q.z >= 5.0) {
            pts.push(*q + Vec3::Z * 3.04);
            truth.push(PIER_CAP);
        }
        let mut lab = truth.clone();
        let comps = pier_components(&lab);
        let (rep, outside) = apply(&pts, &mut lab, &comps, &settings());
        assert_eq!((rep.columns, outside.len()), (0, 0), "{rep:?}");
        assert_eq!(lab, truth);
    }
}

//! The planes of each planar class (repeated RANSAC, [`extract_planes`]) and what the plane
//! passes read from them ([`PlaneModel`]): the deck top (the road surface), the deck's
//! bottoms (girder undersides, a slab's soffit), the pier caps' bottoms, and the deck's
//! footprint. Built once, from the labels the outlier stage left, before the plane passes.

use crate::geometry::spatial::hash::{FastMap, FastSet};
use crate::labels::Label;

use crate::geometry::spatial::cells::{connected_components, neighbours_26};
use crate::geometry::{Rng, Vec3};
use crate::segment3d::refine::context::{Context, DECK, PARAPET, PIER_CAP, PLANAR};
use crate::segment3d::refine::params::RefineParams;
use crate::segment3d::refine::road::{self, RoadProfile};

pub use crate::segment3d::refine::plane::{dilated, height_at, near_cells, Footprint, Plane};

/// The road: the deck-top plane and, where the road is not that plane, its profile.
struct Road<'a> {
    top: Option<&'a Plane>,
    profile: Option<&'a RoadProfile>,
    grid: Footprint,
    up: Vec3,
}

impl Road<'_> {
    /// The road's height over `q`.
    fn at(&self, q: Vec3) -> Option<f32> {
        self.top.map(|t| height_at(t, q, self.up) + self.profile.map_or(0.0, |p| p.at(q)))
    }

    /// The road's mean height over the footprint of plane `pl` (the top's mean height for a
    /// plane without cells). Over the plane's own cells, not the top's mean: on a grade the
    /// top is tilted, and its mean height is the road's at mid-bridge only (tuning beam 46, a
    /// 4 % grade: a soffit 0.83 m below the road near one end was 3.2 m below the top's mean,
    /// taken for the deck's bottom under the caps, and the caps above it were re-examined).
    fn over(&self, pl: &Plane) -> Option<f32> {
        let t = self.top?;
        if pl.cells.is_empty() {
            return Some(t.height);
        }
        Some(pl.cells.iter().map(|&c| self.at(self.grid.centre(c)).unwrap_or(t.height)).sum::<f32>() / pl.cells.len() as f32)
    }

    /// The height over `q` of the bottom `b` taken as a surface parallel to the road through
    /// the bottom's mean height (without a road, that mean height): a girder's underside is a
    /// narrow strip, and its own fit's tilt across the strip, extrapolated a metre aside, is
    /// off by centimetres.
    fn parallel_at(&self, b: &Plane, depth: Option<f32>, q: Vec3) -> f32 {
        match (self.at(q), depth) {
            (Some(h), Some(d)) => h - d,
            _ => b.height,
        }
    }
}

/// The planes of the planar classes and the relations the plane passes use.
pub struct PlaneModel {
    /// Planes per class id (classes with at least 3 points).
    pub planes: FastMap<Label, Vec<Plane>>,
    /// (class, planes found), in [`PLANAR`] order, for the report.
    pub counts: Vec<(Label, usize)>,
    /// The deck top: the highest near-horizontal deck plane holding at least `deck_top_share`
    /// of the deck's sample, or, where that one leaves a flat surface of the deck above it, a
    /// higher horizontal deck plane that does not ([`crate::segment3d::refine::road::higher_top`]).
    pub top: Option<Plane>,
    /// The road's profile where the road is not the top plane (`refine.road_profile`,
    /// [`RoadProfile`]).
    pub profile: Option<RoadProfile>,
    /// Horizontal pier-cap planes with most of the cap's points above them.
    pub cap_bottoms: Vec<Plane>,
    /// The deck's bottoms (see [`PlaneModel::build`]) and each one's depth below the road.
    deck_bottoms: Vec<(Plane, Option<f32>)>,
    /// Footprint cell -> the bottoms whose cells are within one cell of it.
    bottoms_near: FastMap<(i64, i64), Vec<usize>>,
    /// Per parapet plane (as in `planes`): horizontal at the road's height over it.
    road_level_parapet: Vec<bool>,
    /// Footprint cells holding a deck point.
    deck_cells: FastSet<(i64, i64)>,
    /// The footprint grid.
    pub grid: Footprint,
    /// Height tolerance around the road for the deck-top pass, metres: `ctx.tol` (a voxel),
    /// or less where the road model is better than that: four robust standard deviations of
    /// the deck's heights about the road (its points within the RANSAC inlier distance), at
    /// least `refine.road_tol_floor`. On long bridges a voxel is a metre and a parapet (about
    /// 1 m high) would lie within "a voxel of the road" nearly whole, and a kerb's top
    /// (0.1-0.25 m) within any tolerance of decimetres; a tolerance below the road model's own
    /// accuracy would take road for something standing on it, so where the deck's heights
    /// spread about the road (a crown or a crossfall the plane does not follow, a rough or
    /// noisy surface, a poor fit) the tolerance grows with the spread, back to the voxel.
    pub road_tol: f32,
    up: Vec3,
}

/// Four robust standard deviations (1.4826 x the median absolute deviation) of `dh`.
fn robust_spread(mut dh: Vec<f32>) -> Option<f32> {
    if dh.len() < 30 {
        return None;
    }
    let mid = dh.len() / 2;
    let med = *dh.select_nth_unstable_by(mid, f32::total_cmp).1;
    let mut dev: Vec<f32> = dh.iter().map(|x| (x - med).abs()).collect();
    let mad = *dev.select_nth_unstable_by(mid, f32::total_cmp).1;
    Some(4.0 * 1.4826 * mad)
}

impl PlaneModel {
    /// Extract the planes of every planar class and derive the deck top, the deck's bottoms
    /// and the caps' bottoms from `labels`.
    ///
    /// The deck's bottom: horizontal deck planes more than `tol` below the road with more
    /// than 10 times as many of the deck's points over their footprint above them as below,
    /// and no such plane lower beside them: the girders' undersides (one plane per girder),
    /// or a slab's soffit. The deck ends there and whatever carries it begins. A bottom's
    /// height is taken as a plane parallel to the deck top through the bottom's mean height:
    /// a girder's underside is a narrow strip, and its own fit's tilt across the strip,
    /// extrapolated a metre aside, is off by centimetres. (Bottoms need a deck top.)
    pub fn build(ctx: &Context, labels: &[Label]) -> PlaneModel {
        let (points, up, p) = (ctx.points, ctx.up, ctx.p);
        let grid = Footprint::new(up, p.footprint_cell);
        let mut planes: FastMap<Label, Vec<Plane>> = FastMap::default();
        let mut counts = Vec::new();
        let mut class_size = [0usize; 256];
        for &l in labels {
            class_size[l.index()] += 1;
        }
        for &c in &PLANAR {
            if class_size[c.index()] < 3 {
                continue;
            }
            let idx = crate::segment3d::refine::context::class_points(labels, c);
            let found = extract_planes(points, &idx, up, ctx.inlier, p, c.id() as u64);
            counts.push((c, found.len()));
            planes.insert(c, found);
        }
        let deck_cells: FastSet<(i64, i64)> = labels.iter().enumerate().filter(|(_, &l)| l == DECK).map(|(i, _)| grid.key(points[i])).collect();
        let deck_planes = planes.get(&DECK).map(|v| v.as_slice()).unwrap_or(&[]);
        let sample_n = class_size[DECK.index()].min(p.plane_sample_points).max(1);
        let horizontal = |pl: &&Plane| pl.n.dot(up).abs() >= ctx.cos_h;
        let top = deck_planes
            .iter()
            .filter(horizontal)
            .filter(|pl| pl.support as f32 >= p.deck_top_share * sample_n as f32)
            .max_by(|a, b| a.height.total_cmp(&b.height));
        // The top must be the deck's top: where it leaves a flat surface of deck above it (a
        // plane through the road and the slab's underside between the girders, 0.3 m below:
        // tuning beam 42, where the road was seen in patches, each under `deck_top_share`), a
        // higher horizontal plane that is the road's takes its place ([`road::higher_top`]).
        // The deck sample and the top's counts about it serve the profile's fit too.
        let top = top.map(|t| {
            let sample = road::deck_sample(labels);
            let about = |pl: &Plane| road::counts_about(ctx, labels, &sample, |q| height_at(pl, q, up));
            let at_top = about(t);
            let higher: Vec<&Plane> = deck_planes.iter().filter(horizontal).filter(|pl| pl.height > t.height).collect();
            if higher.is_empty() || !road::leaves_flat_above(&at_top, sample.len()) {
                return (t, sample, at_top);
            }
            let mut counts: Vec<_> = higher.iter().map(|pl| about(pl)).collect();
            match road::higher_top(&at_top, &counts, sample.len()) {
                Some(k) => (higher[k], sample, counts.swap_remove(k)),
                None => (t, sample, at_top),
            }
        });
        let profile = top.as_ref().filter(|_| p.road_profile).and_then(|(t, sample, at_top)| RoadProfile::fit_with(ctx, labels, t, p.road_bin, sample, at_top));
        let top = top.map(|(t, _, _)| t.clone());
        let road = Road { top: top.as_ref(), profile: profile.as_ref(), grid, up };
        let tol = ctx.tol;
        let cap_bottoms: Vec<Plane> = planes
            .get(&PIER_CAP)
            .map(|v| v.as_slice())
            .unwrap_or(&[])
            .iter()
            .filter(|pl| {
                if pl.n.dot(up).abs() < ctx.cos_h {
                    return false;
                }
                let (mut above, mut below) = (0usize, 0usize);
                for (i, &l) in labels.iter().enumerate().step_by(7) {
                    if l == PIER_CAP && near_cells(&pl.cells, grid.key(points[i])) {
                        let dh = points[i].dot(up) - height_at(pl, points[i], up);
                        if dh > tol {
                            above += 1;
                        } else if dh < -tol {
                            below += 1;
                        }
                    }
                }
                above > 4 * below
            })
            .cloned()
            .collect();
        let depth = |b: &Plane| road.over(b).map(|h| h - b.height);
        let bottom_candidates: Vec<&Plane> = deck_planes
            .iter()
            .filter(|pl| {
                // Horizontal, and below the road by more than the deck-top tolerance (not
                // the road itself). Its own tilt is not used (see `Road::parallel_at`).
                let Some(road_h) = road.over(pl) else { return false };
                if pl.n.dot(up).abs() < ctx.cos_h || pl.height > road_h - tol {
                    return false;
                }
                let near = dilated(&pl.cells);
                let (mut above, mut below) = (0usize, 0usize);
                let d = Some(road_h - pl.height);
                for (i, &l) in labels.iter().enumerate().step_by(7) {
                    if l == DECK && near.contains(&grid.key(points[i])) {
                        let dh = points[i].dot(up) - road.parallel_at(pl, d, points[i]);
                        if dh > p.deck_bottom_tol {
                            above += 1;
                        } else if dh < -p.deck_bottom_tol {
                            below += 1;
                        }
                    }
                }
                above > 10 * below
            })
            .collect();
        let deck_bottoms: Vec<Plane> = bottom_candidates
            .iter()
            .copied()
            .filter(|pl| {
                !deck_planes
                    .iter()
                    .any(|o| o.n.dot(up).abs() >= ctx.cos_h && o.height < pl.height - p.deck_bottom_tol && o.cells.iter().any(|&c| near_cells(&pl.cells, c)))
            })
            .cloned()
            .collect();
        // With `bottom_by_depth`, a bottom's footprint is every cell where the deck has points
        // at its depth below the road: RANSAC's connectivity test keeps one connected piece
        // per plane, and girder undersides at one depth are split by the caps into a strip per
        // girder and span, most of them under the plane's minimum support.
        let mut deck_bottoms: Vec<(Plane, Option<f32>)> = deck_bottoms.into_iter().map(|b| (depth(&b), b)).map(|(d, b)| (b, d)).collect();
        if p.bottom_by_depth && top.is_some() {
            for (b, d) in deck_bottoms.iter_mut() {
                for (i, &l) in labels.iter().enumerate() {
                    if l == DECK && (points[i].dot(up) - road.parallel_at(b, *d, points[i])).abs() <= p.deck_bottom_tol {
                        b.cells.insert(grid.key(points[i]));
                    }
                }
            }
        }
        // One lookup per point instead of nine per point and bottom.
        let mut bottoms_near: FastMap<(i64, i64), Vec<usize>> = FastMap::default();
        for (k, (b, _)) in deck_bottoms.iter().enumerate() {
            for c in dilated(&b.cells) {
                bottoms_near.entry(c).or_default().push(k);
            }
        }
        // The road model's accuracy: the deck's heights about the road, within the inlier band.
        // An explicit `deck_top_tol` is the user's.
        let road_tol = top.as_ref().filter(|_| p.deck_top_tol.is_none()).map_or(ctx.tol, |_| {
            let dh: Vec<f32> = labels
                .iter()
                .enumerate()
                .step_by(3)
                .filter(|(_, &l)| l == DECK)
                .map(|(i, _)| points[i].dot(up) - road.at(points[i]).expect("a top"))
                .filter(|dh| dh.abs() <= ctx.inlier)
                .collect();
            robust_spread(dh).map_or(ctx.tol, |s| s.max(p.road_tol_floor).min(ctx.tol))
        });
        let road_level_parapet = planes
            .get(&PARAPET)
            .map_or(&[][..], |v| v.as_slice())
            .iter()
            .map(|pl| road.over(pl).is_some_and(|road_h| pl.n.dot(up).abs() >= ctx.cos_h && (pl.height - road_h).abs() <= road_tol.min(2.0 * ctx.inlier)))
            .collect();
        PlaneModel { planes, counts, top, profile, cap_bottoms, deck_bottoms, bottoms_near, road_level_parapet, deck_cells, grid, road_tol, up }
    }

    /// Whether the footprint cell of `q` or one of its 8 neighbours holds a deck point.
    pub fn on_deck(&self, q: Vec3) -> bool {
        near_cells(&self.deck_cells, self.grid.key(q))
    }

    /// Whether the scan has any deck point.
    pub fn has_deck(&self) -> bool {
        !self.deck_cells.is_empty()
    }

    fn road(&self) -> Road<'_> {
        Road { top: self.top.as_ref(), profile: self.profile.as_ref(), grid: self.grid, up: self.up }
    }

    /// The road's height over `q`, when there is a deck top (its plane, plus its profile where
    /// it has one).
    pub fn road_at(&self, q: Vec3) -> Option<f32> {
        self.road().at(q)
    }

    /// The lowest deck bottom over `q`'s footprint cell, as a surface parallel to the road.
    pub fn bottom_at(&self, q: Vec3) -> Option<f32> {
        let near = self.bottoms_near.get(&self.grid.key(q))?;
        let road = self.road();
        near.iter().map(|&k| road.parallel_at(&self.deck_bottoms[k].0, self.deck_bottoms[k].1, q)).min_by(|a, b| a.total_cmp(b))
    }

    /// The distance from `q` to the nearest plane of class `l` and that plane's index `k` in
    /// `planes[l]`, when the class has planes.
    pub fn nearest_index(&self, l: Label, q: Vec3) -> Option<(f32, usize)> {
        self.planes.get(&l)?.iter().enumerate().map(|(k, pl)| ((pl.n.dot(q) - pl.d).abs(), k)).min_by(|a, b| a.0.total_cmp(&b.0))
    }

    /// Whether a parapet point `q` lies on a horizontal parapet plane at the road's height
    /// (within the road model's accuracy, [`PlaneModel::road_tol`], at most two inlier
    /// distances): a parapet's horizontal face is its top, never at road level, so such a
    /// point is road or the foot of a kerb face (the deck-top pass tells them apart).
    ///
    /// The tolerance is the road's, not the voxel's: where the voxel is 0.3 m or more (long
    /// bridges, sparse scans), two inlier distances are more than a kerb or a railing's plinth
    /// is high (0.1-0.25 m), and the plinth's top was taken for road voted parapet. Measured on
    /// the tuning set (docs/quality.md, "2026-12-18 (third)"): beam 11 97.59 -> 98.49 (parapet
    /// 92.5 -> 96.1 %), beam 12 97.91 -> 98.44, beam 16 95.54 -> 96.34, cable-stayed 2 93.12 ->
    /// 93.38; no scan lower.
    pub fn on_road_level_parapet_plane(&self, ctx: &Context, q: Vec3) -> bool {
        self.nearest_index(PARAPET, q).is_some_and(|(dist, k)| self.is_road_level(ctx, q, dist, k))
    }

    /// Whether parapet point `q`, at `dist` from its nearest parapet plane,
    /// `planes[PARAPET][k]`, lies on it, the plane is horizontal at the road's height over it
    /// (see [`PlaneModel::on_road_level_parapet_plane`]; decided once per plane in
    /// [`PlaneModel::build`]), and `q` itself is at the road's height, within
    /// [`PlaneModel::road_tol`]. The last test because a plane is unbounded and "on it" is
    /// within an inlier distance, half a voxel: on a long bridge that is half a metre, a
    /// railing plinth's top 0.2 m above the road lay within it of a road-level plane of road
    /// voted parapet, was taken for road and became deck (tuning suspension 4: 270 points).
    pub fn is_road_level(&self, ctx: &Context, q: Vec3, dist: f32, k: usize) -> bool {
        dist <= ctx.inlier && self.road_level_parapet[k] && self.road_at(q).is_some_and(|ht| (ctx.height(q) - ht).abs() <= self.road_tol)
    }
}

/// Repeated RANSAC on a stride subsample of `idx`; each plane refit on its inliers.
///
/// A hypothesis is scored by its inliers, and the best few by the largest connected piece
/// of their inliers (cells of three sample spacings): over a long deck a slightly tilted
/// plane cuts through the road, the slab underside and the soffit and collects many
/// inliers in disjoint strips, while the road itself is one piece (the connectivity test of
/// Schnabel et al.'s efficient RANSAC). Only that piece is taken out before the next plane.
/// With `plane_msac`, hypotheses and pieces are compared by their MSAC scores instead of by
/// their counts (the minimum support is still a count).
pub fn extract_planes(points: &[Vec3], idx: &[u32], up: Vec3, inlier: f32, p: &RefineParams, key: u64) -> Vec<Plane> {
    let grid = Footprint::new(up, p.footprint_cell);
    /// Hypotheses whose connected pieces are compared.
    const FINALISTS: usize = 6;
    let stride = idx.len().div_ceil(p.plane_sample_points).max(1);
    let mut rest: Vec<Vec3> = idx.iter().step_by(stride).map(|&i| points[i as usize]).collect();
    let cell = 3.0 * crate::geometry::spatial::kdtree::estimate_spacing(&rest, 4000).max(inlier);
    let min_support = ((p.plane_min_share * rest.len() as f32).ceil() as usize).max(10);
    let mut rng = Rng::derive(p.seed, key);
    let mut out = Vec::new();
    while out.len() < p.max_planes && rest.len() >= min_support.max(3) {
        let n_pts = rest.len();
        let samples: Vec<(Vec3, Vec3, Vec3)> = (0..p.plane_iterations)
            .map(|_| {
                let a = rest[rng.int(0, n_pts as i64 - 1) as usize];
                let b = rest[rng.int(0, n_pts as i64 - 1) as usize];
                let c = rest[rng.int(0, n_pts as i64 - 1) as usize];
                (a, b, c)
            })
            .collect();
        let planes: Vec<(Vec3, f32)> =
            samples.iter().map(|&(a, b, c)| crate::geometry::ransac::plane_through(a, b, c).unwrap_or((Vec3::ZERO, f32::INFINITY))).collect();
        // A hypothesis's and a piece's worth: its inlier count, or with `plane_msac` its MSAC
        // score (inliers weighted by how close they lie to it).
        let both: Vec<(u32, f32)> = if p.plane_msac {
            crate::geometry::ransac::msac_scores(&rest, &planes, inlier)
        } else {
            crate::geometry::ransac::count_inliers(&rest, &planes, inlier).into_iter().map(|c| (c, c as f32)).collect()
        };
        let worth = |piece: &[usize], (n, d): (Vec3, f32)| -> f32 {
            if !p.plane_msac {
                return piece.len() as f32;
            }
            let inv2 = 1.0 / (inlier * inlier);
            piece.iter().map(|&i| crate::geometry::ransac::msac_weight(n.dot(rest[i]) - d, inv2)).sum()
        };
        let mut hyp: Vec<(f32, usize, usize, Vec3, f32)> =
            planes.iter().zip(&both).enumerate().filter(|(_, (p, _))| p.1.is_finite()).map(|(k, (&(n, d), &(c, s)))| (s, c as usize, k, n, d)).collect();
        hyp.sort_unstable_by(|x, y| y.0.total_cmp(&x.0).then(x.2.cmp(&y.2)));
        let best = hyp
            .iter()
            .take(FINALISTS)
            .filter(|h| h.1 >= min_support)
            .map(|&(_, _, _, n, d)| {
                let inl: Vec<usize> = (0..rest.len()).filter(|&i| (n.dot(rest[i]) - d).abs() <= inlier).collect();
                let piece = largest_piece(&rest, &inl, cell);
                (worth(&piece, (n, d)), piece, (n, d))
            })
            .max_by(|a, b| a.0.total_cmp(&b.0).then(std::cmp::Ordering::Greater));
        let Some((_, piece, hyp_plane)) = best else { break };
        if piece.len() < min_support {
            break;
        }
        let inl: Vec<Vec3> = piece.iter().map(|&i| rest[i]).collect();
        let fit = if p.plane_trim { crate::geometry::pca::fit_plane_trimmed(&inl, Some(hyp_plane)) } else { crate::geometry::pca::fit_plane(&inl) };
        let Some((n, d)) = fit else { break };
        let height = inl.iter().map(|q| q.dot(up)).sum::<f32>() / inl.len() as f32;
        let cells = inl.iter().map(|&q| grid.key(q)).collect();
        out.push(Plane { n, d, support: inl.len(), height, cells });
        let mut taken = vec![false; rest.len()];
        for &i in &piece {
            taken[i] = true;
        }
        let mut k = 0;
        rest.retain(|_| {
            k += 1;
            !taken[k - 1]
        });
    }
    out
}

/// The largest 26-connected piece of `pts[sel]` over cubic cells of `cell`.
fn largest_piece(pts: &[Vec3], sel: &[usize], cell: f32) -> Vec<usize> {
    let mut cells: FastMap<(i64, i64, i64), Vec<usize>> = FastMap::default();
    for &i in sel {
        let g = pts[i] / cell;
        cells.entry((g.x.floor() as i64, g.y.floor() as i64, g.z.floor() as i64)).or_default().push(i);
    }
    let keys: Vec<_> = cells.keys().copied().collect();
    let mut best: Vec<usize> = Vec::new();
    for comp in connected_components(&keys, neighbours_26) {
        let piece: Vec<usize> = comp.iter().flat_map(|k| cells[k].iter().copied()).collect();
        if piece.len() > best.len() {
            best = piece;
        }
    }
    best.sort_unstable();
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::segment3d::refine::tests::patch;

    #[test]
    fn ransac_finds_the_planes_of_a_box_corner() {
        let mut pts = Vec::new();
        patch(&mut pts, Vec3::ZERO, Vec3::X * 0.05, Vec3::Y * 0.05, 60, 60);
        patch(&mut pts, Vec3::new(0.0, 0.0, 0.05), Vec3::X * 0.05, Vec3::Z * 0.05, 60, 30);
        let idx: Vec<u32> = (0..pts.len() as u32).collect();
        let planes = extract_planes(&pts, &idx, Vec3::Z, 0.01, &RefineParams::default(), 1);
        assert_eq!(planes.len(), 2, "{planes:?}");
        assert!(planes.iter().any(|p| p.n.z.abs() > 0.999 && p.d.abs() < 1e-3));
        assert!(planes.iter().any(|p| p.n.y.abs() > 0.999 && p.d.abs() < 1e-3));
    }
}

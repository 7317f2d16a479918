//! Pass `far_from_planes`: a point of a planar class lies on one of its class's planes.
//!
//! Points of deck, parapet, pier cap and tower farther than `far_factor` inlier distances from
//! every plane of their class (the [`PlaneModel`]) are re-examined, their own class allowed (a
//! curved face keeps its label when its neighbours agree). Not piers, whose round columns are
//! far from planes by nature, and not parapet points on a horizontal plane at road level (the
//! deck-top pass judges those).
//!
//! Assumption: the class is made of planes, so that a point far from all of them is an
//! error. Checked per class: where more than `far_max_share` of the class is far from every
//! plane (a curved or haunched soffit, an arch) the pass steps aside for that class
//! (`far_stepped_aside` counts those points). Where a far point is joined to its class's
//! on-plane points by a smooth surface (`far_smooth_deg`: a haunch curving down to a pier, a
//! curved face), the class is locally not a plane but the point is no error: it is left
//! alone (`far_smooth` counts those).

use rayon::prelude::*;

use crate::geometry::Vec3;
use crate::labels::{Label, NUM_CLASSES};
use crate::segment3d::refine::context::{Context, Proposal, Proposals, PARAPET, PIER, PLANAR};
use crate::segment3d::refine::planes::PlaneModel;
use crate::segment3d::refine::report::RefineReport;

/// Propose re-examining points far from every plane of their class.
pub fn propose(ctx: &Context, model: &PlaneModel, labels: &[Label], props: &mut Proposals, rep: &mut RefineReport) {
    let limit = ctx.p.far_factor * ctx.inlier;
    let mut far: Vec<Vec<u32>> = vec![Vec::new(); NUM_CLASSES];
    let mut class_size = [0usize; NUM_CLASSES];
    for (i, &l) in labels.iter().enumerate() {
        if l.class().is_some() {
            class_size[l.index()] += 1;
        }
        if !PLANAR.contains(&l) || l == PIER || props.is_claimed(i as u32) {
            continue;
        }
        let q = ctx.points[i];
        let Some((dist, k)) = model.nearest_index(l, q) else { continue };
        if l == PARAPET && model.is_road_level(ctx, q, dist, k) {
            continue;
        }
        if dist > limit {
            far[l.index()].push(i as u32);
        }
    }
    for (c, pts) in far.iter().enumerate() {
        if pts.len() as f32 > ctx.p.far_max_share * class_size[c] as f32 {
            rep.far_stepped_aside += pts.len();
            continue;
        }
        let joined = match ctx.p.far_smooth_deg {
            Some(deg) => smoothly_joined(ctx, model, labels, props, Label::from_id(c as u8), pts, deg),
            None => vec![false; pts.len()],
        };
        for (&i, &j) in pts.iter().zip(&joined) {
            if j {
                rep.far_smooth += 1;
            } else {
                props.claim(i, Proposal::Reexamine { own: true });
                rep.far_from_planes += 1;
            }
        }
    }
}

/// A walk starts at a point on a plane of its class whose local normal is within this of the
/// plane's: a face *along* the plane, not across it (a cap's face voted deck near a deck
/// plane's extension is about 90° off it). Not `far_smooth_deg`: where a curve leaves its
/// plane the points still within the far limit are already tilted (on the tuning set, with a
/// first walk over every point within `adjacency`, the test at 10° lost suspension 6's
/// soffit, 0.5 points; 30° and 45° kept it, 45° by 0.03 more on the suspension bridges).
const START_MAX_DEG: f32 = 45.0;

/// Which of `far` (points of class `c`, ascending) a smooth surface of class-`c` points joins
/// to the class's planes: a breadth-first walk from the class's points on a plane (not far,
/// not claimed by another pass, and with their local normal within [`START_MAX_DEG`] of the
/// plane's: a cap's face voted deck can lie on a deck plane's extension, but across it),
/// each step from a point to one of its `reexamine_k` nearest points of the class within
/// `adjacency` that is far, whose local normal is within `deg` of the point's and which lies
/// within an inlier distance of the point's tangent plane. One k-nearest query per far point
/// and per start gives both its normal and its steps, so the work grows with the far points,
/// not the scan.
fn smoothly_joined(ctx: &Context, model: &PlaneModel, labels: &[Label], props: &Proposals, c: Label, far: &[u32], deg: f32) -> Vec<bool> {
    // A far point has a nearest plane of its class, so the class has planes.
    let Some(planes) = model.planes.get(&c).filter(|_| !far.is_empty()) else { return vec![false; far.len()] };
    let (k, r2) = (ctx.p.reexamine_k, ctx.adjacency * ctx.adjacency);
    let (cos, cos_start) = (deg.to_radians().cos(), START_MAX_DEG.to_radians().cos());
    // A point's local normal (least-squares plane of its k nearest points of the class) and
    // those of them within `adjacency`, its steps.
    let local = |buf: &mut Vec<(f32, u32)>, i: u32| -> (Option<Vec3>, Vec<u32>) {
        ctx.tree.knn_filtered(ctx.points[i as usize], k, f32::INFINITY, |j| labels[j as usize] == c, buf);
        let n = crate::geometry::pca::fit_plane(&buf.iter().map(|e| ctx.points[e.1 as usize]).collect::<Vec<_>>()).map(|(n, _)| n);
        (n, buf.iter().filter(|e| e.0 <= r2 && e.1 != i).map(|e| e.1).collect())
    };
    let far_local: Vec<(Option<Vec3>, Vec<u32>)> = far.par_iter().map_init(Vec::new, |buf, &i| local(buf, i)).collect();
    let is_far = |j: u32| far.binary_search(&j).is_ok();
    let mut starts: Vec<u32> = far_local.iter().flat_map(|l| l.1.iter().copied()).filter(|&j| !is_far(j) && !props.is_claimed(j)).collect();
    starts.par_sort_unstable();
    starts.dedup();
    let limit = ctx.p.far_factor * ctx.inlier;
    let on_its_plane = |i: u32, n: Vec3| {
        let q = ctx.points[i as usize];
        planes.iter().any(|pl| (pl.n.dot(q) - pl.d).abs() <= limit && pl.n.dot(n).abs() >= cos_start)
    };
    let start_local: Vec<(u32, Vec3, Vec<u32>)> = starts
        .par_iter()
        .map_init(Vec::new, |buf, &i| {
            let (n, steps) = local(buf, i);
            n.filter(|&n| on_its_plane(i, n)).map(|n| (i, n, steps))
        })
        .flatten()
        .collect();
    let mut joined = vec![false; far.len()];
    // Each front: (point, its normal, its steps); the next front is gathered in parallel and
    // merged in order, so the walk is deterministic.
    let mut front: Vec<(u32, Vec3, &[u32])> = start_local.iter().map(|(i, n, s)| (*i, *n, s.as_slice())).collect();
    while !front.is_empty() {
        let reached: Vec<usize> = front
            .par_iter()
            .flat_map_iter(|&(g, ng, steps)| {
                let pg = ctx.points[g as usize];
                let joined = &joined;
                let far_local = &far_local;
                steps.iter().filter_map(move |&j| {
                    let f = far.binary_search(&j).ok().filter(|&f| !joined[f])?;
                    let nf = far_local[f].0?;
                    (nf.dot(ng).abs() >= cos && ng.dot(ctx.points[j as usize] - pg).abs() <= ctx.inlier).then_some(f)
                })
            })
            .collect();
        let mut next = Vec::new();
        for f in reached {
            if !joined[f] {
                joined[f] = true;
                next.push((far[f], far_local[f].0.expect("tested"), far_local[f].1.as_slice()));
            }
        }
        front = next;
    }
    joined
}

#[cfg(test)]
mod tests {
    use super::propose;
    use crate::geometry::Vec3;
    use crate::labels::{Label, OTHER};
    use crate::segment3d::refine::context::{Context, Proposals, DECK, PIER_CAP};
    use crate::segment3d::refine::planes::PlaneModel;
    use crate::segment3d::refine::report::RefineReport;
    use crate::segment3d::refine::tests::{only, patch};
    use crate::segment3d::refine::{refine, RefineParams};

    /// A deck (road at 8 m over a soffit at `soffit(x)`) over ground, 30 x 10 m at 0.1 m,
    /// correctly labelled.
    fn deck(soffit: impl Fn(f32) -> f32) -> (Vec<Vec3>, Vec<Label>) {
        let (mut points, mut labels) = (Vec::new(), Vec::new());
        for i in 0..300 {
            let x = i as f32 * 0.1;
            for j in 0..100 {
                let y = j as f32 * 0.1;
                points.push(Vec3::new(x, y, 8.0));
                points.push(Vec3::new(x, y, soffit(x)));
                labels.extend([DECK; 2]);
            }
        }
        for i in -20..120 {
            for j in -20..54 {
                points.push(Vec3::new(i as f32 * 0.3, j as f32 * 0.3, 0.0));
                labels.push(OTHER);
            }
        }
        (points, labels)
    }

    #[test]
    fn a_curved_soffit_is_left_alone() {
        // An arch: 1.5 m rise over 30 m. 30 % of the deck is far from both of its planes, so the
        // rule's assumption (the class is made of planes) fails and it steps aside.
        let (points, mut labels) = deck(|x| 6.0 + 1.5 * 4.0 * (x / 30.0) * (1.0 - x / 30.0));
        let before = labels.clone();
        let r = refine(&points, &mut labels, Vec3::Z, 0.3, &RefineParams::default());
        assert!(r.far_stepped_aside > 10_000 && r.far_from_planes == 0, "{r:?}");
        assert_eq!(labels, before, "{r:?}");
    }

    #[test]
    fn a_haunch_curving_down_to_a_cap_stays_deck_and_the_caps_faces_voted_deck_do_not() {
        // A flat soffit at 6.5 m that curves down smoothly (a cosine, 0.9 m deep, 17° at its
        // steepest) over x 10.5..19.5 to a cap at x 14.5..15.5 (y 3..7, 1.2 m deep, its faces
        // at 0.1 m), whose upper 0.6 m is labelled deck (a planted error that meets the haunch
        // at the cap's edge). Only far_from_planes runs, with the plane model held to the
        // road and the flat soffit (`max_planes` 2: a haunch more curved than planes follow)
        // and the step-aside share raised to 0.3 (the haunch is 12 % of this small deck; on a
        // bridge it is a few per cent).
        let (mut points, mut labels) = deck(|x| if (x - 15.0).abs() < 4.5 { 6.05 - 0.45 * (std::f32::consts::PI * (x - 15.0) / 4.5).cos() } else { 6.5 });
        let n_deck = labels.len();
        let (top, bottom) = (5.6, 4.4);
        let mut cap = Vec::new();
        for x in [14.5f32, 15.5] {
            patch(&mut cap, Vec3::new(x, 3.0, bottom), Vec3::Y * 0.1, Vec3::Z * 0.1, 41, 12);
        }
        for y in [3.0f32, 7.0] {
            patch(&mut cap, Vec3::new(14.6, y, bottom), Vec3::X * 0.1, Vec3::Z * 0.1, 9, 12);
        }
        patch(&mut cap, Vec3::new(14.6, 3.1, bottom), Vec3::X * 0.1, Vec3::Y * 0.1, 9, 39);
        let wrong = |q: &Vec3| q.z > top - 0.65;
        let planted: Vec<usize> = (0..cap.len()).filter(|&k| wrong(&cap[k])).map(|k| points.len() + k).collect();
        labels.extend(cap.iter().map(|q| if wrong(q) { DECK } else { PIER_CAP }));
        points.extend(cap);
        let haunch: Vec<usize> = (0..n_deck).filter(|&i| labels[i] == DECK && points[i].z < 6.3 && points[i].z > 5.0).collect();
        let only = RefineParams { max_planes: 2, far_max_share: 0.3, ..only("far_from_planes") };
        // What the pass proposes: the haunch left alone, the cap's faces re-examined.
        let proposed = |p: &RefineParams| {
            let ctx = Context::new(&points, Vec3::Z, 0.1, p);
            let model = PlaneModel::build(&ctx, &labels);
            let mut props = Proposals::new(points.len());
            let mut rep = RefineReport::default();
            propose(&ctx, &model, &labels, &mut props, &mut rep);
            let left = haunch.iter().filter(|&&i| !props.is_claimed(i as u32)).count();
            let examined = planted.iter().filter(|&&i| props.is_claimed(i as u32)).count();
            (left, examined, rep)
        };
        let (left, examined, rep) = proposed(&only);
        assert!(haunch.len() > 4000 && left * 20 >= haunch.len() * 17, "{left} of {} haunch points left alone: {rep:?}", haunch.len());
        assert!(rep.far_smooth > 4000 && examined * 10 >= planted.len() * 9, "{examined} of {} planted cap points re-examined: {rep:?}", planted.len());
        // Without the smooth-surface test the haunch is re-examined, and refinement turns the
        // part whose nearest points outside the haunch are the cap's into cap.
        let (left, _, rep) = proposed(&RefineParams { far_smooth_deg: None, ..only.clone() });
        assert!(left * 10 <= haunch.len() && rep.far_smooth == 0, "{left} of {} haunch points left alone: {rep:?}", haunch.len());
        let kept = |p: &RefineParams| {
            let mut l = labels.clone();
            refine(&points, &mut l, Vec3::Z, 0.1, p);
            haunch.iter().filter(|&&i| l[i] == DECK).count()
        };
        let (with, without) = (kept(&only), kept(&RefineParams { far_smooth_deg: None, ..only.clone() }));
        assert!(
            with * 20 >= haunch.len() * 19 && without * 10 <= haunch.len() * 9,
            "haunch points kept: {with} with the test, {without} without, of {}",
            haunch.len()
        );
    }

    #[test]
    fn stray_points_far_from_the_deck_planes_are_relabelled() {
        // A flat soffit, and a wall beside the bridge (other) with a patch labelled deck.
        let (mut points, mut labels) = deck(|_| 6.5);
        for i in 0..60 {
            for k in 0..30 {
                let q = Vec3::new(5.0 + i as f32 * 0.1, -3.0, 2.0 + k as f32 * 0.1);
                points.push(q);
                labels.push(if (20..30).contains(&i) && (10..20).contains(&k) { DECK } else { OTHER });
            }
        }
        let p = RefineParams { columns: false, ..RefineParams::default() };
        let r = refine(&points, &mut labels, Vec3::Z, 0.3, &p);
        assert!(r.far_from_planes >= 100 && r.far_stepped_aside == 0, "{r:?}");
        let n = labels.len();
        let still_deck = labels[n - 1800..].iter().filter(|&&l| l == DECK).count();
        assert!(still_deck <= 10, "{still_deck} of the 100 wall points still deck: {r:?}");
    }
}

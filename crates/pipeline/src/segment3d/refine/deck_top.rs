//! Pass `deck_top`: nothing of the deck stands on the road, and parapets and lights stand on
//! it.
//!
//! Assumption: the deck has a road surface, found as the deck top of the [`PlaneModel`] (the
//! highest near-horizontal deck plane holding at least `deck_top_share` of the deck's
//! sample). Without one the pass steps aside. Over the deck's footprint:
//! - deck points more than the road tolerance above the road (`PlaneModel::road_tol`: a voxel,
//!   or less where the road model is more accurate, at least `road_tol_floor`), and parapet
//!   and light points more than that below it, are re-examined, own class excluded;
//! - parapet points at the road's height (from the road tolerance below it, where the
//!   rejection above begins, to `deck_bottom_tol`, a noise bound, above it) where their local
//!   surface (the least-squares plane of their `reexamine_k` nearest deck or parapet points)
//!   is flat, or that lie off the face of the parapet beside them with the road going on
//!   beyond them ([`off_its_face`]), are road voted parapet and become deck; the foot of a
//!   kerb or parapet face stays. (Until 2026-12-24 the band reached `deck_bottom_tol` below the
//!   road too, so a point 4-5 cm below it was neither rejected nor road level: on the
//!   cable-stayed decks the strip outside the railing, 5 cm below the surfacing, kept the
//!   railing's label; and the points were re-examined, which left a strip voted parapet
//!   wholesale `other`, its nearest points all parapet.)
//! - parapet points off the deck's footprint on a horizontal parapet plane at the road's
//!   height (a parapet's horizontal face is its top, never at road level) are re-examined,
//!   own class excluded, where their local surface is flat or they lie off a face as above.

use rayon::prelude::*;

use crate::geometry::Vec3;
use crate::labels::Label;
use crate::segment3d::refine::context::{Context, Proposal, Proposals, DECK, LIGHT, PARAPET};
use crate::segment3d::refine::face_foot::{face_above, Face, FACE_SIGMAS};
use crate::segment3d::refine::planes::PlaneModel;
use crate::segment3d::refine::report::RefineReport;

/// Propose re-examining what stands on the road wrongly and road voted parapet.
pub fn propose(ctx: &Context, model: &PlaneModel, labels: &[Label], props: &mut Proposals, rep: &mut RefineReport) {
    if model.top.is_none() {
        return;
    }
    let (points, tol) = (ctx.points, model.road_tol);
    // Parapet points at road level, and whether each is on the deck's footprint.
    let (mut road_level, mut on_deck) = (Vec::new(), Vec::new());
    for (i, &l) in labels.iter().enumerate() {
        if l != DECK && l != PARAPET && l != LIGHT {
            continue;
        }
        let q = points[i];
        let Some(ht) = model.road_at(q).filter(|_| model.on_deck(q)) else {
            if l == PARAPET && model.on_road_level_parapet_plane(ctx, q) {
                road_level.push(i as u32);
                on_deck.push(false);
            }
            continue;
        };
        let h = ctx.height(q);
        let rejected = (l == DECK && h > ht + tol) || ((l == PARAPET || l == LIGHT) && h < ht - tol);
        if rejected {
            if props.claim(i as u32, Proposal::Reexamine { own: false }) {
                rep.deck_top += 1;
            }
            continue;
        }
        // Not rejected, so at most `tol` below the road.
        if l == PARAPET && (h - ht <= ctx.p.deck_bottom_tol || model.on_road_level_parapet_plane(ctx, q)) {
            road_level.push(i as u32);
            on_deck.push(true);
        }
    }
    let up = ctx.up;
    let flat = ctx.local_normals(&road_level, |j| labels[j as usize] == DECK || labels[j as usize] == PARAPET, |n: Vec3| n.dot(up).abs() >= ctx.cos_h);
    let road: Vec<bool> = road_level.par_iter().zip(&flat).map_init(Vec::new, |buf, (&i, &f)| f || off_its_face(ctx, labels, i, buf)).collect();
    for ((&i, r), &on) in road_level.iter().zip(road).zip(&on_deck) {
        let what = if on { Proposal::Set(DECK) } else { Proposal::Reexamine { own: false } };
        if r && props.claim(i, what) {
            rep.deck_top += 1;
        }
    }
}

/// The least distance off a face at which a road-level point is in front of it rather than
/// its foot, metres: a centimetre. The face is fitted 4-15 cm above the point and extrapolated
/// down to it; on the tuning set the foot's points lay up to 5 mm (90th percentile) off that
/// extrapolation where the fit's own scatter was a millimetre, and the road voted parapet
/// beside a plinth 1.3-3.8 cm off it (10th-90th percentile; cable-stayed 1 and 2).
const OFF_FACE_FLOOR: f32 = 0.01;

/// Whether road-level parapet point `i` lies on the road in front of a parapet face rather
/// than at the face's foot. A road point beside a kerb or plinth has the face among its
/// nearest points, so its local plane is not flat, and the views' pixels (a fifth of a metre)
/// put it in the parapet. The face is the least-squares plane of the `reexamine_k` parapet
/// points nearest to it within a voxel that stand `deck_bottom_tol` to
/// [`crate::segment3d::refine::face_foot::FACE_SLAB`] above it ([`face_above`]). Assumption
/// checked: the face is upright (its normal within `horizontal_deg` of horizontal) and not a
/// line (a lone post). The point is off the face by more than the
/// face's noise ([`FACE_SIGMAS`] times its RMS scatter about its plane, at least
/// [`OFF_FACE_FLOOR`]; until 2026-12-24 `deck_bottom_tol`, 4 cm, which left the road within 4 cm
/// of a railing's plinth voted parapet), and the road goes on beyond it: at least a quarter of
/// its `reexamine_k` nearest deck or parapet points are at its height (within
/// `deck_bottom_tol`) and farther from the face. The second test tells a road point from the
/// foot of the same parapet's back face, which is off the front face by the parapet's
/// thickness and beyond which the deck ends.
fn off_its_face(ctx: &Context, labels: &[Label], i: u32, buf: &mut Vec<(f32, u32)>) -> bool {
    let (p, up, tol, k) = (ctx.points[i as usize], ctx.up, ctx.p.deck_bottom_tol, ctx.p.reexamine_k);
    let h = ctx.height(p);
    let Some(Face { n, d, rms }) = face_above(ctx, labels, p, 3, buf) else {
        return false;
    };
    // The face's horizontal normal, pointing from the face to the point.
    let off = n.dot(p) - d;
    let across = (n - up * n.dot(up)).normalize() * off.signum();
    if off.abs() <= (FACE_SIGMAS * rms).max(OFF_FACE_FLOOR) {
        return false;
    }
    let keep = |j: u32| labels[j as usize] == DECK || labels[j as usize] == PARAPET;
    ctx.tree.knn_filtered(p, k + 1, f32::INFINITY, keep, buf);
    let beyond = buf.iter().filter(|e| e.1 != i).filter(|e| {
        let q = ctx.points[e.1 as usize];
        (ctx.height(q) - h).abs() <= tol && (q - p).dot(across) > 0.0
    });
    beyond.count() * 4 >= k
}

#[cfg(test)]
mod tests {
    use crate::geometry::Vec3;
    use crate::segment3d::refine::context::{DECK, PARAPET};
    use crate::segment3d::refine::tests::{only, patch, road_and_wall};
    use crate::segment3d::refine::{refine, RefineParams};

    #[test]
    fn deck_points_above_the_road_and_parapet_points_below_it_are_relabelled() {
        // Road at z 0 (deck), parapet wall rising from y = 4; a strip of the wall mislabelled
        // deck, a strip of the road beside the wall mislabelled parapet.
        let (pts, truth) = road_and_wall();
        let n_road = truth.iter().filter(|&&l| l == DECK).count();
        let mut lab = truth.clone();
        for (i, q) in pts.iter().enumerate() {
            if q.x > 5.0 && q.x < 8.0 {
                if i >= n_road && q.z > 0.5 {
                    lab[i] = DECK;
                }
                if i < n_road && q.y > 3.75 {
                    lab[i] = PARAPET;
                }
            }
        }
        let wrong = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        let rep = refine(&pts, &mut lab, Vec3::Z, 0.1, &RefineParams::default());
        let left = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        assert!(wrong > 200 && left * 5 < wrong, "wrong {wrong} -> {left}: {rep:?}");
    }

    #[test]
    fn a_strip_outside_the_railing_just_below_the_road_voted_parapet_becomes_deck() {
        // A cable-stayed deck's edge: the road (deck) at z 0, 20 x 4 m, a parapet wall rising
        // from y = 4 and, outside it, a strip of deck 0.9 m wide 4.5 cm below the road (no
        // surfacing there), voted parapet wholesale, at 0.1 m spacing. 4.5 cm is between the
        // noise bound (`deck_bottom_tol`, 4 cm) and the road's tolerance (5 cm), a band that
        // until 2026-12-24 was neither road level nor rejected; here the strip is also a
        // horizontal parapet plane at road level, so it was re-examined, and 1 588 of its
        // 2 000 points became `other`.
        let mut pts = Vec::new();
        patch(&mut pts, Vec3::ZERO, Vec3::X * 0.1, Vec3::Y * 0.1, 200, 40);
        let n_road = pts.len();
        patch(&mut pts, Vec3::new(0.0, 4.0, 0.1), Vec3::X * 0.1, Vec3::Z * 0.1, 200, 10);
        let n_wall = pts.len();
        patch(&mut pts, Vec3::new(0.0, 4.3, -0.045), Vec3::X * 0.1, Vec3::Y * 0.1, 200, 10);
        let truth: Vec<_> = (0..pts.len()).map(|i| if i < n_road || i >= n_wall { DECK } else { PARAPET }).collect();
        let mut lab = truth.clone();
        lab[n_wall..].fill(PARAPET);
        let r = refine(&pts, &mut lab, Vec3::Z, 0.3, &only("deck_top"));
        // Deck, not `other`: its nearest points that are not re-examined are all parapet.
        let deck = lab[n_wall..].iter().filter(|&&l| l == DECK).count();
        assert!(deck * 10 >= (pts.len() - n_wall) * 9, "{deck} of {} strip points deck: {r:?}", pts.len() - n_wall);
        assert_eq!(lab[..n_wall], truth[..n_wall], "road and wall stay: {r:?}");
    }

    #[test]
    fn road_beside_a_plinth_voted_parapet_becomes_deck_and_the_plinths_back_foot_stays() {
        // A railing's plinth on a long deck (voxel 0.3 m): the road (deck) at z 0 up to y = 4
        // at 0.05 m spacing; the plinth's front face at y 4 from the road to 0.25 m, its top,
        // and its back face at y 4.25 seen only in its lowest row (the deck ends beyond it),
        // all parapet. The road's last 0.3 m before the face is voted parapet: the road points
        // nearest the face have it among their 12 nearest points, so their plane is not flat.
        let mut pts = Vec::new();
        patch(&mut pts, Vec3::ZERO, Vec3::X * 0.05, Vec3::Y * 0.05, 200, 80);
        let n_road = pts.len();
        patch(&mut pts, Vec3::new(0.0, 4.0, 0.01), Vec3::X * 0.05, Vec3::Z * 0.03, 200, 9);
        patch(&mut pts, Vec3::new(0.0, 4.05, 0.25), Vec3::X * 0.05, Vec3::Y * 0.05, 200, 4);
        let n_back = pts.len();
        patch(&mut pts, Vec3::new(0.0, 4.25, 0.01), Vec3::X * 0.05, Vec3::Z, 200, 1);
        let truth: Vec<_> = (0..pts.len()).map(|i| if i < n_road { DECK } else { PARAPET }).collect();
        let mut lab = truth.clone();
        let strip: Vec<usize> = (0..n_road).filter(|&i| pts[i].y > 3.7).collect();
        for &i in &strip {
            lab[i] = PARAPET;
        }
        let mut fixed = lab.clone();
        let r = refine(&pts, &mut fixed, Vec3::Z, 0.3, &only("deck_top"));
        // Without the face test (the flat test alone) 200 of the 1 000 stay parapet; without
        // the road beyond, the back face's foot, 0.25 m off the front face, goes to the road.
        let deck = strip.iter().filter(|&&i| fixed[i] == DECK).count();
        assert!(deck * 20 >= strip.len() * 19, "{deck} of {} strip points deck: {r:?}", strip.len());
        let lost = (n_road..pts.len()).filter(|&i| fixed[i] != truth[i]).count();
        assert_eq!(lost, 0, "{lost} plinth points lost (its back face's foot from {n_back}): {r:?}");
    }

    #[test]
    fn a_road_on_a_crest_is_left_alone_and_its_errors_are_fixed() {
        // Valid but unusual: a 60 m road on a ±5 % crest (0.75 m higher in the middle) with a
        // parapet wall along it; a strip of the wall mislabelled deck, a strip of the road by
        // the wall mislabelled parapet.
        let crest = |x: f32| 0.05 * 60.0 * (x / 60.0) * (1.0 - x / 60.0);
        let (mut pts, mut truth) = (Vec::new(), Vec::new());
        for i in 0..600 {
            let x = i as f32 * 0.1;
            for j in 0..40 {
                pts.push(Vec3::new(x, j as f32 * 0.1, crest(x)));
                truth.push(DECK);
            }
            for k in 1..=10 {
                pts.push(Vec3::new(x, 4.0, crest(x) + k as f32 * 0.1));
                truth.push(PARAPET);
            }
        }
        let mut lab = truth.clone();
        for (i, q) in pts.iter().enumerate() {
            if q.x > 25.0 && q.x < 28.0 {
                if truth[i] == PARAPET && q.z > crest(q.x) + 0.5 {
                    lab[i] = DECK;
                }
                if truth[i] == DECK && q.y > 3.75 {
                    lab[i] = PARAPET;
                }
            }
        }
        let wrong = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        // Road and wall points outside the planted strip that lose their class.
        let road_lost = |l: &[crate::labels::Label]| (0..pts.len()).filter(|&i| l[i] != truth[i] && (pts[i].x <= 25.0 || pts[i].x >= 28.0)).count();
        let mut with = lab.clone();
        let r = refine(&pts, &mut with, Vec3::Z, 0.1, &only("deck_top"));
        let left = with.iter().zip(&truth).filter(|(a, b)| a != b).count();
        assert!(wrong > 100 && left * 5 < wrong, "wrong {wrong} -> {left}: {r:?}");
        assert_eq!(road_lost(&with), 0, "{r:?}");
        // The plane alone takes the wall at the crest's ends (or the road in its middle) for
        // something below (above) the road.
        let mut without = lab.clone();
        let plane_only = crate::segment3d::refine::RefineParams { road_profile: false, ..only("deck_top") };
        refine(&pts, &mut without, Vec3::Z, 0.1, &plane_only);
        assert!(road_lost(&without) > 500, "{} points lost without the profile", road_lost(&without));
    }

    #[test]
    fn a_kerb_standing_on_the_road_is_left_alone() {
        // Valid but unusual: a 0.15 m kerb face (parapet-labelled, upright) rising from the
        // road beside a wall; its foot is at the road's height but its surface is upright.
        let (mut pts, mut truth) = road_and_wall();
        let n0 = pts.len();
        patch(&mut pts, Vec3::new(0.0, 3.0, 0.02), Vec3::X * 0.1, Vec3::Z * 0.03, 200, 5);
        truth.resize(pts.len(), PARAPET);
        let mut lab = truth.clone();
        let r = refine(&pts, &mut lab, Vec3::Z, 0.1, &only("deck_top"));
        // Above the road-level band (deck_bottom_tol, 4 cm) every kerb point stays: its face is
        // upright. The foot row, 2 cm above the road, is within the scan's noise of it and may
        // go to the road (here it does: its neighbourhood is an L of road and face).
        let lost: Vec<f32> = (n0..pts.len()).filter(|&i| lab[i] != PARAPET).map(|i| pts[i].z).collect();
        assert!(lost.iter().all(|&z| z < 0.04), "kerb points lost at {lost:?}: {r:?}");
        assert_eq!(lab[..n0], truth[..n0], "{r:?}");
    }

    #[test]
    fn a_railing_plinth_on_a_long_deck_keeps_its_top() {
        // Valid but unusual: the 0.3 m voxel of a long bridge (inlier distance 0.15 m). Road
        // (deck) at z 0, 60 x 10 m; at its edge a railing (parapet): the top of a concrete
        // plinth 0.6 m wide and 0.25 m high, posts every 2 m and a top rail at 1 m, at 0.1 m
        // spacing. The plinth's top is a horizontal parapet plane 0.25 m above the road: within
        // two inlier distances (0.3 m) of it, far outside the road model's accuracy. It is the
        // parapet's top, not road voted parapet, and stays (with the voxel's tolerance it was
        // re-examined and went to the road).
        let mut pts = Vec::new();
        patch(&mut pts, Vec3::ZERO, Vec3::X * 0.1, Vec3::Y * 0.1, 600, 100);
        let n_road = pts.len();
        patch(&mut pts, Vec3::new(0.0, 10.0, 0.25), Vec3::X * 0.1, Vec3::Y * 0.1, 600, 6);
        let n_top = pts.len();
        patch(&mut pts, Vec3::new(0.0, 10.3, 1.0), Vec3::X * 0.1, Vec3::Y * 0.1, 600, 1);
        patch(&mut pts, Vec3::new(0.0, 10.3, 0.35), Vec3::X * 2.0, Vec3::Z * 0.1, 30, 6);
        let truth: Vec<_> = (0..pts.len()).map(|i| if i < n_road { DECK } else { PARAPET }).collect();
        let mut lab = truth.clone();
        let r = refine(&pts, &mut lab, Vec3::Z, 0.3, &only("deck_top"));
        let lost = (n_road..n_top).filter(|&i| lab[i] != PARAPET).count();
        assert_eq!(lost, 0, "{lost} of {} plinth-top points lost: {r:?}", n_top - n_road);
        assert_eq!(lab, truth, "{r:?}");
    }

    #[test]
    fn a_plinth_top_beside_road_voted_parapet_on_a_long_bridge_keeps_its_label() {
        // Valid but unusual: the metre voxel of a 300 m bridge (inlier distance 0.5 m). Road
        // (deck) at z 0, 60 x 10 m at 0.1 m; its last 1.5 m before a railing voted parapet;
        // the railing's plinth top (parapet) 0.25 m up and 0.2 m wide, too small a share of
        // the parapet for a plane of its own (an eighth of it; the share asked here is 0.3).
        // RANSAC's band of half a metre holds both in one piece, whose mean height (3 cm up)
        // is at the road's, so the plane is road level, and every plinth-top point lies
        // within an inlier distance of it: half of them were taken for road and became deck
        // (tuning suspension 4: 270 points). They are 0.25 m above the road, far outside the
        // road model's accuracy, so not at road level; the strip is, and goes back to the
        // road.
        let mut pts = Vec::new();
        patch(&mut pts, Vec3::ZERO, Vec3::X * 0.1, Vec3::Y * 0.1, 600, 100);
        let n_road = pts.len();
        patch(&mut pts, Vec3::new(0.0, 10.0, 0.25), Vec3::X * 0.1, Vec3::Y * 0.1, 600, 2);
        let truth: Vec<_> = (0..pts.len()).map(|i| if i < n_road { DECK } else { PARAPET }).collect();
        let mut lab = truth.clone();
        let strip: Vec<usize> = (0..n_road).filter(|&i| pts[i].y > 8.45).collect();
        for &i in &strip {
            lab[i] = PARAPET;
        }
        let p = RefineParams { plane_min_share: 0.3, ..only("deck_top") };
        let r = refine(&pts, &mut lab, Vec3::Z, 1.0, &p);
        assert_eq!(r.planes.iter().find(|c| c.0 == PARAPET).map(|c| c.1), Some(1), "the strip's plane only: {r:?}");
        let lost = (n_road..pts.len()).filter(|&i| lab[i] != PARAPET).count();
        assert_eq!(lost, 0, "{lost} of {} plinth-top points lost: {r:?}", pts.len() - n_road);
        let road = strip.iter().filter(|&&i| lab[i] == DECK).count();
        assert!(road * 10 >= strip.len() * 9, "{road} of {} strip points back to the road: {r:?}", strip.len());
    }

    #[test]
    fn road_two_centimetres_before_a_kerb_voted_parapet_becomes_deck_and_the_kerbs_foot_stays() {
        // A road (deck) whose last row is 2 cm in front of a kerb's upright face (parapet, ±2 mm
        // of scatter, from 1 cm up); the road's last 0.3 m voted parapet. Off the face by more
        // than its noise, with the road going on beyond: road. (With the noise bound at 4 cm,
        // the rule until 2026-12-24, the last row stayed parapet.) The face's lowest row, 1 cm
        // up and on the face, stays parapet.
        let (pts, face) = crate::segment3d::refine::face_foot::tests::road_and_kerb(0.0);
        let truth: Vec<_> = face.iter().map(|&f| if f { PARAPET } else { DECK }).collect();
        let mut lab = truth.clone();
        let strip: Vec<usize> = (0..pts.len()).filter(|&i| !face[i] && pts[i].y > 3.7).collect();
        for &i in &strip {
            lab[i] = PARAPET;
        }
        let r = refine(&pts, &mut lab, Vec3::Z, 0.3, &only("deck_top"));
        let last_row: Vec<usize> = strip.iter().copied().filter(|&i| pts[i].y > 3.97).collect();
        let road = last_row.iter().filter(|&&i| lab[i] == DECK).count();
        assert!(road * 10 >= last_row.len() * 9, "{road} of {} points 2 cm before the face back to the road: {r:?}", last_row.len());
        let foot_kept = (0..pts.len()).filter(|&i| face[i] && pts[i].z < 0.02).all(|i| lab[i] == PARAPET);
        assert!(foot_kept, "the kerb's foot stays parapet: {r:?}");
    }

    #[test]
    fn a_kerb_top_voted_deck_goes_back_to_the_parapet() {
        // Road (deck) at z 0, 20 x 20 m; at its edge a kerb 0.2 m high and 0.2 m wide with a
        // wall on it (parapet), at 0.1 m spacing. The kerb's top is voted deck along the whole
        // bridge: within a voxel (0.3 m) of the road, but above it by more than the road
        // model's accuracy.
        let mut pts = Vec::new();
        patch(&mut pts, Vec3::new(0.0, 0.0, 0.0), Vec3::X * 0.1, Vec3::Y * 0.1, 200, 198);
        let n_road = pts.len();
        patch(&mut pts, Vec3::new(0.0, 19.8, 0.2), Vec3::X * 0.1, Vec3::Y * 0.1, 200, 2);
        let n_kerb = pts.len();
        patch(&mut pts, Vec3::new(0.0, 20.0, 0.25), Vec3::X * 0.1, Vec3::Z * 0.1, 200, 10);
        let truth: Vec<_> = (0..pts.len()).map(|i| if i < n_road { DECK } else { PARAPET }).collect();
        let mut lab = truth.clone();
        lab[n_road..n_kerb].fill(DECK);
        let mut fixed = lab.clone();
        let r = refine(&pts, &mut fixed, Vec3::Z, 0.3, &only("deck_top"));
        let parapet = fixed[n_road..n_kerb].iter().filter(|&&l| l == PARAPET).count();
        assert!(fixed[n_road..n_kerb].iter().all(|&l| l != DECK) && parapet * 10 >= (n_kerb - n_road) * 9, "{parapet} of {} parapet: {r:?}", n_kerb - n_road);
        assert!(fixed[..n_road] == truth[..n_road] && fixed[n_kerb..] == truth[n_kerb..], "road and wall stay: {r:?}");
        // The floor before 2026-12-17 (0.25 m) keeps the kerb's top on the road.
        let mut old = lab.clone();
        refine(&pts, &mut old, Vec3::Z, 0.3, &RefineParams { road_tol_floor: 0.25, ..only("deck_top") });
        assert_eq!(old, lab);
    }

    #[test]
    fn a_kerb_top_along_a_long_deck_is_not_taken_into_the_road_plane() {
        // A level road 400 m x 10 m at 0.5 m, a parapet wall along its edge (y 10.4, from 0.25
        // to 1 m) and, over the last 150 m, the kerb's top (0.2 m up) and the wall's foot row
        // (0.5 m) voted deck: 7 % of the deck, inside the half-metre RANSAC band of a 1 m
        // voxel. Their plain fit tilts the road across by 0.012, the road's tolerance grows to
        // 0.2 m and the kerb's top lies within it; the trimmed fit keeps the road level, the
        // tolerance is its floor and both rows stand above it.
        let mut pts = Vec::new();
        patch(&mut pts, Vec3::ZERO, Vec3::X * 0.5, Vec3::Y * 0.5, 800, 20);
        let n_road = pts.len();
        patch(&mut pts, Vec3::new(250.0, 10.1, 0.2), Vec3::X * 0.25, Vec3::Y, 600, 1);
        let n_kerb = pts.len();
        patch(&mut pts, Vec3::new(250.0, 10.4, 0.5), Vec3::X * 0.25, Vec3::Y, 600, 1);
        let n_wrong = pts.len();
        patch(&mut pts, Vec3::new(0.0, 10.4, 0.25), Vec3::X * 0.25, Vec3::Z * 0.25, 1600, 4);
        let mut lab: Vec<_> = (0..pts.len()).map(|i| if i < n_wrong { DECK } else { PARAPET }).collect();
        let before = lab.clone();
        let r = refine(&pts, &mut lab, Vec3::Z, 1.0, &only("deck_top"));
        let parapet = lab[n_road..n_wrong].iter().filter(|&&l| l == PARAPET).count();
        assert!(parapet * 10 >= (n_wrong - n_road) * 9, "{parapet} of {} points parapet: {r:?}", n_wrong - n_road);
        assert!(lab[..n_road] == before[..n_road] && lab[n_wrong..] == before[n_wrong..], "road and wall stay: {r:?}");
        let mut plain = before.clone();
        refine(&pts, &mut plain, Vec3::Z, 1.0, &RefineParams { plane_trim: false, ..only("deck_top") });
        let kept = plain[n_road..n_kerb].iter().filter(|&&l| l == DECK).count();
        assert!(kept * 2 > n_kerb - n_road, "with the plain fit the kerb's top stays on the road ({kept} deck)");
    }

    #[test]
    fn a_crowned_road_in_a_superelevation_transition_is_left_alone() {
        // Valid but unusual: a 10 m carriageway whose crossfall turns along 40 m from a crown
        // (2.5 % to each edge) to one-way 2.5 %: no plane holds it, heights depart from the
        // best one by up to 0.12 m, more than the floor (5 cm); the spread says so.
        let mut pts = Vec::new();
        for i in 0..400 {
            let x = i as f32 * 0.1;
            let t = x / 40.0;
            for j in 0..100 {
                let y = j as f32 * 0.1 - 5.0;
                let crown = -0.025 * y.abs();
                let oneway = -0.025 * y;
                pts.push(Vec3::new(x, y, (1.0 - t) * crown + t * oneway));
            }
        }
        let truth = vec![DECK; pts.len()];
        let mut lab = truth.clone();
        let r = refine(&pts, &mut lab, Vec3::Z, 0.2, &only("deck_top"));
        assert_eq!(lab, truth, "{r:?}");
    }
}

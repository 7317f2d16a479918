//! Pass `seam`: the road/parapet seam, where the 2D segmenter's boundary is a voxel wide.
//!
//! Assumption: the deck has a road surface (the [`PlaneModel`]'s deck top); without one the
//! pass steps aside. Deck points over the deck's footprint more than `deck_bottom_tol` (a
//! noise bound) above the road whose local surface (the least-squares plane of their
//! `reexamine_k` nearest points) is upright, within `horizontal_deg` of vertical, are a
//! parapet's or kerb's foot voted deck: re-examined, own class excluded. (Parapet points at
//! road level, the other side of the seam, are the deck-top pass's.)

use crate::geometry::Vec3;
use crate::labels::Label;
use crate::segment3d::refine::context::{Context, Proposal, Proposals, DECK};
use crate::segment3d::refine::planes::PlaneModel;
use crate::segment3d::refine::report::RefineReport;

/// Propose re-examining deck points on upright surfaces just above the road.
pub fn propose(ctx: &Context, model: &PlaneModel, labels: &[Label], props: &mut Proposals, rep: &mut RefineReport) {
    if model.top.is_none() {
        return;
    }
    let seam: Vec<u32> = (0..labels.len() as u32)
        .filter(|&i| {
            let q = ctx.points[i as usize];
            labels[i as usize] == DECK
                && !props.is_claimed(i)
                && model.on_deck(q)
                && model.road_at(q).is_some_and(|ht| ctx.height(q) > ht + ctx.p.deck_bottom_tol)
        })
        .collect();
    let sin_h = ctx.p.horizontal_deg.to_radians().sin();
    let up = ctx.up;
    let upright = ctx.local_normals(&seam, |_| true, |n: Vec3| n.dot(up).abs() <= sin_h);
    for (&i, u) in seam.iter().zip(upright) {
        if u && props.claim(i, Proposal::Reexamine { own: false }) {
            rep.seam += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::geometry::Vec3;
    use crate::segment3d::refine::context::{DECK, PARAPET};
    use crate::segment3d::refine::refine;
    use crate::segment3d::refine::tests::{only, road_and_wall};

    #[test]
    fn a_parapet_foot_voted_deck_just_above_the_road_goes_back_to_the_parapet() {
        let (pts, truth) = road_and_wall();
        // The wall's lowest 0.3 m, within a voxel (30 cm) of the road: the seam rule alone (an
        // upright surface above the road; the deck-top pass, whose tolerance is the road
        // model's accuracy, takes it too). The first row, in the corner with the road, has no
        // clear local orientation and may stay.
        let mut lab = truth.clone();
        for (i, q) in pts.iter().enumerate() {
            if truth[i] == PARAPET && q.z < 0.35 && q.x > 3.0 && q.x < 15.0 {
                lab[i] = DECK;
            }
        }
        let wrong = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        let rep = refine(&pts, &mut lab, Vec3::Z, 0.3, &only("seam"));
        let left = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        assert!(wrong > 300 && left * 2 < wrong && rep.seam > 0, "wrong {wrong} -> {left}: {rep:?}");
    }
}

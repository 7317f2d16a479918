//! Pass `deck_bottom`: the deck ends at its bottom and what carries it begins there.
//!
//! Assumption: the deck has bottoms, the [`PlaneModel`]'s horizontal deck planes below the
//! road with (almost) all of the deck above them (girder undersides, a slab's soffit); a
//! curved or haunched soffit has none in the model, and then the pass does nothing there.
//! Deck points more than `deck_bottom_tol` below the lowest bottom over their footprint cell,
//! and pier-cap points more than that above it, are re-examined, own class excluded (a cap's
//! top voted deck under a girder; a girder's underside voted cap).

use crate::segment3d::refine::context::{Context, Proposal, Proposals, DECK, PIER_CAP};
use crate::segment3d::refine::planes::PlaneModel;
use crate::segment3d::refine::RefineReport;

/// Propose re-examining deck points below the deck's bottom and cap points above it.
pub fn propose(ctx: &Context, model: &PlaneModel, labels: &[u8], props: &mut Proposals, rep: &mut RefineReport) {
    let tol = ctx.p.deck_bottom_tol;
    for (i, &l) in labels.iter().enumerate() {
        if (l != DECK && l != PIER_CAP) || props.is_claimed(i as u32) {
            continue;
        }
        let q = ctx.points[i];
        let Some(b) = model.bottom_at(q) else { continue };
        let dh = ctx.height(q) - b;
        if ((l == DECK && dh < -tol) || (l == PIER_CAP && dh > tol)) && props.claim(i as u32, Proposal::Reexamine { own: false }) {
            rep.deck_bottom += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::geometry::Vec3;
    use crate::segment3d::refine::context::{DECK, PIER, PIER_CAP};
    use crate::segment3d::refine::tests::patch;
    use crate::segment3d::refine::{refine, RefineParams};

    #[test]
    fn a_cap_top_voted_deck_below_the_girder_goes_back_to_the_cap() {
        // Road at z 2 (20 x 8 m), one girder under it (bottom z 1, y in [-0.3, 0.3]), a cap
        // under the girder (z 0.2..1, x 9..11, y -3..3) on a pier column (x 9.5..10.5,
        // y -0.5..0.5, down to z -3). The cap's upper 0.4 m is voted deck.
        let mut pts = Vec::new();
        let mut truth = Vec::new();
        let mut add = |pts: &mut Vec<Vec3>, lo: Vec3, du: Vec3, dv: Vec3, nu: usize, nv: usize, c: u8| {
            let n = pts.len();
            patch(pts, lo, du, dv, nu, nv);
            truth.resize(truth.len() + pts.len() - n, c);
        };
        let s = 0.1;
        add(&mut pts, Vec3::new(0.0, -4.0, 2.0), Vec3::X * s, Vec3::Y * s, 200, 80, DECK);
        add(&mut pts, Vec3::new(0.0, -0.3, 1.0), Vec3::X * s, Vec3::Y * s, 200, 7, DECK);
        for y in [-0.3, 0.3] {
            add(&mut pts, Vec3::new(0.0, y, 1.0 + s), Vec3::X * s, Vec3::Z * s, 200, 9, DECK);
        }
        for x in [9.0, 11.0] {
            add(&mut pts, Vec3::new(x, -3.0, 0.2), Vec3::Y * s, Vec3::Z * s, 61, 8, PIER_CAP);
        }
        for y in [-3.0, 3.0] {
            add(&mut pts, Vec3::new(9.0 + s, y, 0.2), Vec3::X * s, Vec3::Z * s, 19, 8, PIER_CAP);
        }
        for x in [9.5, 10.5] {
            add(&mut pts, Vec3::new(x, -0.5, -3.0), Vec3::Y * s, Vec3::Z * s, 11, 32, PIER);
        }
        for y in [-0.5, 0.5] {
            add(&mut pts, Vec3::new(9.5 + s, y, -3.0), Vec3::X * s, Vec3::Z * s, 9, 32, PIER);
        }
        let mut lab = truth.clone();
        for (i, q) in pts.iter().enumerate() {
            if truth[i] == PIER_CAP && q.z > 0.6 {
                lab[i] = DECK;
            }
        }
        let wrong = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        let rep = refine(&pts, &mut lab, Vec3::Z, 0.1, &RefineParams::default());
        let left = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        assert!(wrong > 200 && left * 5 < wrong && rep.deck_bottom > 0, "wrong {wrong} -> {left}: {rep:?}");
        let girder_bottom_kept = (0..pts.len()).filter(|&i| truth[i] == DECK && pts[i].z < 1.01).all(|i| lab[i] == DECK);
        assert!(girder_bottom_kept, "{rep:?}");
    }
}

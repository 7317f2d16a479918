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
//! (`far_stepped_aside` counts those points).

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
        if l == PARAPET && model.is_road_level(ctx, dist, k) {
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
        for &i in pts {
            props.claim(i, Proposal::Reexamine { own: true });
        }
        rep.far_from_planes += pts.len();
    }
}

#[cfg(test)]
mod tests {
    use crate::geometry::Vec3;
    use crate::labels::{Label, OTHER};
    use crate::segment3d::refine::context::DECK;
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

//! Pass `pier_horizontal`: pier faces are upright (walls, columns).
//!
//! A pier point whose local surface (the least-squares plane of its `reexamine_k` nearest
//! points) is near-horizontal (normal within `horizontal_deg` of up) is the cap's soffit or
//! the ground at the pier's foot: re-examined, own class excluded. A pier's own top edge or a
//! battered (tapered) face within `90° − horizontal_deg` of vertical is upright and stays.

use crate::geometry::Vec3;
use crate::labels::Label;
use crate::segment3d::refine::context::{class_points, Context, Proposal, Proposals, PIER};
use crate::segment3d::refine::report::RefineReport;

/// Propose re-examining pier points on horizontal surfaces.
pub fn propose(ctx: &Context, labels: &[Label], props: &mut Proposals, rep: &mut RefineReport) {
    let pier: Vec<u32> = class_points(labels, PIER).into_iter().filter(|&i| !props.is_claimed(i)).collect();
    let up = ctx.up;
    let flat = ctx.local_normals(&pier, |_| true, |n: Vec3| n.dot(up).abs() >= ctx.cos_h);
    for (&i, f) in pier.iter().zip(flat) {
        if f && props.claim(i, Proposal::Reexamine { own: false }) {
            rep.pier_horizontal += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::geometry::Vec3;
    use crate::labels::OTHER;
    use crate::segment3d::refine::context::PIER;
    use crate::segment3d::refine::refine;
    use crate::segment3d::refine::tests::{only, patch};

    #[test]
    fn ground_at_a_battered_piers_foot_is_relabelled_and_the_face_kept() {
        // A battered pier face leaning 10° from vertical (valid but unusual: not a prism),
        // 6 m tall, and the ground in front of it, of which a 2 m strip at the foot is voted
        // pier.
        let mut pts = Vec::new();
        let lean = 10f32.to_radians().tan();
        patch(&mut pts, Vec3::new(0.0, -2.0, 0.1), Vec3::new(0.1 * lean, 0.0, 0.1), Vec3::Y * 0.1, 60, 41);
        let n_face = pts.len();
        patch(&mut pts, Vec3::new(-6.0, -2.0, 0.0), Vec3::X * 0.1, Vec3::Y * 0.1, 59, 41);
        let mut lab = vec![PIER; n_face];
        lab.extend(pts[n_face..].iter().map(|q| if q.x > -2.0 { PIER } else { OTHER }));
        let r = refine(&pts, &mut lab, Vec3::Z, 0.1, &only("pier_horizontal"));
        assert!(lab[..n_face].iter().all(|&l| l == PIER), "the battered face stays pier: {r:?}");
        let ground_pier = lab[n_face..].iter().filter(|&&l| l == PIER).count();
        assert!(ground_pier <= 41, "{ground_pier} ground points still pier (at most the row at the corner): {r:?}");
    }
}

//! Pass `face_foot`: the foot of a parapet's face, at the road's height, is parapet.
//!
//! A kerb, plinth or parapet wall rises from the road with an upright face, and its lowest
//! centimetres are at the road's height: within the road's tolerance of it, where neither the
//! deck-top pass (which rejects only what is more than the tolerance off the road) nor the
//! seam pass (which starts `deck_bottom_tol` above it) can tell the face from the road, and the
//! views (a fifth of a metre per pixel) vote it deck. Geometry can: the face's lowest points
//! lie on the face's plane, and the road in front of it does not. On the tuning set's beams
//! 150-485 parapet points per scan (2-5 % of the parapet) ended deck this way, all within
//! 4 cm of the road's height and within 3 mm of the face above them.
//!
//! Assumption, checked per point: above it stands an upright plane face of parapet. Its face
//! is the least-squares plane of the `reexamine_k` parapet points nearest to it within a voxel
//! that stand `deck_bottom_tol` to [`FACE_SLAB`] above it (as in the deck-top pass), at least
//! [`MIN_FACE_POINTS`], not a line (a lone post), with its normal within `horizontal_deg` of
//! horizontal. The face's own scatter about that plane is the noise: a road-level deck point
//! over the deck's footprint within [`FACE_SIGMAS`] of the face's RMS residual of the plane (at
//! least [`NOISE_FLOOR`]) is the face's foot and becomes parapet. Where nothing upright of
//! parapet stands over a point (open road, a railing of posts far apart, a sloping or curved
//! kerb face), or no parapet point lies within two [`FACE_SLAB`] cells of it (a face sampled
//! more sparsely than that), the pass steps aside for it.
//!
//! It runs in its own stage after the plane passes: the face above a point is read from the
//! labels the seam and deck-top passes left, which put the parapet's foot above the road back.

use rayon::prelude::*;

use crate::geometry::spatial::cells::neighbours_26;
use crate::geometry::spatial::hash::FastSet;
use crate::geometry::Vec3;
use crate::labels::Label;
use crate::segment3d::refine::context::{Context, Proposal, Proposals, DECK, PARAPET};
use crate::segment3d::refine::planes::PlaneModel;
use crate::segment3d::refine::report::RefineReport;

/// The height above a road-level point within which the parapet points nearest to it belong
/// to the face it stands at: a kerb's upstand (100-150 mm). Higher up a kerb or a plinth has
/// its top, whose points would turn the fit horizontal.
pub const FACE_SLAB: f32 = 0.15;

/// Fewest parapet points a face is fitted to: two more than a plane needs, so that its
/// residual measures the scatter of a surface, not of three points.
pub const MIN_FACE_POINTS: usize = 5;

/// Standard deviations of the face's scatter within which a point lies on it: 3, the usual
/// bound that keeps 99.7 % of a Gaussian surface's points.
pub const FACE_SIGMAS: f32 = 3.0;

/// The least band about a face, metres: a millimetre, below any scanner's range noise, so that
/// an exact face (synthetic, or a scan quantised to millimetres) still has a band.
const NOISE_FLOOR: f32 = 1e-3;

/// An upright face: the plane `n·p = d` and the RMS residual of the points it was fitted to.
#[derive(Clone, Copy, Debug)]
pub struct Face {
    /// Unit normal.
    pub n: Vec3,
    /// Offset: `n·p = d` on the plane.
    pub d: f32,
    /// RMS distance of the fitted points from the plane, metres.
    pub rms: f32,
}

/// The upright parapet face standing over point `p` (see the module documentation), fitted to
/// at least `min_points` points, if any.
pub fn face_above(ctx: &Context, labels: &[Label], p: Vec3, min_points: usize, buf: &mut Vec<(f32, u32)>) -> Option<Face> {
    let (tol, h) = (ctx.p.deck_bottom_tol, ctx.height(p));
    let in_slab = |j: u32| {
        let above = ctx.height(ctx.points[j as usize]) - h;
        labels[j as usize] == PARAPET && above > tol && above <= FACE_SLAB
    };
    ctx.tree.knn_filtered(p, ctx.p.reexamine_k, ctx.tol * ctx.tol, in_slab, buf);
    if buf.len() < min_points {
        return None;
    }
    let face: Vec<Vec3> = buf.iter().map(|e| ctx.points[e.1 as usize]).collect();
    let (n, d) = crate::geometry::pca::fit_plane_nondegenerate(&face)?;
    if n.dot(ctx.up).abs() > ctx.p.horizontal_deg.to_radians().sin() {
        return None;
    }
    let rms = (face.iter().map(|q| (n.dot(*q) - d).powi(2)).sum::<f32>() / face.len() as f32).sqrt();
    Some(Face { n, d, rms })
}

/// Propose setting to parapet the road-level deck points on the face of the parapet above them.
pub fn propose(ctx: &Context, model: &PlaneModel, labels: &[Label], props: &mut Proposals, rep: &mut RefineReport) {
    if model.top.is_none() || !labels.contains(&PARAPET) {
        return;
    }
    let (points, tol) = (ctx.points, model.road_tol);
    // Cells of [`FACE_SLAB`] within one cell of a parapet point: a face's foot has the face's
    // next rows straight above it, within the slab, so a point outside them is no foot, and
    // most of the road is answered by one lookup, without a query. (Cells of a voxel let in
    // the road a metre or two either side of a long bridge's railing, whose queries over a
    // voxel found no face: 21 s on a 5M-point cable-stayed scan, against 0.21 s now.)
    let cell = |q: Vec3| {
        let g = q / FACE_SLAB;
        (g.x.floor() as i64, g.y.floor() as i64, g.z.floor() as i64)
    };
    let parapet_cells: FastSet<(i64, i64, i64)> = (0..labels.len()).filter(|&i| labels[i] == PARAPET).map(|i| cell(points[i])).collect();
    let near_parapet: FastSet<(i64, i64, i64)> = parapet_cells.iter().flat_map(|&c| std::iter::once(c).chain(neighbours_26(c))).collect();
    let road_level: Vec<u32> = (0..labels.len() as u32)
        .into_par_iter()
        .filter(|&i| {
            let q = points[i as usize];
            labels[i as usize] == DECK
                && near_parapet.contains(&cell(q))
                && model.on_deck(q)
                && model.road_at(q).is_some_and(|ht| {
                    let h = ctx.height(q);
                    h >= ht - tol && h <= ht + ctx.p.deck_bottom_tol
                })
        })
        .collect();
    let on_face: Vec<bool> = road_level
        .par_iter()
        .map_init(Vec::new, |buf, &i| {
            let q = points[i as usize];
            face_above(ctx, labels, q, MIN_FACE_POINTS, buf).is_some_and(|f| (f.n.dot(q) - f.d).abs() <= (FACE_SIGMAS * f.rms).max(NOISE_FLOOR))
        })
        .collect();
    for (&i, on) in road_level.iter().zip(on_face) {
        if on && props.claim(i, Proposal::Set(PARAPET)) {
            rep.face_foot += 1;
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use crate::geometry::Vec3;
    use crate::segment3d::refine::context::{DECK, PARAPET};
    use crate::segment3d::refine::refine;
    use crate::segment3d::refine::tests::{only, patch};

    /// A road (deck) at z 0, 20 x 4 m at 0.05 m, whose last row before the kerb is 2 cm from
    /// it; a kerb's upright face (parapet) at y 4 from 1 cm to 0.25 m at 3 cm, with a scanner's
    /// scatter of ±2 mm across it; and `slope` of the face (0: upright).
    pub(crate) fn road_and_kerb(slope: f32) -> (Vec<Vec3>, Vec<bool>) {
        let mut pts = Vec::new();
        patch(&mut pts, Vec3::ZERO, Vec3::X * 0.05, Vec3::Y * 0.05, 400, 80);
        patch(&mut pts, Vec3::new(0.0, 3.98, 0.0), Vec3::X * 0.05, Vec3::Y, 400, 1);
        let n_road = pts.len();
        for a in 0..400 {
            for b in 0..9 {
                let z = 0.01 + 0.03 * b as f32;
                let scatter = if (a + b) % 2 == 0 { 0.002 } else { -0.002 };
                pts.push(Vec3::new(a as f32 * 0.05, 4.0 + scatter + slope * z, z));
            }
        }
        let face = (0..pts.len()).map(|i| i >= n_road).collect();
        (pts, face)
    }

    #[test]
    fn a_kerbs_foot_voted_deck_at_the_roads_height_becomes_parapet_and_the_road_beside_it_stays() {
        let (pts, face) = road_and_kerb(0.0);
        let truth: Vec<_> = face.iter().map(|&f| if f { PARAPET } else { DECK }).collect();
        // The face's lowest row, 1 cm up, voted deck: at the road's height.
        let mut lab = truth.clone();
        let foot: Vec<usize> = (0..pts.len()).filter(|&i| face[i] && pts[i].z < 0.02).collect();
        for &i in &foot {
            lab[i] = DECK;
        }
        let r = refine(&pts, &mut lab, Vec3::Z, 0.3, &only("face_foot"));
        assert_eq!(r.face_foot, foot.len(), "{r:?}");
        assert_eq!(lab, truth, "the road 2 cm in front of the face stays deck: {r:?}");
    }

    #[test]
    fn the_foot_of_a_sloping_face_is_left_alone() {
        // A kerb face leaning back 1 in 1 (45°): not upright, so no face over its foot.
        let (pts, face) = road_and_kerb(1.0);
        let mut lab: Vec<_> = face.iter().map(|&f| if f { PARAPET } else { DECK }).collect();
        for (i, q) in pts.iter().enumerate() {
            if face[i] && q.z < 0.02 {
                lab[i] = DECK;
            }
        }
        let before = lab.clone();
        let r = refine(&pts, &mut lab, Vec3::Z, 0.3, &only("face_foot"));
        assert_eq!((r.face_foot, &lab), (0, &before), "{r:?}");
    }
}

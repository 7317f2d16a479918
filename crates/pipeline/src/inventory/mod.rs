//! The component inventory of a labelled scan: what an asset register or a BrIM model takes in.
//!
//! Two levels, both in world coordinates (metres, the scan's own system):
//! - per class ([`ClassSummary`]): point count, axis-aligned box, upright oriented box and its
//!   length, width and height;
//! - per component instance ([`Instance`], built by [`instances`]): each pier column, pier
//!   cap, deck span, parapet run, tower, cable, suspender and light, with an id an inspector
//!   reads (`P2.1` is the first column of pier line 2 counted left to right looking along the
//!   bridge axis), its box, its station along the axis, its side, the pier line it belongs to,
//!   and the instances it touches and rests on.
//!
//! [`ifc`] writes the instances as IFC 4.3 (IFC4X3_ADD2) and [`geojson`] as footprints.
//!
//! Boxes are upright (bridges are built with vertical members): the vertical axis is the
//! bridge frame's up, the horizontal axes come from PCA of the points projected on the plane
//! normal to it; `length` is the larger horizontal extent, `width` the smaller, `height` the
//! vertical one. A cable's box is therefore the box of its sag, not a tube along it.

pub mod geojson;
pub mod ifc;
pub mod instances;

use serde::{Deserialize, Serialize};

use crate::cloud::{Crs, PointCloud};
use crate::geometry::Vec3;
use crate::labels::Label;

pub use instances::{build, build_for_labelled, InventoryParams};

/// An upright oriented box in world coordinates.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Obb {
    /// Centre.
    pub center: [f64; 3],
    /// Unit axes: the length direction, the width direction (both normal to up), up.
    pub axes: [[f64; 3]; 3],
    /// Full extents along the axes: length, width, height.
    pub extents: [f64; 3],
}

/// Main dimensions of a box.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Dimensions {
    /// Larger horizontal extent.
    pub length: f64,
    /// Smaller horizontal extent.
    pub width: f64,
    /// Vertical extent.
    pub height: f64,
}

/// An axis-aligned box in world coordinates.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Aabb {
    /// Minimum corner.
    pub min: [f64; 3],
    /// Maximum corner.
    pub max: [f64; 3],
}

/// One class over the whole scan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClassSummary {
    /// Label id.
    pub id: u8,
    /// Class name.
    pub name: String,
    /// Points labelled with it.
    pub points: usize,
    /// Axis-aligned box.
    pub aabb: Aabb,
    /// Upright oriented box.
    pub obb: Obb,
    /// Its dimensions.
    pub dimensions: Dimensions,
}

/// Which side of the deck's centreline, looking along the bridge axis (increasing station).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    /// Left.
    Left,
    /// Right.
    Right,
}

/// One component instance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Instance {
    /// Id: `P{line}.{k}` pier column, `P{line}.C[k]` pier cap, `S{k}` deck span, `PL{k}` /
    /// `PR{k}` parapet run, `T{k}` tower, `CL{k}` / `CR{k}` cable, `HL{k}` / `HR{k}` suspender,
    /// `LL{k}` / `LR{k}` light; numbered by station, columns left to right.
    pub id: String,
    /// Class name.
    pub class: String,
    /// Label id.
    pub label: u8,
    /// Points in it.
    pub points: usize,
    /// Mean of its points.
    pub centroid: [f64; 3],
    /// Upright oriented box.
    pub obb: Obb,
    /// Its dimensions.
    pub dimensions: Dimensions,
    /// Station range along the bridge axis, metres from the first structure point.
    pub station: [f64; 2],
    /// Side of the deck's centreline (parapets, cables, suspenders, lights).
    pub side: Option<Side>,
    /// The pier line (`P{line}`) a column or cap belongs to.
    pub group: Option<String>,
    /// Ids of the instances whose points come within the connection gap of its points.
    pub touches: Vec<String>,
    /// Ids of the touching instances it rests on (it is above them where they meet): a cap
    /// on its columns, a span on caps, a parapet on its span.
    pub on: Vec<String>,
}

/// A pier line (a bent, a wall pier, a hammerhead): the columns and caps of one support.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PierLine {
    /// `P1` ... `Pn` by station.
    pub id: String,
    /// Mean station of its members, metres.
    pub station: f64,
    /// Ids of its columns, left to right.
    pub columns: Vec<String>,
    /// Ids of its caps.
    pub caps: Vec<String>,
}

/// The whole inventory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Inventory {
    /// Points in the scan.
    pub points: usize,
    /// Always "metres".
    pub units: String,
    /// What the coordinates are.
    pub coordinates: String,
    /// The input's coordinate system, when it declared one.
    pub crs: Option<Crs>,
    /// The connection gap used to split classes into instances, metres.
    pub gap: f64,
    /// Per class.
    pub classes: Vec<ClassSummary>,
    /// Pier lines by station.
    pub pier_lines: Vec<PierLine>,
    /// Instances; a point's `instance` property is its index here (-1: none).
    pub instances: Vec<Instance>,
    /// Per class, points in pieces too small to be an instance (fewer than
    /// `inventory.min_points`), which get instance -1.
    pub unassigned: std::collections::BTreeMap<String, usize>,
}

/// Upright box of `idx`'s points of `cloud` in the frame (`axis`, `across`, `up`, all unit,
/// orthogonal), in world coordinates. `idx` must not be empty.
pub fn upright_box(cloud: &PointCloud, idx: &[usize], axis: Vec3, across: Vec3, up: Vec3) -> (Obb, Dimensions) {
    let (a, b, u) = (axis.as_dvec3(), across.as_dvec3(), up.as_dvec3());
    // Frame coordinates (local, f64), then the horizontal PCA angle.
    let q = |i: usize| {
        let p = cloud.points[i].as_dvec3();
        (p.dot(a), p.dot(b), p.dot(u))
    };
    let ((mx, my), angle, _, _) = plan_pca(idx.iter().map(|&i| {
        let (x, y, _) = q(i);
        (x, y)
    }));
    let (ca, sa) = (angle.cos(), angle.sin());
    let (mut u0, mut u1, mut v0, mut v1, mut z0, mut z1) =
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for &i in idx {
        let (x, y, z) = q(i);
        let (dx, dy) = (x - mx, y - my);
        let (s, t) = (dx * ca + dy * sa, -dx * sa + dy * ca);
        u0 = u0.min(s);
        u1 = u1.max(s);
        v0 = v0.min(t);
        v1 = v1.max(t);
        z0 = z0.min(z);
        z1 = z1.max(z);
    }
    let (uc, vc, zc) = ((u0 + u1) / 2.0, (v0 + v1) / 2.0, (z0 + z1) / 2.0);
    // Box axes in the frame's horizontal plane, then in world directions.
    let d1 = a * ca + b * sa;
    let d2 = -a * sa + b * ca;
    let center_local = a * (mx + uc * ca - vc * sa) + b * (my + uc * sa + vc * ca) + u * zc;
    let center = cloud.origin + center_local;
    let (eu, ev, ez) = (u1 - u0, v1 - v0, z1 - z0);
    let (length, width, dl, dw) = if eu >= ev { (eu, ev, d1, d2) } else { (ev, eu, d2, -d1) };
    let obb = Obb { center: center.to_array(), axes: [dl.to_array(), dw.to_array(), u.to_array()], extents: [length, width, ez] };
    (obb, Dimensions { length, width, height: ez })
}

/// Principal axes of plan coordinates `(x, y)` (at least one): their mean, the angle from x of
/// the larger-variance axis, and the (unnormalised) variances along x and y.
pub(crate) fn plan_pca(xy: impl Iterator<Item = (f64, f64)> + Clone) -> ((f64, f64), f64, f64, f64) {
    let (mut n, mut mx, mut my) = (0.0, 0.0, 0.0);
    for (x, y) in xy.clone() {
        n += 1.0;
        mx += x;
        my += y;
    }
    let (mx, my) = (mx / n, my / n);
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for (x, y) in xy {
        let (dx, dy) = (x - mx, y - my);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    ((mx, my), 0.5 * (2.0 * sxy).atan2(sxx - syy), sxx, syy)
}

/// Per-class summaries of `labels` over `cloud` (`other` included), in the frame of `up` and
/// `axis` (any horizontal axis gives the same boxes; it only fixes the PCA's reference).
pub fn class_summaries(cloud: &PointCloud, labels: &[Label], up: Vec3, axis: Vec3) -> Vec<ClassSummary> {
    let (axis, across, up) = instances::orthonormal(up, axis);
    let mut out = Vec::new();
    for c in Label::all() {
        let idx: Vec<usize> = (0..labels.len()).filter(|&i| labels[i] == c).collect();
        if idx.is_empty() {
            continue;
        }
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for &i in &idx {
            let p = cloud.points[i];
            for (k, x) in [p.x, p.y, p.z].into_iter().enumerate() {
                lo[k] = lo[k].min(x as f64);
                hi[k] = hi[k].max(x as f64);
            }
        }
        let o = cloud.origin.to_array();
        let w = |p: [f64; 3]| [o[0] + p[0], o[1] + p[1], o[2] + p[2]];
        let (obb, dimensions) = upright_box(cloud, &idx, axis, across, up);
        out.push(ClassSummary { id: c.id(), name: c.to_string(), points: idx.len(), aabb: Aabb { min: w(lo), max: w(hi) }, obb, dimensions });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::DVec3;

    pub(crate) fn cloud_of(points: Vec<Vec3>, origin: DVec3) -> PointCloud {
        PointCloud {
            origin,
            points,
            color: None,
            intensity: None,
            attributes: Vec::new(),
            source: crate::cloud::SourceInfo::generated(crate::cloud::ScalarType::F32),
        }
    }

    #[test]
    fn a_rotated_slab_has_its_true_length_width_and_height() {
        // A 20 x 4 x 1 m slab rotated by 30 degrees about z, at a georeferenced offset.
        let a = 30f32.to_radians();
        let mut points = Vec::new();
        for i in 0..=40 {
            for j in 0..=8 {
                for k in 0..=2 {
                    let (x, y, z) = (i as f32 * 0.5 - 10.0, j as f32 * 0.5 - 2.0, k as f32 * 0.5);
                    points.push(Vec3::new(x * a.cos() - y * a.sin(), x * a.sin() + y * a.cos(), z));
                }
            }
        }
        let n = points.len();
        let cloud = cloud_of(points, DVec3::new(500_000.0, 5_000_000.0, 10.0));
        let inv = class_summaries(&cloud, &vec![crate::labels::DECK; n], Vec3::Z, Vec3::X);
        let d = &inv[0].dimensions;
        assert!((d.length - 20.0).abs() < 1e-3 && (d.width - 4.0).abs() < 1e-3 && (d.height - 1.0).abs() < 1e-3, "{d:?}");
        let c = inv[0].obb.center;
        assert!((c[0] - 500_000.0).abs() < 1e-3 && (c[1] - 5_000_000.0).abs() < 1e-3 && (c[2] - 10.5).abs() < 1e-3, "{c:?}");
        // The length axis is the slab's own direction (either sign).
        let l = inv[0].obb.axes[0];
        assert!((l[0] * a.cos() as f64 + l[1] * a.sin() as f64).abs() > 0.9999, "{l:?}");
    }
}

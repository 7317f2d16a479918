//! Synthetic laser-scanned bridges: the project's own test and benchmark data.
//!
//! A bridge is built procedurally from solids (oriented boxes, capped cylinders, spheres),
//! each carrying its true label, colour and reflectance. It is then scanned by simulated
//! terrestrial laser scanning: from several scanner stations, rays on a regular
//! azimuth/elevation grid are cast, the first hit becomes a point with Gaussian range noise.
//! Occlusion shadows and range-dependent density are therefore real, as in a field scan.
//!
//! Entry point: [`generate`]. Deterministic per [`SynthParams`] (seeded streams per station,
//! results concatenated in station order, independent of rayon's schedule).
//!
//! Kinds:
//! - [`BridgeKind::Beam`]: reinforced-concrete beam/slab road bridges after the Cambridgeshire
//!   highway bridges: 2-4 spans of 15-30 m, deck slab with girders beneath (labelled deck),
//!   solid or railing parapets, pier lines of 1-4 round or rectangular columns (skew allowed)
//!   under pier caps; abutments, wing walls, approach embankments and ground are `other`.
//! - [`BridgeKind::Suspension`]: towers standing on piers, parabolic main cables and
//!   backstays, suspenders, deck, railing parapets, street lights; anchorages, approaches and
//!   ground are `other`.
//! - [`BridgeKind::CableStayed`]: a main span of 150-300 m (`--span` up to 600 m) between two
//!   pylons, H-shaped (two vertical legs, cross beams) or A-shaped (inclined legs meeting above
//!   the deck), standing on piers; two planes of straight stay cables (labelled cable) fanned
//!   from anchorages along the pylon head to the deck edges every 8-15 m on both sides of each
//!   pylon; side spans of 0.35-0.45 of the main span with end piers and, on some seeds, an
//!   auxiliary pier in each; a streamlined box deck, railing parapets, street lights. No pier
//!   caps, no suspenders.
//!
//! The target point count is met by a calibration pass at a coarse angular step: the hit
//! count scales with the inverse square of the step.
#![deny(missing_docs)]

use rayon::prelude::*;

use pipeline::cloud::{AttrData, Attribute, PointCloud, ScalarType, SourceInfo};
use pipeline::geometry::{DVec3, Rng, Vec3};
use pipeline::labels::{Class, Label};
use pipeline::progress::Progress;

/// `FromStr` for a choice enum: case-insensitive, `-` read as `_`, and an error that names
/// what was parsed and the choices.
macro_rules! choice_from_str {
    ($ty:ident, $what:literal, $expected:literal, { $($pat:pat => $variant:ident,)+ }) => {
        impl std::str::FromStr for $ty {
            type Err = String;
            fn from_str(s: &str) -> Result<Self, String> {
                match s.to_ascii_lowercase().replace('-', "_").as_str() {
                    $($pat => Ok($ty::$variant),)+
                    _ => Err(format!(concat!("unknown ", $what, " {:?}; expected ", $expected), s)),
                }
            }
        }
    };
}

/// Which family of bridge to build.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BridgeKind {
    /// Multi-span RC beam/slab bridge.
    Beam,
    /// Suspension bridge.
    Suspension,
    /// Cable-stayed bridge.
    CableStayed,
}

choice_from_str!(BridgeKind, "bridge kind", "beam, suspension or cable_stayed", {
    "beam" => Beam,
    "suspension" => Suspension,
    "cable_stayed" | "cablestayed" => CableStayed,
});

/// Parameters of a synthetic scan.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SynthParams {
    /// Bridge family.
    pub kind: BridgeKind,
    /// Seed: the same seed gives the same bridge and the same points.
    pub seed: u64,
    /// Approximate number of points wanted.
    pub points: u64,
    /// Add trees and vehicles (labelled other).
    pub clutter: bool,
    /// Place the bridge at a large world offset (UTM-like, x ~ 5e5, y ~ 5e6).
    pub georef: bool,
    /// Emit red/green/blue.
    pub color: bool,
    /// Range noise standard deviation at 50 m, metres (grows linearly with range).
    pub noise: f64,
    /// Span length, metres: the main span of a suspension bridge (default drawn in
    /// 100-160 m), each span of a beam bridge (default drawn in 15-30 m per span). The seed's
    /// other draws are unchanged, so `--span` varies only the length.
    #[serde(default)]
    pub span: Option<f64>,
    /// Where the scanner stands (see [`Layout`]).
    #[serde(default)]
    pub layout: Layout,
    /// Deck cross-section of a beam bridge (see [`DeckSection`]); suspension bridges have
    /// their own.
    #[serde(default)]
    pub deck: DeckSection,
    /// Pier style of a beam bridge (see [`PierStyle`]).
    #[serde(default)]
    pub pier: PierStyle,
    /// Skew of a beam bridge's pier lines, degrees (0-45): the angle between a pier line and
    /// the perpendicular to the axis. `None`: the seed's draw (half the seeds square, the
    /// others within ±30°). The seed's draws are made either way, so only the skew changes.
    #[serde(default)]
    pub skew: Option<f64>,
    /// Vertical alignment of the road (see [`Profile`]); any kind of bridge.
    #[serde(default)]
    pub profile: Profile,
    /// Abutments of a beam bridge (see [`Abutment`]).
    #[serde(default)]
    pub abutment: Abutment,
}

/// How a beam bridge's deck ends on its abutments.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Abutment {
    /// The girders sit on a seat: a thin wall under the deck's end, up to the girders' bottom
    /// (the suite's tuning abutments).
    #[default]
    Seat,
    /// Integral: the deck's end is cast into a 1 m thick end wall (other) that rises to the
    /// slab's underside, so the girders come out of the wall's face with no joint and the
    /// deck/abutment boundary runs across continuous concrete.
    Integral,
}

choice_from_str!(Abutment, "abutment", "seat or integral", {
    "seat" => Seat,
    "integral" => Integral,
});

/// Vertical alignment: the road's height along the bridge.
///
/// The scan is made of the level bridge and every point is then lifted by the profile's
/// height at its station, fully at and above half the deck's underside height and in
/// proportion below it down to 0.1 m above the ground (so the ground stays where it is, columns stay vertical and stretch,
/// caps and everything above move with the deck). Beyond the deck's ends the profile goes on
/// along its end tangent (the approaches). The scanner's rays were cast in the level scene, so
/// shadows are those of the level bridge: a small error for grades of a few percent, and the
/// points' geometry is exact.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Profile {
    /// Level road (the suite's tuning alignment).
    #[default]
    Flat,
    /// A constant 4 % grade along the whole bridge.
    Grade,
    /// A crest curve: a parabola from +5 % to -5 % over the deck's length (the middle is
    /// 1.25 % of the length above the ends).
    Crest,
    /// A sag curve: the crest upside down.
    Sag,
}

impl Profile {
    /// Height added at station `t` in [0, 1] along a deck of length `len` (tangent beyond).
    fn height(self, t: f64, len: f64) -> f64 {
        let (g, e) = (0.05, 0.04);
        let crest = |t: f64| {
            let tc = t.clamp(0.0, 1.0);
            // Parabola with slopes ±g at the ends: h(t) = g len t (1 - t), continued by its tangents.
            g * len * tc * (1.0 - tc) + g * len * (t - tc) * if t > 1.0 { -1.0 } else { 1.0 }
        };
        match self {
            Profile::Flat => 0.0,
            Profile::Grade => e * len * (t - 0.5),
            Profile::Crest => crest(t),
            Profile::Sag => -crest(t),
        }
    }
}

choice_from_str!(Profile, "profile", "flat, grade, crest or sag", {
    "flat" => Flat,
    "grade" => Grade,
    "crest" => Crest,
    "sag" => Sag,
});

/// Deck cross-section of a beam bridge. Every section keeps the seed's other draws, so
/// `--deck box` changes only the deck.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DeckSection {
    /// A slab on 3-6 rectangular girders (the suite's tuning section).
    #[default]
    Girders,
    /// A single-cell box girder: the slab cantilevers out over two inclined webs and a bottom
    /// slab half the deck's width; the soffit is the narrow bottom slab plus the wings' underside
    /// one box depth higher, not one plane.
    Box,
    /// A voided slab: one slab as deep as slab and girders together, its flat soffit 0.5 m
    /// inside the deck edges on each side (the voids are inside the concrete: a scan sees a
    /// thick solid slab with a wide flat underside and no girders).
    Voided,
    /// A haunched slab: as deep as the voided slab over the supports, its soffit curving up
    /// (a parabola) to 0.6 of that depth higher at mid-span: the underside is curved, not a
    /// plane.
    Haunched,
}

choice_from_str!(DeckSection, "deck section", "girders, box, voided or haunched", {
    "girders" => Girders,
    "box" => Box,
    "voided" => Voided,
    "haunched" => Haunched,
});

/// Pier style of a beam bridge. Every style keeps the seed's other draws.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PierStyle {
    /// Drawn by the seed: 1-4 round or rectangular columns under a rectangular cap (the
    /// suite's tuning piers).
    #[default]
    Columns,
    /// One column under a long cap whose underside steps up towards its tips (a cantilevered
    /// hammerhead, 1.65 times the drawn cap depth), so the cap's bottom is not one plane.
    Hammerhead,
    /// A wall nearly the deck's width and no cap: the girders sit on the wall (there is no
    /// pier cap class in the scan).
    Wall,
}

choice_from_str!(PierStyle, "pier style", "columns, hammerhead or wall", {
    "columns" => Columns,
    "hammerhead" => Hammerhead,
    "wall" => Wall,
});

/// Scanner layout: which stations scan the bridge.
///
/// The standard layout is the one the suite was tuned on (stations on both banks, under the
/// spans and on the deck). The others take away or replace stations, as field surveys do.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Layout {
    /// Both banks, under the spans and on the deck.
    #[default]
    Standard,
    /// Only the stations on one bank (y < 0 side) and on the deck.
    OneBank,
    /// Every other station of the standard layout.
    Few,
    /// Mobile mapping: a trajectory along the deck, a scan line every 5 m at 2 m above the
    /// road, 80 m range, nothing from the ground.
    Mobile,
    /// Top-down pass (UAV-like): stations 35 m above the deck on a line along the axis, every
    /// 20 m, looking down (elevations -85° to -10°).
    Uav,
}

choice_from_str!(Layout, "layout", "standard, one_bank, few, mobile or uav", {
    "standard" => Standard,
    "one_bank" => OneBank,
    "few" => Few,
    "mobile" => Mobile,
    "uav" => Uav,
});

impl Default for SynthParams {
    fn default() -> Self {
        SynthParams {
            kind: BridgeKind::Beam,
            seed: 1,
            points: 1_000_000,
            clutter: false,
            georef: false,
            color: true,
            noise: 0.003,
            span: None,
            layout: Layout::Standard,
            deck: DeckSection::Girders,
            pier: PierStyle::Columns,
            skew: None,
            profile: Profile::Flat,
            abutment: Abutment::Seat,
        }
    }
}

/// A primitive solid.
#[derive(Clone, Debug)]
pub enum Shape {
    /// Oriented box: centre, orthonormal axes, half extents along them.
    Box {
        /// Centre.
        c: DVec3,
        /// Unit axes.
        ax: [DVec3; 3],
        /// Half extents.
        h: DVec3,
    },
    /// Capped cylinder from `a` along unit `d` for `len`, radius `r`.
    Cyl {
        /// Base centre.
        a: DVec3,
        /// Unit axis.
        d: DVec3,
        /// Length.
        len: f64,
        /// Radius.
        r: f64,
    },
    /// Sphere.
    Sphere {
        /// Centre.
        c: DVec3,
        /// Radius.
        r: f64,
    },
}

impl Shape {
    /// Axis-aligned box between two corners.
    pub fn aabox(lo: DVec3, hi: DVec3) -> Shape {
        Shape::Box { c: (lo + hi) * 0.5, ax: [DVec3::X, DVec3::Y, DVec3::Z], h: (hi - lo).abs() * 0.5 }
    }

    /// Box with its first axis rotated by `yaw` about +z.
    pub fn yawed_box(c: DVec3, h: DVec3, yaw: f64) -> Shape {
        let (s, co) = yaw.sin_cos();
        Shape::Box { c, ax: [DVec3::new(co, s, 0.0), DVec3::new(-s, co, 0.0), DVec3::Z], h }
    }

    /// Cylinder between two points.
    pub fn cyl(a: DVec3, b: DVec3, r: f64) -> Shape {
        let v = b - a;
        let len = v.length();
        Shape::Cyl { a, d: v / len.max(1e-12), len, r }
    }

    fn bounds(&self) -> (DVec3, DVec3) {
        match self {
            Shape::Box { c, ax, h } => {
                let e = ax[0].abs() * h.x + ax[1].abs() * h.y + ax[2].abs() * h.z;
                (*c - e, *c + e)
            }
            Shape::Cyl { a, d, len, r } => {
                let b = *a + *d * *len;
                // Exact extent of a capped cylinder: r * sqrt(1 - d_i^2) per axis.
                let e = DVec3::new((1.0 - d.x * d.x).max(0.0).sqrt(), (1.0 - d.y * d.y).max(0.0).sqrt(), (1.0 - d.z * d.z).max(0.0).sqrt()) * *r;
                (a.min(b) - e, a.max(b) + e)
            }
            Shape::Sphere { c, r } => (*c - DVec3::splat(*r), *c + DVec3::splat(*r)),
        }
    }

    /// Nearest hit with t in (t_min, t_max): (t, outward normal).
    fn hit(&self, o: DVec3, d: DVec3, t_min: f64, t_max: f64) -> Option<(f64, DVec3)> {
        match self {
            Shape::Box { c, ax, h } => {
                let lo_ = o - *c;
                let mut t0 = t_min;
                let mut t1 = t_max;
                let mut n_axis = 0usize;
                let mut n_sign = 1.0;
                for i in 0..3 {
                    let oi = lo_.dot(ax[i]);
                    let di = d.dot(ax[i]);
                    let hi = h[i];
                    if di.abs() < 1e-15 {
                        if oi.abs() > hi {
                            return None;
                        }
                        continue;
                    }
                    let inv = 1.0 / di;
                    let mut ta = (-hi - oi) * inv;
                    let mut tb = (hi - oi) * inv;
                    let mut sign = -1.0;
                    if ta > tb {
                        std::mem::swap(&mut ta, &mut tb);
                        sign = 1.0;
                    }
                    if ta > t0 {
                        t0 = ta;
                        n_axis = i;
                        n_sign = sign;
                    }
                    t1 = t1.min(tb);
                    if t0 > t1 {
                        return None;
                    }
                }
                if t0 <= t_min {
                    return None; // origin inside the box
                }
                Some((t0, ax[n_axis] * n_sign))
            }
            Shape::Cyl { a, d: ax, len, r } => {
                let mut best: Option<(f64, DVec3)> = None;
                let oc = o - *a;
                let dd = d - *ax * d.dot(*ax);
                let od = oc - *ax * oc.dot(*ax);
                let qa = dd.length_squared();
                if qa > 1e-18 {
                    let qb = 2.0 * dd.dot(od);
                    let qc = od.length_squared() - r * r;
                    let disc = qb * qb - 4.0 * qa * qc;
                    if disc >= 0.0 {
                        let sq = disc.sqrt();
                        for t in [(-qb - sq) / (2.0 * qa), (-qb + sq) / (2.0 * qa)] {
                            if t > t_min && t < t_max {
                                let p = oc + d * t;
                                let s = p.dot(*ax);
                                if (0.0..=*len).contains(&s) {
                                    let n = (p - *ax * s) / *r;
                                    best = Some((t, n));
                                    break;
                                }
                            }
                        }
                    }
                }
                let dn = d.dot(*ax);
                if dn.abs() > 1e-15 {
                    for (s0, n) in [(0.0, -*ax), (*len, *ax)] {
                        let t = (s0 - oc.dot(*ax)) / dn;
                        if t > t_min && t < best.map_or(t_max, |b| b.0) {
                            let p = oc + d * t;
                            if (p - *ax * s0).length_squared() <= r * r {
                                best = Some((t, n));
                            }
                        }
                    }
                }
                best
            }
            Shape::Sphere { c, r } => {
                let oc = o - *c;
                let b = oc.dot(d);
                let cc = oc.length_squared() - r * r;
                let disc = b * b - cc;
                if disc < 0.0 {
                    return None;
                }
                let sq = disc.sqrt();
                for t in [-b - sq, -b + sq] {
                    if t > t_min && t < t_max {
                        return Some((t, (oc + d * t) / *r));
                    }
                }
                None
            }
        }
    }
}

/// A solid with its truth label and surface properties.
#[derive(Clone, Debug)]
pub struct Solid {
    /// Geometry.
    pub shape: Shape,
    /// True label id.
    pub label: Label,
    /// Base colour.
    pub color: [u8; 3],
    /// Laser reflectance in 0..1.
    pub reflect: f32,
}

/// A scanner position.
#[derive(Clone, Copy, Debug)]
pub struct Station {
    /// Position.
    pub pos: DVec3,
    /// Maximum range, metres.
    pub range: f64,
    /// Lowest elevation angle, radians.
    pub el_min: f64,
}

/// A built bridge, ready to be scanned.
#[derive(Clone, Debug)]
pub struct Scene {
    /// Every solid.
    pub solids: Vec<Solid>,
    /// Ground plane z = 0 inside this xy rectangle (min, max).
    pub ground: (DVec3, DVec3),
    /// Scanner stations.
    pub stations: Vec<Station>,
    bvh: Bvh,
}

#[derive(Clone, Debug)]
struct Node {
    lo: DVec3,
    hi: DVec3,
    /// Leaf: first index into `order`; inner: index of the left child (right = left + 1).
    first: u32,
    /// Leaf: count (> 0); inner: 0.
    count: u32,
}

#[derive(Clone, Debug, Default)]
struct Bvh {
    nodes: Vec<Node>,
    order: Vec<u32>,
}

impl Bvh {
    fn build(solids: &[Solid]) -> Bvh {
        let boxes: Vec<(DVec3, DVec3)> = solids.iter().map(|s| s.shape.bounds()).collect();
        let mut order: Vec<u32> = (0..solids.len() as u32).collect();
        let mut nodes = vec![Node { lo: DVec3::ZERO, hi: DVec3::ZERO, first: 0, count: 0 }];
        let mut stack = vec![(0usize, 0usize, order.len())];
        while let Some((ni, start, end)) = stack.pop() {
            let mut lo = DVec3::splat(f64::INFINITY);
            let mut hi = DVec3::splat(f64::NEG_INFINITY);
            for &i in &order[start..end] {
                lo = lo.min(boxes[i as usize].0);
                hi = hi.max(boxes[i as usize].1);
            }
            nodes[ni].lo = lo;
            nodes[ni].hi = hi;
            if end - start <= 4 {
                nodes[ni].first = start as u32;
                nodes[ni].count = (end - start) as u32;
                continue;
            }
            let ext = hi - lo;
            let axis = if ext.x >= ext.y && ext.x >= ext.z {
                0
            } else if ext.y >= ext.z {
                1
            } else {
                2
            };
            let mid = (start + end) / 2;
            order[start..end].select_nth_unstable_by(mid - start, |&a, &b| {
                let ca = (boxes[a as usize].0[axis] + boxes[a as usize].1[axis]) * 0.5;
                let cb = (boxes[b as usize].0[axis] + boxes[b as usize].1[axis]) * 0.5;
                ca.total_cmp(&cb)
            });
            let left = nodes.len();
            nodes.push(Node { lo, hi, first: 0, count: 0 });
            nodes.push(Node { lo, hi, first: 0, count: 0 });
            nodes[ni].first = left as u32;
            nodes[ni].count = 0;
            stack.push((left, start, mid));
            stack.push((left + 1, mid, end));
        }
        Bvh { nodes, order }
    }
}

/// Slab test of a ray against an AABB; the entry distance when it is below `t_max`.
#[inline]
fn ray_box(o: DVec3, inv: DVec3, lo: DVec3, hi: DVec3, t_max: f64) -> Option<f64> {
    let t1 = (lo - o) * inv;
    let t2 = (hi - o) * inv;
    let tmin = t1.min(t2).max_element().max(0.0);
    let tmax = t1.max(t2).min_element().min(t_max);
    (tmin <= tmax).then_some(tmin)
}

/// What a ray hit.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    /// Distance along the (unit) ray.
    pub t: f64,
    /// Outward surface normal.
    pub normal: DVec3,
    /// Index of the solid, or `usize::MAX` for the ground.
    pub solid: usize,
}

impl Scene {
    /// Assemble a scene and build its acceleration structure.
    pub fn new(solids: Vec<Solid>, ground: (DVec3, DVec3), stations: Vec<Station>) -> Scene {
        let bvh = Bvh::build(&solids);
        Scene { solids, ground, stations, bvh }
    }

    /// Nearest hit of the ray `o + t d` (d unit) with t in (1e-6, t_max).
    pub fn cast(&self, o: DVec3, d: DVec3, t_max: f64) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        let mut t_best = t_max;
        // Ground plane z = 0 within its rectangle.
        if d.z < -1e-12 {
            let t = -o.z / d.z;
            if t > 1e-6 && t < t_best {
                let p = o + d * t;
                let (lo, hi) = self.ground;
                if p.x >= lo.x && p.x <= hi.x && p.y >= lo.y && p.y <= hi.y {
                    t_best = t;
                    best = Some(Hit { t, normal: DVec3::Z, solid: usize::MAX });
                }
            }
        }
        if self.bvh.nodes.is_empty() || self.solids.is_empty() {
            return best;
        }
        let inv = DVec3::new(1.0 / d.x, 1.0 / d.y, 1.0 / d.z);
        let mut stack = [0u32; 64];
        let mut sp = 0usize;
        let root = &self.bvh.nodes[0];
        if ray_box(o, inv, root.lo, root.hi, t_best).is_none() {
            return best;
        }
        stack[sp] = 0;
        sp += 1;
        while sp > 0 {
            sp -= 1;
            let node = &self.bvh.nodes[stack[sp] as usize];
            if node.count > 0 {
                for &si in &self.bvh.order[node.first as usize..(node.first + node.count) as usize] {
                    if let Some((t, n)) = self.solids[si as usize].shape.hit(o, d, 1e-6, t_best) {
                        t_best = t;
                        best = Some(Hit { t, normal: n, solid: si as usize });
                    }
                }
                continue;
            }
            let l = node.first as usize;
            let (a, b) = (&self.bvh.nodes[l], &self.bvh.nodes[l + 1]);
            let ta = ray_box(o, inv, a.lo, a.hi, t_best);
            let tb = ray_box(o, inv, b.lo, b.hi, t_best);
            // Push the farther child first so the nearer is visited first.
            match (ta, tb) {
                (Some(x), Some(y)) => {
                    let (near, far) = if x <= y { (l, l + 1) } else { (l + 1, l) };
                    stack[sp] = far as u32;
                    stack[sp + 1] = near as u32;
                    sp += 2;
                }
                (Some(_), None) => {
                    stack[sp] = l as u32;
                    sp += 1;
                }
                (None, Some(_)) => {
                    stack[sp] = (l + 1) as u32;
                    sp += 1;
                }
                (None, None) => {}
            }
        }
        best
    }
}

const CONCRETE: [u8; 3] = [172, 168, 158];
const ASPHALT: [u8; 3] = [62, 62, 64];
const STEEL: [u8; 3] = [78, 80, 86];
const GROUND: [u8; 3] = [98, 112, 72];

struct Builder<'a> {
    solids: Vec<Solid>,
    rng: &'a mut Rng,
}

impl Builder<'_> {
    fn add(&mut self, shape: Shape, class: Class, color: [u8; 3], reflect: f32) {
        // Per-solid colour variation, as weathering differs between members.
        let v = self.rng.range(-8.0, 8.0);
        let color = color.map(|c| (c as f64 + v).clamp(0.0, 255.0) as u8);
        self.solids.push(Solid { shape, label: class.label(), color, reflect });
    }

    fn concrete(&mut self, shape: Shape, class: Class) {
        self.add(shape, class, CONCRETE, 0.55);
    }

    /// Concrete without the per-solid colour draw, for the variant members, so that the
    /// seed's later draws (and so the rest of the bridge) stay those of the default.
    fn concrete_fixed(&mut self, shape: Shape, class: Class) {
        self.solids.push(Solid { shape, label: class.label(), color: CONCRETE, reflect: 0.55 });
    }

    /// Consume `n` draws, as the default members a variant replaces would have.
    fn skip_draws(&mut self, n: usize) {
        for _ in 0..n {
            self.rng.f64();
        }
    }

    /// Railing parapet along x from x0 to x1 at lateral position y, on a deck top at z.
    fn railing(&mut self, x0: f64, x1: f64, y: f64, z: f64, height: f64) {
        let post = self.rng.range(1.5, 2.5);
        let n = ((x1 - x0) / post).floor().max(1.0) as usize;
        let steel = [96, 100, 104];
        // Low concrete plinth (kerb) under the railing, part of the parapet.
        self.concrete(Shape::aabox(DVec3::new(x0, y - 0.2, z), DVec3::new(x1, y + 0.2, z + 0.25)), Class::Parapet);
        for k in 0..=n {
            let x = x0 + (x1 - x0) * k as f64 / n as f64;
            self.add(Shape::aabox(DVec3::new(x - 0.06, y - 0.06, z + 0.25), DVec3::new(x + 0.06, y + 0.06, z + height)), Class::Parapet, steel, 0.4);
        }
        for (zr, hh) in [(z + height - 0.06, 0.06), (z + height * 0.55, 0.04)] {
            self.add(Shape::aabox(DVec3::new(x0, y - hh, zr - hh), DVec3::new(x1, y + hh, zr + hh)), Class::Parapet, steel, 0.4);
        }
    }

    fn tree(&mut self, x: f64, y: f64) {
        let h = self.rng.range(3.0, 6.0);
        let r = self.rng.range(1.8, 3.5);
        self.add(Shape::cyl(DVec3::new(x, y, -0.2), DVec3::new(x, y, h), 0.2), Class::Other, [92, 70, 50], 0.3);
        self.add(Shape::Sphere { c: DVec3::new(x, y, h + r * 0.7), r }, Class::Other, [52, 96, 44], 0.35);
    }

    fn vehicle(&mut self, x: f64, y: f64, z: f64, yaw: f64) {
        let palette = [[200, 30, 30], [30, 60, 170], [230, 230, 230], [30, 30, 30], [200, 180, 40]];
        let c = palette[self.rng.int(0, 4) as usize];
        let (l, w, h) = (self.rng.range(4.0, 5.0), self.rng.range(1.7, 2.0), self.rng.range(1.4, 1.9));
        self.add(Shape::yawed_box(DVec3::new(x, y, z + h * 0.5 + 0.2), DVec3::new(l * 0.5, w * 0.5, h * 0.5), yaw), Class::Other, c, 0.6);
    }

    /// Street lights every `spacing` along `x` (first at half a spacing), poles `pole_h` high at
    /// `y = ±inset` (both sides, or the -y side only), arms reaching 1.6 m over the road.
    fn street_lights(&mut self, x: (f64, f64), spacing: f64, pole_h: f64, inset: f64, both: bool, z_d: f64) {
        let n_l = ((x.1 - x.0) / spacing).floor() as usize;
        let light_color = [70, 90, 80];
        for k in 0..n_l {
            let xk = x.0 + spacing * (k as f64 + 0.5);
            for s in [-1.0, 1.0] {
                if s > 0.0 && !both {
                    continue;
                }
                let y = s * inset;
                self.add(Shape::cyl(DVec3::new(xk, y, z_d), DVec3::new(xk, y, z_d + pole_h), 0.1), Class::Light, light_color, 0.4);
                let yi = y - s * 1.6;
                self.add(
                    Shape::aabox(DVec3::new(xk - 0.05, y.min(yi), z_d + pole_h - 0.1), DVec3::new(xk + 0.05, y.max(yi), z_d + pole_h)),
                    Class::Light,
                    light_color,
                    0.4,
                );
                self.add(
                    Shape::aabox(DVec3::new(xk - 0.3, yi - 0.15, z_d + pole_h - 0.3), DVec3::new(xk + 0.3, yi + 0.15, z_d + pole_h - 0.05)),
                    Class::Light,
                    [200, 200, 190],
                    0.7,
                );
            }
        }
    }

    /// Trees beside a long bridge (|y| from `y_in` to `half_w - 4`) and vehicles on its deck.
    fn clutter(&mut self, x: (f64, f64), y_in: f64, half_w: f64, width: f64, z_d: f64) {
        for _ in 0..self.rng.int(6, 14) {
            let xt = self.rng.range(x.0 - 20.0, x.1 + 20.0);
            let sd = if self.rng.chance(0.5) { -1.0 } else { 1.0 };
            let y = sd * self.rng.range(y_in, half_w - 4.0);
            self.tree(xt, y);
        }
        for _ in 0..self.rng.int(2, 6) {
            let xv = self.rng.range(x.0 + 5.0, x.1 - 5.0);
            let y = if self.rng.chance(0.5) { -width / 4.0 } else { width / 4.0 };
            self.vehicle(xv, y, z_d, 0.0);
        }
    }

    /// The end of a long bridge's scene: clutter (when asked) beyond `outer_y` (the
    /// outermost member's |y|) and on the deck, the stations, and ground from `ground_x`
    /// widened by the margin.
    fn finish_long_bridge(mut self, x: (f64, f64), outer_y: f64, width: f64, z_d: f64, clutter: bool, ground_x: (f64, f64)) -> Scene {
        let margin = 40.0;
        let half_w = outer_y + margin;
        if clutter {
            self.clutter(x, outer_y + 8.0, half_w, width, z_d);
        }
        let stations = self.long_bridge_stations(x, outer_y, width, z_d);
        let ground = (DVec3::new(ground_x.0 - margin, -half_w, 0.0), DVec3::new(ground_x.1 + margin, half_w, 0.0));
        Scene::new(self.solids, ground, stations)
    }

    /// Stations of a long bridge: five on each bank 25-35 m beyond `y_edge`, four on the deck.
    fn long_bridge_stations(&mut self, x: (f64, f64), y_edge: f64, width: f64, z_d: f64) -> Vec<Station> {
        let mut stations = Vec::new();
        for s in [-1.0, 1.0] {
            let d = self.rng.range(25.0, 35.0);
            for k in 0..5 {
                let xs = x.0 - 10.0 + (x.1 - x.0 + 20.0) * k as f64 / 4.0;
                stations.push(Station { pos: DVec3::new(xs, s * (y_edge + d), 1.6), range: 350.0, el_min: (-40f64).to_radians() });
            }
        }
        for k in 0..4 {
            let xs = x.0 + (x.1 - x.0) * (0.125 + 0.25 * k as f64);
            let y = if k % 2 == 0 { -width / 5.0 } else { width / 5.0 };
            stations.push(Station { pos: DVec3::new(xs, y, z_d + 1.6), range: 350.0, el_min: (-75f64).to_radians() });
        }
        stations
    }
}

/// Build a beam bridge along +x from 0 to its length. Returns (solids, ground, stations).
fn beam(rng: &mut Rng, p: &SynthParams) -> Scene {
    let (clutter, span, deck, pier) = (p.clutter, p.span, p.deck, p.pier);
    let n_spans = rng.int(2, 4) as usize;
    let spans: Vec<f64> = (0..n_spans).map(|_| rng.range(15.0, 30.0)).map(|s| span.map_or(s, |l| l * s / 22.5)).collect();
    let len: f64 = spans.iter().sum();
    let width = rng.range(8.0, 14.0);
    let slab = rng.range(0.25, 0.4);
    let girder_d = rng.range(0.8, 1.3);
    let clearance = rng.range(5.0, 7.0);
    let z_soffit = clearance; // girder bottom
    let z_slab = z_soffit + girder_d;
    let z_top = z_slab + slab;
    let mut b = Builder { solids: Vec::new(), rng };

    // Deck: slab, surfacing, girders (all deck).
    b.concrete(Shape::aabox(DVec3::new(0.0, -width / 2.0, z_slab), DVec3::new(len, width / 2.0, z_top - 0.05)), Class::Deck);
    b.add(Shape::aabox(DVec3::new(0.0, -width / 2.0 + 0.5, z_top - 0.05), DVec3::new(len, width / 2.0 - 0.5, z_top)), Class::Deck, ASPHALT, 0.25);
    let n_girders = b.rng.int(3, 6) as usize;
    let gw = b.rng.range(0.35, 0.6);
    match deck {
        DeckSection::Girders => {
            for k in 0..n_girders {
                let y = -width * 0.4 + width * 0.8 * k as f64 / (n_girders - 1) as f64;
                b.concrete(Shape::aabox(DVec3::new(0.0, y - gw / 2.0, z_soffit), DVec3::new(len, y + gw / 2.0, z_slab)), Class::Deck);
            }
        }
        DeckSection::Box => {
            b.skip_draws(n_girders);
            // Bottom slab half the deck's width; webs from its edges up to the slab at 0.6 of
            // the width, 0.35 m thick.
            let (wb, wt, t) = (width * 0.5, width * 0.6, 0.35);
            b.concrete_fixed(Shape::aabox(DVec3::new(0.0, -wb / 2.0, z_soffit), DVec3::new(len, wb / 2.0, z_soffit + 0.25)), Class::Deck);
            for side in [-1.0, 1.0] {
                let (lo, hi) = (DVec3::new(0.0, side * wb / 2.0, z_soffit), DVec3::new(0.0, side * wt / 2.0, z_slab));
                let up = (hi - lo).normalize();
                let c = DVec3::new(len / 2.0, (lo.y + hi.y) / 2.0 - side * t / 2.0 * up.z, (lo.z + hi.z) / 2.0 + side * t / 2.0 * up.y);
                let h = DVec3::new(len / 2.0, (hi - lo).length() / 2.0, t / 2.0);
                b.concrete_fixed(Shape::Box { c, ax: [DVec3::X, up, DVec3::X.cross(up)], h }, Class::Deck);
            }
        }
        DeckSection::Voided => {
            b.skip_draws(n_girders);
            let hw = width / 2.0 - 0.5;
            b.concrete_fixed(Shape::aabox(DVec3::new(0.0, -hw, z_soffit), DVec3::new(len, hw, z_slab)), Class::Deck);
        }
        DeckSection::Haunched => {
            b.skip_draws(n_girders);
            let hw = width / 2.0 - 0.5;
            let rise = 0.6 * (z_slab - z_soffit);
            // Per span, segments of about 1 m whose undersides are the parabola's chords.
            let mut x0 = 0.0;
            for s in &spans {
                let n = s.ceil().max(4.0) as usize;
                let soffit = |k: usize| {
                    let t = k as f64 / n as f64;
                    DVec3::new(x0 + s * t, 0.0, z_soffit + rise * 4.0 * t * (1.0 - t))
                };
                for k in 0..n {
                    let (a, e) = (soffit(k), soffit(k + 1));
                    let dir = (e - a).normalize();
                    let up = dir.cross(DVec3::Y);
                    // Deep enough to reach into the slab above its lowest end.
                    let depth = z_slab - a.z.max(e.z) + 0.1;
                    let c = (a + e) * 0.5 + up * (depth / 2.0);
                    let h = DVec3::new((e - a).length() / 2.0 + 0.01, hw, depth / 2.0);
                    b.concrete_fixed(Shape::Box { c, ax: [dir, DVec3::Y, up], h }, Class::Deck);
                }
                x0 += s;
            }
        }
    }

    // Parapets.
    let solid = b.rng.chance(0.5);
    let ph = b.rng.range(0.9, 1.2);
    for side in [-1.0, 1.0] {
        if solid {
            let t = b.rng.range(0.25, 0.4);
            let y0 = side * (width / 2.0 - t / 2.0);
            b.concrete(Shape::aabox(DVec3::new(0.0, y0 - t / 2.0, z_top - 0.05), DVec3::new(len, y0 + t / 2.0, z_top + ph)), Class::Parapet);
        } else {
            b.railing(0.0, len, side * (width / 2.0 - 0.25), z_top - 0.05, ph);
        }
    }

    // Pier lines at the interior supports.
    let drawn = if b.rng.chance(0.5) { b.rng.range(-30f64, 30.0) } else { 0.0 };
    let skew = p.skew.unwrap_or(drawn).to_radians();
    let n_cols = b.rng.int(1, 4) as usize;
    let round = b.rng.chance(0.5);
    let cap_h = b.rng.range(0.7, 1.2);
    let cap_w = b.rng.range(0.9, 1.4);
    let mut x = 0.0;
    let mut pier_xs = Vec::new();
    for s in &spans[..n_spans - 1] {
        x += s;
        pier_xs.push(x);
        let cap_len = width * 0.85 / skew.cos();
        // Cap: first axis across the bridge, rotated by the skew.
        let across = DVec3::new(skew.sin(), skew.cos(), 0.0);
        let along = DVec3::new(skew.cos(), -skew.sin(), 0.0);
        let cz = z_soffit - cap_h / 2.0;
        b.concrete(
            Shape::Box { c: DVec3::new(x, 0.0, cz), ax: [across, along, DVec3::Z], h: DVec3::new(cap_len / 2.0, cap_w / 2.0, cap_h / 2.0) },
            Class::PierCap,
        );
        let z_col = z_soffit - cap_h;
        if pier != PierStyle::Columns {
            // The cap and the columns' draws, then the variant, whose members draw nothing.
            let extra = if n_cols == 1 { 0 } else { n_cols };
            b.solids.pop();
            b.skip_draws(n_cols + extra);
            pier_variant(&mut b, pier, DVec3::new(x, 0.0, 0.0), across, along, z_soffit, cap_len, cap_w, cap_h, round);
            continue;
        }
        for k in 0..n_cols {
            let f = if n_cols == 1 { 0.0 } else { -0.5 + k as f64 / (n_cols - 1) as f64 };
            let c = DVec3::new(x, 0.0, 0.0) + across * (f * cap_len * 0.75);
            if n_cols == 1 {
                // A single wide wall-like column.
                b.concrete(
                    Shape::Box {
                        c: DVec3::new(c.x, c.y, z_col / 2.0 - 0.25),
                        ax: [across, along, DVec3::Z],
                        h: DVec3::new(cap_len * 0.3, cap_w * 0.4, z_col / 2.0 + 0.25),
                    },
                    Class::Pier,
                );
            } else if round {
                let r = b.rng.range(0.35, 0.6).min(cap_w * 0.45);
                b.concrete(Shape::cyl(DVec3::new(c.x, c.y, -0.5), DVec3::new(c.x, c.y, z_col), r), Class::Pier);
            } else {
                let hw = b.rng.range(0.3, 0.45);
                b.concrete(
                    Shape::Box {
                        c: DVec3::new(c.x, c.y, z_col / 2.0 - 0.25),
                        ax: [across, along, DVec3::Z],
                        h: DVec3::new(hw, (cap_w * 0.4).min(hw * 1.5), z_col / 2.0 + 0.25),
                    },
                    Class::Pier,
                );
            }
        }
    }

    // Abutments, wing walls, approach embankments (other).
    let aw = width + 1.0;
    for (x0, dir) in [(0.0, -1.0), (len, 1.0)] {
        // Abutment wall under the deck end, then the approach embankment behind it.
        let joint = x0 + dir * 0.05;
        let (wall_in, wall_top) = match p.abutment {
            Abutment::Seat => (0.3, z_soffit),
            Abutment::Integral => (1.0, z_slab),
        };
        b.concrete(Shape::aabox(DVec3::new(joint, -aw / 2.0, -0.5), DVec3::new(x0 - dir * wall_in, aw / 2.0, wall_top)), Class::Other);
        let wing = b.rng.range(6.0, 10.0);
        for side in [-1.0, 1.0] {
            b.concrete(
                Shape::aabox(DVec3::new(joint, side * aw / 2.0 - 0.2, -0.5), DVec3::new(joint + dir * wing, side * aw / 2.0 + 0.2, z_top + 0.6)),
                Class::Other,
            );
        }
        let emb = 18.0;
        b.add(Shape::aabox(DVec3::new(joint, -aw / 2.0 + 0.2, -0.5), DVec3::new(joint + dir * emb, aw / 2.0 - 0.2, z_top)), Class::Other, [80, 78, 74], 0.3);
    }

    let margin = 22.0;
    let half_w = width / 2.0 + margin;
    if clutter {
        let n_trees = b.rng.int(4, 10);
        for _ in 0..n_trees {
            let x = b.rng.range(-15.0, len + 15.0);
            let side = if b.rng.chance(0.5) { -1.0 } else { 1.0 };
            let y = side * b.rng.range(width / 2.0 + 6.0, half_w - 3.0);
            b.tree(x, y);
        }
        let n_cars = b.rng.int(1, 4);
        for _ in 0..n_cars {
            let x = b.rng.range(3.0, len - 3.0);
            let y = if b.rng.chance(0.5) { -width / 4.0 } else { width / 4.0 };
            b.vehicle(x, y, z_top, 0.0);
        }
        // A vehicle on the road below, between the piers.
        if let Some(&px) = pier_xs.first() {
            let x = px - spans[0] * 0.5;
            let y = b.rng.range(-3.0, 3.0);
            b.vehicle(x, y, 0.0, std::f64::consts::FRAC_PI_2);
        }
    }

    // Stations: both sides on the ground, under the spans, and on the deck.
    let mut stations = Vec::new();
    for side in [-1.0, 1.0] {
        let d = b.rng.range(9.0, 16.0);
        let n = n_spans + 1;
        for k in 0..n {
            let x = -4.0 + (len + 8.0) * k as f64 / (n - 1) as f64;
            stations.push(Station { pos: DVec3::new(x, side * (width / 2.0 + d), 1.6), range: 120.0, el_min: (-40f64).to_radians() });
        }
    }
    let mut sx = 0.0;
    for s in &spans {
        stations.push(Station { pos: DVec3::new(sx + s * 0.5, b.rng.range(-1.0, 1.0), 1.6), range: 120.0, el_min: (-40f64).to_radians() });
        sx += s;
    }
    for k in 0..2 {
        let x = len * (0.25 + 0.5 * k as f64);
        stations.push(Station {
            pos: DVec3::new(x, if k == 0 { -width / 5.0 } else { width / 5.0 }, z_top + 1.6),
            range: 120.0,
            el_min: (-75f64).to_radians(),
        });
    }
    let ground = (DVec3::new(-margin, -half_w, 0.0), DVec3::new(len + margin, half_w, 0.0));
    Scene::new(b.solids, ground, stations)
}

/// A hammerhead or wall pier line at `base` (ground level) under a deck soffit at `z_soffit`,
/// with the drawn cap's length, width and depth (see [`PierStyle`]).
#[allow(clippy::too_many_arguments)] // the drawn pier line, passed as drawn
fn pier_variant(b: &mut Builder, style: PierStyle, base: DVec3, across: DVec3, along: DVec3, z_soffit: f64, cap_len: f64, cap_w: f64, cap_h: f64, round: bool) {
    let boxed = |c: DVec3, h: DVec3| Shape::Box { c, ax: [across, along, DVec3::Z], h };
    match style {
        PierStyle::Columns => unreachable!("drawn by beam()"),
        PierStyle::Hammerhead => {
            let w = cap_w * 1.2;
            // The full-length top, then three steps narrowing towards the column.
            let mut z = z_soffit - cap_h * 0.6;
            b.concrete_fixed(boxed(DVec3::new(base.x, base.y, z + cap_h * 0.3), DVec3::new(cap_len / 2.0, w / 2.0, cap_h * 0.3)), Class::PierCap);
            for f in [0.8, 0.6, 0.4] {
                let hz = cap_h * 0.35 / 2.0;
                b.concrete_fixed(boxed(DVec3::new(base.x, base.y, z - hz), DVec3::new(cap_len * f / 2.0, w / 2.0, hz)), Class::PierCap);
                z -= cap_h * 0.35;
            }
            if round {
                b.concrete_fixed(Shape::cyl(DVec3::new(base.x, base.y, -0.5), DVec3::new(base.x, base.y, z), w * 0.4), Class::Pier);
            } else {
                b.concrete_fixed(boxed(DVec3::new(base.x, base.y, (z - 0.5) / 2.0), DVec3::new(cap_len * 0.12, w * 0.4, (z + 0.5) / 2.0)), Class::Pier);
            }
        }
        PierStyle::Wall => {
            b.concrete_fixed(
                boxed(DVec3::new(base.x, base.y, (z_soffit - 0.5) / 2.0), DVec3::new(cap_len * 0.95 / 2.0, cap_w * 0.35, (z_soffit + 0.5) / 2.0)),
                Class::Pier,
            );
        }
    }
}

/// Build a suspension bridge along +x; towers at 0 and the main span.
fn suspension(rng: &mut Rng, clutter: bool, span: Option<f64>) -> Scene {
    let main = rng.range(100.0, 160.0);
    let main = span.unwrap_or(main);
    let side = main * rng.range(0.3, 0.42);
    let width = rng.range(12.0, 17.0);
    let depth = rng.range(1.3, 2.0);
    let z_d = rng.range(15.0, 22.0); // deck top
    let sag = main / rng.range(9.0, 11.0);
    let tower_h = sag + rng.range(6.0, 10.0); // above the deck
    let z_t = z_d + tower_h;
    let cable_y = width / 2.0 + 1.2;
    let cable_r = rng.range(0.3, 0.45);
    let (x_start, x_end) = (-side, main + side);
    let mut b = Builder { solids: Vec::new(), rng };

    // Deck: box girder + surfacing.
    b.add(Shape::aabox(DVec3::new(x_start, -width / 2.0, z_d - depth), DVec3::new(x_end, width / 2.0, z_d - 0.05)), Class::Deck, [150, 150, 146], 0.5);
    b.add(Shape::aabox(DVec3::new(x_start, -width / 2.0 + 0.6, z_d - 0.05), DVec3::new(x_end, width / 2.0 - 0.6, z_d)), Class::Deck, ASPHALT, 0.25);

    // Piers: under each tower (tower stands on it) and at the deck ends.
    let pier_top = z_d - depth - 0.8;
    let tower_color = if b.rng.chance(0.5) { [176, 70, 52] } else { [182, 178, 168] };
    for xt in [0.0, main] {
        b.concrete(Shape::aabox(DVec3::new(xt - 3.0, -cable_y - 2.5, -1.0), DVec3::new(xt + 3.0, cable_y + 2.5, pier_top)), Class::Pier);
        // Tower: two legs from the pier top and two cross beams above the deck.
        let leg = b.rng.range(2.2, 3.0) / 2.0;
        for s in [-1.0, 1.0] {
            let y = s * cable_y;
            b.add(Shape::aabox(DVec3::new(xt - leg, y - leg, pier_top), DVec3::new(xt + leg, y + leg, z_t)), Class::Tower, tower_color, 0.5);
        }
        for zc in [z_d + tower_h * 0.45, z_t - 1.5] {
            b.add(Shape::aabox(DVec3::new(xt - leg * 0.8, -cable_y, zc - 1.0), DVec3::new(xt + leg * 0.8, cable_y, zc + 1.0)), Class::Tower, tower_color, 0.5);
        }
        // Cross beam under the deck carrying it at the tower (part of the tower).
        b.add(Shape::aabox(DVec3::new(xt - leg * 0.8, -cable_y, pier_top), DVec3::new(xt + leg * 0.8, cable_y, z_d - depth)), Class::Tower, tower_color, 0.5);
    }
    for xe in [x_start + 2.0, x_end - 2.0] {
        for s in [-1.0, 1.0] {
            b.concrete(Shape::cyl(DVec3::new(xe, s * width * 0.3, -0.5), DVec3::new(xe, s * width * 0.3, z_d - depth), 0.9), Class::Pier);
        }
    }

    // Approaches at deck level with the cable anchorages on them (other).
    let anchor_x = [x_start - 12.0, x_end + 12.0];
    for (ax, dir) in [(anchor_x[0], -1.0), (anchor_x[1], 1.0)] {
        let x_edge = if dir < 0.0 { x_start } else { x_end };
        b.add(
            Shape::aabox(DVec3::new(x_edge.min(x_edge + dir * 30.0), -width / 2.0, -1.0), DVec3::new(x_edge.max(x_edge + dir * 30.0), width / 2.0, z_d)),
            Class::Other,
            [84, 80, 76],
            0.3,
        );
        for s in [-1.0, 1.0] {
            let y = s * cable_y;
            b.concrete(Shape::aabox(DVec3::new(ax - 4.0, y - 2.0, -1.0), DVec3::new(ax + 4.0, y + 2.0, z_d + 2.5)), Class::Other);
        }
    }

    // Main cables (parabola between tower tops) and backstays, sampled as cylinder chains.
    let seg = 2.5;
    for s in [-1.0, 1.0] {
        let y = s * cable_y;
        let z_main = |x: f64| z_t - sag * (1.0 - (2.0 * x / main - 1.0).powi(2));
        let n = (main / seg).ceil() as usize;
        for k in 0..n {
            let (xa, xb) = (main * k as f64 / n as f64, main * (k + 1) as f64 / n as f64);
            b.add(Shape::cyl(DVec3::new(xa, y, z_main(xa)), DVec3::new(xb, y, z_main(xb)), cable_r), Class::Cable, STEEL, 0.35);
        }
        for (xt, xa) in [(0.0, anchor_x[0]), (main, anchor_x[1])] {
            let (p0, p1) = (DVec3::new(xt, y, z_t), DVec3::new(xa, y, z_d + 2.0));
            let n = ((p1 - p0).length() / seg).ceil() as usize;
            let stay_sag = (p1 - p0).length() / 60.0;
            let at = |f: f64| p0 + (p1 - p0) * f - DVec3::Z * (4.0 * stay_sag * f * (1.0 - f));
            for k in 0..n {
                b.add(Shape::cyl(at(k as f64 / n as f64), at((k + 1) as f64 / n as f64), cable_r), Class::Cable, STEEL, 0.35);
            }
        }
        // Suspenders every `spacing` metres along the main span, with outrigger beams.
        let spacing = b.rng.range(6.0, 10.0);
        let n_s = (main / spacing).floor() as usize;
        for k in 1..n_s {
            let x = main * k as f64 / n_s as f64;
            let zc = z_main(x) - cable_r;
            b.add(Shape::cyl(DVec3::new(x, y, z_d - 0.3), DVec3::new(x, y, zc), 0.06), Class::Suspender, [60, 62, 66], 0.3);
            let (ya, yb) = if s < 0.0 { (y - 0.3, -width / 2.0) } else { (width / 2.0, y + 0.3) };
            b.add(Shape::aabox(DVec3::new(x - 0.3, ya, z_d - 0.8), DVec3::new(x + 0.3, yb, z_d - 0.3)), Class::Deck, [150, 150, 146], 0.5);
        }
    }

    // Railing parapets and street lights.
    let ph = b.rng.range(1.0, 1.3);
    for s in [-1.0, 1.0] {
        b.railing(x_start, x_end, s * (width / 2.0 - 0.3), z_d - 0.05, ph);
    }
    let light_sp = b.rng.range(25.0, 35.0);
    let both = b.rng.chance(0.6);
    let pole_h = b.rng.range(8.0, 10.0);
    b.street_lights((x_start, x_end), light_sp, pole_h, width / 2.0 - 0.9, both, z_d);

    b.finish_long_bridge((x_start, x_end), cable_y, width, z_d, clutter, (anchor_x[0], anchor_x[1]))
}

/// A box from `a` to `b` (its long axis), `hx` half-thick along the bridge axis and `hy` across.
fn member(a: DVec3, b: DVec3, hx: f64, hy: f64) -> Shape {
    let d = (b - a).normalize();
    let across = DVec3::X.cross(d).normalize();
    Shape::Box { c: (a + b) * 0.5, ax: [DVec3::X, d, across], h: DVec3::new(hx, (b - a).length() / 2.0, hy) }
}

/// Build a cable-stayed bridge along +x: pylons at x = 0 and x = main.
fn cable_stayed(rng: &mut Rng, clutter: bool, span: Option<f64>) -> Scene {
    let main = span.unwrap_or(rng.range(150.0, 300.0));
    let side = main * rng.range(0.35, 0.45);
    let width = rng.range(14.0, 20.0);
    let depth = rng.range(2.0, 3.0);
    let z_d = rng.range(15.0, 25.0); // deck top
    let tower_h = main * rng.range(0.2, 0.25); // pylon above the deck
    let z_t = z_d + tower_h;
    let a_frame = rng.chance(0.4);
    let auxiliary = rng.chance(0.5);
    let stay_sp = rng.range(8.0, 15.0);
    let stay_r = rng.range(0.08, 0.15);
    let plane_y = width / 2.0 - 0.4; // the stays' deck anchorages, just inside the edge
    let (x_start, x_end) = (-side, main + side);
    let mut b = Builder { solids: Vec::new(), rng };

    // Deck: a streamlined box with sloped soffit edges, and surfacing.
    let bottom = width * 0.6;
    b.add(Shape::aabox(DVec3::new(x_start, -bottom / 2.0, z_d - depth), DVec3::new(x_end, bottom / 2.0, z_d - 0.05)), Class::Deck, [150, 150, 146], 0.5);
    for s in [-1.0, 1.0] {
        let (lo, hi) = (DVec3::new(x_start, s * bottom / 2.0, z_d - depth), DVec3::new(x_start, s * width / 2.0, z_d - 0.4));
        let up = (hi - lo).normalize();
        let len = x_end - x_start;
        let c = DVec3::new(x_start + len / 2.0, (lo.y + hi.y) / 2.0, (lo.z + hi.z) / 2.0);
        b.add(
            Shape::Box { c, ax: [DVec3::X, up, DVec3::X.cross(up)], h: DVec3::new(len / 2.0, (hi - lo).length() / 2.0, 0.2) },
            Class::Deck,
            [150, 150, 146],
            0.5,
        );
        b.add(
            Shape::aabox(DVec3::new(x_start, s * width / 2.0 - s * 0.8, z_d - 0.45), DVec3::new(x_end, s * width / 2.0, z_d - 0.05)),
            Class::Deck,
            [150, 150, 146],
            0.5,
        );
    }
    b.add(Shape::aabox(DVec3::new(x_start, -width / 2.0 + 0.6, z_d - 0.05), DVec3::new(x_end, width / 2.0 - 0.6, z_d)), Class::Deck, ASPHALT, 0.25);

    // Pylons on piers.
    let pier_top = z_d - depth - 0.8;
    let leg_y = width / 2.0 + 1.5; // the legs stand outside the deck
    let tower_color = if b.rng.chance(0.5) { [190, 186, 176] } else { [168, 172, 178] };
    let leg = b.rng.range(2.0, 3.2) / 2.0;
    let head = tower_h * b.rng.range(0.25, 0.35); // the stays' anchorage zone below the top
    for xt in [0.0, main] {
        b.concrete(Shape::aabox(DVec3::new(xt - 4.0, -leg_y - 3.0, -1.0), DVec3::new(xt + 4.0, leg_y + 3.0, pier_top)), Class::Pier);
        if a_frame {
            // Inclined legs meeting at a head column above the deck.
            let z_join = z_t - head;
            for s in [-1.0, 1.0] {
                let a = DVec3::new(xt, s * leg_y, pier_top);
                let t = DVec3::new(xt, s * leg, z_join);
                b.add(member(a, t, leg, leg), Class::Tower, tower_color, 0.5);
            }
            b.add(Shape::aabox(DVec3::new(xt - leg, -leg * 1.2, z_join - 1.0), DVec3::new(xt + leg, leg * 1.2, z_t)), Class::Tower, tower_color, 0.5);
        } else {
            for s in [-1.0, 1.0] {
                let y = s * leg_y;
                b.add(Shape::aabox(DVec3::new(xt - leg, y - leg, pier_top), DVec3::new(xt + leg, y + leg, z_t)), Class::Tower, tower_color, 0.5);
            }
            b.add(
                Shape::aabox(DVec3::new(xt - leg * 0.8, -leg_y, z_t - head - 2.0), DVec3::new(xt + leg * 0.8, leg_y, z_t - head)),
                Class::Tower,
                tower_color,
                0.5,
            );
        }
        // Cross beam under the deck at the pylon (part of the pylon).
        b.add(Shape::aabox(DVec3::new(xt - leg * 0.8, -leg_y, pier_top), DVec3::new(xt + leg * 0.8, leg_y, z_d - depth)), Class::Tower, tower_color, 0.5);

        // Stays: two planes, fanned from the head to the deck on both sides of the pylon.
        let n_main = ((main / 2.0 - 12.0) / stay_sp).floor().max(1.0) as usize;
        let n_side = ((side - 8.0) / stay_sp).floor().max(1.0) as usize;
        for dir in [-1.0, 1.0] {
            let towards_main = (xt == 0.0) == (dir > 0.0);
            let n = if towards_main { n_main } else { n_side };
            for k in 0..n {
                let x_deck = xt + dir * (12.0 + stay_sp * k as f64);
                // The outermost stay is anchored highest.
                let z_anchor = z_t - 1.0 - (head - 2.0) * (1.0 - (k + 1) as f64 / n as f64);
                for s in [-1.0, 1.0] {
                    let y_top = if a_frame { s * leg * 0.8 } else { s * leg_y };
                    let a = DVec3::new(xt + dir * leg, y_top, z_anchor);
                    let d = DVec3::new(x_deck, s * plane_y, z_d + 0.3);
                    let seg = 4.0;
                    let m = ((d - a).length() / seg).ceil() as usize;
                    for j in 0..m {
                        let (p0, p1) = (a + (d - a) * (j as f64 / m as f64), a + (d - a) * ((j + 1) as f64 / m as f64));
                        b.add(Shape::cyl(p0, p1, stay_r), Class::Cable, [214, 214, 206], 0.45);
                    }
                }
            }
        }
    }
    // End piers, and auxiliary piers in the side spans.
    let mut pier_xs = vec![x_start + 2.0, x_end - 2.0];
    if auxiliary {
        pier_xs.extend([-side * 0.5, main + side * 0.5]);
    }
    for xe in pier_xs {
        for s in [-1.0, 1.0] {
            b.concrete(Shape::cyl(DVec3::new(xe, s * bottom * 0.3, -0.5), DVec3::new(xe, s * bottom * 0.3, z_d - depth), 1.0), Class::Pier);
        }
    }
    // Approaches at deck level (other).
    for dir in [-1.0, 1.0] {
        let x_edge = if dir < 0.0 { x_start } else { x_end };
        b.add(
            Shape::aabox(DVec3::new(x_edge.min(x_edge + dir * 30.0), -width / 2.0, -1.0), DVec3::new(x_edge.max(x_edge + dir * 30.0), width / 2.0, z_d)),
            Class::Other,
            [84, 80, 76],
            0.3,
        );
    }

    // Railing parapets (inside the stays' anchorages) and street lights on the median side.
    let ph = b.rng.range(1.0, 1.3);
    for s in [-1.0, 1.0] {
        b.railing(x_start, x_end, s * (width / 2.0 - 1.2), z_d - 0.05, ph);
    }
    let light_sp = b.rng.range(25.0, 35.0);
    let pole_h = b.rng.range(8.0, 10.0);
    b.street_lights((x_start, x_end), light_sp, pole_h, width / 2.0 - 1.8, true, z_d);

    b.finish_long_bridge((x_start, x_end), leg_y, width, z_d, clutter, (x_start - 30.0, x_end + 30.0))
}

/// Build the scene for `params` (no scanning).
pub fn build_scene(params: &SynthParams) -> Scene {
    let mut rng = Rng::derive(params.seed, 0xB1D6E);
    let scene = match params.kind {
        BridgeKind::Beam => beam(&mut rng, params),
        BridgeKind::Suspension => suspension(&mut rng, params.clutter, params.span),
        BridgeKind::CableStayed => cable_stayed(&mut rng, params.clutter, params.span),
    };
    with_layout(scene, params.layout)
}

/// Replace or thin the standard stations of `scene` for `layout`.
fn with_layout(scene: Scene, layout: Layout) -> Scene {
    if layout == Layout::Standard {
        return scene;
    }
    // The deck's box: the road is its top.
    let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
    for s in scene.solids.iter().filter(|s| s.label == Class::Deck.label()) {
        let (a, b) = s.shape.bounds();
        lo = lo.min(a);
        hi = hi.max(b);
    }
    let line = |step: f64, z: f64, range: f64, el_min: f64| -> Vec<Station> {
        let n = ((hi.x - lo.x) / step).ceil().max(1.0) as usize;
        (0..=n).map(|k| Station { pos: DVec3::new(lo.x + (hi.x - lo.x) * k as f64 / n as f64, 0.0, z), range, el_min }).collect()
    };
    let stations = match layout {
        Layout::Standard => unreachable!("returned above"),
        Layout::OneBank => scene.stations.iter().copied().filter(|s| s.pos.y <= 0.0 || s.pos.z > 3.0).collect(),
        Layout::Few => scene.stations.iter().copied().step_by(2).collect(),
        Layout::Mobile => line(5.0, hi.z + 2.0, 80.0, (-75f64).to_radians()),
        Layout::Uav => line(20.0, hi.z + 35.0, 150.0, (-85f64).to_radians()),
    };
    Scene::new(scene.solids, scene.ground, stations)
}

/// One scanned point, in the scene frame.
#[derive(Clone, Copy)]
struct Sample {
    p: DVec3,
    label: Label,
    color: [u8; 3],
    intensity: u16,
}

const EL_MAX: f64 = 85.0 * std::f64::consts::PI / 180.0;

/// Scan one station at angular step `step` (radians).
fn scan_station(scene: &Scene, si: usize, step: f64, params: &SynthParams, keep: bool) -> (u64, Vec<Sample>) {
    let st = scene.stations[si];
    let n_az = (std::f64::consts::TAU / step).round().max(8.0) as usize;
    let n_el = ((EL_MAX - st.el_min) / step).round().max(2.0) as usize;
    let rows: Vec<(u64, Vec<Sample>)> = (0..n_az)
        .into_par_iter()
        .map(|ia| {
            let mut rng = Rng::derive(params.seed, ((si as u64) << 32) | ia as u64);
            let az = step * ia as f64;
            let (sa, ca) = az.sin_cos();
            let mut hits = 0u64;
            let mut out = Vec::new();
            for ie in 0..n_el {
                let el = st.el_min + step * ie as f64;
                let (se, ce) = el.sin_cos();
                let d = DVec3::new(ce * ca, ce * sa, se);
                let Some(h) = scene.cast(st.pos, d, st.range) else {
                    continue;
                };
                hits += 1;
                if !keep {
                    continue;
                }
                let sigma = params.noise * (0.5 + h.t / 100.0);
                let t = h.t + sigma * rng.normal();
                let p = st.pos + d * t;
                let cos_i = (-d.dot(h.normal)).abs().clamp(0.05, 1.0);
                let (label, base, refl) = if h.solid == usize::MAX {
                    (Class::Other.label(), GROUND, 0.35f32)
                } else {
                    let s = &scene.solids[h.solid];
                    (s.label, s.color, s.reflect)
                };
                let shade = 0.72 + 0.28 * cos_i;
                let jitter = rng.range(-7.0, 7.0);
                let color = base.map(|c| (c as f64 * shade + jitter).clamp(0.0, 255.0) as u8);
                let inten = refl as f64 * cos_i * (1.0 / (1.0 + h.t / 60.0)) * 60000.0 * (1.0 + 0.05 * rng.normal());
                out.push(Sample { p, label, color, intensity: inten.clamp(0.0, 65535.0) as u16 });
            }
            (hits, out)
        })
        .collect();
    let hits = rows.iter().map(|r| r.0).sum();
    let samples = rows.into_iter().flat_map(|r| r.1).collect();
    (hits, samples)
}

/// Lift the level scan's points to `profile` (see [`Profile`]): along x over the deck's
/// extent, fully from half the deck's underside height up.
fn lift_to_profile(scene: &Scene, profile: Profile, samples: &mut [Sample]) {
    if profile == Profile::Flat {
        return;
    }
    let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
    for s in scene.solids.iter().filter(|s| s.label == Class::Deck.label()) {
        let (a, b) = s.shape.bounds();
        lo = lo.min(a);
        hi = hi.max(b);
    }
    let len = (hi.x - lo.x).max(1.0);
    // Points up to 0.1 m above the ground (its range noise) stay put.
    let (z_keep, z_rigid) = (0.1, (lo.z * 0.5).max(0.5));
    for sm in samples {
        let share = ((sm.p.z - z_keep) / (z_rigid - z_keep)).clamp(0.0, 1.0);
        sm.p.z += profile.height((sm.p.x - lo.x) / len, len) * share;
    }
}

/// World offset and yaw for a seed: bridges point anywhere, and georeferenced ones sit at
/// UTM-like coordinates.
fn placement(params: &SynthParams) -> (DVec3, f64) {
    let mut rng = Rng::derive(params.seed, 0x6E0);
    let yaw = rng.range(0.0, std::f64::consts::PI);
    let offset = if params.georef { DVec3::new(rng.range(3.0e5, 7.0e5), rng.range(5.0e6, 5.9e6), rng.range(5.0, 120.0)) } else { DVec3::ZERO };
    (offset, yaw)
}

/// Generate a synthetic scan: every point labelled (attribute `label`), with `intensity`
/// (u16) and, unless disabled, `red`/`green`/`blue` (u8).
pub fn generate(params: &SynthParams, progress: &dyn Progress) -> PointCloud {
    let scene = build_scene(params);
    let (offset, yaw) = placement(params);
    // Calibration: hits at a coarse step, then choose the step for the target count.
    let coarse = 1.0f64.to_radians();
    progress.start("calibrating", scene.stations.len() as u64);
    let mut coarse_hits = 0u64;
    for si in 0..scene.stations.len() {
        coarse_hits += scan_station(&scene, si, coarse, params, false).0;
        progress.advance(1);
    }
    let target = params.points.max(100) as f64;
    let step = (coarse * (coarse_hits.max(1) as f64 / target).sqrt()).clamp(0.005f64.to_radians(), 5f64.to_radians());

    progress.start("scanning", scene.stations.len() as u64);
    let mut samples = Vec::new();
    for si in 0..scene.stations.len() {
        samples.extend(scan_station(&scene, si, step, params, true).1);
        progress.advance(1);
    }

    lift_to_profile(&scene, params.profile, &mut samples);
    let (s, c) = yaw.sin_cos();
    let origin = pipeline::cloud::origin_for(offset);
    let shift = offset - origin;
    let points: Vec<Vec3> = samples
        .iter()
        .map(|sm| {
            let p = DVec3::new(c * sm.p.x - s * sm.p.y, s * sm.p.x + c * sm.p.y, sm.p.z) + shift;
            p.as_vec3()
        })
        .collect();
    let mut attributes = Vec::new();
    if params.color {
        for (k, name) in ["red", "green", "blue"].iter().enumerate() {
            attributes.push(Attribute { name: name.to_string(), data: AttrData::U8(samples.iter().map(|s| s.color[k]).collect()) });
        }
    }
    attributes.push(Attribute { name: "intensity".into(), data: AttrData::U16(samples.iter().map(|s| s.intensity).collect()) });
    attributes.push(Attribute { name: "label".into(), data: AttrData::U8(samples.iter().map(|s| s.label.id()).collect()) });
    let mut source = SourceInfo::generated(if params.georef { ScalarType::F64 } else { ScalarType::F32 });
    source.detail = format!("synthetic {:?} bridge, seed {}", params.kind, params.seed).to_lowercase();
    source.comments.push(format!(
        "bridgeseg synth kind={} seed={} points={} clutter={} georef={} color={} noise={} span={} layout={:?} deck={:?} pier={:?} skew={} profile={:?} abutment={:?}",
        match params.kind {
            BridgeKind::Beam => "beam",
            BridgeKind::Suspension => "suspension",
            BridgeKind::CableStayed => "cable_stayed",
        },
        params.seed,
        params.points,
        params.clutter,
        params.georef,
        params.color,
        params.noise,
        params.span.map_or("default".to_string(), |s| s.to_string()),
        params.layout,
        params.deck,
        params.pier,
        params.skew.map_or("default".to_string(), |s| s.to_string()),
        params.profile,
        params.abutment
    ));
    let mut cloud = PointCloud { origin, points, color: None, intensity: None, attributes, source };
    cloud.derive_views();
    cloud
}

#[cfg(test)]
mod tests {
    use super::*;
    use pipeline::labels::histogram;
    use pipeline::progress::Silent;

    #[test]
    fn shapes_hit_where_expected() {
        let b = Shape::aabox(DVec3::new(-1.0, -1.0, -1.0), DVec3::new(1.0, 1.0, 1.0));
        let (t, n) = b.hit(DVec3::new(-5.0, 0.0, 0.0), DVec3::X, 1e-6, 100.0).unwrap();
        assert!((t - 4.0).abs() < 1e-9 && n == -DVec3::X, "{t} {n}");
        assert!(b.hit(DVec3::new(-5.0, 2.0, 0.0), DVec3::X, 1e-6, 100.0).is_none());
        let c = Shape::cyl(DVec3::ZERO, DVec3::new(0.0, 0.0, 10.0), 1.0);
        let (t, _) = c.hit(DVec3::new(-5.0, 0.0, 5.0), DVec3::X, 1e-6, 100.0).unwrap();
        assert!((t - 4.0).abs() < 1e-9, "{t}");
        let (t, n) = c.hit(DVec3::new(0.2, 0.0, 20.0), -DVec3::Z, 1e-6, 100.0).unwrap();
        assert!((t - 10.0).abs() < 1e-9 && n == DVec3::Z, "cap {t} {n}");
        assert!(c.hit(DVec3::new(-5.0, 0.0, 11.0), DVec3::X, 1e-6, 100.0).is_none());
        let s = Shape::Sphere { c: DVec3::ZERO, r: 2.0 };
        let (t, _) = s.hit(DVec3::new(0.0, -10.0, 0.0), DVec3::Y, 1e-6, 100.0).unwrap();
        assert!((t - 8.0).abs() < 1e-9);
    }

    #[test]
    fn bvh_agrees_with_brute_force() {
        let scene = build_scene(&SynthParams { kind: BridgeKind::Suspension, clutter: true, ..Default::default() });
        let mut rng = Rng::new(5);
        for k in 0..2000 {
            let st = scene.stations[k % scene.stations.len()].pos;
            let d = DVec3::new(rng.normal(), rng.normal(), rng.normal()).normalize();
            let fast = scene.cast(st, d, 400.0);
            let mut best: Option<(f64, usize)> = None;
            for (i, s) in scene.solids.iter().enumerate() {
                if let Some((t, _)) = s.shape.hit(st, d, 1e-6, best.map_or(400.0, |b| b.0)) {
                    best = Some((t, i));
                }
            }
            let fast_solid = fast.filter(|h| h.solid != usize::MAX);
            if let (Some(f), Some(b)) = (fast_solid, best) {
                assert!((f.t - b.0).abs() < 1e-9, "ray {k}: bvh t {} vs brute {}", f.t, b.0);
            } else if fast.is_none() {
                assert!(best.is_none(), "ray {k}: bvh missed solid {:?}", best);
            }
        }
    }

    #[test]
    fn beam_scan_has_every_component_and_is_deterministic() {
        let p = SynthParams { points: 60_000, seed: 3, ..Default::default() };
        let a = generate(&p, &Silent);
        let b = generate(&p, &Silent);
        assert_eq!(a, b, "same seed, same cloud");
        let n = a.len() as f64;
        assert!((n - 60_000.0).abs() / 60_000.0 < 0.25, "point count {n} far from 60000");
        let h = histogram(&a.labels_from("label").unwrap());
        for c in [Class::Other, Class::Deck, Class::Parapet, Class::Pier, Class::PierCap] {
            assert!(h[c.label().index()] > 100, "class {c} has {} points", h[c.label().index()]);
        }
        for c in [Class::Tower, Class::Cable, Class::Suspender, Class::Light] {
            assert_eq!(h[c.label().index()], 0, "beam bridge has no {c}");
        }
        let other = generate(&SynthParams { seed: 4, ..p.clone() }, &Silent);
        assert_ne!(a.points.len(), 0);
        assert_ne!(a.points, other.points, "different seeds differ");
    }

    #[test]
    fn deck_and_pier_variants_change_only_their_members() {
        let base = SynthParams { seed: 5, ..Default::default() };
        let members = |p: &SynthParams, keep: &dyn Fn(Label) -> bool| -> Vec<String> {
            build_scene(p).solids.iter().filter(|s| keep(s.label)).map(|s| format!("{s:?}")).collect()
        };
        let (deck, pier, cap) = (Class::Deck.label(), Class::Pier.label(), Class::PierCap.label());
        let rest = |l: Label| l != deck && l != pier && l != cap;
        let default_rest = members(&base, &rest);
        for (deck_s, pier_s) in [
            (DeckSection::Box, PierStyle::Columns),
            (DeckSection::Girders, PierStyle::Hammerhead),
            (DeckSection::Box, PierStyle::Wall),
            (DeckSection::Voided, PierStyle::Columns),
            (DeckSection::Haunched, PierStyle::Hammerhead),
        ] {
            let p = SynthParams { deck: deck_s, pier: pier_s, ..base.clone() };
            assert_eq!(members(&p, &rest), default_rest, "{deck_s:?}/{pier_s:?}: parapets, abutments and stations are the seed's");
            assert_eq!(build_scene(&p).stations.len(), build_scene(&base).stations.len());
        }
        // Box: one bottom slab and two webs replace the girders; the slab is the same.
        let boxed = SynthParams { deck: DeckSection::Box, ..base.clone() };
        let n_deck = |p: &SynthParams| build_scene(p).solids.iter().filter(|s| s.label == deck).count();
        assert_eq!(n_deck(&boxed), 2 + 3, "slab, surfacing, bottom slab, two webs");
        // Voided: one deep slab; haunched: segments whose undersides rise from the supports to
        // mid-span, none of them reaching below the girders' bottom.
        let voided = SynthParams { deck: DeckSection::Voided, ..base.clone() };
        assert_eq!(n_deck(&voided), 2 + 1);
        let haunched = build_scene(&SynthParams { deck: DeckSection::Haunched, ..base.clone() });
        let soffits: Vec<f64> = haunched.solids.iter().filter(|s| s.label == deck).map(|s| s.shape.bounds().0.z).collect();
        let (lo, hi) = soffits.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &z| (a.min(z), b.max(z)));
        let girders_bottom = build_scene(&base).solids.iter().filter(|s| s.label == deck).map(|s| s.shape.bounds().0.z).fold(f64::INFINITY, f64::min);
        assert!(soffits.len() > 20 && lo > girders_bottom - 0.02 && hi - lo > 0.4, "{} segments, soffit {lo}..{hi}, girders {girders_bottom}", soffits.len());
        // Hammerhead: four cap blocks per pier line, one column; wall: no cap at all.
        let lines = build_scene(&base).solids.iter().filter(|s| s.label == cap).count();
        let count = |p: &SynthParams, l: Label| build_scene(p).solids.iter().filter(|s| s.label == l).count();
        let hammer = SynthParams { pier: PierStyle::Hammerhead, ..base.clone() };
        assert_eq!((count(&hammer, cap), count(&hammer, pier)), (4 * lines, lines));
        let wall = SynthParams { pier: PierStyle::Wall, ..base.clone() };
        assert_eq!((count(&wall, cap), count(&wall, pier)), (0, lines));
        // Scanned: the box girder's webs and bottom slab are seen from below, the wall
        // scan has no pier-cap point.
        let scan = generate(&SynthParams { points: 60_000, deck: DeckSection::Box, pier: PierStyle::Wall, ..base.clone() }, &Silent);
        let h = histogram(&scan.labels_from("label").unwrap());
        assert!(h[pier.index()] > 100 && h[deck.index()] > 1000 && h[cap.index()] == 0, "{:?}", &h[..9]);
    }

    #[test]
    fn skew_and_profile_change_the_pier_lines_and_the_heights_only() {
        let base = SynthParams { seed: 6, points: 40_000, color: false, ..Default::default() };
        // Skew: the cap's first axis turns by the asked angle; everything but piers and caps stays.
        let skewed = SynthParams { skew: Some(45.0), ..base.clone() };
        let cap_axis = build_scene(&skewed)
            .solids
            .iter()
            .find_map(|s| match (&s.shape, s.label == Class::PierCap.label()) {
                (Shape::Box { ax, .. }, true) => Some(ax[0]),
                _ => None,
            })
            .unwrap();
        assert!((cap_axis.x.abs() - 45f64.to_radians().sin()).abs() < 1e-9, "{cap_axis:?}");
        let other: Vec<String> = build_scene(&base).solids.iter().filter(|s| s.label == Class::Deck.label()).map(|s| format!("{s:?}")).collect();
        let other_skewed: Vec<String> = build_scene(&skewed).solids.iter().filter(|s| s.label == Class::Deck.label()).map(|s| format!("{s:?}")).collect();
        assert_eq!(other, other_skewed);
        // Profile: the same points (x, y) with the deck lifted by the crest and the ground kept.
        let flat = generate(&base, &Silent);
        let crest = generate(&SynthParams { profile: Profile::Crest, ..base.clone() }, &Silent);
        assert_eq!(flat.len(), crest.len());
        let labels = flat.labels_from("label").unwrap();
        let (mut ground_moved, mut lifts) = (0, Vec::new());
        for ((a, b), l) in flat.points.iter().zip(&crest.points).zip(&labels) {
            assert!((a.x - b.x).abs() < 1e-4 && (a.y - b.y).abs() < 1e-4);
            if a.z.abs() < 0.05 && (b.z - a.z).abs() > 1e-4 {
                ground_moved += 1;
            }
            if *l == Class::Deck.label() {
                lifts.push(b.z - a.z);
            }
        }
        assert_eq!(ground_moved, 0, "the ground stays");
        let max = lifts.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
        assert!(max > 0.3 && lifts.iter().all(|&d| d > -0.01), "deck lifted by 0..{max}");
        assert_eq!("sag".parse::<Profile>().unwrap(), Profile::Sag);
        // Integral abutments: the end walls rise to the slab and reach 1 m into the span; the
        // deck is the same.
        let integral = build_scene(&SynthParams { abutment: Abutment::Integral, ..base.clone() });
        let deck_of = |sc: &Scene| sc.solids.iter().filter(|s| s.label == Class::Deck.label()).map(|s| format!("{s:?}")).collect::<Vec<_>>();
        assert_eq!(deck_of(&integral), other);
        let slab_bottom = build_scene(&base).solids[0].shape.bounds().0.z;
        let wall = integral.solids.iter().find(|s| s.label == Class::Other.label()).unwrap().shape.bounds();
        assert!((wall.1.z - slab_bottom).abs() < 1e-9 && (wall.1.x - 1.0).abs() < 1e-9, "{wall:?}");
        assert!("hilly".parse::<Profile>().is_err());
    }

    #[test]
    fn suspension_scan_has_every_component() {
        let p = SynthParams { kind: BridgeKind::Suspension, points: 150_000, seed: 2, clutter: true, ..Default::default() };
        let c = generate(&p, &Silent);
        let h = histogram(&c.labels_from("label").unwrap());
        for cl in [Class::Other, Class::Deck, Class::Parapet, Class::Pier, Class::Tower, Class::Cable, Class::Suspender, Class::Light] {
            assert!(h[cl.label().index()] > 50, "class {cl} has {} points", h[cl.label().index()]);
        }
        assert_eq!(h[Class::PierCap.label().index()], 0);
    }

    #[test]
    fn cable_stayed_scan_has_stays_pylons_and_no_suspenders_or_caps() {
        for seed in [1, 4] {
            let p = SynthParams { kind: BridgeKind::CableStayed, points: 150_000, seed, clutter: true, ..Default::default() };
            let c = generate(&p, &Silent);
            let h = histogram(&c.labels_from("label").unwrap());
            for cl in [Class::Other, Class::Deck, Class::Parapet, Class::Pier, Class::Tower, Class::Cable, Class::Light] {
                assert!(h[cl.label().index()] > 50, "seed {seed}: class {cl} has {} points", h[cl.label().index()]);
            }
            assert_eq!(h[Class::PierCap.label().index()] + h[Class::Suspender.label().index()], 0);
        }
        // The stays are straight: every cable solid of a stay is one cylinder chain from a
        // pylon head down to the deck, so none is below the deck top.
        let scene = build_scene(&SynthParams { kind: BridgeKind::CableStayed, seed: 1, ..Default::default() });
        let deck_top = scene.solids.iter().filter(|s| s.label == Class::Deck.label()).map(|s| s.shape.bounds().1.z).fold(f64::NEG_INFINITY, f64::max);
        let lowest_stay = scene.solids.iter().filter(|s| s.label == Class::Cable.label()).map(|s| s.shape.bounds().0.z).fold(f64::INFINITY, f64::min);
        assert!(lowest_stay > deck_top - 0.5, "stays reach {lowest_stay} below the deck top {deck_top}");
        assert_eq!("cable-stayed".parse::<BridgeKind>().unwrap(), BridgeKind::CableStayed);
    }

    #[test]
    fn georef_scans_sit_at_large_offsets_with_small_local_coordinates() {
        let c = generate(&SynthParams { points: 20_000, georef: true, color: false, ..Default::default() }, &Silent);
        assert!(c.origin.x > 1e5 && c.origin.y > 1e6, "{:?}", c.origin);
        let b = c.bounds();
        assert!(b.min.abs().max_element() < 500.0 && b.max.abs().max_element() < 500.0, "{b:?}");
        assert!(c.color.is_none());
        assert_eq!(c.source.coord_type, ScalarType::F64);
    }
}

//! Refinement of the voted labels by the geometry of each class (§3.4.2).
//!
//! The paper refines planar components with RANSAC planes, linear components with PCA line
//! region growing, and removes outliers; it gives no numbers. Our reading, every number a
//! field of [`RefineParams`]:
//!
//! 1. **Outliers** (every component class): the mean distance of a point to its `k` nearest
//!    points of the same class, divided by the same over all points (so that a component far
//!    from the scanner, sampled sparsely, is not an outlier: only a point that is isolated
//!    from its class but not from the scan is). Points whose ratio exceeds
//!    max(μ + α·σ, `outlier_min_ratio`) of their class are re-examined, their own class
//!    allowed.
//! 2. **Planes** (deck, parapet, pier, pier cap, tower): repeated RANSAC extraction on a
//!    deterministic subsample of the class, each plane refit by least squares on its inliers.
//!    Planes are then used by their spatial relation to the class:
//!    - the highest near-horizontal deck plane holding at least `deck_top_share` of the deck
//!      is the deck top (the road surface). Over the deck's footprint, deck points more than
//!      `deck_top_tol` above it are re-examined (nothing of the deck stands on the road), and
//!      so are parapet and light points more than `deck_top_tol` below it (they stand on it)
//!      and parapet points on a horizontal parapet plane at the deck top's height (a
//!      parapet's horizontal face is its top, never at road level);
//!    - a horizontal pier-cap plane with most of the cap's points above it (within its
//!      footprint) is a cap bottom: pier points more than `deck_top_tol` above it and cap
//!      points more than that below it are re-examined (a pier ends under its cap);
//!    - the road/parapet seam, at `deck_bottom_tol` (a noise bound) instead of a voxel:
//!      parapet points that close to the road's height on a flat local surface, and deck points
//!      between that and `deck_top_tol` above the road on an upright one, are re-examined,
//!      own class excluded (road voted parapet; a parapet's foot voted deck);
//!    - deck bottoms: horizontal deck planes more than `deck_top_tol` below the road with over
//!      10x as many deck points above as below them and no such plane lower beside them (the
//!      girders' undersides, a slab's soffit), each taken parallel to the road through its
//!      mean height; deck points more than `deck_bottom_tol` below the lowest bottom over their
//!      cell and pier-cap points more than that above it are re-examined, own class excluded;
//!    - parapet points with no deck point within one footprint cell are re-examined (a
//!      parapet stands on a deck; wing walls beside the approaches do not);
//!    - pier points whose local surface (PCA of their `reexamine_k` nearest points) is
//!      near-horizontal are re-examined (pier faces are vertical walls or columns; a horizontal
//!      patch is the cap's soffit or the ground at the pier's foot);
//!    - points farther than `far_factor` inlier distances from every plane of their class are
//!      re-examined, their own class allowed (a curved face keeps its label when its
//!      neighbours agree); not piers, whose round columns are far from planes by nature. The
//!      rule assumes the class is made of planes and checks it: where more than
//!      `far_max_share` (10 %) of a class is far from all its planes (a curved or haunched
//!      soffit, an arch) it steps aside for that class (`far_stepped_aside` counts them).
//! 3. **Lines** (cable, suspender, light): class points are pooled into cells of `cell`
//!    metres; per cell, PCA of the cell centres within `radius` gives a linearity
//!    (λ1 − λ2) / λ1 and a direction; region growing joins adjacent linear cells whose
//!    directions differ by less than `angle_deg`; regions shorter than `min_length` along
//!    their direction (and not attached to a longer region) are re-examined. Light poles then
//!    grow down to the road along the line fitted to their lowest `pole_fit_height` metres
//!    (points within `pole_radius` of it become light).
//! 4. **Components** (every component class): connected components over cells of
//!    `adjacency` metres (26-neighbourhood). Pier components spanning less than
//!    `pier_min_height` are re-examined first (a pier rises from the ground to its cap; a low
//!    patch is ground at its foot). Then the pier-column rule ([`crate::segment3d::refine::columns`]): column
//!    footprints from the pier cores, the cap's bottom found from its overhang, points on a
//!    footprint below it set to pier and pier points above it to pier cap. Components of
//!    fewer than `min_component_points` are
//!    re-examined, except for the linear classes (a sparsely sampled suspender is a string of
//!    tiny pieces; the line stage judges those). A component must touch a class that carries it when that class is in
//!    the result (pier cap: pier; parapet: deck; pier: pier cap, deck or tower; light: deck,
//!    parapet or tower; suspender: cable or deck); one that does not is set to `other` (a pier
//!    cap with no pier under it is an abutment). Cables have no such rule: a backstay broken by
//!    a scan gap has a piece that touches only its anchorage. A parapet component at least
//!    `parapet_max_width` wide and at most `parapet_min_elongation` times as long becomes
//!    `other` (a vehicle on the deck).
//!
//! A re-examined point takes the majority label of its `reexamine_k` nearest points that are
//! not re-examined, within `reexamine_max_dist`, excluding the class that rejected it (unless
//! the rule allows it); with none, it becomes `other`. Stages run in the order above; each
//! sees the labels the previous one left.

pub mod columns;

use crate::geometry::spatial::cells::{connected_components, neighbours_26};
use std::collections::HashMap;

use rayon::prelude::*;

use crate::geometry::eigen::symmetric_eigen;
use crate::geometry::spatial::kdtree::KdTree;
use crate::geometry::{Mat3, Rng, Vec3};
use crate::labels::{Class, NUM_CLASSES, OTHER};
use crate::segment3d::refine::columns::ColumnSettings;

/// The refinement's passes, by the name of their counter in [`RefineReport`], in the order
/// they run; each can be switched off with `refine.off`.
pub const PASSES: [&str; 15] = [
    "outliers",
    "deck_top",
    "deck_bottom",
    "cap_bottom",
    "off_deck",
    "far_from_planes",
    "pier_horizontal",
    "seam",
    "short_lines",
    "pole_extended",
    "low_piers",
    "columns",
    "compact_parapets",
    "small_components",
    "unsupported",
];

/// Refinement parameters.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RefineParams {
    /// Run the refinement at all.
    pub enabled: bool,
    /// Do no harm: a relabel by refinement is undone for a point whose vote was at least
    /// this strong (share of the views that saw it voting its class) among at least
    /// `protect_min_views` views. `None`: off. See [`protect`].
    pub protect_share: Option<f32>,
    /// Fewest views that must have seen a point for its vote to be protected.
    pub protect_min_views: u16,
    /// Passes switched off, by name (see [`PASSES`]), for ablations and for scans where a
    /// pass's assumption does not hold. Default: `short_lines`, which never raised a scan's
    /// mean IoU in the tuning set's per-pass ablation and lowered suspension bridges' by 0.15
    /// on average (docs/quality.md); `[]` switches it back on.
    pub off: Vec<String>,
    /// Statistical outlier filter: neighbours.
    pub outlier_k: usize,
    /// Statistical outlier filter: α of μ + α·σ.
    pub outlier_alpha: f32,
    /// ... and never below this ratio (on evenly sampled surfaces σ is tiny and μ + α·σ
    /// would flag every edge point).
    pub outlier_min_ratio: f32,
    /// RANSAC inlier distance, metres (`None`: half a voxel length, at least 2 cm).
    pub plane_inlier_dist: Option<f32>,
    /// RANSAC iterations per plane.
    pub plane_iterations: usize,
    /// Most planes extracted per class.
    pub max_planes: usize,
    /// A plane needs at least this share of its class's (subsampled) points.
    pub plane_min_share: f32,
    /// Points of a class drawn (deterministic stride) for plane extraction.
    pub plane_sample_points: usize,
    /// Planes whose normal is within this angle of up are horizontal, degrees.
    pub horizontal_deg: f32,
    /// The deck top must hold at least this share of the deck's sampled points.
    pub deck_top_share: f32,
    /// Tolerance around the deck top and bottom, metres (`None`: 1 voxel length).
    pub deck_top_tol: Option<f32>,
    /// Tolerance around the deck's bottom (girder undersides or slab soffit), metres: a
    /// noise bound, since a plane fitted to thousands of points is exact to millimetres.
    pub deck_bottom_tol: f32,
    /// Footprint cell for the deck-top and parapet rules, metres.
    pub footprint_cell: f32,
    /// Points farther than this many inlier distances from every plane are re-examined.
    pub far_factor: f32,
    /// `far_from_planes` steps aside for a class when more than this share of its points is
    /// far from every plane of the class (the class is not made of planes there).
    pub far_max_share: f32,
    /// Line stage: cell size, metres (`None`: 2 voxel lengths).
    pub line_cell: Option<f32>,
    /// Line stage: PCA neighbourhood radius, metres.
    pub line_radius: f32,
    /// Line stage: minimum linearity (λ1 − λ2) / λ1.
    pub min_linearity: f32,
    /// Line stage: direction continuity for region growing, degrees.
    pub line_angle_deg: f32,
    /// Line stage: shortest kept linear region, metres.
    pub min_line_length: f32,
    /// Line stage: a light component's lowest this many metres are fitted as its pole.
    pub pole_fit_height: f32,
    /// Line stage: points this close to a pole's axis, below it down to the road, are
    /// light, metres (a pole's radius plus noise; under the 0.6 m between a kerb-side pole
    /// and its railing).
    pub pole_radius: f32,
    /// Component stage: cell size, metres (`None`: 2 voxel lengths).
    pub adjacency: Option<f32>,
    /// Component stage: smaller components are re-examined.
    pub min_component_points: usize,
    /// Component stage: a component touches a carrying class when one of its cells is within
    /// this many cells of a carrier's (1: adjacent; more tolerates scan gaps at joints).
    pub support_reach: u32,
    /// Component stage: a pier component spanning less height than this, metres, is
    /// re-examined.
    pub pier_min_height: f32,
    /// Component stage: the pier-column rule ([`crate::segment3d::refine::columns`]): footprints of the pier
    /// columns and the pier/cap boundary found from them.
    pub columns: bool,
    /// Column rule: tolerance around a footprint, metres. A column's points lie on its
    /// footprint's boundary within the scan's noise, whatever the point spacing, so this is
    /// a noise bound; it must stay under a cap's overhang (10 cm and more on the bridges we
    /// know).
    pub column_margin: f32,
    /// Column rule: slice thickness of the boundary search, metres (`None`: half a voxel).
    pub column_slice: Option<f32>,
    /// Column rule: horizontal reach of the boundary search around a footprint, metres.
    pub column_reach: f32,
    /// Column rule: larger footprints are not columns, square metres.
    pub column_max_area: f32,
    /// Column rule: a footprint with more than this share of its points well inside it
    /// (rather than on its boundary) is not one column.
    pub column_max_interior: f32,
    /// Column rule: a narrower footprint (one face of a wall) is not a column, metres.
    pub column_min_width: f32,
    /// Column rule: a column stands free of other surfaces within this distance of its
    /// footprint at its core's heights, metres.
    pub column_clearance: f32,
    /// Component stage: a parapet component at least this wide across its horizontal
    /// principal axis, metres, ...
    pub parapet_max_width: f32,
    /// ... and at most this many times as long as wide is not a parapet but something
    /// standing on the deck (a vehicle), and becomes other. Parapets are long and thin: a
    /// curved one is wide across its chord but many times longer.
    pub parapet_min_elongation: f32,
    /// Component stage: cell size of the connectivity for that parapet test, metres.
    pub parapet_cell: f32,
    /// Neighbours consulted by a re-examined point.
    pub reexamine_k: usize,
    /// Farthest such neighbour, metres (`None`: 5 voxel lengths).
    pub reexamine_max_dist: Option<f32>,
    /// Seed of the RANSAC sampling.
    pub seed: u64,
}

impl Default for RefineParams {
    fn default() -> Self {
        RefineParams {
            enabled: true,
            protect_share: None,
            protect_min_views: 3,
            off: vec!["short_lines".to_string()],
            outlier_k: 8,
            outlier_alpha: 3.0,
            outlier_min_ratio: 2.0,
            plane_inlier_dist: None,
            plane_iterations: 300,
            max_planes: 16,
            plane_min_share: 0.01,
            plane_sample_points: 30_000,
            horizontal_deg: 15.0,
            deck_top_share: 0.05,
            deck_top_tol: None,
            deck_bottom_tol: 0.04,
            footprint_cell: 1.0,
            far_factor: 4.0,
            far_max_share: 0.1,
            line_cell: None,
            line_radius: 1.5,
            min_linearity: 0.6,
            line_angle_deg: 20.0,
            min_line_length: 2.0,
            pole_fit_height: 2.0,
            pole_radius: 0.25,
            adjacency: None,
            min_component_points: 5,
            pier_min_height: 1.5,
            support_reach: 2,
            columns: true,
            column_margin: 0.04,
            column_slice: None,
            column_reach: 1.0,
            column_max_area: 60.0,
            column_max_interior: 0.1,
            column_min_width: 0.2,
            column_clearance: 0.5,
            parapet_max_width: 1.2,
            parapet_min_elongation: 4.0,
            parapet_cell: 0.4,
            reexamine_k: 12,
            reexamine_max_dist: None,
            seed: 7,
        }
    }
}

impl RefineParams {
    /// Check ranges; the message names the field. Every numeric field has a range (see
    /// [`crate::checks::check_range`] for why the upper bounds exist).
    pub fn validate(&self) -> Result<(), String> {
        use crate::checks::{check_count, check_range, MAX_LENGTH_M};
        let len = |name: &str, x: f32, lo: f32, hi: f32| check_range(&format!("refine.{name}"), x, lo, hi);
        let count = |name: &str, x: usize, lo: usize, hi: usize| check_count(&format!("refine.{name}"), x, lo, hi);
        if let Some(share) = self.protect_share {
            check_range("refine.protect_share", share, 0.0, 1.0)?;
        }
        count("protect_min_views", self.protect_min_views as usize, 1, 1000)?;
        if let Some(bad) = self.off.iter().find(|o| !PASSES.contains(&o.as_str())) {
            return Err(format!("refine.off: unknown pass {bad:?}; passes: {}", PASSES.join(", ")));
        }
        len("outlier_alpha", self.outlier_alpha, 1e-3, 100.0)?;
        len("outlier_min_ratio", self.outlier_min_ratio, 1e-3, 100.0)?;
        // Cells: under 1 cm a cell holds at most one point and the cell tables grow with
        // the cloud's volume; over 100 m one cell holds a whole span.
        len("footprint_cell", self.footprint_cell, 0.01, 100.0)?;
        len("parapet_cell", self.parapet_cell, 0.01, 100.0)?;
        len("far_factor", self.far_factor, 1e-3, 1000.0)?;
        len("far_max_share", self.far_max_share, 0.0, 1.0)?;
        // Neighbourhood radii: work grows with the square of the radius.
        len("line_radius", self.line_radius, 0.01, 10.0)?;
        len("column_reach", self.column_reach, 0.01, 20.0)?;
        len("pier_min_height", self.pier_min_height, 1e-3, MAX_LENGTH_M)?;
        len("min_line_length", self.min_line_length, 1e-3, MAX_LENGTH_M)?;
        len("pole_fit_height", self.pole_fit_height, 1e-3, 100.0)?;
        len("pole_radius", self.pole_radius, 1e-3, 10.0)?;
        len("column_margin", self.column_margin, 1e-4, 10.0)?;
        len("deck_bottom_tol", self.deck_bottom_tol, 1e-4, 10.0)?;
        len("parapet_max_width", self.parapet_max_width, 1e-3, 100.0)?;
        len("parapet_min_elongation", self.parapet_min_elongation, 1e-3, 1000.0)?;
        len("column_max_area", self.column_max_area, 1e-3, 1e6)?;
        len("column_max_interior", self.column_max_interior, 1e-6, 1.0)?;
        len("column_min_width", self.column_min_width, 1e-3, 100.0)?;
        len("column_clearance", self.column_clearance, 1e-3, 100.0)?;
        len("horizontal_deg", self.horizontal_deg, 1e-3, 90.0)?;
        len("line_angle_deg", self.line_angle_deg, 1e-3, 180.0)?;
        for (name, v, lo, hi) in [
            ("plane_inlier_dist", self.plane_inlier_dist, 1e-4, 10.0),
            ("deck_top_tol", self.deck_top_tol, 1e-4, 10.0),
            ("line_cell", self.line_cell, 0.01, 100.0),
            ("adjacency", self.adjacency, 0.01, 100.0),
            ("reexamine_max_dist", self.reexamine_max_dist, 1e-3, MAX_LENGTH_M),
            ("column_slice", self.column_slice, 1e-3, 10.0),
        ] {
            if let Some(x) = v {
                len(name, x, lo, hi)?;
            }
        }
        if !(0.0..1.0).contains(&self.plane_min_share) || !(0.0..1.0).contains(&self.deck_top_share) || !(0.0..1.0).contains(&self.min_linearity) {
            return Err("refine.plane_min_share, deck_top_share and min_linearity must be in [0, 1)".into());
        }
        count("outlier_k", self.outlier_k, 1, 64)?;
        count("reexamine_k", self.reexamine_k, 1, 64)?;
        // RANSAC: 10^5 iterations find a plane of 0.1 % inliers with 3-point samples at
        // p = 1 - 1e-4; beyond that the work, not the answer, grows.
        count("plane_iterations", self.plane_iterations, 1, 100_000)?;
        count("max_planes", self.max_planes, 0, 256)?;
        count("plane_sample_points", self.plane_sample_points, 3, 10_000_000)?;
        count("min_component_points", self.min_component_points, 0, 1_000_000_000)?;
        if self.support_reach > 64 {
            return Err(format!("refine.support_reach must be in 0..=64, got {}", self.support_reach));
        }
        Ok(())
    }
}

/// Points each rule changed.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RefineReport {
    /// Points `far_from_planes` left alone because their class is not made of planes.
    #[serde(default)]
    pub far_stepped_aside: usize,
    /// Relabels undone because the point's vote was stronger (see [`protect`]).
    #[serde(default)]
    pub protected: usize,
    /// Statistical outliers re-examined.
    pub outliers: usize,
    /// Deck points above the deck top, parapet/light points below it.
    pub deck_top: usize,
    /// Pier points above a pier cap's bottom face, pier-cap points below it.
    pub cap_bottom: usize,
    /// Deck points below the deck's bottom, pier-cap points above it.
    pub deck_bottom: usize,
    /// Deck points on upright surfaces just above the road (a parapet's foot).
    pub seam: usize,
    /// Parapet points off the deck's footprint.
    pub off_deck: usize,
    /// Pier points on horizontal surfaces.
    pub pier_horizontal: usize,
    /// Points far from every plane of their class.
    pub far_from_planes: usize,
    /// Points of short linear fragments.
    pub short_lines: usize,
    /// Points of components too small.
    pub small_components: usize,
    /// Points of pier components lower than `pier_min_height`.
    pub low_piers: usize,
    /// Points of components that touch no carrying class (set to other).
    pub unsupported: usize,
    /// Points of compact parapet components (a vehicle on the deck, a kiosk), set to other.
    pub compact_parapets: usize,
    /// Points set to light by growing light poles down to the road.
    pub pole_extended: usize,
    /// Points set to pier by the column rule (inside a column's footprint, below its cap).
    pub column_to_pier: usize,
    /// Pier points set to pier cap by the column rule (at or above the cap's bottom).
    pub column_to_cap: usize,
    /// Pier points outside every column footprint of their component, re-examined.
    pub column_outside: usize,
    /// Of all re-examined points, those whose label changed.
    pub changed: usize,
    /// Planes found per class id.
    pub planes: Vec<(u8, usize)>,
}

/// A plane n·p = d with |n| = 1.
#[derive(Clone, Debug)]
struct Plane {
    n: Vec3,
    d: f32,
    /// Inliers in the sample.
    support: usize,
    /// Mean height (along up) of the sample inliers.
    height: f32,
    /// Footprint cells (see [`footprint_key`]) of the sample inliers.
    cells: std::collections::HashSet<(i64, i64)>,
}

const PLANAR: [u8; 5] = [Class::Deck as u8, Class::Parapet as u8, Class::Pier as u8, Class::PierCap as u8, Class::Tower as u8];
const LINEAR: [u8; 3] = [Class::Cable as u8, Class::Suspender as u8, Class::Light as u8];

/// What a re-examined point may become.
#[derive(Clone, Copy, PartialEq)]
enum Verdict {
    Keep,
    /// Neighbour majority, own class allowed.
    Neighbours,
    /// Neighbour majority, own class excluded.
    NotOwn,
}

/// Refine `labels` in place. `votes` is not needed: every rule works on geometry and labels.
pub fn refine(points: &[Vec3], labels: &mut [u8], up: Vec3, voxel: f32, p: &RefineParams) -> RefineReport {
    let mut rep = RefineReport::default();
    if !p.enabled || points.is_empty() {
        return rep;
    }
    let up = up.normalize();
    let cap = p.reexamine_max_dist.unwrap_or(5.0 * voxel);
    let on = |pass: &str| !p.off.iter().any(|o| o == pass);

    // 1. Outliers.
    let all = KdTree::build(points);
    let mut verdict = vec![Verdict::Keep; points.len()];
    let mean_dist = |buf: &[(f32, u32)]| buf.iter().skip(1).map(|e| e.0.sqrt()).sum::<f32>() / p.outlier_k as f32;
    for c in (1..NUM_CLASSES as u8).filter(|_| on("outliers")) {
        let idx = class_points(labels, c);
        if idx.len() <= p.outlier_k + 1 {
            continue;
        }
        // Own-class neighbours by a filtered query of the one tree; a point whose nearest
        // points are all of its class has the same neighbours in both, ratio 1.
        let labels_now: &[u8] = labels;
        let ratio: Vec<f32> = idx
            .par_iter()
            .map_init(Vec::new, |buf, &i| {
                let q = points[i as usize];
                all.knn(q, p.outlier_k + 1, buf);
                if buf.iter().all(|e| labels_now[e.1 as usize] == c) {
                    return 1.0;
                }
                let d_all = mean_dist(buf).max(1e-6);
                all.knn_filtered(q, p.outlier_k + 1, f32::INFINITY, |j| labels_now[j as usize] == c, buf);
                mean_dist(buf) / d_all
            })
            .collect();
        let mu = ratio.iter().map(|&m| m as f64).sum::<f64>() / ratio.len() as f64;
        let var = ratio.iter().map(|&m| (m as f64 - mu).powi(2)).sum::<f64>() / ratio.len() as f64;
        let limit = (mu + p.outlier_alpha as f64 * var.sqrt()).max(p.outlier_min_ratio as f64) as f32;
        for (k, &m) in ratio.iter().enumerate() {
            if m > limit {
                verdict[idx[k] as usize] = Verdict::Neighbours;
                rep.outliers += 1;
            }
        }
    }
    rep.changed += resolve(&all, points, labels, &verdict, p.reexamine_k, cap);

    // 2. Planes.
    let inlier = p.plane_inlier_dist.unwrap_or((0.5 * voxel).max(0.02));
    let cos_h = p.horizontal_deg.to_radians().cos();
    let mut planes: HashMap<u8, Vec<Plane>> = HashMap::new();
    for &c in &PLANAR {
        let idx = class_points(labels, c);
        if idx.len() < 3 {
            continue;
        }
        let found = extract_planes(points, &idx, up, inlier, p, c as u64);
        rep.planes.push((c, found.len()));
        planes.insert(c, found);
    }
    let mut verdict = vec![Verdict::Keep; points.len()];
    let tol = p.deck_top_tol.unwrap_or(voxel);
    let (e1, e2) = basis(up);
    let cell_of = |q: Vec3| footprint_key(q, e1, e2, p.footprint_cell);
    let deck = Class::Deck as u8;
    let mut footprint: HashMap<(i64, i64), ()> = HashMap::new();
    for (i, &l) in labels.iter().enumerate() {
        if l == deck {
            footprint.insert(cell_of(points[i]), ());
        }
    }
    let on_deck = |q: Vec3| {
        let (a, b) = cell_of(q);
        (-1..=1).any(|da| (-1..=1).any(|db| footprint.contains_key(&(a + da, b + db))))
    };
    let deck_planes = planes.get(&deck).map(|v| v.as_slice()).unwrap_or(&[]);
    let sample_n = class_points(labels, deck).len().min(p.plane_sample_points).max(1);
    let top = deck_planes
        .iter()
        .filter(|pl| pl.n.dot(up).abs() >= cos_h && pl.support as f32 >= p.deck_top_share * sample_n as f32)
        .max_by(|a, b| a.height.total_cmp(&b.height));
    let height_at = |pl: &Plane, q: Vec3| {
        let qh = q - q.dot(up) * up;
        (pl.d - pl.n.dot(qh)) / pl.n.dot(up)
    };
    // Cap bottoms: horizontal pier-cap planes with most of the cap's points above them.
    let cap_id = Class::PierCap as u8;
    let cap_bottoms: Vec<&Plane> = planes
        .get(&cap_id)
        .map(|v| v.as_slice())
        .unwrap_or(&[])
        .iter()
        .filter(|pl| {
            if pl.n.dot(up).abs() < cos_h {
                return false;
            }
            let (mut above, mut below) = (0usize, 0usize);
            for (i, &l) in labels.iter().enumerate().step_by(7) {
                if l == cap_id && near_cells(&pl.cells, cell_of(points[i])) {
                    let dh = points[i].dot(up) - height_at(pl, points[i]);
                    if dh > tol {
                        above += 1;
                    } else if dh < -tol {
                        below += 1;
                    }
                }
            }
            above > 4 * below
        })
        .collect();
    // The deck's bottom: horizontal deck planes with more than 10 times as many of the deck's
    // points over their footprint above them as below and no such plane lower beside them: the girders'
    // undersides (one plane per girder), or a slab's soffit. The deck ends there and whatever
    // carries it begins.
    // Heights of a bottom plane as a plane parallel to the deck top through the bottom's
    // mean height: a girder's underside is a narrow strip, and its own fit's tilt across the
    // strip, extrapolated a metre aside, is off by centimetres. (Bottoms need a deck top.)
    let parallel_at = |b: &Plane, q: Vec3| top.map_or(b.height, |t| height_at(t, q) - (t.height - b.height));
    let bottom_candidates: Vec<&Plane> = deck_planes
        .iter()
        .filter(|pl| {
            // Horizontal, and below the road by more than the deck-top tolerance (not the
            // road itself). Its own tilt is not used (see `parallel_at`).
            let Some(t) = top else { return false };
            if pl.n.dot(up).abs() < cos_h || pl.height > t.height - tol {
                return false;
            }
            let near = dilated(&pl.cells);
            let (mut above, mut below) = (0usize, 0usize);
            for (i, &l) in labels.iter().enumerate().step_by(7) {
                if l == deck && near.contains(&cell_of(points[i])) {
                    let dh = points[i].dot(up) - parallel_at(pl, points[i]);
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
    let deck_bottoms: Vec<&Plane> = bottom_candidates
        .iter()
        .copied()
        .filter(|pl| {
            !deck_planes
                .iter()
                .any(|o| o.n.dot(up).abs() >= cos_h && o.height < pl.height - p.deck_bottom_tol && o.cells.iter().any(|&c| near_cells(&pl.cells, c)))
        })
        .collect();
    // The lowest deck bottom over a point's footprint cell.
    // Footprint cell -> the bottoms whose cells are within one cell of it (one lookup per
    // point instead of nine per point and bottom).
    let mut bottoms_near: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
    for (k, b) in deck_bottoms.iter().enumerate() {
        for c in dilated(&b.cells) {
            bottoms_near.entry(c).or_default().push(k);
        }
    }
    let bottom_at = |q: Vec3| -> Option<f32> { bottoms_near.get(&cell_of(q))?.iter().map(|&k| parallel_at(deck_bottoms[k], q)).min_by(|a, b| a.total_cmp(b)) };
    let mut road_level = Vec::new();
    let mut seam = Vec::new();
    // Points far from every plane of their class, per class: applied below only where the
    // class is made of planes (see `far_max_share`).
    let mut far: Vec<Vec<u32>> = vec![Vec::new(); NUM_CLASSES];
    for (i, l) in labels.iter().enumerate() {
        let (q, l) = (points[i], *l);
        if !PLANAR.contains(&l) && l != Class::Light as u8 {
            continue;
        }
        let mut at_road = false;
        if let Some(t) = top {
            if on_deck(q) {
                let h = q.dot(up);
                let ht = height_at(t, q);
                let rejected = (l == deck && h > ht + tol) || ((l == Class::Parapet as u8 || l == Class::Light as u8) && h < ht - tol);
                if rejected && on("deck_top") {
                    verdict[i] = Verdict::NotOwn;
                    rep.deck_top += 1;
                    continue;
                }
                // The seam: parapet points at road level (flat ones are road, below), deck
                // points just above it (vertical ones are a parapet's foot, below).
                if l == Class::Parapet as u8 && (h - ht).abs() <= p.deck_bottom_tol {
                    road_level.push(i as u32);
                    at_road = true;
                } else if l == deck && h > ht + p.deck_bottom_tol {
                    seam.push(i as u32);
                }
            }
        }
        if let Some(b) = (l == deck || l == cap_id).then(|| bottom_at(q)).flatten() {
            let dh = q.dot(up) - b;
            if on("deck_bottom") && ((l == deck && dh < -p.deck_bottom_tol) || (l == cap_id && dh > p.deck_bottom_tol)) {
                verdict[i] = Verdict::NotOwn;
                rep.deck_bottom += 1;
                continue;
            }
        }
        if l == Class::Pier as u8 || l == cap_id {
            let key = cell_of(q);
            let h = q.dot(up);
            let wrong_side = cap_bottoms.iter().any(|b| {
                near_cells(&b.cells, key) && {
                    let dh = h - height_at(b, q);
                    (l == cap_id && dh < -tol) || (l != cap_id && dh > tol)
                }
            });
            if wrong_side && on("cap_bottom") {
                verdict[i] = Verdict::NotOwn;
                rep.cap_bottom += 1;
                continue;
            }
        }
        if l == Class::Parapet as u8 && !footprint.is_empty() && !on_deck(q) && on("off_deck") {
            verdict[i] = Verdict::NotOwn;
            rep.off_deck += 1;
            continue;
        }
        let Some(pl) = planes.get(&l) else { continue };
        if pl.is_empty() {
            continue;
        }
        let near = pl.iter().map(|pl| ((pl.n.dot(q) - pl.d).abs(), pl)).min_by(|a, b| a.0.total_cmp(&b.0)).expect("non-empty");
        let horizontal = near.0 <= inlier && near.1.n.dot(up).abs() >= cos_h;
        if l == Class::Parapet as u8 && horizontal && top.is_some_and(|t| (near.1.height - t.height).abs() <= 2.0 * inlier) {
            if at_road {
                continue;
            }
            // A parapet's horizontal faces are its top, never at road level; the local normal
            // tells the road from the foot of a kerb face that touches the plane's band.
            road_level.push(i as u32);
        } else if l == Class::Pier as u8 {
            // Round columns are far from every plane by nature; the pier rule is the local
            // normal below.
        } else if near.0 > p.far_factor * inlier && on("far_from_planes") {
            far[l as usize].push(i as u32);
        }
    }
    // The rule assumes the class is made of planes, so that a point far from all of them is
    // an error. Where more than `far_max_share` of the class is far from every plane (a curved
    // soffit, an arch, a haunched girder), the assumption does not hold and the rule steps
    // aside for that class.
    let mut class_size = [0usize; NUM_CLASSES];
    for &l in labels.iter() {
        if (l as usize) < NUM_CLASSES {
            class_size[l as usize] += 1;
        }
    }
    for (c, pts) in far.iter().enumerate() {
        if pts.len() as f32 > p.far_max_share * class_size[c] as f32 {
            rep.far_stepped_aside += pts.len();
            continue;
        }
        for &i in pts {
            verdict[i as usize] = Verdict::Neighbours;
        }
        rep.far_from_planes += pts.len();
    }
    // Pier faces are vertical (walls, columns); a pier point on a horizontal surface is the
    // cap's soffit or the ground at the pier's foot.
    let pier_pts = if on("pier_horizontal") { class_points(labels, Class::Pier as u8) } else { Vec::new() };
    let flat: Vec<bool> = pier_pts
        .par_iter()
        .map_init(Vec::new, |buf, &i| {
            all.knn(points[i as usize], p.reexamine_k, buf);
            fit_plane(&buf.iter().map(|e| points[e.1 as usize]).collect::<Vec<_>>()).is_some_and(|(n, _)| n.dot(up).abs() >= cos_h)
        })
        .collect();
    for (&i, f) in pier_pts.iter().zip(flat) {
        if f && verdict[i as usize] == Verdict::Keep {
            verdict[i as usize] = Verdict::NotOwn;
            rep.pier_horizontal += 1;
        }
    }
    if !road_level.is_empty() && on("deck_top") {
        let labels_now: &[u8] = labels;
        let near = |j: u32| labels_now[j as usize] == deck || labels_now[j as usize] == Class::Parapet as u8;
        let flat: Vec<bool> = road_level
            .par_iter()
            .map_init(Vec::new, |buf, &i| {
                all.knn_filtered(points[i as usize], p.reexamine_k, f32::INFINITY, near, buf);
                fit_plane(&buf.iter().map(|e| points[e.1 as usize]).collect::<Vec<_>>()).is_some_and(|(n, _)| n.dot(up).abs() >= cos_h)
            })
            .collect();
        for (&i, f) in road_level.iter().zip(flat) {
            if f {
                verdict[i as usize] = Verdict::NotOwn;
                rep.deck_top += 1;
            }
        }
    }
    if !seam.is_empty() && on("seam") {
        let sin_h = p.horizontal_deg.to_radians().sin();
        let upright: Vec<bool> = seam
            .par_iter()
            .map_init(Vec::new, |buf, &i| {
                all.knn(points[i as usize], p.reexamine_k, buf);
                fit_plane(&buf.iter().map(|e| points[e.1 as usize]).collect::<Vec<_>>()).is_some_and(|(n, _)| n.dot(up).abs() <= sin_h)
            })
            .collect();
        for (&i, u) in seam.iter().zip(upright) {
            if u && verdict[i as usize] == Verdict::Keep {
                verdict[i as usize] = Verdict::NotOwn;
                rep.seam += 1;
            }
        }
    }
    rep.changed += resolve(&all, points, labels, &verdict, p.reexamine_k, cap);

    // 3. Lines.
    let line_cell = p.line_cell.unwrap_or(2.0 * voxel);
    let mut verdict = vec![Verdict::Keep; points.len()];
    for &c in LINEAR.iter().filter(|_| on("short_lines")) {
        let idx = class_points(labels, c);
        if idx.is_empty() {
            continue;
        }
        for k in short_line_points(points, &idx, line_cell, p) {
            verdict[k as usize] = Verdict::NotOwn;
            rep.short_lines += 1;
        }
    }
    rep.changed += resolve(&all, points, labels, &verdict, p.reexamine_k, cap);
    let adj = p.adjacency.unwrap_or(2.0 * voxel);
    if let Some(t) = top.filter(|_| on("pole_extended")) {
        let road = |q: Vec3| height_at(t, q);
        let changed = extend_poles(points, &all, labels, up, adj, &road, p);
        rep.pole_extended = changed;
        rep.changed += changed;
    }

    // 4. Components and their relations.
    // Piers rise from the ground to their cap: a pier component lower than
    // `pier_min_height` is a patch of something else (ground at a pier's foot, an abutment).
    let cells = CellIndex::of_class(points, labels, adj, Class::Pier as u8);
    let mut verdict = vec![Verdict::Keep; points.len()];
    for comp in cells.components(Class::Pier as u8) {
        let members = || comp.iter().flat_map(|cell| cells.members[cell].iter().copied());
        let (lo, hi) = members().fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), i| {
            let h = points[i as usize].dot(up);
            (lo.min(h), hi.max(h))
        });
        if hi - lo < p.pier_min_height && on("low_piers") {
            for i in members() {
                verdict[i as usize] = Verdict::NotOwn;
                rep.low_piers += 1;
            }
        }
    }
    rep.changed += resolve(&all, points, labels, &verdict, p.reexamine_k, cap);
    if p.columns && on("columns") {
        let cells = CellIndex::of_class(points, labels, adj, Class::Pier as u8);
        let comps: Vec<Vec<u32>> =
            cells.components(Class::Pier as u8).iter().map(|comp| comp.iter().flat_map(|cell| cells.members[cell].iter().copied()).collect()).collect();
        let settings = ColumnSettings {
            up,
            adjacency: adj,
            margin: p.column_margin,
            slice: p.column_slice.unwrap_or(0.5 * voxel),
            reach: p.column_reach,
            max_area: p.column_max_area,
            max_interior: p.column_max_interior,
            min_width: p.column_min_width,
            clearance: p.column_clearance,
            min_height: p.pier_min_height,
        };
        let (r, outside) = crate::segment3d::refine::columns::apply(points, labels, &comps, &settings);
        rep.column_to_pier = r.to_pier;
        rep.column_to_cap = r.to_cap;
        rep.column_outside = outside.len();
        rep.changed += r.to_pier + r.to_cap;
        let mut verdict = vec![Verdict::Keep; points.len()];
        for i in outside {
            verdict[i as usize] = Verdict::NotOwn;
        }
        rep.changed += resolve(&all, points, labels, &verdict, p.reexamine_k, cap);
    }
    // Compact parapet components become other, over cells of `parapet_cell` (finer than
    // `adjacency`, which at 400k points on a 250 m bridge is 1.3 m and joins a vehicle in the
    // lane to the railing 2 m away).
    {
        let cells = CellIndex::of_class(points, labels, p.parapet_cell, Class::Parapet as u8);
        for comp in cells.components(Class::Parapet as u8) {
            let members: Vec<u32> = comp.iter().flat_map(|cell| cells.members[cell].iter().copied()).collect();
            let (length, width) = horizontal_extents(points, &members, up);
            if width >= p.parapet_max_width && length <= p.parapet_min_elongation * width && on("compact_parapets") {
                rep.compact_parapets += members.len();
                rep.changed += members.len();
                for i in members {
                    labels[i as usize] = OTHER;
                }
            }
        }
    }
    let present: Vec<bool> = {
        let mut v = vec![false; NUM_CLASSES];
        for &l in labels.iter() {
            if (l as usize) < NUM_CLASSES {
                v[l as usize] = true;
            }
        }
        v
    };
    let cells = CellIndex::new(points, labels, adj);
    let mut verdict = vec![Verdict::Keep; points.len()];
    let mut unsupported = Vec::new();
    for c in 1..NUM_CLASSES as u8 {
        let carriers: Vec<u8> = carriers(c).iter().copied().filter(|&s| present[s as usize]).collect();
        for comp in cells.components(c) {
            let n: usize = comp.iter().map(|cell| cells.members[cell].len()).sum();
            if n < p.min_component_points && !LINEAR.contains(&c) && on("small_components") {
                for cell in &comp {
                    for &i in &cells.members[cell] {
                        verdict[i as usize] = Verdict::Neighbours;
                    }
                }
                rep.small_components += n;
                continue;
            }
            if carriers.is_empty() || !on("unsupported") {
                continue;
            }
            if !comp.iter().any(|cell| cells.touches(*cell, &carriers, p.support_reach as i64)) {
                for cell in &comp {
                    unsupported.extend(cells.members[cell].iter().copied());
                }
            }
        }
    }
    rep.unsupported = unsupported.len();
    for i in unsupported {
        if labels[i as usize] != OTHER {
            labels[i as usize] = OTHER;
            rep.changed += 1;
        }
    }
    rep.changed += resolve(&all, points, labels, &verdict, p.reexamine_k, cap);
    rep
}

/// Light poles grown down to the road: a light component whose lowest `pole_fit_height`
/// metres are a near-vertical line (linearity ≥ `min_linearity`, within `line_angle_deg` of
/// up) is a pole, and every point within `pole_radius` of that line between the road (plus
/// `deck_bottom_tol`) and the component's lowest point becomes light. The 2D segmenter sees a
/// pole's foot beside the railing and votes it parapet or deck (suspension suite: 207 of 1577
/// light points of seed 1). Returns the points changed.
fn extend_poles(points: &[Vec3], all: &KdTree, labels: &mut [u8], up: Vec3, adj: f32, road: &dyn Fn(Vec3) -> f32, p: &RefineParams) -> usize {
    let light = Class::Light as u8;
    let cells = CellIndex::of_class(points, labels, adj, light);
    let cos_a = p.line_angle_deg.to_radians().cos();
    let mut grow: Vec<u32> = Vec::new();
    let mut buf = Vec::new();
    for comp in cells.components(light) {
        let members: Vec<u32> = comp.iter().flat_map(|cell| cells.members[cell].iter().copied()).collect();
        let lo = members.iter().map(|&i| points[i as usize].dot(up)).fold(f32::INFINITY, f32::min);
        let base: Vec<Vec3> = members.iter().map(|&i| points[i as usize]).filter(|q| q.dot(up) <= lo + p.pole_fit_height).collect();
        if base.len() < 10 {
            continue;
        }
        let (c, cov) = moments(base.iter().copied());
        let (vals, vecs) = symmetric_eigen(cov);
        let d = vecs[0];
        if vals[0] <= 0.0 || (vals[0] - vals[1]) / vals[0] < p.min_linearity || d.dot(up).abs() < cos_a {
            continue;
        }
        let d = if d.dot(up) < 0.0 { -d } else { d };
        let bottom = road(c) + p.deck_bottom_tol;
        if bottom >= lo {
            continue;
        }
        // Walk down the axis from the component's lowest point to the road.
        let mut h = lo;
        while h > bottom - p.pole_radius {
            let a = c + d * ((h - c.dot(up)) / d.dot(up));
            all.radius(a, 2.0 * p.pole_radius, &mut buf);
            for &j in &buf {
                let q = points[j as usize];
                let off = q - c;
                let radial = off - d * off.dot(d);
                let qh = q.dot(up);
                if labels[j as usize] != light && radial.length() <= p.pole_radius && qh > bottom && qh < lo {
                    grow.push(j);
                }
            }
            h -= p.pole_radius;
        }
    }
    grow.sort_unstable();
    grow.dedup();
    for &j in &grow {
        labels[j as usize] = light;
    }
    grow.len()
}

/// Extents of `idx` in the horizontal plane along its principal axis and across it, metres
/// (2nd to 98th percentile of the projections, so a stray point does not widen a parapet).
fn horizontal_extents(points: &[Vec3], idx: &[u32], up: Vec3) -> (f32, f32) {
    if idx.len() < 3 {
        return (0.0, 0.0);
    }
    let (e1, e2) = basis(up);
    let stride = idx.len().div_ceil(20_000);
    let xy: Vec<(f64, f64)> = idx.iter().step_by(stride).map(|&i| (points[i as usize].dot(e1) as f64, points[i as usize].dot(e2) as f64)).collect();
    let ((mx, my), angle) = crate::geometry::principal_axis_2d(&xy);
    let (c, s) = (angle.cos(), angle.sin());
    let spread = |f: &dyn Fn(f64, f64) -> f64| {
        let mut v: Vec<f64> = xy.iter().map(|&(x, y)| f(x - mx, y - my)).collect();
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
        (at(0.98) - at(0.02)) as f32
    };
    (spread(&|x, y| x * c + y * s), spread(&|x, y| -x * s + y * c))
}

/// The classes one of which a component of `c` must touch.
fn carriers(c: u8) -> &'static [u8] {
    use Class::*;
    match Class::from_id(c) {
        Some(PierCap) => &[Pier as u8],
        Some(Parapet) => &[Deck as u8],
        Some(Pier) => &[PierCap as u8, Deck as u8, Tower as u8],
        Some(Light) => &[Deck as u8, Parapet as u8, Tower as u8],
        Some(Suspender) => &[Cable as u8, Deck as u8],
        _ => &[],
    }
}

fn class_points(labels: &[u8], c: u8) -> Vec<u32> {
    (0..labels.len() as u32).filter(|&i| labels[i as usize] == c).collect()
}

/// Two unit vectors orthogonal to `up` and each other.
fn basis(up: Vec3) -> (Vec3, Vec3) {
    let a = if up.x.abs() < 0.9 { Vec3::X } else { Vec3::Y };
    let e1 = (a - a.dot(up) * up).normalize();
    (e1, up.cross(e1))
}

/// Repeated RANSAC on a stride subsample of `idx`; each plane refit on its inliers.
///
/// A hypothesis is scored by its inliers, and the best few by the largest connected piece
/// of their inliers (cells of three sample spacings): over a long deck a slightly tilted
/// plane cuts through the road, the slab underside and the soffit and collects many
/// inliers in disjoint strips, while the road itself is one piece (the connectivity test of
/// Schnabel et al.'s efficient RANSAC). Only that piece is taken out before the next plane.
fn extract_planes(points: &[Vec3], idx: &[u32], up: Vec3, inlier: f32, p: &RefineParams, key: u64) -> Vec<Plane> {
    let (e1, e2) = basis(up);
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
        let planes: Vec<(Vec3, f32)> = samples
            .iter()
            .map(|&(a, b, c)| {
                let n = (b - a).cross(c - a);
                let len = n.length();
                if len < 1e-9 {
                    return (Vec3::ZERO, f32::INFINITY);
                }
                let n = n / len;
                (n, n.dot(a))
            })
            .collect();
        let counts = crate::geometry::ransac::count_inliers(&rest, &planes, inlier);
        let mut hyp: Vec<(usize, usize, Vec3, f32)> =
            planes.iter().zip(&counts).enumerate().filter(|(_, (p, _))| p.1.is_finite()).map(|(k, (&(n, d), &c))| (c as usize, k, n, d)).collect();
        hyp.sort_unstable_by(|x, y| y.0.cmp(&x.0).then(x.1.cmp(&y.1)));
        let best = hyp
            .iter()
            .take(FINALISTS)
            .filter(|h| h.0 >= min_support)
            .map(|&(_, _, n, d)| {
                let inl: Vec<usize> = (0..rest.len()).filter(|&i| (n.dot(rest[i]) - d).abs() <= inlier).collect();
                largest_piece(&rest, &inl, cell)
            })
            .max_by(|a, b| a.len().cmp(&b.len()).then(std::cmp::Ordering::Greater));
        let Some(piece) = best else { break };
        if piece.len() < min_support {
            break;
        }
        let inl: Vec<Vec3> = piece.iter().map(|&i| rest[i]).collect();
        let Some((n, d)) = fit_plane(&inl) else { break };
        let height = inl.iter().map(|q| q.dot(up)).sum::<f32>() / inl.len() as f32;
        let cells = inl.iter().map(|&q| footprint_key(q, e1, e2, p.footprint_cell)).collect();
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

/// The footprint cell of `q` on the horizontal plane spanned by `e1`, `e2`.
fn footprint_key(q: Vec3, e1: Vec3, e2: Vec3, cell: f32) -> (i64, i64) {
    ((q.dot(e1) / cell).floor() as i64, (q.dot(e2) / cell).floor() as i64)
}

/// Whether `key` or one of its 8 neighbours is in `cells`.
/// The cells within one cell (Chebyshev) of `cells`: `near_cells(cells, k)` is
/// `dilated(cells).contains(&k)`.
fn dilated(cells: &std::collections::HashSet<(i64, i64)>) -> std::collections::HashSet<(i64, i64)> {
    cells.iter().flat_map(|&(a, b)| (-1..=1).flat_map(move |da| (-1..=1).map(move |db| (a + da, b + db)))).collect()
}

fn near_cells(cells: &std::collections::HashSet<(i64, i64)>, key: (i64, i64)) -> bool {
    (-1..=1).any(|a| (-1..=1).any(|b| cells.contains(&(key.0 + a, key.1 + b))))
}

/// The largest 26-connected piece of `pts[sel]` over cubic cells of `cell`.
fn largest_piece(pts: &[Vec3], sel: &[usize], cell: f32) -> Vec<usize> {
    let mut cells: HashMap<(i64, i64, i64), Vec<usize>> = HashMap::new();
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

/// Least-squares plane through `pts`: normal is the smallest-eigenvalue eigenvector.
fn fit_plane(pts: &[Vec3]) -> Option<(Vec3, f32)> {
    if pts.len() < 3 {
        return None;
    }
    let (c, cov) = moments(pts.iter().copied());
    let (_, vecs) = symmetric_eigen(cov);
    let n = vecs[2].normalize();
    n.is_finite().then(|| (n, n.dot(c)))
}

/// Centroid and covariance.
fn moments(pts: impl Iterator<Item = Vec3> + Clone) -> (Vec3, Mat3) {
    let mut n = 0usize;
    let mut s = Vec3::ZERO;
    for q in pts.clone() {
        s += q;
        n += 1;
    }
    let c = s / n.max(1) as f32;
    let mut m = [[0f32; 3]; 3];
    for q in pts {
        let d = q - c;
        for (r, row) in m.iter_mut().enumerate() {
            for (k, v) in row.iter_mut().enumerate() {
                *v += d[r] * d[k];
            }
        }
    }
    let f = 1.0 / n.max(1) as f32;
    (c, Mat3::from_cols_array_2d(&m) * f)
}

/// Points of `idx` in linear regions shorter than `min_line_length`.
fn short_line_points(points: &[Vec3], idx: &[u32], cell: f32, p: &RefineParams) -> Vec<u32> {
    // Pool into cells.
    let mut cells: HashMap<(i64, i64, i64), Vec<u32>> = HashMap::new();
    for &i in idx {
        let q = points[i as usize] / cell;
        cells.entry((q.x.floor() as i64, q.y.floor() as i64, q.z.floor() as i64)).or_default().push(i);
    }
    let mut keys: Vec<(i64, i64, i64)> = cells.keys().copied().collect();
    keys.sort_unstable();
    let centres: Vec<Vec3> = keys.iter().map(|k| cells[k].iter().map(|&i| points[i as usize]).sum::<Vec3>() / cells[k].len() as f32).collect();
    let tree = KdTree::build(&centres);
    // Linearity and direction per cell.
    let shape: Vec<(f32, Vec3)> = centres
        .par_iter()
        .map_init(Vec::new, |buf, &q| {
            tree.radius(q, p.line_radius, buf);
            if buf.len() < 3 {
                return (0.0, Vec3::ZERO);
            }
            let (_, cov) = moments(buf.iter().map(|&j| centres[j as usize]));
            let (vals, vecs) = symmetric_eigen(cov);
            let lin = if vals[0] > 0.0 { (vals[0] - vals[1]) / vals[0] } else { 0.0 };
            (lin, vecs[0].normalize())
        })
        .collect();
    // Region growing over linear cells, neighbours within 1.5 cells.
    let cos_a = p.line_angle_deg.to_radians().cos();
    let mut region = vec![usize::MAX; centres.len()];
    let mut regions: Vec<Vec<usize>> = Vec::new();
    let mut buf = Vec::new();
    for s in 0..centres.len() {
        if region[s] != usize::MAX || shape[s].0 < p.min_linearity {
            continue;
        }
        let r = regions.len();
        region[s] = r;
        let mut members = vec![s];
        let mut stack = vec![s];
        while let Some(a) = stack.pop() {
            tree.radius(centres[a], 1.75 * cell, &mut buf);
            for &b in &buf {
                let b = b as usize;
                if region[b] == usize::MAX && shape[b].0 >= p.min_linearity && shape[a].1.dot(shape[b].1).abs() >= cos_a {
                    region[b] = r;
                    members.push(b);
                    stack.push(b);
                }
            }
        }
        regions.push(members);
    }
    let short: Vec<bool> = regions
        .iter()
        .map(|m| {
            let (c, cov) = moments(m.iter().map(|&j| centres[j]));
            let (_, vecs) = symmetric_eigen(cov);
            let dir = vecs[0].normalize();
            let (lo, hi) = m.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &j| {
                let t = (centres[j] - c).dot(dir);
                (lo.min(t), hi.max(t))
            });
            hi - lo + cell < p.min_line_length
        })
        .collect();
    // A short region touching a long one (a lantern on its pole) stays; so do non-linear
    // cells (the neighbour rule of the component stage covers them).
    let mut out = Vec::new();
    for (r, m) in regions.iter().enumerate() {
        if !short[r] {
            continue;
        }
        let attached = m.iter().any(|&a| {
            tree.radius(centres[a], 1.75 * cell, &mut buf);
            buf.iter().any(|&b| region[b as usize] != usize::MAX && !short[region[b as usize]])
        });
        if attached {
            continue;
        }
        for &j in m {
            out.extend_from_slice(&cells[&keys[j]]);
        }
    }
    out
}

/// Label each re-examined point from its nearest points that are not re-examined; returns
/// the number of labels changed.
fn resolve(all: &KdTree, points: &[Vec3], labels: &mut [u8], verdict: &[Verdict], k: usize, cap: f32) -> usize {
    if verdict.iter().all(|&v| v == Verdict::Keep) {
        return 0;
    }
    let cap2 = cap * cap;
    let todo: Vec<u32> = (0..points.len() as u32).filter(|&i| verdict[i as usize] != Verdict::Keep).collect();
    let labels_now: &[u8] = labels;
    let new: Vec<u8> = todo
        .par_iter()
        .map_init(Vec::new, |buf, &i| {
            let own = labels_now[i as usize];
            all.knn_expanding(points[i as usize], k, cap2 / 16.0, cap2, |j| verdict[j as usize] == Verdict::Keep, buf);
            let mut hist = [0u32; NUM_CLASSES];
            for &(d2, j) in buf.iter() {
                let l = labels_now[j as usize];
                if d2 <= cap2 && (l as usize) < NUM_CLASSES && (l != own || verdict[i as usize] == Verdict::Neighbours) {
                    hist[l as usize] += 1;
                }
            }
            let best = (0..NUM_CLASSES).max_by_key(|&c| (hist[c], std::cmp::Reverse(c))).expect("classes");
            if hist[best] == 0 {
                OTHER
            } else {
                best as u8
            }
        })
        .collect();
    let mut changed = 0;
    for (&i, &l) in todo.iter().zip(&new) {
        if labels[i as usize] != l {
            labels[i as usize] = l;
            changed += 1;
        }
    }
    changed
}

/// Points of each class pooled into cubic cells, for connectivity.
struct CellIndex {
    /// (class, cell) -> points.
    members: HashMap<(u8, i64, i64, i64), Vec<u32>>,
}

impl CellIndex {
    fn new(points: &[Vec3], labels: &[u8], size: f32) -> CellIndex {
        Self::build(points, labels, size, |_| true)
    }

    /// The index of class `c`'s points only (enough for [`CellIndex::components`] of `c`).
    fn of_class(points: &[Vec3], labels: &[u8], size: f32, c: u8) -> CellIndex {
        Self::build(points, labels, size, |l| l == c)
    }

    fn build(points: &[Vec3], labels: &[u8], size: f32, keep: impl Fn(u8) -> bool) -> CellIndex {
        let mut members: HashMap<(u8, i64, i64, i64), Vec<u32>> = HashMap::new();
        for (i, (&q, &l)) in points.iter().zip(labels).enumerate() {
            if !keep(l) {
                continue;
            }
            let g = q / size;
            members.entry((l, g.x.floor() as i64, g.y.floor() as i64, g.z.floor() as i64)).or_default().push(i as u32);
        }
        CellIndex { members }
    }

    /// Connected components (26-neighbourhood) of class `c`'s cells, deterministic order.
    fn components(&self, c: u8) -> Vec<Vec<(u8, i64, i64, i64)>> {
        let keys: Vec<_> = self.members.keys().copied().filter(|k| k.0 == c).collect();
        connected_components(&keys, move |(c, x, y, z)| neighbours_26((x, y, z)).map(move |(a, b, d)| (c, a, b, d)))
    }

    /// Whether a cell of one of `classes` is within `reach` cells of `cell` (Chebyshev).
    fn touches(&self, cell: (u8, i64, i64, i64), classes: &[u8], reach: i64) -> bool {
        let (_, x, y, z) = cell;
        let r = -reach..=reach;
        classes.iter().any(|&s| r.clone().any(|dx| r.clone().any(|dy| r.clone().any(|dz| self.members.contains_key(&(s, x + dx, y + dy, z + dz))))))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A grid of points on an axis-aligned rectangle.
    fn patch(out: &mut Vec<Vec3>, lo: Vec3, du: Vec3, dv: Vec3, nu: usize, nv: usize) {
        for a in 0..nu {
            for b in 0..nv {
                out.push(lo + du * a as f32 + dv * b as f32);
            }
        }
    }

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

    #[test]
    fn a_pier_cap_with_no_pier_becomes_other_and_one_on_a_pier_stays() {
        // Deck slab at z 5; a cap block under it on a pier column, a second block on nothing.
        let mut pts = Vec::new();
        let mut lab = Vec::new();
        let add = |pts: &mut Vec<Vec3>, lab: &mut Vec<u8>, from: usize, c: Class| lab.extend(std::iter::repeat_n(c as u8, pts.len() - from));
        let n = pts.len();
        patch(&mut pts, Vec3::new(0.0, 0.0, 5.0), Vec3::X * 0.1, Vec3::Y * 0.1, 300, 40);
        add(&mut pts, &mut lab, n, Class::Deck);
        for (x, with_pier) in [(5.0, true), (20.0, false)] {
            let n = pts.len();
            patch(&mut pts, Vec3::new(x, 0.0, 4.0), Vec3::X * 0.1, Vec3::Z * 0.1, 10, 10);
            add(&mut pts, &mut lab, n, Class::PierCap);
            if with_pier {
                let n = pts.len();
                patch(&mut pts, Vec3::new(x + 0.3, 0.0, 0.0), Vec3::X * 0.1, Vec3::Z * 0.1, 4, 40);
                add(&mut pts, &mut lab, n, Class::Pier);
            }
        }
        let before = lab.clone();
        let rep = refine(&pts, &mut lab, Vec3::Z, 0.1, &RefineParams::default());
        let cap_at =
            |x: f32| pts.iter().zip(&lab).filter(|(q, _)| (q.z - 4.45).abs() < 0.5 && (q.x - x - 0.45).abs() < 0.5).map(|(_, &l)| l).collect::<Vec<_>>();
        assert!(cap_at(5.0).iter().all(|&l| l == Class::PierCap as u8), "{rep:?}");
        assert!(cap_at(20.0).iter().all(|&l| l == OTHER), "{rep:?}");
        assert_eq!(rep.unsupported, 100);
        // The deck is untouched.
        assert!(before.iter().zip(&lab).filter(|(b, _)| **b == Class::Deck as u8).all(|(b, a)| a == b));
    }

    #[test]
    fn deck_points_above_the_road_and_parapet_points_below_it_are_relabelled() {
        // Road at z 0 (deck), parapet wall rising from y = 4; a strip of the wall mislabelled
        // deck, a strip of the road beside the wall mislabelled parapet.
        let mut pts = Vec::new();
        patch(&mut pts, Vec3::new(0.0, 0.0, 0.0), Vec3::X * 0.1, Vec3::Y * 0.1, 200, 40);
        let n_road = pts.len();
        patch(&mut pts, Vec3::new(0.0, 4.0, 0.1), Vec3::X * 0.1, Vec3::Z * 0.1, 200, 10);
        let mut lab: Vec<u8> = (0..pts.len()).map(|i| if i < n_road { Class::Deck as u8 } else { Class::Parapet as u8 }).collect();
        let truth = lab.clone();
        for (i, q) in pts.iter().enumerate() {
            if q.x > 5.0 && q.x < 8.0 {
                if i >= n_road && q.z > 0.5 {
                    lab[i] = Class::Deck as u8;
                }
                if i < n_road && q.y > 3.75 {
                    lab[i] = Class::Parapet as u8;
                }
            }
        }
        let wrong = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        let rep = refine(&pts, &mut lab, Vec3::Z, 0.1, &RefineParams::default());
        let left = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        assert!(wrong > 200 && left * 5 < wrong, "wrong {wrong} -> {left}: {rep:?}");
    }

    /// Road (deck) at z 0 with a parapet wall rising from y = 4.
    fn road_and_wall() -> (Vec<Vec3>, Vec<u8>) {
        let mut pts = Vec::new();
        patch(&mut pts, Vec3::new(0.0, 0.0, 0.0), Vec3::X * 0.1, Vec3::Y * 0.1, 200, 40);
        let n_road = pts.len();
        patch(&mut pts, Vec3::new(0.0, 4.0, 0.1), Vec3::X * 0.1, Vec3::Z * 0.1, 200, 10);
        let lab = (0..pts.len()).map(|i| if i < n_road { Class::Deck as u8 } else { Class::Parapet as u8 }).collect();
        (pts, lab)
    }

    #[test]
    fn a_parapet_foot_voted_deck_just_above_the_road_goes_back_to_the_parapet() {
        let (pts, truth) = road_and_wall();
        // The wall's lowest 0.3 m: within the deck-top tolerance of one voxel (30 cm), so only
        // the seam rule (an upright surface above the road) sees it. The first row, in the
        // corner with the road, has no clear local orientation and may stay.
        let mut lab = truth.clone();
        for (i, q) in pts.iter().enumerate() {
            if truth[i] == Class::Parapet as u8 && q.z < 0.35 && q.x > 3.0 && q.x < 15.0 {
                lab[i] = Class::Deck as u8;
            }
        }
        let wrong = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        let rep = refine(&pts, &mut lab, Vec3::Z, 0.3, &RefineParams::default());
        let left = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        assert!(wrong > 300 && left * 2 < wrong && rep.seam > 0, "wrong {wrong} -> {left}: {rep:?}");
    }

    #[test]
    fn a_vehicle_voted_parapet_becomes_other_and_the_parapet_stays() {
        let (mut pts, mut truth) = road_and_wall();
        // A 4.5 x 1.8 x 1.5 m box standing in the lane, 0.2 m above the road.
        let n0 = pts.len();
        let (lo, hi) = (Vec3::new(8.0, 1.0, 0.2), Vec3::new(12.5, 2.8, 1.7));
        patch(&mut pts, lo, Vec3::X * 0.1, Vec3::Z * 0.1, 45, 15);
        patch(&mut pts, Vec3::new(lo.x, hi.y, lo.z), Vec3::X * 0.1, Vec3::Z * 0.1, 45, 15);
        patch(&mut pts, lo, Vec3::Y * 0.1, Vec3::Z * 0.1, 18, 15);
        patch(&mut pts, Vec3::new(hi.x, lo.y, lo.z), Vec3::Y * 0.1, Vec3::Z * 0.1, 18, 15);
        patch(&mut pts, Vec3::new(lo.x, lo.y, hi.z), Vec3::X * 0.1, Vec3::Y * 0.1, 45, 18);
        truth.resize(pts.len(), OTHER);
        let mut lab = truth.clone();
        lab[n0..].fill(Class::Parapet as u8);
        let rep = refine(&pts, &mut lab, Vec3::Z, 0.1, &RefineParams::default());
        let vehicle_parapet = lab[n0..].iter().filter(|&&l| l == Class::Parapet as u8).count();
        let wall_kept = (0..n0).filter(|&i| truth[i] == Class::Parapet as u8 && lab[i] == Class::Parapet as u8).count();
        let wall = truth[..n0].iter().filter(|&&l| l == Class::Parapet as u8).count();
        assert!(vehicle_parapet * 20 < pts.len() - n0 && rep.compact_parapets > 0, "{vehicle_parapet} vehicle points still parapet: {rep:?}");
        assert!(wall_kept * 100 >= 99 * wall, "{wall_kept} of {wall} wall points kept");
    }

    #[test]
    fn a_cap_top_voted_deck_below_the_girder_goes_back_to_the_cap() {
        // Road at z 2 (20 x 8 m), one girder under it (bottom z 1, y in [-0.3, 0.3]), a cap
        // under the girder (z 0.2..1, x 9..11, y -3..3) on a pier column (x 9.5..10.5,
        // y -0.5..0.5, down to z -3). The cap's upper 0.4 m is voted deck.
        let mut pts = Vec::new();
        let mut truth = Vec::new();
        let mut add = |pts: &mut Vec<Vec3>, lo: Vec3, du: Vec3, dv: Vec3, nu: usize, nv: usize, c: Class| {
            let n = pts.len();
            patch(pts, lo, du, dv, nu, nv);
            truth.resize(truth.len() + pts.len() - n, c as u8);
        };
        let s = 0.1;
        add(&mut pts, Vec3::new(0.0, -4.0, 2.0), Vec3::X * s, Vec3::Y * s, 200, 80, Class::Deck);
        add(&mut pts, Vec3::new(0.0, -0.3, 1.0), Vec3::X * s, Vec3::Y * s, 200, 7, Class::Deck);
        for y in [-0.3, 0.3] {
            add(&mut pts, Vec3::new(0.0, y, 1.0 + s), Vec3::X * s, Vec3::Z * s, 200, 9, Class::Deck);
        }
        for x in [9.0, 11.0] {
            add(&mut pts, Vec3::new(x, -3.0, 0.2), Vec3::Y * s, Vec3::Z * s, 61, 8, Class::PierCap);
        }
        for y in [-3.0, 3.0] {
            add(&mut pts, Vec3::new(9.0 + s, y, 0.2), Vec3::X * s, Vec3::Z * s, 19, 8, Class::PierCap);
        }
        for x in [9.5, 10.5] {
            add(&mut pts, Vec3::new(x, -0.5, -3.0), Vec3::Y * s, Vec3::Z * s, 11, 32, Class::Pier);
        }
        for y in [-0.5, 0.5] {
            add(&mut pts, Vec3::new(9.5 + s, y, -3.0), Vec3::X * s, Vec3::Z * s, 9, 32, Class::Pier);
        }
        let mut lab = truth.clone();
        for (i, q) in pts.iter().enumerate() {
            if truth[i] == Class::PierCap as u8 && q.z > 0.6 {
                lab[i] = Class::Deck as u8;
            }
        }
        let wrong = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        let rep = refine(&pts, &mut lab, Vec3::Z, 0.1, &RefineParams::default());
        let left = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        assert!(wrong > 200 && left * 5 < wrong && rep.deck_bottom > 0, "wrong {wrong} -> {left}: {rep:?}");
        let girder_bottom_kept = (0..pts.len()).filter(|&i| truth[i] == Class::Deck as u8 && pts[i].z < 1.01).all(|i| lab[i] == Class::Deck as u8);
        assert!(girder_bottom_kept, "{rep:?}");
    }

    #[test]
    fn a_light_pole_foot_voted_parapet_grows_back_to_the_light() {
        let (mut pts, mut truth) = road_and_wall();
        // A pole of radius 0.1 at (10, 3.4), 0.6 m in front of the wall, 8 m tall; its lowest
        // 1.5 m voted parapet.
        let n0 = pts.len();
        for k in 1..160 {
            for a in 0..8 {
                let t = a as f32 / 8.0 * std::f32::consts::TAU;
                pts.push(Vec3::new(10.0 + 0.1 * t.cos(), 3.4 + 0.1 * t.sin(), k as f32 * 0.05));
            }
        }
        truth.resize(pts.len(), Class::Light as u8);
        let mut lab = truth.clone();
        for i in n0..pts.len() {
            if pts[i].z < 1.5 {
                lab[i] = Class::Parapet as u8;
            }
        }
        let wrong = lab.iter().zip(&truth).filter(|(a, b)| a != b).count();
        let rep = refine(&pts, &mut lab, Vec3::Z, 0.1, &RefineParams::default());
        let left = (n0..pts.len()).filter(|&i| lab[i] != truth[i]).count();
        assert!(wrong > 200 && left * 10 < wrong && rep.pole_extended > 0, "wrong {wrong} -> {left}: {rep:?}");
        let wall_kept = (0..n0).filter(|&i| truth[i] == Class::Parapet as u8).all(|i| lab[i] == Class::Parapet as u8);
        assert!(wall_kept, "{rep:?}");
    }

    #[test]
    fn short_linear_fragments_are_rejected_and_long_ones_kept() {
        let mut pts = Vec::new();
        for k in 0..400 {
            pts.push(Vec3::new(k as f32 * 0.05, 0.0, 10.0));
        }
        for k in 0..10 {
            pts.push(Vec3::new(5.0, 5.0, 10.0 + k as f32 * 0.05));
        }
        let idx: Vec<u32> = (0..pts.len() as u32).collect();
        let short = short_line_points(&pts, &idx, 0.2, &RefineParams::default());
        assert_eq!(short, (400..410).collect::<Vec<u32>>());
    }
}

/// Do no harm: undo refinement's relabels of points whose vote was strong. `voted` are the
/// labels before refinement, `labels` after; `votes` the per-point votes. A point keeps its
/// voted label when at least `min_views` views saw it and at least `share` of them voted that
/// label: the refinement rules use shape assumptions (a flat soffit, a prismatic column), and
/// where the data break them their evidence is weaker than that many views agreeing. Returns
/// how many relabels were undone.
pub fn protect(labels: &mut [u8], voted: &[u8], votes: &crate::segment3d::vote::Votes, share: f32, min_views: u16) -> usize {
    let mut undone = 0;
    for (i, (l, &v)) in labels.iter_mut().zip(voted).enumerate() {
        if *l == v {
            continue;
        }
        let seen = votes.visible[i];
        if seen >= min_views && (v as usize) < votes.counts[i].len() && votes.counts[i][v as usize] as f32 >= share * seen as f32 {
            *l = v;
            undone += 1;
        }
    }
    undone
}

#[cfg(test)]
mod protect_tests {
    use super::*;
    use crate::labels::NUM_CLASSES;
    use crate::segment3d::vote::Votes;

    #[test]
    fn strong_votes_are_protected_and_weak_ones_are_not() {
        let row = |c: usize, n: u16| {
            let mut r = [0u16; NUM_CLASSES];
            r[c] = n;
            r
        };
        // Point 0: deck by 5 of 5 views; 1: deck by 2 of 5; 2: deck by 2 of 2 (too few views);
        // 3: unchanged by refinement.
        let votes = Votes { counts: vec![row(1, 5), row(1, 2), row(1, 2), row(1, 5)], visible: vec![5, 5, 2, 5] };
        let voted = vec![1u8, 1, 1, 1];
        let mut labels = vec![0u8, 0, 0, 1];
        assert_eq!(protect(&mut labels, &voted, &votes, 0.8, 3), 1);
        assert_eq!(labels, vec![1, 0, 0, 1]);
    }
}

#[cfg(test)]
mod switch_tests {
    use super::*;

    #[test]
    fn a_pass_switched_off_does_nothing_and_unknown_names_are_refused() {
        // A deck slab of 40 x 10 m at 0.1 m spacing with deck-labelled points 3 m above it.
        let mut points = Vec::new();
        for i in 0..400 {
            for j in 0..100 {
                points.push(Vec3::new(i as f32 * 0.1, j as f32 * 0.1, 5.0));
            }
        }
        for k in 0..20 {
            points.push(Vec3::new(2.0 * k as f32, 5.0, 8.0));
        }
        let labels = vec![Class::Deck as u8; points.len()];
        let p = RefineParams { columns: false, ..RefineParams::default() };
        let mut on = labels.clone();
        let r = refine(&points, &mut on, Vec3::Z, 0.3, &p);
        assert_eq!(r.deck_top, 20, "deck points above the deck top: {r:?}");
        assert!(on[points.len() - 20..].iter().all(|&l| l != Class::Deck as u8));
        let mut off = labels.clone();
        let r = refine(&points, &mut off, Vec3::Z, 0.3, &RefineParams { off: vec!["deck_top".into()], ..p.clone() });
        // The next pass in line (far from every deck plane) takes them instead.
        assert_eq!((r.deck_top, r.far_from_planes), (0, 20), "{r:?}");
        let mut off = labels.clone();
        let all_off = RefineParams { off: PASSES.iter().map(|s| s.to_string()).collect(), ..p.clone() };
        let r = refine(&points, &mut off, Vec3::Z, 0.3, &all_off);
        assert_eq!(r.changed, 0, "every pass off: nothing changes: {r:?}");
        assert_eq!(off, labels);
        let e = RefineParams { off: vec!["outlier".into()], ..RefineParams::default() }.validate().unwrap_err();
        assert!(e.contains("unknown pass \"outlier\"") && e.contains("outliers"), "{e}");
    }
}

#[cfg(test)]
mod far_from_planes_tests {
    use super::*;

    /// A deck (road at 8 m over a soffit at `soffit(x)`) over ground, 30 x 10 m at 0.1 m,
    /// correctly labelled.
    fn deck(soffit: impl Fn(f32) -> f32) -> (Vec<Vec3>, Vec<u8>) {
        let (mut points, mut labels) = (Vec::new(), Vec::new());
        for i in 0..300 {
            let x = i as f32 * 0.1;
            for j in 0..100 {
                let y = j as f32 * 0.1;
                points.push(Vec3::new(x, y, 8.0));
                points.push(Vec3::new(x, y, soffit(x)));
                labels.extend([Class::Deck as u8; 2]);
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
                labels.push(if (20..30).contains(&i) && (10..20).contains(&k) { Class::Deck as u8 } else { OTHER });
            }
        }
        let p = RefineParams { columns: false, ..RefineParams::default() };
        let r = refine(&points, &mut labels, Vec3::Z, 0.3, &p);
        assert!(r.far_from_planes >= 100 && r.far_stepped_aside == 0, "{r:?}");
        let n = labels.len();
        let still_deck = labels[n - 1800..].iter().filter(|&&l| l == Class::Deck as u8).count();
        assert!(still_deck <= 10, "{still_deck} of the 100 wall points still deck: {r:?}");
    }
}

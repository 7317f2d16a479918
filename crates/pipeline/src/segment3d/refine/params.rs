//! The refinement's parameters: every number the passes use, with its reason.

/// The refinement's passes, by the name of their counter in [`super::RefineReport`], in the order
/// they run; each can be switched off with `refine.off`.
pub const PASSES: [&str; 20] = [
    "outliers",
    "deck_top",
    "deck_bottom",
    "cap_bottom",
    "off_deck",
    "far_from_planes",
    "pier_horizontal",
    "seam",
    "face_foot",
    "short_lines",
    "pole_extended",
    "suspender_top",
    "stay_ends",
    "low_piers",
    "off_deck_piers",
    "thick_hangers",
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
    /// `protect_min_views` views. `None`: off. See [`super::protect`].
    pub protect_share: Option<f32>,
    /// Fewest views that must have seen a point for its vote to be protected.
    pub protect_min_views: u16,
    /// Passes switched off, by name (see [`PASSES`]), for ablations and for scans where a
    /// pass's assumption does not hold. Default: the passes that do not earn their place in
    /// the tuning set's per-pass ablation (docs/quality.md): `short_lines`, which never raised
    /// a scan's mean IoU and lowered suspension bridges' by 0.15 on average; and, since
    /// 2026-12-17, `cap_bottom`, `compact_parapets` and `small_components`, each within
    /// ±0.01 of no change on every family's mean (compact_parapets changed no scan at all),
    /// for 3, 12 and 1 ms a 400 000-point scan. `[]` switches them all back on.
    pub off: Vec<String>,
    /// Statistical outlier filter: neighbours.
    pub outlier_k: usize,
    /// Statistical outlier filter: α of μ + α·σ.
    pub outlier_alpha: f32,
    /// ... and never below this ratio (on evenly sampled surfaces σ is tiny and μ + α·σ
    /// would flag every edge point).
    pub outlier_min_ratio: f32,
    /// A point on the line of its own class's nearest points whose class at least this many
    /// views voted is no outlier (`None`, the default: every point is judged). The filter's
    /// target is a label one view put on a point it barely saw (a silhouette pixel's class
    /// landing on the point behind); a thin member sampled sparsely (a railing, a hanger, a
    /// pole on a long span) is as far from its own class but lies on its line and was seen as
    /// that class from several sides. `Some(3)` on the tuning set (400 000 points a scan):
    /// suspension 96.16 -> 96.42 (every scan up; bled 89.65 -> 91.15), beams and cable-stayed
    /// within 0.1; but the 5M-point suspension scan of `bench/` 98.24 -> 97.85 mean IoU and,
    /// with `seed` 11, tuning beams 98.99 -> 98.17 (docs/quality.md, "2026-12-24
    /// (nineteenth)"). See [`super::outliers`].
    pub outlier_keep_views: Option<u16>,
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
    /// Tolerance around the deck top and a cap bottom, metres (`None`: 1 voxel length; for the
    /// deck top the road model's accuracy when that is finer, `PlaneModel::road_tol`).
    pub deck_top_tol: Option<f32>,
    /// Tolerance around the deck's bottom (girder undersides or slab soffit), metres: a
    /// noise bound, since a plane fitted to thousands of points is exact to millimetres.
    pub deck_bottom_tol: f32,
    /// A deck bottom covers every footprint cell where the deck has points at its depth below
    /// the road (within `deck_bottom_tol`), not only the cells of the connected piece RANSAC
    /// fitted it to: girder undersides at one depth, split by the pier caps into one strip per
    /// girder and span, are one bottom. See [`crate::segment3d::refine::planes::PlaneModel`].
    pub bottom_by_depth: bool,
    /// Pier-cap points on a deck bottom (within `deck_bottom_tol`) are re-examined, their own
    /// class allowed (see [`crate::segment3d::refine::deck_bottom`]).
    pub bottom_on_plane: bool,
    /// The deck-bottom pass's check for a deck going deeper than its bottom counts only
    /// undersides with no cap straight below them (a cap's top voted deck is not a deeper
    /// deck); see [`crate::segment3d::refine::deck_bottom`].
    pub underside_over_air: bool,
    /// ... and only regions of such undersides that leave the bottom: whose shallowest point
    /// lies within a voxel of it (a haunch starts at the soffit; a cap's bottom face voted
    /// deck lies a cap's depth below); see [`crate::segment3d::refine::deck_bottom`].
    pub haunch_from_bottom: bool,
    /// Each RANSAC plane is refitted by least trimmed squares where its piece is one surface
    /// with a few outliers ([`crate::geometry::pca::fit_plane_trimmed`]); off: the plain
    /// least-squares fit of the piece. A kerb's top inside the half-metre band of a 500 m road
    /// tilted its plain fit by 0.002, decimetres at the ends.
    pub plane_trim: bool,
    /// Score plane hypotheses and their connected pieces by MSAC (each inlier weighted by
    /// `1 - (e / inlier)²`, [`crate::geometry::ransac::msac_scores`]) instead of by their inlier
    /// count. Off by default. Counting prefers a plane tilted a few degrees through a road and
    /// the slab's underside 0.3 m below it (it gathers strips of both) to the road itself, and
    /// which of the two wins then turns on the random draw: tuning beam 42 with the bled prompt
    /// scored 91.34 with `seed` 7 and 70.92 with 11; with MSAC 91.34 with all three seeds tried,
    /// and the tuning beams' bled mean over the seeds spreads 0.03 instead of 0.96 (95.92 on
    /// average against 95.73). But at the default seed it is 95.90 against 96.27 (tuning beam 7
    /// loses a deck bottom that counting found by chance) and the report set, run once, lost
    /// two scans (a skewed beam 99.21 -> 94.67, a 400 m crest 96.04 -> 85.33). docs/quality.md,
    /// "2026-12-24 (twentieth)".
    pub plane_msac: bool,
    /// The road is the deck-top plane plus a profile along the bridge where the deck's heights
    /// depart from that plane (a crest, a sag, a grade the plane does not follow), see
    /// [`crate::segment3d::refine::road`]; off: the plane alone.
    pub road_profile: bool,
    /// Station bin of the road profile, metres: a road's grade changes by at most hundredths of
    /// a percent per metre, so 2 m bins follow any vertical curve and still hold hundreds of
    /// points each.
    pub road_bin: f32,
    /// Smallest tolerance around the road for the deck-top pass, metres (`PlaneModel::road_tol`
    /// is the road model's measured accuracy, four robust standard deviations of the deck's
    /// heights about it, at least this): half the lowest kerb (0.1 m). The spread measures the
    /// scan's noise and a crown or crossfall the road model does not follow, so the floor only
    /// has to keep a kerb's top, a parapet's foot or a vehicle's sill off the road. 0.25 is the
    /// rule before 2026-12-17 (a floor meant to hold a crossfall, which the spread measures).
    pub road_tol_floor: f32,
    /// Footprint cell for the deck-top and parapet rules, metres.
    pub footprint_cell: f32,
    /// Points farther than this many inlier distances from every plane are re-examined.
    pub far_factor: f32,
    /// `far_from_planes` steps aside for a class when more than this share of its points is
    /// far from every plane of the class (the class is not made of planes there).
    pub far_max_share: f32,
    /// A far point joined to its class's on-plane points by a smooth surface is not
    /// re-examined: a haunch's soffit curving down from the flat soffit to a pier, a curved
    /// parapet face. Joined means a chain of points of the class, each within `adjacency` of
    /// the last, with local normals (least-squares plane of the `reexamine_k` nearest points
    /// of the class) at most this many degrees apart and each point within an inlier distance
    /// of the last one's tangent plane. A pier cap's face voted deck meets the soffit at an
    /// edge (about 90°) and is still re-examined. `None`: every far point is re-examined, the
    /// rule before 2026-12-24 (tuning beam 46's haunches became pier cap).
    pub far_smooth_deg: Option<f32>,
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
    /// How far above a hanger's highest point the `suspender_top` pass follows its axis,
    /// metres: 3, above the 2.3 m of hanger measured voted cable below the main cable on the
    /// tuning set's suspension bridges (the walk stops earlier where the cable begins).
    pub suspender_reach: f32,
    /// Component stage: cell size, metres (`None`: 2 voxel lengths).
    pub adjacency: Option<f32>,
    /// Component stage: smaller components are re-examined.
    pub min_component_points: usize,
    /// Component stage: a component touches a carrying class when one of its cells is within
    /// this many cells of a carrier's (1: adjacent; more tolerates scan gaps at joints).
    pub support_reach: u32,
    /// Component stage: a carrier is a component holding at least this share of the carried
    /// component's points (0: any carrier point counts), so a few mislabelled points cannot
    /// carry a wrong component (see [`crate::segment3d::refine::unsupported`]). 0.15 since
    /// 2026-12-17 (was 0.05): on tuning beam 17 with `builtin.secondary_weight` 0.15, 1 485
    /// `other` points ended as pier cap beside 94 `other` points as pier (6.3 %), a 15-point
    /// fall of the scan that 0.15 removes (84.33 -> 99.09); every tuning scan is identical at
    /// 0.05 and 0.15 at the defaults, so no true cap there rests on less. A column of a
    /// multi-column bent is a fraction of its cap (one of three 6 m columns against a 12 m
    /// cap: about a third of its surface), hence not higher.
    pub support_min_share: f32,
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
    /// The column rule's core stops where the pier component stops being a prism: at the
    /// first slice of the core's upper half with more than this share of its points outside
    /// the footprint of the lower half (`None`: the fixed band `lo + 0.1 H` to `hi - 0.25 H`
    /// only). See [`crate::segment3d::refine::columns`].
    pub column_prism_outside: Option<f32>,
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
    /// A re-examined point whose own class the pass excluded and that has no such neighbour
    /// of another class takes the views' choice among the other classes: the class voted most
    /// if that is not its own, else the second if it had at least half the first's votes,
    /// else `other` ([`super::context::VoteSummary`]). `false`: always `other`, the rule
    /// before 2026-12-24. A railing post voted deck above the road has only road among its
    /// nearest points, all deck; the views that saw it as railing are the evidence left. A
    /// point whose own class is allowed still becomes `other` (keeping its label instead lost
    /// haunch soffits to the pier cap on the tuning beams).
    pub reexamine_votes: bool,
    /// A re-examined point takes a line class (cable, suspender, light) from its neighbours
    /// only when it lies on their line, where they make one: within twice `pole_radius` of it
    /// beyond twice their own spread about it (`context::off_line`). `false`: the neighbours'
    /// count alone, the rule before 2026-12-25.
    pub reexamine_line_check: bool,
    /// Seed of the RANSAC sampling (the planes, and the parabola of `road_profile`).
    pub seed: u64,
}

impl Default for RefineParams {
    fn default() -> Self {
        RefineParams {
            enabled: true,
            protect_share: None,
            protect_min_views: 3,
            off: ["short_lines", "cap_bottom", "compact_parapets", "small_components"].map(String::from).to_vec(),
            outlier_k: 8,
            outlier_alpha: 3.0,
            outlier_min_ratio: 2.0,
            outlier_keep_views: None,
            plane_inlier_dist: None,
            plane_iterations: 300,
            max_planes: 16,
            plane_min_share: 0.01,
            plane_sample_points: 30_000,
            horizontal_deg: 15.0,
            deck_top_share: 0.05,
            deck_top_tol: None,
            deck_bottom_tol: 0.04,
            bottom_by_depth: true,
            bottom_on_plane: true,
            underside_over_air: true,
            haunch_from_bottom: true,
            plane_trim: true,
            plane_msac: false,
            road_profile: true,
            road_bin: 2.0,
            road_tol_floor: 0.05,
            footprint_cell: 1.0,
            far_factor: 4.0,
            far_max_share: 0.1,
            far_smooth_deg: Some(10.0),
            line_cell: None,
            line_radius: 1.5,
            min_linearity: 0.6,
            line_angle_deg: 20.0,
            min_line_length: 2.0,
            pole_fit_height: 2.0,
            pole_radius: 0.25,
            suspender_reach: 3.0,
            adjacency: None,
            min_component_points: 5,
            pier_min_height: 1.5,
            support_reach: 2,
            support_min_share: 0.15,
            columns: true,
            column_margin: 0.04,
            column_slice: None,
            column_prism_outside: Some(0.25),
            column_reach: 1.0,
            column_max_area: 60.0,
            column_max_interior: 0.1,
            column_min_width: 0.2,
            column_clearance: 0.5,
            parapet_max_width: 1.2,
            parapet_min_elongation: 4.0,
            parapet_cell: 0.4,
            reexamine_k: 12,
            reexamine_line_check: true,
            reexamine_max_dist: None,
            reexamine_votes: true,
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
        if let Some(v) = self.outlier_keep_views {
            count("outlier_keep_views", v as usize, 1, 255)?;
        }
        // Cells: under 1 cm a cell holds at most one point and the cell tables grow with
        // the cloud's volume; over 100 m one cell holds a whole span.
        len("footprint_cell", self.footprint_cell, 0.01, 100.0)?;
        len("road_bin", self.road_bin, 0.1, 100.0)?;
        len("road_tol_floor", self.road_tol_floor, 1e-3, 10.0)?;
        len("parapet_cell", self.parapet_cell, 0.01, 100.0)?;
        len("far_factor", self.far_factor, 1e-3, 1000.0)?;
        len("far_max_share", self.far_max_share, 0.0, 1.0)?;
        if let Some(a) = self.far_smooth_deg {
            len("far_smooth_deg", a, 1e-3, 90.0)?;
        }
        // Neighbourhood radii: work grows with the square of the radius.
        len("line_radius", self.line_radius, 0.01, 10.0)?;
        len("column_reach", self.column_reach, 0.01, 20.0)?;
        len("pier_min_height", self.pier_min_height, 1e-3, MAX_LENGTH_M)?;
        len("min_line_length", self.min_line_length, 1e-3, MAX_LENGTH_M)?;
        len("pole_fit_height", self.pole_fit_height, 1e-3, 100.0)?;
        len("pole_radius", self.pole_radius, 1e-3, 10.0)?;
        len("suspender_reach", self.suspender_reach, 0.0, 100.0)?;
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
            ("column_prism_outside", self.column_prism_outside, 0.0, 1.0),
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
        if !(0.0..=1.0).contains(&self.support_min_share) {
            return Err(format!("refine.support_min_share must be in [0, 1], got {}", self.support_min_share));
        }
        if self.support_reach > 64 {
            return Err(format!("refine.support_reach must be in 0..=64, got {}", self.support_reach));
        }
        Ok(())
    }
}

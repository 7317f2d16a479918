//! Multi-view projection (§3.2): the bridge frame, candidate cameras, voxel visibility by
//! 3D DDA, visibility rates, view-consensus selection and rendering with index maps.
//!
//! Entry points: [`frame::BridgeFrame::estimate`], [`candidates::candidates`],
//! [`visibility::visible_voxels`], [`rate::visibility_rate_voxels`] (Eqs. 2-5),
//! [`selection::select`] (Eq. 6), [`render::render_with`]; [`crate::run::multiview`] runs
//! them in order.

pub mod camera;
pub mod candidates;
pub mod coverage;
pub mod frame;
pub mod rate;
pub mod render;
pub mod selection;
#[cfg(test)]
mod tests;
pub mod underside;
pub mod visibility;

pub use camera::{Camera, Projector};
pub use candidates::{candidates, Candidate};
pub use coverage::Coverage;
pub use frame::{BridgeFrame, Ground};
pub use rate::{visibility_rate, visibility_rate_voxels, VoxelBounds};
pub use selection::{consensus, select, Selection, SelectionRule};

use serde::{Deserialize, Serialize};

use crate::checks::{check_count, check_range, MAX_LENGTH_M};
use crate::geometry::spatial::voxel::MAX_CELLS;
use crate::geometry::{Aabb, Vec3};

/// Multi-view projection (§3.2, Algorithm 1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ViewParams {
    /// Up direction of the scan (default +z).
    pub up: [f32; 3],
    /// Voxel edge length l in metres; `None` derives it from the point spacing:
    /// `max(voxel_spacing_factor * spacing, min(diagonal / voxel_max_divisions, voxel_max_m))`.
    pub voxel_size: Option<f32>,
    /// Voxel size in units of the median point spacing (so that sampled surfaces are
    /// watertight at voxel level and rays cannot slip between points).
    pub voxel_spacing_factor: f32,
    /// Upper bound on voxels along the bounding-box diagonal (keeps DDA cost bounded).
    pub voxel_max_divisions: f32,
    /// Largest voxel the divisions bound may make, metres (`None`, the default: no such
    /// limit; the spacing's voxel and [`MAX_CELLS`] still apply). The bound makes the voxel
    /// grow with the scan's length, and on a bridge of a kilometre it is larger than a
    /// railing: 1.66 m on tuning cable-stayed 4 (a 550 m span, 1 000 m of structure), where a
    /// railing's and the road edge's points share voxels and the views show the railing a
    /// pixel high. Measured on the tuning set (docs/quality.md, "2026-12-24 (sixteenth)"):
    /// 1.0 raises cable-stayed 4 86.62 -> 92.95 and lowers suspension 10 (600 m) 95.37 ->
    /// 92.35 (lights and suspenders), and 0.8 and 0.6 do the same with more scans lower; the
    /// refinement's voxel-scale rules were tuned at the coarse voxels these scans had. Hence
    /// an option, not the default: on a long cable-stayed bridge whose railing is lost, try 1.
    pub voxel_max_m: Option<f32>,
    /// Number of candidate viewpoints per elevation ring (paper: 20).
    pub candidates: usize,
    /// Elevation angles of the candidate rings, degrees above the horizon.
    pub elevations_deg: Vec<f32>,
    /// Multiplier on the smallest camera distance that keeps the whole bridge in view.
    pub distance_factor: f32,
    /// Horizontal field of view, degrees.
    pub fov_deg: f32,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Occupied voxels closer than this many voxel lengths along the path to the viewpoint
    /// are ignored by the visibility test. The paper's literal rule (any other occupied voxel
    /// on the path hides the voxel) makes a surface hide itself at grazing angles: a ray from a
    /// voxel centre runs through its neighbours in the same surface layer for 0.5 l / tan(e)
    /// before leaving it. Skipping 2 voxel lengths keeps surfaces seen above ~14° visible.
    pub visibility_skip_voxels: f32,
    /// Δα of Eq. 2: angular width of the segments, degrees.
    pub delta_alpha_deg: f32,
    /// Width of the distance bins of Eq. 4, metres (`None`: 4 voxel lengths).
    pub bin_width: Option<f32>,
    /// d_threshold: points within this distance of their segment's line are component
    /// visibility cues P_kg (Eq. 5), metres (`None`: 2 voxel lengths).
    pub d_threshold: Option<f32>,
    /// Compute the rate of Eq. 5 on at most this many visible points (a deterministic stride
    /// subsample; 0, the default: all of them). Faster on huge scans, but measured on 3M-point
    /// synthetic scans a 300 000-point sample moves rates by up to 0.025 and can change the
    /// selection by one view (docs/views.md), so it is off by default.
    pub rate_sample_points: usize,
    /// r_threshold of Eq. 6: a view must have visibility rate above this (paper: 0.2).
    pub r_threshold: f32,
    /// Lower end of the consensus band of Eq. 6 (paper: 0.2).
    pub consensus_min: f32,
    /// Upper end of the consensus band of Eq. 6 (paper: 5).
    pub consensus_max: f32,
    /// When the coefficient of variation of the rates is below this, the rates are "similar"
    /// (§3.2.2) and every other candidate is selected instead of applying Eq. 6.
    pub similar_cv: f32,
    /// Which selected view becomes view 0, the one the user annotates (the rest follow
    /// around the ring).
    pub first_view: FirstView,
    /// Never fewer views than this; if the rule leaves fewer, the highest-rate candidates
    /// spread around the ring are taken (and the fallback is recorded). Paper selection only.
    pub min_views: usize,
    /// How views are chosen: `paper` (§3.2.2: rate threshold and consensus band on one
    /// ring), `coverage` ([`coverage`]: several rings and tiles, greedy coverage of the
    /// structure) or `auto` (default: `paper` unless a view of the whole bridge resolves more
    /// than `auto_max_m_per_px`, then `coverage`). Measured on the tuning set (docs/quality.md,
    /// 2026-12-16): coverage raises suspension bridges 91.13 -> 93.08 (four of five scans; the
    /// 500 m one 81.14 -> 89.33) and lowers beams 97.65 -> 94.16 (pier caps). Every tuning
    /// beam resolves 0.063-0.138 m per pixel in a whole-bridge view and every suspension
    /// bridge 0.281-0.903, so `auto` (0.2 m, the middle of that gap on a log scale: a 1 m
    /// railing spans 5 pixels) keeps the paper's views on the first and plans the second.
    pub selection: SelectionMode,
    /// Coverage planning: elevations of the candidate rings, degrees (`elevations_deg` is the
    /// paper selection's).
    pub coverage_elevations_deg: Vec<f32>,
    /// Coverage planning: length of the stretch of bridge one tile camera frames, metres
    /// (`None`: the larger of 40 m, 2x the structure's width and 3x its height, so a tile is
    /// a close side view about 4:3 in shape). Tiles are made only for bridges longer than 1.5
    /// tiles.
    pub tile_length: Option<f32>,
    /// Coverage planning: most tiles along the bridge.
    pub max_tiles: usize,
    /// Coverage planning: elevations of the tile cameras, degrees.
    pub tile_elevations_deg: Vec<f32>,
    /// Coverage planning: most views rendered.
    pub max_views: usize,
    /// Coverage planning: stop adding views when the best one adds less than this share of
    /// the structure's points (first sighting 1, second 0.5).
    pub coverage_min_gain: f32,
    /// Coverage planning: a sighting counts in full when the view resolves the voxel at most
    /// this many metres per pixel, and in proportion beyond (a view at twice this counts a
    /// half), so that a long bridge is not "covered" by whole-bridge views on which its
    /// railings and lights span a pixel or two. `None`: every sighting counts in full (the
    /// planner before 2026-12-24).
    pub coverage_max_m_per_px: Option<f32>,
    /// Coverage planning: frame each candidate tightly on the structure it sees.
    pub tight_framing: bool,
    /// `selection = "auto"`: plan by coverage when a view framing the whole structure would
    /// resolve more than this many metres per pixel along the bridge (structure length /
    /// `width`; see `selection` for how 0.2 was chosen).
    pub auto_max_m_per_px: f32,
    /// Add a view from under the bridge, looking straight up at the structure voxels
    /// ([`underside`]), when it sees at least `underside_min_gain` of the points that no other
    /// view sees. Every other camera looks from above the horizon, so a deck's underside was
    /// seen by none: measured in docs/views.md.
    pub underside: bool,
    /// Share of the cloud's points, seen by no other view, that the underside view must see
    /// to be kept (0.005: the coverage planner's `coverage_min_gain`; below it one more view's
    /// rendering and inference buys too little).
    pub underside_min_gain: f32,
    /// The underside view votes only for the points no other view sees (its visible set is
    /// cut down to them), so a single view from an angle the prompt never shows does not
    /// overturn the votes of the views that see a point. Measured on the tuning set against
    /// voting on every point it sees: beams 98.31 against 98.29, equal within the scans'
    /// swings (docs/quality.md, "2026-12-18 (second)").
    pub underside_fill_only: bool,
}

/// View selection rule.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SelectionMode {
    /// The paper's view consensus (§3.2.2).
    Paper,
    /// Greedy coverage of structure points ([`coverage`]).
    Coverage,
    /// The paper's rule where it holds, coverage where it does not: the paper's views frame
    /// the whole bridge in one image, which assumes a thin member (a railing, a suspender)
    /// still spans pixels. [`SelectionMode::resolve`] checks it: a view that frames the
    /// structure's length `L` in `views.width` pixels resolves `L / width` metres per pixel;
    /// above `views.auto_max_m_per_px` the bridge is planned by coverage (tiles close along it).
    Auto,
}

impl SelectionMode {
    /// The rule used for a structure `length` metres long along its axis: `Paper` or
    /// `Coverage` (never `Auto`).
    pub fn resolve(self, length: f32, p: &ViewParams) -> SelectionMode {
        match self {
            SelectionMode::Auto if length / p.width as f32 > p.auto_max_m_per_px => SelectionMode::Coverage,
            SelectionMode::Auto => SelectionMode::Paper,
            m => m,
        }
    }
}

impl Default for ViewParams {
    fn default() -> Self {
        ViewParams {
            up: [0.0, 0.0, 1.0],
            voxel_size: None,
            voxel_spacing_factor: 3.0,
            voxel_max_divisions: 700.0,
            voxel_max_m: None,
            candidates: 20,
            elevations_deg: vec![20.0],
            distance_factor: 1.05,
            fov_deg: 60.0,
            width: 1024,
            height: 768,
            visibility_skip_voxels: 2.0,
            delta_alpha_deg: 5.0,
            bin_width: None,
            d_threshold: None,
            rate_sample_points: 0,
            r_threshold: 0.2,
            consensus_min: 0.2,
            consensus_max: 5.0,
            similar_cv: 0.1,
            min_views: 3,
            first_view: FirstView::Structure,
            selection: SelectionMode::Auto,
            coverage_elevations_deg: vec![20.0, 45.0, 70.0],
            tile_length: None,
            max_tiles: 8,
            tile_elevations_deg: vec![15.0, 45.0],
            max_views: 12,
            coverage_min_gain: 0.005,
            coverage_max_m_per_px: Some(0.2),
            tight_framing: true,
            auto_max_m_per_px: 0.2,
            underside: true,
            underside_min_gain: 0.005,
            underside_fill_only: true,
        }
    }
}

/// How view 0 (the annotated view) is chosen among the selected views.
///
/// `rate`: the highest visibility rate (Eqs. 2-5), as the paper orders its views.
/// `structure` (default): the view that sees the most occupied voxels standing at least 1 m
/// above the local ground. Measured on the synthetic suite (docs/views.md), the highest-rate
/// views are the end-on views, which see the most ground and almost none of the piers
/// (0-53 pier points of ~180 000 visible); a person annotating such a view cannot mark the
/// piers, and every later view inherits the gap through the prompts. The structure count
/// needs no ground truth and picks a side view that shows every component.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FirstView {
    /// Highest visibility rate.
    Rate,
    /// Most visible structure voxels.
    Structure,
}

impl ViewParams {
    /// Check ranges; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        let v = self;
        let up = glam::Vec3::from_array(v.up);
        if !up.is_finite() || up.length() < 1e-6 {
            return Err("views.up must be a non-zero vector".into());
        }
        if let Some(l) = v.voxel_size {
            check_range("views.voxel_size", l, 1e-3, 100.0)?;
        }
        check_range("views.voxel_spacing_factor", v.voxel_spacing_factor, 0.1, 100.0)?;
        check_range("views.voxel_max_divisions", v.voxel_max_divisions, 10.0, 10_000.0)?;
        check_range("views.auto_max_m_per_px", v.auto_max_m_per_px, 1e-4, 100.0)?;
        check_range("views.underside_min_gain", v.underside_min_gain, 0.0, 1.0)?;
        check_count("views.candidates", v.candidates, 3, 360)?;
        check_elevations("views.elevations_deg", &v.elevations_deg, 1, 16)?;
        check_range("views.distance_factor", v.distance_factor, 0.1, 100.0)?;
        check_range("views.fov_deg", v.fov_deg, 10.0, 150.0)?;
        if !(64..=8192).contains(&v.width) || !(64..=8192).contains(&v.height) {
            return Err(format!("views.width and views.height must be in 64..=8192, got {}x{}", v.width, v.height));
        }
        check_range("views.visibility_skip_voxels", v.visibility_skip_voxels, 0.0, 100.0)?;
        check_range("views.delta_alpha_deg", v.delta_alpha_deg, 0.1, 90.0)?;
        if let Some(b) = v.bin_width {
            check_range("views.bin_width", b, 1e-3, MAX_LENGTH_M)?;
        }
        if let Some(d) = v.d_threshold {
            check_range("views.d_threshold", d, 1e-3, MAX_LENGTH_M)?;
        }
        check_count("views.rate_sample_points", v.rate_sample_points, 0, 1_000_000_000)?;
        if !(0.0..1.0).contains(&v.r_threshold) {
            return Err("views.r_threshold must be in [0, 1)".into());
        }
        check_range("views.consensus_min", v.consensus_min, 1e-6, 1e6)?;
        check_range("views.consensus_max", v.consensus_max, 1e-6, 1e6)?;
        if v.consensus_min > v.consensus_max {
            return Err("views.consensus_min must be at most consensus_max".into());
        }
        check_range("views.similar_cv", v.similar_cv, 0.0, 100.0)?;
        if v.min_views < 1 || v.min_views > v.candidates * v.elevations_deg.len() {
            return Err("views.min_views must be between 1 and the number of candidates".into());
        }
        check_elevations("views.coverage_elevations_deg", &v.coverage_elevations_deg, 1, 16)?;
        if let Some(t) = v.tile_length {
            check_range("views.tile_length", t, 1.0, MAX_LENGTH_M)?;
        }
        if let Some(m) = v.voxel_max_m {
            check_range("views.voxel_max_m (when set)", m, 1e-3, MAX_LENGTH_M)?;
        }
        check_count("views.max_tiles", v.max_tiles, 0, 64)?;
        check_elevations("views.tile_elevations_deg", &v.tile_elevations_deg, 0, 8)?;
        check_count("views.max_views", v.max_views, 1, 64)?;
        check_range("views.coverage_min_gain", v.coverage_min_gain, 0.0, 1.0)?;
        if let Some(r) = v.coverage_max_m_per_px {
            check_range("views.coverage_max_m_per_px (when set)", r, 1e-4, 100.0)?;
        }
        Ok(())
    }
}

impl ViewParams {
    /// The tile length for a structure box of the given width and height (see
    /// [`ViewParams::tile_length`]).
    pub fn tile_length_for(&self, width: f32, height: f32) -> f32 {
        self.tile_length.unwrap_or_else(|| 40f32.max(2.0 * width).max(3.0 * height))
    }
}

/// A list of elevations: between `lo` and `hi` of them, each in [-80°, 85°].
fn check_elevations(name: &str, list: &[f32], lo: usize, hi: usize) -> Result<(), String> {
    check_count(&format!("{name} (count)"), list.len(), lo, hi)?;
    for &e in list {
        check_range(name, e, -80.0, 85.0)?;
    }
    Ok(())
}

/// Default voxel size: `max(factor * spacing, min(diagonal / max_divisions, voxel_max_m))`,
/// then enlarged until the grid has at most [`MAX_CELLS`] cells.
pub fn auto_voxel_size(bounds: &Aabb, spacing: f32, p: &ViewParams) -> f32 {
    let diag = bounds.size().length().max(1e-3);
    let by_length = (diag / p.voxel_max_divisions).min(p.voxel_max_m.unwrap_or(f32::INFINITY));
    let mut l = p.voxel_size.unwrap_or_else(|| (p.voxel_spacing_factor * spacing).max(by_length));
    // A non-finite extent would never fit (the readers refuse one; see io::ReadOptions).
    assert!(bounds.size().is_finite() && l.is_finite() && l > 0.0, "auto_voxel_size needs a finite extent and a positive size");
    loop {
        let d = (bounds.size() / l).floor() + Vec3::ONE;
        if (d.x as f64) * (d.y as f64) * (d.z as f64) <= MAX_CELLS as f64 {
            return l;
        }
        l *= 1.25;
    }
}

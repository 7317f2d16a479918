//! Every tunable number of the pipeline, in one serde struct with `Default` and `validate()`.
//!
//! Numbers from the paper appear once, named, with the equation they come from. A params
//! file (`--params FILE`, JSON) may give any subset: missing fields take their defaults.

use serde::{Deserialize, Serialize};

/// All parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct Params {
    /// Multi-view projection: voxels, candidates, visibility rate, selection (§3.2).
    pub views: ViewParams,
    /// Rendering and index maps (end of §3.2).
    pub render: RenderParams,
    /// Which prompts each view gets (§3.3, Eq. 7).
    pub fusion: crate::fusion::PromptStrategy,
    /// The builtin segmenter.
    pub builtin: crate::segmenter::BuiltinParams,
    /// Hard voting and propagation (§3.4.1).
    pub vote: crate::vote::VoteParams,
    /// Refinement by class geometry (§3.4.2).
    pub refine: crate::refine::RefineParams,
}

/// Multi-view projection (§3.2, Algorithm 1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ViewParams {
    /// Up direction of the scan (default +z).
    pub up: [f32; 3],
    /// Voxel edge length l in metres; `None` derives it from the point spacing:
    /// `max(voxel_spacing_factor * spacing, diagonal / voxel_max_divisions)`.
    pub voxel_size: Option<f32>,
    /// Voxel size in units of the median point spacing (so that sampled surfaces are
    /// watertight at voxel level and rays cannot slip between points).
    pub voxel_spacing_factor: f32,
    /// Upper bound on voxels along the bounding-box diagonal (keeps DDA cost bounded).
    pub voxel_max_divisions: f32,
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
    /// spread around the ring are taken (and the fallback is recorded).
    pub min_views: usize,
}

impl Default for ViewParams {
    fn default() -> Self {
        ViewParams {
            up: [0.0, 0.0, 1.0],
            voxel_size: None,
            voxel_spacing_factor: 3.0,
            voxel_max_divisions: 700.0,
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

/// Rasterisation and index maps.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RenderParams {
    /// Splat radius in units of the point spacing projected at the point's depth.
    pub splat_scale: f32,
    /// Largest splat radius in pixels.
    pub max_splat_px: f32,
    /// A point is visible in a pixel when its depth is within this many metres of the
    /// z-buffer there (plus `depth_tolerance_rel` times the depth).
    pub depth_tolerance: f32,
    /// Depth-proportional part of the tolerance (range noise grows with distance).
    pub depth_tolerance_rel: f32,
    /// Background colour of empty pixels.
    pub background: [u8; 3],
}

impl Default for RenderParams {
    fn default() -> Self {
        RenderParams { splat_scale: 1.0, max_splat_px: 6.0, depth_tolerance: 0.08, depth_tolerance_rel: 0.003, background: [255, 255, 255] }
    }
}

/// `Ok` when `x` is finite and within `lo..=hi`; the message names the field and the range.
///
/// Every numeric parameter has such a range (see each `validate`). The bounds are far beyond
/// any useful value; they exist so that no parameter can ask for unbounded work or memory
/// (a service takes parameters from clients): the largest values are chosen so that one
/// stage stays within minutes and gigabytes on the largest scan a server accepts.
pub fn check_range(name: &str, x: f32, lo: f32, hi: f32) -> Result<(), String> {
    if x.is_finite() && (lo..=hi).contains(&x) {
        Ok(())
    } else {
        Err(format!("{name} must be in {lo}..={hi}, got {x}"))
    }
}

/// [`check_range`] for counts.
pub fn check_count(name: &str, x: usize, lo: usize, hi: usize) -> Result<(), String> {
    if (lo..=hi).contains(&x) {
        Ok(())
    } else {
        Err(format!("{name} must be in {lo}..={hi}, got {x}"))
    }
}

/// Largest length parameter, metres: far beyond any component of a bridge, small enough that
/// no neighbourhood or cell count derived from it overflows.
pub const MAX_LENGTH_M: f32 = 1000.0;

impl Params {
    /// Parse a JSON params file (any subset of fields) and validate it.
    pub fn from_json(text: &str) -> Result<Params, String> {
        let p: Params = serde_json::from_str(text).map_err(|e| format!("invalid params: {e}"))?;
        p.validate()?;
        Ok(p)
    }

    /// Check ranges; the message names the field. Every numeric field has a range.
    pub fn validate(&self) -> Result<(), String> {
        let v = &self.views;
        let up = glam::Vec3::from_array(v.up);
        if !up.is_finite() || up.length() < 1e-6 {
            return Err("views.up must be a non-zero vector".into());
        }
        if let Some(l) = v.voxel_size {
            check_range("views.voxel_size", l, 1e-3, 100.0)?;
        }
        check_range("views.voxel_spacing_factor", v.voxel_spacing_factor, 0.1, 100.0)?;
        check_range("views.voxel_max_divisions", v.voxel_max_divisions, 10.0, 10_000.0)?;
        check_count("views.candidates", v.candidates, 3, 360)?;
        check_count("views.elevations_deg (count)", v.elevations_deg.len(), 1, 16)?;
        for &e in &v.elevations_deg {
            check_range("views.elevations_deg", e, -80.0, 85.0)?;
        }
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
        match self.vote.rule {
            crate::vote::VoteRule::Ratio { tau } if !(tau > 0.0 && tau <= 1.0) => return Err(format!("vote.rule tau must be in (0, 1], got {tau}")),
            _ => {}
        }
        check_count("vote.propagate_k", self.vote.propagate_k, 1, 64)?;
        if let Some(d) = self.vote.propagate_max_dist {
            check_range("vote.propagate_max_dist", d, 1e-3, MAX_LENGTH_M)?;
        }
        let b = &self.builtin;
        check_count("builtin.trees", b.trees, 1, 256)?;
        check_count("builtin.max_depth", b.max_depth, 1, 32)?;
        check_count("builtin.min_leaf", b.min_leaf, 1, 100_000)?;
        check_count("builtin.samples_per_class", b.samples_per_class, 1, 100_000)?;
        check_range("builtin.secondary_weight", b.secondary_weight, 0.0, 10.0)?;
        // More random features than the segmenter has would only repeat the same ones.
        check_count("builtin.features_per_split", b.features_per_split, 1, crate::features::N_GEOM + 3)?;
        check_count("builtin.smooth_radius", b.smooth_radius, 0, 16)?;
        check_range("builtin.smooth_depth_rel", b.smooth_depth_rel, 0.0, 10.0)?;
        check_range("builtin.smooth_normal_dot", b.smooth_normal_dot, -1.0, 1.0)?;
        self.refine.validate()?;
        let r = &self.render;
        check_range("render.splat_scale", r.splat_scale, 0.01, 100.0)?;
        check_range("render.max_splat_px", r.max_splat_px, 0.5, 64.0)?;
        check_range("render.depth_tolerance", r.depth_tolerance, 0.0, MAX_LENGTH_M)?;
        check_range("render.depth_tolerance_rel", r.depth_tolerance_rel, 0.0, 1.0)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_partial_files_fill_in() {
        Params::default().validate().unwrap();
        let p = Params::from_json(r#"{"views": {"candidates": 12}}"#).unwrap();
        assert_eq!(p.views.candidates, 12);
        assert_eq!(p.views.fov_deg, 60.0);
        assert!(Params::from_json(r#"{"views": {"candidates": 1}}"#).unwrap_err().contains("candidates"));
        assert!(Params::from_json(r#"{"views": {"candidatez": 12}}"#).unwrap_err().contains("unknown field"));
        assert!(Params::from_json(r#"{"render": {"splat_scale": -1}}"#).unwrap_err().contains("splat_scale"));
    }

    #[test]
    fn absurd_values_are_refused_with_their_range() {
        for (json, field) in [
            (r#"{"refine": {"plane_iterations": 1000000000000}}"#, "refine.plane_iterations"),
            (r#"{"builtin": {"trees": 1000000}}"#, "builtin.trees"),
            (r#"{"builtin": {"smooth_radius": 100000}}"#, "builtin.smooth_radius"),
            (r#"{"builtin": {"features_per_split": 1000000000}}"#, "builtin.features_per_split"),
            (r#"{"vote": {"propagate_k": 100000}}"#, "vote.propagate_k"),
            (r#"{"refine": {"line_radius": 1e30}}"#, "refine.line_radius"),
            (r#"{"refine": {"footprint_cell": 1e-9}}"#, "refine.footprint_cell"),
        ] {
            let e = Params::from_json(json).expect_err(json);
            assert!(e.contains(field) && e.contains(".."), "{json}: {e}");
        }
    }
}

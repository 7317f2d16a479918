//! Every tunable number of the pipeline, in one serde struct with `Default` and `validate()`.
//!
//! This module only aggregates: each stage owns its parameters and their checks
//! ([`crate::views::ViewParams`], [`crate::views::render::RenderParams`],
//! [`crate::infer::fusion::PromptStrategy`], [`crate::infer::BuiltinParams`],
//! [`crate::segment3d::vote::VoteParams`], [`crate::segment3d::refine::RefineParams`], [`crate::inventory::InventoryParams`]).
//! Numbers from the paper appear once, named, with the equation they come from. A params
//! file (`--params FILE`, JSON) may give any subset: missing fields take their defaults.

use serde::{Deserialize, Serialize};

pub use crate::checks::{check_count, check_range, MAX_LENGTH_M};
use crate::infer::fusion::PromptStrategy;
use crate::infer::prompts::PromptGrow;
use crate::infer::BuiltinParams;
use crate::inventory::InventoryParams;
use crate::segment3d::refine::RefineParams;
use crate::segment3d::vote::VoteParams;
use crate::views::render::RenderParams;
use crate::views::ViewParams;

/// All parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct Params {
    /// Multi-view projection: voxels, candidates, visibility rate, selection (§3.2).
    pub views: ViewParams,
    /// Rendering and index maps (end of §3.2).
    pub render: RenderParams,
    /// Which prompts each view gets (§3.3, Eq. 7).
    pub fusion: PromptStrategy,
    /// A sparse prompt grown over its surfaces before inference.
    pub prompt_grow: PromptGrow,
    /// The builtin segmenter.
    pub builtin: BuiltinParams,
    /// Hard voting and propagation (§3.4.1).
    pub vote: VoteParams,
    /// Refinement by class geometry (§3.4.2).
    pub refine: RefineParams,
    /// The component inventory's instance split (after the method).
    pub inventory: InventoryParams,
}

impl Params {
    /// Parse a JSON params file (any subset of fields) and validate it.
    pub fn from_json(text: &str) -> Result<Params, String> {
        let p: Params = serde_json::from_str(text).map_err(|e| format!("invalid params: {e}"))?;
        p.validate()?;
        Ok(p)
    }

    /// Check ranges; the message names the field. Every numeric field of every stage has a
    /// range (see [`crate::checks`]); each stage checks its own.
    pub fn validate(&self) -> Result<(), String> {
        self.views.validate()?;
        self.render.validate()?;
        self.prompt_grow.validate()?;
        self.builtin.validate()?;
        self.vote.validate()?;
        self.refine.validate()?;
        self.inventory.validate()?;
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

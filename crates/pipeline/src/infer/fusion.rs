//! Cross-view self-prompt fusion (§3.3, Eq. 7), implemented once, outside the segmenters.
//!
//! The user's mask of view 0 is the initial prompt. With [`PromptStrategy::Fusion`] (the
//! paper's method) view 1 is prompted with {initial} and view i >= 2 with {initial, predicted
//! mask of view i-1}. The paper's ablations: [`PromptStrategy::InitialOnly`] ("Prompt1":
//! every view prompted with {initial}) and [`PromptStrategy::PreviousOnly`] ("Prompt2": view i
//! prompted with the prediction of view i-1 only; view 1 with {initial}).

use crate::error::Error;
use crate::infer::{Mask, Prompt, SegmentError, Segmenter};
use crate::views::render::View;

/// Which prompts each view gets.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PromptStrategy {
    /// {initial, previous prediction} (Eq. 7).
    #[default]
    Fusion,
    /// {initial} only ("Prompt1").
    InitialOnly,
    /// {previous prediction} only ("Prompt2").
    PreviousOnly,
}

/// Segment every view: `masks[0]` is `initial`, `masks[i]` the prediction for `views[i]`.
/// `cancelled` is checked before each view; `on_view(i)` is called after each.
pub fn propagate(
    seg: &dyn Segmenter,
    views: &[View],
    initial: &Mask,
    strategy: PromptStrategy,
    cancelled: &dyn Fn() -> bool,
    on_view: &mut dyn FnMut(usize),
) -> Result<Vec<Mask>, FusionError> {
    let mut masks: Vec<Mask> = Vec::with_capacity(views.len());
    masks.push(initial.clone());
    for i in 1..views.len() {
        if cancelled() {
            return Err(FusionError::Pipeline(Error::Cancelled));
        }
        let init = Prompt { view: &views[0], mask: &masks[0] };
        let prev = Prompt { view: &views[i - 1], mask: &masks[i - 1] };
        let prompts: Vec<Prompt> = match (strategy, i) {
            (_, 1) => vec![init],
            (PromptStrategy::Fusion, _) => vec![init, prev],
            (PromptStrategy::InitialOnly, _) => vec![init],
            (PromptStrategy::PreviousOnly, _) => vec![prev],
        };
        let m = seg.segment(&views[i], &prompts).map_err(|e| FusionError::Segment { view: i, source: e })?;
        masks.push(m);
        on_view(i);
    }
    Ok(masks)
}

/// Why propagation stopped.
#[derive(Debug, thiserror::Error)]
pub enum FusionError {
    /// A view could not be segmented.
    #[error("view {view}: {source}")]
    Segment {
        /// The view.
        view: usize,
        /// Why.
        source: SegmentError,
    },
    /// Cancelled or another pipeline error.
    #[error(transparent)]
    Pipeline(#[from] Error),
}

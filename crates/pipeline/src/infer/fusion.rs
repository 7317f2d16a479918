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
    propagate_from(seg, views, &[(0, initial.clone())], strategy, cancelled, on_view)
}

/// [`propagate`] from one or more annotated views: `annotated` holds (view, user's mask) with
/// distinct views. Every annotated mask is an initial prompt of every other view. The chain
/// starts after the first annotated view and runs around the view order (k+1, ..., n-1, 0,
/// ..., k-1), so "the previous view" of Eq. 7 is the previous one along it; an annotated view
/// on the chain keeps its mask and is the next view's previous one. With a single annotation
/// of view 0 this is exactly the paper's scheme.
pub fn propagate_from(
    seg: &dyn Segmenter,
    views: &[View],
    annotated: &[(usize, Mask)],
    strategy: PromptStrategy,
    cancelled: &dyn Fn() -> bool,
    on_view: &mut dyn FnMut(usize),
) -> Result<Vec<Mask>, FusionError> {
    let n = views.len();
    let Some(&(start, _)) = annotated.first() else {
        return Err(FusionError::Pipeline(Error::Prompt("no prompt".into())));
    };
    let mut masks: Vec<Option<Mask>> = vec![None; n];
    for (v, m) in annotated {
        if *v >= n {
            return Err(FusionError::Pipeline(Error::Prompt(format!("prompt view {v} does not exist (there are {n} views, 0 to {})", n - 1))));
        }
        if masks[*v].is_some() {
            return Err(FusionError::Pipeline(Error::Prompt(format!("view {v} has two prompts"))));
        }
        masks[*v] = Some(m.clone());
    }
    for step in 1..n {
        let i = (start + step) % n;
        if masks[i].is_some() {
            continue;
        }
        if cancelled() {
            return Err(FusionError::Pipeline(Error::Cancelled));
        }
        let prev_i = (i + n - 1) % n;
        let prev_annotated = annotated.iter().any(|(v, _)| *v == prev_i);
        let mut prompts: Vec<Prompt> = Vec::new();
        let initials = || annotated.iter().map(|(v, m)| Prompt { view: &views[*v], mask: m, annotated: true });
        let prev = Prompt { view: &views[prev_i], mask: masks[prev_i].as_ref().expect("the chain fills in order"), annotated: prev_annotated };
        match strategy {
            _ if prev_annotated => prompts.extend(initials()),
            PromptStrategy::Fusion => {
                prompts.extend(initials());
                prompts.push(prev);
            }
            PromptStrategy::InitialOnly => prompts.extend(initials()),
            PromptStrategy::PreviousOnly => prompts.push(prev),
        }
        let m = seg.segment(&views[i], &prompts).map_err(|e| FusionError::Segment { view: i, source: e })?;
        masks[i] = Some(m);
        on_view(i);
    }
    Ok(masks.into_iter().map(|m| m.expect("every view segmented")).collect())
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

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    /// Records, per segmented view, its prompts as (view width, annotated) — views are told
    /// apart by their width — and predicts a mask of the view's width.
    /// (target view width, its prompts as (view width, annotated)).
    type Call = (u32, Vec<(u32, bool)>);
    struct Recorder(Mutex<Vec<Call>>);

    impl Segmenter for Recorder {
        fn name(&self) -> &str {
            "recorder"
        }
        fn segment(&self, target: &View, prompts: &[Prompt<'_>]) -> Result<Mask, SegmentError> {
            self.0.lock().unwrap().push((target.width, prompts.iter().map(|p| (p.view.width, p.annotated)).collect()));
            Ok(Mask::empty(target.width, target.height))
        }
    }

    fn views(n: u32) -> Vec<View> {
        let camera = crate::views::Camera {
            position: crate::geometry::Vec3::ZERO,
            target: crate::geometry::Vec3::X,
            up: crate::geometry::Vec3::Z,
            fov_deg: 60.0,
            width: 64,
            height: 48,
        };
        (0..n).map(|i| View { camera, width: 64 + i, height: 48, rgb: vec![], depth: vec![], index: vec![], visible: Default::default() }).collect()
    }

    #[test]
    fn one_prompt_on_view_0_is_the_papers_scheme() {
        let v = views(4);
        let rec = Recorder(Mutex::new(Vec::new()));
        let masks = propagate(&rec, &v, &Mask::empty(64, 48), PromptStrategy::Fusion, &|| false, &mut |_| {}).unwrap();
        assert_eq!(masks.len(), 4);
        let log = rec.0.into_inner().unwrap();
        assert_eq!(log, vec![(65, vec![(64, true)]), (66, vec![(64, true), (65, false)]), (67, vec![(64, true), (66, false)])]);
    }

    #[test]
    fn the_chain_starts_after_the_first_prompt_view_and_every_annotation_prompts_every_view() {
        let v = views(5);
        let rec = Recorder(Mutex::new(Vec::new()));
        let ann = vec![(2usize, Mask::empty(66, 48)), (4, Mask::empty(68, 48))];
        let masks = propagate_from(&rec, &v, &ann, PromptStrategy::Fusion, &|| false, &mut |_| {}).unwrap();
        assert_eq!(masks[2].width, 66, "annotated masks are kept");
        let log = rec.0.into_inner().unwrap();
        // 3 (after 2: initials only), 0 (after annotated 4: initials only), 1 (after 0).
        assert_eq!(log, vec![(67, vec![(66, true), (68, true)]), (64, vec![(66, true), (68, true)]), (65, vec![(66, true), (68, true), (64, false)])]);
        let bad = propagate_from(&rec_new(), &v, &[(7, Mask::empty(1, 1))], PromptStrategy::Fusion, &|| false, &mut |_| {});
        assert!(matches!(bad, Err(FusionError::Pipeline(Error::Prompt(m))) if m.contains("view 7 does not exist")));
        let twice = propagate_from(&rec_new(), &v, &[(1, Mask::empty(65, 48)), (1, Mask::empty(65, 48))], PromptStrategy::Fusion, &|| false, &mut |_| {});
        assert!(matches!(twice, Err(FusionError::Pipeline(Error::Prompt(m))) if m.contains("two prompts")));
    }

    fn rec_new() -> Recorder {
        Recorder(Mutex::new(Vec::new()))
    }
}

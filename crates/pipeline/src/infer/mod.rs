//! 2D in-context inference (§3.3): the [`Segmenter`] trait, its prompts and masks, the
//! builtin segmenter ([`builtin`]) and cross-view self-prompt fusion ([`fusion`]).
//!
//! A segmenter labels one rendered [`View`] from prompts: views with a class-id [`Mask`]
//! (255 = not annotated). Masks are multi-class: every class is segmented in one pass.
//! Segmenters are `Send + Sync` and report errors, never panic. The `seggpt` crate holds
//! the other implementation.

pub mod builtin;
pub mod fusion;
pub mod prompts;

pub use builtin::{BuiltinParams, BuiltinSegmenter};

use crate::labels::{Label, UNANNOTATED};
use crate::views::render::View;

/// A class-id mask of a view (row-major, `UNANNOTATED` where unknown or empty).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Mask {
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// Label per pixel.
    pub data: Vec<Label>,
}

impl Mask {
    /// A mask of `UNANNOTATED` pixels.
    pub fn empty(width: u32, height: u32) -> Mask {
        Mask { width, height, data: vec![UNANNOTATED; (width * height) as usize] }
    }
}

/// One prompt: a view and its mask.
#[derive(Clone, Copy, Debug)]
pub struct Prompt<'a> {
    /// The prompt view.
    pub view: &'a View,
    /// Its mask.
    pub mask: &'a Mask,
    /// True for a user's annotation, false for a predicted mask (the builtin segmenter trains
    /// less on predictions, so their errors do not compound around the views).
    pub annotated: bool,
}

/// Why segmentation failed.
#[derive(Debug, thiserror::Error)]
pub enum SegmentError {
    /// No prompt pixel is annotated (and has a point behind it).
    #[error("the prompts have no annotated pixel on a point")]
    NoAnnotation,
    /// Mask and view sizes differ.
    #[error("mask is {mask_w}x{mask_h} but the view is {view_w}x{view_h}")]
    SizeMismatch {
        /// Mask width.
        mask_w: u32,
        /// Mask height.
        mask_h: u32,
        /// View width.
        view_w: u32,
        /// View height.
        view_h: u32,
    },
    /// The backend failed (model, runtime).
    #[error("segmenter backend: {0}")]
    Backend(String),
}

/// A 2D in-context segmenter.
pub trait Segmenter: Send + Sync {
    /// Short name ("builtin", "seggpt").
    fn name(&self) -> &str;
    /// Label every pixel of `target` from `prompts`.
    fn segment(&self, target: &View, prompts: &[Prompt<'_>]) -> Result<Mask, SegmentError>;

    /// Label the cloud's points `points` directly from `prompts`, for points no view shows;
    /// `None` when the segmenter cannot (it needs an image), and the caller propagates labels
    /// from neighbours instead.
    fn classify_points(&self, _prompts: &[Prompt<'_>], _points: &[u32]) -> Result<Option<Vec<Label>>, SegmentError> {
        Ok(None)
    }
}

/// The mask a careful annotator would paint on `view`: every pixel with a point takes the
/// point's true label (`labels` per input point); empty pixels stay unannotated.
pub fn oracle_mask(view: &View, labels: &[Label]) -> Mask {
    Mask { width: view.width, height: view.height, data: view.index.iter().map(|&i| if i >= 0 { labels[i as usize] } else { UNANNOTATED }).collect() }
}

/// Share of pixels annotated in `truth` that `pred` labels the same (None when none are).
pub fn pixel_accuracy(pred: &Mask, truth: &Mask) -> Option<f64> {
    let (mut n, mut ok) = (0u64, 0u64);
    for (&p, &t) in pred.data.iter().zip(&truth.data) {
        if t != UNANNOTATED {
            n += 1;
            ok += (p == t) as u64;
        }
    }
    (n > 0).then(|| ok as f64 / n as f64)
}

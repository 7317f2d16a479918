//! The `seggpt` segmenter: SegGPT exported to ONNX (tools/export_seggpt.py), run with ONNX
//! Runtime through `ort` (`load-dynamic`: the library is loaded at run time from a path).
//!
//! Entry points: [`SegGpt::load`] (library + model paths, intra-op threads) and the
//! [`Segmenter`] impl. Classes map to palette indices class + 1 (9 labels); palette index 0
//! (black) is "not annotated", so a prompt's unannotated pixels and a prediction's black
//! pixels both mean "unknown". Several prompts go in one batch (feature ensemble); a single
//! prompt is sent twice (see the export script for why B >= 2).

pub mod preprocess;

use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use ort::session::Session;
use ort::value::Tensor;
use pipeline::infer::{Mask, Prompt, SegmentError, Segmenter};
use pipeline::labels::{Label, UNANNOTATED};
use pipeline::views::render::View;

use crate::preprocess::{decode, image_tensor, mask_tensor, palette, SIDE};

/// Palette labels: bridgeseg's 9 classes.
pub const NUM_LABELS: usize = 9;

/// Why the model could not be loaded or run.
#[derive(Debug, thiserror::Error)]
pub enum SegGptError {
    /// The ONNX Runtime shared library is missing or unusable.
    #[error(
        "cannot load ONNX Runtime from {path}: {reason} (install the onnxruntime wheel and point ORT_DYLIB_PATH or the config at capi/libonnxruntime.so.*)"
    )]
    Runtime {
        /// Library path tried.
        path: String,
        /// Why.
        reason: String,
    },
    /// The model file is missing or not a SegGPT export.
    #[error("cannot load the SegGPT model {path}: {reason}")]
    Model {
        /// Model path.
        path: String,
        /// Why.
        reason: String,
    },
    /// Inference failed.
    #[error("SegGPT inference failed: {0}")]
    Run(String),
}

/// A loaded SegGPT model.
pub struct SegGpt {
    // `Session::run` needs `&mut`; one inference at a time per model.
    session: Mutex<Session>,
    palette: Vec<[u8; 3]>,
}

/// One prompt as raw pixels: interleaved RGB8 image and palette-index mask of the same size.
pub struct RawPrompt<'a> {
    /// Image.
    pub rgb: &'a [u8],
    /// Palette indices (0 = not annotated).
    pub mask: &'a [u8],
    /// Width.
    pub width: usize,
    /// Height.
    pub height: usize,
}

/// ONNX Runtime allows one environment per process: the first load creates it from its
/// library path, later loads reuse it (and must name the same library).
fn environment(library: &Path) -> Result<ort::environment::Environment, SegGptError> {
    static ENV: OnceLock<Mutex<Option<(PathBuf, ort::environment::Environment)>>> = OnceLock::new();
    let rt = |e: String| SegGptError::Runtime { path: library.display().to_string(), reason: e };
    let mut slot = ENV.get_or_init(|| Mutex::new(None)).lock().map_err(|_| rt("a previous load panicked".into()))?;
    if let Some((path, env)) = slot.as_ref() {
        if path != library {
            return Err(rt(format!("ONNX Runtime was already loaded from {} in this process", path.display())));
        }
        return Ok(env.clone());
    }
    let env = ort::init_from(library).map_err(|e| rt(e.to_string()))?.with_name("bridgeseg").build().map_err(|e| rt(e.to_string()))?;
    *slot = Some((library.to_path_buf(), env.clone()));
    Ok(env)
}

impl SegGpt {
    /// Load ONNX Runtime from `library` and the model from `model`.
    pub fn load(library: &Path, model: &Path, intra_threads: usize) -> Result<SegGpt, SegGptError> {
        if !library.exists() {
            return Err(SegGptError::Runtime { path: library.display().to_string(), reason: "no such file".into() });
        }
        if !model.exists() {
            return Err(SegGptError::Model { path: model.display().to_string(), reason: "no such file".into() });
        }
        let env = environment(library)?;
        let me = |e: String| SegGptError::Model { path: model.display().to_string(), reason: e };
        let session = Session::builder(&env)
            .map_err(|e| me(e.to_string()))?
            .with_intra_threads(intra_threads.max(1))
            .map_err(|e| me(e.to_string()))?
            .commit_from_file(model)
            .map_err(|e| me(e.to_string()))?;
        let names: Vec<&str> = session.inputs().iter().map(|i| i.name()).collect();
        for want in ["pixel_values", "prompt_pixel_values", "prompt_masks"] {
            if !names.contains(&want) {
                return Err(me(format!("input {want:?} missing (inputs: {names:?}); export it with tools/export_seggpt.py")));
            }
        }
        Ok(SegGpt { session: Mutex::new(session), palette: palette(NUM_LABELS) })
    }

    /// Run on raw pixels: returns the raw bottom half of row 0 (CHW f32 [3, 448, 448]) and
    /// the decoded palette indices at the target size.
    pub fn infer(&self, target: &[u8], tw: usize, th: usize, prompts: &[RawPrompt<'_>]) -> Result<(Vec<f32>, Vec<u8>), SegGptError> {
        if prompts.is_empty() {
            return Err(SegGptError::Run("no prompt".into()));
        }
        let t = image_tensor(target, tw, th);
        let mut rows: Vec<(Vec<f32>, Vec<f32>)> =
            prompts.iter().map(|p| (image_tensor(p.rgb, p.width, p.height), mask_tensor(p.mask, p.width, p.height, &self.palette))).collect();
        if rows.len() == 1 {
            rows.push(rows[0].clone());
        }
        let b = rows.len();
        let plane = 3 * SIDE * SIDE;
        let mut pv = Vec::with_capacity(b * plane);
        let mut ppv = Vec::with_capacity(b * plane);
        let mut pm = Vec::with_capacity(b * plane);
        for (img, mask) in &rows {
            pv.extend_from_slice(&t);
            ppv.extend_from_slice(img);
            pm.extend_from_slice(mask);
        }
        let shape = vec![b as i64, 3, SIDE as i64, SIDE as i64];
        let run = |e: ort::Error| SegGptError::Run(e.to_string());
        let inputs = ort::inputs![
            "pixel_values" => Tensor::from_array((shape.clone(), pv)).map_err(run)?,
            "prompt_pixel_values" => Tensor::from_array((shape.clone(), ppv)).map_err(run)?,
            "prompt_masks" => Tensor::from_array((shape, pm)).map_err(run)?,
        ];
        let mut session = self.session.lock().map_err(|_| SegGptError::Run("a previous inference panicked".into()))?;
        let outputs = session.run(inputs).map_err(run)?;
        let (oshape, data) = outputs["pred_masks"].try_extract_tensor::<f32>().map_err(run)?;
        if oshape.len() != 4 || oshape[1] != 3 || oshape[2] != 2 * SIDE as i64 || oshape[3] != SIDE as i64 {
            return Err(SegGptError::Run(format!("unexpected output shape {oshape:?}")));
        }
        // Row 0, bottom half, CHW.
        let mut bottom = Vec::with_capacity(plane);
        for c in 0..3 {
            let base = c * 2 * SIDE * SIDE + SIDE * SIDE;
            bottom.extend_from_slice(&data[base..base + SIDE * SIDE]);
        }
        let decoded = decode(&bottom, tw, th, &self.palette);
        Ok((bottom, decoded))
    }
}

impl Segmenter for SegGpt {
    fn name(&self) -> &str {
        "seggpt"
    }

    fn segment(&self, target: &View, prompts: &[Prompt<'_>]) -> Result<Mask, SegmentError> {
        let mut idx_masks = Vec::with_capacity(prompts.len());
        for p in prompts {
            if p.mask.width != p.view.width || p.mask.height != p.view.height {
                return Err(SegmentError::SizeMismatch { mask_w: p.mask.width, mask_h: p.mask.height, view_w: p.view.width, view_h: p.view.height });
            }
            let m: Vec<u8> = p.mask.data.iter().map(|&c| if c == UNANNOTATED || c.index() >= NUM_LABELS { 0 } else { c.id() + 1 }).collect();
            idx_masks.push(m);
        }
        if idx_masks.iter().all(|m| m.iter().all(|&v| v == 0)) {
            return Err(SegmentError::NoAnnotation);
        }
        let raw: Vec<RawPrompt> = prompts
            .iter()
            .zip(&idx_masks)
            .map(|(p, m)| RawPrompt { rgb: &p.view.rgb, mask: m, width: p.view.width as usize, height: p.view.height as usize })
            .collect();
        let (_, decoded) = self.infer(&target.rgb, target.width as usize, target.height as usize, &raw).map_err(|e| SegmentError::Backend(e.to_string()))?;
        let data = decoded.iter().zip(&target.index).map(|(&k, &i)| if i < 0 || k == 0 { UNANNOTATED } else { Label::from_id(k - 1) }).collect();
        Ok(Mask { width: target.width, height: target.height, data })
    }
}

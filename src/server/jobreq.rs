//! A job request (`POST /v1/jobs`) checked against its scan's view 0, without I/O: the
//! route calls [`check_job_request`] off the async threads, and `fuzz/fuzz_targets/job.rs`
//! calls it on arbitrary bytes.

use super::error::{ApiError, Code};
use super::{Config, JobSettings, SegmenterChoice};

/// What a valid request asks for.
pub struct CheckedJob {
    /// The parameters and service-level settings.
    pub settings: JobSettings,
    /// Class ids the prompt may use (`None`: all).
    pub allowed: Option<Vec<pipeline::labels::Label>>,
    /// What the prompt annotates, with warnings for missing and sparse classes.
    pub prompt: pipeline::run::PromptReport,
}

/// Width and height a PNG declares in its IHDR chunk, read without decoding any pixel.
pub fn png_size(bytes: &[u8]) -> Option<(u32, u32)> {
    if bytes.len() < 24 || &bytes[..8] != b"\x89PNG\r\n\x1a\n" || &bytes[12..16] != b"IHDR" {
        return None;
    }
    Some((u32::from_be_bytes(bytes[16..20].try_into().ok()?), u32::from_be_bytes(bytes[20..24].try_into().ok()?)))
}

/// Check a request's `params` JSON, `classes` and prompt PNG against view 0 (`width` x
/// `height`, its index map from `index`, read only once everything cheaper passed).
pub fn check_job_request(
    config: &Config,
    params_text: Option<&str>,
    classes: Option<&str>,
    prompt_png: &[u8],
    width: u32,
    height: u32,
    index: impl FnOnce() -> Result<Vec<i32>, ApiError>,
) -> Result<CheckedJob, ApiError> {
    let (settings, allowed) = check_settings(config, params_text, classes)?;
    let (mask, index) = check_prompt(prompt_png, "view 0", width, height, index, allowed.as_deref())?;
    let prompt = pipeline::run::prompt_report(&mask, &index, allowed.as_deref());
    Ok(CheckedJob { settings, allowed, prompt })
}

/// Check a request's `params` JSON and `classes`: the settings and the allowed class ids.
pub fn check_settings(
    config: &Config,
    params_text: Option<&str>,
    classes: Option<&str>,
) -> Result<(JobSettings, Option<Vec<pipeline::labels::Label>>), ApiError> {
    let pv: serde_json::Value = match params_text {
        Some(t) if !t.trim().is_empty() => serde_json::from_str(t).map_err(|e| ApiError::new(Code::InvalidParams, format!("params is not JSON: {e}")))?,
        _ => serde_json::json!({}),
    };
    let settings = JobSettings::from_value(pv).map_err(|e| ApiError::new(Code::InvalidParams, e))?;
    if settings.segmenter == SegmenterChoice::Seggpt && config.seggpt_model.is_none() {
        return Err(ApiError::new(Code::InvalidParams, "segmenter \"seggpt\" is not available here (builtin only: the server has no seggpt_model)"));
    }
    let defaults = pipeline::params::Params::default();
    if settings.params.views != defaults.views || settings.params.render != defaults.render {
        return Err(ApiError::new(Code::InvalidParams, "views and render parameters are fixed per scan (its views are rendered at upload); leave them out"));
    }
    if let Some(url) = &settings.callback_url {
        super::webhook::check_callback(config, url).map_err(|e| ApiError::new(Code::CallbackNotAllowed, e))?;
    }
    let allowed = crate::segment::parse_classes(classes).map_err(|e| ApiError::new(Code::UnknownClass, format!("{e:#}")))?;
    Ok((settings, allowed))
}

/// Check one prompt PNG against its view (`what`, e.g. "view 0", names it in errors; `width`
/// x `height`; its index map from `index`, read only once the declared size passed): the mask
/// and the index map.
pub fn check_prompt(
    prompt_png: &[u8],
    what: &str,
    width: u32,
    height: u32,
    index: impl FnOnce() -> Result<Vec<i32>, ApiError>,
    allowed: Option<&[pipeline::labels::Label]>,
) -> Result<(pipeline::infer::Mask, Vec<i32>), ApiError> {
    // The declared size first: a 10000 x 10000 prompt is refused before any pixel is decoded.
    match png_size(prompt_png) {
        None => return Err(ApiError::new(Code::InvalidPrompt, format!("the prompt of {what} is not a PNG image"))),
        Some(size) if size != (width, height) => {
            return Err(ApiError::new(
                Code::InvalidPrompt,
                format!("the mask is {}x{} but {what} is {width}x{height} (render it with the same parameters)", size.0, size.1),
            ));
        }
        Some(_) => {}
    }
    let mask = crate::segment::prompt_from_png(prompt_png).map_err(|e| ApiError::new(Code::InvalidPrompt, format!("{what}: {e:#}")))?;
    let index = index()?;
    pipeline::run::validate_prompt_against(&mask, width, height, &index, allowed).map_err(|e| ApiError::new(Code::InvalidPrompt, format!("{what}: {e}")))?;
    Ok((mask, index))
}

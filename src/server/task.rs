//! One unit of the service's CPU work — preparing a scan's views, or running a job — as a
//! process of its own (`bridgeseg run-task SPEC.json`, hidden from `--help`).
//!
//! Why a process and not a thread: a request must never stop the service. In its own process
//! a job that aborts (an allocation failure), panics, loops or is cancelled takes nothing else
//! down: the server kills it within a tick on cancel or at its wall-clock limit, caps its
//! address space (`RLIMIT_AS`), and reads how it ended from its exit status. The task watches
//! its parent and exits when the server dies (`kill -9` of the server leaves no orphan).
//!
//! Protocol: the server writes [`TaskSpec`] as JSON into the task's output directory and
//! starts the task; the task prints progress lines `progress STAGE TOTAL DONE` on stdout
//! (throttled to ~10 per second), writes its outputs into `out_dir`, and ends with
//! `outcome.json` (`{"ok": …}` or `{"error": {code, message}}`) and exit code 0 or
//! [`EXIT_ERROR`]. Any other ending (exit 101 for a panic, a signal) is read by the server.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context, Result};
use pipeline::io::{ReadOptions, WriteOptions};
use pipeline::labels::Label;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

/// Exit code of a task that failed with a classified error in `outcome.json`.
pub const EXIT_ERROR: i32 = 2;
/// Exit code of a task whose server died (its parent process changed).
pub const EXIT_ORPHANED: i32 = 3;

/// What a task does.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskKind {
    /// Parse the upload and render its views into `out_dir`.
    Prepare,
    /// Segment the scan from the prompt; results into `out_dir`.
    Job,
}

/// Everything a task needs, written by the server as `spec.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TaskSpec {
    /// Prepare or job.
    pub kind: TaskKind,
    /// The uploaded scan.
    pub scan_file: PathBuf,
    /// Its format hint.
    pub format: Option<String>,
    /// Where outputs go (created by the server; removed by it unless the task succeeded).
    pub out_dir: PathBuf,
    /// Reader limits.
    pub max_points: u64,
    /// Reader limit, metres.
    pub max_extent: f64,
    /// Threads of the task's rayon pool (0: all cores).
    pub threads: usize,
    /// Address-space limit of the task, bytes (0: none).
    pub memory_limit: u64,
    /// Job: the stored params JSON (pipeline params plus `segmenter`, `callback_url`).
    pub params: Option<Value>,
    /// Job: allowed class ids.
    pub classes: Option<Vec<Label>>,
    /// Job: the prompt PNG.
    pub prompt_file: Option<PathBuf>,
    /// Job: the view the prompt annotates.
    #[serde(default)]
    pub prompt_view: usize,
    /// Job: further prompts, (view, PNG file), in the request's order.
    #[serde(default)]
    pub extra_prompts: Vec<(usize, PathBuf)>,
    /// Job: the SegGPT model, when the server has one.
    pub seggpt_model: Option<PathBuf>,
}

/// Why a scan's preparation or a job failed, as its `error.code` says (the OpenAPI
/// document's list for failed scans and jobs; a test keeps the two equal).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailureCode {
    /// The disk filled up (the task is retried later, not failed).
    InsufficientStorage,
    /// The scan has more points than the server's limit.
    TooManyPoints,
    /// The scan cannot be read or is degenerate.
    InvalidScan,
    /// The prompt does not fit the scan's view.
    InvalidPrompt,
    /// The parameters are invalid.
    InvalidParams,
    /// The pipeline reported an error.
    PipelineFailed,
    /// The pipeline panicked.
    PipelinePanicked,
    /// The task needed more memory than the server allows.
    OutOfMemory,
    /// The task ran longer than the server allows.
    Timeout,
    /// The task crashed repeatedly and is not retried.
    Quarantined,
    /// The server running the task stopped too often.
    WorkerLost,
    /// The task ended without a result (a bug).
    Internal,
}

impl FailureCode {
    /// Every code.
    pub const ALL: [FailureCode; 12] = [
        FailureCode::InsufficientStorage,
        FailureCode::TooManyPoints,
        FailureCode::InvalidScan,
        FailureCode::InvalidPrompt,
        FailureCode::InvalidParams,
        FailureCode::PipelineFailed,
        FailureCode::PipelinePanicked,
        FailureCode::OutOfMemory,
        FailureCode::Timeout,
        FailureCode::Quarantined,
        FailureCode::WorkerLost,
        FailureCode::Internal,
    ];

    /// The text clients see.
    pub fn as_str(self) -> &'static str {
        match self {
            FailureCode::InsufficientStorage => "insufficient_storage",
            FailureCode::TooManyPoints => "too_many_points",
            FailureCode::InvalidScan => "invalid_scan",
            FailureCode::InvalidPrompt => "invalid_prompt",
            FailureCode::InvalidParams => "invalid_params",
            FailureCode::PipelineFailed => "pipeline_failed",
            FailureCode::PipelinePanicked => "pipeline_panicked",
            FailureCode::OutOfMemory => "out_of_memory",
            FailureCode::Timeout => "timeout",
            FailureCode::Quarantined => "quarantined",
            FailureCode::WorkerLost => "worker_lost",
            FailureCode::Internal => "internal",
        }
    }

    /// The code of a text, if it is one.
    pub fn parse(s: &str) -> Option<FailureCode> {
        FailureCode::ALL.into_iter().find(|c| c.as_str() == s)
    }
}

/// A classified failure: the code the client sees and a message without server paths.
#[derive(Debug)]
struct Failure {
    code: FailureCode,
    message: String,
}

/// Entry point of `bridgeseg run-task SPEC`.
pub fn main(spec_path: &Path) -> Result<()> {
    let spec: TaskSpec = serde_json::from_slice(&std::fs::read(spec_path).context("cannot read the task spec")?).context("invalid task spec")?;
    watch_parent();
    if spec.memory_limit > 0 {
        rlimit::setrlimit(rlimit::Resource::AS, spec.memory_limit, spec.memory_limit).context("cannot set the memory limit")?;
    }
    let threads = if spec.threads == 0 { std::thread::available_parallelism().map_or(2, |n| n.get()) } else { spec.threads };
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).thread_name(|i| format!("task-{i}")).build()?;
    let progress = LineProgress::default();
    failpoint(spec.kind);
    let result = pool.install(|| match spec.kind {
        TaskKind::Prepare => prepare(&spec, &progress),
        TaskKind::Job => job(&spec, &progress),
    });
    let (outcome, code) = match result {
        Ok(v) => (json!({"ok": v}), 0),
        Err(e) => {
            let f = classify(spec.kind, &e);
            (json!({"error": {"code": f.code.as_str(), "message": f.message}}), EXIT_ERROR)
        }
    };
    crate::files::write_bytes(&spec.out_dir.join("outcome.json"), outcome.to_string().as_bytes())?;
    std::io::stdout().flush()?;
    std::process::exit(code);
}

/// Fault injection for the service's crash tests (tests/abuse.rs): with
/// `BRIDGESEG_TASK_FAULT=KIND:FAULT` in the server's environment (KIND `prepare` or `job`,
/// FAULT `panic`, `abort` or `spin`), every task of that kind panics, aborts as an allocation
/// failure does, or spins forever. Unset in production: the variable is read here only.
fn failpoint(kind: TaskKind) {
    let Ok(v) = std::env::var("BRIDGESEG_TASK_FAULT") else { return };
    let Some((k, fault)) = v.split_once(':') else { return };
    if (k == "job") != (kind == TaskKind::Job) || !matches!(k, "job" | "prepare") {
        return;
    }
    match fault {
        "panic" => panic!("injected fault (BRIDGESEG_TASK_FAULT)"),
        "abort" => std::process::abort(),
        "spin" => loop {
            std::hint::spin_loop();
        },
        _ => {}
    }
}

/// Exit when the parent (the server) is gone: its children are re-parented, so the parent
/// id changes. Polled every 250 ms.
fn watch_parent() {
    let parent = std::os::unix::process::parent_id();
    std::thread::spawn(move || loop {
        std::thread::sleep(Duration::from_millis(250));
        if std::os::unix::process::parent_id() != parent {
            std::process::exit(EXIT_ORPHANED);
        }
    });
}

/// Progress as stdout lines, at most one per 100 ms within a stage.
#[derive(Default)]
struct LineProgress {
    state: Mutex<(String, u64, u64, Option<Instant>)>,
}

impl LineProgress {
    fn emit(stage: &str, total: u64, done: u64) {
        let mut out = std::io::stdout().lock();
        let _ = writeln!(out, "progress {} {total} {done}", stage.replace(' ', "_"));
        let _ = out.flush();
    }
}

impl pipeline::progress::Progress for LineProgress {
    fn start(&self, stage: &str, total: u64) {
        let mut s = self.state.lock().expect("progress lock");
        *s = (stage.to_string(), total, 0, Some(Instant::now()));
        LineProgress::emit(stage, total, 0);
    }
    fn advance(&self, n: u64) {
        let mut s = self.state.lock().expect("progress lock");
        s.2 += n;
        if s.3.is_none_or(|t| t.elapsed() >= Duration::from_millis(100)) || s.2 >= s.1 {
            s.3 = Some(Instant::now());
            LineProgress::emit(&s.0, s.1, s.2);
        }
    }
}

fn read_scan(spec: &TaskSpec) -> Result<pipeline::cloud::PointCloud> {
    let f = std::fs::File::open(&spec.scan_file).context("cannot open the uploaded scan")?;
    let name = spec.format.as_ref().map(|f| format!("scan.{f}"));
    Ok(pipeline::io::read_file(f, name.as_deref(), &ReadOptions { max_points: spec.max_points, max_extent: spec.max_extent })?)
}

/// Parse and render: `out_dir/views/` plus `{points, info, views}`.
fn prepare(spec: &TaskSpec, progress: &LineProgress) -> Result<Value> {
    use pipeline::progress::Progress;
    progress.start("reading", 1);
    let cloud = read_scan(spec)?;
    progress.advance(1);
    let params = pipeline::params::Params::default();
    let mv = pipeline::run::multiview(&cloud, &params, progress)?;
    progress.start("writing views", 1);
    let views_dir = spec.out_dir.join("views");
    crate::views::write_views(&views_dir, &cloud, &mv, &params)?;
    // Depth and normals for the web painter's fill-surface tool.
    for (i, v) in mv.views.iter().enumerate() {
        crate::files::write_bytes(&views_dir.join(format!("view_{i:03}_surface.bin")), &crate::surface::encode(v))?;
    }
    // Their size counts against the tenant's storage quota.
    let views_bytes: u64 = std::fs::read_dir(&views_dir)?.map(|e| Ok(e?.metadata()?.len())).sum::<std::io::Result<u64>>()?;
    progress.advance(1);
    let (lo, hi) = cloud.world_bounds();
    let info = json!({
        "format": cloud.source.format.name(),
        "detail": cloud.source.detail,
        "bounds": {"min": lo.to_array(), "max": hi.to_array()},
        "properties": cloud.attributes.iter().map(|a| a.name.clone()).collect::<Vec<_>>(),
        "has_color": cloud.color.is_some(),
        "warnings": cloud.source.warnings,
        "crs": cloud.source.crs(),
    });
    Ok(json!({"points": cloud.len(), "info": info, "views": crate::views::views_json(&cloud, &mv, &params), "views_bytes": views_bytes}))
}

/// Segment: `out_dir/result.{ply,las,laz}` (with the `instance` column),
/// `inventory.{json,ifc,geojson}`, `mask_NNN.png`, `labels.deflate`, plus
/// `{summary, timings, inventory, points, files}`.
fn job(spec: &TaskSpec, progress: &LineProgress) -> Result<Value> {
    use pipeline::progress::Progress;
    let settings = super::JobSettings::from_value(spec.params.clone().unwrap_or_else(|| json!({}))).map_err(|e| anyhow!(e))?;
    let mut prompts = Vec::with_capacity(1 + spec.extra_prompts.len());
    let first = spec.prompt_file.as_ref().context("a job needs a prompt")?;
    for (view, file) in std::iter::once((spec.prompt_view, first)).chain(spec.extra_prompts.iter().map(|(v, f)| (*v, f))) {
        let png = std::fs::read(file).context("cannot read a prompt")?;
        prompts.push((view, crate::segment::prompt_from_png(&png).with_context(|| format!("the prompt of view {view}"))?));
    }
    progress.start("reading", 1);
    let t_read = Instant::now();
    let mut cloud = read_scan(spec)?;
    let t_read = t_read.elapsed().as_secs_f64();
    progress.advance(1);
    let t_all = Instant::now();
    let params = &settings.params;
    let mv = pipeline::run::multiview(&cloud, params, progress)?;
    for (v, mask) in &prompts {
        let view = mv.views.get(*v).with_context(|| format!("prompt view {v} does not exist ({} views)", mv.views.len()))?;
        pipeline::run::validate_prompt(mask, view, spec.classes.as_deref())?;
    }
    let threads = rayon::current_num_threads();
    let t_setup = Instant::now();
    let seg = crate::segment::make_segmenter(settings.segmenter.kind(), spec.seggpt_model.as_deref(), None, threads, &cloud, &mv, params)?;
    let setup = t_setup.elapsed().as_secs_f64();
    let result = pipeline::run::segment_with_prompts(&cloud, &mv, seg.as_ref(), &prompts, params, &|| false, progress)?;
    let mut summary = crate::segment::summary_json(&cloud, &mv, &result, params, seg.name(), t_all.elapsed().as_secs_f64(), spec.classes.as_deref());
    summary["timings"]["segmenter_setup"] = serde_json::json!(setup);
    let t_inventory = Instant::now();
    let inventory = crate::segment::inventory(&mut cloud, &result.labels, &mv, params);
    summary["inventory"] = crate::segment::instance_counts(&inventory);
    summary["timings"]["inventory"] = json!(t_inventory.elapsed().as_secs_f64());
    progress.start("writing", 4);
    let mut files = json!({});
    for ext in ["ply", "las", "laz"] {
        let path = spec.out_dir.join(format!("result.{ext}"));
        crate::files::write_cloud(&path, &cloud, Some(&result.labels), &WriteOptions::default())?;
        let (bytes, sha) = crate::files::size_and_sha256(&path)?;
        files[ext] = json!({"bytes": bytes, "sha256": sha});
        progress.advance(1);
    }
    // The inventory's IFC and GeoJSON (its JSON goes into the results row).
    // The job's id: its scratch directory is `job-ID`.
    let name = spec.out_dir.file_name().map_or("job".into(), |n| n.to_string_lossy().trim_start_matches("job-").to_string());
    let written = crate::segment::write_inventory(&spec.out_dir.join("inventory"), &inventory, &name, cloud.origin)?;
    for (ext, path) in [("ifc", &written[1]), ("geojson", &written[2])] {
        let (bytes, sha) = crate::files::size_and_sha256(path)?;
        files[ext] = json!({"bytes": bytes, "sha256": sha});
    }
    // The web page's 3D viewer draws this, not the PLY.
    let preview = spec.out_dir.join("preview.bin");
    crate::files::write_bytes(&preview, &crate::preview::encode(&cloud, &result.labels, crate::preview::MAX_POINTS))?;
    let (bytes, sha) = crate::files::size_and_sha256(&preview)?;
    files["preview"] = json!({"bytes": bytes, "sha256": sha});
    progress.advance(1);
    for (k, m) in result.masks.iter().enumerate() {
        crate::files::write_bytes(&spec.out_dir.join(format!("mask_{k:03}.png")), &crate::imageio::encode_png(m.width, m.height, 1, &Label::ids(&m.data))?)?;
    }
    let mut enc = flate2::write::DeflateEncoder::new(Vec::new(), flate2::Compression::fast());
    enc.write_all(&Label::ids(&result.labels))?;
    crate::files::write_bytes(&spec.out_dir.join("labels.deflate"), &enc.finish()?)?;
    let mut timings = summary["timings"].clone();
    timings["reading"] = json!(t_read);
    Ok(json!({
        "summary": summary,
        "timings": timings,
        "inventory": inventory,
        "points": cloud.len(),
        "masks": result.masks.len(),
        "files": files,
    }))
}

/// The client-facing code of a task's error.
fn classify(kind: TaskKind, e: &anyhow::Error) -> Failure {
    use pipeline::error::Error as P;
    use pipeline::io::IoError;
    let message = scrub_paths(&format!("{e:#}"));
    let storage_full = e.chain().any(|c| c.downcast_ref::<std::io::Error>().is_some_and(is_storage_full))
        || e.chain().any(|c| c.downcast_ref::<IoError>().is_some_and(|io| matches!(io, IoError::Io(x) if is_storage_full(x))));
    use FailureCode as F;
    let code = if storage_full {
        F::InsufficientStorage
    } else if let Some(io) = e.downcast_ref::<IoError>() {
        match io {
            IoError::TooManyPoints { .. } => F::TooManyPoints,
            _ => F::InvalidScan,
        }
    } else if let Some(p) = e.downcast_ref::<P>() {
        match (p, kind) {
            (P::Prompt(_), _) => F::InvalidPrompt,
            (P::InvalidParams(_), _) => F::InvalidParams,
            (P::TooFewPoints { .. } | P::Degenerate(_), TaskKind::Prepare) => F::InvalidScan,
            (P::TooFewPoints { .. } | P::Degenerate(_) | P::Segmenter { .. } | P::Cancelled, _) => F::PipelineFailed,
        }
    } else if kind == TaskKind::Prepare {
        F::InvalidScan
    } else {
        F::PipelineFailed
    };
    Failure { code, message }
}

/// Whether an I/O error means the disk is full (ENOSPC, or EDQUOT for a quota).
pub fn is_storage_full(e: &std::io::Error) -> bool {
    matches!(e.kind(), std::io::ErrorKind::StorageFull | std::io::ErrorKind::QuotaExceeded) || matches!(e.raw_os_error(), Some(28 | 122))
}

/// `msg` with every absolute path cut to its file name, so that no client sees where the
/// server keeps its files (`cannot write /srv/data/jobs/…/result.ply` → `cannot write result.ply`).
pub fn scrub_paths(msg: &str) -> String {
    let mut out = String::with_capacity(msg.len());
    let mut rest = msg;
    while let Some(i) = rest.find('/') {
        let starts_token = i == 0 || rest[..i].ends_with(|c: char| c.is_whitespace() || "\"'`([{=:,".contains(c));
        let end = rest[i..].find(|c: char| c.is_whitespace() || "\"'`)]},;".contains(c)).map_or(rest.len(), |e| i + e);
        let token = &rest[i..end];
        out.push_str(&rest[..i]);
        if starts_token && token.len() > 1 && token[1..].contains('/') {
            out.push_str(token.trim_end_matches(['.', ':']).rsplit('/').next().unwrap_or(""));
            out.push_str(&token[token.trim_end_matches(['.', ':']).len()..]);
        } else {
            out.push_str(token);
        }
        rest = &rest[end..];
    }
    out.push_str(rest);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn absolute_paths_are_cut_to_their_file_names() {
        assert_eq!(scrub_paths("cannot write /srv/data/jobs/ab/result.ply: No space left"), "cannot write result.ply: No space left");
        assert_eq!(scrub_paths("cannot open \"/tmp/x/scan.bin\""), "cannot open \"scan.bin\"");
        assert_eq!(scrub_paths("ratio 1/2 and and/or stay"), "ratio 1/2 and and/or stay");
        assert_eq!(scrub_paths("at /root."), "at /root.");
        assert_eq!(scrub_paths("read /a/b."), "read b.");
    }
}

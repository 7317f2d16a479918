//! Command-line interface. Data goes to stdout; progress and diagnostics to stderr.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use pipeline::cloud::{AttrData, PointCloud};
use pipeline::io::{ReadOptions, WriteOptions};
use pipeline::labels::{histogram, LasClassMap, CLASS_NAMES};
use pipeline::params::Params;
use pipeline::progress::Progress;
use serde_json::json;
use synth::{BridgeKind, SynthParams};

use crate::files;

/// Zero-training semantic segmentation of bridge point clouds.
#[derive(Parser, Debug)]
#[command(name = "bridgeseg", version, about, long_about = None)]
pub struct Cli {
    /// Hide progress bars (they are also hidden when stderr is not a terminal).
    #[arg(long, short, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Synthesise a laser-scanned bridge with true labels.
    Synth(SynthArgs),
    /// Describe a point-cloud file: format, points, bounds, properties, class counts.
    Info(InfoArgs),
    /// Convert between formats (PLY, LAS, LAZ, XYZ; PTS is read-only).
    Convert(ConvertArgs),
    /// Select viewpoints by view consensus and render them with index maps (paper §3.2).
    Views(ViewsArgs),
    /// Compare a labelled cloud with the ground truth: per-class Pr, R, IoU, F1 (Eqs. 11-14).
    Eval(EvalArgs),
    /// Label every point from one annotated view (view 0 of `bridgeseg views`).
    Segment(SegmentArgs),
    /// Synthesise a scan, annotate view 0 from its ground truth, segment and evaluate.
    Demo(DemoArgs),
    /// Run the HTTP service (uploads, jobs, results; see README and openapi/openapi.yaml).
    Serve(ServeArgs),
    /// Paint view 0's prompt from a labelled scan, as a careful annotator would (for trying
    /// the service and the CLI on synthetic scans).
    Prompt(PromptArgs),
    /// Run one task of the service in this process (the server starts it; not for users).
    #[command(hide = true)]
    RunTask {
        /// The task's spec.json.
        spec: PathBuf,
    },
}

#[derive(Args, Debug)]
struct PromptArgs {
    /// A labelled cloud (e.g. from `bridgeseg synth`).
    cloud: PathBuf,
    /// View 0's index map (view_000_index.npy from `bridgeseg views` or the service).
    index: PathBuf,
    /// Output mask PNG (8-bit gray class ids, 255 = no point).
    #[arg(long, short)]
    out: PathBuf,
    /// Attribute holding the true labels.
    #[arg(long, default_value = "label")]
    field: String,
    #[command(flatten)]
    limits: Limits,
}

#[derive(Args, Debug)]
struct ServeArgs {
    /// TOML settings file (every setting is also a BRIDGESEG_* variable; see README).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Listen address, overriding the file and BRIDGESEG_BIND.
    #[arg(long)]
    bind: Option<String>,
    /// Data directory, overriding the file and BRIDGESEG_DATA_DIR.
    #[arg(long)]
    data_dir: Option<PathBuf>,
    /// Allow a non-loopback address without API keys.
    #[arg(long)]
    insecure: bool,
}

#[derive(Args, Debug)]
struct SegmentArgs {
    /// The point cloud.
    cloud: PathBuf,
    /// A view's mask: 8-bit gray class ids (255 = not annotated) or RGB in the README palette.
    /// Repeat it to annotate several views (each paired with a --prompt-view, in order).
    #[arg(long, required = true)]
    prompt: Vec<PathBuf>,
    /// The view the --prompt annotates (default 0, the view `views` suggests); repeat it once
    /// per --prompt when there are several.
    #[arg(long)]
    prompt_view: Vec<usize>,
    /// Output cloud (.ply, .las, .laz, .xyz); OUT.json is written beside it.
    #[arg(long, short)]
    out: PathBuf,
    /// Segmenter.
    #[arg(long, value_enum, default_value = "builtin")]
    segmenter: crate::segment::SegmenterKind,
    /// SegGPT ONNX model (for --segmenter seggpt).
    #[arg(long)]
    model: Option<PathBuf>,
    /// ONNX Runtime shared library (default: ORT_DYLIB_PATH).
    #[arg(long)]
    ort_lib: Option<PathBuf>,
    /// ONNX Runtime intra-op threads (default: all cores).
    #[arg(long)]
    ort_threads: Option<usize>,
    /// JSON parameters file (any subset of the defaults).
    #[arg(long)]
    params: Option<PathBuf>,
    /// Classes the mask may use, e.g. "deck,pier,pier_cap" (other is always allowed).
    #[arg(long)]
    classes: Option<String>,
    /// Write every view's image, its prompt and its predicted mask as PNG into DIR.
    #[arg(long)]
    dump: Option<PathBuf>,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    limits: Limits,
}

#[derive(Args, Debug)]
struct DemoArgs {
    /// Bridge family: beam or suspension.
    #[arg(long, default_value = "beam")]
    kind: BridgeKind,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Approximate number of points.
    #[arg(long, default_value_t = 400_000)]
    points: u64,
    /// Output directory.
    #[arg(long, short, default_value = "demo")]
    out: PathBuf,
    /// Add clutter (trees, vehicles) to the scene.
    #[arg(long)]
    clutter: bool,
    /// Place the scan at georeferenced (UTM-like) coordinates.
    #[arg(long)]
    georef: bool,
    /// Span length in metres (see `synth --span`).
    #[arg(long, value_parser = parse_span)]
    span: Option<f64>,
    /// Scanner layout (see `synth --layout`).
    #[arg(long, default_value = "standard")]
    layout: synth::Layout,
    /// Pipeline parameters (JSON, any subset; see `Params`).
    #[arg(long)]
    params: Option<PathBuf>,
}

#[derive(Args, Debug)]
struct EvalArgs {
    /// The predicted labelling (any format; the same points in the same order as GT).
    pred: PathBuf,
    /// The ground truth.
    gt: PathBuf,
    /// Attribute holding label ids in both files (LAS: the classification through the label table when absent).
    #[arg(long, default_value = "label")]
    field: String,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    limits: Limits,
}

#[derive(Args, Debug)]
struct ViewsArgs {
    /// The point cloud.
    cloud: PathBuf,
    /// Output directory (views.json, candidates.json, view_NNN.png, view_NNN_index.npy).
    #[arg(long, short)]
    out: PathBuf,
    /// JSON parameters file (any subset of the defaults; see docs/views.md).
    #[arg(long)]
    params: Option<PathBuf>,
    /// Up direction "x,y,z" (default: +z of the scan, or the params file's views.up).
    #[arg(long)]
    up: Option<String>,
    /// Print views.json and the stage timings as JSON on stdout.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    limits: Limits,
}

#[derive(Args, Debug)]
struct SynthArgs {
    /// Bridge family: beam or suspension.
    #[arg(long, default_value = "beam")]
    kind: BridgeKind,
    /// Random seed (same seed, same scan).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Approximate number of points.
    #[arg(long, default_value_t = 1_000_000)]
    points: u64,
    /// Add trees and vehicles (labelled other).
    #[arg(long)]
    clutter: bool,
    /// Place the bridge at UTM-like world coordinates (x ~ 5e5, y ~ 5e6).
    #[arg(long)]
    georef: bool,
    /// Omit red/green/blue.
    #[arg(long)]
    no_color: bool,
    /// Range noise (standard deviation in metres at 50 m range).
    #[arg(long, default_value_t = 0.003)]
    noise: f64,
    /// Span length in metres: the main span of a suspension bridge (default: drawn in
    /// 100-160), each span of a beam bridge (default: drawn in 15-30). Other draws of the seed
    /// stay the same.
    #[arg(long, value_parser = parse_span)]
    span: Option<f64>,
    /// Scanner layout: standard, one_bank, few, mobile (along the deck) or uav (top-down).
    #[arg(long, default_value = "standard")]
    layout: synth::Layout,
    /// Output file; the extension picks the format (.ply, .las, .laz, .xyz).
    #[arg(long, short, default_value = "scan.ply")]
    out: PathBuf,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
}

/// A span length for `synth --span`: 5 m to 2 km.
fn parse_span(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("{s:?} is not a number"))?;
    if (5.0..=2000.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!("span must be between 5 and 2000 metres, got {v}"))
    }
}

#[derive(Args, Debug)]
struct InfoArgs {
    /// The file to describe.
    file: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
    /// Attribute holding label ids for the class counts.
    #[arg(long, default_value = "label")]
    field: String,
    #[command(flatten)]
    limits: Limits,
}

#[derive(Args, Debug)]
struct ConvertArgs {
    /// Input file (any supported format).
    input: PathBuf,
    /// Output file; the extension picks the format (.ply, .las, .laz, .xyz).
    output: PathBuf,
    /// Override label -> LAS classification codes, e.g. "parapet=80,light=81".
    #[arg(long, default_value = "")]
    las_classes: String,
    #[command(flatten)]
    limits: Limits,
}

#[derive(Args, Debug, Clone)]
struct Limits {
    /// Refuse files with more points than this.
    #[arg(long, default_value_t = ReadOptions::default().max_points)]
    max_points: u64,
    /// Refuse clouds longer than this along any axis, metres (a stray point far away).
    #[arg(long, default_value_t = ReadOptions::default().max_extent)]
    max_extent: f64,
}

impl Limits {
    fn read_options(&self) -> ReadOptions {
        ReadOptions { max_points: self.max_points, max_extent: self.max_extent }
    }
}

/// Parse the command line and run it.
pub fn run() -> Result<()> {
    let cli = Cli::parse();
    let quiet = cli.quiet || !std::io::stderr().is_terminal();
    match cli.command {
        Command::Synth(a) => synth(a, quiet),
        Command::Info(a) => info(a, quiet),
        Command::Convert(a) => convert(a, quiet),
        Command::Views(a) => views(a, quiet),
        Command::Eval(a) => eval(a, quiet),
        Command::Segment(a) => segment_cmd(a, quiet),
        Command::Demo(a) => demo(a, quiet),
        Command::Prompt(a) => prompt_cmd(a, quiet),
        Command::RunTask { spec } => crate::server::task::main(&spec),
        Command::Serve(a) => {
            let mut config = crate::server::Config::load(a.config.as_deref())?;
            if let Some(b) = a.bind {
                config.bind = b;
            }
            if let Some(d) = a.data_dir {
                config.data_dir = d;
            }
            config.insecure = a.insecure;
            crate::server::serve(config)
        }
    }
}

/// Progress drawn as an indicatif bar on stderr.
struct Bar {
    bar: ProgressBar,
}

impl Bar {
    fn new(quiet: bool) -> Bar {
        let bar = if quiet { ProgressBar::hidden() } else { ProgressBar::new(0) };
        bar.set_style(ProgressStyle::with_template("{msg:>12} [{bar:30}] {pos}/{len} {elapsed}").expect("valid template").progress_chars("=> "));
        Bar { bar }
    }
}

impl Progress for Bar {
    fn start(&self, stage: &str, total: u64) {
        self.bar.set_message(stage.to_string());
        self.bar.set_length(total);
        self.bar.set_position(0);
    }
    fn advance(&self, n: u64) {
        self.bar.inc(n);
    }
}

fn class_counts(labels: &[u8]) -> serde_json::Map<String, serde_json::Value> {
    let h = histogram(labels);
    let mut m = serde_json::Map::new();
    for (id, &n) in h.iter().enumerate() {
        if n > 0 {
            let name = CLASS_NAMES.get(id).map_or_else(|| format!("id_{id}"), |s| s.to_string());
            m.insert(name, json!(n));
        }
    }
    m
}

fn synth(a: SynthArgs, quiet: bool) -> Result<()> {
    let params = SynthParams {
        kind: a.kind,
        seed: a.seed,
        points: a.points,
        clutter: a.clutter,
        georef: a.georef,
        color: !a.no_color,
        noise: a.noise,
        span: a.span,
        layout: a.layout,
    };
    anyhow::ensure!(a.noise >= 0.0 && a.noise.is_finite(), "--noise must be a non-negative number of metres");
    anyhow::ensure!(a.points >= 100, "--points must be at least 100");
    files::format_of(&a.out)?;
    let t0 = Instant::now();
    let bar = Bar::new(quiet);
    let cloud = synth::generate(&params, &bar);
    bar.bar.finish_and_clear();
    let t_gen = t0.elapsed().as_secs_f64();
    files::write_cloud(&a.out, &cloud, None, &WriteOptions::default())?;
    let labels = cloud.labels_from("label").expect("synthetic clouds are labelled");
    let summary = json!({
        "file": a.out,
        "points": cloud.len(),
        "params": params,
        "classes": class_counts(&labels),
        "seconds": {"generate": t_gen, "total": t0.elapsed().as_secs_f64()},
    });
    if a.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        println!("wrote {} points to {} in {:.1} s", cloud.len(), a.out.display(), t0.elapsed().as_secs_f64());
        for (k, v) in summary["classes"].as_object().expect("object") {
            println!("  {k:<10} {v}");
        }
    }
    Ok(())
}

fn describe(cloud: &PointCloud, path: &Path, field: &str) -> serde_json::Value {
    let (lo, hi) = cloud.world_bounds();
    let props: Vec<serde_json::Value> = cloud.attributes.iter().map(|a| json!({"name": a.name, "type": a.data.scalar_type()})).collect();
    let mut v = json!({
        "file": path,
        "format": cloud.source.format,
        "detail": cloud.source.detail,
        "points": cloud.len(),
        "origin": cloud.origin.to_array(),
        "bounds": {"min": lo.to_array(), "max": hi.to_array()},
        "coordinate_type": cloud.source.coord_type,
        "properties": props,
        "has_color": cloud.color.is_some(),
        "has_intensity": cloud.intensity.is_some(),
        "comments": cloud.source.comments,
        "warnings": cloud.source.warnings,
        "crs": cloud.source.crs(),
        "las_records": cloud.source.las_records.iter().map(|r| json!({"user_id": r.user_id, "record_id": r.record_id, "description": r.description, "bytes": r.data.len(), "extended": r.extended})).collect::<Vec<_>>(),
    });
    if let Some(labels) = cloud.labels_from(field) {
        v["classes"] = json!(class_counts(&labels));
    } else if let Some(a) = cloud.attribute("classification") {
        if let AttrData::U8(codes) = &a.data {
            let map = LasClassMap::default();
            let mut m = serde_json::Map::new();
            for (code, &n) in histogram(codes).iter().enumerate() {
                if n > 0 {
                    let name = map.label(code as u8).filter(|&l| l > 0).map_or_else(|| format!("las_{code}"), |l| CLASS_NAMES[l as usize].to_string());
                    m.insert(name, json!(n));
                }
            }
            v["las_classification"] = json!(m);
        }
    }
    v
}

fn info(a: InfoArgs, quiet: bool) -> Result<()> {
    let cloud = files::read_cloud(&a.file, &a.limits.read_options(), quiet)?;
    let v = describe(&cloud, &a.file, &a.field);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!("file        {}", a.file.display());
    println!("format      {} ({})", cloud.source.format.name(), cloud.source.detail);
    println!("points      {}", cloud.len());
    let (lo, hi) = cloud.world_bounds();
    println!("bounds min  {:.3} {:.3} {:.3}", lo.x, lo.y, lo.z);
    println!("bounds max  {:.3} {:.3} {:.3}", hi.x, hi.y, hi.z);
    println!("size        {:.3} x {:.3} x {:.3} m", hi.x - lo.x, hi.y - lo.y, hi.z - lo.z);
    println!("origin      {:.3} {:.3} {:.3} (local frame; coordinates read as {:?})", cloud.origin.x, cloud.origin.y, cloud.origin.z, cloud.source.coord_type);
    let props: Vec<String> = cloud.attributes.iter().map(|a| format!("{}:{}", a.name, a.data.scalar_type().ply_name())).collect();
    println!("properties  {}", if props.is_empty() { "(none)".into() } else { props.join(" ") });
    println!("colour      {}   intensity {}", if cloud.color.is_some() { "yes" } else { "no" }, if cloud.intensity.is_some() { "yes" } else { "no" });
    if let Some(crs) = cloud.source.crs() {
        let what = match (crs.epsg, &crs.wkt) {
            (Some(e), _) => format!("EPSG:{e} (WKT)"),
            (None, Some(_)) => "WKT without an EPSG code".into(),
            (None, None) => "GeoTIFF keys".into(),
        };
        println!("crs         {what}");
    }
    if !cloud.source.las_records.is_empty() {
        println!("las records {} (kept in LAS/LAZ outputs)", cloud.source.las_records.len());
    }
    for key in ["classes", "las_classification"] {
        if let Some(m) = v.get(key).and_then(|c| c.as_object()) {
            println!("{key}");
            for (k, n) in m {
                println!("  {k:<10} {n}");
            }
        }
    }
    for w in &cloud.source.warnings {
        println!("warning     {w}");
    }
    Ok(())
}

fn convert(a: ConvertArgs, quiet: bool) -> Result<()> {
    let las_classes = LasClassMap::default().with_overrides(&a.las_classes).map_err(anyhow::Error::msg).context("--las-classes")?;
    files::format_of(&a.output)?;
    let cloud = files::read_cloud(&a.input, &a.limits.read_options(), quiet)?;
    let opts = WriteOptions { las_classes, comments: Vec::new() };
    files::write_cloud(&a.output, &cloud, None, &opts)?;
    println!("wrote {} points to {}", cloud.len(), a.output.display());
    Ok(())
}

/// Load `--params FILE` (or the defaults) and apply `--up`.
fn load_params(path: Option<&Path>, up: Option<&str>) -> Result<Params> {
    let mut params = match path {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
            Params::from_json(&text).map_err(anyhow::Error::msg).with_context(|| format!("in {}", p.display()))?
        }
        None => Params::default(),
    };
    if let Some(up) = up {
        let v: Vec<f32> = up
            .split(',')
            .map(|s| s.trim().parse::<f32>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| anyhow::anyhow!("--up must be three numbers \"x,y,z\", got {up:?}"))?;
        anyhow::ensure!(v.len() == 3, "--up must be three numbers \"x,y,z\", got {up:?}");
        params.views.up = [v[0], v[1], v[2]];
    }
    params.validate().map_err(anyhow::Error::msg)?;
    Ok(params)
}

fn views(a: ViewsArgs, quiet: bool) -> Result<()> {
    let params = load_params(a.params.as_deref(), a.up.as_deref())?;
    let cloud = files::read_cloud(&a.cloud, &a.limits.read_options(), quiet)?;
    let bar = Bar::new(quiet);
    let mv = pipeline::run::multiview(&cloud, &params, &bar)?;
    bar.bar.finish_and_clear();
    crate::views::write_views(&a.out, &cloud, &mv, &params)?;
    if a.json {
        let mut v = crate::views::views_json(&cloud, &mv, &params);
        v["timings"] = json!(mv.timings);
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "{} views selected from {} candidates ({:?} rule{}) in {}",
            mv.views.len(),
            mv.candidates.len(),
            mv.selection.rule,
            if mv.selection.fallback { ", fallback" } else { "" },
            a.out.display()
        );
        println!("voxel size {:.3} m, point spacing {:.3} m, {} occupied voxels", mv.voxel_size, mv.spacing, mv.occupied_voxels);
        let cov = pipeline::views::Coverage::of_views(cloud.len(), &mv.views);
        println!("points seen by no view {:.1} %, by one {:.1} %, by two or more {:.1} %", cov.none * 100.0, cov.one * 100.0, cov.two_or_more * 100.0);
        for (i, &ci) in mv.selection.order.iter().enumerate() {
            let c = &mv.candidates[ci];
            let tile = c.tile.map_or(String::new(), |[a, b]| format!(" tile {a:.0}..{b:.0} m"));
            println!(
                "  view {i}: candidate {ci:2} azimuth {:6.1} elevation {:4.1} rate {:.3} fov {:5.1}{tile}",
                c.azimuth_deg, c.elevation_deg, c.rate, c.camera.fov_deg
            );
        }
        let t = &mv.timings;
        println!("seconds: voxelise {:.2}, visibility {:.2}, selection {:.2}, render {:.2}", t.voxelise, t.visibility, t.selection, t.render);
    }
    Ok(())
}

/// Label ids of `cloud` from `field`, or from the LAS classification through the default table.
fn labels_of(cloud: &PointCloud, field: &str, path: &Path) -> Result<Vec<u8>> {
    if let Some(l) = cloud.labels_from(field) {
        return Ok(l);
    }
    if let Some(AttrData::U8(codes)) = cloud.attribute("classification").map(|a| &a.data) {
        let map = LasClassMap::default();
        return Ok(codes.iter().map(|&c| map.label(c).unwrap_or(0)).collect());
    }
    anyhow::bail!("{}: no integer attribute {field:?} with label ids (and no LAS classification)", path.display())
}

fn prompt_cmd(a: PromptArgs, quiet: bool) -> Result<()> {
    let cloud = files::read_cloud(&a.cloud, &a.limits.read_options(), quiet)?;
    let labels = labels_of(&cloud, &a.field, &a.cloud)?;
    let bytes = std::fs::read(&a.index).with_context(|| format!("cannot read {}", a.index.display()))?;
    let (h, w, index) = crate::imageio::decode_npy_i32(&bytes).with_context(|| format!("{} is not an int32 H x W .npy index map", a.index.display()))?;
    let mut mask = Vec::with_capacity(index.len());
    for &i in &index {
        mask.push(match usize::try_from(i) {
            Ok(i) => *labels.get(i).with_context(|| format!("the index map names point {i} but {} has {} points", a.cloud.display(), labels.len()))?,
            Err(_) => pipeline::labels::UNANNOTATED,
        });
    }
    files::write_bytes(&a.out, &crate::imageio::encode_png(w, h, 1, &mask)?)?;
    println!("wrote {} ({w}x{h}, {} annotated pixels)", a.out.display(), mask.iter().filter(|&&m| m != pipeline::labels::UNANNOTATED).count());
    Ok(())
}

fn eval(a: EvalArgs, quiet: bool) -> Result<()> {
    let pred = files::read_cloud(&a.pred, &a.limits.read_options(), quiet)?;
    let gt = files::read_cloud(&a.gt, &a.limits.read_options(), quiet)?;
    anyhow::ensure!(
        pred.len() == gt.len(),
        "{} has {} points but {} has {}: eval needs the same points in the same order",
        a.pred.display(),
        pred.len(),
        a.gt.display(),
        gt.len()
    );
    // Same order: every point within 1 mm (LAS quantisation and f32 local frames stay below that).
    if let Some(i) = (0..pred.len()).find(|&i| (pred.world(i) - gt.world(i)).abs().max_element() > 1e-3) {
        anyhow::bail!(
            "point {i} differs between the files ({:?} vs {:?}): eval needs the same points in the same order",
            pred.world(i).to_array(),
            gt.world(i).to_array()
        );
    }
    let p = labels_of(&pred, &a.field, &a.pred)?;
    let t = labels_of(&gt, &a.field, &a.gt)?;
    let report = pipeline::metrics::evaluate(&p, &t);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    print_report(&report);
    println!("(means over the component classes present in the ground truth; accuracy {:.2} %)", report.accuracy * 100.0);
    Ok(())
}

fn segment_cmd(a: SegmentArgs, quiet: bool) -> Result<()> {
    let params = load_params(a.params.as_deref(), None)?;
    let allowed = crate::segment::parse_classes(a.classes.as_deref())?;
    files::format_of(&a.out)?;
    // Configuration errors before any expensive work.
    if a.segmenter == crate::segment::SegmenterKind::Seggpt {
        let model = a.model.as_deref().context("--segmenter seggpt needs --model FILE.onnx (export it with tools/export_seggpt.py)")?;
        anyhow::ensure!(model.exists(), "--model {}: no such file", model.display());
    }
    let views: Vec<usize> = match (a.prompt.len(), a.prompt_view.len()) {
        (1, 0) => vec![0],
        (n, m) if n == m => a.prompt_view.clone(),
        (n, m) => {
            anyhow::bail!("{n} --prompt files but {m} --prompt-view values: give one --prompt-view per --prompt (or none with a single --prompt for view 0)")
        }
    };
    let mut prompts = Vec::with_capacity(views.len());
    for (path, &v) in a.prompt.iter().zip(&views) {
        anyhow::ensure!(!prompts.iter().any(|(w, _)| *w == v), "--prompt-view {v} is given twice");
        prompts.push((v, crate::segment::load_prompt(path)?));
    }
    let cloud = files::read_cloud(&a.cloud, &a.limits.read_options(), quiet)?;
    let bar = Bar::new(quiet);
    let (mv, seg, summary) = crate::segment::run_segment(
        &cloud,
        &prompts,
        &params,
        a.segmenter,
        (a.model.as_deref(), a.ort_lib.as_deref(), a.ort_threads),
        allowed.as_deref(),
        &bar,
    )?;
    bar.bar.finish_and_clear();
    for w in summary["prompt"]["warnings"].as_array().into_iter().flatten() {
        eprintln!("warning: {}", w.as_str().unwrap_or(""));
    }
    let json_path = crate::segment::write_outputs(&a.out, &cloud, &seg.labels, &summary)?;
    if let Some(dir) = &a.dump {
        crate::segment::dump(dir, &cloud, &mv, &seg, &params)?;
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        println!("labelled {} points with {} views -> {} ({})", cloud.len(), mv.views.len(), a.out.display(), json_path.display());
        for (k, v) in summary["classes"].as_object().expect("object") {
            println!("  {k:<10} {v}");
        }
        let t = &summary["timings"];
        println!(
            "seconds: multi-view projection {:.2}, 2D inference {:.2}, 3D segmentation {:.2}",
            t["multiview_projection"].as_f64().unwrap_or(0.0),
            t["inference_2d"].as_f64().unwrap_or(0.0),
            t["segmentation_3d"].as_f64().unwrap_or(0.0)
        );
    }
    Ok(())
}

fn demo(a: DemoArgs, quiet: bool) -> Result<()> {
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
    let bar = Bar::new(quiet);
    let params = load_params(a.params.as_deref(), None)?;
    let synth = SynthParams {
        kind: a.kind,
        seed: a.seed,
        points: a.points,
        clutter: a.clutter,
        georef: a.georef,
        span: a.span,
        layout: a.layout,
        ..Default::default()
    };
    let cloud = synth::generate(&synth, &bar);
    let scan = a.out.join("scan.ply");
    files::write_cloud(&scan, &cloud, None, &WriteOptions::default())?;
    let truth = cloud.labels_from("label").expect("synthetic scans are labelled");
    let mv = pipeline::run::multiview(&cloud, &params, &bar)?;
    // The prompt a careful annotator would paint on view 0: every pixel with a point.
    let prompt = pipeline::infer::oracle_mask(&mv.views[0], &truth);
    let prompt_path = a.out.join("prompt.png");
    files::write_bytes(&prompt_path, &crate::imageio::encode_png(prompt.width, prompt.height, 1, &prompt.data)?)?;
    crate::views::write_views(&a.out.join("views"), &cloud, &mv, &params)?;
    let seg = crate::segment::make_segmenter(crate::segment::SegmenterKind::Builtin, None, None, 1, &cloud, &mv, &params)?;
    let t0 = Instant::now();
    let result = pipeline::run::segment(&cloud, &mv, seg.as_ref(), &prompt, &params, &|| false, &bar)?;
    bar.bar.finish_and_clear();
    let summary = crate::segment::summary_json(&cloud, &mv, &result, &params, seg.name(), t0.elapsed().as_secs_f64(), None);
    let out = a.out.join("labelled.ply");
    crate::segment::write_outputs(&out, &cloud, &result.labels, &summary)?;
    let report = pipeline::metrics::evaluate(&result.labels, &truth);
    let voted = pipeline::metrics::evaluate(&result.voted, &truth);
    println!(
        "{:?} bridge, seed {}, {} points, {} views ({:?}); points seen by no view {:.1} %, by one {:.1} %",
        a.kind,
        a.seed,
        cloud.len(),
        mv.views.len(),
        mv.selection.rule,
        result.coverage.none * 100.0,
        result.coverage.one * 100.0
    );
    println!(
        "mean IoU {:.2} % after voting, {:.2} % after refinement ({} points changed)",
        voted.mean_iou * 100.0,
        report.mean_iou * 100.0,
        result.refine.changed
    );
    print_report(&report);
    println!("files: scan {}, views {}, prompt {}, labelled {} (+ .json)", scan.display(), a.out.join("views").display(), prompt_path.display(), out.display());
    files::write_bytes(&a.out.join("metrics.json"), serde_json::to_string_pretty(&report)?.as_bytes())?;
    Ok(())
}

/// The per-class metrics table (Pr, R, IoU, F1 in %) and the mean row.
fn print_report(report: &pipeline::metrics::Report) {
    println!("{:<10} {:>10} {:>8} {:>8} {:>8} {:>8}", "class", "points", "Pr %", "R %", "IoU %", "F1 %");
    let row = |name: &str, support: String, m: [f64; 4]| {
        println!("{name:<10} {support:>10} {:>8.2} {:>8.2} {:>8.2} {:>8.2}", m[0] * 100.0, m[1] * 100.0, m[2] * 100.0, m[3] * 100.0)
    };
    for c in &report.classes {
        row(&c.name, c.support.to_string(), [c.precision, c.recall, c.iou, c.f1]);
    }
    row("mean", String::new(), [report.mean_precision, report.mean_recall, report.mean_iou, report.mean_f1]);
}

//! The method's steps as commands: `views` (§3.2), `prompt`, `segment` (§3.3-3.4), `eval`
//! (Eqs. 11-14) and `demo`, the whole flow on a synthetic scan.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use pipeline::io::WriteOptions;
use serde_json::json;
use synth::{BridgeKind, SynthParams};

use crate::files;

use super::data::parse_span;
use super::{labels_of, load_params, print_report, Bar, Limits};

#[derive(Args, Debug)]
pub(super) struct PromptArgs {
    /// A labelled cloud (e.g. from `bridgeseg synth`).
    pub(super) cloud: PathBuf,
    /// View 0's index map (view_000_index.npy from `bridgeseg views` or the service).
    pub(super) index: PathBuf,
    /// Output mask PNG (8-bit gray class ids, 255 = no point).
    #[arg(long, short)]
    pub(super) out: PathBuf,
    /// Attribute holding the true labels.
    #[arg(long, default_value = "label")]
    pub(super) field: String,
    #[command(flatten)]
    pub(super) limits: Limits,
}
#[derive(Args, Debug)]
pub(super) struct SegmentArgs {
    /// The point cloud.
    pub(super) cloud: PathBuf,
    /// A view's mask: 8-bit gray class ids (255 = not annotated) or RGB in the README palette.
    /// Repeat it to annotate several views (each paired with a --prompt-view, in order).
    #[arg(long, required = true)]
    pub(super) prompt: Vec<PathBuf>,
    /// The view the --prompt annotates (default 0, the view `views` suggests); repeat it once
    /// per --prompt when there are several.
    #[arg(long)]
    pub(super) prompt_view: Vec<usize>,
    /// Output cloud (.ply, .las, .laz, .xyz); OUT.json is written beside it.
    #[arg(long, short)]
    pub(super) out: PathBuf,
    /// Segmenter.
    #[arg(long, value_enum, default_value = "builtin")]
    pub(super) segmenter: crate::segment::SegmenterKind,
    /// SegGPT ONNX model (for --segmenter seggpt).
    #[arg(long)]
    pub(super) model: Option<PathBuf>,
    /// ONNX Runtime shared library (default: ORT_DYLIB_PATH).
    #[arg(long)]
    pub(super) ort_lib: Option<PathBuf>,
    /// ONNX Runtime intra-op threads (default: all cores).
    #[arg(long)]
    pub(super) ort_threads: Option<usize>,
    /// JSON parameters file (any subset of the defaults).
    #[arg(long)]
    pub(super) params: Option<PathBuf>,
    /// Classes the mask may use, e.g. "deck,pier,pier_cap" (other is always allowed).
    #[arg(long)]
    pub(super) classes: Option<String>,
    /// Write every view's image, its prompt and its predicted mask as PNG into DIR.
    #[arg(long)]
    pub(super) dump: Option<PathBuf>,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    pub(super) json: bool,
    #[command(flatten)]
    pub(super) limits: Limits,
}
#[derive(Args, Debug)]
pub(super) struct DemoArgs {
    /// Bridge family: beam, suspension or cable_stayed.
    #[arg(long, default_value = "beam")]
    pub(super) kind: BridgeKind,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    pub(super) seed: u64,
    /// Approximate number of points.
    #[arg(long, default_value_t = 400_000)]
    pub(super) points: u64,
    /// Output directory.
    #[arg(long, short, default_value = "demo")]
    pub(super) out: PathBuf,
    /// Add clutter (trees, vehicles) to the scene.
    #[arg(long)]
    pub(super) clutter: bool,
    /// Place the scan at georeferenced (UTM-like) coordinates.
    #[arg(long)]
    pub(super) georef: bool,
    /// Span length in metres (see `synth --span`).
    #[arg(long, value_parser = parse_span)]
    pub(super) span: Option<f64>,
    /// Scanner layout (see `synth --layout`).
    #[arg(long, default_value = "standard")]
    pub(super) layout: synth::Layout,
    /// Beam bridges: deck section (see `synth --deck`).
    #[arg(long, default_value = "girders")]
    pub(super) deck: synth::DeckSection,
    /// Beam bridges: pier style (see `synth --pier`).
    #[arg(long, default_value = "columns")]
    pub(super) pier: synth::PierStyle,
    /// Beam bridges: pier-line skew in degrees (see `synth --skew`).
    #[arg(long, value_parser = super::data::parse_skew)]
    pub(super) skew: Option<f64>,
    /// Vertical alignment (see `synth --profile`).
    #[arg(long, default_value = "flat")]
    pub(super) profile: synth::Profile,
    /// Beam bridges: abutments, seat (girders on a seat) or integral (the deck's end cast
    /// into the end wall).
    #[arg(long, default_value = "seat")]
    pub(super) abutment: synth::Abutment,
    /// Pipeline parameters (JSON, any subset; see `Params`).
    #[arg(long)]
    pub(super) params: Option<PathBuf>,
}
#[derive(Args, Debug)]
pub(super) struct EvalArgs {
    /// The predicted labelling (any format; the same points in the same order as GT).
    pub(super) pred: PathBuf,
    /// The ground truth.
    pub(super) gt: PathBuf,
    /// Attribute holding label ids in both files (LAS: the classification through the label table when absent).
    #[arg(long, default_value = "label")]
    pub(super) field: String,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub(super) json: bool,
    #[command(flatten)]
    pub(super) limits: Limits,
}
#[derive(Args, Debug)]
pub(super) struct ViewsArgs {
    /// The point cloud.
    pub(super) cloud: PathBuf,
    /// Output directory (views.json, candidates.json, view_NNN.png, view_NNN_index.npy).
    #[arg(long, short)]
    pub(super) out: PathBuf,
    /// JSON parameters file (any subset of the defaults; see docs/views.md).
    #[arg(long)]
    pub(super) params: Option<PathBuf>,
    /// Up direction "x,y,z" (default: +z of the scan, or the params file's views.up).
    #[arg(long)]
    pub(super) up: Option<String>,
    /// Print views.json and the stage timings as JSON on stdout.
    #[arg(long)]
    pub(super) json: bool,
    #[command(flatten)]
    pub(super) limits: Limits,
}
pub(super) fn views(a: ViewsArgs, quiet: bool) -> Result<()> {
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
            let rate = if c.rate.is_finite() { format!("{:.3}", c.rate) } else { "  -  ".into() };
            println!(
                "  view {i}: candidate {ci:2} azimuth {:6.1} elevation {:4.1} rate {rate} fov {:5.1}{tile}",
                c.azimuth_deg, c.elevation_deg, c.camera.fov_deg
            );
        }
        let t = &mv.timings;
        println!("seconds: voxelise {:.2}, visibility {:.2}, selection {:.2}, render {:.2}", t.voxelise, t.visibility, t.selection, t.render);
    }
    Ok(())
}
pub(super) fn prompt_cmd(a: PromptArgs, quiet: bool) -> Result<()> {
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
    files::write_bytes(&a.out, &crate::imageio::encode_png(w, h, 1, &pipeline::labels::Label::ids(&mask))?)?;
    println!("wrote {} ({w}x{h}, {} annotated pixels)", a.out.display(), mask.iter().filter(|&&m| m != pipeline::labels::UNANNOTATED).count());
    Ok(())
}
#[derive(Args, Debug)]
pub(super) struct InventoryArgs {
    /// A labelled cloud (a `label` attribute, or LAS classes through the label table).
    pub(super) cloud: PathBuf,
    /// Output JSON; the IFC and the GeoJSON are written beside it (`.ifc`, `.geojson`).
    #[arg(long, short)]
    pub(super) out: PathBuf,
    /// Attribute holding label ids.
    #[arg(long, default_value = "label")]
    pub(super) field: String,
    /// JSON parameters file (`inventory`, and `views` for the bridge frame).
    #[arg(long)]
    pub(super) params: Option<PathBuf>,
    #[command(flatten)]
    pub(super) limits: Limits,
}

pub(super) fn inventory_cmd(a: InventoryArgs, quiet: bool) -> Result<()> {
    let params = load_params(a.params.as_deref(), None)?;
    anyhow::ensure!(a.out.extension().is_some_and(|e| e == "json"), "--out {}: give a .json path (the .ifc and .geojson go beside it)", a.out.display());
    let cloud = files::read_cloud(&a.cloud, &a.limits.read_options(), quiet)?;
    let labels = labels_of(&cloud, &a.field, &a.cloud)?;
    let (inv, _) = pipeline::inventory::build_for_labelled(&cloud, &labels, &params);
    let name = a.out.file_stem().map_or("scan".into(), |s| s.to_string_lossy().trim_end_matches(".inventory").to_string());
    let paths = crate::segment::write_inventory(&a.out.with_extension(""), &inv, &name, cloud.origin)?;
    let counts = crate::segment::instance_counts(&inv);
    println!(
        "{} instances in {} pier lines -> {}, {}, {}",
        inv.instances.len(),
        inv.pier_lines.len(),
        paths[0].display(),
        paths[1].display(),
        paths[2].display()
    );
    for (k, v) in counts["instances"].as_object().expect("object") {
        println!("  {k:<10} {v}");
    }
    Ok(())
}

pub(super) fn eval(a: EvalArgs, quiet: bool) -> Result<()> {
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
pub(super) fn segment_cmd(a: SegmentArgs, quiet: bool) -> Result<()> {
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
    let mut cloud = files::read_cloud(&a.cloud, &a.limits.read_options(), quiet)?;
    let bar = Bar::new(quiet);
    let (mv, seg, mut summary) = crate::segment::run_segment(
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
    let json_path = crate::segment::write_outputs(&a.out, &mut cloud, &seg.labels, &mv, &params, &mut summary)?;
    if let Some(dir) = &a.dump {
        crate::segment::dump(dir, &cloud, &mv, &seg, &params)?;
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        println!("labelled {} points with {} views -> {} ({})", cloud.len(), mv.views.len(), a.out.display(), json_path.display());
        let instances = &summary["inventory"]["instances"];
        for (k, v) in summary["classes"].as_object().expect("object") {
            match instances[k].as_u64() {
                Some(n) => println!("  {k:<10} {v} points, {n} instance{}", if n == 1 { "" } else { "s" }),
                None => println!("  {k:<10} {v} points"),
            }
        }
        println!("inventory: {} pier lines -> {}", summary["inventory"]["pier_lines"], a.out.with_extension("inventory.{json,ifc,geojson}").display());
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
pub(super) fn demo(a: DemoArgs, quiet: bool) -> Result<()> {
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
        deck: a.deck,
        pier: a.pier,
        skew: a.skew,
        profile: a.profile,
        abutment: a.abutment,
        ..Default::default()
    };
    super::data::check_beam_only(&synth)?;
    let mut cloud = synth::generate(&synth, &bar);
    let scan = a.out.join("scan.ply");
    files::write_cloud(&scan, &cloud, None, &WriteOptions::default())?;
    let truth = cloud.labels_from("label").expect("synthetic scans are labelled");
    let mv = pipeline::run::multiview(&cloud, &params, &bar)?;
    // The prompt a careful annotator would paint on view 0: every pixel with a point.
    let prompt = pipeline::infer::oracle_mask(&mv.views[0], &truth);
    let prompt_path = a.out.join("prompt.png");
    files::write_bytes(&prompt_path, &crate::imageio::encode_png(prompt.width, prompt.height, 1, &pipeline::labels::Label::ids(&prompt.data))?)?;
    crate::views::write_views(&a.out.join("views"), &cloud, &mv, &params)?;
    let t_setup = Instant::now();
    let seg = crate::segment::make_segmenter(crate::segment::SegmenterKind::Builtin, None, None, 1, &cloud, &mv, &params)?;
    let setup = t_setup.elapsed().as_secs_f64();
    let t0 = Instant::now();
    let result = pipeline::run::segment(&cloud, &mv, seg.as_ref(), &prompt, &params, &|| false, &bar)?;
    bar.bar.finish_and_clear();
    let mut summary = crate::segment::summary_json(&cloud, &mv, &result, &params, seg.name(), t0.elapsed().as_secs_f64(), None);
    summary["timings"]["segmenter_setup"] = json!(setup);
    let out = a.out.join("labelled.ply");
    crate::segment::write_outputs(&out, &mut cloud, &result.labels, &mv, &params, &mut summary)?;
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

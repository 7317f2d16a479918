//! The `segment` and `demo` commands: a scan and one annotated view in, every point labelled out.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use pipeline::cloud::{AttrData, Attribute, PointCloud};
use pipeline::infer::{BuiltinSegmenter, Mask, Segmenter};
use pipeline::inventory::Inventory;
use pipeline::io::WriteOptions;
use pipeline::labels::{histogram, Class, Label, CLASS_NAMES, OTHER, PALETTE, UNANNOTATED, UNANNOTATED_COLOR};
use pipeline::params::Params;
use pipeline::progress::Progress;
use pipeline::run::{Multiview, Segmentation};
use serde_json::json;

use crate::files;
use crate::imageio::{decode_png, encode_png};

/// Which segmenter to use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SegmenterKind {
    /// Pure Rust, no model files (default).
    Builtin,
    /// SegGPT exported to ONNX (needs --model and ONNX Runtime).
    Seggpt,
}

/// Read a prompt mask: 8-bit gray class ids (255 = not annotated), or RGB in the README's
/// palette (black = not annotated).
pub fn load_prompt(path: &Path) -> Result<Mask> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    prompt_from_png(&bytes).with_context(|| path.display().to_string())
}

/// Decode a prompt mask from PNG bytes (see [`load_prompt`]).
pub fn prompt_from_png(bytes: &[u8]) -> Result<Mask> {
    let img = decode_png(bytes).context("not a PNG mask")?;
    let data = if img.channels == 1 {
        Label::from_ids(&img.data)
    } else {
        let mut unknown = Vec::new();
        let ids: Vec<Label> = img
            .data
            .chunks_exact(3)
            .map(|c| {
                let c = [c[0], c[1], c[2]];
                if c == UNANNOTATED_COLOR {
                    return UNANNOTATED;
                }
                match PALETTE.iter().position(|p| *p == c) {
                    Some(i) => Label::from_id(i as u8),
                    None => {
                        if unknown.len() < 5 && !unknown.contains(&c) {
                            unknown.push(c);
                        }
                        UNANNOTATED
                    }
                }
            })
            .collect();
        if !unknown.is_empty() {
            bail!("colours {unknown:?} are not in the mask palette (see README, Labels)");
        }
        ids
    };
    Ok(Mask { width: img.width, height: img.height, data })
}

/// A mask as an RGB image in the palette.
pub fn mask_rgb(m: &Mask) -> Vec<u8> {
    m.data.iter().flat_map(|&c| PALETTE.get(c.index()).copied().unwrap_or(UNANNOTATED_COLOR)).collect()
}

/// Build the requested segmenter for `cloud`.
pub fn make_segmenter(
    kind: SegmenterKind,
    model: Option<&Path>,
    ort_lib: Option<&Path>,
    threads: usize,
    cloud: &PointCloud,
    mv: &Multiview,
    params: &Params,
) -> Result<Box<dyn Segmenter>> {
    Ok(match kind {
        SegmenterKind::Builtin => Box::new(BuiltinSegmenter::prepare(cloud, &mv.grid, &mv.frame, params.builtin.clone())),
        SegmenterKind::Seggpt => {
            let model = model.context("--segmenter seggpt needs --model FILE.onnx (export it with tools/export_seggpt.py)")?;
            let lib = match ort_lib {
                Some(p) => p.to_path_buf(),
                None => std::env::var_os("ORT_DYLIB_PATH")
                    .map(PathBuf::from)
                    .context("--segmenter seggpt needs the ONNX Runtime library: --ort-lib PATH or ORT_DYLIB_PATH")?,
            };
            Box::new(seggpt::SegGpt::load(&lib, model, threads)?)
        }
    })
}

/// Parse `--classes deck,pier,...` into labels (other is always allowed).
pub fn parse_classes(spec: Option<&str>) -> Result<Option<Vec<Label>>> {
    let Some(spec) = spec else { return Ok(None) };
    let mut ids = vec![OTHER];
    for name in spec.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let c = Class::from_name(name).with_context(|| format!("--classes: unknown class {name:?}; known: {}", CLASS_NAMES.join(", ")))?;
        ids.push(c.label());
    }
    Ok(Some(ids))
}

/// Per-class point counts as JSON.
pub fn counts_json(labels: &[Label]) -> serde_json::Value {
    let h = histogram(labels);
    json!(CLASS_NAMES.iter().enumerate().filter(|(i, _)| h[*i] > 0).map(|(i, n)| (n.to_string(), json!(h[i]))).collect::<serde_json::Map<_, _>>())
}

/// The summary written beside the output (OUT.json).
/// The summary of a run (OUT.json, the job's summary); `allowed` are the classes the user
/// said the scan has (`--classes`), for the prompt report.
pub fn summary_json(
    cloud: &PointCloud,
    mv: &Multiview,
    seg: &Segmentation,
    params: &Params,
    segmenter: &str,
    seconds_total: f64,
    allowed: Option<&[Label]>,
) -> serde_json::Value {
    let views: Vec<_> = mv.selection.order.iter().enumerate().map(|(i, &c)| json!({"view": i, "candidate": c, "azimuth_deg": mv.candidates[c].azimuth_deg, "elevation_deg": mv.candidates[c].elevation_deg, "visibility_rate": mv.candidates[c].rate, "tile": mv.candidates[c].tile, "underside": mv.candidates[c].underside})).collect();
    let prompts: Vec<(&Mask, &[i32])> = seg.prompt_views.iter().map(|&v| (&seg.masks[v], mv.views[v].index.as_slice())).collect();
    let prompt = (!prompts.is_empty()).then(|| pipeline::run::prompt_report_views(&prompts, allowed));
    json!({
        "points": cloud.len(),
        "crs": cloud.source.crs(),
        "classes": counts_json(&seg.labels),
        "prompt": prompt,
        "prompt_views": seg.prompt_views,
        "segmenter": segmenter,
        "views": views,
        "selection": mv.selection.rule,
        "coverage": seg.coverage,
        "decided_by_votes": seg.decided,
        "classified_unseen": seg.classified_unseen,
        "prompt_grown_pixels": seg.prompt_grown,
        "propagation": seg.propagation,
        "refinement": seg.refine,
        "params": params,
        "timings": {
            "multiview_projection": mv.timings.voxelise + mv.timings.visibility + mv.timings.selection + mv.timings.render,
            "multiview": mv.timings,
            "inference_2d": seg.timings.inference,
            "segmentation_3d": seg.timings.voting + seg.timings.refine,
            "voting": seg.timings.voting,
            "refinement": seg.timings.refine,
            "voting_steps": seg.timings.voting_steps,
            "refinement_steps": seg.timings.refine_steps,
            "total": seconds_total,
        },
    })
}

/// Write view images, prompts and predicted masks for a person to inspect.
pub fn dump(dir: &Path, cloud: &PointCloud, mv: &Multiview, seg: &Segmentation, params: &Params) -> Result<()> {
    crate::views::write_views(dir, cloud, mv, params)?;
    for (i, (v, m)) in mv.views.iter().zip(&seg.masks).enumerate() {
        let name = if seg.prompt_views.contains(&i) { format!("prompt_{i:03}.png") } else { format!("mask_{i:03}.png") };
        files::write_bytes(&dir.join(name), &encode_png(v.width, v.height, 3, &mask_rgb(m))?)?;
    }
    Ok(())
}

/// The component inventory of `labels` ([`pipeline::inventory`]), with the per-point
/// `instance` column (index into its instances, -1 for none) added to `cloud`, replacing an
/// input attribute of that name (a previous run's).
pub fn inventory(cloud: &mut PointCloud, labels: &[Label], mv: &Multiview, params: &Params) -> Inventory {
    let (inv, instance) = pipeline::inventory::build(cloud, labels, mv.frame.up, mv.frame.axis, mv.spacing, mv.voxel_size, &params.inventory);
    cloud.attributes.retain(|a| a.name != "instance");
    cloud.attributes.push(Attribute { name: "instance".into(), data: AttrData::I32(instance) });
    inv
}

/// Instances per class, for summaries.
pub fn instance_counts(inv: &Inventory) -> serde_json::Value {
    let mut m = serde_json::Map::new();
    for i in &inv.instances {
        let e = m.entry(i.class.clone()).or_insert(json!(0));
        *e = json!(e.as_u64().unwrap_or(0) + 1);
    }
    json!({"pier_lines": inv.pier_lines.len(), "instances": m})
}

/// The inventory files `BASE.json`, `BASE.ifc` and `BASE.geojson`, each written atomically;
/// `name` names the IFC project and seeds its GlobalIds.
pub fn write_inventory(base: &Path, inv: &Inventory, name: &str, origin: pipeline::geometry::DVec3) -> Result<[PathBuf; 3]> {
    let with = |ext: &str| {
        let mut p = base.as_os_str().to_owned();
        p.push(ext);
        PathBuf::from(p)
    };
    let paths = [with(".json"), with(".ifc"), with(".geojson")];
    files::write_bytes(&paths[0], serde_json::to_string_pretty(inv)?.as_bytes())?;
    files::write_bytes(&paths[1], pipeline::inventory::ifc::write(inv, name, origin).as_bytes())?;
    files::write_bytes(&paths[2], serde_json::to_string(&pipeline::inventory::geojson::write(inv))?.as_bytes())?;
    Ok(paths)
}

/// Write the labelled cloud (with its `instance` column), its summary (OUT.json) and its
/// inventory files (OUT.inventory.json, .ifc, .geojson); each atomically. Returns the
/// summary's path.
pub fn write_outputs(
    out: &Path,
    cloud: &mut PointCloud,
    labels: &[Label],
    mv: &Multiview,
    params: &Params,
    summary: &mut serde_json::Value,
) -> Result<PathBuf> {
    let json_path = out.with_extension("json");
    let t0 = Instant::now();
    let inv = inventory(cloud, labels, mv, params);
    summary["inventory"] = instance_counts(&inv);
    let name = out.file_stem().map_or("scan".into(), |s| s.to_string_lossy().to_string());
    write_inventory(&out.with_extension("inventory"), &inv, &name, cloud.origin)?;
    summary["timings"]["inventory"] = json!(t0.elapsed().as_secs_f64());
    files::write_cloud(out, cloud, Some(labels), &WriteOptions::default())?;
    files::write_bytes(&json_path, serde_json::to_string_pretty(summary)?.as_bytes())?;
    Ok(json_path)
}

/// How to load SegGPT: (model, ONNX Runtime library, intra-op threads).
pub type OnnxConfig<'a> = (Option<&'a Path>, Option<&'a Path>, Option<usize>);

/// Run segment end to end; returns (views, segmentation, summary).
pub fn run_segment(
    cloud: &PointCloud,
    prompts: &[(usize, Mask)],
    params: &Params,
    kind: SegmenterKind,
    onnx: OnnxConfig<'_>,
    allowed: Option<&[Label]>,
    progress: &dyn Progress,
) -> Result<(Multiview, Segmentation, serde_json::Value)> {
    let (model, ort_lib, ort_threads) = onnx;
    let t0 = Instant::now();
    let mv = pipeline::run::multiview(cloud, params, progress)?;
    for (v, prompt) in prompts {
        let view = mv.views.get(*v).with_context(|| format!("--prompt-view {v}: there are {} views, 0 to {}", mv.views.len(), mv.views.len() - 1))?;
        pipeline::run::validate_prompt(prompt, view, allowed).with_context(|| format!("the prompt of view {v}"))?;
    }
    let threads = ort_threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(2, |n| n.get()));
    let t_setup = Instant::now();
    let seg = make_segmenter(kind, model, ort_lib, threads, cloud, &mv, params)?;
    let setup = t_setup.elapsed().as_secs_f64();
    let result = pipeline::run::segment_with_prompts(cloud, &mv, seg.as_ref(), prompts, params, &|| false, progress)?;
    let mut summary = summary_json(cloud, &mv, &result, params, seg.name(), t0.elapsed().as_secs_f64(), allowed);
    summary["timings"]["segmenter_setup"] = json!(setup);
    Ok((mv, result, summary))
}

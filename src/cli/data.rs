//! `synth`, `info`, `convert`: making and inspecting point-cloud files.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use pipeline::cloud::{AttrData, PointCloud};
use pipeline::io::WriteOptions;
use pipeline::labels::{LasClassMap, OTHER};
use serde_json::json;
use synth::{BridgeKind, SynthParams};

use crate::files;

use super::{class_counts, Bar, Limits};

#[derive(Args, Debug)]
pub(super) struct SynthArgs {
    /// Bridge family: beam, suspension or cable_stayed.
    #[arg(long, default_value = "beam")]
    pub(super) kind: BridgeKind,
    /// Random seed (same seed, same scan).
    #[arg(long, default_value_t = 1)]
    pub(super) seed: u64,
    /// Approximate number of points.
    #[arg(long, default_value_t = 1_000_000)]
    pub(super) points: u64,
    /// Add trees and vehicles (labelled other).
    #[arg(long)]
    pub(super) clutter: bool,
    /// Place the bridge at UTM-like world coordinates (x ~ 5e5, y ~ 5e6).
    #[arg(long)]
    pub(super) georef: bool,
    /// Omit red/green/blue.
    #[arg(long)]
    pub(super) no_color: bool,
    /// Range noise (standard deviation in metres at 50 m range).
    #[arg(long, default_value_t = 0.003)]
    pub(super) noise: f64,
    /// Span length in metres: the main span of a suspension bridge (default: drawn in
    /// 100-160), each span of a beam bridge (default: drawn in 15-30). Other draws of the seed
    /// stay the same.
    #[arg(long, value_parser = parse_span)]
    pub(super) span: Option<f64>,
    /// Scanner layout: standard, one_bank, few, mobile (along the deck) or uav (top-down).
    #[arg(long, default_value = "standard")]
    pub(super) layout: synth::Layout,
    /// Beam bridges: deck section, girders (slab on girders), box (box girder), voided (a deep
    /// voided slab) or haunched (a slab deepening over the supports).
    #[arg(long, default_value = "girders")]
    pub(super) deck: synth::DeckSection,
    /// Beam bridges: pier style, columns (1-4 under a cap, drawn by the seed), hammerhead or
    /// wall (no cap).
    #[arg(long, default_value = "columns")]
    pub(super) pier: synth::PierStyle,
    /// Beam bridges: skew of the pier lines in degrees, 0-45 (default: the seed's draw, square
    /// or within ±30).
    #[arg(long, value_parser = parse_skew)]
    pub(super) skew: Option<f64>,
    /// Vertical alignment: flat, grade (4 %), crest or sag (±5 % end grades).
    #[arg(long, default_value = "flat")]
    pub(super) profile: synth::Profile,
    /// Beam bridges: abutments, seat (girders on a seat) or integral (the deck's end cast
    /// into the end wall).
    #[arg(long, default_value = "seat")]
    pub(super) abutment: synth::Abutment,
    /// Output file; the extension picks the format (.ply, .las, .laz, .xyz).
    #[arg(long, short, default_value = "scan.ply")]
    pub(super) out: PathBuf,
    /// Print the summary as JSON.
    #[arg(long)]
    pub(super) json: bool,
}
/// `--deck`, `--pier`, `--skew` and `--abutment` shape beam bridges only.
pub(super) fn check_beam_only(p: &SynthParams) -> Result<()> {
    anyhow::ensure!(
        p.kind == BridgeKind::Beam
            || (p.deck == synth::DeckSection::default()
                && p.pier == synth::PierStyle::default()
                && p.skew.is_none()
                && p.abutment == synth::Abutment::default()),
        "--deck, --pier, --skew and --abutment shape beam bridges; suspension and cable-stayed bridges have their own deck and tower piers"
    );
    Ok(())
}
/// A pier-line skew for `synth --skew`: 0 to 45 degrees either way.
pub(super) fn parse_skew(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("{s:?} is not a number"))?;
    if (-45.0..=45.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!("skew must be between -45 and 45 degrees, got {v}"))
    }
}
/// A span length for `synth --span`: 5 m to 2 km.
pub(super) fn parse_span(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("{s:?} is not a number"))?;
    if (5.0..=2000.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!("span must be between 5 and 2000 metres, got {v}"))
    }
}
#[derive(Args, Debug)]
pub(super) struct InfoArgs {
    /// The file to describe.
    pub(super) file: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    pub(super) json: bool,
    /// Attribute holding label ids for the class counts.
    #[arg(long, default_value = "label")]
    pub(super) field: String,
    #[command(flatten)]
    pub(super) limits: Limits,
}
#[derive(Args, Debug)]
pub(super) struct ConvertArgs {
    /// Input file (any supported format).
    pub(super) input: PathBuf,
    /// Output file; the extension picks the format (.ply, .las, .laz, .xyz).
    pub(super) output: PathBuf,
    /// Override label -> LAS classification codes, e.g. "parapet=80,light=81".
    #[arg(long, default_value = "")]
    pub(super) las_classes: String,
    #[command(flatten)]
    pub(super) limits: Limits,
}
pub(super) fn synth(a: SynthArgs, quiet: bool) -> Result<()> {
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
        deck: a.deck,
        pier: a.pier,
        skew: a.skew,
        profile: a.profile,
        abutment: a.abutment,
    };
    check_beam_only(&params)?;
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
pub(super) fn describe(cloud: &PointCloud, path: &Path, field: &str) -> serde_json::Value {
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
            let mut per_code = [0u64; 256];
            codes.iter().for_each(|&c| per_code[c as usize] += 1);
            for (code, &n) in per_code.iter().enumerate() {
                if n > 0 {
                    let name = map.label(code as u8).filter(|&l| l != OTHER).map_or_else(|| format!("las_{code}"), |l| l.to_string());
                    m.insert(name, json!(n));
                }
            }
            v["las_classification"] = json!(m);
        }
    }
    v
}
pub(super) fn info(a: InfoArgs, quiet: bool) -> Result<()> {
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
pub(super) fn convert(a: ConvertArgs, quiet: bool) -> Result<()> {
    let las_classes = LasClassMap::default().with_overrides(&a.las_classes).map_err(anyhow::Error::msg).context("--las-classes")?;
    files::format_of(&a.output)?;
    let cloud = files::read_cloud(&a.input, &a.limits.read_options(), quiet)?;
    let opts = WriteOptions { las_classes, comments: Vec::new() };
    files::write_cloud(&a.output, &cloud, None, &opts)?;
    println!("wrote {} points to {}", cloud.len(), a.output.display());
    Ok(())
}

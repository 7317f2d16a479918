//! Command-line interface. Data goes to stdout; progress and diagnostics to stderr.
//!
//! - this module: the command table ([`Cli`]), [`run`], and what the commands share
//!   (progress bar, read limits, params loading, label reading, the metrics table);
//! - `data`: `synth`, `info`, `convert`;
//! - `method`: the method's steps, `views`, `prompt`, `segment`, `eval`, `demo`.
//!
//! `serve` and the hidden `run-task` hand over to [`crate::server`].

mod data;
mod method;

use data::{convert, info, synth, ConvertArgs, InfoArgs, SynthArgs};
use method::{demo, eval, inventory_cmd, prompt_cmd, segment_cmd, views, DemoArgs, EvalArgs, InventoryArgs, PromptArgs, SegmentArgs, ViewsArgs};

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use pipeline::cloud::{AttrData, PointCloud};
use pipeline::io::ReadOptions;
use pipeline::labels::{histogram, Label, LasClassMap, CLASS_NAMES, OTHER};
use pipeline::params::Params;
use pipeline::progress::Progress;
use serde_json::json;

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
    /// The component inventory (JSON, IFC 4.3, GeoJSON) of an already labelled cloud, e.g.
    /// one corrected by hand after `segment`.
    Inventory(InventoryArgs),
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
    /// What this process does: `api` (HTTP API, no work), `worker` (runs the queue; serves
    /// only /healthz, /readyz, /metrics) or `all`; overrides BRIDGESEG_ROLE. Several api and
    /// worker processes need a shared PostgreSQL database (BRIDGESEG_DATABASE).
    #[arg(long)]
    role: Option<crate::server::config::Role>,
}
#[derive(Args, Debug, Clone)]
pub(super) struct Limits {
    /// Refuse files with more points than this.
    #[arg(long, default_value_t = ReadOptions::default().max_points)]
    max_points: u64,
    /// Refuse clouds longer than this along any axis, metres (a stray point far away).
    #[arg(long, default_value_t = ReadOptions::default().max_extent)]
    max_extent: f64,
}
impl Limits {
    pub(super) fn read_options(&self) -> ReadOptions {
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
        Command::Inventory(a) => inventory_cmd(a, quiet),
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
            if let Some(r) = a.role {
                config.role = r;
            }
            crate::server::serve(config)
        }
    }
}
/// Progress drawn as an indicatif bar on stderr.
pub(super) struct Bar {
    bar: ProgressBar,
}
impl Bar {
    pub(super) fn new(quiet: bool) -> Bar {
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
pub(super) fn class_counts(labels: &[Label]) -> serde_json::Map<String, serde_json::Value> {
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
/// Load `--params FILE` (or the defaults) and apply `--up`.
pub(super) fn load_params(path: Option<&Path>, up: Option<&str>) -> Result<Params> {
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
/// Label ids of `cloud` from `field`, or from the LAS classification through the default table.
pub(super) fn labels_of(cloud: &PointCloud, field: &str, path: &Path) -> Result<Vec<Label>> {
    if let Some(l) = cloud.labels_from(field) {
        return Ok(l);
    }
    if let Some(AttrData::U8(codes)) = cloud.attribute("classification").map(|a| &a.data) {
        let map = LasClassMap::default();
        return Ok(codes.iter().map(|&c| map.label(c).unwrap_or(OTHER)).collect());
    }
    anyhow::bail!("{}: no integer attribute {field:?} with label ids (and no LAS classification)", path.display())
}
/// The per-class metrics table (Pr, R, IoU, F1 in %) and the mean row.
pub(super) fn print_report(report: &pipeline::metrics::Report) {
    println!("{:<10} {:>10} {:>8} {:>8} {:>8} {:>8}", "class", "points", "Pr %", "R %", "IoU %", "F1 %");
    let row = |name: &str, support: String, m: [f64; 4]| {
        println!("{name:<10} {support:>10} {:>8.2} {:>8.2} {:>8.2} {:>8.2}", m[0] * 100.0, m[1] * 100.0, m[2] * 100.0, m[3] * 100.0)
    };
    for c in &report.classes {
        row(&c.name, c.support.to_string(), [c.precision, c.recall, c.iou, c.f1]);
    }
    row("mean", String::new(), [report.mean_precision, report.mean_recall, report.mean_iou, report.mean_f1]);
}

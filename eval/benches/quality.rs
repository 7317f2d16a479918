//! The quality suite (issue: 3D segmentation): the whole pipeline on a fixed synthetic suite
//! from the oracle view-0 prompt with the builtin segmenter.
//!
//! Prints, as Markdown:
//! 1. per scan: mean IoU after voting and after refinement, the lowest class;
//! 2. per family and class: Pr, R, IoU, F1 before and after refinement (paper Fig. 14);
//! 3. the voting rule ablation (tau of the ratio rule, the paper's fixed k), after refinement,
//!    reusing each scan's 2D masks;
//! 4. the downsampling stress test (paper Table 11) on one beam scan.
//!
//! `cargo bench -p bridgeseg-eval --bench quality -- [points] [--set tuning|report] [--prompt full|clicks|bled] [--passes] [--no-stress] [--no-ablation] [--params FILE] [--only "beam 14,beam 16"]`
//!
//! For looking into one scan (with `--only`): `QUALITY_DUMP=DIR` writes each scan's points with
//! their true, voted and refined labels ([`dump`]) and its views' masks and pixel-to-point maps
//! ([`dump_views`]); `QUALITY_CUMULATIVE=1` prints what each refinement pass adds ([`cumulative`]),
//! its 3 largest moves of at least 5 points (`QUALITY_TOP=N`: its N largest).
//!
//! The scans are listed in eval/suite.json: a tuning set (change rules while looking at it)
//! and a report set (run only to report).

use pipeline::infer::{oracle_mask, BuiltinSegmenter, Mask};
use pipeline::metrics::{evaluate, Report};
use pipeline::params::Params;
use pipeline::progress::Silent;
use pipeline::run::{multiview, segment};
use pipeline::segment3d::vote::{self, VoteRule};
use synth::{generate, BridgeKind, SynthParams};

/// One scan of eval/suite.json.
#[derive(serde::Deserialize)]
struct Case {
    kind: BridgeKind,
    seed: u64,
    #[serde(default)]
    clutter: bool,
    #[serde(default)]
    georef: bool,
    #[serde(default)]
    span: Option<f64>,
    #[serde(default)]
    layout: synth::Layout,
    #[serde(default)]
    deck: synth::DeckSection,
    #[serde(default)]
    pier: synth::PierStyle,
    #[serde(default)]
    skew: Option<f64>,
    #[serde(default)]
    profile: synth::Profile,
    #[serde(default)]
    abutment: synth::Abutment,
}

impl Case {
    fn synth(&self, points: u64) -> SynthParams {
        SynthParams {
            kind: self.kind,
            seed: self.seed,
            points,
            clutter: self.clutter,
            georef: self.georef,
            span: self.span,
            layout: self.layout,
            deck: self.deck,
            pier: self.pier,
            skew: self.skew,
            profile: self.profile,
            abutment: self.abutment,
            ..Default::default()
        }
    }

    fn name(&self) -> String {
        let kind = match self.kind {
            BridgeKind::Beam => "beam",
            BridgeKind::Suspension => "suspension",
            BridgeKind::CableStayed => "cable_stayed",
        };
        let mut s = format!("{kind} {}", self.seed);
        if self.clutter {
            s += " clutter";
        }
        if self.georef {
            s += " georef";
        }
        if let Some(l) = self.span {
            s += &format!(" span {l}");
        }
        if self.deck != synth::DeckSection::default() {
            s += &format!(" {:?} deck", self.deck).to_lowercase();
        }
        if self.pier != synth::PierStyle::default() {
            s += &format!(" {:?}", self.pier).to_lowercase();
        }
        if let Some(a) = self.skew {
            s += &format!(" skew {a}");
        }
        if self.profile != synth::Profile::Flat {
            s += &format!(" {:?}", self.profile).to_lowercase();
        }
        if self.abutment != synth::Abutment::default() {
            s += &format!(" {:?} abutments", self.abutment).to_lowercase();
        }
        if self.layout != synth::Layout::Standard {
            s += &format!(" {:?}", self.layout).to_lowercase();
        }
        s
    }
}

const CLASS_NAMES: [&str; 9] = ["other", "deck", "parapet", "pier", "pier_cap", "tower", "cable", "suspender", "light"];

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let points: u64 = args.iter().find_map(|s| s.parse().ok()).unwrap_or(400_000);
    let stress = !args.iter().any(|a| a == "--no-stress");
    let (params, params_text) = match args.iter().position(|a| a == "--params") {
        Some(k) => {
            let text = std::fs::read_to_string(&args[k + 1]).expect("params file");
            (Params::from_json(&text).expect("params"), format!("params {}", text.trim()))
        }
        None => (Params::default(), "default params".to_string()),
    };
    let set = args.iter().position(|a| a == "--set").map_or("tuning", |k| args[k + 1].as_str());
    let ablation_on = !args.iter().any(|a| a == "--no-ablation");
    let passes_on = args.iter().any(|a| a == "--passes");
    let prompt_kind = args.iter().position(|a| a == "--prompt").map_or("full", |k| args[k + 1].as_str()).to_string();
    assert!(["full", "clicks", "bled"].contains(&prompt_kind.as_str()), "--prompt full|clicks|bled");
    PROMPT_KIND.set(prompt_kind.clone()).expect("once");
    let suite_text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/suite.json")).expect("eval/suite.json");
    let mut sets: std::collections::BTreeMap<String, serde_json::Value> = serde_json::from_str(&suite_text).expect("suite.json");
    let mut suite: Vec<Case> = serde_json::from_value(sets.remove(set).unwrap_or_else(|| panic!("no set {set:?} in eval/suite.json"))).expect("cases");
    // `--only "beam 14,beam 16"`: those scans of the set (by name up to a space), each with
    // its classes and, with --passes, each pass's change on it.
    let only: Option<Vec<String>> = args.iter().position(|a| a == "--only").map(|k| args[k + 1].split(',').map(|s| s.trim().to_string()).collect());
    if let Some(names) = &only {
        suite.retain(|c| names.iter().any(|n| c.name() == *n || c.name().starts_with(&format!("{n} "))));
        assert!(!suite.is_empty(), "--only {names:?} names no scan of the {set} set");
    }
    use BridgeKind::{Beam, CableStayed, Suspension};
    // Families present in the set, in this order (the passes and voting tables keep beam and
    // suspension columns).
    let families: Vec<BridgeKind> = [Beam, Suspension, CableStayed].into_iter().filter(|k| suite.iter().any(|c| c.kind == *k)).collect();
    let rules: Vec<(String, VoteRule)> = [0.3f32, 0.4, 0.5, 0.6, 0.7]
        .iter()
        .map(|&tau| (format!("ratio tau={tau}"), VoteRule::Ratio { tau }))
        .chain([0u16, 1, 2, 4].iter().map(|&k| (format!("fixed k={k}"), VoteRule::FixedK { k })))
        .collect();

    println!("## {set} set ({points} points per scan, {prompt_kind} oracle view-0 prompt, builtin segmenter, {params_text})\n");
    println!("| scan | points | views | seen by no view (%) | mean IoU voted (%) | mean IoU refined (%) | lowest class refined | seconds |");
    println!("|---|---|---|---|---|---|---|---|");
    // (family, voted, refined) reports, and per-rule mean IoU per scan.
    let mut reports: Vec<(BridgeKind, Report, Report)> = Vec::new();
    let mut ablation: Vec<Vec<f64>> = vec![Vec::new(); rules.len()];
    // Per refinement pass: (family, mean IoU with the pass off - with every pass on) per scan.
    let mut pass_delta: Vec<Vec<(BridgeKind, f64)>> = vec![Vec::new(); pipeline::segment3d::refine::PASSES.len()];
    let mut refine_secs: Vec<f64> = Vec::new();
    // Per refinement pass: its proposing's seconds, summed over the scans.
    let mut pass_secs: Vec<f64> = vec![0.0; pipeline::segment3d::refine::PASSES.len()];
    for case in &suite {
        let t = std::time::Instant::now();
        let cloud = generate(&case.synth(points), &Silent);
        let truth = cloud.labels_from("label").expect("labelled");
        let (voted, refined, views, masks, mv, none, voted_labels, refined_labels) = run(&cloud, &truth, &params, Some(&case.name()));
        let votes = vote::count(&cloud.points, &mv.views, &masks);
        let summary = pipeline::segment3d::refine::context::VoteSummary::of(&votes);
        let secs = t.elapsed().as_secs_f64();
        let lowest = refined.classes.iter().filter(|m| m.id != 0 && m.support > 0).min_by(|a, b| a.iou.total_cmp(&b.iou)).expect("components");
        let name = case.name();
        println!(
            "| {name} | {} | {views} | {:.2} | {:.2} | {:.2} | {} {:.2} | {secs:.1} |",
            cloud.len(),
            none * 100.0,
            voted.mean_iou * 100.0,
            refined.mean_iou * 100.0,
            lowest.name,
            lowest.iou * 100.0
        );
        if only.is_some() {
            let per_class: Vec<String> = refined
                .classes
                .iter()
                .zip(&voted.classes)
                .filter(|(m, _)| m.support > 0)
                .map(|(m, v)| format!("{} {:.1}->{:.1} (P {:.1} R {:.1})", m.name, v.iou * 100.0, m.iou * 100.0, m.precision * 100.0, m.recall * 100.0))
                .collect();
            println!("|  | classes voted->refined: {} |", per_class.join(", "));
            println!("|  | voted errors: {} |", confusions(&voted_labels, &truth).join("; "));
            println!("|  | refined errors: {} |", confusions(&refined_labels, &truth).join("; "));
        }
        if let Some(dir) = std::env::var_os("QUALITY_DUMP") {
            dump(std::path::Path::new(&dir), &name, &cloud.points, &truth, &voted_labels, &refined_labels);
        }
        if std::env::var_os("QUALITY_CUMULATIVE").is_some() {
            cumulative(&cloud.points, &summary, &truth, &voted_labels, &mv, &params);
        }
        if passes_on {
            let t = std::time::Instant::now();
            let mut base = voted_labels.clone();
            let (_, steps) =
                pipeline::segment3d::refine::refine_timed_with(&cloud.points, None, Some(&summary), &mut base, mv.frame.up, mv.voxel_size, &params.refine);
            refine_secs.push(t.elapsed().as_secs_f64());
            for (k, pass) in pipeline::segment3d::refine::PASSES.iter().enumerate() {
                pass_secs[k] += steps.iter().filter(|(name, _)| name == pass).map(|(_, s)| s).sum::<f64>();
            }
            let base_iou = evaluate(&base, &truth).mean_iou;
            for (k, pass) in pipeline::segment3d::refine::PASSES.iter().enumerate() {
                // Toggle the pass: off when the parameters run it, on when they skip it.
                let mut rp = params.refine.clone();
                if rp.off.iter().any(|o| o == pass) {
                    rp.off.retain(|o| o != pass);
                } else {
                    rp.off.push(pass.to_string());
                }
                let mut l = voted_labels.clone();
                pipeline::segment3d::refine::refine_with_votes(&cloud.points, Some(&summary), &mut l, mv.frame.up, mv.voxel_size, &rp);
                let delta = (evaluate(&l, &truth).mean_iou - base_iou) * 100.0;
                if only.is_some() && delta.abs() >= 0.05 {
                    println!("|  | {pass} toggled: {delta:+.2} |");
                    if std::env::var_os("QUALITY_TOGGLED_ERRORS").is_some() {
                        println!("|  | {pass} toggled errors: {} |", confusions(&l, &truth).join("; "));
                    }
                }
                pass_delta[k].push((case.kind, delta));
            }
        }
        for (r, (_, rule)) in rules.iter().enumerate().filter(|_| ablation_on) {
            let labels = relabel(&cloud, &mv, &votes, &summary, *rule, &params);
            ablation[r].push(evaluate(&labels, &truth).mean_iou);
        }
        reports.push((case.kind, voted, refined));
    }

    println!("\n## Before and after refinement (paper Fig. 14): mean over the family's scans, %\n");
    for &kind in &families {
        let rs: Vec<&(BridgeKind, Report, Report)> = reports.iter().filter(|r| r.0 == kind).collect();
        println!("**{kind:?}** ({} scans)\n", rs.len());
        println!("| class | Pr before | Pr after | R before | R after | IoU before | IoU after | F1 before | F1 after |");
        println!("|---|---|---|---|---|---|---|---|---|");
        let mut means = [[0f64; 2]; 4];
        let mut n_classes = 0;
        for id in 1..9u8 {
            let get = |r: &Report| r.classes.iter().find(|m| m.id == id && m.support > 0).map(|m| [m.precision, m.recall, m.iou, m.f1]);
            let before: Vec<[f64; 4]> = rs.iter().filter_map(|r| get(&r.1)).collect();
            let after: Vec<[f64; 4]> = rs.iter().filter_map(|r| get(&r.2)).collect();
            if before.is_empty() {
                continue;
            }
            n_classes += 1;
            let avg = |v: &[[f64; 4]], k: usize| v.iter().map(|m| m[k]).sum::<f64>() / v.len() as f64 * 100.0;
            let mut row = format!("| {} ", CLASS_NAMES[id as usize]);
            for (k, mean) in means.iter_mut().enumerate() {
                let (b, a) = (avg(&before, k), avg(&after, k));
                mean[0] += b;
                mean[1] += a;
                row += &format!("| {b:.2} | {a:.2} ");
            }
            println!("{row}|");
        }
        let mut row = "| **mean** ".to_string();
        for m in means {
            row += &format!("| {:.2} | {:.2} ", m[0] / n_classes as f64, m[1] / n_classes as f64);
        }
        println!("{row}|\n");
    }

    let means = |v: &[(BridgeKind, Report, Report)], kind: BridgeKind, refined: bool| {
        let x: Vec<f64> = v.iter().filter(|r| r.0 == kind).map(|r| if refined { r.2.mean_iou } else { r.1.mean_iou } * 100.0).collect();
        (x.iter().sum::<f64>() / x.len().max(1) as f64, x.iter().copied().fold(f64::INFINITY, f64::min))
    };
    println!("## Family means, %\n");
    println!("| family | voted mean | voted min | refined mean | refined min |");
    println!("|---|---|---|---|---|");
    for &kind in &families {
        let (a, b) = means(&reports, kind, false);
        let (c, d) = means(&reports, kind, true);
        println!("| {kind:?} | {a:.2} | {b:.2} | {c:.2} | {d:.2} |");
    }
    println!();
    if passes_on {
        let secs = refine_secs.iter().sum::<f64>() / refine_secs.len().max(1) as f64;
        println!("## Refinement passes: mean IoU change when the pass is toggled (points), per family: mean / worst scan / best scan\n");
        println!("Each pass the parameters run is switched off (a positive change: the pass costs accuracy there); each they skip (marked *) is switched on. Whole refinement: {secs:.2} s per scan on average.\n");
        // One column triple per family in the set, then the pass's own time (its proposing; the
        // stage's applying and the shared context, planes and cells are not any one pass's).
        let head: String = families.iter().map(|f| format!(" {f:?} mean | {f:?} worst | {f:?} best |")).collect();
        println!("| pass |{head} proposing s per scan |");
        println!("|---|{}---|", "---|---|---|".repeat(families.len()));
        for (k, pass) in pipeline::segment3d::refine::PASSES.iter().enumerate() {
            let fam = |kind: BridgeKind| {
                let v: Vec<f64> = pass_delta[k].iter().filter(|d| d.0 == kind).map(|d| d.1).collect();
                let mean = v.iter().sum::<f64>() / v.len().max(1) as f64;
                (mean, v.iter().copied().fold(f64::INFINITY, f64::min), v.iter().copied().fold(f64::NEG_INFINITY, f64::max))
            };
            let cols: String = families.iter().map(|&f| fam(f)).map(|(m, w, b)| format!(" {m:+.2} | {w:+.2} | {b:+.2} |")).collect();
            let mark = if params.refine.off.iter().any(|o| o == pass) { " *" } else { "" };
            println!("| {pass}{mark} |{cols} {:.3} |", pass_secs[k] / refine_secs.len().max(1) as f64);
        }
        println!();
    }
    if !ablation_on {
        return;
    }
    println!("## Voting rule ablation: mean IoU after refinement, %\n");
    println!("| rule | beam mean | beam min | suspension mean | suspension min |");
    println!("|---|---|---|---|---|");
    for (r, (name, _)) in rules.iter().enumerate() {
        let fam = |kind: BridgeKind| {
            let v: Vec<f64> = suite.iter().zip(&ablation[r]).filter(|(c, _)| c.kind == kind).map(|(_, &x)| x * 100.0).collect();
            (v.iter().sum::<f64>() / v.len() as f64, v.iter().copied().fold(f64::INFINITY, f64::min))
        };
        let (bm, bn) = fam(Beam);
        let (sm, sn) = fam(Suspension);
        println!("| {name} | {bm:.2} | {bn:.2} | {sm:.2} | {sn:.2} |");
    }

    if stress {
        let base_points = 2_000_000u64;
        println!("\n## Downsampling stress test (paper Table 11): beam seed 1, {base_points} points, every n-th point kept\n");
        println!("| kept | points | views | mean IoU voted (%) | mean IoU refined (%) | lowest class refined |");
        println!("|---|---|---|---|---|---|");
        let full = generate(&SynthParams { kind: Beam, seed: 1, points: base_points, ..Default::default() }, &Silent);
        for n in [1usize, 5, 10, 20, 50, 100] {
            let idx: Vec<usize> = (0..full.len()).step_by(n).collect();
            let cloud = full.select(&idx);
            let truth = cloud.labels_from("label").expect("labelled");
            match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| run(&cloud, &truth, &params, None))) {
                Ok((voted, refined, views, _, _, _, _, _)) => {
                    let lowest = refined.classes.iter().filter(|m| m.id != 0 && m.support > 0).min_by(|a, b| a.iou.total_cmp(&b.iou)).expect("components");
                    println!(
                        "| 1/{n} | {} | {views} | {:.2} | {:.2} | {} {:.2} |",
                        cloud.len(),
                        voted.mean_iou * 100.0,
                        refined.mean_iou * 100.0,
                        lowest.name,
                        lowest.iou * 100.0
                    )
                }
                Err(_) => println!("| 1/{n} | {} | - | failed | failed | - |", cloud.len()),
            }
        }
    }
}

/// The prompt kind of this run (`--prompt`).
static PROMPT_KIND: std::sync::OnceLock<String> = std::sync::OnceLock::new();

/// Multi-view projection, oracle prompt, builtin 2D inference, voting, refinement; with
/// `QUALITY_DUMP`, the views of the scan `name` are written ([`dump_views`]).
/// What one scan's run gives: reports after voting and after refinement, the number of views,
/// the masks, the views, the share of points no view saw, the voted and the refined labels.
type RunOutput = (Report, Report, usize, Vec<Mask>, pipeline::run::Multiview, f64, Vec<pipeline::labels::Label>, Vec<pipeline::labels::Label>);

fn run(cloud: &pipeline::cloud::PointCloud, truth: &[pipeline::labels::Label], params: &Params, name: Option<&str>) -> RunOutput {
    let mv = multiview(cloud, params, &Silent).expect("views");
    let full = oracle_mask(&mv.views[0], truth);
    // Full mask; sparse clicks (about 5 % of the annotated pixels); boundaries bled by 3 px.
    let prompt = match PROMPT_KIND.get().map_or("full", |s| s.as_str()) {
        "clicks" => pipeline::infer::prompts::sparse_clicks(&full, 0.05, 1),
        "bled" => pipeline::infer::prompts::bleed(&full, 3, 1),
        _ => full,
    };
    let seg = BuiltinSegmenter::prepare(cloud, &mv.grid, &mv.frame, params.builtin.clone());
    let out = segment(cloud, &mv, &seg, &prompt, params, &|| false, &Silent).expect("segment");
    if let (Some(dir), Some(name)) = (std::env::var_os("QUALITY_DUMP"), name) {
        dump_views(std::path::Path::new(&dir), name, &mv, &prompt, &out.masks);
    }
    (evaluate(&out.voted, truth), evaluate(&out.labels, truth), mv.views.len(), out.masks, mv, out.coverage.none, out.voted, out.labels)
}

/// Where each class's errors go, for the classes below 95 % IoU: "parapet: 8.1 % as deck, 2.0 % as
/// other; from other 3.2 %" (shares of the class's true points; "from" counts points of other
/// classes labelled as it, as a share of its true points too).
fn confusions(pred: &[pipeline::labels::Label], truth: &[pipeline::labels::Label]) -> Vec<String> {
    let mut m = [[0u64; 9]; 9];
    for (&p, &t) in pred.iter().zip(truth) {
        m[(t.id() as usize).min(8)][(p.id() as usize).min(8)] += 1;
    }
    let mut out = Vec::new();
    for c in 1..9 {
        let support: u64 = m[c].iter().sum();
        let fp: u64 = (0..9).filter(|&t| t != c).map(|t| m[t][c]).sum();
        let iou = m[c][c] as f64 / (support + fp).max(1) as f64;
        if support == 0 || iou >= 0.95 {
            continue;
        }
        let pct = |k: u64| k as f64 * 100.0 / support as f64;
        let mut to: Vec<(usize, u64)> = (0..9).filter(|&p| p != c && m[c][p] > 0).map(|p| (p, m[c][p])).collect();
        to.sort_by_key(|&(_, k)| std::cmp::Reverse(k));
        let mut from: Vec<(usize, u64)> = (0..9).filter(|&t| t != c && m[t][c] > 0).map(|t| (t, m[t][c])).collect();
        from.sort_by_key(|&(_, k)| std::cmp::Reverse(k));
        let to: Vec<String> = to.iter().take(3).map(|&(p, k)| format!("{:.1} % as {}", pct(k), CLASS_NAMES[p])).collect();
        let from: Vec<String> = from.iter().take(3).map(|&(t, k)| format!("{} {:.1} %", CLASS_NAMES[t], pct(k))).collect();
        out.push(format!("{}: {}; from {}", CLASS_NAMES[c], to.join(", "), from.join(", ")));
    }
    out
}

/// `QUALITY_DUMP=DIR`: each scan's points and labels in `DIR/<scan name>.bin`, for reading
/// with numpy: records of x, y, z (f32, local frame) then truth, voted, refined (u8 label ids),
/// little-endian, no header (`np.fromfile(f, dtype=[("xyz", "<f4", 3), ("t", "u1"), ("v",
/// "u1"), ("r", "u1")])`).
fn dump(
    dir: &std::path::Path,
    name: &str,
    points: &[pipeline::geometry::Vec3],
    truth: &[pipeline::labels::Label],
    voted: &[pipeline::labels::Label],
    refined: &[pipeline::labels::Label],
) {
    let mut out = Vec::with_capacity(points.len() * 15);
    for i in 0..points.len() {
        for c in points[i].to_array() {
            out.extend_from_slice(&c.to_le_bytes());
        }
        out.extend_from_slice(&[truth[i].id(), voted[i].id(), refined[i].id()]);
    }
    std::fs::create_dir_all(dir).expect("QUALITY_DUMP directory");
    std::fs::write(dir.join(format!("{}.bin", name.replace(' ', "_"))), out).expect("QUALITY_DUMP write");
}

/// `QUALITY_DUMP=DIR`: each scan's views in `DIR/<scan name>.views.bin`: the view count (u32),
/// then per view its width and height (u32), its mask (u8 label ids, 255 unannotated: view 0's
/// prompt as given, before `prompt_grow`; the other views' predictions) and the front-most
/// point of each pixel (i32, -1: none; indexes the `.bin` records), little-endian.
fn dump_views(dir: &std::path::Path, name: &str, mv: &pipeline::run::Multiview, prompt: &Mask, masks: &[Mask]) {
    let mut b = (mv.views.len() as u32).to_le_bytes().to_vec();
    for (k, v) in mv.views.iter().enumerate() {
        let m = if k == 0 { prompt } else { &masks[k] };
        b.extend_from_slice(&v.width.to_le_bytes());
        b.extend_from_slice(&v.height.to_le_bytes());
        b.extend(m.data.iter().map(|l| l.id()));
        b.extend(v.index.iter().flat_map(|i| i.to_le_bytes()));
    }
    std::fs::create_dir_all(dir).expect("QUALITY_DUMP directory");
    std::fs::write(dir.join(format!("{}.views.bin", name.replace(' ', "_"))), b).expect("QUALITY_DUMP write");
}

/// `QUALITY_CUMULATIVE=1`: refinement of the voted labels with the passes switched on one at a
/// time, in their order (the parameters' `refine.off` still apply): the mean IoU after each and
/// the three largest moves of at least 5 points it adds (`QUALITY_TOP=N`: N), "true class: from
/// -> to points". Where toggling one pass shows nothing because a later one would do the same,
/// this shows which pass moved the points.
fn cumulative(
    points: &[pipeline::geometry::Vec3],
    summary: &pipeline::segment3d::refine::context::VoteSummary,
    truth: &[pipeline::labels::Label],
    voted: &[pipeline::labels::Label],
    mv: &pipeline::run::Multiview,
    params: &Params,
) {
    use pipeline::segment3d::refine::PASSES;
    let mut before = voted.to_vec();
    for k in 1..=PASSES.len() {
        let mut rp = params.refine.clone();
        rp.off.extend(PASSES[k..].iter().map(|s| s.to_string()));
        let mut l = voted.to_vec();
        pipeline::segment3d::refine::refine_with_votes(points, Some(summary), &mut l, mv.frame.up, mv.voxel_size, &rp);
        let mut moves: std::collections::BTreeMap<(u8, u8, u8), u64> = Default::default();
        for ((&t, &a), &b) in truth.iter().zip(&before).zip(&l) {
            if a != b {
                *moves.entry((t.id().min(8), a.id().min(8), b.id().min(8))).or_default() += 1;
            }
        }
        let mut moves: Vec<((u8, u8, u8), u64)> = moves.into_iter().collect();
        moves.sort_by_key(|m| std::cmp::Reverse(m.1));
        let name = |c: u8| CLASS_NAMES[c as usize];
        let shown = std::env::var("QUALITY_TOP").ok().and_then(|v| v.parse().ok()).unwrap_or(3);
        let top: Vec<String> =
            moves.iter().filter(|m| m.1 >= 5).take(shown).map(|&((t, a, b), n)| format!("{}: {} -> {} {n}", name(t), name(a), name(b))).collect();
        println!("|  | up to {}: {:.2}; {} |", PASSES[k - 1], evaluate(&l, truth).mean_iou * 100.0, top.join(", "));
        before = l;
    }
}

/// Votes -> labels under `rule`, then propagation and refinement with `params`.
fn relabel(
    cloud: &pipeline::cloud::PointCloud,
    mv: &pipeline::run::Multiview,
    votes: &vote::Votes,
    summary: &pipeline::segment3d::refine::context::VoteSummary,
    rule: VoteRule,
    params: &Params,
) -> Vec<pipeline::labels::Label> {
    let decided = vote::decide(votes, rule);
    let cap = params.vote.cap(mv.voxel_size);
    let (mut labels, _) = vote::propagate(&cloud.points, &decided, params.vote.propagate_k, cap);
    pipeline::segment3d::refine::refine_with_votes(&cloud.points, Some(summary), &mut labels, mv.frame.up, mv.voxel_size, &params.refine);
    labels
}

//! The builtin segmenter with the three prompt strategies (paper Fig. 11 analogue) on
//! synthetic scans, from the oracle prompt of view 0:
//! - 2D: pixel accuracy per view (the quality gate: >= 90 % on every view);
//! - coarse 3D (before any refinement): every point visible in some view takes the class
//!   most of its views gave it; Pr, R, IoU, F1 per component class (Eqs. 11-14) over those
//!   points, and their mean;
//! - speed: seconds per view at the chosen image size (goal: one 1024x1024 view <= 1 s).
//!
//! `cargo bench -p bridgeseg-pipeline --bench segment2d -- [points] [side]`

use std::time::Instant;

use pipeline::infer::builtin::features::voxel_features;
use pipeline::infer::fusion::{propagate, PromptStrategy};
use pipeline::infer::{oracle_mask, pixel_accuracy, BuiltinParams, BuiltinSegmenter};
use pipeline::params::Params;
use pipeline::progress::Silent;
use pipeline::run::multiview;
use pipeline::segment3d::vote;
use synth::{generate, BridgeKind, SynthParams};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let points: u64 = args.first().and_then(|s| s.parse().ok()).unwrap_or(1_000_000);
    let side: u32 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(1024);
    let mut params = Params::default();
    params.views.width = side;
    params.views.height = side;
    println!("| scan | strategy | views | min pixel acc (%) | mean pixel acc (%) | coarse mean IoU (%) | coarse mean F1 (%) | voted points (%) | s / view |");
    println!("|---|---|---|---|---|---|---|---|---|");
    let mut per_view = Vec::new();
    for (kind, seed, clutter) in [(BridgeKind::Beam, 1, false), (BridgeKind::Beam, 2, true), (BridgeKind::Beam, 3, false), (BridgeKind::Suspension, 1, false)] {
        let cloud = generate(&SynthParams { kind, seed, points, clutter, ..Default::default() }, &Silent);
        let labels = cloud.labels_from("label").unwrap();
        let mv = multiview(&cloud, &params, &Silent).unwrap();
        let seg = BuiltinSegmenter::new(&cloud, &mv.grid, voxel_features(&mv.grid, &mv.frame, false), BuiltinParams::default());
        let truth: Vec<_> = mv.views.iter().map(|v| oracle_mask(v, &labels)).collect();
        let name = format!("{kind:?} {seed}{}", if clutter { " clutter" } else { "" }).to_lowercase();
        for strategy in [PromptStrategy::InitialOnly, PromptStrategy::PreviousOnly, PromptStrategy::Fusion] {
            let t = Instant::now();
            let masks = propagate(&seg, &mv.views, &truth[0], strategy, &|| false, &mut |_| {}).unwrap();
            let per = t.elapsed().as_secs_f64() / (masks.len() - 1).max(1) as f64;
            let accs: Vec<f64> = masks.iter().zip(&truth).map(|(m, t)| pixel_accuracy(m, t).unwrap()).collect();
            if strategy == PromptStrategy::Fusion {
                per_view.push((name.clone(), accs.clone()));
            }
            // Coarse 3D: the class most of a point's views gave it (hard voting with no
            // threshold: Eq. 10 with k = 0).
            let pred = vote::decide(&vote::count(&cloud.points, &mv.views, &masks), vote::VoteRule::FixedK { k: 0 });
            let voted = pred.iter().filter(|p| p.is_some()).count();
            let mut ious = Vec::new();
            let mut f1s = Vec::new();
            for c in pipeline::labels::Label::components() {
                let (mut tp, mut fp, mut fn_) = (0u64, 0u64, 0u64);
                for (p, &l) in pred.iter().zip(&labels) {
                    let Some(p) = *p else { continue };
                    match (p == c, l == c) {
                        (true, true) => tp += 1,
                        (true, false) => fp += 1,
                        (false, true) => fn_ += 1,
                        _ => {}
                    }
                }
                if tp + fn_ == 0 {
                    continue;
                }
                let pr = tp as f64 / (tp + fp).max(1) as f64;
                let r = tp as f64 / (tp + fn_) as f64;
                ious.push(tp as f64 / (tp + fp + fn_) as f64);
                f1s.push(if pr + r > 0.0 { 2.0 * pr * r / (pr + r) } else { 0.0 });
            }
            let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
            let min = accs.iter().cloned().fold(1.0, f64::min);
            println!(
                "| {name} | {strategy:?} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.1} | {per:.3} |",
                masks.len(),
                min * 100.0,
                mean(&accs) * 100.0,
                mean(&ious) * 100.0,
                mean(&f1s) * 100.0,
                voted as f64 / cloud.len() as f64 * 100.0
            );
        }
    }
    println!("\nper-view pixel accuracy (%), fusion strategy:");
    for (name, accs) in per_view {
        println!("- {name}: {}", accs.iter().map(|a| format!("{:.1}", a * 100.0)).collect::<Vec<_>>().join(", "));
    }
}

//! The paper's viewpoint study (Fig. 9, Fig. 10, Table 8) on synthetic scans: for all
//! candidates, random selection (same count as ours), uniform (every other) and ours:
//! coverage of the union of visible points, the share of component vs other points among
//! them, and the mean and variance of the overlap (IoU of visible sets) between adjacent
//! selected views.
//!
//! `cargo bench -p bridgeseg-pipeline --bench views_study -- [points] [--candidates]`

use pipeline::geometry::Rng;
use pipeline::labels::{Label, OTHER};
use pipeline::params::Params;
use pipeline::progress::Silent;
use pipeline::run::multiview;
use synth::{generate, BridgeKind, SynthParams};

fn overlap(a: &[u32], b: &[u32], n: usize) -> f64 {
    let mut in_a = vec![false; n];
    for &p in a {
        in_a[p as usize] = true;
    }
    let inter = b.iter().filter(|&&p| in_a[p as usize]).count();
    let uni = a.len() + b.len() - inter;
    if uni == 0 {
        0.0
    } else {
        inter as f64 / uni as f64
    }
}

struct Row {
    coverage: f64,
    component_share: f64,
    overlap_mean: f64,
    overlap_var: f64,
    count: usize,
}

fn study(visible: &[Vec<u32>], sets: &[usize], labels: &[Label]) -> Row {
    let n = labels.len();
    let mut seen = vec![false; n];
    for &s in sets {
        for &p in &visible[s] {
            seen[p as usize] = true;
        }
    }
    let covered = seen.iter().filter(|&&s| s).count();
    let comp = seen.iter().zip(labels).filter(|(&s, &l)| s && l != OTHER).count();
    let ov: Vec<f64> = (0..sets.len()).map(|i| overlap(&visible[sets[i]], &visible[sets[(i + 1) % sets.len()]], n)).collect();
    let m = ov.iter().sum::<f64>() / ov.len().max(1) as f64;
    let v = ov.iter().map(|x| (x - m).powi(2)).sum::<f64>() / ov.len().max(1) as f64;
    Row { coverage: covered as f64 / n as f64, component_share: comp as f64 / covered.max(1) as f64, overlap_mean: m, overlap_var: v, count: sets.len() }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let points: u64 = args.iter().find_map(|a| a.parse().ok()).unwrap_or(400_000);
    let per_candidate = args.iter().any(|a| a == "--candidates");
    if args.iter().any(|a| a == "--rate-sampling") {
        // How far the subsampled visibility rate is from the rate over all visible points.
        for (kind, seed) in [(BridgeKind::Beam, 1), (BridgeKind::Beam, 2), (BridgeKind::Suspension, 1)] {
            let cloud = generate(&SynthParams { kind, seed, points, ..Default::default() }, &Silent);
            let full = multiview(
                &cloud,
                &Params { views: pipeline::views::ViewParams { rate_sample_points: 0, ..Default::default() }, ..Default::default() },
                &Silent,
            )
            .unwrap();
            let sampled = multiview(
                &cloud,
                &Params { views: pipeline::views::ViewParams { rate_sample_points: 300_000, ..Default::default() }, ..Default::default() },
                &Silent,
            )
            .unwrap();
            let d = full.candidates.iter().zip(&sampled.candidates).map(|(a, b)| (a.rate - b.rate).abs()).fold(0.0, f64::max);
            println!("{kind:?} seed {seed}: {points} points, max |rate(all) - rate(sampled)| = {d:.4}; views {} vs {}", full.views.len(), sampled.views.len());
        }
        return;
    }
    let params = Params::default();
    println!("| scan | selection | views | coverage (%) | component share (%) | overlap mean (%) | overlap variance (x1e-3) |");
    println!("|---|---|---|---|---|---|---|");
    let scans = [
        (BridgeKind::Beam, 1, false),
        (BridgeKind::Beam, 2, true),
        (BridgeKind::Beam, 3, false),
        (BridgeKind::Suspension, 1, false),
        (BridgeKind::Suspension, 2, true),
    ];
    for (kind, seed, clutter) in scans {
        let cloud = generate(&SynthParams { kind, seed, points, clutter, ..Default::default() }, &Silent);
        let labels = cloud.labels_from("label").unwrap();
        let mv = multiview(&cloud, &params, &Silent).unwrap();
        let n = mv.candidates.len();
        let all: Vec<usize> = (0..n).collect();
        let ours: Vec<usize> = {
            let mut o = mv.selection.order.clone();
            o.sort_by_key(|&i| mv.candidates[i].k);
            o
        };
        let uniform: Vec<usize> = (0..n).step_by(2).collect();
        let mut rng = Rng::new(seed);
        let mut pool = all.clone();
        let mut random = Vec::new();
        while random.len() < ours.len() {
            let i = rng.int(0, pool.len() as i64 - 1) as usize;
            random.push(pool.remove(i));
        }
        random.sort();
        let name = format!("{kind:?} seed {seed}{}", if clutter { " clutter" } else { "" }).to_lowercase();
        let visible: Vec<Vec<u32>> = mv.visible.iter().map(|v| pipeline::views::visibility::visible_points(&mv.grid, v)).collect();
        for (sel, set) in [("all", &all), ("random", &random), ("uniform", &uniform), ("ours", &ours)] {
            let r = study(&visible, set, &labels);
            println!(
                "| {name} | {sel} | {} | {:.2} | {:.2} | {:.2} | {:.2} |",
                r.count,
                r.coverage * 100.0,
                r.component_share * 100.0,
                r.overlap_mean * 100.0,
                r.overlap_var * 1e3
            );
        }
        if per_candidate {
            for (c, vis) in mv.candidates.iter().zip(&visible) {
                let comp = vis.iter().filter(|&&p| labels[p as usize] != OTHER).count();
                let classes: Vec<usize> = Label::components().map(|k| vis.iter().filter(|&&p| labels[p as usize] == k).count()).collect();
                println!(
                    "  cand {:2} az {:5.1} rate {:.3} visible {:7} component {:.3} per-class {:?} {}",
                    c.index,
                    c.azimuth_deg,
                    c.rate,
                    vis.len(),
                    comp as f64 / vis.len().max(1) as f64,
                    classes,
                    if c.selected { "selected" } else { "" }
                );
            }
        }
    }
}

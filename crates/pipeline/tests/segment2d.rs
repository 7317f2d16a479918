//! The builtin segmenter with cross-view self-prompt fusion on a synthetic beam scan, from
//! the oracle prompt of view 0: every selected view must be labelled well above what a
//! broken segmenter reaches (one label everywhere scores ~0.8 pixel accuracy but 0.2 mean
//! class recall, so both are asserted).

use pipeline::infer::builtin::features::voxel_features;
use pipeline::infer::fusion::{propagate, PromptStrategy};
use pipeline::infer::{oracle_mask, pixel_accuracy, BuiltinParams, BuiltinSegmenter, Segmenter};
use pipeline::labels::{Label, UNANNOTATED};
use pipeline::params::Params;
use pipeline::progress::Silent;
use pipeline::run::multiview;
use synth::{generate, SynthParams};

/// A 200 000-point beam scan (seed 11), its true labels and its views at 512 x 384.
fn beam_and_views() -> (pipeline::cloud::PointCloud, Vec<Label>, pipeline::run::Multiview) {
    let cloud = generate(&SynthParams { points: 200_000, seed: 11, ..Default::default() }, &Silent);
    let labels = cloud.labels_from("label").unwrap();
    let mut params = Params::default();
    params.views.width = 512;
    params.views.height = 384;
    let mv = multiview(&cloud, &params, &Silent).unwrap();
    (cloud, labels, mv)
}

#[test]
fn builtin_with_fusion_labels_every_view_from_one_annotated_view() {
    let (cloud, labels, mv) = beam_and_views();
    let feats = voxel_features(&mv.grid, &mv.frame, false);
    let seg = BuiltinSegmenter::new(&cloud, &mv.grid, feats, BuiltinParams::default());
    let truth: Vec<_> = mv.views.iter().map(|v| oracle_mask(v, &labels)).collect();
    let masks = propagate(&seg, &mv.views, &truth[0], PromptStrategy::Fusion, &|| false, &mut |_| {}).unwrap();
    assert_eq!(masks.len(), mv.views.len());
    let mut worst = 1.0f64;
    for (i, (m, t)) in masks.iter().zip(&truth).enumerate() {
        let acc = pixel_accuracy(m, t).unwrap();
        // Mean recall over the classes present: a segmenter that predicts one label scores
        // 1 / classes (0.2 here) however large that class is.
        let mut hit = [0u64; 256];
        let mut tot = [0u64; 256];
        for (&p, &c) in m.data.iter().zip(&t.data) {
            if c != UNANNOTATED {
                tot[c.index()] += 1;
                hit[c.index()] += (p == c) as u64;
            }
        }
        let present: Vec<usize> = (0..255).filter(|&c| tot[c] > 0).collect();
        let balanced = present.iter().map(|&c| hit[c] as f64 / tot[c] as f64).sum::<f64>() / present.len() as f64;
        eprintln!("view {i}: pixel accuracy {acc:.4}, mean class recall {balanced:.4} over {} classes", present.len());
        worst = worst.min(acc);
        assert!(balanced >= 0.7, "view {i}: mean class recall {balanced:.3}");
    }
    assert!(worst >= 0.9, "worst view pixel accuracy {worst:.3}");
    assert_eq!(seg.name(), "builtin");

    // The same forest labels points directly, without a view (for points no view sees): the
    // points view 0 does not show, scored by mean class recall.
    let shown: std::collections::HashSet<i32> = mv.views[0].index.iter().copied().collect();
    let hidden: Vec<u32> = (0..cloud.len() as u32).filter(|i| !shown.contains(&(*i as i32))).step_by(7).collect();
    let prompt = [pipeline::infer::Prompt { view: &mv.views[0], mask: &truth[0], annotated: true }];
    let got = seg.classify_points(&prompt, &hidden).unwrap().expect("builtin classifies points");
    let (mut hit, mut tot) = ([0u64; 9], [0u64; 9]);
    for (&i, &g) in hidden.iter().zip(&got) {
        let c = labels[i as usize].index();
        tot[c] += 1;
        hit[c] += (g.index() == c) as u64;
    }
    let present: Vec<usize> = (0..9).filter(|&c| tot[c] > 100).collect();
    let recall = present.iter().map(|&c| hit[c] as f64 / tot[c] as f64).sum::<f64>() / present.len() as f64;
    assert!(recall >= 0.7, "points without a view: mean class recall {recall:.3} over {present:?}");
}

#[test]
fn builtin_refuses_prompts_without_annotation_or_of_the_wrong_size() {
    let cloud = generate(&SynthParams { points: 30_000, seed: 2, ..Default::default() }, &Silent);
    let mut params = Params::default();
    params.views.width = 256;
    params.views.height = 192;
    let mv = multiview(&cloud, &params, &Silent).unwrap();
    let seg = BuiltinSegmenter::new(&cloud, &mv.grid, voxel_features(&mv.grid, &mv.frame, false), BuiltinParams::default());
    let empty = pipeline::infer::Mask::empty(256, 192);
    let e = seg.segment(&mv.views[1], &[pipeline::infer::Prompt { view: &mv.views[0], mask: &empty, annotated: true }]).unwrap_err();
    assert!(e.to_string().contains("no annotated pixel"), "{e}");
    let small = pipeline::infer::Mask::empty(10, 10);
    let e = seg.segment(&mv.views[1], &[pipeline::infer::Prompt { view: &mv.views[0], mask: &small, annotated: true }]).unwrap_err();
    assert!(e.to_string().contains("10x10"), "{e}");
}

#[test]
fn a_class_clicked_on_a_few_pixels_is_repeated_until_it_counts() {
    // View 0's oracle mask with the piers cut to their first 26 annotated pixels (two dots'
    // worth): without oversampling the forest's leaves hold 26 pier samples against 4000 of
    // each other class; with `oversample_to` the piers weigh as 1000.
    let (cloud, labels, mv) = beam_and_views();
    let truth = oracle_mask(&mv.views[0], &labels);
    let pier = pipeline::labels::PIER;
    let mut sparse = truth.clone();
    let mut kept = 0;
    for v in sparse.data.iter_mut() {
        if *v == pier {
            kept += 1;
            if kept > 26 {
                *v = UNANNOTATED;
            }
        }
    }
    assert!(kept > 200, "the view shows piers: {kept} pixels");
    let recall = |oversample_to: usize| {
        let seg =
            BuiltinSegmenter::new(&cloud, &mv.grid, voxel_features(&mv.grid, &mv.frame, false), BuiltinParams { oversample_to, ..BuiltinParams::default() });
        let out = seg.segment(&mv.views[0], &[pipeline::infer::Prompt { view: &mv.views[0], mask: &sparse, annotated: true }]).unwrap();
        let (hit, tot) = out.data.iter().zip(&truth.data).filter(|(_, &t)| t == pier).fold((0, 0), |(h, n), (&p, _)| (h + (p == pier) as usize, n + 1));
        hit as f64 / tot as f64
    };
    let (without, with) = (recall(0), recall(1000));
    eprintln!("pier recall on view 0: {without:.3} without oversampling, {with:.3} with");
    assert!(with > without + 0.05, "pier recall {without:.3} -> {with:.3}");
}

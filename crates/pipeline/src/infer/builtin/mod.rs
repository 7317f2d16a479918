//! The builtin segmenter: learns from its prompts at inference time and has nothing
//! bridge-specific in it: it segments whatever classes the prompts annotate. Per pixel it
//! uses the front-most point's geometric features ([`features`]: normal orientation,
//! linearity / planarity / scattering at two radii, height above the local ground, position
//! in the bridge frame) and, when the scan has colour, the pixel colour. It fits an
//! extremely-randomised forest on the annotated prompt pixels (class-balanced subsample),
//! classifies the target's pixels, then smooths the labels with an edge-aware majority
//! filter that only mixes pixels of the same surface (similar depth and normal).

pub mod features;

use rayon::prelude::*;

use crate::cloud::PointCloud;
use crate::geometry::spatial::voxel::VoxelGrid;
use crate::geometry::Rng;
use crate::infer::{Mask, Prompt, SegmentError, Segmenter};
use crate::labels::{Label, UNANNOTATED};
use crate::views::render::View;
use features::{VoxelFeatures, N_FEATURES, N_GEOM};

/// Parameters of the builtin segmenter.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BuiltinParams {
    /// Trees in the forest.
    pub trees: usize,
    /// Maximum tree depth.
    pub max_depth: usize,
    /// Fewest samples in a leaf.
    pub min_leaf: usize,
    /// Training pixels kept per class (class-balanced subsample of the prompt pixels).
    pub samples_per_class: usize,
    /// An annotated class with fewer training pixels than this has them repeated up to it
    /// (0: off), so that a pier clicked with two dots of 13 pixels is not outweighed 150 to 1
    /// by the deck's `samples_per_class` in every leaf. Predicted masks are not repeated.
    /// Off by default; 1000 is for sparse prompts (clicks). Measured (docs/quality.md): with
    /// clicks, tuning beams 87.02 -> 87.66 and suspension 87.65 -> 89.45, report beams 82.76 ->
    /// 83.93 and suspension 86.31 -> 87.37; with a full mask, tuning beams 97.62 -> 97.49 and
    /// suspension 91.12 -> 91.55, but report beams 92.64 -> 90.17 (a full mask's small
    /// classes are small in the view, and repeating them biases the forest towards them).
    pub oversample_to: usize,
    /// Training share of prompts after the first (predicted masks) relative to the first (the
    /// annotation): their pixels per class are capped at `samples_per_class * secondary_weight`.
    /// The previous view's prediction carries the chain's label spread (its smoothed labels
    /// reach parts of a member the annotation did not show) and its errors, which compound
    /// around the ring; with the annotation alone (`fusion = "initial_only"`) a class the
    /// prompt view shows in a few hundred pixels is lost elsewhere (tuning beam 5: pier 39 %).
    /// 0.1 since 2026-12-17, chosen on the tuning set from 0.05 / 0.1 / 0.15 / 0.25 (the old
    /// default); docs/quality.md, "2026-12-17 (seventh)".
    pub secondary_weight: f32,
    /// ... and, per class, at most this share of the pixels the annotations give that class
    /// (`None`: no such cap). `secondary_weight` alone caps every class at the same count, so
    /// a class the annotation shows in a few hundred pixels (a pier cap, or any class of a
    /// prompt of clicks) trained on as many predicted pixels as annotated ones, and a
    /// prediction's error on it compounded around the ring: on tuning beam 43 with clicks the
    /// abutment's face, predicted pier cap in 54 pixels of view 1, was pier cap in 1 803 of
    /// view 5 and 3 803 of view 13, and the caps fell to 27 %. Half: the chain still carries a
    /// small class to the parts of it the annotation did not show, at half the annotation's
    /// weight. Chosen on the tuning set from 0.25 / 0.5 / 0.75 / 1 (docs/quality.md,
    /// "2026-12-18 (seventh)").
    pub secondary_class_share: Option<f32>,
    /// Random features tried per split.
    pub features_per_split: usize,
    /// Edge-aware majority filter: window radius in pixels (0: off).
    pub smooth_radius: usize,
    /// Neighbours must be within this relative depth difference to vote.
    pub smooth_depth_rel: f32,
    /// ... and have normals with a dot product above this.
    pub smooth_normal_dot: f32,
    /// Seed of the forest.
    pub seed: u64,
    /// Use the column-context features ([`features`]) besides the local ones.
    pub column_features: bool,
}

impl BuiltinParams {
    /// Check ranges; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        use crate::checks::{check_count, check_range};
        let b = self;
        check_count("builtin.trees", b.trees, 1, 256)?;
        check_count("builtin.max_depth", b.max_depth, 1, 32)?;
        check_count("builtin.min_leaf", b.min_leaf, 1, 100_000)?;
        check_count("builtin.samples_per_class", b.samples_per_class, 1, 100_000)?;
        check_range("builtin.secondary_weight", b.secondary_weight, 0.0, 10.0)?;
        if let Some(share) = b.secondary_class_share {
            check_range("builtin.secondary_class_share", share, 0.0, 100.0)?;
        }
        check_count("builtin.oversample_to", b.oversample_to, 0, 100_000)?;
        // More random features than the segmenter has would only repeat the same ones.
        check_count("builtin.features_per_split", b.features_per_split, 1, N_FEATURES + 3)?;
        check_count("builtin.smooth_radius", b.smooth_radius, 0, 16)?;
        check_range("builtin.smooth_depth_rel", b.smooth_depth_rel, 0.0, 10.0)?;
        check_range("builtin.smooth_normal_dot", b.smooth_normal_dot, -1.0, 1.0)?;
        Ok(())
    }
}

impl Default for BuiltinParams {
    fn default() -> Self {
        BuiltinParams {
            trees: 16,
            max_depth: 16,
            min_leaf: 2,
            samples_per_class: 4000,
            oversample_to: 0,
            secondary_weight: 0.1,
            secondary_class_share: Some(0.5),
            features_per_split: 5,
            smooth_radius: 2,
            smooth_depth_rel: 0.02,
            smooth_normal_dot: 0.8,
            seed: 7,
            column_features: false,
        }
    }
}

/// Training samples: features (row-major, `n_features` per sample), the class index of each
/// sample into `classes`, and the classes (ids) the prompts annotate.
struct TrainingSet {
    x: Vec<f32>,
    y: Vec<u8>,
    classes: Vec<Label>,
}

/// In the per-pixel (class index, confidence) table: the pixel has no point.
const NO_POINT: u8 = u8::MAX;

/// The builtin segmenter for one cloud (it holds the cloud's per-voxel features).
pub struct BuiltinSegmenter {
    point_voxel: Vec<u32>,
    /// The cloud's points (local frame): the smoothing's per-pixel normals are computed from
    /// them ([`View::normals`]) when a view is segmented.
    points: Vec<crate::geometry::Vec3>,
    features: VoxelFeatures,
    color: Option<Vec<[u8; 3]>>,
    params: BuiltinParams,
}

impl BuiltinSegmenter {
    /// Prepare for `cloud` voxelised as `grid`, with features computed for it.
    pub fn new(cloud: &PointCloud, grid: &VoxelGrid, features: VoxelFeatures, params: BuiltinParams) -> Self {
        BuiltinSegmenter { point_voxel: grid.point_voxel.clone(), points: cloud.points.clone(), features, color: cloud.color.clone(), params }
    }

    /// Prepare for `cloud` voxelised as `grid` in the bridge frame `frame`: computes the
    /// features (the column context when `column_features`).
    pub fn prepare(cloud: &PointCloud, grid: &VoxelGrid, frame: &crate::views::BridgeFrame, params: BuiltinParams) -> Self {
        let features = features::voxel_features(grid, frame, params.column_features);
        Self::new(cloud, grid, features, params)
    }

    /// The training set of `prompts` (annotated pixels with a point, class-balanced, see the
    /// budget rule below).
    fn training_set(&self, prompts: &[Prompt<'_>]) -> Result<TrainingSet, SegmentError> {
        let nf = self.n_features();
        // Training set: annotated prompt pixels that have a point, class-balanced.
        // Annotated prompt pixels with a point, per prompt and class.
        let mut lists: Vec<Vec<Vec<usize>>> = Vec::with_capacity(prompts.len());
        for pr in prompts {
            if pr.mask.width != pr.view.width || pr.mask.height != pr.view.height {
                return Err(SegmentError::SizeMismatch { mask_w: pr.mask.width, mask_h: pr.mask.height, view_w: pr.view.width, view_h: pr.view.height });
            }
            let mut by_class: Vec<Vec<usize>> = vec![Vec::new(); 256];
            for (px, &c) in pr.mask.data.iter().enumerate() {
                if c != UNANNOTATED && pr.view.index[px] >= 0 {
                    by_class[c.index()].push(px);
                }
            }
            lists.push(by_class);
        }
        let classes: Vec<Label> = (0..255u8).map(Label::from_id).filter(|&c| lists.iter().any(|l| !l[c.index()].is_empty())).collect();
        if classes.is_empty() {
            return Err(SegmentError::NoAnnotation);
        }
        let mut rng = Rng::derive(self.params.seed, 0x5EED);
        let mut x = Vec::new();
        let mut y = Vec::new();
        let mut f = vec![0f32; nf];
        for (ci, &c) in classes.iter().enumerate() {
            let sizes: Vec<(usize, bool)> = lists.iter().zip(prompts).map(|(l, pr)| (l[c.index()].len(), pr.annotated)).collect();
            for (pi, (take, n_out)) in class_samples(&sizes, &self.params).into_iter().enumerate() {
                let list = &lists[pi][c.index()];
                if list.is_empty() {
                    continue;
                }
                // Deterministic stride subsample with a random phase.
                let stride = list.len() as f64 / take as f64;
                let phase = rng.f64() * stride;
                for k in 0..n_out {
                    let px = list[((phase + (k % take) as f64 * stride) as usize).min(list.len() - 1)];
                    self.pixel_features(prompts[pi].view.index[px] as usize, &mut f);
                    x.extend_from_slice(&f);
                    y.push(ci as u8);
                }
            }
        }
        Ok(TrainingSet { x, y, classes })
    }

    /// Geometric features used: the local ones, plus the column context when enabled.
    fn n_geom(&self) -> usize {
        if self.params.column_features {
            N_FEATURES
        } else {
            N_GEOM
        }
    }

    fn n_features(&self) -> usize {
        self.n_geom() + if self.color.is_some() { 3 } else { 0 }
    }

    fn pixel_features(&self, point: usize, out: &mut [f32]) {
        let g = self.n_geom();
        out[..g].copy_from_slice(&self.features.of(self.point_voxel[point] as usize)[..g]);
        if let Some(c) = &self.color {
            let c = c[point];
            for k in 0..3 {
                out[g + k] = c[k] as f32 / 255.0;
            }
        }
    }
}

/// How many training samples one class takes from each prompt, and how many it emits (with
/// repetition), given per prompt the class's pixel count and whether the prompt is an
/// annotation (`sizes`). Annotations get `samples_per_class` each; predicted masks get
/// `samples_per_class * secondary_weight` and at most `secondary_class_share` of what the
/// annotations give the class, so their errors do not compound around the ring. A prompt that
/// has the class gives at least one sample.
fn class_samples(sizes: &[(usize, bool)], p: &BuiltinParams) -> Vec<(usize, usize)> {
    let annotated: usize = sizes.iter().filter(|s| s.1).map(|&(n, _)| n.min(p.samples_per_class.max(1))).sum();
    sizes
        .iter()
        .map(|&(n, is_annotation)| {
            let budget = if is_annotation {
                p.samples_per_class
            } else {
                let b = (p.samples_per_class as f32 * p.secondary_weight) as usize;
                p.secondary_class_share.map_or(b, |share| b.min((share * annotated as f32) as usize))
            };
            let take = n.min(budget.max(1));
            // A sparsely annotated class is repeated (annotations only; see oversample_to).
            let n_out = if is_annotation { take.max(p.oversample_to.min(budget)) } else { take };
            (take, n_out)
        })
        .collect()
}

/// One node of a tree: inner (feature, threshold, children) or leaf (class distribution).
#[derive(Clone, Debug)]
enum Node {
    Split { feature: u16, threshold: f32, left: u32, right: u32 },
    Leaf { probs: Vec<f32> },
}

/// A fitted forest, flattened for prediction: every tree's nodes in one array, in the
/// preorder [`grow`] makes (an inner node's left child is the node after it), 12 bytes a
/// node, and every leaf's class distribution in one array.
struct Forest {
    nodes: Vec<FlatNode>,
    /// The first node of each tree.
    roots: Vec<u32>,
    /// Leaf distributions, `n_classes` each.
    leaf_probs: Vec<f32>,
    n_classes: usize,
}

/// In [`FlatNode::feature`]: the node is a leaf.
const LEAF_NODE: u32 = u32::MAX;

/// One node of [`Forest`]: inner (`feature`, `threshold`, `next` = the right child; the left
/// child is the next node) or leaf (`feature` = [`LEAF_NODE`], `next` = the offset of its
/// distribution in `leaf_probs`).
#[derive(Clone, Copy, Debug)]
struct FlatNode {
    threshold: f32,
    feature: u32,
    next: u32,
}

/// Samples classified together, tree by tree ([`Forest::predict_block`]): a block's
/// features and sums stay in L1 while one tree's nodes (up to a few hundred kB) stay in L2.
/// Walking all 16 trees for one sample before the next (about 5 MB of nodes) missed the
/// cache on most steps and was most of the 2D inference time.
const PREDICT_BLOCK: usize = 256;

fn gini(counts: &[u32], n: u32) -> f32 {
    if n == 0 {
        return 0.0;
    }
    let n = n as f32;
    1.0 - counts.iter().map(|&c| (c as f32 / n).powi(2)).sum::<f32>()
}

/// The training data of one forest.
struct Train<'a> {
    x: &'a [f32],
    nf: usize,
    y: &'a [u8],
    n_classes: usize,
    p: &'a BuiltinParams,
}

/// Working buffers of [`grow`], sized to the training set and reused by every node: a node
/// gathers its samples' classes once and each tried feature's values once into contiguous
/// arrays (the earlier walk through `x` by sample index, twice per feature, was most of
/// the fitting time).
struct GrowScratch {
    vals: Vec<f32>,
    ys: Vec<u8>,
    left: Vec<u32>,
    right: Vec<u32>,
}

fn grow(t: &Train<'_>, idx: &mut [u32], depth: usize, rng: &mut Rng, nodes: &mut Vec<Node>, s: &mut GrowScratch) -> u32 {
    let (x, nf, y, p, n_classes) = (t.x, t.nf, t.y, t.p, t.n_classes);
    let me = nodes.len() as u32;
    let m = idx.len();
    let mut counts = vec![0u32; n_classes];
    for (yj, &i) in s.ys[..m].iter_mut().zip(idx.iter()) {
        *yj = y[i as usize];
        counts[*yj as usize] += 1;
    }
    let n = m as u32;
    let pure = counts.iter().filter(|&&c| c > 0).count() <= 1;
    let leaf = |counts: &[u32]| Node::Leaf { probs: counts.iter().map(|&c| c as f32 / n.max(1) as f32).collect() };
    if pure || depth >= p.max_depth || m < 2 * p.min_leaf.max(1) {
        nodes.push(leaf(&counts));
        return me;
    }
    nodes.push(Node::Leaf { probs: Vec::new() }); // placeholder
    let parent = gini(&counts, n);
    let mut best: Option<(f32, u16, f32)> = None;
    for _ in 0..p.features_per_split.max(1) {
        let f = rng.int(0, nf as i64 - 1) as usize;
        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for (v, &i) in s.vals[..m].iter_mut().zip(idx.iter()) {
            *v = x[i as usize * nf + f];
            lo = lo.min(*v);
            hi = hi.max(*v);
        }
        if hi - lo <= 1e-9 {
            continue;
        }
        let t = (lo as f64 + rng.f64() * (hi - lo) as f64) as f32;
        s.left[..n_classes].fill(0);
        for (&v, &yj) in s.vals[..m].iter().zip(&s.ys[..m]) {
            s.left[yj as usize] += (v < t) as u32;
        }
        let lc = &s.left[..n_classes];
        let ln: u32 = lc.iter().sum();
        let rn = n - ln;
        if (ln as usize) < p.min_leaf || (rn as usize) < p.min_leaf {
            continue;
        }
        for ((r, &a), &b) in s.right[..n_classes].iter_mut().zip(&counts).zip(lc) {
            *r = a - b;
        }
        let gain = parent - (ln as f32 * gini(lc, ln) + rn as f32 * gini(&s.right[..n_classes], rn)) / n as f32;
        if best.is_none_or(|b| gain > b.0) {
            best = Some((gain, f as u16, t));
        }
    }
    let Some((_, feature, threshold)) = best else {
        nodes[me as usize] = leaf(&counts);
        return me;
    };
    // Partition idx in place.
    let mut k = 0;
    for j in 0..idx.len() {
        if x[idx[j] as usize * nf + feature as usize] < threshold {
            idx.swap(j, k);
            k += 1;
        }
    }
    let (l, r) = idx.split_at_mut(k);
    let left = grow(t, l, depth + 1, rng, nodes, s);
    let right = grow(t, r, depth + 1, rng, nodes, s);
    nodes[me as usize] = Node::Split { feature, threshold, left, right };
    me
}

/// The trees of the forest on `x` (`nf` features a sample) and `y`, as [`grow`] lays them out.
fn grow_trees(x: &[f32], nf: usize, y: &[u8], n_classes: usize, p: &BuiltinParams) -> Vec<Vec<Node>> {
    (0..p.trees)
        .into_par_iter()
        .map(|t| {
            let mut rng = Rng::derive(p.seed, t as u64);
            // Bootstrap-free extra trees: every tree sees every sample.
            let mut idx: Vec<u32> = (0..y.len() as u32).collect();
            let mut nodes = Vec::new();
            let mut scratch = GrowScratch { vals: vec![0.0; y.len()], ys: vec![0; y.len()], left: vec![0; n_classes], right: vec![0; n_classes] };
            grow(&Train { x, nf, y, n_classes, p }, &mut idx, 0, &mut rng, &mut nodes, &mut scratch);
            nodes
        })
        .collect()
}

impl Forest {
    fn fit(x: &[f32], nf: usize, y: &[u8], n_classes: usize, p: &BuiltinParams) -> Forest {
        Forest::flatten(grow_trees(x, nf, y, n_classes, p), n_classes)
    }

    fn flatten(trees: Vec<Vec<Node>>, n_classes: usize) -> Forest {
        let mut f = Forest { nodes: Vec::new(), roots: Vec::with_capacity(trees.len()), leaf_probs: Vec::new(), n_classes };
        for t in trees {
            let base = f.nodes.len() as u32;
            f.roots.push(base);
            for (i, n) in t.into_iter().enumerate() {
                f.nodes.push(match n {
                    Node::Split { feature, threshold, left, right } => {
                        debug_assert_eq!(left as usize, i + 1, "grow lays trees out in preorder");
                        FlatNode { threshold, feature: feature as u32, next: base + right }
                    }
                    Node::Leaf { probs } => {
                        let at = f.leaf_probs.len() as u32;
                        debug_assert_eq!(probs.len(), n_classes);
                        f.leaf_probs.extend(probs);
                        FlatNode { threshold: 0.0, feature: LEAF_NODE, next: at }
                    }
                });
            }
        }
        f
    }

    /// Class sums of the samples `x` (`nf` features each) into `probs` (`n_classes` each):
    /// for each sample, the leaf distributions of the trees in tree order (so the sums are
    /// the same floats a sample-by-sample walk gives), tree by tree over the block.
    fn predict_block(&self, x: &[f32], nf: usize, probs: &mut [f32]) {
        let nc = self.n_classes;
        probs.iter_mut().for_each(|p| *p = 0.0);
        for &root in &self.roots {
            for (f, pr) in x.chunks_exact(nf).zip(probs.chunks_exact_mut(nc)) {
                let mut n = root as usize;
                loop {
                    let node = self.nodes[n];
                    if node.feature == LEAF_NODE {
                        let lp = &self.leaf_probs[node.next as usize..node.next as usize + nc];
                        for (a, b) in pr.iter_mut().zip(lp) {
                            *a += b;
                        }
                        break;
                    }
                    n = if f[node.feature as usize] < node.threshold { n + 1 } else { node.next as usize };
                }
            }
        }
    }

    /// Index and value of the largest sum (the first on ties).
    fn best(probs: &[f32]) -> (usize, f32) {
        probs.iter().enumerate().fold((0, f32::NEG_INFINITY), |a, (k, &v)| if v > a.1 { (k, v) } else { a })
    }
}

impl Segmenter for BuiltinSegmenter {
    fn name(&self) -> &str {
        "builtin"
    }

    /// The forest of [`Segmenter::segment`], trained on `prompts`, applied to the points'
    /// own features (their voxel's geometry and their colour), without any view.
    fn classify_points(&self, prompts: &[Prompt<'_>], points: &[u32]) -> Result<Option<Vec<Label>>, SegmentError> {
        let nf = self.n_features();
        let TrainingSet { x, y, classes } = self.training_set(prompts)?;
        if classes.len() == 1 {
            return Ok(Some(vec![classes[0]; points.len()]));
        }
        let forest = Forest::fit(&x, nf, &y, classes.len(), &self.params);
        let nc = classes.len();
        let out = points
            .par_chunks(PREDICT_BLOCK)
            .with_min_len(4)
            .map_init(
                || (vec![0f32; PREDICT_BLOCK * nf], vec![0f32; PREDICT_BLOCK * nc]),
                |(f, pr), block| {
                    for (k, &i) in block.iter().enumerate() {
                        self.pixel_features(i as usize, &mut f[k * nf..(k + 1) * nf]);
                    }
                    forest.predict_block(&f[..block.len() * nf], nf, &mut pr[..block.len() * nc]);
                    pr[..block.len() * nc].chunks_exact(nc).map(|p| classes[Forest::best(p).0]).collect::<Vec<_>>()
                },
            )
            .flatten_iter()
            .collect();
        Ok(Some(out))
    }

    fn segment(&self, target: &View, prompts: &[Prompt<'_>]) -> Result<Mask, SegmentError> {
        let nf = self.n_features();
        let TrainingSet { x, y, classes } = self.training_set(prompts)?;
        let n_classes = classes.len();
        let mut out = Mask::empty(target.width, target.height);
        if n_classes == 1 {
            for (o, &i) in out.data.iter_mut().zip(&target.index) {
                if i >= 0 {
                    *o = classes[0];
                }
            }
            return Ok(out);
        }
        let forest = Forest::fit(&x, nf, &y, n_classes, &self.params);
        // Classify pixels with a point.
        let w = target.width as usize;
        let probs: Vec<(u8, f32)> = target
            .index
            .par_chunks(PREDICT_BLOCK)
            .with_min_len(8)
            .map_init(
                || (vec![0f32; PREDICT_BLOCK * nf], vec![0f32; PREDICT_BLOCK * n_classes]),
                |(f, pr), block| {
                    // The block's pixels with a point, classified together.
                    let mut m = 0;
                    for &i in block {
                        if i >= 0 {
                            self.pixel_features(i as usize, &mut f[m * nf..(m + 1) * nf]);
                            m += 1;
                        }
                    }
                    forest.predict_block(&f[..m * nf], nf, &mut pr[..m * n_classes]);
                    let mut sums = pr[..m * n_classes].chunks_exact(n_classes);
                    block
                        .iter()
                        .map(|&i| {
                            if i < 0 {
                                return (NO_POINT, 0.0);
                            }
                            let (best, conf) = Forest::best(sums.next().expect("one sum per pixel with a point"));
                            (best as u8, conf)
                        })
                        .collect::<Vec<_>>()
                },
            )
            .flatten_iter()
            .collect();
        // Edge-aware majority: neighbours on the same surface vote, weighted by confidence.
        let r = self.params.smooth_radius as i64;
        let h = target.height as usize;
        let normal = if r == 0 { Vec::new() } else { target.normals(&self.points) };
        out.data.par_iter_mut().enumerate().for_each_init(
            || vec![0f32; n_classes],
            |votes, (px, o)| {
                let (lab, _) = probs[px];
                if lab == NO_POINT {
                    return;
                }
                if r == 0 {
                    *o = classes[lab as usize];
                    return;
                }
                let (d0, n0) = (target.depth[px], normal[px]);
                votes.fill(0.0);
                let tol = self.params.smooth_depth_rel * d0;
                let check_normal = n0 != crate::geometry::Vec3::ZERO;
                for span in crate::views::render::pixel_rows(w, h, px % w, px / w, r) {
                    let cells = probs[span.clone()].iter().zip(&target.depth[span.clone()]).zip(&normal[span]);
                    for ((&(l, c), &dq), &nq) in cells {
                        if l == NO_POINT {
                            continue;
                        }
                        if (dq - d0).abs() > tol {
                            continue;
                        }
                        if check_normal && nq != crate::geometry::Vec3::ZERO && n0.dot(nq) < self.params.smooth_normal_dot {
                            continue;
                        }
                        votes[l as usize] += c;
                    }
                }
                let best = (0..n_classes).max_by(|&a, &b| votes[a].total_cmp(&votes[b]).then(b.cmp(&a))).unwrap_or(lab as usize);
                *o = classes[best];
            },
        );
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_prediction_teaches_a_small_class_at_most_half_as_much_as_the_annotation() {
        let p = BuiltinParams::default();
        // (class pixels, is an annotation): the annotation and one predicted mask.
        // A pier cap the annotation shows in 262 pixels and the prediction in 1 300: the
        // prediction gives 131, not the 400 of `secondary_weight` alone.
        assert_eq!(class_samples(&[(262, true), (1300, false)], &p), vec![(262, 262), (131, 131)]);
        let uncapped = BuiltinParams { secondary_class_share: None, ..p.clone() };
        assert_eq!(class_samples(&[(262, true), (1300, false)], &uncapped), vec![(262, 262), (400, 400)]);
        // A large class keeps the tenth of `secondary_weight`.
        assert_eq!(class_samples(&[(90_000, true), (50_000, false)], &p), vec![(4000, 4000), (400, 400)]);
        // Several annotated views add up; a prompt without the class gives nothing more than
        // the one sample every listed prompt gives (the caller skips empty lists).
        assert_eq!(class_samples(&[(100, true), (60, true), (500, false), (0, false)], &p), vec![(100, 100), (60, 60), (80, 80), (0, 0)]);
        // Repetition (`oversample_to`) is for annotations only and is not counted as annotated
        // pixels for the cap.
        let rep = BuiltinParams { oversample_to: 1000, ..p.clone() };
        assert_eq!(class_samples(&[(26, true), (300, false)], &rep), vec![(26, 1000), (13, 13)]);
    }

    /// The sums of the trees as grown, walked one sample at a time (the layout before the
    /// forest was flattened).
    fn walk(trees: &[Vec<Node>], f: &[f32], n_classes: usize) -> Vec<f32> {
        let mut probs = vec![0f32; n_classes];
        for t in trees {
            let mut n = 0usize;
            loop {
                match &t[n] {
                    Node::Split { feature, threshold, left, right } => n = if f[*feature as usize] < *threshold { *left as usize } else { *right as usize },
                    Node::Leaf { probs: lp } => {
                        probs.iter_mut().zip(lp).for_each(|(a, b)| *a += b);
                        break;
                    }
                }
            }
        }
        probs
    }

    #[test]
    fn the_flat_forest_sums_the_same_floats_as_the_trees_it_was_made_of() {
        let (nf, nc, n) = (6, 4, 3000);
        let mut rng = Rng::new(11);
        let x: Vec<f32> = (0..n * nf).map(|_| rng.f64() as f32).collect();
        // Classes that depend on the features, with some noise, so the trees are deep.
        let y: Vec<u8> = (0..n).map(|i| ((x[i * nf] * 3.0 + x[i * nf + 1] + 0.3 * rng.f64() as f32) as u8).min(nc as u8 - 1)).collect();
        let p = BuiltinParams::default();
        let trees = grow_trees(&x, nf, &y, nc, &p);
        assert!(trees.iter().all(|t| t.len() > 50), "deep trees");
        let forest = Forest::flatten(trees.clone(), nc);
        // Fresh samples, in blocks that do not divide the count evenly.
        let q: Vec<f32> = (0..1000 * nf).map(|_| rng.f64() as f32).collect();
        let mut got = vec![0f32; 1000 * nc];
        for (xs, ps) in q.chunks(PREDICT_BLOCK * nf).zip(got.chunks_mut(PREDICT_BLOCK * nc)) {
            forest.predict_block(xs, nf, ps);
        }
        for (k, f) in q.chunks(nf).enumerate() {
            assert_eq!(&got[k * nc..(k + 1) * nc], walk(&trees, f, nc).as_slice(), "sample {k}");
        }
    }
}

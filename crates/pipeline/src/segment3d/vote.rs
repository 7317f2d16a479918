//! Back-projection and hard voting (§3.4.1), and labelling of points no view saw.
//!
//! Every view's mask goes back to the points through the view's point -> pixel map (visible
//! points only, see [`crate::views::render`]). Per point, [`Votes`] counts the votes for each class
//! and the views it was visible in.
//!
//! The paper picks its voting parameter k from the ground truth (Eq. 9); a user has none, so
//! the default rule is automatic: [`VoteRule::Ratio`] — a point takes class c when c is its
//! argmax and votes(c) / visible views >= tau. Ties between classes go to the class that is
//! not `other` with the lowest id (a component beats background on a tie, deterministic
//! order among components). The paper's rule is kept as [`VoteRule::FixedK`]: a point is in
//! class c's 3D mask when votes(c) > k (Eq. 10), the argmax when several are.
//!
//! Points without a decision (visible in no view, or below tau) are labelled by
//! [`propagate`]: the majority of their k nearest decided points within a distance cap
//! (KD-tree); beyond the cap they become `other`, and the count is reported.

use rayon::prelude::*;

use crate::geometry::spatial::kdtree::KdTree;
use crate::geometry::Vec3;
use crate::infer::Mask;
use crate::labels::{Label, NUM_CLASSES, OTHER};
use crate::views::render::View;

/// How votes become a label.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case", tag = "rule")]
pub enum VoteRule {
    /// argmax class with votes / visible >= tau.
    Ratio {
        /// Minimum share of the visible views.
        tau: f32,
    },
    /// The paper's Eq. 10: votes > k.
    FixedK {
        /// Votes needed, exclusive.
        k: u16,
    },
}

impl Default for VoteRule {
    fn default() -> Self {
        VoteRule::Ratio { tau: 0.3 }
    }
}

/// Voting and propagation parameters.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VoteParams {
    /// The voting rule.
    pub rule: VoteRule,
    /// Neighbours consulted when labelling an undecided point.
    pub propagate_k: usize,
    /// Farthest a labelled neighbour may be, metres (`None`: 20 voxel lengths). Measured on a
    /// 5M-point beam scan (bench/segment), 5 voxel lengths left 280 000 points that no view
    /// sees beyond the cap, as `other` (deck recall 85 %); 20 leaves none (deck recall 99.7 %).
    pub propagate_max_dist: Option<f32>,
    /// Points no view sees: `propagate` (default: from their nearest decided neighbours, as
    /// undecided points) or `classifier` (the segmenter's own prediction from the points'
    /// features, trained on the annotated prompts, when the segmenter can: builtin yes,
    /// SegGPT no). Measured in docs/quality.md.
    pub unseen: UnseenRule,
}

/// How points no view sees are labelled.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UnseenRule {
    /// From the nearest decided neighbours ([`propagate`]).
    #[default]
    Propagate,
    /// The segmenter's prediction from the points' own features.
    Classifier,
}

impl VoteParams {
    /// The propagation cap in metres for voxel length `voxel`.
    pub fn cap(&self, voxel: f32) -> f32 {
        self.propagate_max_dist.unwrap_or(20.0 * voxel)
    }
}

impl VoteParams {
    /// Check ranges; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        use crate::checks::{check_count, check_range, MAX_LENGTH_M};
        match self.rule {
            VoteRule::Ratio { tau } if !(tau > 0.0 && tau <= 1.0) => return Err(format!("vote.rule tau must be in (0, 1], got {tau}")),
            _ => {}
        }
        check_count("vote.propagate_k", self.propagate_k, 1, 64)?;
        if let Some(d) = self.propagate_max_dist {
            check_range("vote.propagate_max_dist", d, 1e-3, MAX_LENGTH_M)?;
        }
        Ok(())
    }
}

impl Default for VoteParams {
    fn default() -> Self {
        VoteParams { rule: VoteRule::default(), propagate_k: 8, propagate_max_dist: None, unseen: UnseenRule::Propagate }
    }
}

/// Per-point vote counts.
#[derive(Clone, Debug)]
pub struct Votes {
    /// Votes per class (ids 0..NUM_CLASSES).
    pub counts: Vec<[u16; NUM_CLASSES]>,
    /// Views in which the point was visible.
    pub visible: Vec<u16>,
}

/// Count votes of `masks[i]` over `views[i]` for a cloud with local coordinates `points`
/// (the cloud the views were rendered from).
pub fn count(points: &[Vec3], views: &[View], masks: &[Mask]) -> Votes {
    let n = points.len();
    let mut counts = vec![[0u16; NUM_CLASSES]; n];
    let mut visible = vec![0u16; n];
    // By blocks of points (a multiple of 64, the bitsets' word), each block through all views.
    const BLOCK: usize = 1 << 14;
    counts.par_chunks_mut(BLOCK).zip(visible.par_chunks_mut(BLOCK)).enumerate().for_each(|(b, (counts, visible))| {
        let at = b * BLOCK;
        for (v, m) in views.iter().zip(masks) {
            for (p, px) in v.visible_pixels(points, at..at + counts.len()) {
                let p = p as usize - at;
                visible[p] = visible[p].saturating_add(1);
                let c = m.data[px as usize].index();
                if c < NUM_CLASSES {
                    counts[p][c] = counts[p][c].saturating_add(1);
                }
            }
        }
    });
    Votes { counts, visible }
}

/// The label of each point under `rule`, or None when undecided.
pub fn decide(votes: &Votes, rule: VoteRule) -> Vec<Option<Label>> {
    votes
        .counts
        .par_iter()
        .zip(&votes.visible)
        .map(|(c, &vis)| {
            // argmax; ties: a component beats other, then the lowest id.
            let mut best: Option<usize> = None;
            for k in 0..NUM_CLASSES {
                if c[k] == 0 {
                    continue;
                }
                best = match best {
                    None => Some(k),
                    Some(b) if c[k] > c[b] || (c[k] == c[b] && b == OTHER.index()) => Some(k),
                    keep => keep,
                };
            }
            let b = best?;
            let ok = match rule {
                VoteRule::Ratio { tau } => vis > 0 && c[b] as f32 / vis as f32 >= tau,
                VoteRule::FixedK { k } => c[b] > k,
            };
            ok.then_some(Label::from_id(b as u8))
        })
        .collect()
}

/// Outcome of [`propagate`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Propagation {
    /// Points that were undecided.
    pub undecided: usize,
    /// Of those, labelled from neighbours within the cap.
    pub from_neighbours: usize,
    /// Of those, set to `other` because no decided point was within the cap.
    pub beyond_cap: usize,
}

/// Label undecided points by the majority of their `k` nearest decided points within
/// `max_dist`; farther ones become `other`. Decided points keep their label.
pub fn propagate(points: &[Vec3], labels: &[Option<Label>], k: usize, max_dist: f32) -> (Vec<Label>, Propagation) {
    all_decided(labels).unwrap_or_else(|| propagate_with(points, &KdTree::build(points), labels, k, max_dist))
}

/// The labels when every point is decided (nothing to propagate).
fn all_decided(labels: &[Option<Label>]) -> Option<(Vec<Label>, Propagation)> {
    labels.iter().copied().collect::<Option<Vec<Label>>>().map(|l| (l, Propagation { undecided: 0, from_neighbours: 0, beyond_cap: 0 }))
}

/// [`propagate`] with a k-d tree over all of `points` already built (a filtered search
/// finds the same decided neighbours as a tree over the decided points; the run then hands
/// the tree on to refinement instead of building a second one).
pub fn propagate_with(points: &[Vec3], tree: &KdTree, labels: &[Option<Label>], k: usize, max_dist: f32) -> (Vec<Label>, Propagation) {
    if let Some(done) = all_decided(labels) {
        return done;
    }
    let undecided = labels.iter().filter(|l| l.is_none()).count();
    debug_assert_eq!(tree.len(), points.len(), "the tree is over every point");
    let d2max = max_dist * max_dist;
    let mut todo: Vec<u32> = (0..points.len() as u32).filter(|&i| labels[i as usize].is_none()).collect();
    crate::geometry::spatial::kdtree::spatial_order(points, &mut todo);
    let decided = |j: u32| labels[j as usize].is_some();
    let found: Vec<(Label, u8)> = todo
        .par_iter()
        .map_init(
            || (Vec::new(), None),
            |(buf, prev), &i| {
                tree.knn_chained(points[i as usize], k.max(1), d2max / 100.0, d2max, decided, prev, buf);
                let mut hist = [0u32; NUM_CLASSES];
                let mut any = false;
                for &(d2, j) in buf.iter() {
                    if d2 <= d2max {
                        hist[labels[j as usize].expect("decided").index()] += 1;
                        any = true;
                    }
                }
                if !any {
                    return (OTHER, 2);
                }
                let best = (0..NUM_CLASSES).max_by_key(|&c| (hist[c], std::cmp::Reverse(c))).expect("classes");
                (Label::from_id(best as u8), 1)
            },
        )
        .collect();
    let mut out: Vec<Label> = labels.iter().map(|l| l.unwrap_or(OTHER)).collect();
    for (&i, &(l, _)) in todo.iter().zip(&found) {
        out[i as usize] = l;
    }
    let from_neighbours = found.iter().filter(|o| o.1 == 1).count();
    let beyond_cap = found.iter().filter(|o| o.1 == 2).count();
    (out, Propagation { undecided, from_neighbours, beyond_cap })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::labels::{DECK, PARAPET, PIER};

    fn votes(rows: &[([u16; NUM_CLASSES], u16)]) -> Votes {
        Votes { counts: rows.iter().map(|r| r.0).collect(), visible: rows.iter().map(|r| r.1).collect() }
    }

    #[test]
    fn ratio_rule_fixed_k_and_ties() {
        let mut a = [0u16; NUM_CLASSES];
        a[1] = 3; // deck 3 of 4 views
        let mut b = [0u16; NUM_CLASSES];
        b[1] = 1; // deck 1 of 4
        let mut tie = [0u16; NUM_CLASSES];
        tie[0] = 2;
        tie[3] = 2; // other vs pier tie: pier
        let mut tie2 = [0u16; NUM_CLASSES];
        tie2[2] = 2;
        tie2[3] = 2; // parapet vs pier tie: the lower id
        let v = votes(&[(a, 4), (b, 4), (tie, 4), (tie2, 4), ([0; NUM_CLASSES], 0)]);
        assert_eq!(decide(&v, VoteRule::Ratio { tau: 0.5 }), vec![Some(DECK), None, Some(PIER), Some(PARAPET), None]);
        assert_eq!(decide(&v, VoteRule::FixedK { k: 0 }), vec![Some(DECK), Some(DECK), Some(PIER), Some(PARAPET), None]);
        assert_eq!(decide(&v, VoteRule::FixedK { k: 2 }), vec![Some(DECK), None, None, None, None]);
    }

    #[test]
    fn propagation_fills_from_neighbours_within_the_cap() {
        let pts: Vec<Vec3> = (0..10).map(|i| Vec3::new(i as f32, 0.0, 0.0)).chain([Vec3::new(100.0, 0.0, 0.0)]).collect();
        let (d, p) = (Some(DECK), Some(PIER));
        let mut labels: Vec<Option<Label>> = vec![d, d, d, None, p, p, p, None, p, p, None];
        labels[3] = None;
        let (out, p) = propagate(&pts, &labels, 3, 2.5);
        assert_eq!(out[0], DECK);
        assert_eq!(out[7], PIER, "between pier points");
        assert_eq!(out[10], OTHER, "far from everything: other");
        assert_eq!(p, Propagation { undecided: 3, from_neighbours: 2, beyond_cap: 1 });
        assert!([DECK, PIER].contains(&out[3]));
    }

    #[test]
    fn propagation_through_the_whole_cloud_tree_takes_the_nearest_decided_points() {
        // Random points, a fifth undecided in clumps (as unseen regions are), checked against
        // a brute-force search over the decided points.
        let mut r = crate::geometry::Rng::new(7);
        let pts: Vec<Vec3> = (0..4000).map(|_| Vec3::new(r.range(0.0, 20.0) as f32, r.range(0.0, 10.0) as f32, r.range(0.0, 4.0) as f32)).collect();
        let classes = [DECK, PIER, PARAPET];
        let labels: Vec<Option<Label>> = pts
            .iter()
            .map(|q| if (q.x as i32) % 3 == 1 && q.y < 6.0 { None } else { Some(classes[((q.y * 0.7) as usize + (q.z > 2.0) as usize) % 3]) })
            .collect();
        let (k, cap) = (5, 1.2f32);
        let tree = KdTree::build(&pts);
        let (out, rep) = propagate_with(&pts, &tree, &labels, k, cap);
        assert!(rep.undecided > 800 && rep.from_neighbours > 800 && rep.beyond_cap > 0, "{rep:?}");
        for (i, q) in pts.iter().enumerate() {
            let Some(l) = labels[i] else {
                let mut near: Vec<(f32, usize)> = (0..pts.len()).filter(|&j| labels[j].is_some()).map(|j| ((pts[j] - *q).length_squared(), j)).collect();
                near.sort_by(|a, b| a.0.total_cmp(&b.0));
                let mut hist = [0u32; NUM_CLASSES];
                for &(_, j) in near.iter().take(k).filter(|e| e.0 <= cap * cap) {
                    hist[labels[j].unwrap().index()] += 1;
                }
                let want = if hist.iter().all(|&h| h == 0) {
                    OTHER
                } else {
                    Label::from_id((0..NUM_CLASSES).max_by_key(|&c| (hist[c], std::cmp::Reverse(c))).unwrap() as u8)
                };
                assert_eq!(out[i], want, "point {i} at {q:?}");
                continue;
            };
            assert_eq!(out[i], l, "a decided point keeps its label");
        }
    }
}

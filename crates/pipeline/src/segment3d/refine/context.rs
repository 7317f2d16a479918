//! What every pass shares: the [`Context`] (the points, one k-d tree over all of them, the
//! up direction and the lengths derived from the voxel size) and the [`Proposals`] a stage's
//! passes make, which [`Proposals::apply`] — the one place refinement changes labels — turns
//! into new labels.

use rayon::prelude::*;

use crate::geometry::eigen::symmetric_eigen;
use crate::geometry::pca::covariance;
use crate::geometry::spatial::kdtree::KdTree;
use crate::geometry::Vec3;
use crate::labels::{Label, NUM_CLASSES, OTHER};
use crate::segment3d::refine::params::RefineParams;

pub use crate::labels::{CABLE, DECK, LIGHT, PARAPET, PIER, PIER_CAP, SUSPENDER, TOWER};

/// The classes refined as planes.
pub const PLANAR: [Label; 5] = [DECK, PARAPET, PIER, PIER_CAP, TOWER];
/// The classes refined as lines.
pub const LINEAR: [Label; 3] = [CABLE, SUSPENDER, LIGHT];

/// The inputs every pass reads, built once per refinement.
pub struct Context<'a> {
    /// The scan's points (local frame).
    pub points: &'a [Vec3],
    /// A k-d tree over all points.
    pub tree: KdTree,
    /// Up, unit.
    pub up: Vec3,
    /// The run's voxel length, metres.
    pub voxel: f32,
    /// The parameters.
    pub p: &'a RefineParams,
    /// RANSAC inlier distance (`plane_inlier_dist`, default half a voxel, at least 2 cm).
    pub inlier: f32,
    /// Tolerance around the deck top and a cap bottom (`deck_top_tol`, default a voxel).
    pub tol: f32,
    /// Cell of the component stage (`adjacency`, default 2 voxels).
    pub adjacency: f32,
    /// Farthest neighbour a re-examined point consults (`reexamine_max_dist`, default 5 voxels).
    pub reach: f32,
    /// cos of `horizontal_deg`: a unit normal `n` is horizontal-facing when |n·up| ≥ this.
    pub cos_h: f32,
    /// What refinement keeps of the views' votes ([`VoteSummary`]); `None` when not given.
    pub votes: Option<&'a VoteSummary>,
}

/// A class voted second counts as the views' second choice only with at least this share of
/// the first's votes: the views were split over the point, not one view of ten astray (with
/// any second class, a bled prompt's boundary errors, the same in every view, taught the
/// tuning beams and suspension bridges their neighbour class: suspension 4 -1.1 points).
const CLOSE_SECOND: u32 = 2;

/// Fewest neighbours of a line class [`off_line`] fits their line to: with two, any point
/// lies on some line through them and one.
const LINE_MIN: usize = 3;

/// How far off the line of its neighbours of a line class a point may be and still take that
/// class, in `pole_radius` (0.25 m by default, a pole's radius plus noise) beyond twice the
/// root mean square distance of those neighbours from their line (a main cable tens of
/// centimetres thick, its points on its surface): 2.
const LINE_REACH: f32 = 2.0;

/// Whether re-examined point `i` lies off the line its neighbours (`near`, squared distances
/// within `cap2`) of class `c` make, when `c` is a line class ([`LINEAR`]): then their count is
/// no evidence for it. A hanger's or a stay's points fill a re-examined point's nearest
/// neighbours from metres away, a whole column of them, where the point's own neighbours of
/// its true class were re-examined too: on tuning suspensions 9 and 10 (450 and 600 m) 65 and
/// 44 railing points voted deck at the foot of a hanger, 1.5-2.6 m across from it, had 5-12
/// hanger points among their 12 neighbours and became suspender; on tuning cable-stayed 4,
/// 692 railing points became cable. Assumption, checked: those neighbours are a line
/// (linearity ≥ `min_linearity`, at least [`LINE_MIN`]); where they are not (a lantern's arm
/// and pole, a few stray labels) the count stands.
fn off_line(ctx: &Context, i: u32, c: usize, near: &[(f32, u32)], labels: &[Label], cap2: f32) -> bool {
    if !LINEAR.iter().any(|t| t.index() == c) {
        return false;
    }
    let pts: Vec<Vec3> = near.iter().filter(|&&(d2, j)| d2 <= cap2 && labels[j as usize].index() == c).map(|&(_, j)| ctx.points[j as usize]).collect();
    if pts.len() < LINE_MIN {
        return false;
    }
    let (m, cov) = covariance(pts.iter().copied());
    let (vals, vecs) = symmetric_eigen(cov);
    if vals[0] <= 0.0 || (vals[0] - vals[1]) / vals[0] < ctx.p.min_linearity {
        return false;
    }
    let off = ctx.points[i as usize] - m;
    let spread = (vals[1] + vals[2]).max(0.0).sqrt();
    (off - vecs[0] * off.dot(vecs[0])).length() > LINE_REACH * ctx.p.pole_radius + 2.0 * spread
}

/// What refinement keeps of the views' votes, 3 bytes a point (the counts, 18, are freed
/// before propagation, where a run's memory peaks).
pub struct VoteSummary {
    /// Per point, the two classes most voted, most first (ties to the lower id), `other`
    /// standing in for none and for a second with less than half the first's votes
    /// ([`CLOSE_SECOND`]).
    pub ranked: Vec<[Label; 2]>,
    /// Per point, how many views voted its first class (at most 255; 0 for a point no view
    /// saw).
    pub support: Vec<u8>,
}

impl VoteSummary {
    /// The summary of `votes`.
    pub fn of(votes: &crate::segment3d::vote::Votes) -> Self {
        let (ranked, support) = votes
            .counts
            .par_iter()
            .map(|c| {
                let (mut a, mut b) = (None::<usize>, None::<usize>);
                for k in 0..NUM_CLASSES {
                    if c[k] == 0 {
                        continue;
                    }
                    if a.is_none_or(|a| c[k] > c[a]) {
                        b = a;
                        a = Some(k);
                    } else if b.is_none_or(|b| c[k] > c[b]) {
                        b = Some(k);
                    }
                }
                let b = b.filter(|&b| a.is_some_and(|a| CLOSE_SECOND * c[b] as u32 >= c[a] as u32));
                let l = |x: Option<usize>| x.map_or(OTHER, |k| Label::from_id(k as u8));
                ([l(a), l(b)], a.map_or(0, |a| c[a].min(255) as u8))
            })
            .unzip();
        VoteSummary { ranked, support }
    }

    /// How many views voted `l` for point `i`: its support when `l` is the class voted most,
    /// else 0 (the summary keeps no other count).
    pub fn views_voting(&self, i: usize, l: Label) -> u8 {
        if self.ranked[i][0] == l {
            self.support[i]
        } else {
            0
        }
    }
}

impl<'a> Context<'a> {
    /// The context of one refinement.
    pub fn new(points: &'a [Vec3], up: Vec3, voxel: f32, p: &'a RefineParams) -> Self {
        Self::with_tree(points, KdTree::build(points), up, voxel, p)
    }

    /// [`Context::new`] with the k-d tree over `points` already built.
    pub fn with_tree(points: &'a [Vec3], tree: KdTree, up: Vec3, voxel: f32, p: &'a RefineParams) -> Self {
        debug_assert_eq!(tree.len(), points.len(), "the tree is over every point");
        Context {
            points,
            tree,
            up: up.normalize(),
            voxel,
            p,
            inlier: p.plane_inlier_dist.unwrap_or((0.5 * voxel).max(0.02)),
            tol: p.deck_top_tol.unwrap_or(voxel),
            adjacency: p.adjacency.unwrap_or(2.0 * voxel),
            reach: p.reexamine_max_dist.unwrap_or(5.0 * voxel),
            cos_h: p.horizontal_deg.to_radians().cos(),
            votes: None,
        }
    }

    /// Whether pass `name` is on (not in `refine.off`).
    pub fn on(&self, name: &str) -> bool {
        !self.p.off.iter().any(|o| o == name)
    }

    /// Height of `q` along up.
    pub fn height(&self, q: Vec3) -> f32 {
        q.dot(self.up)
    }

    /// The orientation of the local surface at each of `idx` (least-squares plane of its
    /// `reexamine_k` nearest points accepted by `keep`), tested by `test` on the unit normal;
    /// false where no plane fits.
    pub fn local_normals(&self, idx: &[u32], keep: impl Fn(u32) -> bool + Sync, test: impl Fn(Vec3) -> bool + Sync) -> Vec<bool> {
        let k = self.p.reexamine_k;
        idx.par_iter()
            .map_init(Vec::new, |buf, &i| {
                self.tree.knn_filtered(self.points[i as usize], k, f32::INFINITY, &keep, buf);
                crate::geometry::pca::fit_plane(&buf.iter().map(|e| self.points[e.1 as usize]).collect::<Vec<_>>()).is_some_and(|(n, _)| test(n))
            })
            .collect()
    }
}

/// The points labelled `c`, ascending.
pub fn class_points(labels: &[Label], c: Label) -> Vec<u32> {
    (0..labels.len() as u32).filter(|&i| labels[i as usize] == c).collect()
}

/// What a pass proposes for one point.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Proposal {
    /// Re-examine: take the majority label of the nearest points that are not re-examined;
    /// `own`: the point's own class may win (otherwise it is excluded: the pass rejected it).
    Reexamine {
        /// Whether the point's current class may be chosen.
        own: bool,
    },
    /// Set this label.
    Set(Label),
}

/// The proposals of one stage's passes, at most one per point: the first pass to claim a
/// point has it (passes run in the order of [`crate::segment3d::refine::PASSES`], so an
/// earlier rule's evidence wins and a later one sees what is already taken).
pub struct Proposals {
    /// 0: none; 1: re-examine, own class allowed; 2: re-examine, own excluded; 3 + l: set l.
    code: Vec<u8>,
}

impl Proposals {
    /// No proposals, for `n` points.
    pub fn new(n: usize) -> Self {
        Proposals { code: vec![0; n] }
    }

    /// Whether point `i` is claimed.
    pub fn is_claimed(&self, i: u32) -> bool {
        self.code[i as usize] != 0
    }

    /// Propose `what` for point `i` unless another pass has; returns whether it was taken.
    pub fn claim(&mut self, i: u32, what: Proposal) -> bool {
        let c = &mut self.code[i as usize];
        if *c != 0 {
            return false;
        }
        *c = match what {
            Proposal::Reexamine { own: true } => 1,
            Proposal::Reexamine { own: false } => 2,
            Proposal::Set(l) => {
                assert!(l.class().is_some(), "label {l} outside the vocabulary");
                3 + l.id()
            }
        };
        true
    }

    fn reexamined(&self, i: u32) -> bool {
        matches!(self.code[i as usize], 1 | 2)
    }

    /// Apply the proposals to `labels`: first every `Set`, then every re-examination, each
    /// re-examined point taking the majority label of its `reexamine_k` nearest points that
    /// are not re-examined within `reach` (its own class excluded unless allowed); when there
    /// are none, a point whose own class is excluded takes the views' choice among the other
    /// classes ([`VoteSummary::ranked`], `reexamine_votes`), and otherwise becomes `other`.
    /// Returns how many labels changed.
    pub fn apply(&self, ctx: &Context, labels: &mut [Label]) -> usize {
        let mut changed = 0;
        for (l, &c) in labels.iter_mut().zip(&self.code) {
            if c >= 3 && *l != Label::from_id(c - 3) {
                *l = Label::from_id(c - 3);
                changed += 1;
            }
        }
        let todo: Vec<u32> = (0..labels.len() as u32).filter(|&i| self.reexamined(i)).collect();
        if todo.is_empty() {
            return changed;
        }
        let cap2 = ctx.reach * ctx.reach;
        let k = ctx.p.reexamine_k;
        let labels_now: &[Label] = labels;
        let new: Vec<Label> = todo
            .par_iter()
            .map_init(Vec::new, |buf, &i| {
                let own = labels_now[i as usize];
                let own_allowed = self.code[i as usize] == 1;
                ctx.tree.knn_expanding(ctx.points[i as usize], k, cap2 / 16.0, cap2, |j| !self.reexamined(j), buf);
                let mut hist = [0u32; NUM_CLASSES];
                for &(d2, j) in buf.iter() {
                    let l = labels_now[j as usize];
                    if d2 <= cap2 && l.class().is_some() && (l != own || own_allowed) {
                        hist[l.index()] += 1;
                    }
                }
                let most = |hist: &[u32; NUM_CLASSES]| (0..NUM_CLASSES).max_by_key(|&c| (hist[c], std::cmp::Reverse(c))).expect("classes");
                let mut best = most(&hist);
                while ctx.p.reexamine_line_check && hist[best] > 0 && off_line(ctx, i, best, buf, labels_now, cap2) {
                    hist[best] = 0;
                    best = most(&hist);
                }
                if hist[best] > 0 {
                    Label::from_id(best as u8)
                } else if let Some(r) = ctx.votes.filter(|_| ctx.p.reexamine_votes && !own_allowed) {
                    r.ranked[i as usize].into_iter().find(|&l| l != own).unwrap_or(OTHER)
                } else {
                    OTHER
                }
            })
            .collect();
        for (&i, &l) in todo.iter().zip(&new) {
            if labels[i as usize] != l {
                labels[i as usize] = l;
                changed += 1;
            }
        }
        changed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_claim_wins_and_sets_apply_before_reexamination() {
        // Ten points on a line: 0-4 deck, 5-9 pier.
        let points: Vec<Vec3> = (0..10).map(|k| Vec3::new(k as f32, 0.0, 0.0)).collect();
        let mut labels = vec![DECK, DECK, DECK, DECK, DECK, PIER, PIER, PIER, PIER, PIER];
        let p = RefineParams { reexamine_k: 2, reexamine_max_dist: Some(1.5), ..RefineParams::default() };
        let ctx = Context::new(&points, Vec3::Z, 0.1, &p);
        let mut props = Proposals::new(points.len());
        assert!(props.claim(4, Proposal::Set(PIER)));
        assert!(!props.claim(4, Proposal::Reexamine { own: true }), "already claimed");
        // Point 3 re-examined, deck excluded: its neighbours 2 (deck) and 4 (set to pier
        // first) leave pier.
        assert!(props.claim(3, Proposal::Reexamine { own: false }));
        // Point 9 re-examined with its own class allowed: stays pier.
        assert!(props.claim(9, Proposal::Reexamine { own: true }));
        assert_eq!(props.apply(&ctx, &mut labels), 2);
        assert_eq!(labels, vec![DECK, DECK, DECK, PIER, PIER, PIER, PIER, PIER, PIER, PIER]);
    }

    #[test]
    fn a_rejected_point_with_only_its_own_class_near_takes_the_views_close_second() {
        // A railing post voted deck above the road: its nearest points are all road (deck).
        // Point 0 saw deck 6, parapet 4 (a close second); point 1 deck 9, parapet 1 (one view
        // astray); point 2 only deck. All three rejected as deck, deck excluded.
        let row = |d: u16, p: u16| {
            let mut r = [0u16; NUM_CLASSES];
            r[DECK.index()] = d;
            r[PARAPET.index()] = p;
            r
        };
        let votes = crate::segment3d::vote::Votes { counts: vec![row(6, 4), row(9, 1), row(3, 0)], visible: vec![10, 10, 3] };
        let mut summary = VoteSummary::of(&votes);
        assert_eq!(summary.ranked[..3], [[DECK, PARAPET], [DECK, OTHER], [DECK, OTHER]]);
        assert_eq!(summary.support, [6, 9, 3]);
        let mut points: Vec<Vec3> = (0..3).map(|k| Vec3::new(k as f32 * 3.0, 0.0, 1.0)).collect();
        points.extend((0..30).map(|k| Vec3::new(k as f32 * 0.3, 0.5, 0.0)));
        summary.ranked.resize(points.len(), [DECK, OTHER]);
        summary.support.resize(points.len(), 1);
        let p = RefineParams::default();
        let run = |p: &RefineParams, votes: Option<&VoteSummary>| {
            let mut ctx = Context::new(&points, Vec3::Z, 0.3, p);
            ctx.votes = votes;
            let mut labels = vec![DECK; points.len()];
            let mut props = Proposals::new(points.len());
            for i in 0..3 {
                props.claim(i, Proposal::Reexamine { own: false });
            }
            props.apply(&ctx, &mut labels);
            labels[..3].to_vec()
        };
        assert_eq!(run(&p, Some(&summary)), [PARAPET, OTHER, OTHER]);
        assert_eq!(run(&RefineParams { reexamine_votes: false, ..p.clone() }, Some(&summary)), [OTHER; 3]);
        assert_eq!(run(&p, None), [OTHER; 3]);
    }

    #[test]
    fn a_point_beside_a_hanger_does_not_take_the_hanger_from_its_column() {
        // A hanger, a point every 0.5 m up to 10 m; a railing point 1.8 m across from it at
        // 1 m, voted deck, with railing 2 m either side; and a point 0.3 m off the hanger's
        // line, voted deck. Both re-examined, deck excluded: the railing point's 12 nearest are
        // 10 hanger points and the 2 railing points.
        let mut points: Vec<Vec3> = (0..21).map(|k| Vec3::new(0.0, 0.0, k as f32 * 0.5)).collect();
        let mut labels = vec![SUSPENDER; points.len()];
        let n = points.len() as u32;
        points.extend([Vec3::new(1.8, 0.0, 1.0), Vec3::new(1.8, 2.0, 1.0), Vec3::new(1.8, -2.0, 1.0), Vec3::new(0.3, 0.0, 1.0)]);
        labels.extend([DECK, PARAPET, PARAPET, DECK]);
        let run = |p: &RefineParams| {
            let ctx = Context::new(&points, Vec3::Z, 0.3, p);
            let mut l = labels.clone();
            let mut props = Proposals::new(points.len());
            props.claim(n, Proposal::Reexamine { own: false });
            props.claim(n + 3, Proposal::Reexamine { own: false });
            props.apply(&ctx, &mut l);
            [l[n as usize], l[n as usize + 3]]
        };
        let p = RefineParams { reexamine_max_dist: Some(10.0), ..RefineParams::default() };
        // Off the hanger's line: the railing; on it (within 2 pole radii): the hanger.
        assert_eq!(run(&p), [PARAPET, SUSPENDER]);
        assert_eq!(run(&RefineParams { reexamine_line_check: false, ..p.clone() }), [SUSPENDER, SUSPENDER]);
    }

    #[test]
    fn a_point_on_a_thick_main_cable_takes_the_cable() {
        // Valid but unusual: a main cable 1.2 m thick, its points on its surface (6 around
        // every 0.25 m), 0.6 m from its axis, and one of them voted deck and re-examined, deck
        // excluded. Its 64 neighbours, all round the cable and 2.75 m along it, are a line,
        // and spread as far about it: the point is on it.
        let mut points = Vec::new();
        for i in 0..40 {
            for k in 0..6 {
                let t = k as f32 / 6.0 * std::f32::consts::TAU;
                points.push(Vec3::new(i as f32 * 0.25, 0.6 * t.cos(), 30.0 + 0.6 * t.sin()));
            }
        }
        let at = 20 * 6 + 3;
        let mut labels = vec![CABLE; points.len()];
        labels[at] = DECK;
        let p = RefineParams { reexamine_k: 64, reexamine_max_dist: Some(5.0), ..RefineParams::default() };
        let ctx = Context::new(&points, Vec3::Z, 0.3, &p);
        let mut props = Proposals::new(points.len());
        props.claim(at as u32, Proposal::Reexamine { own: false });
        props.apply(&ctx, &mut labels);
        assert_eq!(labels[at], CABLE);
    }
}

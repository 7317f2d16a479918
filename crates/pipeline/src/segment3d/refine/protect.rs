//! Do no harm (off by default, `refine.protect_share`): undo the passes' relabels where the
//! vote was stronger than their evidence.

use crate::labels::Label;

/// Do no harm: undo refinement's relabels of points whose vote was strong. `voted` are the
/// labels before refinement, `labels` after; `votes` the per-point votes. A point keeps its
/// voted label when at least `min_views` views saw it and at least `share` of them voted that
/// label: the refinement rules use shape assumptions (a flat soffit, a prismatic column), and
/// where the data break them their evidence is weaker than that many views agreeing. Returns
/// how many relabels were undone.
pub fn protect(labels: &mut [Label], voted: &[Label], votes: &crate::segment3d::vote::Votes, share: f32, min_views: u16) -> usize {
    let mut undone = 0;
    for (i, (l, &v)) in labels.iter_mut().zip(voted).enumerate() {
        if *l == v {
            continue;
        }
        let seen = votes.visible[i];
        if seen >= min_views && v.index() < votes.counts[i].len() && votes.counts[i][v.index()] as f32 >= share * seen as f32 {
            *l = v;
            undone += 1;
        }
    }
    undone
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::labels::NUM_CLASSES;
    use crate::segment3d::vote::Votes;

    #[test]
    fn strong_votes_are_protected_and_weak_ones_are_not() {
        let row = |c: usize, n: u16| {
            let mut r = [0u16; NUM_CLASSES];
            r[c] = n;
            r
        };
        // Point 0: deck by 5 of 5 views; 1: deck by 2 of 5; 2: deck by 2 of 2 (too few views);
        // 3: unchanged by refinement.
        let votes = Votes { counts: vec![row(1, 5), row(1, 2), row(1, 2), row(1, 5)], visible: vec![5, 5, 2, 5] };
        let voted = Label::from_ids(&[1, 1, 1, 1]);
        let mut labels = Label::from_ids(&[0, 0, 0, 1]);
        assert_eq!(protect(&mut labels, &voted, &votes, 0.8, 3), 1);
        assert_eq!(labels, Label::from_ids(&[1, 0, 0, 1]));
    }
}

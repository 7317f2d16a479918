//! View-consensus selection (§3.2.2, Eq. 6 with the paper's 0.2 threshold and [0.2, 5] band).

use crate::views::candidates::Candidate;
use crate::views::{FirstView, ViewParams};

/// How the selection was made.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SelectionRule {
    /// Rates were similar: every other candidate.
    Uniform,
    /// Eq. 6: rate above the threshold and consensus in the band.
    Consensus,
    /// The rule left fewer than `min_views`: the highest-rate candidates spread around the ring.
    Fallback,
    /// Coverage-driven planning ([`crate::views::coverage`]).
    Coverage,
}

/// The outcome of view selection.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Selection {
    /// Selected candidate indices in view order (view 0 first, the clearest view by
    /// `views.first_view`, then around the ring).
    pub order: Vec<usize>,
    /// Which rule produced it.
    pub rule: SelectionRule,
    /// Coefficient of variation of the rates.
    pub rate_cv: f64,
    /// True when the fallback was used.
    pub fallback: bool,
}

/// View consensus of Eq. 6 for r_i with cyclic neighbours: |r_i - r_prev| / |r_i - r_next|.
/// 0/0 (equal to both neighbours) is 1: perfect consensus; x/0 with x > 0 is +inf (None).
pub fn consensus(prev: f64, r: f64, next: f64) -> Option<f64> {
    let num = (r - prev).abs();
    let den = (r - next).abs();
    const EPS: f64 = 1e-12;
    if den < EPS {
        if num < EPS {
            Some(1.0)
        } else {
            None
        }
    } else {
        Some(num / den)
    }
}

/// Coefficient of variation of the rates (0 when their mean is 0): how "similar" they are (§3.2.2).
pub fn rate_cv(rates: &[f64]) -> f64 {
    let mean = rates.iter().sum::<f64>() / rates.len().max(1) as f64;
    let var = rates.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / rates.len().max(1) as f64;
    if mean > 0.0 {
        var.sqrt() / mean
    } else {
        0.0
    }
}

/// Select views from candidates whose `rate` is set (marks `selected`, `consensus`, `reason`).
pub fn select(cands: &mut [Candidate], p: &ViewParams) -> Selection {
    let n = p.candidates;
    let rates: Vec<f64> = cands.iter().map(|c| c.rate).collect();
    let cv = rate_cv(&rates);
    let mut rule = SelectionRule::Consensus;
    if cv < p.similar_cv as f64 {
        rule = SelectionRule::Uniform;
        for c in cands.iter_mut() {
            c.selected = c.k % 2 == 0;
            c.reason = format!("rates similar (cv {cv:.3} < {}): uniform, every other candidate", p.similar_cv);
        }
    } else {
        for i in 0..cands.len() {
            let (ring, k) = (cands[i].ring, cands[i].k);
            let at = |kk: usize| rates[ring * n + kk];
            let r = rates[i];
            if r <= p.r_threshold as f64 {
                cands[i].reason = format!("rate {r:.3} <= r_threshold {}", p.r_threshold);
                continue;
            }
            let c = consensus(at((k + n - 1) % n), r, at((k + 1) % n));
            cands[i].consensus = c;
            match c {
                Some(c) if c >= p.consensus_min as f64 && c <= p.consensus_max as f64 => {
                    cands[i].selected = true;
                    cands[i].reason = format!("rate {r:.3} > {} and consensus {c:.3} in [{}, {}]", p.r_threshold, p.consensus_min, p.consensus_max);
                }
                Some(c) => cands[i].reason = format!("consensus {c:.3} outside [{}, {}]", p.consensus_min, p.consensus_max),
                None => cands[i].reason = "consensus infinite (equal to the next view, not the previous)".into(),
            }
        }
    }
    let mut chosen: Vec<usize> = cands.iter().filter(|c| c.selected).map(|c| c.index).collect();
    let mut fallback = false;
    if chosen.len() < p.min_views {
        fallback = true;
        rule = SelectionRule::Fallback;
        // Highest rates first, keeping them spread around the ring; relax the spacing
        // until enough are found.
        let mut by_rate: Vec<usize> = (0..cands.len()).collect();
        by_rate.sort_by(|&a, &b| rates[b].total_cmp(&rates[a]).then(a.cmp(&b)));
        let mut sep = (n / p.min_views.max(1)).max(1);
        loop {
            chosen.clear();
            for &i in &by_rate {
                let ok = chosen.iter().all(|&j: &usize| {
                    let d = (cands[i].k as i64 - cands[j].k as i64).rem_euclid(n as i64);
                    d.min(n as i64 - d) as usize >= sep || cands[i].ring != cands[j].ring && sep <= 1
                });
                if ok {
                    chosen.push(i);
                }
                if chosen.len() == p.min_views {
                    break;
                }
            }
            if chosen.len() >= p.min_views || sep == 0 {
                break;
            }
            sep -= 1;
        }
        for c in cands.iter_mut() {
            c.selected = chosen.contains(&c.index);
            if c.selected {
                c.reason = format!("fallback: the rule left fewer than {} views; taken by rate, spread around the ring", p.min_views);
            }
        }
    }
    // View order: around the ring, starting at the clearest selected view.
    let score = |i: usize| match p.first_view {
        FirstView::Rate => rates[i],
        FirstView::Structure => cands[i].structure_voxels as f64,
    };
    let best = *chosen.iter().max_by(|&&a, &&b| score(a).total_cmp(&score(b)).then(b.cmp(&a))).expect("at least one view");
    let bk = cands[best].k;
    chosen.sort_by_key(|&i| (((cands[i].k + n - bk) % n), cands[i].ring));
    Selection { order: chosen, rule, rate_cv: cv, fallback }
}

//! Segmentation metrics (paper Eqs. 11-14): per-class precision, recall, IoU and F1, and
//! their mean over the component classes present in the ground truth (class 0, other, is
//! not a component).

use crate::labels::Label;

/// Metrics of one class.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ClassMetrics {
    /// Label id.
    pub id: u8,
    /// Class name.
    pub name: String,
    /// Ground-truth points of the class.
    pub support: u64,
    /// True positives.
    pub tp: u64,
    /// False positives.
    pub fp: u64,
    /// False negatives.
    pub fn_: u64,
    /// TP / (TP + FP) (Eq. 11); 0 when nothing was predicted.
    pub precision: f64,
    /// TP / (TP + FN) (Eq. 12).
    pub recall: f64,
    /// TP / (TP + FP + FN) (Eq. 13).
    pub iou: f64,
    /// 2 Pr R / (Pr + R) (Eq. 14).
    pub f1: f64,
}

/// Metrics of a whole labelling.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Report {
    /// Points compared.
    pub points: u64,
    /// Share of points whose label equals the truth.
    pub accuracy: f64,
    /// Every class present in the truth or the prediction, by id.
    pub classes: Vec<ClassMetrics>,
    /// Mean precision over the component classes present in the truth.
    pub mean_precision: f64,
    /// Mean recall over them.
    pub mean_recall: f64,
    /// Mean IoU over them.
    pub mean_iou: f64,
    /// Mean F1 over them.
    pub mean_f1: f64,
}

/// Compare `pred` with `truth` (same length, same point order).
pub fn evaluate(pred: &[Label], truth: &[Label]) -> Report {
    assert_eq!(pred.len(), truth.len(), "prediction and truth must have the same points");
    let mut tp = [0u64; 256];
    let mut fp = [0u64; 256];
    let mut fneg = [0u64; 256];
    let mut support = [0u64; 256];
    let mut ok = 0u64;
    for (&p, &t) in pred.iter().zip(truth) {
        support[t.index()] += 1;
        if p == t {
            tp[p.index()] += 1;
            ok += 1;
        } else {
            fp[p.index()] += 1;
            fneg[t.index()] += 1;
        }
    }
    let div = |a: u64, b: u64| if b == 0 { 0.0 } else { a as f64 / b as f64 };
    let mut classes = Vec::new();
    for id in 0..256usize {
        if support[id] == 0 && fp[id] == 0 {
            continue;
        }
        let pr = div(tp[id], tp[id] + fp[id]);
        let r = div(tp[id], tp[id] + fneg[id]);
        let label = Label::from_id(id as u8);
        classes.push(ClassMetrics {
            id: label.id(),
            name: label.to_string(),
            support: support[id],
            tp: tp[id],
            fp: fp[id],
            fn_: fneg[id],
            precision: pr,
            recall: r,
            iou: div(tp[id], tp[id] + fp[id] + fneg[id]),
            f1: if pr + r > 0.0 { 2.0 * pr * r / (pr + r) } else { 0.0 },
        });
    }
    let comps: Vec<&ClassMetrics> = classes.iter().filter(|c| c.id != 0 && c.support > 0).collect();
    let mean = |f: &dyn Fn(&ClassMetrics) -> f64| if comps.is_empty() { 0.0 } else { comps.iter().map(|c| f(c)).sum::<f64>() / comps.len() as f64 };
    Report {
        points: pred.len() as u64,
        accuracy: div(ok, pred.len() as u64),
        mean_precision: mean(&|c| c.precision),
        mean_recall: mean(&|c| c.recall),
        mean_iou: mean(&|c| c.iou),
        mean_f1: mean(&|c| c.f1),
        classes,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::labels::{DECK, TOWER};

    #[test]
    fn metrics_follow_the_paper_equations() {
        // truth: 4 deck, 2 pier, 2 other; pred gets 3 deck right, 1 deck as pier, 1 pier as deck.
        let truth = Label::from_ids(&[1, 1, 1, 1, 3, 3, 0, 0]);
        let pred = Label::from_ids(&[1, 1, 1, 3, 3, 1, 0, 0]);
        let r = evaluate(&pred, &truth);
        let deck = r.classes.iter().find(|c| c.id == 1).unwrap();
        assert_eq!((deck.tp, deck.fp, deck.fn_), (3, 1, 1));
        assert!((deck.precision - 0.75).abs() < 1e-12 && (deck.recall - 0.75).abs() < 1e-12);
        assert!((deck.iou - 0.6).abs() < 1e-12 && (deck.f1 - 0.75).abs() < 1e-12);
        let pier = r.classes.iter().find(|c| c.id == 3).unwrap();
        assert!((pier.iou - 1.0 / 3.0).abs() < 1e-12);
        // Mean over components present in the truth: deck and pier, not other.
        assert!((r.mean_iou - (0.6 + 1.0 / 3.0) / 2.0).abs() < 1e-12);
        assert!((r.accuracy - 6.0 / 8.0).abs() < 1e-12);
        let perfect = evaluate(&truth, &truth);
        assert_eq!(perfect.mean_iou, 1.0);
    }

    #[test]
    fn classes_only_predicted_count_as_false_positives_not_in_the_mean() {
        let r = evaluate(&[TOWER, DECK], &[DECK, DECK]);
        assert_eq!(r.classes.len(), 2);
        assert_eq!(r.mean_iou, 0.5, "tower is absent from the truth, so only deck counts");
    }
}

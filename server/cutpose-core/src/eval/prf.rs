//! Precision, recall and F1 at one IoU threshold and one confidence, from the greedy
//! one-to-one matching of [`super::matching`].

use serde::{Deserialize, Serialize};

use super::matching::{ImageMatches, MatchParams};
use super::types::ImageEval;

/// Counts and ratios of one class (or of everything).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Prf {
    /// True positives.
    pub tp: usize,
    /// False positives.
    pub fp: usize,
    /// Regular ground-truth objects (TP + FN).
    pub num_gt: usize,
    /// `tp / (tp + fp)`, 0 without predictions.
    pub precision: f64,
    /// `tp / num_gt`, 0 without ground truth.
    pub recall: f64,
    /// `2PR / (P + R)`, 0 when both are 0.
    pub f1: f64,
}

impl Prf {
    /// From the counts.
    pub fn from_counts(tp: usize, fp: usize, num_gt: usize) -> Self {
        let ratio = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f64 / b as f64 };
        let precision = ratio(tp, tp + fp);
        let recall = ratio(tp, num_gt);
        let f1 = if precision + recall > 0.0 { 2.0 * precision * recall / (precision + recall) } else { 0.0 };
        Self { tp, fp, num_gt, precision, recall, f1 }
    }
}

/// One class's row.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ClassPrf {
    /// Class id.
    pub class_id: usize,
    /// Images holding at least one regular object of the class.
    pub images: usize,
    /// Counts and ratios.
    pub prf: Prf,
}

/// P/R/F1 of a dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PrfSummary {
    /// The matching thresholds used.
    pub params: MatchParams,
    /// Per class, in the order asked for.
    pub per_class: Vec<ClassPrf>,
    /// Pooled over classes (sum of counts).
    pub micro: Prf,
    /// Mean precision over classes with ground truth (Ultralytics' "all" row).
    pub macro_precision: f64,
    /// Mean recall over classes with ground truth.
    pub macro_recall: f64,
    /// Mean F1 over classes with ground truth.
    pub macro_f1: f64,
}

/// P/R/F1 per class and overall from precomputed matches (`matches[i]` of `images[i]`).
pub fn precision_recall_f1(
    images: &[ImageEval],
    matches: &[ImageMatches],
    class_ids: &[usize],
    params: &MatchParams,
) -> PrfSummary {
    let per_class: Vec<ClassPrf> = class_ids
        .iter()
        .map(|&c| {
            let (mut tp, mut fp, mut num_gt, mut n_images) = (0, 0, 0, 0);
            for (im, m) in images.iter().zip(matches) {
                let preds = &im.predictions;
                tp += m.matches.iter().filter(|x| preds[x.pred].class_id == c).count();
                fp += m.false_positives.iter().filter(|&&p| preds[p].class_id == c).count();
                let n = im.truth.objects.iter().filter(|g| g.class_id == c && !g.iscrowd).count();
                num_gt += n;
                n_images += usize::from(n > 0);
            }
            ClassPrf { class_id: c, images: n_images, prf: Prf::from_counts(tp, fp, num_gt) }
        })
        .collect();
    let sum = |f: fn(&Prf) -> usize| per_class.iter().map(|c| f(&c.prf)).sum::<usize>();
    let micro = Prf::from_counts(sum(|p| p.tp), sum(|p| p.fp), sum(|p| p.num_gt));
    let with_gt: Vec<&Prf> = per_class.iter().map(|c| &c.prf).filter(|p| p.num_gt > 0).collect();
    let mean = |f: fn(&Prf) -> f64| {
        if with_gt.is_empty() {
            0.0
        } else {
            with_gt.iter().map(|p| f(p)).sum::<f64>() / with_gt.len() as f64
        }
    };
    PrfSummary {
        params: *params,
        macro_precision: mean(|p| p.precision),
        macro_recall: mean(|p| p.recall),
        macro_f1: mean(|p| p.f1),
        per_class,
        micro,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::eval::matching::match_dataset;
    use crate::eval::types::{BoxXywh, GtObject, ImageTruth, PredObject};

    #[test]
    fn counts_by_hand() {
        let p = Prf::from_counts(3, 1, 6);
        assert_eq!(p.precision, 0.75);
        assert_eq!(p.recall, 0.5);
        assert!((p.f1 - 0.6).abs() < 1e-15);
        assert_eq!(Prf::from_counts(0, 0, 0).f1, 0.0);
    }

    #[test]
    fn per_class_micro_and_macro() {
        let b = |x: f64| BoxXywh { x, y: 0.0, w: 10.0, h: 10.0 };
        let im = ImageEval {
            truth: ImageTruth {
                image_id: 1,
                file_name: "a.jpg".into(),
                width: 100,
                height: 100,
                objects: vec![
                    GtObject::from_box(1, 0, b(0.0)),
                    GtObject::from_box(2, 0, b(20.0)),
                    GtObject::from_box(3, 1, b(40.0)),
                ],
            },
            predictions: vec![
                PredObject::from_box(0, b(0.0), 0.9),  // TP class 0
                PredObject::from_box(0, b(60.0), 0.8), // FP class 0
                PredObject::from_box(1, b(40.0), 0.7), // TP class 1
            ],
        };
        let images = [im];
        let params = MatchParams::default();
        let s = precision_recall_f1(&images, &match_dataset(&images, &params), &[0, 1, 2], &params);
        assert_eq!(s.per_class[0].prf, Prf::from_counts(1, 1, 2));
        assert_eq!(s.per_class[1].prf, Prf::from_counts(1, 0, 1));
        assert_eq!(s.per_class[2].images, 0);
        assert_eq!(s.micro, Prf::from_counts(2, 1, 3));
        assert_eq!(s.macro_precision, 0.75);
        assert_eq!(s.macro_recall, 0.75);
    }
}

//! One-to-one greedy matching of predictions to ground truth at a confidence threshold:
//! the matching behind P/R/F1, mask IoU, PCK and the cut-pose errors.

use serde::{Deserialize, Serialize};

use super::types::ImageEval;

/// Thresholds of the matching.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MatchParams {
    /// Predictions scoring below this are dropped first (default 0.25, Ultralytics'
    /// predict confidence).
    pub conf_threshold: f64,
    /// A prediction matches a ground truth of its class when box IoU ≥ this (default 0.5).
    pub iou_threshold: f64,
}

impl Default for MatchParams {
    fn default() -> Self {
        Self { conf_threshold: 0.25, iou_threshold: 0.5 }
    }
}

/// A prediction paired with a ground-truth object.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ObjectMatch {
    /// Index into the image's predictions.
    pub pred: usize,
    /// Index into the image's ground-truth objects.
    pub gt: usize,
    /// Their box IoU.
    pub iou: f64,
}

/// The outcome of matching one image.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ImageMatches {
    /// True positives.
    pub matches: Vec<ObjectMatch>,
    /// Predictions (above the confidence) that match nothing: false positives.
    pub false_positives: Vec<usize>,
    /// Predictions that match no regular object but lie in a crowd region of their class
    /// (intersection over their own area ≥ the IoU threshold): neither TP nor FP.
    pub ignored: Vec<usize>,
    /// Regular (non-crowd) ground truth left unmatched: false negatives.
    pub missed: Vec<usize>,
}

/// Greedy one-to-one matching: predictions with score ≥ `conf_threshold` in descending
/// score (stable: ties keep input order) each take the unmatched regular ground truth of
/// their class with the highest box IoU ≥ `iou_threshold` (the first on a tie).
pub fn match_image(image: &ImageEval, params: &MatchParams) -> ImageMatches {
    let gts = &image.truth.objects;
    let mut order: Vec<usize> = (0..image.predictions.len())
        .filter(|&i| image.predictions[i].score >= params.conf_threshold)
        .collect();
    order.sort_by(|&a, &b| image.predictions[b].score.total_cmp(&image.predictions[a].score));
    let mut taken = vec![false; gts.len()];
    let mut out = ImageMatches::default();
    for p in order {
        let pred = &image.predictions[p];
        let mut best: Option<(usize, f64)> = None;
        for (g, gt) in gts.iter().enumerate() {
            if taken[g] || gt.iscrowd || gt.class_id != pred.class_id {
                continue;
            }
            let iou = pred.bbox.iou(&gt.bbox, false);
            if iou >= params.iou_threshold && best.is_none_or(|(_, b)| iou > b) {
                best = Some((g, iou));
            }
        }
        match best {
            Some((g, iou)) => {
                taken[g] = true;
                out.matches.push(ObjectMatch { pred: p, gt: g, iou });
            }
            None => {
                let in_crowd = gts.iter().any(|gt| {
                    gt.iscrowd
                        && gt.class_id == pred.class_id
                        && pred.bbox.iou(&gt.bbox, true) >= params.iou_threshold
                });
                if in_crowd {
                    out.ignored.push(p);
                } else {
                    out.false_positives.push(p);
                }
            }
        }
    }
    out.missed = (0..gts.len()).filter(|&g| !taken[g] && !gts[g].iscrowd).collect();
    out
}

/// [`match_image`] over a dataset.
pub fn match_dataset(images: &[ImageEval], params: &MatchParams) -> Vec<ImageMatches> {
    images.iter().map(|im| match_image(im, params)).collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::eval::types::{BoxXywh, GtObject, ImageTruth, PredObject};

    fn bx(x: f64, y: f64, w: f64, h: f64) -> BoxXywh {
        BoxXywh { x, y, w, h }
    }

    fn image(gts: Vec<GtObject>, preds: Vec<PredObject>) -> ImageEval {
        ImageEval {
            truth: ImageTruth {
                image_id: 1,
                file_name: "a.jpg".into(),
                width: 100,
                height: 100,
                objects: gts,
            },
            predictions: preds,
        }
    }

    #[test]
    fn higher_score_takes_the_object_first() {
        let g = bx(0.0, 0.0, 10.0, 10.0);
        let im = image(
            vec![GtObject::from_box(1, 0, g)],
            vec![PredObject::from_box(0, bx(1.0, 0.0, 10.0, 10.0), 0.6), PredObject::from_box(0, g, 0.9)],
        );
        let m = match_image(&im, &MatchParams::default());
        assert_eq!(m.matches, vec![ObjectMatch { pred: 1, gt: 0, iou: 1.0 }]);
        assert_eq!(m.false_positives, vec![0]);
        assert!(m.missed.is_empty());
    }

    #[test]
    fn confidence_class_and_crowd_rules() {
        let g = bx(0.0, 0.0, 10.0, 10.0);
        let mut crowd = GtObject::from_box(2, 0, bx(50.0, 50.0, 40.0, 40.0));
        crowd.iscrowd = true;
        let im = image(
            vec![GtObject::from_box(1, 0, g), crowd],
            vec![
                PredObject::from_box(0, g, 0.1),                        // below conf: dropped
                PredObject::from_box(1, g, 0.9),                        // other class: FP
                PredObject::from_box(0, bx(60.0, 60.0, 5.0, 5.0), 0.8), // in the crowd: ignored
            ],
        );
        let m = match_image(&im, &MatchParams::default());
        assert!(m.matches.is_empty());
        assert_eq!(m.false_positives, vec![1]);
        assert_eq!(m.ignored, vec![2]);
        assert_eq!(m.missed, vec![0]);
    }

    #[test]
    fn picks_the_best_overlap() {
        let im = image(
            vec![
                GtObject::from_box(1, 0, bx(0.0, 0.0, 10.0, 10.0)),
                GtObject::from_box(2, 0, bx(2.0, 0.0, 10.0, 10.0)),
            ],
            vec![PredObject::from_box(0, bx(2.0, 0.0, 10.0, 10.0), 0.9)],
        );
        let m = match_image(&im, &MatchParams::default());
        assert_eq!(m.matches[0].gt, 1);
        assert_eq!(m.missed, vec![0]);
    }
}

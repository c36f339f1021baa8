//! Mean mask IoU over matched pairs, at the original image resolution.

use serde::{Deserialize, Serialize};

use super::error::EvalError;
use super::matching::ImageMatches;
use super::types::ImageEval;

/// Mean `|A∩B| / |A∪B|` of matched prediction/ground-truth masks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MaskIouSummary {
    /// Matched pairs where both sides have a mask.
    pub pairs: usize,
    /// Mean IoU over those pairs.
    pub mean_iou: f64,
    /// Per class `(class_id, pairs, mean IoU)`, classes with at least one pair.
    pub per_class: Vec<ClassMaskIou>,
}

/// One class's mean mask IoU.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ClassMaskIou {
    /// Class id.
    pub class_id: usize,
    /// Pairs with both masks.
    pub pairs: usize,
    /// Mean IoU.
    pub mean_iou: f64,
}

/// Mask IoU of the box-matched pairs (`matches[i]` of `images[i]`). Both masks are
/// rasterised at the image's `width × height` (polygons as pycocotools does); pairs where
/// either side has no mask are skipped; `None` when no pair has both.
pub fn mean_mask_iou(
    images: &[ImageEval],
    matches: &[ImageMatches],
) -> Result<Option<MaskIouSummary>, EvalError> {
    let mut by_class: std::collections::BTreeMap<usize, (usize, f64)> = Default::default();
    for (im, m) in images.iter().zip(matches) {
        let (h, w) = (im.truth.height, im.truth.width);
        for pair in &m.matches {
            let gt = &im.truth.objects[pair.gt];
            let pred = &im.predictions[pair.pred];
            let (Some(gs), Some(ps)) = (&gt.segmentation, &pred.segmentation) else {
                continue;
            };
            let (g, p) = (gs.to_rle(h, w)?, ps.to_rle(h, w)?);
            let (inter, union) = p.overlap_px(&g).ok_or_else(|| {
                EvalError::Inconsistent(format!("masks of different sizes in image {}", im.truth.file_name))
            })?;
            let iou = if union == 0 { 0.0 } else { inter as f64 / union as f64 };
            let e = by_class.entry(gt.class_id).or_default();
            e.0 += 1;
            e.1 += iou;
        }
    }
    let pairs: usize = by_class.values().map(|v| v.0).sum();
    if pairs == 0 {
        return Ok(None);
    }
    let total: f64 = by_class.values().map(|v| v.1).sum();
    Ok(Some(MaskIouSummary {
        pairs,
        mean_iou: total / pairs as f64,
        per_class: by_class
            .into_iter()
            .map(|(class_id, (n, s))| ClassMaskIou { class_id, pairs: n, mean_iou: s / n as f64 })
            .collect(),
    }))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::eval::matching::{MatchParams, match_dataset};
    use crate::eval::types::{BoxXywh, GtObject, ImageTruth, PredObject, Segmentation};

    #[test]
    fn half_overlapping_squares() {
        // gt covers pixels x 0..4, prediction x 2..6, both rows 0..4: IoU = 8/24.
        let square = |x0: f64| {
            Segmentation::Polygons(vec![vec![x0 - 0.5, -0.5, x0 + 3.5, -0.5, x0 + 3.5, 3.5, x0 - 0.5, 3.5]])
        };
        let mut g = GtObject::from_box(1, 0, BoxXywh { x: 0.0, y: 0.0, w: 4.0, h: 4.0 });
        g.segmentation = Some(square(0.0));
        let mut p = PredObject::from_box(0, BoxXywh { x: 0.5, y: 0.0, w: 4.0, h: 4.0 }, 0.9);
        p.segmentation = Some(square(2.0));
        let images = [ImageEval {
            truth: ImageTruth { image_id: 1, file_name: "a".into(), width: 10, height: 8, objects: vec![g] },
            predictions: vec![p],
        }];
        let m = match_dataset(&images, &MatchParams::default());
        let s = mean_mask_iou(&images, &m).unwrap().unwrap();
        assert_eq!(s.pairs, 1);
        assert_eq!(s.mean_iou, 8.0 / 24.0);
        assert_eq!(s.per_class[0].class_id, 0);
    }
}

//! PCK@α: the share of labelled keypoints predicted within `α · norm` pixels.
//!
//! A ground-truth keypoint with `v > 0` counts; `v = 0` (not labelled) is excluded. It is
//! correct when `‖pred − gt‖ / norm < α` (strict). Predictions are paired with ground
//! truth by the box matching of [`super::matching`] (same class, box IoU ≥ 0.5, greedy
//! by descending score, predictions below the matching confidence dropped); the
//! labelled keypoints of an unmatched object, or of a match whose prediction has no
//! keypoints, count as incorrect. Crowd objects are not scored. The prediction's own
//! keypoint confidence is not read.
//!
//! The normalisation `norm` is per object, from the ground truth:
//! - [`PckNorm::BboxMaxSide`]: `max(w, h)` of the ground-truth box (pixels);
//! - [`PckNorm::SkeletonLength`]: the sum of the lengths of the skeleton's segments
//!   between ground-truth keypoints (pixels) — what seed 003 (TomatoPoseNet) reports as
//!   "d, the length of the tomato skeleton"; for its 4 keypoints (0 branch point,
//!   1 abscission, 2 calyx, 3 fruit centre) the chain 0-1, 1-2, 2-3
//!   ([`PckNorm::tomato_skeleton`]). A segment with an unlabelled end is left out.
//!
//! An object whose norm is not positive (a skeleton with no complete segment) cannot be
//! scored: it is counted in [`PckReport::objects_without_norm`] and left out.

use serde::{Deserialize, Serialize};

use super::matching::ImageMatches;
use super::types::{ImageEval, KeypointXyv};

/// How distances are normalised.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PckNorm {
    /// `max(w, h)` of the ground-truth box.
    BboxMaxSide,
    /// Sum of the ground-truth skeleton's segment lengths; edges are keypoint index pairs.
    SkeletonLength {
        /// Segments `[a, b]`, 0-based keypoint indices.
        edges: Vec<[usize; 2]>,
    },
}

impl PckNorm {
    /// Seed 003's tomato skeleton: branch point – abscission – calyx – fruit centre.
    pub fn tomato_skeleton() -> Self {
        PckNorm::SkeletonLength { edges: vec![[0, 1], [1, 2], [2, 3]] }
    }

    /// A short human description (`"bbox max side"`, `"skeleton 0-1 1-2 2-3"`).
    pub fn describe(&self) -> String {
        match self {
            PckNorm::BboxMaxSide => "bbox max side".into(),
            PckNorm::SkeletonLength { edges } => {
                let e: Vec<String> = edges.iter().map(|[a, b]| format!("{a}-{b}")).collect();
                format!("skeleton {}", e.join(" "))
            }
        }
    }

    /// The norm of one ground-truth object, pixels; `None` when not positive.
    pub fn norm_px(&self, bbox_w_px: f64, bbox_h_px: f64, keypoints: &[KeypointXyv]) -> Option<f64> {
        let n = match self {
            PckNorm::BboxMaxSide => bbox_w_px.max(bbox_h_px),
            PckNorm::SkeletonLength { edges } => edges
                .iter()
                .filter_map(|&[a, b]| {
                    let (p, q) = (keypoints.get(a)?, keypoints.get(b)?);
                    (p.is_labelled() && q.is_labelled()).then(|| (p.x - q.x).hypot(p.y - q.y))
                })
                .sum(),
        };
        (n.is_finite() && n > 0.0).then_some(n)
    }
}

/// PCK settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PckParams {
    /// Threshold α as a fraction of the norm (default 0.05).
    pub alpha: f64,
    /// Normalisation (default [`PckNorm::BboxMaxSide`], which needs no skeleton; use
    /// [`PckNorm::tomato_skeleton`] to compare with seed 003).
    pub norm: PckNorm,
}

impl Default for PckParams {
    fn default() -> Self {
        Self { alpha: 0.05, norm: PckNorm::BboxMaxSide }
    }
}

/// One keypoint's PCK.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeypointPck {
    /// Keypoint index.
    pub index: usize,
    /// Keypoint name (`kp{index}` when the dataset names none).
    pub name: String,
    /// Correct predictions.
    pub correct: usize,
    /// Labelled ground-truth keypoints scored.
    pub total: usize,
    /// `correct / total`, −1 when `total` is 0.
    pub pck: f64,
}

/// PCK of a dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PckReport {
    /// The settings used.
    pub params: PckParams,
    /// Per keypoint.
    pub per_keypoint: Vec<KeypointPck>,
    /// Correct over all keypoints.
    pub correct: usize,
    /// Scored over all keypoints.
    pub total: usize,
    /// `correct / total`, −1 when `total` is 0.
    pub pck: f64,
    /// Ground-truth objects with keypoints left out for want of a positive norm.
    pub objects_without_norm: usize,
}

/// PCK over a dataset (`matches[i]` of `images[i]`); `None` when no ground truth has
/// keypoints.
pub fn pck(
    images: &[ImageEval],
    matches: &[ImageMatches],
    keypoint_names: &[String],
    params: &PckParams,
) -> Option<PckReport> {
    let k = images
        .iter()
        .flat_map(|im| im.truth.objects.iter().filter_map(|g| g.keypoints.as_ref().map(Vec::len)))
        .max()?;
    let mut correct = vec![0usize; k];
    let mut total = vec![0usize; k];
    let mut objects_without_norm = 0;
    for (im, m) in images.iter().zip(matches) {
        for (g, gt) in im.truth.objects.iter().enumerate() {
            let Some(gt_kps) = gt.keypoints.as_ref().filter(|_| !gt.iscrowd) else {
                continue;
            };
            let Some(norm) = params.norm.norm_px(gt.bbox.w, gt.bbox.h, gt_kps) else {
                objects_without_norm += 1;
                continue;
            };
            let pred_kps =
                m.matches.iter().find(|x| x.gt == g).and_then(|x| im.predictions[x.pred].keypoints.as_ref());
            for (j, kp) in gt_kps.iter().enumerate().filter(|(_, kp)| kp.is_labelled()) {
                total[j] += 1;
                let hit = pred_kps
                    .and_then(|p| p.get(j))
                    .is_some_and(|p| (p.x - kp.x).hypot(p.y - kp.y) / norm < params.alpha);
                correct[j] += usize::from(hit);
            }
        }
    }
    let ratio = |c: usize, t: usize| if t == 0 { -1.0 } else { c as f64 / t as f64 };
    let (c_all, t_all) = (correct.iter().sum(), total.iter().sum());
    Some(PckReport {
        params: params.clone(),
        per_keypoint: (0..k)
            .map(|j| KeypointPck {
                index: j,
                name: keypoint_names.get(j).cloned().unwrap_or_else(|| format!("kp{j}")),
                correct: correct[j],
                total: total[j],
                pck: ratio(correct[j], total[j]),
            })
            .collect(),
        correct: c_all,
        total: t_all,
        pck: ratio(c_all, t_all),
        objects_without_norm,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::eval::matching::{MatchParams, match_dataset};
    use crate::eval::types::{BoxXywh, GtObject, ImageTruth, PredObject};

    fn kp(x: f64, y: f64, v: f64) -> KeypointXyv {
        KeypointXyv { x, y, v }
    }

    /// One tomato: box 100×200 px; gt keypoints on a vertical chain 0→1→2→3 with segment
    /// lengths 30, 40, 50 (skeleton 120 px); keypoint 3 not labelled in the first object.
    fn dataset(pred_offsets_px: [f64; 4]) -> Vec<ImageEval> {
        let b = BoxXywh { x: 0.0, y: 0.0, w: 100.0, h: 200.0 };
        let gt_kps = vec![kp(50.0, 0.0, 2.0), kp(50.0, 30.0, 2.0), kp(50.0, 70.0, 1.0), kp(50.0, 120.0, 2.0)];
        let mut g = GtObject::from_box(1, 0, b);
        g.keypoints = Some(gt_kps.clone());
        let mut p = PredObject::from_box(0, b, 0.9);
        p.keypoints =
            Some(gt_kps.iter().zip(pred_offsets_px).map(|(k, dx)| kp(k.x + dx, k.y, 0.8)).collect());
        // A second object, unmatched: its labelled keypoints count as wrong.
        let mut g2 = GtObject::from_box(2, 0, BoxXywh { x: 300.0, y: 0.0, w: 50.0, h: 50.0 });
        g2.keypoints =
            Some(vec![kp(310.0, 10.0, 2.0), kp(0.0, 0.0, 0.0), kp(0.0, 0.0, 0.0), kp(0.0, 0.0, 0.0)]);
        vec![ImageEval {
            truth: ImageTruth {
                image_id: 1,
                file_name: "t.png".into(),
                width: 640,
                height: 480,
                objects: vec![g, g2],
            },
            predictions: vec![p],
        }]
    }

    fn run(images: &[ImageEval], norm: PckNorm) -> PckReport {
        let m = match_dataset(images, &MatchParams::default());
        pck(images, &m, &[], &PckParams { alpha: 0.05, norm }).unwrap()
    }

    #[test]
    fn bbox_max_side_norm() {
        // norm 200 px → threshold 10 px: offsets 0, 9.9, 10 (not < 10), 30.
        let r = run(&dataset([0.0, 9.9, 10.0, 30.0]), PckNorm::BboxMaxSide);
        assert_eq!(
            r.per_keypoint.iter().map(|k| (k.correct, k.total)).collect::<Vec<_>>(),
            vec![(1, 2), (1, 1), (0, 1), (0, 1)]
        );
        assert_eq!((r.correct, r.total), (2, 5));
        assert_eq!(r.pck, 0.4);
    }

    #[test]
    fn skeleton_length_norm() {
        // Skeleton 30 + 40 + 50 = 120 px → threshold 6 px: offsets 5.9 ✓, 6 ✗, 0 ✓, 0 ✓.
        // The second object's skeleton has no complete segment: left out.
        let r = run(&dataset([5.9, 6.0, 0.0, 0.0]), PckNorm::tomato_skeleton());
        assert_eq!((r.correct, r.total), (3, 4));
        assert_eq!(r.objects_without_norm, 1);
        assert_eq!(r.per_keypoint[1].pck, 0.0);
    }

    #[test]
    fn skeleton_skips_segments_with_an_unlabelled_end() {
        let kps = [kp(0.0, 0.0, 2.0), kp(3.0, 4.0, 2.0), kp(0.0, 0.0, 0.0), kp(9.0, 9.0, 2.0)];
        assert_eq!(PckNorm::tomato_skeleton().norm_px(1.0, 1.0, &kps), Some(5.0));
        assert_eq!(PckNorm::BboxMaxSide.norm_px(3.0, 7.0, &kps), Some(7.0));
        assert_eq!(PckNorm::tomato_skeleton().describe(), "skeleton 0-1 1-2 2-3");
    }

    #[test]
    fn no_keypoints_no_report() {
        let im = ImageEval {
            truth: ImageTruth { image_id: 1, file_name: "a".into(), width: 1, height: 1, objects: vec![] },
            predictions: vec![],
        };
        assert!(pck(&[im], &[ImageMatches::default()], &[], &PckParams::default()).is_none());
    }
}

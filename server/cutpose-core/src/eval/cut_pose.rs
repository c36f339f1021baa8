//! Cut-pose errors against 3D truth: position (mm), pedicel direction (°), yaw and pitch
//! (°), summarised as mean (the MAE of seed 003), median, 90th percentile and maximum.
//!
//! Seed 003 reports, over 30 real tomatoes, yaw MAE 2.98° (max 5.38°) and pitch MAE
//! 3.54° (max 6.10°); [`CutPoseReport`] gives the same statistics.

use serde::{Deserialize, Serialize};

use super::matching::ImageMatches;
use super::types::{CutPoseRecord, ImageEval};

/// The errors of one predicted cut pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CutPoseError {
    /// Euclidean distance between the cut points, millimetres.
    pub position_mm: f64,
    /// Angle between the pedicel directions, degrees in `[0, 180]`: both are oriented
    /// calyx → abscission, so a reversed direction is a 180° error, not 0°. NaN when a
    /// direction has zero length.
    pub direction_deg: f64,
    /// `|yaw_pred − yaw_true|`, wrapped into `[0, 180]`, degrees.
    pub yaw_deg: f64,
    /// `|pitch_pred − pitch_true|`, wrapped into `[0, 180]`, degrees.
    pub pitch_deg: f64,
}

/// The errors of `pred` against `truth`.
pub fn cut_pose_error(truth: &CutPoseRecord, pred: &CutPoseRecord) -> CutPoseError {
    let d: f64 = (0..3).map(|i| (pred.cut_point_m[i] - truth.cut_point_m[i]).powi(2)).sum::<f64>().sqrt();
    let norm = |v: &[f64; 3]| v.iter().map(|c| c * c).sum::<f64>().sqrt();
    let (na, nb) = (norm(&truth.pedicel_direction), norm(&pred.pedicel_direction));
    let direction_deg = if na > 0.0 && nb > 0.0 {
        let dot: f64 =
            (0..3).map(|i| truth.pedicel_direction[i] * pred.pedicel_direction[i]).sum::<f64>() / (na * nb);
        dot.clamp(-1.0, 1.0).acos().to_degrees()
    } else {
        f64::NAN
    };
    let angle_diff = |a: f64, b: f64| {
        let r = (a - b).rem_euclid(360.0);
        r.min(360.0 - r)
    };
    CutPoseError {
        position_mm: d * 1000.0,
        direction_deg,
        yaw_deg: angle_diff(pred.yaw_deg, truth.yaw_deg),
        pitch_deg: angle_diff(pred.pitch_deg, truth.pitch_deg),
    }
}

/// Summary statistics of non-negative errors (non-finite values are left out).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ErrorStats {
    /// Values summarised.
    pub count: usize,
    /// Mean (for absolute errors: the MAE).
    pub mean: f64,
    /// Median (linear interpolation, numpy's default).
    pub median: f64,
    /// 90th percentile (linear interpolation, numpy's default).
    pub p90: f64,
    /// Maximum.
    pub max: f64,
}

/// Statistics of `values`; `None` when none is finite.
pub fn error_stats(values: &[f64]) -> Option<ErrorStats> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let quantile = |q: f64| {
        let pos = q * (n - 1) as f64;
        let lo = pos.floor() as usize;
        let hi = (lo + 1).min(n - 1);
        v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
    };
    Some(ErrorStats {
        count: n,
        mean: v.iter().sum::<f64>() / n as f64,
        median: quantile(0.5),
        p90: quantile(0.9),
        max: v[n - 1],
    })
}

/// Cut-pose errors of a dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CutPoseReport {
    /// Pairs scored (truth and prediction both carry a cut pose).
    pub pairs: usize,
    /// Ground-truth cut poses without a matched prediction that has one.
    pub unmatched_truth: usize,
    /// Position error, millimetres.
    pub position_mm: ErrorStats,
    /// Direction error, degrees (`None` if no pair had usable directions).
    pub direction_deg: Option<ErrorStats>,
    /// Absolute yaw error, degrees.
    pub yaw_deg: ErrorStats,
    /// Absolute pitch error, degrees.
    pub pitch_deg: ErrorStats,
}

/// Statistics over `(truth, prediction)` pairs; `None` when there are none.
pub fn cut_pose_report_from_pairs(
    pairs: &[(CutPoseRecord, CutPoseRecord)],
    unmatched_truth: usize,
) -> Option<CutPoseReport> {
    let errs: Vec<CutPoseError> = pairs.iter().map(|(t, p)| cut_pose_error(t, p)).collect();
    let col = |f: fn(&CutPoseError) -> f64| errs.iter().map(f).collect::<Vec<f64>>();
    Some(CutPoseReport {
        pairs: errs.len(),
        unmatched_truth,
        position_mm: error_stats(&col(|e| e.position_mm))?,
        direction_deg: error_stats(&col(|e| e.direction_deg)),
        yaw_deg: error_stats(&col(|e| e.yaw_deg))?,
        pitch_deg: error_stats(&col(|e| e.pitch_deg))?,
    })
}

/// The box-matched `(truth, prediction)` pairs that both carry a cut pose, in image and
/// match order, and the number of ground-truth objects that carry one.
fn matched_pairs(
    images: &[ImageEval],
    matches: &[ImageMatches],
) -> (Vec<(CutPoseRecord, CutPoseRecord)>, usize) {
    let mut pairs = Vec::new();
    let mut with_truth = 0;
    for (im, m) in images.iter().zip(matches) {
        with_truth += im.truth.objects.iter().filter(|g| g.cut_pose.is_some()).count();
        for x in &m.matches {
            if let (Some(t), Some(p)) = (im.truth.objects[x.gt].cut_pose, im.predictions[x.pred].cut_pose) {
                pairs.push((t, p));
            }
        }
    }
    (pairs, with_truth)
}

/// Cut-pose errors of the box-matched pairs (`matches[i]` of `images[i]`); `None` when
/// no matched pair has a cut pose on both sides.
pub fn cut_pose_report(images: &[ImageEval], matches: &[ImageMatches]) -> Option<CutPoseReport> {
    let (pairs, with_truth) = matched_pairs(images, matches);
    let unmatched = with_truth - pairs.len();
    cut_pose_report_from_pairs(&pairs, unmatched)
}

/// The error of every pair [`cut_pose_report`] summarises, one per pair in image and match
/// order (for histograms, or statistics other than the report's).
pub fn cut_pose_errors(images: &[ImageEval], matches: &[ImageMatches]) -> Vec<CutPoseError> {
    matched_pairs(images, matches).0.iter().map(|(t, p)| cut_pose_error(t, p)).collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn pose(p: [f64; 3], d: [f64; 3], yaw: f64, pitch: f64) -> CutPoseRecord {
        CutPoseRecord { cut_point_m: p, pedicel_direction: d, yaw_deg: yaw, pitch_deg: pitch }
    }

    #[test]
    fn errors_by_hand() {
        let t = pose([0.1, 0.2, 0.5], [0.0, -1.0, 0.0], 10.0, -5.0);
        let p = pose([0.103, 0.204, 0.5], [1.0, -1.0, 0.0], 7.0, -1.0);
        let e = cut_pose_error(&t, &p);
        assert!((e.position_mm - 5.0).abs() < 1e-9);
        assert!((e.direction_deg - 45.0).abs() < 1e-12);
        assert_eq!(e.yaw_deg, 3.0);
        assert_eq!(e.pitch_deg, 4.0);
        // Oriented: a reversed pedicel is 180° off.
        let r = cut_pose_error(&t, &pose(t.cut_point_m, [0.0, 1.0, 0.0], 10.0, -5.0));
        assert_eq!(r.direction_deg, 180.0);
        // Angles wrap: 179° vs −179° is 2° apart.
        assert!(
            (cut_pose_error(
                &pose(t.cut_point_m, t.pedicel_direction, 179.0, 0.0),
                &pose(t.cut_point_m, t.pedicel_direction, -179.0, 0.0)
            )
            .yaw_deg
                - 2.0)
                .abs()
                < 1e-12
        );
    }

    #[test]
    fn stats_match_numpy() {
        // numpy: mean 2.5, median 2.5, percentile(…, 90) = 3.7, max 4.
        let s = error_stats(&[4.0, 1.0, 3.0, 2.0, f64::NAN]).unwrap();
        assert_eq!(s.count, 4);
        assert_eq!(s.mean, 2.5);
        assert_eq!(s.median, 2.5);
        assert!((s.p90 - 3.7).abs() < 1e-12);
        assert_eq!(s.max, 4.0);
        assert!(error_stats(&[]).is_none());
        assert_eq!(error_stats(&[7.0]).unwrap().p90, 7.0);
    }

    #[test]
    fn errors_per_pair_agree_with_the_report() {
        use crate::eval::matching::{MatchParams, match_dataset};
        use crate::eval::types::{BoxXywh, GtObject, ImageTruth, PredObject};
        let b = |x: f64| BoxXywh { x, y: 0.0, w: 10.0, h: 10.0 };
        let mut objects = Vec::new();
        let mut predictions = Vec::new();
        for (i, yaw) in [1.0, 4.0].into_iter().enumerate() {
            let x = 20.0 * i as f64;
            let mut g = GtObject::from_box(i as u64 + 1, 0, b(x));
            g.cut_pose = Some(pose([0.0, 0.0, 0.5], [0.0, -1.0, 0.0], 0.0, 0.0));
            objects.push(g);
            let mut p = PredObject::from_box(0, b(x), 0.9);
            p.cut_pose = Some(pose([0.0, 0.0, 0.5], [0.0, -1.0, 0.0], yaw, 0.0));
            predictions.push(p);
        }
        let images = vec![ImageEval {
            truth: ImageTruth { image_id: 1, file_name: "a.png".into(), width: 100, height: 100, objects },
            predictions,
        }];
        let matches = match_dataset(&images, &MatchParams::default());
        let mut yaws: Vec<f64> = cut_pose_errors(&images, &matches).iter().map(|e| e.yaw_deg).collect();
        yaws.sort_by(f64::total_cmp);
        assert_eq!(yaws, vec![1.0, 4.0]);
        let report = cut_pose_report(&images, &matches).unwrap();
        assert_eq!((report.pairs, report.yaw_deg.mean), (2, 2.5));
    }

    #[test]
    fn zero_direction_is_not_an_angle() {
        let t = pose([0.0; 3], [0.0, 0.0, 0.0], 0.0, 0.0);
        let e = cut_pose_error(&t, &t);
        assert!(e.direction_deg.is_nan());
        let r = cut_pose_report_from_pairs(&[(t, t)], 0).unwrap();
        assert!(r.direction_deg.is_none());
        assert_eq!(r.yaw_deg.max, 0.0);
    }
}

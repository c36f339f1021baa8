//! Ultralytics YOLO label text: one object per line, coordinates normalised to `[0, 1]`
//! by the image width and height.
//!
//! - detect: `cls xc yc w h`
//! - segment: `cls x1 y1 x2 y2 …` (a polygon; the box is its extent)
//! - pose: `cls xc yc w h x1 y1 [v1] x2 y2 [v2] …` (`dims` = 2 or 3 numbers per keypoint)
//!
//! Prediction files (`save_txt` with `save_conf`) append the confidence as the last
//! number; without it a prediction scores 1. Ground-truth visibility is COCO's (0 not
//! labelled, 1 occluded, 2 visible); with `dims = 2` a keypoint at exactly `(0, 0)` is
//! "not labelled" (Ultralytics' padding) and every other one visible. Empty lines and
//! lines starting with `#` are skipped. As Ultralytics does, a detect dataset may carry
//! polygon lines (their extent is the box).

use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use super::error::EvalError;
use super::types::{BoxXywh, GtObject, KeypointXyv, PredObject, Segmentation};

/// Which YOLO label layout a file uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum YoloTask {
    /// `cls xc yc w h`.
    Detect,
    /// `cls x1 y1 x2 y2 …`.
    Segment,
    /// `cls xc yc w h` + keypoints.
    Pose {
        /// Keypoints per object.
        keypoints: usize,
        /// Numbers per keypoint: 2 (`x y`) or 3 (`x y v`).
        dims: usize,
    },
}

/// One parsed line, in pixels.
struct Line {
    class_id: usize,
    bbox: BoxXywh,
    conf: Option<f64>,
    keypoints: Option<Vec<KeypointXyv>>,
    polygon: Option<Vec<f64>>,
}

fn err(line: usize, message: impl Into<String>) -> EvalError {
    EvalError::Yolo { line, message: message.into() }
}

fn parse_lines(
    text: &str,
    width_px: u32,
    height_px: u32,
    task: YoloTask,
    predictions: bool,
) -> Result<Vec<Line>, EvalError> {
    let (w, h) = (f64::from(width_px), f64::from(height_px));
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let n_line = i + 1;
        let raw = raw.trim();
        if raw.is_empty() || raw.starts_with('#') {
            continue;
        }
        let nums: Vec<f64> = raw
            .split_whitespace()
            .map(|f| f.parse::<f64>().map_err(|_| err(n_line, format!("`{f}` is not a number"))))
            .collect::<Result<_, _>>()?;
        if nums.iter().any(|v| !v.is_finite()) {
            return Err(err(n_line, "non-finite number"));
        }
        let cls = nums[0];
        if cls < 0.0 || cls.fract() != 0.0 || cls > u32::MAX as f64 {
            return Err(err(n_line, format!("class `{cls}` is not a non-negative integer")));
        }
        let class_id = cls as usize;
        let rest = &nums[1..];
        let boxed = |v: &[f64]| BoxXywh {
            x: (v[0] - v[2] / 2.0) * w,
            y: (v[1] - v[3] / 2.0) * h,
            w: v[2] * w,
            h: v[3] * h,
        };
        let polygon_line = |v: &[f64], conf: Option<f64>| {
            let poly: Vec<f64> = v.chunks_exact(2).flat_map(|c| [c[0] * w, c[1] * h]).collect();
            let ext = Segmentation::Polygons(vec![poly.clone()]).extent();
            Line {
                class_id,
                bbox: ext.unwrap_or(BoxXywh { x: 0.0, y: 0.0, w: 0.0, h: 0.0 }),
                conf,
                keypoints: None,
                polygon: Some(poly),
            }
        };
        let line = match task {
            YoloTask::Detect | YoloTask::Segment => match rest.len() {
                4 => Line { class_id, bbox: boxed(rest), conf: None, keypoints: None, polygon: None },
                5 if predictions && task == YoloTask::Detect => {
                    Line { class_id, bbox: boxed(rest), conf: Some(rest[4]), keypoints: None, polygon: None }
                }
                n if n >= 6 && n % 2 == 0 => polygon_line(rest, None),
                n if n >= 7 && predictions => polygon_line(&rest[..n - 1], Some(rest[n - 1])),
                n => return Err(err(n_line, format!("{} numbers: not a {task:?} label line", n + 1))),
            },
            YoloTask::Pose { keypoints, dims } => {
                if !(2..=3).contains(&dims) {
                    return Err(err(n_line, format!("keypoint dims must be 2 or 3, not {dims}")));
                }
                let plain = 4 + keypoints * dims;
                let conf = match rest.len() {
                    n if n == plain => None,
                    n if n == plain + 1 && predictions => Some(rest[plain]),
                    n => {
                        return Err(err(
                            n_line,
                            format!(
                                "{} numbers: a pose line with {keypoints}×{dims} keypoints has {}",
                                n + 1,
                                plain + 1
                            ),
                        ));
                    }
                };
                let kps = rest[4..plain]
                    .chunks_exact(dims)
                    .map(|c| {
                        let (x, y) = (c[0] * w, c[1] * h);
                        let v = if dims == 3 {
                            c[2]
                        } else if predictions {
                            1.0
                        } else if c[0] == 0.0 && c[1] == 0.0 {
                            0.0
                        } else {
                            2.0
                        };
                        KeypointXyv { x, y, v }
                    })
                    .collect();
                Line { class_id, bbox: boxed(rest), conf, keypoints: Some(kps), polygon: None }
            }
        };
        out.push(line);
    }
    Ok(out)
}

/// Parses a ground-truth label file of an image `width_px × height_px`. Objects are
/// numbered from 1 in line order.
pub fn parse_yolo_truth(
    text: &str,
    width_px: u32,
    height_px: u32,
    task: YoloTask,
) -> Result<Vec<GtObject>, EvalError> {
    Ok(parse_lines(text, width_px, height_px, task, false)?
        .into_iter()
        .enumerate()
        .map(|(i, l)| {
            let mut g = GtObject::from_box(i as u64 + 1, l.class_id, l.bbox);
            g.keypoints = l.keypoints;
            g.segmentation = l.polygon.map(|p| Segmentation::Polygons(vec![p]));
            g
        })
        .collect())
}

/// Parses a prediction label file (optional trailing confidence; 1 when absent).
pub fn parse_yolo_predictions(
    text: &str,
    width_px: u32,
    height_px: u32,
    task: YoloTask,
) -> Result<Vec<PredObject>, EvalError> {
    Ok(parse_lines(text, width_px, height_px, task, true)?
        .into_iter()
        .map(|l| {
            let mut p = PredObject::from_box(l.class_id, l.bbox, l.conf.unwrap_or(1.0));
            p.keypoints = l.keypoints;
            p.segmentation = l.polygon.map(|p| Segmentation::Polygons(vec![p]));
            p
        })
        .collect())
}

/// `%g`-like short form of a normalised coordinate (6 decimals, trailing zeros dropped).
fn num(v: f64) -> String {
    let s = format!("{v:.6}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".into() } else { s.into() }
}

/// Writes predictions as YOLO label lines (normalised by `width_px × height_px`), the
/// confidence last when `with_conf`. Segment lines need polygon masks (all parts of a
/// multi-part mask are written as one outline); keypoints are written with 3 numbers
/// (`x y conf`) when `dims` is 3.
pub fn write_yolo_labels(
    preds: &[PredObject],
    width_px: u32,
    height_px: u32,
    task: YoloTask,
    with_conf: bool,
) -> Result<String, EvalError> {
    let (w, h) = (f64::from(width_px), f64::from(height_px));
    let mut out = String::new();
    for (i, p) in preds.iter().enumerate() {
        let mut fields: Vec<String> = vec![p.class_id.to_string()];
        match task {
            YoloTask::Detect | YoloTask::Pose { .. } => {
                let b = &p.bbox;
                fields.extend([(b.x + b.w / 2.0) / w, (b.y + b.h / 2.0) / h, b.w / w, b.h / h].map(num));
                if let YoloTask::Pose { keypoints, dims } = task {
                    let kps = p.keypoints.as_deref().unwrap_or(&[]);
                    if kps.len() != keypoints {
                        return Err(err(
                            i + 1,
                            format!("prediction has {} keypoints, not {keypoints}", kps.len()),
                        ));
                    }
                    for k in kps {
                        fields.push(num(k.x / w));
                        fields.push(num(k.y / h));
                        if dims == 3 {
                            fields.push(num(k.v));
                        }
                    }
                }
            }
            YoloTask::Segment => match &p.segmentation {
                Some(Segmentation::Polygons(parts)) => {
                    for c in parts.iter().flat_map(|part| part.chunks_exact(2)) {
                        fields.push(num(c[0] / w));
                        fields.push(num(c[1] / h));
                    }
                }
                _ => return Err(err(i + 1, "a segment line needs a polygon mask")),
            },
        }
        if with_conf {
            fields.push(num(p.score));
        }
        let _ = writeln!(out, "{}", fields.join(" "));
    }
    Ok(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn detect_truth_and_predictions() {
        let text = "0 0.5 0.5 0.25 0.5\n\n# comment\n1 0.1 0.2 0.1 0.2\n";
        let g = parse_yolo_truth(text, 640, 480, YoloTask::Detect).unwrap();
        assert_eq!(g.len(), 2);
        assert_eq!(g[0].bbox, BoxXywh { x: 240.0, y: 120.0, w: 160.0, h: 240.0 });
        assert_eq!((g[0].id, g[1].id, g[1].class_id), (1, 2, 1));
        assert_eq!(g[0].area_px2, 160.0 * 240.0);
        let p =
            parse_yolo_predictions("0 0.5 0.5 0.25 0.5 0.87\n2 0.5 0.5 0.1 0.1", 640, 480, YoloTask::Detect)
                .unwrap();
        assert_eq!(p[0].score, 0.87);
        assert_eq!(p[1].score, 1.0);
        // A confidence is refused in ground truth.
        assert!(parse_yolo_truth("0 0.5 0.5 0.25 0.5 0.87", 640, 480, YoloTask::Detect).is_err());
    }

    #[test]
    fn malformed_lines_name_the_line() {
        let e = parse_yolo_truth("0 0.5 0.5 0.2 0.2\n0 0.5 x 0.2 0.2", 10, 10, YoloTask::Detect).unwrap_err();
        assert!(matches!(e, EvalError::Yolo { line: 2, .. }), "{e}");
        assert!(parse_yolo_truth("-1 0.5 0.5 0.2 0.2", 10, 10, YoloTask::Detect).is_err());
        assert!(parse_yolo_truth("0.5 0.5 0.5 0.2 0.2", 10, 10, YoloTask::Detect).is_err());
        assert!(parse_yolo_truth("0 0.5 0.5", 10, 10, YoloTask::Detect).is_err());
    }

    #[test]
    fn pose_lines_with_visibility_and_conf() {
        let task = YoloTask::Pose { keypoints: 4, dims: 3 };
        let line = "0 0.5 0.5 0.2 0.4 0.5 0.3 2 0.5 0.4 2 0.52 0.5 1 0 0 0";
        let g = parse_yolo_truth(line, 100, 200, task).unwrap();
        let k = g[0].keypoints.as_ref().unwrap();
        assert_eq!(k[0], KeypointXyv { x: 50.0, y: 60.0, v: 2.0 });
        assert_eq!(k[2].v, 1.0);
        assert!(!k[3].is_labelled());
        let p = parse_yolo_predictions(&format!("{line} 0.66"), 100, 200, task).unwrap();
        assert_eq!(p[0].score, 0.66);
        // dims 2: (0, 0) is not labelled.
        let g2 = parse_yolo_truth(
            "0 0.5 0.5 0.2 0.4 0.5 0.3 0 0",
            100,
            200,
            YoloTask::Pose { keypoints: 2, dims: 2 },
        )
        .unwrap();
        let k2 = g2[0].keypoints.as_ref().unwrap();
        assert_eq!((k2[0].v, k2[1].v), (2.0, 0.0));
        assert!(parse_yolo_truth("0 0.5 0.5 0.2 0.4 0.5 0.3", 100, 200, task).is_err());
    }

    #[test]
    fn segment_lines_give_polygon_and_extent() {
        let g = parse_yolo_truth("3 0.1 0.1 0.5 0.1 0.5 0.6", 200, 100, YoloTask::Segment).unwrap();
        assert_eq!(g[0].bbox, BoxXywh::from_corners(20.0, 10.0, 100.0, 60.0));
        assert_eq!(
            g[0].segmentation,
            Some(Segmentation::Polygons(vec![vec![20.0, 10.0, 100.0, 10.0, 100.0, 60.0]]))
        );
        let p = parse_yolo_predictions("3 0.1 0.1 0.5 0.1 0.5 0.6 0.9", 200, 100, YoloTask::Segment).unwrap();
        assert_eq!(p[0].score, 0.9);
        // Detect datasets may hold polygon lines too.
        assert_eq!(
            parse_yolo_truth("3 0.1 0.1 0.5 0.1 0.5 0.6", 200, 100, YoloTask::Detect).unwrap()[0].bbox,
            g[0].bbox
        );
    }

    #[test]
    fn writer_round_trips() {
        let task = YoloTask::Pose { keypoints: 2, dims: 3 };
        let text = "1 0.5 0.25 0.2 0.1 0.45 0.2 0.9 0.55 0.3 0.8 0.75\n";
        let p = parse_yolo_predictions(text, 640, 480, task).unwrap();
        assert_eq!(write_yolo_labels(&p, 640, 480, task, true).unwrap(), text);
        let d = parse_yolo_predictions("0 0.5 0.5 0.25 0.5 0.875", 640, 480, YoloTask::Detect).unwrap();
        assert_eq!(write_yolo_labels(&d, 640, 480, YoloTask::Detect, false).unwrap(), "0 0.5 0.5 0.25 0.5\n");
        assert!(write_yolo_labels(&d, 640, 480, YoloTask::Segment, false).is_err());
    }
}

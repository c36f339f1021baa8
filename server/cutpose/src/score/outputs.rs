//! Outputs derived from the journal: the per-target CSV, Ultralytics `labels/*.txt`, and
//! COCO-format `predictions.json`, and `tracks.csv`: the frames as one sequence, targets
//! tracked across them with the stream tracker (seed 001's multi-frame selection for grape
//! targets, then the low-pass).

use std::path::Path;

use cutpose_core::eval::CocoDataset;

use super::gt::CocoIds;
use super::journal::{FrameRecord, write_atomic};

/// One CSV row per target.
pub fn write_csv(records: &[FrameRecord], path: &Path) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record([
        "frame",
        "target",
        "class",
        "score",
        "x1",
        "y1",
        "x2",
        "y2",
        "cut_x_m",
        "cut_y_m",
        "cut_z_m",
        "yaw_deg",
        "pitch_deg",
        "method",
        "fruit_radius_px",
        "fruit_radius_mm",
        "reason",
        "fruit_x_m",
        "fruit_y_m",
        "fruit_z_m",
        "fruit_radius_m",
        "approach_x",
        "approach_y",
        "approach_z",
    ])?;
    let num = |v: Option<f64>| v.map(|x| format!("{x:.6}")).unwrap_or_default();
    for r in records {
        for (i, t) in r.targets.iter().enumerate() {
            // Apple targets have a grasp pose instead: its point is the fruit's centre.
            let pose = t.cut_pose.as_ref().or(t.grasp_pose.as_ref());
            let (fruit, grasp) = (t.fruit.as_ref(), t.grasp_pose.as_ref());
            let extra = |k: &str| t.extra.get(k).and_then(serde_json::Value::as_f64);
            w.write_record([
                r.frame.clone(),
                i.to_string(),
                t.class.clone(),
                format!("{:.5}", t.score),
                format!("{:.2}", t.bbox[0]),
                format!("{:.2}", t.bbox[1]),
                format!("{:.2}", t.bbox[2]),
                format!("{:.2}", t.bbox[3]),
                num(pose.map(|p| p.position[0])),
                num(pose.map(|p| p.position[1])),
                num(pose.map(|p| p.position[2])),
                num(pose.map(|p| p.yaw_deg)),
                num(pose.map(|p| p.pitch_deg)),
                pose.map(|p| p.method.to_string()).unwrap_or_default(),
                num(extra("fruit_radius_px")),
                num(extra("fruit_radius_mm")),
                t.reason.clone().unwrap_or_default(),
                num(fruit.map(|f| f.center[0])),
                num(fruit.map(|f| f.center[1])),
                num(fruit.map(|f| f.center[2])),
                num(fruit.map(|f| f.radius_m)),
                num(grasp.map(|g| g.direction[0])),
                num(grasp.map(|g| g.direction[1])),
                num(grasp.map(|g| g.direction[2])),
            ])?;
        }
    }
    write_atomic(path, &w.into_inner()?)
}

/// Apple: one CSV row per obstacle box (camera frame, metres).
pub fn write_obstacles(records: &[FrameRecord], path: &Path) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record([
        "frame", "obstacle", "min_x_m", "min_y_m", "min_z_m", "max_x_m", "max_y_m", "max_z_m", "points",
    ])?;
    for r in records {
        for (i, o) in r.obstacles.iter().enumerate() {
            let mut row = vec![r.frame.clone(), i.to_string()];
            row.extend(o.min.iter().chain(&o.max).map(|v| format!("{v:.4}")));
            row.push(o.points.to_string());
            w.write_record(&row)?;
        }
    }
    write_atomic(path, &w.into_inner()?)
}

/// Ultralytics-style `labels/<stem>.txt`: `cls xc yc w h conf`, normalised, one per target;
/// frames in sub-folders keep their relative folders.
pub fn write_labels(records: &[FrameRecord], dir: &Path) -> anyhow::Result<()> {
    for r in records.iter().filter(|r| r.error.is_none() && r.width > 0 && r.height > 0) {
        let (w, h) = (f64::from(r.width), f64::from(r.height));
        let mut text = String::new();
        for t in &r.targets {
            let [x1, y1, x2, y2] = t.bbox;
            text.push_str(&format!(
                "{} {:.6} {:.6} {:.6} {:.6} {:.5}\n",
                t.class_id,
                (x1 + x2) / 2.0 / w,
                (y1 + y2) / 2.0 / h,
                (x2 - x1) / w,
                (y2 - y1) / h,
                t.score
            ));
        }
        let rel = Path::new(&r.frame).with_extension("txt");
        let path = dir.join(rel);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent)?;
        }
        write_atomic(&path, text.as_bytes())?;
    }
    Ok(())
}

/// COCO results format: `[{image_id, file_name, category_id, category, bbox: [x, y, w, h],
/// score, keypoints?}]`. Without a COCO ground truth `image_id` is the frame's index in key
/// order and `category_id` the model's class id. With one (`--gt coco.json`), the ids are
/// the ground truth's, so pycocotools' `COCO.loadRes` takes the file as it is: frames the
/// ground truth does not list and classes without a category are left out (loadRes
/// refuses results on images it does not know). Returns how many targets were left out.
pub fn write_coco_predictions(
    records: &[FrameRecord],
    gt: Option<(&CocoDataset, &CocoIds)>,
    path: &Path,
) -> anyhow::Result<usize> {
    let mut out = Vec::new();
    let mut left_out = 0usize;
    for (index, r) in records.iter().enumerate() {
        let image_id = match gt {
            Some((dataset, _)) => match CocoIds::image(dataset, r) {
                Some(truth) => truth.image_id,
                None => {
                    left_out += r.targets.len();
                    continue;
                }
            },
            None => index as u64,
        };
        for t in &r.targets {
            let category_id = match gt {
                Some((_, ids)) => match ids.category(t.class_id) {
                    Some(c) => c,
                    None => {
                        left_out += 1;
                        continue;
                    }
                },
                None => t.class_id,
            };
            let [x1, y1, x2, y2] = t.bbox;
            let mut det = serde_json::json!({
                "image_id": image_id,
                "file_name": r.frame,
                "category_id": category_id,
                "category": t.class,
                "bbox": [x1, y1, x2 - x1, y2 - y1],
                "score": t.score,
            });
            if !t.keypoints.is_empty() {
                let kps: Vec<f64> = t.keypoints.iter().flat_map(|k| [k.uv[0], k.uv[1], k.score]).collect();
                det["keypoints"] = serde_json::json!(kps);
            }
            out.push(det);
        }
    }
    write_atomic(path, &serde_json::to_vec_pretty(&out)?)?;
    Ok(left_out)
}

/// Follows targets across the frames (in key order) with the stream tracker and writes one
/// row per target with its track, filtered cut point and time: the frames' stamps when every
/// frame has one (recordings), else `1/fps` s apart.
pub fn write_tracks(records: &[FrameRecord], fps: f64, path: &Path) -> anyhow::Result<()> {
    use cutpose_core::track::{Observation, Tracker, TrackerConfig};

    let dt = if fps.is_finite() && fps > 0.0 { 1.0 / fps } else { 1.0 / 30.0 };
    let ok = || records.iter().filter(|r| r.error.is_none());
    let first_stamp = ok().map(|r| r.stamp_ns).min().flatten().filter(|_| ok().all(|r| r.stamp_ns.is_some()));
    let time_of = |k: usize, r: &FrameRecord| match (first_stamp, r.stamp_ns) {
        (Some(t0), Some(t)) => t.saturating_sub(t0) as f64 / 1e9,
        _ => k as f64 * dt,
    };
    let mut tracker = Tracker::new(TrackerConfig::default());
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record([
        "frame",
        "target",
        "track_id",
        "consecutive_frames",
        "method",
        "raw_x_m",
        "raw_y_m",
        "raw_z_m",
        "filtered_x_m",
        "filtered_y_m",
        "filtered_z_m",
        "time_s",
    ])?;
    let num = |v: Option<f64>| v.map(|x| format!("{x:.6}")).unwrap_or_default();
    for (k, r) in records.iter().enumerate().filter(|(_, r)| r.error.is_none()) {
        let observations: Vec<Observation> =
            r.targets.iter().map(|t| Observation::from_target(t, false)).collect();
        let t_s = time_of(k, r);
        let estimates = tracker.update(Some(t_s), &observations);
        for (i, (t, e)) in r.targets.iter().zip(&estimates).enumerate() {
            let raw = e.point_raw;
            let filtered = e.point;
            w.write_record([
                r.frame.clone(),
                i.to_string(),
                e.track_id.to_string(),
                e.consecutive_frames.to_string(),
                t.cut_pose
                    .as_ref()
                    .or(t.grasp_pose.as_ref())
                    .map(|p| p.method.to_string())
                    .unwrap_or_default(),
                num(raw.map(|p| p[0])),
                num(raw.map(|p| p[1])),
                num(raw.map(|p| p[2])),
                num(filtered.map(|p| p[0])),
                num(filtered.map(|p| p[1])),
                num(filtered.map(|p| p[2])),
                format!("{t_s:.6}"),
            ])?;
        }
    }
    write_atomic(path, &w.into_inner()?)
}

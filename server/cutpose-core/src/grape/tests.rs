//! Known-answer tests of the whole pipeline with the colour-segmenter fake and the
//! synthetic scenes of [`super::synthetic`].

use nalgebra::{Point3, Vector3};

use super::synthetic::{ColourSegmenter, SceneKind, layout, planted_spec, scene_camera, standard_scene};
use super::*;
use crate::boxes::BBox;

const MM: f64 = 0.001;

fn run(kind: SceneKind) -> GrapeResult {
    let (frame, det) = standard_scene(kind);
    let engine = ColourSegmenter::new();
    let mut results =
        grape_cut_points(&frame, &[det], &planted_spec("seg", 8), &engine, &GrapeParams::default())
            .expect("pipeline");
    assert_eq!(results.len(), 1);
    assert_eq!(engine.runs(), 1);
    results.remove(0)
}

/// The camera-frame point of pixel `(u, v)` at depth `z`.
fn point(u: f64, v: f64, z: f32) -> Point3<f64> {
    scene_camera().deproject(u, v, f64::from(z))
}

fn assert_near(got: &Point3<f64>, want: &Point3<f64>, tol_m: f64) {
    let err = got - want;
    assert!(
        err.iter().all(|e| e.abs() <= tol_m),
        "got {got:?}, want {want:?}, error {:.2?} mm",
        err.iter().map(|e| e / MM).collect::<Vec<_>>()
    );
}

fn check_target_is_clean(r: &GrapeResult) {
    let pose = r.target.cut_pose.as_ref().expect("pose");
    assert!(pose.is_finite());
    let json = serde_json::to_string(&r.target).expect("json");
    assert!(!json.contains("NaN") && !json.contains("inf"), "{json}");
}

#[test]
fn segmented_stem_gives_the_stem_centre() {
    let r = run(SceneKind::StemAndBranch);
    assert_eq!(r.method, Some(GrapeMethod::Segmented), "{:?}", r.target);
    // Analytic: the mean of the stem's pixels at the stem's depth.
    let [u0, v0, u1, v1] = layout::STEM_PX;
    let want = point(f64::from(u0 + u1 - 1) / 2.0, f64::from(v0 + v1 - 1) / 2.0, layout::STEM_Z_M);
    assert_near(&r.cut_point.expect("point"), &want, 2.0 * MM);
    let pose = r.target.cut_pose.as_ref().expect("pose");
    assert_eq!(pose.method, "segmented");
    // The painted stem is vertical at one depth: its principal axis is straight up.
    assert_eq!(r.target.extra["orientation"], "stem-axis-fit");
    assert!(
        (Vector3::from(pose.direction) - Vector3::new(0.0, -1.0, 0.0)).norm() < 0.05,
        "{:?}",
        pose.direction
    );
    assert!(r.target.reason.is_none(), "{:?}", r.target.reason);
    assert!(r.target.extra["stem_pixels"].as_u64().expect("count") > 100);
    check_target_is_clean(&r);
}

#[test]
fn hidden_stem_falls_back_to_grape_and_branch() {
    let r = run(SceneKind::BranchOnly);
    assert_eq!(r.method, Some(GrapeMethod::GrapeBranch), "{:?}", r.target);
    // Analytic: the cluster's top point (top row, centre column, cluster depth) and the
    // branch's nearest point (bottom row, straight above, branch depth); their midpoint.
    let [c0, c1, c2, _] = layout::CLUSTER_PX;
    let u = f64::from(c0 + c2 - 1) / 2.0;
    let top = point(u, f64::from(c1), layout::CLUSTER_Z_M);
    let near = point(u, f64::from(layout::BRANCH_PX[3] - 1), layout::BRANCH_Z_M);
    let want = nalgebra::center(&top, &near);
    assert_near(&r.cut_point.expect("point"), &want, 3.0 * MM);
    assert_eq!(r.target.cut_pose.as_ref().expect("pose").method, "grape-branch");
    assert_eq!(r.target.extra["orientation"], "assumed-vertical");
    assert_eq!(r.target.cut_pose.as_ref().expect("pose").direction, [0.0, -1.0, 0.0]);
    assert!(r.target.reason.as_deref().expect("reason").contains("grape-branch"));
    check_target_is_clean(&r);
}

#[test]
fn cluster_alone_falls_back_to_grape_only() {
    let r = run(SceneKind::ClusterOnly);
    assert_eq!(r.method, Some(GrapeMethod::GrapeOnly), "{:?}", r.target);
    // Analytic: X of the cluster, 15 mm above its top point, Z of the cluster + 45 mm.
    let [c0, c1, c2, _] = layout::CLUSTER_PX;
    let top = point(f64::from(c0 + c2 - 1) / 2.0, f64::from(c1), layout::CLUSTER_Z_M);
    let want = Point3::new(top.x, top.y - 0.015, f64::from(layout::CLUSTER_Z_M) + 0.045);
    assert_near(&r.cut_point.expect("point"), &want, 3.0 * MM);
    assert_eq!(r.target.cut_pose.as_ref().expect("pose").method, "grape-only");
    assert_eq!(r.target.extra["orientation"], "assumed-vertical");
    check_target_is_clean(&r);
}

#[test]
fn many_targets_share_one_run_in_chunks() {
    let (frame, det) = standard_scene(SceneKind::StemAndBranch);
    let engine = ColourSegmenter::new();
    let dets = vec![det; 5];
    let results = grape_cut_points(&frame, &dets, &planted_spec("seg", 2), &engine, &GrapeParams::default())
        .expect("pipeline");
    assert_eq!(results.len(), 5);
    assert_eq!(engine.runs(), 3, "batches of 2, 2, 1");
    let (_, t) =
        grape_cut_points_timed(&frame, &dets, &planted_spec("seg", 2), &engine, &GrapeParams::default())
            .expect("pipeline");
    let stages = t.to_stages("seg");
    assert!(stages.total_of("infer:seg") > 0.0 && stages.total_of("postprocess") > 0.0);
    assert!(results.iter().all(|r| r.method == Some(GrapeMethod::Segmented)));
    let first = results[0].cut_point.expect("point");
    assert!(results.iter().all(|r| r.cut_point == Some(first)), "same ROI, same answer in any batch slot");
}

#[test]
fn degenerate_boxes_are_reported_not_run() {
    let (frame, det) = standard_scene(SceneKind::StemAndBranch);
    let engine = ColourSegmenter::new();
    let empty = Detection { bbox: BBox { x1: 10.0, y1: 10.0, x2: 10.0, y2: 50.0 }, ..det };
    let outside = Detection { bbox: BBox { x1: 900.0, y1: 10.0, x2: 950.0, y2: 50.0 }, ..det };
    let results = grape_cut_points(
        &frame,
        &[empty, det, outside],
        &planted_spec("seg", 8),
        &engine,
        &GrapeParams::default(),
    )
    .expect("pipeline");
    assert_eq!(engine.runs(), 1);
    assert!(results[0].cut_point.is_none() && results[0].target.reason.is_some());
    assert_eq!(results[1].method, Some(GrapeMethod::Segmented));
    assert!(results[2].cut_point.is_none());
    // No detections: no run at all.
    let none = grape_cut_points(&frame, &[], &planted_spec("seg", 8), &engine, &GrapeParams::default());
    assert_eq!(none.expect("pipeline").len(), 0);
    assert_eq!(engine.runs(), 1);
}

#[test]
fn colour_only_frames_give_the_2d_cut_point() {
    let (mut frame, det) = standard_scene(SceneKind::StemAndBranch);
    frame.depth = None;
    let r = grape_cut_points(
        &frame,
        &[det],
        &planted_spec("seg", 8),
        &ColourSegmenter::new(),
        &GrapeParams::default(),
    )
    .expect("pipeline")
    .remove(0);
    assert!(r.cut_point.is_none() && r.target.cut_pose.is_none());
    assert!(r.target.reason.as_deref().expect("reason").contains("no depth"));
    let [u0, v0, u1, v1] = layout::STEM_PX;
    let px = r.cut_point_px.expect("2D cut point");
    assert!(
        (px[0] - f64::from(u0 + u1) / 2.0).abs() < 4.0 && (px[1] - f64::from(v0 + v1) / 2.0).abs() < 6.0,
        "{px:?}"
    );
}

#[test]
fn all_invalid_depth_is_a_reason_not_nan() {
    let (mut frame, det) = standard_scene(SceneKind::StemAndBranch);
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    frame.depth = crate::depth::DepthImage::from_metres(w, h, vec![0.0; w * h]);
    let r = grape_cut_points(
        &frame,
        &[det],
        &planted_spec("seg", 8),
        &ColourSegmenter::new(),
        &GrapeParams::default(),
    )
    .expect("pipeline")
    .remove(0);
    assert!(r.cut_point.is_none() && r.target.cut_pose.is_none());
    let reason = r.target.reason.expect("reason");
    assert!(reason.contains("no valid depth"), "{reason}");
    let json = serde_json::to_string(&r.target.extra).expect("json");
    assert!(!json.contains("NaN"), "{json}");
}

#[test]
fn frame_and_model_errors_are_clear() {
    let (mut frame, det) = standard_scene(SceneKind::ClusterOnly);
    let engine = ColourSegmenter::new();
    let mut spec = planted_spec("seg", 8);
    spec.class_names = vec!["background".into(), "leaf".into(), "stem".into(), "branch".into()];
    let err = grape_cut_points(&frame, &[det], &spec, &engine, &GrapeParams::default())
        .expect_err("no grape class");
    assert!(matches!(err, GrapeError::MissingClass { .. }), "{err}");
    let mut spec = planted_spec("seg", 8);
    spec.class_names.push("extra".into());
    let err =
        grape_cut_points(&frame, &[det], &spec, &engine, &GrapeParams::default()).expect_err("channels");
    assert!(matches!(err, GrapeError::BadOutput { .. }), "{err}");
    frame.depth = crate::depth::DepthImage::from_metres(2, 2, vec![0.5; 4]);
    let err = grape_cut_points(&frame, &[det], &planted_spec("seg", 8), &engine, &GrapeParams::default())
        .expect_err("size");
    assert!(matches!(err, GrapeError::DepthSizeMismatch { .. }), "{err}");
    let bad = GrapeParams { depth_bin_m: 0.0, ..Default::default() };
    assert!(matches!(bad.validate(), Err(GrapeError::InvalidParams(_))));
}

#[test]
fn params_round_trip_through_serde_with_defaults() {
    let p: GrapeParams = serde_json::from_str(r#"{"roi_shift_up": 0.3}"#).expect("params");
    assert_eq!(p.roi_shift_up, 0.3);
    assert_eq!(p.roi_scale, 1.3);
    let back: GrapeParams = serde_json::from_str(&serde_json::to_string(&p).expect("json")).expect("params");
    assert_eq!(back, p);
    assert!(serde_json::from_str::<GrapeParams>(r#"{"roi_scael": 1.0}"#).is_err(), "typos are refused");
}

#[test]
fn selector_and_low_pass_take_pipeline_results() {
    let mut selector = MultiFrameSelector::default();
    let mut lpf = LowPass::default();
    for (i, kind) in
        [SceneKind::ClusterOnly, SceneKind::BranchOnly, SceneKind::StemAndBranch].into_iter().enumerate()
    {
        let r = run(kind);
        selector.push_result(&r);
        let sel = selector.select().expect("selection");
        let out = lpf.update(sel.point, Some(i as f64 * 0.033)).expect("filtered");
        assert!(out.iter().all(|v| v.is_finite()));
    }
    assert_eq!(selector.select().expect("selection").method, GrapeMethod::Segmented);
}

#[test]
fn roi_padded_above_the_image_still_segments() {
    // Everything 140 rows higher: the ROI starts above row 0 and is padded with black.
    use super::synthetic::{PALETTE, Scene};
    let mut s = Scene::new(640, 480, layout::BACKGROUND_Z_M, scene_camera());
    s.paint(272, 110, 368, 254, PALETTE[1].1, 0.50)
        .paint(230, 40, 410, 60, PALETTE[3].1, 0.54)
        .paint(314, 60, 326, 110, PALETTE[2].1, 0.52)
        .holes(41, 3);
    let det = Detection {
        bbox: BBox { x1: 272.0, y1: 110.0, x2: 368.0, y2: 254.0 },
        score: 0.8,
        class_id: 0,
        index: 0,
    };
    let r = grape_cut_points(
        &s.frame(),
        &[det],
        &planted_spec("seg", 8),
        &ColourSegmenter::new(),
        &GrapeParams::default(),
    )
    .expect("pipeline")
    .remove(0);
    assert!(r.target.extra["roi_px"][1].as_i64().expect("y0") < 0, "{:?}", r.target.extra["roi_px"]);
    assert_eq!(r.method, Some(GrapeMethod::Segmented), "{:?}", r.target);
    assert_near(&r.cut_point.expect("point"), &point(319.5, 84.5, 0.52), 2.0 * MM);
}

#[test]
fn a_slanted_stem_is_rejected_by_the_45_degree_rule() {
    // No stem above the cluster, but a green patch up and to the side of its top point
    // (about 60° off vertical): it is not this cluster's stem, so grape & branch is used.
    use super::synthetic::{PALETTE, Scene};
    let [c0, c1, c2, c3] = layout::CLUSTER_PX;
    let [b0, b1, b2, b3] = layout::BRANCH_PX;
    let mut s = Scene::new(640, 480, layout::BACKGROUND_Z_M, scene_camera());
    s.paint(c0, c1, c2, c3, PALETTE[1].1, layout::CLUSTER_Z_M)
        .paint(b0, b1, b2, b3, PALETTE[3].1, layout::BRANCH_Z_M)
        .paint(370, 205, 400, 235, PALETTE[2].1, 0.52);
    let det = Detection {
        bbox: BBox { x1: c0 as f32, y1: c1 as f32, x2: c2 as f32, y2: c3 as f32 },
        score: 0.9,
        class_id: 0,
        index: 0,
    };
    let r = grape_cut_points(
        &s.frame(),
        &[det],
        &planted_spec("seg", 8),
        &ColourSegmenter::new(),
        &GrapeParams::default(),
    )
    .expect("pipeline")
    .remove(0);
    assert_eq!(r.target.extra["stem_regions"], 1);
    assert_eq!(r.target.extra["stem_regions_kept"], 0);
    assert_eq!(r.target.extra["stem_regions_dropped"]["too_slanted"], 1);
    assert_eq!(r.method, Some(GrapeMethod::GrapeBranch));
}

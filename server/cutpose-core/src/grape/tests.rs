//! Known-answer tests of the whole pipeline with the colour-segmenter fake and the
//! synthetic scenes of [`super::synthetic`].

use nalgebra::{Point3, Vector3};

use super::synthetic::{ColourSegmenter, SceneKind, layout, planted_spec, scene_camera, standard_scene};
use super::*;
use crate::boxes::BBox;

const MM: f64 = 0.001;

/// The pipeline with the default parameters (timings dropped).
fn cut_points(
    frame: &Frame,
    detections: &[Detection],
    seg: &ModelSpec,
    engine: &dyn Engine,
) -> Result<Vec<GrapeResult>, GrapeError> {
    grape_cut_points(frame, detections, seg, engine, &GrapeParams::default(), &mut Timings::default())
}

fn run(kind: SceneKind) -> GrapeResult {
    let (frame, det) = standard_scene(kind);
    let engine = ColourSegmenter::new();
    let mut results = cut_points(&frame, &[det], &planted_spec("seg", 8), &engine).expect("pipeline");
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

/// The cut point of a painted (flat) stem `width_px` wide whose surface centre is
/// `surface`: X and Y within 2 mm of it, Z from the surface to the axis of a round stem as
/// wide (the segmented point lies on the fitted stem axis, behind the surface seen).
fn assert_on_axis(got: &Point3<f64>, surface: &Point3<f64>, width_px: f64) {
    let radius_m = 0.5 * width_px * surface.z / scene_camera().fx;
    let err = got - surface;
    assert!(
        err.x.abs() <= 2.0 * MM && err.y.abs() <= 2.0 * MM && err.z >= -MM && err.z <= radius_m + 1.0 * MM,
        "got {got:?}, surface {surface:?}, radius {:.1} mm, error {:.2?} mm",
        radius_m / MM,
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
    assert_on_axis(&r.cut_point.expect("point"), &want, f64::from(u1 - u0));
    let pose = r.target.cut_pose.as_ref().expect("pose");
    assert_eq!(pose.method, PoseMethod::Segmented);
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
    assert_eq!(r.target.cut_pose.as_ref().expect("pose").method, PoseMethod::GrapeBranch);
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
    assert_eq!(r.target.cut_pose.as_ref().expect("pose").method, PoseMethod::GrapeOnly);
    assert_eq!(r.target.extra["orientation"], "assumed-vertical");
    check_target_is_clean(&r);
}

#[test]
fn many_targets_share_one_run_in_chunks() {
    let (frame, det) = standard_scene(SceneKind::StemAndBranch);
    let engine = ColourSegmenter::new();
    let dets = vec![det; 5];
    let results = cut_points(&frame, &dets, &planted_spec("seg", 2), &engine).expect("pipeline");
    assert_eq!(results.len(), 5);
    assert_eq!(engine.runs(), 3, "batches of 2, 2, 1");
    let mut stages = Timings::default();
    grape_cut_points(&frame, &dets, &planted_spec("seg", 2), &engine, &GrapeParams::default(), &mut stages)
        .expect("pipeline");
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
    let results =
        cut_points(&frame, &[empty, det, outside], &planted_spec("seg", 8), &engine).expect("pipeline");
    assert_eq!(engine.runs(), 1);
    assert!(results[0].cut_point.is_none() && results[0].target.reason.is_some());
    assert_eq!(results[1].method, Some(GrapeMethod::Segmented));
    assert!(results[2].cut_point.is_none());
    // No detections: no run at all.
    let none = cut_points(&frame, &[], &planted_spec("seg", 8), &engine);
    assert_eq!(none.expect("pipeline").len(), 0);
    assert_eq!(engine.runs(), 1);
}

#[test]
fn colour_only_frames_give_the_2d_cut_point() {
    let (mut frame, det) = standard_scene(SceneKind::StemAndBranch);
    frame.depth = None;
    let r = cut_points(&frame, &[det], &planted_spec("seg", 8), &ColourSegmenter::new())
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
    let r = cut_points(&frame, &[det], &planted_spec("seg", 8), &ColourSegmenter::new())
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
    let err = cut_points(&frame, &[det], &spec, &engine).expect_err("no grape class");
    assert!(matches!(err, GrapeError::MissingClass { .. }), "{err}");
    let mut spec = planted_spec("seg", 8);
    spec.class_names.push("extra".into());
    let err = cut_points(&frame, &[det], &spec, &engine).expect_err("channels");
    assert!(matches!(err, GrapeError::BadOutput { .. }), "{err}");
    frame.depth = crate::depth::DepthImage::from_metres(2, 2, vec![0.5; 4]);
    let err = cut_points(&frame, &[det], &planted_spec("seg", 8), &engine).expect_err("size");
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
    let mut lpf = crate::temporal::LowPass::<3>::default();
    for kind in [SceneKind::ClusterOnly, SceneKind::BranchOnly, SceneKind::StemAndBranch] {
        let r = run(kind);
        selector.push_result(&r);
        let sel = selector.select().expect("selection");
        let out = lpf.update(sel.point.into(), 0.033);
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
    let r = cut_points(&s.frame(), &[det], &planted_spec("seg", 8), &ColourSegmenter::new())
        .expect("pipeline")
        .remove(0);
    assert!(r.target.extra["roi_px"][1].as_i64().expect("y0") < 0, "{:?}", r.target.extra["roi_px"]);
    assert_eq!(r.method, Some(GrapeMethod::Segmented), "{:?}", r.target);
    assert_on_axis(&r.cut_point.expect("point"), &point(319.5, 84.5, 0.52), 12.0);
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
    let r = cut_points(&s.frame(), &[det], &planted_spec("seg", 8), &ColourSegmenter::new())
        .expect("pipeline")
        .remove(0);
    assert_eq!(r.target.extra["stem_regions"], 1);
    assert_eq!(r.target.extra["stem_regions_kept"], 0);
    assert_eq!(r.target.extra["stem_regions_dropped"]["too_slanted"], 1);
    assert_eq!(r.method, Some(GrapeMethod::GrapeBranch));
}

mod vineyard_scenes {
    //! Rendered vineyard scenes (`super::super::vineyard`): leaf-hidden stems, wide
    //! shoulders, close stems; known answers from the rendered stem axes.
    use super::*;
    use crate::grape::vineyard::{VineCluster, VineScene, VineSceneKind};

    /// The planted segmenter at 512×512 input: label cells of about 1.5 image pixels on these
    /// ROIs, fine enough for 2–4 mm stems at 0.5 m.
    fn vine_spec() -> ModelSpec {
        let mut spec = planted_spec("seg", 8);
        spec.input_h = 512;
        spec.input_w = 512;
        spec
    }

    /// Each detected cluster's result with its truth.
    fn run_scene(kind: VineSceneKind, seed: u64) -> Vec<(GrapeResult, VineCluster)> {
        let scene = VineScene::render(kind, seed);
        let (dets, idx) = scene.detections();
        let results =
            cut_points(&scene.frame, &dets, &vine_spec(), &ColourSegmenter::new()).expect("pipeline");
        results.into_iter().zip(idx).map(|(r, i)| (r, scene.clusters[i].clone())).collect()
    }

    fn assert_on_stem(r: &GrapeResult, c: &VineCluster, what: &str) {
        assert_eq!(r.method, Some(GrapeMethod::Segmented), "{what}: {:?}", r.target);
        let p = r.cut_point.expect("point");
        assert!(
            c.on_stem(&p),
            "{what}: {:.1} mm from the stem axis (radius {:.1} mm)",
            c.stem_axis_distance_m(&p) / MM,
            c.stem_radius_m / MM
        );
        let pose = r.target.cut_pose.as_ref().expect("pose");
        assert!(pose.position_std_m.expect("std") < 0.002, "{what}: {:?}", pose.position_std_m);
        assert!(pose.support_px.expect("support") >= 10);
        assert_eq!(r.target.extra["unreliable"], false, "{what}");
    }

    fn assert_not_segmented(r: &GrapeResult, what: &str) {
        assert!(r.method.is_some() && r.method != Some(GrapeMethod::Segmented), "{what}: {:?}", r.target);
        assert_eq!(r.target.extra["unreliable"], true, "{what}");
        let reason = r.target.reason.as_deref().expect("reason");
        assert!(reason.starts_with("unreliable: "), "{what}: {reason}");
        let pose = r.target.cut_pose.as_ref().expect("pose");
        assert!(pose.position_std_m.expect("std") > 0.005, "{what}: a fallback is a guess");
    }

    #[test]
    fn visible_stem_is_segmented_on_the_stem() {
        for (r, c) in run_scene(VineSceneKind::Visible, 0) {
            assert_on_stem(&r, &c, "visible");
        }
    }

    #[test]
    fn wide_shouldered_clusters_keep_their_visible_stem() {
        for seed in 0..2 {
            let scene = VineScene::render(VineSceneKind::WideShoulder, seed);
            let c = &scene.clusters[0];
            // The scene is what it claims: the topmost berry pixel is 20+ px beside the stem.
            let cam = scene_camera();
            let (stem_u, _) = cam.project(&c.stem_bottom).expect("in front");
            let berry = super::super::synthetic::PALETTE[1].1;
            let top_u = (0..scene.frame.width())
                .find(|&u| scene.frame.rgb.get_pixel(u, c.bbox.y1 as u32).0 == berry)
                .expect("a berry on the box's top row");
            assert!(
                (f64::from(top_u) - stem_u).abs() > 20.0,
                "seed {seed}: top at {top_u}, stem at {stem_u}"
            );
            for (r, c) in run_scene(VineSceneKind::WideShoulder, seed) {
                assert_on_stem(&r, &c, &format!("wide shoulder, seed {seed}"));
            }
        }
    }

    #[test]
    fn a_leaf_hiding_the_stem_gives_no_segmented_answer() {
        // Seed 0: a neighbour's stem behind, beside the leaf; seed 1: a stem-coloured patch on
        // the cane. Both used to win as `segmented` or be dropped only by chance.
        for seed in 0..2 {
            let results = run_scene(VineSceneKind::LeafHidesStem, seed);
            assert_eq!(results.len(), 1);
            let (r, c) = &results[0];
            assert!(c.stem_hidden);
            assert_not_segmented(r, &format!("leaf, seed {seed}"));
            let reason = r.target.reason.as_deref().expect("reason");
            assert!(reason.contains("not this cluster's stem"), "seed {seed}: {reason}");
            assert!(r.target.extra.contains_key("stem_regions_implausible"), "seed {seed}");
        }
    }

    #[test]
    fn close_stems_each_get_their_own_or_none() {
        // Seed 0: both stems visible, 45–60 mm apart; seed 1: a leaf hides the first one's.
        let both = run_scene(VineSceneKind::CloseStems, 0);
        assert_eq!(both.len(), 2);
        for (i, (r, c)) in both.iter().enumerate() {
            assert_on_stem(r, c, &format!("close stems, cluster {i}"));
        }
        let one = run_scene(VineSceneKind::CloseStems, 1);
        assert!(one[0].1.stem_hidden && !one[1].1.stem_hidden);
        assert_not_segmented(&one[0].0, "close stems, hidden one");
        assert_on_stem(&one[1].0, &one[1].1, "close stems, visible one");
    }
}

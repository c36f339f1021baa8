//! Known answers of P4 on rendered trusses (the heavier sweep is the `cloud_bench`
//! example; `docs/cloud.md` has its table).

use super::synthetic::{SceneParams, TrussScene, colour_samples, render_trusses};
use super::*;

/// Scenes of the accuracy test (3 trusses each).
const SEEDS: u64 = 8;

/// The test scenes: a D435-like focal length on a 480×360 crop, no wall behind (keeps the
/// debug-build suite fast; the benchmark renders the full frame with the wall).
fn scene_params() -> SceneParams {
    SceneParams { width: 480, height: 360, wall: false, ..SceneParams::default() }
}

/// The SVM trained on the labelled pixels of one full scene (wall included), once.
fn trained() -> &'static ColorClassifier {
    static TRAINED: std::sync::OnceLock<ColorClassifier> = std::sync::OnceLock::new();
    TRAINED.get_or_init(|| {
        let scene = render_trusses(&SceneParams::default(), 1000);
        train_linear_svm(&colour_samples(&scene, 3), &TrainParams::default()).expect("train").0
    })
}

fn run(scene: &TrussScene, classifier: &ColorClassifier, params: &CloudParams) -> Vec<CloudBunch> {
    let points = points_from_frame(&scene.frame, params.depth_range()).expect("points");
    cloud_cut_poses(&points, classifier, params, &mut Timings::default()).expect("run")
}

#[test]
fn cut_points_lie_on_the_peduncle_axis_and_bunches_come_nearest_first() {
    let classifier = trained();
    let params = CloudParams::default();
    let (mut within, mut total, mut hidden) = (0, 0, 0);
    let mut misses = Vec::new();
    for seed in 0..SEEDS {
        let scene = render_trusses(&scene_params(), seed);
        let bunches = run(&scene, classifier, &params);
        assert_eq!(bunches.len(), scene.trusses.len(), "seed {seed}: one region per bunch");
        for (rank, (bunch, truth)) in bunches.iter().zip(&scene.trusses).enumerate() {
            if truth.peduncle_visible < 0.5 {
                hidden += 1;
                continue;
            }
            total += 1;
            // The truth is ordered nearest first: bunch `rank` must be truss `rank`.
            let d_centroid =
                truth.fruit_centres.iter().map(|c| (c - bunch.centroid).norm()).fold(f64::MAX, f64::min);
            assert!(d_centroid < 0.08, "seed {seed} rank {rank}: bunch order wrong ({d_centroid} m off)");
            match &bunch.cut {
                Ok(cut) if truth.distance_to_axis_m(&cut.position) <= 0.005 => within += 1,
                Ok(cut) => misses.push((
                    seed,
                    rank,
                    format!("{:.1} mm", 1e3 * truth.distance_to_axis_m(&cut.position)),
                )),
                Err(e) => misses.push((seed, rank, e.to_string())),
            }
        }
    }
    assert!(hidden * 5 <= total, "{hidden} of {} peduncles hidden by leaves", total + hidden);
    assert!(within as f64 >= 0.95 * total as f64, "{within}/{total} within 5 mm; misses {misses:?}");
}

#[test]
fn direction_follows_the_peduncle_and_pose_is_complete() {
    let classifier = trained();
    let scene = render_trusses(&SceneParams { trusses: 1, ..scene_params() }, 77);
    let bunches = run(&scene, classifier, &CloudParams::default());
    let truth = &scene.trusses[0];
    let cut = bunches[0].cut.as_ref().expect("a cut");
    let true_dir = (truth.peduncle_top - truth.peduncle_bottom).normalize();
    let angle = cut.direction.dot(&true_dir).clamp(-1.0, 1.0).acos().to_degrees();
    assert!(cut.direction_fitted && angle < 15.0, "direction {angle}° off");
    let target = bunches[0].to_target(scene.frame.camera(), None);
    let pose = target.cut_pose.expect("pose");
    assert_eq!(pose.method, METHOD);
    assert!(pose.is_finite());
    for key in ["voxel_count", "layer", "energy", "runner_up_energy"] {
        assert!(target.extra.contains_key(key), "extra lacks {key}");
    }
    assert!(target.bbox[2] > target.bbox[0] && target.bbox[3] > target.bbox[1]);
}

#[test]
fn end_effector_and_vertical_axis_are_honoured() {
    let classifier = trained();
    let scene = render_trusses(&scene_params(), 5);
    // An end effector beside the farthest truss puts it first.
    let far = &scene.trusses[2];
    let params = CloudParams {
        end_effector_m: [far.peduncle_bottom.x, far.peduncle_bottom.y, far.peduncle_bottom.z - 0.1],
        ..CloudParams::default()
    };
    let bunches = run(&scene, classifier, &params);
    let first = bunches[0].cut.as_ref().expect("a cut");
    assert!(far.distance_to_axis_m(&first.position) < 0.01);
    // The same cloud turned upside down, with "up" saying so, gives the same cut points.
    let points = points_from_frame(&scene.frame, DepthRange::default()).expect("points");
    let flipped: Vec<_> =
        points.iter().map(|p| PointXyzRgb::new([p.xyz_m[0], -p.xyz_m[1], p.xyz_m[2]], p.rgb)).collect();
    let params = CloudParams { up: [0.0, 1.0, 0.0], ..CloudParams::default() };
    let upright =
        cloud_cut_poses(&points, classifier, &CloudParams::default(), &mut Timings::default()).expect("run");
    let turned = cloud_cut_poses(&flipped, classifier, &params, &mut Timings::default()).expect("run");
    assert_eq!(upright.len(), turned.len());
    for ((a, b), truth) in upright.iter().zip(&turned).zip(&scene.trusses) {
        let b = b.cut.as_ref().expect("cut").position;
        let b_unturned = Point3::new(b.x, -b.y, b.z);
        assert!(truth.distance_to_axis_m(&b_unturned) < 0.005, "{b_unturned} off the axis");
        assert!((a.cut.as_ref().expect("cut").position - b_unturned).norm() < 0.02);
    }
}

#[test]
fn no_tomato_colour_means_no_bunch_and_bad_options_are_refused() {
    let points = vec![PointXyzRgb::new([0.0, 0.0, 0.5], [20, 200, 20]); 100];
    let classifier = ColorClassifier::linear([8.0, -8.0, -2.0], -1.0);
    let out =
        cloud_cut_poses(&points, &classifier, &CloudParams::default(), &mut Timings::default()).expect("run");
    assert!(out.is_empty());
    assert!(
        cloud_cut_poses(&[], &classifier, &CloudParams::default(), &mut Timings::default())
            .expect("run")
            .is_empty()
    );
    for bad in [
        CloudParams { dense_voxel_m: 0.0, ..CloudParams::default() },
        CloudParams { dense_voxel_m: 0.02, ..CloudParams::default() },
        CloudParams { up: [0.0; 3], ..CloudParams::default() },
        CloudParams { gamma: f64::NAN, ..CloudParams::default() },
        CloudParams { search_height_m: 100.0, dense_voxel_m: 0.0001, ..CloudParams::default() },
    ] {
        assert!(cloud_cut_poses(&points, &classifier, &bad, &mut Timings::default()).is_err(), "{bad:?}");
    }
}

#[test]
fn a_lone_bunch_with_nothing_above_says_why() {
    // A red ball with no peduncle.
    let mut points = Vec::new();
    for i in 0..40 {
        for j in 0..40 {
            let (a, b) = (i as f32 / 40.0 * std::f32::consts::PI, j as f32 / 40.0 * std::f32::consts::PI);
            points.push(PointXyzRgb::new(
                [0.03 * a.cos() * b.sin(), 0.03 * a.sin() * b.sin(), 0.5 - 0.03 * b.cos()],
                [220, 30, 20],
            ));
        }
    }
    let classifier = ColorClassifier::linear([8.0, -8.0, -2.0], -1.0);
    let out =
        cloud_cut_poses(&points, &classifier, &CloudParams::default(), &mut Timings::default()).expect("run");
    assert_eq!(out.len(), 1);
    assert!(out[0].cut.is_err());
    assert!(out[0].to_target(None, None).reason.is_some());
}

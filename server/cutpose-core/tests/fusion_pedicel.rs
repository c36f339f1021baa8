//! `fuse_pedicel` on single synthetic scenes: known answers, the calyx hypotheses, the
//! image-plane constraint, the mask, and inputs that must give errors rather than NaN.

mod common;

use common::scene::{DepthNoise, HEIGHT, Scene, WIDTH};
use cutpose_core::depth::DepthImage;
use cutpose_core::fusion::{
    DepthFusion, FruitMask, FusionError, FusionParams, METHOD_FIT, METHOD_SAMPLE, fuse_pedicel,
};
use cutpose_core::pose::{CutPose, frame_from_direction};
use nalgebra::Vector3;

fn exact() -> FusionParams {
    FusionParams { keypoint_sigma_px: 0.0, ..FusionParams::default() }
}

fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.dot(b).clamp(-1.0, 1.0).acos().to_degrees()
}

/// Noise-free depth (holes and mixed pixels only).
fn clean() -> DepthNoise {
    DepthNoise::realsense(0.0)
}

#[test]
fn fit_recovers_a_visible_calyx_on_noiseless_depth() {
    let scene = Scene::generate(11, false);
    let depth = scene.depth(&clean(), 1);
    let fused = fuse_pedicel(&depth, &scene.camera, &scene.obs, DepthFusion::Fit, &exact()).expect("fused");
    let t = &scene.truth;
    assert_eq!(fused.method, METHOD_FIT);
    assert_eq!(fused.calyx_hidden, Some(false));
    // Noiseless depth leaves the stem model's error: about 0.3° median, 1.1° at the 90th
    // percentile over the accuracy suite's scenes; the reported sigma covers it.
    let err = angle_deg(&fused.direction, &t.direction);
    assert!(err < 2.0, "{err}°");
    assert!(err < 3.0 * fused.direction_std_deg, "{err}° vs sigma {}°", fused.direction_std_deg);
    assert!((fused.cut_point - t.cut_point).norm() < 0.001);
    let sphere = fused.fruit.expect("sphere");
    assert!((sphere.center - t.fruit_center).norm() < 0.001);
    assert!((sphere.radius_m - t.fruit_radius_m).abs() < 0.001);
    assert!(fused.unreliable.is_none(), "{:?}", fused.unreliable);
    assert!(fused.is_finite());
    // The pipeline's next step works on it.
    let frame = frame_from_direction(&fused.direction).expect("frame");
    let pose = CutPose::new(&fused.cut_point, &frame, fused.method);
    assert!(pose.is_finite());
}

#[test]
fn fit_puts_a_hidden_calyx_on_the_far_side_of_the_fruit() {
    let scene = Scene::generate(12, true);
    let depth = scene.depth(&clean(), 2);
    let t = &scene.truth;
    let fit = fuse_pedicel(&depth, &scene.camera, &scene.obs, DepthFusion::Fit, &exact()).expect("fused");
    assert_eq!(fit.calyx_hidden, Some(true));
    let sphere = fit.fruit.expect("sphere");
    assert!(fit.calyx.z > sphere.center.z - 0.002, "the calyx lies behind the fruit's front");
    assert!((fit.calyx - t.calyx).norm() < 0.002, "calyx error {} mm", (fit.calyx - t.calyx).norm() * 1e3);
    assert!(angle_deg(&fit.direction, &t.direction) < 2.0);
    // The naive sampler reads the fruit's front surface there, centimetres off.
    let sample =
        fuse_pedicel(&depth, &scene.camera, &scene.obs, DepthFusion::Sample, &exact()).expect("fused");
    assert_eq!(sample.method, METHOD_SAMPLE);
    assert!(t.calyx.z - sample.calyx.z > 0.01);
}

#[test]
fn fitted_points_lie_on_their_keypoint_rays_in_the_image_plane() {
    let scene = Scene::generate(13, false);
    let depth = scene.depth(&DepthNoise::realsense(1.0), 3);
    let fused = fuse_pedicel(&depth, &scene.camera, &scene.obs, DepthFusion::Fit, &exact()).expect("fused");
    for (point, uv) in [(fused.calyx, scene.obs.calyx_uv), (fused.abscission, scene.obs.abscission_uv)] {
        let (u, v) = scene.camera.project(&point).expect("in front");
        assert!((u - uv[0]).abs() < 1e-6 && (v - uv[1]).abs() < 1e-6, "{point} leaves its ray");
    }
    // So the direction lies in the plane through the camera centre holding both rays.
    let c = &scene.obs.calyx_uv;
    let a = &scene.obs.abscission_uv;
    let normal = scene.camera.ray(c[0], c[1]).cross(&scene.camera.ray(a[0], a[1])).normalize();
    assert!(fused.direction.dot(&normal).abs() < 1e-9);
}

#[test]
fn fit_uses_the_fruit_mask_when_given() {
    let scene = Scene::generate(14, false);
    let depth = scene.depth(&clean(), 4);
    let t = &scene.truth;
    // A mask of the true fruit silhouette (less its rim).
    let (cu, cv) = scene.camera.project(&t.fruit_center).expect("front");
    let r_px = scene.camera.fx * t.fruit_radius_m / t.fruit_center.z - 2.0;
    let (left, top) = ((cu - r_px).floor() as usize, (cv - r_px).floor() as usize);
    let side = (2.0 * r_px).ceil() as usize + 1;
    let inside = (0..side * side)
        .map(|k| {
            let (x, y) = ((left + k % side) as f64, (top + k / side) as f64);
            (x - cu).hypot(y - cv) < r_px
        })
        .collect();
    let mut obs = scene.obs.clone();
    obs.mask = Some(FruitMask { left_px: left, top_px: top, width_px: side, height_px: side, inside });
    let fused = fuse_pedicel(&depth, &scene.camera, &obs, DepthFusion::Fit, &exact()).expect("fused");
    let sphere = fused.fruit.expect("sphere");
    assert!((sphere.center - t.fruit_center).norm() < 0.001);
    assert!(fused.diagnostics.fruit_px > 100);
}

#[test]
fn all_invalid_depth_is_an_error_not_nan() {
    let scene = Scene::generate(15, false);
    let depth = DepthImage::from_metres(WIDTH, HEIGHT, vec![0.0; WIDTH * HEIGHT]).expect("size");
    for mode in [DepthFusion::Fit, DepthFusion::Sample] {
        let err = fuse_pedicel(&depth, &scene.camera, &scene.obs, mode, &exact()).expect_err("no depth");
        assert!(matches!(err, FusionError::NoDepth { .. }), "{mode:?}: {err}");
        assert!(!err.to_string().is_empty());
    }
    // NaN and infinite depths are invalid too.
    let nan = DepthImage::from_metres(WIDTH, HEIGHT, vec![f32::NAN; WIDTH * HEIGHT]).expect("size");
    assert!(fuse_pedicel(&nan, &scene.camera, &scene.obs, DepthFusion::Fit, &exact()).is_err());
}

#[test]
fn keypoint_outside_the_image_is_refused_and_optional_ones_are_dropped() {
    let scene = Scene::generate(16, false);
    let depth = scene.depth(&clean(), 6);
    let mut obs = scene.obs.clone();
    obs.calyx_uv = [-5.0, 100.0];
    let err = fuse_pedicel(&depth, &scene.camera, &obs, DepthFusion::Fit, &exact()).expect_err("outside");
    assert!(matches!(err, FusionError::OutsideImage { keypoint: "calyx", .. }), "{err}");
    assert!(err.to_string().contains("outside"));
    let mut obs = scene.obs.clone();
    obs.abscission_uv = [f64::NAN, 10.0];
    let err = fuse_pedicel(&depth, &scene.camera, &obs, DepthFusion::Sample, &exact()).expect_err("nan");
    assert_eq!(err, FusionError::NonFiniteKeypoint { keypoint: "abscission" });
    // An optional keypoint off the image is ignored.
    let mut obs = scene.obs.clone();
    obs.branch_uv = Some([WIDTH as f64 + 50.0, 10.0]);
    let fused = fuse_pedicel(&depth, &scene.camera, &obs, DepthFusion::Fit, &exact()).expect("fused");
    assert!(fused.branch.is_none());
    assert!(angle_deg(&fused.direction, &scene.truth.direction) < 3.0);
}

#[test]
fn coincident_keypoints_are_degenerate() {
    let scene = Scene::generate(17, false);
    let depth = scene.depth(&clean(), 7);
    let mut obs = scene.obs.clone();
    obs.abscission_uv = obs.calyx_uv;
    for mode in [DepthFusion::Fit, DepthFusion::Sample] {
        let err = fuse_pedicel(&depth, &scene.camera, &obs, mode, &exact()).expect_err("degenerate");
        assert!(matches!(err, FusionError::Degenerate(_)), "{mode:?}: {err}");
    }
}

#[test]
fn uncertainty_grows_with_noise_and_flags_hopeless_targets() {
    let scene = Scene::generate(18, false);
    let quiet = scene.depth(&DepthNoise::realsense(0.5), 8);
    let loud = scene.depth(&DepthNoise::realsense(4.0), 8);
    let a = fuse_pedicel(&quiet, &scene.camera, &scene.obs, DepthFusion::Fit, &exact()).expect("fused");
    let b = fuse_pedicel(&loud, &scene.camera, &scene.obs, DepthFusion::Fit, &exact()).expect("fused");
    assert!(b.direction_std_deg > a.direction_std_deg && b.position_std_m > a.position_std_m);
    assert!(a.support_px >= FusionParams::default().min_support_px);
    let strict = FusionParams { max_direction_std_deg: 0.01, ..exact() };
    let flagged = fuse_pedicel(&quiet, &scene.camera, &scene.obs, DepthFusion::Fit, &strict).expect("fused");
    let reason = flagged.unreliable.expect("unreliable");
    assert!(reason.contains("direction uncertainty"), "{reason}");
}

#[test]
fn fit_falls_back_to_sampling_without_stem_depth() {
    // Depth only 5–8 px from the pedicel: outside its 4 px band (nothing to fit), inside the
    // sampler's widened windows.
    let scene = Scene::generate(19, false);
    let full = scene.depth(&clean(), 9);
    let (c, a) = (scene.obs.calyx_uv, scene.obs.abscission_uv);
    let (dx, dy) = (a[0] - c[0], a[1] - c[1]);
    let len = dx.hypot(dy);
    let mut raw = vec![0.0f32; WIDTH * HEIGHT];
    for v in 0..HEIGHT {
        for u in 0..WIDTH {
            let (pu, pv) = (u as f64 - c[0], v as f64 - c[1]);
            let s = ((pu * dx + pv * dy) / (len * len)).clamp(0.0, 1.0);
            let d = (pu - s * dx).hypot(pv - s * dy);
            if (5.0..=8.0).contains(&d)
                && let Some(z) = full.get(u as i64, v as i64)
            {
                raw[v * WIDTH + u] = z;
            }
        }
    }
    let depth = DepthImage::from_metres(WIDTH, HEIGHT, raw).expect("size");
    let obs = cutpose_core::fusion::PedicelObservation { branch_uv: None, ..scene.obs.clone() };
    let fused = fuse_pedicel(&depth, &scene.camera, &obs, DepthFusion::Fit, &exact()).expect("fused");
    assert_eq!(fused.method, METHOD_SAMPLE);
    assert!(fused.diagnostics.fallback.is_some());
    assert!(
        fused.unreliable.as_deref().is_some_and(|r| r.contains("sampled instead")),
        "{:?}",
        fused.unreliable
    );
    assert!(fused.is_finite());
}

//! Pipeline P1 (seed 003, TomatoPoseNet): detector → top-down SimCC keypoints on every box
//! in one batched run → depth → pedicel frame → 6D cut pose.
//!
//! Keypoint order (SPEC P1): 0 branch point, 1 abscission `A`, 2 calyx `C`, 3 fruit centre.
//! A `yolov8-pose` detector may stand in for the SimCC model (its keypoints come with the
//! boxes).

use image::RgbImage;
use nalgebra::{Isometry3, Point3};
use ndarray::Array4;

use super::detect::input_name;
use super::{DetectorRun, PipelineError, Timings, detect_batch};
use crate::boxes::NmsParams;
use crate::decode::{DecodeError, Object, SimccKeypoint, decode_simcc, flip_average};
use crate::engine::{Engine, Tensor};
use crate::formats::{ModelFormat, ModelSpec, Preprocessing};
use crate::frame::Frame;
use crate::fusion::{DepthFusion, FruitMask, FusionParams, PedicelObservation, fuse_pedicel};
use crate::pose::{CutPose, frame_from_direction};
use crate::preprocess::Crop;
use crate::target::{Keypoint, Target};

/// The four keypoints P1 uses, by role.
pub const KEYPOINT_ROLES: [&str; 4] = ["branch_point", "abscission", "calyx", "fruit_center"];

/// Keypoints of one object, image pixels, in model order.
type ObjectKeypoints = Vec<ImageKeypoint>;

/// One keypoint in image pixels: position, score, and the model's spread when it has one
/// (SimCC).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct ImageKeypoint {
    pub(super) u: f64,
    pub(super) v: f64,
    pub(super) score: f64,
    pub(super) sigma_px: Option<[f64; 2]>,
}

/// The models of one P1 run.
#[derive(Debug, Clone, Copy)]
pub struct TomatoModels<'a> {
    /// The detector (any detector format, or `yolov8-pose` with keypoints).
    pub detector: &'a ModelSpec,
    /// The SimCC model; `None` when the detector is a `yolov8-pose` model.
    pub keypoints: Option<&'a ModelSpec>,
}

/// Resolved parameters of one P1 run.
#[derive(Debug, Clone)]
pub struct TomatoParams {
    /// Detection thresholds.
    pub nms: NmsParams,
    /// Keypoints scoring below this are not lifted to 3D.
    pub keypoint_threshold: f32,
    /// RTMPose crop padding (1.25).
    pub crop_padding: f64,
    /// SimCC flip test: every crop also runs mirrored, in the same batch, and the two
    /// distributions are averaged before decoding (the keypoint model's `flip_test`).
    pub flip_test: bool,
    /// How the keypoints are lifted to 3D (`fit` by default; `sample` for comparison).
    pub depth_fusion: DepthFusion,
    /// Constants of the fusion stage.
    pub fusion: FusionParams,
    /// Also return every pose in the robot base frame.
    pub base_from_camera: Option<Isometry3<f64>>,
}

impl TomatoParams {
    /// Defaults from the detector's spec.
    pub fn for_models(models: &TomatoModels<'_>) -> Self {
        let kp_threshold =
            models.keypoints.map_or(models.detector.keypoint_threshold, |k| k.keypoint_threshold);
        Self {
            nms: models.detector.nms,
            keypoint_threshold: kp_threshold,
            crop_padding: 1.25,
            flip_test: models.keypoints.is_some_and(|k| k.flip_test),
            depth_fusion: DepthFusion::default(),
            fusion: FusionParams::default(),
            base_from_camera: None,
        }
    }

    /// Defaults for targets the client brings ([`super::given`]): no model, so only the
    /// keypoint threshold is set (the manifest's default keypoint threshold, 0.3, where the
    /// caller has no other).
    pub fn given(keypoint_threshold: f32) -> Self {
        Self {
            nms: NmsParams::default(),
            keypoint_threshold,
            crop_padding: 1.25,
            flip_test: false,
            depth_fusion: DepthFusion::default(),
            fusion: FusionParams::default(),
            base_from_camera: None,
        }
    }
}

/// Index of each P1 role in the keypoint model's output: the manifest's `keypoint_roles`
/// when given, else by name when the model names its keypoints with the SPEC names, else by
/// SPEC order (the model resolver refuses models where neither fits).
fn role_indices(
    names: &[String],
    mapped: Option<[usize; 4]>,
    count: usize,
) -> Result<[usize; 4], PipelineError> {
    if let Some(idx) = mapped
        && idx.iter().all(|&i| i < count)
    {
        return Ok(idx);
    }
    if count < 4 {
        return Err(PipelineError::Models(format!(
            "the tomato pipeline needs 4 keypoints (branch point, abscission, calyx, fruit centre), the model has {count}"
        )));
    }
    let mut idx = [0, 1, 2, 3];
    for (r, role) in KEYPOINT_ROLES.iter().enumerate() {
        if let Some(i) = names.iter().position(|n| n.eq_ignore_ascii_case(role)) {
            idx[r] = i;
        }
    }
    Ok(idx)
}

/// Runs P1 on one frame.
pub fn run_tomato(
    frame: &Frame,
    models: &TomatoModels<'_>,
    params: &TomatoParams,
    engine: &dyn Engine,
    timings: &mut Timings,
) -> Result<Vec<Target>, PipelineError> {
    let mut all = run_tomato_batch(&[frame], models, params, engine, timings)?;
    Ok(all.pop().unwrap_or_default())
}

/// Runs P1 on several frames with one detector batch and one keypoint batch for all crops
/// of all frames; `result[i]` belongs to `frames[i]`.
pub fn run_tomato_batch(
    frames: &[&Frame],
    models: &TomatoModels<'_>,
    params: &TomatoParams,
    engine: &dyn Engine,
    timings: &mut Timings,
) -> Result<Vec<Vec<Target>>, PipelineError> {
    let det_spec = models.detector;
    let pose_from_detector = models.keypoints.is_none();
    if pose_from_detector && det_spec.format != ModelFormat::Yolov8Pose {
        return Err(PipelineError::Models(format!(
            "detector '{}' ({}) has no keypoints and no keypoint model is configured",
            det_spec.name, det_spec.format
        )));
    }
    let images: Vec<&RgbImage> = frames.iter().map(|f| f.rgb()).collect();
    let run = DetectorRun::new(det_spec, params.nms);
    let objects = detect_batch(&images, &run, engine, timings)?;

    // Keypoints per object: (u, v, score) in image pixels, in model order.
    let keypoints: Vec<Vec<ObjectKeypoints>> = match models.keypoints {
        None => objects
            .iter()
            .map(|objs| {
                objs.iter()
                    .map(|o| {
                        o.keypoints
                            .iter()
                            .map(|&(u, v, score)| ImageKeypoint { u, v, score, sigma_px: None })
                            .collect()
                    })
                    .collect()
            })
            .collect(),
        Some(kp_spec) => run_keypoints(&images, &objects, kp_spec, params, engine, timings)?,
    };
    let kp_spec = models.keypoints.unwrap_or(det_spec);
    let kp_names: Vec<String> = kp_spec.keypoint_names.clone();
    let kp_count = keypoints.iter().flatten().map(Vec::len).max().unwrap_or(kp_names.len().max(4));
    let roles = role_indices(&kp_names, kp_spec.keypoint_roles, kp_count)?;

    let mut out = Vec::with_capacity(frames.len());
    for ((frame, objs), kps) in frames.iter().zip(&objects).zip(&keypoints) {
        let targets = timings.time("fusion", || {
            objs.iter()
                .zip(kps)
                .map(|(o, k)| {
                    build_target(
                        frame,
                        det_spec.class_name(o.detection.class_id),
                        o,
                        k,
                        &kp_names,
                        &roles,
                        params,
                    )
                })
                .collect()
        });
        out.push(targets);
    }
    Ok(out)
}

/// Crops every box of every image (RTMPose convention) and runs the SimCC model once per
/// batch chunk over all crops (with the flip test, each chunk's mirrored crops in the same
/// batch); returns keypoints in image pixels.
fn run_keypoints(
    images: &[&RgbImage],
    objects: &[Vec<Object>],
    spec: &ModelSpec,
    params: &TomatoParams,
    engine: &dyn Engine,
    timings: &mut Timings,
) -> Result<Vec<Vec<ObjectKeypoints>>, PipelineError> {
    let (in_w, in_h) = (spec.input_w, spec.input_h);
    let crops: Vec<(usize, Crop)> = objects
        .iter()
        .enumerate()
        .flat_map(|(i, objs)| {
            objs.iter().map(move |o| {
                let b = o.detection.bbox;
                let (x1, y1, x2, y2) = (b.x1, b.y1, b.x2, b.y2);
                let [x1, y1, x2, y2] = [x1, y1, x2, y2].map(f64::from);
                (i, Crop::from_box(x1, y1, x2, y2, params.crop_padding, in_w, in_h))
            })
        })
        .collect();
    let copies = if params.flip_test { 2 } else { 1 };
    let mut flat: Vec<ObjectKeypoints> = Vec::with_capacity(crops.len());
    for group in crops.chunks((spec.max_batch.max(1) / copies).max(1)) {
        let input = timings.time("preprocess", || {
            let data = crop_batch(images, group, in_w, in_h, params.flip_test);
            Array4::from_shape_vec((copies * group.len(), 3, in_h, in_w), data).map(|a| a.into_dyn())
        });
        let input = input.map_err(|e| PipelineError::Internal(e.to_string()))?;
        let stage = format!("infer:{}", spec.name);
        let outputs = timings.time(&stage, || infer_simcc(engine, spec, input))?;
        let decoded = timings.time("postprocess", || {
            if params.flip_test {
                decode_simcc(&flip_average(&outputs, in_w, spec.simcc_split_ratio)?, spec.simcc_split_ratio)
            } else {
                decode_simcc(&outputs, spec.simcc_split_ratio)
            }
        })?;
        if decoded.len() != group.len() {
            return Err(PipelineError::Decode(DecodeError {
                format: spec.format,
                reason: format!(
                    "keypoint model '{}' returned {} crops for {}",
                    spec.name,
                    decoded.len(),
                    group.len()
                ),
            }));
        }
        for ((_, crop), kps) in group.iter().zip(decoded) {
            flat.push(
                kps.iter()
                    .map(|k| {
                        let (u, v) = crop.to_image(k.x, k.y, in_w, in_h);
                        ImageKeypoint { u, v, score: k.score, sigma_px: crop_sigma(crop, k, in_w, in_h) }
                    })
                    .collect(),
            );
        }
    }
    let mut flat = flat.into_iter();
    Ok(objects.iter().map(|objs| objs.iter().map(|_| flat.next().unwrap_or_default()).collect()).collect())
}

/// The keypoint model's input for `group` (CHW per crop, ImageNet-normalised); with `mirror`
/// the crops are followed by their left-right mirrored copies, in the same order.
fn crop_batch(
    images: &[&RgbImage],
    group: &[(usize, Crop)],
    in_w: usize,
    in_h: usize,
    mirror: bool,
) -> Vec<f32> {
    let plane = 3 * in_w * in_h;
    let mut data = vec![0.0f32; if mirror { 2 } else { 1 } * group.len() * plane];
    let (originals, mirrors) = data.split_at_mut(group.len() * plane);
    // Crops are independent: one band of crops per core.
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).min(group.len()).max(1);
    let per = group.len().div_ceil(threads);
    std::thread::scope(|scope| {
        for (crops, out) in group.chunks(per).zip(originals.chunks_mut(per * plane)) {
            scope.spawn(move || {
                for ((i, crop), out) in crops.iter().zip(out.chunks_mut(plane)) {
                    crop.warp_into(images[*i], in_w, in_h, Preprocessing::ImagenetRgb, out);
                }
            });
        }
    });
    for (src, dst) in originals.chunks(in_w).zip(mirrors.chunks_mut(in_w)) {
        dst.iter_mut().zip(src.iter().rev()).for_each(|(d, s)| *d = *s);
    }
    data
}

/// Runs the keypoint model on `input` in calls of at most `max_batch` crops (one call unless
/// the flip test doubled a chunk of a static-batch graph), the SimCC outputs joined.
fn infer_simcc(
    engine: &dyn Engine,
    spec: &ModelSpec,
    input: ndarray::ArrayD<f32>,
) -> Result<crate::engine::NamedTensors, PipelineError> {
    let name = input_name(spec).to_string();
    let max = spec.max_batch.max(1);
    if input.shape().first().is_none_or(|&b| b <= max) {
        return Ok(engine.run(&spec.name, vec![(name, Tensor::F32(input))])?);
    }
    let mut parts = Vec::new();
    for chunk in input.axis_chunks_iter(ndarray::Axis(0), max) {
        parts.push(engine.run(&spec.name, vec![(name.clone(), Tensor::F32(chunk.to_owned()))])?);
    }
    ["simcc_x", "simcc_y"]
        .into_iter()
        .map(|key| {
            let views = parts
                .iter()
                .map(|p| crate::decode::f32_output(p, key, ModelFormat::Simcc).map(|a| a.view()))
                .collect::<Result<Vec<_>, _>>()?;
            let joined = ndarray::concatenate(ndarray::Axis(0), &views).map_err(|e| DecodeError {
                format: ModelFormat::Simcc,
                reason: format!("keypoint model '{}': {key}: {e}", spec.name),
            })?;
            Ok((key.to_string(), Tensor::F32(joined)))
        })
        .collect()
}

/// A SimCC keypoint's spread carried from crop input pixels to image pixels through the
/// crop's local scale (per axis: the crop maps axes to axes).
fn crop_sigma(crop: &Crop, k: &SimccKeypoint, in_w: usize, in_h: usize) -> Option<[f64; 2]> {
    let (u0, v0) = crop.to_image(k.x, k.y, in_w, in_h);
    let (u1, v1) = crop.to_image(k.x + 1.0, k.y, in_w, in_h);
    let (u2, v2) = crop.to_image(k.x, k.y + 1.0, in_w, in_h);
    let su = (k.sigma[0] * (u1 - u0)).hypot(k.sigma[1] * (u2 - u0));
    let sv = (k.sigma[0] * (v1 - v0)).hypot(k.sigma[1] * (v2 - v0));
    (su.is_finite() && sv.is_finite()).then_some([su, sv])
}

/// The fusion's per-keypoint sigmas (branch, abscission, calyx, fruit centre) when the
/// model gave the pedicel's two; a missing one falls back to the configured sigma.
fn sigma_of(sigmas: [Option<[f64; 2]>; 4]) -> Option<[[f64; 2]; 4]> {
    (sigmas[1].is_some() && sigmas[2].is_some()).then(|| sigmas.map(|s| s.unwrap_or([f64::NAN; 2])))
}

/// The fusion's input for one object: the keypoints by role (branch point and fruit centre
/// only when they score at least `threshold`), their scores and sigmas, the box, and the
/// instance mask when the detector gave one (`yolov8-seg`), as the fruit's pixels.
fn observation(object: &Object, kps: &[Keypoint], roles: &[usize; 4], threshold: f32) -> PedicelObservation {
    let [ib, ia, ic, ifruit] = *roles;
    let kp = |i: usize| kps.get(i);
    let usable = |i: usize| kp(i).filter(|k| k.score >= f64::from(threshold)).map(|k| k.uv);
    // A missing abscission or calyx is refused before; NaN would be refused by the fusion.
    let uv = |i: usize| kp(i).map_or([f64::NAN; 2], |k| k.uv);
    let mask = object.mask.as_ref().map(|m| FruitMask {
        left_px: m.x0,
        top_px: m.y0,
        width_px: m.w,
        height_px: m.h,
        inside: (0..m.h)
            .flat_map(|y| (0..m.w).map(move |x| (x, y)))
            .map(|(x, y)| m.get(m.x0 + x, m.y0 + y))
            .collect(),
    });
    PedicelObservation {
        branch_uv: usable(ib),
        abscission_uv: uv(ia),
        calyx_uv: uv(ic),
        fruit_center_uv: usable(ifruit),
        scores: roles.map(|i| kp(i).map_or(0.0, |k| k.score)),
        sigma_px: sigma_of(roles.map(|i| kp(i).and_then(|k| k.sigma_px))),
        bbox: object.detection.bbox,
        mask,
    }
}

/// One target of class `class`: keypoints, their 3D positions and the cut pose, or the
/// reason there is none.
pub(super) fn build_target(
    frame: &Frame,
    class: String,
    object: &Object,
    kps: &[ImageKeypoint],
    names: &[String],
    roles: &[usize; 4],
    params: &TomatoParams,
) -> Target {
    let d = &object.detection;
    let mut target = Target {
        keypoints: kps
            .iter()
            .enumerate()
            .map(|(i, k)| Keypoint {
                name: names.get(i).cloned().unwrap_or_else(|| format!("kp{i}")),
                uv: [k.u, k.v],
                score: k.score,
                xyz: None,
                sigma_px: k.sigma_px,
                refined_uv: None,
            })
            .collect(),
        ..Target::detected(class, d)
    };
    if target.keypoints.iter().any(|k| !k.uv.iter().all(|c| c.is_finite())) {
        target.keypoints.iter_mut().for_each(|k| k.uv = k.uv.map(|c| if c.is_finite() { c } else { 0.0 }));
        target.reason = Some("keypoint model returned non-finite coordinates".to_string());
        return target;
    }
    let (Some(depth), Some(camera)) = (frame.depth(), frame.camera()) else {
        target.reason = Some("no depth in the request: 2D results only".to_string());
        return target;
    };
    let [ib, ia, ic, ifruit] = *roles;
    for (role, i) in [("abscission", ia), ("calyx", ic)] {
        match target.keypoints.get(i) {
            None => {
                target.reason = Some(format!("keypoint '{role}' missing from the model output"));
                return target;
            }
            Some(k) if k.score < f64::from(params.keypoint_threshold) => {
                target.reason = Some(format!(
                    "keypoint '{role}' score {:.3} under threshold {:.3}",
                    k.score, params.keypoint_threshold
                ));
                return target;
            }
            Some(_) => {}
        }
    }
    let obs = observation(object, &target.keypoints, roles, params.keypoint_threshold);
    let fused = match fuse_pedicel(depth, camera, &obs, params.depth_fusion, &params.fusion) {
        Ok(f) => f,
        Err(e) => {
            target.reason = Some(e.to_string());
            return target;
        }
    };
    let finite = |p: &Point3<f64>| p.iter().all(|v| v.is_finite());
    for (i, p) in [
        (ia, Some(fused.abscission)),
        (ic, Some(fused.calyx)),
        (ib, fused.branch),
        (ifruit, fused.fruit_center),
    ] {
        if let (Some(k), Some(p)) = (target.keypoints.get_mut(i), p.filter(finite)) {
            k.xyz = Some([p.x, p.y, p.z]);
        }
    }
    for (i, uv) in [ib, ia, ic, ifruit].into_iter().zip(fused.refined_uv) {
        if let (Some(k), Some(uv)) =
            (target.keypoints.get_mut(i), uv.filter(|p| p.iter().all(|c| c.is_finite())))
        {
            k.refined_uv = Some(uv);
        }
    }
    if let Some(sphere) =
        fused.fruit.filter(|s| finite(&s.center) && s.radius_m.is_finite() && s.center.z > 0.0)
    {
        target.extra.insert("fruit_radius_mm".into(), serde_json::json!(sphere.radius_m * 1e3));
        target.extra.insert(
            "fruit_radius_px".into(),
            serde_json::json!(sphere.radius_m * camera.fx / sphere.center.z),
        );
        target.extra.insert(
            "fruit_center_m".into(),
            serde_json::json!([sphere.center.x, sphere.center.y, sphere.center.z]),
        );
    }
    if let Some(hidden) = fused.calyx_hidden {
        target.extra.insert("calyx_hidden".into(), serde_json::json!(hidden));
    }
    let pose = frame_from_direction(&fused.direction).map(|r| {
        let mut pose = CutPose::new(&fused.cut_point, &r, fused.method);
        pose.pedicel_length_m = Some((fused.abscission - fused.calyx).norm());
        pose.direction_std_deg = Some(fused.direction_std_deg);
        pose.position_std_m = Some(fused.position_std_m);
        pose.support_px = Some(fused.support_px);
        match &params.base_from_camera {
            Some(t) => pose.with_base(t),
            None => pose,
        }
    });
    match pose {
        Ok(pose) if pose.is_finite() && finite(&fused.cut_point) => {
            target.cut_pose = Some(pose);
            if let Some(why) = fused.unreliable {
                target.reason = Some(format!("unreliable: {why}"));
            }
        }
        Ok(_) => target.reason = Some("cut pose is not finite".to_string()),
        Err(e) => target.reason = Some(e.to_string()),
    }
    target
}

#[cfg(test)]
mod tests {
    use ndarray::Array3;

    use super::*;
    use crate::depth::DepthImage;
    use crate::engine::NamedTensors;
    use crate::formats::ModelRole;
    use crate::testing::{
        FakeEngine, planted_detector, planted_simcc, spec, test_camera, tilted_plane_frame,
    };

    #[test]
    fn known_answer_cut_pose_from_fake_models() {
        let det = spec("det", ModelRole::Detector, ModelFormat::Yolov8, 320, 320);
        let kp = spec("kp", ModelRole::Keypoints, ModelFormat::Simcc, 256, 192);
        let engine = FakeEngine::new().with_model("det", planted_detector).with_model("kp", planted_simcc);
        let models = TomatoModels { detector: &det, keypoints: Some(&kp) };
        // The plain slanted plane has no fruit to fit a sphere to: this checks the plumbing
        // with the window sampler; the fit's accuracy is the accuracy suite's business.
        let mut params = TomatoParams::for_models(&models);
        params.depth_fusion = DepthFusion::Sample;
        let mut t = Timings::default();
        let targets = run_tomato(&tilted_plane_frame(), &models, &params, &engine, &mut t).expect("runs");
        assert_eq!(targets.len(), 1);
        let target = &targets[0];
        assert_eq!(target.bbox, [260.0, 100.0, 380.0, 340.0]);
        // Crop: centre (320, 220), scale (225, 300). Abscission (96, 70) → (320, 152.03125).
        let a = target.keypoints[1].uv;
        assert!((a[0] - 320.0).abs() < 1e-9 && (a[1] - 152.03125).abs() < 1e-9, "{a:?}");
        let c = target.keypoints[2].uv;
        assert!((c[0] - (100.0 / 192.0 * 225.0 + 207.5)).abs() < 1e-9);
        // The analytic pose: the keypoints deprojected on the plane (the median of a linear
        // ramp over a symmetric window is its centre value; depth samples sit on whole pixels).
        let z = |v: f64| 0.5 + 0.0005 * (v.round() - 240.0);
        let cam = test_camera();
        let pa = cam.deproject(a[0], a[1], z(a[1]));
        let pc = cam.deproject(c[0], c[1], z(c[1]));
        let want = CutPose::from_pedicel(&pa, &pc, crate::pose::PoseMethod::KeypointsFit).expect("pose");
        let got = target.cut_pose.as_ref().expect("a cut pose");
        for i in 0..3 {
            assert!((got.position[i] - want.position[i]).abs() < 1e-4, "position {i}");
            assert!((got.direction[i] - want.direction[i]).abs() < 1e-3, "direction {i}");
        }
        assert!(got.yaw_deg > 0.0, "abscission left of the calyx: the pedicel leans left (yaw > 0)");
        assert!(got.pitch_deg > 0.0, "upper end nearer the camera: pitch > 0");
        assert_eq!(engine.calls(), vec![("det".to_string(), 1), ("kp".to_string(), 1)]);
        let stages: Vec<&str> = t.stages.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(stages, ["preprocess", "infer:det", "postprocess", "infer:kp", "fusion"]);
    }

    #[test]
    fn all_crops_of_all_frames_go_in_one_keypoint_batch() {
        let det = spec("det", ModelRole::Detector, ModelFormat::Yolov8, 320, 320);
        let kp = spec("kp", ModelRole::Keypoints, ModelFormat::Simcc, 256, 192);
        let engine = FakeEngine::new().with_model("det", planted_detector).with_model("kp", planted_simcc);
        let models = TomatoModels { detector: &det, keypoints: Some(&kp) };
        let params = TomatoParams::for_models(&models);
        let f = tilted_plane_frame();
        let frames = [&f, &f, &f];
        let out =
            run_tomato_batch(&frames, &models, &params, &engine, &mut Timings::default()).expect("runs");
        assert_eq!(out.len(), 3);
        assert_eq!(engine.calls(), vec![("det".to_string(), 3), ("kp".to_string(), 3)]);
    }

    #[test]
    fn low_scores_and_missing_depth_are_reasons_not_nan() {
        let det = spec("det", ModelRole::Detector, ModelFormat::Yolov8, 320, 320);
        let kp = spec("kp", ModelRole::Keypoints, ModelFormat::Simcc, 256, 192);
        let engine = FakeEngine::new().with_model("det", planted_detector).with_model("kp", planted_simcc);
        let models = TomatoModels { detector: &det, keypoints: Some(&kp) };
        let mut params = TomatoParams::for_models(&models);
        params.keypoint_threshold = 0.95;
        let targets = run_tomato(&tilted_plane_frame(), &models, &params, &engine, &mut Timings::default())
            .expect("runs");
        assert!(targets[0].cut_pose.is_none());
        assert!(targets[0].reason.as_deref().is_some_and(|r| r.contains("under threshold")));

        params.keypoint_threshold = 0.3;
        let zeros = DepthImage::from_metres(640, 480, vec![0.0; 640 * 480]).expect("size");
        let f = Frame::rgbd(RgbImage::new(640, 480), zeros, test_camera()).expect("frame");
        let targets = run_tomato(&f, &models, &params, &engine, &mut Timings::default()).expect("runs");
        assert!(targets[0].reason.as_deref().is_some_and(|r| r.contains("no valid depth")));
        let json = serde_json::to_string(&targets).expect("serialises");
        assert!(!json.contains("NaN") && !json.contains("inf"));
    }

    #[test]
    fn pose_detector_stands_in_for_simcc() {
        let mut det = spec("pose", ModelRole::Detector, ModelFormat::Yolov8Pose, 320, 320);
        det.keypoint_names = KEYPOINT_ROLES.iter().map(|s| s.to_string()).collect();
        let engine = FakeEngine::new().with_model("pose", |inputs| {
            let b = inputs[0].1.shape()[0];
            let mut out = Array3::<f32>::zeros((b, 4 + 1 + 12, 4));
            let row = [
                160.0, 150.0, 60.0, 120.0, 0.9, 160.0, 100.0, 0.9, 160.0, 110.0, 0.9, 162.0, 125.0, 0.9,
                160.0, 170.0, 0.9,
            ];
            for (c, v) in row.iter().enumerate() {
                out[[0, c, 2]] = *v;
            }
            Ok(vec![("output0".to_string(), Tensor::F32(out.into_dyn()))])
        });
        let models = TomatoModels { detector: &det, keypoints: None };
        let params = TomatoParams::for_models(&models);
        let targets = run_tomato(&tilted_plane_frame(), &models, &params, &engine, &mut Timings::default())
            .expect("runs");
        assert_eq!(targets[0].keypoints[1].uv, [320.0, 140.0]);
        assert!(targets[0].cut_pose.is_some(), "{:?}", targets[0].reason);
    }

    /// A `yolov8-seg` detector (320×320): the planted box, its mask the left half of the
    /// input (prototype 0 is +1 there, −1 elsewhere; the box's coefficient 0 is 1).
    fn planted_seg(inputs: &NamedTensors) -> Result<NamedTensors, crate::engine::EngineError> {
        let b = inputs.first().map_or(1, |(_, t)| t.shape()[0]);
        let mut out = Array3::<f32>::zeros((b, 4 + 1 + 32, 4));
        let mut protos = ndarray::Array4::<f32>::zeros((b, 32, 80, 80));
        for i in 0..b {
            for (c, v) in [160.0, 150.0, 60.0, 120.0, 0.9, 1.0].iter().enumerate() {
                out[[i, c, 0]] = *v;
            }
            let mut proto = protos.index_axis_mut(ndarray::Axis(0), i);
            for ((_, x), p) in proto.index_axis_mut(ndarray::Axis(0), 0).indexed_iter_mut() {
                *p = if x < 40 { 1.0 } else { -1.0 };
            }
        }
        Ok(vec![
            ("output0".to_string(), Tensor::F32(out.into_dyn())),
            ("output1".to_string(), Tensor::F32(protos.into_dyn())),
        ])
    }

    #[test]
    fn a_seg_detectors_mask_reaches_the_fusion() {
        let det = spec("seg", ModelRole::InstanceSegmenter, ModelFormat::Yolov8Seg, 320, 320);
        let engine = FakeEngine::new().with_model("seg", planted_seg).with_model("kp", planted_simcc);
        let f = tilted_plane_frame();
        let run = DetectorRun::new(&det, det.nms);
        let objects = detect_batch(&[f.rgb()], &run, &engine, &mut Timings::default()).expect("detects");
        let object = &objects[0][0];
        let mask = object.mask.as_ref().expect("a seg detector's object has a mask");
        // Box (260, 100)–(380, 340) in the image; the left half of the input is u < 320.
        assert!(mask.get(270, 200) && !mask.get(350, 200));
        let kps: Vec<Keypoint> = [[320.0, 150.0], [320.0, 160.0], [321.0, 180.0], [322.0, 250.0]]
            .iter()
            .map(|&uv| Keypoint {
                name: String::new(),
                uv,
                score: 0.9,
                xyz: None,
                sigma_px: None,
                refined_uv: None,
            })
            .collect();
        let obs = observation(object, &kps, &[0, 1, 2, 3], 0.3);
        let fruit = obs.mask.as_ref().expect("the mask goes into the fusion's observation");
        let (mut inside, mut agree) = (0, true);
        for v in 90..350 {
            for u in 250..390 {
                agree &= fruit.contains(u as i64, v as i64) == mask.get(u, v);
                inside += usize::from(fruit.contains(u as i64, v as i64));
            }
        }
        assert!(agree, "the observation's mask is the detector's, pixel for pixel");
        assert_eq!(inside, mask.area());
        assert!(inside > 50 * 230, "{inside} pixels");
        // A box detector gives none: the fusion then takes the box.
        let boxed = Object { mask: None, ..object.clone() };
        assert!(observation(&boxed, &kps, &[0, 1, 2, 3], 0.3).mask.is_none());

        // And through the pipeline: the seg detector stands in the detector slot.
        let kp = spec("kp", ModelRole::Keypoints, ModelFormat::Simcc, 256, 192);
        let models = TomatoModels { detector: &det, keypoints: Some(&kp) };
        let targets =
            run_tomato(&f, &models, &TomatoParams::for_models(&models), &engine, &mut Timings::default())
                .expect("runs");
        assert_eq!(targets.len(), 1);
    }

    /// A SimCC model (256×192, split ratio 2) that sees where the image is bright — the
    /// brightness-weighted centroid of the crop's first channel — and answers it, for every
    /// keypoint, as Gaussians of 4 bins, `bias` bins to the right on x. It is equivariant
    /// under mirroring, as a trained model is approximately.
    fn centroid_simcc(inputs: &NamedTensors, bias: f64) -> Result<NamedTensors, crate::engine::EngineError> {
        let Some((_, Tensor::F32(img))) = inputs.first() else {
            return Err(crate::engine::EngineError::UnknownModel("no f32 input".into()));
        };
        let b = img.shape()[0];
        let mut x = Array3::<f32>::zeros((b, 4, 384));
        let mut y = Array3::<f32>::zeros((b, 4, 512));
        let gauss = |i: usize, mu: f64| (0.05 + (-(i as f64 - mu).powi(2) / 32.0).exp()) as f32;
        for n in 0..b {
            let (mut m, mut mx, mut my) = (0.0, 0.0, 0.0);
            for r in 0..256 {
                for c in 0..192 {
                    let w = f64::from(img[[n, 0, r, c]]).max(0.0);
                    (m, mx, my) = (m + w, mx + w * c as f64, my + w * r as f64);
                }
            }
            let (cx, cy) = (mx / m, my / m);
            for k in 0..4 {
                for i in 0..384 {
                    x[[n, k, i]] = gauss(i, 2.0 * cx + bias);
                }
                for i in 0..512 {
                    y[[n, k, i]] = gauss(i, 2.0 * cy);
                }
            }
        }
        Ok(vec![
            ("simcc_x".to_string(), Tensor::F32(x.into_dyn())),
            ("simcc_y".to_string(), Tensor::F32(y.into_dyn())),
        ])
    }

    #[test]
    fn flip_test_averages_the_mirrored_crop_in_the_same_batch() {
        // A white 5×5 square at (298..303, 210..215) on black, depth as `frame()`.
        let mut rgb = RgbImage::new(640, 480);
        for v in 210..215 {
            for u in 298..303 {
                rgb.put_pixel(u, v, image::Rgb([255, 255, 255]));
            }
        }
        let f = Frame::rgbd(rgb, tilted_plane_frame().depth().cloned().expect("depth"), test_camera())
            .expect("frame");
        let det = spec("det", ModelRole::Detector, ModelFormat::Yolov8, 320, 320);
        let run = |bias: f64, flip: bool, max_batch: usize| {
            let mut kp = spec("kp", ModelRole::Keypoints, ModelFormat::Simcc, 256, 192);
            (kp.flip_test, kp.max_batch) = (flip, max_batch);
            let engine = FakeEngine::new()
                .with_model("det", planted_detector)
                .with_model("kp", move |i| centroid_simcc(i, bias));
            let models = TomatoModels { detector: &det, keypoints: Some(&kp) };
            let mut params = TomatoParams::for_models(&models);
            assert_eq!(params.flip_test, flip, "the pipeline takes the model's switch");
            params.depth_fusion = DepthFusion::Sample;
            let targets = run_tomato(&f, &models, &params, &engine, &mut Timings::default()).expect("runs");
            (targets[0].keypoints[1].uv, engine.calls())
        };
        let (truth, calls) = run(0.0, false, 8);
        assert_eq!(calls[1], ("kp".to_string(), 1));
        assert!((truth[0] - 300.0).abs() < 0.6 && (truth[1] - 212.0).abs() < 0.6, "{truth:?}");
        // The crop maps 192 input px to 225 image px: 3 bins = 1.5 input px = 1.76 image px.
        // (Crop and mirror then answer 6 bins apart, 1.5 of their sigmas: one mode.)
        let (biased, _) = run(3.0, false, 8);
        assert!((biased[0] - truth[0] - 1.5 * 225.0 / 192.0).abs() < 0.05, "{biased:?} vs {truth:?}");
        let (flipped, calls) = run(3.0, true, 8);
        assert_eq!(calls[1], ("kp".to_string(), 2), "crop and mirror in one batch");
        assert!((flipped[0] - truth[0]).abs() < 0.05 && (flipped[1] - truth[1]).abs() < 1e-6, "{flipped:?}");
        let (unbiased, _) = run(0.0, true, 8);
        assert!((unbiased[0] - truth[0]).abs() < 0.05, "mirroring moves nothing: {unbiased:?}");
        // A static-batch graph takes crop and mirror in two calls, with the same answer.
        let (split, calls) = run(3.0, true, 1);
        assert_eq!(&calls[1..], [("kp".to_string(), 1), ("kp".to_string(), 1)]);
        assert!((split[0] - flipped[0]).abs() < 1e-9);
    }
}

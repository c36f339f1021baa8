//! Pipeline P3 (seed 004) as a pipeline: the fruit detector (an instance segmenter, or a
//! plain detector whose box minus the background depth layer stands in for the mask), an
//! optional frame-wide semantic segmenter of branches (and leaves), then per fruit the
//! sphere Hough model and grasp ([`crate::apple`]) and per frame the obstacle octree.

use nalgebra::Isometry3;

use super::{DetectorRun, PipelineError, Timings, detect_batch};
use crate::apple::points::points_under_mask;
use crate::apple::{
    AppleParams, FruitModel, Obstacle, ObstacleLabels, fruit_with_base, model_fruit_split, obstacle_boxes,
};
use crate::boxes::{BBox, NmsParams};
use crate::decode::{DecodeError, Object};
use crate::depth::DepthImage;
use crate::engine::Engine;
use crate::formats::{ModelFormat, ModelSpec};
use crate::frame::Frame;
use crate::grape::roi::Roi;
use crate::grape::segment::segment_rois;
use crate::target::Target;

/// The models of one P3 run.
#[derive(Debug, Clone, Copy)]
pub struct AppleModels<'a> {
    /// The fruit detector: `yolov8-seg` (masks) or any detector (box minus background).
    pub detector: &'a ModelSpec,
    /// The semantic segmenter of branches (and leaves), for the obstacle map.
    pub segmenter: Option<&'a ModelSpec>,
}

/// The segmenter's obstacle classes, found by name (case-insensitive).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AppleClasses {
    /// `branch` (required).
    pub branch: u8,
    /// `leaf` (or `leaves`), optional.
    pub leaf: Option<u8>,
}

impl AppleClasses {
    /// The classes of `seg`; a segmenter that is not `semantic` or has no `branch` class is
    /// refused with a message naming the model and its classes (at load and per request).
    pub fn from_spec(seg: &ModelSpec) -> Result<Self, PipelineError> {
        if seg.format != ModelFormat::Semantic {
            return Err(PipelineError::Models(format!(
                "apple segmenter '{}' has format '{}', expected 'semantic'",
                seg.name, seg.format
            )));
        }
        let find = |names: &[&str]| {
            seg.class_names
                .iter()
                .position(|n| names.iter().any(|w| n.eq_ignore_ascii_case(w)))
                .and_then(|i| u8::try_from(i).ok())
        };
        let branch = find(&["branch"]).ok_or_else(|| {
            PipelineError::Models(format!(
                "apple segmenter '{}' has no class named 'branch' (classes: {:?})",
                seg.name, seg.class_names
            ))
        })?;
        Ok(Self { branch, leaf: find(&["leaf", "leaves"]) })
    }

    /// The obstacle classes.
    pub fn obstacles(&self) -> Vec<u8> {
        std::iter::once(self.branch).chain(self.leaf).collect()
    }
}

/// Resolved parameters of one P3 run.
#[derive(Debug, Clone)]
pub struct AppleRunParams {
    /// Detection thresholds.
    pub nms: NmsParams,
    /// Fruit modelling and octree constants.
    pub apple: AppleParams,
    /// Also return every pose and box in the robot base frame.
    pub base_from_camera: Option<Isometry3<f64>>,
}

/// What P3 returns for a frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AppleOutput {
    /// One target per fruit, with `fruit` and `grasp_pose` or a `reason`.
    pub targets: Vec<Target>,
    /// The obstacle boxes (empty without a segmenter or depth).
    pub obstacles: Vec<Obstacle>,
}

/// Runs P3 on one frame.
pub fn run_apple(
    frame: &Frame,
    models: &AppleModels<'_>,
    params: &AppleRunParams,
    engine: &dyn Engine,
    timings: &mut Timings,
) -> Result<AppleOutput, PipelineError> {
    let w = frame.width() as usize;
    let classes = models.segmenter.map(AppleClasses::from_spec).transpose()?;
    let run = DetectorRun { spec: models.detector, nms: params.nms, num_keypoints: 0 };
    let objects = detect_batch(&[frame.rgb()], &run, engine, timings)?.pop().unwrap_or_default();
    let labels = match (models.segmenter, classes) {
        (Some(seg), Some(_)) if !objects.is_empty() || frame.depth().is_some() => {
            Some(segment_frame(frame, seg, engine, timings)?)
        }
        _ => None,
    };
    let obstacle_classes = classes.map(|c| c.obstacles()).unwrap_or_default();
    let (Some(depth), Some(camera)) = (frame.depth(), frame.camera()) else {
        let targets = objects
            .iter()
            .map(|o| {
                target_of(o, models.detector, Err("no depth: the fruit model needs depth and camera".into()))
            })
            .collect();
        return Ok(AppleOutput { targets, obstacles: Vec::new() });
    };
    let (mut targets, mut spheres) = (Vec::with_capacity(objects.len()), Vec::new());
    timings.time("fusion", || {
        for o in &objects {
            let apple = &params.apple;
            let (fit, all) = fruit_pixels(o, depth, apple, labels.as_deref(), &obstacle_classes, w);
            let points = |px: Vec<(usize, usize)>| {
                points_under_mask(depth, camera, px, apple.min_depth_m, apple.max_depth_m)
            };
            let model = model_fruit_split(&points(fit), &points(all), apple);
            if let Ok(m) = &model {
                spheres.push(m.sphere);
            }
            let mut t = target_of(o, models.detector, model.map_err(|e| e.to_string()));
            if let Some(base) = &params.base_from_camera {
                t.fruit = t.fruit.take().map(|f| fruit_with_base(f, base));
                t.grasp_pose = t.grasp_pose.take().map(|p| p.with_base(base));
            }
            targets.push(t);
        }
    });
    let obstacles = match &labels {
        Some(labels) => timings.time("octree", || {
            let octree = crate::apple::OctreeParams {
                max_depth_m: params.apple.max_depth_m,
                ..params.apple.octree.clone()
            };
            let l = ObstacleLabels { labels, classes: &obstacle_classes };
            let boxes = obstacle_boxes(depth, camera, &l, &spheres, &octree);
            match &params.base_from_camera {
                Some(base) => boxes.into_iter().map(|b| b.with_base(base)).collect(),
                None => boxes,
            }
        }),
        None => Vec::new(),
    };
    Ok(AppleOutput { targets, obstacles })
}

/// The target of a detected fruit, with its model or why there is none.
fn target_of(o: &Object, det: &ModelSpec, model: Result<FruitModel, String>) -> Target {
    let d = &o.detection;
    let mut t = Target::detected(det.class_name(d.class_id), d);
    match model {
        Ok(m) => {
            t.fruit = Some(m.fruit());
            t.grasp_pose = Some(m.grasp_pose());
            if m.grasp.clamped {
                t.extra.insert("grasp_clamped".into(), serde_json::Value::Bool(true));
            }
        }
        Err(reason) => t.reason = Some(reason),
    }
    t
}

/// Image pixels `(u, v)`.
type Pixels = Vec<(usize, usize)>;

/// The fruit's pixels: its instance mask, or (plain detector) its box minus the background
/// depth layer; returned twice, for the sphere fit without the pixels the segmenter calls
/// branch or leaf, and whole for the grasp. The grasp keeps only the pixels that see the
/// fitted sphere anyway (`apple::on_sphere`), and a coarse segmenter's labels straddle the
/// fruit's rim: left out, they would take rim pixels from one side and tilt the approach.
fn fruit_pixels(
    o: &Object,
    depth: &DepthImage,
    params: &AppleParams,
    labels: Option<&[u8]>,
    obstacle_classes: &[u8],
    width: usize,
) -> (Pixels, Pixels) {
    let all: Pixels = match &o.mask {
        Some(mask) => mask.pixels().collect(),
        None => box_minus_background(&o.detection.bbox, depth, params),
    };
    let not_obstacle = |&(u, v): &(usize, usize)| {
        labels.and_then(|l| l.get(v * width + u)).is_none_or(|c| !obstacle_classes.contains(c))
    };
    (all.iter().copied().filter(not_obstacle).collect(), all)
}

/// The pixels of `bbox` whose depth lies within `radius_max_m` of the fruit's depth, taken
/// as the median depth of the box's central half (the fruit fills a box's centre even when
/// up to ~40 % of it is hidden); what lies farther behind or in front is background or
/// occluder. The denoising and the Hough transform deal with what slips through.
pub fn box_minus_background(bbox: &BBox, depth: &DepthImage, params: &AppleParams) -> Vec<(usize, usize)> {
    let size = |n: usize| u32::try_from(n).unwrap_or(u32::MAX);
    let Some(span) = bbox.pixel_span(size(depth.width()), size(depth.height())) else { return Vec::new() };
    // Inclusive last column and row.
    let (x0, y0, x1, y1) = (span.u0 as usize, span.v0 as usize, span.u1 as usize - 1, span.v1 as usize - 1);
    if x1 <= x0 || y1 <= y0 {
        return Vec::new();
    }
    let (qw, qh) = ((x1 - x0) / 4, (y1 - y0) / 4);
    let mut centre: Vec<f32> = (y0 + qh..=y1 - qh)
        .flat_map(|v| (x0 + qw..=x1 - qw).map(move |u| (u, v)))
        .filter_map(|(u, v)| depth.get(u as i64, v as i64))
        .collect();
    let Some(z_fruit) = crate::depth::median_m(&mut centre) else { return Vec::new() };
    let band = params.radius_max_m as f32;
    (y0..=y1)
        .flat_map(|v| (x0..=x1).map(move |u| (u, v)))
        .filter(|&(u, v)| depth.get(u as i64, v as i64).is_some_and(|z| (z - z_fruit).abs() <= band))
        .collect()
}

/// The segmenter's labels over the whole frame: one run on the frame letterboxed into a
/// square (the grape ROI machinery with a ROI holding the frame), mapped back to pixels.
fn segment_frame(
    frame: &Frame,
    seg: &ModelSpec,
    engine: &dyn Engine,
    timings: &mut Timings,
) -> Result<Vec<u8>, PipelineError> {
    let (w, h) = (i64::from(frame.width()), i64::from(frame.height()));
    let side = w.max(h);
    let roi = Roi { x0_px: -(side - w) / 2, y0_px: -(side - h) / 2, side_px: side };
    let start = std::time::Instant::now();
    let (maps, engine_s) = segment_rois(frame.rgb(), &[roi], seg, engine)?;
    let total_ms = start.elapsed().as_secs_f64() * 1e3;
    timings.add(&format!("infer:{}", seg.name), engine_s * 1e3);
    timings.add("postprocess", (total_ms - engine_s * 1e3).max(0.0));
    let map = maps.first().ok_or_else(|| DecodeError {
        format: seg.format,
        reason: format!("segmenter '{}' returned no map", seg.name),
    })?;
    let rect = roi.clip(frame.width(), frame.height());
    Ok(map.to_image(&roi, &rect).into_raw())
}

#[cfg(test)]
mod tests {
    use image::RgbImage;
    use nalgebra::{Point3, Vector3};

    use super::*;
    use crate::camera::CameraIntrinsics;
    use crate::formats::ModelRole;
    use crate::testing::{FakeEngine, planted_detector, spec};

    /// A 320×320 frame: a sphere of radius 40 mm at 0.5 m on the optical axis at pixel
    /// (160, 150) — inside the planted detector's box [130, 90, 190, 210] — before a wall
    /// at 0.9 m.
    fn frame() -> (Frame, Point3<f64>) {
        let camera = CameraIntrinsics { fx: 300.0, fy: 300.0, cx: 160.0, cy: 160.0, depth_scale: 0.001 };
        let centre = camera.deproject(160.0, 150.0, 0.5);
        let sphere = crate::fusion::Sphere { center: centre, radius_m: 0.04 };
        let mut z = vec![0.9f32; 320 * 320];
        for v in 0..320 {
            for u in 0..320 {
                let ray = Vector3::new((u as f64 - 160.0) / 300.0, (v as f64 - 160.0) / 300.0, 1.0);
                if let Some((near, _)) = sphere.ray_intersections(&ray) {
                    z[v * 320 + u] = near as f32;
                }
            }
        }
        let depth = DepthImage::from_metres(320, 320, z).expect("size");
        (Frame::rgbd(RgbImage::new(320, 320), depth, camera).expect("frame"), centre)
    }

    fn params() -> AppleRunParams {
        AppleRunParams { nms: NmsParams::default(), apple: AppleParams::default(), base_from_camera: None }
    }

    #[test]
    fn a_detector_box_minus_the_background_gives_the_fruit_and_its_grasp() {
        let det = spec("det", ModelRole::Detector, ModelFormat::Yolov8, 320, 320);
        let engine = FakeEngine::new().with_model("det", planted_detector);
        let (frame, centre) = frame();
        let models = AppleModels { detector: &det, segmenter: None };
        let out = run_apple(&frame, &models, &params(), &engine, &mut Timings::default()).expect("run");
        assert_eq!(out.targets.len(), 1);
        assert!(out.obstacles.is_empty());
        let t = &out.targets[0];
        let fruit = t.fruit.as_ref().expect("fruit");
        assert!((Point3::from(fruit.center) - centre).norm() < 0.002, "{fruit:?}");
        assert!((fruit.radius_m - 0.04).abs() < 0.002, "{fruit:?}");
        let g = t.grasp_pose.as_ref().expect("grasp");
        assert_eq!(g.method, crate::pose::PoseMethod::SphereHough);
        let ray = centre.coords.normalize();
        assert!(Vector3::from(g.direction).angle(&ray).to_degrees() < 2.0, "{g:?}");
    }

    #[test]
    fn no_depth_is_a_reason_and_a_segmenter_without_branch_is_refused() {
        let det = spec("det", ModelRole::Detector, ModelFormat::Yolov8, 320, 320);
        let engine = FakeEngine::new().with_model("det", planted_detector);
        let models = AppleModels { detector: &det, segmenter: None };
        let rgb_only = Frame::rgb_only(RgbImage::new(320, 320)).expect("frame");
        let out = run_apple(&rgb_only, &models, &params(), &engine, &mut Timings::default()).expect("run");
        assert!(out.targets[0].reason.as_deref().is_some_and(|r| r.contains("no depth")));
        assert!(out.targets[0].fruit.is_none());

        let mut seg = spec("seg", ModelRole::SemanticSegmenter, ModelFormat::Semantic, 128, 128);
        seg.class_names = vec!["background".into(), "apple".into(), "leaf".into()];
        let err = AppleClasses::from_spec(&seg).expect_err("no branch");
        assert!(err.to_string().contains("'branch'") && err.to_string().contains("seg"), "{err}");
        seg.class_names.push("Branch".into());
        assert_eq!(
            AppleClasses::from_spec(&seg).expect("classes"),
            AppleClasses { branch: 3, leaf: Some(2) }
        );
    }
}

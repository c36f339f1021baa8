//! Reconciling a manifest entry with what its graph says about itself (pure).
//!
//! The manifest may leave out what the graph states (class names from `names`, the input
//! size from static dims or `imgsz`, the keypoint count from `kpt_shape` or the SimCC
//! outputs); where both state something they must agree, and the graph's I/O must match the
//! declared format ([`check_contract`]). Every refusal says what was expected and what was
//! found.

use std::collections::BTreeMap;

use cutpose_core::boxes::NmsParams;
use cutpose_core::formats::{
    ElementType, Letterbox, ModelFormat, ModelSpec, Preprocessing, TensorInfo, TomatoKeypoint,
    UltralyticsMetadata, check_contract,
};

use crate::manifest::ModelEntry;
use crate::metadata::parse_ultralytics;

/// Default minimum detection confidence (Ultralytics predict).
pub const DEFAULT_CONF: f32 = 0.25;
/// Default NMS IoU threshold (Ultralytics).
pub const DEFAULT_IOU: f32 = 0.7;
/// Default most detections kept (Ultralytics).
pub const DEFAULT_MAX_DET: usize = 300;
/// Default keypoint score threshold.
pub const DEFAULT_KEYPOINT_THRESHOLD: f32 = 0.3;
/// Default SimCC split ratio (RTMPose).
pub const DEFAULT_SIMCC_SPLIT_RATIO: f32 = 2.0;

/// A manifest entry and its graph, reconciled.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Resolved {
    pub spec: ModelSpec,
    /// Classes the output layout implies (`None` when the layout does not tell).
    pub num_classes: Option<usize>,
    /// Whether every input has a dynamic batch axis.
    pub dynamic_batch: bool,
    /// Whether requests may be merged along axis 0 (dynamic batch in and out).
    pub batchable: bool,
    /// The `task` metadata, when present.
    pub task: Option<String>,
}

fn expected_task(format: ModelFormat) -> Option<&'static str> {
    match format {
        ModelFormat::Yolov8 | ModelFormat::YoloEnd2end => Some("detect"),
        ModelFormat::Yolov8Seg => Some("segment"),
        ModelFormat::Yolov8Pose => Some("pose"),
        ModelFormat::Yolov5
        | ModelFormat::Rtmdet
        | ModelFormat::Simcc
        | ModelFormat::Semantic
        | ModelFormat::LinearSvm => None,
    }
}

fn format_for_task(task: &str, end2end: bool) -> Option<&'static str> {
    match (task, end2end) {
        ("detect", true) => Some("yolo-end2end"),
        ("detect", false) => Some("yolov8"),
        ("segment", _) => Some("yolov8-seg"),
        ("pose", _) => Some("yolov8-pose"),
        _ => None,
    }
}

fn check_task(format: ModelFormat, md: &UltralyticsMetadata) -> Result<(), String> {
    let Some(task) = md.task.as_deref() else { return Ok(()) };
    let hint = format_for_task(task, md.end2end == Some(true))
        .map(|f| format!(" (declare format {f})"))
        .unwrap_or_else(|| format!(" (task '{task}' is not supported)"));
    match expected_task(format) {
        Some(want) if want == task => Ok(()),
        Some(want) => Err(format!(
            "format {format} expects an Ultralytics '{want}' export, found metadata task '{task}'{hint}"
        )),
        None => Err(format!(
            "format {format} expects no Ultralytics task metadata, found task '{task}' (an Ultralytics v8-style export){hint}"
        )),
    }
}

/// Whether `output0`'s shape shows NMS inside the graph (`[B, 300, 6]`: rows of x1, y1, x2,
/// y2, score, class) or raw predictions (`[B, 4+nc, anchors]`, thousands of anchors);
/// `None` when its axes are dynamic.
fn graph_has_nms(outputs: &[TensorInfo]) -> Option<bool> {
    let out0 = outputs.iter().find(|t| t.name == "output0")?;
    match out0.shape.as_slice() {
        [_, Some(rows), Some(6)] if *rows > 6 => Some(true),
        [_, Some(_), Some(anchors)] if *anchors > 6 => Some(false),
        _ => None,
    }
}

/// The layout an Ultralytics export really has. For detect exports, `yolov8` and
/// `yolo-end2end` name the same model family: which one a graph is follows from its
/// metadata (`end2end`, or `args['nms']` for `nms=True` exports) and the shape of `output0`,
/// so a user need not know how the model was exported. Segment and pose exports with NMS
/// inside the graph have a layout no decoder here reads: refused, saying how to export.
fn recognise_layout(
    declared: ModelFormat,
    outputs: &[TensorInfo],
    md: &UltralyticsMetadata,
) -> Result<ModelFormat, String> {
    let nms_in_graph = md.end2end.or(graph_has_nms(outputs));
    match (declared, nms_in_graph) {
        (ModelFormat::Yolov8 | ModelFormat::YoloEnd2end, Some(true)) => Ok(ModelFormat::YoloEnd2end),
        (ModelFormat::Yolov8 | ModelFormat::YoloEnd2end, Some(false)) => Ok(ModelFormat::Yolov8),
        (ModelFormat::Yolov8Seg | ModelFormat::Yolov8Pose, Some(true)) => Err(format!(
            "format {declared}: this export has NMS inside the graph (metadata end2end / args nms=True, \
             output0 [B,300,6+extra]); cutpose reads {declared} exports with raw predictions: export again \
             with nms=False (and end2end=False for yolov10/yolo26)"
        )),
        _ => Ok(declared),
    }
}

/// The manifest's `keypoint_roles` as output indices (every role is present: the manifest
/// loader checks that); each named keypoint must be one of the model's.
fn role_indices(roles: &BTreeMap<TomatoKeypoint, String>, names: &[String]) -> Result<[usize; 4], String> {
    let mut out = [0; 4];
    for (slot, role) in out.iter_mut().zip(TomatoKeypoint::ALL) {
        let name = roles.get(&role).ok_or_else(|| format!("keypoint_roles lacks {}", role.as_str()))?;
        *slot = names.iter().position(|n| n == name).ok_or_else(|| {
            format!(
                "keypoint_roles: {} = {name:?} is not one of the model's keypoints {names:?}",
                role.as_str()
            )
        })?;
    }
    Ok(out)
}

/// One axis of the input size from its three possible sources; all that are present agree.
fn axis(name: &str, sources: [(&str, Option<usize>); 3]) -> Result<usize, String> {
    let present: Vec<(&str, usize)> = sources.iter().filter_map(|(s, v)| v.map(|v| (*s, v))).collect();
    let Some(&(first_src, first)) = present.first() else {
        return Err(format!(
            "input {name} unknown: the graph's {name} axis is dynamic and neither manifest input_size nor metadata imgsz gives it"
        ));
    };
    if let Some((src, v)) = present.iter().find(|(_, v)| *v != first) {
        return Err(format!("input {name}: {first_src} says {first}, {src} says {v}"));
    }
    Ok(first)
}

fn numbered(n: usize) -> Vec<String> {
    (0..n).map(|i| i.to_string()).collect()
}

/// Reconciles `entry` with its graph's inputs, outputs and `metadata_props`. `max_batch` is
/// the engine's batching cap, the largest batch reported for a dynamic batch axis.
pub(crate) fn resolve(
    entry: &ModelEntry,
    inputs: &[TensorInfo],
    outputs: &[TensorInfo],
    props: &BTreeMap<String, String>,
    max_batch: usize,
) -> Result<Resolved, String> {
    let md = parse_ultralytics(props)?;
    check_task(entry.format, &md)?;
    let format = recognise_layout(entry.format, outputs, &md)?;

    let manifest_k = entry.keypoints.as_ref().map(Vec::len);
    let metadata_k = match md.kpt_shape {
        Some((k, 3)) => Some(k),
        Some((k, d)) if format == ModelFormat::Yolov8Pose => {
            return Err(format!(
                "format yolov8-pose expects kpt_shape [K, 3] (x, y, visibility), found [{k}, {d}]"
            ));
        }
        Some((k, _)) => Some(k),
        None => None,
    };
    if let (Some(m), Some(g)) = (manifest_k, metadata_k)
        && m != g
    {
        return Err(format!("manifest lists {m} keypoints, metadata kpt_shape has {g}"));
    }
    let facts = check_contract(format, inputs, outputs, metadata_k.or(manifest_k))?;

    // Input size: the graph's static dims, the manifest, then imgsz.
    let manifest_hw = entry.input_size.map(|[h, w]| (h, w));
    let input_h = axis(
        "height",
        [
            ("the graph", facts.input_h),
            ("manifest input_size", manifest_hw.map(|s| s.0)),
            ("metadata imgsz", md.imgsz.map(|s| s.0)),
        ],
    )?;
    let input_w = axis(
        "width",
        [
            ("the graph", facts.input_w),
            ("manifest input_size", manifest_hw.map(|s| s.1)),
            ("metadata imgsz", md.imgsz.map(|s| s.1)),
        ],
    )?;

    // Classes: the manifest, else the graph's names; both must fit the output layout.
    let names: Vec<String> = md.names.values().cloned().collect();
    if let Some(classes) = &entry.classes
        && !names.is_empty()
        && classes.len() != names.len()
    {
        return Err(format!("manifest lists {} classes, metadata names has {}", classes.len(), names.len()));
    }
    let class_names = entry.classes.clone().unwrap_or(names);
    if let Some(nc) = facts.num_classes
        && !class_names.is_empty()
        && class_names.len() != nc
    {
        let source = if entry.classes.is_some() { "manifest classes" } else { "metadata names" };
        return Err(format!("the output layout has {nc} classes, {source} lists {}", class_names.len()));
    }

    // Keypoints: count from the outputs (SimCC K) or kpt_shape, names from the manifest.
    // A pose graph with a dynamic channel axis does not reveal K: take kpt_shape / the manifest.
    let num_k = facts.num_keypoints.or(if format == ModelFormat::Yolov8Pose {
        metadata_k.or(manifest_k)
    } else {
        None
    });
    if let (Some(m), Some(k)) = (manifest_k, num_k)
        && m != k
    {
        return Err(format!("manifest lists {m} keypoints, the outputs have {k}"));
    }
    if let (Some(k), false) = (num_k, md.kpt_names.is_empty())
        && md.kpt_names.len() != k
    {
        return Err(format!(
            "metadata kpt_names has {} names, the model has {k} keypoints",
            md.kpt_names.len()
        ));
    }
    let keypoint_names = entry.keypoints.clone().unwrap_or_else(|| {
        if md.kpt_names.is_empty() { numbered(num_k.unwrap_or(0)) } else { md.kpt_names.clone() }
    });

    let keypoint_roles =
        entry.keypoint_roles.as_ref().map(|roles| role_indices(roles, &keypoint_names)).transpose()?;

    let simcc_split_ratio = entry.simcc_split_ratio.unwrap_or(DEFAULT_SIMCC_SPLIT_RATIO);
    if format == ModelFormat::Simcc {
        for (out, size, axis_name) in [(&outputs[0], input_w, "W"), (&outputs[1], input_h, "H")] {
            let want = (size as f32 * simcc_split_ratio).round() as usize;
            if let Some(bins) = out.shape[2]
                && bins != want
            {
                return Err(format!(
                    "{} expects {want} bins ({axis_name} {size} × split ratio {simcc_split_ratio}), found {bins}",
                    out.name
                ));
            }
        }
    }

    for t in inputs.iter().chain(outputs) {
        if !matches!(t.dtype, ElementType::F32 | ElementType::I64 | ElementType::I32) {
            return Err(format!("the engine handles float32, int64 and int32 tensors, found {t}"));
        }
    }

    let dynamic_batch = inputs.iter().all(|t| t.shape.first().is_some_and(Option::is_none));
    let batchable = dynamic_batch && outputs.iter().all(|t| t.shape.first().is_some_and(Option::is_none));
    let max_batch = if dynamic_batch { max_batch.max(1) } else { inputs[0].shape[0].unwrap_or(1) };

    // Ultralytics' predict letterboxes dynamic-shape graphs to the stride multiple only.
    let dynamic_hw = facts.input_h.is_none() && facts.input_w.is_none();
    let letterbox = if dynamic_hw && format.preprocessing() == Preprocessing::UltralyticsRgb {
        Letterbox::Rect { stride: md.stride.unwrap_or(32) }
    } else {
        Letterbox::Fixed
    };
    let spec = ModelSpec {
        name: entry.name.clone(),
        role: entry.role,
        format,
        input_h,
        input_w,
        class_names,
        keypoint_names,
        nms: NmsParams {
            conf: entry.conf.unwrap_or(DEFAULT_CONF),
            iou: entry.iou.unwrap_or(DEFAULT_IOU),
            max_det: entry.max_det.unwrap_or(DEFAULT_MAX_DET),
            agnostic: false,
        },
        keypoint_threshold: entry.keypoint_threshold.unwrap_or(DEFAULT_KEYPOINT_THRESHOLD),
        simcc_split_ratio,
        max_batch,
        letterbox,
        keypoint_roles,
        flip_test: entry.flip_test,
    };
    Ok(Resolved { spec, num_classes: facts.num_classes, dynamic_batch, batchable, task: md.task })
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use cutpose_core::formats::ModelRole;

    use super::*;

    fn t(name: &str, dtype: ElementType, shape: &[Option<usize>]) -> TensorInfo {
        TensorInfo { name: name.into(), dtype, shape: shape.to_vec() }
    }

    fn entry(format: ModelFormat, role: ModelRole) -> ModelEntry {
        ModelEntry {
            name: "m".into(),
            role,
            format,
            file: PathBuf::from("m.onnx"),
            input_size: None,
            classes: None,
            keypoints: None,
            conf: None,
            iou: None,
            max_det: None,
            keypoint_threshold: None,
            simcc_split_ratio: None,
            keypoint_roles: None,
            flip_test: false,
        }
    }

    fn props(items: &[(&str, &str)]) -> BTreeMap<String, String> {
        items.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect()
    }

    const B: Option<usize> = None;

    fn yolov8_io(nc: usize) -> (Vec<TensorInfo>, Vec<TensorInfo>) {
        (
            vec![t("images", ElementType::F32, &[B, Some(3), Some(320), Some(320)])],
            vec![t("output0", ElementType::F32, &[B, Some(4 + nc), Some(2100)])],
        )
    }

    fn simcc_io() -> (Vec<TensorInfo>, Vec<TensorInfo>) {
        (
            vec![t("input", ElementType::F32, &[B, Some(3), Some(256), Some(192)])],
            vec![
                t("simcc_x", ElementType::F32, &[B, Some(4), Some(384)]),
                t("simcc_y", ElementType::F32, &[B, Some(4), Some(512)]),
            ],
        )
    }

    #[test]
    fn fills_from_ultralytics_metadata() {
        let (i, o) = yolov8_io(2);
        let md =
            props(&[("names", "{0: 'tomato', 1: 'peduncle'}"), ("imgsz", "[320, 320]"), ("task", "detect")]);
        let r = resolve(&entry(ModelFormat::Yolov8, ModelRole::Detector), &i, &o, &md, 8).expect("fits");
        assert_eq!(r.spec.class_names, ["tomato", "peduncle"]);
        assert_eq!((r.spec.input_h, r.spec.input_w), (320, 320));
        assert_eq!(r.spec.nms, NmsParams { conf: 0.25, iou: 0.7, max_det: 300, agnostic: false });
        assert_eq!(r.spec.keypoint_threshold, 0.3);
        assert_eq!(r.spec.simcc_split_ratio, 2.0);
        assert_eq!(r.spec.max_batch, 8);
        assert!(r.dynamic_batch && r.batchable);
        assert_eq!(r.num_classes, Some(2));
    }

    #[test]
    fn yolov8_declared_on_a_simcc_graph() {
        let (i, o) = simcc_io();
        let err = resolve(&entry(ModelFormat::Yolov8, ModelRole::Detector), &i, &o, &props(&[]), 8)
            .expect_err("wrong format");
        assert!(
            err.contains("yolov8 expects input 'images'") && err.contains("found inputs [input"),
            "{err}"
        );
    }

    #[test]
    fn task_pose_with_format_yolov8() {
        let (i, o) = yolov8_io(1);
        let err =
            resolve(&entry(ModelFormat::Yolov8, ModelRole::Detector), &i, &o, &props(&[("task", "pose")]), 8)
                .expect_err("mismatch");
        assert!(
            err.contains("'detect'") && err.contains("task 'pose'") && err.contains("yolov8-pose"),
            "{err}"
        );
    }

    fn nms_io(batch: Option<usize>) -> (Vec<TensorInfo>, Vec<TensorInfo>) {
        (
            vec![t("images", ElementType::F32, &[batch, Some(3), Some(320), Some(320)])],
            vec![t("output0", ElementType::F32, &[batch, Some(300), Some(6)])],
        )
    }

    #[test]
    fn nms_true_export_is_recognised_whichever_detect_format_is_declared() {
        // Ultralytics `nms=True`: end2end False, args nms True, output0 [1,300,6].
        let md =
            props(&[("task", "detect"), ("end2end", "False"), ("args", "{'nms': True, 'dynamic': False}")]);
        for declared in [ModelFormat::Yolov8, ModelFormat::YoloEnd2end] {
            for batch in [Some(1), None] {
                let (i, o) = nms_io(batch);
                let r = resolve(&entry(declared, ModelRole::Detector), &i, &o, &md, 8).expect("recognised");
                assert_eq!(r.spec.format, ModelFormat::YoloEnd2end, "{declared} {batch:?}");
            }
        }
        // No metadata at all: the shape tells.
        let (i, o) = nms_io(Some(1));
        let r =
            resolve(&entry(ModelFormat::Yolov8, ModelRole::Detector), &i, &o, &props(&[]), 8).expect("shape");
        assert_eq!(r.spec.format, ModelFormat::YoloEnd2end);
        // And a raw export declared yolo-end2end is read as the raw predictions it has.
        let (i, o) = yolov8_io(1);
        let md = props(&[("task", "detect"), ("end2end", "False")]);
        let r = resolve(&entry(ModelFormat::YoloEnd2end, ModelRole::Detector), &i, &o, &md, 8).expect("raw");
        assert_eq!(r.spec.format, ModelFormat::Yolov8);
    }

    #[test]
    fn pose_export_with_nms_inside_is_refused_saying_how_to_export() {
        let i = vec![t("images", ElementType::F32, &[B, Some(3), Some(320), Some(320)])];
        let o = vec![t("output0", ElementType::F32, &[B, Some(300), Some(6 + 51)])];
        let md = props(&[("task", "pose"), ("kpt_shape", "[17, 3]"), ("args", "{'nms': True}")]);
        let err = resolve(&entry(ModelFormat::Yolov8Pose, ModelRole::Detector), &i, &o, &md, 8)
            .expect_err("refused");
        assert!(err.contains("NMS inside the graph") && err.contains("nms=False"), "{err}");
    }

    #[test]
    fn class_counts_must_agree() {
        let (i, o) = yolov8_io(2);
        let mut e = entry(ModelFormat::Yolov8, ModelRole::Detector);
        e.classes = Some(vec!["tomato".into()]);
        let md = props(&[("names", "{0: 'tomato', 1: 'peduncle'}")]);
        let err = resolve(&e, &i, &o, &md, 8).expect_err("1 vs 2");
        assert!(err.contains("manifest lists 1 classes, metadata names has 2"), "{err}");
        let err = resolve(&e, &i, &o, &props(&[]), 8).expect_err("1 vs layout 2");
        assert!(err.contains("layout has 2 classes, manifest classes lists 1"), "{err}");
    }

    #[test]
    fn input_sizes_must_agree() {
        let (i, o) = yolov8_io(1);
        let mut e = entry(ModelFormat::Yolov8, ModelRole::Detector);
        e.input_size = Some([640, 640]);
        let err = resolve(&e, &i, &o, &props(&[]), 8).expect_err("640 vs 320");
        assert!(err.contains("the graph says 320, manifest input_size says 640"), "{err}");
        let err = resolve(
            &entry(ModelFormat::Yolov8, ModelRole::Detector),
            &i,
            &o,
            &props(&[("imgsz", "[320, 256]")]),
            8,
        )
        .expect_err("imgsz");
        assert!(err.contains("width") && err.contains("metadata imgsz says 256"), "{err}");
    }

    #[test]
    fn dynamic_input_size_needs_a_source() {
        let i = vec![t("images", ElementType::F32, &[B, Some(3), B, B])];
        let o = vec![t("output0", ElementType::F32, &[B, Some(5), B])];
        let e = entry(ModelFormat::Yolov8, ModelRole::Detector);
        let err = resolve(&e, &i, &o, &props(&[]), 8).expect_err("unknown size");
        assert!(err.contains("input height unknown"), "{err}");
        let r =
            resolve(&e, &i, &o, &props(&[("imgsz", "[480, 640]"), ("stride", "32")]), 8).expect("from imgsz");
        assert_eq!((r.spec.input_h, r.spec.input_w), (480, 640));
        assert_eq!(
            r.spec.letterbox,
            Letterbox::Rect { stride: 32 },
            "dynamic graphs letterbox as Ultralytics' predict"
        );
        let (i, o) = yolov8_io(1);
        assert_eq!(resolve(&e, &i, &o, &props(&[]), 8).expect("static").spec.letterbox, Letterbox::Fixed);
    }

    #[test]
    fn simcc_keypoints_and_bins() {
        let (i, o) = simcc_io();
        let mut e = entry(ModelFormat::Simcc, ModelRole::Keypoints);
        let r = resolve(&e, &i, &o, &props(&[]), 8).expect("fits");
        assert_eq!(r.spec.keypoint_names, ["0", "1", "2", "3"]);
        e.keypoints = Some(vec!["a".into(), "b".into()]);
        let err = resolve(&e, &i, &o, &props(&[]), 8).expect_err("2 vs 4");
        assert!(err.contains("manifest lists 2 keypoints, the outputs have 4"), "{err}");
        e.keypoints = None;
        e.simcc_split_ratio = Some(3.0);
        let err = resolve(&e, &i, &o, &props(&[]), 8).expect_err("ratio");
        assert!(err.contains("simcc_x expects 576 bins") && err.contains("found 384"), "{err}");
    }

    #[test]
    fn pose_keypoint_count_from_kpt_shape() {
        let i = vec![t("images", ElementType::F32, &[B, Some(3), Some(320), Some(320)])];
        let o = vec![t("output0", ElementType::F32, &[B, Some(4 + 1 + 12), Some(2100)])];
        let e = entry(ModelFormat::Yolov8Pose, ModelRole::Detector);
        let r = resolve(&e, &i, &o, &props(&[("task", "pose"), ("kpt_shape", "[4, 3]")]), 8).expect("fits");
        assert_eq!(r.num_classes, Some(1));
        assert_eq!(r.spec.keypoint_names.len(), 4);
        let err =
            resolve(&e, &i, &o, &props(&[("task", "pose"), ("kpt_shape", "[4, 2]")]), 8).expect_err("dims");
        assert!(err.contains("kpt_shape [K, 3]"), "{err}");
    }

    #[test]
    fn keypoint_roles_resolve_to_indices_of_named_keypoints() {
        let i = vec![t("images", ElementType::F32, &[B, Some(3), Some(320), Some(320)])];
        let o = vec![t("output0", ElementType::F32, &[B, Some(4 + 1 + 3 * 17), Some(2100)])];
        let coco = "{0: ['nose', 'left_eye', 'right_eye', 'left_ear', 'right_ear', 'left_shoulder', 'right_shoulder', \
                    'left_elbow', 'right_elbow', 'left_wrist', 'right_wrist', 'left_hip', 'right_hip', 'left_knee', \
                    'right_knee', 'left_ankle', 'right_ankle']}";
        let md = props(&[("task", "pose"), ("kpt_shape", "[17, 3]"), ("kpt_names", coco)]);
        let mut e = entry(ModelFormat::Yolov8Pose, ModelRole::Detector);
        let r = resolve(&e, &i, &o, &md, 8).expect("fits");
        assert_eq!(r.spec.keypoint_names[0], "nose", "names from kpt_names");
        assert_eq!(r.spec.keypoint_roles, None);
        let map =
            |names: [&str; 4]| Some(TomatoKeypoint::ALL.into_iter().zip(names.map(String::from)).collect());
        e.keypoint_roles = map(["left_wrist", "left_elbow", "left_shoulder", "nose"]);
        assert_eq!(resolve(&e, &i, &o, &md, 8).expect("mapped").spec.keypoint_roles, Some([9, 7, 5, 0]));
        e.keypoint_roles = map(["stem", "nose", "nose", "nose"]);
        let err = resolve(&e, &i, &o, &md, 8).expect_err("unknown name");
        assert!(err.contains("branch_point = \"stem\" is not one of the model's keypoints"), "{err}");
    }

    #[test]
    fn static_batch_is_reported() {
        let i = vec![t("images", ElementType::F32, &[Some(1), Some(3), Some(640), Some(640)])];
        let o = vec![t("output0", ElementType::F32, &[Some(1), Some(84), Some(8400)])];
        let r =
            resolve(&entry(ModelFormat::Yolov8, ModelRole::Detector), &i, &o, &props(&[]), 8).expect("fits");
        assert_eq!(r.spec.max_batch, 1);
        assert!(!r.dynamic_batch && !r.batchable);
    }

    #[test]
    fn yolov5_refuses_ultralytics_task() {
        let i = vec![t("images", ElementType::F32, &[B, Some(3), Some(320), Some(320)])];
        let o = vec![t("output0", ElementType::F32, &[B, Some(6300), Some(6)])];
        let e = entry(ModelFormat::Yolov5, ModelRole::Detector);
        assert!(resolve(&e, &i, &o, &props(&[("stride", "32"), ("names", "{0: 'grape'}")]), 8).is_ok());
        let err = resolve(&e, &i, &o, &props(&[("task", "detect")]), 8).expect_err("v8-style");
        assert!(err.contains("declare format yolov8"), "{err}");
    }
}

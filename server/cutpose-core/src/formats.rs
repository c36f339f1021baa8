//! Model roles and formats, the spec of a loaded model, and the I/O contract of each format.
//!
//! The contract check is pure: the engine reads a graph's actual inputs and outputs and
//! [`check_contract`] says whether they are what the declared format promises.

use std::collections::BTreeMap;
use std::fmt;

use serde::{Deserialize, Serialize};

use crate::boxes::NmsParams;

/// What a model does in a pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelRole {
    /// Boxes (and, for `yolov8-pose`, keypoints).
    Detector,
    /// Top-down keypoints on crops.
    Keypoints,
    /// Boxes with instance masks.
    InstanceSegmenter,
    /// Per-pixel classes.
    SemanticSegmenter,
    /// Tomato / other on a voxel's mean colour (P4's linear SVM: a small weights file, not
    /// a graph).
    ColorClassifier,
}

impl ModelRole {
    /// The manifest's spelling (`role = "…"`), which messages use too.
    pub fn as_str(&self) -> &'static str {
        match self {
            ModelRole::Detector => "detector",
            ModelRole::Keypoints => "keypoints",
            ModelRole::InstanceSegmenter => "instance_segmenter",
            ModelRole::SemanticSegmenter => "semantic_segmenter",
            ModelRole::ColorClassifier => "color_classifier",
        }
    }
}

/// The output layout of a model, as real exports produce it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ModelFormat {
    /// Ultralytics YOLOv8/11 detect: `output0` [B, 4+nc, N], channel-major, no objectness.
    Yolov8,
    /// YOLOv5: `output0` [B, N, 5+nc] with objectness.
    Yolov5,
    /// End-to-end export with NMS in the graph: [B, 300, 6] = x1,y1,x2,y2,score,class.
    YoloEnd2end,
    /// Ultralytics segment: `output0` [B, 4+nc+32, N] + `output1` protos [B, 32, H/4, W/4].
    Yolov8Seg,
    /// Ultralytics pose: [B, 4+nc+K·3, N].
    Yolov8Pose,
    /// mmdeploy RTMDet: `dets` [B, N, 5] + `labels` [B, N] int64.
    Rtmdet,
    /// mmdeploy RTMPose / SimCC: `simcc_x` [B, K, W·2], `simcc_y` [B, K, H·2].
    Simcc,
    /// Semantic segmentation logits [B, C, h, w].
    Semantic,
    /// A linear SVM's weights as JSON (`cloud::ColorClassifier`): no graph, nothing for ONNX
    /// Runtime to open.
    LinearSvm,
}

impl ModelFormat {
    /// Every format, for listings and help texts.
    pub const ALL: [ModelFormat; 9] = [
        ModelFormat::Yolov8,
        ModelFormat::Yolov5,
        ModelFormat::YoloEnd2end,
        ModelFormat::Yolov8Seg,
        ModelFormat::Yolov8Pose,
        ModelFormat::Rtmdet,
        ModelFormat::Simcc,
        ModelFormat::Semantic,
        ModelFormat::LinearSvm,
    ];

    /// The name used in manifests.
    pub fn as_str(&self) -> &'static str {
        match self {
            ModelFormat::Yolov8 => "yolov8",
            ModelFormat::Yolov5 => "yolov5",
            ModelFormat::YoloEnd2end => "yolo-end2end",
            ModelFormat::Yolov8Seg => "yolov8-seg",
            ModelFormat::Yolov8Pose => "yolov8-pose",
            ModelFormat::Rtmdet => "rtmdet",
            ModelFormat::Simcc => "simcc",
            ModelFormat::Semantic => "semantic",
            ModelFormat::LinearSvm => "linear-svm",
        }
    }

    /// The roles a model of this format can play.
    pub fn roles(&self) -> &'static [ModelRole] {
        match self {
            ModelFormat::Yolov8 | ModelFormat::Yolov5 | ModelFormat::YoloEnd2end | ModelFormat::Rtmdet => {
                &[ModelRole::Detector]
            }
            ModelFormat::Yolov8Seg => &[ModelRole::InstanceSegmenter, ModelRole::Detector],
            ModelFormat::Yolov8Pose => &[ModelRole::Detector, ModelRole::Keypoints],
            ModelFormat::Simcc => &[ModelRole::Keypoints],
            ModelFormat::Semantic => &[ModelRole::SemanticSegmenter],
            ModelFormat::LinearSvm => &[ModelRole::ColorClassifier],
        }
    }

    /// Whether the model is an ONNX graph (every format but `linear-svm`).
    pub fn is_graph(&self) -> bool {
        !matches!(self, ModelFormat::LinearSvm)
    }

    /// How the input image is prepared for this format.
    pub fn preprocessing(&self) -> Preprocessing {
        match self {
            ModelFormat::Rtmdet => Preprocessing::MmdetBgr,
            ModelFormat::Simcc => Preprocessing::ImagenetRgb,
            ModelFormat::Semantic => Preprocessing::ImagenetRgb,
            _ => Preprocessing::UltralyticsRgb,
        }
    }
}

impl fmt::Display for ModelFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Pixel normalisation of a model's input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preprocessing {
    /// RGB / 255, letterbox padded with 114 (Ultralytics).
    UltralyticsRgb,
    /// BGR, mean (103.53, 116.28, 123.675), std (57.375, 57.12, 58.395), keep-ratio resize
    /// padded bottom-right (mmdeploy RTMDet).
    MmdetBgr,
    /// RGB, mean (123.675, 116.28, 103.53), std (58.395, 57.12, 57.375) (RTMPose, and our
    /// semantic segmenters).
    ImagenetRgb,
}

impl Preprocessing {
    /// Per-channel `(mean, std)` in input channel order; values are 0–255 pixel units.
    pub fn mean_std(&self) -> ([f32; 3], [f32; 3]) {
        match self {
            Preprocessing::UltralyticsRgb => ([0.0; 3], [255.0; 3]),
            Preprocessing::MmdetBgr => ([103.53, 116.28, 123.675], [57.375, 57.12, 58.395]),
            Preprocessing::ImagenetRgb => ([123.675, 116.28, 103.53], [58.395, 57.12, 57.375]),
        }
    }

    /// Whether the model wants channels in BGR order.
    pub fn bgr(&self) -> bool {
        matches!(self, Preprocessing::MmdetBgr)
    }
}

/// Everything a pipeline needs to know about a loaded model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelSpec {
    /// Unique name in the repository.
    pub name: String,
    /// What it does.
    pub role: ModelRole,
    /// Its output layout.
    pub format: ModelFormat,
    /// Input height, pixels.
    pub input_h: usize,
    /// Input width, pixels.
    pub input_w: usize,
    /// Class names by index.
    pub class_names: Vec<String>,
    /// Keypoint names in output order (keypoint models).
    pub keypoint_names: Vec<String>,
    /// Default detection thresholds.
    pub nms: NmsParams,
    /// Keypoints scoring below this are not used for geometry.
    pub keypoint_threshold: f32,
    /// SimCC split ratio (bins per input pixel).
    pub simcc_split_ratio: f32,
    /// Largest batch the graph accepts (1 for a static batch axis).
    pub max_batch: usize,
    /// How images are letterboxed into the input (detectors).
    #[serde(default)]
    pub letterbox: Letterbox,
    /// Which keypoint plays each tomato (P1) role, indices in the order of
    /// `pipeline::tomato::KEYPOINT_ROLES`, from the manifest's `keypoint_roles`.
    #[serde(default)]
    pub keypoint_roles: Option<[usize; 4]>,
    /// SimCC flip test: each crop also runs mirrored, in the same batch, and the two
    /// distributions are averaged (manifest `flip_test = true`; off by default).
    #[serde(default)]
    pub flip_test: bool,
}

/// The keypoints the tomato pipeline (P1) reads, by role (SPEC P1 order).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TomatoKeypoint {
    /// Where the pedicel leaves the truss stem.
    BranchPoint,
    /// The abscission zone `A`.
    Abscission,
    /// The calyx `C`.
    Calyx,
    /// The fruit centre.
    FruitCenter,
}

impl TomatoKeypoint {
    /// Every role, in SPEC order (the order of `ModelSpec::keypoint_roles`).
    pub const ALL: [TomatoKeypoint; 4] = [
        TomatoKeypoint::BranchPoint,
        TomatoKeypoint::Abscission,
        TomatoKeypoint::Calyx,
        TomatoKeypoint::FruitCenter,
    ];

    /// The name in manifests and keypoint lists.
    pub fn as_str(&self) -> &'static str {
        match self {
            TomatoKeypoint::BranchPoint => "branch_point",
            TomatoKeypoint::Abscission => "abscission",
            TomatoKeypoint::Calyx => "calyx",
            TomatoKeypoint::FruitCenter => "fruit_center",
        }
    }
}

/// How a detector's input is filled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Letterbox {
    /// Letterboxed to the model's fixed `input_w × input_h` (static graphs).
    #[default]
    Fixed,
    /// Ultralytics' rect letterbox for dynamic-shape graphs: scaled as for
    /// `input_w × input_h`, padded only to the next multiple of `stride` (a 640×480 frame
    /// for a 640 model is a 640×480 input).
    Rect {
        /// The graph's stride (metadata `stride`, 32 by default).
        stride: usize,
    },
}

impl ModelSpec {
    /// The name of class `id`, or its number when the model did not name it.
    pub fn class_name(&self, id: usize) -> String {
        self.class_names.get(id).cloned().unwrap_or_else(|| id.to_string())
    }
}

/// A tensor element type as the contract check sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum ElementType {
    /// float32
    F32,
    /// float16
    F16,
    /// int64
    I64,
    /// int32
    I32,
    /// anything else (named by ONNX Runtime)
    Other,
}

impl fmt::Display for ElementType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            ElementType::F32 => "float32",
            ElementType::F16 => "float16",
            ElementType::I64 => "int64",
            ElementType::I32 => "int32",
            ElementType::Other => "other",
        })
    }
}

/// One input or output of a graph: name, element type, shape (`None` = dynamic axis).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TensorInfo {
    /// Name in the graph.
    pub name: String,
    /// Element type.
    pub dtype: ElementType,
    /// Dimensions; `None` for a symbolic or dynamic axis.
    pub shape: Vec<Option<usize>>,
}

impl fmt::Display for TensorInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let dims: Vec<String> =
            self.shape.iter().map(|d| d.map_or_else(|| "?".to_string(), |d| d.to_string())).collect();
        write!(f, "{} {}[{}]", self.name, self.dtype, dims.join(","))
    }
}

/// What a graph's I/O tells about the model once it has passed the check.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ContractFacts {
    /// Input height, when static.
    pub input_h: Option<usize>,
    /// Input width, when static.
    pub input_w: Option<usize>,
    /// Number of classes, when the layout reveals it.
    pub num_classes: Option<usize>,
    /// Number of keypoints (SimCC K, or pose K).
    pub num_keypoints: Option<usize>,
    /// Whether the batch axis is dynamic.
    pub dynamic_batch: bool,
}

/// Checks a graph's inputs and outputs against a format. `num_keypoints` is needed to split
/// a `yolov8-pose` channel count into classes and keypoints (from `kpt_shape` or the manifest).
pub fn check_contract(
    format: ModelFormat,
    inputs: &[TensorInfo],
    outputs: &[TensorInfo],
    num_keypoints: Option<usize>,
) -> Result<ContractFacts, String> {
    if !format.is_graph() {
        return Err(format!("{format} is a weights file, not a graph"));
    }
    let io = GraphIo { format, inputs, outputs };
    let mut facts = io.check_image_input()?;
    match format {
        ModelFormat::Yolov8 | ModelFormat::Yolov8Seg | ModelFormat::Yolov8Pose => {
            io.check_yolov8(num_keypoints, &mut facts)?
        }
        ModelFormat::Yolov5 => {
            let out0 = io.want(&["output0"])?[0];
            io.rank(out0, 3, "output0 float32[B,N,5+nc]")?;
            match out0.shape[2] {
                Some(c) if c > 5 => facts.num_classes = Some(c - 5),
                None => {}
                _ => return Err(io.expected("output0 [B,N,5+nc]")),
            }
        }
        ModelFormat::YoloEnd2end => {
            let out0 = io.want(&["output0"])?[0];
            io.rank(out0, 3, "output0 float32[B,300,6]")?;
            if out0.shape[2] != Some(6) {
                return Err(io.expected("output0 [B,300,6]"));
            }
        }
        ModelFormat::Rtmdet => {
            let outs = io.want(&["dets", "labels"])?;
            io.rank(outs[0], 3, "dets float32[B,N,5]")?;
            if outs[0].shape[2] != Some(5) || outs[0].dtype != ElementType::F32 {
                return Err(io.expected("dets float32[B,N,5]"));
            }
            if outs[1].shape.len() != 2 || !matches!(outs[1].dtype, ElementType::I64 | ElementType::I32) {
                return Err(io.expected("labels int64[B,N]"));
            }
        }
        ModelFormat::Simcc => io.check_simcc(&mut facts)?,
        ModelFormat::Semantic => {
            let out = io.want(&["*"])?[0];
            io.rank(out, 4, "logits float32[B,C,h,w]")?;
            if out.dtype != ElementType::F32 {
                return Err(io.expected("float32 logits"));
            }
            facts.num_classes = out.shape[1];
        }
        ModelFormat::LinearSvm => return Err(format!("{format} is a weights file, not a graph")),
    }
    Ok(facts)
}

/// A graph's I/O under check against one format; every refusal names the format and lists
/// what the graph has.
struct GraphIo<'a> {
    format: ModelFormat,
    inputs: &'a [TensorInfo],
    outputs: &'a [TensorInfo],
}

impl GraphIo<'_> {
    /// "`format` expects `what`; found inputs […], outputs […]".
    fn expected(&self, what: &str) -> String {
        let describe = |ts: &[TensorInfo]| ts.iter().map(|t| t.to_string()).collect::<Vec<_>>().join(", ");
        format!(
            "{} expects {what}; found inputs [{}], outputs [{}]",
            self.format,
            describe(self.inputs),
            describe(self.outputs)
        )
    }

    /// The one image input, float32[B,3,H,W], under the name the format's exporters give it.
    fn check_image_input(&self) -> Result<ContractFacts, String> {
        let image = match self.inputs {
            [only] => only,
            _ => return Err(self.expected("exactly one image input")),
        };
        let input_name = match self.format {
            ModelFormat::Rtmdet | ModelFormat::Simcc => "input",
            ModelFormat::Semantic => image.name.as_str(),
            _ => "images",
        };
        if image.name != input_name || image.dtype != ElementType::F32 || image.shape.len() != 4 {
            return Err(self.expected(&format!("input '{input_name}' float32[B,3,H,W]")));
        }
        if image.shape[1].is_some_and(|c| c != 3) {
            return Err(self.expected("3 input channels"));
        }
        Ok(ContractFacts {
            input_h: image.shape[2],
            input_w: image.shape[3],
            dynamic_batch: image.shape[0].is_none(),
            ..Default::default()
        })
    }

    /// The outputs, in order, by name. Ultralytics names its outputs output0/output1; `*`
    /// accepts any name (semantic models, whose output name no exporter fixes).
    fn want(&self, names: &[&str]) -> Result<Vec<&TensorInfo>, String> {
        let refused = || self.expected(&format!("outputs {names:?}"));
        if self.outputs.len() != names.len() {
            return Err(refused());
        }
        names
            .iter()
            .zip(self.outputs)
            .map(|(n, t)| if *n == "*" || t.name == *n { Ok(t) } else { Err(refused()) })
            .collect()
    }

    /// `t` has rank `r` and a numeric (float32 or int64) type.
    fn rank(&self, t: &TensorInfo, r: usize, what: &str) -> Result<(), String> {
        if t.shape.len() != r || t.dtype != ElementType::F32 && t.dtype != ElementType::I64 {
            Err(self.expected(what))
        } else {
            Ok(())
        }
    }

    /// Ultralytics v8 heads: `output0` [B, 4+nc(+32 | +3K), N], and for `-seg` the prototypes.
    fn check_yolov8(&self, num_keypoints: Option<usize>, facts: &mut ContractFacts) -> Result<(), String> {
        let format = self.format;
        let seg = format == ModelFormat::Yolov8Seg;
        let outs = if seg { self.want(&["output0", "output1"])? } else { self.want(&["output0"])? };
        let out0 = outs[0];
        self.rank(out0, 3, "output0 float32[B,C,N]")?;
        match (format, out0.shape[1]) {
            (ModelFormat::Yolov8, Some(c)) if c > 4 => facts.num_classes = Some(c - 4),
            (ModelFormat::Yolov8Seg, Some(c)) if c > 36 => facts.num_classes = Some(c - 36),
            (ModelFormat::Yolov8Pose, Some(c)) => {
                let k = num_keypoints.ok_or_else(|| {
                    format!("{format} needs the keypoint count (kpt_shape metadata or manifest keypoints)")
                })?;
                if c <= 4 + 3 * k {
                    return Err(self.expected(&format!("output0 channels 4+nc+{} ({k} keypoints)", 3 * k)));
                }
                facts.num_classes = Some(c - 4 - 3 * k);
                facts.num_keypoints = Some(k);
            }
            (_, None) => {}
            _ => return Err(self.expected(&format!("output0 channels 4+nc{}", if seg { "+32" } else { "" }))),
        }
        if seg {
            let protos = outs[1];
            self.rank(protos, 4, "output1 protos float32[B,32,H/4,W/4]")?;
            if protos.shape[1].is_some_and(|c| c != 32) {
                return Err(self.expected("32 prototype masks"));
            }
        }
        Ok(())
    }

    /// SimCC: `simcc_x` [B,K,W·r] and `simcc_y` [B,K,H·r], the same K, at least a bin a pixel.
    fn check_simcc(&self, facts: &mut ContractFacts) -> Result<(), String> {
        let outs = self.want(&["simcc_x", "simcc_y"])?;
        self.rank(outs[0], 3, "simcc_x float32[B,K,W*2]")?;
        self.rank(outs[1], 3, "simcc_y float32[B,K,H*2]")?;
        if outs[0].shape[1] != outs[1].shape[1] {
            return Err(self.expected("the same K in simcc_x and simcc_y"));
        }
        facts.num_keypoints = outs[0].shape[1];
        for (bins, size, axis) in
            [(outs[0].shape[2], facts.input_w, "W"), (outs[1].shape[2], facts.input_h, "H")]
        {
            if let (Some(b), Some(s)) = (bins, size)
                && b < s
            {
                return Err(self.expected(&format!("at least {axis} bins per axis")));
            }
        }
        Ok(())
    }
}

/// Ultralytics metadata as it appears in `metadata_props` (values parsed from Python literals).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct UltralyticsMetadata {
    /// `names`: class index → name.
    pub names: BTreeMap<usize, String>,
    /// `imgsz`: `[h, w]`.
    pub imgsz: Option<(usize, usize)>,
    /// `stride`.
    pub stride: Option<usize>,
    /// `task`: detect | segment | pose | …
    pub task: Option<String>,
    /// `kpt_shape`: `[K, dims]`.
    pub kpt_shape: Option<(usize, usize)>,
    /// NMS inside the graph: `end2end` or `args['nms']` True (Some(false) when stated False).
    pub end2end: Option<bool>,
    /// `kpt_names` of class 0, when the export names its keypoints.
    pub kpt_names: Vec<String>,
}

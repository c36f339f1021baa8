//! The model repository's `manifest.toml`: which graphs exist, what each one is, and which
//! models each pipeline uses. Parsing and validation are pure (strings in, values out).
//!
//! ```toml
//! [[models]]
//! name = "tomato-det"
//! role = "detector"
//! format = "yolov8"
//! file = "planted/tomato-yolov8.onnx"   # relative to the manifest's folder
//! # optional: input_size = [h, w], classes = [...], keypoints = [...], conf, iou, max_det,
//! #           keypoint_threshold, simcc_split_ratio
//!
//! [[models]]                            # not a graph: a colour SVM's weights (JSON)
//! name = "tomato-color-svm"
//! role = "color_classifier"
//! format = "linear-svm"
//! file = "classifier/tomato-color-svm.json"
//!
//! [pipelines.tomato]
//! detector = "tomato-det"
//! keypoints = "pedicel-kpt"
//! ```
//!
//! Each `[[models]]` entry is read on its own so that an error names the model it is in;
//! [`parse_report`] keeps going after a bad entry (for `cutpose models check`), while
//! [`Manifest::parse`] stops at the first problem.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::PathBuf;

use cutpose_core::formats::{ModelFormat, ModelRole, TomatoKeypoint};
use cutpose_core::pipeline::{ModelChoice, Slot};
use serde::{Deserialize, Serialize};

/// One `[[models]]` entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelEntry {
    /// Unique name, used by pipelines and the HTTP API.
    pub name: String,
    /// What the model does in a pipeline.
    pub role: ModelRole,
    /// Its I/O layout.
    pub format: ModelFormat,
    /// The graph, relative to the manifest's folder.
    pub file: PathBuf,
    /// Input `[height, width]` in pixels; otherwise from the graph (static dims or `imgsz`).
    #[serde(default)]
    pub input_size: Option<[usize; 2]>,
    /// Class names by index; otherwise from the graph's `names`.
    #[serde(default)]
    pub classes: Option<Vec<String>>,
    /// Keypoint names in output order (keypoint formats only).
    #[serde(default)]
    pub keypoints: Option<Vec<String>>,
    /// Minimum detection confidence (default 0.25).
    #[serde(default)]
    pub conf: Option<f32>,
    /// NMS IoU threshold (default 0.7).
    #[serde(default)]
    pub iou: Option<f32>,
    /// Most detections kept (default 300).
    #[serde(default)]
    pub max_det: Option<usize>,
    /// Keypoints scoring below this are not used for geometry (default 0.3).
    #[serde(default)]
    pub keypoint_threshold: Option<f32>,
    /// SimCC bins per input pixel (default 2.0).
    #[serde(default)]
    pub simcc_split_ratio: Option<f32>,
    /// Which of the model's keypoints plays each tomato-pipeline role, for a model whose
    /// keypoints are not named `branch_point`, `abscission`, `calyx`, `fruit_center`:
    /// `keypoint_roles = { branch_point = "left_wrist", abscission = "left_elbow", … }`.
    #[serde(default)]
    pub keypoint_roles: Option<BTreeMap<TomatoKeypoint, String>>,
    /// SimCC flip test: also run every crop mirrored, in the same batch, and average the two
    /// distributions (`simcc` only; default off — docs/fusion.md measures its cost).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub flip_test: bool,
}

/// The `[pipelines.NAME]` key of an instance segmenter: the resolver's detector slot (a
/// detector that also gives masks), under the name of what it is.
pub const INSTANCE_SEGMENTER_KEY: &str = "instance_segmenter";

/// One `[pipelines.NAME]` table: the models it uses, by slot.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PipelineEntry {
    /// The detector model.
    #[serde(default)]
    pub detector: Option<String>,
    /// The top-down keypoint model.
    #[serde(default)]
    pub keypoints: Option<String>,
    /// The semantic segmentation model.
    #[serde(default)]
    pub segmenter: Option<String>,
    /// The instance segmentation model.
    #[serde(default)]
    pub instance_segmenter: Option<String>,
    /// The colour classifier (tomato-cloud).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub color_classifier: Option<String>,
}

impl PipelineEntry {
    /// Every key a table may fill, in order: the resolver's slot keys ([`Slot::key`]) and
    /// [`INSTANCE_SEGMENTER_KEY`].
    pub fn keys() -> [&'static str; 5] {
        [
            Slot::Detector.key(),
            Slot::Keypoints.key(),
            Slot::Segmenter.key(),
            INSTANCE_SEGMENTER_KEY,
            Slot::ColorClassifier.key(),
        ]
    }

    /// The filled keys with their models, in the order of [`PipelineEntry::keys`].
    pub fn slots(&self) -> Vec<(&'static str, &str)> {
        let names = [
            &self.detector,
            &self.keypoints,
            &self.segmenter,
            &self.instance_segmenter,
            &self.color_classifier,
        ];
        Self::keys()
            .into_iter()
            .zip(names)
            .filter_map(|(key, name)| name.as_deref().map(|n| (key, n)))
            .collect()
    }

    /// The table as the resolver's default models (an instance segmenter fills the
    /// detector slot when no detector is named).
    pub fn choice(&self) -> ModelChoice {
        ModelChoice {
            detector: self.detector.clone().or_else(|| self.instance_segmenter.clone()),
            keypoints: self.keypoints.clone(),
            segmenter: self.segmenter.clone(),
            color_classifier: self.color_classifier.clone(),
        }
    }
}

/// A valid manifest.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Manifest {
    /// The models, in file order.
    pub models: Vec<ModelEntry>,
    /// The pipelines by name.
    pub pipelines: BTreeMap<String, PipelineEntry>,
}

/// What is wrong with a manifest.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ManifestError {
    /// Not TOML, or not the manifest's shape.
    #[error("manifest: {0}")]
    Syntax(String),
    /// A `[[models]]` entry is invalid.
    #[error("manifest: model '{model}': {reason}")]
    Model {
        /// The entry's name (or `models[i]` when it has none).
        model: String,
        /// What is wrong.
        reason: String,
    },
    /// A `[pipelines.*]` table is invalid.
    #[error("manifest: pipeline '{pipeline}': {reason}")]
    Pipeline {
        /// The pipeline's name.
        pipeline: String,
        /// What is wrong.
        reason: String,
    },
}

/// Every entry of a manifest with its own verdict, for reporting them all at once.
#[derive(Debug, Clone, PartialEq)]
pub struct ManifestReport {
    /// Each `[[models]]` entry in order: its name (or `models[i]`) and the entry or its error.
    pub models: Vec<(String, Result<ModelEntry, ManifestError>)>,
    /// The pipelines that are valid.
    pub pipelines: BTreeMap<String, PipelineEntry>,
    /// Problems with pipelines.
    pub pipeline_errors: Vec<ManifestError>,
}

impl Manifest {
    /// Parses and validates; the first problem is the error.
    pub fn parse(text: &str) -> Result<Manifest, ManifestError> {
        let report = parse_report(text)?;
        let models = report.models.into_iter().map(|(_, r)| r).collect::<Result<Vec<_>, _>>()?;
        if let Some(e) = report.pipeline_errors.into_iter().next() {
            return Err(e);
        }
        Ok(Manifest { models, pipelines: report.pipelines })
    }

    /// The entry named `name`.
    pub fn model(&self, name: &str) -> Option<&ModelEntry> {
        self.models.iter().find(|m| m.name == name)
    }
}

/// Parses a manifest and judges every entry; `Err` only when the text is not a manifest at
/// all (not TOML, unknown top-level keys, wrong shapes of `models` / `pipelines`).
pub fn parse_report(text: &str) -> Result<ManifestReport, ManifestError> {
    let table: toml::Table =
        text.parse().map_err(|e: toml::de::Error| ManifestError::Syntax(e.to_string()))?;
    for key in table.keys() {
        if key != "models" && key != "pipelines" {
            return Err(ManifestError::Syntax(format!(
                "unknown top-level key `{key}`, expected `[[models]]` or `[pipelines.NAME]`"
            )));
        }
    }
    let raw_models = match table.get("models") {
        None => Vec::new(),
        Some(toml::Value::Array(items)) => items.clone(),
        Some(_) => {
            return Err(ManifestError::Syntax("`models` must be an array of tables `[[models]]`".into()));
        }
    };
    let mut models = Vec::new();
    let mut seen: HashMap<String, usize> = HashMap::new();
    for (i, raw) in raw_models.into_iter().enumerate() {
        let label = raw
            .get("name")
            .and_then(toml::Value::as_str)
            .filter(|n| !n.is_empty())
            .map_or_else(|| format!("models[{i}]"), str::to_string);
        let entry = raw
            .try_into::<ModelEntry>()
            .map_err(|e| ManifestError::Model { model: label.clone(), reason: one_line(&e.to_string()) })
            .and_then(|entry| {
                validate_model(entry).map_err(|reason| ManifestError::Model { model: label.clone(), reason })
            });
        let entry = entry.and_then(|entry| match seen.get(&entry.name) {
            Some(first) => Err(ManifestError::Model {
                model: label.clone(),
                reason: format!("duplicate model name (first defined as models[{first}])"),
            }),
            None => {
                seen.insert(entry.name.clone(), i);
                Ok(entry)
            }
        });
        models.push((label, entry));
    }

    let raw_pipelines = match table.get("pipelines") {
        None => toml::Table::new(),
        Some(toml::Value::Table(t)) => t.clone(),
        Some(_) => return Err(ManifestError::Syntax("`pipelines` must be tables `[pipelines.NAME]`".into())),
    };
    // Pipelines refer to entries by name, valid or not: a pipeline naming a broken model is
    // reported by that model's line, not twice. Whether a model fits its slot (role, format,
    // keypoints) is the resolver's rule, judged once the graphs are read
    // (`cutpose_core::pipeline::resolve_models`).
    let declared: HashSet<&str> = models.iter().map(|(label, _)| label.as_str()).collect();
    let mut pipelines = BTreeMap::new();
    let mut pipeline_errors = Vec::new();
    for (name, raw) in raw_pipelines {
        let err = |reason: String| ManifestError::Pipeline { pipeline: name.clone(), reason };
        let entry = match raw.try_into::<PipelineEntry>() {
            Ok(p) => p,
            Err(e) => {
                pipeline_errors.push(err(one_line(&e.to_string())));
                continue;
            }
        };
        let mut problems = Vec::new();
        if entry.slots().is_empty() {
            problems.push(format!("names no models (keys: {})", PipelineEntry::keys().join(", ")));
        }
        for (key, model) in entry.slots() {
            if !declared.contains(model) {
                problems.push(format!("{key} '{model}' is not a model in this manifest"));
            }
        }
        if problems.is_empty() {
            pipelines.insert(name, entry);
        } else {
            pipeline_errors.push(err(problems.join("; ")));
        }
    }
    Ok(ManifestReport { models, pipelines, pipeline_errors })
}

fn one_line(s: &str) -> String {
    s.lines().map(str::trim).filter(|l| !l.is_empty()).collect::<Vec<_>>().join(" ")
}

fn validate_model(m: ModelEntry) -> Result<ModelEntry, String> {
    if m.name.trim().is_empty() || m.name.chars().any(|c| c.is_whitespace() || c == '/') {
        return Err(format!("name {:?} must be non-empty, without spaces or '/'", m.name));
    }
    if !m.format.roles().contains(&m.role) {
        let can: Vec<&str> = m.format.roles().iter().map(ModelRole::as_str).collect();
        return Err(format!(
            "format {} cannot play role {} (it can play: {})",
            m.format,
            m.role.as_str(),
            can.join(", ")
        ));
    }
    if m.file.as_os_str().is_empty() {
        return Err("file is empty".into());
    }
    if let Some([h, w]) = m.input_size
        && (h == 0 || w == 0)
    {
        return Err(format!("input_size [{h}, {w}] must be positive"));
    }
    if m.classes.as_ref().is_some_and(Vec::is_empty) {
        return Err("classes is empty (leave it out to take the graph's names)".into());
    }
    let keypoint_format = matches!(m.format, ModelFormat::Simcc | ModelFormat::Yolov8Pose);
    match &m.keypoints {
        Some(k) if !keypoint_format => {
            return Err(format!("keypoints given ({}) but format {} has no keypoints", k.len(), m.format));
        }
        Some(k) if k.is_empty() => return Err("keypoints is empty".into()),
        _ => {}
    }
    if let Some(roles) = &m.keypoint_roles {
        if !keypoint_format {
            return Err(format!("keypoint_roles given but format {} has no keypoints", m.format));
        }
        let missing: Vec<&str> =
            TomatoKeypoint::ALL.iter().filter(|r| !roles.contains_key(r)).map(|r| r.as_str()).collect();
        if !missing.is_empty() {
            return Err(format!("keypoint_roles must map every role; missing {}", missing.join(", ")));
        }
    }
    for (key, v) in [("conf", m.conf), ("iou", m.iou), ("keypoint_threshold", m.keypoint_threshold)] {
        if let Some(v) = v
            && !(0.0..=1.0).contains(&v)
        {
            return Err(format!("{key} = {v} must be within [0, 1]"));
        }
    }
    if m.max_det == Some(0) {
        return Err("max_det must be at least 1".into());
    }
    if let Some(r) = m.simcc_split_ratio
        && !(r.is_finite() && r > 0.0)
    {
        return Err(format!("simcc_split_ratio = {r} must be positive"));
    }
    if m.flip_test && m.format != ModelFormat::Simcc {
        return Err(format!("flip_test = true is for simcc keypoint models, not format {}", m.format));
    }
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
[[models]]
name = "tomato-det"
role = "detector"
format = "yolov8"
file = "planted/tomato-yolov8.onnx"
classes = ["tomato"]
conf = 0.3

[[models]]
name = "pedicel-kpt"
role = "keypoints"
format = "simcc"
file = "tiny/simcc.onnx"
keypoints = ["branch_point", "abscission", "calyx", "fruit_center"]
input_size = [256, 192]
simcc_split_ratio = 2.0
flip_test = true

[[models]]
name = "grape-stem"
role = "semantic_segmenter"
format = "semantic"
file = "tiny/semantic.onnx"

[pipelines.tomato]
detector = "tomato-det"
keypoints = "pedicel-kpt"

[pipelines.grape]
detector = "tomato-det"
segmenter = "grape-stem"
"#;

    fn model_error(text: &str) -> (String, String) {
        match Manifest::parse(text) {
            Err(ManifestError::Model { model, reason }) => (model, reason),
            other => panic!("expected a model error, got {other:?}"),
        }
    }

    fn pipeline_error(text: &str) -> (String, String) {
        match Manifest::parse(text) {
            Err(ManifestError::Pipeline { pipeline, reason }) => (pipeline, reason),
            other => panic!("expected a pipeline error, got {other:?}"),
        }
    }

    #[test]
    fn keypoint_roles_map_every_role_or_are_refused() {
        let pose = |roles: &str| {
            format!(
                "[[models]]\nname = \"coco\"\nrole = \"detector\"\nformat = \"yolov8-pose\"\nfile = \"p.onnx\"\n{roles}\n"
            )
        };
        let m = Manifest::parse(&pose(
            r#"keypoint_roles = { branch_point = "left_wrist", abscission = "left_elbow", calyx = "left_shoulder", fruit_center = "nose" }"#,
        ))
        .expect("valid");
        let roles = m.models[0].keypoint_roles.as_ref().expect("parsed");
        assert_eq!(roles[&TomatoKeypoint::FruitCenter], "nose");
        let (model, reason) = model_error(&pose(r#"keypoint_roles = { branch_point = "a", calyx = "b" }"#));
        assert_eq!(model, "coco");
        assert!(reason.contains("missing abscission, fruit_center"), "{reason}");
        let (_, reason) = model_error(&pose(r#"keypoint_roles = { stem = "a" }"#));
        assert!(reason.contains("unknown variant") && reason.contains("branch_point"), "{reason}");
    }

    #[test]
    fn parses_a_good_manifest() {
        let m = Manifest::parse(GOOD).expect("valid");
        assert_eq!(m.models.len(), 3);
        let det = m.model("tomato-det").expect("present");
        assert_eq!(det.format, ModelFormat::Yolov8);
        assert_eq!(det.role, ModelRole::Detector);
        assert_eq!(det.conf, Some(0.3));
        assert_eq!(det.file, PathBuf::from("planted/tomato-yolov8.onnx"));
        let kpt = m.model("pedicel-kpt").expect("present");
        assert_eq!(kpt.input_size, Some([256, 192]));
        assert_eq!(kpt.keypoints.as_ref().map(Vec::len), Some(4));
        assert!(kpt.flip_test && !det.flip_test, "flip_test is read, off unless named");
        assert_eq!(m.pipelines["tomato"].keypoints.as_deref(), Some("pedicel-kpt"));
        assert_eq!(
            m.pipelines["grape"].slots(),
            vec![("detector", "tomato-det"), ("segmenter", "grape-stem")]
        );
    }

    #[test]
    fn a_colour_classifier_and_its_pipeline_parse() {
        let text = format!(
            "{GOOD}\n[[models]]\nname = \"svm\"\nrole = \"color_classifier\"\nformat = \"linear-svm\"\n\
             file = \"classifier/svm.json\"\n\n[pipelines.tomato-cloud]\ncolor_classifier = \"svm\"\n"
        );
        let m = Manifest::parse(&text).expect("valid");
        assert_eq!(m.model("svm").map(|e| e.format), Some(ModelFormat::LinearSvm));
        assert_eq!(m.pipelines["tomato-cloud"].slots(), vec![("color_classifier", "svm")]);
        let (model, reason) =
            model_error(&text.replace("role = \"color_classifier\"", "role = \"detector\""));
        assert_eq!(model, "svm");
        assert!(reason.contains("cannot play role detector"), "{reason}");
    }

    #[test]
    fn unknown_model_key_names_the_model_and_key() {
        let text = GOOD.replace("conf = 0.3", "confidence = 0.3");
        let (model, reason) = model_error(&text);
        assert_eq!(model, "tomato-det");
        assert!(reason.contains("confidence"), "{reason}");
    }

    #[test]
    fn unknown_pipeline_key_names_the_pipeline() {
        let text = GOOD.replace(
            "keypoints = \"pedicel-kpt\"\n\n[pipelines.grape]",
            "keypoint = \"x\"\n\n[pipelines.grape]",
        );
        let (pipeline, reason) = pipeline_error(&text);
        assert_eq!(pipeline, "tomato");
        assert!(reason.contains("keypoint"), "{reason}");
    }

    #[test]
    fn unknown_top_level_key_is_refused() {
        let err = Manifest::parse(&format!("version = 2\n{GOOD}")).expect_err("unknown key");
        assert!(err.to_string().contains("version"), "{err}");
    }

    #[test]
    fn unknown_format_and_role_are_named() {
        let (model, reason) = model_error(&GOOD.replace("format = \"yolov8\"", "format = \"yolo8\""));
        assert_eq!(model, "tomato-det");
        assert!(reason.contains("yolo8") && reason.contains("yolov8-seg"), "{reason}");
        let (model, reason) = model_error(&GOOD.replace("role = \"keypoints\"", "role = \"pose\""));
        assert_eq!(model, "pedicel-kpt");
        assert!(reason.contains("pose"), "{reason}");
    }

    #[test]
    fn role_the_format_cannot_play() {
        let text = GOOD
            .replace("role = \"detector\"\nformat = \"yolov8\"", "role = \"keypoints\"\nformat = \"yolov8\"");
        let (model, reason) = model_error(&text);
        assert_eq!(model, "tomato-det");
        assert!(reason.contains("cannot play role keypoints"), "{reason}");
    }

    #[test]
    fn duplicate_names() {
        let text = GOOD.replace("name = \"grape-stem\"", "name = \"tomato-det\"");
        let (model, reason) = model_error(&text);
        assert_eq!(model, "tomato-det");
        assert!(reason.contains("duplicate"), "{reason}");
    }

    #[test]
    fn pipeline_naming_a_missing_model() {
        let text = GOOD.replace("segmenter = \"grape-stem\"", "segmenter = \"grape-seg\"");
        let (pipeline, reason) = pipeline_error(&text);
        assert_eq!(pipeline, "grape");
        assert!(reason.contains("'grape-seg' is not a model"), "{reason}");
    }

    #[test]
    fn a_slot_takes_any_declared_model_and_leaves_the_fit_to_the_resolver() {
        let text = GOOD.replace("segmenter = \"grape-stem\"", "segmenter = \"pedicel-kpt\"");
        let m = Manifest::parse(&text).expect("the manifest names declared models");
        assert_eq!(m.pipelines["grape"].choice().segmenter.as_deref(), Some("pedicel-kpt"));
    }

    #[test]
    fn an_instance_segmenter_fills_the_detector_slot() {
        let entry = PipelineEntry { instance_segmenter: Some("seg".into()), ..PipelineEntry::default() };
        assert_eq!(entry.slots(), vec![("instance_segmenter", "seg")]);
        assert_eq!(entry.choice(), ModelChoice { detector: Some("seg".into()), ..ModelChoice::default() });
        let both = PipelineEntry { detector: Some("det".into()), ..entry };
        assert_eq!(both.choice().detector.as_deref(), Some("det"));
        let (pipeline, reason) = pipeline_error(&format!("{GOOD}\n[pipelines.apple]\n"));
        assert_eq!(pipeline, "apple");
        assert!(
            reason.contains("keys: detector, keypoints, segmenter, instance_segmenter, color_classifier"),
            "{reason}"
        );
    }

    #[test]
    fn bad_values() {
        for (from, to, needle) in [
            ("conf = 0.3", "conf = 1.5", "conf"),
            ("classes = [\"tomato\"]", "classes = []", "classes"),
            ("classes = [\"tomato\"]", "keypoints = [\"a\"]", "no keypoints"),
            ("file = \"planted/tomato-yolov8.onnx\"", "file = \"\"", "file"),
            ("conf = 0.3", "max_det = 0", "max_det"),
            ("conf = 0.3", "input_size = [0, 640]", "input_size"),
            ("conf = 0.3", "input_size = [640]", "input_size"),
            ("conf = 0.3", "flip_test = true", "flip_test"),
        ] {
            let (model, reason) = model_error(&GOOD.replace(from, to));
            assert_eq!(model, "tomato-det", "{to}");
            assert!(reason.contains(needle), "{to}: {reason}");
        }
    }

    #[test]
    fn missing_required_key() {
        let (model, reason) = model_error(&GOOD.replace("file = \"tiny/semantic.onnx\"\n", ""));
        assert_eq!(model, "grape-stem");
        assert!(reason.contains("file"), "{reason}");
    }

    #[test]
    fn not_toml() {
        assert!(matches!(Manifest::parse("[[models]\nname="), Err(ManifestError::Syntax(_))));
        assert!(matches!(Manifest::parse("models = 3"), Err(ManifestError::Syntax(_))));
    }

    #[test]
    fn report_judges_every_entry() {
        let text =
            GOOD.replace("conf = 0.3", "conf = 7.0").replace("file = \"tiny/semantic.onnx\"", "file = 3");
        let report = parse_report(&text).expect("still a manifest");
        let verdicts: Vec<(&str, bool)> =
            report.models.iter().map(|(n, r)| (n.as_str(), r.is_ok())).collect();
        assert_eq!(verdicts, [("tomato-det", false), ("pedicel-kpt", true), ("grape-stem", false)]);
        // Pipelines naming broken models are not reported again.
        assert!(report.pipeline_errors.is_empty(), "{:?}", report.pipeline_errors);
    }
}

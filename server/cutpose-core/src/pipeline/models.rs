//! Which models a pipeline runs: the one resolver the service, `cutpose score` and
//! `cutpose models check` all call.
//!
//! A pipeline has slots (`detector`, `keypoints`, `segmenter`); the repository's
//! `[pipelines.NAME]` table fills them by default and a request may name other models. Every
//! slot's model is checked here, once, for the role and output format the pipeline needs, so
//! a model in the wrong slot is refused with a message naming the model, the slot and what
//! the slot needs — never decoded as something it is not.

use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use super::apple::{AppleClasses, AppleModels};
use super::cloud::CloudModels;
use super::grape::GrapeModels;
use super::tomato::TomatoModels;
use crate::formats::{ModelFormat, ModelRole, ModelSpec, TomatoKeypoint};
use crate::phenotype::image::RowModels;

/// The pipelines a frame can run through (`options.pipeline`, `score --pipeline`,
/// `[pipelines.NAME]`).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    PartialOrd,
    Ord,
    Default,
    Serialize,
    Deserialize,
    utoipa::ToSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum PipelineKind {
    /// P1: detector → SimCC keypoints → 6D cut pose.
    #[default]
    Tomato,
    /// P2: detector → ROI stem segmentation → cut point.
    Grape,
    /// P3: fruit detector → sphere Hough → grasp pose; branch segmenter → obstacle octree.
    Apple,
    /// P5: a greenhouse row's images → fruit, trusses, plots (`cutpose phenotype`, whole
    /// rows, not single frames).
    Phenotype,
    /// P4: a point cloud (or an RGB-D frame as one) → colour SVM → bunches → layer energy →
    /// cut pose. No neural network: its one model is the colour classifier.
    TomatoCloud,
}

impl PipelineKind {
    /// Every pipeline, in the order help texts list them.
    pub const ALL: [PipelineKind; 5] = [
        PipelineKind::Tomato,
        PipelineKind::Grape,
        PipelineKind::Apple,
        PipelineKind::Phenotype,
        PipelineKind::TomatoCloud,
    ];

    /// The name in options, manifests and responses.
    pub fn as_str(&self) -> &'static str {
        match self {
            PipelineKind::Tomato => "tomato",
            PipelineKind::Grape => "grape",
            PipelineKind::Apple => "apple",
            PipelineKind::Phenotype => "phenotype",
            PipelineKind::TomatoCloud => "tomato-cloud",
        }
    }

    /// The slots this pipeline reads; naming a model for any other slot is refused.
    pub fn slots(&self) -> &'static [Slot] {
        match self {
            PipelineKind::Tomato => &[Slot::Detector, Slot::Keypoints],
            PipelineKind::Grape | PipelineKind::Apple => &[Slot::Detector, Slot::Segmenter],
            PipelineKind::Phenotype => &[Slot::Detector, Slot::Segmenter],
            PipelineKind::TomatoCloud => &[Slot::ColorClassifier],
        }
    }

    fn names() -> String {
        Self::ALL.iter().map(|k| format!("'{}'", k.as_str())).collect::<Vec<_>>().join(", ")
    }
}

impl fmt::Display for PipelineKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for PipelineKind {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| format!("unknown pipeline '{s}' (expected one of {})", Self::names()))
    }
}

/// A pipeline slot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Slot {
    /// Boxes (and masks or keypoints where the format carries them).
    Detector,
    /// Top-down keypoints on the detector's boxes.
    Keypoints,
    /// Per-pixel classes.
    Segmenter,
    /// Tomato / other on colour (P4).
    ColorClassifier,
}

impl Slot {
    /// The key in `[pipelines.NAME]`, in request options and in a response's `models`.
    pub fn key(&self) -> &'static str {
        match self {
            Slot::Detector => "detector",
            Slot::Keypoints => "keypoints",
            Slot::Segmenter => "segmenter",
            Slot::ColorClassifier => "color_classifier",
        }
    }
}

/// Model names by slot: a repository's defaults or a request's overrides.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModelChoice {
    /// The `detector` slot.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detector: Option<String>,
    /// The `keypoints` slot.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub keypoints: Option<String>,
    /// The `segmenter` slot.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub segmenter: Option<String>,
    /// The `color_classifier` slot (tomato-cloud).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub color_classifier: Option<String>,
}

impl ModelChoice {
    /// The name in `slot`, if any.
    pub fn get(&self, slot: Slot) -> Option<&str> {
        match slot {
            Slot::Detector => self.detector.as_deref(),
            Slot::Keypoints => self.keypoints.as_deref(),
            Slot::Segmenter => self.segmenter.as_deref(),
            Slot::ColorClassifier => self.color_classifier.as_deref(),
        }
    }

    /// This choice with every slot `overrides` fills replaced.
    pub fn overridden_by(&self, overrides: &ModelChoice) -> ModelChoice {
        ModelChoice {
            detector: overrides.detector.clone().or_else(|| self.detector.clone()),
            keypoints: overrides.keypoints.clone().or_else(|| self.keypoints.clone()),
            segmenter: overrides.segmenter.clone().or_else(|| self.segmenter.clone()),
            color_classifier: overrides.color_classifier.clone().or_else(|| self.color_classifier.clone()),
        }
    }
}

/// Why a pipeline's models could not be resolved. Every variant is the caller's (or the
/// manifest author's) mistake, never an internal fault.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ResolveError {
    /// The repository has no `[pipelines.NAME]` table for this pipeline.
    #[error("this repository configures no {0} pipeline ([pipelines.{0}] in manifest.toml)")]
    NotConfigured(PipelineKind),
    /// No model of that name is loaded.
    #[error("no model named '{name}' (for the {pipeline} pipeline's {slot} slot)")]
    UnknownModel {
        /// The pipeline.
        pipeline: PipelineKind,
        /// The slot key.
        slot: &'static str,
        /// The name given.
        name: String,
    },
    /// A model is not what its slot needs.
    #[error(
        "model '{model}' ({role}, {format}) cannot be the {pipeline} pipeline's {slot}: it needs {needs}"
    )]
    WrongModel {
        /// The pipeline.
        pipeline: PipelineKind,
        /// The slot key.
        slot: &'static str,
        /// The model named.
        model: String,
        /// Its declared role.
        role: &'static str,
        /// Its format.
        format: ModelFormat,
        /// What the slot needs, in words.
        needs: &'static str,
    },
    /// A slot this pipeline needs is empty.
    #[error("the {pipeline} pipeline needs {what}")]
    Missing {
        /// The pipeline.
        pipeline: PipelineKind,
        /// What is missing, in words.
        what: String,
    },
    /// A keypoint model whose keypoints are not the tomato roles (a COCO person-pose model,
    /// say) and no `keypoint_roles` mapping says which is which.
    #[error(
        "model '{model}' ({slot}) has {count} keypoints {names}, not the tomato pipeline's branch_point, abscission, calyx, fruit_center: name them so in the manifest's `keypoints`, or map them with `keypoint_roles = {{ branch_point = \"…\", abscission = \"…\", calyx = \"…\", fruit_center = \"…\" }}`"
    )]
    KeypointRoles {
        /// The model.
        model: String,
        /// The slot key.
        slot: &'static str,
        /// How many keypoints it has.
        count: usize,
        /// Its keypoint names, abbreviated.
        names: String,
    },
    /// A model was named for a slot this pipeline does not read.
    #[error("the {pipeline} pipeline has no {slot} slot ('{model}' would be ignored){hint}")]
    UnusedSlot {
        /// The pipeline.
        pipeline: PipelineKind,
        /// The slot key.
        slot: &'static str,
        /// The model named.
        model: String,
        /// How to use it instead, if there is a way.
        hint: &'static str,
    },
}

/// The models of one run, checked, by pipeline.
#[derive(Debug, Clone, Copy)]
pub enum PipelineModels<'a> {
    /// P1.
    Tomato(TomatoModels<'a>),
    /// P2.
    Grape(GrapeModels<'a>),
    /// P3.
    Apple(AppleModels<'a>),
    /// P5.
    Phenotype(RowModels<'a>),
    /// P4.
    TomatoCloud(CloudModels<'a>),
}

impl PipelineModels<'_> {
    /// The pipeline these models run.
    pub fn kind(&self) -> PipelineKind {
        match self {
            PipelineModels::Tomato(_) => PipelineKind::Tomato,
            PipelineModels::Grape(_) => PipelineKind::Grape,
            PipelineModels::Apple(_) => PipelineKind::Apple,
            PipelineModels::Phenotype(_) => PipelineKind::Phenotype,
            PipelineModels::TomatoCloud(_) => PipelineKind::TomatoCloud,
        }
    }

    /// Which model plays which role, by slot key (a response's `models`).
    pub fn roles(&self) -> BTreeMap<String, String> {
        let mut out = BTreeMap::new();
        let mut put = |slot: Slot, spec: &ModelSpec| {
            out.insert(slot.key().to_string(), spec.name.clone());
        };
        match self {
            PipelineModels::Tomato(m) => {
                put(Slot::Detector, m.detector);
                if let Some(k) = m.keypoints {
                    put(Slot::Keypoints, k);
                }
            }
            PipelineModels::Grape(m) => {
                put(Slot::Detector, m.detector);
                put(Slot::Segmenter, m.segmenter);
            }
            PipelineModels::Apple(m) => {
                put(Slot::Detector, m.detector);
                if let Some(s) = m.segmenter {
                    put(Slot::Segmenter, s);
                }
            }
            PipelineModels::Phenotype(m) => {
                let fruit_slot =
                    if m.fruit.format == ModelFormat::Semantic { Slot::Segmenter } else { Slot::Detector };
                put(fruit_slot, m.fruit);
                if let Some(r) = m.ribbons {
                    put(Slot::Detector, r);
                }
            }
            PipelineModels::TomatoCloud(m) => put(Slot::ColorClassifier, m.classifier),
        }
        out
    }

    /// The detector of the run (tomato-cloud has none: its classifier).
    pub fn detector(&self) -> &ModelSpec {
        match self {
            PipelineModels::Tomato(m) => m.detector,
            PipelineModels::Grape(m) => m.detector,
            PipelineModels::Apple(m) => m.detector,
            PipelineModels::Phenotype(m) => m.ribbons.unwrap_or(m.fruit),
            PipelineModels::TomatoCloud(m) => m.classifier,
        }
    }
}

/// Whether the tomato pipeline knows which of `spec`'s keypoints is which: a manifest
/// `keypoint_roles` mapping, keypoints named with the four role names, or other keypoints
/// taken in SPEC order — except a COCO person-pose model (17 keypoints, or named `nose`, …),
/// whose first keypoints are nose and eyes, not branch point and abscission.
fn tomato_roles_known(spec: &ModelSpec) -> bool {
    let names = &spec.keypoint_names;
    let named_as_roles =
        TomatoKeypoint::ALL.iter().all(|role| names.iter().any(|n| n.eq_ignore_ascii_case(role.as_str())));
    let coco = names.len() == COCO_KEYPOINTS || names.iter().any(|n| n.eq_ignore_ascii_case("nose"));
    spec.keypoint_roles.is_some() || named_as_roles || !coco
}

/// Keypoints of the COCO person layout (Ultralytics' default pose models).
const COCO_KEYPOINTS: usize = 17;

/// Formats that give boxes.
fn is_box_format(format: ModelFormat) -> bool {
    matches!(
        format,
        ModelFormat::Yolov8
            | ModelFormat::Yolov5
            | ModelFormat::YoloEnd2end
            | ModelFormat::Yolov8Seg
            | ModelFormat::Yolov8Pose
            | ModelFormat::Rtmdet
    )
}

/// Resolves `kind`'s models: the repository's `defaults` (its `[pipelines.NAME]` table, if
/// any) with `overrides` (a request's named models) on top, every model looked up in `specs`
/// and checked for its slot.
pub fn resolve_models<'a>(
    kind: PipelineKind,
    specs: &'a HashMap<String, ModelSpec>,
    defaults: Option<&ModelChoice>,
    overrides: &ModelChoice,
) -> Result<PipelineModels<'a>, ResolveError> {
    let defaults = defaults.ok_or(ResolveError::NotConfigured(kind))?;
    let choice = defaults.overridden_by(overrides);
    let r = Resolver { kind, specs };
    for slot in [Slot::Detector, Slot::Keypoints, Slot::Segmenter, Slot::ColorClassifier] {
        if let Some(model) = choice.get(slot)
            && !kind.slots().contains(&slot)
        {
            return Err(r.unused(slot, model));
        }
    }
    match kind {
        PipelineKind::Tomato => r.tomato(&choice).map(PipelineModels::Tomato),
        PipelineKind::Grape => r.grape(&choice).map(PipelineModels::Grape),
        PipelineKind::Apple => r.apple(&choice).map(PipelineModels::Apple),
        PipelineKind::Phenotype => r.phenotype(&choice).map(PipelineModels::Phenotype),
        PipelineKind::TomatoCloud => r.cloud(&choice).map(PipelineModels::TomatoCloud),
    }
}

struct Resolver<'a> {
    kind: PipelineKind,
    specs: &'a HashMap<String, ModelSpec>,
}

impl<'a> Resolver<'a> {
    fn lookup(&self, slot: Slot, name: Option<&str>) -> Result<Option<&'a ModelSpec>, ResolveError> {
        let Some(name) = name else { return Ok(None) };
        self.specs.get(name).map(Some).ok_or_else(|| ResolveError::UnknownModel {
            pipeline: self.kind,
            slot: slot.key(),
            name: name.to_string(),
        })
    }

    fn wrong(&self, slot: Slot, spec: &ModelSpec, needs: &'static str) -> ResolveError {
        ResolveError::WrongModel {
            pipeline: self.kind,
            slot: slot.key(),
            model: spec.name.clone(),
            role: spec.role.as_str(),
            format: spec.format,
            needs,
        }
    }

    fn unused(&self, slot: Slot, model: &str) -> ResolveError {
        let hint = match (self.kind, slot, self.specs.get(model).map(|s| s.format)) {
            (PipelineKind::Tomato, Slot::Segmenter, Some(ModelFormat::Yolov8Seg)) => {
                ": the tomato pipeline takes its fruit masks from the detector, so name the instance segmenter as `detector`"
            }
            _ => "",
        };
        ResolveError::UnusedSlot { pipeline: self.kind, slot: slot.key(), model: model.to_string(), hint }
    }

    /// A box-giving model in the detector slot.
    fn detector(&self, choice: &ModelChoice, needs: &'static str) -> Result<&'a ModelSpec, ResolveError> {
        let det = self
            .lookup(Slot::Detector, choice.detector.as_deref())?
            .ok_or_else(|| ResolveError::Missing { pipeline: self.kind, what: "a detector".to_string() })?;
        let role_ok = matches!(det.role, ModelRole::Detector | ModelRole::InstanceSegmenter)
            || det.format == ModelFormat::Yolov8Pose;
        if !role_ok || !is_box_format(det.format) {
            return Err(self.wrong(Slot::Detector, det, needs));
        }
        Ok(det)
    }

    /// P1: a detector plus a keypoint source with the four P1 keypoints.
    fn tomato(&self, choice: &ModelChoice) -> Result<TomatoModels<'a>, ResolveError> {
        let models = self.tomato_sources(choice)?;
        let (slot, source) = match models.keypoints {
            Some(k) => (Slot::Keypoints, k),
            None => (Slot::Detector, models.detector),
        };
        if source.keypoint_names.len() < 4 {
            return Err(self.wrong(
                slot,
                source,
                "4 keypoints (branch point, abscission, calyx, fruit centre)",
            ));
        }
        if !tomato_roles_known(source) {
            let shown: Vec<&str> = source.keypoint_names.iter().take(5).map(String::as_str).collect();
            let more = if source.keypoint_names.len() > 5 { ", …" } else { "" };
            return Err(ResolveError::KeypointRoles {
                model: source.name.clone(),
                slot: slot.key(),
                count: source.keypoint_names.len(),
                names: format!("[{}{more}]", shown.join(", ")),
            });
        }
        Ok(models)
    }

    /// P1's detector and keypoint source — a SimCC model, or a `yolov8-pose` model that gives
    /// boxes and keypoints at once (named as detector or as keypoints).
    fn tomato_sources(&self, choice: &ModelChoice) -> Result<TomatoModels<'a>, ResolveError> {
        const DET_NEEDS: &str = "a detector or instance segmenter (yolov8, yolov5, yolo-end2end, yolov8-seg, yolov8-pose or rtmdet)";
        let kp = self.lookup(Slot::Keypoints, choice.keypoints.as_deref())?;
        match kp {
            Some(k) if k.format == ModelFormat::Yolov8Pose => {
                // The pose model is the detector too; it replaces the default detector.
                Ok(TomatoModels { detector: k, keypoints: None })
            }
            Some(k) if k.format == ModelFormat::Simcc => {
                let det = self.detector(choice, DET_NEEDS)?;
                Ok(TomatoModels { detector: det, keypoints: Some(k) })
            }
            Some(k) => Err(self.wrong(
                Slot::Keypoints,
                k,
                "a keypoint model (simcc) or a pose detector (yolov8-pose)",
            )),
            None => {
                let det = self.detector(choice, DET_NEEDS)?;
                if det.format != ModelFormat::Yolov8Pose {
                    return Err(ResolveError::Missing {
                        pipeline: self.kind,
                        what: format!(
                            "a keypoint source: detector '{}' ({}) has no keypoints and no keypoint model is configured",
                            det.name, det.format
                        ),
                    });
                }
                Ok(TomatoModels { detector: det, keypoints: None })
            }
        }
    }

    /// P2: a cluster detector and a semantic stem segmenter.
    fn grape(&self, choice: &ModelChoice) -> Result<GrapeModels<'a>, ResolveError> {
        let det = self.detector(
            choice,
            "a grape-cluster detector (yolov8, yolov5, yolo-end2end, yolov8-seg, yolov8-pose or rtmdet)",
        )?;
        let seg = self.lookup(Slot::Segmenter, choice.segmenter.as_deref())?.ok_or_else(|| {
            ResolveError::Missing { pipeline: self.kind, what: "a semantic segmenter".to_string() }
        })?;
        if seg.format != ModelFormat::Semantic || seg.role != ModelRole::SemanticSegmenter {
            return Err(self.wrong(Slot::Segmenter, seg, "a semantic segmenter (semantic)"));
        }
        Ok(GrapeModels { detector: det, segmenter: seg })
    }

    /// P3: a fruit detector or instance segmenter, and optionally a semantic segmenter with
    /// a `branch` class (the obstacle map is made of it; `leaf` is optional).
    fn apple(&self, choice: &ModelChoice) -> Result<AppleModels<'a>, ResolveError> {
        let det = self.detector(
            choice,
            "a fruit detector or instance segmenter (yolov8, yolov5, yolo-end2end, yolov8-seg, yolov8-pose or rtmdet)",
        )?;
        let seg = self.lookup(Slot::Segmenter, choice.segmenter.as_deref())?;
        if let Some(s) = seg
            && (s.role != ModelRole::SemanticSegmenter || AppleClasses::from_spec(s).is_err())
        {
            return Err(self.wrong(
                Slot::Segmenter,
                s,
                "a semantic segmenter (semantic) with a class named 'branch' ('leaf' optional)",
            ));
        }
        Ok(AppleModels { detector: det, segmenter: seg })
    }

    /// P4: a colour classifier (`linear-svm`), nothing else.
    fn cloud(&self, choice: &ModelChoice) -> Result<CloudModels<'a>, ResolveError> {
        let slot = Slot::ColorClassifier;
        let spec =
            self.lookup(slot, choice.color_classifier.as_deref())?.ok_or_else(|| ResolveError::Missing {
                pipeline: self.kind,
                what: "a colour classifier (color_classifier)".into(),
            })?;
        if spec.role != ModelRole::ColorClassifier || spec.format != ModelFormat::LinearSvm {
            return Err(self.wrong(slot, spec, "a colour classifier (linear-svm)"));
        }
        Ok(CloudModels { classifier: spec })
    }

    /// P5: fruit from a semantic segmenter (classes fruit and ribbon) or from a detector /
    /// instance segmenter; with both, the detector gives the ribbons.
    fn phenotype(&self, choice: &ModelChoice) -> Result<RowModels<'a>, ResolveError> {
        let seg = self.lookup(Slot::Segmenter, choice.segmenter.as_deref())?;
        if let Some(seg) = seg
            && (seg.format != ModelFormat::Semantic || seg.role != ModelRole::SemanticSegmenter)
        {
            return Err(self.wrong(
                Slot::Segmenter,
                seg,
                "a semantic segmenter (semantic) of fruit and ribbons",
            ));
        }
        let det = match choice.detector {
            Some(_) => Some(self.detector(
                choice,
                "a fruit or ribbon detector or instance segmenter (yolov8, yolov5, yolo-end2end, yolov8-seg, yolov8-pose or rtmdet)",
            )?),
            None => None,
        };
        match (seg, det) {
            (Some(seg), det) => Ok(RowModels { fruit: seg, ribbons: det }),
            (None, Some(det)) => Ok(RowModels { fruit: det, ribbons: None }),
            (None, None) => Err(ResolveError::Missing {
                pipeline: self.kind,
                what: "a fruit model: a segmenter or a detector".to_string(),
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::boxes::NmsParams;

    fn spec(name: &str, role: ModelRole, format: ModelFormat) -> ModelSpec {
        ModelSpec {
            name: name.to_string(),
            role,
            format,
            input_h: 64,
            input_w: 64,
            class_names: vec!["tomato".into()],
            keypoint_names: if format == ModelFormat::Yolov8Pose || format == ModelFormat::Simcc {
                vec!["a".into(), "b".into(), "c".into(), "d".into()]
            } else {
                Vec::new()
            },
            nms: NmsParams { conf: 0.25, iou: 0.7, max_det: 300, agnostic: false },
            keypoint_threshold: 0.3,
            simcc_split_ratio: 2.0,
            max_batch: 1,
            letterbox: crate::formats::Letterbox::Fixed,
            keypoint_roles: None,
            flip_test: false,
        }
    }

    #[test]
    fn coco_pose_model_needs_a_role_mapping() {
        let coco_names = [
            "nose",
            "left_eye",
            "right_eye",
            "left_ear",
            "right_ear",
            "left_shoulder",
            "right_shoulder",
            "left_elbow",
            "right_elbow",
            "left_wrist",
            "right_wrist",
            "left_hip",
            "right_hip",
            "left_knee",
            "right_knee",
            "left_ankle",
            "right_ankle",
        ];
        let mut coco = spec("person-pose", ModelRole::Detector, ModelFormat::Yolov8Pose);
        coco.keypoint_names = coco_names.iter().map(|s| s.to_string()).collect();
        let mut specs = repo();
        specs.insert(coco.name.clone(), coco.clone());
        let defaults = choice(Some("person-pose"), None, None);
        let err = resolve_models(PipelineKind::Tomato, &specs, Some(&defaults), &ModelChoice::default())
            .expect_err("COCO keypoints are not tomato roles");
        let text = err.to_string();
        assert!(text.contains("model 'person-pose'") && text.contains("[nose, left_eye"), "{text}");
        assert!(
            text.contains("branch_point, abscission, calyx, fruit_center") && text.contains("keypoint_roles"),
            "{text}"
        );
        // Unnamed but 17 of them: the COCO layout all the same.
        coco.keypoint_names = (0..17).map(|i| i.to_string()).collect();
        specs.insert(coco.name.clone(), coco.clone());
        assert!(
            resolve_models(PipelineKind::Tomato, &specs, Some(&defaults), &ModelChoice::default()).is_err()
        );
        // With a mapping it is accepted.
        coco.keypoint_roles = Some([9, 7, 5, 0]);
        specs.insert(coco.name.clone(), coco);
        assert!(
            resolve_models(PipelineKind::Tomato, &specs, Some(&defaults), &ModelChoice::default()).is_ok()
        );
    }

    fn repo() -> HashMap<String, ModelSpec> {
        [
            spec("det", ModelRole::Detector, ModelFormat::Yolov8),
            spec("seg", ModelRole::InstanceSegmenter, ModelFormat::Yolov8Seg),
            spec("kpt", ModelRole::Keypoints, ModelFormat::Simcc),
            spec("pose", ModelRole::Detector, ModelFormat::Yolov8Pose),
            spec("pose-as-kpt", ModelRole::Keypoints, ModelFormat::Yolov8Pose),
            spec("stem", ModelRole::SemanticSegmenter, ModelFormat::Semantic),
        ]
        .into_iter()
        .map(|s| (s.name.clone(), s))
        .collect()
    }

    fn choice(det: Option<&str>, kp: Option<&str>, seg: Option<&str>) -> ModelChoice {
        ModelChoice {
            detector: det.map(String::from),
            keypoints: kp.map(String::from),
            segmenter: seg.map(String::from),
            color_classifier: None,
        }
    }

    fn tomato(over: ModelChoice) -> Result<(String, Option<String>), ResolveError> {
        let specs = repo();
        let defaults = choice(Some("det"), Some("kpt"), None);
        match resolve_models(PipelineKind::Tomato, &specs, Some(&defaults), &over)? {
            PipelineModels::Tomato(m) => Ok((m.detector.name.clone(), m.keypoints.map(|k| k.name.clone()))),
            other => panic!("resolved {:?}", other.kind()),
        }
    }

    #[test]
    fn pipeline_names_round_trip_and_unknown_names_list_the_valid_ones() {
        for k in PipelineKind::ALL {
            assert_eq!(k.as_str().parse::<PipelineKind>(), Ok(k));
            assert_eq!(serde_json::to_value(k).ok(), Some(serde_json::Value::from(k.as_str())));
        }
        let err = "apple-pie".parse::<PipelineKind>().expect_err("refused");
        assert!(err.contains("'tomato'") && err.contains("'grape'"), "{err}");
    }

    #[test]
    fn phenotype_takes_fruit_from_the_segmenter_or_the_detector() {
        let specs = repo();
        let resolve = |c: ModelChoice| match resolve_models(
            PipelineKind::Phenotype,
            &specs,
            Some(&c),
            &ModelChoice::default(),
        ) {
            Ok(PipelineModels::Phenotype(m)) => Ok((m.fruit.name.clone(), m.ribbons.map(|r| r.name.clone()))),
            Ok(other) => panic!("resolved {:?}", other.kind()),
            Err(e) => Err(e),
        };
        assert_eq!(resolve(choice(None, None, Some("stem"))), Ok(("stem".into(), None)));
        assert_eq!(resolve(choice(Some("seg"), None, None)), Ok(("seg".into(), None)));
        assert_eq!(resolve(choice(Some("det"), None, Some("stem"))), Ok(("stem".into(), Some("det".into()))));
        assert!(matches!(resolve(choice(None, None, Some("seg"))), Err(ResolveError::WrongModel { .. })));
        assert!(matches!(resolve(choice(Some("kpt"), None, None)), Err(ResolveError::WrongModel { .. })));
        assert!(matches!(resolve(ModelChoice::default()), Err(ResolveError::Missing { .. })));
        assert!(matches!(
            resolve(choice(None, Some("kpt"), Some("stem"))),
            Err(ResolveError::UnusedSlot { .. })
        ));
    }

    #[test]
    fn tomato_defaults_and_overrides() {
        assert_eq!(tomato(ModelChoice::default()), Ok(("det".into(), Some("kpt".into()))));
        assert_eq!(tomato(choice(Some("seg"), None, None)), Ok(("seg".into(), Some("kpt".into()))));
    }

    #[test]
    fn a_pose_model_in_either_slot_gives_boxes_and_keypoints() {
        assert_eq!(tomato(choice(None, Some("pose"), None)), Ok(("pose".into(), None)));
        assert_eq!(tomato(choice(None, Some("pose-as-kpt"), None)), Ok(("pose-as-kpt".into(), None)));
        // A pose detector next to a SimCC model: boxes from the pose head, keypoints from SimCC.
        assert_eq!(tomato(choice(Some("pose"), None, None)), Ok(("pose".into(), Some("kpt".into()))));
    }

    #[test]
    fn a_detector_in_the_keypoints_slot_is_refused_naming_model_and_slot() {
        let err = tomato(choice(None, Some("det"), None)).expect_err("refused").to_string();
        assert_eq!(
            err,
            "model 'det' (detector, yolov8) cannot be the tomato pipeline's keypoints: it needs a keypoint model (simcc) or a pose detector (yolov8-pose)"
        );
    }

    #[test]
    fn a_keypoint_model_or_segmenter_in_the_detector_slot_is_refused() {
        for name in ["kpt", "stem"] {
            let err = tomato(choice(Some(name), None, None)).expect_err("refused");
            assert!(
                matches!(&err, ResolveError::WrongModel { slot: "detector", model, .. } if model == name),
                "{err}"
            );
        }
    }

    #[test]
    fn a_keypoint_source_with_fewer_than_four_keypoints_is_refused() {
        let mut specs = repo();
        if let Some(k) = specs.get_mut("kpt") {
            k.keypoint_names.truncate(2);
        }
        let defaults = choice(Some("det"), Some("kpt"), None);
        let err = resolve_models(PipelineKind::Tomato, &specs, Some(&defaults), &ModelChoice::default())
            .expect_err("refused");
        assert!(err.to_string().contains("'kpt'") && err.to_string().contains("4 keypoints"), "{err}");
    }

    #[test]
    fn a_plain_detector_without_keypoint_model_is_refused() {
        let specs = repo();
        let defaults = choice(Some("det"), None, None);
        let err = resolve_models(PipelineKind::Tomato, &specs, Some(&defaults), &ModelChoice::default())
            .expect_err("refused");
        assert!(matches!(err, ResolveError::Missing { .. }), "{err}");
        assert!(err.to_string().contains("detector 'det' (yolov8) has no keypoints"), "{err}");
    }

    #[test]
    fn an_instance_segmenter_named_as_tomato_segmenter_is_refused_with_the_way_to_use_it() {
        let err = tomato(choice(None, None, Some("seg"))).expect_err("refused");
        assert!(matches!(err, ResolveError::UnusedSlot { slot: "segmenter", .. }));
        assert!(err.to_string().contains("name the instance segmenter as `detector`"), "{err}");
    }

    #[test]
    fn grape_needs_a_box_detector_and_a_semantic_segmenter() {
        let specs = repo();
        let defaults = choice(Some("det"), None, Some("stem"));
        let run = |over: ModelChoice| resolve_models(PipelineKind::Grape, &specs, Some(&defaults), &over);
        let ok = run(ModelChoice::default()).expect("defaults");
        assert_eq!(ok.roles().get("segmenter").map(String::as_str), Some("stem"));
        assert!(run(choice(Some("pose"), None, None)).is_ok(), "a pose model gives boxes");
        for (over, slot) in [
            (choice(Some("stem"), None, None), "detector"),
            (choice(Some("kpt"), None, None), "detector"),
            (choice(None, None, Some("seg")), "segmenter"),
        ] {
            let err = run(over).expect_err("refused");
            assert!(matches!(&err, ResolveError::WrongModel { slot: s, .. } if *s == slot), "{err}");
        }
        assert!(matches!(run(choice(None, Some("kpt"), None)), Err(ResolveError::UnusedSlot { .. })));
    }

    #[test]
    fn apple_takes_a_detector_and_an_optional_segmenter_with_a_branch_class() {
        let mut specs = repo();
        let mut branch = spec("branch", ModelRole::SemanticSegmenter, ModelFormat::Semantic);
        branch.class_names = vec!["background".into(), "branch".into(), "leaf".into()];
        specs.insert("branch".into(), branch);
        let run = |defaults: ModelChoice| {
            resolve_models(PipelineKind::Apple, &specs, Some(&defaults), &ModelChoice::default())
        };
        let ok = run(choice(Some("seg"), None, Some("branch"))).expect("instance segmenter + branch");
        assert_eq!(ok.roles().get("segmenter").map(String::as_str), Some("branch"));
        assert!(run(choice(Some("det"), None, None)).is_ok(), "the segmenter is optional");
        // `stem` has only the class `tomato`: no branch, refused naming the model and the need.
        let err = run(choice(Some("det"), None, Some("stem"))).expect_err("no branch class");
        assert!(err.to_string().contains("'stem'") && err.to_string().contains("'branch'"), "{err}");
        assert!(matches!(run(choice(Some("det"), Some("kpt"), None)), Err(ResolveError::UnusedSlot { .. })));
    }

    #[test]
    fn tomato_cloud_takes_only_a_colour_classifier() {
        let mut specs = repo();
        let mut svm = spec("svm", ModelRole::ColorClassifier, ModelFormat::LinearSvm);
        svm.class_names.clear();
        specs.insert("svm".into(), svm);
        let run = |defaults: ModelChoice| {
            resolve_models(PipelineKind::TomatoCloud, &specs, Some(&defaults), &ModelChoice::default())
        };
        let svm_only = ModelChoice { color_classifier: Some("svm".into()), ..ModelChoice::default() };
        let ok = run(svm_only.clone()).expect("a classifier is enough");
        assert_eq!(ok.roles().get("color_classifier").map(String::as_str), Some("svm"));
        let err = run(ModelChoice { color_classifier: Some("det".into()), ..ModelChoice::default() })
            .expect_err("a detector is no classifier");
        assert!(err.to_string().contains("'det'") && err.to_string().contains("linear-svm"), "{err}");
        assert!(matches!(run(ModelChoice::default()), Err(ResolveError::Missing { .. })));
        let with_det = ModelChoice { detector: Some("det".into()), ..svm_only.clone() };
        assert!(matches!(run(with_det), Err(ResolveError::UnusedSlot { .. })));
        // The tomato pipeline has no classifier slot.
        let defaults =
            ModelChoice { color_classifier: Some("svm".into()), ..choice(Some("det"), Some("kpt"), None) };
        let err = resolve_models(PipelineKind::Tomato, &specs, Some(&defaults), &ModelChoice::default())
            .expect_err("refused");
        assert!(matches!(err, ResolveError::UnusedSlot { slot: "color_classifier", .. }), "{err}");
    }

    #[test]
    fn unknown_models_and_unconfigured_pipelines_are_named() {
        let specs = repo();
        let err =
            resolve_models(PipelineKind::Grape, &specs, None, &ModelChoice::default()).expect_err("refused");
        assert_eq!(err, ResolveError::NotConfigured(PipelineKind::Grape));
        let err = tomato(choice(Some("nope"), None, None)).expect_err("refused");
        assert_eq!(err.to_string(), "no model named 'nope' (for the tomato pipeline's detector slot)");
    }
}

//! The model repository: a folder with `manifest.toml` and the graphs it names, opened
//! with ONNX Runtime and checked against the declared formats.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use cutpose_core::boxes::NmsParams;
use cutpose_core::cloud::ColorClassifier;
use cutpose_core::formats::{ModelFormat, ModelRole, ModelSpec, TensorInfo};
use ort::session::Session;
use serde::Serialize;

use crate::manifest::{self, Manifest, ManifestError, ModelEntry, PipelineEntry};
use crate::options::{EngineOptions, Provider};
use crate::ortlib::{self, OrtError, OrtInfo};
use crate::resolve::{Resolved, resolve};
use crate::session;

/// The manifest's file name inside a repository folder.
pub const MANIFEST_FILE: &str = "manifest.toml";

/// Why a repository could not be opened.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RepoError {
    /// ONNX Runtime is not there.
    #[error(transparent)]
    Ort(#[from] OrtError),
    /// The manifest file cannot be read.
    #[error("cannot read {path}: {reason}")]
    ReadManifest {
        /// The manifest's path.
        path: PathBuf,
        /// The OS error.
        reason: String,
    },
    /// The manifest is invalid.
    #[error("{}: {source}", path.display())]
    Manifest {
        /// The manifest's path.
        path: PathBuf,
        /// What is wrong with it.
        source: ManifestError,
    },
    /// The manifest lists no models: a repository that could serve nothing.
    #[error("{}: lists no models (add [[models]] entries; see the README's \"Adding a model\")", path.display())]
    Empty {
        /// The manifest's path.
        path: PathBuf,
    },
    /// A model's graph cannot be opened, or does not match its entry.
    #[error("model '{model}': {reason}")]
    Model {
        /// The model's name.
        model: String,
        /// What was expected and what was found.
        reason: String,
    },
}

/// What `cutpose models list` shows about a model.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelInfo {
    /// Unique name.
    pub name: String,
    /// Role in pipelines.
    pub role: ModelRole,
    /// I/O layout.
    pub format: ModelFormat,
    /// The graph file as the manifest names it.
    pub file: PathBuf,
    /// The graph file as opened.
    pub path: PathBuf,
    /// The graph's inputs, in order.
    pub inputs: Vec<TensorInfo>,
    /// The graph's outputs, in order.
    pub outputs: Vec<TensorInfo>,
    /// Class names by index (empty when neither the manifest nor the graph names them).
    pub classes: Vec<String>,
    /// Classes the output layout implies, when it does.
    pub num_classes: Option<usize>,
    /// Keypoint names in output order.
    pub keypoints: Vec<String>,
    /// Input `[height, width]` in pixels.
    pub input_size: [usize; 2],
    /// Largest batch one run takes (the batching cap for a dynamic batch axis).
    pub max_batch: usize,
    /// Whether the batch axis is dynamic.
    pub dynamic_batch: bool,
    /// The Ultralytics `task` metadata, when present.
    pub task: Option<String>,
    /// The execution provider asked for (`--provider`).
    pub provider_requested: Provider,
    /// The execution provider the session really runs on.
    pub provider: Provider,
    /// Why `provider` is not the one asked for, when it is not.
    pub provider_note: Option<String>,
}

/// A model as the repository holds it.
pub(crate) struct LoadedModel {
    pub info: ModelInfo,
    pub spec: ModelSpec,
    /// Requests may be merged along axis 0.
    pub batchable: bool,
    /// The session opened for the checks, handed to the first worker.
    pub session: Option<Session>,
}

/// A colour classifier as the repository holds it: a weights file, not a graph (no
/// session, no worker; the pipeline evaluates it itself).
pub(crate) struct LoadedClassifier {
    pub info: ModelInfo,
    pub spec: ModelSpec,
    pub weights: ColorClassifier,
}

/// A manifest entry as loaded.
enum Loaded {
    Graph(LoadedModel),
    Classifier(LoadedClassifier),
}

impl Loaded {
    fn info(&self) -> &ModelInfo {
        match self {
            Loaded::Graph(m) => &m.info,
            Loaded::Classifier(c) => &c.info,
        }
    }

    fn into_parts(self) -> (ModelInfo, ModelSpec) {
        match self {
            Loaded::Graph(m) => (m.info, m.spec),
            Loaded::Classifier(c) => (c.info, c.spec),
        }
    }
}

/// Largest classifier file read, bytes (a linear SVM's JSON is about 150).
const MAX_CLASSIFIER_BYTES: u64 = 64 * 1024;

fn load_classifier(dir: &Path, entry: &ModelEntry, opts: &EngineOptions) -> Result<LoadedClassifier, String> {
    let path = dir.join(&entry.file);
    let size = std::fs::metadata(&path)
        .map_err(|e| format!("classifier file {} not found: {e}", path.display()))?
        .len();
    if size > MAX_CLASSIFIER_BYTES {
        return Err(format!(
            "{} is {size} bytes: a {} file is at most {MAX_CLASSIFIER_BYTES}",
            path.display(),
            entry.format
        ));
    }
    let bytes = std::fs::read(&path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let weights = ColorClassifier::from_json(&bytes).map_err(|e| format!("{}: {e}", path.display()))?;
    let classes = vec!["other".to_string(), "tomato".to_string()];
    let spec = ModelSpec {
        name: entry.name.clone(),
        role: entry.role,
        format: entry.format,
        input_h: 0,
        input_w: 0,
        class_names: classes.clone(),
        keypoint_names: Vec::new(),
        nms: NmsParams { conf: 0.0, iou: 0.0, max_det: 0, agnostic: true },
        keypoint_threshold: 0.0,
        simcc_split_ratio: 0.0,
        max_batch: 1,
        letterbox: Default::default(),
        keypoint_roles: None,
        flip_test: false,
    };
    let info = ModelInfo {
        name: entry.name.clone(),
        role: entry.role,
        format: entry.format,
        file: entry.file.clone(),
        path,
        inputs: Vec::new(),
        outputs: Vec::new(),
        classes,
        num_classes: Some(2),
        keypoints: Vec::new(),
        input_size: [0, 0],
        max_batch: 1,
        dynamic_batch: false,
        task: None,
        provider_requested: opts.provider,
        provider: Provider::Cpu,
        provider_note: Some("not a graph: the pipeline evaluates it on the CPU".to_string()),
    };
    Ok(LoadedClassifier { info, spec, weights })
}

fn load_entry(dir: &Path, entry: &ModelEntry, opts: &EngineOptions) -> Result<Loaded, String> {
    if entry.format.is_graph() {
        load_model(dir, entry, opts).map(Loaded::Graph)
    } else {
        load_classifier(dir, entry, opts).map(Loaded::Classifier)
    }
}

/// One model's verdict from [`Repository::check`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelCheck {
    /// The model's name (or `models[i]` for an entry without one).
    pub name: String,
    /// The model as loaded, or why it was refused.
    pub result: Result<ModelInfo, String>,
    /// What pipelines read about it, when it loaded.
    pub spec: Option<ModelSpec>,
}

/// Every verdict of [`Repository::check`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CheckReport {
    /// The ONNX Runtime used.
    pub ort: OrtInfo,
    /// One line per model, in manifest order.
    pub models: Vec<ModelCheck>,
    /// One line per pipeline: its name and its table, or why the manifest refuses it.
    pub pipelines: Vec<(String, Result<PipelineEntry, String>)>,
}

impl CheckReport {
    /// Whether every model loaded and every pipeline table is valid (the binary also checks
    /// each pipeline's models against what the pipeline needs).
    pub fn all_ok(&self) -> bool {
        !self.models.is_empty()
            && self.models.iter().all(|m| m.result.is_ok())
            && self.pipelines.iter().all(|(_, r)| r.is_ok())
    }
}

/// An opened model repository.
pub struct Repository {
    dir: PathBuf,
    ort: OrtInfo,
    options: EngineOptions,
    pub(crate) models: Vec<LoadedModel>,
    classifiers: Vec<LoadedClassifier>,
    pipelines: BTreeMap<String, PipelineEntry>,
}

impl std::fmt::Debug for Repository {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Repository")
            .field("dir", &self.dir)
            .field("models", &self.models.iter().map(|m| &m.info.name).collect::<Vec<_>>())
            .field("pipelines", &self.pipelines)
            .finish_non_exhaustive()
    }
}

fn read_manifest(dir: &Path) -> Result<(PathBuf, String), RepoError> {
    let path = dir.join(MANIFEST_FILE);
    match std::fs::read_to_string(&path) {
        Ok(text) => Ok((path, text)),
        Err(e) => Err(RepoError::ReadManifest { path, reason: e.to_string() }),
    }
}

/// ONNX Runtime's words for a file that is not an ONNX protobuf at all.
fn open_error(path: &Path, reason: &str) -> String {
    if reason.contains("Protobuf parsing failed") || reason.contains("INVALID_PROTOBUF") {
        format!("{} is not an ONNX model (it does not parse as an ONNX protobuf)", path.display())
    } else {
        format!("ONNX Runtime cannot open {}: {reason}", path.display())
    }
}

fn load_model(dir: &Path, entry: &ModelEntry, opts: &EngineOptions) -> Result<LoadedModel, String> {
    let path = dir.join(&entry.file);
    if !path.is_file() {
        return Err(format!("graph file {} not found", path.display()));
    }
    let threads = opts.session_plan().first_threads();
    let opened = session::open(&path, opts, threads).map_err(|e| open_error(&path, &e))?;
    let (inputs, outputs) = session::io(&opened.session);
    let props = session::metadata_props(&opened.session)
        .map_err(|e| format!("cannot read the metadata of {}: {e}", path.display()))?;
    let Resolved { spec, num_classes, dynamic_batch, batchable, task } =
        resolve(entry, &inputs, &outputs, &props, opts.max_batch)?;
    let info = ModelInfo {
        name: entry.name.clone(),
        role: entry.role,
        format: entry.format,
        file: entry.file.clone(),
        path,
        inputs,
        outputs,
        classes: spec.class_names.clone(),
        num_classes,
        keypoints: spec.keypoint_names.clone(),
        input_size: [spec.input_h, spec.input_w],
        max_batch: spec.max_batch,
        dynamic_batch,
        task,
        provider_requested: opts.provider,
        provider: opened.provider,
        provider_note: opened.provider_note,
    };
    Ok(LoadedModel { info, spec, batchable, session: Some(opened.session) })
}

impl Repository {
    /// Opens the repository in `dir`: parses `manifest.toml`, loads ONNX Runtime if needed
    /// (`opts.ort_lib` or the search in [`crate::ortlib`]), opens every graph and checks it
    /// against its entry. The first problem is the error.
    pub fn open(dir: &Path, opts: &EngineOptions) -> Result<Repository, RepoError> {
        let (path, text) = read_manifest(dir)?;
        let manifest =
            Manifest::parse(&text).map_err(|source| RepoError::Manifest { path: path.clone(), source })?;
        if manifest.models.is_empty() {
            return Err(RepoError::Empty { path });
        }
        let ort = ortlib::ensure_loaded(opts.ort_lib.as_deref())?;
        let mut models = Vec::with_capacity(manifest.models.len());
        let mut classifiers = Vec::new();
        for entry in &manifest.models {
            let model = load_entry(dir, entry, opts)
                .map_err(|reason| RepoError::Model { model: entry.name.clone(), reason })?;
            tracing::info!(
                model = %entry.name,
                format = %entry.format,
                provider_requested = %model.info().provider_requested,
                provider = %model.info().provider,
                provider_note = model.info().provider_note.as_deref().unwrap_or(""),
                "loaded model"
            );
            match model {
                Loaded::Graph(m) => models.push(m),
                Loaded::Classifier(c) => classifiers.push(c),
            }
        }
        Ok(Repository {
            dir: dir.to_path_buf(),
            ort,
            options: opts.clone(),
            models,
            classifiers,
            pipelines: manifest.pipelines,
        })
    }

    /// Checks every model and pipeline of the repository in `dir` without stopping at the
    /// first failure (for `cutpose models check`). `Err` only when there is nothing to
    /// check: no readable manifest, not a manifest at all, or no ONNX Runtime.
    pub fn check(dir: &Path, opts: &EngineOptions) -> Result<CheckReport, RepoError> {
        let (path, text) = read_manifest(dir)?;
        let report = manifest::parse_report(&text).map_err(|source| RepoError::Manifest { path, source })?;
        let ort = ortlib::ensure_loaded(opts.ort_lib.as_deref())?;
        let models = report
            .models
            .iter()
            .map(|(name, entry)| {
                let loaded = match entry {
                    Err(e) => Err(match e {
                        ManifestError::Model { reason, .. } => format!("manifest: {reason}"),
                        other => other.to_string(),
                    }),
                    Ok(entry) => load_entry(dir, entry, opts),
                };
                match loaded.map(Loaded::into_parts) {
                    Ok((info, spec)) => ModelCheck { name: name.clone(), result: Ok(info), spec: Some(spec) },
                    Err(e) => ModelCheck { name: name.clone(), result: Err(e), spec: None },
                }
            })
            .collect();
        let mut pipelines: Vec<(String, Result<PipelineEntry, String>)> =
            report.pipelines.into_iter().map(|(name, entry)| (name, Ok(entry))).collect();
        for e in report.pipeline_errors {
            match e {
                ManifestError::Pipeline { pipeline, reason } => pipelines.push((pipeline, Err(reason))),
                other => pipelines.push((String::new(), Err(other.to_string()))),
            }
        }
        pipelines.sort_by(|a, b| a.0.cmp(&b.0));
        Ok(CheckReport { ort, models, pipelines })
    }

    /// Closes the graphs `keep` refuses (by model name) and forgets them, so that an engine
    /// started on what is left opens sessions only for the rest: a batch job runs one
    /// pipeline, and every session of an unused model would hold a copy of it. The colour
    /// classifiers (no sessions) stay.
    pub fn retain_graphs(&mut self, keep: impl Fn(&str) -> bool) {
        self.models.retain(|m| keep(&m.info.name));
    }

    /// The repository folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The ONNX Runtime in use.
    pub fn ort(&self) -> &OrtInfo {
        &self.ort
    }

    /// The options the sessions were opened with.
    pub fn options(&self) -> &EngineOptions {
        &self.options
    }

    /// Every model: the graphs in manifest order, then the colour classifiers.
    pub fn models(&self) -> Vec<&ModelInfo> {
        self.models.iter().map(|m| &m.info).chain(self.classifiers.iter().map(|c| &c.info)).collect()
    }

    /// The model named `name`.
    pub fn model(&self, name: &str) -> Option<&ModelInfo> {
        self.models().into_iter().find(|m| m.name == name)
    }

    /// What pipelines read about the model named `name`.
    pub fn spec(&self, name: &str) -> Option<&ModelSpec> {
        self.specs().into_iter().find(|s| s.name == name)
    }

    /// Every model's spec, in the order of [`Repository::models`].
    pub fn specs(&self) -> Vec<&ModelSpec> {
        self.models.iter().map(|m| &m.spec).chain(self.classifiers.iter().map(|c| &c.spec)).collect()
    }

    /// Every colour classifier's weights, by name (they are not graphs: the engine runs
    /// none of them, the tomato-cloud pipeline evaluates them).
    pub fn classifiers(&self) -> Vec<(&str, &ColorClassifier)> {
        self.classifiers.iter().map(|c| (c.info.name.as_str(), &c.weights)).collect()
    }

    /// The pipelines the manifest configures, by name.
    pub fn pipelines(&self) -> &BTreeMap<String, PipelineEntry> {
        &self.pipelines
    }

    /// The pipeline named `name`.
    pub fn pipeline(&self, name: &str) -> Option<&PipelineEntry> {
        self.pipelines.get(name)
    }
}

//! The service value both transports adapt: a frame in, cut poses out.
//!
//! Decoding, the pipeline and the engine calls all run on tokio's blocking pool, never on
//! an async worker; a semaphore bounds the requests in flight (over it: `Overloaded`), and
//! every request has a deadline.

use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use cutpose_core::apple::{AppleParams, Obstacle};
use cutpose_core::boxes::NmsParams;
use cutpose_core::camera::CameraIntrinsics;
use cutpose_core::cloud::{CloudParams, ColorClassifier};
use cutpose_core::engine::Engine;
use cutpose_core::formats::{ModelSpec, TensorInfo};
use cutpose_core::fusion::DepthFusion;
use cutpose_core::grape::GrapeParams;
use cutpose_core::pipeline::apple::{AppleRunParams, run_apple};
use cutpose_core::pipeline::given::{GivenTarget, run_tomato_given};
use cutpose_core::pipeline::grape::run_grape;
use cutpose_core::pipeline::tomato::{TomatoParams, run_tomato};
use cutpose_core::pipeline::{
    ModelChoice, PipelineKind, PipelineModels, ResolveError, Timings, resolve_models,
};
use cutpose_core::pose::rigid_from_rows;
use cutpose_core::target::Target;
use serde::{Deserialize, Serialize};
use tokio::sync::Semaphore;

use crate::admission::{self, Admission};
use crate::error::ServiceError;
use crate::input::{self, RawDepth, RawRgb};
use crate::metrics::Metrics;

/// A model's graph I/O as loaded (for KServe model metadata and input checks).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelIo {
    /// Inputs in graph order.
    pub inputs: Vec<TensorInfo>,
    /// Outputs in graph order.
    pub outputs: Vec<TensorInfo>,
}

/// What the service knows about its models.
#[derive(Debug, Clone)]
pub struct Catalog {
    /// Every model's spec, by name.
    pub specs: HashMap<String, ModelSpec>,
    /// Every model's graph I/O, by name.
    pub io: HashMap<String, ModelIo>,
    /// Default models of each pipeline the repository configures (its `[pipelines.NAME]`).
    pub pipelines: BTreeMap<PipelineKind, ModelChoice>,
    /// `GET /v1/models` body (what `models list` prints).
    pub listing: serde_json::Value,
    /// Colour classifiers' weights, by model name (tomato-cloud; not graphs).
    pub classifiers: HashMap<String, ColorClassifier>,
}

/// Limits of the service.
#[derive(Debug, Clone)]
pub struct ServiceConfig {
    /// Requests processed at once; more get `Overloaded` (429).
    pub max_in_flight: usize,
    /// Deadline of one request.
    pub request_timeout: Duration,
    /// Largest colour or depth image, pixels (413 above it, before decoding).
    pub max_image_pixels: u64,
}

impl Default for ServiceConfig {
    fn default() -> Self {
        Self {
            max_in_flight: 8,
            request_timeout: Duration::from_secs(30),
            max_image_pixels: crate::budget::DEFAULT_MAX_IMAGE_PIXELS,
        }
    }
}

/// Per-request options (the `options` part); unknown keys are refused.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RequestOptions {
    /// The pipeline to run (default tomato).
    pub pipeline: Option<PipelineKind>,
    /// Use this detector instead of the pipeline's default.
    pub detector: Option<String>,
    /// Use this keypoint model (or `yolov8-pose` detector) instead of the default.
    pub keypoints: Option<String>,
    /// Use this segmenter (grape, apple) instead of the default.
    pub segmenter: Option<String>,
    /// Detection confidence threshold, `[0, 1]`.
    pub conf: Option<f32>,
    /// NMS IoU threshold, `[0, 1]`.
    pub iou: Option<f32>,
    /// Most detections, `1..=1000`.
    pub max_det: Option<usize>,
    /// Keypoints under this score are not lifted to 3D.
    pub keypoint_threshold: Option<f32>,
    /// How tomato keypoints are lifted to 3D (default fit).
    pub depth_fusion: Option<DepthFusion>,
    /// Row-major 4×4 rigid transform: poses are also returned in this frame.
    pub base_from_camera: Option<[[f64; 4]; 4]>,
    /// Layout of a raw (non-PNG) depth part.
    pub depth_raw: Option<RawDepth>,
    /// Layout of a raw (non-PNG/JPEG) colour part, e.g. a camera driver's buffer.
    pub rgb_raw: Option<RawRgb>,
    /// Apple: the fruit radius range `[min, max]`, metres (default `[0.025, 0.06]`).
    pub radius_range_m: Option<[f64; 2]>,
    /// Tomato-cloud: vertical axis, end effector, voxel sizes, λ, γ, … (each defaults as
    /// `docs/cloud.md` says; unknown keys are refused).
    pub cloud: Option<CloudParams>,
    /// Tomato: the client's own boxes and keypoints (`[{bbox, class, score, keypoints:
    /// [[u, v, score] ×4], sigma_px}]`, at most 256): no model runs, only the geometry.
    pub targets: Option<Vec<GivenTarget>>,
}

impl RequestOptions {
    /// The detector's thresholds with this request's overrides.
    pub fn nms_for(&self, detector: &ModelSpec) -> NmsParams {
        NmsParams {
            conf: self.conf.unwrap_or(detector.nms.conf),
            iou: self.iou.unwrap_or(detector.nms.iou),
            max_det: self.max_det.unwrap_or(detector.nms.max_det),
            agnostic: detector.nms.agnostic,
        }
    }

    /// The models this request names, by slot.
    pub fn models(&self) -> ModelChoice {
        ModelChoice {
            detector: self.detector.clone(),
            keypoints: self.keypoints.clone(),
            segmenter: self.segmenter.clone(),
            color_classifier: None,
        }
    }

    /// Parses the `options` part.
    pub fn parse(bytes: &[u8]) -> Result<Self, ServiceError> {
        let v = input::parse_json_part("options", bytes)?;
        if !v.is_object() {
            return Err(ServiceError::Invalid("part 'options' must be a JSON object".to_string()));
        }
        serde_json::from_value(v).map_err(|e| ServiceError::Invalid(format!("part 'options': {e}")))
    }
}

/// One frame as it came off the wire (decoded inside the service, off the async runtime).
#[derive(Debug, Clone, Default)]
pub struct FrameRequest {
    /// PNG or JPEG bytes, or raw bytes described by `options.rgb_raw`.
    pub rgb: Vec<u8>,
    /// 16-bit PNG, or raw bytes described by `options.depth_raw`.
    pub depth: Option<Vec<u8>>,
    /// The camera JSON.
    pub camera: Option<Vec<u8>>,
    /// Already-parsed intrinsics (gRPC); checked like the JSON, and used instead of it.
    pub intrinsics: Option<CameraIntrinsics>,
    /// Parsed options.
    pub options: RequestOptions,
    /// A PLY or PCD point cloud instead of `rgb` + `depth` (tomato-cloud).
    pub cloud: Option<Vec<u8>>,
}

/// The answer to one frame.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct CutPoseResponse {
    /// Every target found.
    pub targets: Vec<Target>,
    /// Apple: obstacle boxes of branches and leaves (metres, camera frame; and base frame
    /// with `base_from_camera`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub obstacles: Option<Vec<Obstacle>>,
    /// Milliseconds per stage.
    pub timings_ms: BTreeMap<String, f64>,
    /// Which model played which role.
    pub models: BTreeMap<String, String>,
    /// The pipeline that ran.
    pub pipeline: PipelineKind,
    /// `[width, height]` of the frame.
    pub image_size: [u32; 2],
    /// Stage timings in order, for `Server-Timing`.
    #[serde(skip)]
    pub stages: Vec<(String, f64)>,
}

/// The loaded models: set once, after every model is loaded and warmed up.
struct Loaded {
    engine: Arc<dyn Engine>,
    catalog: Arc<Catalog>,
}

/// The service: engine, catalog, metrics and limits, shared by both transports.
///
/// It exists before the models are loaded, so the listeners can answer liveness (and
/// 503 readiness) while the engine warms up.
#[derive(Clone)]
pub struct Service {
    loaded: Arc<OnceLock<Loaded>>,
    metrics: Metrics,
    permits: Arc<Semaphore>,
    config: ServiceConfig,
}

impl Service {
    /// A service with no models yet: not ready until [`Service::install`].
    pub fn new(metrics: Metrics, config: ServiceConfig) -> Self {
        Self {
            loaded: Arc::new(OnceLock::new()),
            metrics,
            permits: Arc::new(Semaphore::new(config.max_in_flight.max(1))),
            config,
        }
    }

    /// Installs the loaded, warmed-up engine: from now on the service is ready. A second
    /// call is ignored (returns false).
    pub fn install(&self, engine: Arc<dyn Engine>, catalog: Catalog) -> bool {
        let names: Vec<String> = catalog.specs.keys().cloned().collect();
        self.metrics.register_models(&names);
        self.loaded.set(Loaded { engine, catalog: Arc::new(catalog) }).is_ok()
    }

    /// Whether every model is loaded and warmed up.
    pub fn is_ready(&self) -> bool {
        self.loaded.get().is_some()
    }

    /// The metrics.
    pub fn metrics(&self) -> &Metrics {
        &self.metrics
    }

    /// The catalog, once loaded.
    pub fn catalog(&self) -> Result<&Arc<Catalog>, ServiceError> {
        self.loaded.get().map(|l| &l.catalog).ok_or_else(not_ready)
    }

    /// The engine, once loaded.
    pub fn engine(&self) -> Result<&Arc<dyn Engine>, ServiceError> {
        self.loaded.get().map(|l| &l.engine).ok_or_else(not_ready)
    }

    /// Takes a place among the requests in flight (`Overloaded` when there is none, and
    /// `Unavailable` before the models are loaded). Transports call it before reading a
    /// body and run the handler in [`admission::scope`].
    pub fn admit(&self) -> Result<Admission, ServiceError> {
        if !self.is_ready() {
            return Err(not_ready());
        }
        let permit = self.permits.clone().try_acquire_owned().map_err(|_| {
            ServiceError::Overloaded(format!("{} requests already in flight", self.config.max_in_flight))
        })?;
        Ok(Admission::new(permit, self.metrics.in_flight.clone()))
    }

    /// Runs `f` on the blocking pool in the request's place (the transport's, or a new one)
    /// and under the request deadline. Past the deadline the caller gets `Unavailable`, but
    /// the place is kept until `f` really ends: blocking work cannot be interrupted, and
    /// freeing its place would let memory grow past `max_in_flight` requests.
    pub async fn run_blocking<T: Send + 'static>(
        &self,
        f: impl FnOnce() -> Result<T, ServiceError> + Send + 'static,
    ) -> Result<T, ServiceError> {
        let admission = match admission::take_scoped() {
            Some(a) => a,
            None => self.admit()?,
        };
        let mut task = tokio::task::spawn_blocking(f);
        match tokio::time::timeout(self.config.request_timeout, &mut task).await {
            Ok(Ok(result)) => result,
            Ok(Err(join)) => Err(ServiceError::Internal(format!("pipeline task failed: {join}"))),
            Err(_) => {
                tokio::spawn(async move {
                    let _ = task.await;
                    drop(admission);
                });
                Err(ServiceError::Unavailable(format!(
                    "deadline of {:?} passed",
                    self.config.request_timeout
                )))
            }
        }
    }

    /// Cut poses for one frame.
    pub async fn cut_poses(&self, request: FrameRequest) -> Result<CutPoseResponse, ServiceError> {
        let engine = self.engine()?.clone();
        let catalog = self.catalog()?.clone();
        crate::budget::check_frame(&request, self.config.max_image_pixels)?;
        let response = self.run_blocking(move || process_frame(&*engine, &catalog, request)).await?;
        self.metrics.observe_stages(&response.stages);
        Ok(response)
    }
}

fn not_ready() -> ServiceError {
    ServiceError::Unavailable("models are still loading".to_string())
}

fn check_unit(name: &str, v: Option<f32>) -> Result<(), ServiceError> {
    match v {
        Some(x) if !(0.0..=1.0).contains(&x) || !x.is_finite() => {
            Err(ServiceError::Invalid(format!("options.{name} must be in [0, 1], got {x}")))
        }
        _ => Ok(()),
    }
}

impl Catalog {
    /// The models `kind` runs with these overrides: the one resolver, shared with `score`.
    pub fn resolve(
        &self,
        kind: PipelineKind,
        overrides: &ModelChoice,
    ) -> Result<PipelineModels<'_>, ResolveError> {
        resolve_models(kind, &self.specs, self.pipelines.get(&kind), overrides)
    }
}

/// Decodes the frame and runs the chosen pipeline (blocking).
pub fn process_frame(
    engine: &dyn Engine,
    catalog: &Catalog,
    request: FrameRequest,
) -> Result<CutPoseResponse, ServiceError> {
    let start = Instant::now();
    let opts = &request.options;
    let mut timings = Timings::default();
    // A bare cloud can only be for the cloud pipeline.
    let implied = if request.cloud.is_some() { PipelineKind::TomatoCloud } else { PipelineKind::default() };
    let Checked { kind, base, apple, models } =
        timings.time("options", || check_options(catalog, opts, implied))?;
    let cloud = match &models {
        Some(models) => crate::cloud::CloudRun::new(catalog, models, &request)?,
        None if request.cloud.is_some() || opts.cloud.is_some() => {
            return Err(ServiceError::Invalid(
                "a `cloud` part and options.cloud are for tomato-cloud, options.targets for tomato".into(),
            ));
        }
        None => None,
    };
    if let (Some(run), Some(bytes)) = (&cloud, request.cloud.as_deref()) {
        return run.cloud_part(bytes, base.as_ref(), start);
    }
    let frame = timings.time("decode", || -> Result<_, ServiceError> {
        let camera = match (request.intrinsics, request.camera.as_deref()) {
            (Some(c), _) => Some(input::check_camera(c)?),
            (None, Some(json)) => Some(input::parse_camera(json)?),
            (None, None) => None,
        };
        // Colour and depth decode side by side: two PNGs, two cores.
        let scale = camera.map_or(0.001, |c| c.depth_scale);
        let (rgb, depth) = std::thread::scope(|scope| {
            let depth = request
                .depth
                .as_deref()
                .map(|bytes| scope.spawn(move || input::decode_depth(bytes, opts.depth_raw, scale)));
            let rgb = input::decode_rgb_as(&request.rgb, opts.rgb_raw);
            let depth = depth.map(|h| {
                h.join().unwrap_or_else(|_| Err(ServiceError::Internal("depth decoder panicked".into())))
            });
            (rgb, depth)
        });
        input::frame(rgb?, depth.transpose()?, camera)
    })?;

    let mut obstacles = None;
    let targets = match models {
        None => {
            let mut params = TomatoParams::given(
                opts.keypoint_threshold.unwrap_or(cutpose_engine::DEFAULT_KEYPOINT_THRESHOLD),
            );
            params.base_from_camera = base;
            params.depth_fusion = opts.depth_fusion.unwrap_or_default();
            run_tomato_given(&frame, opts.targets.as_deref().unwrap_or_default(), &params, &mut timings)?
        }
        Some(PipelineModels::Tomato(tm)) => {
            let mut params = TomatoParams::for_models(&tm);
            params.nms = opts.nms_for(tm.detector);
            if let Some(t) = opts.keypoint_threshold {
                params.keypoint_threshold = t;
            }
            params.base_from_camera = base;
            params.depth_fusion = opts.depth_fusion.unwrap_or_default();
            run_tomato(&frame, &tm, &params, engine, &mut timings)?
        }
        Some(PipelineModels::Grape(gm)) => {
            let nms = opts.nms_for(gm.detector);
            run_grape(&frame, &gm, nms, &GrapeParams::default(), base.as_ref(), engine, &mut timings)?
        }
        Some(PipelineModels::Apple(am)) => {
            let params = AppleRunParams { nms: opts.nms_for(am.detector), apple, base_from_camera: base };
            let out = run_apple(&frame, &am, &params, engine, &mut timings)?;
            obstacles = Some(out.obstacles);
            out.targets
        }
        Some(PipelineModels::TomatoCloud(_)) => match &cloud {
            Some(run) => run.frame_targets(&frame, base.as_ref(), &mut timings)?,
            None => return Err(ServiceError::Internal("tomato-cloud without its run".into())),
        },
        Some(PipelineModels::Phenotype(_)) => {
            return Err(ServiceError::Invalid(
                "the phenotype pipeline scores whole rows, not frames: run `cutpose phenotype ROWDIR`".into(),
            ));
        }
    };
    let total_ms = start.elapsed().as_secs_f64() * 1e3;
    // What ran between the timed stages (moving results, bookkeeping) gets a name too, so
    // that the stages add up to the total.
    let timed: f64 = timings.stages.iter().map(|(_, ms)| ms).sum();
    timings.add("other", (total_ms - timed).max(0.0));
    timings.add("total", total_ms);
    Ok(CutPoseResponse {
        targets,
        obstacles,
        timings_ms: timings.stages.iter().cloned().collect(),
        models: models.as_ref().map(PipelineModels::roles).unwrap_or_default(),
        pipeline: kind,
        image_size: [frame.width(), frame.height()],
        stages: timings.stages,
    })
}

/// A request's options, checked, and the models its pipeline runs.
struct Checked<'c> {
    kind: PipelineKind,
    base: Option<nalgebra::Isometry3<f64>>,
    apple: AppleParams,
    /// `None` when the client brings its own targets: no model runs.
    models: Option<PipelineModels<'c>>,
}

/// Checks the request's options and resolves the models its pipeline runs.
/// `implied` is the pipeline when the options name none.
fn check_options<'c>(
    catalog: &'c Catalog,
    opts: &RequestOptions,
    implied: PipelineKind,
) -> Result<Checked<'c>, ServiceError> {
    check_unit("conf", opts.conf)?;
    check_unit("iou", opts.iou)?;
    check_unit("keypoint_threshold", opts.keypoint_threshold)?;
    if let Some(m) = opts.max_det
        && !(1..=1000).contains(&m)
    {
        return Err(ServiceError::Invalid(format!("options.max_det must be in 1..=1000, got {m}")));
    }
    let base = opts
        .base_from_camera
        .as_ref()
        .map(rigid_from_rows)
        .transpose()
        .map_err(|e| ServiceError::Invalid(e.to_string()))?;
    let kind = opts.pipeline.unwrap_or(implied);
    let apple = apple_params(kind, opts.radius_range_m)?;
    let models = match &opts.targets {
        Some(_) => {
            check_given_options(kind, opts)?;
            None
        }
        None => Some(catalog.resolve(kind, &opts.models())?),
    };
    Ok(Checked { kind, base, apple, models })
}

/// `options.targets` is for the tomato pipeline, and replaces its models: the options that
/// choose or tune models would be ignored, so they are refused beside it. The targets
/// themselves are checked against the decoded frame ([`run_tomato_given`]).
fn check_given_options(kind: PipelineKind, opts: &RequestOptions) -> Result<(), ServiceError> {
    if kind != PipelineKind::Tomato {
        return Err(ServiceError::Invalid(format!(
            "options.targets applies to the tomato pipeline only, not {kind}"
        )));
    }
    let model_options = [
        ("detector", opts.detector.is_some()),
        ("keypoints", opts.keypoints.is_some()),
        ("segmenter", opts.segmenter.is_some()),
        ("conf", opts.conf.is_some()),
        ("iou", opts.iou.is_some()),
        ("max_det", opts.max_det.is_some()),
    ];
    match model_options.iter().find(|(_, set)| *set) {
        Some((name, _)) => Err(ServiceError::Invalid(format!(
            "options.{name} chooses or tunes a model, and options.targets runs none: send one or the other"
        ))),
        None => Ok(()),
    }
}

/// The apple constants with the request's radius range, checked; the option is refused for
/// the other pipelines (it would be ignored).
fn apple_params(kind: PipelineKind, radius_range_m: Option<[f64; 2]>) -> Result<AppleParams, ServiceError> {
    match (kind, radius_range_m) {
        (PipelineKind::Apple, Some([lo, hi])) => AppleParams::default()
            .with_radius_range(lo, hi)
            .map_err(|e| ServiceError::Invalid(format!("options.radius_range_m: {e}"))),
        (_, Some(_)) => Err(ServiceError::Invalid(format!(
            "options.radius_range_m applies to the apple pipeline only, not {kind}"
        ))),
        (_, None) => Ok(AppleParams::default()),
    }
}

//! Pipeline P2 (seed 001) as a pipeline: the detector stage, then the grape module's ROI
//! segmentation, depth statistic and fallbacks ([`crate::grape`]).

use nalgebra::Isometry3;

use super::{DetectorRun, PipelineError, Timings, detect_batch};
use crate::boxes::NmsParams;
use crate::decode::DecodeError;
use crate::engine::Engine;
use crate::formats::{ModelFormat, ModelSpec};
use crate::frame::Frame;
use crate::grape::{GrapeConfig, GrapeError, grape_cut_points};
use crate::target::Target;

/// The models of one P2 run.
#[derive(Debug, Clone, Copy)]
pub struct GrapeModels<'a> {
    /// The grape-cluster detector.
    pub detector: &'a ModelSpec,
    /// The semantic segmenter of the ROI (classes grape, stem, branch).
    pub segmenter: &'a ModelSpec,
}

impl From<GrapeError> for PipelineError {
    fn from(e: GrapeError) -> Self {
        match e {
            GrapeError::Engine(e) => PipelineError::Engine(e),
            GrapeError::MissingClass { .. } => PipelineError::Models(e.to_string()),
            GrapeError::BadOutput { .. } => {
                PipelineError::Decode(DecodeError { format: ModelFormat::Semantic, reason: e.to_string() })
            }
            // Checked where the configuration is built (`GrapeConfig::new`).
            GrapeError::InvalidParams(_) => PipelineError::Internal(e.to_string()),
        }
    }
}

/// Runs P2 on one frame: every detected cluster gets a cut point and the method that
/// produced it (`segmented` > `grape-branch` > `grape-only`).
pub fn run_grape(
    frame: &Frame,
    models: &GrapeModels<'_>,
    nms: NmsParams,
    config: &GrapeConfig,
    base_from_camera: Option<&Isometry3<f64>>,
    engine: &dyn Engine,
    timings: &mut Timings,
) -> Result<Vec<Target>, PipelineError> {
    let run = DetectorRun::new(models.detector, nms);
    let objects = detect_batch(&[frame.rgb()], &run, engine, timings)?.pop().unwrap_or_default();
    let detections: Vec<_> = objects.iter().map(|o| o.detection).collect();
    let results = grape_cut_points(frame, &detections, models.segmenter, engine, config, timings)?;
    Ok(results
        .into_iter()
        .map(|r| {
            let mut target = r.target;
            target.class = models.detector.class_name(target.class_id);
            if let Some(t) = base_from_camera {
                target.cut_pose = target.cut_pose.take().map(|pose| pose.with_base(t));
            }
            target
        })
        .collect())
}

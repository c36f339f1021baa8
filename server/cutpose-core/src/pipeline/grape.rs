//! Pipeline P2 (seed 001) as a pipeline: the detector stage, then the grape module's ROI
//! segmentation, depth statistic and fallbacks ([`crate::grape`]).

use nalgebra::Isometry3;

use super::{DetectorRun, PipelineError, Timings, detect_batch};
use crate::boxes::NmsParams;
use crate::engine::Engine;
use crate::formats::ModelSpec;
use crate::frame::Frame;
use crate::grape::{GrapeError, GrapeParams, grape_cut_points};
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
            GrapeError::DepthSizeMismatch { .. } | GrapeError::Camera(_) => {
                PipelineError::BadFrame(e.to_string())
            }
            other => PipelineError::Config(other.to_string()),
        }
    }
}

/// Runs P2 on one frame: every detected cluster gets a cut point and the method that
/// produced it (`segmented` > `grape-branch` > `grape-only`).
pub fn run_grape(
    frame: &Frame,
    models: &GrapeModels<'_>,
    nms: NmsParams,
    params: &GrapeParams,
    base_from_camera: Option<&Isometry3<f64>>,
    engine: &dyn Engine,
    timings: &mut Timings,
) -> Result<Vec<Target>, PipelineError> {
    if frame.rgb.width() == 0 || frame.rgb.height() == 0 {
        return Err(PipelineError::BadFrame("empty image".to_string()));
    }
    let run = DetectorRun::new(models.detector, nms);
    let objects = detect_batch(&[&frame.rgb], &run, engine, timings)?.pop().unwrap_or_default();
    let detections: Vec<_> = objects.iter().map(|o| o.detection).collect();
    let results = grape_cut_points(frame, &detections, models.segmenter, engine, params, timings)?;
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

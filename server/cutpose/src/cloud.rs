//! The tomato-cloud pipeline (P4, `docs/cloud.md`) in the service: a `cloud` part (PLY or
//! PCD bytes) or an RGB-D frame deprojected to points, the repository's colour classifier,
//! and `options.cloud` on top of the defaults.
//!
//! A cloud's size is bounded twice before anything is allocated for it: the transport's
//! body limit (HTTP `--max-body-mib`, the gRPC message limit) holds its bytes, and the
//! readers check the header's point count against the bytes that follow and against
//! [`MAX_CLOUD_POINTS`].

use std::collections::BTreeMap;
use std::time::Instant;

use cutpose_core::cloud::{CloudFileError, CloudParams, ColorClassifier, read_cloud};
use cutpose_core::frame::Frame;
use cutpose_core::pipeline::cloud::{frame_points, run_cloud};
use cutpose_core::pipeline::{PipelineKind, PipelineModels, Timings};
use cutpose_core::target::Target;
use nalgebra::Isometry3;

use crate::error::ServiceError;
use crate::service::{Catalog, CutPoseResponse, FrameRequest};

/// Most points one cloud may declare: the default pixel budget of a frame (4096 × 2048).
pub const MAX_CLOUD_POINTS: usize = crate::budget::DEFAULT_MAX_IMAGE_PIXELS as usize;

/// A tomato-cloud request, checked: its classifier, its options and the models it names.
pub(crate) struct CloudRun<'a> {
    classifier: &'a ColorClassifier,
    params: CloudParams,
    models: BTreeMap<String, String>,
}

impl<'a> CloudRun<'a> {
    /// The run of a tomato-cloud request; `None` for any other pipeline, which may carry
    /// neither a `cloud` part nor `options.cloud` (they would be ignored).
    pub fn new(
        catalog: &'a Catalog,
        models: &PipelineModels<'_>,
        request: &FrameRequest,
    ) -> Result<Option<Self>, ServiceError> {
        let PipelineModels::TomatoCloud(cm) = models else {
            if request.cloud.is_some() || request.options.cloud.is_some() {
                return Err(ServiceError::Invalid(format!(
                    "a `cloud` part and options.cloud are read by the tomato-cloud pipeline only, not {}",
                    models.kind()
                )));
            }
            return Ok(None);
        };
        if request.cloud.is_some() && (!request.rgb.is_empty() || request.depth.is_some()) {
            return Err(ServiceError::Malformed(
                "send either a `cloud` part or `rgb` + `depth` + `camera`, not both".to_string(),
            ));
        }
        let params = request.options.cloud.clone().unwrap_or_default();
        params.validate().map_err(|e| ServiceError::Invalid(format!("options.cloud: {e}")))?;
        let name = &cm.classifier.name;
        let classifier = catalog.classifiers.get(name).ok_or_else(|| {
            ServiceError::Internal(format!(
                "colour classifier '{name}' resolved but its weights are not loaded"
            ))
        })?;
        Ok(Some(Self { classifier, params, models: models.roles() }))
    }

    /// The answer to a request whose points came in a `cloud` part.
    pub fn cloud_part(
        &self,
        bytes: &[u8],
        base_from_camera: Option<&Isometry3<f64>>,
        start: Instant,
    ) -> Result<CutPoseResponse, ServiceError> {
        let mut timings = Timings::default();
        let points =
            timings.time("decode", || read_cloud(bytes, MAX_CLOUD_POINTS)).map_err(cloud_part_error)?;
        let targets =
            run_cloud(&points, self.classifier, &self.params, None, base_from_camera, &mut timings)?;
        timings.add("total", start.elapsed().as_secs_f64() * 1e3);
        Ok(CutPoseResponse {
            targets,
            obstacles: None,
            timings,
            models: self.models.clone(),
            pipeline: PipelineKind::TomatoCloud,
            image_size: [0, 0],
        })
    }

    /// The targets of an RGB-D frame: its valid depths deprojected to points.
    pub fn frame_targets(
        &self,
        frame: &Frame,
        base_from_camera: Option<&Isometry3<f64>>,
        timings: &mut Timings,
    ) -> Result<Vec<Target>, ServiceError> {
        let points = timings.time("deproject", || frame_points(frame, &self.params))?;
        Ok(run_cloud(&points, self.classifier, &self.params, frame.camera(), base_from_camera, timings)?)
    }
}

/// A reader's refusal as the client's error: too many points is 413, neither PLY nor
/// PCD is 415, anything else about the file 400, each with the reader's words.
pub fn cloud_part_error(e: CloudFileError) -> ServiceError {
    let message = format!("part 'cloud': {e}");
    match e {
        CloudFileError::TooManyPoints { .. } => ServiceError::TooLarge(message),
        CloudFileError::UnknownFormat => ServiceError::UnsupportedMedia(message),
        _ => ServiceError::Malformed(message),
    }
}

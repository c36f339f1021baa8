//! `cutpose.v1` messages to and from the service's types. Requests become the same
//! [`FrameRequest`] the HTTP adapter builds, so validation (and every error message) is the
//! service's, whichever transport a frame came by.

use cutpose_core::apple::{FruitSphere, Obstacle};
use cutpose_core::camera::CameraIntrinsics;
use cutpose_core::cloud::CloudParams;
use cutpose_core::fusion::DepthFusion;
use cutpose_core::pipeline::PipelineKind;
use cutpose_core::pipeline::given::{self, GivenTarget};
use cutpose_core::pose::CutPose;
use cutpose_core::target::{Keypoint, Target};
use cutpose_core::track::TrackerConfig;
use serde_json::{Map, Value};

use super::pb::cutpose as pb;
use crate::error::ServiceError;
use crate::input::{RawDepth, RawDepthType, RawRgb, RawRgbEncoding};
use crate::kserve::TensorMetadata;
use crate::service::{Catalog, CutPoseResponse, FrameRequest, RequestOptions};

/// The depth scale of an unset `camera.depth_scale`, as the HTTP camera JSON defaults it.
const DEFAULT_DEPTH_SCALE: f64 = 0.001;

fn to_usize(v: u32) -> usize {
    usize::try_from(v).unwrap_or(usize::MAX)
}

fn options(o: pb::FrameOptions) -> Result<RequestOptions, ServiceError> {
    let base_from_camera = match o.base_from_camera.as_slice() {
        [] => None,
        m if m.len() == 16 => Some(std::array::from_fn(|r| std::array::from_fn(|c| m[r * 4 + c]))),
        m => {
            return Err(ServiceError::Invalid(format!(
                "options.base_from_camera needs 16 values (a 4x4 matrix, row-major), got {}",
                m.len()
            )));
        }
    };
    let depth_raw = match o.depth_raw {
        None => None,
        Some(r) => {
            let dtype = match pb::DepthDtype::try_from(r.dtype) {
                Ok(pb::DepthDtype::U16) => RawDepthType::U16,
                Ok(pb::DepthDtype::F32) => RawDepthType::F32,
                _ => {
                    return Err(ServiceError::Invalid(
                        "options.depth_raw.dtype must be DEPTH_DTYPE_U16 or DEPTH_DTYPE_F32".to_string(),
                    ));
                }
            };
            Some(RawDepth { dtype, width: to_usize(r.width), height: to_usize(r.height) })
        }
    };
    let rgb_raw = o.rgb_raw.map(raw_rgb).transpose()?;
    let pipeline = o
        .pipeline
        .map(|p| {
            p.parse::<PipelineKind>().map_err(|e| ServiceError::Invalid(format!("options.pipeline: {e}")))
        })
        .transpose()?;
    let depth_fusion = o
        .depth_fusion
        .map(|d| d.parse::<DepthFusion>().map_err(|e| ServiceError::Invalid(format!("options.{e}"))))
        .transpose()?;
    let radius_range_m = match o.radius_range_m.as_slice() {
        [] => None,
        [lo, hi] => Some([*lo, *hi]),
        r => {
            return Err(ServiceError::Invalid(format!(
                "options.radius_range_m needs 2 values [min, max], got {}",
                r.len()
            )));
        }
    };
    Ok(RequestOptions {
        pipeline,
        detector: o.detector,
        keypoints: o.keypoints,
        segmenter: o.segmenter,
        conf: o.conf,
        iou: o.iou,
        max_det: o.max_det.map(to_usize),
        keypoint_threshold: o.keypoint_threshold,
        depth_fusion,
        base_from_camera,
        depth_raw,
        rgb_raw,
        radius_range_m,
        cloud: o.cloud.map(cloud_options).transpose()?,
        targets: o
            .targets
            .map(|t| t.targets.into_iter().enumerate().map(given_target).collect())
            .transpose()?,
    })
}

/// A `GivenTarget` as the HTTP JSON has it (checked against the frame by the service).
fn given_target((index, t): (usize, pb::GivenTarget)) -> Result<GivenTarget, ServiceError> {
    let bad = |what: String| ServiceError::Invalid(format!("options.targets[{index}]: {what}"));
    let bbox = <[f64; 4]>::try_from(t.bbox.as_slice())
        .map_err(|_| bad(format!("bbox needs 4 values [x1, y1, x2, y2], got {}", t.bbox.len())))?;
    let with_sigma = t.keypoints.iter().filter(|k| !k.sigma_px.is_empty()).count();
    let sigma_px = match with_sigma {
        0 => None,
        n if n == t.keypoints.len() => Some(
            t.keypoints
                .iter()
                .map(|k| {
                    <[f64; 2]>::try_from(k.sigma_px.as_slice()).map_err(|_| {
                        bad(format!("sigma_px needs 2 values [sigma_u, sigma_v], got {}", k.sigma_px.len()))
                    })
                })
                .collect::<Result<Vec<_>, _>>()?,
        ),
        n => {
            return Err(bad(format!(
                "sigma_px given for {n} of {} keypoints: give all or none",
                t.keypoints.len()
            )));
        }
    };
    Ok(GivenTarget {
        bbox,
        class: t.class.unwrap_or_else(|| given::DEFAULT_CLASS.to_string()),
        class_id: to_usize(t.class_id),
        score: t.score.unwrap_or(1.0),
        keypoints: t.keypoints.iter().map(|k| [k.u, k.v, k.score]).collect(),
        sigma_px,
    })
}

/// A vector option of exactly `N` values, or none.
fn fixed<const N: usize>(name: &str, v: &[f64]) -> Result<Option<[f64; N]>, ServiceError> {
    match v {
        [] => Ok(None),
        v => <[f64; N]>::try_from(v).map(Some).map_err(|_| {
            ServiceError::Invalid(format!("options.cloud.{name} needs {N} values, got {}", v.len()))
        }),
    }
}

/// `CloudOptions` on top of the defaults (checked by the service, as the JSON is).
fn cloud_options(c: pb::CloudOptions) -> Result<CloudParams, ServiceError> {
    let d = CloudParams::default();
    Ok(CloudParams {
        sparse_voxel_m: c.sparse_voxel_m.unwrap_or(d.sparse_voxel_m),
        dense_voxel_m: c.dense_voxel_m.unwrap_or(d.dense_voxel_m),
        lambda_per_m: c.lambda_per_m.unwrap_or(d.lambda_per_m),
        gamma: c.gamma.unwrap_or(d.gamma),
        up: fixed("up", &c.up)?.unwrap_or(d.up),
        end_effector_m: fixed("end_effector_m", &c.end_effector_m)?.unwrap_or(d.end_effector_m),
        min_bunch_voxels: c.min_bunch_voxels.map_or(d.min_bunch_voxels, to_usize),
        search_height_m: c.search_height_m.unwrap_or(d.search_height_m),
        column_margin_m: c.column_margin_m.unwrap_or(d.column_margin_m),
        direction_layers: c.direction_layers.map_or(d.direction_layers, to_usize),
        direction_radius_m: c.direction_radius_m.unwrap_or(d.direction_radius_m),
        depth_range_m: fixed("depth_range_m", &c.depth_range_m)?.unwrap_or(d.depth_range_m),
    })
}

/// `options.rgb_raw` in the service's terms (`step` 0: rows not padded).
fn raw_rgb(r: pb::RawRgb) -> Result<RawRgb, ServiceError> {
    let encoding = match pb::RgbEncoding::try_from(r.encoding) {
        Ok(pb::RgbEncoding::Rgb8) => RawRgbEncoding::Rgb8,
        Ok(pb::RgbEncoding::Bgr8) => RawRgbEncoding::Bgr8,
        Ok(pb::RgbEncoding::Rgba8) => RawRgbEncoding::Rgba8,
        Ok(pb::RgbEncoding::Bgra8) => RawRgbEncoding::Bgra8,
        Ok(pb::RgbEncoding::Mono8) => RawRgbEncoding::Mono8,
        _ => {
            return Err(ServiceError::Invalid(
                "options.rgb_raw.encoding must be one of RGB_ENCODING_RGB8, _BGR8, _RGBA8, _BGRA8, _MONO8"
                    .to_string(),
            ));
        }
    };
    Ok(RawRgb {
        encoding,
        width: to_usize(r.width),
        height: to_usize(r.height),
        step: (r.step != 0).then(|| to_usize(r.step)),
    })
}

/// A `FrameRequest` message as the service's request (decoding happens in the service).
pub fn frame_request(req: pb::FrameRequest) -> Result<FrameRequest, ServiceError> {
    let options = req.options.map(options).transpose()?.unwrap_or_default();
    let intrinsics = req.camera.map(|c| CameraIntrinsics {
        fx: c.fx,
        fy: c.fy,
        cx: c.cx,
        cy: c.cy,
        depth_scale: c.depth_scale.unwrap_or(DEFAULT_DEPTH_SCALE),
    });
    Ok(FrameRequest {
        rgb: req.rgb,
        depth: (!req.depth.is_empty()).then_some(req.depth),
        camera: None,
        intrinsics,
        options,
        cloud: (!req.cloud.is_empty()).then_some(req.cloud),
    })
}

/// A stream's tracker config: defaults for unset fields, then checked.
pub fn tracker_config(c: Option<pb::TrackerConfig>) -> Result<TrackerConfig, ServiceError> {
    let d = TrackerConfig::default();
    let Some(c) = c else { return Ok(d) };
    let config = TrackerConfig {
        max_distance_m: c.max_distance_m.unwrap_or(d.max_distance_m),
        min_iou: c.min_iou.unwrap_or(d.min_iou),
        max_unseen_s: c.max_unseen_s.unwrap_or(d.max_unseen_s),
        tau_s: c.tau_s.unwrap_or(d.tau_s),
        default_dt_s: c.default_dt_s.unwrap_or(d.default_dt_s),
    };
    config.validate().map_err(|e| ServiceError::Invalid(e.to_string()))?;
    Ok(config)
}

fn prost_value(v: &Value) -> prost_types::Value {
    use prost_types::value::Kind;
    let kind = match v {
        Value::Null => Kind::NullValue(0),
        Value::Bool(b) => Kind::BoolValue(*b),
        Value::Number(n) => n.as_f64().map_or(Kind::NullValue(0), Kind::NumberValue),
        Value::String(s) => Kind::StringValue(s.clone()),
        Value::Array(items) => {
            Kind::ListValue(prost_types::ListValue { values: items.iter().map(prost_value).collect() })
        }
        Value::Object(map) => Kind::StructValue(prost_struct(map)),
    };
    prost_types::Value { kind: Some(kind) }
}

fn prost_struct(map: &Map<String, Value>) -> prost_types::Struct {
    prost_types::Struct { fields: map.iter().map(|(k, v)| (k.clone(), prost_value(v))).collect() }
}

fn keypoint(k: &Keypoint) -> pb::Keypoint {
    pb::Keypoint {
        name: k.name.clone(),
        uv: k.uv.to_vec(),
        score: k.score,
        xyz: k.xyz.map(|p| p.to_vec()).unwrap_or_default(),
        sigma_px: k.sigma_px.map(|s| s.to_vec()).unwrap_or_default(),
        refined_uv: k.refined_uv.map(|p| p.to_vec()).unwrap_or_default(),
    }
}

fn cut_pose(p: &CutPose) -> pb::CutPose {
    pb::CutPose {
        position: p.position.to_vec(),
        quaternion: p.quaternion.to_vec(),
        rotation: p.rotation.iter().flatten().copied().collect(),
        direction: p.direction.to_vec(),
        yaw_deg: p.yaw_deg,
        pitch_deg: p.pitch_deg,
        method: p.method.to_string(),
        pedicel_length_m: p.pedicel_length_m,
        direction_std_deg: p.direction_std_deg,
        position_std_m: p.position_std_m,
        support_px: p.support_px.map(|n| u64::try_from(n).unwrap_or(u64::MAX)),
        position_base: p.position_base.map(|v| v.to_vec()).unwrap_or_default(),
        quaternion_base: p.quaternion_base.map(|v| v.to_vec()).unwrap_or_default(),
        direction_base: p.direction_base.map(|v| v.to_vec()).unwrap_or_default(),
    }
}

/// A target as its message (without `track`, which the stream fills).
pub fn target(t: &Target) -> pb::Target {
    pb::Target {
        class: t.class.clone(),
        class_id: u32::try_from(t.class_id).unwrap_or(u32::MAX),
        score: t.score,
        bbox: t.bbox.to_vec(),
        keypoints: t.keypoints.iter().map(keypoint).collect(),
        cut_pose: t.cut_pose.as_ref().map(cut_pose),
        reason: t.reason.clone(),
        extra: (!t.extra.is_empty()).then(|| prost_struct(&t.extra)),
        track_id: t.track_id,
        track: None,
        fruit: t.fruit.as_ref().map(fruit),
        grasp_pose: t.grasp_pose.as_ref().map(cut_pose),
    }
}

fn fruit(f: &FruitSphere) -> pb::Fruit {
    pb::Fruit {
        center: f.center.to_vec(),
        radius_m: f.radius_m,
        points: u64::try_from(f.points).unwrap_or(u64::MAX),
        center_base: f.center_base.map(|v| v.to_vec()).unwrap_or_default(),
    }
}

fn obstacle(o: &Obstacle) -> pb::Obstacle {
    pb::Obstacle {
        min: o.min.to_vec(),
        max: o.max.to_vec(),
        points: u64::try_from(o.points).unwrap_or(u64::MAX),
        min_base: o.min_base.map(|v| v.to_vec()).unwrap_or_default(),
        max_base: o.max_base.map(|v| v.to_vec()).unwrap_or_default(),
    }
}

/// The service's answer as its message.
pub fn response(r: &CutPoseResponse) -> pb::CutPoseResponse {
    pb::CutPoseResponse {
        targets: r.targets.iter().map(target).collect(),
        timings_ms: r.timings_ms.iter().map(|(k, v)| (k.clone(), *v)).collect(),
        models: r.models.iter().map(|(k, v)| (k.clone(), v.clone())).collect(),
        pipeline: r.pipeline.to_string(),
        image_size: r.image_size.to_vec(),
        obstacles: r.obstacles.iter().flatten().map(obstacle).collect(),
    }
}

fn tensor_info(t: &cutpose_core::formats::TensorInfo) -> pb::TensorInfo {
    let m = TensorMetadata::from(t);
    pb::TensorInfo { name: m.name, datatype: m.datatype, shape: m.shape }
}

/// A model's string field in the listing (the `GET /v1/models` body), so that both APIs
/// report the same provider; empty when absent.
fn listed(listing: &serde_json::Value, model: &str, field: &str) -> String {
    listing["models"]
        .as_array()
        .and_then(|ms| ms.iter().find(|m| m["name"] == model))
        .and_then(|m| m[field].as_str())
        .unwrap_or_default()
        .to_string()
}

/// The catalog as `ListModels` answers it.
pub fn list_models(c: &Catalog) -> pb::ListModelsResponse {
    let mut names: Vec<&String> = c.specs.keys().chain(c.io.keys()).collect();
    names.sort();
    names.dedup();
    let models = names
        .into_iter()
        .map(|name| {
            let spec = c.specs.get(name);
            let io = c.io.get(name);
            let dim = |d: usize| u32::try_from(d).unwrap_or(u32::MAX);
            pb::ModelInfo {
                name: name.clone(),
                role: spec
                    .and_then(|s| serde_json::to_value(s.role).ok())
                    .and_then(|v| v.as_str().map(String::from))
                    .unwrap_or_default(),
                format: spec.map(|s| s.format.as_str().to_string()).unwrap_or_default(),
                input_height: spec.map_or(0, |s| dim(s.input_h)),
                input_width: spec.map_or(0, |s| dim(s.input_w)),
                class_names: spec.map(|s| s.class_names.clone()).unwrap_or_default(),
                keypoint_names: spec.map(|s| s.keypoint_names.clone()).unwrap_or_default(),
                inputs: io.map(|io| io.inputs.iter().map(tensor_info).collect()).unwrap_or_default(),
                outputs: io.map(|io| io.outputs.iter().map(tensor_info).collect()).unwrap_or_default(),
                max_batch: spec.map_or(0, |s| dim(s.max_batch)),
                provider: listed(&c.listing, name, "provider"),
                provider_requested: listed(&c.listing, name, "provider_requested"),
                provider_note: listed(&c.listing, name, "provider_note"),
            }
        })
        .collect();
    let pipelines = c
        .pipelines
        .iter()
        .map(|(kind, m)| pb::Pipeline {
            name: kind.to_string(),
            detector: m.detector.clone().unwrap_or_default(),
            keypoints: m.keypoints.clone().unwrap_or_default(),
            segmenter: m.segmenter.clone().unwrap_or_default(),
        })
        .collect();
    pb::ListModelsResponse { models, pipelines, listing_json: c.listing.to_string() }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base_from_camera_needs_sixteen_values_row_major() {
        let mut o =
            pb::FrameOptions { base_from_camera: (0..16).map(f64::from).collect(), ..Default::default() };
        let rows = options(o.clone()).expect("options").base_from_camera.expect("matrix");
        assert_eq!(rows[1], [4.0, 5.0, 6.0, 7.0]);
        o.base_from_camera.pop();
        assert!(matches!(options(o), Err(ServiceError::Invalid(m)) if m.contains("got 15")));
    }

    #[test]
    fn camera_defaults_depth_scale_and_empty_depth_is_none() {
        let req = pb::FrameRequest {
            rgb: vec![1],
            camera: Some(pb::CameraIntrinsics { fx: 1.0, fy: 2.0, cx: 3.0, cy: 4.0, depth_scale: None }),
            ..Default::default()
        };
        let r = frame_request(req).expect("request");
        assert_eq!(r.intrinsics.map(|c| c.depth_scale), Some(0.001));
        assert!(r.depth.is_none());
    }

    #[test]
    fn raw_depth_dtype_must_be_given() {
        let o = pb::FrameOptions {
            depth_raw: Some(pb::RawDepth { dtype: 0, width: 2, height: 2 }),
            ..Default::default()
        };
        assert!(matches!(options(o), Err(ServiceError::Invalid(_))));
        let o = pb::FrameOptions {
            depth_raw: Some(pb::RawDepth { dtype: 2, width: 2, height: 3 }),
            ..Default::default()
        };
        assert_eq!(
            options(o).expect("options").depth_raw,
            Some(RawDepth { dtype: RawDepthType::F32, width: 2, height: 3 })
        );
    }

    #[test]
    fn tracker_config_takes_defaults_and_refuses_bad_values() {
        assert_eq!(tracker_config(None), Ok(TrackerConfig::default()));
        let c = pb::TrackerConfig { tau_s: Some(0.1), ..Default::default() };
        assert_eq!(tracker_config(Some(c)).map(|c| c.tau_s), Ok(0.1));
        let c = pb::TrackerConfig { min_iou: Some(f64::NAN), ..Default::default() };
        assert!(matches!(tracker_config(Some(c)), Err(ServiceError::Invalid(_))));
    }
}

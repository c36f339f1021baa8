//! `POST /v1/cut-poses`: `multipart/form-data` with parts `rgb`, `depth`, `camera` and
//! optional `options`, so that `curl -F rgb=@rgb.png -F depth=@depth.png -F camera=@camera.json`
//! works; or, for the tomato-cloud pipeline, a `cloud` part (PLY or PCD) instead of the
//! images.

use axum::Json;
use axum::extract::State;
use axum::extract::multipart::{Multipart, MultipartError, MultipartRejection};
use axum::http::{HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};

use super::HttpError;
use crate::error::ServiceError;
use crate::service::{CutPoseResponse, FrameRequest, RequestOptions, Service};

fn multipart_error(e: MultipartError) -> ServiceError {
    if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
        ServiceError::TooLarge("request body is over the size limit".to_string())
    } else {
        ServiceError::Malformed(format!("bad multipart body: {}", e.body_text()))
    }
}

/// Reads the parts into a [`FrameRequest`].
async fn read_parts(mut multipart: Multipart) -> Result<FrameRequest, ServiceError> {
    let mut req = FrameRequest::default();
    let mut have_rgb = false;
    let mut have_cloud = false;
    let mut options = None;
    let mut seen = std::collections::HashSet::new();
    while let Some(field) = multipart.next_field().await.map_err(multipart_error)? {
        let name = field.name().unwrap_or_default().to_string();
        if !seen.insert(name.clone()) {
            return Err(ServiceError::Malformed(format!("part '{name}' is given more than once")));
        }
        let bytes = field.bytes().await.map_err(multipart_error)?.to_vec();
        match name.as_str() {
            "rgb" => {
                req.rgb = bytes;
                have_rgb = true;
            }
            "depth" => req.depth = Some(bytes),
            "camera" => req.camera = Some(bytes),
            "cloud" => {
                req.cloud = Some(bytes);
                have_cloud = true;
            }
            "options" => options = Some(RequestOptions::parse(&bytes)?),
            other => {
                return Err(ServiceError::Malformed(format!(
                    "unknown part '{other}' (expected rgb, depth, camera, cloud, options)"
                )));
            }
        }
    }
    if !have_rgb && !have_cloud {
        return Err(ServiceError::Malformed(
            "part 'rgb' (or, for tomato-cloud, 'cloud') is missing".to_string(),
        ));
    }
    req.options = options.unwrap_or_default();
    Ok(req)
}

/// `Server-Timing: decode;dur=1.20, infer.tomato-det;dur=5.31, …`.
fn server_timing(resp: &CutPoseResponse) -> Option<HeaderValue> {
    let value = resp
        .stages
        .iter()
        .map(|(stage, ms)| format!("{};dur={ms:.3}", stage.replace(':', ".")))
        .collect::<Vec<_>>()
        .join(", ");
    HeaderValue::from_str(&value).ok()
}

/// The handler.
#[utoipa::path(post, path = "/v1/cut-poses", operation_id = "cut_poses", tag = "cut-poses",
    request_body(content = inline(super::openapi::CutPoseForm), content_type = "multipart/form-data",
        description = "Parts `rgb` (required unless `cloud` is given), `depth`, `camera` (required with depth), `cloud` (tomato-cloud: a PLY or PCD point cloud instead of the images) and `options`."),
    responses(
        (status = 200, description = "The targets found and their cut poses", body = CutPoseResponse,
            headers(("server-timing" = String, description = "Per-stage milliseconds"))),
        (status = 400, description = "Not multipart, a part missing or unknown, JSON that does not parse, an image that does not decode", body = super::ErrorBody),
        (status = 404, description = "No such model or pipeline", body = super::ErrorBody),
        (status = 413, description = "The body or an image is over its limit", body = super::ErrorBody),
        (status = 415, description = "Not multipart/form-data, an image neither PNG nor JPEG, or a cloud neither PLY nor PCD", body = super::ErrorBody),
        (status = 422, description = "Well-formed but invalid values (8-bit depth, sizes that differ, fx <= 0, options out of range, `options.targets` malformed: a keypoint count other than 4, non-finite values, a box outside the image, more than 256 targets)", body = super::ErrorBody),
        (status = 429, description = "Too many requests in flight; retry after `Retry-After` seconds", body = super::ErrorBody,
            headers(("retry-after" = String))),
        (status = 503, description = "Models still loading, shutting down, or the deadline passed", body = super::ErrorBody,
            headers(("retry-after" = String))),
    ))]
pub async fn handler(
    State(service): State<Service>,
    multipart: Result<Multipart, MultipartRejection>,
) -> Result<Response, HttpError> {
    let multipart = multipart.map_err(|e| {
        ServiceError::UnsupportedMedia(format!(
            "expected multipart/form-data with parts rgb, depth, camera: {e}"
        ))
    })?;
    let request = read_parts(multipart).await?;
    let response = service.cut_poses(request).await?;
    let timing = server_timing(&response);
    let mut resp = Json(response).into_response();
    if let Some(t) = timing {
        resp.headers_mut().insert("server-timing", t);
    }
    Ok(resp)
}

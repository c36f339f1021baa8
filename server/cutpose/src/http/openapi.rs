//! The OpenAPI 3.1 document of the HTTP API, served at `GET /openapi.json`.
//!
//! It is derived (utoipa) from the handlers' `#[utoipa::path]` attributes and the types
//! the service (de)serialises: the request options, the camera, the response and its
//! targets, the error body, the KServe messages. Only the shapes the wire has and no Rust
//! type does (the multipart form, the model listing, the versioned KServe routes) are
//! described here.

use std::sync::OnceLock;

use axum::Json;
use cutpose_core::camera::CameraIntrinsics;
use utoipa::OpenApi;
use utoipa::openapi::path::{Parameter, ParameterIn};
use utoipa::openapi::{ObjectBuilder, Required, Type};

use super::{cut_poses, health, kserve, metrics, models};
use crate::service::RequestOptions;

/// The parts of `POST /v1/cut-poses` (`multipart/form-data`).
#[derive(utoipa::ToSchema)]
pub struct CutPoseForm {
    /// The colour image: PNG or JPEG, or raw 8-bit pixels laid out as `options.rgb_raw`
    /// says (`rgb8`, `bgr8`, `rgba8`, `bgra8`, `mono8`; `step × height` bytes). Required
    /// unless `cloud` is given.
    #[schema(value_type = Option<String>, format = Binary)]
    pub rgb: Vec<u8>,
    /// Aligned depth: a 16-bit greyscale PNG in units of `camera.depth_scale`, or raw
    /// little-endian u16/f32 laid out as `options.depth_raw` says. Needs `camera`.
    #[schema(value_type = Option<String>, format = Binary)]
    pub depth: Option<Vec<u8>>,
    /// The intrinsics, JSON.
    pub camera: Option<CameraIntrinsics>,
    /// Tomato-cloud only, instead of `rgb` + `depth` + `camera`: a point cloud, PLY (ascii,
    /// binary little or big endian; `x y z` and `red green blue`) or PCD v0.7 (ascii or
    /// binary; `x y z` and a packed `rgb` or `r g b`), camera frame, metres.
    #[schema(value_type = Option<String>, format = Binary)]
    pub cloud: Option<Vec<u8>>,
    /// Per-request options, JSON.
    pub options: Option<RequestOptions>,
}

/// `GET /v1/models`: what `cutpose models list` prints.
#[derive(utoipa::ToSchema)]
pub struct ModelListing {
    /// Every model: name, role, format, input size, classes, keypoints, graph I/O.
    #[schema(value_type = Vec<Object>)]
    pub models: Vec<serde_json::Value>,
    /// The pipelines the manifest configures, by name.
    #[schema(value_type = Option<Object>)]
    pub pipelines: Option<serde_json::Value>,
    /// The ONNX Runtime library in use.
    #[schema(value_type = Option<Object>)]
    pub ort: Option<serde_json::Value>,
}

#[derive(OpenApi)]
#[openapi(
    info(
        title = "cutpose",
        description = "Cut poses from RGB-D frames, model listing, health, metrics, and the KServe v2 \
                       (Open Inference Protocol) routes. See docs/api.md."
    ),
    paths(
        cut_poses::handler,
        models::list,
        health::live,
        health::ready,
        metrics::metrics,
        document,
        kserve::server_metadata,
        kserve::live,
        kserve::ready,
        kserve::model_metadata,
        kserve::model_ready,
        kserve::infer,
    )
)]
struct ApiDoc;

/// The model routes that also answer under `/versions/{version}`.
const VERSIONED: [&str; 3] = ["/v2/models/{name}", "/v2/models/{name}/ready", "/v2/models/{name}/infer"];

/// The document (built once).
pub fn openapi() -> &'static utoipa::openapi::OpenApi {
    static DOC: OnceLock<utoipa::openapi::OpenApi> = OnceLock::new();
    DOC.get_or_init(|| {
        let mut doc = ApiDoc::openapi();
        doc.info.version = env!("CARGO_PKG_VERSION").to_string();
        let version = Parameter::builder()
            .name("version")
            .parameter_in(ParameterIn::Path)
            .required(Required::True)
            .description(Some("The model version: only `1` exists."))
            .schema(Some(ObjectBuilder::new().schema_type(Type::String)))
            .build();
        for path in VERSIONED {
            let Some(mut item) = doc.paths.paths.get(path).cloned() else { continue };
            for op in [&mut item.get, &mut item.post].into_iter().flatten() {
                op.parameters.get_or_insert_with(Vec::new).push(version.clone().into());
                op.operation_id = op.operation_id.take().map(|id| format!("{id}_version"));
            }
            let versioned = path.replacen("{name}", "{name}/versions/{version}", 1);
            doc.paths.paths.insert(versioned, item);
        }
        doc
    })
}

/// `GET /openapi.json`: this document.
#[utoipa::path(get, path = "/openapi.json", operation_id = "openapi", tag = "meta",
    responses((status = 200, description = "The OpenAPI document of this API", content_type = "application/json")))]
pub async fn document() -> Json<&'static utoipa::openapi::OpenApi> {
    Json(openapi())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_route_is_in_the_document_with_its_error_answers() {
        let doc = serde_json::to_value(openapi()).expect("serialises");
        let paths = doc["paths"].as_object().expect("paths");
        for (route, _) in super::super::routes() {
            assert!(paths.contains_key(route), "{route} is not in the document");
        }
        assert_eq!(paths.len(), super::super::routes().len(), "the document has routes the router lacks");
        let post = &paths["/v1/cut-poses"]["post"];
        let form = &post["requestBody"]["content"]["multipart/form-data"]["schema"];
        assert!(form.is_object(), "{post}");
        for status in ["200", "400", "413", "415", "422", "429", "503"] {
            assert!(post["responses"][status].is_object(), "no {status} for /v1/cut-poses");
        }
        let versioned = &paths["/v2/models/{name}/versions/{version}/infer"]["post"];
        assert!(versioned["parameters"].as_array().is_some_and(|p| p.iter().any(|p| p["name"] == "version")));
        let schemas = doc["components"]["schemas"].as_object().expect("schemas");
        for s in [
            "CutPoseResponse",
            "Target",
            "CutPose",
            "RequestOptions",
            "RawRgb",
            "ErrorBody",
            "InferRequest",
            "CloudParams",
            "GivenTarget",
        ] {
            assert!(schemas.contains_key(s), "no schema {s}");
        }
    }
}

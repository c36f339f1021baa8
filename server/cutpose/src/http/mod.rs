//! The HTTP transport (axum): a thin adapter over [`Service`].
//!
//! # Layout
//! - [`cut_poses`] — `POST /v1/cut-poses` (multipart frame in, cut poses out).
//! - [`health`] — `/health/live`, `/health/ready`.
//! - [`models`] — `GET /v1/models`, `GET /metrics`.
//! - [`kserve`] — the KServe v2 / Open Inference Protocol under `/v2`.
//! - [`openapi`] — the OpenAPI document of all of it, `GET /openapi.json`.
//! - [`admit`] — the routes that run models are admitted before their body is read.
//! - [`listener`] — serving the router on a listener (timeouts, connection slots).

mod admit;
mod cut_poses;
mod health;
pub mod kserve;
pub mod listener;
mod metrics;
mod models;
pub mod openapi;

use std::time::Duration;

use axum::Router;
use axum::extract::{DefaultBodyLimit, MatchedPath, Request, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{MethodRouter, get, post};
use serde::Serialize;

use crate::error::ServiceError;
use crate::service::Service;

/// Every route the router serves, with its handler: the one list both the router and the
/// route label of the request metrics are made from.
fn routes() -> Vec<(&'static str, MethodRouter<Service>)> {
    vec![
        ("/v1/cut-poses", post(cut_poses::handler)),
        ("/v1/models", get(models::list)),
        ("/health/live", get(health::live)),
        ("/health/ready", get(health::ready)),
        ("/metrics", get(metrics::metrics)),
        ("/openapi.json", get(openapi::document)),
        ("/v2", get(kserve::server_metadata)),
        ("/v2/health/live", get(kserve::live)),
        ("/v2/health/ready", get(kserve::ready)),
        ("/v2/models/{name}", get(kserve::model_metadata)),
        ("/v2/models/{name}/versions/{version}", get(kserve::model_metadata)),
        ("/v2/models/{name}/ready", get(kserve::model_ready)),
        ("/v2/models/{name}/versions/{version}/ready", get(kserve::model_ready)),
        ("/v2/models/{name}/infer", post(kserve::infer)),
        ("/v2/models/{name}/versions/{version}/infer", post(kserve::infer)),
    ]
}

/// The routes that run models: admitted before their body is read ([`admit`]).
const RUNS_MODELS: [&str; 3] =
    ["/v1/cut-poses", "/v2/models/{name}/infer", "/v2/models/{name}/versions/{version}/infer"];

/// The `route` label values of the request metrics: every route, then `other` (no route
/// matched).
pub fn route_names() -> Vec<&'static str> {
    routes().into_iter().map(|(path, _)| path).chain(["other"]).collect()
}

/// HTTP settings.
#[derive(Debug, Clone)]
pub struct HttpConfig {
    /// Largest request body, bytes (413 above it).
    pub max_body_bytes: usize,
    /// Longest pause while a request body is read (408 after it).
    pub body_idle_timeout: Duration,
}

impl Default for HttpConfig {
    fn default() -> Self {
        Self { max_body_bytes: 32 * 1024 * 1024, body_idle_timeout: Duration::from_secs(10) }
    }
}

/// The HTTP status of each error kind (the one place this mapping lives).
pub fn status_of(e: &ServiceError) -> StatusCode {
    match e {
        ServiceError::Malformed(_) => StatusCode::BAD_REQUEST,
        ServiceError::TooLarge(_) => StatusCode::PAYLOAD_TOO_LARGE,
        ServiceError::UnsupportedMedia(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
        ServiceError::Invalid(_) => StatusCode::UNPROCESSABLE_ENTITY,
        ServiceError::NotFound(_) => StatusCode::NOT_FOUND,
        ServiceError::RequestTimeout(_) => StatusCode::REQUEST_TIMEOUT,
        ServiceError::Overloaded(_) => StatusCode::TOO_MANY_REQUESTS,
        ServiceError::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
        ServiceError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
    }
}

/// The body of every error answer.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct ErrorBody {
    /// What is wrong, for a person.
    pub error: String,
    /// The error kind, for a program ([`ServiceError::kind`]): `malformed_request`,
    /// `payload_too_large`, `unsupported_media_type`, `invalid_input`, `not_found`,
    /// `overloaded`, `unavailable` or `internal`.
    #[serde(rename = "type")]
    #[schema(example = "invalid_input")]
    pub kind: String,
}

/// A [`ServiceError`] as an HTTP response: `{"error": …, "type": …}`, `Retry-After` when
/// overloaded; internal details are logged, never sent.
pub struct HttpError(pub ServiceError);

impl From<ServiceError> for HttpError {
    fn from(e: ServiceError) -> Self {
        Self(e)
    }
}

impl IntoResponse for HttpError {
    fn into_response(self) -> Response {
        let status = status_of(&self.0);
        if let ServiceError::Internal(detail) = &self.0 {
            tracing::error!(%detail, "internal error");
        }
        let body = ErrorBody { error: self.0.to_string(), kind: self.0.kind().to_string() };
        let mut resp = (status, axum::Json(body)).into_response();
        if matches!(self.0, ServiceError::Overloaded(_) | ServiceError::Unavailable(_)) {
            resp.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from_static("1"));
        }
        resp
    }
}

async fn count_requests(State(service): State<Service>, req: Request, next: Next) -> Response {
    let route = req.extensions().get::<MatchedPath>().map(|p| p.as_str().to_string());
    let resp = next.run(req).await;
    // Every matched path is one of `routes()`, so each has a pre-registered series.
    let route = route.unwrap_or_else(|| "other".to_string());
    service.metrics().count(&route, resp.status().as_u16());
    resp
}

async fn fallback() -> HttpError {
    HttpError(ServiceError::NotFound("no such route".to_string()))
}

/// The router; tests call it with `oneshot`, `serve` binds it to a listener.
pub fn router(service: Service, config: &HttpConfig) -> Router {
    let admitted = middleware::from_fn_with_state(
        admit::AdmitState { service: service.clone(), body_idle_timeout: config.body_idle_timeout },
        admit::admit,
    );
    routes()
        .into_iter()
        .fold(Router::new(), |router, (path, handler)| {
            let handler = if RUNS_MODELS.contains(&path) { handler.layer(admitted.clone()) } else { handler };
            router.route(path, handler)
        })
        .fallback(fallback)
        .layer(middleware::from_fn_with_state(service.clone(), count_requests))
        .layer(DefaultBodyLimit::max(config.max_body_bytes))
        .with_state(service)
}

//! Model listing and Prometheus exposition.

use axum::Json;
use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;

use super::HttpError;
use crate::service::Service;

/// `GET /v1/models`: what `cutpose models list` prints, as JSON.
#[utoipa::path(get, path = "/v1/models", operation_id = "list_models", tag = "models", responses(
    (status = 200, description = "The models and pipelines of the repository", body = super::openapi::ModelListing),
    (status = 503, description = "Models still loading", body = super::ErrorBody, headers(("retry-after" = String)))))]
pub async fn list(State(service): State<Service>) -> Result<Json<serde_json::Value>, HttpError> {
    Ok(Json(service.catalog()?.listing.clone()))
}

/// `GET /metrics`: Prometheus text format.
#[utoipa::path(get, path = "/metrics", operation_id = "metrics", tag = "metrics", responses(
    (status = 200, description = "Prometheus text exposition format 0.0.4", body = String, content_type = "text/plain")))]
pub async fn metrics(State(service): State<Service>) -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], service.metrics().render())
}

//! Model listing and Prometheus exposition.

use axum::Json;
use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;

use super::HttpError;
use crate::service::Service;

/// `GET /v1/models`: what `cutpose models list` prints, as JSON.
pub async fn list(State(service): State<Service>) -> Result<Json<serde_json::Value>, HttpError> {
    Ok(Json(service.catalog()?.listing.clone()))
}

/// `GET /metrics`: Prometheus text format.
pub async fn metrics(State(service): State<Service>) -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], service.metrics().render())
}

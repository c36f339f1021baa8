//! Liveness and readiness.

use axum::extract::State;
use axum::http::StatusCode;
use axum::response::IntoResponse;

use crate::service::Service;

/// `GET /health/live`: the process answers.
#[utoipa::path(get, path = "/health/live", operation_id = "health_live", tag = "health",
    responses((status = 200, description = "The process answers", body = String, content_type = "text/plain", example = "live")))]
pub async fn live() -> impl IntoResponse {
    (StatusCode::OK, "live")
}

/// `GET /health/ready`: 200 once every model is loaded and warmed up, 503 before.
#[utoipa::path(get, path = "/health/ready", operation_id = "health_ready", tag = "health", responses(
    (status = 200, description = "Every model is loaded and warm", body = String, content_type = "text/plain", example = "ready"),
    (status = 503, description = "Still loading", body = String, content_type = "text/plain", example = "loading")))]
pub async fn ready(State(service): State<Service>) -> impl IntoResponse {
    if service.is_ready() { (StatusCode::OK, "ready") } else { (StatusCode::SERVICE_UNAVAILABLE, "loading") }
}

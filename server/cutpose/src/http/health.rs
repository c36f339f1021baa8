//! Liveness and readiness.

use axum::extract::State;
use axum::http::StatusCode;
use axum::response::IntoResponse;

use crate::service::Service;

/// `GET /health/live`: the process answers.
pub async fn live() -> impl IntoResponse {
    (StatusCode::OK, "live")
}

/// `GET /health/ready`: 200 once every model is loaded and warmed up, 503 before.
pub async fn ready(State(service): State<Service>) -> impl IntoResponse {
    if service.is_ready() { (StatusCode::OK, "ready") } else { (StatusCode::SERVICE_UNAVAILABLE, "loading") }
}

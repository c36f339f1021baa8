//! Model listing.

use axum::Json;
use axum::extract::State;

use super::HttpError;
use crate::service::Service;

/// `GET /v1/models`: what `cutpose models list` prints, as JSON.
#[utoipa::path(get, path = "/v1/models", operation_id = "list_models", tag = "models", responses(
    (status = 200, description = "The models and pipelines of the repository", body = super::openapi::ModelListing),
    (status = 503, description = "Models still loading", body = super::ErrorBody, headers(("retry-after" = String)))))]
pub async fn list(State(service): State<Service>) -> Result<Json<serde_json::Value>, HttpError> {
    Ok(Json(service.catalog()?.listing.clone()))
}

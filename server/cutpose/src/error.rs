//! The one transport-neutral error of the service, mapped once to HTTP (here) and once to
//! gRPC (in the gRPC adapter).

use cutpose_core::engine::EngineError;
use cutpose_core::pipeline::{PipelineError, ResolveError};

/// What went wrong with a request, by whose fault and how to answer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ServiceError {
    /// The request is malformed (not multipart, a part missing, JSON that doesn't parse,
    /// an image that doesn't decode).
    #[error("{0}")]
    Malformed(String),
    /// The body is over the configured limit.
    #[error("{0}")]
    TooLarge(String),
    /// A part's media type is not one we read.
    #[error("{0}")]
    UnsupportedMedia(String),
    /// Well-formed but invalid values (8-bit depth, sizes that differ, fx ≤ 0, NaN).
    #[error("{0}")]
    Invalid(String),
    /// No such model or pipeline.
    #[error("{0}")]
    NotFound(String),
    /// The client stopped sending its request body for too long.
    #[error("{0}")]
    RequestTimeout(String),
    /// Too many requests in flight: retry later.
    #[error("{0}")]
    Overloaded(String),
    /// Not ready yet, shutting down, or a deadline passed.
    #[error("{0}")]
    Unavailable(String),
    /// Our own fault. The message is logged; the client only sees a generic text.
    #[error("internal error")]
    Internal(String),
}

impl ServiceError {
    /// The `type` field of the JSON error body.
    pub fn kind(&self) -> &'static str {
        match self {
            ServiceError::Malformed(_) => "malformed_request",
            ServiceError::TooLarge(_) => "payload_too_large",
            ServiceError::UnsupportedMedia(_) => "unsupported_media_type",
            ServiceError::Invalid(_) => "invalid_input",
            ServiceError::NotFound(_) => "not_found",
            ServiceError::RequestTimeout(_) => "request_timeout",
            ServiceError::Overloaded(_) => "overloaded",
            ServiceError::Unavailable(_) => "unavailable",
            ServiceError::Internal(_) => "internal",
        }
    }
}

impl From<EngineError> for ServiceError {
    fn from(e: EngineError) -> Self {
        match e {
            EngineError::UnknownModel(m) => ServiceError::NotFound(format!("unknown model '{m}'")),
            EngineError::BadInput { .. } => ServiceError::Invalid(e.to_string()),
            EngineError::Overloaded(_) => ServiceError::Overloaded(e.to_string()),
            EngineError::ShuttingDown => ServiceError::Unavailable(e.to_string()),
            EngineError::Runtime { .. } => ServiceError::Internal(e.to_string()),
        }
    }
}

impl From<PipelineError> for ServiceError {
    fn from(e: PipelineError) -> Self {
        match e {
            PipelineError::Engine(e) => e.into(),
            PipelineError::BadFrame(m) => ServiceError::Invalid(m),
            PipelineError::Decode(_) | PipelineError::Models(_) | PipelineError::Internal(_) => {
                ServiceError::Internal(e.to_string())
            }
        }
    }
}

impl From<ResolveError> for ServiceError {
    fn from(e: ResolveError) -> Self {
        match e {
            ResolveError::NotConfigured(_) | ResolveError::UnknownModel { .. } => {
                ServiceError::NotFound(e.to_string())
            }
            ResolveError::WrongModel { .. }
            | ResolveError::Missing { .. }
            | ResolveError::UnusedSlot { .. }
            | ResolveError::KeypointRoles { .. } => ServiceError::Invalid(e.to_string()),
        }
    }
}

//! The gRPC transport (tonic): thin adapters over the one [`Service`], served with
//! `grpc.health.v1` and server reflection.
//!
//! # Layout
//! - [`pb`] — code generated from `proto/` (`cutpose.v1`, KServe `inference`).
//! - [`cutpose_v1`] — `cutpose.v1.CutPoseService`: unary, stream, model listing.
//! - [`stream`] — the per-stream task: frames in order, tracking, error results.
//! - [`convert`] — `cutpose.v1` messages to and from the service's types.
//! - [`codec`] — protobuf codec: a message that does not parse is `INVALID_ARGUMENT`.
//! - [`kserve`] — `inference.GRPCInferenceService` (KServe v2 / Open Inference Protocol).
//! - [`guard`] — busy connections and admission before the message is read.
//!
//! # Errors
//! [`ServiceError`] maps to a status once, here: `Malformed`, `UnsupportedMedia` and
//! `Invalid` → `INVALID_ARGUMENT`; `TooLarge` → `RESOURCE_EXHAUSTED` (what grpc-go and gRPC
//! C++ answer a message over the size limit with); `NotFound` → `NOT_FOUND`;
//! `RequestTimeout` → `DEADLINE_EXCEEDED`; `Overloaded` → `RESOURCE_EXHAUSTED`;
//! `Unavailable` → `UNAVAILABLE`; `Internal` → `INTERNAL` with the generic text "internal
//! error" (the detail is logged, never sent). A request that is not valid protobuf is
//! `INVALID_ARGUMENT` too ([`codec`]). Every error status carries the error kind (the HTTP
//! body's `type`) in the `cutpose-error-type` metadata, so a client can tell
//! `payload_too_large` from `overloaded`.
//!
//! # Health
//! `grpc.health.v1.Health` reports `NOT_SERVING` for the server (`""`) and each service
//! until [`Service::is_ready`] (every model loaded and warm), then `SERVING`;
//! [`watch_readiness`] flips it, and [`serve`] sets `NOT_SERVING` again on shutdown.

pub mod codec;
pub mod convert;
pub mod cutpose_v1;
pub mod guard;
pub mod kserve;
pub mod stream;

use std::future::Future;
use std::pin::pin;
use std::task::{Context, Waker};
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::sync::watch;
use tokio_stream::wrappers::ReceiverStream;
use tonic::metadata::MetadataValue;
use tonic::service::Routes;
use tonic::{Code, Status};
use tonic_health::ServingStatus;
use tonic_health::server::HealthReporter;

use crate::conn::{Acceptor, Connections, Guarded};
use crate::error::ServiceError;
use crate::service::Service;

/// Code generated from `proto/` by `build.rs`.
#[allow(missing_docs, clippy::all, clippy::pedantic)]
pub mod pb {
    /// `cutpose.v1`.
    pub mod cutpose {
        tonic::include_proto!("cutpose.v1");
    }
    /// `inference`: the KServe v2 gRPC protocol.
    pub mod inference {
        tonic::include_proto!("inference");
    }
}

/// The encoded descriptor set of `proto/` (with its imports), for reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/cutpose_descriptor.bin"));

/// Largest message decoded or encoded, bytes (tonic's default of 4 MiB is less than one
/// 1280×720 frame with raw float depth).
pub const MAX_MESSAGE_BYTES: usize = 32 * 1024 * 1024;

/// How often [`watch_readiness`] looks at the service.
pub const READINESS_POLL: Duration = Duration::from_millis(100);

/// The names whose health is reported: the whole server (`""`) and each service.
pub const HEALTH_NAMES: [&str; 3] = [
    "",
    pb::cutpose::cut_pose_service_server::SERVICE_NAME,
    pb::inference::grpc_inference_service_server::SERVICE_NAME,
];

/// Metadata key carrying the error kind of an error status.
pub const ERROR_TYPE_KEY: &str = "cutpose-error-type";

impl From<ServiceError> for Status {
    fn from(e: ServiceError) -> Self {
        let code = match &e {
            ServiceError::Malformed(_) | ServiceError::UnsupportedMedia(_) | ServiceError::Invalid(_) => {
                Code::InvalidArgument
            }
            ServiceError::TooLarge(_) | ServiceError::Overloaded(_) => Code::ResourceExhausted,
            ServiceError::NotFound(_) => Code::NotFound,
            ServiceError::RequestTimeout(_) => Code::DeadlineExceeded,
            ServiceError::Unavailable(_) => Code::Unavailable,
            ServiceError::Internal(detail) => {
                tracing::error!(%detail, "internal error");
                Code::Internal
            }
        };
        // Internal's Display is the generic text.
        let mut status = Status::new(code, e.to_string());
        status.metadata_mut().insert(ERROR_TYPE_KEY, MetadataValue::from_static(e.kind()));
        status
    }
}

/// tonic's words for a message over [`MAX_MESSAGE_BYTES`] (it answers `OUT_OF_RANGE`).
fn is_oversize(code: Code, message: &str) -> bool {
    code == Code::OutOfRange
        && (message.contains("message length too large") || message.contains("too%20large"))
}

/// The status a client gets for a message tonic refused as too large: `RESOURCE_EXHAUSTED`
/// (what grpc-go and gRPC C++ answer, and what docs/api.md promises) with the error kind, in
/// place of tonic's `OUT_OF_RANGE`. Any other status is returned as it is.
pub fn oversize_as_exhausted(status: Status) -> Status {
    if is_oversize(status.code(), status.message()) {
        ServiceError::TooLarge(format!(
            "message over the {MAX_MESSAGE_BYTES}-byte limit: {}",
            status.message()
        ))
        .into()
    } else {
        status
    }
}

/// [`oversize_as_exhausted`] for unary calls, whose decode errors tonic answers before any
/// handler runs, as a trailers-only response (the status in the headers).
fn oversize_response<B>(mut resp: axum::http::Response<B>) -> axum::http::Response<B> {
    let headers = resp.headers();
    let code = headers
        .get("grpc-status")
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<i32>().ok())
        .map(Code::from_i32);
    let message = headers.get("grpc-message").and_then(|v| v.to_str().ok()).unwrap_or_default();
    if code.is_some_and(|c| is_oversize(c, message)) {
        let h = resp.headers_mut();
        h.insert("grpc-status", axum::http::HeaderValue::from(Code::ResourceExhausted as i32));
        h.insert(ERROR_TYPE_KEY, axum::http::HeaderValue::from_static("payload_too_large"));
    }
    resp
}

/// Sets a status on a reporter nobody else holds yet, without a runtime: its lock is free,
/// so the future completes on its first poll.
fn set_status_now(reporter: &HealthReporter, name: &str, status: ServingStatus) {
    let fut = pin!(reporter.set_service_status(name, status));
    if fut.poll(&mut Context::from_waker(Waker::noop())).is_pending() {
        tracing::warn!(service = name, "health status not set at start");
    }
}

/// Every gRPC service over `service`: `cutpose.v1.CutPoseService`,
/// `inference.GRPCInferenceService`, `grpc.health.v1.Health` (reporting `NOT_SERVING`
/// until something flips it, see [`watch_readiness`]) and reflection (v1 and v1alpha).
/// Returns the health reporter with the routes. Streams end (`UNAVAILABLE`) once `closing`
/// turns true; one whose sender is dropped without sending never closes them.
pub fn routes_and_health(service: Service, closing: watch::Receiver<bool>) -> (Routes, HealthReporter) {
    let (reporter, health) = tonic_health::server::health_reporter();
    for name in HEALTH_NAMES {
        set_status_now(&reporter, name, ServingStatus::NotServing);
    }
    let mut builder = Routes::builder();
    builder
        .add_service(
            pb::cutpose::cut_pose_service_server::CutPoseServiceServer::new(cutpose_v1::CutPoseApi::new(
                service.clone(),
                closing,
            ))
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES),
        )
        .add_service(
            pb::inference::grpc_inference_service_server::GrpcInferenceServiceServer::new(
                kserve::InferenceApi::new(service),
            )
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES),
        )
        .add_service(health);
    let reflection = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    // A descriptor set that does not parse is a build fault; serve without reflection then.
    match reflection().build_v1() {
        Ok(r) => {
            builder.add_service(r);
        }
        Err(e) => tracing::error!(error = %e, "gRPC reflection (v1) disabled"),
    }
    match reflection().build_v1alpha() {
        Ok(r) => {
            builder.add_service(r);
        }
        Err(e) => tracing::error!(error = %e, "gRPC reflection (v1alpha) disabled"),
    }
    (builder.routes(), reporter)
}

/// [`routes_and_health`] with streams that the server never ends, and [`watch_readiness`]
/// spawned on the current tokio runtime (outside one, health stays `NOT_SERVING`). For
/// embedding the services in another server; [`serve`] also ends streams at shutdown.
pub fn routes(service: Service) -> Routes {
    let (_never, closing) = watch::channel(false);
    let (routes, reporter) = routes_and_health(service.clone(), closing);
    match tokio::runtime::Handle::try_current() {
        Ok(handle) => {
            handle.spawn(watch_readiness(reporter, service));
        }
        Err(_) => tracing::warn!("no tokio runtime: gRPC health stays NOT_SERVING"),
    }
    routes
}

/// Looks at the service every [`READINESS_POLL`] and, once it is ready, reports every name
/// of [`HEALTH_NAMES`] `SERVING` and returns.
pub async fn watch_readiness(reporter: HealthReporter, service: Service) {
    let mut tick = tokio::time::interval(READINESS_POLL);
    while !service.is_ready() {
        tick.tick().await;
    }
    for name in HEALTH_NAMES {
        reporter.set_service_status(name, ServingStatus::Serving).await;
    }
}

/// How the gRPC listener treats connections.
#[derive(Clone)]
pub struct GrpcListen {
    /// The slots shared with the HTTP listener (a connection with a call or stream open is
    /// never evicted).
    pub connections: Connections,
    /// A connection that sends nothing for this long after it opens is closed (the HTTP/2
    /// handshake has no timeout of its own).
    pub handshake_timeout: Duration,
    /// Interval of HTTP/2 keep-alive pings; a peer that does not answer one within it is
    /// dropped.
    pub keepalive: Duration,
}

impl Default for GrpcListen {
    fn default() -> Self {
        Self {
            connections: Connections::new(1024),
            handshake_timeout: Duration::from_secs(10),
            keepalive: Duration::from_secs(30),
        }
    }
}

/// Serves every gRPC service on `listener` until `shutdown` resolves, then reports
/// `NOT_SERVING`, stops accepting, ends open streams with `UNAVAILABLE` (after their frame
/// in progress) and lets the calls in flight finish. [`serve_with`] with the default limits.
pub async fn serve(
    listener: TcpListener,
    service: Service,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), tonic::transport::Error> {
    serve_with(listener, service, GrpcListen::default(), shutdown).await
}

/// Accepts on `listener` (with back-off, see [`Acceptor`]) for as long as the receiver of
/// the returned stream lives.
fn incoming(
    listener: TcpListener,
    listen: GrpcListen,
) -> ReceiverStream<Result<Guarded<tokio::net::TcpStream>, std::io::Error>> {
    let (tx, rx) = tokio::sync::mpsc::channel(1);
    let mut acceptor = Acceptor::new(listener, "grpc");
    tokio::spawn(async move {
        loop {
            let stream = tokio::select! {
                () = tx.closed() => break,
                stream = acceptor.accept() => stream,
            };
            let Some(slot) = listen.connections.open(true) else {
                tracing::debug!("connection cap reached with every connection busy: refused");
                continue;
            };
            let io = Guarded::new(stream, slot, Some(listen.handshake_timeout));
            if tx.send(Ok(io)).await.is_err() {
                break;
            }
        }
    });
    ReceiverStream::new(rx)
}

/// [`serve`] with the connection limits and timeouts of `listen`.
pub async fn serve_with(
    listener: TcpListener,
    service: Service,
    listen: GrpcListen,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), tonic::transport::Error> {
    let (close_streams, closing) = watch::channel(false);
    let (routes, reporter) = routes_and_health(service.clone(), closing);
    let watcher = tokio::spawn(watch_readiness(reporter.clone(), service.clone())).abort_handle();
    let stop_watching = watcher.clone();
    let shutdown = async move {
        shutdown.await;
        stop_watching.abort();
        let _ = close_streams.send(true);
        for name in HEALTH_NAMES {
            reporter.set_service_status(name, ServingStatus::NotServing).await;
        }
    };
    let keepalive = listen.keepalive;
    let result = tonic::transport::Server::builder()
        .http2_keepalive_interval(Some(keepalive))
        .http2_keepalive_timeout(Some(keepalive))
        .layer(tower::util::MapResponseLayer::new(oversize_response))
        .layer(guard::GuardLayer::new(service))
        .add_routes(routes)
        .serve_with_incoming_shutdown(incoming(listener, listen), shutdown)
        .await;
    watcher.abort();
    result
}

//! A tower layer in front of every gRPC service that
//! - marks the connection busy while a call (a stream included) is open, so that only idle
//!   connections are evicted at the connection cap (see [`crate::conn`]);
//! - admits the unary calls that run models before their message is read (over the limit:
//!   `RESOURCE_EXHAUSTED` at once), as HTTP does, so messages in memory are bounded by
//!   `max_in_flight`. Streams take a place per frame instead.

use std::pin::Pin;
use std::task::{Context, Poll};

use bytes::Bytes;
use http_body::{Frame, SizeHint};
use tonic::body::Body;
use tonic::codegen::http::{Request, Response};
use tower::{Layer, Service as TowerService};

use crate::admission;
use crate::conn::{Busy, BusyCounter};
use crate::service::Service;

/// The calls admitted before their message is read.
const ADMITTED_PATHS: [&str; 2] =
    ["/cutpose.v1.CutPoseService/DetectCutPoses", "/inference.GRPCInferenceService/ModelInfer"];

/// The layer.
#[derive(Clone)]
pub struct GuardLayer {
    service: Service,
}

impl GuardLayer {
    /// Admits through `service`.
    pub fn new(service: Service) -> Self {
        Self { service }
    }
}

impl<S> Layer<S> for GuardLayer {
    type Service = Guard<S>;

    fn layer(&self, inner: S) -> Self::Service {
        Guard { inner, service: self.service.clone() }
    }
}

/// The layer's service.
#[derive(Clone)]
pub struct Guard<S> {
    inner: S,
    service: Service,
}

type BoxFuture<T> = Pin<Box<dyn std::future::Future<Output = T> + Send>>;

impl<S, B> TowerService<Request<Body>> for Guard<S>
where
    S: TowerService<Request<Body>, Response = Response<B>> + Clone + Send + 'static,
    S::Future: Send + 'static,
    S::Error: Send + 'static,
    B: http_body::Body<Data = Bytes> + Send + Unpin + 'static,
    B::Error: Into<tonic::codegen::StdError>,
{
    type Response = Response<Body>;
    type Error = S::Error;
    type Future = BoxFuture<Result<Self::Response, Self::Error>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: Request<Body>) -> Self::Future {
        let busy = req.extensions().get::<BusyCounter>().map(BusyCounter::enter);
        let admission = if ADMITTED_PATHS.contains(&req.uri().path()) {
            match self.service.admit() {
                Ok(a) => Some(a),
                Err(e) => return Box::pin(async move { Ok(tonic::Status::from(e).into_http()) }),
            }
        } else {
            None
        };
        // The clone that was made ready is the one to call.
        let clone = self.inner.clone();
        let mut inner = std::mem::replace(&mut self.inner, clone);
        Box::pin(async move {
            let call = inner.call(req);
            let response = match admission {
                Some(a) => admission::scope(a, call).await?,
                None => call.await?,
            };
            Ok(response.map(|body| Body::new(BusyBody { inner: body, _busy: busy })))
        })
    }
}

/// A response body that keeps its connection marked busy until it ends.
struct BusyBody<B> {
    inner: B,
    _busy: Option<Busy>,
}

impl<B: http_body::Body + Unpin> http_body::Body for BusyBody<B> {
    type Data = B::Data;
    type Error = B::Error;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Self::Data>, Self::Error>>> {
        Pin::new(&mut self.inner).poll_frame(cx)
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
}

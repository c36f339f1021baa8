//! Admission before the body: the routes that run models take their place among the
//! requests in flight before a byte of the body is read (over the limit: 429 with
//! `Retry-After` at once), and a body that makes no progress for `body_idle_timeout` is
//! dropped with 408.

use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::task::{Context, Poll};
use std::time::Duration;

use axum::body::{Body, Bytes};
use axum::extract::{Request, State};
use axum::http::{HeaderValue, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use http_body::{Frame, SizeHint};
use tokio::time::{Instant, Sleep};

use super::HttpError;
use crate::admission;
use crate::error::ServiceError;
use crate::service::Service;

/// What the admission layer needs.
#[derive(Clone)]
pub struct AdmitState {
    /// The service whose places are taken.
    pub service: Service,
    /// Longest pause between two pieces of a request body.
    pub body_idle_timeout: Duration,
}

/// The layer: admit, then run the handler with a body that times out when it stalls.
pub async fn admit(State(state): State<AdmitState>, req: Request, next: Next) -> Response {
    let admission = match state.service.admit() {
        Ok(a) => a,
        Err(e) => return close_after(HttpError(e).into_response()),
    };
    let stalled = Arc::new(AtomicBool::new(false));
    let timeout = state.body_idle_timeout;
    let req = req.map(|body| Body::new(StallGuard::new(body, timeout, stalled.clone())));
    let resp = admission::scope(admission, next.run(req)).await;
    if stalled.load(Ordering::Acquire) {
        let e = ServiceError::RequestTimeout(format!(
            "the request body made no progress for {:.1} s",
            timeout.as_secs_f64()
        ));
        return close_after(HttpError(e).into_response());
    }
    resp
}

/// The body was not read (or not all of it): the connection cannot carry another request.
fn close_after(mut resp: Response) -> Response {
    resp.headers_mut().insert(header::CONNECTION, HeaderValue::from_static("close"));
    resp
}

/// The error a stalled body ends with.
#[derive(Debug, thiserror::Error)]
#[error("request body stalled")]
struct Stalled;

/// A request body that fails when no frame arrives within `idle` of the previous one.
struct StallGuard {
    inner: Body,
    idle: Duration,
    timer: Pin<Box<Sleep>>,
    stalled: Arc<AtomicBool>,
}

impl StallGuard {
    fn new(inner: Body, idle: Duration, stalled: Arc<AtomicBool>) -> Self {
        Self { inner, idle, timer: Box::pin(tokio::time::sleep(idle)), stalled }
    }
}

impl http_body::Body for StallGuard {
    type Data = Bytes;
    type Error = axum::Error;

    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Self::Data>, Self::Error>>> {
        let this = self.get_mut();
        match Pin::new(&mut this.inner).poll_frame(cx) {
            Poll::Ready(frame) => {
                let next = Instant::now() + this.idle;
                this.timer.as_mut().reset(next);
                Poll::Ready(frame)
            }
            Poll::Pending if this.timer.as_mut().poll(cx).is_ready() => {
                this.stalled.store(true, Ordering::Release);
                Poll::Ready(Some(Err(axum::Error::new(Stalled))))
            }
            Poll::Pending => Poll::Pending,
        }
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
}

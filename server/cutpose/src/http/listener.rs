//! Serving the router on the HTTP listener with hyper-util directly (`axum::serve` has no
//! header-read timeout and no per-connection control): every connection gets a slot in
//! [`Connections`], a header-read timeout that also bounds keep-alive idleness, and a
//! graceful shutdown when `shutdown` resolves.

use std::future::Future;
use std::time::Duration;

use axum::Router;
use axum::extract::Request;
use hyper::body::Incoming;
use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
use hyper_util::server::conn::auto;
use tokio::sync::watch;
use tokio_util::task::TaskTracker;
use tower::ServiceExt;

use crate::conn::{Acceptor, Connections, Guarded};

/// Serves `router` until `shutdown` resolves, then stops accepting, lets each connection
/// finish its request in progress and returns once all are closed (a connection still open
/// when [`Connections::close_all`] is called is closed then).
///
/// `header_read_timeout` bounds how long a connection may take to send a request's head,
/// counted from when the connection opens or its previous response was sent, so it is the
/// keep-alive idle timeout too (hyper restarts the timer when a connection goes idle).
pub async fn serve(
    mut acceptor: Acceptor,
    connections: Connections,
    router: Router,
    header_read_timeout: Duration,
    shutdown: impl Future<Output = ()> + Send + 'static,
) {
    let mut builder = auto::Builder::new(TokioExecutor::new());
    builder.http1().timer(TokioTimer::new()).header_read_timeout(header_read_timeout);
    builder.http2().timer(TokioTimer::new()).keep_alive_interval(Some(Duration::from_secs(30)));
    let (stop_tx, stop_rx) = watch::channel(false);
    let tracker = TaskTracker::new();
    let mut shutdown = std::pin::pin!(shutdown);
    loop {
        let stream = tokio::select! {
            () = &mut shutdown => break,
            stream = acceptor.accept() => stream,
        };
        let Some(slot) = connections.open(true) else {
            tracing::debug!("connection cap reached with every connection busy: refused");
            continue;
        };
        let io = Guarded::new(stream, slot, None);
        tracker.spawn(serve_connection(builder.clone(), io, router.clone(), stop_rx.clone()));
    }
    drop(acceptor);
    let _ = stop_tx.send(true);
    tracker.close();
    tracker.wait().await;
}

async fn serve_connection(
    builder: auto::Builder<TokioExecutor>,
    io: Guarded<tokio::net::TcpStream>,
    router: Router,
    mut stop: watch::Receiver<bool>,
) {
    let busy = io.slot().busy_counter();
    let service = hyper::service::service_fn(move |req: Request<Incoming>| {
        let guard = busy.enter();
        let call = router.clone().oneshot(req.map(axum::body::Body::new));
        async move {
            let response = call.await;
            drop(guard);
            response
        }
    });
    let conn = builder.serve_connection_with_upgrades(TokioIo::new(io), service);
    let mut conn = std::pin::pin!(conn);
    let result = tokio::select! {
        r = conn.as_mut() => r,
        () = async { let _ = stop.wait_for(|s| *s).await; } => {
            conn.as_mut().graceful_shutdown();
            conn.await
        }
    };
    if let Err(e) = result {
        tracing::debug!(error = %e, "HTTP connection ended with an error");
    }
}

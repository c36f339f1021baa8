//! What the fuzz targets share: the protocol tests' service over a fake engine (the tomato
//! models `det` and `kp` and the three-datatype `double` model), reused from
//! `server/cutpose/tests/protocols/common.rs` rather than copied, and one runtime to send
//! requests through the real axum router with.

use std::sync::OnceLock;

use axum::body::Body;
use axum::http::{Request, StatusCode};
use cutpose::error::ServiceError;
use cutpose::http::{HttpConfig, router};

/// The protocol tests' fixtures.
#[path = "../../server/cutpose/tests/protocols/common.rs"]
#[allow(dead_code, clippy::all)]
pub mod common;

/// The boundary of every fuzzed multipart body (the one `common::multipart` writes, so the
/// seeds it builds and the target agree).
pub const BOUNDARY: &str = "XcutposeBoundaryX";

fn runtime() -> &'static tokio::runtime::Runtime {
    static RT: OnceLock<tokio::runtime::Runtime> = OnceLock::new();
    RT.get_or_init(|| {
        tokio::runtime::Builder::new_current_thread().enable_all().build().expect("a tokio runtime")
    })
}

fn app() -> &'static axum::Router {
    static APP: OnceLock<axum::Router> = OnceLock::new();
    APP.get_or_init(|| router(common::service(), &HttpConfig::default()))
}

/// Sends `req` through the router over the fake engine; returns the status and body.
pub fn send(req: Request<Body>) -> (StatusCode, Vec<u8>) {
    runtime().block_on(async {
        let a = common::send(app(), req).await;
        (a.status, a.body)
    })
}

/// The one oracle of the HTTP targets: whatever the client sent, the answer is not a 5xx
/// (503 only for an overloaded or still-loading server, which the fixture never is), and
/// an error answer is the documented JSON body.
pub fn check_answer(what: &str, status: StatusCode, body: &[u8]) {
    assert!(
        !status.is_server_error(),
        "{what}: {status} for a client's request: {}",
        String::from_utf8_lossy(body)
    );
    if !status.is_success() {
        let v: serde_json::Value = serde_json::from_slice(body).expect("error bodies are JSON");
        assert!(v["error"].is_string() && v["type"].is_string(), "{what}: error body {v}");
    }
}

/// The oracle of the function-level targets: a client's bytes are refused with a client
/// error kind, never `Internal` (a 500).
pub fn check_error(what: &str, e: &ServiceError) {
    assert!(!matches!(e, ServiceError::Internal(_)), "{what}: internal error for client input: {e}");
}

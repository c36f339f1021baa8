//! KServe v2 over HTTP through the router (`oneshot`): metadata, JSON and binary tensors,
//! the error answers, and a good request after each of them.

use axum::body::Body;
use axum::http::{Request, StatusCode};
use cutpose::http::{HttpConfig, router};
use serde_json::{Value, json};

use super::common::{HttpAnswer, empty_service, send, service};

fn get(path: &str) -> Request<Body> {
    Request::get(path).body(Body::empty()).expect("request")
}

fn post_json(path: &str, body: &Value) -> Request<Body> {
    Request::post(path)
        .header("content-type", "application/json")
        .body(Body::from(body.to_string()))
        .expect("request")
}

/// A request with the binary tensor data extension.
fn post_binary(path: &str, header: &Value, binary: &[u8]) -> Request<Body> {
    let mut body = header.to_string().into_bytes();
    let n = body.len();
    body.extend_from_slice(binary);
    Request::post(path)
        .header("content-type", "application/octet-stream")
        .header("inference-header-content-length", n.to_string())
        .body(Body::from(body))
        .expect("request")
}

fn double_request() -> Value {
    json!({
        "id": "req-7",
        "inputs": [
            {"name": "x", "shape": [2, 3], "datatype": "FP32", "data": [[1, 2, 3], [4.5, 5, -6]]},
            {"name": "k", "shape": [1], "datatype": "INT32", "data": [2]}
        ]
    })
}

async fn good_infer(app: &axum::Router) -> HttpAnswer {
    let a = send(app, post_json("/v2/models/double/infer", &double_request())).await;
    assert_eq!(a.status, StatusCode::OK, "{}", a.json);
    a
}

#[tokio::test]
async fn server_and_model_metadata_follow_the_protocol() {
    let app = router(service(), &HttpConfig::default());
    let a = send(&app, get("/v2")).await;
    assert_eq!(a.status, StatusCode::OK);
    assert_eq!(a.json["name"], "cutpose");
    assert!(a.json["version"].is_string());
    assert!(a.json["extensions"].as_array().is_some_and(|e| e.contains(&json!("binary_tensor_data"))));

    for path in [
        "/v2/health/live",
        "/v2/health/ready",
        "/v2/models/double/ready",
        "/v2/models/double/versions/1/ready",
    ] {
        assert_eq!(send(&app, get(path)).await.status, StatusCode::OK, "{path}");
    }
    let want = json!({
        "name": "double",
        "versions": ["1"],
        "platform": "onnxruntime_onnx",
        "inputs": [
            {"name": "x", "datatype": "FP32", "shape": [-1, 3]},
            {"name": "k", "datatype": "INT32", "shape": [1]}
        ],
        "outputs": [
            {"name": "y", "datatype": "FP32", "shape": [-1, 3]},
            {"name": "argmax", "datatype": "INT64", "shape": [-1]}
        ]
    });
    for path in ["/v2/models/double", "/v2/models/double/versions/1"] {
        let a = send(&app, get(path)).await;
        assert_eq!((a.status, &a.json), (StatusCode::OK, &want), "{path}");
    }
    let det = send(&app, get("/v2/models/det")).await;
    assert_eq!(
        det.json["inputs"][0],
        json!({"name": "images", "datatype": "FP32", "shape": [-1, 3, 320, 320]})
    );

    for path in ["/v2/models/nope", "/v2/models/nope/ready", "/v2/models/double/versions/2"] {
        let a = send(&app, get(path)).await;
        assert_eq!(a.status, StatusCode::NOT_FOUND, "{path}");
        assert!(a.json["error"].is_string(), "{path}: {}", a.json);
    }
}

#[tokio::test]
async fn readiness_is_503_until_the_models_are_installed() {
    let app = router(empty_service(), &HttpConfig::default());
    assert_eq!(send(&app, get("/v2/health/live")).await.status, StatusCode::OK);
    assert_eq!(send(&app, get("/v2/health/ready")).await.status, StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(send(&app, get("/v2/models/double/ready")).await.status, StatusCode::SERVICE_UNAVAILABLE);
    let a = send(&app, post_json("/v2/models/double/infer", &double_request())).await;
    assert_eq!(a.status, StatusCode::SERVICE_UNAVAILABLE);
    assert!(a.json["error"].is_string());
}

#[tokio::test]
async fn json_inference_returns_the_models_outputs() {
    let app = router(service(), &HttpConfig::default());
    let a = good_infer(&app).await;
    assert_eq!(a.headers["content-type"], "application/json");
    assert!(a.headers.get("inference-header-content-length").is_none());
    assert_eq!(
        a.json,
        json!({
            "model_name": "double",
            "model_version": "1",
            "id": "req-7",
            "outputs": [
                {"name": "y", "datatype": "FP32", "shape": [2, 3], "data": [3.0, 5.0, 7.0, 10.0, 11.0, -11.0]},
                {"name": "argmax", "datatype": "INT64", "shape": [2], "data": [2, 1]}
            ]
        })
    );
    // An outputs list picks and orders; the versioned path answers the same.
    let mut req = double_request();
    req["outputs"] = json!([{"name": "argmax"}]);
    let a = send(&app, post_json("/v2/models/double/versions/1/infer", &req)).await;
    assert_eq!(a.status, StatusCode::OK, "{}", a.json);
    assert_eq!(
        a.json["outputs"],
        json!([{"name": "argmax", "datatype": "INT64", "shape": [2], "data": [2, 1]}])
    );
}

fn f32_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// Splits a binary answer into its JSON header and binary tail.
fn split(a: &HttpAnswer) -> (Value, &[u8]) {
    let n: usize =
        a.headers["inference-header-content-length"].to_str().expect("ascii").parse().expect("count");
    (serde_json::from_slice(&a.body[..n]).expect("json header"), &a.body[n..])
}

#[tokio::test]
async fn binary_tensor_data_round_trips() {
    let app = router(service(), &HttpConfig::default());
    // The fake detector through KServe: a 1×3×320×320 image in binary, output0 back in binary.
    let image = vec![0.5f32; 3 * 320 * 320];
    let header = json!({
        "inputs": [{"name": "images", "shape": [1, 3, 320, 320], "datatype": "FP32",
                    "parameters": {"binary_data_size": image.len() * 4}}],
        "outputs": [{"name": "output0", "parameters": {"binary_data": true}}]
    });
    let a = send(&app, post_binary("/v2/models/det/infer", &header, &f32_bytes(&image))).await;
    assert_eq!(a.status, StatusCode::OK, "{}", String::from_utf8_lossy(&a.body));
    assert_eq!(a.headers["content-type"], "application/octet-stream");
    let (json, tail) = split(&a);
    let out = &json["outputs"][0];
    assert_eq!(
        (&out["name"], &out["datatype"], &out["shape"]),
        (&json!("output0"), &json!("FP32"), &json!([1, 5, 4]))
    );
    assert_eq!(out["parameters"]["binary_data_size"], 80);
    assert!(out.get("data").is_none());
    let values: Vec<f32> =
        tail.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    assert_eq!(values.len(), 20);
    // Channel-major [1, 5, 4]: column 0 holds the box (cx, cy, w, h, score).
    let column0: Vec<f32> = (0..5).map(|c| values[c * 4]).collect();
    assert_eq!(column0, vec![160.0, 150.0, 60.0, 120.0, 0.9]);

    // tritonclient's default with no outputs listed: binary_data_output for every output,
    // binary and JSON inputs mixed.
    let header = json!({
        "parameters": {"binary_data_output": true},
        "inputs": [
            {"name": "x", "shape": [1, 3], "datatype": "FP32", "parameters": {"binary_data_size": 12}},
            {"name": "k", "shape": [1], "datatype": "INT32", "data": [3]}
        ]
    });
    let a = send(&app, post_binary("/v2/models/double/infer", &header, &f32_bytes(&[1.0, -1.0, 0.0]))).await;
    assert_eq!(a.status, StatusCode::OK, "{}", String::from_utf8_lossy(&a.body));
    let (json, tail) = split(&a);
    assert_eq!(json["outputs"][0]["parameters"]["binary_data_size"], 12);
    assert_eq!(json["outputs"][1]["parameters"]["binary_data_size"], 8);
    assert_eq!(&tail[..12], f32_bytes(&[4.0, -2.0, 1.0]).as_slice());
    assert_eq!(&tail[12..], 0i64.to_le_bytes().as_slice());
}

#[tokio::test]
async fn bad_requests_get_400_or_404_with_an_error_body_and_the_server_goes_on() {
    let app = router(service(), &HttpConfig::default());
    let with = |f: &dyn Fn(&mut Value)| {
        let mut v = double_request();
        f(&mut v);
        v
    };
    let cases: Vec<(&str, Request<Body>, StatusCode, &str)> = vec![
        (
            "bad datatype",
            post_json("/v2/models/double/infer", &with(&|v| v["inputs"][0]["datatype"] = json!("FP16"))),
            StatusCode::BAD_REQUEST,
            "FP16",
        ),
        (
            "wrong element count",
            post_json("/v2/models/double/infer", &with(&|v| v["inputs"][0]["shape"] = json!([2, 2]))),
            StatusCode::BAD_REQUEST,
            "needs 4 elements",
        ),
        (
            "not a number",
            post_json("/v2/models/double/infer", &with(&|v| v["inputs"][1]["data"] = json!(["two"]))),
            StatusCode::BAD_REQUEST,
            "not such a number",
        ),
        (
            "fractional int",
            post_json("/v2/models/double/infer", &with(&|v| v["inputs"][1]["data"] = json!([2.5]))),
            StatusCode::BAD_REQUEST,
            "INT32",
        ),
        (
            "unknown input",
            post_json("/v2/models/double/infer", &with(&|v| v["inputs"][1]["name"] = json!("q"))),
            StatusCode::BAD_REQUEST,
            "no input 'q'",
        ),
        (
            "missing input",
            post_json(
                "/v2/models/double/infer",
                &with(&|v| {
                    v["inputs"].as_array_mut().map(|a| a.pop());
                }),
            ),
            StatusCode::BAD_REQUEST,
            "needs input 'k'",
        ),
        (
            "datatype unlike the graph's",
            post_json("/v2/models/double/infer", &with(&|v| v["inputs"][1]["datatype"] = json!("INT64"))),
            StatusCode::BAD_REQUEST,
            "is INT32, got INT64",
        ),
        (
            "unknown output",
            post_json("/v2/models/double/infer", &with(&|v| v["outputs"] = json!([{"name": "z"}]))),
            StatusCode::BAD_REQUEST,
            "no output 'z'",
        ),
        (
            "negative dimension",
            post_json("/v2/models/double/infer", &with(&|v| v["inputs"][0]["shape"] = json!([-2, 3]))),
            StatusCode::BAD_REQUEST,
            "negative",
        ),
        (
            "unknown model",
            post_json("/v2/models/nope/infer", &double_request()),
            StatusCode::NOT_FOUND,
            "nope",
        ),
        (
            "unknown version",
            post_json("/v2/models/double/versions/3/infer", &double_request()),
            StatusCode::NOT_FOUND,
            "version",
        ),
        (
            "not json",
            Request::post("/v2/models/double/infer").body(Body::from("{inputs")).expect("request"),
            StatusCode::BAD_REQUEST,
            "JSON",
        ),
        (
            "binary size over the body",
            post_binary(
                "/v2/models/double/infer",
                &with(
                    &|v| v["inputs"][0] = json!({"name": "x", "shape": [2, 3], "datatype": "FP32", "parameters": {"binary_data_size": 24}}),
                ),
                &[0; 8],
            ),
            StatusCode::BAD_REQUEST,
            "only 8 remain",
        ),
        (
            "binary size unlike the shape",
            post_binary(
                "/v2/models/double/infer",
                &with(
                    &|v| v["inputs"][0] = json!({"name": "x", "shape": [2, 3], "datatype": "FP32", "parameters": {"binary_data_size": 8}}),
                ),
                &[0; 8],
            ),
            StatusCode::BAD_REQUEST,
            "needs 24 bytes",
        ),
        (
            "header length over the body",
            Request::post("/v2/models/double/infer")
                .header("inference-header-content-length", "100000")
                .body(Body::from(double_request().to_string()))
                .expect("request"),
            StatusCode::BAD_REQUEST,
            "inference-header-content-length",
        ),
        (
            "graph shape refused",
            post_json(
                "/v2/models/double/infer",
                &with(&|v| {
                    v["inputs"][0] =
                        json!({"name": "x", "shape": [3, 2], "datatype": "FP32", "data": [1, 2, 3, 4, 5, 6]});
                }),
            ),
            StatusCode::UNPROCESSABLE_ENTITY,
            "the graph takes -1x3",
        ),
    ];
    for (name, req, want, needle) in cases {
        let a = send(&app, req).await;
        assert_eq!(a.status, want, "{name}: {}", a.json);
        let msg = a.json["error"].as_str().unwrap_or_default();
        assert!(msg.contains(needle), "{name}: '{msg}' should mention '{needle}'");
        good_infer(&app).await;
    }
}

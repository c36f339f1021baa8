//! `POST /v1/cut-poses` through the real router: the bytes are the multipart body (boundary
//! [`cutpose_fuzz::BOUNDARY`]), so the multipart reader, part names, the options and camera
//! JSON, PNG/JPEG/raw depth decoding and the tomato pipeline over the fake engine all see
//! them. Never a panic, never a 5xx.
#![no_main]

use axum::body::Body;
use axum::http::Request;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|body: &[u8]| {
    let req = Request::post("/v1/cut-poses")
        .header("content-type", format!("multipart/form-data; boundary={}", cutpose_fuzz::BOUNDARY))
        .body(Body::from(body.to_vec()))
        .expect("request");
    let (status, answer) = cutpose_fuzz::send(req);
    cutpose_fuzz::check_answer("/v1/cut-poses", status, &answer);
});

//! `POST /v2/models/{name}/infer` through the real router: the first byte picks the model
//! (`double`, `det`, an unknown one) and whether `Inference-Header-Content-Length` is sent,
//! the next two its value; the rest is the body (JSON tensors, then binary tensor data).
//! Never a panic, never a 5xx.
#![no_main]

use axum::body::Body;
use axum::http::Request;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((head, body)) = data.split_first_chunk::<3>() else { return };
    let model = ["double", "det", "nope"][usize::from(head[0] % 3)];
    let mut req = Request::post(format!("/v2/models/{model}/infer")).header("content-type", "application/json");
    if head[0] & 0x80 != 0 {
        let n = u16::from_le_bytes([head[1], head[2]]);
        req = req.header(cutpose::http::kserve::HEADER_LENGTH, n.to_string());
    }
    let req = req.body(Body::from(body.to_vec())).expect("request");
    let (status, answer) = cutpose_fuzz::send(req);
    cutpose_fuzz::check_answer("kserve infer", status, &answer);
});

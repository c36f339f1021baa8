//! `cutpose.v1` request messages: the bytes are a `StreamFrame` (whose field 1 is the
//! unary call's `FrameRequest`), converted as the gRPC transport converts them and, when
//! that succeeds, processed by the service over the fake engine (decoding included). A
//! message never makes a panic or an internal error.
#![no_main]

use cutpose::grpc::convert::{frame_request, tracker_config};
use cutpose::grpc::pb::cutpose as pb;
use cutpose::service::process_frame;
use cutpose_core::testing::{FakeEngine, planted_detector, planted_simcc};
use libfuzzer_sys::fuzz_target;
use prost::Message;

fuzz_target!(|data: &[u8]| {
    let Ok(msg) = pb::StreamFrame::decode(data) else { return };
    if let Err(e) = tracker_config(msg.tracker) {
        cutpose_fuzz::check_error("tracker config", &e);
    }
    let request = match frame_request(msg.frame.unwrap_or_default()) {
        Ok(r) => r,
        Err(e) => return cutpose_fuzz::check_error("frame request", &e),
    };
    let engine = FakeEngine::new().with_model("det", planted_detector).with_model("kp", planted_simcc);
    let catalog = cutpose_fuzz::common::catalog();
    if let Err(e) = process_frame(&engine, &catalog, request) {
        cutpose_fuzz::check_error("frame", &e);
    }
});

//! The `camera` and `options` JSON parts: parsed by the functions the service uses. A
//! client's bytes never make a panic or an internal error; accepted intrinsics are finite,
//! with positive focal lengths and depth scale.
#![no_main]

use cutpose::input::parse_camera;
use cutpose::service::RequestOptions;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    match parse_camera(data) {
        Ok(c) => {
            let values = [c.fx, c.fy, c.cx, c.cy, c.depth_scale];
            assert!(values.iter().all(|v| v.is_finite()), "accepted camera {c:?}");
            assert!(c.fx > 0.0 && c.fy > 0.0 && c.depth_scale > 0.0, "accepted camera {c:?}");
        }
        Err(e) => cutpose_fuzz::check_error("camera", &e),
    }
    if let Err(e) = RequestOptions::parse(data) {
        cutpose_fuzz::check_error("options", &e);
    }
});

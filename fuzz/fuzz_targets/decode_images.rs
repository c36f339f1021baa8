//! The image parts as the service decodes them: the first byte picks colour (PNG/JPEG),
//! 16-bit PNG depth, or raw u16/f32 depth with a width and height from the next 16 bytes
//! (little-endian u64s, as large as a client may write them). A client's bytes never make
//! a panic or an internal error, and decoded depth is finite or unknown (NaN), never
//! negative or infinite (a pixel is a positive finite depth or unknown).
#![no_main]

use cutpose::input::{RawDepth, RawDepthType, decode_depth, decode_rgb};
use cutpose_core::depth::DepthImage;
use libfuzzer_sys::fuzz_target;

fn check_depth(d: &DepthImage) {
    let (w, h) = (d.width() as i64, d.height() as i64);
    for v in 0..h {
        for u in 0..w {
            if let Some(z) = d.get(u, v) {
                assert!(z.is_finite() && z > 0.0, "depth at ({u}, {v}) is {z}");
            }
        }
    }
}

fn raw(dtype: RawDepthType, data: &[u8]) {
    let Some((head, bytes)) = data.split_first_chunk::<16>() else { return };
    let dim = |b: &[u8]| usize::try_from(u64::from_le_bytes(b.try_into().unwrap_or([0; 8]))).unwrap_or(usize::MAX);
    let raw = RawDepth { dtype, width: dim(&head[..8]), height: dim(&head[8..]) };
    match decode_depth(bytes, Some(raw), 0.001) {
        Ok(d) => check_depth(&d),
        Err(e) => cutpose_fuzz::check_error("raw depth", &e),
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else { return };
    match mode % 4 {
        0 => {
            if let Err(e) = decode_rgb(rest) {
                cutpose_fuzz::check_error("rgb", &e);
            }
        }
        1 => match decode_depth(rest, None, 0.001) {
            Ok(d) => check_depth(&d),
            Err(e) => cutpose_fuzz::check_error("depth png", &e),
        },
        2 => raw(RawDepthType::U16, rest),
        _ => raw(RawDepthType::F32, rest),
    }
});

//! Test support shared by every suite that talks to cutpose the way a client does (the
//! router tests, the protocol tests, the end-to-end tests through the real binary, the
//! request benchmark), so that each builds requests the same way.

use std::io::Cursor;

use image::{DynamicImage, ImageFormat};

/// The boundary of every multipart body built here.
pub const BOUNDARY: &str = "cutposeTestBoundary7";

/// A `multipart/form-data` body with one part per `(name, bytes)`, in order (a name may
/// repeat), and its `content-type` header value.
pub fn multipart_body(parts: &[(&str, &[u8])]) -> (String, Vec<u8>) {
    let mut body = Vec::new();
    for (name, bytes) in parts {
        body.extend_from_slice(
            format!(
                "--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"{name}\"; filename=\"{name}\"\r\nContent-Type: application/octet-stream\r\n\r\n"
            )
            .as_bytes(),
        );
        body.extend_from_slice(bytes);
        body.extend_from_slice(b"\r\n");
    }
    body.extend_from_slice(format!("--{BOUNDARY}--\r\n").as_bytes());
    (format!("multipart/form-data; boundary={BOUNDARY}"), body)
}

/// PNG bytes of an image.
///
/// # Panics
/// If the encoder fails, which for an in-memory buffer means a broken image crate: test
/// support may panic where a server must not.
pub fn png(img: &DynamicImage) -> Vec<u8> {
    let mut out = Vec::new();
    img.write_to(&mut Cursor::new(&mut out), ImageFormat::Png).expect("PNG encodes in memory");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parts_come_out_in_order_with_the_boundary() {
        let (ct, body) = multipart_body(&[("rgb", b"AB"), ("rgb", b"C")]);
        assert_eq!(ct, format!("multipart/form-data; boundary={BOUNDARY}"));
        let text = String::from_utf8(body).expect("utf-8");
        assert_eq!(text.matches("; name=\"rgb\"").count(), 2);
        assert!(text.find("AB").expect("first") < text.find("\r\nC\r\n").expect("second"));
        assert!(text.ends_with(&format!("--{BOUNDARY}--\r\n")));
    }

    #[test]
    fn png_round_trips() {
        let img = DynamicImage::ImageLuma16(image::ImageBuffer::from_pixel(3, 2, image::Luma([513u16])));
        let back = image::load_from_memory(&png(&img)).expect("decodes");
        assert_eq!(back, img);
    }
}

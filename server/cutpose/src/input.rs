//! Frames from the wire: colour and depth images, intrinsics and per-request options,
//! each checked with an error that says what is wrong.

use std::io::Cursor;

use cutpose_core::camera::CameraIntrinsics;
use cutpose_core::depth::DepthImage;
use cutpose_core::frame::Frame;
use image::{DynamicImage, ImageFormat, ImageReader, Limits, RgbImage};
use serde::Deserialize;

use crate::error::ServiceError;

/// Largest image side accepted, pixels (decompression bombs are refused before decoding).
pub const MAX_IMAGE_SIDE: u32 = 8192;

fn limits() -> Limits {
    let mut l = Limits::default();
    l.max_image_width = Some(MAX_IMAGE_SIDE);
    l.max_image_height = Some(MAX_IMAGE_SIDE);
    l.max_alloc = Some(512 * 1024 * 1024);
    l
}

/// An image reader over an in-memory part.
type Reader<'a> = ImageReader<Cursor<&'a [u8]>>;

fn reader<'a>(part: &str, bytes: &'a [u8]) -> Result<(Reader<'a>, ImageFormat), ServiceError> {
    if bytes.is_empty() {
        return Err(ServiceError::Malformed(format!("part '{part}' is empty")));
    }
    let mut r = ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| ServiceError::Malformed(format!("part '{part}': {e}")))?;
    let format = r
        .format()
        .ok_or_else(|| ServiceError::UnsupportedMedia(format!("part '{part}' is neither PNG nor JPEG")))?;
    r.limits(limits());
    Ok((r, format))
}

fn decode(part: &str, r: Reader<'_>, format: ImageFormat) -> Result<DynamicImage, ServiceError> {
    r.decode().map_err(|e| match e {
        image::ImageError::Limits(_) => {
            ServiceError::TooLarge(format!("part '{part}' is larger than {MAX_IMAGE_SIDE} pixels on a side"))
        }
        other => ServiceError::Malformed(format!("part '{part}': truncated or corrupt {format:?}: {other}")),
    })
}

/// The colour image: PNG or JPEG, converted to 8-bit RGB.
pub fn decode_rgb(bytes: &[u8]) -> Result<RgbImage, ServiceError> {
    let (r, format) = reader("rgb", bytes)?;
    if !matches!(format, ImageFormat::Png | ImageFormat::Jpeg) {
        return Err(ServiceError::UnsupportedMedia(format!("part 'rgb' is {format:?}; send PNG or JPEG")));
    }
    let img = decode("rgb", r, format)?;
    if img.width() == 0 || img.height() == 0 {
        return Err(ServiceError::Invalid("part 'rgb' has zero size".to_string()));
    }
    Ok(img.into_rgb8())
}

/// How a raw (undecoded) colour part is laid out: rows of `step` bytes, `height` rows,
/// pixels of the encoding's channels, 8 bits each (ROS `sensor_msgs/Image` encodings).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RawRgb {
    /// Channel order of each pixel.
    pub encoding: RawRgbEncoding,
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Bytes per row, at least `width × channels` (rows may be padded); default exactly
    /// `width × channels`. The part holds `step × height` bytes.
    #[serde(default)]
    pub step: Option<usize>,
}

/// Pixel layout of raw colour, 8 bits per channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum RawRgbEncoding {
    /// Red, green, blue.
    Rgb8,
    /// Blue, green, red (OpenCV's order).
    Bgr8,
    /// Red, green, blue, alpha (alpha ignored).
    Rgba8,
    /// Blue, green, red, alpha (alpha ignored).
    Bgra8,
    /// Grey, copied to the three channels.
    Mono8,
}

impl RawRgbEncoding {
    /// Bytes per pixel.
    pub fn channels(self) -> usize {
        match self {
            Self::Rgb8 | Self::Bgr8 => 3,
            Self::Rgba8 | Self::Bgra8 => 4,
            Self::Mono8 => 1,
        }
    }

    /// The `[r, g, b]` of one pixel's bytes.
    fn rgb(self, p: &[u8]) -> [u8; 3] {
        match self {
            Self::Rgb8 | Self::Rgba8 => [p[0], p[1], p[2]],
            Self::Bgr8 | Self::Bgra8 => [p[2], p[1], p[0]],
            Self::Mono8 => [p[0]; 3],
        }
    }
}

impl RawRgb {
    /// Row length in bytes and the part's size, checked: every product is the client's
    /// and may overflow; a step shorter than a row of pixels is refused.
    pub fn layout(&self) -> Result<(usize, usize), ServiceError> {
        let bad = |m: String| Err(ServiceError::Invalid(format!("options.rgb_raw: {m}")));
        if self.width == 0 || self.height == 0 {
            return bad(format!("size {}x{} is empty", self.width, self.height));
        }
        let side = MAX_IMAGE_SIDE as usize;
        if self.width > side || self.height > side {
            return Err(ServiceError::TooLarge(format!(
                "part 'rgb' is {}x{}, larger than {MAX_IMAGE_SIDE} pixels on a side",
                self.width, self.height
            )));
        }
        let Some(row) = self.width.checked_mul(self.encoding.channels()) else {
            return bad(format!("width {} is too large", self.width));
        };
        let step = self.step.unwrap_or(row);
        if step < row {
            return bad(format!(
                "step {step} is shorter than a row of {} {:?} pixels ({row} bytes)",
                self.width, self.encoding
            ));
        }
        match step.checked_mul(self.height) {
            Some(total) => Ok((step, total)),
            None => bad(format!("step {step} × height {} overflows", self.height)),
        }
    }
}

/// The colour image from raw bytes laid out as `raw` says, converted to 8-bit RGB.
pub fn decode_rgb_raw(bytes: &[u8], raw: RawRgb) -> Result<RgbImage, ServiceError> {
    let (step, total) = raw.layout()?;
    if bytes.len() != total {
        return Err(ServiceError::Invalid(format!(
            "raw rgb {}x{} {:?} with step {step} needs {total} bytes, got {}",
            raw.width,
            raw.height,
            raw.encoding,
            bytes.len()
        )));
    }
    let ch = raw.encoding.channels();
    let row = raw.width * ch;
    let mut out = Vec::with_capacity(raw.width * raw.height * 3);
    for line in bytes.chunks_exact(step) {
        for p in line[..row].chunks_exact(ch) {
            out.extend_from_slice(&raw.encoding.rgb(p));
        }
    }
    let (w, h) = (u32::try_from(raw.width), u32::try_from(raw.height));
    match (w, h) {
        (Ok(w), Ok(h)) => RgbImage::from_raw(w, h, out)
            .ok_or_else(|| ServiceError::Internal("raw rgb size mismatch".to_string())),
        _ => Err(ServiceError::TooLarge("part 'rgb' is too large".to_string())),
    }
}

/// The colour image: raw bytes when `raw` says how they are laid out, else PNG or JPEG.
pub fn decode_rgb_as(bytes: &[u8], raw: Option<RawRgb>) -> Result<RgbImage, ServiceError> {
    match raw {
        Some(raw) => decode_rgb_raw(bytes, raw),
        None => decode_rgb(bytes),
    }
}

/// How a raw (non-PNG) depth part is laid out.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RawDepth {
    /// `u16` (units of `depth_scale`) or `f32` (metres), little-endian.
    pub dtype: RawDepthType,
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
}

/// Element type of raw depth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum RawDepthType {
    /// Little-endian u16 in units of `depth_scale`.
    U16,
    /// Little-endian f32 metres.
    F32,
}

/// The depth image: a 16-bit grey PNG (units of `depth_scale`), or raw little-endian
/// u16/f32 described by `raw`. 8-bit depth is refused: it has lost the data.
pub fn decode_depth(
    bytes: &[u8],
    raw: Option<RawDepth>,
    depth_scale: f64,
) -> Result<DepthImage, ServiceError> {
    if let Some(raw) = raw {
        let n = raw.width.checked_mul(raw.height).filter(|n| *n > 0).ok_or_else(|| {
            ServiceError::Invalid(format!("raw depth size {}x{} is empty", raw.width, raw.height))
        })?;
        let elem: usize = match raw.dtype {
            RawDepthType::U16 => 2,
            RawDepthType::F32 => 4,
        };
        // The sizes are the client's: a product that overflows is a size no body can match.
        let needed = n.checked_mul(elem);
        if needed != Some(bytes.len()) {
            return Err(ServiceError::Invalid(format!(
                "raw depth {}x{} {:?} needs {} bytes, got {}",
                raw.width,
                raw.height,
                raw.dtype,
                needed.map_or_else(|| "more than 2^64".to_string(), |b| b.to_string()),
                bytes.len()
            )));
        }
        let depth = match raw.dtype {
            RawDepthType::U16 => {
                let v: Vec<u16> = bytes.chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]])).collect();
                DepthImage::from_u16(raw.width, raw.height, &v, depth_scale)
            }
            RawDepthType::F32 => {
                let v = bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
                DepthImage::from_metres(raw.width, raw.height, v)
            }
        };
        return depth.ok_or_else(|| ServiceError::Internal("raw depth size mismatch".to_string()));
    }
    let (r, format) = reader("depth", bytes)?;
    if format != ImageFormat::Png {
        return Err(ServiceError::UnsupportedMedia(format!(
            "part 'depth' is {format:?}; send a 16-bit PNG, or raw u16/f32 with options.depth_raw"
        )));
    }
    let img = decode("depth", r, format)?;
    let (w, h) = (img.width() as usize, img.height() as usize);
    if w == 0 || h == 0 {
        return Err(ServiceError::Invalid("part 'depth' has zero size".to_string()));
    }
    match img {
        DynamicImage::ImageLuma16(g) => DepthImage::from_u16(w, h, g.as_raw(), depth_scale)
            .ok_or_else(|| ServiceError::Internal("depth size mismatch".to_string())),
        DynamicImage::ImageLuma8(_) | DynamicImage::ImageLumaA8(_) => Err(ServiceError::Invalid(
            "depth PNG is 8-bit: depth needs 16 bits per pixel (an 8-bit copy has destroyed it)".to_string(),
        )),
        other => {
            Err(ServiceError::Invalid(format!("depth PNG must be 16-bit greyscale, got {:?}", other.color())))
        }
    }
}

/// Parses a JSON part. Python's `json.dumps` writes `NaN` and `Infinity`, which JSON does
/// not have: those (and numbers too large for f64) are reported as non-finite values (422),
/// other syntax errors as malformed (400).
pub fn parse_json_part(part: &str, bytes: &[u8]) -> Result<serde_json::Value, ServiceError> {
    serde_json::from_slice(bytes).map_err(|e| {
        let text = String::from_utf8_lossy(bytes);
        if e.to_string().contains("number out of range") || text.contains("NaN") || text.contains("Infinity")
        {
            ServiceError::Invalid(format!(
                "part '{part}' holds a non-finite number (NaN, Infinity or out of range)"
            ))
        } else {
            ServiceError::Malformed(format!("part '{part}' is not JSON: {e}"))
        }
    })
}

/// Parses and validates the `camera` part.
pub fn parse_camera(bytes: &[u8]) -> Result<CameraIntrinsics, ServiceError> {
    let v = parse_json_part("camera", bytes)?;
    if !v.is_object() {
        return Err(ServiceError::Invalid(
            "part 'camera' must be a JSON object {\"fx\", \"fy\", \"cx\", \"cy\", \"depth_scale\"}"
                .to_string(),
        ));
    }
    let camera: CameraIntrinsics = serde_json::from_value(v).map_err(|e| {
        ServiceError::Invalid(format!(
            "part 'camera' needs numbers fx, fy, cx, cy (and optional depth_scale): {e}"
        ))
    })?;
    check_camera(camera)
}

/// Validates intrinsics however they arrived (finite values, positive focal lengths and
/// depth scale).
pub fn check_camera(camera: CameraIntrinsics) -> Result<CameraIntrinsics, ServiceError> {
    camera.validate().map_err(|e| ServiceError::Invalid(e.to_string()))?;
    Ok(camera)
}

/// The frame of the decoded parts: depth needs the `camera` part (400), and
/// [`Frame::new`]'s checks (depth aligned to colour, valid intrinsics) answer 422.
pub fn frame(
    rgb: RgbImage,
    depth: Option<DepthImage>,
    camera: Option<CameraIntrinsics>,
) -> Result<Frame, ServiceError> {
    if depth.is_some() && camera.is_none() {
        return Err(ServiceError::Malformed("part 'camera' is required with 'depth'".to_string()));
    }
    Frame::new(rgb, depth, camera).map_err(|e| ServiceError::Invalid(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw(encoding: RawRgbEncoding, width: usize, height: usize, step: Option<usize>) -> RawRgb {
        RawRgb { encoding, width, height, step }
    }

    #[test]
    fn raw_rgb_in_every_encoding_equals_its_pixels() {
        // 2×2: red, green / blue, grey(9); each encoding of the same pixels, rows padded.
        let px = [[255u8, 0, 0], [0, 255, 0], [0, 0, 255], [9, 9, 9]];
        let want: Vec<u8> = px.iter().flatten().copied().collect();
        for enc in [RawRgbEncoding::Rgb8, RawRgbEncoding::Bgr8, RawRgbEncoding::Rgba8, RawRgbEncoding::Bgra8]
        {
            let mut bytes = Vec::new();
            for row in px.chunks(2) {
                for p in row {
                    match enc {
                        RawRgbEncoding::Rgb8 => bytes.extend_from_slice(p),
                        RawRgbEncoding::Bgr8 => bytes.extend_from_slice(&[p[2], p[1], p[0]]),
                        RawRgbEncoding::Rgba8 => bytes.extend_from_slice(&[p[0], p[1], p[2], 7]),
                        _ => bytes.extend_from_slice(&[p[2], p[1], p[0], 7]),
                    }
                }
                bytes.extend_from_slice(&[0xEE; 3]); // row padding
            }
            let step = 2 * enc.channels() + 3;
            let img = decode_rgb_raw(&bytes, raw(enc, 2, 2, Some(step))).expect("decodes");
            assert_eq!(img.as_raw(), &want, "{enc:?}");
        }
        let mono = decode_rgb_raw(&[1, 2, 3, 4], raw(RawRgbEncoding::Mono8, 2, 2, None)).expect("mono");
        assert_eq!(mono.get_pixel(1, 1).0, [4, 4, 4]);
    }

    #[test]
    fn raw_rgb_sizes_are_checked() {
        let enc = RawRgbEncoding::Rgb8;
        let err = |r: RawRgb, n: usize| decode_rgb_raw(&vec![0; n], r).expect_err("refused");
        assert!(
            matches!(err(raw(enc, 2, 2, None), 11), ServiceError::Invalid(m) if m.contains("needs 12 bytes"))
        );
        assert!(
            matches!(err(raw(enc, 2, 2, Some(5)), 10), ServiceError::Invalid(m) if m.contains("shorter"))
        );
        assert!(matches!(err(raw(enc, 0, 2, None), 0), ServiceError::Invalid(m) if m.contains("empty")));
        assert!(matches!(err(raw(enc, 9000, 1, None), 27000), ServiceError::TooLarge(_)));
        assert!(matches!(
            err(raw(enc, 8, 8, Some(usize::MAX / 2)), 1),
            ServiceError::Invalid(m) if m.contains("overflows")
        ));
    }

    fn png(img: DynamicImage) -> Vec<u8> {
        let mut out = Vec::new();
        img.write_to(&mut Cursor::new(&mut out), ImageFormat::Png).expect("encodes");
        out
    }

    #[test]
    fn sixteen_bit_depth_is_scaled_and_eight_bit_refused() {
        let d16 = image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(3, 2, image::Luma([500u16]));
        let depth = decode_depth(&png(DynamicImage::ImageLuma16(d16)), None, 0.001).expect("decodes");
        assert_eq!(depth.get(1, 1), Some(0.5));
        let d8 = image::GrayImage::from_pixel(3, 2, image::Luma([5u8]));
        let err = decode_depth(&png(DynamicImage::ImageLuma8(d8)), None, 0.001).expect_err("refused");
        assert!(matches!(err, ServiceError::Invalid(m) if m.contains("8-bit")));
    }

    #[test]
    fn raw_depth_needs_the_exact_byte_count() {
        let raw = RawDepth { dtype: RawDepthType::F32, width: 2, height: 1 };
        let bytes: Vec<u8> = [0.5f32, 1.25].iter().flat_map(|v| v.to_le_bytes()).collect();
        assert_eq!(decode_depth(&bytes, Some(raw), 0.001).expect("decodes").get(1, 0), Some(1.25));
        assert!(matches!(decode_depth(&bytes[..7], Some(raw), 0.001), Err(ServiceError::Invalid(_))));
    }

    #[test]
    fn truncated_and_empty_images_are_malformed() {
        let ok = png(DynamicImage::ImageRgb8(RgbImage::new(4, 4)));
        assert!(decode_rgb(&ok).is_ok());
        assert!(matches!(decode_rgb(&ok[..ok.len() / 2]), Err(ServiceError::Malformed(_))));
        assert!(matches!(decode_rgb(&[]), Err(ServiceError::Malformed(_))));
        assert!(matches!(decode_rgb(b"hello world, not an image"), Err(ServiceError::UnsupportedMedia(_))));
    }

    #[test]
    fn camera_is_validated() {
        assert!(parse_camera(br#"{"fx": 600, "fy": 600, "cx": 320, "cy": 240}"#).is_ok());
        assert!(matches!(
            parse_camera(br#"{"fx": 0, "fy": 600, "cx": 320, "cy": 240}"#),
            Err(ServiceError::Invalid(_))
        ));
        assert!(matches!(
            parse_camera(br#"{"fx": 600, "fy": 600, "cx": 320}"#),
            Err(ServiceError::Invalid(_))
        ));
        assert!(matches!(parse_camera(b"{nope"), Err(ServiceError::Malformed(_))));
        // JSON has no NaN literal; a huge number overflows to infinity and is refused.
        assert!(matches!(
            parse_camera(br#"{"fx": 1e999, "fy": 600, "cx": 320, "cy": 240}"#),
            Err(ServiceError::Invalid(_))
        ));
        assert!(matches!(
            parse_camera(br#"{"fx": NaN, "fy": 600, "cx": 320, "cy": 240}"#),
            Err(ServiceError::Invalid(_))
        ));
    }

    #[test]
    fn mismatched_sizes_are_invalid() {
        let d = DepthImage::from_metres(2, 2, vec![0.5; 4]).expect("size");
        let cam = CameraIntrinsics { fx: 1.0, fy: 1.0, cx: 0.0, cy: 0.0, depth_scale: 0.001 };
        assert!(matches!(frame(RgbImage::new(3, 2), Some(d), Some(cam)), Err(ServiceError::Invalid(_))));
    }
}

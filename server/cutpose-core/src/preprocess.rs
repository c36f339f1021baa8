//! Image → model input tensors: the Ultralytics letterbox, the mmdeploy keep-ratio resize
//! and the RTMPose top-down crop, each fused with channel order and normalisation into one
//! pass that writes the CHW float tensor directly.
//!
//! Hand-written rather than `image::imageops::resize` + a normalisation pass: fusing
//! resize, padding and normalisation avoids two intermediate images per model input, and
//! the sampling positions have to follow OpenCV's conventions exactly (half-pixel centres
//! for `resize`, integer pixel positions for `warpAffine`) so boxes map back to the same
//! pixels as in the reference implementations.

use image::RgbImage;

use crate::formats::Preprocessing;

/// Python's `round()` (half to even), which Ultralytics' letterbox arithmetic relies on.
pub fn round_half_even(x: f64) -> f64 {
    let r = x.round();
    if (x - x.trunc()).abs() == 0.5 { 2.0 * (x / 2.0).round() } else { r }
}

/// How an image was placed into a model input: `input = image · ratio + pad`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    /// Scale from image pixels to input pixels.
    pub ratio: f64,
    /// Left padding, input pixels.
    pub pad_x: f64,
    /// Top padding, input pixels.
    pub pad_y: f64,
    /// Size of the resized image inside the input, `(w, h)` pixels.
    pub resized: (usize, usize),
}

impl Placement {
    /// Ultralytics `LetterBox(auto=False, scaleup=True, center=True)` for an image of
    /// `(w, h)` into an input of `(in_w, in_h)`: `r = min(H/h, W/w)`,
    /// `new = (round(w·r), round(h·r))`, `top = round(dh/2 − 0.1)` (Python rounding).
    pub fn letterbox(w: usize, h: usize, in_w: usize, in_h: usize) -> Self {
        let ratio = (in_h as f64 / h as f64).min(in_w as f64 / w as f64);
        let new_w = round_half_even(w as f64 * ratio) as usize;
        let new_h = round_half_even(h as f64 * ratio) as usize;
        let dw = (in_w as f64 - new_w as f64) / 2.0;
        let dh = (in_h as f64 - new_h as f64) / 2.0;
        Self {
            ratio,
            pad_x: round_half_even(dw - 0.1),
            pad_y: round_half_even(dh - 0.1),
            resized: (new_w.min(in_w), new_h.min(in_h)),
        }
    }

    /// mmdet `Resize(keep_ratio=True)` + `Pad` bottom-right (RTMDet via mmdeploy):
    /// `s = min(H/h, W/w)`, new size `int(w·s + 0.5)`, no offset.
    pub fn keep_ratio_bottom_right(w: usize, h: usize, in_w: usize, in_h: usize) -> Self {
        let ratio = (in_h as f64 / h as f64).min(in_w as f64 / w as f64);
        let new_w = ((w as f64 * ratio + 0.5) as usize).min(in_w);
        let new_h = ((h as f64 * ratio + 0.5) as usize).min(in_h);
        Self { ratio, pad_x: 0.0, pad_y: 0.0, resized: (new_w, new_h) }
    }

    /// Image pixel → input pixel.
    pub fn to_input(&self, x: f64, y: f64) -> (f64, f64) {
        (x * self.ratio + self.pad_x, y * self.ratio + self.pad_y)
    }

    /// Input pixel → image pixel (Ultralytics `scale_boxes`: subtract the pad, divide by r).
    pub fn to_image(&self, x: f64, y: f64) -> (f64, f64) {
        ((x - self.pad_x) / self.ratio, (y - self.pad_y) / self.ratio)
    }
}

/// Normalisation constants resolved for the per-pixel loop: `out = pixel · mul[c] + add[c]`
/// in input channel order, with the source channel index of each output channel.
#[derive(Debug, Clone, Copy)]
struct Norm {
    mul: [f32; 3],
    add: [f32; 3],
    src_channel: [usize; 3],
}

impl Norm {
    fn new(p: Preprocessing) -> Self {
        let (mean, std) = p.mean_std();
        let mut mul = [0.0; 3];
        let mut add = [0.0; 3];
        for c in 0..3 {
            mul[c] = 1.0 / std[c];
            add[c] = -mean[c] / std[c];
        }
        Self { mul, add, src_channel: if p.bgr() { [2, 1, 0] } else { [0, 1, 2] } }
    }
}

/// Bilinear sample of channel-interleaved RGB at `(x, y)` with OpenCV's border rule
/// (coordinates clamped into the image: `BORDER_REPLICATE` as `resize` uses).
#[inline]
fn sample_clamped(img: &RgbImage, x: f32, y: f32) -> [f32; 3] {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let raw = img.as_raw();
    let x = x.clamp(0.0, (w - 1) as f32);
    let y = y.clamp(0.0, (h - 1) as f32);
    let (x0, y0) = (x as usize, y as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let mut out = [0.0; 3];
    for (c, o) in out.iter_mut().enumerate() {
        let p00 = f32::from(raw[(y0 * w + x0) * 3 + c]);
        let p01 = f32::from(raw[(y0 * w + x1) * 3 + c]);
        let p10 = f32::from(raw[(y1 * w + x0) * 3 + c]);
        let p11 = f32::from(raw[(y1 * w + x1) * 3 + c]);
        let top = p00 + (p01 - p00) * fx;
        let bottom = p10 + (p11 - p10) * fx;
        *o = top + (bottom - top) * fy;
    }
    out
}

/// Writes `img` placed by `placement` into `out` (CHW, `3·in_h·in_w` floats), padding with
/// `pad_value` (0–255 units, before normalisation) and normalising by `prep`.
///
/// Resizing follows OpenCV `INTER_LINEAR`: source = `(dst + 0.5)/ratio − 0.5`.
pub fn place_into(
    img: &RgbImage,
    placement: &Placement,
    in_w: usize,
    in_h: usize,
    pad_value: f32,
    prep: Preprocessing,
    out: &mut [f32],
) {
    debug_assert_eq!(out.len(), 3 * in_w * in_h);
    let norm = Norm::new(prep);
    let plane = in_w * in_h;
    let (x0, y0) = (placement.pad_x as usize, placement.pad_y as usize);
    let (rw, rh) = placement.resized;
    // Exact source scale as OpenCV computes it (src/dst sizes), not 1/ratio.
    let sx = img.width() as f32 / rw.max(1) as f32;
    let sy = img.height() as f32 / rh.max(1) as f32;
    let padded: [f32; 3] = std::array::from_fn(|c| pad_value * norm.mul[c] + norm.add[c]);
    for y in 0..in_h {
        let inside_y = y >= y0 && y < y0 + rh;
        let src_y = ((y as f32 - y0 as f32) + 0.5) * sy - 0.5;
        for x in 0..in_w {
            let i = y * in_w + x;
            if inside_y && x >= x0 && x < x0 + rw {
                let src_x = ((x as f32 - x0 as f32) + 0.5) * sx - 0.5;
                let px = sample_clamped(img, src_x, src_y);
                for c in 0..3 {
                    out[c * plane + i] = px[norm.src_channel[c]] * norm.mul[c] + norm.add[c];
                }
            } else {
                for c in 0..3 {
                    out[c * plane + i] = padded[c];
                }
            }
        }
    }
}

/// The RTMPose top-down crop of a box: centre, and the 1.25-padded scale with its aspect
/// fixed to the model's `W/H`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Crop {
    /// Box centre, image pixels.
    pub center: (f64, f64),
    /// Crop size `(w, h)`, image pixels, with `w/h = in_w/in_h`.
    pub scale: (f64, f64),
}

impl Crop {
    /// RTMPose convention: `scale = (w, h)·padding`, then widen the narrower side so that
    /// `w/h = in_w/in_h` (if `w > aspect·h` then `h = w/aspect` else `w = aspect·h`).
    pub fn from_box(x1: f64, y1: f64, x2: f64, y2: f64, padding: f64, in_w: usize, in_h: usize) -> Self {
        let aspect = in_w as f64 / in_h as f64;
        let (mut w, mut h) = ((x2 - x1) * padding, (y2 - y1) * padding);
        if w > aspect * h {
            h = w / aspect;
        } else {
            w = aspect * h;
        }
        Self { center: ((x1 + x2) / 2.0, (y1 + y2) / 2.0), scale: (w.max(1e-6), h.max(1e-6)) }
    }

    /// Crop pixel → image pixel: `kp = kp_in/(W,H)·scale + centre − scale/2`.
    pub fn to_image(&self, x: f64, y: f64, in_w: usize, in_h: usize) -> (f64, f64) {
        (
            x / in_w as f64 * self.scale.0 + self.center.0 - self.scale.0 / 2.0,
            y / in_h as f64 * self.scale.1 + self.center.1 - self.scale.1 / 2.0,
        )
    }

    /// Writes the affine-warped crop into `out` (CHW, `3·in_h·in_w`), normalised by `prep`;
    /// outside the image the crop is black (OpenCV `warpAffine` with a constant 0 border).
    pub fn warp_into(&self, img: &RgbImage, in_w: usize, in_h: usize, prep: Preprocessing, out: &mut [f32]) {
        debug_assert_eq!(out.len(), 3 * in_w * in_h);
        let norm = Norm::new(prep);
        let plane = in_w * in_h;
        let (w, h) = (img.width() as f32, img.height() as f32);
        let sx = (self.scale.0 / in_w as f64) as f32;
        let sy = (self.scale.1 / in_h as f64) as f32;
        let ox = (self.center.0 - self.scale.0 / 2.0) as f32;
        let oy = (self.center.1 - self.scale.1 / 2.0) as f32;
        let black: [f32; 3] = std::array::from_fn(|c| norm.add[c]);
        for y in 0..in_h {
            let src_y = y as f32 * sy + oy;
            for x in 0..in_w {
                let i = y * in_w + x;
                let src_x = x as f32 * sx + ox;
                // Pixels whose 2×2 neighbourhood lies wholly outside read the border value.
                if src_x <= -1.0 || src_y <= -1.0 || src_x >= w || src_y >= h {
                    for c in 0..3 {
                        out[c * plane + i] = black[c];
                    }
                    continue;
                }
                let px = sample_constant_border(img, src_x, src_y);
                for c in 0..3 {
                    out[c * plane + i] = px[norm.src_channel[c]] * norm.mul[c] + norm.add[c];
                }
            }
        }
    }
}

/// Bilinear sample with a constant 0 border (OpenCV `BORDER_CONSTANT`), as `warpAffine` uses.
#[inline]
fn sample_constant_border(img: &RgbImage, x: f32, y: f32) -> [f32; 3] {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let raw = img.as_raw();
    let (xf, yf) = (x.floor(), y.floor());
    let (x0, y0) = (xf as i64, yf as i64);
    let (fx, fy) = (x - xf, y - yf);
    let at = |xi: i64, yi: i64, c: usize| -> f32 {
        if xi < 0 || yi < 0 || xi >= w || yi >= h {
            0.0
        } else {
            f32::from(raw[((yi * w + xi) * 3) as usize + c])
        }
    };
    std::array::from_fn(|c| {
        let top = at(x0, y0, c) + (at(x0 + 1, y0, c) - at(x0, y0, c)) * fx;
        let bottom = at(x0, y0 + 1, c) + (at(x0 + 1, y0 + 1, c) - at(x0, y0 + 1, c)) * fx;
        top + (bottom - top) * fy
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn python_rounding_is_half_to_even() {
        assert_eq!(round_half_even(0.5), 0.0);
        assert_eq!(round_half_even(1.5), 2.0);
        assert_eq!(round_half_even(2.5), 2.0);
        assert_eq!(round_half_even(2.4), 2.0);
        assert_eq!(round_half_even(-0.5), 0.0);
    }

    #[test]
    fn letterbox_of_640x480_into_320_square() {
        let p = Placement::letterbox(640, 480, 320, 320);
        assert_eq!(p.ratio, 0.5);
        assert_eq!(p.resized, (320, 240));
        assert_eq!((p.pad_x, p.pad_y), (0.0, 40.0));
        let (x, y) = p.to_image(160.0, 150.0);
        assert_eq!((x, y), (320.0, 220.0));
        let (u, v) = p.to_input(x, y);
        assert_eq!((u, v), (160.0, 150.0));
    }

    #[test]
    fn letterbox_of_odd_sizes_follows_ultralytics_arithmetic() {
        // 1280x721 into 640x640: r = 0.5, new = (640, round(360.5) = 360), dh = 140,
        // top = round(139.9) = 140, non-square input 640 wide, 384 high too.
        let p = Placement::letterbox(1280, 721, 640, 640);
        assert_eq!(p.resized, (640, 360));
        assert_eq!(p.pad_y, 140.0);
        // 500x333 into 640x384 (h, w = 384, 640): r = min(384/333, 640/500) = 1.1531...,
        // new = (round(576.58) = 577, round(384.0) = 384), dw = 31.5, left = round(31.4) = 31.
        let q = Placement::letterbox(500, 333, 640, 384);
        assert_eq!(q.resized, (577, 384));
        assert_eq!((q.pad_x, q.pad_y), (31.0, 0.0));
        let (x, y) = q.to_image(q.to_input(123.0, 45.0).0, q.to_input(123.0, 45.0).1);
        assert!((x - 123.0).abs() < 1e-9 && (y - 45.0).abs() < 1e-9);
    }

    #[test]
    fn placed_tensor_is_padded_and_normalised() {
        let img = RgbImage::from_pixel(4, 2, image::Rgb([255, 0, 51]));
        let p = Placement::letterbox(4, 2, 4, 4);
        assert_eq!((p.pad_y, p.resized), (1.0, (4, 2)));
        let mut out = vec![0.0; 3 * 16];
        place_into(&img, &p, 4, 4, 114.0, Preprocessing::UltralyticsRgb, &mut out);
        assert!((out[0] - 114.0 / 255.0).abs() < 1e-6, "top row is padding");
        assert!((out[4] - 1.0).abs() < 1e-6, "R at row 1");
        assert!((out[16 + 4]).abs() < 1e-6, "G at row 1");
        assert!((out[32 + 4] - 0.2).abs() < 1e-6, "B at row 1");
        // BGR mmdet normalisation puts blue first.
        let mut bgr = vec![0.0; 3 * 16];
        place_into(&img, &p, 4, 4, 114.0, Preprocessing::MmdetBgr, &mut bgr);
        assert!((bgr[4] - (51.0 - 103.53) / 57.375).abs() < 1e-5);
    }

    #[test]
    fn crop_aspect_is_fixed_and_inverse_maps_back() {
        let c = Crop::from_box(100.0, 100.0, 140.0, 260.0, 1.25, 192, 256);
        // w = 50, h = 200: w < 0.75·h → w = 150.
        assert!((c.scale.0 - 150.0).abs() < 1e-9 && (c.scale.1 - 200.0).abs() < 1e-9);
        assert_eq!(c.center, (120.0, 180.0));
        let (x, y) = c.to_image(96.0, 128.0, 192, 256);
        assert!((x - 120.0).abs() < 1e-9 && (y - 180.0).abs() < 1e-9, "crop centre is box centre");
        let (x, y) = c.to_image(0.0, 0.0, 192, 256);
        assert!((x - 45.0).abs() < 1e-9 && (y - 80.0).abs() < 1e-9);
        let wide = Crop::from_box(0.0, 0.0, 200.0, 100.0, 1.0, 192, 256);
        assert!((wide.scale.1 - 200.0 / 0.75).abs() < 1e-9);
    }

    #[test]
    fn crop_warp_samples_the_right_pixels() {
        // A 1-px white dot at (50, 60); a crop centred on it puts it at the crop centre.
        let mut img = RgbImage::new(100, 100);
        img.put_pixel(50, 60, image::Rgb([255, 255, 255]));
        let c = Crop { center: (50.0, 60.0), scale: (19.2, 25.6) };
        let (w, h) = (192, 256);
        let mut out = vec![0.0; 3 * w * h];
        c.warp_into(&img, w, h, Preprocessing::UltralyticsRgb, &mut out);
        // dst (96, 128) → src (96·0.1 + 40.4, 128·0.1 + 47.2) = (50, 60).
        assert!((out[128 * w + 96] - 1.0).abs() < 1e-5);
        assert!(out[10 * w + 10].abs() < 1e-6);
    }
}

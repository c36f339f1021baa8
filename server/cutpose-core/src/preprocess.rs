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

/// One output coordinate's two source taps along an axis: indices and weights. A tap
/// outside the image has weight 0 (OpenCV's constant-0 border); `inside = false` marks an
/// output coordinate in the letterbox padding.
#[derive(Debug, Clone, Copy)]
struct Tap {
    i0: usize,
    i1: usize,
    w0: f32,
    w1: f32,
    inside: bool,
}

impl Tap {
    const PAD: Tap = Tap { i0: 0, i1: 0, w0: 0.0, w1: 0.0, inside: false };

    /// Replicated border (OpenCV `resize`): the coordinate is clamped into the image.
    fn replicate(src: f32, n: usize) -> Self {
        let x = src.clamp(0.0, (n - 1) as f32);
        let i0 = x as usize;
        let i1 = (i0 + 1).min(n - 1);
        let f = x - i0 as f32;
        Tap { i0, i1, w0: 1.0 - f, w1: f, inside: true }
    }

    /// Constant 0 border (OpenCV `warpAffine`): taps outside contribute nothing.
    fn constant(src: f32, n: usize) -> Self {
        let f0 = src.floor();
        let f = src - f0;
        let (a, b) = (f0 as i64, f0 as i64 + 1);
        let valid = |i: i64| i >= 0 && (i as usize) < n;
        let clamp = |i: i64| i.clamp(0, n as i64 - 1) as usize;
        Tap {
            i0: clamp(a),
            i1: clamp(b),
            w0: if valid(a) { 1.0 - f } else { 0.0 },
            w1: if valid(b) { f } else { 0.0 },
            inside: true,
        }
    }
}

/// Output pixels below which resampling stays on the calling thread (a thread costs more
/// than it saves on a 256×192 crop).
const PARALLEL_MIN_PIXELS: usize = 1 << 17;

/// Separable bilinear resampling of `img` into the CHW tensor `out`, normalised: every
/// output pixel `(x, y)` reads the taps `xs[x]`, `ys[y]`; padding pixels get `pad_value`.
/// Precomputing the taps per row and column keeps the inner loop to four loads and a few
/// multiply-adds per channel. Large outputs (a 640×640 letterbox) are split into row bands
/// on scoped threads, one per core.
fn resample(img: &RgbImage, xs: &[Tap], ys: &[Tap], pad_value: f32, norm: &Norm, out: &mut [f32]) {
    let (in_w, in_h) = (xs.len(), ys.len());
    let plane = in_w * in_h;
    debug_assert_eq!(out.len(), 3 * plane);
    let threads = if plane >= PARALLEL_MIN_PIXELS {
        std::thread::available_parallelism().map_or(1, |n| n.get()).min(4)
    } else {
        1
    };
    let (r, rest) = out.split_at_mut(plane);
    let (g, b) = rest.split_at_mut(plane);
    if threads <= 1 {
        resample_rows(img, xs, ys, pad_value, norm, [r, g, b]);
        return;
    }
    let band = in_h.div_ceil(threads) * in_w;
    std::thread::scope(|scope| {
        for (i, ((r, g), b)) in r.chunks_mut(band).zip(g.chunks_mut(band)).zip(b.chunks_mut(band)).enumerate()
        {
            let rows = &ys[i * (band / in_w)..(i * (band / in_w) + r.len() / in_w)];
            scope.spawn(move || resample_rows(img, xs, rows, pad_value, norm, [r, g, b]));
        }
    });
}

/// The rows `ys` of the three output planes (each `ys.len() · xs.len()` floats).
fn resample_rows(
    img: &RgbImage,
    xs: &[Tap],
    ys: &[Tap],
    pad_value: f32,
    norm: &Norm,
    planes: [&mut [f32]; 3],
) {
    let in_w = xs.len();
    let raw = img.as_raw();
    let stride = img.width() as usize * 3;
    let padded: [f32; 3] = std::array::from_fn(|c| pad_value * norm.mul[c] + norm.add[c]);
    let [p0, p1, p2] = planes;
    let sc = norm.src_channel;
    // Two passes: each source row is resampled horizontally once into `[f32; 3]` per output
    // column (cached: neighbouring output rows share source rows), then output rows blend two
    // such rows. This reads each source byte about once instead of up to four times.
    let horizontal = |src_row: usize, out: &mut Vec<[f32; 3]>| {
        out.clear();
        let base = src_row * stride;
        out.extend(xs.iter().map(|tx| {
            let (a, b) = (base + tx.i0 * 3, base + tx.i1 * 3);
            // A tap of weight 0 is skipped: at scale 1 (a 640×480 frame into a 640×640
            // letterbox) the horizontal pass is a plain conversion.
            if tx.w1 == 0.0 {
                std::array::from_fn(|c| f32::from(raw[a + sc[c]]) * tx.w0)
            } else {
                std::array::from_fn(|c| f32::from(raw[a + sc[c]]) * tx.w0 + f32::from(raw[b + sc[c]]) * tx.w1)
            }
        }));
    };
    let mut rows: [(usize, Vec<[f32; 3]>); 2] =
        [(usize::MAX, Vec::with_capacity(in_w)), (usize::MAX, Vec::with_capacity(in_w))];
    for (y, ty) in ys.iter().enumerate() {
        let row = y * in_w..(y + 1) * in_w;
        let (o0, o1, o2) = (&mut p0[row.clone()], &mut p1[row.clone()], &mut p2[row]);
        if !ty.inside {
            o0.fill(padded[0]);
            o1.fill(padded[1]);
            o2.fill(padded[2]);
            continue;
        }
        // Make rows[0] hold source row i0 and rows[1] source row i1, reusing what is cached.
        if rows[0].0 != ty.i0 {
            if rows[1].0 == ty.i0 {
                rows.swap(0, 1);
            } else {
                horizontal(ty.i0, &mut rows[0].1);
                rows[0].0 = ty.i0;
            }
        }
        if rows[1].0 != ty.i1 && ty.w1 != 0.0 {
            horizontal(ty.i1, &mut rows[1].1);
            rows[1].0 = ty.i1;
        }
        let (top, bottom) = (&rows[0].1, &rows[1].1);
        for (x, tx) in xs.iter().enumerate() {
            if !tx.inside {
                o0[x] = padded[0];
                o1[x] = padded[1];
                o2[x] = padded[2];
                continue;
            }
            let t = top[x];
            let v: [f32; 3] = if ty.w1 == 0.0 {
                std::array::from_fn(|c| t[c] * ty.w0)
            } else {
                let b = bottom[x];
                std::array::from_fn(|c| t[c] * ty.w0 + b[c] * ty.w1)
            };
            o0[x] = v[0] * norm.mul[0] + norm.add[0];
            o1[x] = v[1] * norm.mul[1] + norm.add[1];
            o2[x] = v[2] * norm.mul[2] + norm.add[2];
        }
    }
}

/// Writes `img` placed by `placement` into `out` (CHW, `3·in_h·in_w` floats), padding with
/// `pad_value` (0–255 units, before normalisation) and normalising by `prep`.
///
/// Resizing follows OpenCV `INTER_LINEAR`: source = `(dst + 0.5)·(src_size/dst_size) − 0.5`,
/// clamped into the image.
pub fn place_into(
    img: &RgbImage,
    placement: &Placement,
    in_w: usize,
    in_h: usize,
    pad_value: f32,
    prep: Preprocessing,
    out: &mut [f32],
) {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let (x0, y0) = (placement.pad_x as usize, placement.pad_y as usize);
    let (rw, rh) = placement.resized;
    // Exact source scale as OpenCV computes it (src/dst sizes), not 1/ratio.
    let sx = w as f32 / rw.max(1) as f32;
    let sy = h as f32 / rh.max(1) as f32;
    let axis = |n_out: usize, start: usize, len: usize, scale: f32, n_src: usize| -> Vec<Tap> {
        (0..n_out)
            .map(|d| {
                if d >= start && d < start + len {
                    Tap::replicate((d - start) as f32 * scale + 0.5 * scale - 0.5, n_src)
                } else {
                    Tap::PAD
                }
            })
            .collect()
    };
    let xs = axis(in_w, x0, rw, sx, w);
    let ys = axis(in_h, y0, rh, sy, h);
    resample(img, &xs, &ys, pad_value, &Norm::new(prep), out);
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
        let (w, h) = (img.width() as usize, img.height() as usize);
        // No rotation: the affine map is separable, dst (x, y) → src (x·sx + ox, y·sy + oy).
        let sx = (self.scale.0 / in_w as f64) as f32;
        let sy = (self.scale.1 / in_h as f64) as f32;
        let ox = (self.center.0 - self.scale.0 / 2.0) as f32;
        let oy = (self.center.1 - self.scale.1 / 2.0) as f32;
        let xs: Vec<Tap> = (0..in_w).map(|x| Tap::constant(x as f32 * sx + ox, w)).collect();
        let ys: Vec<Tap> = (0..in_h).map(|y| Tap::constant(y as f32 * sy + oy, h)).collect();
        resample(img, &xs, &ys, 0.0, &Norm::new(prep), out);
    }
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
    fn threaded_bands_equal_one_pass() {
        let img = RgbImage::from_fn(640, 480, |x, y| {
            image::Rgb([(x % 251) as u8, (y % 241) as u8, ((x * y) % 239) as u8])
        });
        let p = Placement::letterbox(640, 480, 640, 640);
        let mut threaded = vec![0.0; 3 * 640 * 640];
        place_into(&img, &p, 640, 640, 114.0, Preprocessing::UltralyticsRgb, &mut threaded);
        // The same taps in one pass on this thread.
        let xs: Vec<Tap> = (0..640).map(|x| Tap::replicate(x as f32, 640)).collect();
        let ys: Vec<Tap> = (0..640)
            .map(|y| if (80..560).contains(&y) { Tap::replicate((y - 80) as f32, 480) } else { Tap::PAD })
            .collect();
        let mut single = vec![0.0; 3 * 640 * 640];
        let (r, rest) = single.split_at_mut(640 * 640);
        let (g, b) = rest.split_at_mut(640 * 640);
        resample_rows(&img, &xs, &ys, 114.0, &Norm::new(Preprocessing::UltralyticsRgb), [r, g, b]);
        assert_eq!(threaded, single);
        // At ratio 1 the letterbox is a copy: pixel (10, 20) lands at (10, 100).
        assert!((threaded[100 * 640 + 10] - 10.0 / 255.0).abs() < 1e-6);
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

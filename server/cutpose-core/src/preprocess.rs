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

/// How an image was placed into a model input, and how input coordinates map back.
///
/// The forward placement (`resized`, `offset`) is Ultralytics' `LetterBox`; the inverse
/// (`gain`, `pad`) is its `scale_boxes` / `scale_coords`, which recompute the scale from the
/// input and image sizes: `image = (input − pad) / gain`, per axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    /// Model input `(w, h)` this placement fills, pixels.
    pub input: (usize, usize),
    /// Size of the resized image inside the input, `(w, h)` pixels.
    pub resized: (usize, usize),
    /// Top-left corner of the resized image in the input, `(x, y)` pixels.
    pub offset: (usize, usize),
    /// Image → input scale, `(x, y)`.
    pub gain: (f64, f64),
    /// Input padding the inverse mapping subtracts, `(x, y)` pixels.
    pub pad: (f64, f64),
}

/// Python's `max(round(v), 1)` for a resized side.
fn resized_side(v: f64) -> usize {
    (round_half_even(v) as usize).max(1)
}

impl Placement {
    /// Ultralytics `LetterBox(auto=False, scaleup=True, center=True)` for an image of
    /// `(w, h)` into an input of `(in_w, in_h)`: `r = min(H/h, W/w)`,
    /// `new = (round(w·r), round(h·r))`, `top = round(dh/2 − 0.1)` (Python rounding).
    pub fn letterbox(w: usize, h: usize, in_w: usize, in_h: usize) -> Self {
        let ratio = (in_h as f64 / h as f64).min(in_w as f64 / w as f64);
        let new = (resized_side(w as f64 * ratio), resized_side(h as f64 * ratio));
        Self::centred(w, h, new, (in_w, in_h))
    }

    /// Ultralytics `LetterBox(auto=True)`, what its predict does for dynamic-shape graphs:
    /// the ratio as for a `(target_w, target_h)` input, but the padding only up to the next
    /// multiple of `stride` (`dw mod stride`, centred), so a 640×480 frame for a 640 model
    /// becomes a 640×480 input, not 640×640.
    pub fn letterbox_rect(w: usize, h: usize, target_w: usize, target_h: usize, stride: usize) -> Self {
        let ratio = (target_h as f64 / h as f64).min(target_w as f64 / w as f64);
        let new = (resized_side(w as f64 * ratio), resized_side(h as f64 * ratio));
        let stride = stride.max(1) as i64;
        let pad = |target: usize, side: usize| (target as i64 - side as i64).rem_euclid(stride) as usize;
        let input = (new.0 + pad(target_w, new.0), new.1 + pad(target_h, new.1));
        Self::centred(w, h, new, input)
    }

    /// The image resized to `new` and centred in `input` (LetterBox's `round(d/2 − 0.1)`
    /// left/top padding), with the inverse `scale_boxes` derives from the sizes alone.
    fn centred(w: usize, h: usize, new: (usize, usize), input: (usize, usize)) -> Self {
        let left = |total: usize, side: usize| {
            round_half_even((total as f64 - side as f64) / 2.0 - 0.1).max(0.0) as usize
        };
        let resized = (new.0.min(input.0), new.1.min(input.1));
        let offset = (left(input.0, resized.0), left(input.1, resized.1));
        // scale_boxes: gain = min(H/h, W/w), each side rounded as LetterBox rounds it.
        let gain = (input.1 as f64 / h as f64).min(input.0 as f64 / w as f64);
        let (gw, gh) = (resized_side(w as f64 * gain), resized_side(h as f64 * gain));
        Self {
            input,
            resized,
            offset,
            gain: (gw as f64 / w as f64, gh as f64 / h as f64),
            pad: (
                round_half_even((input.0 as f64 - gw as f64) / 2.0 - 0.1),
                round_half_even((input.1 as f64 - gh as f64) / 2.0 - 0.1),
            ),
        }
    }

    /// mmdet `Resize(keep_ratio=True)` + `Pad` bottom-right (RTMDet via mmdeploy):
    /// `s = min(H/h, W/w)`, new size `int(w·s + 0.5)`, no offset.
    pub fn keep_ratio_bottom_right(w: usize, h: usize, in_w: usize, in_h: usize) -> Self {
        let ratio = (in_h as f64 / h as f64).min(in_w as f64 / w as f64);
        let new_w = ((w as f64 * ratio + 0.5) as usize).clamp(1, in_w);
        let new_h = ((h as f64 * ratio + 0.5) as usize).clamp(1, in_h);
        Self {
            input: (in_w, in_h),
            resized: (new_w, new_h),
            offset: (0, 0),
            gain: (ratio, ratio),
            pad: (0.0, 0.0),
        }
    }

    /// Image pixel → input pixel.
    pub fn to_input(&self, x: f64, y: f64) -> (f64, f64) {
        (x * self.gain.0 + self.pad.0, y * self.gain.1 + self.pad.1)
    }

    /// Input pixel → image pixel (Ultralytics `scale_boxes`: subtract the pad, divide by the
    /// gain).
    pub fn to_image(&self, x: f64, y: f64) -> (f64, f64) {
        ((x - self.pad.0) / self.gain.0, (y - self.pad.1) / self.gain.1)
    }
}

/// Normalisation constants resolved for the per-pixel loop: `out = pixel · mul[c] + add[c]`
/// in input channel order, with the source channel index of each output channel.
#[derive(Debug, Clone, Copy)]
struct Norm {
    mean: [f32; 3],
    std: [f32; 3],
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
        Self { mean, std, mul, add, src_channel: if p.bgr() { [2, 1, 0] } else { [0, 1, 2] } }
    }

    /// `(v − mean) / std` in `f32` for every 8-bit value, per output channel: exactly what
    /// Ultralytics (`im / 255`) and mmdet/mmpose (`(im − mean) / std`) compute on the
    /// 8-bit resized image.
    fn lut(&self) -> [[f32; 256]; 3] {
        std::array::from_fn(|c| std::array::from_fn(|v| self.exact(c, v as f32)))
    }

    fn exact(&self, c: usize, v: f32) -> f32 {
        (v - self.mean[c]) / self.std[c]
    }
}

/// One output coordinate's two source taps along an axis: indices and weights. A tap
/// outside the image has weight 0 (OpenCV's constant-0 border).
#[derive(Debug, Clone, Copy)]
struct Tap {
    i0: usize,
    i1: usize,
    w0: f32,
    w1: f32,
}

impl Tap {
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
        }
    }
}

/// Output pixels below which resampling stays on the calling thread (a thread costs more
/// than it saves on a 256×192 crop).
const PARALLEL_MIN_PIXELS: usize = 1 << 17;

/// The three planes of a CHW tensor `out` (`3·in_h·in_w`), split into row bands, each
/// passed with its first row to `f`. Large outputs (a 640×640 letterbox) are split across
/// scoped threads, one band per core; small ones (a 256×192 crop) stay on this thread.
fn for_row_bands<F>(out: &mut [f32], in_w: usize, in_h: usize, f: F)
where
    F: Fn(usize, [&mut [f32]; 3]) + Sync,
{
    let plane = in_w * in_h;
    debug_assert_eq!(out.len(), 3 * plane);
    let threads = if plane >= PARALLEL_MIN_PIXELS {
        std::thread::available_parallelism().map_or(1, |n| n.get()).min(4)
    } else {
        1
    };
    let (r, rest) = out.split_at_mut(plane);
    let (g, b) = rest.split_at_mut(plane);
    if threads <= 1 || in_w == 0 {
        f(0, [r, g, b]);
        return;
    }
    let band = in_h.div_ceil(threads) * in_w;
    let f = &f;
    std::thread::scope(|scope| {
        for (i, ((r, g), b)) in r.chunks_mut(band).zip(g.chunks_mut(band)).zip(b.chunks_mut(band)).enumerate()
        {
            scope.spawn(move || f(i * (band / in_w), [r, g, b]));
        }
    });
}

/// Separable bilinear resampling of `img` into the CHW tensor `out`, normalised: every
/// output pixel `(x, y)` reads the taps `xs[x]`, `ys[y]` (the top-down crops).
/// Precomputing the taps per row and column keeps the inner loop to four loads and a few
/// multiply-adds per channel.
fn resample(img: &RgbImage, xs: &[Tap], ys: &[Tap], norm: &Norm, out: &mut [f32]) {
    for_row_bands(out, xs.len(), ys.len(), |y0, planes| {
        let rows = planes[0].len() / xs.len().max(1);
        resample_rows(img, xs, &ys[y0..y0 + rows], norm, planes);
    });
}

/// The rows `ys` of the three output planes (each `ys.len() · xs.len()` floats).
fn resample_rows(img: &RgbImage, xs: &[Tap], ys: &[Tap], norm: &Norm, planes: [&mut [f32]; 3]) {
    let in_w = xs.len();
    let raw = img.as_raw();
    let stride = img.width() as usize * 3;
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
        for x in 0..in_w {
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

/// OpenCV's fixed-point weight scale for 8-bit `INTER_LINEAR` (`INTER_RESIZE_COEF_BITS` = 11).
const COEF_SCALE: f32 = 2048.0;

/// One axis of OpenCV `resize(INTER_LINEAR)` on 8-bit images: per output coordinate the two
/// source indices (clamped into the image) and their 11-bit weights, computed as
/// `modules/imgproc/src/resize.cpp` computes them: the scale is `1 / (dst/src)` in `f64`,
/// the source coordinate `(d + 0.5)·scale − 0.5` rounded to `f32`, floored, and each weight
/// `round_half_even(w · 2048)` of the `f32` fraction. Along x a coordinate left of the
/// first pixel or at/after the last one takes that pixel with full weight; along y the
/// weights are kept and only the row indices are clamped (OpenCV treats the axes so).
#[derive(Debug, Clone, Default)]
struct FixedAxis {
    i0: Vec<usize>,
    i1: Vec<usize>,
    w: Vec<[i32; 2]>,
}

impl FixedAxis {
    fn new(n_src: usize, n_dst: usize, clamp_weights: bool) -> Self {
        let scale = 1.0 / (n_dst as f64 / n_src as f64);
        let last = n_src as i64 - 1;
        let mut axis = Self {
            i0: Vec::with_capacity(n_dst),
            i1: Vec::with_capacity(n_dst),
            w: Vec::with_capacity(n_dst),
        };
        for d in 0..n_dst {
            let f = ((d as f64 + 0.5) * scale - 0.5) as f32;
            let mut s = f.floor() as i64;
            let mut frac = f - s as f32;
            if clamp_weights {
                if s < 0 {
                    (s, frac) = (0, 0.0);
                }
                if s >= last {
                    (s, frac) = (last, 0.0);
                }
            }
            let weight = |v: f32| (v * COEF_SCALE).round_ties_even() as i32;
            axis.i0.push(s.clamp(0, last) as usize);
            axis.i1.push((s + 1).clamp(0, last) as usize);
            axis.w.push([weight(1.0 - frac), weight(frac)]);
        }
        axis
    }
}

/// OpenCV's horizontal pass of one 8-bit RGB row: `S[i0]·a0 + S[i1]·a1` per channel, into
/// `out` (3 values per output column, in output channel order).
fn fixed_row(src: &[u8], xs: &FixedAxis, sc: [usize; 3], out: &mut Vec<i32>) {
    out.clear();
    for ((&i0, &i1), w) in xs.i0.iter().zip(&xs.i1).zip(&xs.w) {
        let (a, b) = (&src[i0 * 3..i0 * 3 + 3], &src[i1 * 3..i1 * 3 + 3]);
        for c in sc {
            out.push(i32::from(a[c]) * w[0] + i32::from(b[c]) * w[1]);
        }
    }
}

/// OpenCV's vertical pass for 8-bit output (`VResizeLinear<uchar, …>`, the same in its SIMD
/// and scalar code): `((b0·(h0 >> 4)) >> 16) + ((b1·(h1 >> 4)) >> 16)`, then `+ 2 >> 2`.
fn fixed_pixel(h0: i32, h1: i32, b: [i32; 2]) -> usize {
    let v = (((b[0] * (h0 >> 4)) >> 16) + ((b[1] * (h1 >> 4)) >> 16) + 2) >> 2;
    v.clamp(0, 255) as usize
}

/// Writes `img` placed by `placement` into `out` (CHW, `3·in_h·in_w` floats, `(in_w, in_h)`
/// = `placement.input`), padding with `pad_value` (0–255 units, before normalisation) and
/// normalising by `prep`.
///
/// The resize is bit-exact with OpenCV `cv2.resize(INTER_LINEAR)` on 8-bit images (what
/// Ultralytics' and mmdet's letterboxes call): the resized pixels are the same bytes, then
/// normalised through a 256-entry table, so the tensor equals the reference one exactly.
pub fn place_into(
    img: &RgbImage,
    placement: &Placement,
    in_w: usize,
    in_h: usize,
    pad_value: f32,
    prep: Preprocessing,
    out: &mut [f32],
) {
    debug_assert_eq!((in_w, in_h), placement.input);
    let (w, h) = (img.width() as usize, img.height() as usize);
    let (x0, y0) = placement.offset;
    let (rw, rh) = placement.resized;
    let norm = Norm::new(prep);
    let lut = norm.lut();
    let padded: [f32; 3] = std::array::from_fn(|c| norm.exact(c, pad_value));
    let xs = FixedAxis::new(w, rw, true);
    let ys = FixedAxis::new(h, rh, false);
    let raw = img.as_raw();
    let stride = w * 3;
    let sc = norm.src_channel;
    let identity = (rw, rh) == (w, h);
    for_row_bands(out, in_w, in_h, |band_y0, planes| {
        let [p0, p1, p2] = planes;
        let rows = p0.len() / in_w.max(1);
        // Two horizontally resampled source rows, reused while consecutive output rows share them.
        let mut cache: [(usize, Vec<i32>); 2] =
            [(usize::MAX, Vec::with_capacity(rw * 3)), (usize::MAX, Vec::with_capacity(rw * 3))];
        for r in 0..rows {
            let line = r * in_w..(r + 1) * in_w;
            let (o0, o1, o2) = (&mut p0[line.clone()], &mut p1[line.clone()], &mut p2[line]);
            let y = band_y0 + r;
            if y < y0 || y >= y0 + rh {
                o0.fill(padded[0]);
                o1.fill(padded[1]);
                o2.fill(padded[2]);
                continue;
            }
            let dy = y - y0;
            for (o, fill) in [(&mut *o0, padded[0]), (&mut *o1, padded[1]), (&mut *o2, padded[2])] {
                o[..x0].fill(fill);
                o[x0 + rw..].fill(fill);
            }
            let (d0, d1, d2) = (&mut o0[x0..x0 + rw], &mut o1[x0..x0 + rw], &mut o2[x0..x0 + rw]);
            if identity {
                // Scale 1 (a 640×480 frame in a 640×640 letterbox): every weight is 2048/0,
                // so the fixed-point resampling returns each source byte; look it up directly.
                let src = &raw[dy * stride..(dy + 1) * stride];
                for (x, p) in src.chunks_exact(3).enumerate() {
                    d0[x] = lut[0][usize::from(p[sc[0]])];
                    d1[x] = lut[1][usize::from(p[sc[1]])];
                    d2[x] = lut[2][usize::from(p[sc[2]])];
                }
                continue;
            }
            let (s0, s1) = (ys.i0[dy], ys.i1[dy]);
            if cache[0].0 != s0 {
                if cache[1].0 == s0 {
                    cache.swap(0, 1);
                } else {
                    fixed_row(&raw[s0 * stride..(s0 + 1) * stride], &xs, sc, &mut cache[0].1);
                    cache[0].0 = s0;
                }
            }
            if cache[1].0 != s1 {
                fixed_row(&raw[s1 * stride..(s1 + 1) * stride], &xs, sc, &mut cache[1].1);
                cache[1].0 = s1;
            }
            let b = ys.w[dy];
            let (top, bottom) = (&cache[0].1, &cache[1].1);
            for (x, (t, u)) in top.chunks_exact(3).zip(bottom.chunks_exact(3)).enumerate() {
                d0[x] = lut[0][fixed_pixel(t[0], u[0], b)];
                d1[x] = lut[1][fixed_pixel(t[1], u[1], b)];
                d2[x] = lut[2][fixed_pixel(t[2], u[2], b)];
            }
        }
    });
}

/// [`place_into`]'s resized image alone as 8-bit RGB, `cv2.resize(img, (w, h),
/// interpolation=INTER_LINEAR)` bit for bit (for parity checks against OpenCV).
pub fn resize_linear_u8(img: &RgbImage, w: usize, h: usize) -> RgbImage {
    let placement =
        Placement { input: (w, h), resized: (w, h), offset: (0, 0), gain: (1.0, 1.0), pad: (0.0, 0.0) };
    let mut planes = vec![0.0f32; 3 * w * h];
    place_into(img, &placement, w, h, 0.0, Preprocessing::UltralyticsRgb, &mut planes);
    let plane = w * h;
    RgbImage::from_fn(w as u32, h as u32, |x, y| {
        let i = y as usize * w + x as usize;
        image::Rgb(std::array::from_fn(|c| (planes[c * plane + i] * 255.0).round() as u8))
    })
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
        resample(img, &xs, &ys, &Norm::new(prep), out);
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
        assert_eq!(p.gain, (0.5, 0.5));
        assert_eq!((p.resized, p.offset, p.input), ((320, 240), (0, 40), (320, 320)));
        assert_eq!(p.pad, (0.0, 40.0));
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
        assert_eq!(p.offset.1, 140);
        // scale_boxes recomputes the gain per axis from the rounded sides: y 360/721.
        assert_eq!(p.gain, (0.5, 360.0 / 721.0));
        // 500x333 into 640x384 (h, w = 384, 640): r = min(384/333, 640/500) = 1.1531...,
        // new = (round(576.58) = 577, round(384.0) = 384), dw = 31.5, left = round(31.4) = 31.
        let q = Placement::letterbox(500, 333, 640, 384);
        assert_eq!(q.resized, (577, 384));
        assert_eq!((q.offset, q.pad), ((31, 0), (31.0, 0.0)));
        let (x, y) = q.to_image(q.to_input(123.0, 45.0).0, q.to_input(123.0, 45.0).1);
        assert!((x - 123.0).abs() < 1e-9 && (y - 45.0).abs() < 1e-9);
    }

    #[test]
    fn rect_letterbox_pads_to_the_stride_only() {
        // Ultralytics predict on a dynamic graph: 640x480 for a 640 model stays 640x480.
        let p = Placement::letterbox_rect(640, 480, 640, 640, 32);
        assert_eq!((p.input, p.resized, p.offset), ((640, 480), (640, 480), (0, 0)));
        // 1280x720 → r = 0.5, 640x360, dh = 280 mod 32 = 24 → 640x384, top = round(11.9) = 12.
        let q = Placement::letterbox_rect(1280, 720, 640, 640, 32);
        assert_eq!((q.input, q.resized, q.offset), ((640, 384), (640, 360), (0, 12)));
        assert_eq!((q.gain, q.pad), ((0.5, 0.5), (0.0, 12.0)));
        // 500x333 → r = 1.28, 640x426, dh = 214 mod 32 = 22 → 640x448, top = round(10.9) = 11.
        let r = Placement::letterbox_rect(500, 333, 640, 640, 32);
        assert_eq!((r.input, r.resized, r.offset), ((640, 448), (640, 426), (0, 11)));
        // A square target that is already a stride multiple keeps a square image square.
        let s = Placement::letterbox_rect(300, 300, 320, 320, 32);
        assert_eq!((s.input, s.resized), ((320, 320), (320, 320)));
    }

    #[test]
    fn placed_tensor_is_padded_and_normalised() {
        let img = RgbImage::from_pixel(4, 2, image::Rgb([255, 0, 51]));
        let p = Placement::letterbox(4, 2, 4, 4);
        assert_eq!((p.offset, p.resized), ((0, 1), (4, 2)));
        let mut out = vec![0.0; 3 * 16];
        place_into(&img, &p, 4, 4, 114.0, Preprocessing::UltralyticsRgb, &mut out);
        assert_eq!(out[0], 114.0 / 255.0, "top row is padding");
        assert_eq!(out[4], 1.0, "R at row 1");
        assert_eq!(out[16 + 4], 0.0, "G at row 1");
        assert_eq!(out[32 + 4], 51.0 / 255.0, "B at row 1, divided as Ultralytics divides");
        // BGR mmdet normalisation puts blue first.
        let mut bgr = vec![0.0; 3 * 16];
        place_into(&img, &p, 4, 4, 114.0, Preprocessing::MmdetBgr, &mut bgr);
        assert_eq!(bgr[4], (51.0f32 - 103.53) / 57.375);
    }

    #[test]
    fn letterbox_at_scale_one_is_the_lookup_of_each_byte_and_equals_resize() {
        let (w, h) = (8, 6);
        let img = RgbImage::from_fn(w, h, |x, y| {
            image::Rgb([(x * 31 + y) as u8, (y * 43) as u8, (x * y * 7) as u8])
        });
        let p = Placement::letterbox(8, 6, 8, 8);
        assert_eq!((p.offset, p.resized), ((0, 1), (8, 6)));
        let mut out = vec![0.0; 3 * 64];
        place_into(&img, &p, 8, 8, 114.0, Preprocessing::MmdetBgr, &mut out);
        // The general fixed-point path, as resize_linear_u8 runs it, gives the same bytes.
        assert_eq!(resize_linear_u8(&img, 8, 6), img);
        let norm = Norm::new(Preprocessing::MmdetBgr);
        for c in 0..3 {
            for y in 0..8 {
                for x in 0..8 {
                    let want = if (1..7).contains(&y) {
                        norm.exact(c, f32::from(img.get_pixel(x as u32, y as u32 - 1)[2 - c]))
                    } else {
                        norm.exact(c, 114.0)
                    };
                    assert_eq!(out[c * 64 + y * 8 + x], want, "channel {c} at ({x}, {y})");
                }
            }
        }
    }

    #[test]
    fn fixed_point_weights_follow_opencv() {
        // 4 → 3 pixels: scale 4/3, x = (d + 0.5)·4/3 − 0.5 = 0.1667, 1.5, 2.8333.
        let a = FixedAxis::new(4, 3, true);
        assert_eq!(a.i0, [0, 1, 2]);
        assert_eq!(a.w, [[1707, 341], [1024, 1024], [341, 1707]]);
        // Upscaling 2 → 4: x = −0.25 (clamped to pixel 0), 0.25, 0.75, 1.25 (past the last pixel).
        let b = FixedAxis::new(2, 4, true);
        assert_eq!(
            (b.i0.clone(), b.w.clone()),
            (vec![0, 0, 0, 1], vec![[2048, 0], [1536, 512], [512, 1536], [2048, 0]])
        );
        // Along y the weights stay (OpenCV clamps only the rows): −0.25 → rows (0, 0), 0.75 / 0.25.
        let c = FixedAxis::new(2, 4, false);
        assert_eq!((c.i0[0], c.i1[0], c.w[0]), (0, 0, [512, 1536]));
        // The vertical rounding: (3·1024 + 4·1024)·… on h = 2048·v rows, 8-bit out.
        assert_eq!(fixed_pixel(3 * 2048, 4 * 2048, [1024, 1024]), 4, "3.5 rounds up");
        assert_eq!(fixed_pixel(255 * 2048, 255 * 2048, [512, 1536]), 255);
    }

    #[test]
    fn resize_at_scale_one_and_two_is_exact() {
        let img = RgbImage::from_fn(8, 6, |x, y| image::Rgb([(x * 30) as u8, (y * 40) as u8, (x * y) as u8]));
        assert_eq!(resize_linear_u8(&img, 8, 6), img, "scale 1 copies");
        let half = resize_linear_u8(&img, 4, 3);
        for (x, y, p) in half.enumerate_pixels() {
            for c in 0..3 {
                let sum: u32 = [(0, 0), (1, 0), (0, 1), (1, 1)]
                    .iter()
                    .map(|(dx, dy)| u32::from(img.get_pixel(2 * x + dx, 2 * y + dy)[c]))
                    .sum();
                assert_eq!(u32::from(p[c]), (sum + 2) >> 2, "2x down is OpenCV's 2x2 average at ({x}, {y})");
            }
        }
    }

    #[test]
    fn threaded_bands_equal_one_pass() {
        let img = RgbImage::from_fn(640, 480, |x, y| {
            image::Rgb([(x % 251) as u8, (y % 241) as u8, ((x * y) % 239) as u8])
        });
        let c = Crop { center: (320.0, 240.0), scale: (600.0, 800.0) };
        let (w, h) = (480, 640);
        let mut threaded = vec![0.0; 3 * w * h];
        c.warp_into(&img, w, h, Preprocessing::UltralyticsRgb, &mut threaded);
        let sx = (c.scale.0 / w as f64) as f32;
        let sy = (c.scale.1 / h as f64) as f32;
        let xs: Vec<Tap> = (0..w).map(|x| Tap::constant(x as f32 * sx + 20.0, 640)).collect();
        let ys: Vec<Tap> = (0..h).map(|y| Tap::constant(y as f32 * sy - 160.0, 480)).collect();
        let mut single = vec![0.0; 3 * w * h];
        let (r, rest) = single.split_at_mut(w * h);
        let (g, b) = rest.split_at_mut(w * h);
        resample_rows(&img, &xs, &ys, &Norm::new(Preprocessing::UltralyticsRgb), [r, g, b]);
        assert_eq!(threaded, single);
        // At ratio 1 the letterbox is a copy: pixel (10, 20) lands at (10, 100).
        let p = Placement::letterbox(640, 480, 640, 640);
        let mut boxed = vec![0.0; 3 * 640 * 640];
        place_into(&img, &p, 640, 640, 114.0, Preprocessing::UltralyticsRgb, &mut boxed);
        assert_eq!(boxed[100 * 640 + 10], 10.0 / 255.0);
        assert_eq!(boxed[10 * 640 + 10], 114.0 / 255.0);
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

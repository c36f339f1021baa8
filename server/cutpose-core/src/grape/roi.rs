//! The square region of interest around a grape cluster and its model input (SPEC P2 step 2).
//!
//! # Placement
//! Seed 001's equations 8–11 are garbled in the text we have. What survives reads
//! `u = Cx − H·s/2`, `v = Cy − H·s`, `w = h = H·s` (eqs 8–10, with `H` the larger box side)
//! and a second centre `Cy' = Cy + H·(1 − s)/2` (eq 11). Eqs 8–10 put the ROI's **bottom at
//! the box's vertical centre**: it shows the top half of the cluster and `0.8·H` above it
//! (for s = 1.3), room for the stem and the branch it hangs from, which the grape & branch
//! fallback needs. Eq 11 would put the bottom at the box's bottom and leave only `0.3·H`
//! above the cluster, often too little for the branch. We follow eqs 8–10:
//!
//! - side `S = round(roi_scale · max(W_det, H_det))` pixels (at least 1);
//! - centred horizontally on the box centre: `x0 = round(Cx − S/2)`;
//! - centre shifted up from the box centre by `roi_shift_up · S` (default 0.5):
//!   `y0 = round(Cy − roi_shift_up·S − S/2)`; with 0.5 the bottom edge is at `Cy`.
//!   (`roi_shift_up = (s − 1)/(2s) ≈ 0.115` gives eq 11's placement.)
//!
//! The ROI is in integer pixels so the way back (label map → image) is exact; parts outside
//! the image are padded with 0 (black, the background colour) before the resize.
//!
//! # Resize
//! Bilinear, half-pixel centres (`src = (dst + 0.5)·S/N − 0.5`, OpenCV `INTER_LINEAR`
//! without anti-aliasing), sampling the padded ROI directly from the frame so no crop is
//! allocated; then `(pixel − mean)/std` per channel, channel-major (NCHW).

use image::RgbImage;
use serde::Serialize;

use crate::boxes::BBox;

/// A square ROI in original-image pixels: columns `x0 .. x0 + side`, rows `y0 .. y0 + side`.
/// It may extend beyond the image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Roi {
    /// Left column, pixels (may be negative).
    pub x0_px: i64,
    /// Top row, pixels (may be negative).
    pub y0_px: i64,
    /// Side, pixels (≥ 1).
    pub side_px: i64,
}

/// The part of a ROI that lies inside the image: columns `x0 .. x1`, rows `y0 .. y1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PixelRect {
    /// First column.
    pub x0: u32,
    /// First row.
    pub y0: u32,
    /// One past the last column.
    pub x1: u32,
    /// One past the last row.
    pub y1: u32,
}

impl PixelRect {
    /// Width, pixels.
    pub fn width(&self) -> u32 {
        self.x1 - self.x0
    }

    /// Height, pixels.
    pub fn height(&self) -> u32 {
        self.y1 - self.y0
    }

    /// Whether the rectangle holds no pixel.
    pub fn is_empty(&self) -> bool {
        self.x1 <= self.x0 || self.y1 <= self.y0
    }
}

impl Roi {
    /// The ROI of a detection box (module doc); `None` for a non-finite or empty box.
    pub fn for_box(bbox: &BBox, roi_scale: f64, roi_shift_up: f64) -> Option<Self> {
        if !bbox.is_finite() || bbox.width() <= 0.0 || bbox.height() <= 0.0 {
            return None;
        }
        let (cx, cy) = bbox.center();
        let side = (roi_scale * f64::from(bbox.width().max(bbox.height()))).round().max(1.0);
        let x0 = f64::from(cx) - side / 2.0;
        let y0 = f64::from(cy) - roi_shift_up * side - side / 2.0;
        if !(x0.is_finite() && y0.is_finite() && side.is_finite()) {
            return None;
        }
        Some(Self { x0_px: x0.round() as i64, y0_px: y0.round() as i64, side_px: side as i64 })
    }

    /// The part inside a `width × height` image (possibly empty).
    pub fn clip(&self, width: u32, height: u32) -> PixelRect {
        let clamp = |v: i64, max: u32| v.clamp(0, i64::from(max)) as u32;
        PixelRect {
            x0: clamp(self.x0_px, width),
            y0: clamp(self.y0_px, height),
            x1: clamp(self.x0_px + self.side_px, width),
            y1: clamp(self.y0_px + self.side_px, height),
        }
    }

    /// The label-map cell `(col, row)` of a `map_w × map_h` map over this ROI that the image
    /// pixel `(x, y)` falls in (nearest), or `None` outside the ROI.
    pub fn cell_of(&self, x: i64, y: i64, map_w: usize, map_h: usize) -> Option<(usize, usize)> {
        let (rx, ry) = (x - self.x0_px, y - self.y0_px);
        if rx < 0 || ry < 0 || rx >= self.side_px || ry >= self.side_px {
            return None;
        }
        Some((cell_index(rx, self.side_px, map_w), cell_index(ry, self.side_px, map_h)))
    }
}

/// The cell of ROI-local pixel `r` (0 ≤ r < side) in a map of `n` cells across the side:
/// the cell whose span holds the pixel's centre.
pub fn cell_index(r: i64, side_px: i64, n: usize) -> usize {
    let c = ((r as f64 + 0.5) * n as f64 / side_px as f64).floor() as usize;
    c.min(n.saturating_sub(1))
}

/// Writes the ROI of `rgb`, resized bilinearly to `input_w × input_h` and normalised, into
/// `out` (length `3·input_h·input_w`, channel-major). Pixels outside the image read as 0.
pub fn fill_input(
    rgb: &RgbImage,
    roi: &Roi,
    input_w: usize,
    input_h: usize,
    mean_std: ([f32; 3], [f32; 3]),
    bgr: bool,
    out: &mut [f32],
) {
    let plane = input_w * input_h;
    debug_assert_eq!(out.len(), 3 * plane);
    let (w, h) = (i64::from(rgb.width()), i64::from(rgb.height()));
    let scale = roi.side_px as f64;
    // Per-axis taps: (first source index, weight of the second), computed once per axis.
    let taps = |n: usize, origin: i64| -> Vec<(i64, f32)> {
        (0..n)
            .map(|i| {
                let s = (i as f64 + 0.5) * scale / n as f64 - 0.5;
                let f = s.floor();
                (origin + f as i64, (s - f) as f32)
            })
            .collect()
    };
    let xs = taps(input_w, roi.x0_px);
    let ys = taps(input_h, roi.y0_px);
    let (mean, std) = mean_std;
    let order: [usize; 3] = if bgr { [2, 1, 0] } else { [0, 1, 2] };
    let raw = rgb.as_raw();
    let pixel = |x: i64, y: i64| -> [f32; 3] {
        if x < 0 || y < 0 || x >= w || y >= h {
            return [0.0; 3];
        }
        let i = 3 * (y * w + x) as usize;
        [f32::from(raw[i]), f32::from(raw[i + 1]), f32::from(raw[i + 2])]
    };
    for (j, &(y, fy)) in ys.iter().enumerate() {
        for (i, &(x, fx)) in xs.iter().enumerate() {
            let (p00, p10, p01, p11) = (pixel(x, y), pixel(x + 1, y), pixel(x, y + 1), pixel(x + 1, y + 1));
            for (c, &src) in order.iter().enumerate() {
                let top = p00[src] + (p10[src] - p00[src]) * fx;
                let bottom = p01[src] + (p11[src] - p01[src]) * fx;
                let v = top + (bottom - top) * fy;
                out[c * plane + j * input_w + i] = (v - mean[c]) / std[c];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bbox(x1: f32, y1: f32, x2: f32, y2: f32) -> BBox {
        BBox { x1, y1, x2, y2 }
    }

    #[test]
    fn roi_bottom_sits_at_the_box_centre() {
        // Box 80×100 centred at (160, 190): side 130, bottom at 190, top at 60.
        let roi = Roi::for_box(&bbox(120.0, 140.0, 200.0, 240.0), 1.3, 0.5).expect("roi");
        assert_eq!(roi, Roi { x0_px: 95, y0_px: 60, side_px: 130 });
        assert_eq!(roi.y0_px + roi.side_px, 190);
        // Eq 11's placement: bottom at the box's bottom.
        let eq11 = Roi::for_box(&bbox(120.0, 140.0, 200.0, 240.0), 1.3, 0.3 / 2.6).expect("roi");
        assert_eq!(eq11.y0_px + eq11.side_px, 240);
    }

    #[test]
    fn wide_boxes_use_the_width() {
        let roi = Roi::for_box(&bbox(0.0, 0.0, 200.0, 100.0), 1.3, 0.5).expect("roi");
        assert_eq!(roi.side_px, 260);
    }

    #[test]
    fn empty_or_nan_boxes_have_no_roi() {
        assert!(Roi::for_box(&bbox(10.0, 10.0, 10.0, 30.0), 1.3, 0.5).is_none());
        assert!(Roi::for_box(&bbox(f32::NAN, 10.0, 20.0, 30.0), 1.3, 0.5).is_none());
    }

    #[test]
    fn roi_at_the_image_border_is_clipped() {
        // A cluster at the top-left corner: the ROI starts above and left of the image.
        let roi = Roi::for_box(&bbox(0.0, 0.0, 40.0, 60.0), 1.3, 0.5).expect("roi");
        assert_eq!(roi, Roi { x0_px: -19, y0_px: -48, side_px: 78 });
        let r = roi.clip(640, 480);
        assert_eq!(r, PixelRect { x0: 0, y0: 0, x1: 59, y1: 30 });
        // Entirely outside: empty.
        let far = Roi { x0_px: 700, y0_px: 10, side_px: 20 };
        assert!(far.clip(640, 480).is_empty());
    }

    #[test]
    fn padding_outside_the_image_is_black() {
        // A white 4×4 image, a ROI of side 8 whose left half is outside: the left half of the
        // input reads 0 (before normalisation), the right half 255.
        let rgb = RgbImage::from_pixel(4, 4, image::Rgb([255, 255, 255]));
        let roi = Roi { x0_px: -4, y0_px: 0, side_px: 8 };
        let mut out = vec![0f32; 3 * 8 * 8];
        fill_input(&rgb, &roi, 8, 8, ([0.0; 3], [1.0; 3]), false, &mut out);
        assert_eq!(out[0], 0.0);
        assert_eq!(out[3], 0.0);
        assert_eq!(out[5], 255.0);
        // Rows beyond the image (y ≥ 4) are padding too.
        assert_eq!(out[5 * 8 + 6], 0.0);
    }

    #[test]
    fn bilinear_halving_averages_pairs_and_normalises() {
        // 4×1 ramp 0, 100, 200, 255 → 2 samples at source x 0.5 and 2.5.
        let mut rgb = RgbImage::new(4, 4);
        for (x, v) in [0u8, 100, 200, 255].iter().enumerate() {
            for y in 0..4 {
                rgb.put_pixel(x as u32, y, image::Rgb([*v, 0, 0]));
            }
        }
        let roi = Roi { x0_px: 0, y0_px: 0, side_px: 4 };
        let mut out = vec![0f32; 3 * 2 * 2];
        fill_input(&rgb, &roi, 2, 2, ([10.0, 0.0, 0.0], [2.0, 1.0, 1.0]), false, &mut out);
        assert!((out[0] - (50.0 - 10.0) / 2.0).abs() < 1e-4);
        assert!((out[1] - (227.5 - 10.0) / 2.0).abs() < 1e-4);
        // BGR order puts red last.
        fill_input(&rgb, &roi, 2, 2, ([0.0; 3], [1.0; 3]), true, &mut out);
        assert!((out[2 * 4] - 50.0).abs() < 1e-4 && out[0] == 0.0);
    }

    #[test]
    fn cells_cover_the_roi_by_nearest() {
        let roi = Roi { x0_px: 10, y0_px: 20, side_px: 100 };
        assert_eq!(roi.cell_of(10, 20, 32, 32), Some((0, 0)));
        assert_eq!(roi.cell_of(109, 119, 32, 32), Some((31, 31)));
        assert_eq!(roi.cell_of(110, 20, 32, 32), None);
        assert_eq!(roi.cell_of(9, 20, 32, 32), None);
        // Pixel 13 (local 3, centre 3.5) → 3.5·32/100 = 1.12 → cell 1.
        assert_eq!(roi.cell_of(13, 20, 32, 32), Some((1, 0)));
    }
}

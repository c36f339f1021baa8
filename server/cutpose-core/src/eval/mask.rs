//! Binary masks and COCO run-length encoding: polygon rasterisation, compressed-string
//! codec, area, bounding box, union and IoU.
//!
//! Masks are stored as COCO RLE: run lengths over the pixels in **column-major** order
//! (pixel `(x, y)` is index `x·height + y`), alternating background and foreground and
//! starting with background (the first run may be empty). This is what COCO files carry
//! and what pycocotools computes IoU on, so matching its numbers needs its raster rule:
//! [`Rle::from_polygon`] reproduces pycocotools' polygon rasteriser (`rleFrPoly`) exactly,
//! pixel for pixel — checked against pycocotools on random polygons by the fixture tests.
//! The rule is *not* "pixel centre inside the polygon": pycocotools walks the polygon's
//! edges on a 5× upsampled integer grid and keeps, per column, the boundary crossings.

use serde::{Deserialize, Serialize};

use super::error::EvalError;
use super::types::BoxXywh;

/// Upsampling factor of pycocotools' polygon rasteriser.
const POLY_SCALE: f64 = 5.0;
/// Largest polygon coordinate accepted, pixels: keeps the 5× grid inside `i32` and the
/// boundary walk bounded (real images are a few thousand pixels wide).
const MAX_POLY_COORD_PX: f64 = 1.0e7;
/// Most boundary points one polygon may generate on the 5× grid (memory guard).
const MAX_POLY_BOUNDARY_POINTS: usize = 1 << 24;

/// A binary mask in COCO run-length encoding (column-major runs, background first).
///
/// The sum of the runs always equals `height · width`; constructors check it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "RleFields")]
pub struct Rle {
    height: u32,
    width: u32,
    counts: Vec<u32>,
}

/// Unchecked serde form of [`Rle`].
#[derive(Deserialize)]
struct RleFields {
    height: u32,
    width: u32,
    counts: Vec<u32>,
}

impl TryFrom<RleFields> for Rle {
    type Error = EvalError;
    fn try_from(f: RleFields) -> Result<Self, Self::Error> {
        Rle::new(f.height, f.width, f.counts)
    }
}

/// A binary mask, row-major (`data[y·width + x]`), at an image's resolution.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct BinaryMask {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// `width · height` flags, row-major.
    pub data: Vec<bool>,
}

impl BinaryMask {
    /// An empty (all background) mask.
    pub fn new(width: u32, height: u32) -> Self {
        Self { width, height, data: vec![false; width as usize * height as usize] }
    }

    /// The flag at `(x, y)`; `false` outside.
    pub fn get(&self, x: u32, y: u32) -> bool {
        x < self.width && y < self.height && self.data[y as usize * self.width as usize + x as usize]
    }

    /// Sets the flag at `(x, y)`; ignored outside.
    pub fn set(&mut self, x: u32, y: u32, value: bool) {
        if x < self.width && y < self.height {
            self.data[y as usize * self.width as usize + x as usize] = value;
        }
    }

    /// Number of foreground pixels.
    pub fn area_px(&self) -> u64 {
        self.data.iter().filter(|&&b| b).count() as u64
    }

    /// `|A∩B| / |A∪B|`; 0 when both are empty; `None` when the sizes differ.
    pub fn iou(&self, other: &BinaryMask) -> Option<f64> {
        if self.width != other.width || self.height != other.height {
            return None;
        }
        let (mut inter, mut union) = (0u64, 0u64);
        for (&a, &b) in self.data.iter().zip(&other.data) {
            inter += u64::from(a && b);
            union += u64::from(a || b);
        }
        Some(if union == 0 { 0.0 } else { inter as f64 / union as f64 })
    }
}

/// How two masks combine in [`Rle::merge`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Combine {
    Union,
    Intersection,
}

impl Rle {
    /// From run lengths; errors unless they sum to `height · width`.
    pub fn new(height: u32, width: u32, counts: Vec<u32>) -> Result<Self, EvalError> {
        let total: u64 = counts.iter().map(|&c| u64::from(c)).sum();
        let pixels = u64::from(height) * u64::from(width);
        if total != pixels {
            return Err(EvalError::Mask(format!(
                "RLE runs sum to {total} but a {width}×{height} mask has {pixels} pixels"
            )));
        }
        Ok(Self { height, width, counts })
    }

    /// An all-background mask.
    pub fn empty(height: u32, width: u32) -> Self {
        Self { height, width, counts: vec![height.saturating_mul(width)] }
    }

    /// Height, pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// Width, pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// The run lengths (column-major, background first).
    pub fn counts(&self) -> &[u32] {
        &self.counts
    }

    /// Rasterises one polygon `[x0, y0, x1, y1, …]` (pixels) exactly as pycocotools'
    /// `frPyObjects`/`rleFrPoly` does. A trailing odd coordinate is ignored; fewer than
    /// one vertex gives an empty mask.
    pub fn from_polygon(xy: &[f64], height: u32, width: u32) -> Result<Self, EvalError> {
        let n = xy.len() / 2;
        if n == 0 || height == 0 || width == 0 {
            return Ok(Self::empty(height, width));
        }
        if let Some(bad) = xy[..2 * n].iter().find(|v| !v.is_finite() || v.abs() > MAX_POLY_COORD_PX) {
            return Err(EvalError::Mask(format!("polygon coordinate {bad} is not a usable pixel position")));
        }
        // Vertices on the 5× grid, rounded half up by truncation as the C code does.
        let mut vx: Vec<i64> = (0..n).map(|j| i64::from(c_int(POLY_SCALE * xy[2 * j] + 0.5))).collect();
        let mut vy: Vec<i64> = (0..n).map(|j| i64::from(c_int(POLY_SCALE * xy[2 * j + 1] + 0.5))).collect();
        vx.push(vx[0]);
        vy.push(vy[0]);

        // 1. Walk every edge one grid step at a time along its major axis.
        let steps: i64 = (0..n).map(|j| (vx[j] - vx[j + 1]).abs().max((vy[j] - vy[j + 1]).abs()) + 1).sum();
        if steps as usize > MAX_POLY_BOUNDARY_POINTS {
            return Err(EvalError::Mask(format!(
                "polygon outline too long to rasterise ({steps} grid steps)"
            )));
        }
        let mut us: Vec<i64> = Vec::with_capacity(steps as usize);
        let mut vs: Vec<i64> = Vec::with_capacity(steps as usize);
        for j in 0..n {
            let (mut xs, mut ys, mut xe, mut ye) = (vx[j], vy[j], vx[j + 1], vy[j + 1]);
            let dx = (xe - xs).abs();
            let dy = (ys - ye).abs();
            // Step from the lower end of the major axis, but emit points in edge order.
            let flip = (dx >= dy && xs > xe) || (dx < dy && ys > ye);
            if flip {
                std::mem::swap(&mut xs, &mut xe);
                std::mem::swap(&mut ys, &mut ye);
            }
            if dx >= dy {
                // A zero-length edge gives 0/0 = NaN here, as in C; that point never sits
                // at a column change, so its (garbage) row is never read.
                let slope = (ye - ys) as f64 / dx as f64;
                for d in 0..=dx {
                    let t = if flip { dx - d } else { d };
                    us.push(t + xs);
                    vs.push(i64::from(c_int(ys as f64 + slope * t as f64 + 0.5)));
                }
            } else {
                let slope = (xe - xs) as f64 / dy as f64;
                for d in 0..=dy {
                    let t = if flip { dy - d } else { d };
                    vs.push(t + ys);
                    us.push(i64::from(c_int(xs as f64 + slope * t as f64 + 0.5)));
                }
            }
        }

        // 2. Where the walk changes column, a pixel column boundary is crossed: keep the
        //    crossings that land on a pixel centre column, as toggle positions.
        let h = u64::from(height);
        let mut toggles: Vec<u64> = Vec::new();
        for j in 1..us.len() {
            if us[j] == us[j - 1] {
                continue;
            }
            let col = if us[j] < us[j - 1] { us[j] } else { us[j] - 1 };
            let xd = (col as f64 + 0.5) / POLY_SCALE - 0.5;
            if xd.floor() != xd || xd < 0.0 || xd > f64::from(width) - 1.0 {
                continue;
            }
            let row = vs[j].min(vs[j - 1]);
            let yd = ((row as f64 + 0.5) / POLY_SCALE - 0.5).clamp(0.0, f64::from(height)).ceil();
            toggles.push(xd as u64 * h + yd as u64);
        }

        // 3. Sorted toggles → run lengths; an empty run between two runs joins them.
        toggles.push(h * u64::from(width));
        toggles.sort_unstable();
        let mut prev = 0u64;
        let diffs: Vec<u64> = toggles
            .iter()
            .map(|&t| {
                let d = t - prev;
                prev = t;
                d
            })
            .collect();
        let mut counts: Vec<u64> = vec![diffs[0]];
        let mut j = 1;
        while j < diffs.len() {
            if diffs[j] > 0 {
                counts.push(diffs[j]);
                j += 1;
            } else {
                j += 1;
                if j < diffs.len() {
                    if let Some(last) = counts.last_mut() {
                        *last += diffs[j];
                    }
                    j += 1;
                }
            }
        }
        let counts = counts.into_iter().map(|c| u32::try_from(c).unwrap_or(u32::MAX)).collect();
        Self::new(height, width, counts)
    }

    /// Rasterises a COCO polygon list (one object in several parts) as the union of its
    /// parts, as pycocotools' `annToRLE` does. pycocotools reads a list whose *first*
    /// part has exactly 4 numbers as a list of boxes `[x, y, w, h]`; so do we (and refuse
    /// such a list if another part is not a box). Otherwise every part is a polygon, a
    /// 4-number one included (a 2-vertex polygon: a line, usually empty).
    pub fn from_polygons(parts: &[Vec<f64>], height: u32, width: u32) -> Result<Self, EvalError> {
        let boxes = parts.first().is_some_and(|p| p.len() == 4);
        let mut merged: Option<Rle> = None;
        for part in parts {
            let rle = if boxes {
                let &[x, y, w, h] = part.as_slice() else {
                    return Err(EvalError::Mask("a box list holds a part that is not [x, y, w, h]".into()));
                };
                Self::from_box(&BoxXywh { x, y, w, h }, height, width)?
            } else {
                Self::from_polygon(part, height, width)?
            };
            merged = Some(match merged {
                None => rle,
                Some(m) => m.merge(&rle, Combine::Union)?,
            });
        }
        Ok(merged.unwrap_or_else(|| Self::empty(height, width)))
    }

    /// Rasterises a box as pycocotools' `frBbox` does (the polygon of its corners).
    pub fn from_box(b: &BoxXywh, height: u32, width: u32) -> Result<Self, EvalError> {
        let (x1, y1, x2, y2) = (b.x, b.y, b.x + b.w, b.y + b.h);
        Self::from_polygon(&[x1, y1, x1, y2, x2, y2, x2, y1], height, width)
    }

    /// Decodes COCO's compressed RLE string (`counts` as a string): 5 bits per character
    /// offset by 48, continuation bit 0x20, sign bit 0x10, runs from the third on stored
    /// as differences to the run two before.
    pub fn from_compressed(s: &str, height: u32, width: u32) -> Result<Self, EvalError> {
        let bytes = s.as_bytes();
        let mut counts: Vec<u32> = Vec::new();
        let mut p = 0;
        while p < bytes.len() {
            let mut x: i64 = 0;
            let mut k = 0;
            loop {
                let Some(&byte) = bytes.get(p) else {
                    return Err(EvalError::Mask("compressed RLE string ends inside a number".into()));
                };
                if k > 12 {
                    return Err(EvalError::Mask("compressed RLE number too long".into()));
                }
                let c = i64::from(byte) - 48;
                x |= (c & 0x1f) << (5 * k);
                p += 1;
                k += 1;
                if c & 0x20 == 0 {
                    if c & 0x10 != 0 {
                        x |= -1i64 << (5 * k);
                    }
                    break;
                }
            }
            if counts.len() > 2 {
                x += i64::from(counts[counts.len() - 2]);
            }
            let run = u32::try_from(x)
                .map_err(|_| EvalError::Mask(format!("compressed RLE decodes to an invalid run {x}")))?;
            counts.push(run);
        }
        Self::new(height, width, counts)
    }

    /// Encodes as COCO's compressed RLE string (the inverse of [`Rle::from_compressed`]).
    pub fn to_compressed(&self) -> String {
        let mut out = String::new();
        for (i, &c) in self.counts.iter().enumerate() {
            let mut x = i64::from(c);
            if i > 2 {
                x -= i64::from(self.counts[i - 2]);
            }
            loop {
                let mut c = x & 0x1f;
                x >>= 5;
                let more = if c & 0x10 != 0 { x != -1 } else { x != 0 };
                if more {
                    c |= 0x20;
                }
                out.push(char::from((c + 48) as u8));
                if !more {
                    break;
                }
            }
        }
        out
    }

    /// From a row-major binary mask.
    pub fn from_mask(mask: &BinaryMask) -> Self {
        let mut counts = Vec::new();
        let mut current = false;
        let mut run = 0u32;
        for x in 0..mask.width {
            for y in 0..mask.height {
                let v = mask.get(x, y);
                if v != current {
                    counts.push(run);
                    run = 0;
                    current = v;
                }
                run += 1;
            }
        }
        counts.push(run);
        Self { height: mask.height, width: mask.width, counts }
    }

    /// Decodes to a row-major binary mask.
    pub fn to_mask(&self) -> BinaryMask {
        let mut mask = BinaryMask::new(self.width, self.height);
        let h = u64::from(self.height);
        if h == 0 {
            return mask;
        }
        let mut pos = 0u64;
        for (i, &c) in self.counts.iter().enumerate() {
            if i % 2 == 1 {
                for p in pos..pos + u64::from(c) {
                    mask.set((p / h) as u32, (p % h) as u32, true);
                }
            }
            pos += u64::from(c);
        }
        mask
    }

    /// Number of foreground pixels.
    pub fn area_px(&self) -> u64 {
        self.counts.iter().skip(1).step_by(2).map(|&c| u64::from(c)).sum()
    }

    /// Bounding box of the foreground, whole pixels `[x, y, w, h]` as pycocotools'
    /// `toBbox`; all zero when empty.
    pub fn bbox(&self) -> BoxXywh {
        let h = u64::from(self.height);
        let (mut x_min, mut y_min, mut x_max, mut y_max) = (u64::MAX, u64::MAX, 0u64, 0u64);
        let mut pos = 0u64;
        let mut any = false;
        // pycocotools ignores a trailing background run and reads each foreground run
        // from its first pixel to `start + len − 1`; a run crossing a column spans all rows.
        let even = self.counts.len() / 2 * 2;
        for (i, &c) in self.counts[..even].iter().enumerate() {
            if i % 2 == 1 {
                let first = pos;
                let last = (pos + u64::from(c)).saturating_sub(1);
                let (x0, y0) = (first / h, first % h);
                let (x1, y1) = (last / h, last % h);
                any = true;
                x_min = x_min.min(x0);
                x_max = x_max.max(x1);
                if x1 > x0 {
                    y_min = 0;
                    y_max = h - 1;
                } else {
                    y_min = y_min.min(y0).min(y1);
                    y_max = y_max.max(y0).max(y1);
                }
            }
            pos += u64::from(c);
        }
        if !any {
            return BoxXywh { x: 0.0, y: 0.0, w: 0.0, h: 0.0 };
        }
        BoxXywh {
            x: x_min as f64,
            y: y_min as f64,
            w: (x_max - x_min + 1) as f64,
            h: (y_max - y_min + 1) as f64,
        }
    }

    /// Union of two masks of the same size.
    pub fn union(&self, other: &Rle) -> Result<Rle, EvalError> {
        self.merge(other, Combine::Union)
    }

    /// Intersection of two masks of the same size.
    pub fn intersection(&self, other: &Rle) -> Result<Rle, EvalError> {
        self.merge(other, Combine::Intersection)
    }

    /// `(|A∩B|, |A∪B|)` in pixels; `None` when the sizes differ.
    pub fn overlap_px(&self, other: &Rle) -> Option<(u64, u64)> {
        if self.height != other.height || self.width != other.width {
            return None;
        }
        let (mut inter, mut union) = (0u64, 0u64);
        walk_runs(&self.counts, &other.counts, |len, a, b| {
            if a && b {
                inter += len;
            }
            if a || b {
                union += len;
            }
        });
        Some((inter, union))
    }

    /// IoU as pycocotools' `maskUtils.iou`: `|D∩G| / |D∪G|`, or `|D∩G| / |D|` when the
    /// ground truth `G` is a crowd region (`self` is the detection `D`); 0 when they do
    /// not intersect; −1 when the sizes differ (never a match).
    pub fn iou(&self, gt: &Rle, gt_is_crowd: bool) -> f64 {
        let Some((inter, union)) = self.overlap_px(gt) else {
            return -1.0;
        };
        if inter == 0 {
            return 0.0;
        }
        let denom = if gt_is_crowd { self.area_px() } else { union };
        inter as f64 / denom as f64
    }

    fn merge(&self, other: &Rle, how: Combine) -> Result<Rle, EvalError> {
        if self.height != other.height || self.width != other.width {
            return Err(EvalError::Mask(format!(
                "cannot combine a {}×{} mask with a {}×{} mask",
                self.width, self.height, other.width, other.height
            )));
        }
        let mut counts: Vec<u32> = vec![0];
        let mut current = false;
        walk_runs(&self.counts, &other.counts, |len, a, b| {
            let v = match how {
                Combine::Union => a || b,
                Combine::Intersection => a && b,
            };
            if v != current {
                counts.push(0);
                current = v;
            }
            if let Some(last) = counts.last_mut() {
                *last += len as u32;
            }
        });
        Ok(Rle { height: self.height, width: self.width, counts })
    }
}

/// Walks two run-length encodings of the same length together, calling `f(len, a, b)`
/// for each stretch where both values are constant.
fn walk_runs(a: &[u32], b: &[u32], mut f: impl FnMut(u64, bool, bool)) {
    let (mut ia, mut ib) = (0usize, 0usize);
    let (mut ra, mut rb) = (0u64, 0u64);
    let (mut va, mut vb) = (true, true); // flipped to false when the first run loads
    loop {
        while ra == 0 && ia < a.len() {
            ra = u64::from(a[ia]);
            ia += 1;
            va = !va;
        }
        while rb == 0 && ib < b.len() {
            rb = u64::from(b[ib]);
            ib += 1;
            vb = !vb;
        }
        if ra == 0 || rb == 0 {
            break;
        }
        let len = ra.min(rb);
        f(len, va, vb);
        ra -= len;
        rb -= len;
    }
}

/// C's `(int)` cast of a double on x86-64: truncation towards zero, and `INT_MIN` for NaN
/// or out-of-range values (the "integer indefinite" value of `cvttsd2si`).
fn c_int(v: f64) -> i32 {
    if v.is_nan() || v >= 2_147_483_648.0 || v <= -2_147_483_649.0 { i32::MIN } else { v.trunc() as i32 }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn rle(h: u32, w: u32, counts: &[u32]) -> Rle {
        Rle::new(h, w, counts.to_vec()).unwrap()
    }

    #[test]
    fn compressed_string_known_values() {
        // pycocotools.mask.encode of a 4×3 mask with column-major runs [1, 2, 3, 6]:
        // runs from the fourth on are differences to the run two before → 1, 2, 3, 6−2.
        let r = rle(4, 3, &[1, 2, 3, 6]);
        assert_eq!(r.to_compressed(), "1234");
        assert_eq!(Rle::from_compressed("1234", 4, 3).unwrap(), r);
        // A 2×2 square at x, y ∈ {1, 2} of a 5×5 mask: runs [6, 2, 3, 2, 12] → "62309".
        let r = rle(5, 5, &[6, 2, 3, 2, 12]);
        assert_eq!(r.to_compressed(), "62309");
        assert_eq!(Rle::from_compressed("62309", 5, 5).unwrap(), r);
        // pycocotools' raster of the square [1.5, 5.5]² in an 8×8 image: "b04400000>".
        let sq = Rle::from_polygon(&[1.5, 1.5, 5.5, 1.5, 5.5, 5.5, 1.5, 5.5], 8, 8).unwrap();
        assert_eq!(sq.to_compressed(), "b04400000>");
    }

    #[test]
    fn compressed_string_round_trips_large_and_negative_differences() {
        let big = rle(100, 100, &[5000, 37, 4900, 63]);
        let s = big.to_compressed();
        assert_eq!(Rle::from_compressed(&s, 100, 100).unwrap(), big);
        assert!(Rle::from_compressed("b", 100, 100).is_err());
    }

    #[test]
    fn runs_must_cover_the_image() {
        assert!(Rle::new(2, 2, vec![1, 2]).is_err());
        assert!(Rle::from_compressed("1234", 4, 4).is_err());
    }

    #[test]
    fn mask_round_trip_is_column_major() {
        let mut m = BinaryMask::new(3, 2);
        m.set(1, 0, true);
        m.set(1, 1, true);
        m.set(2, 1, true);
        let r = Rle::from_mask(&m);
        // columns: x=0 [0,0], x=1 [1,1], x=2 [0,1] → runs 2 bg, 2 fg, 1 bg, 1 fg
        assert_eq!(r.counts(), &[2, 2, 1, 1]);
        assert_eq!(r.to_mask(), m);
        assert_eq!(r.area_px(), 3);
        assert_eq!(r.bbox(), BoxXywh { x: 1.0, y: 0.0, w: 2.0, h: 2.0 });
    }

    #[test]
    fn polygon_square_covers_the_pixels_inside() {
        // A 4×4 square with corners on pixel borders covers pixel centres 2..5 in x and y
        // (pycocotools: frPyObjects([[1.5,1.5, 5.5,1.5, 5.5,5.5, 1.5,5.5]], 8, 8)).
        let r = Rle::from_polygon(&[1.5, 1.5, 5.5, 1.5, 5.5, 5.5, 1.5, 5.5], 8, 8).unwrap();
        let m = r.to_mask();
        assert_eq!(r.area_px(), 16);
        for y in 0..8 {
            for x in 0..8 {
                assert_eq!(m.get(x, y), (2..6).contains(&x) && (2..6).contains(&y), "({x}, {y})");
            }
        }
        assert_eq!(r.bbox(), BoxXywh { x: 2.0, y: 2.0, w: 4.0, h: 4.0 });
    }

    #[test]
    fn polygon_outside_the_image_is_clipped() {
        let r = Rle::from_polygon(&[-10.0, -10.0, 3.5, -10.0, 3.5, 2.5, -10.0, 2.5], 6, 6).unwrap();
        let m = r.to_mask();
        assert_eq!(r.area_px(), 4 * 3);
        assert!(m.get(0, 0) && m.get(3, 2) && !m.get(4, 0) && !m.get(0, 3));
    }

    #[test]
    fn degenerate_polygons_are_empty_or_refused() {
        assert_eq!(Rle::from_polygon(&[], 4, 4).unwrap().area_px(), 0);
        assert_eq!(Rle::from_polygon(&[1.0, 1.0, 1.0, 1.0, 1.0, 1.0], 4, 4).unwrap().area_px(), 0);
        assert!(Rle::from_polygon(&[f64::NAN, 0.0, 1.0, 1.0, 2.0, 0.0], 4, 4).is_err());
    }

    #[test]
    fn union_intersection_and_iou() {
        let a = Rle::from_mask(&BinaryMask { width: 2, height: 2, data: vec![true, true, false, false] });
        let b = Rle::from_mask(&BinaryMask { width: 2, height: 2, data: vec![true, false, true, false] });
        assert_eq!(a.union(&b).unwrap().area_px(), 3);
        assert_eq!(a.intersection(&b).unwrap().area_px(), 1);
        assert_eq!(a.overlap_px(&b), Some((1, 3)));
        assert!((a.iou(&b, false) - 1.0 / 3.0).abs() < 1e-15);
        // Crowd: intersection over the detection's own area.
        assert!((a.iou(&b, true) - 0.5).abs() < 1e-15);
        assert_eq!(a.iou(&Rle::empty(3, 2), false), -1.0);
        let u = a.union(&b).unwrap().to_mask();
        assert_eq!(u.data, vec![true, true, true, false]);
        assert_eq!(a.to_mask().iou(&b.to_mask()), Some(1.0 / 3.0));
    }

    #[test]
    fn four_number_parts_are_boxes() {
        let as_box = Rle::from_polygons(&[vec![1.0, 1.0, 2.0, 2.0]], 5, 5).unwrap();
        let b = Rle::from_box(&BoxXywh { x: 1.0, y: 1.0, w: 2.0, h: 2.0 }, 5, 5).unwrap();
        assert_eq!(as_box, b);
        assert_eq!(b.area_px(), 4);
    }

    #[test]
    fn c_int_truncates_like_x86() {
        assert_eq!(c_int(2.7), 2);
        assert_eq!(c_int(-2.7), -2);
        assert_eq!(c_int(f64::NAN), i32::MIN);
        assert_eq!(c_int(1e12), i32::MIN);
    }
}

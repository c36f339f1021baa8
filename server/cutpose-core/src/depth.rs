//! Aligned depth images in metres and robust depth sampling at a pixel.

/// A depth image aligned to the colour image, metres along the optical axis; `0.0` marks
/// an invalid pixel (no return, or a value that was not finite).
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    width: usize,
    height: usize,
    depth_m: Vec<f32>,
}

impl DepthImage {
    /// Wraps row-major metres; non-finite and negative values become invalid (`0.0`).
    ///
    /// Returns `None` when `depth_m.len() != width * height`.
    pub fn from_metres(width: usize, height: usize, mut depth_m: Vec<f32>) -> Option<Self> {
        if depth_m.len() != width.checked_mul(height)? {
            return None;
        }
        for d in &mut depth_m {
            if !d.is_finite() || *d < 0.0 {
                *d = 0.0;
            }
        }
        Some(Self { width, height, depth_m })
    }

    /// Converts raw 16-bit units (0 = invalid) with `depth_scale` metres per unit.
    pub fn from_u16(width: usize, height: usize, raw: &[u16], depth_scale: f64) -> Option<Self> {
        let depth_m = raw.iter().map(|&r| (f64::from(r) * depth_scale) as f32).collect();
        Self::from_metres(width, height, depth_m)
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Row-major depth in metres (0 = invalid).
    pub fn as_slice(&self) -> &[f32] {
        &self.depth_m
    }

    /// Depth at integer pixel `(u, v)` in metres, `None` outside the image or invalid.
    pub fn get(&self, u: i64, v: i64) -> Option<f32> {
        if u < 0 || v < 0 || u as usize >= self.width || v as usize >= self.height {
            return None;
        }
        let d = self.depth_m[v as usize * self.width + u as usize];
        (d > 0.0).then_some(d)
    }

    /// Valid depths (metres) in the square window of half-size `half_px` around `(u, v)`,
    /// kept only where `accept(depth_m)` holds.
    pub fn window(&self, u: i64, v: i64, half_px: i64, accept: impl Fn(f32) -> bool) -> Vec<f32> {
        let mut out = Vec::with_capacity(((2 * half_px + 1) * (2 * half_px + 1)) as usize);
        for y in v - half_px..=v + half_px {
            for x in u - half_px..=u + half_px {
                if let Some(d) = self.get(x, y).filter(|&d| accept(d)) {
                    out.push(d);
                }
            }
        }
        out
    }
}

/// How a keypoint's depth is sampled: the median of valid depths in a window that starts at
/// `5×5` and widens (`9×9`, `13×13`, …) while it holds fewer than `min_valid` samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthSampling {
    /// Half-size of the first window, pixels (2 → 5×5).
    pub first_half_px: i64,
    /// Half-size added at each widening, pixels (2 → 5×5, 9×9, 13×13).
    pub step_half_px: i64,
    /// Largest half-size tried, pixels.
    pub max_half_px: i64,
    /// Fewest valid samples a window needs.
    pub min_valid: usize,
    /// Valid depth range, metres: shorter and longer readings are ignored.
    pub min_m: f32,
    /// See `min_m`.
    pub max_m: f32,
}

impl Default for DepthSampling {
    fn default() -> Self {
        Self { first_half_px: 2, step_half_px: 2, max_half_px: 10, min_valid: 3, min_m: 0.05, max_m: 10.0 }
    }
}

/// Median of a non-empty set of depths (the lower middle for even counts, so the result is
/// always a depth that was actually measured).
pub fn median_m(values: &mut [f32]) -> Option<f32> {
    if values.is_empty() {
        return None;
    }
    let mid = (values.len() - 1) / 2;
    let (_, m, _) = values.select_nth_unstable_by(mid, f32::total_cmp);
    Some(*m)
}

impl DepthSampling {
    /// Robust depth at `(u, v)` in metres: the median of valid depths in the first window
    /// that has enough of them. `reference_m`, when given (e.g. the fruit surface), guards
    /// against thin structures that read the background: samples more than `behind_m`
    /// behind it are dropped.
    pub fn sample(
        &self,
        depth: &DepthImage,
        u_px: f64,
        v_px: f64,
        guard: Option<BackgroundGuard>,
    ) -> Option<f32> {
        let (u, v) = (u_px.round() as i64, v_px.round() as i64);
        let accept = |d: f32| {
            d >= self.min_m && d <= self.max_m && guard.is_none_or(|g| d <= g.reference_m + g.behind_m)
        };
        let mut half = self.first_half_px;
        while half <= self.max_half_px {
            let mut values = depth.window(u, v, half, accept);
            if values.len() >= self.min_valid {
                return median_m(&mut values);
            }
            half += self.step_half_px.max(1);
        }
        None
    }
}

/// Rejects depth samples far behind a reference surface (thin stems over background).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BackgroundGuard {
    /// Depth of the reference surface, metres.
    pub reference_m: f32,
    /// How far behind the reference a sample may lie, metres.
    pub behind_m: f32,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat(w: usize, h: usize, d: f32) -> DepthImage {
        DepthImage::from_metres(w, h, vec![d; w * h]).expect("size")
    }

    #[test]
    fn invalid_values_become_zero_and_size_is_checked() {
        let d = DepthImage::from_metres(2, 1, vec![f32::NAN, -1.0]).expect("size");
        assert_eq!(d.get(0, 0), None);
        assert_eq!(d.get(1, 0), None);
        assert!(DepthImage::from_metres(2, 2, vec![0.0; 3]).is_none());
    }

    #[test]
    fn u16_depth_is_scaled() {
        let d = DepthImage::from_u16(1, 1, &[1234], 0.0001).expect("size");
        assert!((d.get(0, 0).expect("valid") - 0.1234).abs() < 1e-6);
    }

    #[test]
    fn median_of_window_ignores_holes_and_outliers() {
        let mut d = flat(9, 9, 0.5);
        let mut raw = d.as_slice().to_vec();
        raw[4 * 9 + 4] = 3.0; // one outlier at the centre
        raw[4 * 9 + 5] = 0.0; // one hole
        d = DepthImage::from_metres(9, 9, raw).expect("size");
        let s = DepthSampling::default();
        assert_eq!(s.sample(&d, 4.0, 4.0, None), Some(0.5));
    }

    #[test]
    fn window_widens_when_empty() {
        let mut raw = vec![0.0f32; 21 * 21];
        for v in 0..21 {
            raw[v * 21] = 0.8; // only the left column is valid
        }
        let d = DepthImage::from_metres(21, 21, raw).expect("size");
        let s = DepthSampling::default();
        // At (10,10) the 5x5 and 9x9 windows are empty; the 21x21 one reaches column 0.
        assert_eq!(s.sample(&d, 10.0, 10.0, None), Some(0.8));
        let narrow = DepthSampling { max_half_px: 6, ..s };
        assert_eq!(narrow.sample(&d, 10.0, 10.0, None), None);
    }

    #[test]
    fn background_guard_drops_far_samples() {
        let mut raw = vec![1.5f32; 25];
        raw[12] = 0.40;
        raw[13] = 0.41;
        raw[7] = 0.42;
        let d = DepthImage::from_metres(5, 5, raw).expect("size");
        let s = DepthSampling::default();
        assert_eq!(s.sample(&d, 2.0, 2.0, None), Some(1.5));
        let g = BackgroundGuard { reference_m: 0.42, behind_m: 0.1 };
        assert_eq!(s.sample(&d, 2.0, 2.0, Some(g)), Some(0.41));
    }
}

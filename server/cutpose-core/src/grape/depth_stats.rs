//! The depth of a segmented region (SPEC P2 step 4, seed 001 §2.2.4, Figure 11).
//!
//! 1. Holes (depth 0) are filled by a 3×3 median, only where needed (see [`DepthSampler`]).
//! 2. The region's depths are histogrammed in 2 mm bins; the fullest bin is the mode, ties
//!    going to the nearer bin (smaller Z: "closer to the robot", to avoid collisions).
//! 3. The *window* keeps the depths within ±5 cm of the mode (the bin's centre).
//! 4. The *band* is the depth range around the mode that holds 15 % of the window's count on
//!    each side of it: with the window sorted, `p` the middle rank of the mode bin's values
//!    (`(first + end)/2`) and `k = ⌈0.15·n_window⌉`, the band runs from the `(p − k)`-th to
//!    the `(p + k − 1)`-th value (clamped to the window). Centring on the mode bin's middle
//!    rank rather than on its centre value matters for quantised depth (1 mm units put whole
//!    runs of equal values on one side of a 2 mm bin's centre). The band is a **range of
//!    depths**: every window value inside it counts, so equal depths are never split by
//!    their order in memory.
//! 5. Z = mean of the band's depths; X, Y = mean of the band pixels deprojected each with
//!    its own depth (pixel centres at integer coordinates, the intrinsics' convention).

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::camera::CameraIntrinsics;
use crate::depth::DepthImage;

/// Why a region has no depth.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DepthStatError {
    /// None of the region's pixels had a valid depth, even after hole filling.
    #[error("no valid depth in the region ({pixels} pixels)")]
    NoValidDepth {
        /// Pixels in the region.
        pixels: usize,
    },
    /// A statistic parameter is out of range (bin or window not positive, band not in (0, 1]).
    #[error("invalid depth-statistic parameters: {0}")]
    InvalidParams(&'static str),
}

/// The parameters of the region depth statistic (seed 001's values by default).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DepthStatParams {
    /// Histogram bin width, metres (2 mm).
    pub bin_m: f64,
    /// Half-width of the window around the mode, metres (5 cm).
    pub window_m: f64,
    /// Fraction of the window's count taken on each side of the mode (0.15).
    pub band_fraction: f64,
}

impl Default for DepthStatParams {
    fn default() -> Self {
        Self { bin_m: 0.002, window_m: 0.05, band_fraction: 0.15 }
    }
}

impl DepthStatParams {
    /// Checks the bin and window are positive and finite and the band fraction is in (0, 1].
    pub fn validate(&self) -> Result<(), DepthStatError> {
        if !(self.bin_m.is_finite() && self.bin_m > 0.0) {
            return Err(DepthStatError::InvalidParams("bin_m must be positive"));
        }
        if !(self.window_m.is_finite() && self.window_m >= 0.0) {
            return Err(DepthStatError::InvalidParams("window_m must be finite and not negative"));
        }
        if !(self.band_fraction > 0.0 && self.band_fraction <= 1.0) {
            return Err(DepthStatError::InvalidParams("band_fraction must be in (0, 1]"));
        }
        Ok(())
    }
}

/// The Z statistic of a set of depths.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ZStat {
    /// Centre of the mode bin, metres.
    pub mode_m: f64,
    /// Values in the mode bin.
    pub mode_count: usize,
    /// Window bounds (mode ± window), metres.
    pub window_m: [f64; 2],
    /// Values in the window.
    pub window_count: usize,
    /// Band bounds (inclusive), metres.
    pub band_m: [f64; 2],
    /// Values in the band.
    pub band_count: usize,
    /// Mean of the band: the region's Z, metres.
    pub z_m: f64,
}

impl ZStat {
    /// Whether `z_m` lies in the band.
    pub fn in_band(&self, z_m: f64) -> bool {
        z_m >= self.band_m[0] && z_m <= self.band_m[1]
    }

    /// Whether `z_m` lies in the window.
    pub fn in_window(&self, z_m: f64) -> bool {
        z_m >= self.window_m[0] && z_m <= self.window_m[1]
    }
}

/// The Z statistic of `depths_m` (metres, all valid and finite), sorted in place.
pub fn z_statistic(depths_m: &mut [f64], params: &DepthStatParams) -> Result<ZStat, DepthStatError> {
    params.validate()?;
    if depths_m.is_empty() {
        return Err(DepthStatError::NoValidDepth { pixels: 0 });
    }
    depths_m.sort_unstable_by(f64::total_cmp);
    // Sorted values make each bin a run; the first fullest run is the nearest mode.
    let bin_of = |z: f64| (z / params.bin_m).floor() as i64;
    let (mut best_bin, mut best_count) = (bin_of(depths_m[0]), 0usize);
    let mut i = 0;
    while i < depths_m.len() {
        let bin = bin_of(depths_m[i]);
        let run = depths_m[i..].iter().take_while(|&&z| bin_of(z) == bin).count();
        if run > best_count {
            (best_bin, best_count) = (bin, run);
        }
        i += run;
    }
    let mode_m = (best_bin as f64 + 0.5) * params.bin_m;
    let window = [mode_m - params.window_m, mode_m + params.window_m];
    let lo = depths_m.partition_point(|&z| z < window[0]);
    let hi = depths_m.partition_point(|&z| z <= window[1]);
    let win = &depths_m[lo..hi];
    // The mode bin lies inside the window (half a bin from its centre), so `win` is never
    // empty; the guard keeps the indexing below panic-free whatever the parameters.
    if win.is_empty() {
        return Err(DepthStatError::NoValidDepth { pixels: depths_m.len() });
    }
    let n = win.len();
    let k = ((params.band_fraction * n as f64).ceil() as usize).clamp(1, n);
    let first = win.partition_point(|&z| bin_of(z) < best_bin);
    let end = win.partition_point(|&z| bin_of(z) <= best_bin);
    let p = (first + end) / 2;
    let band = [win[p.saturating_sub(k)], win[(p + k).min(n) - 1]];
    let b_lo = win.partition_point(|&z| z < band[0]);
    let b_hi = win.partition_point(|&z| z <= band[1]);
    let band_values = &win[b_lo..b_hi];
    let z_m = band_values.iter().sum::<f64>() / band_values.len() as f64;
    Ok(ZStat {
        mode_m,
        mode_count: best_count,
        window_m: window,
        window_count: n,
        band_m: band,
        band_count: band_values.len(),
        z_m,
    })
}

/// One pixel of a region with its (hole-filled) depth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelDepth {
    /// Column, pixels.
    pub u_px: u32,
    /// Row, pixels.
    pub v_px: u32,
    /// Depth along the optical axis, metres.
    pub z_m: f64,
}

/// The full statistic of a region: Z from the band, X and Y from the band's pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RegionDepth {
    /// The Z statistic.
    pub z: ZStat,
    /// `(X, Y, Z)` in the camera frame, metres.
    #[serde(skip)]
    pub point_in_camera: Point3<f64>,
    /// Mean pixel of the band, `[u, v]`.
    pub band_centroid_px: [f64; 2],
    /// RMS distance of the band's 3D points from their mean, metres.
    pub band_spread_m: f64,
}

/// The statistic of a region's pixels (those without depth are ignored).
///
/// `pixels` is the region's size for the error message when no pixel has depth.
pub fn region_depth(
    samples: &[PixelDepth],
    pixels: usize,
    camera: &CameraIntrinsics,
    params: &DepthStatParams,
) -> Result<RegionDepth, DepthStatError> {
    let mut zs: Vec<f64> = samples.iter().map(|s| s.z_m).collect();
    let z = z_statistic(&mut zs, params).map_err(|e| match e {
        DepthStatError::NoValidDepth { .. } => DepthStatError::NoValidDepth { pixels },
        other => other,
    })?;
    let (mut sx, mut sy, mut su, mut sv, mut n) = (0.0, 0.0, 0.0, 0.0, 0usize);
    let mut sq = 0.0;
    for s in samples.iter().filter(|s| z.in_band(s.z_m)) {
        let p = camera.deproject(f64::from(s.u_px), f64::from(s.v_px), s.z_m);
        sx += p.x;
        sy += p.y;
        sq += p.x * p.x + p.y * p.y + (s.z_m - z.z_m).powi(2);
        su += f64::from(s.u_px);
        sv += f64::from(s.v_px);
        n += 1;
    }
    // `n` equals `z.band_count` ≥ 1: the band was built from these very values.
    let n = n.max(1) as f64;
    let (mx, my) = (sx / n, sy / n);
    Ok(RegionDepth {
        z,
        point_in_camera: Point3::new(mx, my, z.z_m),
        band_centroid_px: [su / n, sv / n],
        band_spread_m: (sq / n - mx * mx - my * my).max(0.0).sqrt(),
    })
}

/// Reads depth for region pixels, filling holes with a 3×3 median **only where needed**.
///
/// Seed 001 runs a 3×3 median filter over the depth image "to interpolate missing depth".
/// Filtering every pixel would also move valid readings at depth edges, and a stem 2–3 px
/// wide would take the background's depth from its neighbours; so valid pixels keep their
/// reading and a hole (0, or outside `[min_m, max_m]`) takes the median of the valid
/// readings among its 8 neighbours when at least `min_valid_neighbours` of them are valid
/// (salt-and-pepper holes), and stays a hole otherwise (large dropouts are not invented).
/// `imageproc::filter::median_filter` works on 8-bit images only, hence this small one.
#[derive(Debug, Clone, Copy)]
pub struct DepthSampler<'a> {
    depth: &'a DepthImage,
    /// Shortest valid depth, metres.
    pub min_m: f32,
    /// Longest valid depth, metres.
    pub max_m: f32,
    /// Fewest valid neighbours (of 8) for a hole to be filled.
    pub min_valid_neighbours: usize,
}

impl<'a> DepthSampler<'a> {
    /// A sampler over `depth` accepting `[min_m, max_m]`.
    pub fn new(depth: &'a DepthImage, min_m: f32, max_m: f32, min_valid_neighbours: usize) -> Self {
        Self { depth, min_m, max_m, min_valid_neighbours }
    }

    fn valid(&self, u: i64, v: i64) -> Option<f32> {
        self.depth.get(u, v).filter(|&d| d >= self.min_m && d <= self.max_m)
    }

    /// Depth at `(u, v)`, metres, hole-filled; `None` when it stays a hole.
    pub fn at(&self, u: u32, v: u32) -> Option<f32> {
        let (u, v) = (i64::from(u), i64::from(v));
        if let Some(d) = self.valid(u, v) {
            return Some(d);
        }
        let mut neighbours = [0f32; 8];
        let mut n = 0;
        for dv in -1..=1 {
            for du in -1..=1 {
                if du == 0 && dv == 0 {
                    continue;
                }
                if let Some(d) = self.valid(u + du, v + dv) {
                    neighbours[n] = d;
                    n += 1;
                }
            }
        }
        if n == 0 || n < self.min_valid_neighbours {
            return None;
        }
        crate::depth::median_m(&mut neighbours[..n])
    }

    /// The pixels of `pixels` that have depth, as samples.
    pub fn samples(&self, pixels: &[(u32, u32)]) -> Vec<PixelDepth> {
        pixels
            .iter()
            .filter_map(|&(u, v)| self.at(u, v).map(|z| PixelDepth { u_px: u, v_px: v, z_m: f64::from(z) }))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn hand_computed_histogram_mode_window_and_band() {
        // Bins of 2 mm: 0.5005, 0.5011, 0.5015 → bin 250 (centre 0.501); 0.5031, 0.5033 → 251;
        // 0.5051 → 252; 0.5601 → 280 (outside the ±5 cm window); 0.7 → far outside.
        let mut z = vec![0.5031, 0.5005, 0.7, 0.5011, 0.5601, 0.5015, 0.5033, 0.5051];
        let s = z_statistic(&mut z, &DepthStatParams::default()).expect("stat");
        assert!(close(s.mode_m, 0.501, 1e-12));
        assert_eq!(s.mode_count, 3);
        // Window [0.451, 0.551]: six values. k = ceil(0.15·6) = 1. The mode bin holds ranks
        // 0..3, middle rank p = 1. Band = [win[0], win[1]] = [0.5005, 0.5011].
        assert_eq!(s.window_count, 6);
        assert_eq!(s.band_m, [0.5005, 0.5011]);
        assert_eq!(s.band_count, 2);
        assert!(close(s.z_m, (0.5005 + 0.5011) / 2.0, 1e-12));
    }

    #[test]
    fn larger_band_takes_fifteen_percent_each_side() {
        // 20 values 1 mm apart from 0.4005: bins of 2 mm each hold 2; the first (nearest)
        // wins the tie: mode 0.401. The window holds all 20 (span 1.9 cm). k = 3; the mode
        // bin holds ranks 0..2, p = 1 → band = [win[0], win[3]] = [0.4005, 0.4035].
        let mut z: Vec<f64> = (0..20).map(|i| 0.4005 + 0.001 * i as f64).collect();
        let s = z_statistic(&mut z, &DepthStatParams::default()).expect("stat");
        assert!(close(s.mode_m, 0.401, 1e-12));
        assert_eq!(s.window_count, 20);
        assert!(close(s.band_m[0], 0.4005, 1e-12) && close(s.band_m[1], 0.4035, 1e-12));
        assert_eq!(s.band_count, 4);
        assert!(close(s.z_m, 0.402, 1e-12));
    }

    #[test]
    fn two_equal_modes_take_the_nearer() {
        let mut z = vec![0.8011, 0.8012, 0.8013, 0.6011, 0.6012, 0.6013];
        let s = z_statistic(&mut z, &DepthStatParams::default()).expect("stat");
        assert!(close(s.mode_m, 0.601, 1e-12), "mode {}", s.mode_m);
        // The window holds the three 0.601x values; p = 1, k = 1: band = [0.6011, 0.6012].
        assert_eq!(s.window_count, 3);
        assert_eq!(s.band_count, 2);
        assert!(close(s.z_m, 0.60115, 1e-12));
    }

    #[test]
    fn quantised_depth_centres_on_the_mode_bin() {
        // 1 mm units: bin [0.520, 0.522) holds 0.520 ×6 and 0.521 ×6 (mode); 0.500 ×2 and
        // 0.540 ×2 lie in the window. n = 16, k = 3, the mode bin holds ranks 2..14, p = 8:
        // band = [win[5], win[10]] = [0.520, 0.521] → every mode-bin value, nothing else.
        let mut z = vec![0.500, 0.500, 0.540, 0.540];
        z.extend([0.5201; 6]);
        z.extend([0.5211; 6]);
        let s = z_statistic(&mut z, &DepthStatParams::default()).expect("stat");
        assert_eq!(s.band_count, 12);
        assert!(close(s.z_m, 0.5206, 1e-12));
    }

    #[test]
    fn equal_depths_are_never_split_by_order() {
        let mut z = vec![0.5; 100];
        let s = z_statistic(&mut z, &DepthStatParams::default()).expect("stat");
        assert_eq!(s.band_count, 100);
        assert_eq!(s.z_m, 0.5);
    }

    #[test]
    fn no_depth_is_an_error_not_nan() {
        assert_eq!(
            z_statistic(&mut [], &DepthStatParams::default()),
            Err(DepthStatError::NoValidDepth { pixels: 0 })
        );
        let depth = DepthImage::from_metres(4, 4, vec![0.0; 16]).expect("size");
        let sampler = DepthSampler::new(&depth, 0.05, 10.0, 4);
        let pixels = [(1, 1), (2, 2)];
        let samples = sampler.samples(&pixels);
        assert!(samples.is_empty());
        let cam = CameraIntrinsics { fx: 600.0, fy: 600.0, cx: 2.0, cy: 2.0, depth_scale: 0.001 };
        let err = region_depth(&samples, pixels.len(), &cam, &DepthStatParams::default());
        assert_eq!(err, Err(DepthStatError::NoValidDepth { pixels: 2 }));
    }

    #[test]
    fn bad_parameters_are_refused() {
        let p = DepthStatParams { bin_m: 0.0, ..Default::default() };
        assert!(matches!(z_statistic(&mut [0.5], &p), Err(DepthStatError::InvalidParams(_))));
        let p = DepthStatParams { band_fraction: 1.5, ..Default::default() };
        assert!(matches!(z_statistic(&mut [0.5], &p), Err(DepthStatError::InvalidParams(_))));
    }

    #[test]
    fn one_pixel_region_gives_its_own_point() {
        let cam = CameraIntrinsics { fx: 600.0, fy: 600.0, cx: 320.0, cy: 240.0, depth_scale: 0.001 };
        let s = [PixelDepth { u_px: 380, v_px: 180, z_m: 0.6 }];
        let r = region_depth(&s, 1, &cam, &DepthStatParams::default()).expect("stat");
        assert!(close(r.point_in_camera.x, 0.06, 1e-12));
        assert!(close(r.point_in_camera.y, -0.06, 1e-12));
        assert_eq!(r.point_in_camera.z, 0.6);
        assert_eq!(r.band_centroid_px, [380.0, 180.0]);
    }

    #[test]
    fn xy_is_the_mean_of_band_pixels_only() {
        let cam = CameraIntrinsics { fx: 500.0, fy: 500.0, cx: 0.0, cy: 0.0, depth_scale: 0.001 };
        // Two pixels at 0.5 m, one background pixel at 0.9 m (outside the window).
        let s = [
            PixelDepth { u_px: 100, v_px: 0, z_m: 0.5 },
            PixelDepth { u_px: 200, v_px: 0, z_m: 0.5 },
            PixelDepth { u_px: 400, v_px: 0, z_m: 0.9 },
        ];
        let r = region_depth(&s, 3, &cam, &DepthStatParams::default()).expect("stat");
        assert!(close(r.point_in_camera.x, 0.15, 1e-12));
        assert_eq!(r.z.band_count, 2);
    }

    #[test]
    fn sampler_fills_isolated_holes_only() {
        #[rustfmt::skip]
        let raw = vec![
            0.5, 0.5, 0.5, 0.0, 0.0,
            0.5, 0.0, 0.6, 0.0, 0.0,
            0.5, 0.6, 0.6, 0.0, 0.0,
        ];
        let depth = DepthImage::from_metres(5, 3, raw).expect("size");
        let s = DepthSampler::new(&depth, 0.05, 10.0, 4);
        // (1,1): neighbours 0.5,0.5,0.5,0.5,0.6,0.5,0.6,0.6 → lower median of 8 = 0.5.
        assert_eq!(s.at(1, 1), Some(0.5));
        // A valid pixel keeps its reading.
        assert_eq!(s.at(2, 1), Some(0.6));
        // (3,1): valid neighbours 0.5 (2,0), 0.6 (2,1), 0.6 (2,2): 3 < 4 → stays a hole.
        assert_eq!(s.at(3, 1), None);
        // Corner at the border (4,0): no valid neighbour.
        assert_eq!(s.at(4, 0), None);
    }
}

//! A fruit's points: the depth pixels under its mask, denoised by distance to the cloud's
//! centre, checked for count and balance, then spatially downsampled (seed 004, "points
//! denoising").

use nalgebra::{Point3, Vector3};
use rustc_hash::FxHashMap;

use super::{AppleParams, FruitReason};
use crate::camera::CameraIntrinsics;
use crate::depth::DepthImage;

/// The camera-frame points (metres) of the pixels `(u, v)` that have a valid depth within
/// `[min_depth_m, max_depth_m]`.
pub fn points_under_mask(
    depth: &DepthImage,
    camera: &CameraIntrinsics,
    pixels: impl IntoIterator<Item = (usize, usize)>,
    min_depth_m: f64,
    max_depth_m: f64,
) -> Vec<Point3<f64>> {
    pixels
        .into_iter()
        .filter_map(|(u, v)| {
            let z = f64::from(depth.get(u as i64, v as i64)?);
            (z >= min_depth_m && z <= max_depth_m).then(|| camera.deproject(u as f64, v as f64, z))
        })
        .collect()
}

/// Component-wise median: a centre that background pixels caught by the mask cannot drag.
fn median_point(points: &[Point3<f64>]) -> Point3<f64> {
    let axis = |k: usize| {
        let mut v: Vec<f64> = points.iter().map(|p| p[k]).collect();
        let mid = v.len() / 2;
        *v.select_nth_unstable_by(mid, f64::total_cmp).1
    };
    Point3::new(axis(0), axis(1), axis(2))
}

fn centroid(points: &[Point3<f64>]) -> Point3<f64> {
    let sum = points.iter().fold(Vector3::zeros(), |acc, p| acc + p.coords);
    Point3::from(sum / points.len().max(1) as f64)
}

/// Seed 004's distance denoising: points far from the cloud's centre are outliers.
///
/// The seed names the rule, not its constants. Two passes: the first measures distances
/// from the component-wise median (the mean would be pulled by background pixels the mask
/// bleeds onto), the second from the centroid of the survivors. Each drops points farther
/// than `mean + denoise_sigma · std` of the distances, and every point farther than
/// `2 · radius_max_m` (no two points of one fruit are farther apart than its diameter).
pub fn denoise_by_centroid(points: &[Point3<f64>], params: &AppleParams) -> Vec<Point3<f64>> {
    let mut kept = points.to_vec();
    for pass in 0..2 {
        if kept.len() < 4 {
            break;
        }
        let centre = if pass == 0 { median_point(&kept) } else { centroid(&kept) };
        let d: Vec<f64> = kept.iter().map(|p| (p - centre).norm()).collect();
        let n = d.len() as f64;
        let mean = d.iter().sum::<f64>() / n;
        let std = (d.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
        let limit = (mean + params.denoise_sigma * std).min(2.0 * params.radius_max_m);
        kept = kept.into_iter().zip(&d).filter(|(_, d)| **d <= limit).map(|(p, _)| p).collect();
    }
    kept
}

/// Extents along X, Y, Z between the 5th and 95th percentiles, metres (robust to the few
/// outliers denoising leaves).
pub fn robust_extents_m(points: &[Point3<f64>]) -> [f64; 3] {
    let mut out = [0.0; 3];
    if points.is_empty() {
        return out;
    }
    let mut v = vec![0.0; points.len()];
    let rank = |q: f64| ((points.len() - 1) as f64 * q).round() as usize;
    let (lo, hi) = (rank(0.05), rank(0.95));
    for (k, e) in out.iter_mut().enumerate() {
        v.iter_mut().zip(points).for_each(|(x, p)| *x = p[k]);
        // Two selections (linear) rather than a sort: the values at the ranks are the same.
        let low = *v.select_nth_unstable_by(lo, f64::total_cmp).1;
        let high = *v[lo..].select_nth_unstable_by(hi - lo, f64::total_cmp).1;
        *e = high - low;
    }
    out
}

/// The seed's rejection of fruit "without the sufficient number of points or [with]
/// severely in-balance length on X, Y, Z axis": too few points, or the smallest robust
/// extent below `min_extent_ratio` of the largest (a cap seen from the front has
/// `ez / ex ≈ 0.5`; a leaf or wall caught by the mask is nearly flat).
pub fn check_points(points: &[Point3<f64>], params: &AppleParams) -> Result<(), FruitReason> {
    if points.len() < params.min_points {
        return Err(FruitReason::TooFewPoints { points: points.len(), min: params.min_points });
    }
    let e = robust_extents_m(points);
    let largest = e.iter().copied().fold(0.0, f64::max);
    let smallest = e.iter().copied().fold(f64::INFINITY, f64::min);
    let ratio = if largest > 0.0 { smallest / largest } else { 0.0 };
    if ratio < params.min_extent_ratio {
        return Err(FruitReason::Unbalanced { extents_m: e, ratio, min: params.min_extent_ratio });
    }
    Ok(())
}

/// `floor(t) as i64` (saturating, NaN → 0) by a truncating conversion and a compare:
/// `f64::floor` is a libm call on baseline x86-64.
fn floor_i64(t: f64) -> i64 {
    let i = t as i64;
    i.saturating_sub(i64::from(i as f64 > t))
}

/// Spatial downsampling: the mean of the points in each `voxel_m` cube, then an even stride
/// down to at most `max_points`. Averaging within a voxel also evens out the sampling
/// density, so the points stand for the surface by area rather than by pixel.
pub fn voxel_downsample(points: &[Point3<f64>], voxel_m: f64, max_points: usize) -> Vec<Point3<f64>> {
    let mut out: Vec<Point3<f64>> = if voxel_m > 0.0 {
        // Voxel → its slot in `sums`, in the order voxels are first met.
        let mut slots: FxHashMap<[i64; 3], usize> = FxHashMap::default();
        slots.reserve(points.len() / 2);
        let mut sums: Vec<(Vector3<f64>, u32)> = Vec::new();
        for p in points {
            let key = [0, 1, 2].map(|k| floor_i64(p[k] / voxel_m));
            let slot = *slots.entry(key).or_insert_with(|| {
                sums.push((Vector3::zeros(), 0));
                sums.len() - 1
            });
            sums[slot].0 += p.coords;
            sums[slot].1 += 1;
        }
        sums.iter().map(|(s, n)| Point3::from(s / f64::from(*n))).collect()
    } else {
        points.to_vec()
    };
    if out.len() > max_points.max(1) {
        let stride = out.len().div_ceil(max_points.max(1));
        out = out.into_iter().step_by(stride).collect();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cap(n: usize, radius: f64, centre: Point3<f64>) -> Vec<Point3<f64>> {
        // A front hemisphere (towards the camera, −z) on a Fibonacci lattice.
        (0..n)
            .map(|i| {
                let z = -(i as f64 + 0.5) / n as f64;
                let r = (1.0 - z * z).sqrt();
                let a = i as f64 * 2.399_963;
                centre + Vector3::new(r * a.cos(), r * a.sin(), z) * radius
            })
            .collect()
    }

    #[test]
    fn denoise_drops_background_points_caught_by_the_mask() {
        let c = Point3::new(0.0, 0.0, 0.5);
        let mut pts = cap(400, 0.04, c);
        let fruit = pts.len();
        pts.extend((0..60).map(|i| Point3::new(0.001 * f64::from(i % 8), 0.0, 0.85)));
        let kept = denoise_by_centroid(&pts, &AppleParams::default());
        assert!(kept.iter().all(|p| p.z < 0.6), "background survived");
        assert!(kept.len() >= fruit * 9 / 10, "lost fruit points: {}", kept.len());
    }

    #[test]
    fn too_few_and_flat_clouds_are_rejected_with_their_reason() {
        let params = AppleParams::default();
        let c = Point3::new(0.0, 0.0, 0.5);
        assert!(matches!(
            check_points(&cap(10, 0.04, c), &params),
            Err(FruitReason::TooFewPoints { points: 10, .. })
        ));
        assert!(check_points(&cap(400, 0.04, c), &params).is_ok());
        let flat: Vec<_> = (0..400)
            .map(|i| Point3::new(0.001 * f64::from(i % 20), 0.001 * f64::from(i / 20), 0.5))
            .collect();
        assert!(matches!(check_points(&flat, &params), Err(FruitReason::Unbalanced { .. })));
    }

    #[test]
    fn the_integer_floor_is_floor() {
        for i in -3000..3000 {
            let t = f64::from(i) * 0.0137;
            assert_eq!(floor_i64(t), t.floor() as i64, "{t}");
        }
        for t in [0.0, -0.0, 1.0, -1.0, -1e-300, 1e18, -1e18, 1e300, -1e300] {
            assert_eq!(floor_i64(t), t.floor() as i64, "{t}");
        }
        assert_eq!(floor_i64(f64::NAN), 0);
    }

    #[test]
    fn downsampling_averages_voxels_and_caps_the_count() {
        let pts =
            vec![Point3::new(0.0001, 0.0, 0.5), Point3::new(0.0009, 0.0, 0.5), Point3::new(0.01, 0.0, 0.5)];
        let d = voxel_downsample(&pts, 0.002, 10);
        assert_eq!(d.len(), 2);
        assert!((d[0].x - 0.0005).abs() < 1e-12);
        let many = cap(5000, 0.04, Point3::new(0.0, 0.0, 0.5));
        assert!(voxel_downsample(&many, 0.0, 2000).len() <= 2000);
    }
}

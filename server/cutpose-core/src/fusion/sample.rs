//! The naive fusion: each keypoint lifted by the median depth of a small window (5×5,
//! widening when empty), guarded against the background behind the fruit. Seed 003's
//! method, kept as `depth_fusion = "sample"` for comparison.

use nalgebra::Point3;

use super::{
    FusedPedicel, FusionDiagnostics, FusionError, FusionParams, KEYPOINT_NAMES, METHOD_SAMPLE,
    PedicelObservation, pedicel::reliability, refine::KeypointSpread, usable,
};
use crate::camera::CameraIntrinsics;
use crate::depth::{BackgroundGuard, DepthImage, DepthSampling, median_m};

/// A keypoint lifted by the median of its window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeypointSample {
    /// The keypoint at the median depth, camera frame, metres.
    pub point: Point3<f64>,
    /// Valid depths in the window used.
    pub count: usize,
    /// Robust spread (1.4826 · MAD) of those depths, metres.
    pub depth_spread_m: f64,
}

/// Samples the depth at `uv` as [`DepthSampling::sample`] does (same windows, same guard,
/// same median), also returning how many depths the window held and their spread.
pub fn sample_keypoint(
    depth: &DepthImage,
    camera: &CameraIntrinsics,
    uv: [f64; 2],
    sampling: &DepthSampling,
    guard: Option<BackgroundGuard>,
) -> Option<KeypointSample> {
    let (u, v) = (uv[0].round() as i64, uv[1].round() as i64);
    let accept = |d: f32| {
        d >= sampling.min_m && d <= sampling.max_m && guard.is_none_or(|g| d <= g.reference_m + g.behind_m)
    };
    let mut half = sampling.first_half_px;
    while half <= sampling.max_half_px {
        let mut values = depth.window(u, v, half, accept);
        if values.len() >= sampling.min_valid {
            let z = f64::from(median_m(&mut values)?);
            let mut dev: Vec<f32> = values.iter().map(|&d| (f64::from(d) - z).abs() as f32).collect();
            let mad = f64::from(median_m(&mut dev).unwrap_or(0.0));
            return Some(KeypointSample {
                point: camera.deproject(uv[0], uv[1], z),
                count: values.len(),
                depth_spread_m: 1.4826 * mad,
            });
        }
        half += sampling.step_half_px.max(1);
    }
    None
}

/// The fruit's front surface: the fruit-centre keypoint (else the box centre) sampled.
pub(crate) fn sample_fruit(
    depth: &DepthImage,
    camera: &CameraIntrinsics,
    obs: &PedicelObservation,
    params: &FusionParams,
) -> Option<KeypointSample> {
    let fruit_uv = usable(depth, obs.fruit_center_uv).unwrap_or_else(|| {
        let (x, y) = obs.bbox.center();
        [f64::from(x), f64::from(y)]
    });
    usable(depth, Some(fruit_uv)).and_then(|uv| sample_keypoint(depth, camera, uv, &params.sampling, None))
}

/// The background guard referenced on the fruit's front surface.
pub(crate) fn fruit_guard(fruit: Option<&KeypointSample>, params: &FusionParams) -> Option<BackgroundGuard> {
    fruit.map(|f| BackgroundGuard {
        reference_m: f.point.z as f32,
        behind_m: params.background_behind_m as f32,
    })
}

/// The `sample` fusion of one target.
pub fn sample_pedicel(
    depth: &DepthImage,
    camera: &CameraIntrinsics,
    obs: &PedicelObservation,
    params: &FusionParams,
) -> Result<FusedPedicel, FusionError> {
    let sampling = &params.sampling;
    let fruit = sample_fruit(depth, camera, obs, params);
    let guard = fruit_guard(fruit.as_ref(), params);
    let lift = |keypoint: usize, uv: [f64; 2]| {
        sample_keypoint(depth, camera, uv, sampling, guard)
            .ok_or(FusionError::NoDepth { keypoint: KEYPOINT_NAMES[keypoint] })
    };
    let a = lift(1, obs.abscission_uv)?;
    let c = lift(2, obs.calyx_uv)?;
    let branch = usable(depth, obs.branch_uv).and_then(|uv| lift(0, uv).ok()).map(|s| s.point);
    let fruit_center = obs.fruit_center_uv.and(fruit).map(|f| f.point);

    let along = a.point - c.point;
    let length_m = along.norm();
    if !length_m.is_finite() || length_m < 1e-6 {
        return Err(FusionError::Degenerate("abscission and calyx sample to the same 3D point"));
    }
    let direction = along / length_m;
    let cut_point = c.point + along * 0.5;

    // The median of n samples has a sigma of about 1.25·spread/√n.
    let sigma = |s: &KeypointSample| {
        (1.2533 * s.depth_spread_m / (s.count as f64).sqrt()).max(params.min_depth_sigma_m)
    };
    let (sa, sc) = (sigma(&a), sigma(&c));
    let length_px = ((obs.abscission_uv[0] - obs.calyx_uv[0]).powi(2)
        + (obs.abscission_uv[1] - obs.calyx_uv[1]).powi(2))
    .sqrt()
    .max(1.0);
    let spread = KeypointSpread::prior(obs, params);
    let kp_dir = spread.perp_var_px2.sqrt() / length_px;
    let direction_std_deg = ((sa * sa + sc * sc).sqrt() / length_m).atan().hypot(kp_dir).to_degrees();
    let kp_pos = spread.pos_var_px2.sqrt() * cut_point.z / camera.fx.min(camera.fy);
    let position_std_m = ((sa * sa + sc * sc) / 4.0 + kp_pos * kp_pos).sqrt();
    let support_px = a.count + c.count;
    let unreliable = reliability(params, direction_std_deg, position_std_m, support_px, Vec::new());
    Ok(FusedPedicel {
        abscission: a.point,
        calyx: c.point,
        branch,
        fruit_center,
        direction,
        cut_point,
        fruit: None,
        calyx_hidden: None,
        direction_std_deg,
        position_std_m,
        support_px,
        unreliable,
        method: METHOD_SAMPLE,
        refined_uv: [None; 4],
        diagnostics: FusionDiagnostics::default(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::boxes::BBox;
    use crate::fusion::{DepthFusion, fuse_pedicel};

    fn camera() -> CameraIntrinsics {
        CameraIntrinsics { fx: 600.0, fy: 600.0, cx: 320.0, cy: 240.0, depth_scale: 0.001 }
    }

    fn observation() -> PedicelObservation {
        PedicelObservation {
            branch_uv: None,
            abscission_uv: [100.0, 60.0],
            calyx_uv: [100.0, 80.0],
            fruit_center_uv: Some([100.0, 120.0]),
            scores: [0.9; 4],
            sigma_px: None,
            bbox: BBox { x1: 60.0, y1: 55.0, x2: 140.0, y2: 160.0 },
            mask: None,
        }
    }

    #[test]
    fn sampler_lifts_each_keypoint_by_its_window_median() {
        // Depth 0.50 m at and below the calyx row, 0.49 m above it; background at 1.5 m in a
        // column beside the abscission that the guard must reject.
        let (w, h) = (200, 200);
        let mut raw = vec![0.0f32; w * h];
        for v in 0..h {
            for u in 0..w {
                raw[v * w + u] = if v < 70 { 0.49 } else { 0.50 };
                if (101..=102).contains(&u) && v < 70 {
                    raw[v * w + u] = 1.5;
                }
            }
        }
        let depth = DepthImage::from_metres(w, h, raw).expect("size");
        let fused =
            fuse_pedicel(&depth, &camera(), &observation(), DepthFusion::Sample, &FusionParams::default())
                .expect("fused");
        assert_eq!(fused.method, METHOD_SAMPLE);
        assert!((fused.calyx.z - 0.50).abs() < 1e-6);
        assert!((fused.abscission.z - 0.49).abs() < 1e-6, "guard rejects the background column");
        assert!((fused.abscission - camera().deproject(100.0, 60.0, 0.49)).norm() < 1e-6);
        assert!((fused.cut_point - (fused.calyx + (fused.abscission - fused.calyx) * 0.5)).norm() < 1e-12);
        assert!((fused.direction.norm() - 1.0).abs() < 1e-12);
        assert_eq!(fused.support_px, 15 + 25, "10 background samples dropped at the abscission");
        assert!(fused.is_finite());
    }

    #[test]
    fn sampler_reports_missing_depth_as_an_error() {
        let depth = DepthImage::from_metres(200, 200, vec![0.0; 200 * 200]).expect("size");
        let err =
            fuse_pedicel(&depth, &camera(), &observation(), DepthFusion::Sample, &FusionParams::default())
                .expect_err("no depth");
        assert_eq!(err, FusionError::NoDepth { keypoint: "abscission" });
    }
}

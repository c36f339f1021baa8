//! Robust 3D line fit: RANSAC (MSAC with a known threshold, least median of squares
//! without one) then Tukey-weighted principal axis, optionally constrained to a plane
//! through the camera centre — the plane that holds two keypoint rays, or the rays of a
//! segmented stem's 2D axis.

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

use crate::camera::CameraIntrinsics;

/// Constants of [`fit_line_robust`].
#[derive(Debug, Clone, PartialEq)]
pub struct LineFitParams {
    /// RANSAC hypotheses tried (default 64).
    pub ransac_iterations: usize,
    /// Largest distance from the line of an inlier, metres; `None` (default) derives it from
    /// the least-median residual (2.5 robust sigmas), so it adapts to the depth noise.
    pub inlier_threshold_m: Option<f64>,
    /// Fewest inliers of an accepted fit (default 5).
    pub min_inliers: usize,
    /// Unit normal of a plane through the camera centre (the origin) that the line must lie
    /// in; points are projected onto it first. See [`keypoint_plane_normal`].
    pub plane_normal: Option<Vector3<f64>>,
    /// Tukey-reweighted refinements after RANSAC (default 5).
    pub irls_iterations: usize,
    /// Most points a RANSAC hypothesis is scored on (an even stride over the input), for
    /// speed on large clouds (default 512).
    pub max_scored_points: usize,
    /// Seed of the RANSAC generator: equal inputs give equal fits.
    pub seed: u64,
}

impl Default for LineFitParams {
    fn default() -> Self {
        Self {
            ransac_iterations: 64,
            inlier_threshold_m: None,
            min_inliers: 5,
            plane_normal: None,
            irls_iterations: 5,
            max_scored_points: 512,
            seed: 0x11_4e,
        }
    }
}

/// A fitted 3D line.
#[derive(Debug, Clone, PartialEq)]
pub struct LineFit {
    /// Weighted centroid of the inliers (a point on the line), camera frame, metres.
    pub centroid: Point3<f64>,
    /// Unit direction, oriented the way the input's order runs (from the first inlier
    /// towards the last).
    pub direction: Vector3<f64>,
    /// Indices (into the input) of the points within the inlier threshold.
    pub inliers: Vec<usize>,
    /// The inlier threshold used, metres.
    pub threshold_m: f64,
    /// RMS distance of the inliers from the line, metres.
    pub rms_m: f64,
    /// One-sigma angular uncertainty of `direction` from the residuals, degrees.
    pub angular_std_deg: f64,
    /// Span of the inliers along the line, metres.
    pub extent_m: f64,
}

/// Unit normal of the plane through the camera centre that contains the rays of pixels
/// `a` and `b`, or `None` when the two rays (nearly) coincide.
pub fn keypoint_plane_normal(
    camera: &CameraIntrinsics,
    a_uv: [f64; 2],
    b_uv: [f64; 2],
) -> Option<Vector3<f64>> {
    let n = camera.ray(a_uv[0], a_uv[1]).cross(&camera.ray(b_uv[0], b_uv[1]));
    let norm = n.norm();
    (norm.is_finite() && norm > 1e-9).then(|| n / norm)
}

/// Fits a line robustly to `points`; `None` with fewer than `min_inliers` consistent points.
pub fn fit_line_robust(points: &[Point3<f64>], params: &LineFitParams) -> Option<LineFit> {
    let plane = params.plane_normal.and_then(|n| n.try_normalize(1e-12));
    let mut index = Vec::with_capacity(points.len());
    let mut pts: Vec<Vector3<f64>> = Vec::with_capacity(points.len());
    for (i, p) in points.iter().enumerate() {
        if p.iter().all(|v| v.is_finite()) {
            let v = p.coords;
            pts.push(match plane {
                Some(n) => v - n * n.dot(&v),
                None => v,
            });
            index.push(i);
        }
    }
    let n = pts.len();
    if n < params.min_inliers.max(2) {
        return None;
    }
    let stride = n.div_ceil(params.max_scored_points.max(8));
    let scored: Vec<Vector3<f64>> = pts.iter().step_by(stride).copied().collect();

    let mut rng = Pcg64::seed_from_u64(params.seed);
    let mut best: Option<(f64, Vector3<f64>, Vector3<f64>)> = None;
    let mut d2 = Vec::with_capacity(scored.len());
    for _ in 0..params.ransac_iterations.max(1) {
        let i = rng.random_range(0..n);
        let j = rng.random_range(0..n);
        let dir = pts[j] - pts[i];
        let Some(dir) = dir.try_normalize(1e-9) else { continue };
        d2.clear();
        d2.extend(scored.iter().map(|p| perp_sq(p, &pts[i], &dir)));
        let cost = match params.inlier_threshold_m {
            Some(t) => d2.iter().map(|&d| d.min(t * t)).sum::<f64>(),
            None => {
                let mid = d2.len() / 2;
                *d2.select_nth_unstable_by(mid, f64::total_cmp).1
            }
        };
        if best.as_ref().is_none_or(|b| cost < b.0) {
            best = Some((cost, pts[i], dir));
        }
    }
    let (best_cost, mut origin, mut dir) = best?;
    let threshold = match params.inlier_threshold_m {
        Some(t) => t,
        // Rousseeuw's LMedS scale with its small-sample correction.
        None => 2.5 * 1.4826 * (1.0 + 5.0 / (scored.len() as f64 - 2.0).max(1.0)) * best_cost.sqrt(),
    }
    .max(1e-6);

    // Tukey-weighted principal axis, refit a few times.
    let c = threshold * 4.685 / 2.5;
    let mut weights = vec![0.0; n];
    for _ in 0..=params.irls_iterations {
        for (w, p) in weights.iter_mut().zip(&pts) {
            let u = perp_sq(p, &origin, &dir).sqrt() / c;
            *w = if u < 1.0 { (1.0 - u * u).powi(2) } else { 0.0 };
        }
        let Some((centroid, axis)) = weighted_axis(&pts, &weights) else { break };
        origin = centroid;
        dir = if axis.dot(&dir) < 0.0 { -axis } else { axis };
    }

    let inliers: Vec<usize> =
        (0..n).filter(|&k| perp_sq(&pts[k], &origin, &dir) < threshold * threshold).collect();
    if inliers.len() < params.min_inliers.max(2) {
        return None;
    }
    if let (Some(&first), Some(&last)) = (inliers.first(), inliers.last())
        && (pts[last] - pts[first]).dot(&dir) < 0.0
    {
        dir = -dir;
    }
    let (mut ss_perp, mut ss_along, mut lo, mut hi) = (0.0, 0.0, f64::INFINITY, f64::NEG_INFINITY);
    for &k in &inliers {
        let rel = pts[k] - origin;
        let s = rel.dot(&dir);
        ss_along += s * s;
        ss_perp += (rel - dir * s).norm_squared();
        lo = lo.min(s);
        hi = hi.max(s);
    }
    let m = inliers.len() as f64;
    let rms_m = (ss_perp / m).sqrt();
    let angular_std_deg = if ss_along > 0.0 {
        ((ss_perp / (m - 2.0).max(1.0)) / ss_along).sqrt().atan().to_degrees()
    } else {
        90.0
    };
    Some(LineFit {
        centroid: Point3::from(origin),
        direction: dir,
        inliers: inliers.into_iter().map(|k| index[k]).collect(),
        threshold_m: threshold,
        rms_m,
        angular_std_deg,
        extent_m: (hi - lo).max(0.0),
    })
}

/// Squared distance of `p` from the line through `origin` along unit `dir`.
fn perp_sq(p: &Vector3<f64>, origin: &Vector3<f64>, dir: &Vector3<f64>) -> f64 {
    let rel = p - origin;
    let s = rel.dot(dir);
    (rel.norm_squared() - s * s).max(0.0)
}

/// Weighted centroid and principal axis, `None` when the weights vanish.
fn weighted_axis(pts: &[Vector3<f64>], weights: &[f64]) -> Option<(Vector3<f64>, Vector3<f64>)> {
    let total: f64 = weights.iter().sum();
    if total <= 0.0 {
        return None;
    }
    let centroid = pts.iter().zip(weights).map(|(p, w)| p * *w).sum::<Vector3<f64>>() / total;
    let mut scatter = Matrix3::zeros();
    for (p, w) in pts.iter().zip(weights) {
        let r = p - centroid;
        scatter += r * r.transpose() * *w;
    }
    let eig = SymmetricEigen::new(scatter);
    let k = eig.eigenvalues.imax();
    let axis = eig.eigenvectors.column(k).into_owned();
    axis.try_normalize(1e-12).map(|a| (centroid, a))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_distr::{Distribution, Normal};

    fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
        a.normalize().dot(&b.normalize()).abs().clamp(-1.0, 1.0).acos().to_degrees()
    }

    /// A 30 mm line at 0.5 m with 1 mm noise, then 30 % of the points replaced by outliers.
    fn noisy_line_with_outliers(seed: u64) -> (Vec<Point3<f64>>, Vector3<f64>, Vec<bool>) {
        let mut rng = Pcg64::seed_from_u64(seed);
        let dir = Vector3::new(0.3, -0.9, 0.3).normalize();
        let origin = Vector3::new(0.01, 0.02, 0.5);
        let noise = Normal::new(0.0, 0.001).expect("sigma");
        let mut pts = Vec::new();
        let mut is_inlier = Vec::new();
        for k in 0..200 {
            if k % 10 < 3 {
                let p = origin
                    + Vector3::new(
                        rng.random_range(-0.05..0.05),
                        rng.random_range(-0.05..0.05),
                        rng.random_range(-0.05..0.2),
                    );
                pts.push(Point3::from(p));
                is_inlier.push(false);
            } else {
                let s = rng.random_range(-0.015..0.015);
                let e = Vector3::new(noise.sample(&mut rng), noise.sample(&mut rng), noise.sample(&mut rng));
                pts.push(Point3::from(origin + dir * s + e));
                is_inlier.push(true);
            }
        }
        (pts, dir, is_inlier)
    }

    #[test]
    fn line_fit_recovers_a_noisy_line_with_30_percent_outliers() {
        let (pts, truth, is_inlier) = noisy_line_with_outliers(7);
        let fit = fit_line_robust(&pts, &LineFitParams::default()).expect("fit");
        let err = angle_deg(&fit.direction, &truth);
        assert!(err < 3.0, "direction error {err}°");
        // The reported uncertainty is of the right size (error within 3 sigma).
        assert!(err < 3.0 * fit.angular_std_deg + 0.2, "{err} vs std {}", fit.angular_std_deg);
        let outliers_kept = fit.inliers.iter().filter(|&&k| !is_inlier[k]).count();
        assert!(outliers_kept <= 3, "{outliers_kept} outliers kept");
        assert!(fit.inliers.len() >= 120, "{} inliers", fit.inliers.len());
        assert!((fit.extent_m - 0.03).abs() < 0.005, "extent {}", fit.extent_m);
        // Deterministic by seed.
        assert_eq!(fit_line_robust(&pts, &LineFitParams::default()), Some(fit));
    }

    #[test]
    fn line_fit_with_known_threshold_uses_msac() {
        let (pts, truth, _) = noisy_line_with_outliers(8);
        let params = LineFitParams { inlier_threshold_m: Some(0.004), ..Default::default() };
        let fit = fit_line_robust(&pts, &params).expect("fit");
        assert!(angle_deg(&fit.direction, &truth) < 3.0);
        assert_eq!(fit.threshold_m, 0.004);
    }

    #[test]
    fn plane_constraint_keeps_the_line_in_the_keypoint_plane() {
        let camera = CameraIntrinsics { fx: 600.0, fy: 600.0, cx: 320.0, cy: 240.0, depth_scale: 0.001 };
        let a = Point3::new(0.02, -0.03, 0.45);
        let c = Point3::new(0.0, 0.0, 0.47);
        let (au, av) = camera.project(&a).expect("front");
        let (cu, cv) = camera.project(&c).expect("front");
        let normal = keypoint_plane_normal(&camera, [cu, cv], [au, av]).expect("plane");
        // Both points lie in the plane.
        assert!(normal.dot(&a.coords).abs() < 1e-12 && normal.dot(&c.coords).abs() < 1e-12);
        let mut rng = Pcg64::seed_from_u64(3);
        let noise = Normal::new(0.0, 0.003).expect("sigma");
        let pts: Vec<Point3<f64>> = (0..60)
            .map(|k| {
                let s = k as f64 / 59.0;
                c + (a - c) * s + Vector3::new(noise.sample(&mut rng), noise.sample(&mut rng), 0.0)
            })
            .collect();
        let params = LineFitParams { plane_normal: Some(normal), ..Default::default() };
        let fit = fit_line_robust(&pts, &params).expect("fit");
        assert!(fit.direction.dot(&normal).abs() < 1e-9, "direction leaves the plane");
        assert!(fit.centroid.coords.dot(&normal).abs() < 1e-9, "centroid leaves the plane");
        // Ordered from c to a.
        assert!(fit.direction.dot(&(a - c)) > 0.0);
        assert!(angle_deg(&fit.direction, &(a - c)) < 4.0);
        assert!(keypoint_plane_normal(&camera, [cu, cv], [cu, cv]).is_none());
    }

    #[test]
    fn line_fit_refuses_too_few_or_non_finite_points() {
        let params = LineFitParams::default();
        assert!(fit_line_robust(&[], &params).is_none());
        let few = [Point3::new(0.0, 0.0, 0.5), Point3::new(0.0, 0.01, 0.5)];
        assert!(fit_line_robust(&few, &params).is_none());
        let nan = vec![Point3::new(f64::NAN, 0.0, 0.5); 10];
        assert!(fit_line_robust(&nan, &params).is_none());
    }
}

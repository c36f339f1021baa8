//! Robust sphere fit (least median of squares over 4-point samples and the algebraic fit,
//! then Tukey-weighted Gauss–Newton on the geometric distance) and ray–sphere
//! intersections.
//!
//! Only the camera-facing cap of a fruit is seen, so the fit is weakest along the viewing
//! ray; an optional prior (the fruit-centre keypoint's ray) pins the centre's other two
//! coordinates.

use nalgebra::{Matrix3, Matrix4, Point3, Vector3, Vector4};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

/// A sphere in the camera frame, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sphere {
    /// Centre, camera frame, metres.
    pub center: Point3<f64>,
    /// Radius, metres.
    pub radius_m: f64,
}

impl Sphere {
    /// The parameters `t` (point = `t · ray`, from the camera centre) of the near and far
    /// intersections of the ray along `ray`, or `None` when it misses. With `ray.z = 1`
    /// (an undivided pixel ray), `t` is the depth along the optical axis.
    pub fn ray_intersections(&self, ray: &Vector3<f64>) -> Option<(f64, f64)> {
        let a = ray.norm_squared();
        if a <= 0.0 || !a.is_finite() {
            return None;
        }
        let b = ray.dot(&self.center.coords);
        let disc = b * b - a * (self.center.coords.norm_squared() - self.radius_m * self.radius_m);
        if disc < 0.0 || !disc.is_finite() {
            return None;
        }
        let s = disc.sqrt();
        Some(((b - s) / a, (b + s) / a))
    }

    /// The parameter `t` of the point of the ray along `ray` closest to the centre.
    pub fn closest_approach(&self, ray: &Vector3<f64>) -> f64 {
        ray.dot(&self.center.coords) / ray.norm_squared().max(f64::MIN_POSITIVE)
    }

    /// Distance of `p` from the surface: positive outside, negative inside, metres.
    pub fn signed_distance_m(&self, p: &Point3<f64>) -> f64 {
        (p - self.center).norm() - self.radius_m
    }

    /// Outward unit normal at (or towards) `p`.
    pub fn normal_at(&self, p: &Point3<f64>) -> Vector3<f64> {
        (p - self.center).try_normalize(1e-12).unwrap_or_else(|| -Vector3::z())
    }
}

/// A soft constraint: the sphere's centre lies on the ray from the camera centre along
/// `ray` (unit), within `sigma_rad` radians.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayPrior {
    /// Unit direction from the camera centre.
    pub ray: Vector3<f64>,
    /// One-sigma angle between the ray and the direction to the centre, radians.
    pub sigma_rad: f64,
}

/// Constants of [`fit_sphere_robust`].
#[derive(Debug, Clone, PartialEq)]
pub struct SphereFitParams {
    /// Smallest accepted radius, metres (default 0.015: cherry tomatoes).
    pub radius_min_m: f64,
    /// Largest accepted radius, metres (default 0.06: beefsteak tomatoes).
    pub radius_max_m: f64,
    /// 4-point RANSAC hypotheses (default 32), besides the algebraic fit of all points
    /// (which wins unless outliers abound).
    pub ransac_iterations: usize,
    /// Most points a hypothesis is scored on (an even stride), default 128.
    pub max_scored_points: usize,
    /// Gauss–Newton refinements per stage (default 6).
    pub refine_iterations: usize,
    /// The points are depth pixels from a camera at the origin: refine on depth residuals
    /// (default true; see [`fit_sphere_robust`]).
    pub depth_residuals: bool,
    /// Seed of the RANSAC generator.
    pub seed: u64,
}

impl Default for SphereFitParams {
    fn default() -> Self {
        Self {
            radius_min_m: 0.015,
            radius_max_m: 0.06,
            ransac_iterations: 32,
            max_scored_points: 128,
            refine_iterations: 6,
            depth_residuals: true,
            seed: 0x5_0e4e,
        }
    }
}

/// A fitted sphere with its uncertainty.
#[derive(Debug, Clone, PartialEq)]
pub struct SphereFit {
    /// The sphere.
    pub sphere: Sphere,
    /// Points within 3 robust sigmas of the surface.
    pub inliers: usize,
    /// Robust sigma of the radial residuals, metres.
    pub residual_std_m: f64,
    /// Covariance of `(centre x, y, z, radius)`, square metres.
    pub covariance: Matrix4<f64>,
}

/// Fits a sphere robustly to `points`, `None` with fewer than 8 points or when no sphere
/// within the radius bounds explains half of them.
///
/// With [`SphereFitParams::depth_residuals`] (the default) the points must be depth pixels
/// deprojected from a camera at the origin: the final fit then minimises their depth
/// residuals along their rays, the error the sensor makes. The geometric distance
/// `|p − c| − r` is biased for such noise on a cap seen from one side (the fitted sphere
/// comes out smaller and nearer: −1.4 mm radius, −2.4 mm centre depth for a 32 mm fruit at
/// 0.45 m with 1 % noise), so it only serves to start.
pub fn fit_sphere_robust(
    points: &[Point3<f64>],
    params: &SphereFitParams,
    center_prior: Option<&RayPrior>,
) -> Option<SphereFit> {
    let pts: Vec<[f64; 3]> =
        points.iter().filter(|p| p.iter().all(|v| v.is_finite())).map(|p| [p.x, p.y, p.z]).collect();
    let n = pts.len();
    if n < 8 {
        return None;
    }
    let stride = n.div_ceil(params.max_scored_points.max(16));
    let scored: Vec<[f64; 3]> = pts.iter().step_by(stride).copied().collect();
    let in_range = |r: f64| r >= params.radius_min_m * 0.5 && r <= params.radius_max_m * 2.0;

    let mut r2 = Vec::with_capacity(scored.len());
    let mut best: Option<(f64, [f64; 3], f64)> = None;
    let mut consider = |c: Vector3<f64>, r: f64, best: &mut Option<(f64, [f64; 3], f64)>| {
        if !in_range(r) || !c.iter().all(|v| v.is_finite()) {
            return;
        }
        let c = [c.x, c.y, c.z];
        r2.clear();
        r2.extend(scored.iter().map(|p| (dist(p, &c) - r).powi(2)));
        let mid = r2.len() / 2;
        let cost = *r2.select_nth_unstable_by(mid, f64::total_cmp).1;
        if best.as_ref().is_none_or(|b| cost < b.0) {
            *best = Some((cost, c, r));
        }
    };
    if let Some((c, r)) = algebraic_fit(&pts) {
        consider(c, r, &mut best);
    }
    let mut rng = Pcg64::seed_from_u64(params.seed);
    for _ in 0..params.ransac_iterations {
        let idx = [0; 4].map(|_| rng.random_range(0..n));
        if let Some((c, r)) = sphere_through(&idx.map(|i| pts[i])) {
            consider(c, r, &mut best);
        }
    }
    let (best_cost, c, r) = best?;
    let sigma = (1.4826 * (1.0 + 5.0 / (scored.len() as f64 - 4.0).max(1.0)) * best_cost.sqrt()).max(1e-5);
    let start = Refined { c, r, sigma, hessian: Matrix4::identity() };
    // The geometric stage only brings the depth stage close: a subset will do.
    let subset: Vec<[f64; 3]> = if params.depth_residuals { scored.clone() } else { pts.clone() };
    let geometric =
        refine(&subset, start, center_prior, params.refine_iterations, Residual::Geometric, in_range)?;
    let fit = if params.depth_residuals {
        refine(&pts, geometric, center_prior, params.refine_iterations, Residual::Depth, in_range)?
    } else {
        geometric
    };
    let (c, r) = (fit.c, fit.r);
    if r < params.radius_min_m || r > params.radius_max_m || !c.iter().all(|v| v.is_finite()) {
        return None;
    }
    let kind = if params.depth_residuals { Residual::Depth } else { Residual::Geometric };
    let inliers = pts
        .iter()
        .filter(|p| residual(p, &c, r, kind).is_some_and(|(res, _)| res.abs() < 3.0 * fit.sigma))
        .count();
    if inliers * 2 < n {
        return None;
    }
    let covariance = fit.hessian.try_inverse().filter(|m| m.iter().all(|v| v.is_finite()))?;
    Some(SphereFit {
        sphere: Sphere { center: Point3::new(c[0], c[1], c[2]), radius_m: r },
        inliers,
        residual_std_m: fit.sigma,
        covariance,
    })
}

/// Which residual a refinement minimises.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Residual {
    /// `|p − c| − r`.
    Geometric,
    /// Measured depth minus the depth of the near intersection of the point's ray.
    Depth,
}

/// A refinement's state.
#[derive(Debug, Clone, Copy)]
struct Refined {
    c: [f64; 3],
    r: f64,
    sigma: f64,
    hessian: Matrix4<f64>,
}

fn dist(p: &[f64; 3], c: &[f64; 3]) -> f64 {
    ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt()
}

/// The residual of `p` and its gradient with respect to `(c, r)`; `None` where undefined
/// (a depth residual whose ray misses the sphere or meets it more than ~66° from its normal, where
/// the depth changes too fast with the sphere to linearise).
fn residual(p: &[f64; 3], c: &[f64; 3], r: f64, kind: Residual) -> Option<(f64, [f64; 4])> {
    match kind {
        Residual::Geometric => {
            let rel = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
            let d = (rel[0] * rel[0] + rel[1] * rel[1] + rel[2] * rel[2]).sqrt();
            (d > 1e-12).then(|| (d - r, [-rel[0] / d, -rel[1] / d, -rel[2] / d, -1.0]))
        }
        Residual::Depth => {
            if p[2] <= 0.0 {
                return None;
            }
            let ray = [p[0] / p[2], p[1] / p[2], 1.0];
            let a = ray[0] * ray[0] + ray[1] * ray[1] + 1.0;
            let b = ray[0] * c[0] + ray[1] * c[1] + c[2];
            let cc = c[0] * c[0] + c[1] * c[1] + c[2] * c[2];
            let q = b * b - a * (cc - r * r);
            // Half-chord ≥ 0.4 r: incidence within ~66° of the normal.
            if q < a * (0.4 * r).powi(2) {
                return None;
            }
            let root = q.sqrt();
            let t = (b - root) / a;
            // t = (b − √q)/a: ∂t/∂c = (ray − (b·ray − a·c)/√q)/a, ∂t/∂r = −r/√q;
            // the residual z − t has the opposite gradient.
            let k = b / root;
            let g = [
                -(ray[0] * (1.0 - k) + a * c[0] / root) / a,
                -(ray[1] * (1.0 - k) + a * c[1] / root) / a,
                -(1.0 - k + a * c[2] / root) / a,
                r / root,
            ];
            Some((p[2] - t, g))
        }
    }
}

/// Tukey-weighted Gauss–Newton from `start`, the noise re-estimated from the residuals'
/// median each iteration.
fn refine(
    pts: &[[f64; 3]],
    start: Refined,
    prior: Option<&RayPrior>,
    iterations: usize,
    kind: Residual,
    in_range: impl Fn(f64) -> bool,
) -> Option<Refined> {
    let Refined { mut c, mut r, mut sigma, .. } = start;
    let mut abs_res = Vec::with_capacity(pts.len());
    let mut hessian = Matrix4::identity();
    for it in 0..iterations.max(1) {
        let tukey = 4.685 * sigma;
        let mut h = [[0.0f64; 4]; 4];
        let mut g = [0.0f64; 4];
        abs_res.clear();
        for p in pts {
            let Some((res, j)) = residual(p, &c, r, kind) else { continue };
            abs_res.push(res.abs());
            let u = res / tukey;
            if u.abs() >= 1.0 {
                continue;
            }
            let w = (1.0 - u * u) * (1.0 - u * u) / (sigma * sigma);
            accumulate(&mut h, &mut g, &j, w, res);
        }
        if abs_res.len() < 8 {
            return None;
        }
        let mut hm = Matrix4::from_fn(|a, b| if a <= b { h[a][b] } else { h[b][a] });
        let mut gv = Vector4::from(g);
        if let Some(prior) = prior {
            let u = prior.ray;
            let cv = Vector3::from(c);
            let proj = Matrix3::identity() - u * u.transpose();
            let sigma_perp = (prior.sigma_rad * cv.norm()).max(1e-9);
            let jp = proj / sigma_perp;
            let e = jp * cv;
            let block = jp.transpose() * jp;
            let grad = jp.transpose() * e;
            for a in 0..3 {
                gv[a] += grad[a];
                for b in 0..3 {
                    hm[(a, b)] += block[(a, b)];
                }
            }
        }
        hessian = hm;
        let step = hm.cholesky()?.solve(&(-gv));
        c = [c[0] + step[0], c[1] + step[1], c[2] + step[2]];
        r += step[3];
        if !in_range(r) {
            return None;
        }
        // Re-estimate the noise from the residuals (the median is robust to the outliers).
        if it + 1 < iterations {
            let mid = abs_res.len() / 2;
            let med = *abs_res.select_nth_unstable_by(mid, f64::total_cmp).1;
            sigma = (1.4826 * med).max(1e-5);
        }
        // A micrometre: far below any depth sensor's noise.
        if step.norm() < 1e-6 {
            break;
        }
    }
    Some(Refined { c, r, sigma, hessian })
}

/// The sphere through four points, `None` when they are (nearly) coplanar.
fn sphere_through(p: &[[f64; 3]; 4]) -> Option<(Vector3<f64>, f64)> {
    // |x − c|² = r² for all four ⇒ 2(pᵢ − p₀)·c = |pᵢ|² − |p₀|², solved by Cramer's rule.
    let sq = |q: &[f64; 3]| q[0] * q[0] + q[1] * q[1] + q[2] * q[2];
    let row = |i: usize| [2.0 * (p[i][0] - p[0][0]), 2.0 * (p[i][1] - p[0][1]), 2.0 * (p[i][2] - p[0][2])];
    let (a, b, c) = (row(1), row(2), row(3));
    let rhs = [sq(&p[1]) - sq(&p[0]), sq(&p[2]) - sq(&p[0]), sq(&p[3]) - sq(&p[0])];
    let det3 = |x: &[f64; 3], y: &[f64; 3], z: &[f64; 3]| {
        x[0] * (y[1] * z[2] - y[2] * z[1]) - x[1] * (y[0] * z[2] - y[2] * z[0])
            + x[2] * (y[0] * z[1] - y[1] * z[0])
    };
    let det = det3(&a, &b, &c);
    let scale = sq(&a).max(sq(&b)).max(sq(&c)).sqrt();
    if !det.is_finite() || det.abs() < 1e-6 * scale.powi(3) {
        return None;
    }
    let col = |k: usize| {
        let mut m = [a, b, c];
        for (r, v) in m.iter_mut().zip(rhs) {
            r[k] = v;
        }
        det3(&m[0], &m[1], &m[2]) / det
    };
    let center = [col(0), col(1), col(2)];
    let r = dist(&p[0], &center);
    Some((Vector3::new(center[0], center[1], center[2]), r))
}

/// Adds `w·jjᵀ` (upper triangle) to `h` and `w·y·j` to `g`, written out: this runs per
/// point, and the suite runs in debug builds where loops and iterators are slow.
fn accumulate(h: &mut [[f64; 4]; 4], g: &mut [f64; 4], j: &[f64; 4], w: f64, y: f64) {
    let (w0, w1, w2, w3) = (w * j[0], w * j[1], w * j[2], w * j[3]);
    h[0][0] += w0 * j[0];
    h[0][1] += w0 * j[1];
    h[0][2] += w0 * j[2];
    h[0][3] += w0 * j[3];
    h[1][1] += w1 * j[1];
    h[1][2] += w1 * j[2];
    h[1][3] += w1 * j[3];
    h[2][2] += w2 * j[2];
    h[2][3] += w2 * j[3];
    h[3][3] += w3 * j[3];
    g[0] += w0 * y;
    g[1] += w1 * y;
    g[2] += w2 * y;
    g[3] += w3 * y;
}

/// Least-squares fit of `|x|² − 2c·x + k = 0` to all points (about their centroid).
/// The algebraic least-squares sphere of `points` (linear in `(c, r² − |c|²)`): no outlier
/// rejection, exact on exact data; `None` for fewer than 4 points or a degenerate cloud.
pub fn fit_sphere_algebraic(points: &[Point3<f64>]) -> Option<Sphere> {
    if points.len() < 4 {
        return None;
    }
    let pts: Vec<[f64; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
    let (c, r) = algebraic_fit(&pts)?;
    Some(Sphere { center: Point3::from(c), radius_m: r })
}

fn algebraic_fit(pts: &[[f64; 3]]) -> Option<(Vector3<f64>, f64)> {
    let mut m = Vector3::zeros();
    for p in pts {
        m += Vector3::new(p[0], p[1], p[2]);
    }
    let m = m / pts.len() as f64;
    let mut ha = [[0.0f64; 4]; 4];
    let mut ga = [0.0f64; 4];
    for p in pts {
        let q = [p[0] - m.x, p[1] - m.y, p[2] - m.z];
        let row = [2.0 * q[0], 2.0 * q[1], 2.0 * q[2], 1.0];
        accumulate(&mut ha, &mut ga, &row, 1.0, q[0] * q[0] + q[1] * q[1] + q[2] * q[2]);
    }
    let h = Matrix4::from_fn(|a, b| if a <= b { ha[a][b] } else { ha[b][a] });
    let g = Vector4::from(ga);
    let x = h.cholesky()?.solve(&g);
    let c = Vector3::new(x[0], x[1], x[2]);
    let r2 = x[3] + c.norm_squared();
    (r2 > 0.0).then(|| (m + c, r2.sqrt()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_distr::{Distribution, Normal};

    /// Points of the camera-facing cap of a sphere, pushed along their rays by Gaussian depth
    /// noise, with a fraction replaced by background outliers.
    fn noisy_cap(
        center: Vector3<f64>,
        radius: f64,
        sigma_m: f64,
        outlier_frac: f64,
        seed: u64,
    ) -> Vec<Point3<f64>> {
        let mut rng = Pcg64::seed_from_u64(seed);
        let noise = Normal::new(0.0, sigma_m).expect("sigma");
        let sphere = Sphere { center: Point3::from(center), radius_m: radius };
        let mut out = Vec::new();
        let half = radius / center.z * 1.05;
        while out.len() < 800 {
            let ray = Vector3::new(
                center.x / center.z + rng.random_range(-half..half),
                center.y / center.z + rng.random_range(-half..half),
                1.0,
            );
            let Some((near, _)) = sphere.ray_intersections(&ray) else { continue };
            let z =
                if rng.random::<f64>() < outlier_frac { near + 0.3 } else { near + noise.sample(&mut rng) };
            out.push(Point3::from(ray * z));
        }
        out
    }

    #[test]
    fn sphere_fit_recovers_a_noisy_cap_with_outliers() {
        let center = Vector3::new(0.02, 0.03, 0.45);
        let pts = noisy_cap(center, 0.032, 0.0045, 0.15, 1);
        let fit = fit_sphere_robust(&pts, &SphereFitParams::default(), None).expect("fit");
        let err = (fit.sphere.center.coords - center).norm();
        assert!(err < 0.003, "centre error {err}");
        assert!((fit.sphere.radius_m - 0.032).abs() < 0.003, "radius {}", fit.sphere.radius_m);
        assert!((fit.residual_std_m - 0.0045).abs() < 0.002, "sigma {}", fit.residual_std_m);
        assert!(fit.covariance[(3, 3)] > 0.0);
        // The centre-ray prior tightens the lateral position.
        let prior = RayPrior { ray: center.normalize(), sigma_rad: 1e-3 };
        let pinned = fit_sphere_robust(&pts, &SphereFitParams::default(), Some(&prior)).expect("fit");
        let lateral =
            |c: &Point3<f64>| (c.coords - center.normalize() * c.coords.dot(&center.normalize())).norm();
        assert!(lateral(&pinned.sphere.center) < 0.001);
    }

    #[test]
    fn sphere_fit_is_exact_on_noiseless_points() {
        let center = Vector3::new(-0.05, 0.0, 0.35);
        let pts = noisy_cap(center, 0.04, 0.0, 0.0, 2);
        let fit = fit_sphere_robust(&pts, &SphereFitParams::default(), None).expect("fit");
        assert!((fit.sphere.center.coords - center).norm() < 1e-6);
        assert!((fit.sphere.radius_m - 0.04).abs() < 1e-6);
    }

    #[test]
    fn sphere_fit_refuses_radii_out_of_range_and_too_few_points() {
        let pts = noisy_cap(Vector3::new(0.0, 0.0, 0.5), 0.1, 0.0, 0.0, 3);
        assert!(fit_sphere_robust(&pts, &SphereFitParams::default(), None).is_none());
        assert!(fit_sphere_robust(&pts[..5], &SphereFitParams::default(), None).is_none());
    }

    #[test]
    fn ray_meets_the_sphere_at_near_and_far_points() {
        let s = Sphere { center: Point3::new(0.0, 0.0, 0.5), radius_m: 0.03 };
        let (near, far) = s.ray_intersections(&Vector3::z()).expect("hit");
        assert!((near - 0.47).abs() < 1e-12 && (far - 0.53).abs() < 1e-12);
        // An undivided pixel ray (z = 1) gives depths; a unit ray gives ranges.
        let ray = Vector3::new(0.03, 0.0, 1.0);
        let (near, far) = s.ray_intersections(&ray).expect("hit");
        for t in [near, far] {
            assert!((s.signed_distance_m(&Point3::from(ray * t))).abs() < 1e-12);
        }
        assert!(near < far);
        assert!(s.ray_intersections(&Vector3::new(0.1, 0.0, 1.0)).is_none());
        assert!((s.closest_approach(&Vector3::z()) - 0.5).abs() < 1e-12);
        assert!((s.normal_at(&Point3::new(0.0, 0.0, 0.47)) + Vector3::z()).norm() < 1e-12);
    }
}

#[cfg(test)]
mod bias {
    use super::*;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn depth_residual_fit_is_unbiased_under_depth_noise() {
        let center = Vector3::new(0.0, 0.02, 0.45);
        let radius = 0.032;
        let s = Sphere { center: Point3::from(center), radius_m: radius };
        let (mut dr, mut dz, mut gdr) = (0.0, 0.0, 0.0);
        let runs = 10;
        for seed in 0..runs {
            let mut rng = Pcg64::seed_from_u64(seed);
            let noise = Normal::new(0.0, 0.01).expect("sigma");
            let mut pts = Vec::new();
            for v in (-60..60).step_by(3) {
                for u in (-60..60).step_by(3) {
                    let ray = Vector3::new(f64::from(u) / 600.0, (f64::from(v) + 20.0) / 600.0, 1.0);
                    if let Some((near, _)) = s.ray_intersections(&ray) {
                        pts.push(Point3::from(ray * (near * (1.0 + noise.sample(&mut rng)))));
                    }
                }
            }
            let fit = fit_sphere_robust(&pts, &SphereFitParams::default(), None).expect("fit");
            dr += fit.sphere.radius_m - radius;
            dz += fit.sphere.center.z - center.z;
            let geo = SphereFitParams { depth_residuals: false, ..Default::default() };
            gdr += fit_sphere_robust(&pts, &geo, None).expect("fit").sphere.radius_m - radius;
        }
        let n = runs as f64;
        assert!((dr / n).abs() < 0.0005 && (dz / n).abs() < 0.001, "bias dR {} dz {}", dr / n, dz / n);
        assert!(gdr / n < -0.001, "the geometric fit's bias this test guards against: {}", gdr / n);
    }
}

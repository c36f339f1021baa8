//! The stem's line in the image from its depth pixels, with the keypoints as priors.
//!
//! The ray-anchored fit ([`super::anchored`]) fixes the pedicel to the plane through the
//! camera that holds the calyx and abscission rays: a keypoint 2 px off across a 30 px
//! pedicel tilts that plane by ~4°, and no depth pixel can undo it. But the stem's depth
//! pixels themselves lie on the stem's image: their positions across the band are evidence
//! of where the line runs. [`fit_refined`] therefore
//!
//! 1. fits once with bands widened by twice the keypoints' sigma (so the stem is inside its
//!    band even when a keypoint is off), keeping the pixels the fit explains as stem;
//! 2. solves, by weighted least squares, the perpendicular offsets of the calyx and branch
//!    and the 2D offset of the abscission (shared by the pedicel and the peduncle) that put
//!    the segments through those pixels, each keypoint a Gaussian prior with its own
//!    sigma ([`PedicelObservation::sigma_px`] or [`FusionParams::keypoint_sigma_px`]); the
//!    pixels' lateral spread is measured (a stem `2r` wide spreads them by `r/√3`), and
//!    pixels more than 3 sigmas off the line are dropped and the solve repeated;
//! 3. fits again on the refined keypoints with the normal bands. The along-line positions
//!    stay the keypoints' (nothing in the pixels fixes where a stem ends), and the refined
//!    line's posterior covariance replaces the keypoints' prior in the reported uncertainty.
//!
//! With the depth fit's own two degrees of freedom (inverse depths on the two rays) the 3D
//! pedicel has its full four.

use nalgebra::{Matrix4, Vector4};

use super::pedicel::fit_pedicel;
use super::pixels::BandPixel;
use super::{FusedPedicel, FusionError, FusionParams, PedicelObservation, usable};
use crate::camera::CameraIntrinsics;
use crate::depth::DepthImage;

/// Smallest keypoint sigma the solve uses, pixels (exact keypoints are not refined at all).
const MIN_SIGMA_PX: f64 = 0.05;
/// A calyx moved less than this along the line is not fitted again, pixels.
const MIN_MOVE_PX: f64 = 0.25;
/// Smallest lateral spread of the stem's pixels, pixels (pixel quantisation: `1/√12`).
const MIN_PIXEL_SPREAD_PX: f64 = 0.29;

/// The 2D keypoint error that enters the reported uncertainty, square pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct KeypointSpread {
    /// Variance of the abscission's offset across the pedicel minus the calyx's: the
    /// in-image direction error is its root over the pedicel's length.
    pub perp_var_px2: f64,
    /// Variance (both axes together) of the cut point's image position, the midpoint of the
    /// calyx and abscission.
    pub pos_var_px2: f64,
    /// Covariance of the calyx keypoint's image position `[σuu, σuv, σvv]`, square pixels:
    /// where on the fruit its ray meets the sphere ([`super::pedicel`]'s calyx prior).
    pub calyx_cov_px2: [f64; 3],
    /// The calyx's error along the refined line, left out of `calyx_cov_px2`: the line's
    /// image direction (unit, calyx → abscission) and the variance along it, square pixels.
    pub calyx_along: Option<([f64; 2], f64)>,
}

impl KeypointSpread {
    /// The keypoints' own error, before any refinement.
    pub fn prior(obs: &PedicelObservation, params: &FusionParams) -> Self {
        let [_, a, c, _] = keypoint_variances(obs, params);
        let n = pedicel_normal(obs);
        Self {
            perp_var_px2: across(c, n) + across(a, n),
            pos_var_px2: (c[0] + c[1] + a[0] + a[1]) / 4.0,
            calyx_cov_px2: [c[0], 0.0, c[1]],
            calyx_along: None,
        }
    }
}

/// The pixels the first fit explained as stem, for the refinement.
#[derive(Debug, Clone, Default)]
pub(crate) struct StemEvidence {
    /// Pedicel inliers (their `λ` and offset along the calyx → abscission segment).
    pub pedicel: Vec<BandPixel>,
    /// Peduncle inliers (along the abscission → branch segment).
    pub peduncle: Vec<BandPixel>,
    /// The pedicel's radius in the image, pixels.
    pub pedicel_radius_px: f64,
}

/// Per-axis keypoint variances, square pixels, in the model's order.
fn keypoint_variances(obs: &PedicelObservation, params: &FusionParams) -> [[f64; 2]; 4] {
    let fallback = params.keypoint_sigma_px.max(0.0);
    let sigma = |s: f64| if s.is_finite() && s >= 0.0 { s } else { fallback };
    let given = obs.sigma_px.unwrap_or([[fallback; 2]; 4]);
    given.map(|[su, sv]| [sigma(su).powi(2), sigma(sv).powi(2)])
}

/// Unit normal of the calyx → abscission segment, with the sign of `Segment2::locate`'s
/// offsets.
fn pedicel_normal(obs: &PedicelObservation) -> [f64; 2] {
    segment_normal(obs.calyx_uv, obs.abscission_uv)
}

fn segment_normal(from: [f64; 2], to: [f64; 2]) -> [f64; 2] {
    let (dx, dy) = (to[0] - from[0], to[1] - from[1]);
    let l = dx.hypot(dy).max(f64::MIN_POSITIVE);
    [dy / l, -dx / l]
}

/// Variance across a line with unit normal `n` of a point with per-axis variances `var`.
fn across(var: [f64; 2], n: [f64; 2]) -> f64 {
    n[0] * n[0] * var[0] + n[1] * n[1] * var[1]
}

/// The `fit` fusion with the stem line refined from its pixels (module docs).
pub(crate) fn fit_refined(
    depth: &DepthImage,
    camera: &CameraIntrinsics,
    obs: &PedicelObservation,
    params: &FusionParams,
) -> Result<FusedPedicel, FusionError> {
    let prior = KeypointSpread::prior(obs, params);
    let vars = keypoint_variances(obs, params);
    let widest = vars[1..3].iter().flatten().copied().fold(0.0, f64::max).sqrt();
    if !params.refine_keypoints || widest < MIN_SIGMA_PX {
        return fit_pedicel(depth, camera, obs, params, params.band_half_width_px, &prior).map(|(f, _)| f);
    }
    // Wide enough to hold the stem when a keypoint is two sigmas off, not so wide that the
    // bands become patches.
    let half = params.band_half_width_px + (2.0 * widest).min(2.0 * params.band_half_width_px);
    // This pass only finds the stem's pixels: half the RANSAC draws do.
    let scout = FusionParams { ransac_iterations: params.ransac_iterations.div_ceil(2), ..params.clone() };
    let (first, evidence) = fit_pedicel(depth, camera, obs, &scout, half, &prior)?;
    let Some(line) = refine_line(obs, &evidence, &vars, params.min_support_px) else { return Ok(first) };
    let mut refined = line.apply(depth, obs);
    let mut second = fit_pedicel(depth, camera, &refined, params, params.band_half_width_px, &line.spread);
    // Along the line the calyx is where the fitted stem meets the fruit.
    let along_sigma = (vars[2][0] + vars[2][1]).sqrt();
    if let Ok((fused, _)) = &second
        && let Some(on_fruit) = calyx_on_fruit(camera, fused)
        && (on_fruit[0] - refined.calyx_uv[0]).hypot(on_fruit[1] - refined.calyx_uv[1]) <= 3.0 * along_sigma
    {
        // The meeting point is as uncertain as the fitted cut point; the keypoint as its
        // sigma says: inverse-variance weights.
        let geo_px = fused.position_std_m * 0.5 * (camera.fx + camera.fy) / fused.calyx.z.max(1e-6);
        let k = along_sigma.powi(2) / (along_sigma.powi(2) + geo_px.powi(2).max(MIN_SIGMA_PX.powi(2)));
        let c = refined.calyx_uv;
        let uv = [c[0] + k * (on_fruit[0] - c[0]), c[1] + k * (on_fruit[1] - c[1])];
        if usable(depth, Some(uv)).is_none() || (uv[0] - c[0]).hypot(uv[1] - c[1]) < MIN_MOVE_PX {
            return finish(second, &refined, obs, camera).or(Ok(first));
        }
        let moved = PedicelObservation { calyx_uv: uv, ..refined.clone() };
        if let Ok(third) = fit_pedicel(depth, camera, &moved, params, params.band_half_width_px, &line.spread)
        {
            refined = moved;
            second = Ok(third);
        }
    }
    finish(second, &refined, obs, camera).or(Ok(first))
}

/// The refined fit with the keypoints it used.
fn finish(
    fit: Result<(FusedPedicel, StemEvidence), FusionError>,
    refined: &PedicelObservation,
    obs: &PedicelObservation,
    camera: &CameraIntrinsics,
) -> Result<FusedPedicel, FusionError> {
    let (mut fused, _) = fit?;
    fused.refined_uv = [
        refined.branch_uv.filter(|_| obs.branch_uv.is_some()),
        Some(refined.abscission_uv),
        Some(refined.calyx_uv),
        fused.fruit.and_then(|s| camera.project(&s.center)).map(|(u, v)| [u, v]),
    ];
    Ok(fused)
}

/// Where the fitted pedicel's line, followed from the abscission towards the calyx, first
/// meets the fruit sphere, in the image.
fn calyx_on_fruit(camera: &CameraIntrinsics, fused: &FusedPedicel) -> Option<[f64; 2]> {
    let sphere = fused.fruit?;
    let q = fused.abscission - sphere.center;
    let b = fused.direction.dot(&q);
    let disc = b * b - q.norm_squared() + sphere.radius_m * sphere.radius_m;
    if disc.is_nan() || disc < 0.0 {
        return None;
    }
    let (t0, t1) = (b - disc.sqrt(), b + disc.sqrt());
    let t = if t0 > 0.0 { t0 } else { t1 };
    (t > 0.0 && t.is_finite())
        .then(|| camera.project(&(fused.abscission - fused.direction * t)).map(|(u, v)| [u, v]))
        .flatten()
}

/// The refined line: offsets of the keypoints and the spread they leave.
#[derive(Debug, Clone, Copy)]
struct RefinedLine {
    /// Calyx offset along the pedicel's normal, pixels.
    calyx_px: f64,
    /// Abscission offset, pixels.
    abscission_px: [f64; 2],
    /// Branch-point offset along the peduncle's normal, pixels.
    branch_px: f64,
    spread: KeypointSpread,
}

impl RefinedLine {
    /// The observation with the keypoints moved (a keypoint moved outside the image stays).
    fn apply(&self, depth: &DepthImage, obs: &PedicelObservation) -> PedicelObservation {
        let n = pedicel_normal(obs);
        let moved = |uv: [f64; 2], d: [f64; 2]| {
            let to = [uv[0] + d[0], uv[1] + d[1]];
            if usable(depth, Some(to)).is_some() { to } else { uv }
        };
        let branch_uv = obs.branch_uv.map(|b| {
            let m = segment_normal(obs.abscission_uv, b);
            moved(b, [self.branch_px * m[0], self.branch_px * m[1]])
        });
        PedicelObservation {
            calyx_uv: moved(obs.calyx_uv, [self.calyx_px * n[0], self.calyx_px * n[1]]),
            abscission_uv: moved(obs.abscission_uv, self.abscission_px),
            branch_uv,
            ..obs.clone()
        }
    }
}

/// One linear observation of the unknowns `[calyx offset, abscission u, abscission v,
/// branch offset]`: `h · x = y`.
struct Row {
    h: [f64; 4],
    y: f64,
}

/// Solves for the keypoint offsets that put the segments through the stem pixels.
fn refine_line(
    obs: &PedicelObservation,
    evidence: &StemEvidence,
    vars: &[[f64; 2]; 4],
    min_support_px: usize,
) -> Option<RefinedLine> {
    if evidence.pedicel.len() < min_support_px.max(3) {
        return None;
    }
    let n = pedicel_normal(obs);
    let m = obs.branch_uv.map_or([0.0, 0.0], |b| segment_normal(obs.abscission_uv, b));
    let rows: Vec<Row> = evidence
        .pedicel
        .iter()
        .map(|p| Row { h: [1.0 - p.lambda, p.lambda * n[0], p.lambda * n[1], 0.0], y: p.perp_px })
        .chain(evidence.peduncle.iter().map(|p| Row {
            h: [0.0, (1.0 - p.lambda) * m[0], (1.0 - p.lambda) * m[1], p.lambda],
            y: p.perp_px,
        }))
        .collect();
    let floor = MIN_SIGMA_PX * MIN_SIGMA_PX;
    let [b, a, c, _] = vars;
    let prior_var = [across(*c, n).max(floor), a[0].max(floor), a[1].max(floor), across(*b, m).max(floor)];
    // A stem 2r wide spreads its pixels' centres uniformly: σ = r/√3.
    let mut spread_px = (evidence.pedicel_radius_px / 3f64.sqrt()).max(MIN_PIXEL_SPREAD_PX);
    let mut keep = vec![true; rows.len()];
    let mut solution = None;
    for _ in 0..2 {
        let (x, cov) = solve(&rows, &keep, spread_px, &prior_var)?;
        let residuals: Vec<f64> = rows.iter().map(|r| r.y - dot(&r.h, &x)).collect();
        spread_px = robust_spread(&residuals, &keep).unwrap_or(spread_px).max(MIN_PIXEL_SPREAD_PX);
        keep = residuals.iter().map(|r| r.abs() <= 3.0 * spread_px).collect();
        solution = Some((x, cov));
    }
    let (x, cov) = solution?;
    // In-image direction: the abscission's offset across the pedicel minus the calyx's.
    let g = [-1.0, n[0], n[1], 0.0];
    let perp_var_px2 = quadratic(&cov, &g, &g);
    // Cut point: half of (calyx + abscission); the calyx's along-line error stays its prior.
    let along = [-n[1], n[0]];
    let calyx_along = along[0] * along[0] * c[0] + along[1] * along[1] * c[1];
    let sum_u = [n[0], 1.0, 0.0, 0.0];
    let sum_v = [n[1], 0.0, 1.0, 0.0];
    let pos_var_px2 = (quadratic(&cov, &sum_u, &sum_u) + quadratic(&cov, &sum_v, &sum_v) + calyx_along) / 4.0;
    Some(RefinedLine {
        calyx_px: x[0],
        abscission_px: [x[1], x[2]],
        branch_px: x[3],
        spread: KeypointSpread {
            perp_var_px2,
            pos_var_px2,
            // Across the pedicel the solve's posterior. Along it nothing: the calyx's error
            // along the line would widen its depth prior through the sphere's slope until
            // the prior no longer held the line's calyx end (refined line, σ 2 px: 4.28°
            // median with it, 3.86° without); a calyx misplaced far along the line is left
            // to the robust weighting of the prior instead (`Prior::robust`; without it, no
            // along-line term cost 7.0° at σ 3 px + gross errors). docs/fusion.md.
            calyx_cov_px2: [n[0] * n[0] * cov[(0, 0)], n[0] * n[1] * cov[(0, 0)], n[1] * n[1] * cov[(0, 0)]],
            calyx_along: Some((along, calyx_along)),
        },
    })
}

fn dot(h: &[f64; 4], x: &Vector4<f64>) -> f64 {
    h[0] * x[0] + h[1] * x[1] + h[2] * x[2] + h[3] * x[3]
}

fn quadratic(cov: &Matrix4<f64>, a: &[f64; 4], b: &[f64; 4]) -> f64 {
    (Vector4::from(*a).transpose() * cov * Vector4::from(*b))[(0, 0)]
}

/// Weighted least squares with the keypoints' zero-offset priors: the offsets and their
/// covariance.
fn solve(
    rows: &[Row],
    keep: &[bool],
    spread_px: f64,
    prior_var: &[f64; 4],
) -> Option<(Vector4<f64>, Matrix4<f64>)> {
    let mut normal = Matrix4::from_diagonal(&Vector4::from(prior_var.map(|v| 1.0 / v)));
    let mut rhs = Vector4::zeros();
    let w = 1.0 / (spread_px * spread_px);
    for (r, _) in rows.iter().zip(keep).filter(|(_, k)| **k) {
        let h = Vector4::from(r.h);
        normal += h * h.transpose() * w;
        rhs += h * (r.y * w);
    }
    let cov = normal.try_inverse()?;
    let x = cov * rhs;
    x.iter().all(|v| v.is_finite()).then_some((x, cov))
}

/// `1.4826 · median |r|` over the kept residuals.
fn robust_spread(residuals: &[f64], keep: &[bool]) -> Option<f64> {
    let mut abs: Vec<f64> = residuals.iter().zip(keep).filter(|(_, k)| **k).map(|(r, _)| r.abs()).collect();
    if abs.len() < 3 {
        return None;
    }
    abs.sort_by(f64::total_cmp);
    Some(1.4826 * abs[abs.len() / 2])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::boxes::BBox;

    fn obs() -> PedicelObservation {
        PedicelObservation {
            branch_uv: None,
            abscission_uv: [100.0, 60.0],
            calyx_uv: [100.0, 100.0],
            fruit_center_uv: None,
            scores: [0.9; 4],
            sigma_px: Some([[2.0; 2]; 4]),
            bbox: BBox { x1: 60.0, y1: 55.0, x2: 140.0, y2: 160.0 },
            mask: None,
        }
    }

    fn pixel(lambda: f64, perp_px: f64) -> BandPixel {
        BandPixel { lambda, perp_px, z_m: 0.4, ray: nalgebra::Vector3::new(0.0, 0.0, 1.0), fruit_z_m: None }
    }

    #[test]
    fn the_line_moves_onto_the_stem_pixels_and_its_spread_shrinks() {
        // The true stem runs 1.5 px off the segment at the calyx and 3 px off at the
        // abscission (a tilted line), 3 px wide; one stray pixel far off.
        let mut pedicel = Vec::new();
        for i in 0..40 {
            let lambda = f64::from(i) / 39.0;
            for d in [-1.0, 0.0, 1.0] {
                pedicel.push(pixel(lambda, 1.5 + 1.5 * lambda + d));
            }
        }
        pedicel.push(pixel(0.5, 12.0));
        let evidence = StemEvidence { pedicel, peduncle: Vec::new(), pedicel_radius_px: 1.5 };
        let o = obs();
        let vars = keypoint_variances(&o, &FusionParams::default());
        let line = refine_line(&o, &evidence, &vars, 8).expect("refines");
        let n = pedicel_normal(&o);
        let a_perp = line.abscission_px[0] * n[0] + line.abscission_px[1] * n[1];
        assert!((line.calyx_px - 1.5).abs() < 0.2, "calyx offset {}", line.calyx_px);
        assert!((a_perp - 3.0).abs() < 0.2, "abscission offset {a_perp}");
        let prior = KeypointSpread::prior(&o, &FusionParams::default());
        assert!(line.spread.perp_var_px2 < 0.1 * prior.perp_var_px2);
        // Along the pedicel nothing is observed: the abscission's along-line offset stays 0.
        let a_along = -line.abscission_px[0] * n[1] + line.abscission_px[1] * n[0];
        assert!(a_along.abs() < 1e-6);
    }

    #[test]
    fn without_enough_stem_pixels_nothing_is_refined() {
        let evidence =
            StemEvidence { pedicel: vec![pixel(0.5, 1.0); 3], peduncle: Vec::new(), pedicel_radius_px: 1.5 };
        let o = obs();
        assert!(refine_line(&o, &evidence, &keypoint_variances(&o, &FusionParams::default()), 8).is_none());
    }

    #[test]
    fn prior_spread_matches_the_isotropic_formula() {
        let o = PedicelObservation { sigma_px: None, ..obs() };
        let params = FusionParams { keypoint_sigma_px: 1.5, ..FusionParams::default() };
        let s = KeypointSpread::prior(&o, &params);
        assert!((s.perp_var_px2 - 2.0 * 1.5 * 1.5).abs() < 1e-12);
        assert!((s.pos_var_px2 - 1.5 * 1.5).abs() < 1e-12);
    }
}

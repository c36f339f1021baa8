//! The `fit` fusion of pipeline P1: fruit sphere + ray-anchored pedicel and peduncle fit,
//! one fit per calyx hypothesis, the most plausible one kept with an honest uncertainty.
//!
//! # Visible or hidden calyx
//! The depth seen at the calyx pixel is the fruit's front surface whether the calyx is on
//! the near side (visible) or the far side (hidden): it cannot decide alone. What decides:
//! - **the pedicel must leave the fruit outwards**: a calyx hypothesis whose fitted pedicel
//!   makes more than `max_calyx_angle_deg` with the sphere's outward normal at the calyx
//!   would run through the fruit, and is dropped;
//! - **the pixels**: each hypothesis' robust cost over the band pixels (a pixel on the fruit
//!   may be explained by the fruit's surface instead of the stem; under the hidden
//!   hypothesis it must be, since the fruit hides the pedicel there);
//! - **the keypoint's score**: a low calyx score (< `hidden_score_threshold`) makes hidden
//!   the more likely prior.
//!
//! The hypotheses' probabilities also widen the reported uncertainty by their spread.

use nalgebra::{Point3, Vector3};
use rand::SeedableRng;
use rand_pcg::Pcg64;

use super::anchored::{
    ABSCISSION, AlongLineError, AnchoredFit, BRANCH, Band, CALYX, Noise, Prior, Setup, fit_anchored,
    propagate, stem_radius_m,
};
use super::pixels::{BandPixel, Segment2, fruit_points, gather_band};
use super::refine::{KeypointSpread, StemEvidence};
use super::sample::{KeypointSample, fruit_guard, sample_fruit, sample_keypoint};
use super::sphere::{RayPrior, SphereFit, fit_sphere_robust};
use super::{
    FusedPedicel, FusionDiagnostics, FusionError, FusionParams, METHOD_FIT, PedicelObservation, usable,
};
use crate::camera::CameraIntrinsics;
use crate::depth::DepthImage;

/// Where the calyx is taken to lie on its ray.
#[derive(Debug, Clone, Copy, PartialEq)]
enum CalyxHypothesis {
    /// On the sphere's near intersection.
    Visible,
    /// On the sphere's far intersection, behind the fruit.
    Hidden,
    /// The ray grazes past the sphere: at its closest approach.
    Rim,
    /// No sphere: from the pixels, with a weak prior from the sampled depth.
    Free,
}

/// One hypothesis, fitted.
struct Candidate {
    hypothesis: CalyxHypothesis,
    /// The calyx prior the fit had.
    prior: Option<Prior>,
    fit: AnchoredFit,
    calyx: Point3<f64>,
    abscission: Point3<f64>,
    branch: Point3<f64>,
    direction: Vector3<f64>,
    outward: Option<f64>,
    /// Pedicel radius used, metres.
    pedicel_radius_m: f64,
}

impl Candidate {
    /// Midway between calyx and abscission.
    fn cut_point(&self) -> Point3<f64> {
        self.calyx + (self.abscission - self.calyx) * 0.5
    }
}

/// What every step of the fit reads: the frame, the target's keypoints and the settings, and
/// the target's stems in the image.
struct Input<'a> {
    depth: &'a DepthImage,
    camera: &'a CameraIntrinsics,
    obs: &'a PedicelObservation,
    params: &'a FusionParams,
    /// Calyx to abscission.
    pedicel: Segment2,
    /// Abscission to branch point, when the branch keypoint is usable.
    peduncle: Option<Segment2>,
    /// Mean focal length, pixels.
    focal_px: f64,
    /// Pixel rays (`z = 1`) of the calyx, abscission and branch point (the abscission's
    /// again without a branch point).
    rays: [Vector3<f64>; 3],
}

impl<'a> Input<'a> {
    fn new(
        depth: &'a DepthImage,
        camera: &'a CameraIntrinsics,
        obs: &'a PedicelObservation,
        params: &'a FusionParams,
    ) -> Result<Self, FusionError> {
        let pedicel = Segment2::new(obs.calyx_uv, obs.abscission_uv)
            .ok_or(FusionError::Degenerate("abscission and calyx keypoints are less than a pixel apart"))?;
        let branch_uv = usable(depth, obs.branch_uv);
        let peduncle = branch_uv.and_then(|b| Segment2::new(obs.abscission_uv, b));
        let focal_px = 0.5 * (camera.fx + camera.fy);
        let ray =
            |[u, v]: [f64; 2]| Vector3::new((u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0);
        let rays = [
            ray(obs.calyx_uv),
            ray(obs.abscission_uv),
            branch_uv.map(ray).unwrap_or_else(|| ray(obs.abscission_uv)),
        ];
        Ok(Self { depth, camera, obs, params, pedicel, peduncle, focal_px, rays })
    }
}

/// The stem pixels the fit explains, each band's with the stem's radius measured on them.
struct StemBands {
    pedicel_px: Vec<BandPixel>,
    peduncle_px: Vec<BandPixel>,
    /// Pedicel and peduncle radius, metres.
    radii_m: [f64; 2],
}

/// The chosen hypothesis' spread: the fit's, the models', the keypoints' and the other
/// hypotheses'.
struct Uncertainty {
    /// Midway between calyx and abscission, camera frame, metres.
    cut_point: Point3<f64>,
    direction_std_deg: f64,
    position_std_m: f64,
}

/// The `fit` fusion of one target with its stem bands `band_half_width_px` wide and the
/// keypoints' 2D error `spread`; also the stem pixels that supported it. Errors when the
/// depth cannot support a fit.
pub(crate) fn fit_pedicel(
    depth: &DepthImage,
    camera: &CameraIntrinsics,
    obs: &PedicelObservation,
    params: &FusionParams,
    band_half_width_px: f64,
    spread: &KeypointSpread,
) -> Result<(FusedPedicel, StemEvidence), FusionError> {
    let input = Input::new(depth, camera, obs, params)?;
    let mut reasons: Vec<String> = Vec::new();
    let (sphere_fit, mean_count) = fit_fruit(&input, &mut reasons);
    let (noise_frac, noise) = measure_noise(sphere_fit.as_ref(), mean_count, params);
    let (gate, sampled_calyx) = depth_gate(&input, sphere_fit.as_ref())?;
    let bands = gather_stem_bands(&input, band_half_width_px, gate, sphere_fit.as_ref());
    let candidates = fit_hypotheses(&input, &bands, noise, sphere_fit.as_ref(), sampled_calyx, spread)?;
    let (probs, best) = choose_hypothesis(&input, &candidates, &mut reasons);
    let chosen = &candidates[best];
    let Uncertainty { cut_point, direction_std_deg, position_std_m } =
        uncertainty(&input, &candidates, &probs, best, spread);

    let pedicel_inliers = chosen.fit.inliers.first().copied().unwrap_or(0);
    let peduncle_inliers = chosen.fit.inliers.get(1).copied().unwrap_or(0);
    let support_px = pedicel_inliers + peduncle_inliers;
    let unreliable = reliability(params, direction_std_deg, position_std_m, support_px, reasons);
    let hidden_probability = sphere_fit.as_ref().map(|_| {
        candidates
            .iter()
            .zip(&probs)
            .filter(|(c, _)| c.hypothesis == CalyxHypothesis::Hidden)
            .map(|(_, p)| p)
            .sum()
    });
    let fruit_center = match &sphere_fit {
        Some(fit) => Some(fit.sphere.center),
        None => usable(depth, obs.fruit_center_uv)
            .and_then(|uv| sample_keypoint(depth, camera, uv, &params.sampling, None))
            .map(|s| s.point),
    };
    let fused = FusedPedicel {
        abscission: chosen.abscission,
        calyx: chosen.calyx,
        branch: (input.peduncle.is_some() && peduncle_inliers > 0).then_some(chosen.branch),
        fruit_center,
        direction: chosen.direction,
        cut_point,
        fruit: sphere_fit.as_ref().map(|f| f.sphere),
        calyx_hidden: match chosen.hypothesis {
            CalyxHypothesis::Visible | CalyxHypothesis::Rim => Some(false),
            CalyxHypothesis::Hidden => Some(true),
            CalyxHypothesis::Free => None,
        },
        direction_std_deg,
        position_std_m,
        support_px,
        unreliable,
        method: METHOD_FIT,
        refined_uv: [None; 4],
        diagnostics: FusionDiagnostics {
            pedicel_px: pedicel_inliers,
            peduncle_px: peduncle_inliers,
            fruit_px: sphere_fit.as_ref().map_or(0, |f| f.inliers),
            depth_noise_frac: noise_frac,
            hidden_probability,
            pedicel_radius_m: Some(chosen.pedicel_radius_m),
            fallback: None,
        },
    };
    if !fused.is_finite() || fused.calyx.z <= 0.0 || fused.abscission.z <= 0.0 {
        return Err(FusionError::Degenerate(
            "the fit produced a point behind the camera or a non-finite value",
        ));
    }
    let evidence = StemEvidence {
        pedicel: inlier_pixels(&chosen.fit, 0, &bands.pedicel_px),
        peduncle: if input.peduncle.is_some() {
            inlier_pixels(&chosen.fit, 1, &bands.peduncle_px)
        } else {
            Vec::new()
        },
        pedicel_radius_px: input.focal_px
            * chosen.pedicel_radius_m
            * chosen.fit.w[CALYX].max(chosen.fit.w[ABSCISSION]),
    };
    Ok((fused, evidence))
}

/// Step 1, the fruit: a robust sphere through the fruit's pixels (the fruit-centre
/// keypoint's ray as a prior), and how many pixels stand behind each of its points on
/// average. A sphere far from that keypoint is noted in `reasons`.
fn fit_fruit(input: &Input<'_>, reasons: &mut Vec<String>) -> (Option<SphereFit>, f64) {
    let Input { depth, camera, obs, params, focal_px, .. } = *input;
    let stems: Vec<Segment2> = std::iter::once(input.pedicel).chain(input.peduncle).collect();
    let fruit = fruit_points(depth, camera, obs, &stems, params);
    let fruit_pts = &fruit.points;
    let center_prior =
        usable(depth, obs.fruit_center_uv).filter(|_| params.fruit_center_sigma_px.is_finite()).map(|uv| {
            RayPrior { ray: camera.ray(uv[0], uv[1]), sigma_rad: params.fruit_center_sigma_px / focal_px }
        });
    let sphere_fit = (fruit_pts.len() >= params.fruit_min_points)
        .then(|| fit_sphere_robust(fruit_pts, &params.fruit, center_prior.as_ref()))
        .flatten();
    if let (Some(fit), Some(uv)) = (&sphere_fit, usable(depth, obs.fruit_center_uv))
        && let Some((u, v)) = camera.project(&fit.sphere.center)
    {
        let off_px = (u - uv[0]).hypot(v - uv[1]);
        let radius_px = focal_px * fit.sphere.radius_m / fit.sphere.center.z.max(1e-6);
        if off_px > (0.5 * radius_px).max(10.0) {
            reasons.push(format!("fruit sphere centre lies {off_px:.0} px from the fruit-centre keypoint"));
        }
    }
    (sphere_fit, fruit.mean_count)
}

/// Step 2, the noise, measured on the fruit as a fraction of depth (the assumed fraction
/// without a fruit); also the measured fraction alone, for the diagnostics.
///
/// The sphere fit minimises depth residuals: its robust sigma is the depth noise of a
/// block mean of `mean_count` pixels.
fn measure_noise(
    sphere_fit: Option<&SphereFit>,
    mean_count: f64,
    params: &FusionParams,
) -> (Option<f64>, Noise) {
    let noise_frac = sphere_fit.map(|fit| fit.residual_std_m * mean_count.sqrt() / fit.sphere.center.z);
    let noise = Noise {
        frac: noise_frac.unwrap_or(params.assumed_depth_noise_frac),
        floor_m: params.min_depth_sigma_m,
    };
    (noise_frac, noise)
}

/// Step 3, the depth gate around the target (metres, nearest and farthest), and the
/// sampled calyx, the fallback calyx depth without a fruit. Errors when neither the fruit
/// nor the sampled keypoints give a depth.
///
/// Sampled behind the same guard as the `sample` fusion: a thin stem often shows the
/// background.
fn depth_gate(
    input: &Input<'_>,
    sphere_fit: Option<&SphereFit>,
) -> Result<((f64, f64), Option<KeypointSample>), FusionError> {
    let Input { depth, camera, obs, params, .. } = *input;
    let guard = fruit_guard(sample_fruit(depth, camera, obs, params).as_ref(), params);
    let sampled_calyx = sample_keypoint(depth, camera, obs.calyx_uv, &params.sampling, guard);
    let gate = match sphere_fit {
        Some(fit) => {
            let s = fit.sphere;
            (
                s.center.z - s.radius_m - params.foreground_ahead_m,
                s.center.z + s.radius_m + params.background_behind_m,
            )
        }
        None => {
            let sampled_abscission =
                sample_keypoint(depth, camera, obs.abscission_uv, &params.sampling, guard);
            let zs: Vec<f64> =
                [sampled_calyx, sampled_abscission].iter().flatten().map(|s| s.point.z).collect();
            if zs.is_empty() {
                return Err(FusionError::NoDepth { keypoint: "calyx" });
            }
            let lo = zs.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = zs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            (lo - params.foreground_ahead_m, hi + params.background_behind_m)
        }
    };
    let gate = (gate.0.max(f64::from(params.sampling.min_m)), gate.1.min(f64::from(params.sampling.max_m)));
    Ok((gate, sampled_calyx))
}

/// Step 4, the stem bands `half_width_px` wide within the depth `gate`, each pixel with the
/// fruit's surface along its ray, and the stems' radii measured on them.
fn gather_stem_bands(
    input: &Input<'_>,
    half_width_px: f64,
    gate: (f64, f64),
    sphere_fit: Option<&SphereFit>,
) -> StemBands {
    let Input { depth, camera, params, pedicel, peduncle, focal_px, .. } = *input;
    let half = half_width_px;
    let mut pedicel_px = gather_band(depth, camera, &pedicel, half, gate, peduncle.as_ref());
    let mut peduncle_px =
        peduncle.map(|s| gather_band(depth, camera, &s, half, gate, Some(&pedicel))).unwrap_or_default();
    // The branch is thicker than the peduncle: near the branch point the band sees it.
    if let Some(s) = &peduncle {
        let keep = 1.0 - (params.branch_trim_px / s.length_px).min(0.5);
        peduncle_px.retain(|p| p.lambda <= keep);
    }
    if let Some(fit) = sphere_fit {
        for p in pedicel_px.iter_mut().chain(peduncle_px.iter_mut()) {
            p.fruit_z_m = fit.sphere.ray_intersections(&p.ray).map(|(near, _)| near);
        }
    }
    let pedicel_radius_m = stem_radius_m(&pedicel_px, focal_px, params.default_stem_radius_m);
    let peduncle_radius_m = stem_radius_m(&peduncle_px, focal_px, params.default_stem_radius_m);
    StemBands { pedicel_px, peduncle_px, radii_m: [pedicel_radius_m, peduncle_radius_m] }
}

/// Step 5, one fit per calyx hypothesis: those the sphere allows, or without a sphere one
/// free calyx with a weak prior from its `sampled_calyx` depth. Errors when no hypothesis
/// can be fitted.
fn fit_hypotheses(
    input: &Input<'_>,
    bands: &StemBands,
    noise: Noise,
    sphere_fit: Option<&SphereFit>,
    sampled_calyx: Option<KeypointSample>,
    spread: &KeypointSpread,
) -> Result<Vec<Candidate>, FusionError> {
    let hypotheses: Vec<(CalyxHypothesis, Option<Prior>)> = match sphere_fit {
        Some(fit) => {
            let ray_cov = ray_covariance(input.camera, spread.calyx_cov_px2);
            let along = spread
                .calyx_along
                .map(|(d, var)| (Vector3::new(d[0] / input.camera.fx, d[1] / input.camera.fy, 0.0), var));
            calyx_priors(fit, &input.rays[CALYX], &ray_cov, along, input.params.calyx_model_sigma_m)
        }
        None => {
            let prior = sampled_calyx.map(|s| Prior {
                vertex: CALYX,
                w: 1.0 / s.point.z,
                sigma_w: 0.02 / s.point.z.powi(2),
                robust: false,
                along: None,
            });
            vec![(CalyxHypothesis::Free, prior)]
        }
    };
    let candidates: Vec<Candidate> = hypotheses
        .into_iter()
        .filter_map(|(hypothesis, prior)| fit_candidate(input, bands, noise, sphere_fit, hypothesis, prior))
        .collect();
    if candidates.is_empty() {
        return Err(FusionError::TooFewPoints {
            what: "pedicel and peduncle",
            found: bands.pedicel_px.len() + bands.peduncle_px.len(),
            needed: 2,
        });
    }
    Ok(candidates)
}

/// One hypothesis fitted, and fitted again with the stems' radii measured on the pixels the
/// first fit kept when they moved; `None` when it cannot be fitted or no band supports it.
fn fit_candidate(
    input: &Input<'_>,
    bands: &StemBands,
    noise: Noise,
    sphere_fit: Option<&SphereFit>,
    hypothesis: CalyxHypothesis,
    prior: Option<Prior>,
) -> Option<Candidate> {
    let Input { params, focal_px, rays, .. } = *input;
    let priors: Vec<Prior> = prior.into_iter().collect();
    let setup = Setup {
        rays,
        priors: &priors,
        noise,
        focal_px,
        tukey_c: params.tukey_c,
        ransac_iterations: params.ransac_iterations,
    };
    let fit_with = |radii: [f64; 2]| {
        let mut fit_bands = vec![Band {
            pixels: &bands.pedicel_px,
            ends: [CALYX, ABSCISSION],
            radius_m: radii[0],
            occluded_by_fruit: hypothesis == CalyxHypothesis::Hidden,
        }];
        if input.peduncle.is_some() {
            fit_bands.push(Band {
                pixels: &bands.peduncle_px,
                ends: [ABSCISSION, BRANCH],
                radius_m: radii[1],
                occluded_by_fruit: false,
            });
        }
        fit_anchored(&fit_bands, &setup, &mut Pcg64::seed_from_u64(params.seed))
    };
    let [pedicel_radius_m, peduncle_radius_m] = bands.radii_m;
    let first = fit_with(bands.radii_m)?;
    // The stems' widths again, from the pixels the fit kept (no mixed pixels, no
    // neighbours), and the fit again when they moved.
    let refined = [(&bands.pedicel_px, pedicel_radius_m), (&bands.peduncle_px, peduncle_radius_m)]
        .into_iter()
        .enumerate()
        .map(|(k, (px, r))| stem_radius_m(&inlier_pixels(&first, k, px), focal_px, r))
        .collect::<Vec<f64>>();
    let radii = [refined[0], refined[1]];
    let moved = (radii[0] - pedicel_radius_m).abs() > 0.05 * pedicel_radius_m
        || (radii[1] - peduncle_radius_m).abs() > 0.05 * peduncle_radius_m;
    let (fit, radii) = match moved.then(|| fit_with(radii)).flatten() {
        Some(second) => (second, radii),
        None => (first, bands.radii_m),
    };
    // A vertex without evidence (no pixels on its band) is not fixed by the fit.
    let pedicel_support = fit.inliers.first().copied().unwrap_or(0);
    let peduncle_support = fit.inliers.get(1).copied().unwrap_or(0);
    if pedicel_support == 0 && peduncle_support == 0 {
        return None;
    }
    let [c, a, b] = [0, 1, 2].map(|v| Point3::from(rays[v] / fit.w[v]));
    let direction = (a - c).try_normalize(1e-9)?;
    let outward = sphere_fit.map(|s| direction.dot(&s.sphere.normal_at(&c)));
    Some(Candidate {
        hypothesis,
        prior,
        fit,
        calyx: c,
        abscission: a,
        branch: b,
        direction,
        outward,
        pedicel_radius_m: radii[0],
    })
}

/// The pixels of band `band` that `fit` explains (none when the fit has no such band).
fn inlier_pixels(fit: &AnchoredFit, band: usize, px: &[BandPixel]) -> Vec<BandPixel> {
    match fit.inlier_mask.get(band) {
        Some(mask) => px.iter().zip(mask).filter(|(_, m)| **m).map(|(p, _)| *p).collect(),
        None => Vec::new(),
    }
}

/// Step 6, the most plausible hypothesis: each candidate's probability (its cost, its prior
/// from the calyx keypoint's score, zero when its pedicel runs into the fruit) and the
/// index of the most probable. When every pedicel runs into the fruit (noted in `reasons`),
/// the one that points out of it the most.
fn choose_hypothesis(
    input: &Input<'_>,
    candidates: &[Candidate],
    reasons: &mut Vec<String>,
) -> (Vec<f64>, usize) {
    let Input { obs, params, .. } = *input;
    let min_outward = params.max_calyx_angle_deg.to_radians().cos();
    let all_infeasible = candidates.iter().all(|c| c.outward.is_some_and(|o| o < min_outward));
    if all_infeasible {
        reasons.push("the pedicel would run into the fruit under every calyx hypothesis".to_string());
    }
    let hidden_prior = if obs.scores[2] < params.hidden_score_threshold { 0.75 } else { 0.5 };
    let log_weight = |c: &Candidate| {
        let prior: f64 = match c.hypothesis {
            CalyxHypothesis::Hidden => hidden_prior,
            CalyxHypothesis::Visible => 1.0 - hidden_prior,
            _ => 1.0,
        };
        let feasible = all_infeasible || c.outward.is_none_or(|o| o >= min_outward);
        if feasible { -0.5 * c.fit.cost + prior.ln() } else { f64::NEG_INFINITY }
    };
    let logs: Vec<f64> = candidates.iter().map(log_weight).collect();
    let top = logs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut probs: Vec<f64> =
        logs.iter().map(|l| if top.is_finite() { (l - top).exp() } else { 1.0 }).collect();
    if all_infeasible {
        // Least implausible: the one that points out of the fruit the most.
        for (p, c) in probs.iter_mut().zip(candidates) {
            *p = if c.outward == candidates.iter().filter_map(|c| c.outward).reduce(f64::max) {
                1.0
            } else {
                0.0
            };
        }
    }
    let total: f64 = probs.iter().sum();
    probs.iter_mut().for_each(|p| *p /= total.max(f64::MIN_POSITIVE));
    let best = (0..candidates.len()).max_by(|&i, &j| probs[i].total_cmp(&probs[j])).unwrap_or(0);
    (probs, best)
}

/// Step 7, the uncertainty of candidate `best`: the fit's covariance plus the stem model's
/// error, the keypoints' 2D `spread`, and the other hypotheses' spread weighted by their
/// `probs`.
fn uncertainty(
    input: &Input<'_>,
    candidates: &[Candidate],
    probs: &[f64],
    best: usize,
    spread: &KeypointSpread,
) -> Uncertainty {
    let chosen = &candidates[best];
    let mut covariance = chosen.fit.covariance;
    // The calyx's error along the line, which the fit's prior left out, reaches the fit
    // through that prior's mean: a keypoint `s` px along the line from the attachment reads
    // the sphere's inverse depth `s·∂w/∂s` away while the stem's own changes by the line's
    // slope, and the fit moves by its sensitivity to the prior's mean, `Σ e_C / σ_w²`.
    if let Some(p) = chosen.prior
        && let Some(AlongLineError { var_px2, dw_ds }) = p.along
        && input.pedicel.length_px > 0.0
    {
        let line = (chosen.fit.w[ABSCISSION] - chosen.fit.w[CALYX]) / input.pedicel.length_px;
        let sensitivity = covariance.column(CALYX) / (p.sigma_w * p.sigma_w);
        covariance += sensitivity * sensitivity.transpose() * (var_px2 * (dw_ds - line).powi(2));
    }
    for v in [CALYX, ABSCISSION] {
        covariance[(v, v)] += (input.params.stem_model_sigma_m * chosen.fit.w[v].powi(2)).powi(2);
    }
    let (mut dir_var, mut pos_var) = propagate(&chosen.fit.w, &covariance, &input.rays);
    let cut_point = chosen.cut_point();
    for (k, c) in candidates.iter().enumerate() {
        if k != best {
            let angle = c.direction.dot(&chosen.direction).clamp(-1.0, 1.0).acos();
            dir_var += probs[k] * angle * angle;
            pos_var += probs[k] * (c.cut_point() - cut_point).norm_squared();
        }
    }
    dir_var += spread.perp_var_px2 / input.pedicel.length_px.powi(2);
    pos_var += spread.pos_var_px2 * (cut_point.z / input.focal_px).powi(2);
    Uncertainty { cut_point, direction_std_deg: dir_var.sqrt().to_degrees(), position_std_m: pos_var.sqrt() }
}

/// Covariance of a pixel ray `((u − cx)/fx, (v − cy)/fy, 1)` from its pixel's covariance
/// `[σuu, σuv, σvv]`.
fn ray_covariance(camera: &CameraIntrinsics, [uu, uv, vv]: [f64; 3]) -> nalgebra::Matrix3<f64> {
    let (fx, fy) = (camera.fx, camera.fy);
    nalgebra::Matrix3::new(
        uu / (fx * fx),
        uv / (fx * fy),
        0.0,
        uv / (fx * fy),
        vv / (fy * fy),
        0.0,
        0.0,
        0.0,
        0.0,
    )
}

/// The calyx hypotheses a sphere allows, each with its inverse-depth prior. The prior's
/// variance is the sphere's (its centre and radius covariance), the fruit model's, and the
/// calyx keypoint's: a ray `ray_cov` uncertain meets the sphere at an uncertain depth, the
/// more so the steeper the surface there (near the limb, where pedicels are seen leaving).
fn calyx_priors(
    fit: &SphereFit,
    ray: &Vector3<f64>,
    ray_cov: &nalgebra::Matrix3<f64>,
    along: Option<(Vector3<f64>, f64)>,
    model_sigma_m: f64,
) -> Vec<(CalyxHypothesis, Option<Prior>)> {
    let s = fit.sphere;
    let c = s.center.coords;
    let a = ray.norm_squared();
    let b = ray.dot(&c);
    let q = b * b - a * (c.norm_squared() - s.radius_m * s.radius_m);
    // `grad`: ∂t/∂(centre, radius); `gr`: ∂t/∂ray.
    let prior = |t: f64, grad: nalgebra::Vector4<f64>, gr: Vector3<f64>, extra_var: f64| {
        let var = (grad.transpose() * fit.covariance * grad)[(0, 0)]
            + (gr.transpose() * ray_cov * gr)[(0, 0)]
            + model_sigma_m.powi(2)
            + extra_var;
        // A keypoint with an error may be grossly wrong; an exact one (0 px) may not.
        let robust = ray_cov.iter().any(|v| *v != 0.0);
        // w = 1/t: ∂w/∂s = −(∂t/∂ray · ∂ray/∂s)/t².
        let along = along
            .map(|(ray_per_px, var_px2)| AlongLineError { var_px2, dw_ds: -gr.dot(&ray_per_px) / (t * t) });
        Prior { vertex: CALYX, w: 1.0 / t, sigma_w: var.max(0.0).sqrt() / (t * t), robust, along }
    };
    if q > 0.0 {
        // t = (b ∓ √q)/a; ∂t/∂c = (ray ∓ (b·ray − a·c)/√q)/a, ∂t/∂r = ∓ r/√q. A grazing ray
        // (√q → 0) makes the derivatives blow up: the prior then rightly carries little weight.
        let root = q.sqrt().max(1e-4 * a.sqrt() * s.radius_m);
        let dq = (ray * b - c * a) / root;
        // ∂q/∂ray = 2b·c − 2(|c|² − r²)·ray.
        let dq_ray = c * (2.0 * b) - ray * (2.0 * (c.norm_squared() - s.radius_m * s.radius_m));
        [(CalyxHypothesis::Visible, -1.0), (CalyxHypothesis::Hidden, 1.0)]
            .into_iter()
            .map(|(h, sign)| {
                let t = (b + sign * q.sqrt()) / a;
                let gc = (ray + dq * sign) / a;
                let grad = nalgebra::Vector4::new(gc.x, gc.y, gc.z, sign * s.radius_m / root);
                let gr = (c + dq_ray * (sign * 0.5 / root)) / a - ray * (2.0 * t / a);
                (h, Some(prior(t, grad, gr, 0.0)))
            })
            .collect()
    } else {
        let t = b / a;
        let miss_m = (ray * t - c).norm() - s.radius_m;
        let gc = ray / a;
        let grad = nalgebra::Vector4::new(gc.x, gc.y, gc.z, 0.0);
        let gr = c / a - ray * (2.0 * t / a);
        vec![(CalyxHypothesis::Rim, Some(prior(t, grad, gr, miss_m.powi(2) + s.radius_m.powi(2) * 0.01)))]
    }
}

/// The reasons a target is unreliable, joined, or `None`.
pub(crate) fn reliability(
    params: &FusionParams,
    direction_std_deg: f64,
    position_std_m: f64,
    support_px: usize,
    mut reasons: Vec<String>,
) -> Option<String> {
    if direction_std_deg > params.max_direction_std_deg {
        reasons.push(format!(
            "pedicel direction uncertainty {direction_std_deg:.1}° exceeds {:.1}°",
            params.max_direction_std_deg
        ));
    }
    if position_std_m > params.max_position_std_m {
        reasons.push(format!(
            "cut-point uncertainty {:.1} mm exceeds {:.1} mm",
            position_std_m * 1e3,
            params.max_position_std_m * 1e3
        ));
    }
    if support_px < params.min_support_px {
        reasons.push(format!(
            "only {support_px} depth pixels support the pedicel (need {})",
            params.min_support_px
        ));
    }
    (!reasons.is_empty()).then(|| reasons.join("; "))
}

#[cfg(test)]
mod tests {
    use nalgebra::Matrix4;

    use super::*;
    use crate::fusion::Sphere;

    /// The calyx prior's depth spread from the keypoint's 2D error matches a finite
    /// difference of the sphere intersection, and grows towards the limb.
    #[test]
    fn calyx_prior_carries_the_keypoint_error_through_the_sphere() {
        let sphere = Sphere { center: Point3::new(0.0, 0.0, 0.45), radius_m: 0.03 };
        let fit = SphereFit { sphere, inliers: 400, residual_std_m: 0.0, covariance: Matrix4::zeros() };
        let camera = CameraIntrinsics { fx: 600.0, fy: 600.0, cx: 320.0, cy: 240.0, depth_scale: 0.001 };
        let ray = |u: f64| Vector3::new((u - 320.0) / 600.0, 0.0, 1.0);
        // Visible (near) intersection distance along a z = 1 ray: the depth.
        let near = |r: &Vector3<f64>| {
            let (a, b) = (r.norm_squared(), r.dot(&sphere.center.coords));
            let q = b * b - a * (sphere.center.coords.norm_squared() - 0.03 * 0.03);
            (b - q.sqrt()) / a
        };
        let sigma_w = |u: f64, var_px2: f64| {
            let cov = ray_covariance(&camera, [var_px2, 0.0, 0.0]);
            calyx_priors(&fit, &ray(u), &cov, None, 0.0)[0].1.expect("prior").sigma_w
        };
        for u in [330.0, 350.0, 355.0] {
            let t = near(&ray(u));
            let dt_du = (near(&ray(u + 1e-3)) - near(&ray(u - 1e-3))) / 2e-3;
            let want = 2.0 * dt_du.abs() / (t * t);
            let got = sigma_w(u, 4.0);
            assert!((got - want).abs() < 1e-6 * want.max(1.0), "u {u}: {got} vs {want}");
        }
        assert!(sigma_w(355.0, 4.0) > 3.0 * sigma_w(330.0, 4.0), "steeper towards the limb");
        assert_eq!(sigma_w(330.0, 0.0), 0.0, "exact keypoints add nothing");
    }
}

//! The ray-anchored stem fit: a polyline whose vertices lie on given pixel rays (calyx,
//! abscission, branch point), fitted to the depth pixels of thin bands along its 2D
//! segments.
//!
//! Constraining the vertices to their rays keeps each 3D segment in the plane through the
//! camera centre that holds its two keypoint rays (the 2D keypoints fix the image
//! direction), leaving one unknown per vertex: its inverse depth `w = 1/z`. For any 3D line
//! `1/z` is affine along its image, so a pixel whose foot lies at fraction `λ` of a segment
//! observes `1/z_axis = (1 − λ)·w_from + λ·w_to` — linear least squares. The pixel sees the
//! stem's surface, not its axis: `z_axis = z + √(r² − x²)/sin θ · ẑ·ρ̂`, with `x` the
//! pixel's lateral distance from the axis, `θ` the angle between the pixel ray `ρ̂` and the
//! stem. Robustness: RANSAC per band for the start, then Tukey-weighted least squares;
//! pixels within 2 sigmas of the fruit's surface, or nearer it than the stem, are the
//! fruit's and left out.

use nalgebra::{Matrix3, Vector3};
use rand::RngExt;
use rand_pcg::Pcg64;

use super::pixels::BandPixel;

/// A band pixel within this many sigmas of the fruit's surface is taken as fruit.
const FRUIT_EXPLAINS: f64 = 2.0;

/// Indices of the vertices: calyx, abscission, branch point for P1's pedicel and peduncle;
/// a lone stem (P2) uses the first two as its ends.
pub(crate) const CALYX: usize = 0;
/// See [`CALYX`].
pub(crate) const ABSCISSION: usize = 1;
/// See [`CALYX`].
pub(crate) const BRANCH: usize = 2;

/// One band of pixels along the segment between two vertices.
pub(crate) struct Band<'a> {
    /// The pixels, `λ = 0` at `ends[0]`.
    pub pixels: &'a [BandPixel],
    /// The vertices at `λ = 0` and `λ = 1`.
    pub ends: [usize; 2],
    /// Stem radius for the surface-to-axis correction, metres.
    pub radius_m: f64,
    /// Pixels on the fruit cannot show this stem (its calyx end is hidden behind the fruit).
    pub occluded_by_fruit: bool,
}

/// A Gaussian prior on one vertex's inverse depth.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Prior {
    /// Vertex index.
    pub vertex: usize,
    /// Inverse depth, 1/m.
    pub w: f64,
    /// One-sigma, 1/m.
    pub sigma_w: f64,
    /// Whether the prior may be grossly wrong (it comes from a keypoint, which a model can
    /// misplace by tens of pixels): then the refinement weights it like a pixel, by Tukey's
    /// biweight on its residual, so that pixels that disagree by more than `tukey_c` of its
    /// sigmas overrule it. The cost that compares fits keeps it whole.
    pub robust: bool,
    /// The keypoint's error along the stem line that `sigma_w` leaves out: the reported
    /// uncertainty carries it ([`super::pedicel`]), the fit does not.
    pub along: Option<AlongLineError>,
}

/// A prior's keypoint error along the stem line (see [`Prior::along`]).
#[derive(Debug, Clone, Copy)]
pub(crate) struct AlongLineError {
    /// The keypoint's variance along the line, square pixels.
    pub var_px2: f64,
    /// How the prior's mean moves per pixel along the line, `∂w/∂s`, 1/m per pixel.
    pub dw_ds: f64,
}

/// Depth noise model: `σ(z) = max(frac · z, floor)`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Noise {
    /// Relative noise.
    pub frac: f64,
    /// Floor, metres.
    pub floor_m: f64,
}

impl Noise {
    fn sigma_m(&self, z: f64) -> f64 {
        (self.frac * z).max(self.floor_m)
    }
}

/// The fitted polyline.
#[derive(Debug, Clone)]
pub(crate) struct AnchoredFit {
    /// Inverse depths of the vertices, 1/m (an unused vertex keeps its start value).
    pub w: [f64; 3],
    /// Covariance of `w`, already inflated when the residuals exceed the noise model.
    pub covariance: Matrix3<f64>,
    /// Inlier pixels per band.
    pub inliers: Vec<usize>,
    /// Per band, per pixel: whether the stem explains it within 3 sigmas.
    pub inlier_mask: Vec<Vec<bool>>,
    /// Bounded robust cost of all band pixels and priors (for comparing hypotheses).
    pub cost: f64,
    /// `1.4826 · median |r|` of the stem pixels' normalised residuals: how far the noise
    /// model's sigma is from the noise seen (1 when it fits).
    pub robust_residual_scale: f64,
}

/// What the fit needs besides the bands.
pub(crate) struct Setup<'a> {
    /// Pixel rays (`z = 1`) of the vertices.
    pub rays: [Vector3<f64>; 3],
    /// Priors.
    pub priors: &'a [Prior],
    /// Noise model.
    pub noise: Noise,
    /// Mean focal length, pixels.
    pub focal_px: f64,
    /// Tukey constant, sigmas.
    pub tukey_c: f64,
    /// RANSAC iterations per band.
    pub ransac_iterations: usize,
}

/// Per-pixel observation in inverse depth.
#[derive(Clone, Copy)]
struct Obs {
    lambda: f64,
    y: f64,
    sigma: f64,
}

/// Per-pixel constants, computed once per fit.
#[derive(Clone, Copy)]
struct Px {
    lambda: f64,
    z_m: f64,
    sigma_m: f64,
    /// The pixel's unit ray (its z is `1/|ray|` of the `z = 1` ray).
    unit: [f64; 3],
    /// Lateral distance of the ray from the stem's axis, metres.
    lateral_m: f64,
    /// Normalised residual to the fruit's surface, when the ray meets the fruit.
    fruit_r: Option<f64>,
}

/// Per-pixel residuals of one evaluation: observation, normalised residual to the stem,
/// and whether the stem (rather than the fruit) explains the pixel.
type Residuals = Vec<Vec<(Obs, f64, bool)>>;

/// Fits the vertices' inverse depths; `None` when the bands and priors cannot fix them.
pub(crate) fn fit_anchored(bands: &[Band<'_>], setup: &Setup<'_>, rng: &mut Pcg64) -> Option<AnchoredFit> {
    let mut used = [false; 3];
    for b in bands {
        used[b.ends[0]] = true;
        used[b.ends[1]] = true;
    }
    let prepared: Vec<Vec<Px>> = bands
        .iter()
        .map(|band| {
            band.pixels
                .iter()
                .map(|p| {
                    let sigma_m = setup.noise.sigma_m(p.z_m);
                    let n = (p.ray.x * p.ray.x + p.ray.y * p.ray.y + 1.0).sqrt();
                    Px {
                        lambda: p.lambda,
                        z_m: p.z_m,
                        sigma_m,
                        unit: [p.ray.x / n, p.ray.y / n, 1.0 / n],
                        lateral_m: p.perp_px.abs() * p.z_m / setup.focal_px,
                        fruit_r: p.fruit_z_m.map(|zf| (p.z_m - zf) / sigma_m),
                    }
                })
                .collect()
        })
        .collect();
    // Start: RANSAC per band on axis depths corrected for a stem seen side-on.
    let mut starts: Vec<Option<(f64, f64)>> = Vec::with_capacity(bands.len());
    for (band, px) in bands.iter().zip(&prepared) {
        let mean_offset = band.radius_m * std::f64::consts::FRAC_PI_4;
        let obs: Vec<Obs> = px
            .iter()
            .filter(|p| !(band.occluded_by_fruit && p.fruit_r.is_some()))
            .map(|p| observe(p, mean_offset))
            .collect();
        let anchor = setup.priors.iter().find(|p| p.vertex == band.ends[0]).map(|p| (p.w, p.sigma_w));
        starts.push(ransac_band(&obs, anchor, setup.ransac_iterations, setup.tukey_c, rng));
    }
    let prior_of = |v: usize| setup.priors.iter().find(|p| p.vertex == v).map(|p| p.w);
    let mut residuals: Residuals = prepared.iter().map(|p| Vec::with_capacity(p.len())).collect();
    // One start per band that found a line: its own ends from it, the other vertices from
    // the other bands, then the priors.
    let mut best: Option<([f64; 3], f64)> = None;
    for (band, start) in bands.iter().zip(&starts) {
        let Some((y0, y1)) = *start else { continue };
        let mut c = [f64::NAN; 3];
        c[band.ends[0]] = y0;
        c[band.ends[1]] = y1;
        for (other, s) in bands.iter().zip(&starts) {
            if let Some((o0, o1)) = *s {
                for (v, y) in [(other.ends[0], o0), (other.ends[1], o1)] {
                    if c[v].is_nan() {
                        c[v] = y;
                    }
                }
            }
        }
        for (v, cv) in c.iter_mut().enumerate() {
            if cv.is_nan() {
                *cv = prior_of(v).unwrap_or(f64::NAN);
            }
        }
        let any = c.iter().copied().find(|w| w.is_finite()).unwrap_or(f64::NAN);
        for cv in &mut c {
            if cv.is_nan() {
                *cv = any;
            }
        }
        if c.iter().any(|w| !w.is_finite() || *w <= 0.0) {
            continue;
        }
        let cost = evaluate(bands, &prepared, setup, &c, &mut residuals);
        if best.as_ref().is_none_or(|b| cost < b.1) {
            best = Some((c, cost));
        }
    }
    let (mut w, _) = best?;
    let start = w;

    let c = setup.tukey_c;
    let mut covariance = Matrix3::identity();
    let mut h_inverse = Matrix3::identity();
    for _ in 0..12 {
        evaluate(bands, &prepared, setup, &w, &mut residuals);
        let mut h = Matrix3::zeros();
        let mut g = Vector3::zeros();
        let (mut wsum, mut chi2) = (0.0, 0.0);
        for (band, obs) in bands.iter().zip(&residuals) {
            let [i, j] = band.ends;
            let (mut hii, mut hij, mut hjj, mut gi, mut gj) = (0.0, 0.0, 0.0, 0.0, 0.0);
            for &(o, r_norm, on_line) in obs {
                if !on_line || r_norm.abs() >= c {
                    continue;
                }
                let u = r_norm / c;
                let tw = (1.0 - u * u).powi(2);
                let weight = tw / (o.sigma * o.sigma);
                let (a0, a1) = (1.0 - o.lambda, o.lambda);
                hii += weight * a0 * a0;
                hij += weight * a0 * a1;
                hjj += weight * a1 * a1;
                gi += weight * a0 * o.y;
                gj += weight * a1 * o.y;
                wsum += tw;
                chi2 += tw * r_norm * r_norm;
            }
            h[(i, i)] += hii;
            h[(i, j)] += hij;
            h[(j, i)] += hij;
            h[(j, j)] += hjj;
            g[i] += gi;
            g[j] += gj;
        }
        for p in setup.priors {
            let u = (w[p.vertex] - p.w) / p.sigma_w / c;
            let tw = match p.robust {
                false => 1.0,
                true if u.abs() < 1.0 => (1.0 - u * u).powi(2),
                true => 0.0,
            };
            let weight = tw / (p.sigma_w * p.sigma_w);
            h[(p.vertex, p.vertex)] += weight;
            g[p.vertex] += weight * p.w;
        }
        // An unused vertex stays where it is; a used one whose band lost every pixel to
        // the robust weights is held (by a 1 m prior, negligible otherwise) at its start.
        for v in 0..3 {
            let weight = if used[v] { 1.0 / start[v].powi(4) } else { 1.0 };
            h[(v, v)] += weight;
            g[v] += weight * start[v];
        }
        let free = used.iter().filter(|u| **u).count() as f64;
        let inverse = h.try_inverse()?;
        let next: Vector3<f64> = inverse * g;
        if next.iter().any(|x| !x.is_finite() || *x <= 0.0) {
            return None;
        }
        let scale = if wsum > free + 3.0 { (chi2 / (wsum - free)).max(1.0) } else { 1.0 };
        covariance = inverse * scale;
        h_inverse = inverse;
        for v in 0..3 {
            if !used[v] {
                covariance[(v, v)] = 0.0;
            }
        }
        let change = (0..3).map(|v| ((next[v] - w[v]) / w[v]).abs()).fold(0.0, f64::max);
        w = [next[0], next[1], next[2]];
        if change < 1e-6 {
            break;
        }
    }
    let cost = evaluate(bands, &prepared, setup, &w, &mut residuals);
    let sandwich = cluster_covariance(bands, &residuals, setup, &w, &h_inverse, &used, &start);
    if propagate(&w, &sandwich, &setup.rays).0 > propagate(&w, &covariance, &setup.rays).0 {
        covariance = sandwich;
    }
    let inlier_mask: Vec<Vec<bool>> =
        residuals.iter().map(|o| o.iter().map(|(_, r, on)| *on && r.abs() < 3.0).collect()).collect();
    let inliers = inlier_mask.iter().map(|m| m.iter().filter(|i| **i).count()).collect();
    let mut abs_r: Vec<f64> =
        residuals.iter().flatten().filter(|(_, _, on)| *on).map(|(_, r, _)| r.abs()).collect();
    let robust_residual_scale = if abs_r.is_empty() {
        1.0
    } else {
        let mid = abs_r.len() / 2;
        1.4826 * *abs_r.select_nth_unstable_by(mid, f64::total_cmp).1
    };
    Some(AnchoredFit { w, covariance, inliers, inlier_mask, cost, robust_residual_scale })
}

/// The covariance of `w` from the residuals themselves: the cluster-robust ("sandwich")
/// estimator `H⁻¹ (Σ_k s_k s_kᵀ) H⁻¹`, `s_k` the summed weighted scores of the pixels of one
/// stretch of a band one stem diameter long (plus each prior's information). Depth errors
/// along a stem are not independent: a line placed a little off in the image, mixed pixels
/// and the surface-to-axis model shift whole stretches of pixels together, and a fit that
/// counts every pixel as independent is too sure of itself. Summing the scores within a
/// stretch before squaring counts such a shared error once per stretch; when the errors
/// are independent the estimator agrees with the model-based covariance.
fn cluster_covariance(
    bands: &[Band<'_>],
    residuals: &Residuals,
    setup: &Setup<'_>,
    w: &[f64; 3],
    h_inverse: &Matrix3<f64>,
    used: &[bool; 3],
    start: &[f64; 3],
) -> Matrix3<f64> {
    let c = setup.tukey_c;
    let mut meat = Matrix3::zeros();
    for (band, obs) in bands.iter().zip(residuals) {
        let [i, j] = band.ends;
        let (ri, rj) = (setup.rays[i], setup.rays[j]);
        let length_px = setup.focal_px * (ri.x - rj.x).hypot(ri.y - rj.y);
        let diameter_px = 2.0 * band.radius_m * setup.focal_px * 0.5 * (w[i] + w[j]);
        let clusters = (length_px / diameter_px.max(1.0)).floor().clamp(2.0, 64.0) as usize;
        let mut scores = vec![Vector3::zeros(); clusters];
        for &(o, r_norm, on_line) in obs {
            if !on_line || r_norm.abs() >= c {
                continue;
            }
            let u = r_norm / c;
            let tw = (1.0 - u * u).powi(2);
            let k = ((o.lambda.clamp(0.0, 1.0) * clusters as f64) as usize).min(clusters - 1);
            let score = tw * r_norm / o.sigma;
            scores[k][i] += score * (1.0 - o.lambda);
            scores[k][j] += score * o.lambda;
        }
        for s in &scores {
            meat += s * s.transpose();
        }
    }
    for p in setup.priors {
        meat[(p.vertex, p.vertex)] += 1.0 / (p.sigma_w * p.sigma_w);
    }
    for v in 0..3 {
        meat[(v, v)] += if used[v] { 1.0 / start[v].powi(4) } else { 1.0 };
    }
    let mut cov = h_inverse * meat * h_inverse;
    for v in 0..3 {
        if !used[v] {
            cov[(v, v)] = 0.0;
        }
    }
    cov
}

/// Fills `out` with every band pixel's residuals at `w` and returns the bounded robust
/// cost of all pixels and priors.
fn evaluate(
    bands: &[Band<'_>],
    prepared: &[Vec<Px>],
    setup: &Setup<'_>,
    w: &[f64; 3],
    out: &mut Residuals,
) -> f64 {
    let c2 = setup.tukey_c * setup.tukey_c;
    let mut cost = 0.0;
    for ((band, px), res) in bands.iter().zip(prepared).zip(out.iter_mut()) {
        res.clear();
        let [i, j] = band.ends;
        let from = setup.rays[i] / w[i];
        let to = setup.rays[j] / w[j];
        let axis = (to - from).try_normalize(1e-12).unwrap_or_else(Vector3::y);
        let r2 = band.radius_m * band.radius_m;
        for p in px {
            // Surface → axis along the ray: √(r² − x²)/sin θ, in depth units (× unit.z).
            let offset = if p.lateral_m < band.radius_m {
                let u = p.unit;
                let cx = u[1] * axis.z - u[2] * axis.y;
                let cy = u[2] * axis.x - u[0] * axis.z;
                let cz = u[0] * axis.y - u[1] * axis.x;
                let sin_theta = (cx * cx + cy * cy + cz * cz).sqrt().max(0.3);
                (r2 - p.lateral_m * p.lateral_m).sqrt() / sin_theta * u[2]
            } else {
                0.0
            };
            let o = observe(p, offset);
            let predicted = (1.0 - o.lambda) * w[i] + o.lambda * w[j];
            let r_line = (o.y - predicted) / o.sigma;
            // A pixel the fruit's surface explains is the fruit's: a stem line that runs
            // along the fruit's surface must not claim it (that line would be the fruit).
            let (r_eff, on_line) = match p.fruit_r {
                Some(rf) if band.occluded_by_fruit => (rf, false),
                Some(rf) if rf.abs() < FRUIT_EXPLAINS || rf.abs() < r_line.abs() => (rf, false),
                _ => (r_line, true),
            };
            cost += (r_eff * r_eff).min(c2);
            res.push((o, r_line, on_line));
        }
    }
    for p in setup.priors {
        cost += ((w[p.vertex] - p.w) / p.sigma_w).powi(2);
    }
    cost
}

fn observe(p: &Px, offset_m: f64) -> Obs {
    let z_axis = p.z_m + offset_m;
    Obs { lambda: p.lambda, y: 1.0 / z_axis, sigma: p.sigma_m / (z_axis * z_axis) }
}

/// Stem radius from its width in the image: feet of a stem's pixels spread evenly over
/// `[−r, r]`, so `r ≈ 2 · mean |perp|`. Only pixels off the fruit count (next to the fruit
/// the band also holds fruit surface), and away from the segment's ends.
pub(crate) fn stem_radius_m(pixels: &[BandPixel], focal_px: f64, default_m: f64) -> f64 {
    // Away from the ends too: the joints (knuckle, branch) are thicker.
    let off_fruit: Vec<&BandPixel> =
        pixels.iter().filter(|p| p.fruit_z_m.is_none() && (0.15..=0.85).contains(&p.lambda)).collect();
    if off_fruit.len() < 6 {
        return default_m;
    }
    let n = off_fruit.len() as f64;
    let mean_perp = off_fruit.iter().map(|p| p.perp_px.abs()).sum::<f64>() / n;
    let mean_z = off_fruit.iter().map(|p| p.z_m).sum::<f64>() / n;
    (2.0 * mean_perp * mean_z / focal_px).clamp(0.0005, 0.006)
}

/// Variances of the direction of vertex 0 → vertex 1 (rad², RMS over its two tangent axes)
/// and of their midpoint (m², 3D) from the covariance of the inverse depths, by central
/// differences.
pub(crate) fn propagate(w: &[f64; 3], covariance: &Matrix3<f64>, rays: &[Vector3<f64>; 3]) -> (f64, f64) {
    let eval = |w: &[f64; 3]| {
        let c = rays[CALYX] / w[CALYX];
        let a = rays[ABSCISSION] / w[ABSCISSION];
        ((a - c).normalize(), (a + c) * 0.5)
    };
    let mut jd = Matrix3::zeros();
    let mut jo = Matrix3::zeros();
    for k in 0..2 {
        let h = 1e-6 * w[k];
        let (mut plus, mut minus) = (*w, *w);
        plus[k] += h;
        minus[k] -= h;
        let (dp, op) = eval(&plus);
        let (dm, om) = eval(&minus);
        jd.set_column(k, &((dp - dm) / (2.0 * h)));
        jo.set_column(k, &((op - om) / (2.0 * h)));
    }
    let dir = (jd * covariance * jd.transpose()).trace();
    let pos = (jo * covariance * jo.transpose()).trace();
    (dir.max(0.0), pos.max(0.0))
}

/// MSAC line `y(λ) = y0 + (y1 − y0)·λ` through the observations; with an `anchor` (a prior
/// on `y0`) half the hypotheses pass through it. Returns `(y0, y1)`.
fn ransac_band(
    obs: &[Obs],
    anchor: Option<(f64, f64)>,
    iterations: usize,
    tukey_c: f64,
    rng: &mut Pcg64,
) -> Option<(f64, f64)> {
    let c2 = tukey_c * tukey_c;
    // Hypotheses are scored on at most ~96 observations (an even stride), for speed.
    let scored: Vec<Obs> = obs.iter().step_by(obs.len().div_ceil(96).max(1)).copied().collect();
    let cost_of = |y0: f64, y1: f64| {
        let mut cost: f64 =
            scored.iter().map(|o| ((o.y - (y0 + (y1 - y0) * o.lambda)) / o.sigma).powi(2).min(c2)).sum();
        if let Some((a, s)) = anchor {
            cost += ((y0 - a) / s).powi(2).min(c2);
        }
        cost
    };
    let mut best: Option<(f64, f64, f64)> = None;
    let mut consider = |y0: f64, y1: f64| {
        if !y0.is_finite() || !y1.is_finite() || y0 <= 0.0 || y1 <= 0.0 {
            return;
        }
        let cost = cost_of(y0, y1);
        if best.as_ref().is_none_or(|b| cost < b.2) {
            best = Some((y0, y1, cost));
        }
    };
    match obs.len() {
        0 => return None,
        1 => {
            let o = obs[0];
            match anchor {
                Some((a, _)) if o.lambda > 0.05 => consider(a, a + (o.y - a) / o.lambda),
                _ => consider(o.y, o.y),
            }
        }
        n => {
            for k in 0..iterations.max(1) {
                let p = obs[rng.random_range(0..n)];
                if let (Some((a, _)), true) = (anchor, k % 2 == 0) {
                    if p.lambda > 0.1 {
                        consider(a, a + (p.y - a) / p.lambda);
                    }
                    continue;
                }
                let q = obs[rng.random_range(0..n)];
                let dl = q.lambda - p.lambda;
                if dl.abs() < 0.1 {
                    // Too close along the segment for a slope: a level line through both.
                    consider(0.5 * (p.y + q.y), 0.5 * (p.y + q.y));
                    continue;
                }
                let slope = (q.y - p.y) / dl;
                consider(p.y - slope * p.lambda, p.y + slope * (1.0 - p.lambda));
            }
        }
    }
    best.map(|(y0, y1, _)| (y0, y1))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn pixel(lambda: f64, z: f64) -> BandPixel {
        BandPixel {
            lambda,
            perp_px: 0.0,
            z_m: z,
            ray: Vector3::new(0.0, -0.1 * lambda, 1.0),
            fruit_z_m: None,
        }
    }

    #[test]
    fn anchored_fit_recovers_inverse_depth_line_and_rejects_outliers() {
        // Axis depth from 0.50 (λ = 0) to 0.48 (λ = 1): 1/z is affine in λ.
        let (w0, w1) = (1.0 / 0.50, 1.0 / 0.48);
        let mut pixels: Vec<BandPixel> =
            (0..40).map(|k| k as f64 / 39.0).map(|l| pixel(l, 1.0 / ((1.0 - l) * w0 + l * w1))).collect();
        for k in 0..10 {
            pixels.push(pixel(k as f64 / 10.0, 0.9)); // background
        }
        let bands =
            [Band { pixels: &pixels, ends: [CALYX, ABSCISSION], radius_m: 0.0, occluded_by_fruit: false }];
        let setup = Setup {
            rays: [Vector3::z(), Vector3::new(0.0, -0.1, 1.0), Vector3::z()],
            priors: &[],
            noise: Noise { frac: 0.0, floor_m: 0.0005 },
            focal_px: 600.0,
            tukey_c: 4.685,
            ransac_iterations: 64,
        };
        let fit = fit_anchored(&bands, &setup, &mut Pcg64::seed_from_u64(1)).expect("fit");
        assert!((fit.w[CALYX] - w0).abs() < 1e-9 && (fit.w[ABSCISSION] - w1).abs() < 1e-9, "{:?}", fit.w);
        assert_eq!(fit.inliers, vec![40]);
        // A strong prior pulls the calyx end, the pixels keep the rest.
        let priors = [Prior { vertex: CALYX, w: w0, sigma_w: 1e-6, robust: false, along: None }];
        let pinned = fit_anchored(&bands, &Setup { priors: &priors, ..setup }, &mut Pcg64::seed_from_u64(1))
            .expect("fit");
        assert!((pinned.w[CALYX] - w0).abs() < 1e-6);
    }

    #[test]
    fn a_robust_prior_the_pixels_contradict_loses_its_pull() {
        let (w0, w1) = (1.0 / 0.50, 1.0 / 0.48);
        let pixels: Vec<BandPixel> =
            (0..40).map(|k| k as f64 / 39.0).map(|l| pixel(l, 1.0 / ((1.0 - l) * w0 + l * w1))).collect();
        let bands =
            [Band { pixels: &pixels, ends: [CALYX, ABSCISSION], radius_m: 0.0, occluded_by_fruit: false }];
        // As sure as the pixels are, and ten of its sigmas off them.
        let sigma_w = 5e-4;
        let fit_with = |robust: bool| {
            let priors = [Prior { vertex: CALYX, w: w0 + 10.0 * sigma_w, sigma_w, robust, along: None }];
            let setup = Setup {
                rays: [Vector3::z(), Vector3::new(0.0, -0.1, 1.0), Vector3::z()],
                priors: &priors,
                noise: Noise { frac: 0.0, floor_m: 0.0005 },
                focal_px: 600.0,
                tukey_c: 4.685,
                ransac_iterations: 64,
            };
            fit_anchored(&bands, &setup, &mut Pcg64::seed_from_u64(1)).expect("fit").w[CALYX]
        };
        let (gaussian, robust) = (fit_with(false), fit_with(true));
        assert!(gaussian - w0 > 1e-3, "a Gaussian prior pulls the calyx end: {gaussian} vs {w0}");
        assert!((robust - w0).abs() < 1e-6, "a robust one is overruled: {robust} vs {w0}");
    }

    #[test]
    fn anchored_fit_needs_some_evidence() {
        let bands =
            [Band { pixels: &[], ends: [CALYX, ABSCISSION], radius_m: 0.0, occluded_by_fruit: false }];
        let setup = Setup {
            rays: [Vector3::z(); 3],
            priors: &[],
            noise: Noise { frac: 0.01, floor_m: 0.0005 },
            focal_px: 600.0,
            tukey_c: 4.685,
            ransac_iterations: 8,
        };
        assert!(fit_anchored(&bands, &setup, &mut Pcg64::seed_from_u64(1)).is_none());
    }

    #[test]
    fn errors_shared_along_the_stem_widen_the_covariance_independent_ones_do_not() {
        // A 60-pixel stem at 0.5 m, 1 % depth noise. Independent noise: the cluster-robust
        // covariance matches the model's (which is kept). The same noise shared by
        // stretches of 15 pixels (4 stretches): four independent errors, not sixty, and the
        // reported direction variance must grow to match (≈ 15× for these sizes).
        let mut rng = Pcg64::seed_from_u64(7);
        let normal = rand_distr::StandardNormal;
        let draws: Vec<f64> = (0..60).map(|_| rand_distr::Distribution::sample(&normal, &mut rng)).collect();
        let band_of = |shared: bool| -> Vec<BandPixel> {
            (0..60)
                .map(|k| {
                    let l = k as f64 / 59.0;
                    let e = if shared { draws[(k / 15) * 15] } else { draws[k] };
                    let mut p = pixel(l, 0.5 * (1.0 + 0.01 * e));
                    p.ray = Vector3::new(0.05 * l, 0.0, 1.0);
                    p
                })
                .collect()
        };
        let setup = Setup {
            rays: [Vector3::z(), Vector3::new(0.05, 0.0, 1.0), Vector3::z()],
            priors: &[],
            noise: Noise { frac: 0.01, floor_m: 0.0005 },
            focal_px: 600.0,
            tukey_c: 4.685,
            ransac_iterations: 16,
        };
        let dir_var = |pixels: &[BandPixel]| {
            // radius 0.5 mm: a stem 0.6 px wide, one stretch per pixel along it (no clusters
            // effect) vs 5 mm (6 px: 5 stretches of 12 px).
            let var = |radius_m: f64| {
                let bands = [Band { pixels, ends: [CALYX, ABSCISSION], radius_m, occluded_by_fruit: false }];
                let fit = fit_anchored(&bands, &setup, &mut Pcg64::seed_from_u64(1)).expect("fit");
                propagate(&fit.w, &fit.covariance, &setup.rays).0
            };
            (var(0.0), var(0.0025))
        };
        let (indep_thin, indep_thick) = dir_var(&band_of(false));
        let (shared_thin, shared_thick) = dir_var(&band_of(true));
        assert!((indep_thick / indep_thin - 1.0).abs() < 0.6, "{indep_thin} vs {indep_thick}");
        assert!(shared_thick > 4.0 * shared_thin, "{shared_thin} vs {shared_thick}");
    }
}

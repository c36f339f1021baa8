//! The same machinery for pipeline P2's grape stem: the segmented stem region's 2D axis
//! fixes the plane through the camera centre that holds the stem, and the ray-anchored
//! robust fit of P1's pedicel (one band, the region's pixels) gives its tilt out of the
//! image.

use nalgebra::{Matrix2, Point3, SymmetricEigen, Vector2, Vector3};
use rand::SeedableRng;
use rand_pcg::Pcg64;

use super::FusionError;
use super::anchored::{ABSCISSION, Band, CALYX, Noise, Setup, fit_anchored, propagate, stem_radius_m};
use super::line::{LineFitParams, fit_line_robust};
use super::pixels::{BandPixel, Segment2};
use crate::camera::CameraIntrinsics;
use crate::depth::DepthImage;

/// Constants of [`fuse_stem`].
#[derive(Debug, Clone, PartialEq)]
pub struct StemFusionParams {
    /// RANSAC iterations, seed and fewest inliers come from here; the whole of it is used
    /// for regions too round to give an image direction ([`fit_line_robust`] in 3D).
    pub line: LineFitParams,
    /// Width of the depth layer kept (the densest one: the stem, not what shows through its
    /// holes), metres (default 0.05).
    pub depth_layer_m: f64,
    /// Valid depth range, metres (default 0.05–10).
    pub min_m: f64,
    /// See `min_m`.
    pub max_m: f64,
    /// Fewest valid depth pixels (default 10).
    pub min_pixels: usize,
    /// Below this ratio of the region's 2D principal axes (major/minor) its image direction
    /// is too vague to constrain the fit (default 2.0).
    pub min_elongation: f64,
    /// A stem whose direction uncertainty exceeds this is unreliable, degrees (default 10).
    pub max_direction_std_deg: f64,
    /// Relative depth noise assumed for the first pass (default 0.01); the second pass uses
    /// the noise the residuals show.
    pub assumed_depth_noise_frac: f64,
    /// Depth-noise floor, metres (default 0.0005).
    pub min_depth_sigma_m: f64,
    /// Stem radius when too few pixels show its width, metres (default 0.002).
    pub default_radius_m: f64,
}

impl Default for StemFusionParams {
    fn default() -> Self {
        Self {
            line: LineFitParams::default(),
            depth_layer_m: 0.05,
            min_m: 0.05,
            max_m: 10.0,
            min_pixels: 10,
            min_elongation: 2.0,
            max_direction_std_deg: 10.0,
            assumed_depth_noise_frac: 0.01,
            min_depth_sigma_m: 0.0005,
            default_radius_m: 0.002,
        }
    }
}

/// A stem's 3D line, camera frame, metres.
#[derive(Debug, Clone, PartialEq)]
pub struct FusedStem {
    /// A point on the stem's axis (the inliers' centroid; the surface seen, not the axis).
    pub centroid: Point3<f64>,
    /// Unit direction, pointing up in the image (towards the branch: `y ≤ 0`).
    pub direction: Vector3<f64>,
    /// Span of the inliers along the stem, metres.
    pub length_m: f64,
    /// One-sigma angular uncertainty of `direction`, degrees.
    pub direction_std_deg: f64,
    /// Depth pixels on the line.
    pub support_px: usize,
    /// Whether the fit was constrained to the region's image plane.
    pub in_image_plane: bool,
    /// Why the direction should not be trusted, when its uncertainty is too large.
    pub unreliable: Option<String>,
}

/// Fits the 3D direction of the stem whose pixels (`(u, v)`, original image, as
/// `grape::regions::Region::pixels`) are given, from the depth image. `camera` is taken as
/// valid (a [`crate::frame::Frame`]'s intrinsics were checked when it was built).
pub fn fuse_stem(
    depth: &DepthImage,
    camera: &CameraIntrinsics,
    stem_px: &[(u32, u32)],
    params: &StemFusionParams,
) -> Result<FusedStem, FusionError> {
    let mut valid: Vec<(f64, f64, f64)> = stem_px
        .iter()
        .filter_map(|&(u, v)| {
            let z = f64::from(depth.get(i64::from(u), i64::from(v))?);
            (z >= params.min_m && z <= params.max_m).then_some((f64::from(u), f64::from(v), z))
        })
        .collect();
    let needed = params.min_pixels.max(params.line.min_inliers);
    if valid.len() < needed {
        return Err(FusionError::TooFewPoints { what: "stem", found: valid.len(), needed });
    }
    // The densest depth layer.
    let mut zs: Vec<f64> = valid.iter().map(|p| p.2).collect();
    zs.sort_by(f64::total_cmp);
    let (mut best, mut lo, mut j) = (0, zs[0], 0);
    for i in 0..zs.len() {
        while j < zs.len() && zs[j] <= zs[i] + params.depth_layer_m {
            j += 1;
        }
        if j - i > best {
            (best, lo) = (j - i, zs[i]);
        }
    }
    valid.retain(|p| p.2 >= lo && p.2 <= lo + params.depth_layer_m);
    let points: Vec<Point3<f64>> = valid.iter().map(|&(u, v, z)| camera.deproject(u, v, z)).collect();
    fit_stem_points(camera, &points, stem_px, params).ok_or(FusionError::TooFewPoints {
        what: "stem line",
        found: points.len(),
        needed: params.line.min_inliers,
    })
}

/// The stem's line from its 3D points (depth pixels deprojected from a camera at the
/// origin, already restricted to the stem's depth as the grape pipeline's region depth
/// does), in the plane through the camera centre that holds the region's 2D principal
/// axis. `None` when too few points agree on a line.
///
/// As for P1's pedicel, the line is parameterised by its inverse depths on the rays
/// through the ends of the region's 2D axis, where each pixel's `1/z` is linear — so depth
/// noise, which is along the rays, is modelled as it is, and the fit is unbiased where a
/// principal axis (orthogonal regression) tilts towards the depth axis as the noise grows.
/// A region too round for its image direction to mean much falls back to
/// [`fit_line_robust`] in 3D.
pub fn fit_stem_points(
    camera: &CameraIntrinsics,
    points: &[Point3<f64>],
    stem_px: &[(u32, u32)],
    params: &StemFusionParams,
) -> Option<FusedStem> {
    let focal_px = 0.5 * (camera.fx + camera.fy);
    let Some(segment) = region_axis(stem_px, params.min_elongation) else {
        return fit_unconstrained(points, params);
    };
    let rays = [segment.from, segment.to, segment.to]
        .map(|[u, v]| Vector3::new((u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0));
    let pixels: Vec<BandPixel> = points
        .iter()
        .filter(|p| p.iter().all(|v| v.is_finite()) && p.z > 0.0)
        .filter_map(|p| {
            let (u, v) = camera.project(p)?;
            let (lambda, perp_px) = segment.locate(u, v);
            Some(BandPixel { lambda, perp_px, z_m: p.z, ray: p.coords / p.z, fruit_z_m: None })
        })
        .collect();
    if pixels.len() < params.line.min_inliers.max(2) {
        return None;
    }
    let radius_m = stem_radius_m(&pixels, focal_px, params.default_radius_m);
    let bands = [Band { pixels: &pixels, ends: [CALYX, ABSCISSION], radius_m, occluded_by_fruit: false }];
    let fit_with = |frac: f64| {
        let setup = Setup {
            rays,
            priors: &[],
            noise: Noise { frac, floor_m: params.min_depth_sigma_m },
            focal_px,
            tukey_c: 4.685,
            ransac_iterations: params.line.ransac_iterations,
        };
        fit_anchored(&bands, &setup, &mut Pcg64::seed_from_u64(params.line.seed))
    };
    // The noise is not known here: fit with a guess, then with the noise the residuals show.
    let first = fit_with(params.assumed_depth_noise_frac)?;
    let scale = first.robust_residual_scale.clamp(0.05, 20.0);
    let fit = fit_with(params.assumed_depth_noise_frac * scale).unwrap_or(first);
    let support_px = fit.inliers.first().copied().unwrap_or(0);
    if support_px < params.line.min_inliers {
        return None;
    }
    let (bottom, top) = (rays[0] / fit.w[0], rays[1] / fit.w[1]);
    let along = top - bottom;
    let length_m = along.norm();
    let mut direction = along.try_normalize(1e-12)?;
    if direction.y > 0.0 {
        direction = -direction;
    }
    let (dir_var, _) = propagate(&fit.w, &fit.covariance, &rays);
    let direction_std_deg = dir_var.sqrt().to_degrees();
    let unreliable = (direction_std_deg > params.max_direction_std_deg).then(|| {
        format!(
            "stem direction uncertainty {direction_std_deg:.1}° exceeds {:.1}°",
            params.max_direction_std_deg
        )
    });
    Some(FusedStem {
        centroid: Point3::from((bottom + top) * 0.5),
        direction,
        length_m,
        direction_std_deg,
        support_px,
        in_image_plane: true,
        unreliable,
    })
}

/// The robust 3D line fit, for regions with no clear image direction.
fn fit_unconstrained(points: &[Point3<f64>], params: &StemFusionParams) -> Option<FusedStem> {
    let fit = fit_line_robust(points, &params.line)?;
    let direction = if fit.direction.y > 0.0 { -fit.direction } else { fit.direction };
    let unreliable = (fit.angular_std_deg > params.max_direction_std_deg).then(|| {
        format!(
            "stem direction uncertainty {:.1}° exceeds {:.1}°",
            fit.angular_std_deg, params.max_direction_std_deg
        )
    });
    Some(FusedStem {
        centroid: fit.centroid,
        direction,
        length_m: fit.extent_m,
        direction_std_deg: fit.angular_std_deg,
        support_px: fit.inliers.len(),
        in_image_plane: false,
        unreliable,
    })
}

/// The region's 2D principal axis as a segment spanning its pixels, or `None` when the
/// region is too round (major/minor axis ratio below `min_elongation`).
fn region_axis(stem_px: &[(u32, u32)], min_elongation: f64) -> Option<Segment2> {
    if stem_px.len() < 2 {
        return None;
    }
    let n = stem_px.len() as f64;
    let mean =
        stem_px.iter().map(|&(u, v)| Vector2::new(f64::from(u), f64::from(v))).sum::<Vector2<f64>>() / n;
    let mut cov = Matrix2::zeros();
    for &(u, v) in stem_px {
        let d = Vector2::new(f64::from(u), f64::from(v)) - mean;
        cov += d * d.transpose() / n;
    }
    let eig = SymmetricEigen::new(cov);
    let major = eig.eigenvalues.imax();
    let (l1, l2) = (eig.eigenvalues[major], eig.eigenvalues[1 - major]);
    if !(l1 > 0.0 && l1 >= min_elongation.powi(2) * l2.max(0.0)) {
        return None;
    }
    let axis = eig.eigenvectors.column(major).into_owned();
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for &(u, v) in stem_px {
        let s = (Vector2::new(f64::from(u), f64::from(v)) - mean).dot(&axis);
        lo = lo.min(s);
        hi = hi.max(s);
    }
    let (a, b) = (mean + axis * lo, mean + axis * hi);
    Segment2::new([a.x, a.y], [b.x, b.y])
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    use rand_pcg::Pcg64;

    /// A 4 mm-thick stem from `bottom` to `top` over a wall 0.3 m behind, with 1 % noise;
    /// returns the depth and the stem's pixels (its "segmentation").
    fn stem_scene(
        bottom: Vector3<f64>,
        top: Vector3<f64>,
        seed: u64,
        noise_frac: f64,
    ) -> (DepthImage, CameraIntrinsics, Vec<(u32, u32)>) {
        let camera = CameraIntrinsics { fx: 600.0, fy: 600.0, cx: 320.0, cy: 240.0, depth_scale: 0.001 };
        let (w, h) = (640usize, 480usize);
        let mut rng = Pcg64::seed_from_u64(seed);
        let noise = Normal::new(0.0, 1.0).expect("sigma");
        let axis = top - bottom;
        let mut raw = vec![0.0f32; w * h];
        let mut region = Vec::new();
        // Only the neighbourhood of the stem is rendered; the rest stays invalid.
        for v in 180..300 {
            for u in 260..380 {
                let ray = Vector3::new((u as f64 - 320.0) / 600.0, (v as f64 - 240.0) / 600.0, 1.0);
                let mut z = 0.75;
                // Closest approach of the ray (through the origin) to the stem's axis.
                let (d, r) = (axis.normalize(), ray.normalize());
                let (b, dd, e) = (d.dot(&r), d.dot(&bottom), r.dot(&bottom));
                let denom = 1.0 - b * b;
                if denom > 1e-9 {
                    let s = (b * e - dd) / denom;
                    let t = (e - b * dd) / denom;
                    let dist = (bottom + d * s - r * t).norm();
                    if dist < 0.002 && s >= 0.0 && s <= axis.norm() {
                        z = (t - (0.002f64.powi(2) - dist * dist).sqrt() / denom.sqrt()) * r.z;
                        region.push((u as u32, v as u32));
                    }
                }
                raw[v * w + u] = (z * (1.0 + noise_frac * noise.sample(&mut rng))) as f32;
            }
        }
        (DepthImage::from_metres(w, h, raw).expect("size"), camera, region)
    }

    #[test]
    fn stem_direction_comes_from_the_region_plane_and_depth() {
        let bottom = Vector3::new(0.0, 0.01, 0.45);
        let top = Vector3::new(-0.012, -0.035, 0.43);
        let (depth, camera, region) = stem_scene(bottom, top, 5, 0.01);
        let stem = fuse_stem(&depth, &camera, &region, &StemFusionParams::default()).expect("stem");
        let truth = (top - bottom).normalize();
        let err = stem.direction.dot(&truth).clamp(-1.0, 1.0).acos().to_degrees();
        assert!(err < 5.0, "direction error {err}° (std {})", stem.direction_std_deg);
        assert!(stem.in_image_plane && stem.direction.y < 0.0);
        assert!(stem.support_px > 50);
    }

    #[test]
    fn image_plane_constraint_beats_the_unconstrained_principal_axis() {
        // Grape P2's own stem direction (trimmed principal axis of the same points) against
        // the plane-constrained robust fit, on noisier stems.
        let (mut ours, mut theirs) = (0.0, 0.0);
        for seed in 0..8 {
            let bottom = Vector3::new(0.005 * seed as f64 - 0.02, 0.01, 0.5);
            let top = bottom + Vector3::new(0.01 - 0.003 * seed as f64, -0.045, -0.015 + 0.004 * seed as f64);
            let (depth, camera, region) = stem_scene(bottom, top, seed, 0.02);
            let points: Vec<Point3<f64>> = region
                .iter()
                .filter_map(|&(u, v)| {
                    let z = f64::from(depth.get(i64::from(u), i64::from(v))?);
                    (z < 0.6).then(|| camera.deproject(f64::from(u), f64::from(v), z))
                })
                .collect();
            let truth = (top - bottom).normalize();
            let err = |d: &Vector3<f64>| d.dot(&truth).clamp(-1.0, 1.0).acos().to_degrees();
            let fused =
                fit_stem_points(&camera, &points, &region, &StemFusionParams::default()).expect("stem");
            let axis = crate::grape::orientation::stem_direction(&points, 5, 2.0).expect("axis");
            ours += err(&fused.direction);
            theirs += err(&axis.direction);
        }
        eprintln!(
            "stem direction, mean error: plane-constrained fit {:.2}°, principal axis {:.2}°",
            ours / 8.0,
            theirs / 8.0
        );
        assert!(ours < theirs, "mean error {:.2}° vs principal axis {:.2}°", ours / 8.0, theirs / 8.0);
    }

    #[test]
    fn stem_with_no_depth_is_an_error() {
        let depth = DepthImage::from_metres(4, 4, vec![0.0; 16]).expect("size");
        let camera = CameraIntrinsics { fx: 600.0, fy: 600.0, cx: 2.0, cy: 2.0, depth_scale: 0.001 };
        let err = fuse_stem(&depth, &camera, &[(1, 1), (1, 2)], &StemFusionParams::default())
            .expect_err("no depth");
        assert!(matches!(err, FusionError::TooFewPoints { what: "stem", .. }));
    }
}

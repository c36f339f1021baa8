//! The same machinery for pipeline P2's grape stem: the segmented stem region's 2D axis
//! fixes the plane through the camera centre that holds the stem, and a robust 3D line fit
//! of the region's depth pixels, constrained to that plane, gives its direction.

use nalgebra::{Matrix2, Point3, SymmetricEigen, Vector2, Vector3};

use super::FusionError;
use super::line::{LineFitParams, fit_line_robust, keypoint_plane_normal};
use crate::camera::CameraIntrinsics;
use crate::depth::DepthImage;

/// Constants of [`fuse_stem`].
#[derive(Debug, Clone, PartialEq)]
pub struct StemFusionParams {
    /// The robust line fit (its `plane_normal` is set from the region).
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

/// Fits the 3D direction of the stem whose pixels (`[u, v]`, original image) are given.
pub fn fuse_stem(
    depth: &DepthImage,
    camera: &CameraIntrinsics,
    stem_px: &[[u32; 2]],
    params: &StemFusionParams,
) -> Result<FusedStem, FusionError> {
    camera.validate()?;
    let mut valid: Vec<(f64, f64, f64)> = stem_px
        .iter()
        .filter_map(|&[u, v]| {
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

    // The region's 2D principal axis → the plane through the camera centre holding the stem.
    let n = stem_px.len() as f64;
    let mean =
        stem_px.iter().map(|&[u, v]| Vector2::new(f64::from(u), f64::from(v))).sum::<Vector2<f64>>() / n;
    let mut cov = Matrix2::zeros();
    for &[u, v] in stem_px {
        let d = Vector2::new(f64::from(u), f64::from(v)) - mean;
        cov += d * d.transpose() / n;
    }
    let eig = SymmetricEigen::new(cov);
    let major = eig.eigenvalues.imax();
    let (l1, l2) = (eig.eigenvalues[major], eig.eigenvalues[1 - major]);
    let axis = eig.eigenvectors.column(major).into_owned();
    let elongated = l1 > 0.0 && l1 >= params.min_elongation.powi(2) * l2.max(0.0);
    let plane_normal = elongated
        .then(|| {
            let half = 2.0 * l1.sqrt();
            let (a, b) = (mean - axis * half, mean + axis * half);
            keypoint_plane_normal(camera, [a.x, a.y], [b.x, b.y])
        })
        .flatten();

    let points: Vec<Point3<f64>> = valid.iter().map(|&(u, v, z)| camera.deproject(u, v, z)).collect();
    let line_params = LineFitParams { plane_normal, ..params.line.clone() };
    let fit = fit_line_robust(&points, &line_params).ok_or(FusionError::TooFewPoints {
        what: "stem line",
        found: points.len(),
        needed: params.line.min_inliers,
    })?;
    let direction = if fit.direction.y > 0.0 { -fit.direction } else { fit.direction };
    let unreliable = (fit.angular_std_deg > params.max_direction_std_deg).then(|| {
        format!(
            "stem direction uncertainty {:.1}° exceeds {:.1}°",
            fit.angular_std_deg, params.max_direction_std_deg
        )
    });
    Ok(FusedStem {
        centroid: fit.centroid,
        direction,
        length_m: fit.extent_m,
        direction_std_deg: fit.angular_std_deg,
        support_px: fit.inliers.len(),
        in_image_plane: plane_normal.is_some(),
        unreliable,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    use rand_pcg::Pcg64;

    /// A 4 mm-thick stem from `bottom` to `top` over a wall 0.3 m behind, with 1 % noise;
    /// returns the depth and the stem's pixels (its "segmentation").
    fn stem_scene(bottom: Vector3<f64>, top: Vector3<f64>) -> (DepthImage, CameraIntrinsics, Vec<[u32; 2]>) {
        let camera = CameraIntrinsics { fx: 600.0, fy: 600.0, cx: 320.0, cy: 240.0, depth_scale: 0.001 };
        let (w, h) = (640usize, 480usize);
        let mut rng = Pcg64::seed_from_u64(5);
        let noise = Normal::new(0.0, 1.0).expect("sigma");
        let axis = top - bottom;
        let mut raw = vec![0.0f32; w * h];
        let mut region = Vec::new();
        for v in 0..h {
            for u in 0..w {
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
                        region.push([u as u32, v as u32]);
                    }
                }
                raw[v * w + u] = (z * (1.0 + 0.01 * noise.sample(&mut rng))) as f32;
            }
        }
        (DepthImage::from_metres(w, h, raw).expect("size"), camera, region)
    }

    #[test]
    fn stem_direction_comes_from_the_region_plane_and_depth() {
        let bottom = Vector3::new(0.0, 0.01, 0.45);
        let top = Vector3::new(-0.012, -0.035, 0.43);
        let (depth, camera, region) = stem_scene(bottom, top);
        let stem = fuse_stem(&depth, &camera, &region, &StemFusionParams::default()).expect("stem");
        let truth = (top - bottom).normalize();
        let err = stem.direction.dot(&truth).clamp(-1.0, 1.0).acos().to_degrees();
        assert!(err < 5.0, "direction error {err}° (std {})", stem.direction_std_deg);
        assert!(stem.in_image_plane && stem.direction.y < 0.0);
        assert!(stem.support_px > 50);
    }

    #[test]
    fn stem_with_no_depth_is_an_error() {
        let depth = DepthImage::from_metres(4, 4, vec![0.0; 16]).expect("size");
        let camera = CameraIntrinsics { fx: 600.0, fy: 600.0, cx: 2.0, cy: 2.0, depth_scale: 0.001 };
        let err = fuse_stem(&depth, &camera, &[[1, 1], [1, 2]], &StemFusionParams::default())
            .expect_err("no depth");
        assert!(matches!(err, FusionError::TooFewPoints { what: "stem", .. }));
    }
}

//! Apple pipeline P3 (seed 004, Kang, Zhou & Chen 2020): fruit centre, radius and grasp
//! orientation from the depth under each fruit's mask, and an obstacle map of branches and
//! leaves.
//!
//! Per fruit ([`model_fruit`]): the points under the mask with valid depth → denoising by
//! distance to the cloud's centre → rejection of fruit with too few points or unbalanced
//! extents → voxel downsampling ([`points`]) → the 3D sphere Hough transform for centre and
//! radius ([`hough`]) → the grasp orientation from the points remapped onto the sphere
//! ([`grasp`]). Per frame: the octree of obstacle points as boxes ([`octree`]).
//! `docs/apple.md` has the method, the constants and where each comes from, and accuracy.
//!
//! # Layout
//! - [`points`] — masked points, denoising, count/balance checks, downsampling.
//! - [`hough`] — the coarse-to-fine sphere Hough transform.
//! - [`grasp`] — approach axis, θ/ϕ, `T_CF`, the ±60° clamp.
//! - [`octree`] — the obstacle octree and its boxes.

pub mod grasp;
pub mod hough;
pub mod octree;
pub mod points;

use nalgebra::{Isometry3, Point3, UnitQuaternion};
use serde::{Deserialize, Serialize};

use crate::fusion::sphere::{Sphere, SphereFitParams, fit_sphere_robust};
use crate::pose::{CutPose, PoseMethod};

pub use grasp::{Grasp, Weighting, grasp_orientation};
pub use hough::{HoughParams, HoughSphere, sphere_hough};
pub use octree::{Obstacle, ObstacleLabels, OctreeParams, obstacle_boxes};

/// The method name grasp poses of this pipeline carry.
pub const GRASP_METHOD: PoseMethod = PoseMethod::SphereHough;

/// Constants of the fruit modelling. Seed 004 names its steps but gives no constants for
/// them except the ±60° clamp; ours are chosen for a RealSense D435-class camera at
/// 0.3–1 m (docs/apple.md).
#[derive(Debug, Clone, PartialEq)]
pub struct AppleParams {
    /// Smallest apple radius, metres (default 0.025: a 50 mm apple).
    pub radius_min_m: f64,
    /// Largest apple radius, metres (default 0.06: a 120 mm apple).
    pub radius_max_m: f64,
    /// Nearest depth accepted, metres (default 0.1).
    pub min_depth_m: f64,
    /// Deepest depth accepted, metres (default 3.0).
    pub max_depth_m: f64,
    /// Denoising: points beyond `mean + denoise_sigma · std` of the distance to the centre
    /// are outliers (default 2.0).
    pub denoise_sigma: f64,
    /// Fewest points after denoising (default 100).
    pub min_points: usize,
    /// Smallest robust extent over the largest (default 0.2).
    pub min_extent_ratio: f64,
    /// Downsampling voxel, metres (default 0.003).
    pub voxel_m: f64,
    /// Most points after downsampling (default 2000).
    pub max_points: usize,
    /// Clamp of θ and ϕ, radians (seed 004: π/3).
    pub max_angle_rad: f64,
    /// How the remapped points count in the grasp centroid (default: by pixel area).
    pub grasp_weighting: Weighting,
    /// Refine the Hough sphere by least squares on its inliers (default true: it removes the
    /// Hough cells' 1 mm quantisation on clean depth; under 1 % depth noise it costs a few
    /// scenes in a hundred, docs/apple.md).
    pub refine: bool,
    /// Inlier band of the refinement, a share of the Hough radius (default 0.25).
    pub refine_band_frac: f64,
    /// Hough grid constants (its radius range is overwritten by the one above).
    pub hough: HoughParams,
    /// Obstacle octree constants.
    pub octree: OctreeParams,
}

impl Default for AppleParams {
    fn default() -> Self {
        Self {
            radius_min_m: 0.025,
            radius_max_m: 0.06,
            min_depth_m: 0.1,
            max_depth_m: 3.0,
            denoise_sigma: 2.0,
            min_points: 100,
            min_extent_ratio: 0.2,
            voxel_m: 0.003,
            max_points: 2000,
            max_angle_rad: std::f64::consts::FRAC_PI_3,
            grasp_weighting: Weighting::PixelArea,
            refine: true,
            refine_band_frac: 0.25,
            hough: HoughParams::default(),
            octree: OctreeParams::default(),
        }
    }
}

/// Why a request's apple options were refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AppleParamsError {
    /// The radius range is empty, negative or not a fruit's.
    #[error("radius range [{min_m}, {max_m}] m is invalid: need 0.005 ≤ min < max ≤ 0.25")]
    RadiusRange {
        /// Requested smallest radius, metres.
        min_m: f64,
        /// Requested largest radius, metres.
        max_m: f64,
    },
}

impl AppleParams {
    /// Sets the radius range after checking it: `0.005 ≤ min < max ≤ 0.25` metres (a
    /// range beyond that is a mistake, and would make the Hough grid huge).
    pub fn with_radius_range(mut self, min_m: f64, max_m: f64) -> Result<Self, AppleParamsError> {
        let ok = min_m.is_finite() && max_m.is_finite() && min_m >= 0.005 && max_m <= 0.25 && min_m < max_m;
        if !ok {
            return Err(AppleParamsError::RadiusRange { min_m, max_m });
        }
        self.radius_min_m = min_m;
        self.radius_max_m = max_m;
        Ok(self)
    }

    /// The Hough constants with this radius range.
    pub fn hough_params(&self) -> HoughParams {
        HoughParams { radius_min_m: self.radius_min_m, radius_max_m: self.radius_max_m, ..self.hough.clone() }
    }
}

/// Why a fruit has no model; the text goes to the target's `reason`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FruitReason {
    /// The mask holds no pixel with valid depth.
    #[error("no valid depth under the fruit's mask")]
    NoDepth,
    /// Too few points after denoising.
    #[error("too few points: {points} after denoising, need {min}")]
    TooFewPoints {
        /// Points left.
        points: usize,
        /// The minimum.
        min: usize,
    },
    /// The cloud is far from a fruit's shape (flat, or a sliver).
    #[error("unbalanced extents {extents_m:.3?} m (smallest/largest {ratio:.2} < {min})")]
    Unbalanced {
        /// Robust X, Y, Z extents, metres.
        extents_m: [f64; 3],
        /// Smallest over largest.
        ratio: f64,
        /// The minimum ratio.
        min: f64,
    },
    /// The Hough winner's radius is at the edge of the allowed range.
    #[error("radius {radius_m:.4} m out of range [{min_m}, {max_m}] m")]
    RadiusOutOfRange {
        /// The winner's radius, metres.
        radius_m: f64,
        /// Smallest allowed, metres.
        min_m: f64,
        /// Largest allowed, metres.
        max_m: f64,
    },
    /// No candidate collected enough votes.
    #[error("no sphere of radius in [{min_m}, {max_m}] m fits: best has {votes} votes of {points} points")]
    NoSphere {
        /// The winner's votes.
        votes: usize,
        /// Points that voted.
        points: usize,
        /// Smallest allowed radius, metres.
        min_m: f64,
        /// Largest allowed radius, metres.
        max_m: f64,
    },
    /// The remapped points give no direction.
    #[error("no grasp direction: the points surround the centre")]
    NoDirection,
}

/// A fitted fruit as the API returns it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct FruitSphere {
    /// Centre, camera frame, metres.
    pub center: [f64; 3],
    /// Radius, metres.
    pub radius_m: f64,
    /// Points the Hough transform voted with (after denoising and downsampling).
    pub points: usize,
    /// Centre in the robot base frame, metres (with `base_from_camera`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub center_base: Option<[f64; 3]>,
}

/// One fruit's model: its sphere and its grasp.
#[derive(Debug, Clone, PartialEq)]
pub struct FruitModel {
    /// The Hough transform's winner.
    pub hough: HoughSphere,
    /// The final sphere (the Hough sphere, refined when [`AppleParams::refine`]).
    pub sphere: Sphere,
    /// Whether the refinement moved the Hough sphere.
    pub refined: bool,
    /// The grasp at its centre.
    pub grasp: Grasp,
}

impl FruitModel {
    /// The API's fruit record.
    pub fn fruit(&self) -> FruitSphere {
        let c = self.hough.sphere.center;
        FruitSphere {
            center: [c.x, c.y, c.z],
            radius_m: self.hough.sphere.radius_m,
            points: self.hough.points,
            center_base: None,
        }
    }

    /// The API's grasp pose: position = the centre, rotation = `T_CF`, direction = the
    /// approach axis, yaw = θ, pitch = ϕ (degrees).
    pub fn grasp_pose(&self) -> CutPose {
        let mut pose = CutPose::new(&self.sphere.center, &self.grasp.camera_from_fruit, GRASP_METHOD);
        let a = self.grasp.approach;
        pose.direction = [a.x, a.y, a.z];
        pose.yaw_deg = self.grasp.yaw_rad.to_degrees();
        pose.pitch_deg = self.grasp.pitch_rad.to_degrees();
        pose.support_px = Some(self.hough.points);
        pose
    }
}

/// Fills the base-frame fields of a fruit record.
pub fn fruit_with_base(mut fruit: FruitSphere, base_from_camera: &Isometry3<f64>) -> FruitSphere {
    let p = base_from_camera * Point3::from(fruit.center);
    fruit.center_base = Some([p.x, p.y, p.z]);
    fruit
}

/// One fruit's model from `raw`, the camera-frame points of its mask's depth pixels:
/// denoise, check, downsample, Hough on the downsampled points, grasp on the denoised ones.
pub fn model_fruit(raw: &[Point3<f64>], params: &AppleParams) -> Result<FruitModel, FruitReason> {
    model_fruit_split(raw, raw, params)
}

/// [`model_fruit`] with the sphere fitted to `raw` and the grasp taken from `grasp_raw`
/// (a superset: the mask before pixels labelled as obstacles were taken out).
pub fn model_fruit_split(
    raw: &[Point3<f64>],
    grasp_raw: &[Point3<f64>],
    params: &AppleParams,
) -> Result<FruitModel, FruitReason> {
    if raw.is_empty() {
        return Err(FruitReason::NoDepth);
    }
    let clean = points::denoise_by_centroid(raw, params);
    points::check_points(&clean, params)?;
    let sampled = points::voxel_downsample(&clean, params.voxel_m, params.max_points);
    let hough = sphere_hough(&sampled, &params.hough_params())?;
    let sphere = if params.refine { refine_on_inliers(&sampled, &hough, params) } else { hough.sphere };
    // The grasp remaps every depth pixel that sees the fitted sphere, weighted by the surface
    // it covers (see `on_sphere`).
    let on_sphere = on_sphere(grasp_raw, &sphere, params.refine_band_frac * sphere.radius_m);
    let grasp = grasp_orientation(&on_sphere, &sphere, params.grasp_weighting, params.max_angle_rad)
        .ok_or(FruitReason::NoDirection)?;
    Ok(FruitModel { refined: sphere != hough.sphere, sphere, hough, grasp })
}

/// The depth pixels (as camera-frame points) whose ray meets `sphere` with a depth within
/// `band_m` of the sphere's near side: the pixels that see the fruit's surface.
///
/// The grasp takes these rather than the denoised points: denoising trims the rim (the
/// points farthest from the centroid), which carries the most surface, and a mask bleeding
/// onto an occluding leaf adds points near the sphere in 3D but well in front of it along
/// their rays; either tilts the axis by several degrees under partial occlusion.
pub fn on_sphere(points: &[Point3<f64>], sphere: &Sphere, band_m: f64) -> Vec<Point3<f64>> {
    points
        .iter()
        .filter(|p| {
            p.z > 0.0
                && sphere
                    .ray_intersections(&(p.coords / p.z))
                    .is_some_and(|(near, _)| (p.z - near).abs() <= band_m)
        })
        .copied()
        .collect()
}

/// The Hough sphere refined by the robust least-squares fit ([`fit_sphere_robust`], depth
/// residuals) of the points within `refine_band_frac · r` of it: the Hough transform finds
/// the fruit among outliers, the fit removes its cell and bin quantisation and averages the
/// depth noise. The refinement is kept only when it stays within `2 · coarse_step_m` of the
/// Hough centre and inside the radius range (else the Hough sphere stands).
fn refine_on_inliers(points: &[Point3<f64>], hough: &HoughSphere, params: &AppleParams) -> Sphere {
    let s = hough.sphere;
    let band = params.refine_band_frac * s.radius_m;
    let inliers: Vec<Point3<f64>> =
        points.iter().filter(|p| s.signed_distance_m(p).abs() <= band).copied().collect();
    let fit_params = SphereFitParams {
        radius_min_m: params.radius_min_m,
        radius_max_m: params.radius_max_m,
        ..SphereFitParams::default()
    };
    match fit_sphere_robust(&inliers, &fit_params, None) {
        Some(f) if (f.sphere.center - s.center).norm() <= 2.0 * params.hough.coarse_step_m => f.sphere,
        _ => s,
    }
}

/// `q` as `[x, y, z, w]`.
pub fn quaternion_xyzw(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.i, q.j, q.k, q.w]
}

//! Depth fusion: lifting pipeline P1's 2D keypoints to a 3D pedicel robustly.
//!
//! Two point samples of noisy depth cannot give the direction of a 12–30 mm pedicel that is
//! 3–6 px wide, and the depth under a calyx hidden behind its fruit is the fruit's front
//! surface, centimetres off. The `fit` fusion uses all the evidence instead:
//!
//! 1. **The fruit** — a robust sphere fit ([`sphere`]) to the fruit's pixels (the detector
//!    box on the fruit's side of the calyx, or a mask), softly pulled onto the fruit-centre
//!    keypoint's ray. The calyx lies on the sphere along its pixel ray: on the near
//!    intersection when visible, the far one when the fruit hides it.
//! 2. **The image plane** — the 2D keypoints fix the pedicel's image direction, so the 3D
//!    line lies in the plane through the camera centre that holds both keypoint rays. Such a
//!    line has two degrees of freedom, its inverse depths `w = 1/z` on the calyx and
//!    abscission rays, and along the 2D segment `1/z` of a 3D line is affine in the image
//!    position: every depth pixel in a thin band along the segment is one *linear*
//!    observation `1/z(λ) = (1 − λ)·w_C + λ·w_A`. The peduncle (abscission → branch point)
//!    adds a second band sharing `w_A`.
//! 3. **The fit** — RANSAC per band then Tukey-weighted least squares over the bands and the
//!    calyx-on-sphere prior ([`pedicel`]), once per calyx hypothesis (visible / hidden); the
//!    hypothesis whose pedicel leaves the fruit outwards and explains the pixels best wins.
//! 4. **Uncertainty** — the covariance of the fit, propagated to the direction and the cut
//!    point, plus the spread between the calyx hypotheses weighted by their probabilities.
//!    Targets whose uncertainty is too large are marked unreliable, with the reason.
//!
//! The naive sampler (median of a 5×5 window per keypoint, [`sample`]) stays selectable
//! with [`DepthFusion::Sample`] for comparison. `docs/fusion.md` has the method, the
//! constants and the measured accuracy.
//!
//! # Layout
//! - this file — the public types: [`DepthFusion`], [`FusionParams`], [`PedicelObservation`],
//!   [`FusedPedicel`], [`FusionError`] and [`fuse_pedicel`].
//! - [`line`] — robust 3D line fit, optionally constrained to a plane through the camera.
//! - [`sphere`] — robust sphere fit and ray–sphere intersections.
//! - [`sample`] — the naive per-keypoint sampler.
//! - [`pedicel`] — the combination for P1.
//! - [`stem`] — the same machinery for the grape pipeline's stem direction (P2).
//! - `pixels` — gathering band and fruit pixels; `anchored` — the ray-anchored band fit.

#![warn(missing_docs)]

mod anchored;
pub mod line;
pub mod pedicel;
mod pixels;
mod refine;
pub mod sample;
pub mod sphere;
pub mod stem;

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::boxes::BBox;
use crate::camera::{CameraError, CameraIntrinsics};
use crate::depth::{DepthImage, DepthSampling};
use crate::pose::PoseMethod;

pub use line::{LineFit, LineFitParams, fit_line_robust, keypoint_plane_normal};
pub use sphere::{RayPrior, Sphere, SphereFit, SphereFitParams, fit_sphere_algebraic, fit_sphere_robust};
pub use stem::{FusedStem, StemFusionParams, fit_stem_points, fuse_stem};

/// Which depth fusion lifts the keypoints (`depth_fusion = "sample" | "fit"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum DepthFusion {
    /// Median depth of a small window at each keypoint (seed 003's method), kept for
    /// comparison: `method = "keypoints-sample"`.
    Sample,
    /// Sphere fit of the fruit + robust line fit along the pedicel and peduncle in the
    /// keypoints' image plane: `method = "keypoints-fit"`.
    #[default]
    Fit,
}

impl std::str::FromStr for DepthFusion {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "sample" => Ok(Self::Sample),
            "fit" => Ok(Self::Fit),
            other => Err(format!("depth_fusion must be \"sample\" or \"fit\", got {other:?}")),
        }
    }
}

/// The method of [`FusedPedicel::method`] and the cut pose for [`DepthFusion::Fit`].
pub const METHOD_FIT: PoseMethod = PoseMethod::KeypointsFit;
/// The method for [`DepthFusion::Sample`].
pub const METHOD_SAMPLE: PoseMethod = PoseMethod::KeypointsSample;

/// Keypoint names used in errors and reasons, in the model's order.
pub const KEYPOINT_NAMES: [&str; 4] = ["branch", "abscission", "calyx", "fruit_center"];

/// Constants of the fusion. Every default is documented on its field; `docs/fusion.md`
/// says where each comes from.
#[derive(Debug, Clone, PartialEq)]
pub struct FusionParams {
    /// The naive sampler (5×5 median widening to 9×9, …): the `sample` mode, and the
    /// fallback calyx depth when no fruit sphere can be fitted.
    pub sampling: DepthSampling,
    /// Depth pixels farther than this behind the fruit's back (or, without a fruit, behind
    /// the sampled keypoints) are background, metres. Default 0.10: a pedicel plus peduncle
    /// reach at most ~8 cm behind the fruit, backgrounds lie ≥ 0.2 m behind.
    pub background_behind_m: f64,
    /// Depth pixels more than this in front of the fruit are not the target, metres
    /// (default 0.08).
    pub foreground_ahead_m: f64,
    /// Half-width of the band gathered along the 2D pedicel and peduncle segments, pixels.
    /// Default 4.0: covers stems up to 8 px wide; the fit finds the stem's own width.
    pub band_half_width_px: f64,
    /// Peduncle pixels within this distance of the branch point are left out, pixels
    /// (default 10: the branch, thicker than the peduncle, fills the band there; a 5 mm
    /// branch radius is 10 px at 0.3 m).
    pub branch_trim_px: f64,
    /// The fruit sphere fit.
    pub fruit: SphereFitParams,
    /// Most fruit points fitted (default 400): the fruit's pixels are averaged over square
    /// blocks to about this many, so the fit uses every pixel and stays well under 1 ms.
    pub fruit_max_points: usize,
    /// Fewest fruit points (block means) for a sphere fit (default 60).
    pub fruit_min_points: usize,
    /// One-sigma distance between the fruit-centre keypoint and the projection of the
    /// sphere centre, pixels (default 4.0; `f64::INFINITY` ignores the keypoint).
    pub fruit_center_sigma_px: f64,
    /// One-sigma distance of the calyx from the fitted sphere, metres (default 0.001): real
    /// fruit are not spheres and the calyx sits in a shallow dimple.
    pub calyx_model_sigma_m: f64,
    /// One-sigma error of the stem model at each end of the pedicel, metres (default 0.0003):
    /// the surface-to-axis correction and the joints' shapes are approximate. Added to the
    /// reported uncertainty only; on noiseless depth it is what remains.
    pub stem_model_sigma_m: f64,
    /// Depth-noise floor, metres (default 0.0005): the noise is otherwise measured on the
    /// fruit (as a fraction of depth); this keeps thresholds sane on noiseless depth.
    pub min_depth_sigma_m: f64,
    /// Relative depth noise assumed when no fruit was fitted to measure it (default 0.01).
    pub assumed_depth_noise_frac: f64,
    /// Largest angle between the pedicel and the fruit's outward surface normal at the
    /// calyx, degrees (default 75): a calyx hypothesis whose pedicel would run into the fruit
    /// is rejected.
    pub max_calyx_angle_deg: f64,
    /// Below this calyx keypoint score, an otherwise undecided calyx is taken as hidden
    /// (default 0.3; keypoint models score occluded keypoints low).
    pub hidden_score_threshold: f64,
    /// One-sigma error of the 2D keypoints per axis, pixels, when the observation carries
    /// no [`PedicelObservation::sigma_px`] (default 1.0; 0 when the keypoints are exact, as
    /// in the accuracy suite). It weights the keypoints against the stem's pixels when
    /// `refine_keypoints` is on, and adds to the reported uncertainty.
    pub keypoint_sigma_px: f64,
    /// Let the `fit` move the stem's 2D line onto its depth pixels (default true): the
    /// keypoints become priors weighted by their sigma, the stem pixels' image positions the
    /// evidence, and the fit runs again on the refined keypoints
    /// ([`FusedPedicel::refined_uv`]). Off, the line stays on the keypoint rays.
    pub refine_keypoints: bool,
    /// Stem radius used when too few stem pixels show its width, metres (default 0.0015).
    pub default_stem_radius_m: f64,
    /// RANSAC iterations per band (default 64).
    pub ransac_iterations: usize,
    /// Tukey biweight constant, in sigmas (default 4.685: 95 % efficiency under Gaussian
    /// noise).
    pub tukey_c: f64,
    /// Seed of the RANSAC generator: the fusion is deterministic.
    pub seed: u64,
    /// A target whose direction uncertainty exceeds this is unreliable, degrees (default 10).
    pub max_direction_std_deg: f64,
    /// A target whose cut-point uncertainty exceeds this is unreliable, metres (default 0.005).
    pub max_position_std_m: f64,
    /// A target supported by fewer stem depth pixels is unreliable (default 8).
    pub min_support_px: usize,
}

impl Default for FusionParams {
    fn default() -> Self {
        Self {
            sampling: DepthSampling::default(),
            background_behind_m: 0.10,
            foreground_ahead_m: 0.08,
            band_half_width_px: 4.0,
            branch_trim_px: 10.0,
            fruit: SphereFitParams::default(),
            fruit_max_points: 400,
            fruit_min_points: 60,
            fruit_center_sigma_px: 4.0,
            calyx_model_sigma_m: 0.001,
            stem_model_sigma_m: 0.0003,
            min_depth_sigma_m: 0.0005,
            assumed_depth_noise_frac: 0.01,
            max_calyx_angle_deg: 75.0,
            hidden_score_threshold: 0.3,
            keypoint_sigma_px: 1.0,
            refine_keypoints: true,
            default_stem_radius_m: 0.0015,
            ransac_iterations: 64,
            tukey_c: 4.685,
            seed: 0x00c0_ffee,
            max_direction_std_deg: 10.0,
            max_position_std_m: 0.005,
            min_support_px: 8,
        }
    }
}

/// A fruit mask as a crop of the original image: pixel `(u, v)` is fruit when
/// `inside[(v − top_px)·width_px + (u − left_px)]`.
#[derive(Debug, Clone, PartialEq)]
pub struct FruitMask {
    /// Column of the crop's first pixel in the original image.
    pub left_px: usize,
    /// Row of the crop's first pixel in the original image.
    pub top_px: usize,
    /// Crop width, pixels.
    pub width_px: usize,
    /// Crop height, pixels.
    pub height_px: usize,
    /// Row-major, `width_px · height_px` values.
    pub inside: Vec<bool>,
}

impl FruitMask {
    /// True when `(u, v)` (original-image pixel) is fruit; false outside the crop.
    pub fn contains(&self, u: i64, v: i64) -> bool {
        let (x, y) = (u - self.left_px as i64, v - self.top_px as i64);
        if x < 0 || y < 0 || x as usize >= self.width_px || y as usize >= self.height_px {
            return false;
        }
        self.inside.get(y as usize * self.width_px + x as usize).copied().unwrap_or(false)
    }
}

/// What the 2D stages saw of one tomato, in pixels of the original (depth-aligned) image.
#[derive(Debug, Clone, PartialEq)]
pub struct PedicelObservation {
    /// Keypoint 0, the branch–peduncle junction, when the model found it.
    pub branch_uv: Option<[f64; 2]>,
    /// Keypoint 1, the abscission (pedicel–peduncle joint).
    pub abscission_uv: [f64; 2],
    /// Keypoint 2, the calyx (calyx–pedicel junction).
    pub calyx_uv: [f64; 2],
    /// Keypoint 3, the fruit centre, when the model found it.
    pub fruit_center_uv: Option<[f64; 2]>,
    /// Keypoint scores in the same order (branch, abscission, calyx, fruit centre).
    pub scores: [f64; 4],
    /// One-sigma 2D error of each keypoint per axis `[σ_u, σ_v]`, pixels, same order, when
    /// the keypoint model reports it (SimCC spread); `None` uses
    /// [`FusionParams::keypoint_sigma_px`] for every keypoint.
    pub sigma_px: Option<[[f64; 2]; 4]>,
    /// The detector box (fruit + pedicel).
    pub bbox: BBox,
    /// The fruit's mask when a segmenter ran; otherwise the box below the calyx is used.
    pub mask: Option<FruitMask>,
}

/// Counts and estimates behind a fused pedicel, for diagnostics and the accuracy suite.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FusionDiagnostics {
    /// Depth pixels that supported the pedicel line (inliers of the final fit).
    pub pedicel_px: usize,
    /// Depth pixels that supported the peduncle line.
    pub peduncle_px: usize,
    /// Fruit pixels that supported the sphere.
    pub fruit_px: usize,
    /// Depth noise measured on the fruit, as a fraction of depth.
    pub depth_noise_frac: Option<f64>,
    /// Probability that the calyx is hidden behind the fruit, when a sphere was fitted.
    pub hidden_probability: Option<f64>,
    /// Pedicel radius used for the surface-to-axis correction, metres.
    pub pedicel_radius_m: Option<f64>,
    /// Why the `fit` fusion fell back to sampling, when it did.
    pub fallback: Option<String>,
}

/// The pedicel in 3D, camera frame (x right, y down, z forward), metres.
#[derive(Debug, Clone, PartialEq)]
pub struct FusedPedicel {
    /// Abscission `A`, on the pedicel's axis.
    pub abscission: Point3<f64>,
    /// Calyx `C`, on the pedicel's axis.
    pub calyx: Point3<f64>,
    /// Branch point, when its keypoint was given and its depth found.
    pub branch: Option<Point3<f64>>,
    /// Fruit centre: the sphere's centre when the fruit was fitted, else the fruit-centre
    /// keypoint at its sampled (front-surface) depth.
    pub fruit_center: Option<Point3<f64>>,
    /// Unit pedicel direction, calyx → abscission.
    pub direction: Vector3<f64>,
    /// Cut point `O = C + ½(A − C)` (SPEC P1 step 5).
    pub cut_point: Point3<f64>,
    /// The fitted fruit sphere.
    pub fruit: Option<Sphere>,
    /// Whether the calyx was judged hidden behind the fruit (`None` without a sphere).
    pub calyx_hidden: Option<bool>,
    /// One-sigma angular uncertainty of `direction`, degrees.
    pub direction_std_deg: f64,
    /// One-sigma (3D RMS) uncertainty of `cut_point`, metres.
    pub position_std_m: f64,
    /// Depth pixels that supported the pedicel direction (pedicel + peduncle inliers; for
    /// `sample`, the window samples at the two keypoints).
    pub support_px: usize,
    /// Why this target should not be trusted, when its uncertainty is too large.
    pub unreliable: Option<String>,
    /// [`METHOD_FIT`] or [`METHOD_SAMPLE`].
    pub method: PoseMethod,
    /// The 2D keypoints the fit moved onto the stem's and fruit's depth pixels, in the
    /// model's order (branch, abscission, calyx, fruit centre), pixels; `None` where a
    /// keypoint was not refined (always for `sample`).
    pub refined_uv: [Option<[f64; 2]>; 4],
    /// Counts and intermediate estimates.
    pub diagnostics: FusionDiagnostics,
}

impl FusedPedicel {
    /// True when every number is finite (outputs never carry NaN or infinity).
    pub fn is_finite(&self) -> bool {
        let p = |p: &Point3<f64>| p.iter().all(|v| v.is_finite());
        p(&self.abscission)
            && p(&self.calyx)
            && self.branch.as_ref().is_none_or(p)
            && self.fruit_center.as_ref().is_none_or(p)
            && self.direction.iter().all(|v| v.is_finite())
            && p(&self.cut_point)
            && self.fruit.as_ref().is_none_or(|s| p(&s.center) && s.radius_m.is_finite())
            && self.direction_std_deg.is_finite()
            && self.position_std_m.is_finite()
    }
}

/// Why no pedicel could be fused. The messages are returned to API users as the target's
/// `reason`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FusionError {
    /// A keypoint is NaN or infinite.
    #[error("the {keypoint} keypoint is not a finite pixel position")]
    NonFiniteKeypoint {
        /// Which keypoint.
        keypoint: &'static str,
    },
    /// A required keypoint lies outside the depth image.
    #[error(
        "the {keypoint} keypoint ({u_px:.1}, {v_px:.1}) lies outside the {width_px}×{height_px} depth image"
    )]
    OutsideImage {
        /// Which keypoint.
        keypoint: &'static str,
        /// Its column, pixels.
        u_px: f64,
        /// Its row, pixels.
        v_px: f64,
        /// Image width, pixels.
        width_px: usize,
        /// Image height, pixels.
        height_px: usize,
    },
    /// No valid depth near a keypoint.
    #[error("no valid depth near the {keypoint} keypoint")]
    NoDepth {
        /// Which keypoint.
        keypoint: &'static str,
    },
    /// Too few valid depth pixels to fit.
    #[error("too few valid depth pixels on the {what}: {found}, need {needed}")]
    TooFewPoints {
        /// What was being fitted.
        what: &'static str,
        /// Pixels found.
        found: usize,
        /// Pixels needed.
        needed: usize,
    },
    /// The geometry admits no pedicel.
    #[error("degenerate pedicel geometry: {0}")]
    Degenerate(&'static str),
    /// The camera intrinsics are unusable.
    #[error("invalid camera: {0}")]
    Camera(#[from] CameraError),
}

/// Lifts one target's keypoints to a 3D pedicel with the chosen fusion.
///
/// `Fit` falls back to `Sample` (saying so in `unreliable` and
/// [`FusionDiagnostics::fallback`]) when the depth around the target cannot support a fit.
pub fn fuse_pedicel(
    depth: &DepthImage,
    camera: &CameraIntrinsics,
    obs: &PedicelObservation,
    mode: DepthFusion,
    params: &FusionParams,
) -> Result<FusedPedicel, FusionError> {
    camera.validate()?;
    check_keypoints(depth, obs)?;
    match mode {
        DepthFusion::Sample => sample::sample_pedicel(depth, camera, obs, params),
        DepthFusion::Fit => match refine::fit_refined(depth, camera, obs, params) {
            Ok(fused) => Ok(fused),
            Err(fit_error) => {
                let mut fused =
                    sample::sample_pedicel(depth, camera, obs, params).map_err(|_| fit_error.clone())?;
                let why = format!("depth fit failed ({fit_error}); keypoints sampled instead");
                fused.unreliable = Some(match fused.unreliable.take() {
                    Some(other) => format!("{why}; {other}"),
                    None => why.clone(),
                });
                fused.diagnostics.fallback = Some(why);
                Ok(fused)
            }
        },
    }
}

/// Refuses non-finite keypoints and required keypoints (abscission, calyx) outside the image.
fn check_keypoints(depth: &DepthImage, obs: &PedicelObservation) -> Result<(), FusionError> {
    let all = [
        (KEYPOINT_NAMES[0], obs.branch_uv),
        (KEYPOINT_NAMES[1], Some(obs.abscission_uv)),
        (KEYPOINT_NAMES[2], Some(obs.calyx_uv)),
        (KEYPOINT_NAMES[3], obs.fruit_center_uv),
    ];
    for (keypoint, uv) in all {
        if uv.is_some_and(|[u, v]| !u.is_finite() || !v.is_finite()) {
            return Err(FusionError::NonFiniteKeypoint { keypoint });
        }
    }
    for (keypoint, [u, v]) in [(KEYPOINT_NAMES[1], obs.abscission_uv), (KEYPOINT_NAMES[2], obs.calyx_uv)] {
        if !inside_image(depth, [u, v]) {
            return Err(FusionError::OutsideImage {
                keypoint,
                u_px: u,
                v_px: v,
                width_px: depth.width(),
                height_px: depth.height(),
            });
        }
    }
    Ok(())
}

/// True when the pixel rounds to one inside the image.
pub(crate) fn inside_image(depth: &DepthImage, [u, v]: [f64; 2]) -> bool {
    let (u, v) = (u.round(), v.round());
    u >= 0.0 && v >= 0.0 && u < depth.width() as f64 && v < depth.height() as f64
}

/// The optional keypoints that are usable (finite and inside the image).
pub(crate) fn usable(depth: &DepthImage, uv: Option<[f64; 2]>) -> Option<[f64; 2]> {
    uv.filter(|&p| p[0].is_finite() && p[1].is_finite() && inside_image(depth, p))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_fusion_parses_and_defaults_to_fit() {
        assert_eq!(DepthFusion::default(), DepthFusion::Fit);
        assert_eq!("sample".parse::<DepthFusion>(), Ok(DepthFusion::Sample));
        assert!("median".parse::<DepthFusion>().is_err());
        let json = serde_json::to_string(&DepthFusion::Sample).expect("serialise");
        assert_eq!(json, "\"sample\"");
        let back: DepthFusion = serde_json::from_str("\"fit\"").expect("parse");
        assert_eq!(back, DepthFusion::Fit);
    }

    #[test]
    fn fruit_mask_lookup_is_offset_by_its_crop() {
        let mask =
            FruitMask { left_px: 10, top_px: 20, width_px: 2, height_px: 1, inside: vec![false, true] };
        assert!(mask.contains(11, 20));
        assert!(!mask.contains(10, 20));
        assert!(!mask.contains(12, 20) && !mask.contains(11, 21) && !mask.contains(0, 0));
    }
}

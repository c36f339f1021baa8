//! Grape pipeline P2 (seed 001): detected clusters → stem segmentation → cut point.
//!
//! [`grape_cut_points`] takes a frame, the grape detections (already decoded, original-image
//! pixels), the semantic segmenter's spec and an engine, and returns one [`GrapeResult`] per
//! detection. Steps (SPEC P2; `docs/grape.md` has the choices where seed 001 is garbled):
//!
//! 1. a square ROI per cluster, shifted up over its top and the stem above ([`roi`]);
//! 2. one segmentation run for all ROIs of the frame, batched ([`segment`]);
//! 3. labels back to image pixels; grape pixels inside the box are the target; stem regions
//!    by connected components, filtered by the below-centre and 45° rules ([`regions`]);
//! 4. the region depth statistic: hole filling, 2 mm histogram, mode, ±5 cm window, 15 %
//!    band ([`depth_stats`]);
//! 5. fallbacks grape & branch and grape-only ([`fallback`]); priority segmented >
//!    grape & branch > grape-only;
//! 6. the stem direction from the segmented stem's 3D points ([`orientation`]); a fallback
//!    point gets the vertical direction, said so in `extra.orientation`;
//! 7. across frames: [`temporal::MultiFrameSelector`] (8 frames), then the tracker's
//!    low-pass ([`crate::temporal::LowPass`]).
//!
//! # Layout
//! - [`roi`] — ROI placement and the model input.
//! - [`segment`] — classes by name, batched engine runs, argmax label maps.
//! - [`regions`] — pixels and regions of a class, the cut-point region filters.
//! - [`depth_stats`] — hole-filled depth and the region depth statistic.
//! - [`fallback`] — grape-only, outlier removal, Euclidean clustering, near branch.
//! - [`orientation`] — principal axis of the stem points.
//! - [`plausible`] — whether a segmented region can be this cluster's stem.
//! - [`temporal`] — multi-frame selection.
//! - `synthetic` — the planted colour segmenter as a fake engine and synthetic scenes
//!   (tests and the benchmark: `cfg(test)` or the `testing` feature).
//! - `vineyard` — rendered vineyard scenes with known stems (tests and the accuracy
//!   example; same gate).

pub mod depth_stats;
pub mod fallback;
pub mod orientation;
pub mod plausible;
pub mod regions;
pub mod roi;
pub mod segment;
#[cfg(any(test, feature = "testing"))]
pub mod synthetic;
pub mod temporal;
#[cfg(any(test, feature = "testing"))]
pub mod vineyard;

use std::time::Instant;

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value, json};

use crate::boxes::Detection;
use crate::camera::{CameraError, CameraIntrinsics};
use crate::engine::{Engine, EngineError};
use crate::formats::ModelSpec;
use crate::frame::Frame;
use crate::pipeline::Timings;
use crate::pose::{CutPose, PoseMethod, frame_from_direction};
use crate::target::Target;

use depth_stats::{DepthSampler, DepthStatParams, PixelDepth, RegionDepth, region_depth};
use regions::{Region, RegionVerdict};
use roi::Roi;
use segment::{LabelMap, SegClasses};

pub use temporal::{GrapeSupport, MultiFrameSelector, Selection};

/// The class name targets of this pipeline carry (the caller may overwrite it with the
/// detector's own name for the class).
pub const TARGET_CLASS: &str = "grape";

/// How a cut point was found, best first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GrapeMethod {
    /// From a segmented cut-point (stem) region ("AI-Cut point").
    Segmented,
    /// Midway between the cluster's top point and the near branch ("G&B-Cut point").
    GrapeBranch,
    /// Above and behind the cluster's top point ("Grape-Cut point").
    GrapeOnly,
}

impl GrapeMethod {
    /// Every method, highest priority first.
    pub const BY_PRIORITY: [GrapeMethod; 3] =
        [GrapeMethod::Segmented, GrapeMethod::GrapeBranch, GrapeMethod::GrapeOnly];

    /// The name written into the cut pose's `method` ([`PoseMethod`]'s).
    pub fn as_str(&self) -> &'static str {
        PoseMethod::from(*self).as_str()
    }
}

/// Parameters of P2 (seed 001's values by default). Lengths in metres, angles in degrees.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GrapeParams {
    /// ROI side over the larger box side (1.3).
    pub roi_scale: f64,
    /// Upward shift of the ROI's centre from the box centre, as a fraction of the ROI side
    /// (0.5: the ROI's bottom edge at the box's vertical centre, seed 001 eqs 8–10; see
    /// [`roi`]).
    pub roi_shift_up: f64,
    /// Depth histogram bin, metres (0.002).
    pub depth_bin_m: f64,
    /// Half-width of the window around the depth mode, metres (0.05).
    pub depth_window_m: f64,
    /// Fraction of the window's count taken on each side of the mode (0.15).
    pub depth_band_fraction: f64,
    /// Shortest valid depth, metres.
    pub depth_min_m: f64,
    /// Longest valid depth, metres.
    pub depth_max_m: f64,
    /// Valid neighbours (of 8) a depth hole needs to be filled by their median (4).
    pub hole_fill_min_neighbours: usize,
    /// Stem and branch depths further than this behind the cluster are background read
    /// through a thin structure, and ignored, metres (0.15).
    pub max_behind_cluster_m: f64,
    /// Grape-only: cut point this far above the cluster's top point, metres (0.015).
    pub grape_only_up_m: f64,
    /// Grape-only: cut point this far behind the cluster's Z, metres (0.045).
    pub grape_only_behind_m: f64,
    /// Cut-point regions and near branches more than this off vertical are dropped (45°).
    pub max_angle_from_vertical_deg: f64,
    /// Fewest pixels of a cut-point region (image pixels; 1 keeps every region).
    pub min_stem_region_px: usize,
    /// Width of the cluster's upper-centre band, as a fraction of the box width (0.5): its
    /// top is the cluster's top point, and a stem region must reach within its half-width
    /// of that point ([`regions::upper_centre_top`], [`plausible`]).
    pub top_band_fraction: f64,
    /// A segmented cut point whose depth band holds fewer pixels is flagged unreliable (10).
    pub min_support_px: usize,
    /// Statistical outlier removal: neighbours per point.
    pub sor_k: usize,
    /// Statistical outlier removal: points beyond mean + ratio·std are dropped.
    pub sor_std_ratio: f64,
    /// Euclidean clustering: neighbour distance, metres.
    pub cluster_tolerance_m: f64,
    /// Euclidean clustering: fewest points of a branch cluster.
    pub min_cluster_points: usize,
    /// Branch pixels beyond this are decimated on a regular pixel grid before the 3D steps.
    pub max_branch_points: usize,
    /// Fewest stem points for a measured direction.
    pub min_orientation_points: usize,
    /// Least ratio of the two largest covariance eigenvalues for a measured direction.
    pub min_stem_elongation: f64,
}

impl Default for GrapeParams {
    fn default() -> Self {
        Self {
            roi_scale: 1.3,
            roi_shift_up: 0.5,
            depth_bin_m: 0.002,
            depth_window_m: 0.05,
            depth_band_fraction: 0.15,
            depth_min_m: 0.05,
            depth_max_m: 10.0,
            hole_fill_min_neighbours: 4,
            max_behind_cluster_m: 0.15,
            grape_only_up_m: 0.015,
            grape_only_behind_m: 0.045,
            max_angle_from_vertical_deg: 45.0,
            min_stem_region_px: 1,
            top_band_fraction: 0.5,
            min_support_px: 10,
            sor_k: 10,
            sor_std_ratio: 2.0,
            cluster_tolerance_m: 0.01,
            min_cluster_points: 20,
            max_branch_points: 1200,
            min_orientation_points: 5,
            min_stem_elongation: 2.0,
        }
    }
}

impl GrapeParams {
    /// The depth statistic's parameters.
    pub fn depth_stat(&self) -> DepthStatParams {
        DepthStatParams {
            bin_m: self.depth_bin_m,
            window_m: self.depth_window_m,
            band_fraction: self.depth_band_fraction,
        }
    }

    /// Checks every value is finite and in range.
    pub fn validate(&self) -> Result<(), GrapeError> {
        let bad = |what: &str| Err(GrapeError::InvalidParams(what.to_string()));
        let positive = [
            ("roi_scale", self.roi_scale),
            ("cluster_tolerance_m", self.cluster_tolerance_m),
            ("depth_max_m", self.depth_max_m),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(&format!("{name} must be positive, got {v}"));
            }
        }
        let finite = [
            ("roi_shift_up", self.roi_shift_up),
            ("depth_min_m", self.depth_min_m),
            ("max_behind_cluster_m", self.max_behind_cluster_m),
            ("grape_only_up_m", self.grape_only_up_m),
            ("grape_only_behind_m", self.grape_only_behind_m),
            ("max_angle_from_vertical_deg", self.max_angle_from_vertical_deg),
            ("sor_std_ratio", self.sor_std_ratio),
            ("min_stem_elongation", self.min_stem_elongation),
        ];
        for (name, v) in finite {
            if !v.is_finite() {
                return bad(&format!("{name} must be finite, got {v}"));
            }
        }
        if !(self.top_band_fraction > 0.0 && self.top_band_fraction <= 1.0) {
            return bad(&format!("top_band_fraction must be in (0, 1], got {}", self.top_band_fraction));
        }
        if self.depth_min_m >= self.depth_max_m {
            return bad("depth_min_m must be below depth_max_m");
        }
        self.depth_stat().validate().map_err(|e| GrapeError::InvalidParams(e.to_string()))
    }
}

/// Why the pipeline could not run on a frame (per-target trouble goes in `Target::reason`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GrapeError {
    /// The segmenter run failed.
    #[error(transparent)]
    Engine(#[from] EngineError),
    /// The segmenter has no class of a needed name.
    #[error("semantic model '{model}' has no class named {class} (classes: {classes:?})")]
    MissingClass {
        /// The model.
        model: String,
        /// The class looked for.
        class: String,
        /// The model's classes.
        classes: Vec<String>,
    },
    /// The segmenter's output does not fit its contract.
    #[error("semantic model '{model}': {reason}")]
    BadOutput {
        /// The model.
        model: String,
        /// What was wrong.
        reason: String,
    },
    /// The depth image's size differs from the colour image's.
    #[error("depth is {depth_w}×{depth_h} but the colour image is {rgb_w}×{rgb_h}")]
    DepthSizeMismatch {
        /// Depth width.
        depth_w: usize,
        /// Depth height.
        depth_h: usize,
        /// Colour width.
        rgb_w: u32,
        /// Colour height.
        rgb_h: u32,
    },
    /// The camera intrinsics are invalid.
    #[error(transparent)]
    Camera(#[from] CameraError),
    /// A parameter is out of range.
    #[error("invalid grape parameters: {0}")]
    InvalidParams(String),
}

/// One target's outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct GrapeResult {
    /// The API target: box, score, cut pose (method `segmented` | `grape-branch` |
    /// `grape-only`), reason, extra measurements.
    pub target: Target,
    /// The cut point, camera frame, metres.
    pub cut_point: Option<Point3<f64>>,
    /// The method that produced it.
    pub method: Option<GrapeMethod>,
    /// The cut point in image pixels `[u, v]` (the projection of `cut_point`, or without
    /// depth the centroid of the chosen stem region).
    pub cut_point_px: Option<[f64; 2]>,
}

/// The cut points of a frame's grape clusters (module doc). One segmentation run (chunks of
/// `seg.max_batch`) covers all targets. The time spent is added to `timings`: `preprocess`
/// (ROI crops, resize, normalisation), `infer:<seg model>` (inside the engine) and
/// `postprocess` (labels, regions, depth, fallbacks, orientation).
pub fn grape_cut_points(
    frame: &Frame,
    detections: &[Detection],
    seg: &ModelSpec,
    engine: &dyn Engine,
    params: &GrapeParams,
    timings: &mut Timings,
) -> Result<Vec<GrapeResult>, GrapeError> {
    params.validate()?;
    let classes = SegClasses::from_spec(seg)?;
    if let Some(d) = &frame.depth
        && (d.width() != frame.width() as usize || d.height() != frame.height() as usize)
    {
        return Err(GrapeError::DepthSizeMismatch {
            depth_w: d.width(),
            depth_h: d.height(),
            rgb_w: frame.width(),
            rgb_h: frame.height(),
        });
    }
    if let Some(c) = &frame.camera {
        c.validate()?;
    }
    let started = Instant::now();
    let rois: Vec<Option<Roi>> = detections
        .iter()
        .map(|d| {
            Roi::for_box(&d.bbox, params.roi_scale, params.roi_shift_up)
                .filter(|r| !r.clip(frame.width(), frame.height()).is_empty())
        })
        .collect();
    let to_run: Vec<Roi> = rois.iter().flatten().copied().collect();
    let (maps, engine_s) = if to_run.is_empty() {
        (Vec::new(), 0.0)
    } else {
        segment::segment_rois(&frame.rgb, &to_run, seg, engine)?
    };
    let segmented_at = Instant::now();
    let geometry = match (&frame.depth, &frame.camera) {
        (Some(d), Some(c)) => Some(Geometry {
            sampler: DepthSampler::new(
                d,
                params.depth_min_m as f32,
                params.depth_max_m as f32,
                params.hole_fill_min_neighbours,
            ),
            camera: *c,
        }),
        _ => None,
    };
    let ctx = Context { frame, classes, params, geometry, depth_params: params.depth_stat() };
    let mut maps = maps.iter();
    let results = detections
        .iter()
        .zip(&rois)
        // Only boxes with a ROI were segmented: take a map for those alone.
        .map(|(det, roi)| match roi.as_ref().and_then(|r| maps.next().map(|m| (r, m))) {
            Some((roi, map)) => ctx.analyse(det, roi, map),
            None => GrapeResult {
                target: base_target(det, Some("the box is empty, not finite or outside the image".into())),
                cut_point: None,
                method: None,
                cut_point_px: None,
            },
        })
        .collect();
    timings.add("preprocess", ((segmented_at - started).as_secs_f64() - engine_s).max(0.0) * 1e3);
    timings.add(&format!("infer:{}", seg.name), engine_s * 1e3);
    timings.add("postprocess", segmented_at.elapsed().as_secs_f64() * 1e3);
    Ok(results)
}

fn base_target(det: &Detection, reason: Option<String>) -> Target {
    Target { reason, ..Target::detected(TARGET_CLASS.to_string(), det) }
}

/// A JSON number, `null` when not finite (no NaN or infinity ever reaches a response).
fn num(v: f64) -> Value {
    serde_json::Number::from_f64(v).map_or(Value::Null, Value::Number)
}

fn nums(v: &[f64]) -> Value {
    Value::Array(v.iter().map(|&x| num(x)).collect())
}

struct Geometry<'a> {
    sampler: DepthSampler<'a>,
    camera: CameraIntrinsics,
}

struct Context<'a> {
    frame: &'a Frame,
    classes: SegClasses,
    params: &'a GrapeParams,
    geometry: Option<Geometry<'a>>,
    depth_params: DepthStatParams,
}

/// The target cluster as the depth statistic sees it.
struct Cluster {
    depth: Option<RegionDepth>,
    top_px: [f64; 2],
    /// What a stem region is checked against ([`plausible`]).
    bounds: plausible::ClusterBounds,
}

/// A cut point found by one method, before the pose is built.
struct Found {
    method: GrapeMethod,
    point: Point3<f64>,
    /// Measured stem direction (segmented only).
    direction: Option<Vector3<f64>>,
    support_px: usize,
    /// One-sigma uncertainty of `point`, metres.
    position_std_m: f64,
    /// Why a robot should not trust this point, if it should not.
    unreliable: Option<String>,
}

impl Context<'_> {
    fn analyse(&self, det: &Detection, roi: &Roi, map: &LabelMap) -> GrapeResult {
        let p = self.params;
        let rect = roi.clip(self.frame.width(), self.frame.height());
        let labels = map.to_image(roi, &rect);
        let mut target = base_target(det, None);
        let extra = &mut target.extra;
        extra.insert("roi_px".into(), json!([roi.x0_px, roi.y0_px, roi.side_px]));

        // The target cluster: grape pixels inside the box (the box itself when none are).
        let grape = regions::class_pixels(&labels, &rect, self.classes.grape, Some(&det.bbox));
        let (cluster_px, cluster_source) = if grape.is_empty() {
            (regions::class_pixels(&box_labels(&labels), &rect, 1, Some(&det.bbox)), "box")
        } else {
            (grape, "segmented")
        };
        extra.insert("cluster_source".into(), json!(cluster_source));
        extra.insert("cluster_pixels".into(), json!(cluster_px.len()));
        let cell_px = roi.side_px as f64 / map.width.max(1) as f64;
        let cluster = self.cluster(det, &cluster_px, cluster_source == "box", cell_px);
        if let Some(d) = &cluster.depth {
            extra.insert("cluster_z_m".into(), num(d.z.z_m));
            extra.insert("cluster_x_m".into(), num(d.point_in_camera.x));
        }
        extra.insert("cluster_top_px".into(), nums(&cluster.top_px));
        // Region pixels are indexed by their centres; the box is in the edge convention.
        let centre_v = f64::from(det.bbox.to_pixel_centres().center().1);

        // 1. Segmented cut-point regions.
        let stems = regions::class_regions(&labels, &rect, self.classes.stem);
        let (order, verdicts) = regions::candidate_regions(
            &stems,
            cluster.top_px,
            centre_v,
            p.max_angle_from_vertical_deg,
            p.min_stem_region_px,
        );
        extra.insert("stem_regions".into(), json!(stems.len()));
        extra.insert("stem_regions_kept".into(), json!(order.len()));
        let dropped = |v: RegionVerdict| verdicts.iter().filter(|&&x| x == v).count();
        if order.len() < stems.len() {
            extra.insert(
                "stem_regions_dropped".into(),
                json!({
                    "too_small": dropped(RegionVerdict::TooSmall),
                    "below_centre": dropped(RegionVerdict::BelowCentre),
                    "too_slanted": dropped(RegionVerdict::TooSlanted),
                }),
            );
        }

        let Some(geo) = &self.geometry else {
            // Colour only: the 2D answer is the chosen stem region's centroid.
            let px = order.first().map(|&i| stems[i].centroid_px);
            if let Some(i) = order.first() {
                extra.insert("stem_pixels".into(), json!(stems[*i].len()));
                extra.insert("cut_point_px".into(), nums(&stems[*i].centroid_px));
            }
            target.reason = Some("no depth or camera intrinsics: no 3D cut point".into());
            return GrapeResult { target, cut_point: None, method: None, cut_point_px: px };
        };
        let behind_limit = cluster.depth.as_ref().map(|d| d.z.z_m + p.max_behind_cluster_m);
        let mut notes: Vec<String> = Vec::new();
        let mut found = self.segmented(geo, &stems, &order, &cluster, extra, &mut notes);

        // 2. Grape & branch, 3. grape-only: both need the cluster's depth.
        match (&cluster.depth, found.is_none()) {
            (None, true) => notes.push("no valid depth on the grape cluster: no fallback".into()),
            (Some(cd), true) => {
                let top = geo.camera.deproject(cluster.top_px[0], cluster.top_px[1], cd.z.z_m);
                let lateral_m = cluster.bounds.max_gap_px * cd.z.z_m / geo.camera.fx;
                found = match self.classes.branch {
                    Some(branch) => {
                        self.grape_branch(geo, &labels, &rect, branch, &top, behind_limit, lateral_m, extra)
                    }
                    None => {
                        notes.push("the segmenter has no branch class".into());
                        None
                    }
                };
                if found.is_none() {
                    // Where along the top band the stem is, how far above and behind: each
                    // a guess uniform over its span (σ = span/√3 for a half-span).
                    let spans = [lateral_m, p.grape_only_up_m, p.grape_only_behind_m];
                    found = Some(Found {
                        method: GrapeMethod::GrapeOnly,
                        point: fallback::grape_only_cut_point(
                            cd.point_in_camera.x,
                            top.y,
                            cd.z.z_m,
                            p.grape_only_up_m,
                            p.grape_only_behind_m,
                        ),
                        direction: None,
                        support_px: cd.z.band_count,
                        position_std_m: (spans.iter().map(|s| s * s).sum::<f64>() / 3.0).sqrt(),
                        unreliable: Some("estimated from the cluster alone: its stem was not seen".into()),
                    });
                }
            }
            (_, false) => {}
        }

        let Some(found) = found else {
            notes.insert(0, "no cut point".into());
            target.reason = Some(notes.join("; "));
            return GrapeResult { target, cut_point: None, method: None, cut_point_px: None };
        };
        self.finish(target, found, &geo.camera, notes)
    }

    /// The cluster's depth statistic and top pixel (module docs of `fallback`).
    fn cluster(&self, det: &Detection, pixels: &[(u32, u32)], from_box: bool, cell_px: f64) -> Cluster {
        let half_band_px = 0.5 * self.params.top_band_fraction * f64::from(det.bbox.width());
        let depth = self.geometry.as_ref().and_then(|g| {
            let samples = g.sampler.samples(pixels);
            region_depth(&samples, pixels.len(), &g.camera, &self.depth_params).ok().map(|d| (d, samples))
        });
        // Pixel-centre coordinates, like the region pixels and the deprojection.
        let bbox = det.bbox.to_pixel_centres();
        let box_top = [f64::from(bbox.center().0), f64::from(bbox.y1.max(0.0))];
        let top_px = if from_box {
            box_top
        } else {
            let windowed: Vec<(u32, u32)> = match &depth {
                Some((d, samples)) => {
                    samples.iter().filter(|s| d.z.in_window(s.z_m)).map(|s| (s.u_px, s.v_px)).collect()
                }
                None => pixels.to_vec(),
            };
            regions::upper_centre_top(&windowed, half_band_px).unwrap_or(box_top)
        };
        let metric = self.geometry.as_ref().zip(depth.as_ref()).map(|(g, (d, _))| {
            let z = d.z.z_m;
            let side_px = f64::from(det.bbox.width().max(det.bbox.height()));
            plausible::MetricBounds {
                z_m: z,
                top_m: g.camera.deproject(top_px[0], top_px[1], z),
                half_width_m: 0.5 * f64::from(det.bbox.width()) * z / g.camera.fx,
                size_m: side_px * z / g.camera.fx,
            }
        });
        let bounds = plausible::ClusterBounds { top_px, max_gap_px: half_band_px + cell_px, metric };
        Cluster { depth: depth.map(|(d, _)| d), top_px, bounds }
    }

    fn segmented(
        &self,
        geo: &Geometry,
        stems: &[Region],
        order: &[usize],
        cluster: &Cluster,
        extra: &mut Map<String, Value>,
        notes: &mut Vec<String>,
    ) -> Option<Found> {
        let p = self.params;
        let behind_limit = cluster.depth.as_ref().map(|d| d.z.z_m + p.max_behind_cluster_m);
        let bounds = &cluster.bounds;
        if order.is_empty() {
            notes.push(if stems.is_empty() {
                "no cut point segmented".into()
            } else {
                format!("no segmented cut-point region passed the filters ({} found)", stems.len())
            });
            return None;
        }
        let mut rejected: Vec<plausible::Implausible> = Vec::new();
        for &i in order {
            let region = &stems[i];
            let samples: Vec<PixelDepth> = geo
                .sampler
                .samples(&region.pixels)
                .into_iter()
                .filter(|s| behind_limit.is_none_or(|l| s.z_m <= l))
                .collect();
            let rd = region_depth(&samples, region.len(), &geo.camera, &self.depth_params).ok();
            if let Err(why) = plausible::check(region, rd.as_ref().map(|d| &d.point_in_camera), bounds) {
                rejected.push(why);
                continue;
            }
            let Some(rd) = rd else { continue };
            let points: Vec<Point3<f64>> = samples
                .iter()
                .filter(|s| rd.z.in_window(s.z_m))
                .map(|s| geo.camera.deproject(f64::from(s.u_px), f64::from(s.v_px), s.z_m))
                .collect();
            // The ray-anchored fit of the fusion stage (image direction from the region's 2D
            // axis, tilt from depth); the 3D principal axis when the region is too round.
            let fused = crate::fusion::fit_stem_points(
                &geo.camera,
                &points,
                &region.pixels,
                &crate::fusion::StemFusionParams::default(),
            );
            let direction = fused.as_ref().map(|s| s.direction).or_else(|| {
                orientation::stem_direction(&points, p.min_orientation_points, p.min_stem_elongation)
                    .map(|a| a.direction)
            });
            // Where along the stem: seed 001's band (its pixels' mean); how deep: the stem's
            // line fitted through all its depth pixels, where the band's mean ray meets it
            // (the band's own mean leans on a 2 mm mode bin, a few millimetres off under 1 %
            // depth noise on a stem of a hundred pixels).
            let on_line = fused.as_ref().and_then(|s| {
                let [u, v] = rd.band_centroid_px;
                point_on_line_nearest_ray(&geo.camera, u, v, &s.centroid, &s.direction)
            });
            extra.insert(
                "stem_band_point_m".into(),
                nums(&[rd.point_in_camera.x, rd.point_in_camera.y, rd.point_in_camera.z]),
            );
            let point = on_line.unwrap_or(rd.point_in_camera);
            extra.insert("stem_pixels".into(), json!(region.len()));
            extra.insert("stem_depth_pixels".into(), json!(samples.len()));
            extra.insert("stem_centroid_px".into(), nums(&region.centroid_px));
            let support_px = rd.z.band_count;
            // Across the stem (along it any point cuts): the standard error of the fitted
            // line's position, from the stem points' RMS distance to it; without a line, the
            // band mean's standard error with the depth bin's quantisation.
            let position_std_m = match (&fused, on_line) {
                (Some(s), Some(_)) => {
                    let ms: f64 = points
                        .iter()
                        .map(|q| {
                            let d = q - s.centroid;
                            (d - s.direction * d.dot(&s.direction)).norm_squared()
                        })
                        .sum::<f64>()
                        / points.len().max(1) as f64;
                    (ms / points.len().max(1) as f64).sqrt()
                }
                _ => (rd.band_spread_m.powi(2) / support_px.max(1) as f64 + p.depth_bin_m.powi(2) / 12.0)
                    .sqrt(),
            };
            let unreliable = (support_px < p.min_support_px)
                .then(|| format!("{support_px} depth pixels on the stem (fewer than {})", p.min_support_px));
            Self::note_rejected(&rejected, extra, notes);
            return Some(Found {
                method: GrapeMethod::Segmented,
                point,
                direction,
                support_px,
                position_std_m,
                unreliable,
            });
        }
        Self::note_rejected(&rejected, extra, notes);
        if rejected.len() < order.len() {
            notes.push(format!(
                "no valid depth on {} segmented cut-point region(s)",
                order.len() - rejected.len()
            ));
        }
        None
    }

    /// Says which segmented regions were not this cluster's stem, and why.
    fn note_rejected(
        rejected: &[plausible::Implausible],
        extra: &mut Map<String, Value>,
        notes: &mut Vec<String>,
    ) {
        if rejected.is_empty() {
            return;
        }
        let mut counts = Map::new();
        for r in rejected {
            let n = counts.get(r.key()).and_then(Value::as_u64).unwrap_or(0);
            counts.insert(r.key().into(), json!(n + 1));
        }
        extra.insert("stem_regions_implausible".into(), Value::Object(counts));
        let whys: Vec<String> = rejected.iter().map(ToString::to_string).collect();
        notes.push(format!("segmented region(s) not this cluster's stem: {}", whys.join(", ")));
    }

    #[allow(clippy::too_many_arguments)]
    fn grape_branch(
        &self,
        geo: &Geometry,
        labels: &image::GrayImage,
        rect: &roi::PixelRect,
        branch_class: u8,
        top: &Point3<f64>,
        behind_limit: Option<f64>,
        lateral_m: f64,
        extra: &mut Map<String, Value>,
    ) -> Option<Found> {
        let p = self.params;
        let pixels = regions::class_pixels(labels, rect, branch_class, None);
        if pixels.is_empty() {
            return None;
        }
        // Decimate on a regular grid so the k-d tree work stays bounded on big branches.
        let step = ((pixels.len() as f64 / p.max_branch_points.max(1) as f64).sqrt().ceil() as u32).max(1);
        let points: Vec<[f64; 3]> = pixels
            .iter()
            .filter(|(u, v)| step == 1 || (u % step == 0 && v % step == 0))
            .filter_map(|&(u, v)| {
                let z = f64::from(geo.sampler.at(u, v)?);
                if behind_limit.is_some_and(|l| z > l) {
                    return None;
                }
                let q = geo.camera.deproject(f64::from(u), f64::from(v), z);
                Some([q.x, q.y, q.z])
            })
            .collect();
        let kept = fallback::statistical_outlier_removal(&points, p.sor_k, p.sor_std_ratio);
        let filtered: Vec<[f64; 3]> = kept.iter().map(|&i| points[i]).collect();
        let clusters: Vec<Vec<Point3<f64>>> =
            fallback::euclidean_clusters(&filtered, p.cluster_tolerance_m, p.min_cluster_points)
                .into_iter()
                .map(|c| c.into_iter().map(|i| Point3::from(filtered[i])).collect())
                .collect();
        let (best, candidates) = fallback::near_branch(&clusters, top, p.max_angle_from_vertical_deg);
        extra.insert("branch_points".into(), json!(points.len()));
        extra.insert("branch_points_kept".into(), json!(filtered.len()));
        extra.insert("branch_clusters".into(), json!(clusters.len()));
        let near = candidates.get(best?)?;
        extra.insert("near_branch_m".into(), nums(&near.nearest_m));
        extra.insert("cluster_top_m".into(), nums(&[top.x, top.y, top.z]));
        let point = fallback::grape_branch_cut_point(near, top);
        // The stem runs somewhere from the top band to the near branch: half its span along
        // it and the band's half-width across, each uniform (σ = half-span/√3).
        let along = (point - top).norm();
        Some(Found {
            method: GrapeMethod::GrapeBranch,
            point,
            direction: None,
            support_px: near.points,
            position_std_m: ((along * along + lateral_m * lateral_m) / 3.0).sqrt(),
            unreliable: Some("estimated from the cluster and the near branch: its stem was not seen".into()),
        })
    }

    fn finish(
        &self,
        mut target: Target,
        found: Found,
        camera: &CameraIntrinsics,
        mut notes: Vec<String>,
    ) -> GrapeResult {
        let up = Vector3::new(0.0, -1.0, 0.0);
        let measured = found.direction.and_then(|d| frame_from_direction(&d).ok());
        let (rotation, orientation) = match measured {
            Some(r) => (r, "stem-axis-fit"),
            // The vertical is never along the optical axis, so this frame always exists.
            None => match frame_from_direction(&up) {
                Ok(r) => (r, "assumed-vertical"),
                Err(_) => (nalgebra::Rotation3::identity(), "assumed-vertical"),
            },
        };
        if found.method != GrapeMethod::Segmented {
            notes.push(format!("cut point from the {} fallback", found.method.as_str()));
        }
        if orientation == "assumed-vertical" {
            notes.push("orientation assumed vertical".into());
        }
        let mut pose = CutPose::new(&found.point, &rotation, found.method.into());
        pose.support_px = Some(found.support_px);
        pose.position_std_m = Some(found.position_std_m);
        let px =
            camera.project(&found.point).map(|(u, v)| [u, v]).filter(|p| p.iter().all(|v| v.is_finite()));
        let extra = &mut target.extra;
        extra.insert("method".into(), json!(found.method.as_str()));
        extra.insert("orientation".into(), json!(orientation));
        extra.insert("unreliable".into(), json!(found.unreliable.is_some()));
        if let Some(why) = &found.unreliable {
            notes.insert(0, format!("unreliable: {why}"));
        }
        if let Some(px) = px {
            extra.insert("cut_point_px".into(), nums(&px));
        }
        if !pose.is_finite() {
            target.reason = Some("the cut pose was not finite".into());
            return GrapeResult { target, cut_point: None, method: None, cut_point_px: None };
        }
        target.cut_pose = Some(pose);
        target.reason = (!notes.is_empty()).then(|| notes.join("; "));
        GrapeResult { target, cut_point: Some(found.point), method: Some(found.method), cut_point_px: px }
    }
}

/// The point of the line `centroid + t·direction` nearest the ray through pixel `(u, v)`;
/// `None` when the line runs along the ray or the point is not in front of the camera.
fn point_on_line_nearest_ray(
    camera: &CameraIntrinsics,
    u: f64,
    v: f64,
    centroid: &Point3<f64>,
    direction: &Vector3<f64>,
) -> Option<Point3<f64>> {
    let ray = Vector3::new((u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0).normalize();
    let c = centroid.coords;
    // Closest points of s·ray and c + t·direction.
    let (b, d, e) = (ray.dot(direction), ray.dot(&c), direction.dot(&c));
    let denom = 1.0 - b * b * (1.0 / direction.norm_squared());
    if denom.abs() < 1e-9 {
        return None;
    }
    let t = (b * d - e) / direction.norm_squared() / denom;
    let q = centroid + direction * t;
    (q.z > 0.0 && q.iter().all(|x| x.is_finite())).then_some(q)
}

/// A label image of the same size, all 1: every pixel of the ROI (used with a box filter to
/// get the box's pixels when no grape was segmented in it).
fn box_labels(labels: &image::GrayImage) -> image::GrayImage {
    image::GrayImage::from_pixel(labels.width(), labels.height(), image::Luma([1]))
}

#[cfg(test)]
mod tests;

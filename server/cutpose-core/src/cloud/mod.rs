//! Pipeline P4 (seed 000, Yoshida et al. 2018): model-free peduncle detection in one
//! XYZRGB point cloud.
//!
//! [`cloud_cut_poses`] takes the points (from a PLY/PCD file, [`read_cloud`], or an
//! RGB-D frame, [`points_from_frame`]), a [`ColorClassifier`] and [`CloudParams`], and
//! returns one [`CloudBunch`] per tomato bunch, nearest to the end effector first:
//!
//! 1. both voxel grids in one pass, in the layer frame (up = `+y`, [`frame`]): sparse for
//!    classification and clustering, dense for the cut point ([`voxel`]);
//! 2. the linear SVM on each sparse voxel's mean colour ([`svm`]);
//! 3. region growing over adjacent tomato voxels, one region per bunch ([`region`]);
//! 4. per bunch, the dense voxels connected above it, split into horizontal layers; the
//!    layer energy `E(l)`; the cut point in the minimum-energy layer searched from the top;
//!    the peduncle direction from the neighbouring layers ([`layers`]).
//!
//! `docs/cloud.md` gives the constants, where seed 000 leaves them open, and the accuracy.
//!
//! # Layout
//! - [`eval`] — scoring against known peduncles (`cutpose score`).
//! - [`point`] — the XYZRGB point, deprojection of an RGB-D frame.
//! - [`ply`], [`pcd`] — the two file readers; [`read_cloud`] picks one by the magic.
//! - [`frame`] — the layer frame (vertical axis → `+y`).
//! - [`voxel`] — hashed voxel grids, 26-adjacency.
//! - [`svm`] — the colour classifier, its file and its training.
//! - [`region`] — region growing.
//! - [`layers`] — layers, energy, cut point and direction.
//! - [`synthetic`] — rendered trusses with known peduncles (tests, benchmark, demo cloud).

pub mod eval;
pub mod file;
pub mod frame;
pub mod layers;
pub mod pcd;
pub mod ply;
pub mod point;
pub mod region;
pub mod svm;
pub mod synthetic;
pub mod voxel;

use nalgebra::{Isometry3, Point3, Vector3};
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value, json};

use crate::camera::CameraIntrinsics;
use crate::pipeline::Timings;
use crate::pose::{CutPose, PoseMethod, frame_from_direction};
use crate::target::{Target, finite};

pub use file::{CloudFileError, CloudFormat, read_cloud, sniff};
pub use frame::LayerFrame;
pub use layers::{LayerCut, NoCut};
pub use point::{DepthRange, PointXyzRgb, points_from_frame};
pub use svm::{ColorClassifier, ColorSample, TrainParams, train_linear_svm};

/// The method named in the cut poses of this pipeline.
pub const METHOD: PoseMethod = PoseMethod::CloudEnergy;

/// The class name of its targets.
pub const TARGET_CLASS: &str = "tomato-bunch";

/// Options of P4. Lengths in metres; vectors in the camera frame (x right, y down, z
/// forward). Seed 000 gives no numbers: these are ours, chosen in `docs/cloud.md`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct CloudParams {
    /// Side of a sparse voxel (classification, clustering), metres (0.01).
    pub sparse_voxel_m: f64,
    /// Side of a dense voxel (layers, cut point), metres (0.004).
    pub dense_voxel_m: f64,
    /// `λ` of `E(l)`, per metre of mean L1 distance to the end effector (10).
    pub lambda_per_m: f64,
    /// `γ` of `E(l)` (4).
    pub gamma: f64,
    /// The vertical axis, camera frame (`[0, -1, 0]`: camera −y up).
    pub up: [f64; 3],
    /// The end effector, camera frame, metres (the camera origin).
    pub end_effector_m: [f64; 3],
    /// Fewest sparse voxels of a bunch (10).
    pub min_bunch_voxels: usize,
    /// Height searched above a bunch, metres (0.06): the lower part of the peduncle, below
    /// where it meets the main stem (above that, the stem's own thin vertical layers would
    /// compete).
    pub search_height_m: f64,
    /// Horizontal margin of the search column around a bunch, metres (0.04).
    pub column_margin_m: f64,
    /// Layers either side of the cut that feed the direction fit (4).
    pub direction_layers: usize,
    /// Horizontal radius around the cut point of the voxels of the direction fit (0.02 m).
    pub direction_radius_m: f64,
    /// Depths an RGB-D frame contributes, metres (`[0.1, 3.0]`).
    pub depth_range_m: [f64; 2],
}

impl Default for CloudParams {
    fn default() -> Self {
        Self {
            sparse_voxel_m: 0.01,
            dense_voxel_m: 0.004,
            lambda_per_m: 10.0,
            gamma: 4.0,
            up: [0.0, -1.0, 0.0],
            end_effector_m: [0.0, 0.0, 0.0],
            min_bunch_voxels: 10,
            search_height_m: 0.06,
            column_margin_m: 0.04,
            direction_layers: 4,
            direction_radius_m: 0.02,
            depth_range_m: [0.1, 3.0],
        }
    }
}

/// Why P4 could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CloudError {
    /// An option is out of range.
    #[error("cloud option {0}")]
    Param(String),
}

/// Most layers a search may span (search height / dense voxel).
pub const MAX_LAYERS: f64 = 10_000.0;

impl CloudParams {
    /// Checks every option.
    pub fn validate(&self) -> Result<(), CloudError> {
        let bad = |m: String| Err(CloudError::Param(m));
        for (name, v) in [
            ("sparse_voxel_m", self.sparse_voxel_m),
            ("dense_voxel_m", self.dense_voxel_m),
            ("search_height_m", self.search_height_m),
            ("direction_radius_m", self.direction_radius_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("{name} must be a positive number, got {v}"));
            }
        }
        for (name, v) in [
            ("lambda_per_m", self.lambda_per_m),
            ("gamma", self.gamma),
            ("column_margin_m", self.column_margin_m),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("{name} must be a finite number ≥ 0, got {v}"));
            }
        }
        if self.dense_voxel_m < 1e-4 || self.sparse_voxel_m > 1.0 || self.dense_voxel_m > self.sparse_voxel_m
        {
            return bad(format!(
                "voxel sizes must satisfy 0.1 mm ≤ dense ({}) ≤ sparse ({}) ≤ 1 m",
                self.dense_voxel_m, self.sparse_voxel_m
            ));
        }
        if self.search_height_m / self.dense_voxel_m > MAX_LAYERS {
            return bad(format!("search_height_m / dense_voxel_m must be at most {MAX_LAYERS} layers"));
        }
        if self.direction_layers > 64 {
            return bad(format!("direction_layers must be at most 64, got {}", self.direction_layers));
        }
        if self.end_effector_m.iter().any(|v| !v.is_finite()) {
            return bad("end_effector_m must be finite".to_string());
        }
        let [lo, hi] = self.depth_range_m;
        if !(lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo < hi) {
            return bad(format!("depth_range_m must be [near, far] with 0 ≤ near < far, got [{lo}, {hi}]"));
        }
        self.layer_frame()?;
        Ok(())
    }

    /// The layer frame of `up`.
    pub fn layer_frame(&self) -> Result<LayerFrame, CloudError> {
        LayerFrame::new(&Vector3::from(self.up)).ok_or_else(|| {
            CloudError::Param(format!("up must be a non-zero finite vector, got {:?}", self.up))
        })
    }

    /// The frame's depth range.
    pub fn depth_range(&self) -> DepthRange {
        DepthRange { min_m: self.depth_range_m[0] as f32, max_m: self.depth_range_m[1] as f32 }
    }
}

/// One bunch and, when found, where to cut it.
#[derive(Debug, Clone, PartialEq)]
pub struct CloudBunch {
    /// Sparse voxels of the bunch.
    pub voxel_count: usize,
    /// Points of the bunch.
    pub point_count: usize,
    /// Centroid of its sparse voxels, camera frame, metres.
    pub centroid: Point3<f64>,
    /// Corners of its box in the layer frame, in the camera frame (for the image box).
    pub corners: [Point3<f64>; 8],
    /// Mean SVM decision over its voxels.
    pub mean_decision: f64,
    /// The cut, or why there is none.
    pub cut: Result<LayerCut, NoCut>,
    /// Distance from the end effector to the cut point (or to the centroid), metres.
    pub distance_m: f64,
}

/// P4 on one cloud (module doc): the bunches nearest the end effector first.
pub fn cloud_cut_poses(
    points: &[PointXyzRgb],
    classifier: &ColorClassifier,
    params: &CloudParams,
    timings: &mut Timings,
) -> Result<Vec<CloudBunch>, CloudError> {
    params.validate()?;
    let frame = params.layer_frame()?;
    let voxels = timings
        .time("voxelise", || voxel::voxelise(points, &frame, params.sparse_voxel_m, params.dense_voxel_m));
    let (tomato, decisions) = timings.time("classify", || {
        let decisions: Vec<f64> =
            voxels.sparse.voxels().iter().map(|v| classifier.decision(v.mean_rgb())).collect();
        (decisions.iter().map(|&d| d > 0.0).collect::<Vec<bool>>(), decisions)
    });
    let regions =
        timings.time("regions", || region::grow_regions(&voxels.sparse, &tomato, params.min_bunch_voxels));
    let bunches = timings.time("layers", || {
        let ctx = layers::Context {
            voxels: &voxels,
            frame: &frame,
            params,
            end_effector: Point3::from(params.end_effector_m),
        };
        cut_every_bunch(&ctx, &regions, &decisions)
    });
    Ok(bunches)
}

/// The layer search of every region, sorted by distance to the end effector.
fn cut_every_bunch(
    ctx: &layers::Context<'_>,
    regions: &region::Regions,
    decisions: &[f64],
) -> Vec<CloudBunch> {
    let columns: Vec<layers::Column> =
        regions.regions.iter().map(|r| layers::Column::over(r, ctx.params)).collect();
    // The seeds of a bunch are the dense voxels of its top slab, of any colour, in its
    // sparse voxels or their 26 neighbours: the calyx, a pedicel or the peduncle's foot
    // often sits in a voxel that is not tomato, or across a hole at the fruit's silhouette.
    let sparse = &ctx.voxels.sparse;
    let mut halo = regions.labels.clone();
    for (id, r) in regions.regions.iter().enumerate() {
        for &m in &regions.members[r.start..r.end] {
            let index = sparse.voxel(m).index;
            if index.y + 1 < r.max.y {
                continue;
            }
            for (dx, dy, dz) in voxel::NEIGHBOURS_26 {
                if let Some(n) = sparse.find(index.offset(dx, dy, dz))
                    && halo[n as usize] == region::NO_BUNCH
                {
                    halo[n as usize] = id as u32;
                }
            }
        }
    }
    // One pass over the dense voxels hands each bunch its seeds.
    let mut seeds: Vec<Vec<u32>> = vec![Vec::new(); columns.len()];
    for (slot, v) in ctx.voxels.dense.voxels().iter().enumerate() {
        let Some(&label) = halo.get(v.parent as usize) else { continue };
        if let Some(column) = columns.get(label as usize)
            && v.index.y >= column.lo.y
        {
            seeds[label as usize].push(slot as u32);
        }
    }
    let mut scratch = layers::Scratch::default();
    let mut out: Vec<CloudBunch> = regions
        .regions
        .iter()
        .enumerate()
        .map(|(id, r)| {
            let members = &regions.members[r.start..r.end];
            let mut sum = [0.0; 3];
            let mut decision = 0.0;
            for &m in members {
                let c = sparse.voxel(m).centroid_m();
                (0..3).for_each(|k| sum[k] += c[k]);
                decision += decisions[m as usize];
            }
            let n = members.len() as f64;
            let centroid = ctx.frame.point_to_camera([sum[0] / n, sum[1] / n, sum[2] / n]);
            let cut = layers::cut_bunch(ctx, &columns[id], &seeds[id], id as u32, &mut scratch);
            let near = cut.as_ref().map_or(centroid, |c| c.position);
            CloudBunch {
                voxel_count: members.len(),
                point_count: r.points,
                centroid,
                corners: corners(ctx.frame, r, ctx.params.sparse_voxel_m),
                mean_decision: decision / n,
                distance_m: (near - ctx.end_effector).norm(),
                cut,
            }
        })
        .collect();
    out.sort_by(|a, b| a.distance_m.total_cmp(&b.distance_m));
    out
}

fn corners(frame: &LayerFrame, r: &region::Region, s: f64) -> [Point3<f64>; 8] {
    let lo = [f64::from(r.min.x) * s, f64::from(r.min.y) * s, f64::from(r.min.z) * s];
    let hi = [f64::from(r.max.x + 1) * s, f64::from(r.max.y + 1) * s, f64::from(r.max.z + 1) * s];
    std::array::from_fn(|i| {
        let pick = |k: usize| if i >> k & 1 == 0 { lo[k] } else { hi[k] };
        frame.point_to_camera([pick(0), pick(1), pick(2)])
    })
}

impl CloudBunch {
    /// The API's target: the cut pose (`method: "cloud-energy"`) and, in `extra`, the
    /// bunch's voxel and point counts, the chosen layer, its energy and the runner-up's.
    /// `camera` projects the bunch's box into the image; without it `bbox` is zeros.
    pub fn to_target(
        &self,
        camera: Option<&CameraIntrinsics>,
        base_from_camera: Option<&Isometry3<f64>>,
    ) -> Target {
        let mut extra = Map::new();
        extra.insert("voxel_count".into(), json!(self.voxel_count));
        extra.insert("point_count".into(), json!(self.point_count));
        extra.insert("bunch_centroid".into(), json!([self.centroid.x, self.centroid.y, self.centroid.z]));
        let (cut_pose, reason) = match &self.cut {
            Ok(cut) => {
                extra.insert("layer".into(), json!(cut.layer));
                extra.insert("layers_searched".into(), json!(cut.layers_searched));
                extra.insert("layer_voxels".into(), json!(cut.layer_voxels));
                extra.insert("energy".into(), json!(finite(cut.energy)));
                extra.insert("runner_up_energy".into(), json!(cut.runner_up_energy.and_then(finite)));
                extra.insert(
                    "orientation".into(),
                    Value::from(if cut.direction_fitted { "line-fit" } else { "vertical" }),
                );
                match frame_from_direction(&cut.direction) {
                    Ok(r) => {
                        let mut pose = CutPose::new(&cut.position, &r, METHOD);
                        pose.direction_std_deg = cut.direction_std_deg.and_then(finite);
                        pose.support_px = Some(cut.layer_voxels);
                        if let Some(t) = base_from_camera {
                            pose = pose.with_base(t);
                        }
                        if pose.is_finite() {
                            (Some(pose), None)
                        } else {
                            (None, Some("cut pose not finite".into()))
                        }
                    }
                    Err(e) => (None, Some(e.to_string())),
                }
            }
            Err(e) => (None, Some(e.to_string())),
        };
        Target {
            class: TARGET_CLASS.to_string(),
            class_id: 0,
            score: 1.0 / (1.0 + (-self.mean_decision).exp()),
            bbox: camera.map_or([0.0; 4], |c| image_box(c, &self.corners)),
            keypoints: Vec::new(),
            cut_pose,
            fruit: None,
            grasp_pose: None,
            reason,
            extra,
            track_id: None,
        }
    }
}

/// The image box of points in front of the camera, `[x1, y1, x2, y2]` (zeros when none is).
fn image_box(camera: &CameraIntrinsics, corners: &[Point3<f64>]) -> [f64; 4] {
    let mut b = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
    for (u, v) in corners.iter().filter_map(|p| camera.project(p)) {
        b = [b[0].min(u), b[1].min(v), b[2].max(u), b[3].max(v)];
    }
    if b.iter().all(|v| v.is_finite()) { b } else { [0.0; 4] }
}

#[cfg(test)]
mod tests;

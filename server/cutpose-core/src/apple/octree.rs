//! The obstacle map (seed 004, "environments modelling"): an octree of branch and leaf
//! points, its occupied leaves as axis-aligned boxes.
//!
//! The seed's octree is binary and thresholded: the smallest voxel is 5 cm, a voxel is
//! occupied when it holds at least 50 points, and obstacles within 10 cm of a fruit are
//! removed so the path planner can reach it. Our octree is rooted at the camera origin with
//! leaves on the global grid `floor(x / leaf_m)` — a complete octree over the frame, so the
//! leaf counts live in one flat array over the points' index box (two passes over the
//! pixels, no per-point allocation, no hashing). Bottom-up, eight occupied siblings merge
//! into their parent (up to `max_merge_levels`), which is where an octree saves boxes over
//! a voxel grid. Clearance is tested at the leaves, before merging: a leaf goes when its
//! box comes within `fruit_clearance_m` of a fruit's surface (distance from the box to the
//! centre below `radius + clearance`; the seed says "10 cm around the fruits").

use std::collections::HashMap;

use nalgebra::{Isometry3, Point3};
use serde::{Deserialize, Serialize};

use crate::camera::CameraIntrinsics;
use crate::depth::DepthImage;
use crate::fusion::sphere::Sphere;

/// Constants of the obstacle map.
#[derive(Debug, Clone, PartialEq)]
pub struct OctreeParams {
    /// Smallest voxel side, metres (seed 004: 0.05).
    pub leaf_m: f64,
    /// Points that make a leaf occupied (seed 004: 50).
    pub min_points: u32,
    /// Obstacles closer than this to a fruit's surface are removed, metres (seed 004: 0.10).
    pub fruit_clearance_m: f64,
    /// Points deeper than this are ignored, metres (default 3.0: beyond the arm's reach; it
    /// also bounds the leaf array).
    pub max_depth_m: f64,
    /// Levels of merging above the leaves (default 3: boxes up to 40 cm).
    pub max_merge_levels: u32,
}

impl Default for OctreeParams {
    fn default() -> Self {
        Self { leaf_m: 0.05, min_points: 50, fruit_clearance_m: 0.10, max_depth_m: 3.0, max_merge_levels: 3 }
    }
}

/// An axis-aligned obstacle box, metres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Obstacle {
    /// Lower corner, camera frame.
    pub min: [f64; 3],
    /// Upper corner, camera frame.
    pub max: [f64; 3],
    /// Points inside.
    pub points: usize,
    /// Lower corner of the base-frame box holding this box (with `base_from_camera`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_base: Option<[f64; 3]>,
    /// Upper corner of the base-frame box holding this box (with `base_from_camera`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_base: Option<[f64; 3]>,
}

impl Obstacle {
    /// Fills `min_base`/`max_base`: the base-frame axis-aligned box of the eight transformed
    /// corners (a rotated box is not axis-aligned in the base frame; this one holds it).
    pub fn with_base(mut self, base_from_camera: &Isometry3<f64>) -> Self {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for corner in 0..8 {
            let pick = |k: usize| if corner & (1 << k) == 0 { self.min[k] } else { self.max[k] };
            let p = base_from_camera * Point3::new(pick(0), pick(1), pick(2));
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        self.min_base = Some(lo);
        self.max_base = Some(hi);
        self
    }
}

/// Per-pixel obstacle classes: `labels[v · width + u]` is the class of pixel `(u, v)`.
#[derive(Debug, Clone, Copy)]
pub struct ObstacleLabels<'a> {
    /// Class per pixel, row-major, the depth image's size.
    pub labels: &'a [u8],
    /// Classes that are obstacles (branch, leaf).
    pub classes: &'a [u8],
}

/// Leaf index of a point on the global grid.
fn leaf_index(p: [f32; 3], inv_leaf: f32) -> [i64; 3] {
    p.map(|v| (v * inv_leaf).floor() as i64)
}

/// Calls `f` with the camera-frame point of every obstacle pixel with valid depth.
fn for_each_point(
    depth: &DepthImage,
    camera: &CameraIntrinsics,
    labels: &ObstacleLabels<'_>,
    max_depth_m: f32,
    mut f: impl FnMut([f32; 3]),
) {
    let (w, h) = (depth.width(), depth.height());
    let mut is_obstacle = [false; 256];
    for c in labels.classes {
        is_obstacle[usize::from(*c)] = true;
    }
    let (fx, fy, cx, cy) = (camera.fx as f32, camera.fy as f32, camera.cx as f32, camera.cy as f32);
    let z_all = depth.as_slice();
    for v in 0..h {
        let row = &z_all[v * w..(v + 1) * w];
        let lab = &labels.labels[v * w..(v + 1) * w];
        let ry = (v as f32 - cy) / fy;
        for (u, (&z, &l)) in row.iter().zip(lab).enumerate() {
            if is_obstacle[usize::from(l)] && z > 0.0 && z <= max_depth_m {
                f([(u as f32 - cx) / fx * z, ry * z, z]);
            }
        }
    }
}

/// The obstacle boxes of a frame (module doc). `labels` must be the depth image's size
/// (else no obstacles).
pub fn obstacle_boxes(
    depth: &DepthImage,
    camera: &CameraIntrinsics,
    labels: &ObstacleLabels<'_>,
    fruits: &[Sphere],
    params: &OctreeParams,
) -> Vec<Obstacle> {
    if labels.labels.len() != depth.width() * depth.height() || params.leaf_m <= 0.0 {
        return Vec::new();
    }
    let inv = (1.0 / params.leaf_m) as f32;
    let max_z = params.max_depth_m as f32;
    let (mut lo, mut hi) = ([i64::MAX; 3], [i64::MIN; 3]);
    for_each_point(depth, camera, labels, max_z, |p| {
        let i = leaf_index(p, inv);
        for k in 0..3 {
            lo[k] = lo[k].min(i[k]);
            hi[k] = hi[k].max(i[k]);
        }
    });
    if lo[0] > hi[0] {
        return Vec::new();
    }
    let dims = [0, 1, 2].map(|k| (hi[k] - lo[k] + 1) as usize);
    let mut counts = vec![0u32; dims[0] * dims[1] * dims[2]];
    for_each_point(depth, camera, labels, max_z, |p| {
        let i = leaf_index(p, inv);
        let flat =
            ((i[2] - lo[2]) as usize * dims[1] + (i[1] - lo[1]) as usize) * dims[0] + (i[0] - lo[0]) as usize;
        counts[flat] += 1;
    });
    let mut leaves: HashMap<[i64; 3], usize> = HashMap::new();
    for (flat, &n) in counts.iter().enumerate() {
        if n < params.min_points {
            continue;
        }
        let idx = [
            lo[0] + (flat % dims[0]) as i64,
            lo[1] + (flat / dims[0] % dims[1]) as i64,
            lo[2] + (flat / (dims[0] * dims[1])) as i64,
        ];
        let (min, max) = node_box(idx, 0, params.leaf_m);
        if fruits.iter().all(|s| box_distance(&min, &max, &s.center) >= s.radius_m + params.fruit_clearance_m)
        {
            leaves.insert(idx, n as usize);
        }
    }
    merge(leaves, params)
}

/// The box of octree node `idx` at `level` (leaves at 0), metres.
fn node_box(idx: [i64; 3], level: u32, leaf_m: f64) -> ([f64; 3], [f64; 3]) {
    let side = leaf_m * f64::from(1u32 << level);
    (idx.map(|i| i as f64 * side), idx.map(|i| (i + 1) as f64 * side))
}

/// Distance from `p` to the box, 0 inside.
fn box_distance(min: &[f64; 3], max: &[f64; 3], p: &Point3<f64>) -> f64 {
    (0..3).map(|k| (min[k] - p[k]).max(p[k] - max[k]).max(0.0).powi(2)).sum::<f64>().sqrt()
}

/// Bottom-up merging: a node whose eight children are all occupied (and themselves whole)
/// becomes one box.
fn merge(mut nodes: HashMap<[i64; 3], usize>, params: &OctreeParams) -> Vec<Obstacle> {
    let mut out = Vec::new();
    for level in 0..=params.max_merge_levels {
        let mut parents: HashMap<[i64; 3], (u8, usize)> = HashMap::new();
        for (idx, n) in &nodes {
            let p = parents.entry(idx.map(|i| i >> 1)).or_insert((0, 0));
            p.0 += 1;
            p.1 += n;
        }
        let mut next = HashMap::new();
        for (idx, n) in nodes {
            let parent = idx.map(|i| i >> 1);
            if level < params.max_merge_levels && parents.get(&parent).is_some_and(|p| p.0 == 8) {
                next.insert(parent, parents[&parent].1);
            } else {
                let (min, max) = node_box(idx, level, params.leaf_m);
                out.push(Obstacle { min, max, points: n, min_base: None, max_base: None });
            }
        }
        nodes = next;
        if nodes.is_empty() {
            break;
        }
    }
    // A stable order for responses and tests: nearest first, then by position.
    out.sort_by(|a, b| {
        a.min[2].total_cmp(&b.min[2]).then(a.min[1].total_cmp(&b.min[1])).then(a.min[0].total_cmp(&b.min[0]))
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> CameraIntrinsics {
        CameraIntrinsics { fx: 100.0, fy: 100.0, cx: 50.0, cy: 50.0, depth_scale: 0.001 }
    }

    /// A 100×100 frame: a wall of branch (class 1) at 1 m over the left half.
    fn frame() -> (DepthImage, Vec<u8>) {
        let mut z = vec![0f32; 100 * 100];
        let mut labels = vec![0u8; 100 * 100];
        for v in 0..100 {
            for u in 0..50 {
                z[v * 100 + u] = 1.02;
                labels[v * 100 + u] = 1;
            }
        }
        (DepthImage::from_metres(100, 100, z).expect("size"), labels)
    }

    #[test]
    fn dense_points_fill_leaves_and_siblings_merge() {
        let (depth, labels) = frame();
        let l = ObstacleLabels { labels: &labels, classes: &[1] };
        let boxes = obstacle_boxes(&depth, &camera(), &l, &[], &OctreeParams::default());
        // At 1.02 m a 5 cm leaf is ~5 px across: ~25 points a leaf, below the seed's 50.
        assert!(boxes.is_empty(), "{boxes:?}");
        let p = OctreeParams { min_points: 20, ..OctreeParams::default() };
        let boxes = obstacle_boxes(&depth, &camera(), &l, &[], &p);
        assert!(!boxes.is_empty());
        for b in &boxes {
            assert!((b.max[2] - b.min[2] - 0.05).abs() < 1e-9, "one layer deep: {b:?}");
            assert!(b.max[0] <= 0.0 + 1e-9 && b.min[2] <= 1.02 && b.max[2] >= 1.02);
        }
        let total: usize = boxes.iter().map(|b| b.points).sum();
        assert!(total > 0 && total <= 50 * 100);
    }

    #[test]
    fn a_solid_block_merges_into_one_box_and_a_fruit_clears_its_surroundings() {
        // Eight leaves of a 10 cm cube at (0.1..0.2)^3 filled with 60 points each.
        let mut nodes = HashMap::new();
        for i in 0..8i64 {
            nodes.insert([2 + (i & 1), 2 + ((i >> 1) & 1), 2 + ((i >> 2) & 1)], 60);
        }
        let boxes = merge(nodes, &OctreeParams::default());
        assert_eq!(boxes.len(), 1, "{boxes:?}");
        assert!((boxes[0].max[0] - boxes[0].min[0] - 0.1).abs() < 1e-12);
        assert_eq!(boxes[0].points, 480);

        let (depth, labels) = frame();
        let l = ObstacleLabels { labels: &labels, classes: &[1] };
        let p = OctreeParams { min_points: 20, ..OctreeParams::default() };
        let fruit = Sphere { center: Point3::new(-0.2, 0.0, 0.95), radius_m: 0.04 };
        let boxes = obstacle_boxes(&depth, &camera(), &l, &[fruit], &p);
        assert!(boxes.iter().all(|b| box_distance(&b.min, &b.max, &fruit.center) >= 0.14));
        let all = obstacle_boxes(&depth, &camera(), &l, &[], &p);
        assert!(boxes.len() < all.len());
    }

    #[test]
    fn base_boxes_hold_the_rotated_box() {
        let b = Obstacle { min: [0.0; 3], max: [0.1; 3], points: 1, min_base: None, max_base: None };
        let t = Isometry3::new(
            nalgebra::Vector3::new(1.0, 0.0, 0.0),
            nalgebra::Vector3::z() * std::f64::consts::FRAC_PI_4,
        );
        let b = b.with_base(&t);
        let (lo, hi) = (b.min_base.expect("base"), b.max_base.expect("base"));
        assert!((hi[0] - lo[0] - 0.1 * 2f64.sqrt()).abs() < 1e-9);
        assert!((lo[2] - 0.0).abs() < 1e-12 && (hi[2] - 0.1).abs() < 1e-12);
    }
}

//! The obstacle map (seed 004, "environments modelling"): an octree of branch and leaf
//! points, its occupied leaves as axis-aligned boxes.
//!
//! The seed's octree is binary and thresholded: the smallest voxel is 5 cm, a voxel is
//! occupied when it holds at least 50 points, and obstacles within 10 cm of a fruit are
//! removed so the path planner can reach it. Our octree is rooted at the camera origin with
//! leaves on the global grid `floor(x / leaf_m)`. The leaf counts come from two passes over
//! the pixels (`leaf_counts`): the obstacle points' depth range, which bounds their leaf
//! keys, then every point's flat index into a dense count array over that box, computed
//! branch-free a row at a time (exact floors without a libm call: it vectorises); a box too
//! large for a dense array counts into a flat hash map instead. Bottom-up,
//! eight occupied siblings merge into their parent (up to `max_merge_levels`), built from
//! the occupied leaves only, which is where an octree saves boxes over a voxel grid.
//! Clearance is tested at the leaves, before merging: a leaf goes when its box comes within
//! `fruit_clearance_m` of a fruit's surface (distance from the box to the centre below
//! `radius + clearance`; the seed says "10 cm around the fruits").

use nalgebra::{Isometry3, Point3};
use rustc_hash::FxHashMap;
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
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

/// `floor(t)` as an integer: exact for `|t| < 2³¹` (beyond, saturated; NaN gives 0), and a
/// truncating conversion and a compare rather than `f32::floor`, which is a libm call on
/// baseline x86-64 (no SSE4.1 rounding).
fn floor_i32(t: f32) -> i32 {
    let i = t as i32;
    i.saturating_sub(i32::from(i as f32 > t))
}

/// `floor(t)` in floating point, exact for `|t| < 2²²`: rounding to an integer by adding and
/// subtracting `1.5 · 2²³`, then one down where that rounded up. Only adds, compares and
/// selects, so a loop of it vectorises (SSE2 has no rounding instruction).
fn floor_small(t: f32) -> f32 {
    const ROUND: f32 = 12_582_912.0;
    let r = (t + ROUND) - ROUND;
    if r > t { r - 1.0 } else { r }
}

/// The integer value of `f`, an integer-valued float in `[0, 2²³)`, by its mantissa bits
/// (branch-free, unlike a saturating `as` conversion).
fn small_to_u32(f: f32) -> u32 {
    const TWO23: f32 = 8_388_608.0;
    (f + TWO23).to_bits().wrapping_sub(TWO23.to_bits())
}

/// Leaf keys of this magnitude or less take the dense path of [`leaf_counts`].
const DENSE_KEY_LIMIT: f32 = 1_048_576.0;

/// Obstacle pixels of one image row: their depth, `0` where the pixel is no obstacle or its
/// depth is invalid or beyond `max_depth_m`.
fn obstacle_row(z: &[f32], labels: &[u8], is_obstacle: &[bool; 256], max_depth_m: f32, out: &mut [f32]) {
    for ((o, &z), &l) in out.iter_mut().zip(z).zip(labels) {
        *o = if is_obstacle[usize::from(l)] && z > 0.0 && z <= max_depth_m { z } else { 0.0 };
    }
}

/// The pixels of an image with their per-column and per-row ray factors.
struct Rays<'a> {
    depth: &'a DepthImage,
    labels: &'a ObstacleLabels<'a>,
    is_obstacle: [bool; 256],
    max_depth_m: f32,
    /// Per column, `(u − cx) / fx`; per row, `(v − cy) / fy`.
    rx: Vec<f32>,
    ry: Vec<f32>,
}

impl<'a> Rays<'a> {
    fn new(
        depth: &'a DepthImage,
        camera: &CameraIntrinsics,
        labels: &'a ObstacleLabels<'a>,
        max_depth_m: f32,
    ) -> Self {
        let mut is_obstacle = [false; 256];
        for c in labels.classes {
            is_obstacle[usize::from(*c)] = true;
        }
        let (fx, fy, cx, cy) = (camera.fx as f32, camera.fy as f32, camera.cx as f32, camera.cy as f32);
        let rx = (0..depth.width()).map(|u| (u as f32 - cx) / fx).collect();
        let ry = (0..depth.height()).map(|v| (v as f32 - cy) / fy).collect();
        Self { depth, labels, is_obstacle, max_depth_m, rx, ry }
    }

    /// Calls `f(v, row)` with every row's obstacle depths ([`obstacle_row`]).
    fn rows(&self, mut f: impl FnMut(usize, &[f32])) {
        let w = self.depth.width();
        let mut buf = vec![0f32; w];
        for (v, (z, l)) in
            self.depth.as_slice().chunks_exact(w).zip(self.labels.labels.chunks_exact(w)).enumerate()
        {
            obstacle_row(z, l, &self.is_obstacle, self.max_depth_m, &mut buf);
            f(v, &buf);
        }
    }
}

/// The smallest positive and the largest depth of a row of [`obstacle_row`] (`∞, 0` when none).
/// Compares and selects rather than `f32::min`/`max` (whose NaN rules keep the loop scalar).
fn depth_range(row: &[f32]) -> (f32, f32) {
    // Non-negative floats order as their bits: an integer min/max reduction vectorises, a
    // floating-point one (without fast-math) does not. No obstacle (`+0.0`) is bits 0.
    let (lo, hi) = row.iter().fold((u32::MAX, 0u32), |(lo, hi), z| {
        let b = z.to_bits();
        (lo.min(b.wrapping_sub(1)), hi.max(b))
    });
    let lo = if lo == u32::MAX { f32::INFINITY } else { f32::from_bits(lo + 1) };
    (lo, f32::from_bits(hi))
}

/// The leaf keys' box of the dense path of [`leaf_counts`]: lower keys, x and y sizes.
struct DenseBox {
    lo: [f32; 3],
    dx: f32,
    dy: f32,
    inv_leaf: f32,
}

/// Every pixel's flat index into the dense box, `u32::MAX` where it is no obstacle: the keys
/// `floor(rx·z / leaf)`, `floor(ry·z / leaf)`, `floor(z / leaf)` by [`floor_small`], branch-free.
fn flat_indices(row: &[f32], rx: &[f32], ry: f32, b: &DenseBox, out: &mut [u32]) {
    let inv = b.inv_leaf;
    for ((f, &z), &rx) in out.iter_mut().zip(row).zip(rx) {
        let k = [floor_small(rx * z * inv), floor_small(ry * z * inv), floor_small(z * inv)];
        let i = ((k[2] - b.lo[2]) * b.dy + (k[1] - b.lo[1])) * b.dx + (k[0] - b.lo[0]);
        // All ones where there is no obstacle (a mask, so the loop stays branch-free).
        *f = small_to_u32(i) | u32::from(z <= 0.0).wrapping_neg();
    }
}

/// Points per leaf of every obstacle pixel with valid depth, the leaves holding at least
/// `min_points`. Two passes over the pixels: the depth range of the obstacle points bounds
/// their leaf keys (`x = rx · z` is monotonic in `rx` and in `z`, so the corners of the
/// image and of the depth range give the extremes), then every point's flat index into a
/// dense count array over that box, computed branch-free row by row (it vectorises) and
/// counted. When the box is larger than `max_cells` (absurd intrinsics or depth limits) the
/// counts go to a hash map instead ([`leaf_counts_sparse`]); both give the same counts.
fn leaf_counts(rays: &Rays<'_>, inv_leaf: f32, min_points: u32, max_cells: usize) -> Vec<([i32; 3], u32)> {
    let (mut z_lo, mut z_hi) = (f32::INFINITY, 0f32);
    rays.rows(|_, row| {
        let (lo, hi) = depth_range(row);
        z_lo = z_lo.min(lo);
        z_hi = z_hi.max(hi);
    });
    if z_lo > z_hi {
        return Vec::new();
    }
    let (Some(&rx0), Some(&rx1), Some(&ry0), Some(&ry1)) =
        (rays.rx.first(), rays.rx.last(), rays.ry.first(), rays.ry.last())
    else {
        return Vec::new();
    };
    let key_range = |r0: f32, r1: f32| {
        let t = [r0 * z_lo * inv_leaf, r0 * z_hi * inv_leaf, r1 * z_lo * inv_leaf, r1 * z_hi * inv_leaf];
        (t.iter().copied().fold(f32::INFINITY, f32::min), t.iter().copied().fold(f32::NEG_INFINITY, f32::max))
    };
    let (x, y, z) = (key_range(rx0, rx1), key_range(ry0, ry1), (z_lo * inv_leaf, z_hi * inv_leaf));
    let lo = [x.0, y.0, z.0].map(floor_small);
    let hi = [x.1, y.1, z.1].map(floor_small);
    let small = [x.0, x.1, y.0, y.1, z.0, z.1].iter().all(|t| t.abs() <= DENSE_KEY_LIMIT);
    // Only a small box is dense: with absurd intrinsics the keys are huge (even infinite),
    // and `as usize` of such a width saturates.
    if !small {
        return leaf_counts_sparse(rays, inv_leaf, min_points);
    }
    let dims = [0, 1, 2].map(|k| (hi[k] - lo[k]).max(0.0) as usize + 1);
    let cells = dims.iter().try_fold(1usize, |a, d| a.checked_mul(*d)).filter(|c| *c <= max_cells);
    let Some(cells) = cells else {
        return leaf_counts_sparse(rays, inv_leaf, min_points);
    };
    let mut counts = vec![0u32; cells];
    let mut flat = vec![0u32; rays.rx.len()];
    let grid = DenseBox { lo, dx: dims[0] as f32, dy: dims[1] as f32, inv_leaf };
    rays.rows(|v, row| {
        flat_indices(row, &rays.rx, rays.ry[v], &grid, &mut flat);
        // Pixels that are no obstacle have an index past the end.
        for &i in &flat {
            if let Some(c) = counts.get_mut(i as usize) {
                *c += 1;
            }
        }
    });
    let (nx, ny) = (dims[0], dims[1]);
    counts
        .iter()
        .enumerate()
        .filter(|(_, n)| **n >= min_points)
        .map(|(i, n)| {
            let idx = [i % nx, i / nx % ny, i / (nx * ny)];
            ([0, 1, 2].map(|k| lo[k] as i32 + idx[k] as i32), *n)
        })
        .collect()
}

/// [`leaf_counts`] through a hash map (Fx hash): one pass, runs of consecutive pixels in one
/// leaf counted before they touch the map.
fn leaf_counts_sparse(rays: &Rays<'_>, inv_leaf: f32, min_points: u32) -> Vec<([i32; 3], u32)> {
    let mut counts: FxHashMap<[i32; 3], u32> = FxHashMap::default();
    let (mut run_key, mut run) = ([0i32; 3], 0u32);
    rays.rows(|v, row| {
        let ry = rays.ry[v];
        for (&z, &rx) in row.iter().zip(&rays.rx) {
            if z <= 0.0 {
                continue;
            }
            let key = [rx * z, ry * z, z].map(|c| floor_i32(c * inv_leaf));
            if key != run_key {
                if run > 0 {
                    *counts.entry(run_key).or_default() += run;
                }
                (run_key, run) = (key, 0);
            }
            run += 1;
        }
    });
    if run > 0 {
        *counts.entry(run_key).or_default() += run;
    }
    counts.into_iter().filter(|(_, n)| *n >= min_points).collect()
}

/// The most cells of the dense count array of [`leaf_counts`] (16 MiB of counts).
const MAX_DENSE_CELLS: usize = 1 << 22;

/// The obstacle boxes of a frame (module doc). `labels` must be the depth image's size
/// (else no obstacles).
pub fn obstacle_boxes(
    depth: &DepthImage,
    camera: &CameraIntrinsics,
    labels: &ObstacleLabels<'_>,
    fruits: &[Sphere],
    params: &OctreeParams,
) -> Vec<Obstacle> {
    obstacle_boxes_with(depth, camera, labels, fruits, params, MAX_DENSE_CELLS)
}

fn obstacle_boxes_with(
    depth: &DepthImage,
    camera: &CameraIntrinsics,
    labels: &ObstacleLabels<'_>,
    fruits: &[Sphere],
    params: &OctreeParams,
    max_cells: usize,
) -> Vec<Obstacle> {
    if labels.labels.len() != depth.width() * depth.height() || params.leaf_m <= 0.0 || depth.width() == 0 {
        return Vec::new();
    }
    let rays = Rays::new(depth, camera, labels, params.max_depth_m as f32);
    let counts = leaf_counts(&rays, (1.0 / params.leaf_m) as f32, params.min_points, max_cells);
    let mut leaves: FxHashMap<[i64; 3], usize> = FxHashMap::default();
    for (key, n) in counts {
        let idx = key.map(i64::from);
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
fn merge(mut nodes: FxHashMap<[i64; 3], usize>, params: &OctreeParams) -> Vec<Obstacle> {
    let mut out = Vec::new();
    for level in 0..=params.max_merge_levels {
        let mut parents: FxHashMap<[i64; 3], (u8, usize)> = FxHashMap::default();
        for (idx, n) in &nodes {
            let p = parents.entry(idx.map(|i| i >> 1)).or_insert((0, 0));
            p.0 += 1;
            p.1 += n;
        }
        let mut next = FxHashMap::default();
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
    use std::collections::{HashMap, HashSet};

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
        let mut nodes = FxHashMap::default();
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
    fn the_integer_floor_is_floor() {
        let mut values = vec![0.0f32, -0.0, 1.0, -1.0, 0.5, -0.5, 2.999_999_8, -2.999_999_8, 1e9, -1e9];
        values.extend((-2000..2000).map(|i| i as f32 * 0.013_7));
        values.extend((-200..200).map(|i| i as f32 * 0.05 * 20.0));
        for t in values {
            assert_eq!(floor_i32(t), t.floor() as i32, "{t}");
            if t.abs() < 4_194_304.0 {
                assert_eq!(floor_small(t), t.floor(), "{t}");
                if t >= 0.0 {
                    assert_eq!(small_to_u32(t.floor()), t.floor() as u32, "{t}");
                }
            }
        }
        assert_eq!(floor_i32(f32::NAN), 0);
        assert_eq!(floor_i32(f32::NEG_INFINITY), i32::MIN);
        assert_eq!(floor_i32(f32::INFINITY), i32::MAX);
    }

    /// The seed's rule written plainly: every pixel's point and leaf (`f32::floor`), a count
    /// per leaf, the occupied leaves clear of the fruit, then, top-down, a node of level `l`
    /// is whole when its eight children of level `l − 1` are; a box is every whole node not
    /// inside a whole node of the level above.
    fn reference(
        depth: &DepthImage,
        camera: &CameraIntrinsics,
        labels: &ObstacleLabels<'_>,
        fruits: &[Sphere],
        p: &OctreeParams,
    ) -> Vec<Obstacle> {
        let (fx, fy, cx, cy) = (camera.fx as f32, camera.fy as f32, camera.cx as f32, camera.cy as f32);
        let inv = (1.0 / p.leaf_m) as f32;
        let mut count: HashMap<[i64; 3], usize> = HashMap::new();
        for v in 0..depth.height() {
            for u in 0..depth.width() {
                let z = depth.as_slice()[v * depth.width() + u];
                let l = labels.labels[v * depth.width() + u];
                if labels.classes.contains(&l) && z > 0.0 && z <= p.max_depth_m as f32 {
                    let q = [(u as f32 - cx) / fx * z, (v as f32 - cy) / fy * z, z];
                    *count.entry(q.map(|c| (c * inv).floor() as i64)).or_default() += 1;
                }
            }
        }
        count.retain(|k, n| {
            let (lo, hi) = node_box(*k, 0, p.leaf_m);
            *n >= p.min_points as usize
                && fruits
                    .iter()
                    .all(|s| box_distance(&lo, &hi, &s.center) >= s.radius_m + p.fruit_clearance_m)
        });
        let mut whole: Vec<HashSet<[i64; 3]>> = vec![count.keys().copied().collect()];
        for level in 1..=p.max_merge_levels as usize {
            let below = &whole[level - 1];
            let parents: HashSet<[i64; 3]> = below.iter().map(|k| k.map(|i| i.div_euclid(2))).collect();
            let children = |q: [i64; 3]| (0..8).map(move |c| [0, 1, 2].map(|a| 2 * q[a] + ((c >> a) & 1)));
            let full = parents.into_iter().filter(|q| children(*q).all(|k| below.contains(&k))).collect();
            whole.push(full);
        }
        let mut out = Vec::new();
        for (level, nodes) in whole.iter().enumerate() {
            for k in nodes {
                if whole.get(level + 1).is_some_and(|up| up.contains(&k.map(|i| i.div_euclid(2)))) {
                    continue;
                }
                let side = 1i64 << level;
                let points = count
                    .iter()
                    .filter(|(c, _)| (0..3).all(|a| c[a].div_euclid(side) == k[a]))
                    .map(|(_, n)| *n)
                    .sum();
                let (min, max) = node_box(*k, level as u32, p.leaf_m);
                out.push(Obstacle { min, max, points, min_base: None, max_base: None });
            }
        }
        out.sort_by(|a, b| {
            a.min[2]
                .total_cmp(&b.min[2])
                .then(a.min[1].total_cmp(&b.min[1]))
                .then(a.min[0].total_cmp(&b.min[0]))
        });
        out
    }

    #[test]
    fn the_octree_is_the_plain_reference_on_random_clouds() {
        use rand::{RngExt, SeedableRng};
        let camera = CameraIntrinsics { fx: 150.0, fy: 140.0, cx: 79.5, cy: 61.0, depth_scale: 0.001 };
        let (w, h) = (160, 120);
        let mut merged = 0;
        for seed in 0..12u64 {
            let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
            // Tilted planes, steps and exact leaf boundaries (depth a multiple of 5 cm), holes,
            // points beyond the depth limit, three classes of which two are obstacles.
            let (a, b, c) = (
                rng.random_range(0.2..2.5f32),
                rng.random_range(-0.01..0.01f32),
                rng.random_range(-0.01..0.01f32),
            );
            let z: Vec<f32> = (0..w * h)
                .map(|i| {
                    let (u, v) = ((i % w) as f32, (i / w) as f32);
                    match rng.random_range(0..20) {
                        0 => 0.0,
                        1 => 3.5,
                        2 => 0.05 * rng.random_range(4..40) as f32,
                        3..=5 => (a + b * u + c * v + rng.random_range(-0.3..0.3f32)).max(0.1),
                        _ => (a + b * u + c * v).max(0.1),
                    }
                })
                .collect();
            let labels: Vec<u8> = (0..w * h).map(|_| rng.random_range(0..3)).collect();
            let depth = DepthImage::from_metres(w, h, z).expect("size");
            let l = ObstacleLabels { labels: &labels, classes: &[1, 2] };
            let fruit = Sphere {
                center: Point3::new(rng.random_range(-0.3..0.3), rng.random_range(-0.3..0.3), f64::from(a)),
                radius_m: 0.04,
            };
            let fruits = if seed % 3 == 0 { vec![] } else { vec![fruit] };
            for min_points in [3, 10, 50] {
                let p = OctreeParams { min_points, ..OctreeParams::default() };
                let got = obstacle_boxes(&depth, &camera, &l, &fruits, &p);
                let want = reference(&depth, &camera, &l, &fruits, &p);
                assert_eq!(got, want, "seed {seed}, min_points {min_points}");
                // The hash-map path (a dense box larger than allowed) gives the same boxes.
                let sparse = obstacle_boxes_with(&depth, &camera, &l, &fruits, &p, 1);
                assert_eq!(sparse, want, "sparse, seed {seed}, min_points {min_points}");
                merged += got.iter().filter(|b| b.max[0] - b.min[0] > 0.06).count();
            }
        }
        assert!(merged > 0, "some of the random clouds merge leaves");
    }

    #[test]
    fn absurd_intrinsics_take_the_hash_map_and_do_not_panic() {
        let (depth, labels) = frame();
        let l = ObstacleLabels { labels: &labels, classes: &[1] };
        let p = OctreeParams { min_points: 1, ..OctreeParams::default() };
        // Leaf keys of ~10⁷: beyond the dense path, within the integer keys.
        let tiny = CameraIntrinsics { fx: 1e-4, fy: 1e-4, ..camera() };
        let boxes = obstacle_boxes(&depth, &tiny, &l, &[], &p);
        assert!(boxes.len() > 100);
        assert_eq!(boxes, reference(&depth, &tiny, &l, &[], &p));
        // Beyond the integer keys: saturated, no panic.
        let absurd = CameraIntrinsics { fx: 1e-30, fy: 1e-30, ..camera() };
        let boxes = obstacle_boxes(&depth, &absurd, &l, &[], &p);
        assert!(boxes.iter().map(|b| b.points).sum::<usize>() <= 50 * 100);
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

//! The layers above a bunch, their energy (seed 000 eq. 1, SPEC P4) and the cut point.
//!
//! From the bunch's top slab, the dense voxels of any colour connected to it (26-adjacency,
//! level or upwards) inside a column over the bunch are gathered by one flood fill: the peduncle and what
//! touches it, not a leaf that merely hangs in the column. Layer `l` is dense index
//! `y = start + l`, `start` being the layer that holds the top of the bunch's highest
//! sparse voxel. Then, in one pass over the gathered voxels,
//!
//! `E(l) = n(V(l)) + (λ / n(V(l))) Σ_{v∈V(l)} ‖v − e‖₁ + γ · min_{v∈V(l), w∈V(l+1), v adj w} (1 − ŷ·(w − v)/‖w − v‖)`
//!
//! with `e` the end effector (camera frame, so `‖·‖₁` is the seed's L1 distance to it) and
//! the last term `∞` where no voxel of `l` touches one of `l + 1` (so the top layer never
//! wins). `w − v` is taken between voxel positions, as the seed's Fig. 9 draws it: `0` for
//! the voxel straight above, `1 − 1/√2` for an edge neighbour, `1 − 1/√3` for a corner.
//! The layers are searched from the top down and the first strict minimum wins; the cut
//! point is the centroid of that layer's points, and the peduncle direction a robust line
//! through the voxels of the layers around it ([`crate::fusion::line::fit_line_robust`]).

use nalgebra::{Point3, Vector3};

use super::CloudParams;
use super::frame::LayerFrame;
use super::region::Region;
use super::voxel::{NEIGHBOURS_26, VoxelIndex, Voxels};
use crate::fusion::line::{LineFitParams, fit_line_robust};

/// The direction term for the voxel above at `dx² + dz²` = 0, 1, 2.
const UP_COST: [f64; 3] = [
    0.0,
    1.0 - std::f64::consts::FRAC_1_SQRT_2,
    1.0 - 0.577_350_269_189_625_8, // 1/√3
];

/// Where a bunch is cut.
#[derive(Debug, Clone, PartialEq)]
pub struct LayerCut {
    /// The cut point: centroid of the chosen layer's points, camera frame, metres.
    pub position: Point3<f64>,
    /// Unit peduncle direction (upwards), camera frame.
    pub direction: Vector3<f64>,
    /// True when `direction` is a line fit; false when it fell back to "up".
    pub direction_fitted: bool,
    /// One-sigma uncertainty of a fitted direction, degrees.
    pub direction_std_deg: Option<f64>,
    /// The chosen layer, counted from the first layer above the bunch (0).
    pub layer: usize,
    /// Layers searched.
    pub layers_searched: usize,
    /// Dense voxels in the chosen layer.
    pub layer_voxels: usize,
    /// `E` of the chosen layer.
    pub energy: f64,
    /// The lowest `E` of the other layers, when one is finite.
    pub runner_up_energy: Option<f64>,
}

/// Why a bunch has no cut point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum NoCut {
    /// Nothing above the bunch is connected to it.
    #[error("no voxels above the bunch are connected to it: no peduncle seen")]
    NothingAbove,
    /// Every layer is disconnected from the one above (all energies infinite).
    #[error("no layer above the bunch touches the layer above it: no peduncle to cut")]
    NoConnectedLayer,
}

#[derive(Debug, Clone, Copy)]
struct LayerStats {
    voxels: u32,
    points: u32,
    sum_l1_m: f64,
    sum_m: [f64; 3],
    up_cost: f64,
}

impl Default for LayerStats {
    fn default() -> Self {
        Self { voxels: 0, points: 0, sum_l1_m: 0.0, sum_m: [0.0; 3], up_cost: f64::INFINITY }
    }
}

/// Buffers reused across the bunches of a frame (no allocation per voxel or per bunch).
#[derive(Debug, Default)]
pub struct Scratch {
    stamp: Vec<u32>,
    stack: Vec<u32>,
    gathered: Vec<u32>,
    layers: Vec<LayerStats>,
    around: Vec<(i32, Point3<f64>)>,
    line_points: Vec<Point3<f64>>,
}

/// What the layer search needs of a frame.
pub struct Context<'a> {
    /// Both grids.
    pub voxels: &'a Voxels,
    /// Camera ↔ layer frame.
    pub frame: &'a LayerFrame,
    /// The options.
    pub params: &'a CloudParams,
    /// End effector, camera frame, metres.
    pub end_effector: Point3<f64>,
}

/// Dense-index bounds of the search column of a bunch, inclusive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Column {
    /// Smallest x, y, z.
    pub lo: VoxelIndex,
    /// Largest x, y, z.
    pub hi: VoxelIndex,
    /// Layer 0: the layer holding the top of the bunch.
    pub start: i32,
}

impl Column {
    /// The column over `region` (sparse indices) in dense indices.
    pub fn over(region: &Region, params: &CloudParams) -> Self {
        let (s, d) = (params.sparse_voxel_m, params.dense_voxel_m);
        let m = params.column_margin_m;
        let idx = |metres: f64| (metres / d).floor() as i32;
        let start = idx((f64::from(region.max.y) + 1.0) * s);
        let slab = (s / d).ceil() as i32 + 1;
        Self {
            lo: VoxelIndex {
                x: idx(f64::from(region.min.x) * s - m),
                y: start - slab,
                z: idx(f64::from(region.min.z) * s - m),
            },
            hi: VoxelIndex {
                x: idx((f64::from(region.max.x) + 1.0) * s + m),
                y: start + (params.search_height_m / d).floor() as i32,
                z: idx((f64::from(region.max.z) + 1.0) * s + m),
            },
            start,
        }
    }

    /// True when `i` is inside.
    pub fn contains(&self, i: VoxelIndex) -> bool {
        (self.lo.x..=self.hi.x).contains(&i.x)
            && (self.lo.y..=self.hi.y).contains(&i.y)
            && (self.lo.z..=self.hi.z).contains(&i.z)
    }
}

/// The cut of one bunch from its `seeds` (dense slots of its top slab); `id` must differ
/// between the bunches of a frame.
pub fn cut_bunch(
    ctx: &Context<'_>,
    column: &Column,
    seeds: &[u32],
    id: u32,
    scratch: &mut Scratch,
) -> Result<LayerCut, NoCut> {
    gather(ctx, column, seeds, id, scratch);
    layer_stats(ctx, column, id, scratch);
    let (best, energy, runner_up) = choose_layer(ctx.params, &scratch.layers).ok_or_else(|| {
        if scratch.layers.iter().all(|l| l.voxels == 0) {
            NoCut::NothingAbove
        } else {
            NoCut::NoConnectedLayer
        }
    })?;
    let stats = scratch.layers[best];
    let n = f64::from(stats.points);
    let centroid_layer = [stats.sum_m[0] / n, stats.sum_m[1] / n, stats.sum_m[2] / n];
    let position = ctx.frame.point_to_camera(centroid_layer);
    // The window of layers around the cut, moved up where it would reach into the bunch.
    let k = ctx.params.direction_layers as i32;
    let window_mid = (column.start + best as i32).max(column.start + k);
    let fit = direction_near(ctx, window_mid, centroid_layer, id, scratch);
    let up = ctx.frame.up_in_camera();
    let (direction, direction_fitted, direction_std_deg) = match fit {
        Some((d, std)) => (if d.dot(&up) < 0.0 { -d } else { d }, true, Some(std)),
        None => (up, false, None),
    };
    Ok(LayerCut {
        position,
        direction,
        direction_fitted,
        direction_std_deg,
        layer: best,
        layers_searched: scratch.layers.len(),
        layer_voxels: stats.voxels as usize,
        energy,
        runner_up_energy: runner_up,
    })
}

/// Flood fill from `seeds` through dense voxels inside `column`; fills `scratch.gathered`.
fn gather(ctx: &Context<'_>, column: &Column, seeds: &[u32], id: u32, scratch: &mut Scratch) {
    let dense = &ctx.voxels.dense;
    scratch.stamp.resize(dense.len(), u32::MAX);
    scratch.gathered.clear();
    scratch.stack.clear();
    for &s in seeds {
        if scratch.stamp[s as usize] != id && column.contains(dense.voxel(s).index) {
            scratch.stamp[s as usize] = id;
            scratch.stack.push(s);
        }
    }
    while let Some(s) = scratch.stack.pop() {
        scratch.gathered.push(s);
        let index = dense.voxel(s).index;
        // Level or upwards only: the fill climbs out of the bunch and does not follow a
        // leaf or the main stem back down past it.
        for (dx, dy, dz) in NEIGHBOURS_26.into_iter().filter(|o| o.1 >= 0) {
            let n_index = index.offset(dx, dy, dz);
            if let Some(n) = dense.find(n_index)
                && scratch.stamp[n as usize] != id
                && column.contains(n_index)
            {
                scratch.stamp[n as usize] = id;
                scratch.stack.push(n);
            }
        }
    }
}

/// Per-layer sums of the gathered voxels at or above layer 0, in one pass.
fn layer_stats(ctx: &Context<'_>, column: &Column, id: u32, scratch: &mut Scratch) {
    let dense = &ctx.voxels.dense;
    let layer_count = (column.hi.y - column.start + 1).max(0) as usize;
    scratch.layers.clear();
    scratch.layers.resize(layer_count, LayerStats::default());
    let e = ctx.end_effector;
    for &s in &scratch.gathered {
        let v = dense.voxel(s);
        if v.index.y < column.start {
            continue;
        }
        let l = (v.index.y - column.start) as usize;
        let c = ctx.frame.point_to_camera(v.centroid_m());
        let mut up_cost = f64::INFINITY;
        for dx in -1..=1i32 {
            for dz in -1..=1i32 {
                if let Some(w) = dense.find(v.index.offset(dx, 1, dz))
                    && scratch.stamp[w as usize] == id
                {
                    up_cost = up_cost.min(UP_COST[(dx * dx + dz * dz) as usize]);
                }
            }
        }
        let stats = &mut scratch.layers[l];
        stats.voxels += 1;
        stats.points += v.count;
        stats.sum_l1_m += (c.x - e.x).abs() + (c.y - e.y).abs() + (c.z - e.z).abs();
        for (acc, s) in stats.sum_m.iter_mut().zip(v.sum_m()) {
            *acc += s;
        }
        stats.up_cost = stats.up_cost.min(up_cost);
    }
}

/// `E(l)` of one layer (`∞` for an empty or unconnected one).
fn energy(params: &CloudParams, l: &LayerStats) -> f64 {
    if l.voxels == 0 || !l.up_cost.is_finite() {
        return f64::INFINITY;
    }
    let n = f64::from(l.voxels);
    n + params.lambda_per_m / n * l.sum_l1_m + params.gamma * l.up_cost
}

/// The minimum-energy layer searched from the top, its energy and the runner-up's.
fn choose_layer(params: &CloudParams, layers: &[LayerStats]) -> Option<(usize, f64, Option<f64>)> {
    let mut best: Option<(usize, f64)> = None;
    let mut runner_up = f64::INFINITY;
    for (l, stats) in layers.iter().enumerate().rev() {
        let e = energy(params, stats);
        if !e.is_finite() {
            continue;
        }
        match best {
            Some((_, b)) if e >= b => runner_up = runner_up.min(e),
            Some((_, b)) => {
                runner_up = runner_up.min(b);
                best = Some((l, e));
            }
            None => best = Some((l, e)),
        }
    }
    best.map(|(l, e)| (l, e, runner_up.is_finite().then_some(runner_up)))
}

/// A robust line through the gathered voxels within `direction_layers` of layer `y` and
/// `direction_radius_m` (horizontally) of `centre`: unit direction and its sigma, degrees.
fn direction_near(
    ctx: &Context<'_>,
    y: i32,
    centre: [f64; 3],
    id: u32,
    scratch: &mut Scratch,
) -> Option<(Vector3<f64>, f64)> {
    let dense = &ctx.voxels.dense;
    let k = ctx.params.direction_layers as i32;
    let r2 = ctx.params.direction_radius_m.powi(2);
    scratch.around.clear();
    for &s in &scratch.gathered {
        let v = dense.voxel(s);
        if (v.index.y - y).abs() > k || scratch.stamp[s as usize] != id {
            continue;
        }
        let c = v.centroid_m();
        if (c[0] - centre[0]).powi(2) + (c[2] - centre[2]).powi(2) <= r2 {
            scratch.around.push((v.index.y, ctx.frame.point_to_camera(c)));
        }
    }
    // Bottom to top, so the fit's direction runs upwards along the input order.
    scratch.around.sort_by_key(|(y, _)| *y);
    scratch.line_points.clear();
    scratch.line_points.extend(scratch.around.iter().map(|(_, p)| *p));
    let params = LineFitParams {
        inlier_threshold_m: Some(ctx.params.dense_voxel_m),
        min_inliers: 4,
        ..LineFitParams::default()
    };
    let fit = fit_line_robust(&scratch.line_points, &params)?;
    // Fewer than three layers spanned is a blob, not a line.
    (fit.extent_m >= 2.0 * ctx.params.dense_voxel_m).then_some((fit.direction, fit.angular_std_deg))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layer(voxels: u32, sum_l1_m: f64, up_cost: f64) -> LayerStats {
        LayerStats { voxels, points: voxels, sum_l1_m, sum_m: [0.0; 3], up_cost }
    }

    #[test]
    fn energy_is_size_plus_mean_distance_plus_direction() {
        let p = CloudParams { lambda_per_m: 10.0, gamma: 4.0, ..CloudParams::default() };
        // n = 4, mean L1 = 0.5 m, the voxel above is an edge neighbour.
        let e = energy(&p, &layer(4, 2.0, UP_COST[1]));
        assert!((e - (4.0 + 10.0 * 0.5 + 4.0 * (1.0 - 0.5f64.sqrt()))).abs() < 1e-12);
        assert_eq!(energy(&p, &layer(4, 2.0, f64::INFINITY)), f64::INFINITY);
        assert_eq!(energy(&p, &layer(0, 0.0, 0.0)), f64::INFINITY);
    }

    #[test]
    fn search_from_the_top_takes_the_upper_of_equal_minima_and_reports_runner_up() {
        let p = CloudParams { lambda_per_m: 0.0, gamma: 1.0, ..CloudParams::default() };
        let layers = [
            layer(9, 0.0, 0.0),
            layer(2, 0.0, 0.0),
            layer(5, 0.0, 0.0),
            layer(2, 0.0, 0.0),
            layer(1, 0.0, f64::INFINITY),
        ];
        let (best, e, runner_up) = choose_layer(&p, &layers).expect("a layer");
        assert_eq!((best, e, runner_up), (3, 2.0, Some(2.0)));
        assert!(choose_layer(&p, &[layer(1, 0.0, f64::INFINITY)]).is_none());
    }
}

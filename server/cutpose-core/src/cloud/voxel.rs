//! Hashed voxel grids with 26-adjacency, in the layer frame (`+y` up).
//!
//! A voxel is found by its packed integer index in a flat open-addressing hash map
//! (`std`'s SwissTable with the Fx hash, `rustc-hash`) that maps to a slot in one `Vec` of
//! [`Voxel`]s: building a grid is one pass over the points with no allocation per voxel,
//! and a neighbour is a hash probe, not a search.

use std::collections::HashMap;

use rustc_hash::FxBuildHasher;

use super::frame::LayerFrame;
use super::point::PointXyzRgb;

/// Largest |index| along an axis (21 bits per axis in the packed key): ±1,048,575 voxels,
/// ±4 km at 4 mm. Points beyond are dropped (counted in [`Voxels::dropped`]).
pub const MAX_INDEX: i32 = (1 << 20) - 1;

/// Integer coordinates of a voxel: `floor(p / size)` per axis of the layer frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct VoxelIndex {
    /// Along the layer frame's x.
    pub x: i32,
    /// Along up: the layer.
    pub y: i32,
    /// Along the layer frame's z.
    pub z: i32,
}

impl VoxelIndex {
    /// The index `(dx, dy, dz)` away.
    pub fn offset(self, dx: i32, dy: i32, dz: i32) -> Self {
        Self { x: self.x + dx, y: self.y + dy, z: self.z + dz }
    }

    fn key(self) -> u64 {
        const BIAS: i64 = 1 << 20;
        (((self.x as i64 + BIAS) as u64) << 42)
            | (((self.y as i64 + BIAS) as u64) << 21)
            | ((self.z as i64 + BIAS) as u64)
    }
}

/// The 26 offsets of a voxel's neighbours (faces, edges and corners).
pub const NEIGHBOURS_26: [(i32, i32, i32); 26] = {
    let mut out = [(0, 0, 0); 26];
    let mut n = 0;
    let mut i = 0;
    while i < 27 {
        let (dx, dy, dz) = (i / 9 - 1, (i / 3) % 3 - 1, i % 3 - 1);
        if dx != 0 || dy != 0 || dz != 0 {
            out[n] = (dx, dy, dz);
            n += 1;
        }
        i += 1;
    }
    out
};

/// The points of one voxel, summed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Voxel {
    /// Where it is.
    pub index: VoxelIndex,
    /// Points inside.
    pub count: u32,
    /// Sum of the points, layer frame, metres.
    sum_m: [f64; 3],
    /// Sum of the colours.
    sum_rgb: [u32; 3],
    /// Slot in the other grid of the first point that fell here (dense → sparse), or
    /// `u32::MAX` when there is none.
    pub parent: u32,
}

impl Voxel {
    /// Mean of the points, layer frame, metres.
    pub fn centroid_m(&self) -> [f64; 3] {
        let n = f64::from(self.count);
        [self.sum_m[0] / n, self.sum_m[1] / n, self.sum_m[2] / n]
    }

    /// Sum of the points, layer frame, metres.
    pub fn sum_m(&self) -> [f64; 3] {
        self.sum_m
    }

    /// Mean colour, each channel in `[0, 1]`.
    pub fn mean_rgb(&self) -> [f32; 3] {
        let n = self.count as f32 * 255.0;
        [self.sum_rgb[0] as f32 / n, self.sum_rgb[1] as f32 / n, self.sum_rgb[2] as f32 / n]
    }
}

/// One voxel grid.
#[derive(Debug, Clone)]
pub struct VoxelGrid {
    size_m: f64,
    inv_size: f32,
    slots: HashMap<u64, u32, FxBuildHasher>,
    voxels: Vec<Voxel>,
}

impl VoxelGrid {
    /// An empty grid of cubes of side `size_m`, with room for about `capacity` voxels.
    pub fn new(size_m: f64, capacity: usize) -> Self {
        Self {
            size_m,
            inv_size: (1.0 / size_m) as f32,
            slots: HashMap::with_capacity_and_hasher(capacity, FxBuildHasher),
            voxels: Vec::with_capacity(capacity),
        }
    }

    /// Side of a voxel, metres.
    pub fn size_m(&self) -> f64 {
        self.size_m
    }

    /// The index of the voxel holding `p_m` (layer frame), `None` outside the key range.
    pub fn index_of(&self, p_m: [f32; 3]) -> Option<VoxelIndex> {
        let f = |v: f32| {
            let i = (v * self.inv_size).floor();
            (i.abs() <= MAX_INDEX as f32).then_some(i as i32)
        };
        Some(VoxelIndex { x: f(p_m[0])?, y: f(p_m[1])?, z: f(p_m[2])? })
    }

    /// Adds a point (layer frame) to voxel `index`; returns its slot and whether it is new.
    fn add(&mut self, index: VoxelIndex, p_m: [f32; 3], rgb: [u8; 3]) -> (u32, bool) {
        let next = self.voxels.len() as u32;
        let slot = *self.slots.entry(index.key()).or_insert(next);
        let fresh = slot == next;
        if fresh {
            self.voxels.push(Voxel { index, count: 0, sum_m: [0.0; 3], sum_rgb: [0; 3], parent: u32::MAX });
        }
        let v = &mut self.voxels[slot as usize];
        v.count += 1;
        for k in 0..3 {
            v.sum_m[k] += f64::from(p_m[k]);
            v.sum_rgb[k] += u32::from(rgb[k]);
        }
        (slot, fresh)
    }

    /// The slot of voxel `index`, if it holds points.
    pub fn find(&self, index: VoxelIndex) -> Option<u32> {
        self.slots.get(&index.key()).copied()
    }

    /// The voxels, by slot.
    pub fn voxels(&self) -> &[Voxel] {
        &self.voxels
    }

    /// The voxel in `slot`.
    pub fn voxel(&self, slot: u32) -> &Voxel {
        &self.voxels[slot as usize]
    }

    /// Occupied voxels.
    pub fn len(&self) -> usize {
        self.voxels.len()
    }

    /// True when no point fell in the grid.
    pub fn is_empty(&self) -> bool {
        self.voxels.is_empty()
    }
}

/// The two grids of P4: sparse for classification and clustering, dense for the cut point.
#[derive(Debug, Clone)]
pub struct Voxels {
    /// Coarse grid (colour classification, region growing).
    pub sparse: VoxelGrid,
    /// Fine grid (layers, energy, cut point); each voxel's `parent` is a sparse slot.
    pub dense: VoxelGrid,
    /// Points dropped: not finite, or outside the key range.
    pub dropped: usize,
}

/// Both grids from `points` (camera frame) in one pass, each point turned into `frame`.
pub fn voxelise(points: &[PointXyzRgb], frame: &LayerFrame, sparse_m: f64, dense_m: f64) -> Voxels {
    // Typical clouds hold ~3 points per dense voxel and ~15 per sparse one; the maps grow
    // past these guesses when they must.
    let mut sparse = VoxelGrid::new(sparse_m, points.len() / 16 + 16);
    let mut dense = VoxelGrid::new(dense_m, points.len() / 3 + 16);
    let mut dropped = 0;
    for p in points {
        let q = frame.to_layer(p.xyz_m);
        let (Some(si), Some(di)) = (sparse.index_of(q), dense.index_of(q)) else {
            dropped += 1;
            continue;
        };
        let (s, _) = sparse.add(si, q, p.rgb);
        let (d, fresh) = dense.add(di, q, p.rgb);
        if fresh {
            dense.voxels[d as usize].parent = s;
        }
    }
    Voxels { sparse, dense, dropped }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn neighbour_offsets_are_the_26_distinct_non_zero_ones() {
        let mut seen = std::collections::HashSet::new();
        for o in NEIGHBOURS_26 {
            assert_ne!(o, (0, 0, 0));
            assert!(seen.insert(o));
            assert!([o.0, o.1, o.2].iter().all(|v| (-1..=1).contains(v)));
        }
        assert_eq!(seen.len(), 26);
    }

    #[test]
    fn points_share_a_voxel_by_floor_and_sums_give_centroid_and_colour() {
        let frame = LayerFrame::identity();
        let points = [
            PointXyzRgb::new([0.001, 0.002, 0.003], [255, 0, 0]),
            PointXyzRgb::new([0.003, 0.0035, 0.001], [255, 0, 0]),
            PointXyzRgb::new([-0.001, 0.002, 0.003], [0, 255, 0]),
            PointXyzRgb::new([f32::NAN, 0.0, 0.0], [0, 0, 0]),
        ];
        let v = voxelise(&points, &frame, 0.01, 0.004);
        assert_eq!(v.dropped, 1);
        assert_eq!(v.dense.len(), 2, "x = −1 mm is in the voxel left of 0");
        assert_eq!(v.sparse.len(), 2);
        let slot = v.dense.find(VoxelIndex { x: 0, y: 0, z: 0 }).expect("voxel at the origin");
        let vox = v.dense.voxel(slot);
        assert_eq!(vox.count, 2);
        let c = vox.centroid_m();
        assert!((c[0] - 0.002).abs() < 1e-9 && (c[1] - 0.00275).abs() < 1e-9 && (c[2] - 0.002).abs() < 1e-9);
        assert_eq!(vox.mean_rgb(), [1.0, 0.0, 0.0]);
        assert_eq!(v.sparse.voxel(vox.parent).index, VoxelIndex { x: 0, y: 0, z: 0 });
        let left = v.dense.find(VoxelIndex { x: -1, y: 0, z: 0 }).expect("left voxel");
        assert!(NEIGHBOURS_26.contains(&(-1, 0, 0)) && v.dense.voxel(left).count == 1);
    }

    #[test]
    fn keys_of_negative_and_extreme_indices_do_not_collide() {
        let a = VoxelIndex { x: -1, y: 0, z: 0 }.key();
        let b = VoxelIndex { x: 0, y: -1, z: 0 }.key();
        let c = VoxelIndex { x: MAX_INDEX, y: -MAX_INDEX, z: MAX_INDEX }.key();
        let d = VoxelIndex { x: -MAX_INDEX, y: MAX_INDEX, z: -MAX_INDEX }.key();
        assert!(a != b && c != d && a != c);
        let grid = VoxelGrid::new(0.004, 4);
        assert!(grid.index_of([1e9, 0.0, 0.0]).is_none());
    }
}

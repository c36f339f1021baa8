//! Hashed voxel grids with 26-adjacency, in the layer frame (`+y` up).
//!
//! A voxel is found by its packed integer index in a flat open-addressing hash table
//! (hashbrown's SwissTable, Fx hash from `rustc-hash`) that holds only the voxel's slot in
//! one `Vec` of [`Voxel`]s (4 bytes a bucket; the key is compared in the voxel itself, which
//! a hit updates next anyway). Building both grids is one pass over the points with no
//! allocation per voxel; a scan's next point is usually in a voxel touched a moment ago,
//! so a small direct-mapped cache of recent slots spares most probes of the large tables.
//! A neighbour is a hash probe, not a search.

use std::hash::BuildHasher;

use hashbrown::HashTable;
use hashbrown::hash_table::Entry;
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
    /// Slots into `voxels`, hashed by the voxel's packed index.
    slots: HashTable<u32>,
    voxels: Vec<Voxel>,
}

fn hash(index: VoxelIndex) -> u64 {
    FxBuildHasher.hash_one(index.key())
}

/// `floor(v · inv)` when it lies within ±[`MAX_INDEX`], else `None` (NaN included).
///
/// By hand rather than `f32::floor`: without SSE4.1 (the default x86-64 target) `floor` is a
/// call into libm, six per point in the hot loop. `floor(s) ∈ [−MAX, MAX]` exactly when
/// `−MAX ≤ s < MAX + 1`; there truncation is exact and is one too high for negative
/// non-integers.
#[inline]
fn floor_index(v: f32, inv: f32) -> Option<i32> {
    let s = v * inv;
    if !(s >= -(MAX_INDEX as f32) && s < (MAX_INDEX + 1) as f32) {
        return None;
    }
    let t = s as i32;
    Some(t - i32::from(t as f32 > s))
}

impl VoxelGrid {
    /// An empty grid of cubes of side `size_m`, with room for about `capacity` voxels.
    pub fn new(size_m: f64, capacity: usize) -> Self {
        Self::with_capacities(size_m, capacity, capacity)
    }

    fn with_capacities(size_m: f64, table: usize, voxels: usize) -> Self {
        Self {
            size_m,
            inv_size: (1.0 / size_m) as f32,
            slots: HashTable::with_capacity(table),
            voxels: Vec::with_capacity(voxels),
        }
    }

    /// Side of a voxel, metres.
    pub fn size_m(&self) -> f64 {
        self.size_m
    }

    /// The index of the voxel holding `p_m` (layer frame), `None` outside the key range.
    #[inline]
    pub fn index_of(&self, p_m: [f32; 3]) -> Option<VoxelIndex> {
        let inv = self.inv_size;
        Some(VoxelIndex {
            x: floor_index(p_m[0], inv)?,
            y: floor_index(p_m[1], inv)?,
            z: floor_index(p_m[2], inv)?,
        })
    }

    /// The slot of voxel `index`, a new empty one if it holds no point yet; whether it is new.
    fn slot_or_insert(&mut self, index: VoxelIndex) -> (u32, bool) {
        let voxels = &self.voxels;
        let entry = self.slots.entry(
            hash(index),
            |&s| voxels[s as usize].index == index,
            |&s| hash(voxels[s as usize].index),
        );
        match entry {
            Entry::Occupied(o) => (*o.get(), false),
            Entry::Vacant(v) => {
                let slot = self.voxels.len() as u32;
                v.insert(slot);
                self.voxels.push(Voxel {
                    index,
                    count: 0,
                    sum_m: [0.0; 3],
                    sum_rgb: [0; 3],
                    parent: u32::MAX,
                });
                (slot, true)
            }
        }
    }

    /// Adds a point (layer frame) to the voxel in `slot`.
    #[inline]
    fn add_to(&mut self, slot: u32, p_m: [f32; 3], rgb: [u8; 3]) {
        let v = &mut self.voxels[slot as usize];
        v.count += 1;
        for k in 0..3 {
            v.sum_m[k] += f64::from(p_m[k]);
            v.sum_rgb[k] += u32::from(rgb[k]);
        }
    }

    /// The slot of voxel `index`, if it holds points.
    pub fn find(&self, index: VoxelIndex) -> Option<u32> {
        self.slots.find(hash(index), |&s| self.voxels[s as usize].index == index).copied()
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

/// Slots of recently touched voxels, direct-mapped by packed key: a scan's next point is
/// usually in the voxel of the previous point or of the point one row up, and a hit here
/// (L1-resident) spares a probe of the grid's table (far larger than the caches at 10⁵–10⁶
/// points). A key never changes slot, so an entry is never stale; a miss only costs a probe.
struct RecentVoxels {
    keys: [u64; RECENT],
    slots: [u32; RECENT],
}

/// Entries of [`RecentVoxels`]: two scan rows of dense voxels at 1–2 Mpx.
const RECENT: usize = 1024;

impl RecentVoxels {
    fn new() -> Self {
        // No packed key has its top bit set.
        Self { keys: [u64::MAX; RECENT], slots: [0; RECENT] }
    }

    /// The slot of `index` in `grid` (a new voxel if it is not there yet); whether it is new.
    #[inline]
    fn slot(&mut self, grid: &mut VoxelGrid, index: VoxelIndex) -> (u32, bool) {
        let key = index.key();
        // Fibonacci hashing: the top bits of key × 2⁶⁴/φ.
        let e = (key.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> (64 - RECENT.trailing_zeros())) as usize;
        if self.keys[e] == key {
            return (self.slots[e], false);
        }
        let (slot, fresh) = grid.slot_or_insert(index);
        (self.keys[e], self.slots[e]) = (key, slot);
        (slot, fresh)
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
///
/// Slots are numbered in the order voxels first receive a point, and each voxel sums its
/// points in point order: the grids do not depend on how the pass finds its voxels.
pub fn voxelise(points: &[PointXyzRgb], frame: &LayerFrame, sparse_m: f64, dense_m: f64) -> Voxels {
    // A grid has at most one voxel per point. The voxel `Vec`s reserve that much, up to 2²²
    // voxels (address space, 235 MB; only the pages written are touched), so they do not move
    // below 4M points. The tables do too, up to 2¹⁶ sparse and 2¹⁸ dense voxels, so a cloud
    // of up to 65k points never rehashes; past that a scan is denser than the voxels (dense
    // voxels grow slower than points: 0.9 of them at 55k points, 0.4 at 1M in `cloud_bench`),
    // and a table far larger than its voxels would spread their probes over memory the
    // caches do not hold. A full table doubles, rereading each slot's key in its voxel.
    let reserve = points.len().min(1 << 22);
    let mut sparse = VoxelGrid::with_capacities(sparse_m, points.len().min(1 << 16) + 16, reserve);
    let mut dense = VoxelGrid::with_capacities(dense_m, points.len().min(1 << 18) + 16, reserve);
    let (mut recent_sparse, mut recent_dense) =
        (Box::new(RecentVoxels::new()), Box::new(RecentVoxels::new()));
    let mut dropped = 0;
    for p in points {
        let q = frame.to_layer(p.xyz_m);
        let (Some(si), Some(di)) = (sparse.index_of(q), dense.index_of(q)) else {
            dropped += 1;
            continue;
        };
        let (s, _) = recent_sparse.slot(&mut sparse, si);
        sparse.add_to(s, q, p.rgb);
        let (d, fresh) = recent_dense.slot(&mut dense, di);
        if fresh {
            dense.voxels[d as usize].parent = s;
        }
        dense.add_to(d, q, p.rgb);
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
    fn the_hand_floor_is_floor_within_the_key_range_and_refuses_beyond() {
        let max = MAX_INDEX as f32;
        for v in [0.0, -0.0, 0.5, -0.5, 1.0, -1.0, 2.999, -2.999, 1e-7, -1e-7, max, -max, max + 0.5] {
            assert_eq!(floor_index(v, 1.0), Some(v.floor() as i32), "{v}");
        }
        for v in [-max - 1.0, max + 1.0, f32::INFINITY, f32::NEG_INFINITY, f32::NAN] {
            assert_eq!(floor_index(v, 1.0), None, "{v}");
        }
        for k in -2000..2000 {
            let v = k as f32 * 0.0013;
            assert_eq!(floor_index(v, 250.0), Some((v * 250.0).floor() as i32), "{v}");
        }
    }

    /// The plain pass: `f32::floor`, one `std` map probe per point and grid.
    fn voxelise_plainly(points: &[PointXyzRgb], frame: &LayerFrame, sparse_m: f64, dense_m: f64) -> Voxels {
        fn grid(size_m: f64) -> (VoxelGrid, std::collections::HashMap<VoxelIndex, u32>) {
            (VoxelGrid::new(size_m, 0), std::collections::HashMap::new())
        }
        fn index(p: [f32; 3], size_m: f64) -> Option<VoxelIndex> {
            let f = |v: f32| {
                let i = (v * (1.0 / size_m) as f32).floor();
                (i.abs() <= MAX_INDEX as f32).then_some(i as i32)
            };
            Some(VoxelIndex { x: f(p[0])?, y: f(p[1])?, z: f(p[2])? })
        }
        fn add(
            g: &mut (VoxelGrid, std::collections::HashMap<VoxelIndex, u32>),
            i: VoxelIndex,
        ) -> (u32, bool) {
            let next = g.0.voxels.len() as u32;
            let slot = *g.1.entry(i).or_insert(next);
            if slot == next {
                g.0.voxels.push(Voxel {
                    index: i,
                    count: 0,
                    sum_m: [0.0; 3],
                    sum_rgb: [0; 3],
                    parent: u32::MAX,
                });
            }
            (slot, slot == next)
        }
        let (mut sparse, mut dense, mut dropped) = (grid(sparse_m), grid(dense_m), 0);
        for p in points {
            let q = frame.to_layer(p.xyz_m);
            let (Some(si), Some(di)) = (index(q, sparse_m), index(q, dense_m)) else {
                dropped += 1;
                continue;
            };
            let (s, _) = add(&mut sparse, si);
            sparse.0.add_to(s, q, p.rgb);
            let (d, fresh) = add(&mut dense, di);
            if fresh {
                dense.0.voxels[d as usize].parent = s;
            }
            dense.0.add_to(d, q, p.rgb);
        }
        Voxels { sparse: sparse.0, dense: dense.0, dropped }
    }

    #[test]
    fn the_one_pass_gives_the_grids_of_the_plain_pass() {
        use rand::{RngExt, SeedableRng};
        // Scan-like runs of nearby points (what the cache of recent slots sees), jumps, points
        // on voxel faces, negative coordinates, far and non-finite points; a tilted frame.
        let mut rng = rand_pcg::Pcg64::seed_from_u64(11);
        let mut points = Vec::new();
        let mut p = [0.0f32; 3];
        for i in 0..20_000 {
            if i % 97 == 0 {
                p = std::array::from_fn(|_| rng.random_range(-0.3f32..0.3));
            }
            p[0] += rng.random_range(0.0f32..0.003);
            p[1] += rng.random_range(-0.0005f32..0.0005);
            let xyz = match i % 1001 {
                7 => [f32::NAN, p[1], p[2]],
                8 => [1e7, p[1], p[2]],
                9 => [0.02, -0.04, 0.012],
                _ => p,
            };
            points.push(PointXyzRgb::new(xyz, [rng.random(), rng.random(), rng.random()]));
        }
        let frames = [
            LayerFrame::identity(),
            LayerFrame::new(&nalgebra::Vector3::new(0.2, -1.0, 0.3)).expect("frame"),
        ];
        for frame in &frames {
            let fast = voxelise(&points, frame, 0.01, 0.004);
            let plain = voxelise_plainly(&points, frame, 0.01, 0.004);
            assert!(fast.dropped >= 2 * 19 && fast.dropped == plain.dropped);
            assert!(fast.dense.len() > 1000 && fast.sparse.len() > 100);
            assert_eq!(fast.sparse.voxels(), plain.sparse.voxels(), "same slots, sums bit for bit");
            assert_eq!(fast.dense.voxels(), plain.dense.voxels());
            for v in plain.dense.voxels().iter().step_by(7) {
                assert_eq!(fast.dense.find(v.index).map(|s| fast.dense.voxel(s).index), Some(v.index));
            }
        }
    }

    #[test]
    fn a_table_that_grows_still_finds_every_voxel() {
        let mut grid = VoxelGrid::new(0.004, 0);
        let index = |i: i32| VoxelIndex { x: i % 17 - 8, y: i / 289 - 3, z: (i / 17) % 17 - 8 };
        for i in 0..5000 {
            assert_eq!(grid.slot_or_insert(index(i)), (i as u32, true));
        }
        for i in 0..5000 {
            assert_eq!(grid.slot_or_insert(index(i)), (i as u32, false), "after the rehashes");
            assert_eq!(grid.find(index(i)), Some(i as u32));
        }
        assert_eq!(grid.find(VoxelIndex { x: 100, y: 0, z: 0 }), None);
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

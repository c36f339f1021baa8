//! Region growing over adjacent tomato voxels (seed 000 §2.3): one region per bunch.
//!
//! The seed picks a random seed voxel, adds its tomato neighbours, and repeats from each
//! new member until nothing joins, then starts again from an unvisited voxel. We visit seeds
//! in slot order instead of at random (the regions are the same, 26-connected components
//! of the tomato voxels, and runs are reproducible), with one explicit stack.

use super::voxel::{NEIGHBOURS_26, VoxelGrid, VoxelIndex};

/// Label of a sparse voxel in no bunch.
pub const NO_BUNCH: u32 = u32::MAX;

/// One bunch: a connected set of tomato voxels of the sparse grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Region {
    /// Its sparse voxels: `members[start..end]` of [`Regions::members`].
    pub start: usize,
    /// End of its slots in [`Regions::members`].
    pub end: usize,
    /// Points in its voxels.
    pub points: usize,
    /// Smallest voxel index per axis.
    pub min: VoxelIndex,
    /// Largest voxel index per axis.
    pub max: VoxelIndex,
}

impl Region {
    /// Sparse voxels in the region.
    pub fn voxel_count(&self) -> usize {
        self.end - self.start
    }
}

/// Every bunch of a frame, and each sparse voxel's bunch.
#[derive(Debug, Clone, Default)]
pub struct Regions {
    /// Bunch id (index into `regions`) of each sparse slot, or [`NO_BUNCH`].
    pub labels: Vec<u32>,
    /// The bunches.
    pub regions: Vec<Region>,
    /// Sparse slots of all bunches, bunch after bunch.
    pub members: Vec<u32>,
}

/// Grows the regions of `tomato` voxels of `grid`; those under `min_voxels` are dropped.
pub fn grow_regions(grid: &VoxelGrid, tomato: &[bool], min_voxels: usize) -> Regions {
    let mut labels = vec![NO_BUNCH; grid.len()];
    let mut visited = vec![false; grid.len()];
    let mut regions = Vec::new();
    let mut members = Vec::new();
    let mut stack = Vec::new();
    for seed in 0..grid.len() {
        if !tomato[seed] || visited[seed] {
            continue;
        }
        let id = regions.len() as u32;
        let start = members.len();
        visited[seed] = true;
        stack.push(seed as u32);
        let first = grid.voxel(seed as u32).index;
        let (mut min, mut max, mut points) = (first, first, 0usize);
        while let Some(s) = stack.pop() {
            members.push(s);
            let v = grid.voxel(s);
            points += v.count as usize;
            min = VoxelIndex { x: min.x.min(v.index.x), y: min.y.min(v.index.y), z: min.z.min(v.index.z) };
            max = VoxelIndex { x: max.x.max(v.index.x), y: max.y.max(v.index.y), z: max.z.max(v.index.z) };
            for (dx, dy, dz) in NEIGHBOURS_26 {
                if let Some(n) = grid.find(v.index.offset(dx, dy, dz))
                    && tomato[n as usize]
                    && !visited[n as usize]
                {
                    visited[n as usize] = true;
                    stack.push(n);
                }
            }
        }
        if members.len() - start < min_voxels {
            members.truncate(start);
            continue;
        }
        for &m in &members[start..] {
            labels[m as usize] = id;
        }
        regions.push(Region { start, end: members.len(), points, min, max });
    }
    Regions { labels, regions, members }
}

#[cfg(test)]
mod tests {
    use super::super::frame::LayerFrame;
    use super::super::point::PointXyzRgb;
    use super::super::voxel::voxelise;
    use super::*;

    #[test]
    fn diagonal_neighbours_join_gaps_split_and_small_regions_drop() {
        let red = [255, 0, 0];
        let mut points = Vec::new();
        // Bunch A: a 3-voxel diagonal chain (corner adjacency only) plus one.
        for i in 0..3 {
            let c = 0.005 + 0.01 * i as f32;
            points.push(PointXyzRgb::new([c, c, c], red));
        }
        points.push(PointXyzRgb::new([0.005, 0.015, 0.005], red));
        // Bunch B: two voxels 5 cm away.
        points.push(PointXyzRgb::new([0.105, 0.005, 0.005], red));
        points.push(PointXyzRgb::new([0.115, 0.005, 0.005], red));
        // A lone voxel: under the minimum.
        points.push(PointXyzRgb::new([0.5, 0.5, 0.5], red));
        let v = voxelise(&points, &LayerFrame::identity(), 0.01, 0.01);
        let tomato = vec![true; v.sparse.len()];
        let r = grow_regions(&v.sparse, &tomato, 2);
        let mut sizes: Vec<_> = r.regions.iter().map(Region::voxel_count).collect();
        sizes.sort();
        assert_eq!(sizes, [2, 4]);
        let lone = v.sparse.find(VoxelIndex { x: 50, y: 50, z: 50 }).expect("lone voxel");
        assert_eq!(r.labels[lone as usize], NO_BUNCH);
        let a = &r.regions[r.labels[0] as usize];
        assert_eq!((a.min, a.max), (VoxelIndex { x: 0, y: 0, z: 0 }, VoxelIndex { x: 2, y: 2, z: 2 }));
        // Not tomato: no region.
        assert!(grow_regions(&v.sparse, &vec![false; v.sparse.len()], 1).regions.is_empty());
    }
}

//! The 3D sphere Hough transform (seed 004, "centre estimation"), coarse to fine.
//!
//! The seed discretises the candidate centres into a grid, computes for every point its
//! implied radius `r_est = |p − c|` about every candidate `c`, and adds a vote to
//! `(c, r_est)` when `r_est` is in the allowed range; the cell with the most votes gives
//! the centre and the radius. A dense grid fine enough for millimetres over the whole search
//! volume is ~10⁶ cells; we search it coarse to fine instead:
//!
//! 1. level 0: cells of `coarse_step_m` over the points' box (widened by `r_min / 2` across
//!    the view, since occlusion can hide the side of the fruit its centre projects on) and,
//!    along depth, from the nearest point to `r_max` behind it; voting with an even subset
//!    of at most `coarse_points` points, after a prescreen: every cell voted by
//!    `prescreen_points` points, only the best `prescreen_keep` of them voted again;
//! 2. each further level: cells `refine_ratio` times smaller over ±`refine_span_cells`
//!    (0.75) cells of the previous level around its winner, with more points (all at the
//!    last level); a winner on the border of its region re-centres the region (at most
//!    twice per level);
//! 3. the last level has cells of `fine_step_m`.
//!
//! The accumulator is flat: for each cell, one branch-free pass over the points (structure
//! of arrays, `f32`, relative to the cloud's centroid so single precision keeps 0.1 µm)
//! computes every point's radius bin into a buffer (it vectorises: compares, selects and a
//! rounding by the mantissa, no saturating conversion), then a histogram (four
//! interleaved copies, so runs of equal bins do not serialise) over radius bins of the cell's level width
//! (at least `min_radius_bin_m`, so depth noise of several millimetres still piles votes
//! up). A cell's vote is its best triangular window `h[i−1] + 2h[i] + h[i+1]` (a cheap
//! kernel that makes the vote smooth across bin edges); the radius is the mean implied
//! radius of the points in that window at the winning cell.

use nalgebra::Point3;

use super::FruitReason;
use crate::fusion::sphere::Sphere;

/// Constants of [`sphere_hough`].
#[derive(Debug, Clone, PartialEq)]
pub struct HoughParams {
    /// Smallest fruit radius, metres.
    pub radius_min_m: f64,
    /// Largest fruit radius, metres.
    pub radius_max_m: f64,
    /// Cell side of the first level, metres (default 0.008).
    pub coarse_step_m: f64,
    /// Cell side of the last level, metres (default 0.001).
    pub fine_step_m: f64,
    /// Cell side ratio between levels (default 0.375: 8 → 3 → 1.1 → 1 mm).
    pub refine_ratio: f64,
    /// Half the side of a refined level's region, in cells of the previous level (default
    /// 0.75): the previous winner is within half a cell of the peak it sampled, plus a
    /// quarter cell for noise; a winner on the region's border re-centres it.
    pub refine_span_cells: f64,
    /// Points voting at the first level (an even subset), default 256.
    pub coarse_points: usize,
    /// Points of a first vote over every first-level cell (an even subset), default 64; the
    /// best `prescreen_keep` of the cells are then voted again with `coarse_points` (0: off).
    pub prescreen_points: usize,
    /// Share of the first level's cells the prescreen keeps (default 0.125, at least 27).
    pub prescreen_keep: f64,
    /// Smallest radius bin, metres (default 0.002).
    pub min_radius_bin_m: f64,
    /// A winner with fewer votes than this share of the points is no sphere (default 0.05).
    pub min_vote_share: f64,
}

impl Default for HoughParams {
    fn default() -> Self {
        Self {
            radius_min_m: 0.025,
            radius_max_m: 0.06,
            coarse_step_m: 0.008,
            fine_step_m: 0.001,
            refine_ratio: 0.375,
            refine_span_cells: 0.75,
            coarse_points: 256,
            prescreen_points: 64,
            prescreen_keep: 0.125,
            min_radius_bin_m: 0.002,
            min_vote_share: 0.05,
        }
    }
}

/// The winning sphere and its support.
#[derive(Debug, Clone, PartialEq)]
pub struct HoughSphere {
    /// Centre (camera frame) and radius, metres.
    pub sphere: Sphere,
    /// Points in the winning radius window (the unweighted count).
    pub inliers: usize,
    /// Points that voted at the last level.
    pub points: usize,
    /// Cells evaluated over all levels (for the benchmark).
    pub cells: usize,
}

/// Points relative to their centroid, as three `f32` arrays.
struct Cloud {
    origin: [f64; 3],
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
}

impl Cloud {
    fn new(points: &[Point3<f64>]) -> Self {
        let n = points.len().max(1) as f64;
        let origin = [0, 1, 2].map(|k| points.iter().map(|p| p[k]).sum::<f64>() / n);
        let axis = |k: usize| points.iter().map(|p| (p[k] - origin[k]) as f32).collect();
        Self { origin, x: axis(0), y: axis(1), z: axis(2) }
    }

    fn len(&self) -> usize {
        self.x.len()
    }

    /// An even subset of at most `n` points.
    fn subset(&self, n: usize) -> Cloud {
        let stride = self.len().div_ceil(n.max(1)).max(1);
        let pick = |v: &Vec<f32>| v.iter().step_by(stride).copied().collect();
        Cloud { origin: self.origin, x: pick(&self.x), y: pick(&self.y), z: pick(&self.z) }
    }
}

/// A box of candidate centres: `lo[k] + i·step` for `i < count[k]`.
#[derive(Debug, Clone, Copy)]
struct Grid {
    lo: [f32; 3],
    step: f32,
    count: [usize; 3],
}

impl Grid {
    fn spanning(lo: [f32; 3], hi: [f32; 3], step: f32) -> Self {
        let count = [0, 1, 2].map(|k| (((hi[k] - lo[k]) / step).ceil().max(0.0) as usize) + 1);
        Self { lo, step, count }
    }

    fn around(c: [f32; 3], half: f32, step: f32) -> Self {
        Self::spanning(c.map(|v| v - half), c.map(|v| v + half), step)
    }

    fn centre(&self, idx: [usize; 3]) -> [f32; 3] {
        [0, 1, 2].map(|k| self.lo[k] + idx[k] as f32 * self.step)
    }

    fn on_border(&self, idx: [usize; 3]) -> bool {
        (0..3).any(|k| self.count[k] > 1 && (idx[k] == 0 || idx[k] + 1 == self.count[k]))
    }
}

/// Radius bins `[r0 + i·bin, r0 + (i+1)·bin)`, one spare bin below `r_min` and above `r_max`.
#[derive(Debug, Clone, Copy)]
struct Bins {
    r0: f32,
    bin: f32,
    count: usize,
}

impl Bins {
    fn new(r_min: f64, r_max: f64, bin: f64) -> Self {
        let count = ((r_max - r_min) / bin).ceil() as usize + 2;
        Self { r0: (r_min - bin) as f32, bin: bin as f32, count }
    }
}

/// The best cell of a grid: `(vote, cell index, window bin)`.
#[derive(Debug, Clone, Copy)]
struct Winner {
    vote: u32,
    idx: [usize; 3],
    bin: usize,
}

/// Scratch buffers of [`vote_grid`], reused across cells and levels.
#[derive(Default)]
struct Scratch {
    /// Horizontal part of every point's squared distance to the current column.
    dxy2: Vec<f32>,
    /// Every point's radius bin about the current cell (see [`bin_indices`]).
    bin: Vec<u32>,
    /// [`LANES`] interleaved histograms, `bins.count + 2` each.
    lanes: Vec<u32>,
    /// Their sum.
    hist: Vec<u32>,
    /// Every cell's best vote and index, in the order [`vote_grid`] visits them.
    votes: Vec<(u32, [usize; 3])>,
}

/// Histograms filled side by side: consecutive points increment different copies, so that
/// a run of points in the same bin does not serialise on one counter.
const LANES: usize = 4;

/// The radius bin of every point about the cell at height `cz`, shifted by one: `0` below
/// the range and `count + 1` above it (spares nobody votes on), bin `b` of [`Bins`] at
/// `b + 1`; a NaN lands in the lower spare. Branch-free, so that it vectorises (square roots
/// and conversions four at a time even on baseline x86-64): the clamp is compares and
/// selects, and the conversion rounds `f − ½` to the nearest integer by adding `2²³` and
/// reading the mantissa (a saturating `as` conversion stays scalar).
fn bin_indices(dxy2: &[f32], z: &[f32], cz: f32, bins: &Bins, out: &mut [u32]) {
    const TWO23: f32 = 8_388_608.0;
    let (r0, inv, top) = (bins.r0, 1.0 / bins.bin, (bins.count + 1) as f32);
    for ((o, d), z) in out.iter_mut().zip(dxy2).zip(z) {
        let dz = z - cz;
        let f = ((d + dz * dz).sqrt() - r0) * inv + 0.5;
        let f = if f > 0.0 { f } else { 0.0 };
        let f = if f < top { f } else { top };
        *o = (f + TWO23).to_bits().wrapping_sub(TWO23.to_bits());
    }
}

/// The histogram of `bin` into `hist` (length `count + 2`), through [`LANES`] copies.
fn histogram(bin: &[u32], lanes: &mut [u32], hist: &mut [u32]) {
    let width = hist.len();
    lanes.iter_mut().for_each(|h| *h = 0);
    let (l0, rest) = lanes.split_at_mut(width);
    let (l1, rest) = rest.split_at_mut(width);
    let (l2, l3) = rest.split_at_mut(width);
    let mut quads = bin.chunks_exact(LANES);
    for q in &mut quads {
        l0[q[0] as usize] += 1;
        l1[q[1] as usize] += 1;
        l2[q[2] as usize] += 1;
        l3[q[3] as usize] += 1;
    }
    for &b in quads.remainder() {
        l0[b as usize] += 1;
    }
    for (i, h) in hist.iter_mut().enumerate() {
        *h = l0[i] + l1[i] + l2[i] + l3[i];
    }
}

impl Scratch {
    fn size(&mut self, n: usize, bins: &Bins) {
        let width = bins.count + 2;
        self.dxy2.resize(n, 0.0);
        self.bin.resize(n, 0);
        self.lanes.resize(LANES * width, 0);
        self.hist.resize(width, 0);
    }

    /// The best window of the cell at height `cz` of the column whose `dxy2` is filled:
    /// `(vote, bin)`.
    fn vote_cell(&mut self, z: &[f32], cz: f32, bins: &Bins) -> (u32, usize) {
        bin_indices(&self.dxy2, z, cz, bins, &mut self.bin);
        histogram(&self.bin, &mut self.lanes, &mut self.hist);
        // Windows centred on the bins inside [r_min, r_max] only (bin `b` is at `b + 1` in
        // the shifted histogram).
        let mut best = (0, 0);
        for b in 1..bins.count - 1 {
            let vote = self.hist[b] + 2 * self.hist[b + 1] + self.hist[b + 2];
            if vote > best.0 {
                best = (vote, b);
            }
        }
        best
    }

    /// The horizontal part of every point's squared distance to the column at `(cx, cy)`.
    fn column(&mut self, cloud: &Cloud, cx: f32, cy: f32) {
        for ((d, x), y) in self.dxy2.iter_mut().zip(&cloud.x).zip(&cloud.y) {
            let (dx, dy) = (x - cx, y - cy);
            *d = dx * dx + dy * dy;
        }
    }
}

/// Votes every cell of `grid` and returns the best; every cell's vote goes to `s.votes`.
fn vote_grid(cloud: &Cloud, grid: &Grid, bins: &Bins, s: &mut Scratch) -> Winner {
    let mut best = Winner { vote: 0, idx: [0; 3], bin: 0 };
    s.size(cloud.len(), bins);
    s.votes.clear();
    for ix in 0..grid.count[0] {
        for iy in 0..grid.count[1] {
            let c = grid.centre([ix, iy, 0]);
            // The horizontal part of every implied radius is shared by the column's cells.
            s.column(cloud, c[0], c[1]);
            for iz in 0..grid.count[2] {
                let (vote, bin) = s.vote_cell(&cloud.z, grid.lo[2] + iz as f32 * grid.step, bins);
                s.votes.push((vote, [ix, iy, iz]));
                if vote > best.vote {
                    best = Winner { vote, idx: [ix, iy, iz], bin };
                }
            }
        }
    }
    best
}

/// The first level's winner in two votes: every cell with the `coarse` subset, then the
/// best `keep` share of them (at least 27) with `cloud`, in grid order (so that ties go as
/// in [`vote_grid`]). Cells the small subset ranks low cannot be the peak: its votes are a
/// quarter sample of the same counts.
fn prescreened(
    cloud: &Cloud,
    coarse: &Cloud,
    grid: &Grid,
    bins: &Bins,
    keep: f64,
    s: &mut Scratch,
) -> Winner {
    vote_grid(coarse, grid, bins, s);
    let k = ((s.votes.len() as f64 * keep).ceil() as usize).max(27);
    if k < s.votes.len() {
        s.votes.select_nth_unstable_by(k - 1, |a, b| b.0.cmp(&a.0));
        s.votes.truncate(k);
    }
    // Grid order (columns together, so each column's horizontal distances are shared).
    s.votes.sort_unstable_by_key(|v| v.1);
    let cells = std::mem::take(&mut s.votes);
    s.size(cloud.len(), bins);
    let mut best = Winner { vote: 0, idx: [0; 3], bin: 0 };
    let mut col = None;
    for &(_, idx) in &cells {
        let c = grid.centre(idx);
        if col != Some([idx[0], idx[1]]) {
            s.column(cloud, c[0], c[1]);
            col = Some([idx[0], idx[1]]);
        }
        let (vote, bin) = s.vote_cell(&cloud.z, c[2], bins);
        if vote > best.vote {
            best = Winner { vote, idx, bin };
        }
    }
    s.votes = cells;
    best
}

/// The Hough sphere of `points` (camera frame, metres); see the module doc.
pub fn sphere_hough(points: &[Point3<f64>], params: &HoughParams) -> Result<HoughSphere, FruitReason> {
    let (r_min, r_max) = (params.radius_min_m, params.radius_max_m);
    if points.len() < 4 {
        return Err(FruitReason::TooFewPoints { points: points.len(), min: 4 });
    }
    let all = Cloud::new(points);
    let (lo, hi) = bounds(&all);
    let mut step = params.coarse_step_m.max(params.fine_step_m) as f32;
    let margin = (0.5 * r_min) as f32;
    let z_near = robust_min(&all.z, 0.02);
    let mut grid = Grid::spanning(
        [lo[0] - margin, lo[1] - margin, z_near],
        [hi[0] + margin, hi[1] + margin, z_near + r_max as f32 + step],
        step,
    );
    let mut scratch = Scratch::default();
    let mut cells = 0;
    let fine = params.fine_step_m as f32;
    let (mut winner, mut bins, mut cloud);
    let mut level = 0usize;
    // Half the side of a refined region, in metres (set when a level is refined).
    let mut half = step;
    loop {
        let last = step <= fine * 1.0001;
        // Points grow by the factor the cells shrink, all of them at the last level.
        let share = params.coarse_points as f64 * (params.coarse_step_m / f64::from(step));
        cloud = if last { all.subset(all.len()) } else { all.subset(share.ceil() as usize) };
        bins = Bins::new(r_min, r_max, f64::from(step).max(params.min_radius_bin_m));
        let mut recentred = 0;
        loop {
            winner = if level == 0 && params.prescreen_points > 0 && params.prescreen_points < cloud.len() {
                let coarse = all.subset(params.prescreen_points);
                prescreened(&cloud, &coarse, &grid, &bins, params.prescreen_keep, &mut scratch)
            } else {
                vote_grid(&cloud, &grid, &bins, &mut scratch)
            };
            cells += grid.count.iter().product::<usize>();
            if level == 0 || recentred == 2 || !grid.on_border(winner.idx) {
                break;
            }
            recentred += 1;
            grid = Grid::around(grid.centre(winner.idx), half, step);
        }
        if last {
            break;
        }
        let next = (step * params.refine_ratio as f32).max(fine);
        half = step * params.refine_span_cells as f32;
        grid = Grid::around(grid.centre(winner.idx), half, next);
        step = next;
        level += 1;
    }
    let c = grid.centre(winner.idx);
    if f64::from(winner.vote) < params.min_vote_share * 4.0 * cloud.len() as f64 {
        return Err(FruitReason::NoSphere {
            votes: winner.vote as usize / 4,
            points: cloud.len(),
            min_m: r_min,
            max_m: r_max,
        });
    }
    let r_window = bins.r0 + (winner.bin as f32 + 0.5) * bins.bin;
    let (sum, inliers) =
        cloud.x.iter().zip(&cloud.y).zip(&cloud.z).fold((0.0f64, 0usize), |acc, ((x, y), z)| {
            let d = ((x - c[0]).powi(2) + (y - c[1]).powi(2) + (z - c[2]).powi(2)).sqrt();
            if (d - r_window).abs() <= 1.5 * bins.bin { (acc.0 + f64::from(d), acc.1 + 1) } else { acc }
        });
    let radius_m = if inliers > 0 { sum / inliers as f64 } else { f64::from(r_window) };
    let half_bin = 0.5 * f64::from(bins.bin);
    if radius_m < r_min + half_bin || radius_m > r_max - half_bin {
        return Err(FruitReason::RadiusOutOfRange { radius_m, min_m: r_min, max_m: r_max });
    }
    let o = all.origin;
    let center = Point3::new(o[0] + f64::from(c[0]), o[1] + f64::from(c[1]), o[2] + f64::from(c[2]));
    Ok(HoughSphere { sphere: Sphere { center, radius_m }, inliers, points: cloud.len(), cells })
}

fn bounds(c: &Cloud) -> ([f32; 3], [f32; 3]) {
    let mm =
        |v: &[f32]| v.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), x| (a.min(*x), b.max(*x)));
    let (x, y, z) = (mm(&c.x), mm(&c.y), mm(&c.z));
    ([x.0, y.0, z.0], [x.1, y.1, z.1])
}

/// The `q`-quantile from below (a nearest point that noise alone did not pull forward).
fn robust_min(v: &[f32], q: f64) -> f32 {
    let mut s = v.to_vec();
    let k = ((s.len() - 1) as f64 * q).round() as usize;
    *s.select_nth_unstable_by(k, f32::total_cmp).1
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::*;

    /// The camera-facing part of a sphere, sampled on a Fibonacci lattice: points whose
    /// normal is within `max_angle_deg` of the direction to the camera.
    fn visible_cap(centre: Point3<f64>, radius: f64, n: usize) -> Vec<Point3<f64>> {
        let to_camera = -centre.coords.normalize();
        (0..n * 3)
            .map(|i| {
                let z = 1.0 - 2.0 * (i as f64 + 0.5) / (n * 3) as f64;
                let r = (1.0 - z * z).sqrt();
                let a = i as f64 * 2.399_963;
                Vector3::new(r * a.cos(), r * a.sin(), z)
            })
            .filter(|u| u.dot(&to_camera) > 0.1)
            .map(|u| centre + u * radius)
            .collect()
    }

    #[test]
    fn finds_an_exact_sphere_to_the_fine_step() {
        let centre = Point3::new(0.031, -0.012, 0.512);
        let pts = visible_cap(centre, 0.037, 1500);
        let h = sphere_hough(&pts, &HoughParams::default()).expect("sphere");
        assert!((h.sphere.center - centre).norm() < 0.0015, "{:?}", h.sphere);
        assert!((h.sphere.radius_m - 0.037).abs() < 0.001, "{:?}", h.sphere);
    }

    #[test]
    fn outliers_do_not_move_the_winner() {
        let centre = Point3::new(-0.05, 0.02, 0.6);
        let mut pts = visible_cap(centre, 0.04, 1200);
        let n = pts.len();
        // A third as many again: a leaf plane 3 cm in front of part of the fruit.
        pts.extend(
            (0..n / 3)
                .map(|i| Point3::new(-0.09 + 0.002 * (i % 30) as f64, 0.0 + 0.002 * (i / 30) as f64, 0.55)),
        );
        let h = sphere_hough(&pts, &HoughParams::default()).expect("sphere");
        assert!((h.sphere.center - centre).norm() < 0.003, "{:?}", h.sphere);
    }

    #[test]
    fn the_prescreen_keeps_the_winner_of_the_full_first_level() {
        let full = HoughParams { prescreen_points: 0, ..HoughParams::default() };
        for (i, (centre, radius)) in
            [(Point3::new(0.031, -0.012, 0.512), 0.037), (Point3::new(-0.05, 0.02, 0.6), 0.04)]
                .into_iter()
                .enumerate()
        {
            let mut pts = visible_cap(centre, radius, 1500);
            if i == 1 {
                pts.extend(
                    (0..400)
                        .map(|k| Point3::new(-0.09 + 0.002 * (k % 30) as f64, 0.002 * (k / 30) as f64, 0.55)),
                );
            }
            let fast = sphere_hough(&pts, &HoughParams::default()).expect("sphere");
            let slow = sphere_hough(&pts, &full).expect("sphere");
            assert_eq!(fast.sphere, slow.sphere, "scene {i}");
            assert_eq!(fast.cells, slow.cells, "the same levels and re-centrings");
        }
    }

    #[test]
    fn a_fruit_larger_than_the_range_says_so() {
        let pts = visible_cap(Point3::new(0.0, 0.0, 0.6), 0.09, 1000);
        let err = sphere_hough(&pts, &HoughParams::default()).expect_err("out of range");
        // Either the best in-range radius sits at the bound or no in-range sphere gets votes.
        assert!(
            matches!(err, FruitReason::RadiusOutOfRange { .. } | FruitReason::NoSphere { .. }),
            "{err:?}"
        );
        assert!(err.to_string().contains("[0.025, 0.06]"), "{err}");
    }
}

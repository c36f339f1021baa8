//! Trusses (seed 002, §2.5): 8-connected components of fruit in the row frame with a
//! minimum size; harvested trusses (§2.6): pre-harvest trusses with no post-harvest overlap.
//!
//! Fruit are drawn as discs on a grid of `cell_px` cells, each widened by
//! `margin_frac × radius` so that fruit touching on the plant (whose segmentations may be
//! separated by a pixel or two) join: the seed's "(partially) overlapping tomatoes".

use image::{GrayImage, Luma};
use imageproc::region_labelling::{Connectivity, connected_components};
use serde::{Deserialize, Serialize};

use super::row::RowFruit;

/// Truss parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrussParams {
    /// Each fruit disc is widened by this share of its radius.
    pub margin_frac: f64,
    /// Smallest truss, in units of the median fruit's disc area `π r²` (the seed's "small
    /// minimum component size"): 2 keeps any two touching fruit and drops a lone one
    /// (a widened lone disc covers `(1 + margin)² ≈ 1.56` of them).
    pub min_area_fruit: f64,
    /// A pre-harvest truss is harvested when at most this share of its cells overlaps
    /// post-harvest trusses (tolerates registration slack between the two runs).
    pub harvest_overlap_max: f64,
}

impl Default for TrussParams {
    fn default() -> Self {
        Self { margin_frac: 0.25, min_area_fruit: 2.0, harvest_overlap_max: 0.1 }
    }
}

/// One truss.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Truss {
    /// Index in the row.
    pub id: usize,
    /// Row-frame x of the fruit centres' mean, pixels.
    pub x_px: f64,
    /// Row-frame y of the fruit centres' mean, pixels.
    pub y_px: f64,
    /// Leftmost fruit edge, pixels.
    pub x_min_px: f64,
    /// Rightmost fruit edge, pixels.
    pub x_max_px: f64,
    /// Lowest fruit edge, pixels.
    pub y_min_px: f64,
    /// Highest fruit edge, pixels.
    pub y_max_px: f64,
    /// Fruit in it.
    pub fruit: usize,
    /// Area of the component, pixels².
    pub area_px2: f64,
    /// Plot index.
    pub plot: usize,
    /// With a post-harvest row: whether it was harvested.
    pub harvested: Option<bool>,
    /// With a post-harvest row: share of its cells overlapped by post-harvest trusses.
    pub post_overlap: Option<f64>,
}

/// The grid the trusses were found on.
#[derive(Debug, Clone, PartialEq)]
pub struct TrussGrid {
    /// Cell side, row-frame pixels.
    pub cell_px: f64,
    /// Row-frame `(x, y)` of cell (0, 0)'s corner.
    pub origin: (f64, f64),
    /// Cells across.
    pub w: u32,
    /// Cells up.
    pub h: u32,
    /// Truss index + 1 per cell (0 = none).
    pub labels: Vec<u32>,
}

impl TrussGrid {
    fn cell(&self, x: f64, y: f64) -> Option<(u32, u32)> {
        let cx = ((x - self.origin.0) / self.cell_px).floor();
        let cy = ((y - self.origin.1) / self.cell_px).floor();
        (cx >= 0.0 && cy >= 0.0 && cx < f64::from(self.w) && cy < f64::from(self.h))
            .then_some((cx as u32, cy as u32))
    }
}

/// Draws widened fruit discs (shifted by `shift_x(fruit)`) onto a grid of the given geometry.
fn rasterise(
    fruit: &[&RowFruit],
    grid: &TrussGrid,
    margin_frac: f64,
    shift_x: &dyn Fn(&RowFruit) -> f64,
) -> GrayImage {
    let mut img = GrayImage::new(grid.w, grid.h);
    for f in fruit {
        let (x, r) = (f.x_px + shift_x(f), f.r_px * (1.0 + margin_frac));
        let c0 = ((x - r - grid.origin.0) / grid.cell_px).floor().max(0.0) as u32;
        let c1 = (((x + r - grid.origin.0) / grid.cell_px).ceil().max(0.0) as u32).min(grid.w);
        let r0 = ((f.y_px - r - grid.origin.1) / grid.cell_px).floor().max(0.0) as u32;
        let r1 = (((f.y_px + r - grid.origin.1) / grid.cell_px).ceil().max(0.0) as u32).min(grid.h);
        for cy in r0..r1 {
            for cx in c0..c1 {
                let px = grid.origin.0 + (f64::from(cx) + 0.5) * grid.cell_px;
                let py = grid.origin.1 + (f64::from(cy) + 0.5) * grid.cell_px;
                if (px - x).hypot(py - f.y_px) <= r {
                    img.put_pixel(cx, cy, Luma([255]));
                }
            }
        }
    }
    img
}

fn median_radius(fruit: &[RowFruit]) -> f64 {
    let mut r: Vec<f64> = fruit.iter().map(|f| f.r_px).collect();
    r.sort_by(f64::total_cmp);
    r.get(r.len() / 2).copied().unwrap_or(1.0)
}

/// Finds the trusses of a row's fruit; sets `truss` on the fruit in one.
pub fn find_trusses(fruit: &mut [RowFruit], params: &TrussParams) -> (Vec<Truss>, TrussGrid) {
    let r_med = median_radius(fruit);
    // A quarter radius per cell: discs stay round, a 50 m row stays a few million cells.
    let cell_px = (r_med / 4.0).max(1.0);
    let pad = fruit.iter().map(|f| f.r_px).fold(0.0, f64::max) * (1.0 + params.margin_frac) + cell_px;
    let min_x = fruit.iter().map(|f| f.x_px).fold(f64::INFINITY, f64::min) - pad;
    let min_y = fruit.iter().map(|f| f.y_px).fold(f64::INFINITY, f64::min) - pad;
    let max_x = fruit.iter().map(|f| f.x_px).fold(f64::NEG_INFINITY, f64::max) + pad;
    let max_y = fruit.iter().map(|f| f.y_px).fold(f64::NEG_INFINITY, f64::max) + pad;
    let mut grid = TrussGrid { cell_px, origin: (min_x, min_y), w: 0, h: 0, labels: Vec::new() };
    if fruit.is_empty() {
        grid.origin = (0.0, 0.0);
        return (Vec::new(), grid);
    }
    grid.w = ((max_x - min_x) / cell_px).ceil() as u32;
    grid.h = ((max_y - min_y) / cell_px).ceil() as u32;
    let all: Vec<&RowFruit> = fruit.iter().collect();
    let img = rasterise(&all, &grid, params.margin_frac, &|_| 0.0);
    let components = connected_components(&img, Connectivity::Eight, Luma([0u8]));
    let n = components.pixels().map(|p| p.0[0]).max().unwrap_or(0) as usize;
    let mut area = vec![0usize; n + 1];
    for p in components.pixels() {
        area[p.0[0] as usize] += 1;
    }
    let min_cells = params.min_area_fruit * std::f64::consts::PI * r_med * r_med / (cell_px * cell_px);
    let mut truss_of_component = vec![None; n + 1];
    let mut trusses: Vec<Truss> = Vec::new();
    for f in fruit.iter_mut() {
        let Some((cx, cy)) = grid.cell(f.x_px, f.y_px) else { continue };
        let comp = components.get_pixel(cx, cy).0[0] as usize;
        if comp == 0 || (area[comp] as f64) < min_cells {
            continue;
        }
        let id = *truss_of_component[comp].get_or_insert_with(|| {
            trusses.push(Truss {
                id: trusses.len(),
                x_px: 0.0,
                y_px: 0.0,
                x_min_px: f64::INFINITY,
                x_max_px: f64::NEG_INFINITY,
                y_min_px: f64::INFINITY,
                y_max_px: f64::NEG_INFINITY,
                fruit: 0,
                area_px2: area[comp] as f64 * cell_px * cell_px,
                plot: 0,
                harvested: None,
                post_overlap: None,
            });
            trusses.len() - 1
        });
        let t = &mut trusses[id];
        t.fruit += 1;
        t.x_px += f.x_px;
        t.y_px += f.y_px;
        t.x_min_px = t.x_min_px.min(f.x_px - f.r_px);
        t.x_max_px = t.x_max_px.max(f.x_px + f.r_px);
        t.y_min_px = t.y_min_px.min(f.y_px - f.r_px);
        t.y_max_px = t.y_max_px.max(f.y_px + f.r_px);
        f.truss = Some(id);
    }
    for t in &mut trusses {
        t.x_px /= t.fruit as f64;
        t.y_px /= t.fruit as f64;
    }
    let truss_label: Vec<u32> = truss_of_component.iter().map(|t| t.map_or(0, |i| i as u32 + 1)).collect();
    grid.labels = components.pixels().map(|p| truss_label[p.0[0] as usize]).collect();
    (trusses, grid)
}

/// Marks each pre-harvest truss harvested when post-harvest truss fruit (placed in the
/// pre-harvest frame by `shift_x`) overlap at most `harvest_overlap_max` of its cells.
pub fn mark_harvested(
    trusses: &mut [Truss],
    grid: &TrussGrid,
    post_fruit: &[RowFruit],
    shift_x: &dyn Fn(&RowFruit) -> f64,
    params: &TrussParams,
) {
    let in_truss: Vec<&RowFruit> = post_fruit.iter().filter(|f| f.truss.is_some()).collect();
    let post = rasterise(&in_truss, grid, params.margin_frac, shift_x);
    let mut cells = vec![0usize; trusses.len()];
    let mut overlap = vec![0usize; trusses.len()];
    for (i, label) in grid.labels.iter().enumerate() {
        if *label == 0 {
            continue;
        }
        let t = *label as usize - 1;
        cells[t] += 1;
        if post.as_raw()[i] != 0 {
            overlap[t] += 1;
        }
    }
    for (t, truss) in trusses.iter_mut().enumerate() {
        let share = overlap[t] as f64 / cells[t].max(1) as f64;
        truss.post_overlap = Some(share);
        truss.harvested = Some(share <= params.harvest_overlap_max);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fruit(x: f64, y: f64) -> RowFruit {
        RowFruit {
            id: 0,
            x_px: x,
            y_px: y,
            r_px: 10.0,
            r_mm: 30.0,
            depth_m: 0.5,
            observations: 1,
            image: String::new(),
            plot: 0,
            truss: None,
        }
    }

    #[test]
    fn touching_fruit_form_a_truss_and_a_lone_fruit_does_not() {
        let mut f = vec![
            fruit(0.0, 0.0),
            fruit(23.0, 0.0),
            fruit(11.5, 20.0),
            fruit(200.0, 0.0),
            fruit(400.0, 0.0),
            fruit(423.0, 3.0),
        ];
        let (trusses, _) = find_trusses(&mut f, &TrussParams::default());
        assert_eq!(trusses.len(), 2);
        assert_eq!(trusses[0].fruit, 3);
        assert_eq!(trusses[1].fruit, 2);
        assert_eq!(f[3].truss, None);
        assert_eq!(f[4].truss, Some(1));
    }

    #[test]
    fn truss_missing_after_harvest_is_harvested() {
        let mut pre = vec![fruit(0.0, 0.0), fruit(23.0, 0.0), fruit(300.0, 0.0), fruit(323.0, 0.0)];
        let (mut trusses, grid) = find_trusses(&mut pre, &TrussParams::default());
        // After harvest only the second truss remains, seen 5 px further right.
        let mut post = vec![fruit(305.0, 0.0), fruit(328.0, 0.0)];
        let _ = find_trusses(&mut post, &TrussParams::default());
        mark_harvested(&mut trusses, &grid, &post, &|_| -5.0, &TrussParams::default());
        assert_eq!(trusses[0].harvested, Some(true));
        assert_eq!(trusses[1].harvested, Some(false));
        assert!(trusses[1].post_overlap.expect("overlap") > 0.9);
    }
}

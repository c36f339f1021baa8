//! From per-image observations and a registered layout to the row's fruit, trusses, ribbons
//! and plots; the post-harvest comparison; plot weights.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::plots::{Correlation, PlotStats, Ribbon, merge_ribbons, pearson, plot_of, plot_stats};
use super::row::{ImageObservations, RowFruit, RowLayout, merge_fruit, place_ribbons};
use super::truss::{Truss, TrussGrid, TrussParams, find_trusses, mark_harvested};

/// Row-level parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RowParams {
    /// Observations of one fruit lie within this share of its radius of each other.
    pub merge_frac: f64,
    /// Ribbon observations closer than this along the row are one ribbon, pixels.
    pub ribbon_merge_px: f64,
    /// Trusses.
    pub truss: TrussParams,
}

impl Default for RowParams {
    fn default() -> Self {
        Self { merge_frac: 0.5, ribbon_merge_px: 60.0, truss: TrussParams::default() }
    }
}

/// A whole row.
#[derive(Debug, Clone, PartialEq)]
pub struct RowResult {
    /// Fruit, merged over images, in the row frame.
    pub fruit: Vec<RowFruit>,
    /// Trusses.
    pub trusses: Vec<Truss>,
    /// The grid the trusses were found on.
    pub grid: TrussGrid,
    /// Ribbons, left to right.
    pub ribbons: Vec<Ribbon>,
    /// Per-plot statistics.
    pub plots: Vec<PlotStats>,
}

/// Assembles a row.
pub fn assemble_row(images: &[ImageObservations], layout: &RowLayout, params: &RowParams) -> RowResult {
    let mut fruit = merge_fruit(images, layout, params.merge_frac);
    let (mut trusses, grid) = find_trusses(&mut fruit, &params.truss);
    let ribbons = merge_ribbons(&place_ribbons(images, layout), params.ribbon_merge_px);
    let plots = plot_stats(&mut fruit, &mut trusses, &ribbons, false);
    RowResult { fruit, trusses, grid, ribbons, plots }
}

/// How the post-harvest row was placed on the pre-harvest one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HarvestAlignment {
    /// Whether both rows have the same number of ribbons (each plot then aligned on its
    /// own ribbon, seed 002 §2.6); otherwise the two row frames are taken as one.
    pub by_ribbons: bool,
    /// Shift added to post-harvest x per post-harvest plot, pixels.
    pub shift_px: Vec<f64>,
}

/// Marks the pre-harvest row's harvested trusses against the post-harvest row and
/// recomputes its plot statistics.
pub fn apply_harvest(pre: &mut RowResult, post: &RowResult, params: &RowParams) -> HarvestAlignment {
    let by_ribbons = !pre.ribbons.is_empty() && pre.ribbons.len() == post.ribbons.len();
    let shift_px: Vec<f64> = if by_ribbons {
        let per: Vec<f64> = pre.ribbons.iter().zip(&post.ribbons).map(|(a, b)| a.x_px - b.x_px).collect();
        std::iter::once(per[0]).chain(per.iter().copied()).collect()
    } else {
        vec![0.0; post.ribbons.len() + 1]
    };
    let shift = |f: &RowFruit| shift_px.get(plot_of(f.x_px, &post.ribbons)).copied().unwrap_or(0.0);
    mark_harvested(&mut pre.trusses, &pre.grid, &post.fruit, &shift, &params.truss);
    pre.plots = plot_stats(&mut pre.fruit, &mut pre.trusses, &pre.ribbons, true);
    HarvestAlignment { by_ribbons, shift_px }
}

/// Attaches plot weights and correlates them with the plot mean radius ([`correlate_plots`]).
pub fn correlate_weights(plots: &mut [PlotStats], weights: &BTreeMap<usize, f64>) -> Option<Correlation> {
    for p in plots.iter_mut() {
        p.weight = weights.get(&p.plot).copied();
    }
    correlate_plots(plots.iter())
}

/// The radius a plot's weight is compared with: the mean radius of harvested fruit when a
/// post-harvest row was given, else of all fruit; `None` without a weight or a radius.
pub fn radius_and_weight(p: &PlotStats) -> Option<(f64, f64)> {
    let radius = if p.harvested_trusses.is_some() { p.harvested_mean_radius_mm } else { p.mean_radius_mm };
    radius.zip(p.weight)
}

/// Pearson's r between [`radius_and_weight`] over `plots` (of one row or of many).
pub fn correlate_plots<'a>(plots: impl IntoIterator<Item = &'a PlotStats>) -> Option<Correlation> {
    let (x, y): (Vec<f64>, Vec<f64>) = plots.into_iter().filter_map(radius_and_weight).unzip();
    pearson(&x, &y)
}

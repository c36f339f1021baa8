//! Plots (seed 002, §2.3.2 and §2.7): ribbons mark the first plant of each plot; the
//! ribbons split the row; per plot the fruit and truss counts and the mean and median
//! radius of all and of harvested fruit; Pearson's r against plot weights.

use serde::{Deserialize, Serialize};
use statrs::distribution::{ContinuousCDF, StudentsT};

use super::row::{RowFruit, RowRibbonObs};
use super::truss::Truss;

/// One ribbon of the row: the observations of one physical ribbon merged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ribbon {
    /// Row-frame x (median of its observations), pixels.
    pub x_px: f64,
    /// Row-frame y (median), pixels.
    pub y_px: f64,
    /// Most frequent class.
    pub class: String,
    /// Images that saw it.
    pub observations: usize,
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) })
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// Merges ribbon observations closer than `merge_px` along the row (one ribbon seen from
/// several stops and cameras: the seed notes a ribbon missed in one image is found in its
/// neighbours).
pub fn merge_ribbons(obs: &[RowRibbonObs], merge_px: f64) -> Vec<Ribbon> {
    let mut sorted: Vec<&RowRibbonObs> = obs.iter().collect();
    sorted.sort_by(|a, b| a.x_px.total_cmp(&b.x_px));
    let mut groups: Vec<Vec<&RowRibbonObs>> = Vec::new();
    for o in sorted {
        match groups.last_mut() {
            Some(g) if g.last().is_some_and(|l| o.x_px - l.x_px <= merge_px) => g.push(o),
            _ => groups.push(vec![o]),
        }
    }
    groups
        .into_iter()
        .map(|g| {
            let mut classes: Vec<&str> = g.iter().map(|o| o.class.as_str()).collect();
            classes.sort_unstable();
            let class = classes
                .chunk_by(|a, b| a == b)
                .max_by_key(|c| c.len())
                .and_then(|c| c.first())
                .map_or_else(String::new, |c| (*c).to_string());
            Ribbon {
                x_px: median(g.iter().map(|o| o.x_px).collect()).unwrap_or(0.0),
                y_px: median(g.iter().map(|o| o.y_px).collect()).unwrap_or(0.0),
                class,
                observations: g.len(),
            }
        })
        .collect()
}

/// The plot of row-frame x: the number of ribbons at or left of it (0 = before the first
/// ribbon; plot `i ≥ 1` starts at ribbon `i`).
pub fn plot_of(x_px: f64, ribbons: &[Ribbon]) -> usize {
    ribbons.iter().filter(|r| r.x_px <= x_px).count()
}

/// Per-plot statistics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlotStats {
    /// Plot index (0 = before the first ribbon).
    pub plot: usize,
    /// Row-frame x where it starts, pixels.
    pub start_x_px: f64,
    /// Row-frame x where the next starts (the last fruit's edge for the last plot), pixels.
    pub end_x_px: f64,
    /// Fruit.
    pub fruit: usize,
    /// Trusses.
    pub trusses: usize,
    /// Mean fruit radius, mm.
    pub mean_radius_mm: Option<f64>,
    /// Median fruit radius, mm.
    pub median_radius_mm: Option<f64>,
    /// Harvested trusses (with a post-harvest row).
    pub harvested_trusses: Option<usize>,
    /// Fruit in harvested trusses.
    pub harvested_fruit: Option<usize>,
    /// Mean radius of harvested fruit, mm.
    pub harvested_mean_radius_mm: Option<f64>,
    /// Median radius of harvested fruit, mm.
    pub harvested_median_radius_mm: Option<f64>,
    /// Plot weight from `--weights`, as given.
    pub weight: Option<f64>,
}

/// Assigns plots to fruit and trusses and computes per-plot statistics.
pub fn plot_stats(
    fruit: &mut [RowFruit],
    trusses: &mut [Truss],
    ribbons: &[Ribbon],
    harvest_known: bool,
) -> Vec<PlotStats> {
    for f in fruit.iter_mut() {
        f.plot = plot_of(f.x_px, ribbons);
    }
    for t in trusses.iter_mut() {
        t.plot = plot_of(t.x_px, ribbons);
    }
    let row_end = fruit.iter().map(|f| f.x_px + f.r_px).fold(0.0, f64::max);
    (0..=ribbons.len())
        .map(|p| {
            let start = if p == 0 { 0.0 } else { ribbons[p - 1].x_px };
            let end = ribbons.get(p).map_or(row_end.max(start), |r| r.x_px);
            let radii: Vec<f64> = fruit.iter().filter(|f| f.plot == p).map(|f| f.r_mm).collect();
            let harvested_ids: Vec<usize> =
                trusses.iter().filter(|t| t.plot == p && t.harvested == Some(true)).map(|t| t.id).collect();
            let harvested: Vec<f64> = fruit
                .iter()
                .filter(|f| f.plot == p && f.truss.is_some_and(|t| harvested_ids.contains(&t)))
                .map(|f| f.r_mm)
                .collect();
            PlotStats {
                plot: p,
                start_x_px: start,
                end_x_px: end,
                fruit: radii.len(),
                trusses: trusses.iter().filter(|t| t.plot == p).count(),
                mean_radius_mm: mean(&radii),
                median_radius_mm: median(radii.clone()),
                harvested_trusses: harvest_known.then_some(harvested_ids.len()),
                harvested_fruit: harvest_known.then_some(harvested.len()),
                harvested_mean_radius_mm: if harvest_known { mean(&harvested) } else { None },
                harvested_median_radius_mm: if harvest_known { median(harvested) } else { None },
                weight: None,
            }
        })
        .collect()
}

/// Pearson's correlation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Correlation {
    /// Pairs.
    pub n: usize,
    /// Pearson's r.
    pub r: f64,
    /// Two-sided p-value of `r ≠ 0` (Student's t with n − 2 degrees of freedom).
    pub p: f64,
}

/// Pearson's r and its two-sided p-value; `None` for fewer than 3 pairs or no variance.
pub fn pearson(x: &[f64], y: &[f64]) -> Option<Correlation> {
    let n = x.len().min(y.len());
    if n < 3 {
        return None;
    }
    let (mx, my) = (x[..n].iter().sum::<f64>() / n as f64, y[..n].iter().sum::<f64>() / n as f64);
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for i in 0..n {
        let (dx, dy) = (x[i] - mx, y[i] - my);
        sxy += dx * dy;
        sxx += dx * dx;
        syy += dy * dy;
    }
    if sxx <= 0.0 || syy <= 0.0 {
        return None;
    }
    let r = (sxy / (sxx * syy).sqrt()).clamp(-1.0, 1.0);
    let df = (n - 2) as f64;
    let p = if r.abs() >= 1.0 {
        0.0
    } else {
        let t = r * (df / (1.0 - r * r)).sqrt();
        let dist = StudentsT::new(0.0, 1.0, df).ok()?;
        (2.0 * (1.0 - dist.cdf(t.abs()))).clamp(0.0, 1.0)
    };
    Some(Correlation { n, r, p })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pearson_matches_hand_computed_values() {
        // r = 0.8 for this set; t = 0.8·√(3/0.36) = 2.3094, p (df 3) = 0.1041 (scipy.stats.pearsonr).
        let x = [1.0, 2.0, 3.0, 4.0, 5.0];
        let y = [2.0, 1.0, 4.0, 3.0, 5.0];
        let c = pearson(&x, &y).expect("r");
        assert!((c.r - 0.8).abs() < 1e-12);
        assert!((c.p - 0.1041).abs() < 1e-3, "p = {}", c.p);
        assert!(pearson(&x[..2], &y[..2]).is_none());
        assert!(pearson(&x, &[1.0; 5]).is_none());
    }

    #[test]
    fn ribbons_merge_and_split_the_row() {
        let o = |x: f64, c: &str| RowRibbonObs { x_px: x, y_px: 10.0, class: c.into() };
        let ribbons =
            merge_ribbons(&[o(100.0, "blue"), o(104.0, "blue"), o(500.0, "yellow"), o(102.0, "x")], 50.0);
        assert_eq!(ribbons.len(), 2);
        assert_eq!((ribbons[0].x_px, ribbons[0].class.as_str(), ribbons[0].observations), (102.0, "blue", 3));
        assert_eq!(plot_of(50.0, &ribbons), 0);
        assert_eq!(plot_of(300.0, &ribbons), 1);
        assert_eq!(plot_of(900.0, &ribbons), 2);
    }
}

//! `fruits.csv`, `trusses.csv`, `plots.csv`, `registration.csv` and `metrics.json`, each
//! replaced atomically.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Context;
use cutpose_core::phenotype::assemble::HarvestAlignment;
use cutpose_core::phenotype::chain::OffsetSource;
use cutpose_core::phenotype::plots::Correlation;
use serde::{Deserialize, Serialize};

use super::rowrun::RowRun;
use crate::score::journal::write_atomic;

fn csv_bytes(header: &[&str], rows: impl Iterator<Item = Vec<String>>) -> anyhow::Result<Vec<u8>> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(header)?;
    for r in rows {
        w.write_record(&r)?;
    }
    w.into_inner().context("writing CSV")
}

fn opt<T: ToString>(v: Option<T>) -> String {
    v.map_or_else(String::new, |v| v.to_string())
}

fn f3(v: f64) -> String {
    format!("{v:.3}")
}

/// Writes the four CSV files.
pub fn write_csvs(out: &Path, run: &RowRun) -> anyhow::Result<()> {
    let r = &run.result;
    let truss_harvested = |t: Option<usize>| t.and_then(|t| r.trusses.get(t)).and_then(|t| t.harvested);
    let fruits = csv_bytes(
        &[
            "id",
            "x_px",
            "y_px",
            "r_px",
            "r_mm",
            "depth_m",
            "observations",
            "image",
            "plot",
            "truss",
            "harvested",
        ],
        r.fruit.iter().map(|f| {
            vec![
                f.id.to_string(),
                f3(f.x_px),
                f3(f.y_px),
                f3(f.r_px),
                f3(f.r_mm),
                format!("{:.4}", f.depth_m),
                f.observations.to_string(),
                f.image.clone(),
                f.plot.to_string(),
                opt(f.truss),
                opt(truss_harvested(f.truss)),
            ]
        }),
    )?;
    write_atomic(&out.join("fruits.csv"), &fruits)?;
    let trusses = csv_bytes(
        &[
            "id",
            "plot",
            "fruit",
            "x_px",
            "y_px",
            "x_min_px",
            "x_max_px",
            "y_min_px",
            "y_max_px",
            "area_px2",
            "harvested",
            "post_overlap",
        ],
        r.trusses.iter().map(|t| {
            vec![
                t.id.to_string(),
                t.plot.to_string(),
                t.fruit.to_string(),
                f3(t.x_px),
                f3(t.y_px),
                f3(t.x_min_px),
                f3(t.x_max_px),
                f3(t.y_min_px),
                f3(t.y_max_px),
                format!("{:.1}", t.area_px2),
                opt(t.harvested),
                opt(t.post_overlap.map(f3)),
            ]
        }),
    )?;
    write_atomic(&out.join("trusses.csv"), &trusses)?;
    let plots = csv_bytes(
        &[
            "plot",
            "start_x_px",
            "end_x_px",
            "fruit",
            "trusses",
            "mean_radius_mm",
            "median_radius_mm",
            "harvested_trusses",
            "harvested_fruit",
            "harvested_mean_radius_mm",
            "harvested_median_radius_mm",
            "weight",
        ],
        r.plots.iter().map(|p| {
            vec![
                p.plot.to_string(),
                f3(p.start_x_px),
                f3(p.end_x_px),
                p.fruit.to_string(),
                p.trusses.to_string(),
                opt(p.mean_radius_mm.map(f3)),
                opt(p.median_radius_mm.map(f3)),
                opt(p.harvested_trusses),
                opt(p.harvested_fruit),
                opt(p.harvested_mean_radius_mm.map(f3)),
                opt(p.harvested_median_radius_mm.map(f3)),
                opt(p.weight),
            ]
        }),
    )?;
    write_atomic(&out.join("plots.csv"), &plots)?;
    write_atomic(&out.join("registration.csv"), &registration_csv(run)?)
}

/// Per image: its offset in the row image (x right, y down, origin the first image's top
/// left), the column step it belongs to with its peak and source, the camera offset.
fn registration_csv(run: &RowRun) -> anyhow::Result<Vec<u8>> {
    let columns: BTreeMap<usize, _> = run.columns.iter().map(|c| (c.stop, c)).collect();
    let s = run.scale;
    csv_bytes(
        &[
            "image",
            "stop",
            "camera",
            "slot",
            "odometer_mm",
            "offset_x_px",
            "offset_y_px",
            "camera_dx_px",
            "camera_dy_px",
            "column_dx_px",
            "column_dy_px",
            "predicted_dx_px",
            "column_peak",
            "column_source",
        ],
        run.images.iter().map(|r| {
            let cam = run.layout.camera_offsets.get(r.slot).copied().unwrap_or_default();
            let col = run.layout.column_offsets.get(r.stop).copied().unwrap_or_default();
            let step = columns.get(&r.stop);
            vec![
                r.image.clone(),
                r.stop.to_string(),
                r.camera.to_string(),
                r.slot.to_string(),
                r.odometer_mm.to_string(),
                f3(cam.dx + col.dx),
                f3(cam.dy + col.dy),
                f3(cam.dx),
                f3(cam.dy),
                opt(step.map(|c| f3(c.dx / s))),
                opt(step.map(|c| f3(c.dy / s))),
                opt(step.map(|c| f3(c.predicted_dx / s))),
                opt(step.map(|c| format!("{:.4}", c.peak))),
                step.map_or_else(
                    || if r.stop == 0 { "origin".into() } else { String::new() },
                    |c| {
                        serde_json::to_value(c.source)
                            .ok()
                            .and_then(|v| v.as_str().map(str::to_string))
                            .unwrap_or_default()
                    },
                ),
            ]
        }),
    )
}

/// `metrics.json`.
#[derive(Debug, Serialize)]
pub struct Metrics {
    /// Images found, analysed, skipped, discarded, unmatched.
    pub images: ImageCounts,
    /// Fruit observations kept and candidates rejected by reason.
    pub observations: Observations,
    /// Row results.
    pub fruit: usize,
    /// Trusses found.
    pub trusses: usize,
    /// Ribbons found.
    pub ribbons: usize,
    /// Plots (including plot 0 before the first ribbon).
    pub plots: usize,
    /// Row length covered, pixels and millimetres at the plants.
    pub row_length_px: f64,
    /// See `row_length_px`.
    pub row_length_mm: f64,
    /// Registration summary.
    pub registration: RegistrationSummary,
    /// Post-harvest comparison, with `--post`.
    pub harvest: Option<HarvestSummary>,
    /// Radius vs weight, with `--weights`.
    pub radius_vs_weight: Option<Correlation>,
    /// Seconds and images/s of this invocation.
    pub elapsed_s: f64,
    /// Images analysed per second by this invocation (whole command).
    pub images_per_s: f64,
}

/// Image counts.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, Default, PartialEq)]
pub struct ImageCounts {
    /// Analysed.
    pub analysed: usize,
    /// Skipped (unreadable, no depth, no intrinsics).
    pub skipped: usize,
    /// Of cameras not kept.
    pub discarded: usize,
    /// Names the pattern does not read.
    pub unmatched: usize,
    /// Stops.
    pub stops: usize,
}

/// Observation counts.
#[derive(Debug, Serialize, Default)]
pub struct Observations {
    /// Fruit observations kept (before merging across images).
    pub fruit: usize,
    /// Ribbon observations.
    pub ribbons: usize,
    /// Rejected candidates by reason.
    pub rejected: BTreeMap<String, usize>,
}

/// Registration summary.
#[derive(Debug, Serialize)]
pub struct RegistrationSummary {
    /// Scale of the registration images.
    pub scale: f64,
    /// Camera offsets in the column frame, camera pixels, slot order.
    pub camera_offsets_px: Vec<[f64; 2]>,
    /// Vertical pairs registered / tried.
    pub vertical_registered: usize,
    /// See `vertical_registered`.
    pub vertical_pairs: usize,
    /// Columns registered / predicted from the odometer.
    pub columns_registered: usize,
    /// See `columns_registered`.
    pub columns_predicted: usize,
    /// Median column peak.
    pub median_column_peak: Option<f64>,
}

/// Harvest summary.
#[derive(Debug, Serialize)]
pub struct HarvestSummary {
    /// How the post-harvest row was aligned.
    pub alignment: HarvestAlignment,
    /// Trusses harvested.
    pub harvested_trusses: usize,
    /// Fruit in them.
    pub harvested_fruit: usize,
    /// Post-harvest row: fruit and trusses.
    pub post_fruit: usize,
    /// See `post_fruit`.
    pub post_trusses: usize,
}

/// The summary of a run.
pub fn metrics(
    run: &RowRun,
    counts: ImageCounts,
    harvest: Option<HarvestSummary>,
    corr: Option<Correlation>,
    elapsed_s: f64,
    analysed_now: usize,
) -> Metrics {
    let mut obs = Observations::default();
    for r in &run.images {
        obs.fruit += r.fruit.len();
        obs.ribbons += r.ribbons.len();
        for (k, v) in &r.rejected {
            let key =
                serde_json::to_value(k).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default();
            *obs.rejected.entry(key).or_insert(0) += v;
        }
    }
    let mut peaks: Vec<f64> =
        run.columns.iter().filter(|c| c.source == OffsetSource::Registered).map(|c| c.peak).collect();
    peaks.sort_by(f64::total_cmp);
    let row_length_px =
        run.layout.column_offsets.iter().map(|o| o.dx).fold(0.0, f64::max) + f64::from(run.image_size.0);
    Metrics {
        images: counts,
        observations: obs,
        fruit: run.result.fruit.len(),
        trusses: run.result.trusses.len(),
        ribbons: run.result.ribbons.len(),
        plots: run.result.plots.len(),
        row_length_px,
        row_length_mm: row_length_px / run.px_per_mm,
        registration: RegistrationSummary {
            scale: run.scale,
            camera_offsets_px: run.layout.camera_offsets.iter().map(|o| [o.dx, o.dy]).collect(),
            vertical_registered: run
                .vertical
                .iter()
                .flatten()
                .filter(|p| p.source == OffsetSource::Registered)
                .count(),
            vertical_pairs: run.vertical.iter().map(Vec::len).sum(),
            columns_registered: run.columns.iter().filter(|c| c.source == OffsetSource::Registered).count(),
            columns_predicted: run.columns.iter().filter(|c| c.source == OffsetSource::Predicted).count(),
            median_column_peak: peaks.get(peaks.len() / 2).copied(),
        },
        harvest,
        radius_vs_weight: corr,
        elapsed_s,
        images_per_s: analysed_now as f64 / elapsed_s.max(1e-9),
    }
}

impl Metrics {
    /// The run's one-line report (after `row: `).
    pub fn line(&self, out: &Path) -> String {
        let harvested = self.harvest.as_ref().map(|h| h.harvested_trusses);
        let counts = [self.fruit, self.trusses, self.ribbons, self.plots];
        format!(
            "{}; {:.1}s ({:.1} images/s); results in {}",
            super::summary::counts_line(&self.images, counts, harvested, self.radius_vs_weight),
            self.elapsed_s,
            self.images_per_s,
            out.display()
        )
    }
}

/// Writes `metrics.json`.
pub fn write_metrics(out: &Path, m: &Metrics) -> anyhow::Result<()> {
    write_atomic(&out.join("metrics.json"), &serde_json::to_vec_pretty(m)?)
}

/// Reads `plot,weight` rows (a header line is skipped when its weight is not a number).
pub fn read_weights(path: &Path) -> anyhow::Result<BTreeMap<usize, f64>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut out = BTreeMap::new();
    for (i, line) in text.lines().enumerate() {
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.iter().all(|f| f.is_empty()) || line.trim_start().starts_with('#') {
            continue;
        }
        let parsed = match fields.as_slice() {
            [plot, weight, ..] => {
                plot.parse::<usize>().ok().zip(weight.parse::<f64>().ok().filter(|w| w.is_finite()))
            }
            _ => None,
        };
        match parsed {
            Some((p, w)) => {
                out.insert(p, w);
            }
            None if i == 0 => {}
            None => anyhow::bail!("{}:{}: expected `plot,weight`, got '{line}'", path.display(), i + 1),
        }
    }
    Ok(out)
}

//! The summary over the rows of a `--rows` run or a merge, read back from the rows' own
//! outputs (so an unsharded run and a merge of shards derive it from the same bytes):
//! `rows.csv` (one line per row), `plots.csv` (every row's plots, a `row` column first) and
//! `field.json` (totals, and Pearson's r of plot radius against weight over every plot of
//! every row — the seed's r over 308 plots is such a figure).

use std::path::Path;

use anyhow::Context;
use cutpose_core::phenotype::assemble::correlate_plots;
use cutpose_core::phenotype::plots::{Correlation, PlotStats};
use serde::{Deserialize, Serialize};

use super::outputs::ImageCounts;
use crate::score::journal::write_atomic;

/// The summary's file names in the output folder.
pub const SUMMARY_FILES: [&str; 3] = ["rows.csv", "plots.csv", "field.json"];

/// Harvest totals.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct HarvestTotals {
    /// Trusses harvested.
    pub harvested_trusses: usize,
    /// Fruit in them.
    pub harvested_fruit: usize,
}

/// What the summary reads from a row's `metrics.json`.
#[derive(Debug, Deserialize)]
struct RowMetrics {
    images: ImageCounts,
    fruit: usize,
    trusses: usize,
    ribbons: usize,
    plots: usize,
    row_length_mm: f64,
    harvest: Option<HarvestTotals>,
}

/// `field.json`.
#[derive(Debug, Serialize)]
pub struct FieldSummary {
    /// Rows.
    pub rows: usize,
    /// Image counts over the rows.
    pub images: ImageCounts,
    /// Fruit over the rows.
    pub fruit: usize,
    /// Trusses over the rows.
    pub trusses: usize,
    /// Ribbons over the rows.
    pub ribbons: usize,
    /// Plots over the rows (each row's plot 0 included).
    pub plots: usize,
    /// Row length covered, summed, mm at the plants.
    pub row_length_mm: f64,
    /// Harvest totals over the rows that have a post-harvest run (`None` when none has).
    pub harvest: Option<HarvestTotals>,
    /// Plot radius against weight over every plot with a weight (`plots.csv`'s rounded
    /// radii; the rule of `correlate_plots`).
    pub radius_vs_weight: Option<Correlation>,
}

impl FieldSummary {
    /// The one-line report.
    pub fn line(&self) -> String {
        let harvested = self.harvest.map(|h| h.harvested_trusses);
        counts_line(
            &self.images,
            [self.fruit, self.trusses, self.ribbons, self.plots],
            harvested,
            self.radius_vs_weight,
        )
    }
}

/// The counts of a one-line report, a row's or the field's: "N images (S skipped), F fruit
/// in T trusses, R ribbons → P plots[, H trusses harvested][, radius vs weight r = …]".
pub(super) fn counts_line(
    images: &ImageCounts,
    [fruit, trusses, ribbons, plots]: [usize; 4],
    harvested_trusses: Option<usize>,
    radius_vs_weight: Option<Correlation>,
) -> String {
    format!(
        "{} images ({} skipped), {fruit} fruit in {trusses} trusses, {ribbons} ribbons → {plots} plots{}{}",
        images.analysed,
        images.skipped,
        harvested_trusses.map_or_else(String::new, |h| format!(", {h} trusses harvested")),
        radius_vs_weight.map_or_else(String::new, |c| format!(
            ", radius vs weight r = {:.2} (p = {:.2e}, n = {})",
            c.r, c.p, c.n
        )),
    )
}

fn read_metrics(row_out: &Path) -> anyhow::Result<RowMetrics> {
    let path = row_out.join("metrics.json");
    let text = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_slice(&text).with_context(|| format!("reading {}", path.display()))
}

fn add(a: &mut ImageCounts, b: &ImageCounts) {
    a.analysed += b.analysed;
    a.skipped += b.skipped;
    a.discarded += b.discarded;
    a.unmatched += b.unmatched;
    a.stops += b.stops;
}

/// `rows.csv` and the totals of `field.json` but the correlation.
fn rows_table(out: &Path, rows: &[String]) -> anyhow::Result<(Vec<u8>, FieldSummary)> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record([
        "row",
        "images",
        "skipped",
        "discarded",
        "unmatched",
        "stops",
        "fruit",
        "trusses",
        "ribbons",
        "plots",
        "harvested_trusses",
        "harvested_fruit",
        "row_length_mm",
    ])?;
    let mut s = FieldSummary {
        rows: rows.len(),
        images: ImageCounts::default(),
        fruit: 0,
        trusses: 0,
        ribbons: 0,
        plots: 0,
        row_length_mm: 0.0,
        harvest: None,
        radius_vs_weight: None,
    };
    for row in rows {
        let m = read_metrics(&out.join(row))?;
        let i = &m.images;
        let opt = |v: Option<usize>| v.map_or_else(String::new, |v| v.to_string());
        w.write_record([
            row.clone(),
            i.analysed.to_string(),
            i.skipped.to_string(),
            i.discarded.to_string(),
            i.unmatched.to_string(),
            i.stops.to_string(),
            m.fruit.to_string(),
            m.trusses.to_string(),
            m.ribbons.to_string(),
            m.plots.to_string(),
            opt(m.harvest.map(|h| h.harvested_trusses)),
            opt(m.harvest.map(|h| h.harvested_fruit)),
            format!("{:.3}", m.row_length_mm),
        ])?;
        add(&mut s.images, i);
        (s.fruit, s.trusses, s.ribbons, s.plots) =
            (s.fruit + m.fruit, s.trusses + m.trusses, s.ribbons + m.ribbons, s.plots + m.plots);
        s.row_length_mm += m.row_length_mm;
        if let Some(h) = m.harvest {
            let t = s.harvest.get_or_insert_with(HarvestTotals::default);
            t.harvested_trusses += h.harvested_trusses;
            t.harvested_fruit += h.harvested_fruit;
        }
    }
    Ok((w.into_inner().context("writing rows.csv")?, s))
}

/// The rows' `plots.csv` as one, a `row` column first, and the plots read back.
fn plots_table(out: &Path, rows: &[String]) -> anyhow::Result<(Vec<u8>, Vec<PlotStats>)> {
    let mut w = csv::Writer::from_writer(Vec::new());
    let mut header: Option<csv::StringRecord> = None;
    let mut plots = Vec::new();
    for row in rows {
        let path = out.join(row).join("plots.csv");
        let mut r = csv::Reader::from_path(&path).with_context(|| format!("reading {}", path.display()))?;
        let h = r.headers().with_context(|| format!("reading {}", path.display()))?.clone();
        match &header {
            Some(first) if first != &h => {
                anyhow::bail!("{}: other columns than the first row's", path.display())
            }
            Some(_) => {}
            None => {
                w.write_record(std::iter::once("row").chain(h.iter()))?;
                header = Some(h.clone());
            }
        }
        for rec in r.records() {
            let rec = rec.with_context(|| format!("reading {}", path.display()))?;
            plots.push(
                rec.deserialize::<PlotStats>(Some(&h))
                    .with_context(|| format!("reading {}", path.display()))?,
            );
            w.write_record(std::iter::once(row.as_str()).chain(rec.iter()))?;
        }
    }
    Ok((w.into_inner().context("writing plots.csv")?, plots))
}

/// Writes `rows.csv`, `plots.csv` and `field.json` for the complete rows `rows` under `out`.
pub fn write(out: &Path, rows: &[String]) -> anyhow::Result<FieldSummary> {
    let (rows_csv, mut s) = rows_table(out, rows)?;
    let (plots_csv, plots) = plots_table(out, rows)?;
    s.radius_vs_weight = correlate_plots(&plots);
    write_atomic(&out.join(SUMMARY_FILES[0]), &rows_csv)?;
    write_atomic(&out.join(SUMMARY_FILES[1]), &plots_csv)?;
    write_atomic(&out.join(SUMMARY_FILES[2]), &serde_json::to_vec_pretty(&s)?)?;
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use cutpose_core::phenotype::plots::pearson;

    fn row(
        out: &Path,
        name: &str,
        harvest: Option<(usize, usize)>,
        plots: &[(usize, f64, Option<f64>, f64)],
    ) {
        let dir = out.join(name);
        std::fs::create_dir_all(&dir).expect("dir");
        let harvest = harvest.map(|(t, f)| {
            serde_json::json!({"alignment": {}, "harvested_trusses": t, "harvested_fruit": f, "post_fruit": 1})
        });
        let m = serde_json::json!({
            "images": {"analysed": 6, "skipped": 1, "discarded": 2, "unmatched": 0, "stops": 2},
            "fruit": 10, "trusses": 3, "ribbons": 2, "plots": plots.len(), "row_length_mm": 1000.25,
            "harvest": harvest, "elapsed_s": 1.0,
        });
        std::fs::write(dir.join("metrics.json"), m.to_string()).expect("metrics");
        let mut csv = String::from(
            "plot,start_x_px,end_x_px,fruit,trusses,mean_radius_mm,median_radius_mm,harvested_trusses,\
             harvested_fruit,harvested_mean_radius_mm,harvested_median_radius_mm,weight\n",
        );
        for (p, r, hr, w) in plots {
            let h = hr.map_or_else(|| ",,,".to_string(), |hr| format!("1,2,{hr:.3},{hr:.3}"));
            csv += &format!("{p},0.000,1.000,3,1,{r:.3},{r:.3},{h},{w}\n");
        }
        std::fs::write(dir.join("plots.csv"), csv).expect("plots");
    }

    #[test]
    fn the_summary_adds_the_rows_and_correlates_every_plot() {
        let out = std::env::temp_dir().join(format!("cutpose-field-summary-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        // Row a without harvest (its radii count), row b with (its harvested radii count).
        row(&out, "a", None, &[(0, 28.0, None, 90.0), (1, 31.5, None, 130.0)]);
        row(&out, "b", Some((2, 7)), &[(0, 50.0, Some(29.0), 100.0), (1, 50.0, Some(36.25), 190.0)]);
        let s = write(&out, &["a".into(), "b".into()]).expect("summary");
        assert_eq!(
            (s.rows, s.images.analysed, s.images.skipped, s.fruit, s.plots, s.row_length_mm),
            (2, 12, 2, 20, 4, 2000.5)
        );
        assert_eq!(s.harvest, Some(HarvestTotals { harvested_trusses: 2, harvested_fruit: 7 }));
        let want = pearson(&[28.0, 31.5, 29.0, 36.25], &[90.0, 130.0, 100.0, 190.0]).expect("r");
        assert_eq!(s.radius_vs_weight, Some(want));
        let plots = std::fs::read_to_string(out.join("plots.csv")).expect("plots.csv");
        assert!(plots.starts_with("row,plot,start_x_px,"), "{plots}");
        assert_eq!(plots.lines().nth(3), Some("b,0,0.000,1.000,3,1,50.000,50.000,1,2,29.000,29.000,100"));
        let rows = std::fs::read_to_string(out.join("rows.csv")).expect("rows.csv");
        assert_eq!(rows.lines().nth(1), Some("a,6,1,2,0,2,10,3,2,2,,,1000.250"));
        assert_eq!(rows.lines().nth(2), Some("b,6,1,2,0,2,10,3,2,2,2,7,1000.250"));
        let _ = std::fs::remove_dir_all(&out);
    }
}

//! Charts of a `cutpose score --gt` run, as PNG: the precision–recall curve of each class
//! at IoU 0.5 and histograms of the cut-pose errors.
//!
//! plotters draws into an RGB buffer of ours (its bitmap backend without its encoder,
//! which would pull in a second version of `image`); `image` encodes the PNG and
//! [`write_atomic`] puts it in place. Text comes from [`fonts`]; without a font the same
//! charts are drawn with no caption, tick labels or legend.

use std::path::{Path, PathBuf};

use anyhow::Context;
use cutpose_core::eval::coco_eval::{CocoEvaluation, IouType, evaluate_coco};
use cutpose_core::eval::cut_pose::cut_pose_errors;
use cutpose_core::eval::matching::match_dataset;
use cutpose_core::eval::{EvalConfig, ImageEval, Report};
use image::RgbImage;
use plotters::chart::{ChartContext, MeshStyle};
use plotters::coord::{CoordTranslate, Shift};
use plotters::prelude::*;

use super::fonts;
use super::journal::write_atomic;

/// Chart size, pixels.
const SIZE_PX: (u32, u32) = (800, 600);

/// One class's curve: its name and `(recall, precision)` points.
pub type PrCurve = (String, Vec<(f64, f64)>);

/// The 101-point interpolated precision of each class at the IoU threshold `iou`
/// (`precision[t][k][r]` against the recall thresholds), −1 entries (no ground truth)
/// skipped, so a class without ground truth has no points. `name_of` names a class id.
pub fn pr_curves(eval: &CocoEvaluation, iou: f64, name_of: &dyn Fn(usize) -> String) -> Vec<PrCurve> {
    let Some(t) = eval.iou_index(iou) else { return Vec::new() };
    eval.class_ids
        .iter()
        .zip(&eval.precision[t])
        .map(|(&id, precision)| {
            let points = eval
                .params
                .recall_thresholds
                .iter()
                .zip(precision)
                .filter(|(_, p)| **p >= 0.0)
                .map(|(&r, &p)| (r, p))
                .collect();
            (name_of(id), points)
        })
        .collect()
}

/// Writes the precision–recall curves of `curves` (classes without points are left out)
/// to `path` as PNG; the legend gives each curve's mean precision (its AP when the points
/// are COCO's 101 recall thresholds).
pub fn write_pr_curves(path: &Path, curves: &[PrCurve], title: &str) -> anyhow::Result<()> {
    let image = render(|area, text| draw_pr_curves(area, curves, title, text))?;
    write_png(path, &image)
}

/// Writes a histogram of `values` (non-finite ones left out) in `bins` equal bins from 0
/// (or the smallest value, when negative) to the largest, with the mean marked, to `path`
/// as PNG.
pub fn write_histogram(
    path: &Path,
    title: &str,
    x_label: &str,
    values: &[f64],
    bins: usize,
) -> anyhow::Result<()> {
    let image = render(|area, text| draw_histogram(area, title, x_label, values, bins, text))?;
    write_png(path, &image)
}

/// The plots of an evaluated run, under `dir`: `pr_curve.png` always; the cut-pose error
/// histograms when `report` has cut-pose errors. Returns the files written.
///
/// The COCO evaluation is run again here because [`Report`] keeps only its summary; it is
/// cheap next to the scoring itself.
pub fn write_score_plots(
    dir: &Path,
    images: &[ImageEval],
    report: &Report,
    config: &EvalConfig,
) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut written = Vec::new();
    let class_ids: Vec<usize> = report.bbox.per_class.iter().map(|c| c.class_id).collect();
    let eval = evaluate_coco(images, &class_ids, IouType::Bbox, &config.coco)
        .map_err(|e| anyhow::anyhow!("evaluation failed: {e}"))?;
    let name_of = |id: usize| {
        report
            .rows
            .iter()
            .find(|r| r.class_id == Some(id))
            .map_or_else(|| format!("class{id}"), |r| r.name.clone())
    };
    let path = dir.join("pr_curve.png");
    write_pr_curves(
        &path,
        &pr_curves(&eval, 0.5, &name_of),
        "Precision-recall, box IoU 0.5 (COCO, 101 points)",
    )?;
    written.push(path);

    if report.cut_pose.is_some() {
        let matches = match_dataset(images, &config.matching);
        let errors = cut_pose_errors(images, &matches);
        let column = |f: fn(&cutpose_core::eval::cut_pose::CutPoseError) -> f64| -> Vec<f64> {
            errors.iter().map(f).filter(|v| v.is_finite()).collect()
        };
        let histograms = [
            ("cut_point_error_mm.png", "Cut-point position error", "error (mm)", column(|e| e.position_mm)),
            ("direction_error_deg.png", "Pedicel direction error", "error (°)", column(|e| e.direction_deg)),
            ("yaw_error_deg.png", "Yaw error", "|yaw error| (°)", column(|e| e.yaw_deg)),
            ("pitch_error_deg.png", "Pitch error", "|pitch error| (°)", column(|e| e.pitch_deg)),
        ];
        for (file, title, x_label, values) in histograms {
            if values.is_empty() {
                continue;
            }
            let path = dir.join(file);
            write_histogram(&path, title, x_label, &values, default_bins(values.len()))?;
            written.push(path);
        }
    }
    Ok(written)
}

/// √n bins, kept between 5 and 30.
fn default_bins(n: usize) -> usize {
    ((n as f64).sqrt().ceil() as usize).clamp(5, 30)
}

pub(crate) type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
pub(crate) type DrawError = Box<dyn std::error::Error + Send + Sync>;
pub(crate) type DrawResult = Result<(), DrawError>;

/// Draws with `draw(area, text)` on a white canvas and returns the picture; `text` says
/// whether a font is available.
pub(crate) fn render(draw: impl FnOnce(&Area<'_>, bool) -> DrawResult) -> anyhow::Result<RgbImage> {
    let (w, h) = SIZE_PX;
    let mut buf = vec![255u8; w as usize * h as usize * 3];
    {
        let area = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        draw(&area, fonts::plot_text()).map_err(|e| anyhow::anyhow!("drawing a chart: {e}"))?;
        area.present().map_err(|e| anyhow::anyhow!("drawing a chart: {e}"))?;
    }
    RgbImage::from_raw(w, h, buf).context("chart buffer of the wrong size")
}

pub(crate) fn write_png(path: &Path, image: &RgbImage) -> anyhow::Result<()> {
    let mut bytes = Vec::new();
    image.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png).context("encoding PNG")?;
    write_atomic(path, &bytes).with_context(|| format!("writing {}", path.display()))
}

/// A chart builder on `area`, filled white first, with the charts' margin and (with
/// `text`) the caption `title` and room for the axes' labels.
pub(crate) fn chart_on<'a, 'b, 'c>(
    area: &'a Area<'c>,
    title: &str,
    text: bool,
) -> Result<ChartBuilder<'a, 'b, BitMapBackend<'c>>, DrawError> {
    area.fill(&WHITE)?;
    let mut builder = ChartBuilder::on(area);
    builder.margin(20);
    if text {
        builder.caption(title, (fonts::PLOT_FAMILY, 22)).x_label_area_size(45).y_label_area_size(55);
    }
    Ok(builder)
}

/// The axes' descriptions `x` and `y` and the tick labels' font, with `text`.
pub(crate) fn describe_axes<X: Ranged, Y: Ranged>(
    mesh: &mut MeshStyle<'_, '_, X, Y, BitMapBackend<'_>>,
    x: &str,
    y: &str,
    text: bool,
) {
    if text {
        mesh.x_desc(x).y_desc(y).label_style((fonts::PLOT_FAMILY, 14));
    }
}

/// The series' legend at `position`, on a translucent white box.
pub(crate) fn draw_legend<'a, 'b: 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, BitMapBackend<'b>, CT>,
    position: SeriesLabelPosition,
) -> DrawResult {
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font((fonts::PLOT_FAMILY, 16))
        .draw()?;
    Ok(())
}

fn draw_pr_curves(area: &Area<'_>, curves: &[PrCurve], title: &str, text: bool) -> DrawResult {
    let mut chart = chart_on(area, title, text)?.build_cartesian_2d(0f64..1f64, 0f64..1.02f64)?;
    let mut mesh = chart.configure_mesh();
    mesh.x_labels(11).y_labels(11);
    describe_axes(&mut mesh, "Recall", "Precision", text);
    mesh.draw()?;
    let mut labelled = false;
    for (i, (name, points)) in curves.iter().filter(|(_, p)| !p.is_empty()).enumerate() {
        let colour = Palette99::pick(i).to_rgba();
        let ap = points.iter().map(|(_, p)| p).sum::<f64>() / points.len() as f64;
        chart
            .draw_series(LineSeries::new(points.iter().copied(), colour.stroke_width(2)))?
            .label(format!("{name}  AP50 {ap:.3}"))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2)));
        labelled = true;
    }
    if text && labelled {
        draw_legend(&mut chart, SeriesLabelPosition::LowerLeft)?;
    }
    Ok(())
}

/// Counts of `values` in `bins` equal bins over `[lo, hi]`; the last bin is closed.
fn bin_counts(values: &[f64], lo: f64, hi: f64, bins: usize) -> Vec<usize> {
    let mut counts = vec![0usize; bins];
    let width = (hi - lo) / bins as f64;
    for v in values.iter().filter(|v| v.is_finite()) {
        let i = (((v - lo) / width).floor().max(0.0) as usize).min(bins - 1);
        counts[i] += 1;
    }
    counts
}

fn draw_histogram(
    area: &Area<'_>,
    title: &str,
    x_label: &str,
    values: &[f64],
    bins: usize,
    text: bool,
) -> DrawResult {
    let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    let bins = bins.max(1);
    let lo = finite.iter().copied().fold(0.0, f64::min);
    let max = finite.iter().copied().fold(lo, f64::max);
    // A single value (or none) still gets a bar of some width.
    let hi = if max > lo { max } else { lo + 1.0 };
    let counts = bin_counts(&finite, lo, hi, bins);
    let top = counts.iter().copied().max().unwrap_or(0).max(1) as u32;
    // Integer counts on an integer axis, with a little headroom for the legend.
    let y_max = top + top / 8 + 1;
    let width = (hi - lo) / bins as f64;

    let caption = format!("{title} (n = {})", finite.len());
    let mut chart = chart_on(area, &caption, text)?.build_cartesian_2d(lo..hi, 0u32..y_max)?;
    let mut mesh = chart.configure_mesh();
    mesh.disable_x_mesh().light_line_style(WHITE).y_labels((y_max as usize + 1).min(11));
    describe_axes(&mut mesh, x_label, "count", text);
    mesh.draw()?;
    let fill = RGBColor(70, 110, 190);
    chart.draw_series(counts.iter().enumerate().map(|(i, &c)| {
        let x0 = lo + i as f64 * width;
        Rectangle::new([(x0, 0), (x0 + width, c as u32)], fill.mix(0.75).filled())
    }))?;
    chart.draw_series(counts.iter().enumerate().filter(|(_, c)| **c > 0).map(|(i, &c)| {
        let x0 = lo + i as f64 * width;
        Rectangle::new([(x0, 0), (x0 + width, c as u32)], fill.stroke_width(1))
    }))?;
    if !finite.is_empty() {
        let mean = finite.iter().sum::<f64>() / finite.len() as f64;
        chart
            .draw_series(LineSeries::new([(mean, 0), (mean, y_max)], RED.stroke_width(2)))?
            .label(format!("mean {mean:.2}"))
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED.stroke_width(2)));
        if text {
            draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        }
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("cutpose-plots-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn non_white(image: &RgbImage) -> usize {
        image.pixels().filter(|p| p.0 != [255, 255, 255]).count()
    }

    #[test]
    fn bins_cover_the_range_and_close_the_last() {
        assert_eq!(bin_counts(&[0.0, 0.5, 1.0, 1.5, 2.0, f64::NAN], 0.0, 2.0, 2), vec![2, 3]);
        assert_eq!(bin_counts(&[-1.0, 5.0], 0.0, 1.0, 4), vec![1, 0, 0, 1]);
        assert_eq!(default_bins(1), 5);
        assert_eq!(default_bins(100), 10);
        assert_eq!(default_bins(10_000), 30);
    }

    #[test]
    fn pr_curves_skip_undefined_entries() {
        let params = cutpose_core::eval::CocoParams {
            recall_thresholds: vec![0.0, 0.5, 1.0],
            iou_thresholds: vec![0.5, 0.75],
            ..Default::default()
        };
        let eval = CocoEvaluation {
            iou_type: IouType::Bbox,
            params,
            class_ids: vec![0, 3],
            num_gt: vec![2, 0],
            precision: vec![vec![vec![1.0, 0.5, 0.0], vec![-1.0; 3]], vec![vec![0.0; 3], vec![-1.0; 3]]],
            recall: vec![vec![1.0, -1.0], vec![0.0, -1.0]],
        };
        let curves = pr_curves(&eval, 0.5, &|id| format!("c{id}"));
        assert_eq!(curves.len(), 2);
        assert_eq!(curves[0], ("c0".to_string(), vec![(0.0, 1.0), (0.5, 0.5), (1.0, 0.0)]));
        assert!(curves[1].1.is_empty());
        assert!(pr_curves(&eval, 0.6, &|id| format!("c{id}")).is_empty());
    }

    #[test]
    fn charts_draw_without_text() {
        // The path taken when no font is found: nothing may need a font.
        let curves = vec![("tomato".to_string(), vec![(0.0, 1.0), (0.5, 0.8), (1.0, 0.2)])];
        let pr = render(|a, _| draw_pr_curves(a, &curves, "t", false)).unwrap();
        let hist = render(|a, _| draw_histogram(a, "t", "mm", &[1.0, 2.0, 2.5, 9.0], 5, false)).unwrap();
        assert!(non_white(&pr) > 1000);
        assert!(non_white(&hist) > 1000);
        // An empty or constant histogram still draws.
        render(|a, _| draw_histogram(a, "t", "mm", &[], 5, false)).unwrap();
        render(|a, _| draw_histogram(a, "t", "mm", &[3.0, 3.0], 5, false)).unwrap();
    }

    #[test]
    fn charts_written_as_png() {
        let dir = temp_dir("png");
        let curves = vec![
            (
                "ripe".to_string(),
                (0..=100).map(|r| (r as f64 / 100.0, 1.0 - (r as f64 / 100.0).powi(3))).collect(),
            ),
            ("unripe".to_string(), vec![(0.0, 0.7), (0.4, 0.6), (0.41, 0.0)]),
            ("none".to_string(), Vec::new()),
        ];
        let pr = dir.join("pr.png");
        write_pr_curves(&pr, &curves, "Precision-recall").unwrap();
        let hist = dir.join("hist.png");
        let values: Vec<f64> = (0..50).map(|i| (i as f64 * 0.37).sin().abs() * 6.0).collect();
        write_histogram(&hist, "Yaw error", "|yaw error| (°)", &values, 10).unwrap();
        for p in [&pr, &hist] {
            let img = image::open(p).unwrap().to_rgb8();
            assert_eq!(img.dimensions(), SIZE_PX);
            assert!(non_white(&img) > 1000);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}

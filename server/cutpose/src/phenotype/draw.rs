//! `row.png`: the row mosaic (the cached registration images pasted at their offsets,
//! downscaled to at most `MAX_MOSAIC_W` wide, one image in memory at a time) with fruit
//! circles, truss boxes (orange when harvested) and plot boundaries; `plots.png`: the
//! per-plot mean radius as bars (harvested fruit beside all fruit).

use std::path::Path;

use image::{GrayImage, Rgb, RgbImage};
use imageproc::drawing::{draw_filled_rect_mut, draw_hollow_circle_mut, draw_hollow_rect_mut};
use imageproc::rect::Rect;
use plotters::prelude::*;

use super::analyse::read_cached;
use super::rowrun::RowRun;
use crate::score::plots::{Area, DrawResult, chart_on, describe_axes, draw_legend, render, write_png};

/// Widest mosaic, pixels.
const MAX_MOSAIC_W: f64 = 8000.0;

/// Writes the mosaic.
pub fn write_mosaic(path: &Path, run: &RowRun, cache: &Path) -> anyhow::Result<()> {
    let (w, h) = (f64::from(run.image_size.0), f64::from(run.image_size.1));
    let l = &run.layout;
    let place = |r: &super::records::ImageRecord| {
        let c = l.column_offsets.get(r.stop).copied().unwrap_or_default();
        let k = l.camera_offsets.get(r.slot).copied().unwrap_or_default();
        (c.dx + k.dx, c.dy + k.dy)
    };
    let min_y = run.images.iter().map(|r| place(r).1).fold(0.0, f64::min);
    let max_x = run.images.iter().map(|r| place(r).0).fold(0.0, f64::max) + w;
    let max_y = run.images.iter().map(|r| place(r).1).fold(0.0, f64::max) + h;
    let m = run.scale.min(MAX_MOSAIC_W / max_x.max(1.0));
    let (mw, mh) = (((max_x * m).ceil() as u32).max(1), (((max_y - min_y) * m).ceil() as u32).max(1));
    let mut mosaic = RgbImage::new(mw, mh);
    let (tw, th) = (((w * m).round() as u32).max(1), ((h * m).round() as u32).max(1));
    for r in &run.images {
        let Ok(img) = read_cached(cache, &r.image) else { continue };
        let small: GrayImage =
            image::imageops::resize(&img.to_gray8(), tw, th, image::imageops::FilterType::Triangle);
        let (x, y) = place(r);
        let (x0, y0) = ((x * m).round() as i64, ((y - min_y) * m).round() as i64);
        for (px, py, p) in small.enumerate_pixels() {
            let (mx, my) = (x0 + i64::from(px), y0 + i64::from(py));
            if mx >= 0 && my >= 0 && (mx as u32) < mw && (my as u32) < mh {
                let v = p.0[0];
                let old = mosaic.get_pixel(mx as u32, my as u32).0[0];
                let g = v.max(old);
                mosaic.put_pixel(mx as u32, my as u32, Rgb([g, g, g]));
            }
        }
    }
    // Row frame (y up from the first image's bottom) → mosaic pixels.
    let to_px = |x: f64, y: f64| (x * m, (l.first_height_px - y - min_y) * m);
    for t in &run.result.trusses {
        let (x0, y0) = to_px(t.x_min_px, t.y_max_px);
        let (x1, y1) = to_px(t.x_max_px, t.y_min_px);
        let colour = if t.harvested == Some(true) { Rgb([255, 140, 0]) } else { Rgb([240, 220, 30]) };
        let rect =
            Rect::at(x0 as i32, y0 as i32).of_size(((x1 - x0).max(1.0)) as u32, ((y1 - y0).max(1.0)) as u32);
        draw_hollow_rect_mut(&mut mosaic, rect, colour);
    }
    for f in &run.result.fruit {
        let (x, y) = to_px(f.x_px, f.y_px);
        draw_hollow_circle_mut(
            &mut mosaic,
            (x as i32, y as i32),
            ((f.r_px * m).round() as i32).max(1),
            Rgb([230, 30, 30]),
        );
    }
    for r in &run.result.ribbons {
        let (x, _) = to_px(r.x_px, 0.0);
        let width = ((3.0 * m).round() as u32).max(2);
        draw_filled_rect_mut(
            &mut mosaic,
            Rect::at(x as i32 - width as i32 / 2, 0).of_size(width, mh),
            Rgb([40, 110, 255]),
        );
    }
    write_png(path, &mosaic)
}

/// Writes the per-plot bar chart.
pub fn write_plot_chart(path: &Path, run: &RowRun) -> anyhow::Result<()> {
    let image = render(|area, text| draw_bars(area, run, text))?;
    write_png(path, &image)
}

fn draw_bars(area: &Area<'_>, run: &RowRun, text: bool) -> DrawResult {
    let plots = &run.result.plots;
    let n = plots.len().max(1);
    let top = plots
        .iter()
        .flat_map(|p| [p.mean_radius_mm, p.harvested_mean_radius_mm])
        .flatten()
        .fold(1.0f64, f64::max)
        * 1.15;
    let mut chart =
        chart_on(area, "Mean fruit radius per plot", text)?.build_cartesian_2d(0f64..n as f64, 0f64..top)?;
    let mut mesh = chart.configure_mesh();
    mesh.disable_x_mesh().x_labels(n.min(30)).x_label_formatter(&|x| format!("{}", x.floor() as i64));
    describe_axes(&mut mesh, "plot", "radius (mm)", text);
    mesh.draw()?;
    let all = RGBColor(70, 110, 190);
    let harvested = RGBColor(255, 140, 0);
    chart
        .draw_series(plots.iter().enumerate().filter_map(|(i, p)| {
            p.mean_radius_mm
                .map(|r| Rectangle::new([(i as f64 + 0.1, 0.0), (i as f64 + 0.48, r)], all.filled()))
        }))?
        .label("all fruit")
        .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 15, y + 5)], all.filled()));
    if plots.iter().any(|p| p.harvested_mean_radius_mm.is_some()) {
        chart
            .draw_series(plots.iter().enumerate().filter_map(|(i, p)| {
                p.harvested_mean_radius_mm.map(|r| {
                    Rectangle::new([(i as f64 + 0.52, 0.0), (i as f64 + 0.9, r)], harvested.filled())
                })
            }))?
            .label("harvested fruit")
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 15, y + 5)], harvested.filled()));
    }
    if text {
        draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    }
    Ok(())
}

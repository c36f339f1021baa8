//! Passes 2 and 3 over the cached registration images, then the row: vertical offsets on
//! a subset of stops, columns chained stop by stop (journaled; two columns in memory at a
//! time), then fruit, trusses, ribbons and plots in the row frame.

use std::collections::{BTreeMap, HashSet};
use std::path::Path;

use anyhow::Context;
use cutpose_core::phenotype::assemble::{RowParams, RowResult, assemble_row};
use cutpose_core::phenotype::chain::{
    ChainParams, PairResult, RigGeometry, camera_offsets, column_offset, row_layout, vertical_subset,
};
use cutpose_core::phenotype::register::{GrayF32, PhaseCorrelator};
use cutpose_core::phenotype::row::{ColumnImage, ImageObservations, RowLayout, compose_column};

use super::analyse::read_cached;
use super::records::{ColumnRecord, ImageRecord};
use crate::score::journal::Journal;

/// Row-level settings.
#[derive(Debug, Clone)]
pub struct RowConfig {
    /// Heights of the kept cameras, slot order (lowest first), millimetres.
    pub heights_mm: Vec<f64>,
    /// Distance from the cameras to the plants, metres.
    pub plant_distance_m: f64,
    /// Registration search and acceptance.
    pub chain: ChainParams,
    /// Ribbon observations closer than this are one ribbon, millimetres at the plants.
    pub ribbon_merge_mm: f64,
    /// Fruit merging and trusses.
    pub row: RowParams,
}

/// A registered and assembled row.
#[derive(Debug)]
pub struct RowRun {
    /// Analysed images, by stop then slot.
    pub images: Vec<ImageRecord>,
    /// Skipped images.
    pub skipped: Vec<ImageRecord>,
    /// Where each image sits.
    pub layout: RowLayout,
    /// Column registrations (stop ≥ 1).
    pub columns: Vec<ColumnRecord>,
    /// Vertical registrations, `[slot − 1][subset stop]`.
    pub vertical: Vec<Vec<PairResult>>,
    /// Scale of the registration images.
    pub scale: f64,
    /// Camera image size, pixels.
    pub image_size: (u32, u32),
    /// Camera pixels per millimetre at the plants.
    pub px_per_mm: f64,
    /// Fruit, trusses, ribbons, plots.
    pub result: RowResult,
}

/// The registration images of one stop, by slot.
fn stop_images(
    cache: &Path,
    by_stop: &BTreeMap<usize, Vec<&ImageRecord>>,
    stop: usize,
    slots: usize,
) -> anyhow::Result<Vec<Option<GrayF32>>> {
    let mut out = vec![None; slots];
    for r in by_stop.get(&stop).into_iter().flatten() {
        if r.slot < slots {
            out[r.slot] = Some(read_cached(cache, &r.image)?);
        }
    }
    Ok(out)
}

/// Registers and assembles a row whose images are journaled in `records`.
pub fn register_row(
    records: Vec<ImageRecord>,
    stops_mm: &[f64],
    out: &Path,
    cache: &Path,
    cfg: &RowConfig,
) -> anyhow::Result<RowRun> {
    let (mut images, skipped): (Vec<ImageRecord>, Vec<ImageRecord>) =
        records.into_iter().partition(|r| r.error.is_none());
    images.sort_by_key(|a| (a.stop, a.slot));
    let first = images.first().context("no image of the row could be analysed")?;
    let (w, h, focal, scale) = (first.width, first.height, first.focal_px, first.registration_scale);
    let geometry = RigGeometry {
        camera_heights_mm: cfg.heights_mm.clone(),
        plant_distance_m: cfg.plant_distance_m,
        focal_px: focal,
        scale,
    };
    let slots = cfg.heights_mm.len();
    let mut by_stop: BTreeMap<usize, Vec<&ImageRecord>> = BTreeMap::new();
    for r in images.iter().filter(|r| (r.width, r.height) == (w, h)) {
        by_stop.entry(r.stop).or_default().push(r);
    }
    let stops: Vec<usize> = by_stop.keys().copied().collect();
    let mut pc = PhaseCorrelator::new();

    // Vertical: a subset of stops, the median applied to all.
    let subset: Vec<Vec<Option<GrayF32>>> = vertical_subset(stops.len(), &cfg.chain)
        .iter()
        .map(|i| stop_images(cache, &by_stop, stops[*i], slots))
        .collect::<anyhow::Result<_>>()?;
    let subset_refs: Vec<Vec<Option<&GrayF32>>> =
        subset.iter().map(|s| s.iter().map(Option::as_ref).collect()).collect();
    let (cams, vertical) = camera_offsets(&mut pc, &subset_refs, &geometry, &cfg.chain);
    drop(subset);

    // Horizontal: stop by stop, journaled.
    let (rw, rh) = ((f64::from(w) * scale).round() as usize, (f64::from(h) * scale).round() as usize);
    let column = |stop: usize| -> anyhow::Result<ColumnImage> {
        let imgs = stop_images(cache, &by_stop, stop, slots)?;
        Ok(compose_column(&imgs.iter().map(Option::as_ref).collect::<Vec<_>>(), &cams, rw, rh))
    };
    let journal_path = out.join("columns.jsonl");
    let (mut journal, done) = Journal::<ColumnRecord>::open(&journal_path)?;
    let mut columns: BTreeMap<usize, ColumnRecord> = done.into_iter().map(|c| (c.stop, c)).collect();
    let odometer = |stop: usize| stops_mm.get(stop).copied().unwrap_or(0.0);
    let mut previous: Option<(usize, ColumnImage)> = None;
    for pair in stops.windows(2) {
        let (a, b) = (pair[0], pair[1]);
        if columns.contains_key(&b) {
            continue;
        }
        let prev = match previous.take() {
            Some((s, img)) if s == a => img,
            _ => column(a)?,
        };
        let cur = column(b)?;
        let r = column_offset(
            &mut pc,
            &prev,
            &cur,
            geometry.predicted_horizontal(odometer(a), odometer(b)),
            &geometry,
            &cfg.chain,
        );
        let rec = ColumnRecord::new(b, &r);
        journal.append(&rec)?;
        columns.insert(b, rec);
        previous = Some((b, cur));
    }
    let kept: HashSet<usize> = stops.iter().copied().collect();
    columns.retain(|s, _| kept.contains(s));

    // Column offsets are indexed by stop; missing stops get none (their images are skipped).
    let steps: Vec<_> =
        stops.iter().skip(1).map(|s| columns.get(s).map(ColumnRecord::offset).unwrap_or_default()).collect();
    let chained = row_layout(&cams, &steps, scale, f64::from(h));
    let mut column_offsets = vec![Default::default(); stops.last().map_or(0, |s| s + 1)];
    for (i, s) in stops.iter().enumerate() {
        column_offsets[*s] = chained.column_offsets[i];
    }
    let layout = RowLayout { column_offsets, ..chained };

    let observations: Vec<ImageObservations> = by_stop
        .values()
        .flatten()
        .map(|r| ImageObservations {
            image: r.image.clone(),
            column: r.stop,
            slot: r.slot,
            fruit: r.fruit.clone(),
            ribbons: r.ribbons.clone(),
        })
        .collect();
    let px_per_mm = geometry.px_per_mm() / scale;
    let row = RowParams { ribbon_merge_px: cfg.ribbon_merge_mm * px_per_mm, ..cfg.row };
    let result = assemble_row(&observations, &layout, &row);
    Ok(RowRun {
        images,
        skipped,
        layout,
        columns: columns.into_values().collect(),
        vertical,
        scale,
        image_size: (w, h),
        px_per_mm,
        result,
    })
}

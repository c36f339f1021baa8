//! Registering a whole row (seed 002, §2.4): vertical first on a subset of stops, the
//! median applied to every stop ("we only performed vertical registration on a limited
//! subset of images and applied the median"), then horizontal between neighbouring column
//! images, each near the offset the odometer predicts.

use serde::{Deserialize, Serialize};

use super::register::{GrayF32, Offset, PhaseCorrelator, Registration};
use super::row::{ColumnImage, RowLayout, median_offset};

/// Geometry of the rig, for the predictions.
#[derive(Debug, Clone, PartialEq)]
pub struct RigGeometry {
    /// Heights of the kept cameras, lowest first, millimetres.
    pub camera_heights_mm: Vec<f64>,
    /// Distance from the cameras to the plants, metres (seed 002 §2.1: "roughly 0.5 m").
    pub plant_distance_m: f64,
    /// Focal length, pixels of the camera image.
    pub focal_px: f64,
    /// Scale of the registration images relative to the camera images.
    pub scale: f64,
}

impl RigGeometry {
    /// Registration-image pixels per millimetre at the plants.
    pub fn px_per_mm(&self) -> f64 {
        self.focal_px / (self.plant_distance_m * 1e3) * self.scale
    }

    /// Predicted offset of camera `slot` onto camera `slot − 1` at one stop (the higher
    /// camera's image lies above: negative y).
    pub fn predicted_vertical(&self, slot: usize) -> Offset {
        let dh = self.camera_heights_mm[slot] - self.camera_heights_mm[slot - 1];
        Offset { dx: 0.0, dy: -dh * self.px_per_mm() }
    }

    /// Predicted offset of a column onto the previous one from the odometer readings.
    pub fn predicted_horizontal(&self, previous_mm: f64, current_mm: f64) -> Offset {
        Offset { dx: (current_mm - previous_mm) * self.px_per_mm(), dy: 0.0 }
    }
}

/// Search and acceptance of the registration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChainParams {
    /// Search half-window around each prediction, millimetres at the plants.
    pub search_mm: f64,
    /// Stops used for the vertical registration (evenly spread over the row).
    pub vertical_subset: usize,
    /// Peaks below this are not trusted: the prediction is used instead.
    pub min_peak: f64,
}

impl Default for ChainParams {
    fn default() -> Self {
        // ±50 mm: an odometer on heating pipes slips by centimetres per 40 cm stop, and the
        // seed stresses narrow windows; 16 stops give a robust median.
        Self { search_mm: 50.0, vertical_subset: 16, min_peak: 0.03 }
    }
}

/// How an offset was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OffsetSource {
    /// Phase correlation.
    Registered,
    /// The prediction (no overlap, or a peak below `min_peak`).
    Predicted,
    /// Nothing to register against (the first column).
    Origin,
}

/// One registered pair: the offset in registration-image pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairResult {
    /// Moving → target, registration pixels.
    pub offset: Offset,
    /// The prediction it started from.
    pub predicted: Offset,
    /// Correlation peak (0 when predicted).
    pub peak: f64,
    /// Where it came from.
    pub source: OffsetSource,
}

fn search_px(geometry: &RigGeometry, params: &ChainParams) -> (usize, usize) {
    let s = (params.search_mm * geometry.px_per_mm()).ceil().max(1.0) as usize;
    (s, s)
}

/// Registers a pair near `predicted`, falling back to the prediction.
pub fn register_near(
    pc: &mut PhaseCorrelator,
    target: &GrayF32,
    moving: &GrayF32,
    predicted: Offset,
    geometry: &RigGeometry,
    params: &ChainParams,
) -> PairResult {
    match pc.register(target, moving, predicted, search_px(geometry, params)) {
        Ok(Registration { offset, peak, .. }) if peak >= params.min_peak => {
            PairResult { offset, predicted, peak, source: OffsetSource::Registered }
        }
        Ok(Registration { peak, .. }) => {
            PairResult { offset: predicted, predicted, peak, source: OffsetSource::Predicted }
        }
        Err(_) => PairResult { offset: predicted, predicted, peak: 0.0, source: OffsetSource::Predicted },
    }
}

/// The stops of a row of `n` stops used for the vertical registration.
pub fn vertical_subset(n: usize, params: &ChainParams) -> Vec<usize> {
    let k = params.vertical_subset.clamp(1, n.max(1));
    let mut stops: Vec<usize> = (0..k).map(|i| if k == 1 { n / 2 } else { i * (n - 1) / (k - 1) }).collect();
    stops.dedup();
    stops
}

/// Camera offsets in the column frame (slot 0 = `(0, 0)`), registration pixels: for each
/// slot the median over `stops` of the offset onto the slot below, chained upwards.
/// `stops[i][slot]` is that camera's image at one stop (`None` when missing). Also
/// returns every pair result, `[slot − 1][stop]`.
pub fn camera_offsets(
    pc: &mut PhaseCorrelator,
    stops: &[Vec<Option<&GrayF32>>],
    geometry: &RigGeometry,
    params: &ChainParams,
) -> (Vec<Offset>, Vec<Vec<PairResult>>) {
    let slots = geometry.camera_heights_mm.len();
    let mut offsets = vec![Offset { dx: 0.0, dy: 0.0 }];
    let mut pairs = Vec::new();
    for slot in 1..slots {
        let predicted = geometry.predicted_vertical(slot);
        let results: Vec<PairResult> = stops
            .iter()
            .filter_map(|s| match (s.get(slot - 1).copied().flatten(), s.get(slot).copied().flatten()) {
                (Some(lower), Some(upper)) => {
                    Some(register_near(pc, lower, upper, predicted, geometry, params))
                }
                _ => None,
            })
            .collect();
        let registered: Vec<Offset> =
            results.iter().filter(|r| r.source == OffsetSource::Registered).map(|r| r.offset).collect();
        let step = median_offset(&registered).unwrap_or(predicted);
        let below = offsets[slot - 1];
        offsets.push(Offset { dx: below.dx + step.dx, dy: below.dy + step.dy });
        pairs.push(results);
    }
    (offsets, pairs)
}

/// Registers a column onto the previous one near the odometer's prediction.
pub fn column_offset(
    pc: &mut PhaseCorrelator,
    previous: &ColumnImage,
    current: &ColumnImage,
    predicted: Offset,
    geometry: &RigGeometry,
    params: &ChainParams,
) -> PairResult {
    register_near(pc, &previous.image, &current.image, predicted, geometry, params)
}

/// The row layout in camera-image pixels from registration-image offsets: camera offsets
/// in the column frame, and each column's offset onto the previous one (`steps[c − 1]` for
/// column `c`), chained from column 0.
pub fn row_layout(
    camera_offsets: &[Offset],
    steps: &[Offset],
    scale: f64,
    first_height_px: f64,
) -> RowLayout {
    let up = |o: &Offset| Offset { dx: o.dx / scale, dy: o.dy / scale };
    let mut columns = vec![Offset { dx: 0.0, dy: 0.0 }];
    for s in steps {
        let last = columns[columns.len() - 1];
        let s = up(s);
        columns.push(Offset { dx: last.dx + s.dx, dy: last.dy + s.dy });
    }
    RowLayout {
        camera_offsets: camera_offsets.iter().map(up).collect(),
        column_offsets: columns,
        first_height_px,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subset_spreads_over_the_row() {
        let p = ChainParams { vertical_subset: 4, ..ChainParams::default() };
        assert_eq!(vertical_subset(10, &p), vec![0, 3, 6, 9]);
        assert_eq!(vertical_subset(2, &p), vec![0, 1]);
        assert_eq!(vertical_subset(1, &p), vec![0]);
    }

    #[test]
    fn predictions_follow_heights_and_odometer() {
        let g = RigGeometry {
            camera_heights_mm: vec![930.0, 1630.0],
            plant_distance_m: 0.5,
            focal_px: 150.0,
            scale: 1.0,
        };
        assert!((g.predicted_vertical(1).dy + 210.0).abs() < 1e-9);
        assert!((g.predicted_horizontal(400.0, 800.0).dx - 120.0).abs() < 1e-9);
    }

    #[test]
    fn layout_chains_columns_and_undoes_the_scale() {
        let o = |dx, dy| Offset { dx, dy };
        let l = row_layout(&[o(0.0, 0.0), o(1.0, -50.0)], &[o(60.0, 1.0), o(59.0, -0.5)], 0.5, 256.0);
        assert_eq!(l.camera_offsets[1], o(2.0, -100.0));
        assert_eq!(l.column_offsets, vec![o(0.0, 0.0), o(120.0, 2.0), o(238.0, 1.0)]);
    }
}

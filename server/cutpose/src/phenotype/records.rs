//! Journal records of a phenotyping run: one line per image, one per registered column.

use std::collections::BTreeMap;

use cutpose_core::phenotype::chain::{OffsetSource, PairResult};
use cutpose_core::phenotype::fruit::{FruitObs, FruitRejection, RibbonObs};
use cutpose_core::phenotype::register::Offset;
use serde::{Deserialize, Serialize};

use crate::score::journal::Keyed;

/// One analysed image (or why it was skipped).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ImageRecord {
    /// The image's key (path relative to the row folder).
    pub image: String,
    /// Stop index.
    pub stop: usize,
    /// Camera index from the file name.
    pub camera: u32,
    /// Camera slot (0 = the lowest kept camera).
    pub slot: usize,
    /// Odometer reading, millimetres.
    pub odometer_mm: f64,
    /// Capture time from the file name.
    pub time: String,
    /// Width, pixels (0 when unreadable).
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Mean focal length of its camera, pixels.
    pub focal_px: f64,
    /// Scale of its registration image.
    pub registration_scale: f64,
    /// Fruit kept.
    pub fruit: Vec<FruitObs>,
    /// Ribbons seen.
    pub ribbons: Vec<RibbonObs>,
    /// Fruit candidates dropped, by reason.
    pub rejected: BTreeMap<FruitRejection, usize>,
    /// Why the image was skipped.
    pub error: Option<String>,
}

impl Keyed for ImageRecord {
    fn key(&self) -> &str {
        &self.image
    }
}

/// One column registered onto the previous one.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ColumnRecord {
    /// The stop index as text (the journal key).
    pub key: String,
    /// Stop index.
    pub stop: usize,
    /// Offset onto the previous column, registration pixels.
    pub dx: f64,
    /// See `dx`.
    pub dy: f64,
    /// The odometer's prediction, registration pixels.
    pub predicted_dx: f64,
    /// See `predicted_dx`.
    pub predicted_dy: f64,
    /// Correlation peak.
    pub peak: f64,
    /// Registered or predicted.
    pub source: OffsetSource,
}

impl Keyed for ColumnRecord {
    fn key(&self) -> &str {
        &self.key
    }
}

impl ColumnRecord {
    /// The record of a pair result.
    pub fn new(stop: usize, r: &PairResult) -> Self {
        Self {
            key: stop.to_string(),
            stop,
            dx: r.offset.dx,
            dy: r.offset.dy,
            predicted_dx: r.predicted.dx,
            predicted_dy: r.predicted.dy,
            peak: r.peak,
            source: r.source,
        }
    }

    /// The offset.
    pub fn offset(&self) -> Offset {
        Offset { dx: self.dx, dy: self.dy }
    }
}

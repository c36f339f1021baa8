//! Point-cloud files: the format by its magic, and the errors both readers share.
//!
//! Readers take the whole file as bytes (a request part, or a file read by the caller) and
//! never allocate more than the body can hold: a header claiming 10¹² points is checked
//! against the body's length before anything is reserved. Points with a non-finite
//! coordinate (PCL marks missing returns with NaN) are dropped.

use std::fmt;

use super::point::PointXyzRgb;
use super::{pcd, ply};

/// The two formats read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CloudFormat {
    /// Stanford PLY: ascii, binary little or big endian.
    Ply,
    /// PCL's PCD v0.7: ascii or binary.
    Pcd,
}

impl fmt::Display for CloudFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            CloudFormat::Ply => "PLY",
            CloudFormat::Pcd => "PCD",
        })
    }
}

/// Why a cloud file was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CloudFileError {
    /// Neither a PLY nor a PCD file.
    #[error("cloud is neither PLY (starts with 'ply') nor PCD (a '# .PCD' or VERSION/FIELDS header)")]
    UnknownFormat,
    /// The header is malformed.
    #[error("{0} header: {1}")]
    Header(CloudFormat, String),
    /// A field the pipeline needs is absent.
    #[error("{0}: missing field: {1}")]
    MissingField(CloudFormat, String),
    /// The body holds more (or other) data than the header's counts say.
    #[error("{0}: count mismatch: {1}")]
    CountMismatch(CloudFormat, String),
    /// The body ends before the header's counts are read.
    #[error("{0}: truncated body: {1}")]
    Truncated(CloudFormat, String),
    /// A value in the body cannot be read.
    #[error("{0} body: {1}")]
    Body(CloudFormat, String),
    /// More points than the caller allows.
    #[error("{format}: the header declares {count} points, more than the limit of {max}")]
    TooManyPoints {
        /// Format of the file.
        format: CloudFormat,
        /// Points declared.
        count: u64,
        /// The limit.
        max: usize,
    },
}

/// The format of `bytes` by its first line(s).
pub fn sniff(bytes: &[u8]) -> Option<CloudFormat> {
    let head = &bytes[..bytes.len().min(256)];
    if head.starts_with(b"ply") {
        return Some(CloudFormat::Ply);
    }
    let text = String::from_utf8_lossy(head);
    let first = text.lines().map(str::trim).find(|l| !l.is_empty())?;
    let pcd = first.starts_with("# .PCD") || first.starts_with("VERSION") || first.starts_with("FIELDS");
    pcd.then_some(CloudFormat::Pcd)
}

/// Reads a PLY or PCD file with at most `max_points` points.
pub fn read_cloud(bytes: &[u8], max_points: usize) -> Result<Vec<PointXyzRgb>, CloudFileError> {
    match sniff(bytes) {
        Some(CloudFormat::Ply) => ply::read_ply(bytes, max_points),
        Some(CloudFormat::Pcd) => pcd::read_pcd(bytes, max_points),
        None => Err(CloudFileError::UnknownFormat),
    }
}

/// An 8-bit channel from a value of any type: integers above 255 are 16-bit (`>> 8`),
/// floats are `[0, 1]`.
pub(super) fn channel_from_f64(v: f64, is_float: bool) -> u8 {
    if is_float {
        (v.clamp(0.0, 1.0) * 255.0).round() as u8
    } else if v > 255.0 {
        (v.min(65535.0) as u32 >> 8) as u8
    } else {
        v.max(0.0) as u8
    }
}

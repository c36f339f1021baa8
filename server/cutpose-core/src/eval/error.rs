//! The error of the evaluation layer.

use thiserror::Error;

/// What can go wrong reading labels or computing metrics. Parsers say where (line,
/// annotation or shape) so a user can fix the file.
#[derive(Debug, Error)]
pub enum EvalError {
    /// The text is not valid JSON, or not the expected JSON shape.
    #[error("invalid JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// A YOLO label line that cannot be read.
    #[error("YOLO labels line {line}: {message}")]
    Yolo {
        /// 1-based line number.
        line: usize,
        /// What is wrong with it.
        message: String,
    },
    /// A COCO file that cannot be used.
    #[error("COCO: {0}")]
    Coco(String),
    /// A Labelme file that cannot be used.
    #[error("Labelme: {0}")]
    Labelme(String),
    /// A mask (RLE or polygon) that cannot be used.
    #[error("mask: {0}")]
    Mask(String),
    /// Inputs that do not fit together (duplicate image ids, predictions for unknown
    /// images, keypoint counts that differ).
    #[error("{0}")]
    Inconsistent(String),
}

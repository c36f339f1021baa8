//! Raw model outputs → objects in original-image pixels.
//!
//! Every detector format decodes to the same [`Object`]: a [`Detection`] in image pixels,
//! plus keypoints (`yolov8-pose`) or a mask (`yolov8-seg`) when the format has them.

mod mask;
mod rtmdet;
mod semantic;
mod simcc;
mod yolo;

pub use mask::Mask;
pub use semantic::{LabelMap, argmax_labels};
pub use simcc::{SimccKeypoint, decode_simcc, flip_average};

use crate::boxes::{Detection, NmsParams};
use crate::engine::{NamedTensors, Tensor, output};
use crate::formats::ModelFormat;
use crate::preprocess::Placement;

/// One decoded object, original-image pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    /// Box, score and class.
    pub detection: Detection,
    /// Keypoints `(u, v, score)` from a pose head.
    pub keypoints: Vec<(f64, f64, f64)>,
    /// Instance mask from a segmentation head.
    pub mask: Option<Mask>,
}

/// Why a model's output could not be decoded (the model broke its contract at run time).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("cannot decode {format} output: {reason}")]
pub struct DecodeError {
    /// The format being decoded.
    pub format: ModelFormat,
    /// What was wrong.
    pub reason: String,
}

/// What a detector decoder needs besides the outputs.
#[derive(Debug, Clone, Copy)]
pub struct DetectorContext<'a> {
    /// The declared format.
    pub format: ModelFormat,
    /// How the image was placed into the input.
    pub placement: &'a Placement,
    /// Original image width, pixels.
    pub image_w: usize,
    /// Original image height, pixels.
    pub image_h: usize,
    /// Thresholds.
    pub nms: &'a NmsParams,
    /// Keypoints per object (`yolov8-pose`), else 0.
    pub num_keypoints: usize,
    /// Model input `(w, h)`, pixels (for mask upsampling).
    pub input_size: (usize, usize),
}

pub(crate) fn f32_output<'a>(
    outputs: &'a NamedTensors,
    name: &str,
    format: ModelFormat,
) -> Result<&'a ndarray::ArrayD<f32>, DecodeError> {
    match output(outputs, name) {
        Some(Tensor::F32(a)) => Ok(a),
        Some(_) => Err(DecodeError { format, reason: format!("output '{name}' is not float32") }),
        None => Err(DecodeError { format, reason: format!("missing output '{name}'") }),
    }
}

/// Decodes the objects of image `batch_index` of a detector's batched outputs.
pub fn decode_detector(
    outputs: &NamedTensors,
    batch_index: usize,
    ctx: &DetectorContext<'_>,
) -> Result<Vec<Object>, DecodeError> {
    let mut objects = match ctx.format {
        ModelFormat::Yolov8 | ModelFormat::Yolov8Pose | ModelFormat::Yolov8Seg | ModelFormat::Yolov5 => {
            yolo::decode_anchors(outputs, batch_index, ctx)?
        }
        ModelFormat::YoloEnd2end => yolo::decode_end2end(outputs, batch_index, ctx)?,
        ModelFormat::Rtmdet => rtmdet::decode(outputs, batch_index, ctx)?,
        other => {
            return Err(DecodeError { format: other, reason: "not a detector format".to_string() });
        }
    };
    if ctx.format == ModelFormat::Yolov8Seg {
        let nonempty = yolo::masks_nonempty(outputs, batch_index, ctx, &objects)?;
        let mut keep = nonempty.into_iter();
        objects.retain(|_| keep.next().unwrap_or(false));
    }
    // Back to image pixels, clipped as Ultralytics' `scale_boxes` clips.
    let (w, h) = (ctx.image_w as f32, ctx.image_h as f32);
    for o in &mut objects {
        let b = &mut o.detection.bbox;
        let (x1, y1) = ctx.placement.to_image(f64::from(b.x1), f64::from(b.y1));
        let (x2, y2) = ctx.placement.to_image(f64::from(b.x2), f64::from(b.y2));
        *b = crate::boxes::BBox { x1: x1 as f32, y1: y1 as f32, x2: x2 as f32, y2: y2 as f32 }.clamp(w, h);
        // Keypoints too, clipped to the image as Ultralytics' `scale_coords` clips them.
        for kp in &mut o.keypoints {
            let (u, v) = ctx.placement.to_image(kp.0, kp.1);
            *kp = (u.clamp(0.0, f64::from(w)), v.clamp(0.0, f64::from(h)), kp.2);
        }
    }
    objects.retain(|o| o.detection.bbox.is_finite() && o.detection.bbox.area() > 0.0);
    if ctx.format == ModelFormat::Yolov8Seg {
        yolo::attach_masks(outputs, batch_index, ctx, &mut objects)?;
    }
    Ok(objects)
}

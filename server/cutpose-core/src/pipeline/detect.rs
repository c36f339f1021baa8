//! The detector stage for a batch of images: preprocess into one tensor, run in as few
//! engine calls as the model's batch limit allows, decode per image.

use image::RgbImage;
use ndarray::Array4;

use super::{PipelineError, Timings};
use crate::boxes::NmsParams;
use crate::decode::{DetectorContext, Object, decode_detector};
use crate::engine::{Engine, Tensor};
use crate::formats::{Letterbox, ModelFormat, ModelSpec};
use crate::preprocess::{Placement, place_into};

/// The input name a format's graph expects.
pub fn input_name(spec: &ModelSpec) -> &'static str {
    match spec.format {
        ModelFormat::Rtmdet | ModelFormat::Simcc | ModelFormat::Semantic => "input",
        _ => "images",
    }
}

/// A detector configuration for one run.
#[derive(Debug, Clone, Copy)]
pub struct DetectorRun<'a> {
    /// The detector.
    pub spec: &'a ModelSpec,
    /// Thresholds (the model's defaults, possibly overridden by the request).
    pub nms: NmsParams,
    /// Keypoints per object for `yolov8-pose` (else 0).
    pub num_keypoints: usize,
}

impl<'a> DetectorRun<'a> {
    /// A run of `spec` with these thresholds. A `yolov8-pose` model is always decoded with
    /// its keypoint channels, whether or not its keypoints are used (a SimCC model may supply
    /// them instead): without them its output would read as `4 + nc + 3K` classes.
    pub fn new(spec: &'a ModelSpec, nms: NmsParams) -> Self {
        let num_keypoints =
            if spec.format == ModelFormat::Yolov8Pose { spec.keypoint_names.len() } else { 0 };
        Self { spec, nms, num_keypoints }
    }
}

/// Where `img` goes in `spec`'s input: mmdet's keep-ratio resize for RTMDet, else
/// Ultralytics' letterbox — to the stride multiple for a dynamic-shape graph (what
/// Ultralytics' predict does), to the fixed input size otherwise.
fn placement(spec: &ModelSpec, img: &RgbImage) -> Placement {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let (in_w, in_h) = (spec.input_w, spec.input_h);
    match (spec.format, spec.letterbox) {
        (ModelFormat::Rtmdet, _) => Placement::keep_ratio_bottom_right(w, h, in_w, in_h),
        (_, Letterbox::Rect { stride }) => Placement::letterbox_rect(w, h, in_w, in_h, stride),
        (_, Letterbox::Fixed) => Placement::letterbox(w, h, in_w, in_h),
    }
}

/// Detects objects in every image; `result[i]` belongs to `images[i]`.
pub fn detect_batch(
    images: &[&RgbImage],
    run: &DetectorRun<'_>,
    engine: &dyn Engine,
    timings: &mut Timings,
) -> Result<Vec<Vec<Object>>, PipelineError> {
    let spec = run.spec;
    // Ultralytics letterboxes and mmdet pads with grey 114, before normalisation.
    let (prep, pad) = (spec.format.preprocessing(), 114.0);
    let placements: Vec<Placement> = images.iter().map(|img| placement(spec, img)).collect();
    let mut results = Vec::with_capacity(images.len());
    // One engine call per run of images with the same input size (a rect letterbox gives
    // each aspect ratio its own), at most `max_batch` images each.
    let mut start = 0;
    while start < images.len() {
        let input_size = placements[start].input;
        let mut end = start + 1;
        while end < images.len() && end - start < spec.max_batch.max(1) && placements[end].input == input_size
        {
            end += 1;
        }
        let (group, group_placements) = (&images[start..end], &placements[start..end]);
        start = end;
        let (in_w, in_h) = input_size;
        let input = timings.time("preprocess", || {
            let plane = 3 * in_h * in_w;
            let mut data = vec![0.0f32; group.len() * plane];
            for ((img, p), out) in group.iter().zip(group_placements).zip(data.chunks_mut(plane)) {
                place_into(img, p, in_w, in_h, pad, prep, out);
            }
            Array4::from_shape_vec((group.len(), 3, in_h, in_w), data).map(|a| a.into_dyn())
        });
        let input = input.map_err(|e| PipelineError::Internal(e.to_string()))?;
        let stage = format!("infer:{}", spec.name);
        let outputs = timings.time(&stage, || {
            engine.run(&spec.name, vec![(input_name(spec).to_string(), Tensor::F32(input))])
        })?;
        let decoded = timings.time("postprocess", || {
            group
                .iter()
                .zip(group_placements)
                .enumerate()
                .map(|(b, (img, placement))| {
                    let ctx = DetectorContext {
                        format: spec.format,
                        placement,
                        image_w: img.width() as usize,
                        image_h: img.height() as usize,
                        nms: &run.nms,
                        num_keypoints: run.num_keypoints,
                        input_size: placement.input,
                    };
                    decode_detector(&outputs, b, &ctx)
                })
                .collect::<Result<Vec<_>, _>>()
        })?;
        results.extend(decoded);
    }
    Ok(results)
}

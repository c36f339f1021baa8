//! Running the semantic segmenter on the ROIs of a frame and decoding its logits.
//!
//! Contract `semantic`: input `input` float32 `[B,3,H,W]`, ImageNet-normalised RGB; output
//! logits `[B,C,h,w]` (h, w may be smaller than H, W), argmax over C. One engine run per
//! frame, all targets batched, in chunks of `ModelSpec::max_batch`.

use image::GrayImage;
use ndarray::{ArrayD, Axis, IxDyn};

use super::GrapeError;
use super::roi::{PixelRect, Roi, cell_index};
use crate::engine::{Engine, Tensor};
use crate::formats::{ModelFormat, ModelSpec};

/// Name of the semantic segmenter's input (contract `semantic`).
pub const SEMANTIC_INPUT: &str = "input";

/// Class names accepted for the cut-point / stem class, in order of preference.
pub const STEM_CLASS_NAMES: [&str; 4] = ["stem", "cut_point", "cut-point", "peduncle"];

/// Class indices of the segmenter, found by name (case-insensitive); every other class is
/// background.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SegClasses {
    /// `grape`.
    pub grape: u8,
    /// `stem` (or `cut_point` / `peduncle`).
    pub stem: u8,
    /// `branch`, when the model has it (the grape & branch fallback needs it).
    pub branch: Option<u8>,
}

impl SegClasses {
    /// Finds the classes in `seg.class_names`; the model must be of format `semantic`.
    pub fn from_spec(seg: &ModelSpec) -> Result<Self, GrapeError> {
        if seg.format != ModelFormat::Semantic {
            return Err(GrapeError::BadOutput {
                model: seg.name.clone(),
                reason: format!("format '{}' is not a semantic segmenter", seg.format),
            });
        }
        let find = |names: &[&str]| -> Option<u8> {
            names.iter().find_map(|want| {
                seg.class_names
                    .iter()
                    .position(|n| n.eq_ignore_ascii_case(want))
                    .and_then(|i| u8::try_from(i).ok())
            })
        };
        let missing = |class: &str| GrapeError::MissingClass {
            model: seg.name.clone(),
            class: class.to_string(),
            classes: seg.class_names.clone(),
        };
        Ok(Self {
            grape: find(&["grape"]).ok_or_else(|| missing("grape"))?,
            stem: find(&STEM_CLASS_NAMES).ok_or_else(|| missing("stem (or cut_point, peduncle)"))?,
            branch: find(&["branch"]),
        })
    }
}

/// The argmax of one ROI's logits: `w × h` class indices, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelMap {
    /// Cells across.
    pub width: usize,
    /// Cells down.
    pub height: usize,
    /// Class index per cell.
    pub labels: Vec<u8>,
}

impl LabelMap {
    /// The class of cell `(col, row)`.
    pub fn get(&self, col: usize, row: usize) -> u8 {
        self.labels[row * self.width + col]
    }

    /// The labels of the image pixels inside the ROI, mapped back by nearest cell: an image
    /// of the ROI's part inside the image (`rect`), pixel `(x, y)` of it being image pixel
    /// `(rect.x0 + x, rect.y0 + y)`.
    pub fn to_image(&self, roi: &Roi, rect: &PixelRect) -> GrayImage {
        let cols: Vec<usize> = (rect.x0..rect.x1)
            .map(|x| cell_index(i64::from(x) - roi.x0_px, roi.side_px, self.width))
            .collect();
        let mut out = GrayImage::new(rect.width(), rect.height());
        for (y, row) in (rect.y0..rect.y1).zip(out.rows_mut()) {
            let r = cell_index(i64::from(y) - roi.y0_px, roi.side_px, self.height);
            let labels = &self.labels[r * self.width..(r + 1) * self.width];
            for (px, &c) in row.zip(&cols) {
                px.0[0] = labels[c];
            }
        }
        out
    }
}

/// Argmax over C of `logits[b]` (`[B,C,h,w]`); ties go to the lower class index, NaN never wins.
pub fn argmax_labels(logits: &ArrayD<f32>, b: usize) -> LabelMap {
    let shape = logits.shape();
    let (c, h, w) = (shape[1], shape[2], shape[3]);
    let mut best = vec![f32::NEG_INFINITY; h * w];
    let mut labels = vec![0u8; h * w];
    for class in 0..c.min(256) {
        let plane = logits.index_axis(Axis(0), b).index_axis_move(Axis(0), class);
        for (i, &v) in plane.iter().enumerate() {
            if v > best[i] {
                best[i] = v;
                labels[i] = class as u8;
            }
        }
    }
    LabelMap { width: w, height: h, labels }
}

/// Segments every ROI of a frame: batches of at most `seg.max_batch`, one engine run each.
/// Returns one label map per ROI, in order, and the seconds spent inside the engine.
pub fn segment_rois(
    rgb: &image::RgbImage,
    rois: &[Roi],
    seg: &ModelSpec,
    engine: &dyn Engine,
) -> Result<(Vec<LabelMap>, f64), GrapeError> {
    let (in_h, in_w) = (seg.input_h, seg.input_w);
    if in_h == 0 || in_w == 0 {
        return Err(GrapeError::BadOutput {
            model: seg.name.clone(),
            reason: format!("input size {in_h}×{in_w} is empty"),
        });
    }
    let preprocessing = seg.format.preprocessing();
    let mean_std = preprocessing.mean_std();
    let per_item = 3 * in_h * in_w;
    let mut maps = Vec::with_capacity(rois.len());
    let mut engine_s = 0.0;
    for chunk in rois.chunks(seg.max_batch.max(1)) {
        let mut data = vec![0f32; chunk.len() * per_item];
        for (roi, out) in chunk.iter().zip(data.chunks_mut(per_item)) {
            super::roi::fill_input(rgb, roi, in_w, in_h, mean_std, preprocessing.bgr(), out);
        }
        let input = ArrayD::from_shape_vec(IxDyn(&[chunk.len(), 3, in_h, in_w]), data).map_err(|e| {
            GrapeError::BadOutput { model: seg.name.clone(), reason: format!("input tensor: {e}") }
        })?;
        let started = std::time::Instant::now();
        let outputs = engine.run(&seg.name, vec![(SEMANTIC_INPUT.to_string(), Tensor::F32(input))])?;
        engine_s += started.elapsed().as_secs_f64();
        let logits =
            outputs.iter().find_map(|(_, t)| t.as_f32().filter(|a| a.ndim() == 4)).ok_or_else(|| {
                GrapeError::BadOutput {
                    model: seg.name.clone(),
                    reason: format!(
                        "no float32 [B,C,h,w] output; got {:?}",
                        outputs.iter().map(|(n, t)| format!("{n}{:?}", t.shape())).collect::<Vec<_>>()
                    ),
                }
            })?;
        let shape = logits.shape();
        if shape[0] != chunk.len() || shape[2] == 0 || shape[3] == 0 {
            return Err(GrapeError::BadOutput {
                model: seg.name.clone(),
                reason: format!("logits shape {shape:?} for a batch of {}", chunk.len()),
            });
        }
        if !seg.class_names.is_empty() && shape[1] != seg.class_names.len() {
            return Err(GrapeError::BadOutput {
                model: seg.name.clone(),
                reason: format!("{} logit channels for {} class names", shape[1], seg.class_names.len()),
            });
        }
        maps.extend((0..chunk.len()).map(|b| argmax_labels(logits, b)));
    }
    Ok((maps, engine_s))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::boxes::NmsParams;
    use crate::formats::ModelRole;

    pub(crate) fn spec(names: &[&str]) -> ModelSpec {
        ModelSpec {
            name: "seg".into(),
            role: ModelRole::SemanticSegmenter,
            format: ModelFormat::Semantic,
            input_h: 128,
            input_w: 128,
            class_names: names.iter().map(|s| s.to_string()).collect(),
            keypoint_names: vec![],
            nms: NmsParams::default(),
            keypoint_threshold: 0.0,
            simcc_split_ratio: 2.0,
            max_batch: 4,
            letterbox: crate::formats::Letterbox::Fixed,
            keypoint_roles: None,
            flip_test: false,
        }
    }

    #[test]
    fn classes_are_found_by_name_with_aliases() {
        let c =
            SegClasses::from_spec(&spec(&["Background", "grape", "Peduncle", "branch"])).expect("classes");
        assert_eq!(c, SegClasses { grape: 1, stem: 2, branch: Some(3) });
        let c = SegClasses::from_spec(&spec(&["background", "cut_point", "grape"])).expect("classes");
        assert_eq!(c, SegClasses { grape: 2, stem: 1, branch: None });
        let err = SegClasses::from_spec(&spec(&["background", "stem"])).expect_err("no grape");
        assert!(err.to_string().contains("grape"), "{err}");
        let mut yolo = spec(&["grape", "stem"]);
        yolo.format = ModelFormat::Yolov8;
        assert!(SegClasses::from_spec(&yolo).is_err());
    }

    #[test]
    fn argmax_prefers_the_lower_index_on_ties_and_skips_nan() {
        let logits = ArrayD::from_shape_vec(
            IxDyn(&[1, 3, 1, 3]),
            vec![1.0, f32::NAN, 0.0, 1.0, 2.0, 0.0, 0.5, 3.0, 5.0],
        )
        .expect("shape");
        let m = argmax_labels(&logits, 0);
        assert_eq!(m.labels, vec![0, 2, 2]);
    }

    #[test]
    fn label_map_goes_back_to_image_pixels_by_nearest() {
        // 2×2 map over a ROI of side 4 at (-2, 0): image columns 0,1 are ROI columns 2,3.
        let m = LabelMap { width: 2, height: 2, labels: vec![1, 2, 3, 4] };
        let roi = Roi { x0_px: -2, y0_px: 0, side_px: 4 };
        let rect = roi.clip(10, 10);
        assert_eq!(rect, PixelRect { x0: 0, y0: 0, x1: 2, y1: 4 });
        let img = m.to_image(&roi, &rect);
        assert_eq!(img.dimensions(), (2, 4));
        assert_eq!(img.get_pixel(0, 0).0[0], 2);
        assert_eq!(img.get_pixel(1, 3).0[0], 4);
    }
}

//! Ground truth and predictions as the metrics read them, whatever file they came from.

use serde::{Deserialize, Serialize};

use super::error::EvalError;
use super::mask::Rle;
use crate::boxes::{BBox, Detection};

/// A box in COCO form `[x, y, w, h]`, pixels of the original image, in `f64`.
///
/// Not [`BBox`] (corner form, `f32`): pycocotools computes box IoU in double precision
/// on exactly these four numbers (`min(x+w, …) − max(x, …)`), and matching its AP to
/// 1e-9 needs the same arithmetic — an IoU that rounds across a threshold flips a match.
/// Convert with [`BoxXywh::from`] / [`BoxXywh::to_bbox`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BoxXywh {
    /// Left, pixels.
    pub x: f64,
    /// Top, pixels.
    pub y: f64,
    /// Width, pixels.
    pub w: f64,
    /// Height, pixels.
    pub h: f64,
}

impl BoxXywh {
    /// From corners `x1, y1, x2, y2`, pixels.
    pub fn from_corners(x1: f64, y1: f64, x2: f64, y2: f64) -> Self {
        Self { x: x1, y: y1, w: x2 - x1, h: y2 - y1 }
    }

    /// Area `w·h`, pixels² (the area pycocotools gives a box result).
    pub fn area_px2(&self) -> f64 {
        self.w * self.h
    }

    /// Right edge `x + w`, pixels.
    pub fn x2(&self) -> f64 {
        self.x + self.w
    }

    /// Bottom edge `y + h`, pixels.
    pub fn y2(&self) -> f64 {
        self.y + self.h
    }

    /// As the core's corner-form `f32` box.
    pub fn to_bbox(&self) -> BBox {
        BBox { x1: self.x as f32, y1: self.y as f32, x2: self.x2() as f32, y2: self.y2() as f32 }
    }

    /// Box IoU as pycocotools' `bbIou` computes it, `self` being the detection: 0 unless
    /// the boxes overlap with positive width and height; for a crowd ground truth the
    /// union is the detection's own area (a detection may match any part of a crowd).
    pub fn iou(&self, gt: &BoxXywh, gt_is_crowd: bool) -> f64 {
        let iw = self.x2().min(gt.x2()) - self.x.max(gt.x);
        if iw <= 0.0 {
            return 0.0;
        }
        let ih = self.y2().min(gt.y2()) - self.y.max(gt.y);
        if ih <= 0.0 {
            return 0.0;
        }
        let inter = iw * ih;
        let det_area = self.w * self.h;
        let union = if gt_is_crowd { det_area } else { det_area + gt.w * gt.h - inter };
        inter / union
    }
}

impl From<BBox> for BoxXywh {
    fn from(b: BBox) -> Self {
        Self::from_corners(f64::from(b.x1), f64::from(b.y1), f64::from(b.x2), f64::from(b.y2))
    }
}

/// A keypoint in image pixels with COCO's third number: for ground truth the visibility
/// (0 not labelled, 1 labelled but occluded, 2 visible); for predictions a confidence.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct KeypointXyv {
    /// Column, pixels.
    pub x: f64,
    /// Row, pixels.
    pub y: f64,
    /// Visibility (ground truth) or confidence (prediction).
    pub v: f64,
}

impl KeypointXyv {
    /// A ground-truth keypoint that was not labelled (`v = 0`).
    pub const MISSING: KeypointXyv = KeypointXyv { x: 0.0, y: 0.0, v: 0.0 };

    /// True for a ground-truth keypoint that counts in PCK (`v > 0`).
    pub fn is_labelled(&self) -> bool {
        self.v > 0.0
    }
}

/// A 6D stem-cut pose in the camera frame, as ground truth or as predicted.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CutPoseRecord {
    /// Cut point in the camera frame, metres.
    pub cut_point_m: [f64; 3],
    /// Pedicel direction, unit vector oriented calyx → abscission (camera frame).
    pub pedicel_direction: [f64; 3],
    /// Yaw θ, degrees (> 0 when the pedicel leans left).
    pub yaw_deg: f64,
    /// Pitch ϕ, degrees (> 0 when the pedicel leans forward, towards the camera).
    pub pitch_deg: f64,
}

/// An object's mask as its file gave it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Segmentation {
    /// Polygons `[x0, y0, x1, y1, …]` in pixels, one object in one or more parts.
    Polygons(Vec<Vec<f64>>),
    /// A run-length encoded mask.
    Rle(Rle),
}

impl Segmentation {
    /// As an RLE mask at `height × width`, polygons rasterised as pycocotools does. An
    /// RLE of another size is returned as it is (its IoU with anything is −1).
    pub fn to_rle(&self, height: u32, width: u32) -> Result<Rle, EvalError> {
        match self {
            Segmentation::Polygons(parts) => Rle::from_polygons(parts, height, width),
            Segmentation::Rle(rle) => Ok(rle.clone()),
        }
    }

    /// Tight extent of the mask, pixels: polygon vertex extremes, or the RLE's pixel box.
    pub fn extent(&self) -> Option<BoxXywh> {
        match self {
            Segmentation::Polygons(parts) => {
                let mut xs = parts.iter().flat_map(|p| p.chunks_exact(2).map(|c| c[0])).peekable();
                xs.peek()?;
                let (x1, x2) =
                    xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
                let ys = parts.iter().flat_map(|p| p.chunks_exact(2).map(|c| c[1]));
                let (y1, y2) =
                    ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
                Some(BoxXywh::from_corners(x1, y1, x2, y2))
            }
            Segmentation::Rle(rle) => Some(rle.bbox()),
        }
    }
}

/// One ground-truth object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GtObject {
    /// Annotation id. pycocotools records a match as the matched annotation's id, so an
    /// annotation with id 0 never counts as matched there; we keep that for parity. The
    /// YOLO and Labelme parsers number objects from 1 so it never happens to them.
    pub id: u64,
    /// Class (COCO `category_id`, YOLO class index).
    pub class_id: usize,
    /// Box, pixels.
    pub bbox: BoxXywh,
    /// Area, pixels² (COCO's `area`, else `w·h` of the box); only area ranges read it.
    pub area_px2: f64,
    /// A crowd region: never a false negative, and detections inside it are ignored.
    pub iscrowd: bool,
    /// Keypoints in the dataset's keypoint order, when annotated.
    pub keypoints: Option<Vec<KeypointXyv>>,
    /// Mask, when annotated.
    pub segmentation: Option<Segmentation>,
    /// 3D cut-pose truth, when measured.
    pub cut_pose: Option<CutPoseRecord>,
}

impl GtObject {
    /// A plain box object with area `w·h`.
    pub fn from_box(id: u64, class_id: usize, bbox: BoxXywh) -> Self {
        Self {
            id,
            class_id,
            bbox,
            area_px2: bbox.area_px2(),
            iscrowd: false,
            keypoints: None,
            segmentation: None,
            cut_pose: None,
        }
    }
}

/// One predicted object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PredObject {
    /// Class (same numbering as the ground truth it is scored against).
    pub class_id: usize,
    /// Box, pixels.
    pub bbox: BoxXywh,
    /// Confidence; `f64` so ties and their order stay exactly as in the results file.
    pub score: f64,
    /// Keypoints in the dataset's keypoint order (`v` = confidence).
    pub keypoints: Option<Vec<KeypointXyv>>,
    /// Mask.
    pub segmentation: Option<Segmentation>,
    /// Predicted cut pose.
    pub cut_pose: Option<CutPoseRecord>,
}

impl PredObject {
    /// A plain box prediction.
    pub fn from_box(class_id: usize, bbox: BoxXywh, score: f64) -> Self {
        Self { class_id, bbox, score, keypoints: None, segmentation: None, cut_pose: None }
    }

    /// From a core detection (box in original-image pixels).
    pub fn from_detection(d: &Detection) -> Self {
        Self::from_box(d.class_id, BoxXywh::from(d.bbox), f64::from(d.score))
    }
}

/// The ground truth of one image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImageTruth {
    /// Image id (COCO `id`; for folders, whatever the caller numbers them). COCO
    /// evaluation visits images in increasing id, which fixes the order of tied scores.
    pub image_id: u64,
    /// File name as the annotation gives it.
    pub file_name: String,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Objects in file order (the order breaks ties in matching, as in pycocotools).
    pub objects: Vec<GtObject>,
}

/// One image's ground truth with the predictions made on it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImageEval {
    /// Ground truth.
    pub truth: ImageTruth,
    /// Predictions in file / model order (stable sorting keeps it among equal scores).
    pub predictions: Vec<PredObject>,
}

/// A class: its id as the labels use it and its display name.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ClassInfo {
    /// Class id (COCO `category_id` or YOLO index).
    pub id: usize,
    /// Name shown in tables.
    pub name: String,
}

/// Base name of a path written with `/` or `\\` (Labelme on Windows writes `..\\images\\a.jpg`).
pub fn base_name(path: &str) -> &str {
    path.rsplit(['/', '\\']).next().unwrap_or(path)
}

/// Base name without its last extension (`rows/img_7.jpg` → `img_7`).
pub fn file_stem(path: &str) -> &str {
    let b = base_name(path);
    b.rsplit_once('.').map_or(b, |(s, _)| s)
}

/// Pairs ground truth with predictions named by file: an exact file name, else the same
/// base name, else the same stem (so `labels/img_7.txt` finds `images/img_7.jpg`). Every
/// image is kept, with or without predictions; a name that finds no image is an error.
pub fn pair_by_file_name(
    truths: Vec<ImageTruth>,
    predictions: Vec<(String, Vec<PredObject>)>,
) -> Result<Vec<ImageEval>, EvalError> {
    let mut out: Vec<ImageEval> =
        truths.into_iter().map(|truth| ImageEval { truth, predictions: vec![] }).collect();
    for (name, preds) in predictions {
        let find = |f: &dyn Fn(&ImageTruth) -> bool| out.iter().position(|e| f(&e.truth));
        let n = find(&|t| t.file_name == name)
            .or_else(|| find(&|t| base_name(&t.file_name) == base_name(&name)))
            .or_else(|| find(&|t| file_stem(&t.file_name) == file_stem(&name)))
            .ok_or_else(|| EvalError::Inconsistent(format!("predictions for `{name}`: no such image")))?;
        out[n].predictions.extend(preds);
    }
    Ok(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn box_iou_by_hand() {
        let a = BoxXywh { x: 0.0, y: 0.0, w: 2.0, h: 2.0 };
        let b = BoxXywh { x: 1.0, y: 0.0, w: 2.0, h: 2.0 };
        assert_eq!(a.iou(&b, false), 2.0 / 6.0);
        // Crowd: intersection over the detection's area.
        assert_eq!(a.iou(&b, true), 0.5);
        let big = BoxXywh { x: -10.0, y: -10.0, w: 100.0, h: 100.0 };
        assert_eq!(a.iou(&big, true), 1.0);
        // Touching edges do not overlap.
        assert_eq!(a.iou(&BoxXywh { x: 2.0, y: 0.0, w: 1.0, h: 1.0 }, false), 0.0);
    }

    #[test]
    fn box_conversions() {
        let b = BBox { x1: 1.0, y1: 2.0, x2: 4.0, y2: 8.0 };
        let x = BoxXywh::from(b);
        assert_eq!(x, BoxXywh { x: 1.0, y: 2.0, w: 3.0, h: 6.0 });
        assert_eq!(x.to_bbox(), b);
        assert_eq!(x.area_px2(), 18.0);
    }

    #[test]
    fn pairing_by_name_stem_and_base_name() {
        let t = |id: u64, name: &str| ImageTruth {
            image_id: id,
            file_name: name.into(),
            width: 1,
            height: 1,
            objects: vec![],
        };
        let p = PredObject::from_box(0, BoxXywh { x: 0.0, y: 0.0, w: 1.0, h: 1.0 }, 0.5);
        let paired = pair_by_file_name(
            vec![t(1, "images/a.jpg"), t(2, "images/b.jpg"), t(3, "c.png")],
            vec![("labels/a.txt".into(), vec![p.clone()]), ("b.jpg".into(), vec![p.clone(), p.clone()])],
        )
        .unwrap();
        assert_eq!(paired.iter().map(|e| e.predictions.len()).collect::<Vec<_>>(), vec![1, 2, 0]);
        assert!(pair_by_file_name(vec![t(1, "a.jpg")], vec![("z.txt".into(), vec![])]).is_err());
        assert_eq!(file_stem("..\\imgs\\IMG_1.JPG"), "IMG_1");
    }

    #[test]
    fn polygon_extent() {
        let s = Segmentation::Polygons(vec![vec![1.0, 5.0, 3.0, 2.0], vec![7.0, 4.0]]);
        assert_eq!(s.extent(), Some(BoxXywh::from_corners(1.0, 2.0, 7.0, 5.0)));
        assert_eq!(Segmentation::Polygons(vec![]).extent(), None);
    }
}

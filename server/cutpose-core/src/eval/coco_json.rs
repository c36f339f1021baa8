//! COCO JSON: datasets (`images`, `annotations`, `categories`) and results files
//! (`predictions.json`: `image_id`, `category_id`, `bbox`, `score`, …), read from and
//! written to strings.
//!
//! Reading a dataset: `bbox` is `[x, y, w, h]` in pixels; `area` defaults to `w·h` when
//! absent; `iscrowd` to 0 (an int or a bool); `segmentation` may be polygons, an
//! uncompressed RLE (`counts` a list) or a compressed one (`counts` a string), and an
//! empty list means none; `keypoints` is `[x, y, v] × K`; category `skeleton`s are
//! 1-based in COCO and become 0-based edges here. cutpose adds one optional field per
//! annotation (and per result), `cut_pose`: `{"cut_point_m": [x, y, z],
//! "pedicel_direction": [x, y, z], "yaw_deg": θ, "pitch_deg": ϕ}` in the camera frame.
//! Annotations of images not listed are dropped (pycocotools never visits them) and
//! counted in [`CocoDataset::orphan_annotations`].

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use super::error::EvalError;
use super::mask::Rle;
use super::types::{
    BoxXywh, CutPoseRecord, GtObject, ImageEval, ImageTruth, KeypointXyv, PredObject, Segmentation,
    base_name, file_stem,
};

/// A COCO category.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoCategory {
    /// `id` (the `category_id` of annotations).
    pub id: usize,
    /// Name.
    pub name: String,
    /// Keypoint names, in order (pose datasets).
    pub keypoints: Vec<String>,
    /// Skeleton edges, **0-based** keypoint indices (COCO stores them 1-based).
    pub skeleton: Vec<[usize; 2]>,
}

/// A parsed COCO dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoDataset {
    /// Images in file order, each with its annotations in file order.
    pub images: Vec<ImageTruth>,
    /// Categories in file order.
    pub categories: Vec<CocoCategory>,
    /// Annotations whose `image_id` names no image.
    pub orphan_annotations: usize,
}

impl CocoDataset {
    /// The image with this file name (exact match, else same base name).
    pub fn image_by_file_name(&self, name: &str) -> Option<&ImageTruth> {
        find_by_name(&self.images, name)
    }

    /// Category ids, increasing (what pycocotools evaluates).
    pub fn category_ids(&self) -> Vec<usize> {
        let mut ids: Vec<usize> = self.categories.iter().map(|c| c.id).collect();
        ids.sort_unstable();
        ids.dedup();
        ids
    }
}

fn find_by_name<'a>(images: &'a [ImageTruth], name: &str) -> Option<&'a ImageTruth> {
    images
        .iter()
        .find(|i| i.file_name == name)
        .or_else(|| images.iter().find(|i| base_name(&i.file_name) == base_name(name)))
}

#[derive(Deserialize)]
struct RawDataset {
    images: Vec<RawImage>,
    #[serde(default)]
    annotations: Vec<RawAnnotation>,
    #[serde(default)]
    categories: Vec<RawCategory>,
}

#[derive(Deserialize)]
struct RawImage {
    id: u64,
    file_name: String,
    width: u32,
    height: u32,
}

#[derive(Deserialize)]
struct RawCategory {
    id: usize,
    #[serde(default)]
    name: String,
    #[serde(default)]
    keypoints: Vec<String>,
    #[serde(default)]
    skeleton: Vec<[usize; 2]>,
}

#[derive(Deserialize)]
struct RawAnnotation {
    id: u64,
    image_id: u64,
    category_id: usize,
    bbox: Option<[f64; 4]>,
    area: Option<f64>,
    #[serde(default)]
    iscrowd: Option<Value>,
    keypoints: Option<Vec<f64>>,
    segmentation: Option<RawSegmentation>,
    cut_pose: Option<CutPoseRecord>,
}

#[derive(Deserialize)]
#[serde(untagged)]
enum RawSegmentation {
    Polygons(Vec<Vec<f64>>),
    Rle { counts: RawCounts, size: [u32; 2] },
}

#[derive(Deserialize)]
#[serde(untagged)]
enum RawCounts {
    Compressed(String),
    Uncompressed(Vec<u32>),
}

impl RawSegmentation {
    fn into_segmentation(self) -> Result<Option<Segmentation>, EvalError> {
        Ok(match self {
            RawSegmentation::Polygons(p) if p.is_empty() => None,
            RawSegmentation::Polygons(p) => Some(Segmentation::Polygons(p)),
            RawSegmentation::Rle { counts, size: [h, w] } => Some(Segmentation::Rle(match counts {
                RawCounts::Compressed(s) => Rle::from_compressed(&s, h, w)?,
                RawCounts::Uncompressed(c) => Rle::new(h, w, c)?,
            })),
        })
    }
}

fn keypoints_from_flat(flat: &[f64], what: &str) -> Result<Vec<KeypointXyv>, EvalError> {
    if !flat.len().is_multiple_of(3) {
        return Err(EvalError::Coco(format!(
            "{what}: {} keypoint numbers is not a multiple of 3",
            flat.len()
        )));
    }
    Ok(flat.chunks_exact(3).map(|c| KeypointXyv { x: c[0], y: c[1], v: c[2] }).collect())
}

fn flag(v: &Option<Value>) -> bool {
    match v {
        Some(Value::Bool(b)) => *b,
        Some(Value::Number(n)) => n.as_f64().is_some_and(|x| x != 0.0),
        _ => false,
    }
}

/// Parses a COCO dataset (ground truth).
pub fn parse_coco_dataset(json: &str) -> Result<CocoDataset, EvalError> {
    let raw: RawDataset = serde_json::from_str(json)?;
    let mut images: Vec<ImageTruth> = raw
        .images
        .into_iter()
        .map(|i| ImageTruth {
            image_id: i.id,
            file_name: i.file_name,
            width: i.width,
            height: i.height,
            objects: vec![],
        })
        .collect();
    let index: std::collections::HashMap<u64, usize> =
        images.iter().enumerate().map(|(n, i)| (i.image_id, n)).collect();
    if index.len() != images.len() {
        return Err(EvalError::Coco("two images share an id".into()));
    }
    let mut orphan_annotations = 0;
    for a in raw.annotations {
        let Some(&n) = index.get(&a.image_id) else {
            orphan_annotations += 1;
            continue;
        };
        let what = format!("annotation {}", a.id);
        let [x, y, w, h] = a.bbox.ok_or_else(|| EvalError::Coco(format!("{what} has no bbox")))?;
        let bbox = BoxXywh { x, y, w, h };
        let keypoints = a.keypoints.map(|k| keypoints_from_flat(&k, &what)).transpose()?;
        let segmentation = match a.segmentation {
            Some(s) => s.into_segmentation().map_err(|e| EvalError::Coco(format!("{what}: {e}")))?,
            None => None,
        };
        images[n].objects.push(GtObject {
            id: a.id,
            class_id: a.category_id,
            bbox,
            area_px2: a.area.unwrap_or(w * h),
            iscrowd: flag(&a.iscrowd),
            keypoints,
            segmentation,
            cut_pose: a.cut_pose,
        });
    }
    let categories = raw
        .categories
        .into_iter()
        .map(|c| {
            let skeleton = c
                .skeleton
                .iter()
                .map(|&[a, b]| {
                    if a == 0 || b == 0 {
                        Err(EvalError::Coco(format!("category {}: skeleton indices are 1-based", c.id)))
                    } else {
                        Ok([a - 1, b - 1])
                    }
                })
                .collect::<Result<_, _>>()?;
            Ok(CocoCategory { id: c.id, name: c.name, keypoints: c.keypoints, skeleton })
        })
        .collect::<Result<_, EvalError>>()?;
    Ok(CocoDataset { images, categories, orphan_annotations })
}

/// How a result names its image: COCO's integer id, or (as Ultralytics writes for
/// non-numeric file stems) a string, matched to a file name or its stem.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum CocoImageRef {
    /// `image_id` as an integer.
    Id(u64),
    /// `image_id` as a string.
    Name(String),
}

/// One entry of a results file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoResult {
    /// The image.
    pub image: CocoImageRef,
    /// The prediction (`class_id` = `category_id`).
    pub prediction: PredObject,
}

#[derive(Deserialize)]
struct RawResult {
    image_id: CocoImageRef,
    category_id: usize,
    bbox: Option<[f64; 4]>,
    score: f64,
    segmentation: Option<RawSegmentation>,
    keypoints: Option<Vec<f64>>,
    cut_pose: Option<CutPoseRecord>,
}

/// Parses a results file. A result without `bbox` takes its mask's box (as pycocotools'
/// `loadRes` does for RLE results; the polygon extent for polygon results).
pub fn parse_coco_results(json: &str) -> Result<Vec<CocoResult>, EvalError> {
    let raw: Vec<RawResult> = serde_json::from_str(json)?;
    raw.into_iter()
        .enumerate()
        .map(|(i, r)| {
            let what = format!("result {i}");
            let segmentation = match r.segmentation {
                Some(s) => s.into_segmentation().map_err(|e| EvalError::Coco(format!("{what}: {e}")))?,
                None => None,
            };
            let bbox = match (r.bbox, &segmentation) {
                (Some([x, y, w, h]), _) => BoxXywh { x, y, w, h },
                (None, Some(s)) => {
                    s.extent().ok_or_else(|| EvalError::Coco(format!("{what}: empty segmentation")))?
                }
                (None, None) => {
                    return Err(EvalError::Coco(format!("{what} has neither bbox nor segmentation")));
                }
            };
            let keypoints = r.keypoints.map(|k| keypoints_from_flat(&k, &what)).transpose()?;
            Ok(CocoResult {
                image: r.image_id,
                prediction: PredObject {
                    class_id: r.category_id,
                    bbox,
                    score: r.score,
                    keypoints,
                    segmentation,
                    cut_pose: r.cut_pose,
                },
            })
        })
        .collect()
}

/// Writes a results file (a JSON array): `image_id`, `category_id`, `bbox [x, y, w, h]`,
/// `score`, and when present `keypoints` (`[x, y, conf] × K`), `segmentation`
/// (polygons, or compressed RLE `{"size": [h, w], "counts": "…"}`) and `cut_pose`.
pub fn write_coco_results(results: &[CocoResult]) -> Result<String, EvalError> {
    let items: Vec<Value> = results
        .iter()
        .map(|r| {
            let p = &r.prediction;
            let mut o = json!({
                "image_id": r.image,
                "category_id": p.class_id,
                "bbox": [p.bbox.x, p.bbox.y, p.bbox.w, p.bbox.h],
                "score": p.score,
            });
            if let Some(k) = &p.keypoints {
                o["keypoints"] = json!(k.iter().flat_map(|k| [k.x, k.y, k.v]).collect::<Vec<f64>>());
            }
            match &p.segmentation {
                Some(Segmentation::Polygons(parts)) => o["segmentation"] = json!(parts),
                Some(Segmentation::Rle(rle)) => {
                    o["segmentation"] =
                        json!({"size": [rle.height(), rle.width()], "counts": rle.to_compressed()});
                }
                None => {}
            }
            if let Some(c) = &p.cut_pose {
                o["cut_pose"] = json!(c);
            }
            o
        })
        .collect();
    Ok(serde_json::to_string(&items)?)
}

/// Pairs a dataset's images with results, as pycocotools does (every image is
/// evaluated, with or without results); a result for an image not in the dataset is an
/// error (pycocotools refuses such a file too).
pub fn pair_results(images: Vec<ImageTruth>, results: Vec<CocoResult>) -> Result<Vec<ImageEval>, EvalError> {
    let mut out: Vec<ImageEval> =
        images.into_iter().map(|truth| ImageEval { truth, predictions: vec![] }).collect();
    let by_id: std::collections::HashMap<u64, usize> =
        out.iter().enumerate().map(|(n, e)| (e.truth.image_id, n)).collect();
    for r in results {
        let n = match &r.image {
            CocoImageRef::Id(id) => by_id.get(id).copied(),
            CocoImageRef::Name(name) => out
                .iter()
                .position(|e| e.truth.file_name == *name)
                .or_else(|| out.iter().position(|e| file_stem(&e.truth.file_name) == name.as_str())),
        };
        let n = n.ok_or_else(|| {
            EvalError::Inconsistent(format!("a result names image {:?}, not in the dataset", r.image))
        })?;
        out[n].predictions.push(r.prediction);
    }
    Ok(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const DATASET: &str = r#"{
      "info": {"description": "tomato test"},
      "images": [
        {"id": 7, "file_name": "rows/img_007.jpg", "width": 640, "height": 480},
        {"id": 3, "file_name": "img_003.jpg", "width": 640, "height": 480}
      ],
      "annotations": [
        {"id": 1, "image_id": 7, "category_id": 1, "bbox": [10.5, 20.0, 100.0, 50.0], "area": 4000.0,
         "iscrowd": 0, "segmentation": [[10.5, 20, 110.5, 20, 110.5, 70]],
         "keypoints": [50, 25, 2, 55, 30, 2, 60, 40, 1, 0, 0, 0], "num_keypoints": 3,
         "cut_pose": {"cut_point_m": [0.01, -0.02, 0.45], "pedicel_direction": [0, -1, 0], "yaw_deg": 3.5, "pitch_deg": -1.0}},
        {"id": 2, "image_id": 7, "category_id": 2, "bbox": [0, 0, 10, 10], "iscrowd": 1,
         "segmentation": {"counts": [0, 5, 307195], "size": [480, 640]}},
        {"id": 3, "image_id": 3, "category_id": 1, "bbox": [1, 2, 3, 4], "segmentation": []},
        {"id": 4, "image_id": 99, "category_id": 1, "bbox": [1, 2, 3, 4]}
      ],
      "categories": [
        {"id": 2, "name": "immature"},
        {"id": 1, "name": "mature", "keypoints": ["branch_point", "abscission", "calyx", "fruit_center"],
         "skeleton": [[1, 2], [2, 3], [3, 4]]}
      ]
    }"#;

    #[test]
    fn dataset_fields() {
        let d = parse_coco_dataset(DATASET).unwrap();
        assert_eq!(d.images.len(), 2);
        assert_eq!(d.orphan_annotations, 1);
        assert_eq!(d.category_ids(), vec![1, 2]);
        assert_eq!(d.categories[1].skeleton, vec![[0, 1], [1, 2], [2, 3]]);
        let a = &d.images[0].objects[0];
        assert_eq!(a.bbox, BoxXywh { x: 10.5, y: 20.0, w: 100.0, h: 50.0 });
        assert_eq!(a.area_px2, 4000.0);
        assert_eq!(a.keypoints.as_ref().unwrap()[2], KeypointXyv { x: 60.0, y: 40.0, v: 1.0 });
        assert!(matches!(a.segmentation, Some(Segmentation::Polygons(_))));
        assert_eq!(a.cut_pose.unwrap().yaw_deg, 3.5);
        let crowd = &d.images[0].objects[1];
        assert!(crowd.iscrowd);
        assert_eq!(crowd.area_px2, 100.0);
        match &crowd.segmentation {
            Some(Segmentation::Rle(r)) => assert_eq!(r.area_px(), 5),
            other => panic!("{other:?}"),
        }
        assert_eq!(d.images[1].objects[0].segmentation, None);
        assert_eq!(d.image_by_file_name("img_007.jpg").unwrap().image_id, 7);
        assert!(d.image_by_file_name("nope.jpg").is_none());
    }

    #[test]
    fn floats_are_read_exactly() {
        // serde_json's default float parser may be one ulp off; pycocotools (Python's
        // json) is exact, and one ulp can flip an IoU across a threshold.
        let json = r#"[{"image_id": 1, "category_id": 1, "bbox": [1.0999999999999999, 14.774999999999999, 0.1, 2e-3],
                        "score": 0.30000000000000004}]"#;
        let r = parse_coco_results(json).unwrap();
        let b = r[0].prediction.bbox;
        assert_eq!(b.x, "1.0999999999999999".parse::<f64>().unwrap());
        assert_eq!(b.y, "14.774999999999999".parse::<f64>().unwrap());
        assert_eq!(r[0].prediction.score, 0.1 + 0.2);
    }

    #[test]
    fn bad_dataset_is_refused() {
        assert!(parse_coco_dataset("{").is_err());
        assert!(
            parse_coco_dataset(
                r#"{"images": [], "annotations": [], "categories": [{"id": 1, "skeleton": [[0, 1]]}]}"#
            )
            .is_err()
        );
        let no_bbox = r#"{"images": [{"id": 1, "file_name": "a", "width": 1, "height": 1}],
                          "annotations": [{"id": 1, "image_id": 1, "category_id": 1}]}"#;
        assert!(matches!(parse_coco_dataset(no_bbox), Err(EvalError::Coco(_))));
    }

    #[test]
    fn results_round_trip() {
        let json = r#"[
          {"image_id": 7, "category_id": 1, "bbox": [10, 20, 30, 40], "score": 0.9,
           "keypoints": [1, 2, 0.5, 3, 4, 0.25]},
          {"image_id": "img_003", "category_id": 2, "score": 0.5,
           "segmentation": {"size": [480, 640], "counts": "0:fo[9"}}
        ]"#;
        let r = parse_coco_results(json).unwrap();
        assert_eq!(r[0].image, CocoImageRef::Id(7));
        assert_eq!(r[0].prediction.keypoints.as_ref().unwrap()[1], KeypointXyv { x: 3.0, y: 4.0, v: 0.25 });
        // No bbox: the RLE's box (10 pixels from the top of column 0).
        assert_eq!(r[1].prediction.bbox, BoxXywh { x: 0.0, y: 0.0, w: 1.0, h: 10.0 });
        let again = parse_coco_results(&write_coco_results(&r).unwrap()).unwrap();
        assert_eq!(again, r);
        let d = parse_coco_dataset(DATASET).unwrap();
        let paired = pair_results(d.images.clone(), r).unwrap();
        assert_eq!(paired[0].predictions.len(), 1);
        assert_eq!(paired[1].predictions[0].class_id, 2);
        let stray = vec![CocoResult {
            image: CocoImageRef::Id(5),
            prediction: PredObject::from_box(1, BoxXywh { x: 0.0, y: 0.0, w: 1.0, h: 1.0 }, 0.5),
        }];
        assert!(pair_results(d.images, stray).is_err());
    }
}

//! Labelme JSON (one file per image: `imagePath`, `imageWidth`, `imageHeight`, `shapes`)
//! as ground truth — the tool seed 003 annotated its tomatoes with.
//!
//! Conventions accepted (labels compared after [`normalize_label`]: case-insensitive,
//! spaces and hyphens as underscores, British "centre" as "center"):
//! - `rectangle` labelled with a class name → an object with that box (two opposite
//!   corners in any order).
//! - `polygon` labelled with a class name (also a shape with no `shape_type`, as old
//!   Labelme writes) → an object's mask; its box is the polygon's extent unless a
//!   rectangle of the same class shares its `group_id`.
//! - Shapes of the same class with the same non-null `group_id` are one object (a box
//!   plus one or more polygon parts).
//! - `point` labelled with a keypoint name (e.g. `branch_point`, `abscission`, `calyx`,
//!   `fruit_center` for seed 003's tomato) → that keypoint of an object, visibility 2
//!   (1 when the shape's flags say `"occluded": true`). Which object: the one with the
//!   same `group_id` if there is one; else the object whose box contains the point (the
//!   smallest such box when boxes overlap). seed 003's boxes contain all four keypoints.
//! - Keypoints an object lacks are "not labelled" (v = 0), as seed 003 left severely
//!   occluded ones out.
//! - Anything else (circles, lines, points outside every box, unknown point labels, a
//!   second point for the same keypoint) is skipped with a warning; a rectangle or
//!   polygon with an unknown class is an error (it would silently change the scores).

use serde::Deserialize;

use super::error::EvalError;
use super::types::{BoxXywh, GtObject, ImageTruth, KeypointXyv, Segmentation, base_name};

/// A parsed Labelme file.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelmeImage {
    /// The ground truth (`file_name` is the base name of `imagePath`).
    pub truth: ImageTruth,
    /// Shapes skipped and why.
    pub warnings: Vec<String>,
}

#[derive(Deserialize)]
#[serde(rename_all = "camelCase")]
struct RawFile {
    #[serde(default)]
    image_path: String,
    image_width: u32,
    image_height: u32,
    #[serde(default)]
    shapes: Vec<RawShape>,
}

#[derive(Deserialize)]
struct RawShape {
    label: String,
    points: Vec<[f64; 2]>,
    #[serde(default)]
    group_id: Option<i64>,
    #[serde(default)]
    shape_type: Option<String>,
    #[serde(default)]
    flags: Option<serde_json::Map<String, serde_json::Value>>,
}

/// The form labels are compared in: lower case, spaces and hyphens as underscores,
/// "centre" as "center".
pub fn normalize_label(label: &str) -> String {
    label.trim().to_lowercase().replace([' ', '-'], "_").replace("centre", "center")
}

struct Building {
    class_id: usize,
    group: Option<i64>,
    rect: Option<BoxXywh>,
    polygons: Vec<Vec<f64>>,
    keypoints: Vec<KeypointXyv>,
}

impl Building {
    fn bbox(&self) -> Option<BoxXywh> {
        self.rect.or_else(|| Segmentation::Polygons(self.polygons.clone()).extent())
    }
}

/// Parses one Labelme file as the ground truth of image `image_id`. `class_names[i]`
/// is class `i`; `keypoint_names` gives the keypoint order (empty: no keypoints).
pub fn parse_labelme(
    json: &str,
    image_id: u64,
    class_names: &[String],
    keypoint_names: &[String],
) -> Result<LabelmeImage, EvalError> {
    let raw: RawFile = serde_json::from_str(json)?;
    let classes: Vec<String> = class_names.iter().map(|c| normalize_label(c)).collect();
    let kp_names: Vec<String> = keypoint_names.iter().map(|c| normalize_label(c)).collect();
    let mut objects: Vec<Building> = Vec::new();
    let mut points = Vec::new();
    let mut warnings = Vec::new();
    for (n, s) in raw.shapes.into_iter().enumerate() {
        let kind = s.shape_type.as_deref().unwrap_or("polygon");
        let label = normalize_label(&s.label);
        let what = format!("shape {n} (`{}`, {kind})", s.label);
        match kind {
            "rectangle" | "polygon" => {
                let class_id = classes.iter().position(|c| *c == label).ok_or_else(|| {
                    EvalError::Labelme(format!("{what}: unknown class; expected one of {class_names:?}"))
                })?;
                if (kind == "rectangle" && s.points.len() != 2) || (kind == "polygon" && s.points.len() < 3) {
                    warnings.push(format!("{what}: {} points, skipped", s.points.len()));
                    continue;
                }
                let existing = s
                    .group_id
                    .and_then(|g| objects.iter().position(|o| o.class_id == class_id && o.group == Some(g)));
                let o = match existing {
                    Some(i) => &mut objects[i],
                    None => {
                        objects.push(Building {
                            class_id,
                            group: s.group_id,
                            rect: None,
                            polygons: vec![],
                            keypoints: vec![KeypointXyv::MISSING; kp_names.len()],
                        });
                        let last = objects.len() - 1;
                        &mut objects[last]
                    }
                };
                if kind == "rectangle" {
                    let [[x1, y1], [x2, y2]] = [s.points[0], s.points[1]];
                    if o.rect.is_some() {
                        warnings
                            .push(format!("{what}: a second rectangle in group {:?}, skipped", s.group_id));
                    } else {
                        o.rect = Some(BoxXywh::from_corners(x1.min(x2), y1.min(y2), x1.max(x2), y1.max(y2)));
                    }
                } else {
                    o.polygons.push(s.points.iter().flat_map(|p| [p[0], p[1]]).collect());
                }
            }
            "point" => match (kp_names.iter().position(|k| *k == label), s.points.first()) {
                (Some(k), Some(&[x, y])) => {
                    let occluded = s.flags.as_ref().and_then(|f| f.get("occluded")).and_then(|v| v.as_bool())
                        == Some(true);
                    points.push((
                        what,
                        k,
                        s.group_id,
                        KeypointXyv { x, y, v: if occluded { 1.0 } else { 2.0 } },
                    ));
                }
                (None, _) => {
                    warnings.push(format!("{what}: not a keypoint name {keypoint_names:?}, skipped"))
                }
                (_, None) => warnings.push(format!("{what}: no coordinates, skipped")),
            },
            other => warnings.push(format!("{what}: shape type `{other}` not used, skipped")),
        }
    }
    for (what, k, group, kp) in points {
        let by_group = group.and_then(|g| objects.iter().position(|o| o.group == Some(g)));
        let target = by_group.or_else(|| {
            objects
                .iter()
                .enumerate()
                .filter_map(|(i, o)| o.bbox().map(|b| (i, b)))
                .filter(|(_, b)| kp.x >= b.x && kp.x <= b.x2() && kp.y >= b.y && kp.y <= b.y2())
                .min_by(|a, b| a.1.area_px2().total_cmp(&b.1.area_px2()))
                .map(|(i, _)| i)
        });
        match target {
            None => warnings.push(format!("{what}: in no object's group or box, skipped")),
            Some(i) if objects[i].keypoints[k].is_labelled() => {
                warnings.push(format!("{what}: object {} already has this keypoint, skipped", i + 1));
            }
            Some(i) => objects[i].keypoints[k] = kp,
        }
    }
    let objects = objects
        .into_iter()
        .enumerate()
        .filter_map(|(i, o)| {
            let bbox = o.bbox()?;
            let mut g = GtObject::from_box(i as u64 + 1, o.class_id, bbox);
            g.keypoints = (!kp_names.is_empty()).then_some(o.keypoints);
            g.segmentation = (!o.polygons.is_empty()).then_some(Segmentation::Polygons(o.polygons));
            Some(g)
        })
        .collect();
    Ok(LabelmeImage {
        truth: ImageTruth {
            image_id,
            file_name: base_name(&raw.image_path).to_string(),
            width: raw.image_width,
            height: raw.image_height,
            objects,
        },
        warnings,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    const TOMATO: &str = r#"{
      "version": "5.2.1", "flags": {},
      "shapes": [
        {"label": "mature", "points": [[420.0, 310.0], [300.0, 120.0]], "group_id": null,
         "description": "", "shape_type": "rectangle", "flags": {}, "mask": null},
        {"label": "branch_point", "points": [[360.0, 125.0]], "group_id": null, "shape_type": "point", "flags": {}},
        {"label": "Abscission", "points": [[362.0, 150.0]], "group_id": null, "shape_type": "point", "flags": {}},
        {"label": "calyx", "points": [[365.0, 185.0]], "group_id": null, "shape_type": "point",
         "flags": {"occluded": true}},
        {"label": "immature", "points": [[600, 100], [700, 100], [700, 200], [600, 200]], "group_id": 4,
         "shape_type": "polygon", "flags": {}},
        {"label": "immature", "points": [[590, 90], [710, 210]], "group_id": 4, "shape_type": "rectangle", "flags": {}},
        {"label": "fruit centre", "points": [[650, 150]], "group_id": 4, "shape_type": "point", "flags": {}},
        {"label": "fruit_center", "points": [[360, 250]], "group_id": null, "shape_type": "point", "flags": {}},
        {"label": "calyx", "points": [[5, 5]], "group_id": null, "shape_type": "point", "flags": {}},
        {"label": "mature", "points": [[1, 1], [3, 3]], "shape_type": "circle", "flags": {}}
      ],
      "imagePath": "..\\images\\IMG_0042.jpg", "imageData": null, "imageHeight": 720, "imageWidth": 1280
    }"#;

    #[test]
    fn tomato_boxes_polygons_and_keypoints() {
        let classes = names(&["mature", "immature"]);
        let kps = names(&["branch_point", "abscission", "calyx", "fruit_center"]);
        let r = parse_labelme(TOMATO, 42, &classes, &kps).unwrap();
        let t = &r.truth;
        assert_eq!((t.file_name.as_str(), t.width, t.height, t.image_id), ("IMG_0042.jpg", 1280, 720, 42));
        assert_eq!(t.objects.len(), 2);
        let a = &t.objects[0];
        assert_eq!(a.class_id, 0);
        assert_eq!(a.bbox, BoxXywh::from_corners(300.0, 120.0, 420.0, 310.0));
        let k = a.keypoints.as_ref().unwrap();
        assert_eq!(k[0], KeypointXyv { x: 360.0, y: 125.0, v: 2.0 });
        assert_eq!(k[1].y, 150.0);
        assert_eq!(k[2].v, 1.0);
        assert_eq!(k[3], KeypointXyv { x: 360.0, y: 250.0, v: 2.0 });
        let b = &t.objects[1];
        assert_eq!(b.class_id, 1);
        // The rectangle of the group wins over the polygon's extent; the polygon is the mask.
        assert_eq!(b.bbox, BoxXywh::from_corners(590.0, 90.0, 710.0, 210.0));
        assert!(
            matches!(&b.segmentation, Some(Segmentation::Polygons(p)) if p.len() == 1 && p[0].len() == 8)
        );
        let kb = b.keypoints.as_ref().unwrap();
        assert_eq!(kb[3], KeypointXyv { x: 650.0, y: 150.0, v: 2.0 });
        assert!(!kb[0].is_labelled());
        // The stray calyx at (5, 5) and the circle are reported.
        assert_eq!(r.warnings.len(), 2, "{:?}", r.warnings);
    }

    #[test]
    fn unknown_class_is_an_error() {
        let e = parse_labelme(TOMATO, 1, &names(&["mature"]), &[]).unwrap_err();
        assert!(e.to_string().contains("unknown class"), "{e}");
    }

    #[test]
    fn no_keypoint_names_means_no_keypoints() {
        let r = parse_labelme(TOMATO, 1, &names(&["mature", "immature"]), &[]).unwrap();
        assert!(r.truth.objects.iter().all(|o| o.keypoints.is_none()));
    }

    #[test]
    fn label_normalisation() {
        assert_eq!(normalize_label(" Fruit Centre "), "fruit_center");
        assert_eq!(normalize_label("branch-point"), "branch_point");
    }
}

//! The per-image stage: the fruit model (a semantic segmenter, a `yolov8-seg` instance
//! segmenter, or a plain detector) → fruit circles and ribbons, and the image the
//! registration correlates.
//!
//! Classes are read by name: a class whose name contains `ribbon` marks plot boundaries;
//! `background` is nothing; every other class is fruit.

use std::collections::BTreeMap;

use image::{GrayImage, Luma, RgbImage};
use ndarray::{Array4, Axis, Ix4};

use super::fruit::{
    FruitObs, FruitParams, FruitRejection, Region, RibbonObs, class_regions, fruit_from_region,
    ribbons_from_regions,
};
use super::register::GrayF32;
use crate::decode::{DecodeError, Object, argmax_labels};
use crate::engine::{Engine, Tensor};
use crate::formats::{ModelFormat, ModelSpec};
use crate::frame::Frame;
use crate::pipeline::{DetectorRun, PipelineError, Timings, detect_batch};
use crate::preprocess::{Placement, place_into};

/// The models of a phenotyping run.
#[derive(Debug, Clone, Copy)]
pub struct RowModels<'a> {
    /// Fruit (and, when it has ribbon classes, ribbons).
    pub fruit: &'a ModelSpec,
    /// A separate ribbon model (detector or segmenter), when the fruit model has none.
    pub ribbons: Option<&'a ModelSpec>,
}

/// What a class of a model means to this pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClassMeaning {
    /// Nothing.
    Background,
    /// A fruit.
    Fruit,
    /// A plot-boundary ribbon.
    Ribbon,
}

/// The meaning of a class name (see the module doc).
pub fn class_meaning(name: &str) -> ClassMeaning {
    let lower = name.to_ascii_lowercase();
    if lower.contains("ribbon") {
        ClassMeaning::Ribbon
    } else if lower == "background" || lower == "bg" {
        ClassMeaning::Background
    } else {
        ClassMeaning::Fruit
    }
}

/// Parameters of the per-image stage.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageParams {
    /// Fruit fits and the depth gate.
    pub fruit: FruitParams,
    /// Weight of the segmentation in the registration image; the rest is grey level (seed
    /// 002 §2.4: "heavily biased towards the tomato segmentations").
    pub mix_fruit_weight: f32,
    /// Longest side of the registration image, pixels: camera images are shrunk to it
    /// (never enlarged); phase correlation is sub-pixel, so half of 1280 px loses nothing.
    pub registration_max_side: u32,
}

impl ImageParams {
    /// Scale of the registration image of a `w × h` camera image.
    pub fn registration_scale(&self, w: u32, h: u32) -> f64 {
        (f64::from(self.registration_max_side) / f64::from(w.max(h).max(1))).min(1.0)
    }
}

impl Default for ImageParams {
    fn default() -> Self {
        Self { fruit: FruitParams::default(), mix_fruit_weight: 0.8, registration_max_side: 640 }
    }
}

/// The result of one image.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageAnalysis {
    /// Fruit kept.
    pub fruit: Vec<FruitObs>,
    /// Candidates dropped, by reason.
    pub rejected: BTreeMap<FruitRejection, usize>,
    /// Ribbons.
    pub ribbons: Vec<RibbonObs>,
    /// The registration image at `registration_scale`.
    pub mix: GrayF32,
}

/// Per image: the class label of every pixel (0 = none), image-sized, and the class
/// names that go with the labels (index = label − 1).
struct PixelClasses {
    labels: GrayImage,
    names: Vec<String>,
    /// Instance regions from masks or boxes (detectors); semantic models use `labels`.
    instances: Vec<(Region, String)>,
}

/// The semantic segmenter on whole images: letterboxed into its input, argmax, mapped back
/// to image pixels by nearest cell.
fn run_semantic(
    images: &[&RgbImage],
    spec: &ModelSpec,
    engine: &dyn Engine,
    timings: &mut Timings,
) -> Result<Vec<PixelClasses>, PipelineError> {
    let (in_w, in_h) = (spec.input_w, spec.input_h);
    let plane = 3 * in_w * in_h;
    let mut out = Vec::with_capacity(images.len());
    for group in images.chunks(spec.max_batch.max(1)) {
        let placements: Vec<Placement> = group
            .iter()
            .map(|i| Placement::letterbox(i.width() as usize, i.height() as usize, in_w, in_h))
            .collect();
        let input = timings.time("preprocess", || {
            let mut data = vec![0f32; group.len() * plane];
            for ((img, p), chunk) in group.iter().zip(&placements).zip(data.chunks_mut(plane)) {
                place_into(img, p, in_w, in_h, 0.0, spec.format.preprocessing(), chunk);
            }
            Array4::from_shape_vec((group.len(), 3, in_h, in_w), data)
        });
        let input = input.map_err(|e| PipelineError::Internal(e.to_string()))?;
        let outputs = timings.time(&format!("infer:{}", spec.name), || {
            engine.run(&spec.name, vec![("input".to_string(), Tensor::F32(input.into_dyn()))])
        })?;
        let logits = outputs
            .iter()
            .find_map(|(_, t)| t.as_f32().and_then(|a| a.view().into_dimensionality::<Ix4>().ok()))
            .ok_or_else(|| DecodeError {
                format: spec.format,
                reason: format!("{}: no float32 [B,C,h,w] output", spec.name),
            })?;
        let (b, c, lh, lw) = logits.dim();
        if b != group.len()
            || lh == 0
            || lw == 0
            || (!spec.class_names.is_empty() && c != spec.class_names.len())
        {
            let reason = format!(
                "{}: logits {:?} for a batch of {} and {} classes",
                spec.name,
                logits.shape(),
                group.len(),
                spec.class_names.len()
            );
            return Err(PipelineError::Decode(DecodeError { format: spec.format, reason }));
        }
        timings.time("postprocess", || {
            for (i, (img, p)) in group.iter().zip(&placements).enumerate() {
                let map = argmax_labels(logits.index_axis(Axis(0), i));
                let (sx, sy) = (lw as f64 / in_w as f64, lh as f64 / in_h as f64);
                let labels = GrayImage::from_fn(img.width(), img.height(), |u, v| {
                    let (x, y) = p.to_input(f64::from(u) + 0.5, f64::from(v) + 0.5);
                    let cell = map.get(((x * sx) as usize).min(lw - 1), ((y * sy) as usize).min(lh - 1));
                    Luma([cell.map_or(0, |c| c.saturating_add(1))])
                });
                let names = (0..c).map(|k| spec.class_name(k)).collect();
                out.push(PixelClasses { labels, names, instances: Vec::new() });
            }
        });
    }
    Ok(out)
}

/// A region from a decoded object: its mask, else the disc inscribed in its box.
fn object_region(o: &Object, image_w: u32, image_h: u32) -> Option<Region> {
    if let Some(m) = &o.mask {
        let mut mask = GrayImage::new(m.w as u32, m.h as u32);
        for (u, v) in m.pixels() {
            mask.put_pixel((u - m.x0) as u32, (v - m.y0) as u32, Luma([255]));
        }
        return Some(Region { x0: m.x0 as u32, y0: m.y0 as u32, mask });
    }
    let b = o.detection.bbox;
    let span = b.pixel_span(image_w, image_h)?;
    let (x0, y0, x1, y1) = (span.u0, span.v0, span.u1, span.v1);
    let (cx, cy) = b.center();
    let r = f64::from(b.width().min(b.height())) / 2.0;
    let mask = GrayImage::from_fn(x1 - x0, y1 - y0, |x, y| {
        let d = (f64::from(x + x0) + 0.5 - f64::from(cx)).hypot(f64::from(y + y0) + 0.5 - f64::from(cy));
        Luma([if d <= r { 255 } else { 0 }])
    });
    Some(Region { x0, y0, mask })
}

fn run_detector(
    images: &[&RgbImage],
    spec: &ModelSpec,
    engine: &dyn Engine,
    timings: &mut Timings,
) -> Result<Vec<PixelClasses>, PipelineError> {
    let run = DetectorRun { spec, nms: spec.nms, num_keypoints: 0 };
    let objects = detect_batch(images, &run, engine, timings)?;
    Ok(images
        .iter()
        .zip(objects)
        .map(|(img, objs)| PixelClasses {
            labels: GrayImage::new(img.width(), img.height()),
            names: spec.class_names.clone(),
            instances: objs
                .iter()
                .filter_map(|o| {
                    object_region(o, img.width(), img.height())
                        .map(|r| (r, spec.class_name(o.detection.class_id)))
                })
                .collect(),
        })
        .collect())
}

fn run_model(
    images: &[&RgbImage],
    spec: &ModelSpec,
    engine: &dyn Engine,
    timings: &mut Timings,
) -> Result<Vec<PixelClasses>, PipelineError> {
    match spec.format {
        ModelFormat::Semantic => run_semantic(images, spec, engine, timings),
        ModelFormat::Simcc => {
            Err(PipelineError::Models(format!("{}: a keypoint model cannot find fruit", spec.name)))
        }
        _ => run_detector(images, spec, engine, timings),
    }
}

/// The registration image: `w·segmentation + (1 − w)·grey`, resized to `scale`.
fn registration_mix(rgb: &RgbImage, segmented: &GrayImage, weight: f32, scale: f64) -> GrayF32 {
    let mix = GrayImage::from_fn(rgb.width(), rgb.height(), |x, y| {
        let p = rgb.get_pixel(x, y).0;
        let grey = (0.299 * f32::from(p[0]) + 0.587 * f32::from(p[1]) + 0.114 * f32::from(p[2])) / 255.0;
        let seg = if segmented.get_pixel(x, y).0[0] != 0 { 1.0 } else { 0.0 };
        Luma([((weight * seg + (1.0 - weight) * grey) * 255.0).round() as u8])
    });
    let (w, h) = (
        ((f64::from(rgb.width()) * scale).round() as u32).max(1),
        ((f64::from(rgb.height()) * scale).round() as u32).max(1),
    );
    let resized = if (w, h) == mix.dimensions() {
        mix
    } else {
        image::imageops::resize(&mix, w, h, image::imageops::FilterType::Triangle)
    };
    GrayF32::from_gray8(&resized)
}

fn analyse_one(
    frame: &Frame,
    classes: Vec<PixelClasses>,
    params: &ImageParams,
) -> Result<ImageAnalysis, PipelineError> {
    let (Some(depth), Some(camera)) = (frame.depth(), frame.camera()) else {
        return Err(PipelineError::BadFrame("phenotyping needs depth and camera intrinsics".to_string()));
    };
    let (w, h) = (frame.width(), frame.height());
    let mut segmented = GrayImage::new(w, h);
    let mut fruit = Vec::new();
    let mut rejected = BTreeMap::new();
    let mut ribbons = Vec::new();
    let mut keep = |region: &Region, meaning: ClassMeaning, name: &str, segmented: &mut GrayImage| {
        for (x, y, p) in region.mask.enumerate_pixels() {
            if p.0[0] != 0 && x + region.x0 < w && y + region.y0 < h {
                segmented.put_pixel(x + region.x0, y + region.y0, Luma([255]));
            }
        }
        match meaning {
            ClassMeaning::Fruit => match fruit_from_region(region, w, h, depth, camera, &params.fruit) {
                Ok(f) => fruit.push(f),
                Err(r) => *rejected.entry(r).or_insert(0) += 1,
            },
            ClassMeaning::Ribbon => {
                ribbons.extend(ribbons_from_regions(std::slice::from_ref(region), name, &params.fruit))
            }
            ClassMeaning::Background => {}
        }
    };
    for pc in classes {
        for (k, name) in pc.names.iter().enumerate() {
            let meaning = class_meaning(name);
            if meaning == ClassMeaning::Background
                || pc.labels.as_raw().iter().all(|l| usize::from(*l) != k + 1)
            {
                continue;
            }
            for region in class_regions(&pc.labels, (k + 1) as u8) {
                keep(&region, meaning, name, &mut segmented);
            }
        }
        for (region, name) in &pc.instances {
            keep(region, class_meaning(name), name, &mut segmented);
        }
    }
    let scale = params.registration_scale(w, h);
    let mix = registration_mix(frame.rgb(), &segmented, params.mix_fruit_weight, scale);
    Ok(ImageAnalysis { fruit, rejected, ribbons, mix })
}

/// Runs the models on a batch of frames (one engine run per model and batch) and analyses
/// each; every frame needs depth and intrinsics.
pub fn analyse_batch(
    frames: &[&Frame],
    models: &RowModels<'_>,
    params: &ImageParams,
    engine: &dyn Engine,
    timings: &mut Timings,
) -> Result<Vec<ImageAnalysis>, PipelineError> {
    let images: Vec<&RgbImage> = frames.iter().map(|f| f.rgb()).collect();
    let mut per_model = vec![run_model(&images, models.fruit, engine, timings)?];
    if let Some(r) = models.ribbons.filter(|r| r.name != models.fruit.name) {
        let mut ribbon_only = run_model(&images, r, engine, timings)?;
        // Only its ribbon classes count: fruit come from the fruit model.
        for pc in &mut ribbon_only {
            pc.instances.retain(|(_, n)| class_meaning(n) == ClassMeaning::Ribbon);
            for n in &mut pc.names {
                if class_meaning(n) != ClassMeaning::Ribbon {
                    *n = "background".to_string();
                }
            }
        }
        per_model.push(ribbon_only);
    }
    let mut columns: Vec<std::vec::IntoIter<PixelClasses>> =
        per_model.into_iter().map(Vec::into_iter).collect();
    timings.time("phenotype", || {
        frames
            .iter()
            .map(|f| {
                let classes: Vec<PixelClasses> = columns.iter_mut().filter_map(Iterator::next).collect();
                analyse_one(f, classes, params)
            })
            .collect()
    })
}

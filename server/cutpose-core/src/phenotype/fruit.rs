//! Fruit and ribbon observations of one image: a circle per fruit, its radius in mm from
//! depth, the front-row depth gate; ribbon centres.

use image::GrayImage;
use imageproc::region_labelling::{Connectivity, connected_components};
use serde::{Deserialize, Serialize};

use super::circle::{ArcParams, fit_longest_arc, outer_contour};
use crate::camera::CameraIntrinsics;
use crate::depth::DepthImage;

/// The median depth over the visible disc of a sphere lies `√½·R` in front of its centre
/// (for uniform area, ρ²/R² is uniform, and the median of `√(1 − U)` is `√½`).
pub const MEDIAN_DEPTH_TO_CENTRE: f64 = std::f64::consts::FRAC_1_SQRT_2;

/// One fruit seen in one image.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FruitObs {
    /// Centre x, image pixels.
    pub u: f64,
    /// Centre y, image pixels.
    pub v: f64,
    /// Radius, pixels.
    pub r_px: f64,
    /// Radius, millimetres (from depth).
    pub r_mm: f64,
    /// Depth of the fruit centre, metres.
    pub depth_m: f64,
    /// Share of the outline on the fitted arc.
    pub arc_fraction: f64,
    /// Whether the image border cuts the fruit.
    pub at_border: bool,
}

/// One ribbon seen in one image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RibbonObs {
    /// Centre x, image pixels.
    pub u: f64,
    /// Centre y, image pixels.
    pub v: f64,
    /// Ribbon class name.
    pub class: String,
}

/// Why a fruit candidate was not kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Hash, PartialOrd, Ord)]
#[serde(rename_all = "kebab-case")]
pub enum FruitRejection {
    /// Fewer mask pixels than `min_area_px`.
    TooSmall,
    /// No circle could be fitted to the outline.
    NoCircle,
    /// No valid depth inside the fruit.
    NoDepth,
    /// Outside the front-row depth range (a fruit of the row behind, or noise).
    NotFrontRow,
}

/// Parameters of the per-image stage.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FruitParams {
    /// Front-row gate: nearest fruit-centre depth kept, metres.
    pub depth_min_m: f64,
    /// Front-row gate: farthest fruit-centre depth kept, metres.
    pub depth_max_m: f64,
    /// Smallest fruit mask, pixels.
    pub min_area_px: usize,
    /// Smallest ribbon region, pixels.
    pub min_ribbon_area_px: usize,
    /// The longest-arc fit.
    pub arc: ArcParams,
}

impl Default for FruitParams {
    fn default() -> Self {
        // Seed 002 §2.1: the cameras are "roughly at a distance of 0.5 m from the plants";
        // the next row stands a path (≥ 1 m) further. 0.2–0.9 m keeps the front row only.
        Self {
            depth_min_m: 0.2,
            depth_max_m: 0.9,
            min_area_px: 30,
            min_ribbon_area_px: 20,
            arc: ArcParams::default(),
        }
    }
}

/// Radius (mm) and centre depth (m) of a sphere whose silhouette has radius `r_px` and
/// whose visible disc has median depth `median_m`: `R = r·z/f` at the centre depth
/// `z = median + √½·R`, solved for `R`.
pub fn radius_mm_from_depth(r_px: f64, median_m: f64, focal_px: f64) -> Option<(f64, f64)> {
    let denom = focal_px - MEDIAN_DEPTH_TO_CENTRE * r_px;
    if !(denom > 0.0 && median_m > 0.0 && r_px > 0.0) {
        return None;
    }
    let r_m = r_px * median_m / denom;
    Some((r_m * 1e3, median_m + MEDIAN_DEPTH_TO_CENTRE * r_m))
}

/// A binary region of the image: a mask over `x0..x0+w, y0..y0+h` (non-zero = inside).
#[derive(Debug, Clone)]
pub struct Region {
    /// Left, image pixels.
    pub x0: u32,
    /// Top, image pixels.
    pub y0: u32,
    /// The mask.
    pub mask: GrayImage,
}

impl Region {
    fn area(&self) -> usize {
        self.mask.pixels().filter(|p| p.0[0] != 0).count()
    }

    fn pixels(&self) -> impl Iterator<Item = (u32, u32)> + '_ {
        self.mask
            .enumerate_pixels()
            .filter(|(_, _, p)| p.0[0] != 0)
            .map(|(x, y, _)| (x + self.x0, y + self.y0))
    }
}

/// The fruit of one region (a segmentation component or an instance mask).
pub fn fruit_from_region(
    region: &Region,
    image_w: u32,
    image_h: u32,
    depth: &DepthImage,
    camera: &CameraIntrinsics,
    params: &FruitParams,
) -> Result<FruitObs, FruitRejection> {
    if region.area() < params.min_area_px {
        return Err(FruitRejection::TooSmall);
    }
    // One pixel of background around the region so its outline is closed.
    let (w, h) = region.mask.dimensions();
    let mut padded = GrayImage::new(w + 2, h + 2);
    image::imageops::replace(&mut padded, &region.mask, 1, 1);
    let (ox, oy) = (f64::from(region.x0) - 1.0, f64::from(region.y0) - 1.0);
    let contour: Vec<(f64, f64)> =
        outer_contour(&padded).into_iter().map(|(x, y)| (x + ox, y + oy)).collect();
    let fit = fit_longest_arc(&contour, image_w, image_h, &params.arc).ok_or(FruitRejection::NoCircle)?;
    let mut depths: Vec<f32> = region
        .pixels()
        .filter_map(|(x, y)| depth.get(i64::from(x), i64::from(y)))
        .filter(|z| *z > 0.0)
        .collect();
    let median = crate::depth::median_m(&mut depths).ok_or(FruitRejection::NoDepth)?;
    let focal = 0.5 * (camera.fx + camera.fy);
    let (r_mm, depth_m) =
        radius_mm_from_depth(fit.circle.r, f64::from(median), focal).ok_or(FruitRejection::NoDepth)?;
    if !(params.depth_min_m..=params.depth_max_m).contains(&depth_m) {
        return Err(FruitRejection::NotFrontRow);
    }
    Ok(FruitObs {
        u: fit.circle.cx,
        v: fit.circle.cy,
        r_px: fit.circle.r,
        r_mm,
        depth_m,
        arc_fraction: fit.arc_fraction,
        at_border: fit.at_border,
    })
}

/// The 8-connected regions of `label == class` in an image-sized label image.
pub fn class_regions(labels: &GrayImage, class: u8) -> Vec<Region> {
    let binary = GrayImage::from_fn(labels.width(), labels.height(), |x, y| {
        image::Luma([if labels.get_pixel(x, y).0[0] == class { 255 } else { 0 }])
    });
    let components = connected_components(&binary, Connectivity::Eight, image::Luma([0u8]));
    // Bounding boxes first, then one mask per component.
    let mut boxes: Vec<Option<(u32, u32, u32, u32)>> = Vec::new();
    for (x, y, p) in components.enumerate_pixels() {
        let id = p.0[0] as usize;
        if id == 0 {
            continue;
        }
        if boxes.len() < id {
            boxes.resize(id, None);
        }
        let b = boxes[id - 1].get_or_insert((x, y, x, y));
        *b = (b.0.min(x), b.1.min(y), b.2.max(x), b.3.max(y));
    }
    boxes
        .iter()
        .enumerate()
        .filter_map(|(i, b)| {
            let (x0, y0, x1, y1) = (*b)?;
            let id = i as u32 + 1;
            let mask = GrayImage::from_fn(x1 - x0 + 1, y1 - y0 + 1, |x, y| {
                image::Luma([if components.get_pixel(x0 + x, y0 + y).0[0] == id { 255 } else { 0 }])
            });
            Some(Region { x0, y0, mask })
        })
        .collect()
}

/// Ribbon observations of the regions of one ribbon class (centroids of large enough ones).
pub fn ribbons_from_regions(regions: &[Region], class: &str, params: &FruitParams) -> Vec<RibbonObs> {
    regions
        .iter()
        .filter_map(|r| {
            let (mut n, mut sx, mut sy) = (0usize, 0.0, 0.0);
            for (x, y) in r.pixels() {
                n += 1;
                sx += f64::from(x);
                sy += f64::from(y);
            }
            (n >= params.min_ribbon_area_px).then(|| RibbonObs {
                u: sx / n as f64,
                v: sy / n as f64,
                class: class.to_string(),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn radius_from_the_median_depth_of_a_sphere() {
        // R = 30 mm at centre depth 0.5 m, f = 150 px: r_px = 9 px; median = 0.5 − √½·0.03.
        let median = 0.5 - MEDIAN_DEPTH_TO_CENTRE * 0.03;
        let (r_mm, z) = radius_mm_from_depth(9.0, median, 150.0).expect("radius");
        assert!((r_mm - 30.0).abs() < 1e-9 && (z - 0.5).abs() < 1e-12);
        assert!(radius_mm_from_depth(9.0, 0.0, 150.0).is_none());
        assert!(radius_mm_from_depth(300.0, 0.5, 150.0).is_none());
    }

    fn frame_with_disc(depth_m: f32) -> (GrayImage, DepthImage, CameraIntrinsics) {
        let labels = GrayImage::from_fn(80, 60, |x, y| {
            let d = (f64::from(x) - 40.0).hypot(f64::from(y) - 30.0);
            image::Luma([if d <= 10.0 {
                1
            } else if x < 6 && y < 12 {
                2
            } else {
                0
            }])
        });
        let depth = DepthImage::from_metres(80, 60, vec![depth_m; 80 * 60]).expect("depth");
        let cam = CameraIntrinsics { fx: 150.0, fy: 150.0, cx: 40.0, cy: 30.0, depth_scale: 0.001 };
        (labels, depth, cam)
    }

    #[test]
    fn a_disc_region_becomes_one_fruit_and_the_gate_drops_the_back_row() {
        let (labels, depth, cam) = frame_with_disc(0.5);
        let regions = class_regions(&labels, 1);
        assert_eq!(regions.len(), 1);
        let f = fruit_from_region(&regions[0], 80, 60, &depth, &cam, &FruitParams::default()).expect("fruit");
        assert!((f.u - 40.0).abs() < 0.3 && (f.v - 30.0).abs() < 0.3 && (f.r_px - 10.0).abs() < 0.4);
        assert!((f.r_mm - f.r_px * 0.5 / (150.0 - MEDIAN_DEPTH_TO_CENTRE * f.r_px) * 1e3).abs() < 1e-6);
        let (_, far, _) = frame_with_disc(1.6);
        assert_eq!(
            fruit_from_region(&regions[0], 80, 60, &far, &cam, &FruitParams::default()),
            Err(FruitRejection::NotFrontRow)
        );
        let ribbons = ribbons_from_regions(&class_regions(&labels, 2), "ribbon", &FruitParams::default());
        assert_eq!(ribbons.len(), 1);
        assert!((ribbons[0].u - 2.5).abs() < 1e-9 && (ribbons[0].v - 5.5).abs() < 1e-9);
    }
}

//! A seeded synthetic greenhouse row for pipeline P5 (seed 002): a few metres of plants
//! photographed by a row-scanning robot with four cameras, plus the exact answers.
//!
//! World: x along the row, y up, millimetres; everything sits on the plant plane at
//! `plant_distance_m` (no parallax, so registration has an exact answer). A camera at stop
//! `i`, slot `k` sees pixel `u = cx + (x − x_i − mx_k)·s`, `v = cy − (y − h_k − my_k)·s`
//! with `s = f / z` pixels per mm; `x_i` is the true position (nominal step plus jitter),
//! the odometer reads the nominal step plus small noise; `(mx_k, my_k)` are small mount
//! offsets the prediction from the nominal heights does not know.
//!
//! Content: foliage (smooth value noise, green), fruit as shaded red discs (radius `R·s`,
//! depth a sphere: `z − √(R² − ρ²)`), grouped in trusses of 3–6 fruit with gaps of
//! 0.3 R, two ribbons (blue, then yellow) marking plot starts, and a few fruit of the row
//! behind (depth 1.6 m) that the depth gate must drop. Colours follow the rule of the
//! planted row segmenter (`models/generate.py`): fruit `R − G > 80`, blue ribbon
//! `2B − R − G > 150`, yellow ribbon `R + G − 2B > 250`.

#![allow(dead_code)]

use cutpose_core::camera::CameraIntrinsics;
use cutpose_core::depth::DepthImage;
use cutpose_core::phenotype::names::{FileNamePattern, ImageName};
use image::RgbImage;
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

/// Class names of the planted row segmenter, in logit order.
pub const CLASSES: [&str; 4] = ["background", "fruit", "ribbon-blue", "ribbon-yellow"];

/// The colour rule of the planted row segmenter: logits of [`CLASSES`] for an RGB pixel
/// (0–255 units).
pub fn class_logits(r: f32, g: f32, b: f32) -> [f32; 4] {
    [0.0, 0.1 * (r - g - 80.0), 0.1 * (2.0 * b - r - g - 150.0), 0.1 * (r + g - 2.0 * b - 250.0)]
}

/// What to generate.
#[derive(Debug, Clone)]
pub struct RowSpec {
    /// Seed of every random choice.
    pub seed: u64,
    /// Stops of the robot.
    pub stops: usize,
    /// Nominal distance between stops, mm.
    pub step_mm: f64,
    /// Standard deviation of the true stop position around the nominal one, mm.
    pub jitter_mm: f64,
    /// Standard deviation of the odometer reading around the nominal one, mm.
    pub odometer_noise_mm: f64,
    /// Camera heights, mm (slot order; the last is the discarded top camera).
    pub heights_mm: [f64; 4],
    /// Mount offsets `(x, y)` per camera, mm.
    pub mount_mm: [(f64, f64); 4],
    /// Image size, pixels.
    pub width: u32,
    /// Image size, pixels.
    pub height: u32,
    /// Focal length, pixels.
    pub focal_px: f64,
    /// Plant distance, metres.
    pub plant_distance_m: f64,
    /// Ribbon positions along the row, mm (plot starts).
    pub ribbons_mm: [f64; 2],
    /// Mean fruit radius per plot (before, between and after the ribbons), mm.
    pub plot_radius_mm: [f64; 3],
    /// Trusses per plot.
    pub trusses_per_plot: usize,
    /// Shift of the whole robot path (the post-harvest run starts elsewhere), mm.
    pub start_mm: f64,
}

impl Default for RowSpec {
    fn default() -> Self {
        Self {
            seed: 2,
            stops: 6,
            step_mm: 400.0,
            jitter_mm: 12.0,
            odometer_noise_mm: 2.0,
            heights_mm: [930.0, 1630.0, 2300.0, 3000.0],
            mount_mm: [(0.0, 0.0), (8.0, -9.0), (-6.0, 12.0), (0.0, 0.0)],
            width: 320,
            height: 256,
            focal_px: 150.0,
            plant_distance_m: 0.5,
            ribbons_mm: [600.0, 1500.0],
            plot_radius_mm: [29.0, 33.0, 37.0],
            trusses_per_plot: 3,
            start_mm: 0.0,
        }
    }
}

/// One true fruit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrueFruit {
    /// Along the row, mm.
    pub x_mm: f64,
    /// Height, mm.
    pub y_mm: f64,
    /// Radius, mm.
    pub r_mm: f64,
    /// Truss index.
    pub truss: usize,
}

/// One true truss.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrueTruss {
    /// Plot index.
    pub plot: usize,
    /// Harvested between the two runs.
    pub harvested: bool,
}

/// The world of a row: the same for its pre- and post-harvest runs.
#[derive(Debug, Clone)]
pub struct RowWorld {
    /// Front-row fruit.
    pub fruit: Vec<TrueFruit>,
    /// Trusses.
    pub trusses: Vec<TrueTruss>,
    /// Fruit of the row behind `(x, y, r)`, mm.
    pub back_row: Vec<(f64, f64, f64)>,
    /// Ribbons: `(x mm, blue?)`.
    pub ribbons: Vec<(f64, bool)>,
}

/// One generated image.
#[derive(Debug, Clone)]
pub struct RowImage {
    /// Stop index.
    pub stop: usize,
    /// Camera index (0 = lowest; 3 = the top camera).
    pub camera: usize,
    /// What its file name says.
    pub name: ImageName,
    /// Colour.
    pub rgb: RgbImage,
    /// Depth, millimetres (16-bit units at scale 0.001).
    pub depth_mm: Vec<u16>,
}

impl RowImage {
    /// Depth in metres.
    pub fn depth(&self, w: u32, h: u32) -> DepthImage {
        DepthImage::from_u16(w as usize, h as usize, &self.depth_mm, 0.001).expect("depth size")
    }

    /// The file stem under the default pattern.
    pub fn stem(&self) -> String {
        FileNamePattern::default().format(&self.name)
    }
}

/// A generated run.
#[derive(Debug, Clone)]
pub struct RowRun {
    /// The images, stop by stop, camera by camera.
    pub images: Vec<RowImage>,
    /// The true stop positions, mm.
    pub stop_mm: Vec<f64>,
    /// Intrinsics of every camera.
    pub camera: CameraIntrinsics,
}

impl RowSpec {
    /// Pixels per millimetre at the plants.
    pub fn px_per_mm(&self) -> f64 {
        self.focal_px / (self.plant_distance_m * 1e3)
    }

    /// The intrinsics.
    pub fn camera(&self) -> CameraIntrinsics {
        CameraIntrinsics {
            fx: self.focal_px,
            fy: self.focal_px,
            cx: f64::from(self.width) / 2.0,
            cy: f64::from(self.height) / 2.0,
            depth_scale: 0.001,
        }
    }

    /// True offset of camera `slot` in the column frame (camera 0's image), pixels.
    pub fn camera_offset_px(&self, slot: usize) -> (f64, f64) {
        let s = self.px_per_mm();
        let (m0, mk) = (self.mount_mm[0], self.mount_mm[slot]);
        ((mk.0 - m0.0) * s, -(self.heights_mm[slot] + mk.1 - self.heights_mm[0] - m0.1) * s)
    }

    /// Row-frame position (x right, y up, origin the lower-left of the first image) of a
    /// world point, given the run's first stop position.
    pub fn to_row_px(&self, first_stop_mm: f64, x_mm: f64, y_mm: f64) -> (f64, f64) {
        let s = self.px_per_mm();
        let c = self.camera();
        let u = c.cx + (x_mm - first_stop_mm - self.mount_mm[0].0) * s;
        let v = c.cy - (y_mm - self.heights_mm[0] - self.mount_mm[0].1) * s;
        (u, f64::from(self.height) - v)
    }

    /// Plot of a world x.
    pub fn plot_of(&self, x_mm: f64) -> usize {
        self.ribbons_mm.iter().filter(|r| **r <= x_mm).count()
    }

    /// The world: trusses spread over each plot, heights within what the kept cameras see;
    /// every other truss (alternating from plot to plot) is harvested, so each plot of
    /// two or more trusses has a harvested and a remaining one.
    pub fn world(&self) -> RowWorld {
        let mut rng = Pcg64::seed_from_u64(self.seed);
        let half_w_mm = f64::from(self.width) / 2.0 / self.px_per_mm();
        let x_lo = self.start_mm - half_w_mm + 120.0;
        let x_hi = self.start_mm + (self.stops - 1) as f64 * self.step_mm + half_w_mm - 120.0;
        let bounds = [x_lo, self.ribbons_mm[0], self.ribbons_mm[1], x_hi];
        let half_h_mm = f64::from(self.height) / 2.0 / self.px_per_mm();
        let (y_lo, y_hi) = (self.heights_mm[0] - half_h_mm + 100.0, self.heights_mm[2] + half_h_mm - 140.0);
        let mut fruit = Vec::new();
        let mut trusses = Vec::new();
        for plot in 0..3 {
            let (a, b) = (bounds[plot] + 90.0, bounds[plot + 1] - 90.0);
            for t in 0..self.trusses_per_plot {
                // Evenly spread along the plot, alternating high and low.
                let x0 = a
                    + (b - a) * (t as f64 + 0.5) / self.trusses_per_plot as f64
                    + rng.random_range(-20.0..20.0);
                let band = (y_hi - y_lo) / 3.0;
                let y0 = y_lo + band * ((t % 3) as f64 + 0.5) + rng.random_range(-30.0..30.0);
                let id = trusses.len();
                trusses.push(TrueTruss { plot, harvested: (t + plot) % 2 == 0 });
                let n = rng.random_range(3..7usize);
                let mean_r = self.plot_radius_mm[plot];
                let (mut x, mut y) = (x0, y0 + 60.0);
                let mut prev_r = 0.0;
                for k in 0..n {
                    let r = mean_r * rng.random_range(0.9..1.1);
                    if k > 0 {
                        // Next fruit below and to one side, 0.3 R apart.
                        let d = 1.15 * (r + prev_r);
                        let angle = if k % 2 == 0 { -0.9f64 } else { -2.2 };
                        x += d * angle.cos();
                        y += d * angle.sin();
                    }
                    fruit.push(TrueFruit { x_mm: x, y_mm: y, r_mm: r, truss: id });
                    prev_r = r;
                }
            }
        }
        let back_row = (0..4)
            .map(|i| (x_lo + (x_hi - x_lo) * (i as f64 + 0.3) / 4.0, y_lo + 40.0 + 150.0 * i as f64, 14.0))
            .collect();
        RowWorld {
            fruit,
            trusses,
            back_row,
            ribbons: vec![(self.ribbons_mm[0], true), (self.ribbons_mm[1], false)],
        }
    }

    /// Renders a run over `world`; `harvested` removes the harvested trusses.
    pub fn render(&self, world: &RowWorld, harvested: bool, seed: u64) -> RowRun {
        let mut rng = Pcg64::seed_from_u64(seed);
        let stop_mm: Vec<f64> = (0..self.stops)
            .map(|i| {
                self.start_mm
                    + i as f64 * self.step_mm
                    + if i == 0 { 0.0 } else { rng.random_range(-2.0..2.0) * self.jitter_mm / 2.0 }
            })
            .collect();
        let odometer: Vec<f64> = (0..self.stops)
            .map(|i| {
                (i as f64 * self.step_mm + rng.random_range(-1.7..1.7) * self.odometer_noise_mm)
                    .round()
                    .max(0.0)
            })
            .collect();
        let fruit: Vec<&TrueFruit> =
            world.fruit.iter().filter(|f| !(harvested && world.trusses[f.truss].harvested)).collect();
        let mut images = Vec::new();
        for (stop, x_stop) in stop_mm.iter().enumerate() {
            for camera in 0..4 {
                let (rgb, depth_mm) = self.render_image(world, &fruit, *x_stop, camera);
                let name = ImageName {
                    time: format!("20190626T22{:02}{:02}", stop / 60, stop % 60),
                    camera: camera as u32,
                    odometer_mm: odometer[stop],
                };
                images.push(RowImage { stop, camera, name, rgb, depth_mm });
            }
        }
        RowRun { images, stop_mm, camera: self.camera() }
    }

    fn render_image(
        &self,
        world: &RowWorld,
        fruit: &[&TrueFruit],
        x_stop: f64,
        camera: usize,
    ) -> (RgbImage, Vec<u16>) {
        let s = self.px_per_mm();
        let c = self.camera();
        let (cam_x, cam_y) =
            (x_stop + self.mount_mm[camera].0, self.heights_mm[camera] + self.mount_mm[camera].1);
        let plane_mm = self.plant_distance_m * 1e3;
        let mut rgb = RgbImage::new(self.width, self.height);
        let mut depth = vec![0u16; (self.width * self.height) as usize];
        for v in 0..self.height {
            for u in 0..self.width {
                let x = cam_x + (f64::from(u) + 0.5 - c.cx) / s;
                let y = cam_y - (f64::from(v) + 0.5 - c.cy) / s;
                let (px, z) = shade(world, fruit, x, y, plane_mm);
                rgb.put_pixel(u, v, image::Rgb(px));
                depth[(v * self.width + u) as usize] = z.round() as u16;
            }
        }
        (rgb, depth)
    }
}

/// Smooth value noise in 0–1 on a lattice of `cell` mm.
fn value_noise(x: f64, y: f64, cell: f64, salt: u64) -> f64 {
    let hash = |i: i64, j: i64| -> f64 {
        let mut h = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
            ^ salt;
        h ^= h >> 31;
        h = h.wrapping_mul(0xD6E8_FEB8_6659_FD93);
        h ^= h >> 32;
        (h & 0xFFFF) as f64 / 65535.0
    };
    let (gx, gy) = (x / cell, y / cell);
    let (i, j) = (gx.floor() as i64, gy.floor() as i64);
    let (fx, fy) = (gx - gx.floor(), gy - gy.floor());
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let top = hash(i, j) * (1.0 - sx) + hash(i + 1, j) * sx;
    let bottom = hash(i, j + 1) * (1.0 - sx) + hash(i + 1, j + 1) * sx;
    top * (1.0 - sy) + bottom * sy
}

/// Colour and depth (mm) of world point `(x, y)`.
fn shade(world: &RowWorld, fruit: &[&TrueFruit], x: f64, y: f64, plane_mm: f64) -> ([u8; 3], f64) {
    for f in fruit {
        let rho = (x - f.x_mm).hypot(y - f.y_mm);
        if rho <= f.r_mm {
            let t = rho / f.r_mm;
            // Lit from the upper left: brighter there, darker towards the rim.
            let light = 0.75 + 0.25 * (1.0 - t * t) + 0.1 * ((f.x_mm - x) + (y - f.y_mm)) / f.r_mm;
            let light = (light * 8.0).round() / 8.0;
            let r = (175.0 + 55.0 * light.clamp(0.0, 1.0)).min(230.0);
            let g = 30.0 + 22.0 * light.clamp(0.0, 1.0);
            let b = 28.0 + 18.0 * light.clamp(0.0, 1.0);
            return ([r as u8, g as u8, b as u8], plane_mm - (f.r_mm * f.r_mm - rho * rho).sqrt());
        }
    }
    for (rx, blue) in &world.ribbons {
        if (x - rx).abs() <= 12.0 && (1000.0..1450.0).contains(&y) {
            let px = if *blue { [40, 70, 215] } else { [232, 212, 40] };
            return (px, plane_mm - 20.0);
        }
    }
    for (bx, by, br) in &world.back_row {
        if (x - bx).hypot(y - by) <= *br {
            return ([185, 40, 38], 1600.0);
        }
    }
    // Leaves in five shades (few levels keep the example PNGs small), flat behind the fruit.
    let n = 0.75 * value_noise(x, y, 60.0, 11) + 0.25 * value_noise(x, y, 25.0, 23);
    let n = (n * 5.0).round() / 5.0;
    let r = 30.0 + 45.0 * n;
    let g = 85.0 + 75.0 * n;
    let b = 30.0 + 35.0 * n;
    ([r as u8, g as u8, b as u8], plane_mm + 80.0)
}

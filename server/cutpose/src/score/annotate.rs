//! Annotated images for `cutpose score --save-images`: `images/<key>.jpg`, the frame's key
//! with its extension replaced (as `labels/` does), drawn on the colour image.
//!
//! What is drawn: each box with its class and score; the keypoints as dots and the
//! skeleton 0–1–2–3 (branch point – abscission – calyx – fruit centre); where a target
//! has a cut pose and the frame a camera, the pedicel frame's axes projected from the cut
//! point, [`AXIS_LENGTH_M`] long: X red, Y green (calyx → abscission), Z blue (the
//! approach direction). Apple targets: the fitted fruit's outline (red), the approach
//! as an arrow from 5 cm in front of the fruit to its surface (blue), and the frame's
//! obstacle boxes (green; the image box of each 3D box's corners), seed 004's colours.
//! Text needs a font ([`super::fonts`]); without one, labels are
//! left out.
//!
//! When: during the run, from the frame already decoded for the pipeline, so nothing is
//! read twice. The image is written (atomically) *before* the frame's journal line: a
//! frame in the journal always has its image, and a kill in between only means the frame
//! is scored and drawn again. Frames journaled by an earlier run without
//! `--save-images` are drawn afterwards by [`write_missing`], which decodes them again.
//! Drawing runs on the pipeline thread: a few milliseconds a frame (mostly the JPEG
//! encoding) next to tens of milliseconds of inference, so it is not worth a pool.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use ab_glyph::PxScale;
use anyhow::Context;
use cutpose_core::apple::Obstacle;
use cutpose_core::camera::CameraIntrinsics;
use cutpose_core::frame::Frame;
use cutpose_core::pose::CutPose;
use cutpose_core::target::Target;
use image::{Rgb, RgbImage};
use imageproc::drawing::{
    draw_filled_circle_mut, draw_filled_rect_mut, draw_hollow_circle_mut, draw_hollow_rect_mut,
    draw_line_segment_mut, draw_text_mut, text_size,
};
use imageproc::rect::Rect;
use nalgebra::{Point3, Vector3};

use super::fonts;
use super::journal::{FrameRecord, write_atomic};
use super::source::FrameSource;

/// Length of the drawn cut-pose axes, metres.
pub const AXIS_LENGTH_M: f64 = 0.03;

/// JPEG quality of the written images.
const JPEG_QUALITY: u8 = 90;

/// Box and label colours, by class id.
const CLASS_COLOURS: [[u8; 3]; 6] =
    [[255, 56, 56], [255, 157, 151], [255, 112, 31], [255, 178, 29], [207, 210, 49], [72, 249, 10]];

/// Keypoint colours, by keypoint index (branch point, abscission, calyx, fruit centre).
const KEYPOINT_COLOURS: [[u8; 3]; 4] = [[255, 0, 255], [0, 255, 255], [255, 255, 0], [255, 128, 0]];

/// The skeleton's edges, by keypoint index.
const SKELETON: [(usize, usize); 3] = [(0, 1), (1, 2), (2, 3)];

/// Where the annotated image of the frame `key` goes under `dir`.
pub fn image_path(dir: &Path, key: &str) -> PathBuf {
    dir.join(Path::new(key).with_extension("jpg"))
}

/// The pixels of the cut point and of the tips of its X, Y and Z axes, each `length_m`
/// long; `None` when the cut point or a tip is behind the camera (or not finite).
pub fn axes_px(pose: &CutPose, camera: &CameraIntrinsics, length_m: f64) -> Option<[(f64, f64); 4]> {
    let origin_in_camera = Point3::from(pose.position);
    // `rotation` is `camera_from_pedicel`, row-major: its columns are the pedicel axes.
    let r = &pose.rotation;
    let axis = |j: usize| Vector3::new(r[0][j], r[1][j], r[2][j]);
    let project = |p: Point3<f64>| camera.project(&p).filter(|(u, v)| u.is_finite() && v.is_finite());
    Some([
        project(origin_in_camera)?,
        project(origin_in_camera + axis(0) * length_m)?,
        project(origin_in_camera + axis(1) * length_m)?,
        project(origin_in_camera + axis(2) * length_m)?,
    ])
}

/// A line `width_px` wide: parallel one-pixel segments across it.
fn thick_line(image: &mut RgbImage, a: (f64, f64), b: (f64, f64), colour: Rgb<u8>, width_px: u32) {
    if ![a.0, a.1, b.0, b.1].iter().all(|v| v.is_finite()) {
        return;
    }
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len = dx.hypot(dy).max(1e-9);
    let (nx, ny) = (-dy / len, dx / len);
    let half = (f64::from(width_px) - 1.0) / 2.0;
    let mut off = -half;
    while off <= half + 1e-9 {
        let (ox, oy) = (nx * off, ny * off);
        draw_line_segment_mut(
            image,
            ((a.0 + ox) as f32, (a.1 + oy) as f32),
            ((b.0 + ox) as f32, (b.1 + oy) as f32),
            colour,
        );
        off += 1.0;
    }
}

/// A rectangle outline `width_px` wide, inside `[x1, y1, x2, y2]`.
fn thick_rect(image: &mut RgbImage, bbox: [f64; 4], colour: Rgb<u8>, width_px: u32) {
    let [x1, y1, x2, y2] = bbox;
    if !bbox.iter().all(|v| v.is_finite()) {
        return;
    }
    for i in 0..width_px {
        let (x, y) = (x1.round() as i32 + i as i32, y1.round() as i32 + i as i32);
        let w = (x2 - x1).round() as i32 - 2 * i as i32;
        let h = (y2 - y1).round() as i32 - 2 * i as i32;
        if w < 1 || h < 1 {
            break;
        }
        draw_hollow_rect_mut(image, Rect::at(x, y).of_size(w as u32, h as u32), colour);
    }
}

/// A label on a filled background, above `(x, y)` (below it when there is no room).
fn label(image: &mut RgbImage, x: f64, y: f64, text: &str, background: Rgb<u8>, scale_px: f32) {
    let Some(font) = fonts::font() else { return };
    let scale = PxScale::from(scale_px);
    let (w, h) = text_size(scale, font, text);
    let pad = 2;
    let (bw, bh) = (w as i32 + 2 * pad, h as i32 + 2 * pad);
    let x = x.round() as i32;
    let top = if y.round() as i32 - bh >= 0 { y.round() as i32 - bh } else { y.round() as i32 };
    draw_filled_rect_mut(image, Rect::at(x, top).of_size(bw.max(1) as u32, bh.max(1) as u32), background);
    draw_text_mut(image, Rgb([255, 255, 255]), x + pad, top + pad, scale, font, text);
}

/// The image box `[x1, y1, x2, y2]` of a 3D box's eight corners; `None` when a corner is
/// behind the camera.
pub fn obstacle_px(o: &Obstacle, camera: &CameraIntrinsics) -> Option<[f64; 4]> {
    let mut b = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
    for corner in 0..8 {
        let pick = |k: usize| if corner & (1 << k) == 0 { o.min[k] } else { o.max[k] };
        let p = Point3::new(pick(0), pick(1), pick(2));
        if p.z <= 0.0 {
            return None;
        }
        let (u, v) = camera.project(&p)?;
        b = [b[0].min(u), b[1].min(v), b[2].max(u), b[3].max(v)];
    }
    b.iter().all(|v| v.is_finite()).then_some(b)
}

/// Draws an apple target's fruit outline and approach arrow.
fn draw_fruit(image: &mut RgbImage, t: &Target, camera: &CameraIntrinsics, line_px: u32) {
    let (Some(fruit), Some(grasp)) = (&t.fruit, &t.grasp_pose) else { return };
    let c = Point3::from(fruit.center);
    let Some((u, v)) = camera.project(&c).filter(|(u, v)| u.is_finite() && v.is_finite()) else { return };
    let r_px = camera.fx * fruit.radius_m / c.z.max(1e-6);
    for k in 0..line_px {
        let r = (r_px + f64::from(k)).round() as i32;
        draw_hollow_circle_mut(image, (u.round() as i32, v.round() as i32), r.max(1), Rgb([255, 0, 0]));
    }
    let a = Vector3::from(grasp.direction);
    let tip = c - a * fruit.radius_m;
    let tail = c - a * (fruit.radius_m + 0.05);
    if let (Some(p), Some(q)) = (camera.project(&tail), camera.project(&tip)) {
        let blue = Rgb([0, 0, 255]);
        thick_line(image, p, q, blue, line_px + 1);
        // The head: two short strokes back from the tip at ±25°.
        let (dx, dy) = (q.0 - p.0, q.1 - p.1);
        let len = dx.hypot(dy);
        if len > 1.0 {
            let head = (8.0 * f64::from(line_px)).min(0.5 * len);
            for s in [-1.0f64, 1.0] {
                let ang = dy.atan2(dx) + std::f64::consts::PI - s * 25f64.to_radians();
                thick_line(image, q, (q.0 + head * ang.cos(), q.1 + head * ang.sin()), blue, line_px + 1);
            }
        } else {
            draw_filled_circle_mut(image, (q.0.round() as i32, q.1.round() as i32), 3 * line_px as i32, blue);
        }
    }
}

/// `rgb` with `targets` and `obstacles` drawn on it (module doc); axes, fruit and boxes
/// need `camera`.
pub fn annotate(
    rgb: &RgbImage,
    camera: Option<&CameraIntrinsics>,
    targets: &[Target],
    obstacles: &[Obstacle],
) -> RgbImage {
    let mut image = rgb.clone();
    // Sizes follow the image so a 1280×720 frame looks like a 640×480 one.
    let unit = (f64::from(image.width().max(image.height())) / 640.0).max(0.5);
    let line_px = (2.0 * unit).round().max(1.0) as u32;
    let dot_px = (4.0 * unit).round().max(2.0) as i32;
    let text_px = (14.0 * unit) as f32;
    if let Some(cam) = camera {
        for o in obstacles {
            if let Some(b) = obstacle_px(o, cam) {
                thick_rect(&mut image, b, Rgb([0, 200, 0]), line_px);
            }
        }
    }
    for t in targets {
        let c = CLASS_COLOURS[t.class_id % CLASS_COLOURS.len()];
        thick_rect(&mut image, t.bbox, Rgb(c), line_px);
        let kps: Vec<Option<(f64, f64)>> = t
            .keypoints
            .iter()
            .map(|k| (k.uv[0].is_finite() && k.uv[1].is_finite()).then_some((k.uv[0], k.uv[1])))
            .collect();
        for &(a, b) in &SKELETON {
            if let (Some(Some(pa)), Some(Some(pb))) = (kps.get(a), kps.get(b)) {
                thick_line(&mut image, *pa, *pb, Rgb([255, 255, 255]), line_px);
            }
        }
        for (i, p) in kps.iter().enumerate() {
            if let Some((u, v)) = p {
                let colour = KEYPOINT_COLOURS[i % KEYPOINT_COLOURS.len()];
                draw_filled_circle_mut(&mut image, (u.round() as i32, v.round() as i32), dot_px, Rgb(colour));
            }
        }
        if let (Some(pose), Some(cam)) = (&t.cut_pose, camera)
            && let Some([o, x, y, z]) = axes_px(pose, cam, AXIS_LENGTH_M)
        {
            let width = line_px + 1;
            thick_line(&mut image, o, x, Rgb([255, 0, 0]), width);
            thick_line(&mut image, o, y, Rgb([0, 255, 0]), width);
            thick_line(&mut image, o, z, Rgb([0, 0, 255]), width);
        }
        if let Some(cam) = camera {
            draw_fruit(&mut image, t, cam, line_px);
        }
        label(&mut image, t.bbox[0], t.bbox[1], &format!("{} {:.2}", t.class, t.score), Rgb(c), text_px);
    }
    image
}

/// Draws `targets` on `frame` and writes `images/<key>.jpg` under `dir` atomically.
pub fn write_annotated(
    dir: &Path,
    key: &str,
    frame: &Frame,
    targets: &[Target],
    obstacles: &[Obstacle],
) -> anyhow::Result<()> {
    let image = annotate(&frame.rgb, frame.camera.as_ref(), targets, obstacles);
    let path = image_path(dir, key);
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    }
    let mut bytes = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, JPEG_QUALITY)
        .encode_image(&image)
        .context("encoding JPEG")?;
    write_atomic(&path, &bytes).with_context(|| format!("writing {}", path.display()))
}

/// Draws the journaled frames that have no image under `dir` yet (scored by an earlier
/// run without `--save-images`), decoding them again with `read`. Returns how many were
/// drawn; frames that fail to decode now are reported on stderr and skipped.
pub fn write_missing(
    dir: &Path,
    records: &[FrameRecord],
    sources: &[FrameSource],
    read: &dyn Fn(&FrameSource) -> Result<Frame, String>,
) -> anyhow::Result<usize> {
    let by_key: HashMap<&str, &FrameSource> = sources.iter().map(|s| (s.key.as_str(), s)).collect();
    let mut drawn = 0;
    for r in records.iter().filter(|r| r.error.is_none()) {
        if image_path(dir, &r.frame).is_file() {
            continue;
        }
        let Some(src) = by_key.get(r.frame.as_str()) else { continue };
        match read(src) {
            Ok(frame) => {
                write_annotated(dir, &r.frame, &frame, &r.targets, &r.obstacles)?;
                drawn += 1;
            }
            Err(e) => eprintln!("no image for {}: {e}", r.frame),
        }
    }
    Ok(drawn)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use cutpose_core::pose::PoseMethod;
    use cutpose_core::target::Keypoint;
    use nalgebra::Rotation3;

    fn camera() -> CameraIntrinsics {
        CameraIntrinsics { fx: 600.0, fy: 600.0, cx: 320.0, cy: 240.0, depth_scale: 0.001 }
    }

    fn target(pose: Option<CutPose>) -> Target {
        let kp = |name: &str, u: f64, v: f64| Keypoint {
            name: name.into(),
            uv: [u, v],
            score: 0.9,
            ..Keypoint::default()
        };
        Target {
            class: "tomato".into(),
            class_id: 0,
            score: 0.87,
            bbox: [100.0, 120.0, 220.0, 300.0],
            keypoints: vec![
                kp("branch_point", 160.0, 130.0),
                kp("abscission", 162.0, 160.0),
                kp("calyx", 165.0, 190.0),
                kp("fruit_center", 160.0, 250.0),
            ],
            cut_pose: pose,
            reason: None,
            extra: Default::default(),
            track_id: None,
            fruit: None,
            grasp_pose: None,
        }
    }

    #[test]
    fn axes_project_from_the_cut_point() {
        // Identity frame at 0.5 m on the optical axis: X goes right, Y down, Z away (its tip
        // projects back onto the centre, a little closer to it).
        let pose =
            CutPose::new(&Point3::new(0.0, 0.0, 0.5), &Rotation3::identity(), PoseMethod::KeypointsFit);
        let [o, x, y, z] = axes_px(&pose, &camera(), 0.03).unwrap();
        assert!((o.0 - 320.0).abs() < 1e-9 && (o.1 - 240.0).abs() < 1e-9);
        assert!((x.0 - (320.0 + 600.0 * 0.03 / 0.5)).abs() < 1e-9 && (x.1 - 240.0).abs() < 1e-9);
        assert!((y.1 - (240.0 + 600.0 * 0.03 / 0.5)).abs() < 1e-9 && (y.0 - 320.0).abs() < 1e-9);
        assert!((z.0 - 320.0).abs() < 1e-9 && (z.1 - 240.0).abs() < 1e-9);
        // Behind the camera: nothing to draw.
        let behind =
            CutPose::new(&Point3::new(0.0, 0.0, -0.5), &Rotation3::identity(), PoseMethod::KeypointsFit);
        assert!(axes_px(&behind, &camera(), 0.03).is_none());
    }

    #[test]
    fn draws_boxes_keypoints_and_axes() {
        let rgb = RgbImage::from_pixel(640, 480, Rgb([0, 0, 0]));
        let pose =
            CutPose::new(&Point3::new(0.0, 0.0, 0.5), &Rotation3::identity(), PoseMethod::KeypointsFit);
        let out = annotate(&rgb, Some(&camera()), &[target(Some(pose))], &[]);
        // Box edge in the class colour.
        assert_eq!(out.get_pixel(160, 299).0, CLASS_COLOURS[0]);
        // A keypoint dot (calyx) and the skeleton between abscission and calyx.
        assert_eq!(out.get_pixel(165, 190).0, KEYPOINT_COLOURS[2]);
        assert!((158..170).any(|x| out.get_pixel(x, 175).0 == [255, 255, 255]));
        // X axis (red) to the right of the cut point, Y (green) below it.
        assert_eq!(out.get_pixel(330, 240).0, [255, 0, 0]);
        assert_eq!(out.get_pixel(320, 250).0, [0, 255, 0]);
        // Without a camera no axes.
        let plain = annotate(&rgb, None, &[target(None)], &[]);
        assert_eq!(plain.get_pixel(330, 240).0, [0, 0, 0]);
    }

    #[test]
    fn draws_the_fruit_outline_approach_arrow_and_obstacle_boxes() {
        let rgb = RgbImage::from_pixel(640, 480, Rgb([0, 0, 0]));
        let mut t = target(None);
        t.keypoints.clear();
        t.fruit = Some(cutpose_core::apple::FruitSphere {
            center: [0.0, 0.0, 0.5],
            radius_m: 0.05,
            points: 100,
            center_base: None,
        });
        let mut g =
            CutPose::new(&Point3::new(0.0, 0.0, 0.5), &Rotation3::identity(), PoseMethod::SphereHough);
        g.direction = [0.6, 0.0, 0.8];
        t.grasp_pose = Some(g);
        let o = Obstacle {
            min: [0.1, -0.05, 0.5],
            max: [0.15, 0.0, 0.55],
            points: 60,
            min_base: None,
            max_base: None,
        };
        let out = annotate(&rgb, Some(&camera()), &[t], &[o]);
        // The outline: 600 · 0.05 / 0.5 = 60 px about (320, 240).
        assert_eq!(out.get_pixel(320, 180).0, [255, 0, 0]);
        // The box: its left edge at u = 320 + 600 · 0.1 / 0.55 ≈ 429, rows 180..240.
        assert_eq!(out.get_pixel(429, 210).0, [0, 200, 0]);
        // The arrow from 5 cm in front of the surface (u ≈ 234) to the surface (u ≈ 281).
        assert_eq!(out.get_pixel(260, 240).0, [0, 0, 255]);
    }

    #[test]
    fn writes_a_jpeg_at_the_key_path() {
        let dir = std::env::temp_dir().join(format!("cutpose-annotate-{}", std::process::id()));
        let frame = Frame::rgb_only(RgbImage::from_pixel(64, 48, Rgb([10, 20, 30])));
        write_annotated(&dir, "row1/a.png", &frame, &[], &[]).unwrap();
        let path = image_path(&dir, "row1/a.png");
        assert!(path.ends_with("row1/a.jpg"));
        assert_eq!(image::open(&path).unwrap().to_rgb8().dimensions(), (64, 48));
        let _ = std::fs::remove_dir_all(&dir);
    }
}

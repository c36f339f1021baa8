//! The XYZRGB point and the deprojection of an RGB-D frame into points.

use crate::camera::CameraIntrinsics;
use crate::frame::Frame;

/// One coloured point: camera frame (x right, y down, z forward), metres; RGB 8 bits.
///
/// `f32` coordinates hold a millimetre-scale cloud within a few kilometres of the origin to
/// well under a micrometre, and keep a point at 16 bytes.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PointXyzRgb {
    /// `[x, y, z]`, metres.
    pub xyz_m: [f32; 3],
    /// `[r, g, b]`.
    pub rgb: [u8; 3],
}

impl PointXyzRgb {
    /// A point at `xyz_m` with colour `rgb`.
    pub fn new(xyz_m: [f32; 3], rgb: [u8; 3]) -> Self {
        Self { xyz_m, rgb }
    }

    /// True when every coordinate is finite.
    pub fn is_finite(&self) -> bool {
        self.xyz_m.iter().all(|v| v.is_finite())
    }
}

/// Which depths of a frame become points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthRange {
    /// Nearest depth kept, metres.
    pub min_m: f32,
    /// Farthest depth kept, metres.
    pub max_m: f32,
}

impl Default for DepthRange {
    /// 0.1–3 m: the working range of the D400/D405 class of cameras the seeds use.
    fn default() -> Self {
        Self { min_m: 0.1, max_m: 3.0 }
    }
}

/// Every pixel of `frame` with a depth in `range`, deprojected (`x = (u − cx)·z/fx`) with
/// its colour; `None` when the frame has no depth or no camera (a frame's depth is aligned
/// to its colour: [`Frame::new`]).
pub fn points_from_frame(frame: &Frame, range: DepthRange) -> Option<Vec<PointXyzRgb>> {
    let (depth, camera) = frame.geometry()?;
    Some(deproject(depth.as_slice(), frame.rgb().as_raw(), frame.width() as usize, camera, range))
}

/// Row-major depth (metres, 0 invalid) and packed RGB of width `w` → points.
fn deproject(
    depth_m: &[f32],
    rgb: &[u8],
    w: usize,
    camera: &CameraIntrinsics,
    range: DepthRange,
) -> Vec<PointXyzRgb> {
    let (fx, fy) = (1.0 / camera.fx as f32, 1.0 / camera.fy as f32);
    let (cx, cy) = (camera.cx as f32, camera.cy as f32);
    let kept = depth_m.iter().filter(|&&z| z >= range.min_m && z <= range.max_m).count();
    let mut points = Vec::with_capacity(kept);
    for (i, (&z, c)) in depth_m.iter().zip(rgb.chunks_exact(3)).enumerate() {
        if z < range.min_m || z > range.max_m {
            continue;
        }
        let (u, v) = ((i % w) as f32, (i / w) as f32);
        points.push(PointXyzRgb::new([(u - cx) * z * fx, (v - cy) * z * fy, z], [c[0], c[1], c[2]]));
    }
    points
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::depth::DepthImage;
    use image::RgbImage;

    #[test]
    fn deprojection_keeps_valid_pixels_with_their_colour() {
        let camera = CameraIntrinsics { fx: 100.0, fy: 100.0, cx: 1.0, cy: 1.0, depth_scale: 0.001 };
        let mut rgb = RgbImage::new(3, 2);
        rgb.put_pixel(2, 1, image::Rgb([200, 10, 20]));
        let depth = DepthImage::from_metres(3, 2, vec![0.0, 0.5, 0.0, 0.0, 0.0, 0.5]).expect("depth");
        let frame = Frame::rgbd(rgb, depth, camera).expect("frame");
        let points = points_from_frame(&frame, DepthRange::default()).expect("points");
        assert_eq!(points.len(), 2);
        assert_eq!(points[1].rgb, [200, 10, 20]);
        // (u, v) = (2, 1): x = (2 − 1)·0.5/100, y = 0.
        assert!((points[1].xyz_m[0] - 0.005).abs() < 1e-7 && points[1].xyz_m[1].abs() < 1e-7);
        assert!((points[0].xyz_m[1] + 0.005).abs() < 1e-7, "(1, 0) is above the centre");
        let near = DepthRange { min_m: 0.1, max_m: 0.4 };
        assert!(points_from_frame(&frame, near).expect("points").is_empty());
    }
}

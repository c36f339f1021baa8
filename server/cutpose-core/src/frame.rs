//! One RGB-D frame as the pipelines receive it.

use image::RgbImage;

use crate::camera::CameraIntrinsics;
use crate::depth::DepthImage;

/// A colour image with, optionally, its aligned depth and the camera intrinsics.
///
/// Without depth (batch scoring of plain images) pipelines still return 2D results and say
/// on each target why no 3D pose was computed.
#[derive(Debug, Clone)]
pub struct Frame {
    /// The colour image, RGB, 8 bits per channel.
    pub rgb: RgbImage,
    /// Depth aligned to `rgb` (same size), metres.
    pub depth: Option<DepthImage>,
    /// Colour-camera intrinsics.
    pub camera: Option<CameraIntrinsics>,
    /// Capture time, seconds (any epoch); used by temporal filters.
    pub timestamp_s: Option<f64>,
}

impl Frame {
    /// A frame with depth and camera.
    pub fn rgbd(rgb: RgbImage, depth: DepthImage, camera: CameraIntrinsics) -> Self {
        Self { rgb, depth: Some(depth), camera: Some(camera), timestamp_s: None }
    }

    /// A colour-only frame.
    pub fn rgb_only(rgb: RgbImage) -> Self {
        Self { rgb, depth: None, camera: None, timestamp_s: None }
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.rgb.width()
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.rgb.height()
    }
}

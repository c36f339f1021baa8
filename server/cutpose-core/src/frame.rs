//! One RGB-D frame as the pipelines receive it, checked once when it is built.
//!
//! [`Frame::new`] is the one place a frame's consistency is checked: a colour image with
//! pixels, depth of the same size, valid intrinsics. Every stage after it (the pipelines,
//! the fusion, the grape stem fit) relies on that and checks none of it again.

use image::RgbImage;

use crate::camera::{CameraError, CameraIntrinsics};
use crate::depth::DepthImage;

/// Why a frame could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameError {
    /// The colour image has no pixels.
    #[error("the colour image is empty ({width}x{height})")]
    EmptyImage {
        /// Width, pixels.
        width: u32,
        /// Height, pixels.
        height: u32,
    },
    /// The depth image is not the colour image's size.
    #[error(
        "depth is {depth_w}x{depth_h} but rgb is {rgb_w}x{rgb_h}: depth must be aligned to the colour image"
    )]
    DepthSizeMismatch {
        /// Depth width.
        depth_w: usize,
        /// Depth height.
        depth_h: usize,
        /// Colour width.
        rgb_w: u32,
        /// Colour height.
        rgb_h: u32,
    },
    /// The camera intrinsics are invalid.
    #[error(transparent)]
    Camera(#[from] CameraError),
}

/// A colour image with, optionally, its aligned depth and the camera intrinsics.
///
/// Without depth (batch scoring of plain images) pipelines still return 2D results and say
/// on each target why no 3D pose was computed. Built only by [`Frame::new`] (or its
/// shorthands), so a frame in hand is consistent (module doc).
#[derive(Debug, Clone)]
pub struct Frame {
    rgb: RgbImage,
    depth: Option<DepthImage>,
    camera: Option<CameraIntrinsics>,
    timestamp_s: Option<f64>,
}

impl Frame {
    /// A frame, checked: `rgb` is not empty, `depth` (metres) is aligned to it (same size),
    /// `camera` passes [`CameraIntrinsics::validate`].
    pub fn new(
        rgb: RgbImage,
        depth: Option<DepthImage>,
        camera: Option<CameraIntrinsics>,
    ) -> Result<Self, FrameError> {
        let (width, height) = rgb.dimensions();
        if width == 0 || height == 0 {
            return Err(FrameError::EmptyImage { width, height });
        }
        if let Some(d) = &depth
            && (d.width() != width as usize || d.height() != height as usize)
        {
            return Err(FrameError::DepthSizeMismatch {
                depth_w: d.width(),
                depth_h: d.height(),
                rgb_w: width,
                rgb_h: height,
            });
        }
        if let Some(c) = &camera {
            c.validate()?;
        }
        Ok(Self { rgb, depth, camera, timestamp_s: None })
    }

    /// A frame with depth and camera ([`Frame::new`]).
    pub fn rgbd(rgb: RgbImage, depth: DepthImage, camera: CameraIntrinsics) -> Result<Self, FrameError> {
        Self::new(rgb, Some(depth), Some(camera))
    }

    /// A colour-only frame ([`Frame::new`]).
    pub fn rgb_only(rgb: RgbImage) -> Result<Self, FrameError> {
        Self::new(rgb, None, None)
    }

    /// The same frame taken at `timestamp_s` (seconds, any epoch; used by temporal filters).
    pub fn with_timestamp(mut self, timestamp_s: Option<f64>) -> Self {
        self.timestamp_s = timestamp_s;
        self
    }

    /// The same frame without its depth (always consistent).
    pub fn without_depth(mut self) -> Self {
        self.depth = None;
        self
    }

    /// The colour image, RGB, 8 bits per channel.
    pub fn rgb(&self) -> &RgbImage {
        &self.rgb
    }

    /// Depth aligned to [`Frame::rgb`] (same size), metres.
    pub fn depth(&self) -> Option<&DepthImage> {
        self.depth.as_ref()
    }

    /// Colour-camera intrinsics, valid.
    pub fn camera(&self) -> Option<&CameraIntrinsics> {
        self.camera.as_ref()
    }

    /// Depth and camera together, when the frame has both (what 3D stages need).
    pub fn geometry(&self) -> Option<(&DepthImage, &CameraIntrinsics)> {
        self.depth.as_ref().zip(self.camera.as_ref())
    }

    /// Capture time, seconds (any epoch), when known.
    pub fn timestamp_s(&self) -> Option<f64> {
        self.timestamp_s
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.rgb.width()
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.rgb.height()
    }

    /// The colour image, taking the frame apart.
    pub fn into_rgb(self) -> RgbImage {
        self.rgb
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> CameraIntrinsics {
        CameraIntrinsics { fx: 600.0, fy: 600.0, cx: 2.0, cy: 1.5, depth_scale: 0.001 }
    }

    fn depth(w: usize, h: usize) -> DepthImage {
        DepthImage::from_metres(w, h, vec![0.5; w * h]).expect("sized")
    }

    #[test]
    fn a_consistent_frame_is_built_and_read_back() {
        let f = Frame::rgbd(RgbImage::new(4, 3), depth(4, 3), camera()).expect("frame");
        assert_eq!((f.width(), f.height()), (4, 3));
        assert_eq!(f.camera(), Some(&camera()));
        assert!(f.geometry().is_some() && f.timestamp_s().is_none());
        let f = f.with_timestamp(Some(2.5)).without_depth();
        assert_eq!((f.timestamp_s(), f.depth().is_none(), f.geometry().is_none()), (Some(2.5), true, true));
        assert!(Frame::rgb_only(RgbImage::new(1, 1)).is_ok());
    }

    #[test]
    fn inconsistent_frames_are_refused_with_what_is_wrong() {
        let err = Frame::rgbd(RgbImage::new(3, 2), depth(2, 2), camera()).expect_err("size");
        assert_eq!(err.to_string(), "depth is 2x2 but rgb is 3x2: depth must be aligned to the colour image");
        let bad = CameraIntrinsics { fx: 0.0, ..camera() };
        let err = Frame::rgbd(RgbImage::new(4, 3), depth(4, 3), bad).expect_err("camera");
        assert_eq!(err, FrameError::Camera(CameraError::NonPositive("fx", 0.0)));
        let nan = CameraIntrinsics { cy: f64::NAN, ..camera() };
        assert!(matches!(Frame::new(RgbImage::new(4, 3), None, Some(nan)), Err(FrameError::Camera(_))));
        let err = Frame::rgb_only(RgbImage::new(0, 3)).expect_err("empty");
        assert_eq!(err, FrameError::EmptyImage { width: 0, height: 3 });
    }
}

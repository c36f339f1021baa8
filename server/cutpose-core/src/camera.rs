//! Pinhole camera intrinsics and the deprojection convention.
//!
//! Camera frame: x right, y down, z forward along the optical axis, metres; z is depth
//! along the axis, not range.

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

/// Colour-camera intrinsics (depth is aligned to colour, so these apply to both).
///
/// Unknown keys are refused when deserialising: a misspelt `depth_scale` must not fall back
/// to its default silently.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CameraIntrinsics {
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Metres per unit of a 16-bit depth image (D400: 0.001, D405: 0.0001).
    #[serde(default = "default_depth_scale")]
    pub depth_scale: f64,
}

fn default_depth_scale() -> f64 {
    0.001
}

/// Why a set of intrinsics was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    /// A value is NaN or infinite.
    #[error("camera.{0} must be a finite number")]
    NonFinite(&'static str),
    /// A focal length or the depth scale is zero or negative.
    #[error("camera.{0} must be positive, got {1}")]
    NonPositive(&'static str, f64),
}

impl CameraIntrinsics {
    /// Checks every value is finite and the focal lengths and depth scale are positive.
    pub fn validate(&self) -> Result<(), CameraError> {
        for (name, v) in [
            ("fx", self.fx),
            ("fy", self.fy),
            ("cx", self.cx),
            ("cy", self.cy),
            ("depth_scale", self.depth_scale),
        ] {
            if !v.is_finite() {
                return Err(CameraError::NonFinite(name));
            }
        }
        for (name, v) in [("fx", self.fx), ("fy", self.fy), ("depth_scale", self.depth_scale)] {
            if v <= 0.0 {
                return Err(CameraError::NonPositive(name, v));
            }
        }
        Ok(())
    }

    /// The camera-frame point at pixel `(u, v)` with depth `z_m` along the optical axis.
    pub fn deproject(&self, u_px: f64, v_px: f64, z_m: f64) -> Point3<f64> {
        Point3::new((u_px - self.cx) * z_m / self.fx, (v_px - self.cy) * z_m / self.fy, z_m)
    }

    /// The pixel a camera-frame point projects to, or `None` behind the camera.
    pub fn project(&self, point_in_camera: &Point3<f64>) -> Option<(f64, f64)> {
        if point_in_camera.z <= 0.0 {
            return None;
        }
        Some((
            self.fx * point_in_camera.x / point_in_camera.z + self.cx,
            self.fy * point_in_camera.y / point_in_camera.z + self.cy,
        ))
    }

    /// Unit direction of the ray through pixel `(u, v)`, from the camera centre.
    pub fn ray(&self, u_px: f64, v_px: f64) -> Vector3<f64> {
        Vector3::new((u_px - self.cx) / self.fx, (v_px - self.cy) / self.fy, 1.0).normalize()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam() -> CameraIntrinsics {
        CameraIntrinsics { fx: 600.0, fy: 620.0, cx: 320.0, cy: 240.0, depth_scale: 0.001 }
    }

    #[test]
    fn deprojection_matches_hand_computed_point() {
        let p = cam().deproject(380.0, 178.0, 0.5);
        assert!((p.x - 0.05).abs() < 1e-12);
        assert!((p.y - (-0.05)).abs() < 1e-12);
        assert_eq!(p.z, 0.5);
    }

    #[test]
    fn projection_inverts_deprojection() {
        let c = cam();
        let (u, v) = c.project(&c.deproject(101.5, 407.25, 0.73)).expect("in front");
        assert!((u - 101.5).abs() < 1e-9 && (v - 407.25).abs() < 1e-9);
        assert!(c.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn validation_refuses_bad_values() {
        let mut c = cam();
        c.fx = 0.0;
        assert_eq!(c.validate(), Err(CameraError::NonPositive("fx", 0.0)));
        c.fx = f64::NAN;
        assert_eq!(c.validate(), Err(CameraError::NonFinite("fx")));
        assert!(cam().validate().is_ok());
    }
}

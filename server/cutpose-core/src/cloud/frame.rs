//! The layer frame: the camera frame turned so that the vertical axis is `+y`.
//!
//! Layers are horizontal slabs, so P4 voxelises in a frame whose `y` is up: then a layer
//! is one voxel index `y` and "the voxel above" is `y + 1`, whatever the camera's tilt.

use nalgebra::{Point3, Rotation3, Unit, Vector3};

/// A rotation `layer_from_camera` taking the caller's "up" (camera frame) to `+y`.
#[derive(Debug, Clone, PartialEq)]
pub struct LayerFrame {
    layer_from_camera: Rotation3<f64>,
    rows_f32: [[f32; 3]; 3],
}

impl LayerFrame {
    /// The frame for `up_in_camera` (any length); `None` when it is zero or not finite.
    pub fn new(up_in_camera: &Vector3<f64>) -> Option<Self> {
        let up = up_in_camera.try_normalize(1e-12).filter(|u| u.iter().all(|v| v.is_finite()))?;
        // Antiparallel to +y (the default, camera −y up) has no unique shortest arc: any half
        // turn about an axis perpendicular to y will do, x is one.
        let r = Rotation3::rotation_between(&up, &Vector3::y()).unwrap_or_else(|| {
            Rotation3::from_axis_angle(&Unit::new_unchecked(Vector3::x()), std::f64::consts::PI)
        });
        Some(Self::from_rotation(r))
    }

    /// The identity: camera `+y` is up (tests).
    pub fn identity() -> Self {
        Self::from_rotation(Rotation3::identity())
    }

    fn from_rotation(layer_from_camera: Rotation3<f64>) -> Self {
        let m = layer_from_camera.matrix();
        let rows_f32 = std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)] as f32));
        Self { layer_from_camera, rows_f32 }
    }

    /// A camera-frame point in the layer frame (`f32`, the voxelisation's hot loop).
    #[inline]
    pub fn to_layer(&self, p_camera_m: [f32; 3]) -> [f32; 3] {
        let m = &self.rows_f32;
        std::array::from_fn(|r| m[r][0] * p_camera_m[0] + m[r][1] * p_camera_m[1] + m[r][2] * p_camera_m[2])
    }

    /// A layer-frame point in the camera frame.
    pub fn point_to_camera(&self, p_layer_m: [f64; 3]) -> Point3<f64> {
        self.layer_from_camera.inverse_transform_point(&Point3::from(p_layer_m))
    }

    /// A layer-frame vector in the camera frame.
    pub fn vector_to_camera(&self, v_layer: &Vector3<f64>) -> Vector3<f64> {
        self.layer_from_camera.inverse_transform_vector(v_layer)
    }

    /// Unit "up" in the camera frame.
    pub fn up_in_camera(&self) -> Vector3<f64> {
        self.vector_to_camera(&Vector3::y())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_minus_y_becomes_plus_y_and_back() {
        let f = LayerFrame::new(&Vector3::new(0.0, -1.0, 0.0)).expect("frame");
        let q = f.to_layer([0.1, -0.2, 0.5]);
        assert!((q[1] - 0.2).abs() < 1e-6, "a point above the camera centre has positive height");
        let back = f.point_to_camera([f64::from(q[0]), f64::from(q[1]), f64::from(q[2])]);
        assert!((back - Point3::new(0.1, -0.2, 0.5)).norm() < 1e-6);
        assert!((f.up_in_camera() - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn a_tilted_up_maps_to_plus_y() {
        let up = Vector3::new(0.2, -1.0, 0.3);
        let f = LayerFrame::new(&up).expect("frame");
        let q = f.to_layer([up.x as f32, up.y as f32, up.z as f32]);
        assert!((f64::from(q[1]) - up.norm()).abs() < 1e-5 && q[0].abs() < 1e-5 && q[2].abs() < 1e-5);
        assert!(LayerFrame::new(&Vector3::zeros()).is_none());
        assert!(LayerFrame::new(&Vector3::new(f64::NAN, 1.0, 0.0)).is_none());
    }
}

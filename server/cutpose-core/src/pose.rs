//! The pedicel frame, the cut pose and the yaw/pitch convention (SPEC P1 steps 4–6).
//!
//! # The pedicel frame
//! From the abscission `A` and the calyx `C` (camera frame, metres), seed 003 writes
//! `Y = (A − C)/|A − C|`, `X = (ẑ × Y)/|ẑ × Y|`, `Z = Y × X`. With that `X` the frame
//! `[X Y Z]` is left-handed (det −1), which no rotation represents. We keep the paper's `Y`
//! (along the pedicel, calyx → abscission) and its `Z` (into the scene: the end effector's
//! approach direction) and flip `X`:
//! `Y = (A − C)/|A − C|`, `X = (Y × ẑ)/|Y × ẑ|`, `Z = X × Y`, `R = [X Y Z]` (columns),
//! `det R = +1`; `R` is `camera_from_pedicel`.
//!
//! # Yaw and pitch
//! With the pedicel direction `d = Y` in the camera frame (x right, y down, z forward), and
//! "up" = −y:
//! - yaw `θ = atan2(−d.x, −d.y)`: the lean in the image plane away from vertical,
//!   positive when the pedicel's upper end leans **left** (seed 003's sign);
//! - pitch `ϕ = asin(−d.z)`: the tilt out of the image plane, positive when the upper end
//!   leans **forward**, towards the camera.
//!
//! Equivalently `d = (−sin θ·cos ϕ, −cos θ·cos ϕ, −sin ϕ)`: a ZYX-style decomposition of
//! the "straight up" direction `(0, −1, 0)` rotated by the pitch about x then the yaw about
//! −z, with the roll about the pedicel itself fixed to 0. The rotation and quaternion carry
//! the same information with no convention to agree on.

use nalgebra::{Isometry3, Matrix3, Matrix4, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Pedicels within this angle of the optical axis make a degenerate frame: `Y × ẑ` vanishes.
pub const DEGENERATE_ANGLE_DEG: f64 = 2.0;

/// Why no pose could be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseError {
    /// `A` and `C` coincide (or are not finite).
    #[error("abscission and calyx coincide in 3D: no pedicel direction")]
    ZeroLength,
    /// The pedicel points along the optical axis: `X = Y × ẑ` is undefined.
    #[error("pedicel points along the optical axis (within {DEGENERATE_ANGLE_DEG}°): degenerate frame")]
    AlongOpticalAxis,
}

/// `camera_from_pedicel` from the abscission and calyx points (camera frame, metres).
pub fn camera_from_pedicel(
    abscission: &Point3<f64>,
    calyx: &Point3<f64>,
) -> Result<Rotation3<f64>, PoseError> {
    let along = abscission - calyx;
    let length = along.norm();
    if !length.is_finite() || length < 1e-9 {
        return Err(PoseError::ZeroLength);
    }
    frame_from_direction(&(along / length))
}

/// The right-handed pedicel frame for a unit direction `y` (calyx → abscission).
pub fn frame_from_direction(y: &Vector3<f64>) -> Result<Rotation3<f64>, PoseError> {
    let z_hat = Vector3::z();
    let x = y.cross(&z_hat);
    if x.norm() < DEGENERATE_ANGLE_DEG.to_radians().sin() {
        return Err(PoseError::AlongOpticalAxis);
    }
    let x = x.normalize();
    let z = x.cross(y);
    Ok(Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, *y, z])))
}

/// Yaw and pitch (degrees) of a unit pedicel direction, by the convention in the module doc.
pub fn yaw_pitch_deg(direction: &Vector3<f64>) -> (f64, f64) {
    let yaw = (-direction.x).atan2(-direction.y);
    let pitch = (-direction.z).clamp(-1.0, 1.0).asin();
    // `+ 0.0` turns a negative zero into zero, so a level pedicel reads 0, not -0.
    (yaw.to_degrees() + 0.0, pitch.to_degrees() + 0.0)
}

/// The unit direction with the given yaw and pitch (degrees): the inverse of [`yaw_pitch_deg`].
pub fn direction_from_yaw_pitch_deg(yaw_deg: f64, pitch_deg: f64) -> Vector3<f64> {
    let (t, p) = (yaw_deg.to_radians(), pitch_deg.to_radians());
    Vector3::new(-t.sin() * p.cos(), -t.cos() * p.cos(), -p.sin())
}

/// What produced a pose: every method any pipeline writes into [`CutPose::method`]. The
/// wire names (JSON, gRPC strings, score outputs) are the kebab-case ones of [`Self::as_str`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "kebab-case")]
pub enum PoseMethod {
    /// P1 (tomato): the pedicel fitted through the keypoints' depth pixels.
    KeypointsFit,
    /// P1 (tomato): depth sampled at the abscission and calyx keypoints.
    KeypointsSample,
    /// P2 (grape): from a segmented cut-point (stem) region.
    Segmented,
    /// P2 (grape): midway between the cluster's top point and the near branch.
    GrapeBranch,
    /// P2 (grape): above and behind the cluster's top point.
    GrapeOnly,
    /// P3 (apple): the grasp pose at the fitted sphere's centre.
    SphereHough,
    /// Tomato point clouds: the energy-minimising cut on the peduncle.
    CloudEnergy,
}

impl PoseMethod {
    /// Every method.
    pub const ALL: [PoseMethod; 7] = [
        PoseMethod::KeypointsFit,
        PoseMethod::KeypointsSample,
        PoseMethod::Segmented,
        PoseMethod::GrapeBranch,
        PoseMethod::GrapeOnly,
        PoseMethod::SphereHough,
        PoseMethod::CloudEnergy,
    ];

    /// The wire name (what serde writes).
    pub fn as_str(self) -> &'static str {
        match self {
            PoseMethod::KeypointsFit => "keypoints-fit",
            PoseMethod::KeypointsSample => "keypoints-sample",
            PoseMethod::Segmented => "segmented",
            PoseMethod::GrapeBranch => "grape-branch",
            PoseMethod::GrapeOnly => "grape-only",
            PoseMethod::SphereHough => "sphere-hough",
            PoseMethod::CloudEnergy => "cloud-energy",
        }
    }

    /// The grape method, when this is one (the tracker's multi-frame selection needs it).
    pub fn grape(self) -> Option<crate::grape::GrapeMethod> {
        use crate::grape::GrapeMethod;
        match self {
            PoseMethod::Segmented => Some(GrapeMethod::Segmented),
            PoseMethod::GrapeBranch => Some(GrapeMethod::GrapeBranch),
            PoseMethod::GrapeOnly => Some(GrapeMethod::GrapeOnly),
            _ => None,
        }
    }
}

impl From<crate::grape::GrapeMethod> for PoseMethod {
    fn from(m: crate::grape::GrapeMethod) -> Self {
        use crate::grape::GrapeMethod;
        match m {
            GrapeMethod::Segmented => PoseMethod::Segmented,
            GrapeMethod::GrapeBranch => PoseMethod::GrapeBranch,
            GrapeMethod::GrapeOnly => PoseMethod::GrapeOnly,
        }
    }
}

impl std::fmt::Display for PoseMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A cut pose as the API returns it: metres and unit quaternions, camera frame, and the
/// same in the robot base frame when the caller gave `base_from_camera`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct CutPose {
    /// Cut point, camera frame, metres.
    pub position: [f64; 3],
    /// `camera_from_pedicel` as a unit quaternion `[x, y, z, w]`.
    pub quaternion: [f64; 4],
    /// `camera_from_pedicel` as a row-major 3×3 matrix (columns are the pedicel axes).
    pub rotation: [[f64; 3]; 3],
    /// Unit pedicel direction (calyx → abscission), camera frame.
    pub direction: [f64; 3],
    /// Yaw, degrees (module doc).
    pub yaw_deg: f64,
    /// Pitch, degrees (module doc).
    pub pitch_deg: f64,
    /// What produced this pose (`keypoints-fit`, `keypoints-sample`, `segmented`, …).
    pub method: PoseMethod,
    /// Pedicel length |A − C|, metres, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pedicel_length_m: Option<f64>,
    /// One-sigma uncertainty of the direction, degrees, when the method estimates it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub direction_std_deg: Option<f64>,
    /// One-sigma uncertainty of the position, metres, when the method estimates it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position_std_m: Option<f64>,
    /// Depth pixels that supported the estimate.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub support_px: Option<usize>,
    /// Cut point in the robot base frame, metres (with `base_from_camera`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position_base: Option<[f64; 3]>,
    /// `base_from_pedicel` as `[x, y, z, w]` (with `base_from_camera`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quaternion_base: Option<[f64; 4]>,
    /// Pedicel direction in the base frame (with `base_from_camera`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub direction_base: Option<[f64; 3]>,
}

impl CutPose {
    /// The pose at `position` with frame `camera_from_pedicel`, produced by `method`.
    pub fn new(position: &Point3<f64>, camera_from_pedicel: &Rotation3<f64>, method: PoseMethod) -> Self {
        let q = UnitQuaternion::from_rotation_matrix(camera_from_pedicel);
        let m = camera_from_pedicel.matrix();
        let y = m.column(1).into_owned();
        let (yaw_deg, pitch_deg) = yaw_pitch_deg(&y);
        Self {
            position: [position.x, position.y, position.z],
            quaternion: [q.i, q.j, q.k, q.w],
            rotation: [
                [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
                [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
                [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
            ],
            direction: [y.x, y.y, y.z],
            yaw_deg,
            pitch_deg,
            method,
            pedicel_length_m: None,
            direction_std_deg: None,
            position_std_m: None,
            support_px: None,
            position_base: None,
            quaternion_base: None,
            direction_base: None,
        }
    }

    /// The cut pose of seed 003: `O = C + ½(A − C)` with the pedicel frame of `A`, `C`.
    pub fn from_pedicel(
        abscission: &Point3<f64>,
        calyx: &Point3<f64>,
        method: PoseMethod,
    ) -> Result<Self, PoseError> {
        let r = camera_from_pedicel(abscission, calyx)?;
        let cut_point = calyx + (abscission - calyx) * 0.5;
        let mut pose = Self::new(&cut_point, &r, method);
        pose.pedicel_length_m = Some((abscission - calyx).norm());
        Ok(pose)
    }

    /// Fills the `*_base` fields from `base_from_camera`.
    pub fn with_base(mut self, base_from_camera: &Isometry3<f64>) -> Self {
        let p = base_from_camera * Point3::from(self.position);
        let d = base_from_camera.rotation * Vector3::from(self.direction);
        let q_cam = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            self.quaternion[3],
            self.quaternion[0],
            self.quaternion[1],
            self.quaternion[2],
        ));
        let q = base_from_camera.rotation * q_cam;
        self.position_base = Some([p.x, p.y, p.z]);
        self.direction_base = Some([d.x, d.y, d.z]);
        self.quaternion_base = Some([q.i, q.j, q.k, q.w]);
        self
    }

    /// True when every number is finite (the API never emits NaN or infinity).
    pub fn is_finite(&self) -> bool {
        self.position.iter().chain(&self.quaternion).chain(&self.direction).all(|v| v.is_finite())
            && self.yaw_deg.is_finite()
            && self.pitch_deg.is_finite()
    }
}

/// Why a `base_from_camera` matrix was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TransformError {
    /// A value is NaN or infinite.
    #[error("base_from_camera holds a non-finite value")]
    NonFinite,
    /// The last row is not `[0, 0, 0, 1]`.
    #[error("base_from_camera's last row must be [0, 0, 0, 1]")]
    NotAffine,
    /// The upper-left 3×3 is not a rotation (orthonormal, det +1) within 1e-3.
    #[error("base_from_camera's rotation part is not a rotation (orthonormal with det +1)")]
    NotRigid,
}

/// A rigid `base_from_camera` from a row-major 4×4 matrix, checked.
pub fn rigid_from_rows(rows: &[[f64; 4]; 4]) -> Result<Isometry3<f64>, TransformError> {
    let m = Matrix4::from_fn(|r, c| rows[r][c]);
    if m.iter().any(|v| !v.is_finite()) {
        return Err(TransformError::NonFinite);
    }
    if (m.fixed_view::<1, 4>(3, 0) - nalgebra::RowVector4::new(0.0, 0.0, 0.0, 1.0)).norm() > 1e-9 {
        return Err(TransformError::NotAffine);
    }
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    if (r.transpose() * r - Matrix3::identity()).norm() > 1e-3 || (r.determinant() - 1.0).abs() > 1e-3 {
        return Err(TransformError::NotRigid);
    }
    let rotation = UnitQuaternion::from_matrix(&r);
    Ok(Isometry3::from_parts(Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]), rotation))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn methods_keep_their_wire_names() {
        let names: Vec<&str> = PoseMethod::ALL.iter().map(|m| m.as_str()).collect();
        assert_eq!(
            names,
            [
                "keypoints-fit",
                "keypoints-sample",
                "segmented",
                "grape-branch",
                "grape-only",
                "sphere-hough",
                "cloud-energy"
            ]
        );
        for m in PoseMethod::ALL {
            assert_eq!(serde_json::to_value(m).expect("json"), serde_json::json!(m.as_str()));
            assert_eq!(serde_json::from_value::<PoseMethod>(serde_json::json!(m.as_str())).expect("back"), m);
            assert_eq!(m.grape().map(PoseMethod::from), m.grape().is_some().then_some(m));
        }
        let grape: Vec<_> = PoseMethod::ALL.iter().filter_map(|m| m.grape()).collect();
        assert_eq!(grape, crate::grape::GrapeMethod::BY_PRIORITY);
        assert!(serde_json::from_str::<PoseMethod>(r#""keypoints""#).is_err());
    }

    #[test]
    fn frame_is_right_handed_and_orthonormal() {
        let a = Point3::new(0.01, -0.03, 0.49);
        let c = Point3::new(0.0, 0.0, 0.5);
        let r = camera_from_pedicel(&a, &c).expect("frame");
        let m = r.matrix();
        assert!(close(m.determinant(), 1.0, 1e-12));
        assert!((m.transpose() * m - Matrix3::identity()).norm() < 1e-12);
        let y = (a - c).normalize();
        assert!((m.column(1) - y).norm() < 1e-12);
        // Z points into the scene for a pedicel in the image plane.
        let vertical = camera_from_pedicel(&Point3::new(0.0, -0.02, 0.5), &c).expect("frame");
        assert!((vertical.matrix().column(2) - Vector3::z()).norm() < 1e-12);
        // Y up (−y), Z forward: X = Y × Z points to the image left.
        assert!((vertical.matrix().column(0) + Vector3::x()).norm() < 1e-12);
    }

    #[test]
    fn yaw_and_pitch_signs_cover_all_four_cases() {
        // Upper end left and forward (towards the camera): both positive.
        let d = Vector3::new(-0.3, -0.9, -0.2).normalize();
        let (yaw, pitch) = yaw_pitch_deg(&d);
        assert!(yaw > 0.0 && pitch > 0.0);
        let (yaw, pitch) = yaw_pitch_deg(&Vector3::new(0.3, -0.9, -0.2).normalize());
        assert!(yaw < 0.0 && pitch > 0.0, "right, forward");
        let (yaw, pitch) = yaw_pitch_deg(&Vector3::new(-0.3, -0.9, 0.2).normalize());
        assert!(yaw > 0.0 && pitch < 0.0, "left, backward");
        let (yaw, pitch) = yaw_pitch_deg(&Vector3::new(0.3, -0.9, 0.2).normalize());
        assert!(yaw < 0.0 && pitch < 0.0, "right, backward");
    }

    #[test]
    fn yaw_pitch_round_trip_and_hand_values() {
        // Leaning 30° left in the image plane.
        let d = Vector3::new(-0.5, -(3f64.sqrt()) / 2.0, 0.0);
        let (yaw, pitch) = yaw_pitch_deg(&d);
        assert!(close(yaw, 30.0, 1e-9) && close(pitch, 0.0, 1e-9));
        for (y, p) in [(12.0, -7.0), (-35.0, 20.0), (0.0, 0.0), (170.0, 45.0)] {
            let (y2, p2) = yaw_pitch_deg(&direction_from_yaw_pitch_deg(y, p));
            assert!(close(y, y2, 1e-9) && close(p, p2, 1e-9), "{y},{p} -> {y2},{p2}");
        }
    }

    #[test]
    fn degenerate_direction_is_an_error_not_nan() {
        let c = Point3::new(0.0, 0.0, 0.5);
        assert_eq!(camera_from_pedicel(&Point3::new(0.0, 0.0, 0.48), &c), Err(PoseError::AlongOpticalAxis));
        assert_eq!(camera_from_pedicel(&c, &c), Err(PoseError::ZeroLength));
        assert_eq!(camera_from_pedicel(&Point3::new(f64::NAN, 0.0, 0.5), &c), Err(PoseError::ZeroLength));
    }

    #[test]
    fn cut_point_is_the_midpoint_and_quaternion_matches_matrix() {
        let a = Point3::new(0.02, -0.05, 0.40);
        let c = Point3::new(0.0, -0.02, 0.42);
        let pose = CutPose::from_pedicel(&a, &c, PoseMethod::KeypointsFit).expect("pose");
        assert!(close(pose.position[0], 0.01, 1e-12));
        assert!(close(pose.position[1], -0.035, 1e-12));
        assert!(close(pose.position[2], 0.41, 1e-12));
        let [x, y, z, w] = pose.quaternion;
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
        let r = q.to_rotation_matrix();
        for i in 0..3 {
            for j in 0..3 {
                assert!(close(r[(i, j)], pose.rotation[i][j], 1e-9));
            }
        }
        assert!(pose.is_finite());
    }

    #[test]
    fn base_transform_moves_position_and_rotates_direction() {
        // Base = camera rotated 90° about z, shifted 1 m along x.
        let rows = [[0.0, -1.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
        let t = rigid_from_rows(&rows).expect("rigid");
        let pose = CutPose::from_pedicel(
            &Point3::new(0.1, -0.02, 0.5),
            &Point3::new(0.1, 0.0, 0.5),
            PoseMethod::KeypointsFit,
        )
        .expect("pose")
        .with_base(&t);
        let p = pose.position_base.expect("base");
        assert!(close(p[0], 1.0 + 0.01, 1e-12) && close(p[1], 0.1, 1e-12) && close(p[2], 0.5, 1e-12));
        let d = pose.direction_base.expect("base");
        assert!(close(d[0], 1.0, 1e-12) && close(d[1], 0.0, 1e-12));
        let mut bad = rows;
        bad[0][0] = 2.0;
        assert_eq!(rigid_from_rows(&bad), Err(TransformError::NotRigid));
        bad = rows;
        bad[3][0] = 1.0;
        assert_eq!(rigid_from_rows(&bad), Err(TransformError::NotAffine));
    }
}

//! The grasp orientation of a fitted fruit (seed 004, "orientation computation", eqs 2–8).
//!
//! The seed remaps every point onto the fitted sphere (its spherical angles about the
//! centre, eqs 3–6, at the sphere's radius, eq 2) and takes the centroid `C_Q` of the
//! remapped points (eq 7). The visible points are the fruit's unblocked side, so `C_Q`
//! lies towards where the gripper can come from; the approach axis is `a = (c − C_Q) /
//! |c − C_Q|`, from the free side into the centre (for a fruit in plain view it is the
//! viewing ray through the centre).
//!
//! The fruit frame is `T_CF = Rz(θ) · Ry(ϕ)` (eq 8, ZYX Euler with no roll), θ "along
//! the Z-axis", ϕ "along the Y-axis", both clamped to `[−π/3, π/3]` "to secure the robotic
//! arm". That clamp only makes sense in a robot-style camera frame — x forward, y left,
//! z up (ROS `camera_link`; the seed's robot runs ROS MoveIt) — with the approach along the
//! fruit frame's x, `(cθ·cϕ, sθ·cϕ, −sϕ)`: θ is then the yaw of the approach (positive to
//! the left) and ϕ its pitch (positive down), and the clamp keeps the approach inside a
//! ±60° cone of yaw and pitch about the line of sight. (Read in our optical frame, with the
//! approach along z, θ would be the azimuth of the lean, and clamping it would rotate every
//! mostly vertical lean by up to 30°.) So we apply eq 8 in that frame and report
//! `camera_from_fruit = OPTICAL_FROM_FLU · Rz(θ)·Ry(ϕ)` in the optical camera frame
//! (x right, y down, z forward); the approach `a` is its first column, and
//! `θ = atan2(−a.x, a.z)`, `ϕ = atan2(a.y, √(a.x² + a.z²))`. Clamped angles rebuild the
//! frame, so `direction` is always the axis the arm will use; `clamped` says when it moved.
//!
//! Our one addition: depth pixels do not sample the surface evenly, so by default each
//! remapped point is weighted by the surface its pixel covers ([`Weighting`]).

use nalgebra::{Point3, Rotation3, Vector3};

use crate::fusion::sphere::Sphere;

/// An approach pose: the fruit frame in the camera frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Grasp {
    /// `camera_from_fruit` (optical camera frame; module doc).
    pub camera_from_fruit: Rotation3<f64>,
    /// Unit approach axis (the frame's x), optical camera frame, after clamping.
    pub approach: Vector3<f64>,
    /// θ, the approach's yaw (positive to the left), radians, after clamping.
    pub yaw_rad: f64,
    /// ϕ, the approach's pitch (positive down), radians, after clamping.
    pub pitch_rad: f64,
    /// Whether θ or ϕ hit the clamp.
    pub clamped: bool,
}

/// The optical camera frame (x right, y down, z forward) from the robot-style one (x
/// forward, y left, z up) that seed 004's eq 8 is written in.
pub fn optical_from_flu() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0))
}

/// `(θ, ϕ)` of a unit approach axis in the optical camera frame (module doc).
pub fn yaw_pitch_of_axis(a: &Vector3<f64>) -> (f64, f64) {
    ((-a.x).atan2(a.z), a.y.atan2(a.x.hypot(a.z)))
}

/// `Rz(θ) · Ry(ϕ)`, the rotation of seed 004's `T_CF` (in its x-forward, y-left, z-up frame).
pub fn flu_from_fruit(yaw_rad: f64, pitch_rad: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::z_axis(), yaw_rad)
        * Rotation3::from_axis_angle(&Vector3::y_axis(), pitch_rad)
}

/// The fruit frame in the optical camera frame: [`optical_from_flu`] · [`flu_from_fruit`];
/// its first column is the approach axis.
pub fn camera_from_fruit(yaw_rad: f64, pitch_rad: f64) -> Rotation3<f64> {
    optical_from_flu() * flu_from_fruit(yaw_rad, pitch_rad)
}

/// How each remapped point counts in the centroid `C_Q`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Weighting {
    /// Every point alike (the seed's eq 7). Right for points that sample the surface
    /// evenly (voxel-downsampled), biased for depth pixels: a pixel covers more fruit
    /// surface towards the rim, so pixel-uniform weights pull `C_Q` to the part facing the
    /// camera (8–10° off the cap's true centroid at 20–40 % occlusion, docs/apple.md).
    Uniform,
    /// Each point weighted by the fruit surface its depth pixel covers, `z³ / |n·p|`
    /// (`n` the sphere's normal there; a pixel's solid angle over the cosine of incidence,
    /// times range²), with the cosine floored at 0.1 at the rim. For depth pixels.
    #[default]
    PixelArea,
}

/// The approach axis from the points remapped onto `sphere`; `None` when the remapped
/// centroid sits on the centre (points all round the fruit, which one view cannot give).
/// Points on the side facing away from the camera (`n·p ≥ 0`, invisible from it: the mask
/// caught something behind the fruit) are left out.
pub fn approach_axis(points: &[Point3<f64>], sphere: &Sphere, weighting: Weighting) -> Option<Vector3<f64>> {
    let mut sum = Vector3::zeros();
    let mut total = 0.0;
    for p in points {
        let Some(n) = (p - sphere.center).try_normalize(1e-12) else { continue };
        let facing = n.dot(&p.coords);
        if facing >= 0.0 {
            continue;
        }
        let w = match weighting {
            Weighting::Uniform => 1.0,
            Weighting::PixelArea => p.z.powi(3) / (-facing).max(0.1 * p.coords.norm()),
        };
        sum += n * (w * sphere.radius_m);
        total += w;
    }
    // C_Q − c, the mean of the remapped points about the centre.
    let offset = sum / total.max(f64::MIN_POSITIVE);
    (-offset).try_normalize(1e-3 * sphere.radius_m)
}

/// The clamped grasp of `points` on `sphere` (module doc).
pub fn grasp_orientation(
    points: &[Point3<f64>],
    sphere: &Sphere,
    weighting: Weighting,
    max_angle_rad: f64,
) -> Option<Grasp> {
    let axis = approach_axis(points, sphere, weighting)?;
    let (yaw, pitch) = yaw_pitch_of_axis(&axis);
    let clamp = |v: f64| v.clamp(-max_angle_rad, max_angle_rad);
    let (yaw_c, pitch_c) = (clamp(yaw), clamp(pitch));
    let r = camera_from_fruit(yaw_c, pitch_c);
    let approach = r.matrix().column(0).into_owned();
    Some(Grasp {
        camera_from_fruit: r,
        approach,
        yaw_rad: yaw_c,
        pitch_rad: pitch_c,
        clamped: yaw_c != yaw || pitch_c != pitch,
    })
}

#[cfg(test)]
mod tests {
    use std::f64::consts::FRAC_PI_3;

    use super::*;

    #[test]
    fn the_rotation_is_the_seeds_t_cf() {
        let (t, p) = (0.3f64, -0.5f64);
        let m = flu_from_fruit(t, p);
        let want = [
            [t.cos() * p.cos(), -t.sin(), t.cos() * p.sin()],
            [t.sin() * p.cos(), t.cos(), t.sin() * p.sin()],
            [-p.sin(), 0.0, p.cos()],
        ];
        for (r, row) in want.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                assert!((m[(r, c)] - v).abs() < 1e-12, "({r},{c})");
            }
        }
    }

    #[test]
    fn yaw_pitch_invert_the_third_column() {
        for (t, p) in [(0.0, 0.0), (0.4, 0.7), (-1.2, 0.3), (1.0, -0.9), (-0.2, -0.1)] {
            let a = camera_from_fruit(t, p).matrix().column(0).into_owned();
            let (t2, p2) = yaw_pitch_of_axis(&a);
            assert!((t - t2).abs() < 1e-12 && (p - p2).abs() < 1e-12, "{t} {p} → {t2} {p2}");
        }
        // Straight ahead, to the left (−x), down (+y).
        assert_eq!(yaw_pitch_of_axis(&Vector3::z()), (0.0, 0.0));
        assert!(yaw_pitch_of_axis(&Vector3::new(-1.0, 0.0, 1.0).normalize()).0 > 0.0);
        assert!(yaw_pitch_of_axis(&Vector3::new(0.0, 1.0, 1.0).normalize()).1 > 0.0);
        assert!((optical_from_flu().matrix().determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn a_fruit_in_plain_view_is_approached_along_its_ray_and_occlusion_tilts_it() {
        let sphere = Sphere { center: Point3::new(0.05, 0.0, 0.5), radius_m: 0.04 };
        let ray = sphere.center.coords.normalize();
        let cap: Vec<Point3<f64>> = (0..4000)
            .map(|i| {
                let z = 1.0 - 2.0 * (f64::from(i) + 0.5) / 4000.0;
                let r = (1.0 - z * z).sqrt();
                let a = f64::from(i) * 2.399_963;
                Vector3::new(r * a.cos(), r * a.sin(), z)
            })
            .filter(|u| u.dot(&ray) < 0.0)
            .map(|u| sphere.center + u * sphere.radius_m)
            .collect();
        let g = grasp_orientation(&cap, &sphere, Weighting::Uniform, FRAC_PI_3).expect("grasp");
        assert!(g.approach.angle(&ray).to_degrees() < 0.5, "{:?}", g.approach);
        assert!(!g.clamped);
        // Hide the left half (x < centre): the free side is right, so the approach comes from
        // the right and leans towards −x.
        let right: Vec<_> = cap.iter().filter(|p| p.x > sphere.center.x).copied().collect();
        let g = grasp_orientation(&right, &sphere, Weighting::Uniform, FRAC_PI_3).expect("grasp");
        assert!(g.approach.x < ray.x - 0.2, "{:?}", g.approach);
    }

    #[test]
    fn angles_beyond_sixty_degrees_are_clamped() {
        let sphere = Sphere { center: Point3::new(0.0, 0.0, 0.5), radius_m: 0.04 };
        // Only the far-left rim is seen: the axis leans ~80° towards +x (yaw −80°).
        let rim: Vec<_> = (0..50)
            .map(|i| {
                let a = -0.3 + 0.012 * f64::from(i);
                sphere.center
                    + Vector3::new(-(80f64.to_radians().sin()), a, -(80f64.to_radians().cos())) * 0.04
            })
            .collect();
        let g = grasp_orientation(&rim, &sphere, Weighting::Uniform, FRAC_PI_3).expect("grasp");
        assert!(g.clamped);
        assert!((g.yaw_rad.abs() - FRAC_PI_3).abs() < 1e-9, "{}", g.yaw_rad);
    }
}

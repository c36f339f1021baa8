//! The grasp orientation of a fitted fruit (seed 004, "orientation computation", eqs 2–8).
//!
//! The seed remaps every point onto the fitted sphere (its spherical angles about the
//! centre, eqs 3–6, at the sphere's radius, eq 2) and takes the centroid `C_Q` of the
//! remapped points (eq 7). The visible points are the fruit's unblocked side, so `C_Q`
//! lies towards where the gripper can come from; the approach axis is `a = (c − C_Q) /
//! |c − C_Q|`, from the free side into the centre (for a fruit in plain view it is the
//! viewing ray through the centre).
//!
//! The fruit frame is `T_CF = Rz(θ) · Ry(ϕ)` (eq 8, ZYX Euler with no roll), whose third
//! column `(cθ·sϕ, sθ·sϕ, cϕ)` is the approach axis. The seed gives θ in `[−π, π]` but
//! clamps θ and ϕ to `[−π/3, π/3]`, which only makes sense with the other branch of the
//! decomposition, the one we take: θ in `(−π/2, π/2]` (the azimuth of the plane the axis
//! leans in, about the optical axis) and ϕ signed (the lean from the optical axis, positive
//! towards `+x` rotated by θ). With `s = sign(a.x)` (`+1` at 0): `θ = atan2(s·a.y, s·a.x)`,
//! `ϕ = atan2(s·√(a.x² + a.y²), a.z)`. Both are then clamped to ±`max_angle_rad` (the
//! seed's π/3, "to secure the robotic arm") and the frame rebuilt from the clamped angles,
//! so `direction` is always the axis the arm will use; `clamped` says when it differs.

use nalgebra::{Point3, Rotation3, Vector3};

use crate::fusion::sphere::Sphere;

/// An approach pose: the fruit frame in the camera frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Grasp {
    /// `camera_from_fruit = Rz(θ)·Ry(ϕ)`.
    pub camera_from_fruit: Rotation3<f64>,
    /// Unit approach axis (the frame's z), camera frame, after clamping.
    pub approach: Vector3<f64>,
    /// θ, about the camera's z, radians (after clamping).
    pub yaw_rad: f64,
    /// ϕ, about the rotated y, radians (after clamping).
    pub pitch_rad: f64,
    /// Whether θ or ϕ hit the clamp.
    pub clamped: bool,
}

/// `(θ, ϕ)` of a unit approach axis (module doc).
pub fn yaw_pitch_of_axis(a: &Vector3<f64>) -> (f64, f64) {
    let s = if a.x < 0.0 { -1.0 } else { 1.0 };
    let rho = a.x.hypot(a.y);
    let yaw = if rho > 1e-12 { (s * a.y).atan2(s * a.x) } else { 0.0 };
    (yaw, (s * rho).atan2(a.z))
}

/// `Rz(θ) · Ry(ϕ)`, the rotation of seed 004's `T_CF`.
pub fn camera_from_fruit(yaw_rad: f64, pitch_rad: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::z_axis(), yaw_rad)
        * Rotation3::from_axis_angle(&Vector3::y_axis(), pitch_rad)
}

/// The approach axis from the points remapped onto `sphere`; `None` when the remapped
/// centroid sits on the centre (points all round the fruit, which one view cannot give).
pub fn approach_axis(points: &[Point3<f64>], sphere: &Sphere) -> Option<Vector3<f64>> {
    let mut sum = Vector3::zeros();
    let mut n = 0usize;
    for p in points {
        if let Some(u) = (p - sphere.center).try_normalize(1e-12) {
            sum += u * sphere.radius_m;
            n += 1;
        }
    }
    // C_Q − c, the mean of the remapped points about the centre.
    let offset = sum / n.max(1) as f64;
    (-offset).try_normalize(1e-3 * sphere.radius_m)
}

/// The clamped grasp of `points` on `sphere` (module doc).
pub fn grasp_orientation(points: &[Point3<f64>], sphere: &Sphere, max_angle_rad: f64) -> Option<Grasp> {
    let axis = approach_axis(points, sphere)?;
    let (yaw, pitch) = yaw_pitch_of_axis(&axis);
    let clamp = |v: f64| v.clamp(-max_angle_rad, max_angle_rad);
    let (yaw_c, pitch_c) = (clamp(yaw), clamp(pitch));
    let r = camera_from_fruit(yaw_c, pitch_c);
    let approach = r.matrix().column(2).into_owned();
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
        let m = camera_from_fruit(t, p);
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
            let a = camera_from_fruit(t, p).matrix().column(2).into_owned();
            let (t2, p2) = yaw_pitch_of_axis(&a);
            let b = camera_from_fruit(t2, p2).matrix().column(2).into_owned();
            assert!((a - b).norm() < 1e-12, "{t} {p} → {t2} {p2}");
            assert!(t2.abs() <= std::f64::consts::FRAC_PI_2 + 1e-12);
        }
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
        let g = grasp_orientation(&cap, &sphere, FRAC_PI_3).expect("grasp");
        assert!(g.approach.angle(&ray).to_degrees() < 0.5, "{:?}", g.approach);
        assert!(!g.clamped);
        // Hide the left half (x < centre): the free side is right, so the approach comes from
        // the right and leans towards −x.
        let right: Vec<_> = cap.iter().filter(|p| p.x > sphere.center.x).copied().collect();
        let g = grasp_orientation(&right, &sphere, FRAC_PI_3).expect("grasp");
        assert!(g.approach.x < ray.x - 0.2, "{:?}", g.approach);
    }

    #[test]
    fn angles_beyond_sixty_degrees_are_clamped() {
        let sphere = Sphere { center: Point3::new(0.0, 0.0, 0.5), radius_m: 0.04 };
        // Only the far-left rim is seen: the axis leans ~80° towards +x.
        let rim: Vec<_> = (0..50)
            .map(|i| {
                let a = -0.3 + 0.012 * f64::from(i);
                sphere.center
                    + Vector3::new(-(80f64.to_radians().sin()), a, -(80f64.to_radians().cos())) * 0.04
            })
            .collect();
        let g = grasp_orientation(&rim, &sphere, FRAC_PI_3).expect("grasp");
        assert!(g.clamped);
        assert!((g.pitch_rad.abs() - FRAC_PI_3).abs() < 1e-9, "{}", g.pitch_rad);
    }
}

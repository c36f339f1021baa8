//! A seeded synthetic RGB-D scene of one tomato for the fusion accuracy suite.
//!
//! Geometry: a 640×480 pinhole camera (fx ≈ fy ≈ 600); a fruit sphere of radius 25–40 mm
//! at 0.3–0.6 m; a cylindrical pedicel (a capsule) 12–30 mm long and 3–6 px wide leaving
//! the fruit within 25° of its surface normal at the calyx, with yaw and pitch within ±35°;
//! a peduncle 15–40 mm from the abscission to the branch point, bent 15–60° from the
//! pedicel; a branch through the branch point; a background plane 0.3–0.5 m behind the
//! fruit and, in half the scenes, a leaf plane 0.2–0.3 m behind covering part of the view.
//! A requested share of scenes attach the pedicel on the fruit's far side, so the fruit
//! hides the calyx.
//!
//! Depth (see [`DepthNoise`]): Gaussian noise with σ a percentage of depth, holes
//! concentrated at depth discontinuities, mixed ("flying") pixels between foreground and
//! background there. Pixels outside the target's neighbourhood (the box around every
//! primitive's projection plus 16 px) have no depth (0): the fusion never reads them (its
//! bands stay within 4 px of the stems, its sampler windows within 10 px of a keypoint),
//! and it keeps the suite fast.
//!
//! Ground truth is exact: keypoints are the projections of the true 3D points (on the
//! stems' axes), the cut point is the midpoint of the true A and C.

#![allow(dead_code)]

use cutpose_core::boxes::BBox;
use cutpose_core::camera::CameraIntrinsics;
use cutpose_core::depth::DepthImage;
use cutpose_core::fusion::{FruitMask, PedicelObservation};
use cutpose_core::pose::direction_from_yaw_pitch_deg;
use nalgebra::{Point3, Rotation3, Unit, Vector3};
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64;

/// Image width, pixels.
pub const WIDTH: usize = 640;
/// Image height, pixels.
pub const HEIGHT: usize = 480;

/// The true geometry of a scene, camera frame, metres.
#[derive(Debug, Clone)]
pub struct Truth {
    pub branch: Point3<f64>,
    pub abscission: Point3<f64>,
    pub calyx: Point3<f64>,
    pub fruit_center: Point3<f64>,
    pub fruit_radius_m: f64,
    /// Unit, calyx → abscission.
    pub direction: Vector3<f64>,
    pub cut_point: Point3<f64>,
    pub calyx_hidden: bool,
    pub pedicel_radius_m: f64,
    pub pedicel_length_m: f64,
}

/// The depth sensor model.
#[derive(Debug, Clone, Copy)]
pub struct DepthNoise {
    /// Gaussian noise, σ as a fraction of depth (0.01 = 1 %).
    pub sigma_frac: f64,
    /// Probability of a hole at a depth-discontinuity pixel.
    pub hole_edge_prob: f64,
    /// Probability of a hole within two pixels of a discontinuity.
    pub hole_near_edge_prob: f64,
    /// Probability of a hole elsewhere.
    pub hole_base_prob: f64,
    /// Probability that a discontinuity pixel that is not a hole mixes the two depths.
    pub flying_prob: f64,
}

impl DepthNoise {
    /// RealSense-like: σ = `percent` % of depth, holes at discontinuities (≈ 6 % of the
    /// target's box), some mixed pixels.
    pub fn realsense(percent: f64) -> Self {
        Self {
            sigma_frac: percent / 100.0,
            hole_edge_prob: 0.7,
            hole_near_edge_prob: 0.45,
            hole_base_prob: 0.04,
            flying_prob: 0.25,
        }
    }
}

/// The 2D keypoint model's errors: Gaussian per keypoint and axis, plus gross errors (a
/// keypoint a uniform 10–30 px away in a uniform direction). The observation reports the
/// Gaussian sigma as the keypoints' `sigma_px` (a model does not know its gross errors).
#[derive(Debug, Clone, Copy)]
pub struct KeypointNoise {
    /// One-sigma error per axis, pixels.
    pub sigma_px: f64,
    /// Probability that a keypoint is grossly wrong.
    pub gross_prob: f64,
    /// Range of a gross error's distance, pixels.
    pub gross_px: [f64; 2],
    /// The sigma the observation reports (`sigma_px`), pixels.
    pub reported_sigma_px: f64,
}

impl KeypointNoise {
    /// σ per axis plus 5 % gross errors 10–30 px off (issue 13's model).
    pub fn with_gross(sigma_px: f64) -> Self {
        Self { sigma_px, gross_prob: 0.05, gross_px: [10.0, 30.0], reported_sigma_px: sigma_px }
    }

    /// Exact keypoints that claim `reported_sigma_px` (what a model's spread would say).
    pub fn exact(reported_sigma_px: f64) -> Self {
        Self { sigma_px: 0.0, gross_prob: 0.0, gross_px: [0.0, 0.0], reported_sigma_px }
    }
}

#[derive(Debug, Clone, Copy)]
pub struct Capsule {
    pub from: Vector3<f64>,
    pub to: Vector3<f64>,
    pub radius_m: f64,
}

#[derive(Debug, Clone, Copy)]
struct Plane {
    normal: Vector3<f64>,
    offset: f64,
}

/// A rendered scene: camera, truth, the 2D observation and the noise-free depth.
pub struct Scene {
    pub camera: CameraIntrinsics,
    pub truth: Truth,
    pub obs: PedicelObservation,
    /// The visible fruit's pixels over the detector box: what a `yolov8-seg` detector's
    /// instance mask would be (the observation carries none; set `obs.mask` to use it).
    pub fruit_mask: FruitMask,
    /// `[u0, v0, u1, v1]` (inclusive) of the rendered neighbourhood.
    pub roi: [usize; 4],
    clean: Vec<f32>,
    edge: Vec<bool>,
    near_edge: Vec<bool>,
    /// For each edge pixel, the depth across the discontinuity.
    across: Vec<f32>,
}

/// A D400-like 640×480 camera: focal length 590–610 px, principal point within 5 px of
/// the centre.
pub fn random_camera(rng: &mut Pcg64) -> CameraIntrinsics {
    let fx = uniform(rng, 590.0, 610.0);
    CameraIntrinsics {
        fx,
        fy: fx + uniform(rng, -3.0, 3.0),
        cx: 320.0 + uniform(rng, -5.0, 5.0),
        cy: 240.0 + uniform(rng, -5.0, 5.0),
        depth_scale: 0.001,
    }
}

pub fn uniform(rng: &mut Pcg64, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

/// A unit vector perpendicular to `v`, at a random angle about it.
pub fn random_perpendicular(rng: &mut Pcg64, v: &Vector3<f64>) -> Vector3<f64> {
    let helper = if v.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let a = v.cross(&helper).normalize();
    let b = v.cross(&a);
    let phi = uniform(rng, 0.0, std::f64::consts::TAU);
    a * phi.cos() + b * phi.sin()
}

/// `v` tilted by an angle drawn from `[lo_deg, hi_deg]` towards a random perpendicular.
pub fn tilt(rng: &mut Pcg64, v: &Vector3<f64>, lo_deg: f64, hi_deg: f64) -> Vector3<f64> {
    let angle_deg = uniform(rng, lo_deg, hi_deg);
    let axis = Unit::new_normalize(v.cross(&random_perpendicular(rng, v)));
    Rotation3::from_axis_angle(&axis, angle_deg.to_radians()) * v
}

pub fn segment_distance(p: &Vector3<f64>, a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    let ab = b - a;
    let s = ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
    (a + ab * s - p).norm()
}

// The per-pixel ray casting below is plain `f64` arithmetic on arrays, not nalgebra: the
// suite runs in debug builds, where nalgebra's generic operators cost ~100× their release
// time and the renderer would dominate the test.

pub type V3 = [f64; 3];

pub fn dot(a: &V3, b: &V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub fn v3(v: &Vector3<f64>) -> V3 {
    [v.x, v.y, v.z]
}

/// Near intersection `t` (point = `t · ray`) of a ray from the origin with a sphere.
pub fn hit_sphere(ray: &V3, ray_sq: f64, center: &V3, radius: f64) -> Option<f64> {
    let b = dot(ray, center);
    let disc = b * b - ray_sq * (dot(center, center) - radius * radius);
    (disc >= 0.0).then(|| (b - disc.sqrt()) / ray_sq).filter(|t| *t > 0.0)
}

/// A capsule prepared for ray casting: cylinder body plus hemispherical ends.
#[derive(Debug, Clone, Copy)]
pub struct Caster {
    from: V3,
    to: V3,
    /// Unit axis.
    axis: V3,
    length: f64,
    radius: f64,
    /// `−from` split into its parts along and across the axis.
    m_along: f64,
    m_perp: V3,
}

impl Caster {
    pub fn new(c: &Capsule) -> Self {
        let (from, to) = (v3(&c.from), v3(&c.to));
        let d = [to[0] - from[0], to[1] - from[1], to[2] - from[2]];
        let length = dot(&d, &d).sqrt();
        let axis = [d[0] / length, d[1] / length, d[2] / length];
        let m = [-from[0], -from[1], -from[2]];
        let m_along = dot(&m, &axis);
        let m_perp = [m[0] - axis[0] * m_along, m[1] - axis[1] * m_along, m[2] - axis[2] * m_along];
        Self { from, to, axis, length, radius: c.radius_m, m_along, m_perp }
    }

    /// Smallest positive `t` with `t · ray` on the capsule.
    pub fn hit(&self, ray: &V3, ray_sq: f64) -> Option<f64> {
        let r_along = dot(ray, &self.axis);
        let r_perp = [
            ray[0] - self.axis[0] * r_along,
            ray[1] - self.axis[1] * r_along,
            ray[2] - self.axis[2] * r_along,
        ];
        let a = dot(&r_perp, &r_perp);
        let b = dot(&r_perp, &self.m_perp);
        let k = dot(&self.m_perp, &self.m_perp) - self.radius * self.radius;
        let mut best = f64::INFINITY;
        let disc = b * b - a * k;
        if a > 1e-15 && disc >= 0.0 {
            let t = (-b - disc.sqrt()) / a;
            let s = self.m_along + t * r_along;
            if t > 0.0 && (0.0..=self.length).contains(&s) {
                best = t;
            }
        }
        for end in [&self.from, &self.to] {
            if let Some(t) = hit_sphere(ray, ray_sq, end, self.radius) {
                best = best.min(t);
            }
        }
        best.is_finite().then_some(best)
    }
}

/// Pixel box `[u0, v0, u1, v1]` that holds the projection of a sphere: the projections of
/// its bounding cube's corners (plus a pixel), since the sphere lies inside the cube.
pub fn sphere_box(camera: &CameraIntrinsics, center: &Vector3<f64>, radius: f64) -> [f64; 4] {
    let mut b = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
    for corner in 0..8 {
        let sign = |bit: i32| if corner & bit == 0 { -radius } else { radius };
        let p = Point3::new(center.x + sign(1), center.y + sign(2), (center.z + sign(4)).max(0.01));
        let (u, v) = camera.project(&p).unwrap_or((0.0, 0.0));
        b = [b[0].min(u - 1.0), b[1].min(v - 1.0), b[2].max(u + 1.0), b[3].max(v + 1.0)];
    }
    b
}

pub fn union(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [a[0].min(b[0]), a[1].min(b[1]), a[2].max(b[2]), a[3].max(b[3])]
}

pub fn in_box(b: &[f64; 4], u: f64, v: f64) -> bool {
    u >= b[0] && u <= b[2] && v >= b[1] && v <= b[3]
}

impl Scene {
    /// A random scene from `seed`; `hidden` chooses whether the fruit hides the calyx.
    pub fn generate(seed: u64, hidden: bool) -> Self {
        let mut rng = Pcg64::seed_from_u64(seed);
        let camera = random_camera(&mut rng);
        let fruit_z = uniform(&mut rng, 0.3, 0.6);
        let radius = uniform(&mut rng, 0.025, 0.040);
        let fruit = camera
            .deproject(uniform(&mut rng, 250.0, 390.0), uniform(&mut rng, 290.0, 340.0), fruit_z)
            .coords;

        // Pedicel direction and attachment, until the calyx visibility is the one asked.
        let (direction, calyx) = loop {
            let d =
                direction_from_yaw_pitch_deg(uniform(&mut rng, -35.0, 35.0), uniform(&mut rng, -35.0, 35.0));
            let n = tilt(&mut rng, &d, 0.0, 25.0);
            let c = fruit + n * radius;
            if (n.dot(&c) > 0.0) == hidden {
                break (d, c);
            }
        };
        let pedicel_length = uniform(&mut rng, 0.012, 0.030);
        let abscission = calyx + direction * pedicel_length;
        let pedicel_radius = 0.5 * uniform(&mut rng, 3.0, 6.0) * abscission.z / camera.fx;
        let peduncle_radius = pedicel_radius * uniform(&mut rng, 1.0, 1.5);

        // Peduncle: bent from the pedicel, upwards, clear of the fruit.
        let mut branch_point = abscission + direction * 0.02;
        for _ in 0..50 {
            let e = tilt(&mut rng, &direction, 15.0, 60.0);
            let b = abscission + e * uniform(&mut rng, 0.015, 0.040);
            if e.y < -0.3 && segment_distance(&fruit, &abscission, &b) > radius + peduncle_radius + 0.003 {
                branch_point = b;
                break;
            }
        }
        // Branch through the branch point, roughly horizontal, clear of the fruit.
        let phi = uniform(&mut rng, -40f64, 40.0).to_radians();
        let along = Vector3::new(phi.cos(), uniform(&mut rng, -0.2, 0.2), phi.sin()).normalize();
        let branch_radius = uniform(&mut rng, 0.003, 0.005);
        let branch = Capsule {
            from: branch_point - along * uniform(&mut rng, 0.04, 0.08),
            to: branch_point + along * uniform(&mut rng, 0.04, 0.08),
            radius_m: branch_radius,
        };
        let branch = (segment_distance(&fruit, &branch.from, &branch.to) > radius + branch_radius + 0.005)
            .then_some(branch);

        let pedicel = Capsule { from: calyx, to: abscission, radius_m: pedicel_radius };
        let peduncle = Capsule { from: abscission, to: branch_point, radius_m: peduncle_radius };
        let plane_at = |rng: &mut Pcg64, lo_m: f64, hi_m: f64| {
            let behind = uniform(rng, lo_m, hi_m);
            let normal = tilt(rng, &Vector3::z(), 0.0, 30.0);
            let point = fruit + Vector3::z() * behind;
            Plane { normal, offset: normal.dot(&point) }
        };
        let wall = plane_at(&mut rng, 0.3, 0.5);
        let leaf = (rng.random::<f64>() < 0.5).then(|| {
            let plane = plane_at(&mut rng, 0.2, 0.3);
            // The leaf covers the image on one side of a line through a point near the fruit.
            let angle = uniform(&mut rng, 0.0, std::f64::consts::TAU);
            let (fu, fv) = camera.project(&Point3::from(fruit)).unwrap_or((320.0, 240.0));
            let through = [fu + uniform(&mut rng, -80.0, 80.0), fv + uniform(&mut rng, -80.0, 80.0)];
            (plane, [angle.cos(), angle.sin()], through)
        });

        // Region to render: every primitive's projection, plus a margin for the sampler's
        // windows and the bands. Outside it the depth stays 0 (invalid): the fusion never
        // reads there.
        let fruit_box = sphere_box(&camera, &fruit, radius);
        let capsules: Vec<(u8, Caster, [f64; 4])> = [(2u8, Some(pedicel)), (3, Some(peduncle)), (4, branch)]
            .into_iter()
            .filter_map(|(k, c)| c.map(|c| (k, c)))
            .map(|(k, c)| {
                let b =
                    union(sphere_box(&camera, &c.from, c.radius_m), sphere_box(&camera, &c.to, c.radius_m));
                (k, Caster::new(&c), b)
            })
            .collect();
        let all = capsules.iter().fold(fruit_box, |acc, (_, _, b)| union(acc, *b));
        let margin = 16.0;
        let roi = [
            (all[0] - margin).floor().clamp(0.0, (WIDTH - 1) as f64) as usize,
            (all[1] - margin).floor().clamp(0.0, (HEIGHT - 1) as f64) as usize,
            (all[2] + margin).ceil().clamp(0.0, (WIDTH - 1) as f64) as usize,
            (all[3] + margin).ceil().clamp(0.0, (HEIGHT - 1) as f64) as usize,
        ];

        let fruit_c = v3(&fruit);
        let (wall_n, wall_d) = (v3(&wall.normal), wall.offset);
        let leaf = leaf.map(|(plane, dir, through)| (v3(&plane.normal), plane.offset, dir, through));
        let mut clean = vec![0.0f32; WIDTH * HEIGHT];
        // 0 background, 1 fruit, 2 pedicel, 3 peduncle, 4 branch.
        let mut id = vec![0u8; WIDTH * HEIGHT];
        for v in roi[1]..=roi[3] {
            for u in roi[0]..=roi[2] {
                let (uf, vf) = (u as f64, v as f64);
                let ray = [(uf - camera.cx) / camera.fx, (vf - camera.cy) / camera.fy, 1.0];
                let ray_sq = dot(&ray, &ray);
                let mut t = wall_d / dot(&wall_n, &ray);
                if let Some((n, d, dir, through)) = &leaf
                    && (uf - through[0]) * dir[0] + (vf - through[1]) * dir[1] > 0.0
                {
                    t = t.min(d / dot(n, &ray));
                }
                let mut what = 0u8;
                if in_box(&fruit_box, uf, vf)
                    && let Some(near) = hit_sphere(&ray, ray_sq, &fruit_c, radius)
                    && near < t
                {
                    (t, what) = (near, 1);
                }
                for (k, caster, b) in &capsules {
                    if in_box(b, uf, vf)
                        && let Some(hit) = caster.hit(&ray, ray_sq)
                        && hit < t
                    {
                        (t, what) = (hit, *k);
                    }
                }
                clean[v * WIDTH + u] = t as f32;
                id[v * WIDTH + u] = what;
            }
        }

        let Edges { edge, near_edge, across } = Edges::of(&clean, roi);

        // The detector box: the visible fruit and pedicel, and both keypoints.
        let (mut bx, mut by) = ([f64::INFINITY, f64::NEG_INFINITY], [f64::INFINITY, f64::NEG_INFINITY]);
        for v in roi[1]..=roi[3] {
            for u in roi[0]..=roi[2] {
                if matches!(id[v * WIDTH + u], 1 | 2) {
                    bx = [bx[0].min(u as f64), bx[1].max(u as f64)];
                    by = [by[0].min(v as f64), by[1].max(v as f64)];
                }
            }
        }
        let uv = |p: &Vector3<f64>| {
            let (u, v) = camera.project(&Point3::from(*p)).unwrap_or((0.0, 0.0));
            [u, v]
        };
        for p in [uv(&calyx), uv(&abscission)] {
            bx = [bx[0].min(p[0] - 2.0), bx[1].max(p[0] + 2.0)];
            by = [by[0].min(p[1] - 2.0), by[1].max(p[1] + 2.0)];
        }
        let obs = PedicelObservation {
            branch_uv: Some(uv(&branch_point)),
            abscission_uv: uv(&abscission),
            calyx_uv: uv(&calyx),
            fruit_center_uv: Some(uv(&fruit)),
            scores: [0.9; 4],
            sigma_px: None,
            bbox: BBox { x1: bx[0] as f32, y1: by[0] as f32, x2: bx[1] as f32, y2: by[1] as f32 },
            mask: None,
        };
        let truth = Truth {
            branch: Point3::from(branch_point),
            abscission: Point3::from(abscission),
            calyx: Point3::from(calyx),
            fruit_center: Point3::from(fruit),
            fruit_radius_m: radius,
            direction,
            cut_point: Point3::from((calyx + abscission) * 0.5),
            calyx_hidden: hidden,
            pedicel_radius_m: pedicel_radius,
            pedicel_length_m: pedicel_length,
        };
        let b = obs.bbox;
        let (left, top) = (b.x1.max(0.0).floor() as usize, b.y1.max(0.0).floor() as usize);
        let right = (b.x2.ceil() as usize).min(WIDTH);
        let bottom = (b.y2.ceil() as usize).min(HEIGHT);
        let fruit_mask = FruitMask {
            left_px: left,
            top_px: top,
            width_px: right.saturating_sub(left),
            height_px: bottom.saturating_sub(top),
            inside: (top..bottom)
                .flat_map(|v| (left..right).map(move |u| (u, v)))
                .map(|(u, v)| id[v * WIDTH + u] == 1)
                .collect(),
        };
        Self { camera, truth, obs, fruit_mask, roi, clean, edge, near_edge, across }
    }

    /// The depth image under `noise`, seeded.
    pub fn depth(&self, noise: &DepthNoise, seed: u64) -> DepthImage {
        let edges =
            Edges { edge: self.edge.clone(), near_edge: self.near_edge.clone(), across: self.across.clone() };
        noisy_depth(&self.clean, self.roi, &edges, noise, seed)
    }

    /// The observation with every keypoint perturbed by `noise`, seeded; its `sigma_px`
    /// says `noise.reported_sigma_px`. Keypoints stay inside the image.
    pub fn noisy_obs(&self, noise: &KeypointNoise, seed: u64) -> PedicelObservation {
        let mut rng = Pcg64::seed_from_u64(seed);
        let mut perturb = |uv: [f64; 2]| {
            let (du, dv) = if rng.random::<f64>() < noise.gross_prob {
                let r = uniform(&mut rng, noise.gross_px[0], noise.gross_px[1]);
                let a = uniform(&mut rng, 0.0, std::f64::consts::TAU);
                (r * a.cos(), r * a.sin())
            } else {
                let (gu, gv): (f64, f64) = (StandardNormal.sample(&mut rng), StandardNormal.sample(&mut rng));
                (noise.sigma_px * gu, noise.sigma_px * gv)
            };
            [(uv[0] + du).clamp(0.0, (WIDTH - 1) as f64), (uv[1] + dv).clamp(0.0, (HEIGHT - 1) as f64)]
        };
        PedicelObservation {
            branch_uv: self.obs.branch_uv.map(&mut perturb),
            abscission_uv: perturb(self.obs.abscission_uv),
            calyx_uv: perturb(self.obs.calyx_uv),
            fruit_center_uv: self.obs.fruit_center_uv.map(&mut perturb),
            sigma_px: Some([[noise.reported_sigma_px; 2]; 4]),
            ..self.obs.clone()
        }
    }

    /// Fraction of the detector box's pixels that are holes in `depth`.
    pub fn box_hole_fraction(&self, depth: &DepthImage) -> f64 {
        let b = self.obs.bbox;
        let (mut holes, mut all) = (0usize, 0usize);
        for v in b.y1.max(0.0) as i64..=b.y2 as i64 {
            for u in b.x1.max(0.0) as i64..=b.x2 as i64 {
                all += 1;
                if depth.get(u, v).is_none() {
                    holes += 1;
                }
            }
        }
        holes as f64 / all.max(1) as f64
    }
}

/// Depth discontinuities of a clean depth image over `roi` (`[u0, v0, u1, v1]`, inclusive):
/// where holes and mixed pixels cluster.
pub struct Edges {
    /// A 4-neighbour more than 1 cm away.
    pub edge: Vec<bool>,
    /// Within two pixels of an edge.
    pub near_edge: Vec<bool>,
    /// For each edge pixel, the depth across the discontinuity.
    pub across: Vec<f32>,
}

impl Edges {
    /// The edges of `clean` (a `WIDTH × HEIGHT` image) inside `roi`.
    pub fn of(clean: &[f32], roi: [usize; 4]) -> Self {
        // Discontinuities: a 4-neighbour more than 1 cm away.
        let mut edge = vec![false; WIDTH * HEIGHT];
        let mut across = vec![0.0f32; WIDTH * HEIGHT];
        for v in roi[1]..=roi[3] {
            for u in roi[0]..=roi[2] {
                let z = clean[v * WIDTH + u];
                let mut best = 0.0f32;
                for (du, dv) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
                    let (x, y) = (u as i64 + du, v as i64 + dv);
                    if x < 0 || y < 0 || x >= WIDTH as i64 || y >= HEIGHT as i64 {
                        continue;
                    }
                    let other = clean[y as usize * WIDTH + x as usize];
                    if other > 0.0 && (other - z).abs() > 0.01 && (other - z).abs() > (best - z).abs() {
                        best = other;
                    }
                }
                if best != 0.0 {
                    edge[v * WIDTH + u] = true;
                    across[v * WIDTH + u] = best;
                }
            }
        }

        // Two pixels around the discontinuities: holes cluster there too.
        let mut near_edge = vec![false; WIDTH * HEIGHT];
        for v in roi[1]..=roi[3] {
            for u in roi[0]..=roi[2] {
                if !edge[v * WIDTH + u] {
                    continue;
                }
                for y in v.saturating_sub(2)..=(v + 2).min(HEIGHT - 1) {
                    for x in u.saturating_sub(2)..=(u + 2).min(WIDTH - 1) {
                        near_edge[y * WIDTH + x] = true;
                    }
                }
            }
        }
        Self { edge, near_edge, across }
    }
}

/// `clean` (a `WIDTH × HEIGHT` image) under `noise` inside `roi`, seeded.
pub fn noisy_depth(
    clean: &[f32],
    roi: [usize; 4],
    edges: &Edges,
    noise: &DepthNoise,
    seed: u64,
) -> DepthImage {
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut depth = clean.to_vec();
    for v in roi[1]..=roi[3] {
        for u in roi[0]..=roi[2] {
            let k = v * WIDTH + u;
            let mut z = f64::from(depth[k]);
            let hole_prob = if edges.edge[k] {
                noise.hole_edge_prob
            } else if edges.near_edge[k] {
                noise.hole_near_edge_prob
            } else {
                noise.hole_base_prob
            };
            if rng.random::<f64>() < hole_prob {
                depth[k] = 0.0;
                continue;
            }
            if edges.edge[k] && rng.random::<f64>() < noise.flying_prob {
                z += rng.random::<f64>() * (f64::from(edges.across[k]) - z);
            }
            if noise.sigma_frac > 0.0 {
                let g: f64 = StandardNormal.sample(&mut rng);
                z *= 1.0 + noise.sigma_frac * g;
            }
            depth[k] = z as f32;
        }
    }
    DepthImage::from_metres(WIDTH, HEIGHT, depth).expect("size")
}

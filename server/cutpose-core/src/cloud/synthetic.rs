//! Rendered tomato trusses with known peduncles: the known-answer scenes of P4's tests,
//! its benchmark and the demo cloud.
//!
//! A pinhole camera (x right, y down, z forward) looks at 1–3 trusses at different
//! distances. A truss is a zig-zag chain of touching red spheres (the fruits, 22–32 mm),
//! the first 6 mm under the rachis's top, the rachis behind them with a pedicel to each; from the rachis's top `P` a
//! green peduncle (a capsule, 3–4 mm radius, 6–10 cm long, leaning up to 25° sideways and
//! 20° in depth) rises to a branch point `B`, where a short branch joins a vertical main
//! stem behind. Green leaf discs hang around and behind the truss, never within 15 mm of
//! the peduncle,
//! and a grey-brown wall stands behind. Every pixel is ray cast (nearest hit), shaded by
//! the view angle, and then spoiled: Gaussian colour noise, depth noise with σ a fraction
//! of depth, and random holes. The truth of each truss is its peduncle's axis `P → B`.
//!
//! Plain `f64` arrays rather than nalgebra in the ray caster: the suite runs in debug
//! builds, where nalgebra's generic operators cost ~100× their release time.

use image::RgbImage;
use nalgebra::Point3;
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

use crate::camera::CameraIntrinsics;
use crate::depth::DepthImage;
use crate::frame::Frame;
use crate::pose::direction_from_yaw_pitch_deg;

type V3 = [f64; 3];

fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn norm(a: V3) -> f64 {
    dot(a, a).sqrt()
}

/// What a scene holds and how it is spoiled.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneParams {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length, pixels (both axes).
    pub focal_px: f64,
    /// Trusses, 1–3, at 0.45, 0.65 and 0.85 m (each ± 5 cm).
    pub trusses: usize,
    /// Leaves around each truss.
    pub leaves_per_truss: usize,
    /// Depth noise σ as a fraction of depth (0.002 = 0.2 %).
    pub depth_noise_frac: f64,
    /// Colour noise σ, 8-bit levels.
    pub colour_noise: f64,
    /// Probability that a pixel has no depth.
    pub hole_prob: f64,
    /// Whether a wall stands behind (its pixels are points too).
    pub wall: bool,
}

impl Default for SceneParams {
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
            focal_px: 600.0,
            trusses: 3,
            leaves_per_truss: 3,
            depth_noise_frac: 0.002,
            colour_noise: 8.0,
            hole_prob: 0.02,
            wall: true,
        }
    }
}

/// The known geometry of one truss, camera frame, metres.
#[derive(Debug, Clone, PartialEq)]
pub struct TrussTruth {
    /// Bottom of the peduncle (top of the rachis, above the fruits).
    pub peduncle_bottom: Point3<f64>,
    /// Top of the peduncle (the branch point).
    pub peduncle_top: Point3<f64>,
    /// Peduncle radius.
    pub peduncle_radius_m: f64,
    /// Fruit centres.
    pub fruit_centres: Vec<Point3<f64>>,
    /// Share of the peduncle's projected area seen in the image (leaves may hide it).
    pub peduncle_visible: f64,
}

impl TrussTruth {
    /// Distance from `p` to the peduncle's axis segment.
    pub fn distance_to_axis_m(&self, p: &Point3<f64>) -> f64 {
        let (a, b) = (self.peduncle_bottom, self.peduncle_top);
        let ab = b - a;
        let s = ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
        (a + ab * s - p).norm()
    }
}

/// A rendered scene: the RGB-D frame, a tomato mask and each truss's truth, nearest first.
#[derive(Debug, Clone)]
pub struct TrussScene {
    /// The frame (colour, depth in metres, intrinsics).
    pub frame: Frame,
    /// Per pixel, row-major: true where a fruit is seen.
    pub tomato_mask: Vec<bool>,
    /// The trusses, nearest the camera first.
    pub trusses: Vec<TrussTruth>,
}

#[derive(Debug, Clone, Copy)]
enum Shape {
    Sphere { c: V3, r: f64 },
    Capsule { a: V3, b: V3, r: f64 },
    Disc { c: V3, n: V3, r: f64 },
    Wall { z: f64 },
}

#[derive(Debug, Clone, Copy)]
struct Primitive {
    shape: Shape,
    rgb: [f64; 3],
    tomato: bool,
}

const FRUIT: [f64; 3] = [205.0, 35.0, 25.0];
const STEM: [f64; 3] = [85.0, 130.0, 45.0];
const LEAF: [f64; 3] = [50.0, 125.0, 40.0];
const WALL: [f64; 3] = [120.0, 105.0, 90.0];

fn uniform(rng: &mut Pcg64, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

fn gaussian(rng: &mut Pcg64) -> f64 {
    // Box–Muller: one normal deviate from two uniforms.
    let u1 = rng.random::<f64>().max(1e-12);
    let u2 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

fn capsule_distance(p: V3, a: V3, b: V3) -> f64 {
    let ab = sub(b, a);
    let s = (dot(sub(p, a), ab) / dot(ab, ab)).clamp(0.0, 1.0);
    norm(sub(add(a, scale(ab, s)), p))
}

/// One truss at distance `z` and horizontal offset `x`; pushes its primitives.
fn truss(
    rng: &mut Pcg64,
    x: f64,
    z: f64,
    leaves: usize,
    prims: &mut Vec<Primitive>,
    peduncle_slot: &mut usize,
) -> TrussTruth {
    let p = [x, uniform(rng, -0.02, 0.03), z];
    let tint = [uniform(rng, -25.0, 25.0), uniform(rng, -15.0, 15.0), uniform(rng, -10.0, 10.0)];
    let fruit_rgb = [FRUIT[0] + tint[0], FRUIT[1] + tint[1], FRUIT[2] + tint[2]];
    let count = rng.random_range(3..=6);
    let r = uniform(rng, 0.022, 0.032);
    let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
    let mut centres = Vec::with_capacity(count);
    for i in 0..count {
        // The first fruit hangs straight below `P` (its top 6 mm under it); the others
        // zig-zag down from it, consecutive centres about 2r apart: touching fruits.
        let zig = match i {
            0 => 0.0,
            _ if i % 2 == 1 => side,
            _ => -side,
        };
        let c = [
            p[0] + zig * 0.8 * r,
            p[1] + 0.006 + r + i as f64 * 1.2 * r,
            p[2] + ((i % 3) as f64 - 1.0) * 0.3 * r,
        ];
        prims.push(Primitive { shape: Shape::Sphere { c, r }, rgb: fruit_rgb, tomato: true });
        centres.push(c);
    }
    let stem_r = uniform(rng, 0.0018, 0.0025);
    // The rachis runs down behind the fruits; each fruit's pedicel leaves it at the fruit's
    // top height and ends inside the fruit.
    let rachis_end = [p[0], centres[count - 1][1] - r, p[2] + r];
    prims.push(Primitive {
        shape: Shape::Capsule { a: p, b: rachis_end, r: stem_r },
        rgb: STEM,
        tomato: false,
    });
    for c in &centres {
        let on_rachis = [p[0], c[1] - r - 0.004, p[2] + r * (c[1] - p[1]) / (rachis_end[1] - p[1]).max(1e-6)];
        prims.push(Primitive {
            shape: Shape::Capsule { a: on_rachis, b: *c, r: stem_r * 0.8 },
            rgb: STEM,
            tomato: false,
        });
    }
    let d = direction_from_yaw_pitch_deg(uniform(rng, -25.0, 25.0), uniform(rng, -20.0, 20.0));
    let length = uniform(rng, 0.06, 0.10);
    let b = add(p, scale([d.x, d.y, d.z], length));
    let ped_r = uniform(rng, 0.003, 0.004);
    *peduncle_slot = prims.len();
    prims.push(Primitive { shape: Shape::Capsule { a: p, b, r: ped_r }, rgb: STEM, tomato: false });
    let stem_x = b[0] + side * uniform(rng, 0.03, 0.05);
    // Behind the fruits and the peduncle's top, whichever is farther.
    let stem_z = b[2].max(p[2] + r) + 0.04;
    prims.push(Primitive {
        shape: Shape::Capsule { a: b, b: [stem_x, b[1], stem_z], r: ped_r },
        rgb: STEM,
        tomato: false,
    });
    prims.push(Primitive {
        shape: Shape::Capsule { a: [stem_x, b[1] - 0.2, stem_z], b: [stem_x, b[1] + 0.3, stem_z], r: 0.007 },
        rgb: STEM,
        tomato: false,
    });
    let mut placed = 0;
    let mut tries = 0;
    while placed < leaves && tries < 200 {
        tries += 1;
        let lr = uniform(rng, 0.03, 0.05);
        let c = [
            p[0] + uniform(rng, -0.12, 0.12),
            p[1] + uniform(rng, -0.12, 0.12),
            p[2] + uniform(rng, 0.0, 0.06),
        ];
        if capsule_distance(c, p, b) < lr + 0.015 {
            continue;
        }
        let n = [uniform(rng, -0.5, 0.5), uniform(rng, -0.5, 0.5), -1.0];
        let n = scale(n, 1.0 / norm(n));
        let shade = uniform(rng, -15.0, 15.0);
        let rgb = [LEAF[0] + shade, LEAF[1] + shade, LEAF[2] + shade * 0.5];
        prims.push(Primitive { shape: Shape::Disc { c, n, r: lr }, rgb, tomato: false });
        placed += 1;
    }
    TrussTruth {
        peduncle_bottom: Point3::from(p),
        peduncle_top: Point3::from(b),
        peduncle_radius_m: ped_r,
        fruit_centres: centres.into_iter().map(Point3::from).collect(),
        peduncle_visible: 0.0,
    }
}

/// Nearest hit of the unit ray `d` from the origin: `(t, unit normal)`.
fn intersect(shape: &Shape, d: V3) -> Option<(f64, V3)> {
    match *shape {
        Shape::Sphere { c, r } => {
            let b = dot(d, c);
            let h = b * b - dot(c, c) + r * r;
            if h < 0.0 {
                return None;
            }
            let t = b - h.sqrt();
            (t > 0.0).then(|| (t, scale(sub(scale(d, t), c), 1.0 / r)))
        }
        Shape::Capsule { a, b, r } => capsule(a, b, r, d),
        Shape::Disc { c, n, r } => {
            let den = dot(d, n);
            if den.abs() < 1e-9 {
                return None;
            }
            let t = dot(c, n) / den;
            let p = scale(d, t);
            (t > 0.0 && norm(sub(p, c)) <= r).then_some((t, n))
        }
        Shape::Wall { z } => (d[2] > 0.0).then(|| (z / d[2], [0.0, 0.0, -1.0])),
    }
}

/// Ray (origin 0, unit `d`) against a capsule: cylinder body, then the end caps.
fn capsule(a: V3, b: V3, r: f64, d: V3) -> Option<(f64, V3)> {
    let ba = sub(b, a);
    let oa = scale(a, -1.0);
    let (baba, bard, baoa) = (dot(ba, ba), dot(ba, d), dot(ba, oa));
    let (rdoa, oaoa) = (dot(d, oa), dot(oa, oa));
    let qa = baba - bard * bard;
    let qb = baba * rdoa - baoa * bard;
    let qc = baba * oaoa - baoa * baoa - r * r * baba;
    let h = qb * qb - qa * qc;
    if h < 0.0 {
        return None;
    }
    let t = (-qb - h.sqrt()) / qa;
    let y = baoa + t * bard;
    if y > 0.0 && y < baba && t > 0.0 {
        let p = scale(d, t);
        let axis = add(a, scale(ba, y / baba));
        return Some((t, scale(sub(p, axis), 1.0 / r)));
    }
    let cap = if y <= 0.0 { a } else { b };
    let bb = dot(d, cap);
    let hh = bb * bb - dot(cap, cap) + r * r;
    if hh < 0.0 {
        return None;
    }
    let t = bb - hh.sqrt();
    (t > 0.0).then(|| (t, scale(sub(scale(d, t), cap), 1.0 / r)))
}

/// The pixel box `[u0, v0, u1, v1]` a primitive can cover (the whole image for the wall).
fn pixel_box(shape: &Shape, cam: &CameraIntrinsics, w: u32, h: u32) -> [i64; 4] {
    let (c, r) = match *shape {
        Shape::Sphere { c, r } | Shape::Disc { c, r, .. } => (c, r),
        Shape::Capsule { a, b, r } => (scale(add(a, b), 0.5), norm(sub(b, a)) * 0.5 + r),
        Shape::Wall { .. } => return [0, 0, i64::from(w) - 1, i64::from(h) - 1],
    };
    let z_near = (c[2] - r).max(0.05);
    let mut b = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
    for z in [z_near, c[2] + r] {
        for (x, y) in [(c[0] - r, c[1] - r), (c[0] + r, c[1] + r)] {
            let (u, v) = (cam.fx * x / z + cam.cx, cam.fy * y / z + cam.cy);
            b = [b[0].min(u), b[1].min(v), b[2].max(u), b[3].max(v)];
        }
    }
    [
        (b[0].floor() as i64 - 1).max(0),
        (b[1].floor() as i64 - 1).max(0),
        (b[2].ceil() as i64 + 1).min(i64::from(w) - 1),
        (b[3].ceil() as i64 + 1).min(i64::from(h) - 1),
    ]
}

/// Renders a seeded scene (module doc).
pub fn render_trusses(params: &SceneParams, seed: u64) -> TrussScene {
    let mut rng = Pcg64::seed_from_u64(seed);
    let (w, h) = (params.width, params.height);
    let camera = CameraIntrinsics {
        fx: params.focal_px,
        fy: params.focal_px,
        cx: f64::from(w) / 2.0,
        cy: f64::from(h) / 2.0,
        depth_scale: 0.001,
    };
    let mut prims = Vec::new();
    let n = params.trusses.clamp(1, 3);
    let mut trusses = Vec::with_capacity(n);
    let mut peduncles = Vec::with_capacity(n);
    for k in 0..n {
        let z = [0.45, 0.65, 0.85][k] + uniform(&mut rng, -0.05, 0.05);
        // Spread across the view: −14°, +14°, 0° for the nearest, middle and farthest.
        let angle = [-0.25, 0.25, 0.0][k] * if n == 1 { 0.0 } else { 1.0 } + uniform(&mut rng, -0.03, 0.03);
        let mut slot = 0;
        trusses.push(truss(&mut rng, z * f64::tan(angle), z, params.leaves_per_truss, &mut prims, &mut slot));
        peduncles.push(slot);
    }
    if params.wall {
        prims.push(Primitive {
            shape: Shape::Wall { z: uniform(&mut rng, 1.4, 1.8) },
            rgb: WALL,
            tomato: false,
        });
    }
    let len = (w * h) as usize;
    let mut best_t = vec![f64::INFINITY; len];
    let mut hit: Vec<Option<(usize, V3)>> = vec![None; len];
    let mut rays = vec![[0.0; 3]; len];
    for (i, ray) in rays.iter_mut().enumerate() {
        let (u, v) = ((i % w as usize) as f64 + 0.5, (i / w as usize) as f64 + 0.5);
        let d = [(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0];
        *ray = scale(d, 1.0 / norm(d));
    }
    for (k, prim) in prims.iter().enumerate() {
        let [u0, v0, u1, v1] = pixel_box(&prim.shape, &camera, w, h);
        for v in v0..=v1 {
            for u in u0..=u1 {
                let i = v as usize * w as usize + u as usize;
                if let Some((t, normal)) = intersect(&prim.shape, rays[i])
                    && t < best_t[i]
                {
                    best_t[i] = t;
                    hit[i] = Some((k, normal));
                }
            }
        }
    }
    let mut rgb = RgbImage::new(w, h);
    let mut depth = vec![0.0f32; len];
    let mut tomato_mask = vec![false; len];
    for i in 0..len {
        let Some((k, normal)) = hit[i] else { continue };
        let prim = &prims[k];
        let shade = 0.55 + 0.45 * dot(normal, rays[i]).abs();
        let px = rgb.get_pixel_mut((i % w as usize) as u32, (i / w as usize) as u32);
        for c in 0..3 {
            px.0[c] =
                (prim.rgb[c] * shade + params.colour_noise * gaussian(&mut rng)).clamp(0.0, 255.0) as u8;
        }
        tomato_mask[i] = prim.tomato;
        if rng.random::<f64>() >= params.hole_prob {
            let z = best_t[i] * rays[i][2];
            depth[i] = (z * (1.0 + params.depth_noise_frac * gaussian(&mut rng))) as f32;
        }
    }
    for (t, &slot) in trusses.iter_mut().zip(&peduncles) {
        let seen = hit.iter().filter(|h| h.is_some_and(|(k, _)| k == slot)).count() as f64;
        let (a, b) = (t.peduncle_bottom, t.peduncle_top);
        let z = 0.5 * (a.z + b.z);
        let along_image = ((b - a).xy().norm() / z) * params.focal_px;
        let across = 2.0 * t.peduncle_radius_m / z * params.focal_px;
        t.peduncle_visible = (seen / (along_image * across).max(1.0)).min(1.0);
    }
    let depth = DepthImage::from_metres(w as usize, h as usize, depth).expect("depth holds w × h values");
    let frame = Frame::rgbd(rgb, depth, camera).expect("a consistent scene");
    TrussScene { frame, tomato_mask, trusses }
}

/// Labelled colour samples of a scene (every `stride`-th pixel) for training the SVM.
pub fn colour_samples(scene: &TrussScene, stride: usize) -> Vec<super::ColorSample> {
    scene
        .frame
        .rgb()
        .pixels()
        .zip(&scene.tomato_mask)
        .step_by(stride.max(1))
        .map(|(p, &tomato)| super::ColorSample { rgb: p.0, tomato })
        .collect()
}

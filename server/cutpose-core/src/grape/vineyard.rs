//! Rendered vineyard scenes with known stems, for the grape pipeline's known-answer tests
//! and its accuracy example (`examples/grape_accuracy.rs`).
//!
//! A 640×480 pinhole camera (fx = fy = 600, [`super::synthetic::scene_camera`]) looks at
//! grape clusters hanging by thin stems (2–4 mm) from a cane at 0.45–0.55 m. A cluster is a
//! cone of spherical berries (radius 6–8 mm) around a vertical axis below its stem's lower
//! end (the attachment point); the stem runs from there up to the cane, slightly tilted.
//! Each pixel is ray-cast (pixel centres at integer coordinates, as the depth deprojection)
//! against berries, stems, the cane, leaves and a black background plane at 1.5 m; colours
//! are the planted segmenter's ([`super::synthetic::PALETTE`]), leaves a dark green it reads
//! as background. Depth: Gaussian noise of 1 % of depth and 4.5 % holes.
//!
//! Kinds ([`VineSceneKind`]) reproduce the failure modes of issue 19: a leaf in front of the
//! stem with a distractor in the ROI (a neighbour's stem 7–11 cm behind the stem, or a stem-coloured
//! patch on the cane), a wide-shouldered cluster whose topmost berry is 30–40 px to the side
//! of the stem, and two clusters whose stems are 45–60 mm apart.
//!
//! Ground truth: each cluster's stem axis (a segment, camera frame) and radius, and its
//! detection box (the extent of its visible berry pixels, x2/y2 one past the last pixel).

use image::{Rgb, RgbImage};
use nalgebra::{Point3, Vector3};
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64;

use super::synthetic::{PALETTE, scene_camera};
use crate::boxes::{BBox, Detection};
use crate::camera::CameraIntrinsics;
use crate::depth::DepthImage;
use crate::frame::Frame;

/// Image width, pixels.
pub const WIDTH: u32 = 640;
/// Image height, pixels.
pub const HEIGHT: u32 = 480;
/// Leaf colour: dark green, nearest to the planted segmenter's background.
pub const LEAF_RGB: [u8; 3] = [30, 90, 30];
const BACKGROUND_Z_M: f64 = 1.5;

/// What a scene shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VineSceneKind {
    /// One cluster, its stem in view.
    Visible,
    /// One cluster whose shoulder rises above its top; the topmost berry 30–40 px to the
    /// side of the stem.
    WideShoulder,
    /// A leaf in front of the cluster's stem; in the ROI a neighbour's stem 7–11 cm behind
    /// (even seeds) or a stem-coloured patch on the cane (odd seeds).
    LeafHidesStem,
    /// Two clusters side by side, stems 45–60 mm apart; on odd seeds a leaf hides the first
    /// one's stem.
    CloseStems,
}

impl VineSceneKind {
    /// Every kind.
    pub const ALL: [VineSceneKind; 4] =
        [Self::Visible, Self::WideShoulder, Self::LeafHidesStem, Self::CloseStems];

    /// A short name (tables, messages).
    pub fn name(&self) -> &'static str {
        match self {
            Self::Visible => "visible",
            Self::WideShoulder => "wide-shoulder",
            Self::LeafHidesStem => "leaf-hides-stem",
            Self::CloseStems => "close-stems",
        }
    }
}

/// The truth about one cluster of a scene.
#[derive(Debug, Clone, PartialEq)]
pub struct VineCluster {
    /// Lower end of the stem axis (the cluster's attachment point), camera frame, metres.
    pub stem_bottom: Point3<f64>,
    /// Upper end of the stem axis (at the cane), camera frame, metres.
    pub stem_top: Point3<f64>,
    /// Stem radius, metres.
    pub stem_radius_m: f64,
    /// Whether a leaf hides the stem from the camera.
    pub stem_hidden: bool,
    /// Whether the scene's target list includes this cluster (a neighbour far behind,
    /// mostly hidden, is left out, as a detector would miss it).
    pub detected: bool,
    /// The detection box: the visible berry pixels' extent.
    pub bbox: BBox,
}

impl VineCluster {
    /// Distance from `p` to the stem's axis segment, metres.
    pub fn stem_axis_distance_m(&self, p: &Point3<f64>) -> f64 {
        let ab = self.stem_top - self.stem_bottom;
        let s = ((p - self.stem_bottom).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
        (self.stem_bottom + ab * s - p).norm()
    }

    /// Whether `p` lies on the stem: within its radius + 3 mm of its axis (issue 19).
    pub fn on_stem(&self, p: &Point3<f64>) -> bool {
        self.stem_axis_distance_m(p) <= self.stem_radius_m + 0.003
    }
}

/// A rendered scene and its truth.
#[derive(Debug, Clone)]
pub struct VineScene {
    /// The RGB-D frame.
    pub frame: Frame,
    /// Every cluster rendered, detected or not.
    pub clusters: Vec<VineCluster>,
}

impl VineScene {
    /// The detections of the detected clusters, in order, and their cluster indices.
    pub fn detections(&self) -> (Vec<Detection>, Vec<usize>) {
        let idx: Vec<usize> = (0..self.clusters.len()).filter(|&i| self.clusters[i].detected).collect();
        let dets = idx
            .iter()
            .enumerate()
            .map(|(k, &i)| Detection { bbox: self.clusters[i].bbox, score: 0.9, class_id: 0, index: k })
            .collect();
        (dets, idx)
    }

    /// Renders a scene of `kind` from `seed`.
    pub fn render(kind: VineSceneKind, seed: u64) -> Self {
        let mut rng = Pcg64::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15);
        let camera = scene_camera();
        let mut world = World::default();
        let z = uniform(&mut rng, 0.45, 0.55);
        let cane_y = camera.deproject(0.0, uniform(&mut rng, 100.0, 125.0), z).y;
        let cane_r = uniform(&mut rng, 0.005, 0.008);
        let cane_z = z + uniform(&mut rng, 0.0, 0.02);
        world.capsules.push(Capsule {
            a: Vector3::new(-0.5, cane_y, cane_z),
            b: Vector3::new(0.5, cane_y + uniform(&mut rng, -0.01, 0.01), cane_z),
            r: cane_r,
            rgb: PALETTE[3].1,
            id: Id::Other,
        });
        let mut plans: Vec<Plan> = Vec::new();
        let x0 = uniform(&mut rng, -0.02, 0.02);
        match kind {
            VineSceneKind::Visible => plans.push(Plan::new(&mut rng, x0, z, cane_y)),
            VineSceneKind::WideShoulder => {
                let mut p = Plan::new(&mut rng, x0, z, cane_y);
                let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
                p.shoulder = Some(side * uniform(&mut rng, 30.0, 40.0) * z / camera.fx);
                plans.push(p);
            }
            VineSceneKind::LeafHidesStem => {
                let mut p = Plan::new(&mut rng, x0, z, cane_y);
                p.leaf = true;
                plans.push(p);
                if seed.is_multiple_of(2) {
                    // A neighbour far behind: its stem shows in the ROI, up and to the side.
                    let zb = z + uniform(&mut rng, 0.07, 0.11);
                    let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
                    let off_px = uniform(&mut rng, 25.0, 45.0);
                    let mut q = Plan::new(&mut rng, x0 + side * off_px * zb / camera.fx, zb, cane_y);
                    q.stem_len = (q.stem_len * 0.6).max(0.02);
                    q.detected = false;
                    plans.push(q);
                } else {
                    // A mislabelled patch: stem colour on the cane, up and to the side.
                    let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
                    let off = side * uniform(&mut rng, 25.0, 45.0) * z / camera.fx;
                    let c = Vector3::new(x0 + off, cane_y + cane_r * 0.3, cane_z - cane_r - 0.001);
                    world.capsules.push(Capsule {
                        a: c - Vector3::new(0.004, 0.0, 0.0),
                        b: c + Vector3::new(0.004, 0.0, 0.0),
                        r: 0.003,
                        rgb: PALETTE[2].1,
                        id: Id::Other,
                    });
                }
            }
            VineSceneKind::CloseStems => {
                let gap = uniform(&mut rng, 0.045, 0.060);
                let mut a = Plan::new(&mut rng, x0 - gap / 2.0, z, cane_y);
                a.leaf = !seed.is_multiple_of(2);
                plans.push(a);
                let zb = z + uniform(&mut rng, -0.02, 0.02);
                plans.push(Plan::new(&mut rng, x0 + gap / 2.0, zb, cane_y));
            }
        }
        let mut truths = Vec::new();
        for (i, p) in plans.iter().enumerate() {
            truths.push(p.build(&mut rng, &mut world, i));
        }
        let raster = world.raster(&camera);
        let mut clusters = Vec::new();
        for (i, (bottom, top, r, hidden, detected)) in truths.into_iter().enumerate() {
            let bbox = raster.berry_box(i).unwrap_or(BBox { x1: 0.0, y1: 0.0, x2: 0.0, y2: 0.0 });
            clusters.push(VineCluster {
                stem_bottom: bottom,
                stem_top: top,
                stem_radius_m: r,
                stem_hidden: hidden,
                detected: detected && bbox.area() > 0.0,
                bbox,
            });
        }
        let frame = raster.frame(&camera, &mut rng);
        Self { frame, clusters }
    }
}

fn uniform(rng: &mut Pcg64, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

/// One cluster to build.
struct Plan {
    x: f64,
    z: f64,
    cane_y: f64,
    stem_len: f64,
    width: f64,
    height: f64,
    berry_r: f64,
    shoulder: Option<f64>,
    leaf: bool,
    detected: bool,
}

impl Plan {
    fn new(rng: &mut Pcg64, x: f64, z: f64, cane_y: f64) -> Self {
        Self {
            x,
            z,
            cane_y,
            stem_len: uniform(rng, 0.035, 0.055),
            width: uniform(rng, 0.070, 0.090),
            height: uniform(rng, 0.110, 0.140),
            berry_r: uniform(rng, 0.006, 0.008),
            shoulder: None,
            leaf: false,
            detected: true,
        }
    }

    /// Adds the cluster's primitives; returns its stem (bottom, top, radius), whether it is
    /// hidden and whether it is detected.
    fn build(
        &self,
        rng: &mut Pcg64,
        world: &mut World,
        index: usize,
    ) -> (Point3<f64>, Point3<f64>, f64, bool, bool) {
        let top = Vector3::new(
            self.x + uniform(rng, -0.006, 0.006),
            self.cane_y,
            self.z + uniform(rng, -0.01, 0.01),
        );
        let bottom = Vector3::new(self.x, self.cane_y + self.stem_len, self.z);
        let stem_r = uniform(rng, 0.001, 0.002);
        world.capsules.push(Capsule { a: bottom, b: top, r: stem_r, rgb: PALETTE[2].1, id: Id::Other });
        // The body: rings of berries around the vertical axis below the attachment point,
        // widest near the top, tapering to one berry at the bottom.
        let rb = self.berry_r;
        let mut y = bottom.y + rb * 0.9;
        let end = bottom.y + self.height - rb;
        while y <= end {
            let t = (y - bottom.y) / self.height;
            let profile = if t < 0.15 { 0.55 + 3.0 * t } else { 1.0 - 0.8 * (t - 0.15) / 0.85 };
            let ring = ((self.width / 2.0 - rb) * profile).max(0.0);
            let n = ((std::f64::consts::TAU * ring / (1.7 * rb)).round() as usize).max(1);
            let phase = uniform(rng, 0.0, std::f64::consts::TAU);
            for k in 0..n {
                let a = phase + std::f64::consts::TAU * k as f64 / n as f64;
                let c = Vector3::new(
                    bottom.x + ring * a.cos() + uniform(rng, -0.1, 0.1) * rb,
                    y + uniform(rng, -0.15, 0.15) * rb,
                    bottom.z + ring * a.sin(),
                );
                world.berries.push(Sphere { c, r: rb * uniform(rng, 0.9, 1.1), cluster: index });
            }
            y += 1.6 * rb;
        }
        if let Some(dx) = self.shoulder {
            // A shoulder: a lobe of berries beside the stem whose top berry rises about one
            // berry above the attachment point, joined to the body's top ring.
            let cx = bottom.x + dx;
            let lobe = [(0.0, -1.6), (-0.9, -0.3), (0.9, -0.3), (0.0, 0.9), (-0.5, 2.0), (0.5, 2.0)];
            for (ox, oy) in lobe {
                let c = Vector3::new(cx + ox * rb, bottom.y + oy * rb, bottom.z - 0.5 * self.width / 2.0);
                world.berries.push(Sphere { c, r: rb, cluster: index });
            }
        }
        if self.leaf {
            // In front of the stem, covering it from below the attachment point to the cane.
            let mid = (top + bottom) / 2.0;
            let half_h = (bottom.y - top.y) / 2.0 + 0.012;
            let z_leaf = self.z - uniform(rng, 0.06, 0.10);
            let scale = z_leaf / self.z;
            world.leaves.push(Leaf {
                c: Vector3::new(mid.x * scale, mid.y * scale + 0.004, z_leaf),
                a: uniform(rng, 0.018, 0.028) * scale,
                b: half_h * scale,
            });
        }
        (Point3::from(bottom), Point3::from(top), stem_r, self.leaf, self.detected)
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Id {
    Background,
    Berry(usize),
    Other,
}

struct Sphere {
    c: Vector3<f64>,
    r: f64,
    cluster: usize,
}

struct Capsule {
    a: Vector3<f64>,
    b: Vector3<f64>,
    r: f64,
    rgb: [u8; 3],
    id: Id,
}

/// A flat elliptic leaf facing the camera.
struct Leaf {
    c: Vector3<f64>,
    a: f64,
    b: f64,
}

#[derive(Default)]
struct World {
    berries: Vec<Sphere>,
    capsules: Vec<Capsule>,
    leaves: Vec<Leaf>,
}

struct Raster {
    rgb: RgbImage,
    z: Vec<f64>,
    id: Vec<Id>,
}

/// The pixel rectangle `[u0, u1) × [v0, v1)` covering the projection of a box of camera
/// points, with a margin, clipped to the image.
fn pixel_bounds(camera: &CameraIntrinsics, lo: Vector3<f64>, hi: Vector3<f64>) -> [u32; 4] {
    let z = lo.z.max(0.05);
    let us = [lo.x, hi.x].map(|x| camera.cx + camera.fx * x / z);
    let us2 = [lo.x, hi.x].map(|x| camera.cx + camera.fx * x / hi.z.max(0.05));
    let vs = [lo.y, hi.y].map(|y| camera.cy + camera.fy * y / z);
    let vs2 = [lo.y, hi.y].map(|y| camera.cy + camera.fy * y / hi.z.max(0.05));
    let umin = us.iter().chain(&us2).copied().fold(f64::MAX, f64::min) - 2.0;
    let umax = us.iter().chain(&us2).copied().fold(f64::MIN, f64::max) + 3.0;
    let vmin = vs.iter().chain(&vs2).copied().fold(f64::MAX, f64::min) - 2.0;
    let vmax = vs.iter().chain(&vs2).copied().fold(f64::MIN, f64::max) + 3.0;
    let clip = |x: f64, n: u32| x.clamp(0.0, f64::from(n)) as u32;
    [clip(umin, WIDTH), clip(vmin, HEIGHT), clip(umax, WIDTH), clip(vmax, HEIGHT)]
}

impl World {
    fn raster(&self, camera: &CameraIntrinsics) -> Raster {
        let n = (WIDTH * HEIGHT) as usize;
        let mut r = Raster {
            rgb: RgbImage::from_pixel(WIDTH, HEIGHT, Rgb(PALETTE[0].1)),
            z: vec![BACKGROUND_Z_M; n],
            id: vec![Id::Background; n],
        };
        let ray = |u: u32, v: u32| {
            Vector3::new((f64::from(u) - camera.cx) / camera.fx, (f64::from(v) - camera.cy) / camera.fy, 1.0)
        };
        for s in &self.berries {
            let rv = Vector3::repeat(s.r);
            let [u0, v0, u1, v1] = pixel_bounds(camera, s.c - rv, s.c + rv);
            for v in v0..v1 {
                for u in u0..u1 {
                    let d = ray(u, v);
                    let (dd, dc) = (d.norm_squared(), d.dot(&s.c));
                    let disc = dc * dc - dd * (s.c.norm_squared() - s.r * s.r);
                    if disc >= 0.0 {
                        r.put(u, v, (dc - disc.sqrt()) / dd, PALETTE[1].1, Id::Berry(s.cluster));
                    }
                }
            }
        }
        for c in &self.capsules {
            let rv = Vector3::repeat(c.r);
            let [u0, v0, u1, v1] = pixel_bounds(camera, c.a.inf(&c.b) - rv, c.a.sup(&c.b) + rv);
            for v in v0..v1 {
                for u in u0..u1 {
                    if let Some(z) = ray_capsule(&ray(u, v), c) {
                        r.put(u, v, z, c.rgb, c.id);
                    }
                }
            }
        }
        for l in &self.leaves {
            let e = Vector3::new(l.a, l.b, 0.0);
            let [u0, v0, u1, v1] = pixel_bounds(camera, l.c - e, l.c + e);
            for v in v0..v1 {
                for u in u0..u1 {
                    let p = ray(u, v) * l.c.z;
                    if ((p.x - l.c.x) / l.a).powi(2) + ((p.y - l.c.y) / l.b).powi(2) <= 1.0 {
                        r.put(u, v, l.c.z, LEAF_RGB, Id::Other);
                    }
                }
            }
        }
        r
    }
}

/// The depth where the ray `t·d` (d.z = 1) first meets a thin capsule, approximately: the
/// closest approach to the axis, moved forward by the half-chord.
fn ray_capsule(d: &Vector3<f64>, c: &Capsule) -> Option<f64> {
    let ab = c.b - c.a;
    // Closest points between the line t·d and the segment a + s·ab.
    let (a11, a12, a22) = (d.norm_squared(), d.dot(&ab), ab.norm_squared());
    let (b1, b2) = (d.dot(&c.a), ab.dot(&c.a));
    let det = a11 * a22 - a12 * a12;
    let s = if det.abs() < 1e-15 { 0.0 } else { ((a12 * b1 - a11 * b2) / det).clamp(0.0, 1.0) };
    let q = c.a + ab * s;
    let t = d.dot(&q) / a11;
    let dist = (d * t - q).norm();
    (dist <= c.r && t > 0.0).then(|| t - (c.r * c.r - dist * dist).sqrt() / a11.sqrt())
}

impl Raster {
    fn put(&mut self, u: u32, v: u32, z: f64, rgb: [u8; 3], id: Id) {
        let i = (v * WIDTH + u) as usize;
        if z > 0.0 && z < self.z[i] {
            self.z[i] = z;
            self.id[i] = id;
            self.rgb.put_pixel(u, v, Rgb(rgb));
        }
    }

    fn berry_box(&self, cluster: usize) -> Option<BBox> {
        let mut b: Option<[u32; 4]> = None;
        for (i, id) in self.id.iter().enumerate() {
            if *id == Id::Berry(cluster) {
                let (u, v) = (i as u32 % WIDTH, i as u32 / WIDTH);
                let e = b.get_or_insert([u, v, u, v]);
                *e = [e[0].min(u), e[1].min(v), e[2].max(u), e[3].max(v)];
            }
        }
        b.map(|[u0, v0, u1, v1]| BBox {
            x1: u0 as f32,
            y1: v0 as f32,
            x2: (u1 + 1) as f32,
            y2: (v1 + 1) as f32,
        })
    }

    /// The frame: depth with 1 % Gaussian noise and 4.5 % holes.
    fn frame(self, camera: &CameraIntrinsics, rng: &mut Pcg64) -> Frame {
        let depth: Vec<f32> = self
            .z
            .iter()
            .map(|&z| {
                if rng.random::<f64>() < 0.045 {
                    return 0.0;
                }
                let n: f64 = StandardNormal.sample(rng);
                (z * (1.0 + 0.01 * n)) as f32
            })
            .collect();
        let depth = DepthImage::from_metres(WIDTH as usize, HEIGHT as usize, depth);
        Frame::new(self.rgb, depth, Some(*camera)).expect("a consistent scene")
    }
}

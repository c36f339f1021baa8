//! The planted colour segmenter as a fake [`Engine`], and synthetic grape scenes.
//!
//! The demo repository's planted model (`models/planted/grape-stem-semantic.onnx`) is a
//! nearest-colour classifier: a 1×1 convolution `logit_c = x·p_c − |p_c|²/2` with `p_c` the
//! class colour in the normalised input space, then a 4×4 average pool, so a frame painted
//! in [`PALETTE`] segments as painted. [`ColourSegmenter`] computes the same in Rust, same
//! shapes (`[B,3,H,W]` → `logits` `[B,C,H/4,W/4]`), so tests and the benchmark run without
//! ONNX Runtime. [`Scene`] paints rectangles of those colours with a consistent depth.

use image::{Rgb, RgbImage};
use ndarray::{ArrayD, IxDyn};

use crate::boxes::{BBox, Detection, NmsParams};
use crate::camera::CameraIntrinsics;
use crate::depth::DepthImage;
use crate::engine::{Engine, EngineError, NamedTensors, Tensor};
use crate::formats::{ModelFormat, ModelRole, ModelSpec, Preprocessing};
use crate::frame::Frame;

/// The planted model's classes and colours (RGB), in output order.
pub const PALETTE: [(&str, [u8; 3]); 4] =
    [("background", [0, 0, 0]), ("grape", [128, 0, 128]), ("stem", [0, 255, 0]), ("branch", [160, 82, 45])];

/// The planted model's average-pool size (output = input / 4).
pub const POOL: usize = 4;

/// The spec of the planted segmenter: 128×128 input, classes of [`PALETTE`].
pub fn planted_spec(name: &str, max_batch: usize) -> ModelSpec {
    ModelSpec {
        name: name.to_string(),
        role: ModelRole::SemanticSegmenter,
        format: ModelFormat::Semantic,
        input_h: 128,
        input_w: 128,
        class_names: PALETTE.iter().map(|(n, _)| n.to_string()).collect(),
        keypoint_names: Vec::new(),
        nms: NmsParams::default(),
        keypoint_threshold: 0.0,
        simcc_split_ratio: 2.0,
        max_batch,
        letterbox: crate::formats::Letterbox::Fixed,
        keypoint_roles: None,
        flip_test: false,
    }
}

/// A fake engine computing the planted segmenter (module doc). It counts its runs.
#[derive(Debug, Default)]
pub struct ColourSegmenter {
    runs: std::sync::atomic::AtomicUsize,
}

impl ColourSegmenter {
    /// A new segmenter.
    pub fn new() -> Self {
        Self::default()
    }

    /// How many times [`Engine::run`] was called.
    pub fn runs(&self) -> usize {
        self.runs.load(std::sync::atomic::Ordering::Relaxed)
    }
}

impl Engine for ColourSegmenter {
    fn run(&self, model: &str, inputs: NamedTensors) -> Result<NamedTensors, EngineError> {
        self.runs.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let bad = |reason: String| EngineError::BadInput { model: model.to_string(), reason };
        let x = match inputs.as_slice() {
            [(name, Tensor::F32(x))] if name == "input" => x,
            _ => return Err(bad("expected one float32 input named 'input'".into())),
        };
        let &[b, c, h, w] = x.shape() else {
            return Err(bad(format!("expected [B,3,H,W], got {:?}", x.shape())));
        };
        if c != 3 || h < POOL || w < POOL {
            return Err(bad(format!("expected [B,3,H,W] with H, W ≥ {POOL}, got {:?}", x.shape())));
        }
        let (mean, std) = Preprocessing::ImagenetRgb.mean_std();
        let protos: Vec<[f32; 3]> = PALETTE
            .iter()
            .map(|(_, rgb)| std::array::from_fn(|ch| (f32::from(rgb[ch]) - mean[ch]) / std[ch]))
            .collect();
        let bias: Vec<f32> = protos.iter().map(|p| -0.5 * p.iter().map(|v| v * v).sum::<f32>()).collect();
        let nc = protos.len();
        let (oh, ow) = (h / POOL, w / POOL);
        let mut out = vec![0f32; b * nc * oh * ow];
        let data: Vec<f32> = x.iter().copied().collect();
        let plane = h * w;
        for bi in 0..b {
            let img = &data[bi * 3 * plane..(bi + 1) * 3 * plane];
            for oy in 0..oh {
                for ox in 0..ow {
                    // The pool of a linear map is the map of the pooled input.
                    let mut mean_x = [0f32; 3];
                    for dy in 0..POOL {
                        for dx in 0..POOL {
                            let i = (oy * POOL + dy) * w + ox * POOL + dx;
                            for (ch, m) in mean_x.iter_mut().enumerate() {
                                *m += img[ch * plane + i];
                            }
                        }
                    }
                    let area = (POOL * POOL) as f32;
                    for (k, (p, b0)) in protos.iter().zip(&bias).enumerate() {
                        let logit: f32 = (0..3).map(|ch| mean_x[ch] / area * p[ch]).sum::<f32>() + b0;
                        out[((bi * nc + k) * oh + oy) * ow + ox] = logit;
                    }
                }
            }
        }
        let logits = ArrayD::from_shape_vec(IxDyn(&[b, nc, oh, ow]), out).map_err(|e| bad(e.to_string()))?;
        Ok(vec![("logits".to_string(), Tensor::F32(logits))])
    }
}

/// The camera of the synthetic scenes: 640×480, fx = fy = 600, principal point at the centre.
pub fn scene_camera() -> CameraIntrinsics {
    CameraIntrinsics { fx: 600.0, fy: 600.0, cx: 320.0, cy: 240.0, depth_scale: 0.001 }
}

/// A synthetic RGB-D frame under construction: black background at a far depth, rectangles
/// painted in class colours at given depths.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The colour image.
    pub rgb: RgbImage,
    /// Depth, row-major metres (0 = invalid).
    pub depth_m: Vec<f32>,
    /// The intrinsics.
    pub camera: CameraIntrinsics,
}

impl Scene {
    /// A `width × height` scene of black background at `background_m` (0 = no depth).
    pub fn new(width: u32, height: u32, background_m: f32, camera: CameraIntrinsics) -> Self {
        Self {
            rgb: RgbImage::new(width, height),
            depth_m: vec![background_m; (width * height) as usize],
            camera,
        }
    }

    /// Paints columns `u0..u1`, rows `v0..v1` (clipped) with `colour` at depth `z_m`.
    pub fn paint(&mut self, u0: u32, v0: u32, u1: u32, v1: u32, colour: [u8; 3], z_m: f32) -> &mut Self {
        let (w, h) = self.rgb.dimensions();
        for v in v0.min(h)..v1.min(h) {
            for u in u0.min(w)..u1.min(w) {
                self.rgb.put_pixel(u, v, Rgb(colour));
                self.depth_m[(v * w + u) as usize] = z_m;
            }
        }
        self
    }

    /// Knocks out every `every`-th depth pixel (salt-and-pepper holes), from `offset`.
    pub fn holes(&mut self, every: usize, offset: usize) -> &mut Self {
        for d in self.depth_m.iter_mut().skip(offset).step_by(every.max(1)) {
            *d = 0.0;
        }
        self
    }

    /// The frame (timestamp left unset).
    pub fn frame(&self) -> Frame {
        let (w, h) = self.rgb.dimensions();
        // Sized by construction; no depth only if `depth_m` was resized by hand.
        let depth = DepthImage::from_metres(w as usize, h as usize, self.depth_m.clone());
        Frame::new(self.rgb.clone(), depth, Some(self.camera)).expect("a consistent scene")
    }
}

/// Which parts a [`standard_scene`] paints.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SceneKind {
    /// Cluster, stem and branch: the segmented method applies.
    StemAndBranch,
    /// Cluster and branch, the stem hidden: grape & branch.
    BranchOnly,
    /// The cluster alone: grape-only.
    ClusterOnly,
}

/// Geometry of the standard scene (pixels, metres), for analytic expectations.
pub mod layout {
    /// Cluster columns and rows (half-open) and its front-face depth.
    pub const CLUSTER_PX: [u32; 4] = [272, 250, 368, 394];
    /// Cluster depth, metres.
    pub const CLUSTER_Z_M: f32 = 0.50;
    /// Stem columns and rows (half-open), above the cluster.
    pub const STEM_PX: [u32; 4] = [314, 200, 326, 250];
    /// Stem depth, metres.
    pub const STEM_Z_M: f32 = 0.52;
    /// Branch columns and rows (half-open), above the stem.
    pub const BRANCH_PX: [u32; 4] = [230, 180, 410, 200];
    /// Branch depth, metres.
    pub const BRANCH_Z_M: f32 = 0.54;
    /// Background depth, metres.
    pub const BACKGROUND_Z_M: f32 = 1.5;
}

/// A 640×480 scene at about 0.5 m (fx = 600): a grape cluster 80 × 120 mm, optionally its
/// stem (10 mm wide, 2 cm behind the cluster's front) and the branch above, with sparse
/// depth holes; and the cluster's detection.
pub fn standard_scene(kind: SceneKind) -> (Frame, Detection) {
    use layout::*;
    let mut s = Scene::new(640, 480, BACKGROUND_Z_M, scene_camera());
    let [c0, c1, c2, c3] = CLUSTER_PX;
    s.paint(c0, c1, c2, c3, PALETTE[1].1, CLUSTER_Z_M);
    if kind != SceneKind::ClusterOnly {
        let [b0, b1, b2, b3] = BRANCH_PX;
        s.paint(b0, b1, b2, b3, PALETTE[3].1, BRANCH_Z_M);
    }
    if kind == SceneKind::StemAndBranch {
        let [s0, s1, s2, s3] = STEM_PX;
        s.paint(s0, s1, s2, s3, PALETTE[2].1, STEM_Z_M);
    }
    s.holes(37, 5);
    let det = Detection {
        bbox: BBox { x1: c0 as f32, y1: c1 as f32, x2: c2 as f32, y2: c3 as f32 },
        score: 0.9,
        class_id: 0,
        index: 0,
    };
    (s.frame(), det)
}

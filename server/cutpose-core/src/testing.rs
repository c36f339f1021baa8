//! Fakes for testing pipelines without ONNX Runtime.

use std::collections::HashMap;
use std::sync::Mutex;

use crate::engine::{Engine, EngineError, NamedTensors};

type Handler = Box<dyn Fn(&NamedTensors) -> Result<NamedTensors, EngineError> + Send + Sync>;

/// An [`Engine`] whose models are closures; it records the batch size of every call.
#[derive(Default)]
pub struct FakeEngine {
    models: HashMap<String, Handler>,
    calls: Mutex<Vec<(String, usize)>>,
}

impl FakeEngine {
    /// An engine with no models.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a model computed by `f`.
    pub fn with_model(
        mut self,
        name: &str,
        f: impl Fn(&NamedTensors) -> Result<NamedTensors, EngineError> + Send + Sync + 'static,
    ) -> Self {
        self.models.insert(name.to_string(), Box::new(f));
        self
    }

    /// `(model, batch size)` of every call so far.
    pub fn calls(&self) -> Vec<(String, usize)> {
        self.calls.lock().map(|c| c.clone()).unwrap_or_default()
    }
}

impl Engine for FakeEngine {
    fn run(&self, model: &str, inputs: NamedTensors) -> Result<NamedTensors, EngineError> {
        let f = self.models.get(model).ok_or_else(|| EngineError::UnknownModel(model.to_string()))?;
        let batch = inputs.first().map_or(0, |(_, t)| t.shape().first().copied().unwrap_or(0));
        if let Ok(mut c) = self.calls.lock() {
            c.push((model.to_string(), batch));
        }
        f(&inputs)
    }
}

/// A model spec for tests: one class `tomato`, the four P1 keypoints, default thresholds,
/// batches of up to 8.
pub fn spec(
    name: &str,
    role: crate::formats::ModelRole,
    format: crate::formats::ModelFormat,
    h: usize,
    w: usize,
) -> crate::formats::ModelSpec {
    crate::formats::ModelSpec {
        name: name.to_string(),
        role,
        format,
        input_h: h,
        input_w: w,
        class_names: vec!["tomato".to_string()],
        keypoint_names: crate::pipeline::tomato::KEYPOINT_ROLES.map(String::from).to_vec(),
        nms: crate::boxes::NmsParams::default(),
        keypoint_threshold: 0.3,
        simcc_split_ratio: 2.0,
        max_batch: 8,
        letterbox: crate::formats::Letterbox::Fixed,
        keypoint_roles: None,
        flip_test: false,
    }
}

/// A `yolov8` detector (320×320 input, 1 class) that sees one box at input
/// `cx, cy, w, h = 160, 150, 60, 120`, score 0.9, in every image of the batch (anchor 0 of 4).
pub fn planted_detector(inputs: &NamedTensors) -> Result<NamedTensors, EngineError> {
    let b = inputs.first().map_or(1, |(_, t)| t.shape()[0]);
    let mut out = ndarray::Array3::<f32>::zeros((b, 5, 4));
    for i in 0..b {
        for (c, v) in [160.0, 150.0, 60.0, 120.0, 0.9].iter().enumerate() {
            out[[i, c, 0]] = *v;
        }
    }
    Ok(vec![("output0".to_string(), crate::engine::Tensor::F32(out.into_dyn()))])
}

/// Crop pixels of [`planted_simcc`]'s keypoints: branch point, abscission, calyx, fruit centre.
pub const PLANTED_SIMCC_PX: [(usize, usize); 4] = [(96, 40), (96, 70), (100, 100), (98, 160)];

/// A `simcc` model (256×192, K = 4, split ratio 2) whose peaks, value 0.9, sit at
/// [`PLANTED_SIMCC_PX`] for every crop of the batch.
pub fn planted_simcc(inputs: &NamedTensors) -> Result<NamedTensors, EngineError> {
    let b = inputs.first().map_or(1, |(_, t)| t.shape()[0]);
    let mut x = ndarray::Array3::<f32>::zeros((b, 4, 384));
    let mut y = ndarray::Array3::<f32>::zeros((b, 4, 512));
    for i in 0..b {
        for (k, (px, py)) in PLANTED_SIMCC_PX.iter().enumerate() {
            x[[i, k, px * 2]] = 0.9;
            y[[i, k, py * 2]] = 0.9;
        }
    }
    Ok(vec![
        ("simcc_x".to_string(), crate::engine::Tensor::F32(x.into_dyn())),
        ("simcc_y".to_string(), crate::engine::Tensor::F32(y.into_dyn())),
    ])
}

/// The 640×480 camera of the pipeline tests: f = 600 px, principal point at the centre.
pub fn test_camera() -> crate::camera::CameraIntrinsics {
    crate::camera::CameraIntrinsics { fx: 600.0, fy: 600.0, cx: 320.0, cy: 240.0, depth_scale: 0.001 }
}

/// A black 640×480 RGB-D frame of [`test_camera`] whose depth is the plane
/// `z = 0.5 + 0.0005·(v − 240)` metres (nearer at the top).
pub fn tilted_plane_frame() -> crate::frame::Frame {
    let (w, h) = (640, 480);
    let depth: Vec<f32> =
        (0..h).flat_map(|v| (0..w).map(move |_| 0.5 + 0.0005 * (v as f32 - 240.0))).collect();
    crate::frame::Frame::rgbd(
        image::RgbImage::new(w as u32, h as u32),
        crate::depth::DepthImage::from_metres(w, h, depth).expect("size"),
        test_camera(),
    )
    .expect("frame")
}

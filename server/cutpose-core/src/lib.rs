//! Pure decoding, geometry and pipelines of cutpose.
//!
//! Nothing here does I/O, touches an async runtime or links ONNX Runtime: the pipelines
//! talk to models through the small [`engine::Engine`] trait, so every stage is tested
//! with a fake engine and hand-computed values.
//!
//! # Layout
//! - [`apple`] — apple pipeline P3: sphere Hough fruit model, grasp orientation, obstacle octree.
//! - [`camera`] — pinhole intrinsics, deprojection (`x = (u − cx)·z/fx`).
//! - [`depth`] — aligned depth images in metres and robust sampling at a pixel.
//! - [`boxes`] — boxes, detections, IoU and per-class NMS.
//! - [`formats`] — model roles and formats, the model spec the pipelines read.
//! - [`engine`] — the trait between pipelines and the inference engine, and its tensors.
//! - [`preprocess`] — Ultralytics letterbox, mmdeploy resize, RTMPose crop affine.
//! - [`decode`] — raw model outputs → detections, masks, keypoints.
//! - [`pose`] — pedicel frame, cut pose, yaw/pitch convention.
//! - [`fusion`] — depth fusion: keypoints → robust 3D pedicel (sphere + line fits).
//! - [`frame`], [`target`] — what pipelines take and return.
//! - [`cloud`] — point-cloud pipeline P4: PLY/PCD, voxels, colour SVM, layer energy.
//! - [`grape`] — grape pipeline P2: ROI segmentation, region depth, fallbacks, temporal filters.
//! - [`pyliteral`] — Python literals of Ultralytics metadata.
//! - [`pipeline`] — the pipelines (tomato P1, grape P2) as functions of a frame and an engine.
//! - [`temporal`] — the first-order low-pass (bilinear transform) for per-frame measurements.
//! - [`track`] — targets tracked across the frames of a stream, with filtered cut points.
//! - [`phenotype`] — pipeline P5: phenotyping rows (fruit circles, registration, trusses, plots).
//! - [`eval`] — metrics against ground truth, computed as pycocotools and the papers do.
//! - `testing` — fake engine and fake models for tests (`cfg(test)` or the `testing`
//!   feature; not part of the library's API).

pub mod apple;
pub mod boxes;
pub mod camera;
pub mod cloud;
pub mod decode;
pub mod depth;
pub mod engine;
pub mod eval;
pub mod formats;
pub mod frame;
pub mod fusion;
pub mod grape;
pub mod phenotype;
pub mod pipeline;
pub mod pose;
pub mod preprocess;
pub mod pyliteral;
pub mod target;
pub mod temporal;
#[cfg(any(test, feature = "testing"))]
pub mod testing;
pub mod track;

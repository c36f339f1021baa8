//! The pipelines: functions of frames, model specs and an [`Engine`](crate::engine::Engine).
//!
//! Each stage is timed into [`Timings`] so the service can export per-stage histograms and a
//! `Server-Timing` header without the pipelines knowing about either.

pub mod apple;
pub mod cloud;
mod detect;
pub mod given;
pub mod grape;
pub mod models;
pub mod tomato;

use std::time::Instant;

pub use detect::{DetectorRun, detect_batch};
pub use models::{ModelChoice, PipelineKind, PipelineModels, ResolveError, Slot, resolve_models};

use crate::decode::DecodeError;
use crate::engine::EngineError;

/// Elapsed time per stage, in the order the stages first ran; a stage timed again adds to its
/// entry ([`Timings::add`]), so each name appears once.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Timings {
    /// `(stage, milliseconds)`: `preprocess`, `infer:<model>`, `postprocess`, `fusion`, …
    pub stages: Vec<(String, f64)>,
}

impl Timings {
    /// Adds `ms` to `stage`.
    pub fn add(&mut self, stage: &str, ms: f64) {
        if let Some(s) = self.stages.iter_mut().find(|(n, _)| n == stage) {
            s.1 += ms;
        } else {
            self.stages.push((stage.to_string(), ms));
        }
    }

    /// Runs `f`, adding its time to `stage`.
    pub fn time<T>(&mut self, stage: &str, f: impl FnOnce() -> T) -> T {
        let start = Instant::now();
        let out = f();
        self.add(stage, start.elapsed().as_secs_f64() * 1e3);
        out
    }

    /// Total of one stage, milliseconds.
    pub fn total_of(&self, stage: &str) -> f64 {
        self.stages.iter().filter(|(n, _)| n == stage).map(|(_, ms)| ms).sum()
    }

    /// Merges another set of timings into this one.
    pub fn merge(&mut self, other: &Timings) {
        for (n, ms) in &other.stages {
            self.add(n, *ms);
        }
    }
}

/// Why a pipeline could not run at all (per-target problems are reasons on the targets).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PipelineError {
    /// The engine failed or refused.
    #[error(transparent)]
    Engine(#[from] EngineError),
    /// A model's output broke its contract.
    #[error(transparent)]
    Decode(#[from] DecodeError),
    /// The models given don't make this pipeline (e.g. a keypoint model with 2 keypoints, an
    /// apple segmenter without a `branch` class). The resolver and the loader refuse such
    /// repositories before any request, so a request that meets this is a bug of the caller.
    #[error("models do not make this pipeline: {0}")]
    Models(String),
    /// A broken invariant of the pipeline itself (an input tensor of the wrong size): a bug,
    /// never the client's or the model's doing.
    #[error("internal error: {0}")]
    Internal(String),
    /// The frame can't be processed (e.g. an empty image).
    #[error("{0}")]
    BadFrame(String),
}

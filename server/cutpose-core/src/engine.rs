//! The trait between pipelines and whatever runs the models, and the tensors it carries.
//!
//! Pipelines call [`Engine::run`] synchronously from a blocking context; the real engine
//! (crate `cutpose-engine`) forwards to ONNX Runtime session workers, tests use fakes.

use ndarray::ArrayD;

use crate::formats::ElementType;

/// A tensor handed to or returned by a model.
#[derive(Debug, Clone, PartialEq)]
pub enum Tensor {
    /// 32-bit float.
    F32(ArrayD<f32>),
    /// 64-bit integer (mmdeploy `labels`).
    I64(ArrayD<i64>),
    /// 32-bit integer.
    I32(ArrayD<i32>),
}

impl Tensor {
    /// The shape.
    pub fn shape(&self) -> &[usize] {
        match self {
            Tensor::F32(a) => a.shape(),
            Tensor::I64(a) => a.shape(),
            Tensor::I32(a) => a.shape(),
        }
    }

    /// The element type, in the words graphs declare theirs with.
    pub fn element_type(&self) -> ElementType {
        match self {
            Tensor::F32(_) => ElementType::F32,
            Tensor::I64(_) => ElementType::I64,
            Tensor::I32(_) => ElementType::I32,
        }
    }

    /// The float array, if this is one.
    pub fn as_f32(&self) -> Option<&ArrayD<f32>> {
        match self {
            Tensor::F32(a) => Some(a),
            _ => None,
        }
    }

    /// Values as `f32`, whatever the element type (labels are small integers).
    pub fn to_f32(&self) -> ArrayD<f32> {
        match self {
            Tensor::F32(a) => a.clone(),
            Tensor::I64(a) => a.mapv(|v| v as f32),
            Tensor::I32(a) => a.mapv(|v| v as f32),
        }
    }
}

/// Named tensors, in the order the model declares them.
pub type NamedTensors = Vec<(String, Tensor)>;

/// Why a model run failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EngineError {
    /// No model of that name is loaded.
    #[error("unknown model '{0}'")]
    UnknownModel(String),
    /// The inputs don't fit the model (names, dtypes, shapes).
    #[error("bad input for model '{model}': {reason}")]
    BadInput {
        /// The model.
        model: String,
        /// What was wrong.
        reason: String,
    },
    /// The engine's queue for that model is full: try again later.
    #[error("model '{0}' is overloaded")]
    Overloaded(String),
    /// The engine is shutting down.
    #[error("the engine is shutting down")]
    ShuttingDown,
    /// ONNX Runtime failed while running the model.
    #[error("model '{model}' failed: {reason}")]
    Runtime {
        /// The model.
        model: String,
        /// ONNX Runtime's message.
        reason: String,
    },
}

/// Runs one model on named inputs and returns its named outputs.
///
/// Implementations must be callable from many threads at once; a call blocks until the
/// outputs are ready, so pipelines call it from blocking threads, never an async task.
pub trait Engine: Send + Sync {
    /// Runs `model` once on `inputs` (each carrying its batch axis).
    fn run(&self, model: &str, inputs: NamedTensors) -> Result<NamedTensors, EngineError>;
}

/// Finds an output by name.
pub fn output<'a>(outputs: &'a NamedTensors, name: &str) -> Option<&'a Tensor> {
    outputs.iter().find(|(n, _)| n == name).map(|(_, t)| t)
}

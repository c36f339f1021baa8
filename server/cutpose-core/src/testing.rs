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

//! The KServe v2 / Open Inference Protocol, transport-neutral: server and model metadata,
//! tensor checks and conversions, and one inference call through the [`Service`]. The HTTP
//! (`http::kserve`) and gRPC (`grpc::kserve`) adapters only translate their wire formats.
//!
//! # Error kinds
//! Problems with the protocol's framing (an unsupported datatype, an element count that
//! does not match the shape, an input or output the model does not have, a datatype that
//! differs from the graph's) are [`ServiceError::Malformed`]: HTTP 400, gRPC
//! `INVALID_ARGUMENT`. A shape the graph refuses is [`ServiceError::Invalid`] (HTTP 422,
//! gRPC `INVALID_ARGUMENT`); an unknown model or version is [`ServiceError::NotFound`].

use std::collections::HashSet;
use std::time::Instant;

use cutpose_core::engine::{NamedTensors, Tensor};
use cutpose_core::formats::{ElementType, TensorInfo};
use ndarray::{ArrayD, IxDyn};
use serde::Serialize;

use crate::error::ServiceError;
use crate::service::{ModelIo, Service};

/// The server name in server metadata.
pub const SERVER_NAME: &str = "cutpose";

/// The platform every model reports.
pub const PLATFORM: &str = "onnxruntime_onnx";

/// The one version of every model.
pub const MODEL_VERSION: &str = "1";

/// Protocol extensions served (HTTP binary tensor data).
pub const EXTENSIONS: [&str; 1] = ["binary_tensor_data"];

/// `GET /v2` and `ServerMetadata`.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct ServerMetadata {
    /// [`SERVER_NAME`].
    pub name: String,
    /// The crate version.
    pub version: String,
    /// [`EXTENSIONS`].
    pub extensions: Vec<String>,
}

/// The server's metadata.
pub fn server_metadata() -> ServerMetadata {
    ServerMetadata {
        name: SERVER_NAME.to_string(),
        version: env!("CARGO_PKG_VERSION").to_string(),
        extensions: EXTENSIONS.iter().map(|e| e.to_string()).collect(),
    }
}

/// One tensor of model metadata.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct TensorMetadata {
    /// Name in the graph.
    pub name: String,
    /// KServe datatype.
    pub datatype: String,
    /// Dimensions, -1 for a dynamic axis.
    pub shape: Vec<i64>,
}

impl From<&TensorInfo> for TensorMetadata {
    fn from(t: &TensorInfo) -> Self {
        Self {
            name: t.name.clone(),
            datatype: datatype_of(t.dtype).to_string(),
            shape: t.shape.iter().map(|d| d.and_then(|d| i64::try_from(d).ok()).unwrap_or(-1)).collect(),
        }
    }
}

/// `GET /v2/models/{name}` and `ModelMetadata`.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct ModelMetadata {
    /// The model.
    pub name: String,
    /// `["1"]`.
    pub versions: Vec<String>,
    /// [`PLATFORM`].
    pub platform: String,
    /// Graph inputs (empty when the engine did not describe them).
    pub inputs: Vec<TensorMetadata>,
    /// Graph outputs.
    pub outputs: Vec<TensorMetadata>,
}

/// The KServe datatype names of the graph element types: the one mapping that metadata,
/// requests and responses all read, in both directions.
const DATATYPE_NAMES: [(ElementType, &str); 4] = [
    (ElementType::F32, "FP32"),
    (ElementType::F16, "FP16"),
    (ElementType::I64, "INT64"),
    (ElementType::I32, "INT32"),
];

/// The KServe datatype of a graph element type; `UNKNOWN` for types cutpose cannot feed.
pub fn datatype_of(dtype: ElementType) -> &'static str {
    DATATYPE_NAMES.iter().find(|(t, _)| *t == dtype).map_or("UNKNOWN", |(_, name)| name)
}

/// Accepts an empty version (the server chooses) or [`MODEL_VERSION`].
pub fn check_version(model: &str, version: &str) -> Result<(), ServiceError> {
    if version.is_empty() || version == MODEL_VERSION {
        Ok(())
    } else {
        Err(ServiceError::NotFound(format!("model '{model}' has no version '{version}' (only '1')")))
    }
}

/// The model's graph I/O (empty when the engine did not describe it), or `NotFound`.
fn model_io(service: &Service, model: &str) -> Result<ModelIo, ServiceError> {
    let catalog = service.catalog()?;
    if catalog.classifiers.contains_key(model) {
        return Err(ServiceError::NotFound(format!(
            "model '{model}' is a colour classifier (weights, not a graph): KServe serves graphs only"
        )));
    }
    if let Some(io) = catalog.io.get(model) {
        return Ok(io.clone());
    }
    if catalog.specs.contains_key(model) {
        return Ok(ModelIo { inputs: Vec::new(), outputs: Vec::new() });
    }
    Err(ServiceError::NotFound(format!("unknown model '{model}'")))
}

/// The metadata of `model` at `version` (empty = the server's choice).
pub fn model_metadata(service: &Service, model: &str, version: &str) -> Result<ModelMetadata, ServiceError> {
    let io = model_io(service, model)?;
    check_version(model, version)?;
    Ok(ModelMetadata {
        name: model.to_string(),
        versions: vec![MODEL_VERSION.to_string()],
        platform: PLATFORM.to_string(),
        inputs: io.inputs.iter().map(TensorMetadata::from).collect(),
        outputs: io.outputs.iter().map(TensorMetadata::from).collect(),
    })
}

/// Whether `model` is ready: false while loading, `NotFound` for a model the repository
/// does not have.
pub fn model_ready(service: &Service, model: &str, version: &str) -> Result<bool, ServiceError> {
    if !service.is_ready() {
        return Ok(false);
    }
    model_io(service, model)?;
    check_version(model, version)?;
    Ok(true)
}

/// The element types a request tensor may have.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataType {
    /// `FP32`.
    Fp32,
    /// `INT64`.
    Int64,
    /// `INT32`.
    Int32,
}

impl DataType {
    /// Every request datatype.
    const ALL: [DataType; 3] = [Self::Fp32, Self::Int64, Self::Int32];

    /// Parses a KServe datatype string; any but `FP32`, `INT64` and `INT32` is refused.
    pub fn parse(tensor: &str, s: &str) -> Result<Self, ServiceError> {
        Self::ALL.into_iter().find(|d| d.as_str() == s).ok_or_else(|| {
            ServiceError::Malformed(format!(
                "tensor '{tensor}' has datatype '{s}': cutpose takes FP32, INT64 and INT32"
            ))
        })
    }

    /// The datatype of a tensor cutpose holds (every one is of a request datatype).
    pub fn of(tensor: &Tensor) -> Self {
        match tensor {
            Tensor::F32(_) => Self::Fp32,
            Tensor::I64(_) => Self::Int64,
            Tensor::I32(_) => Self::Int32,
        }
    }

    /// The KServe string.
    pub fn as_str(&self) -> &'static str {
        datatype_of(self.element_type())
    }

    /// Bytes per element.
    pub fn size_bytes(&self) -> usize {
        match self {
            Self::Fp32 | Self::Int32 => 4,
            Self::Int64 => 8,
        }
    }

    fn element_type(&self) -> ElementType {
        match self {
            Self::Fp32 => ElementType::F32,
            Self::Int64 => ElementType::I64,
            Self::Int32 => ElementType::I32,
        }
    }
}

/// A request shape as `usize` dimensions, and its element count.
pub fn shape_of(tensor: &str, dims: &[i64]) -> Result<(Vec<usize>, usize), ServiceError> {
    let shape = dims.iter().map(|&d| usize::try_from(d)).collect::<Result<Vec<_>, _>>().map_err(|_| {
        ServiceError::Malformed(format!("tensor '{tensor}' has a negative dimension: {dims:?}"))
    })?;
    let count = shape
        .iter()
        .try_fold(1usize, |n, &d| n.checked_mul(d))
        .ok_or_else(|| ServiceError::Malformed(format!("tensor '{tensor}' shape {dims:?} is too large")))?;
    Ok((shape, count))
}

/// Flat values of one tensor, as decoded from JSON or typed protobuf contents.
#[derive(Debug, Clone, PartialEq)]
pub enum Values {
    /// FP32.
    F32(Vec<f32>),
    /// INT64.
    I64(Vec<i64>),
    /// INT32.
    I32(Vec<i32>),
}

impl Values {
    fn len(&self) -> usize {
        match self {
            Values::F32(v) => v.len(),
            Values::I64(v) => v.len(),
            Values::I32(v) => v.len(),
        }
    }
}

fn wrong_count(tensor: &str, dims: &[i64], want: usize, got: usize, what: &str) -> ServiceError {
    ServiceError::Malformed(format!("tensor '{tensor}' of shape {dims:?} needs {want} {what}, got {got}"))
}

fn array<T>(shape: Vec<usize>, data: Vec<T>) -> Result<ArrayD<T>, ServiceError> {
    // The count was checked against the shape before: a failure here is ours.
    ArrayD::from_shape_vec(IxDyn(&shape), data)
        .map_err(|e| ServiceError::Internal(format!("tensor shape after the count check: {e}")))
}

/// A tensor from flat row-major values, checked against the shape.
pub fn tensor_from_values(tensor: &str, dims: &[i64], values: Values) -> Result<Tensor, ServiceError> {
    let (shape, count) = shape_of(tensor, dims)?;
    if values.len() != count {
        return Err(wrong_count(tensor, dims, count, values.len(), "elements"));
    }
    Ok(match values {
        Values::F32(v) => Tensor::F32(array(shape, v)?),
        Values::I64(v) => Tensor::I64(array(shape, v)?),
        Values::I32(v) => Tensor::I32(array(shape, v)?),
    })
}

/// A tensor from raw little-endian bytes (HTTP binary data, gRPC raw contents).
pub fn tensor_from_le_bytes(
    tensor: &str,
    datatype: DataType,
    dims: &[i64],
    bytes: &[u8],
) -> Result<Tensor, ServiceError> {
    let (shape, count) = shape_of(tensor, dims)?;
    let want = count
        .checked_mul(datatype.size_bytes())
        .ok_or_else(|| ServiceError::Malformed(format!("tensor '{tensor}' shape {dims:?} is too large")))?;
    if bytes.len() != want {
        return Err(wrong_count(tensor, dims, want, bytes.len(), &format!("bytes of {}", datatype.as_str())));
    }
    Ok(match datatype {
        DataType::Fp32 => Tensor::F32(array(
            shape,
            bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
        )?),
        DataType::Int32 => Tensor::I32(array(
            shape,
            bytes.chunks_exact(4).map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
        )?),
        DataType::Int64 => Tensor::I64(array(
            shape,
            bytes
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                .collect(),
        )?),
    })
}

/// A tensor's elements as raw little-endian bytes in row-major order.
pub fn tensor_to_le_bytes(tensor: &Tensor) -> Vec<u8> {
    match tensor {
        Tensor::F32(a) => a.iter().flat_map(|v| v.to_le_bytes()).collect(),
        Tensor::I64(a) => a.iter().flat_map(|v| v.to_le_bytes()).collect(),
        Tensor::I32(a) => a.iter().flat_map(|v| v.to_le_bytes()).collect(),
    }
}

/// A tensor's shape as KServe dimensions.
pub fn dims_of(tensor: &Tensor) -> Vec<i64> {
    tensor.shape().iter().map(|&d| i64::try_from(d).unwrap_or(i64::MAX)).collect()
}

/// Checks the inputs against the graph (when the engine described it): every graph input
/// given once, nothing else, datatypes and static dimensions as the graph declares.
fn check_inputs(model: &str, io: &ModelIo, inputs: &NamedTensors) -> Result<(), ServiceError> {
    let mut seen = HashSet::new();
    for (name, _) in inputs {
        if !seen.insert(name.as_str()) {
            return Err(ServiceError::Malformed(format!("input '{name}' is given twice")));
        }
    }
    if io.inputs.is_empty() {
        return Ok(());
    }
    let expected = || io.inputs.iter().map(|t| t.name.as_str()).collect::<Vec<_>>().join(", ");
    for (name, tensor) in inputs {
        let Some(info) = io.inputs.iter().find(|t| &t.name == name) else {
            return Err(ServiceError::Malformed(format!(
                "model '{model}' has no input '{name}' (inputs: {})",
                expected()
            )));
        };
        let datatype = DataType::of(tensor);
        if datatype.element_type() != info.dtype {
            return Err(ServiceError::Malformed(format!(
                "input '{name}' of model '{model}' is {}, got {}",
                datatype_of(info.dtype),
                datatype.as_str()
            )));
        }
        let shape = tensor.shape();
        let fits = shape.len() == info.shape.len()
            && shape.iter().zip(&info.shape).all(|(got, want)| want.is_none_or(|w| w == *got));
        if !fits {
            return Err(ServiceError::Invalid(format!(
                "input '{name}' of model '{model}' has shape {shape:?}; the graph takes {}",
                TensorMetadata::from(info).shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join("x")
            )));
        }
    }
    if let Some(missing) = io.inputs.iter().find(|t| !seen.contains(t.name.as_str())) {
        return Err(ServiceError::Malformed(format!(
            "model '{model}' needs input '{}' (inputs: {})",
            missing.name,
            expected()
        )));
    }
    Ok(())
}

/// Runs `model` once on `inputs` (off the async runtime, under the service's permits and
/// deadline) and returns the requested outputs in the order asked (every output, in graph
/// order, when `requested` is empty).
pub async fn infer(
    service: &Service,
    model: &str,
    version: &str,
    inputs: NamedTensors,
    requested: &[String],
) -> Result<NamedTensors, ServiceError> {
    let io = model_io(service, model)?;
    check_version(model, version)?;
    if inputs.is_empty() {
        return Err(ServiceError::Malformed("the request has no inputs".to_string()));
    }
    check_inputs(model, &io, &inputs)?;
    if let Some(unknown) =
        requested.iter().find(|r| !io.outputs.is_empty() && !io.outputs.iter().any(|o| &o.name == *r))
    {
        return Err(ServiceError::Malformed(format!("model '{model}' has no output '{unknown}'")));
    }
    let engine = service.engine()?.clone();
    let name = model.to_string();
    let start = Instant::now();
    let outputs = service.run_blocking(move || engine.run(&name, inputs).map_err(ServiceError::from)).await?;
    service.metrics().observe_stages(&[(format!("infer:{model}"), start.elapsed().as_secs_f64() * 1e3)]);
    if requested.is_empty() {
        return Ok(outputs);
    }
    let mut outputs: Vec<Option<(String, Tensor)>> = outputs.into_iter().map(Some).collect();
    requested
        .iter()
        .map(|r| {
            outputs
                .iter_mut()
                .find(|o| o.as_ref().is_some_and(|(n, _)| n == r))
                .and_then(Option::take)
                .ok_or_else(|| ServiceError::Malformed(format!("model '{model}' has no output '{r}'")))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn datatypes_other_than_the_three_are_refused_by_name() {
        assert_eq!(DataType::parse("x", "INT64").map(|d| d.size_bytes()), Ok(8));
        let err = DataType::parse("x", "FP16").expect_err("refused");
        assert!(matches!(&err, ServiceError::Malformed(m) if m.contains("FP16") && m.contains("FP32")));
    }

    #[test]
    fn each_datatype_has_one_name_both_ways() {
        for d in DataType::ALL {
            assert_eq!(DataType::parse("x", d.as_str()), Ok(d));
        }
        let names: Vec<&str> = DataType::ALL.iter().map(DataType::as_str).collect();
        assert_eq!(names, ["FP32", "INT64", "INT32"]);
        assert_eq!(DataType::of(&Tensor::I32(ArrayD::zeros(IxDyn(&[1])))), DataType::Int32);
        assert_eq!(datatype_of(ElementType::F16), "FP16");
        assert_eq!(datatype_of(ElementType::Other), "UNKNOWN");
    }

    #[test]
    fn raw_bytes_round_trip_and_counts_are_checked() {
        let t = tensor_from_values("x", &[2, 2], Values::I64(vec![1, -2, 3, i64::MAX])).expect("tensor");
        let bytes = tensor_to_le_bytes(&t);
        assert_eq!(bytes.len(), 32);
        assert_eq!(tensor_from_le_bytes("x", DataType::Int64, &[2, 2], &bytes), Ok(t));
        assert!(matches!(
            tensor_from_le_bytes("x", DataType::Fp32, &[3], &[0; 8]),
            Err(ServiceError::Malformed(m)) if m.contains("needs 12 bytes")
        ));
        assert!(matches!(
            tensor_from_values("x", &[2, 3], Values::F32(vec![0.0; 5])),
            Err(ServiceError::Malformed(_))
        ));
        assert!(matches!(shape_of("x", &[-1, 3]), Err(ServiceError::Malformed(_))));
        assert!(matches!(shape_of("x", &[i64::MAX, i64::MAX]), Err(ServiceError::Malformed(_))));
    }

    #[test]
    fn graph_io_is_checked_by_name_type_and_static_dims() {
        let info =
            |name: &str, dtype, shape: Vec<Option<usize>>| TensorInfo { name: name.into(), dtype, shape };
        let io = ModelIo {
            inputs: vec![info("images", ElementType::F32, vec![None, Some(3), Some(4), Some(4)])],
            outputs: vec![info("output0", ElementType::F32, vec![None, Some(5), None])],
        };
        let good = |shape: &[usize]| Tensor::F32(ArrayD::zeros(IxDyn(shape)));
        assert!(check_inputs("m", &io, &vec![("images".into(), good(&[2, 3, 4, 4]))]).is_ok());
        assert!(matches!(
            check_inputs("m", &io, &vec![("images".into(), good(&[1, 1, 4, 4]))]),
            Err(ServiceError::Invalid(_))
        ));
        assert!(matches!(
            check_inputs("m", &io, &vec![("other".into(), good(&[1, 3, 4, 4]))]),
            Err(ServiceError::Malformed(m)) if m.contains("no input 'other'")
        ));
        let ints = Tensor::I64(ArrayD::zeros(IxDyn(&[1, 3, 4, 4])));
        assert!(matches!(
            check_inputs("m", &io, &vec![("images".into(), ints)]),
            Err(ServiceError::Malformed(m)) if m.contains("is FP32, got INT64")
        ));
        assert_eq!(TensorMetadata::from(&io.outputs[0]).shape, vec![-1, 5, -1]);
    }
}

//! The KServe v2 / Open Inference Protocol over HTTP: health, server and model metadata,
//! and inference with JSON tensors and the binary tensor data extension, so that
//! `tritonclient.http` works unchanged. Every route also answers under
//! `/v2/models/{name}/versions/1/...`.
//!
//! Binary data: the request's `Inference-Header-Content-Length` header gives the length of
//! the JSON header; the bytes after it hold, in input order, the data of every input whose
//! `parameters.binary_data_size` is set. An output is returned as binary when its request
//! entry has `parameters.binary_data: true`, or when the request has
//! `parameters.binary_data_output: true` and the output does not say otherwise; the
//! response then carries `Inference-Header-Content-Length` and the raw little-endian bytes
//! of those outputs after the JSON, in output order.

use axum::Json;
use axum::extract::rejection::{BytesRejection, PathRejection};
use axum::extract::{Path, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use bytes::Bytes;
use cutpose_core::engine::{NamedTensors, Tensor};
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

use super::HttpError;
use crate::error::ServiceError;
use crate::kserve::{self, DataType, Values};
use crate::service::Service;

/// The header that splits a body into its JSON part and its binary part.
pub const HEADER_LENGTH: &str = "inference-header-content-length";

/// The path parameters of the model routes.
#[derive(Debug, Deserialize)]
pub struct ModelPath {
    /// Model name.
    name: String,
    /// Model version, when the path has one.
    version: Option<String>,
}

impl ModelPath {
    fn version(&self) -> &str {
        self.version.as_deref().unwrap_or("")
    }
}

fn path(p: Result<Path<ModelPath>, PathRejection>) -> Result<ModelPath, ServiceError> {
    p.map(|Path(p)| p).map_err(|e| ServiceError::Malformed(format!("bad model path: {}", e.body_text())))
}

/// `GET /v2`: server metadata.
#[utoipa::path(get, path = "/v2", operation_id = "kserve_server_metadata", tag = "kserve", responses(
    (status = 200, description = "Server metadata", body = kserve::ServerMetadata)))]
pub async fn server_metadata() -> Json<kserve::ServerMetadata> {
    Json(kserve::server_metadata())
}

/// `GET /v2/health/live`: 200 while the process answers.
#[utoipa::path(get, path = "/v2/health/live", operation_id = "kserve_live", tag = "kserve", responses(
    (status = 200, description = "The process answers (empty body)")))]
pub async fn live() -> StatusCode {
    StatusCode::OK
}

/// `GET /v2/health/ready`: 200 once every model is loaded and warm, else 503.
#[utoipa::path(get, path = "/v2/health/ready", operation_id = "kserve_ready", tag = "kserve", responses(
    (status = 200, description = "Every model is loaded and warm (empty body)"),
    (status = 503, description = "Still loading (empty body)")))]
pub async fn ready(State(service): State<Service>) -> StatusCode {
    if service.is_ready() { StatusCode::OK } else { StatusCode::SERVICE_UNAVAILABLE }
}

/// `GET /v2/models/{name}[/versions/{version}]`: model metadata.
#[utoipa::path(get, path = "/v2/models/{name}", operation_id = "kserve_model_metadata", tag = "kserve",
    params(("name" = String, Path, description = "The model", example = "tomato-det")),
    responses(
    (status = 200, description = "The model's metadata", body = kserve::ModelMetadata),
    (status = 400, description = "Malformed: a bad model path, JSON or tensor framing", body = super::ErrorBody),
    (status = 404, description = "No such model or version", body = super::ErrorBody),
    (status = 503, description = "Models still loading", body = super::ErrorBody)))]
pub async fn model_metadata(
    State(service): State<Service>,
    p: Result<Path<ModelPath>, PathRejection>,
) -> Result<Json<kserve::ModelMetadata>, HttpError> {
    let p = path(p)?;
    Ok(Json(kserve::model_metadata(&service, &p.name, p.version())?))
}

/// `GET /v2/models/{name}[/versions/{version}]/ready`: 200 when the model is ready, 503
/// while loading, 404 for an unknown model.
#[utoipa::path(get, path = "/v2/models/{name}/ready", operation_id = "kserve_model_ready", tag = "kserve",
    params(("name" = String, Path, description = "The model", example = "tomato-det")),
    responses(
    (status = 200, description = "The model is ready (empty body)"),
    (status = 400, description = "Malformed: a bad model path, JSON or tensor framing", body = super::ErrorBody),
    (status = 404, description = "No such model or version", body = super::ErrorBody),
    (status = 503, description = "Models still loading", body = super::ErrorBody)))]
pub async fn model_ready(
    State(service): State<Service>,
    p: Result<Path<ModelPath>, PathRejection>,
) -> Result<StatusCode, HttpError> {
    let p = path(p)?;
    if kserve::model_ready(&service, &p.name, p.version())? {
        Ok(StatusCode::OK)
    } else {
        Err(ServiceError::Unavailable("models are still loading".to_string()).into())
    }
}

/// One input of the JSON request.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[schema(as = InferInput)]
struct InputJson {
    /// The graph input.
    name: String,
    /// Dimensions.
    shape: Vec<i64>,
    /// `FP32`, `INT64` or `INT32`.
    datatype: String,
    /// `binary_data_size`: the input's bytes follow the JSON header.
    #[serde(default)]
    #[schema(value_type = Object)]
    parameters: Map<String, Value>,
    /// The elements, flat or nested row-major (absent with `binary_data_size`).
    data: Option<Value>,
}

/// One requested output.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[schema(as = InferRequestedOutput)]
struct OutputJson {
    /// The graph output.
    name: String,
    /// `binary_data`: return this output as binary.
    #[serde(default)]
    #[schema(value_type = Object)]
    parameters: Map<String, Value>,
}

/// The JSON request (extension fields are accepted and ignored).
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[schema(as = InferRequest)]
struct InferRequestJson {
    /// Echoed in the response.
    id: Option<String>,
    /// `binary_data_output`: return every output as binary.
    #[serde(default)]
    #[schema(value_type = Object)]
    parameters: Map<String, Value>,
    /// The inputs.
    inputs: Vec<InputJson>,
    /// The outputs to return (all, in graph order, when empty).
    #[serde(default)]
    outputs: Vec<OutputJson>,
}

/// One output of the response.
#[derive(Debug, Serialize, utoipa::ToSchema)]
#[schema(as = InferOutput)]
struct OutputTensorJson {
    /// The graph output.
    name: String,
    /// `FP32`, `INT64` or `INT32`.
    datatype: &'static str,
    /// Dimensions.
    shape: Vec<i64>,
    /// When the output is binary: its size (its bytes follow the JSON header).
    #[serde(skip_serializing_if = "Option::is_none")]
    parameters: Option<BinaryOutputParameters>,
    /// The elements, flat row-major; NaN and infinity are `null` (ask for binary to keep them).
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Vec<Option<f64>>>)]
    data: Option<OutputData>,
}

/// The parameters of a binary output.
#[derive(Debug, Serialize, utoipa::ToSchema)]
#[schema(as = InferOutputParameters)]
struct BinaryOutputParameters {
    /// Bytes of this output in the binary part, little-endian, row-major.
    binary_data_size: usize,
}

/// An output's elements in JSON, by element type.
#[derive(Debug, Serialize)]
#[serde(untagged)]
enum OutputData {
    /// FP32, widened to JSON's doubles; `None` for NaN and infinity, which JSON cannot hold.
    Float(Vec<Option<f64>>),
    /// INT64.
    Int64(Vec<i64>),
    /// INT32.
    Int32(Vec<i32>),
}

impl From<&Tensor> for OutputData {
    fn from(tensor: &Tensor) -> Self {
        match tensor {
            Tensor::F32(a) => Self::Float(a.iter().map(|v| v.is_finite().then_some(f64::from(*v))).collect()),
            Tensor::I64(a) => Self::Int64(a.iter().copied().collect()),
            Tensor::I32(a) => Self::Int32(a.iter().copied().collect()),
        }
    }
}

/// The JSON response (or the JSON header of a binary one).
#[derive(Debug, Serialize, utoipa::ToSchema)]
#[schema(as = InferResponse)]
struct InferResponseJson {
    /// The model.
    model_name: String,
    /// Always `1`.
    model_version: &'static str,
    /// The request's `id`, when it had one.
    #[serde(skip_serializing_if = "Option::is_none")]
    id: Option<String>,
    /// The outputs.
    outputs: Vec<OutputTensorJson>,
}

fn bool_param(params: &Map<String, Value>, key: &str) -> Result<Option<bool>, ServiceError> {
    match params.get(key) {
        None => Ok(None),
        Some(Value::Bool(b)) => Ok(Some(*b)),
        Some(other) => {
            Err(ServiceError::Malformed(format!("parameter '{key}' must be a boolean, got {other}")))
        }
    }
}

/// Flattens nested JSON arrays (row-major) into `out`.
fn flatten<'a>(v: &'a Value, out: &mut Vec<&'a Value>) {
    match v {
        Value::Array(items) => items.iter().for_each(|i| flatten(i, out)),
        other => out.push(other),
    }
}

fn json_values(tensor: &str, datatype: DataType, data: &Value) -> Result<Values, ServiceError> {
    let mut flat = Vec::new();
    flatten(data, &mut flat);
    let bad = |v: &Value| {
        ServiceError::Malformed(format!(
            "tensor '{tensor}' of datatype {} holds {v}, which is not such a number",
            datatype.as_str()
        ))
    };
    Ok(match datatype {
        DataType::Fp32 => Values::F32(
            flat.iter()
                .map(|v| v.as_f64().map(|x| x as f32).ok_or_else(|| bad(v)))
                .collect::<Result<_, _>>()?,
        ),
        DataType::Int64 => {
            Values::I64(flat.iter().map(|v| v.as_i64().ok_or_else(|| bad(v))).collect::<Result<_, _>>()?)
        }
        DataType::Int32 => Values::I32(
            flat.iter()
                .map(|v| v.as_i64().and_then(|x| i32::try_from(x).ok()).ok_or_else(|| bad(v)))
                .collect::<Result<_, _>>()?,
        ),
    })
}

/// Splits the body by `Inference-Header-Content-Length`.
fn split_body<'a>(headers: &HeaderMap, body: &'a [u8]) -> Result<(&'a [u8], &'a [u8]), ServiceError> {
    let Some(value) = headers.get(HEADER_LENGTH) else { return Ok((body, &[])) };
    let n: usize = value
        .to_str()
        .ok()
        .and_then(|s| s.trim().parse().ok())
        .ok_or_else(|| ServiceError::Malformed(format!("header {HEADER_LENGTH} must be a byte count")))?;
    if n > body.len() {
        return Err(ServiceError::Malformed(format!(
            "header {HEADER_LENGTH} says {n} bytes of JSON but the body has {}",
            body.len()
        )));
    }
    Ok(body.split_at(n))
}

/// The request's inputs as tensors, taking binary data from `binary` in input order.
fn read_inputs(inputs: &[InputJson], mut binary: &[u8]) -> Result<NamedTensors, ServiceError> {
    let mut tensors = Vec::with_capacity(inputs.len());
    for input in inputs {
        let datatype = DataType::parse(&input.name, &input.datatype)?;
        let tensor = match input.parameters.get("binary_data_size") {
            Some(size) => {
                let size = size.as_u64().and_then(|s| usize::try_from(s).ok()).ok_or_else(|| {
                    ServiceError::Malformed(format!(
                        "input '{}': binary_data_size must be a byte count",
                        input.name
                    ))
                })?;
                if input.data.is_some() {
                    return Err(ServiceError::Malformed(format!(
                        "input '{}' has both data and binary_data_size",
                        input.name
                    )));
                }
                if size > binary.len() {
                    return Err(ServiceError::Malformed(format!(
                        "input '{}' needs {size} bytes of binary data but only {} remain",
                        input.name,
                        binary.len()
                    )));
                }
                let (bytes, rest) = binary.split_at(size);
                binary = rest;
                kserve::tensor_from_le_bytes(&input.name, datatype, &input.shape, bytes)?
            }
            None => {
                let data = input.data.as_ref().ok_or_else(|| {
                    ServiceError::Malformed(format!(
                        "input '{}' has neither data nor binary_data_size",
                        input.name
                    ))
                })?;
                kserve::tensor_from_values(
                    &input.name,
                    &input.shape,
                    json_values(&input.name, datatype, data)?,
                )?
            }
        };
        tensors.push((input.name.clone(), tensor));
    }
    if !binary.is_empty() {
        return Err(ServiceError::Malformed(format!(
            "{} bytes of binary data follow the inputs' binary_data_size",
            binary.len()
        )));
    }
    Ok(tensors)
}

/// `POST /v2/models/{name}[/versions/{version}]/infer`.
#[utoipa::path(post, path = "/v2/models/{name}/infer", operation_id = "kserve_infer", tag = "kserve",
    params(
        ("name" = String, Path, description = "The model", example = "tomato-det"),
        ("inference-header-content-length" = Option<u64>, Header,
            description = "With binary tensor data: the length of the JSON header; the binary data follows it"),
    ),
    request_body(content(
        (InferRequestJson = "application/json"),
        ("application/octet-stream"),
    ), description = "JSON tensors; or, with `Inference-Header-Content-Length`, the JSON header then the binary data of every input with `parameters.binary_data_size`"),
    responses(
    (status = 200, description = "The outputs: JSON, or the JSON header then binary data (`Inference-Header-Content-Length` gives its length)",
        content(
            (InferResponseJson = "application/json"),
            (Vec<u8> = "application/octet-stream"),
        )),
    (status = 400, description = "Malformed: a bad model path, JSON or tensor framing", body = super::ErrorBody),
    (status = 404, description = "No such model or version", body = super::ErrorBody),
    (status = 413, description = "The body is over the size limit", body = super::ErrorBody),
    (status = 422, description = "A shape the graph refuses", body = super::ErrorBody),
    (status = 429, description = "Too many requests in flight", body = super::ErrorBody, headers(("retry-after" = String))),
    (status = 503, description = "Models still loading, or the deadline passed", body = super::ErrorBody, headers(("retry-after" = String)))))]
pub async fn infer(
    State(service): State<Service>,
    p: Result<Path<ModelPath>, PathRejection>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<Response, HttpError> {
    let p = path(p)?;
    let body = body.map_err(|e| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ServiceError::TooLarge("request body is over the size limit".to_string())
        } else {
            ServiceError::Malformed(format!("could not read the body: {}", e.body_text()))
        }
    })?;
    let (json_part, binary) = split_body(&headers, &body)?;
    let request: InferRequestJson = serde_json::from_slice(json_part)
        .map_err(|e| ServiceError::Malformed(format!("inference request is not valid JSON: {e}")))?;
    let inputs = read_inputs(&request.inputs, binary)?;
    let all_binary = bool_param(&request.parameters, "binary_data_output")?.unwrap_or(false);
    let mut binary_of = Vec::with_capacity(request.outputs.len());
    for o in &request.outputs {
        if o.parameters.get("classification").is_some() {
            return Err(
                ServiceError::Malformed("the classification extension is not supported".to_string()).into()
            );
        }
        binary_of.push((o.name.clone(), bool_param(&o.parameters, "binary_data")?.unwrap_or(all_binary)));
    }
    let requested: Vec<String> = request.outputs.iter().map(|o| o.name.clone()).collect();
    let outputs = kserve::infer(&service, &p.name, p.version(), inputs, &requested).await?;

    let mut tail = Vec::new();
    let outputs_json: Vec<OutputTensorJson> = outputs
        .iter()
        .map(|(name, tensor)| {
            let binary = binary_of.iter().find(|(n, _)| n == name).map_or(all_binary, |(_, b)| *b);
            let mut out = OutputTensorJson {
                name: name.clone(),
                datatype: DataType::of(tensor).as_str(),
                shape: kserve::dims_of(tensor),
                parameters: None,
                data: None,
            };
            if binary {
                let bytes = kserve::tensor_to_le_bytes(tensor);
                out.parameters = Some(BinaryOutputParameters { binary_data_size: bytes.len() });
                tail.extend_from_slice(&bytes);
            } else {
                out.data = Some(OutputData::from(tensor));
            }
            out
        })
        .collect();
    let header_json = InferResponseJson {
        model_name: p.name,
        model_version: kserve::MODEL_VERSION,
        id: request.id,
        outputs: outputs_json,
    };
    let mut bytes = serde_json::to_vec(&header_json)
        .map_err(|e| ServiceError::Internal(format!("encoding the inference response: {e}")))?;
    if tail.is_empty() {
        return Ok(
            ([(header::CONTENT_TYPE, HeaderValue::from_static("application/json"))], bytes).into_response()
        );
    }
    let json_len = HeaderValue::from(bytes.len());
    bytes.extend_from_slice(&tail);
    let mut resp = bytes.into_response();
    resp.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static("application/octet-stream"));
    resp.headers_mut().insert(HEADER_LENGTH, json_len);
    Ok(resp)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use ndarray::{ArrayD, IxDyn};
    use serde_json::json;

    use super::*;

    fn output(tensor: &Tensor, binary: Option<usize>) -> Value {
        let out = OutputTensorJson {
            name: "y".to_string(),
            datatype: DataType::of(tensor).as_str(),
            shape: kserve::dims_of(tensor),
            parameters: binary.map(|n| BinaryOutputParameters { binary_data_size: n }),
            data: binary.is_none().then(|| OutputData::from(tensor)),
        };
        serde_json::to_value(&out).unwrap()
    }

    #[test]
    fn outputs_are_kserve_json_with_non_finite_floats_as_null() {
        let floats =
            Tensor::F32(ArrayD::from_shape_vec(IxDyn(&[1, 3]), vec![0.1, f32::NAN, f32::INFINITY]).unwrap());
        assert_eq!(
            output(&floats, None),
            json!({"name": "y", "datatype": "FP32", "shape": [1, 3], "data": [0.1f32 as f64, null, null]})
        );
        let ints = Tensor::I64(ArrayD::from_shape_vec(IxDyn(&[2]), vec![i64::MIN, 7]).unwrap());
        assert_eq!(
            output(&ints, None),
            json!({"name": "y", "datatype": "INT64", "shape": [2], "data": [i64::MIN, 7]})
        );
        assert_eq!(
            output(&ints, Some(16)),
            json!({"name": "y", "datatype": "INT64", "shape": [2], "parameters": {"binary_data_size": 16}})
        );
    }
}

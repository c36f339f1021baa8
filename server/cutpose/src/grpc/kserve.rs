//! `inference.GRPCInferenceService`: the KServe v2 gRPC API over the transport-neutral
//! [`crate::kserve`].
//!
//! `ModelInfer` takes input data either as typed `contents` or as `raw_input_contents`
//! (what `tritonclient.grpc` sends), never both, and answers in the same form: raw
//! requests get `raw_output_contents`, typed requests get typed output `contents`.

use cutpose_core::engine::Tensor;
use tonic::{Request, Response, Status};

use super::pb::inference as pb;
use crate::error::ServiceError;
use crate::kserve::{self, DataType, TensorMetadata, Values};
use crate::service::Service;

/// The `inference.GRPCInferenceService` implementation over a [`Service`].
#[derive(Clone)]
pub struct InferenceApi {
    service: Service,
}

impl InferenceApi {
    /// The API over `service`.
    pub fn new(service: Service) -> Self {
        Self { service }
    }
}

fn tensor_metadata(t: TensorMetadata) -> pb::model_metadata_response::TensorMetadata {
    pb::model_metadata_response::TensorMetadata { name: t.name, datatype: t.datatype, shape: t.shape }
}

fn typed_contents(tensor: &Tensor) -> pb::InferTensorContents {
    let mut c = pb::InferTensorContents::default();
    match tensor {
        Tensor::F32(a) => c.fp32_contents = a.iter().copied().collect(),
        Tensor::I64(a) => c.int64_contents = a.iter().copied().collect(),
        Tensor::I32(a) => c.int_contents = a.iter().copied().collect(),
    }
    c
}

/// The request's inputs as tensors, from raw or typed contents.
fn read_inputs(r: &mut pb::ModelInferRequest) -> Result<(Vec<(String, Tensor)>, bool), ServiceError> {
    let raw = !r.raw_input_contents.is_empty();
    if raw && r.raw_input_contents.len() != r.inputs.len() {
        return Err(ServiceError::Malformed(format!(
            "raw_input_contents has {} entries for {} inputs",
            r.raw_input_contents.len(),
            r.inputs.len()
        )));
    }
    let mut raw_contents = std::mem::take(&mut r.raw_input_contents).into_iter();
    let mut tensors = Vec::with_capacity(r.inputs.len());
    for input in std::mem::take(&mut r.inputs) {
        let datatype = DataType::parse(&input.name, &input.datatype)?;
        let tensor = match (raw_contents.next(), input.contents) {
            (Some(_), Some(_)) => {
                return Err(ServiceError::Malformed(format!(
                    "input '{}' has contents while the request uses raw_input_contents",
                    input.name
                )));
            }
            (Some(bytes), None) => kserve::tensor_from_le_bytes(&input.name, datatype, &input.shape, &bytes)?,
            (None, contents) => {
                let c = contents.unwrap_or_default();
                let values = match datatype {
                    DataType::Fp32 => Values::F32(c.fp32_contents),
                    DataType::Int64 => Values::I64(c.int64_contents),
                    DataType::Int32 => Values::I32(c.int_contents),
                };
                kserve::tensor_from_values(&input.name, &input.shape, values)?
            }
        };
        tensors.push((input.name, tensor));
    }
    Ok((tensors, raw))
}

#[tonic::async_trait]
impl pb::grpc_inference_service_server::GrpcInferenceService for InferenceApi {
    async fn server_live(
        &self,
        _request: Request<pb::ServerLiveRequest>,
    ) -> Result<Response<pb::ServerLiveResponse>, Status> {
        Ok(Response::new(pb::ServerLiveResponse { live: true }))
    }

    async fn server_ready(
        &self,
        _request: Request<pb::ServerReadyRequest>,
    ) -> Result<Response<pb::ServerReadyResponse>, Status> {
        Ok(Response::new(pb::ServerReadyResponse { ready: self.service.is_ready() }))
    }

    async fn model_ready(
        &self,
        request: Request<pb::ModelReadyRequest>,
    ) -> Result<Response<pb::ModelReadyResponse>, Status> {
        let r = request.into_inner();
        let ready = kserve::model_ready(&self.service, &r.name, &r.version)?;
        Ok(Response::new(pb::ModelReadyResponse { ready }))
    }

    async fn server_metadata(
        &self,
        _request: Request<pb::ServerMetadataRequest>,
    ) -> Result<Response<pb::ServerMetadataResponse>, Status> {
        let m = kserve::server_metadata();
        Ok(Response::new(pb::ServerMetadataResponse {
            name: m.name,
            version: m.version,
            extensions: m.extensions,
        }))
    }

    async fn model_metadata(
        &self,
        request: Request<pb::ModelMetadataRequest>,
    ) -> Result<Response<pb::ModelMetadataResponse>, Status> {
        let r = request.into_inner();
        let m = kserve::model_metadata(&self.service, &r.name, &r.version)?;
        Ok(Response::new(pb::ModelMetadataResponse {
            name: m.name,
            versions: m.versions,
            platform: m.platform,
            inputs: m.inputs.into_iter().map(tensor_metadata).collect(),
            outputs: m.outputs.into_iter().map(tensor_metadata).collect(),
        }))
    }

    async fn model_infer(
        &self,
        request: Request<pb::ModelInferRequest>,
    ) -> Result<Response<pb::ModelInferResponse>, Status> {
        let mut r = request.into_inner();
        let (inputs, raw) = read_inputs(&mut r)?;
        let requested: Vec<String> = r.outputs.iter().map(|o| o.name.clone()).collect();
        let outputs =
            kserve::infer(&self.service, &r.model_name, &r.model_version, inputs, &requested).await?;
        let mut response = pb::ModelInferResponse {
            model_name: r.model_name,
            model_version: kserve::MODEL_VERSION.to_string(),
            id: r.id,
            ..Default::default()
        };
        for (name, tensor) in outputs {
            let contents = if raw {
                response.raw_output_contents.push(kserve::tensor_to_le_bytes(&tensor));
                None
            } else {
                Some(typed_contents(&tensor))
            };
            response.outputs.push(pb::model_infer_response::InferOutputTensor {
                name,
                datatype: kserve::DataType::of(&tensor).as_str().to_string(),
                shape: kserve::dims_of(&tensor),
                parameters: Default::default(),
                contents,
            });
        }
        Ok(Response::new(response))
    }
}

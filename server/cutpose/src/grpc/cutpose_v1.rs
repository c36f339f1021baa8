//! `cutpose.v1.CutPoseService`: unary cut poses, the tracked stream, the model listing.

use tokio::sync::watch;
use tonic::{Request, Response, Status, Streaming};

use super::pb::cutpose as pb;
use super::{convert, stream};
use crate::service::Service;

/// The `route` label of unary gRPC cut-pose calls in `cutpose_requests_total`.
pub const DETECT_METHOD: &str = "grpc:/cutpose.v1.CutPoseService/DetectCutPoses";

/// The `cutpose.v1.CutPoseService` implementation over a [`Service`].
#[derive(Clone)]
pub struct CutPoseApi {
    service: Service,
    closing: watch::Receiver<bool>,
}

impl CutPoseApi {
    /// The API over `service`; streams end once `closing` turns true.
    pub fn new(service: Service, closing: watch::Receiver<bool>) -> Self {
        Self { service, closing }
    }
}

#[tonic::async_trait]
impl pb::cut_pose_service_server::CutPoseService for CutPoseApi {
    async fn detect_cut_poses(
        &self,
        request: Request<pb::FrameRequest>,
    ) -> Result<Response<pb::CutPoseResponse>, Status> {
        let result = async {
            let request = convert::frame_request(request.into_inner())?;
            let response = self.service.cut_poses(request).await?;
            Ok(Response::new(convert::response(&response)))
        }
        .await;
        let code = result.as_ref().map_or_else(Status::code, |_| tonic::Code::Ok);
        self.service.metrics().count_grpc(DETECT_METHOD, code);
        result
    }

    type StreamCutPosesStream = stream::ResultStream;

    async fn stream_cut_poses(
        &self,
        request: Request<Streaming<pb::StreamFrame>>,
    ) -> Result<Response<Self::StreamCutPosesStream>, Status> {
        Ok(Response::new(stream::spawn(self.service.clone(), request.into_inner(), self.closing.clone())))
    }

    async fn list_models(
        &self,
        _request: Request<pb::ListModelsRequest>,
    ) -> Result<Response<pb::ListModelsResponse>, Status> {
        Ok(Response::new(convert::list_models(self.service.catalog()?)))
    }
}

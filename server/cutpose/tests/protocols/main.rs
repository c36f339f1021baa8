//! The protocol adapters end to end over a fake engine: `/v1` and KServe v2 over HTTP
//! (router `oneshot`) and every gRPC service (a real server on 127.0.0.1:0, tonic clients).

mod common;
mod grpc_api;
mod http_api;
mod kserve_http;
mod tritonclient;

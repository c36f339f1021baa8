//! The cutpose service: the command line, the transports and batch scoring over the pure
//! pipelines of `cutpose-core` and the ONNX Runtime engine of `cutpose-engine`.
//!
//! # Layout
//! - [`cli`] — the clap command line, converted to plain configs.
//! - [`service`] — the transport-neutral service value (frame in, cut poses out).
//! - [`admission`] — a request's place in flight, taken before its body is read.
//! - [`budget`] — the pixel budget, checked from image headers before decoding.
//! - [`conn`] — connections of both listeners: cap, eviction, accept back-off.
//! - [`error`] — its one error kind; mapped to HTTP in [`http`] and to gRPC in [`grpc`].
//! - [`input`] — frames from bytes: images, depth, intrinsics.
//! - [`http`] — the axum transport (with KServe v2 under `/v2`).
//! - [`grpc`] — the tonic transport: `cutpose.v1`, KServe v2 `inference`, health, reflection.
//! - [`kserve`] — the KServe v2 / Open Inference Protocol, shared by both transports.
//! - [`metrics`] — Prometheus series.
//! - [`serve`] — wiring: load the repository, bind, serve, shut down.
//! - [`models_cmd`] — `models list` / `models check`.
//! - [`score`] — batch scoring of image folders and robot recordings.
//! - [`recording`] — MCAP / rosbag2 recordings as frames, and results as Foxglove MCAP.
//! - [`train_svm`] — `train-svm`: the colour classifier of pipeline P4 from labelled samples.
//! - [`phenotype`] — `cutpose phenotype`: pipeline P5 over a greenhouse row's images.
//! - [`shard`] — which shard a frame or a row belongs to (`--shard I/N`), checked by merges.

pub mod admission;
pub mod budget;
pub mod cli;
pub mod cloud;
pub mod conn;
pub mod error;
pub mod grpc;
pub mod http;
pub mod input;
pub mod kserve;
pub mod metrics;
pub mod models_cmd;
pub mod phenotype;
pub mod recording;
pub mod score;
pub mod serve;
pub mod service;
pub mod shard;
pub mod train_svm;

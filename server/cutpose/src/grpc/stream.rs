//! `StreamCutPoses`: frames in, one result per frame out, in order, with targets tracked.
//!
//! One task per stream reads a frame, runs it through [`Service::cut_poses`] (the same
//! permits, deadline and blocking pool as a unary call), tracks its targets and sends the
//! result before it reads the next frame: frames of one stream are processed one at a
//! time and results come back in frame order. At most [`RESULTS_BUFFERED`] results wait
//! for a slow reader; past that the task stops reading frames (HTTP/2 flow control then
//! slows the sender) rather than buffering without bound.
//!
//! When the server shuts down, each stream ends with `UNAVAILABLE` once its frame in
//! progress is answered, so that draining does not wait for clients that stream forever.
//!
//! A frame that fails (bad image, invalid options, overloaded service, ...) yields a
//! result carrying a [`pb::StreamError`] with the code a unary call would have got, and
//! leaves the tracker untouched; the stream goes on. The stream itself ends with a status
//! only when the first message's tracker config is invalid (`INVALID_ARGUMENT`) or the
//! inbound stream breaks (a message that is not protobuf, a cancelled call).
//!
//! Tracking ([`cutpose_core::track`]) is in the base frame when a frame gives
//! `base_from_camera`, else in the camera frame; a stream that switches between the two
//! starts new tracks. `cut_pose.position` stays this frame's raw measurement; the filtered
//! cut point is in `track.position` (camera frame) and `track.position_base`.

use cutpose_core::pose::rigid_from_rows;
use cutpose_core::target::Target;
use cutpose_core::track::{Observation, Tracker};
use nalgebra::Isometry3;
use tokio::sync::{mpsc, watch};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Status, Streaming};

use super::convert;
use super::pb::cutpose as pb;
use crate::error::ServiceError;
use crate::service::Service;

/// Results waiting for the client before the stream stops reading frames.
pub const RESULTS_BUFFERED: usize = 4;

/// The results of a stream, as tonic sends them.
pub type ResultStream = ReceiverStream<Result<pb::StreamResult, Status>>;

/// Starts the task of one stream and returns its results. Once `closing` turns true the
/// stream ends with `UNAVAILABLE` after the frame in progress (so that a graceful
/// shutdown does not wait for clients that stream forever).
pub fn spawn(
    service: Service,
    inbound: Streaming<pb::StreamFrame>,
    closing: watch::Receiver<bool>,
) -> ResultStream {
    let (tx, rx) = mpsc::channel(RESULTS_BUFFERED);
    tokio::spawn(run(service, inbound, tx, closing));
    ReceiverStream::new(rx)
}

/// Resolves when `closing` turns true; never, if its sender is gone without closing.
async fn closed(closing: &mut watch::Receiver<bool>) {
    if closing.wait_for(|c| *c).await.is_err() {
        std::future::pending::<()>().await;
    }
}

/// The frame targets are tracked in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum TrackedIn {
    Camera,
    Base,
}

impl TrackedIn {
    fn as_str(&self) -> &'static str {
        match self {
            TrackedIn::Camera => "camera",
            TrackedIn::Base => "base",
        }
    }
}

/// A stream's tracking state.
struct StreamTracker {
    tracker: Tracker,
    tracked_in: Option<TrackedIn>,
}

impl StreamTracker {
    /// Tracks `targets` (the service's answer) and fills `out` (their messages, same order).
    fn track(
        &mut self,
        timestamp_s: Option<f64>,
        base_from_camera: Option<Isometry3<f64>>,
        targets: &[Target],
        out: &mut [pb::Target],
    ) {
        let tracked_in = if base_from_camera.is_some() { TrackedIn::Base } else { TrackedIn::Camera };
        if self.tracked_in.is_some_and(|t| t != tracked_in) {
            self.tracker.clear();
        }
        self.tracked_in = Some(tracked_in);
        let in_base = tracked_in == TrackedIn::Base;
        let observations: Vec<Observation> =
            targets.iter().map(|t| Observation::from_target(t, in_base)).collect();
        let estimates = self.tracker.update(timestamp_s, &observations);
        for (target, e) in out.iter_mut().zip(estimates) {
            let (position, position_base) = e.filtered_point(base_from_camera.as_ref());
            let (position, position_base) = (
                position.map(|p| p.to_vec()).unwrap_or_default(),
                position_base.map(|p| p.to_vec()).unwrap_or_default(),
            );
            target.track_id = Some(e.track_id);
            target.track = Some(pb::Track {
                track_id: e.track_id,
                consecutive_frames: e.consecutive_frames,
                frames_seen: e.frames_seen,
                age_s: e.age_s,
                tracked_in: tracked_in.as_str().to_string(),
                position,
                position_base,
            });
        }
    }
}

/// The error result of a frame: the unary status code and message, and the error kind.
fn stream_error(e: ServiceError) -> pb::StreamError {
    let kind = e.kind().to_string();
    let status = Status::from(e);
    pb::StreamError { code: status.code() as i32, message: status.message().to_string(), r#type: kind }
}

/// One frame: the service's answer with tracks, or the frame's error.
async fn process(service: &Service, tracking: &mut StreamTracker, msg: pb::StreamFrame) -> pb::StreamResult {
    let frame_id = msg.frame_id;
    let timestamp_s = msg.frame.as_ref().and_then(|f| f.timestamp_s);
    let outcome = async {
        let frame =
            msg.frame.ok_or_else(|| ServiceError::Malformed("the message has no frame".to_string()))?;
        let request = convert::frame_request(frame)?;
        // The service has checked the matrix by the time it answers; a failure here is ours.
        let base = request.options.base_from_camera.as_ref().map(rigid_from_rows).transpose();
        let response = service.cut_poses(request).await?;
        let base =
            base.map_err(|e| ServiceError::Internal(format!("base_from_camera after the check: {e}")))?;
        let mut message = convert::response(&response);
        tracking.track(timestamp_s, base, &response.targets, &mut message.targets);
        Ok::<_, ServiceError>(message)
    }
    .await;
    let outcome = match outcome {
        Ok(response) => pb::stream_result::Outcome::Response(response),
        Err(e) => pb::stream_result::Outcome::Error(stream_error(e)),
    };
    pb::StreamResult { frame_id, timestamp_s, outcome: Some(outcome) }
}

async fn run(
    service: Service,
    mut inbound: Streaming<pb::StreamFrame>,
    tx: mpsc::Sender<Result<pb::StreamResult, Status>>,
    mut closing: watch::Receiver<bool>,
) {
    let mut tracking: Option<StreamTracker> = None;
    loop {
        let next = tokio::select! {
            biased;
            () = closed(&mut closing) => {
                let _ = tx.send(Err(Status::unavailable("the server is shutting down"))).await;
                return;
            }
            next = inbound.message() => next,
        };
        let mut msg = match next {
            Ok(Some(msg)) => msg,
            Ok(None) => return,
            Err(status) => {
                // The framing is lost (or the client went away): end the stream.
                let _ = tx.send(Err(super::oversize_as_exhausted(status))).await;
                return;
            }
        };
        // The tracker config of the first message holds for the whole stream.
        let config = msg.tracker.take();
        if tracking.is_none() {
            match convert::tracker_config(config) {
                Ok(config) => {
                    tracking = Some(StreamTracker { tracker: Tracker::new(config), tracked_in: None })
                }
                Err(e) => {
                    let _ = tx.send(Err(Status::from(e))).await;
                    return;
                }
            }
        }
        let Some(tracking) = tracking.as_mut() else { return };
        let result = process(&service, tracking, msg).await;
        if tx.send(Ok(result)).await.is_err() {
            return;
        }
    }
}

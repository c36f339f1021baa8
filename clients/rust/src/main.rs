//! `cutpose-stream DIR [--grpc URL] [--camera FILE] [--hz 30]`: streams every RGB-D frame of
//! a folder to `cutpose.v1.CutPoseService/StreamCutPoses` at a fixed rate and prints each
//! result's tracks (id, confirmations, filtered cut point).
//!
//! Frames: every `*.png`/`*.jpg` that is not a depth image; depth by the same rule as
//! `cutpose score` (`x_depth.png` beside `x.png`, or a parallel `depth/` folder); the camera
//! from `--camera` or `camera.json` in the folder.
//!
//! `cutpose-stream REC.mcap --rgb-topic T [--depth-topic T] [--camera-info-topic T]` (or a
//! rosbag2 folder in MCAP storage) streams a robot recording instead: frames as
//! `cutpose score` pairs them (docs/recordings.md), sent as raw pixels (`rgb_raw` rgb8,
//! `depth_raw` f32 metres) with their stamps as timestamps, read while they are sent.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use cutpose::grpc::pb::cutpose as v1;
use cutpose::recording::{RawFrame, Recording, Topics};
use cutpose::score::source;

/// Streams a folder of frames and prints the filtered tracks.
#[derive(Parser)]
struct Args {
    /// Folder of frames.
    dir: PathBuf,
    /// cutpose gRPC endpoint.
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    grpc: String,
    /// Camera intrinsics JSON (default: camera.json in the folder).
    #[arg(long)]
    camera: Option<PathBuf>,
    /// Frame rate, Hz (sets the frames' timestamps and the send pace).
    #[arg(long, default_value_t = 30.0)]
    hz: f64,
    /// Recordings: the colour topic.
    #[arg(long)]
    rgb_topic: Option<String>,
    /// Recordings: the aligned depth topic.
    #[arg(long)]
    depth_topic: Option<String>,
    /// Recordings: the camera info topic (else --camera).
    #[arg(long)]
    camera_info_topic: Option<String>,
    /// Recordings: colour and depth pair within this many milliseconds.
    #[arg(long, default_value_t = 20.0)]
    sync_tolerance_ms: f64,
}

fn camera(path: &Path) -> anyhow::Result<v1::CameraIntrinsics> {
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(path)?)?;
    let num = |k: &str| v[k].as_f64().with_context(|| format!("{}: {k} missing", path.display()));
    Ok(v1::CameraIntrinsics {
        fx: num("fx")?,
        fy: num("fy")?,
        cx: num("cx")?,
        cy: num("cy")?,
        depth_scale: v["depth_scale"].as_f64(),
    })
}

/// A recording's frame as a stream message: raw rgb8 and f32 depth, the stamp (seconds
/// after the first frame's) as its timestamp.
fn recording_frame(raw: &RawFrame, index: u64, t0_ns: i128) -> v1::StreamFrame {
    let frame_id = index;
    let (rgb, depth, camera, options) = match raw.decode() {
        Ok(f) => {
            let (w, h) = (f.width(), f.height());
            let depth: Vec<u8> = f
                .depth()
                .map(|d| d.as_slice().iter().flat_map(|v| v.to_le_bytes()).collect())
                .unwrap_or_default();
            let options = v1::FrameOptions {
                rgb_raw: Some(v1::RawRgb {
                    encoding: v1::RgbEncoding::Rgb8 as i32,
                    width: w,
                    height: h,
                    step: 0,
                }),
                depth_raw: f.depth().map(|_| v1::RawDepth {
                    dtype: v1::DepthDtype::F32 as i32,
                    width: w,
                    height: h,
                }),
                ..Default::default()
            };
            let camera = f.camera().map(|c| v1::CameraIntrinsics {
                fx: c.fx,
                fy: c.fy,
                cx: c.cx,
                cy: c.cy,
                depth_scale: Some(c.depth_scale),
            });
            (f.into_rgb().into_raw(), depth, camera, Some(options))
        }
        Err(e) => {
            eprintln!("{}: {e}", raw.planned.key);
            (Vec::new(), Vec::new(), None, None)
        }
    };
    v1::StreamFrame {
        frame: Some(v1::FrameRequest {
            rgb,
            depth,
            camera,
            options,
            timestamp_s: Some((raw.planned.stamp_ns - t0_ns) as f64 / 1e9),
            ..Default::default()
        }),
        frame_id,
        tracker: None,
    }
}

/// Streams a recording: a reader thread feeds the stream as it reads.
async fn stream_recording(args: &Args, rec: Recording) -> anyhow::Result<()> {
    let topics = Topics {
        rgb: args.rgb_topic.clone().context("a recording needs --rgb-topic")?,
        depth: args.depth_topic.clone(),
        camera_info: args.camera_info_topic.clone(),
        tolerance_ns: (args.sync_tolerance_ms.max(0.0) * 1e6).round() as i128,
    };
    let camera = args
        .camera
        .as_ref()
        .map(|p| -> anyhow::Result<_> {
            cutpose::input::parse_camera(&std::fs::read(p)?).with_context(|| p.display().to_string())
        })
        .transpose()?;
    let plan = rec.plan(&topics, camera)?;
    let keys: Vec<String> = plan.frames.iter().map(|f| f.key.clone()).collect();
    let index: std::collections::HashMap<String, u64> =
        keys.iter().enumerate().map(|(i, k)| (k.clone(), i as u64)).collect();
    let t0 = plan.frames.iter().map(|f| f.stamp_ns).min().unwrap_or(0);
    let (tx, rx) = tokio::sync::mpsc::channel::<v1::StreamFrame>(8);
    let reader = std::thread::spawn(move || {
        rec.frames(&plan, &std::collections::HashSet::new(), |raw| {
            let i = index.get(&raw.planned.key).copied().unwrap_or(u64::MAX);
            tx.blocking_send(recording_frame(&raw, i, t0)).is_ok()
        })
    });
    let period = Duration::from_secs_f64(1.0 / args.hz.max(0.1));
    let paced = tokio_stream::StreamExt::throttle(tokio_stream::wrappers::ReceiverStream::new(rx), period);
    let mut client = v1::cut_pose_service_client::CutPoseServiceClient::connect(args.grpc.clone())
        .await
        .with_context(|| format!("connecting to {}", args.grpc))?;
    let mut results = client.stream_cut_poses(paced).await?.into_inner();
    while let Some(r) = results.message().await? {
        print_result(keys.get(r.frame_id as usize).map_or("?", String::as_str), r);
    }
    reader.join().map_err(|_| anyhow::anyhow!("the recording reader panicked"))??;
    Ok(())
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    if let Some(rec) = Recording::open(&args.dir)? {
        return stream_recording(&args, rec).await;
    }
    let frames =
        source::discover(args.dir.to_str().context("folder path is not UTF-8")?, args.camera.as_deref())?;
    anyhow::ensure!(!frames.is_empty(), "no frames in {}", args.dir.display());
    let mut requests = Vec::with_capacity(frames.len());
    for (i, f) in frames.iter().enumerate() {
        let cam = f.camera.as_deref().map(camera).transpose()?;
        requests.push(v1::StreamFrame {
            frame: Some(v1::FrameRequest {
                rgb: std::fs::read(&f.rgb)?,
                depth: f.depth.as_ref().map(std::fs::read).transpose()?.unwrap_or_default(),
                camera: cam,
                options: None,
                timestamp_s: Some(i as f64 / args.hz),
                ..Default::default()
            }),
            frame_id: i as u64,
            tracker: None,
        });
    }
    let period = Duration::from_secs_f64(1.0 / args.hz.max(0.1));
    let paced = tokio_stream::StreamExt::throttle(tokio_stream::iter(requests), period);
    let mut client = v1::cut_pose_service_client::CutPoseServiceClient::connect(args.grpc.clone())
        .await
        .with_context(|| format!("connecting to {}", args.grpc))?;
    let mut results = client.stream_cut_poses(paced).await?.into_inner();
    while let Some(r) = results.message().await? {
        print_result(frames.get(r.frame_id as usize).map_or("?", |f| f.key.as_str()), r);
    }
    Ok(())
}

/// Prints one result's tracks.
fn print_result(key: &str, r: v1::StreamResult) {
    match r.outcome {
        Some(v1::stream_result::Outcome::Response(resp)) => {
            for t in &resp.targets {
                match &t.track {
                    Some(track) => {
                        let p = &track.position;
                        println!(
                            "{key}: track {} ({} frames) {} at [{:.4}, {:.4}, {:.4}] m",
                            track.track_id,
                            track.consecutive_frames,
                            t.class,
                            p.first().copied().unwrap_or(f64::NAN),
                            p.get(1).copied().unwrap_or(f64::NAN),
                            p.get(2).copied().unwrap_or(f64::NAN)
                        );
                    }
                    None => {
                        println!("{key}: {} untracked: {}", t.class, t.reason.clone().unwrap_or_default())
                    }
                }
            }
        }
        Some(v1::stream_result::Outcome::Error(e)) => println!("{key}: error {}: {}", e.code, e.message),
        None => println!("{key}: empty result"),
    }
}

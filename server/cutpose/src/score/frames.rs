//! Where a scoring run's frames come from, decoded on every core: image files (by
//! [`super::source`]'s pairing rules) or a robot recording ([`crate::recording`]).

use std::collections::HashSet;
use std::thread::{Scope, ScopedJoinHandle};

use cutpose_core::camera::CameraIntrinsics;

use super::batches;
use super::source::{self, FrameSource};
use crate::cli::ScoreArgs;
use crate::recording::{Plan, RawFrame, Recording, Topics};

/// What the outputs keep of where a frame came from.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameMeta {
    /// The frame's key.
    pub key: String,
    /// Its colour image (a path, or `topic @ key`).
    pub rgb: String,
    /// Its depth (a path, or `topic @ stamp`), when paired.
    pub depth: Option<String>,
    /// Why it can have no 3D results, naming what is missing.
    pub missing_3d: Option<String>,
    /// Recordings: the colour stamp, nanoseconds.
    pub stamp_ns: Option<u64>,
    /// Recordings: the camera's coordinate frame.
    pub frame_id: Option<String>,
}

impl From<&FrameSource> for FrameMeta {
    fn from(src: &FrameSource) -> Self {
        Self {
            key: src.key.clone(),
            rgb: src.rgb.display().to_string(),
            depth: src.depth.as_ref().map(|p| p.display().to_string()),
            missing_3d: source::missing_3d(src),
            stamp_ns: None,
            frame_id: None,
        }
    }
}

impl From<&RawFrame> for FrameMeta {
    fn from(raw: &RawFrame) -> Self {
        let p = &raw.planned;
        Self {
            key: p.key.clone(),
            rgb: format!("{} @ {}", raw.rgb_topic(), p.key),
            depth: raw
                .depth_topic()
                .zip(p.depth_stamp_ns)
                .map(|(t, s)| format!("{t} @ {}", crate::recording::stamp_key(s))),
            missing_3d: p.missing_3d.clone(),
            stamp_ns: u64::try_from(p.stamp_ns).ok(),
            frame_id: Some(p.frame_id.clone()),
        }
    }
}

/// A decoded frame, or why it could not be read.
pub type Decoded = batches::Decoded<FrameMeta>;

/// The frames of a run.
pub enum Input {
    /// Image files.
    Files(Vec<FrameSource>),
    /// A recording and its plan.
    Recording(Box<(Recording, Plan)>),
}

impl Input {
    /// The run's source `src`: a recording when it is one (then `--rgb-topic` is
    /// required), else image files.
    pub fn open(src: &str, args: &ScoreArgs, camera: Option<CameraIntrinsics>) -> anyhow::Result<Self> {
        if let Some(rec) = Recording::open(std::path::Path::new(src))? {
            let Some(rgb) = args.rgb_topic.clone() else {
                let topics = rec.topics()?;
                let list: Vec<String> =
                    topics.iter().map(|(t, (s, n))| format!("  {t} ({s}, {n} messages)")).collect();
                anyhow::bail!(
                    "{} is a recording: name its colour topic with --rgb-topic (and --depth-topic, \
                     --camera-info-topic). Its topics:\n{}",
                    src,
                    list.join("\n")
                );
            };
            if !(args.sync_tolerance_ms.is_finite() && args.sync_tolerance_ms >= 0.0) {
                anyhow::bail!("--sync-tolerance-ms must be a finite number >= 0");
            }
            let topics = Topics {
                rgb,
                depth: args.depth_topic.clone(),
                camera_info: args.camera_info_topic.clone(),
                tolerance_ns: (args.sync_tolerance_ms * 1e6).round() as i128,
            };
            let plan = rec.plan(&topics, camera)?;
            return Ok(Self::Recording(Box::new((rec, plan))));
        }
        if args.rgb_topic.is_some() || args.depth_topic.is_some() || args.camera_info_topic.is_some() {
            anyhow::bail!(
                "--rgb-topic/--depth-topic/--camera-info-topic need a recording (.mcap or a rosbag2 folder)"
            );
        }
        Ok(Self::Files(source::discover(src, args.camera.as_deref())?))
    }

    /// Keeps the frames of one shard (image folders only).
    pub fn shard(&mut self, s: super::shard::Shard) -> anyhow::Result<()> {
        match self {
            Self::Files(files) => {
                super::shard::select(files, s);
                Ok(())
            }
            Self::Recording(..) => anyhow::bail!("--shard splits image folders: score a recording whole"),
        }
    }

    /// Every frame's key.
    pub fn keys(&self) -> Vec<&str> {
        match self {
            Self::Files(f) => f.iter().map(|f| f.key.as_str()).collect(),
            Self::Recording(r) => r.1.frames.iter().map(|f| f.key.as_str()).collect(),
        }
    }

    /// The image files, when the run reads files.
    pub fn files(&self) -> &[FrameSource] {
        match self {
            Self::Files(f) => f,
            Self::Recording(..) => &[],
        }
    }

    /// Starts `decoders` threads sending every frame not in `done` to `tx`; the returned
    /// handle (recordings: the reader) reports a failure to read the source.
    pub fn spawn<'s>(
        &'s self,
        scope: &'s Scope<'s, '_>,
        done: &'s HashSet<String>,
        decoders: usize,
        tx: crossbeam_channel::Sender<Decoded>,
    ) -> Option<ScopedJoinHandle<'s, anyhow::Result<()>>> {
        match self {
            Self::Files(files) => {
                let todo = batches::work_queue(files.iter().filter(|f| !done.contains(&f.key)));
                batches::spawn_decoders(scope, todo, decoders, tx, |src: &FrameSource| {
                    (FrameMeta::from(src), super::read_frame(src))
                });
                None
            }
            Self::Recording(r) => {
                let (rec, plan) = (&r.0, &r.1);
                let (raw_tx, raw_rx) = crossbeam_channel::bounded::<RawFrame>(decoders * 2);
                batches::spawn_decoders(scope, raw_rx, decoders, tx, |raw: RawFrame| {
                    (FrameMeta::from(&raw), raw.decode())
                });
                Some(scope.spawn(move || rec.frames(plan, done, |raw| raw_tx.send(raw).is_ok())))
            }
        }
    }
}

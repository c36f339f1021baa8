//! Robot recordings as frames: MCAP files and rosbag2 bags (`metadata.yaml` with MCAP
//! storage, the default since ROS 2 Iron) holding `sensor_msgs` colour, depth and camera
//! info topics; and the results of a scoring run written back as an MCAP with Foxglove
//! schemas ([`foxglove`]).
//!
//! Reading takes two streaming passes, so memory stays bounded by the time colour and depth
//! are apart in the file, not by its length: the first reads only the headers (stamps) of
//! the colour and depth messages and every camera info, and pairs each colour frame with the
//! depth frame nearest in stamp, within a tolerance; the second hands out each colour frame
//! with its depth as soon as both have been read.
//!
//! A frame is keyed by its colour stamp (`SSSSSSSSSS_NNNNNNNNN`, seconds and nanoseconds,
//! so keys sort in time) and carries its stamp in seconds. A stamp of zero (unset by the
//! publisher) is replaced by the message's log time.
//!
//! # Layout
//! - [`cdr`] — the CDR reader; [`ros`] — the `sensor_msgs` messages in it.
//! - [`foxglove`] — the results MCAP.

pub mod cdr;
pub mod foxglove;
pub mod ros;

use std::collections::{BTreeMap, HashMap, HashSet};
use std::fs::File;
use std::io::BufReader;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, bail};
use cutpose_core::camera::CameraIntrinsics;
use cutpose_core::frame::Frame;

use crate::input;
use ros::MessageKind;

/// Largest MCAP record read (a chunk or a message), bytes: an 8192² RGBA image is 256 MiB.
const MAX_RECORD_BYTES: usize = 1 << 30;

/// Which topics make the frames.
#[derive(Debug, Clone, PartialEq)]
pub struct Topics {
    /// Colour: `sensor_msgs/Image` (rgb8, bgr8, rgba8, bgra8, mono8) or `CompressedImage`.
    pub rgb: String,
    /// Aligned depth: `sensor_msgs/Image` (16UC1 mm, 32FC1 m) or compressed depth.
    pub depth: Option<String>,
    /// `sensor_msgs/CameraInfo` of the colour camera (its `K`).
    pub camera_info: Option<String>,
    /// Colour and depth pair when their stamps are at most this far apart, nanoseconds.
    pub tolerance_ns: i128,
}

/// A recording on disk: the MCAP files to read, in order.
#[derive(Debug, Clone)]
pub struct Recording {
    /// The path given.
    pub path: PathBuf,
    files: Vec<PathBuf>,
}

/// One message as the passes see it.
struct Msg<'a> {
    topic: &'a str,
    kind: Option<MessageKind>,
    schema: &'a str,
    log_time_ns: u64,
    data: &'a [u8],
}

impl Recording {
    /// The recording at `path`, or `None` when it is not one: an `.mcap` file, or a
    /// rosbag2 folder (with `metadata.yaml`) whose storage is MCAP. A bag in the older
    /// sqlite3 storage (`.db3`) is refused with the command that converts it.
    pub fn open(path: &Path) -> anyhow::Result<Option<Self>> {
        if path.is_file() && path.extension().is_some_and(|e| e.eq_ignore_ascii_case("mcap")) {
            return Ok(Some(Self { path: path.to_path_buf(), files: vec![path.to_path_buf()] }));
        }
        if !(path.is_dir() && path.join("metadata.yaml").is_file()) {
            return Ok(None);
        }
        let mut files = Vec::new();
        let mut db3 = false;
        for e in std::fs::read_dir(path)? {
            let p = e?.path();
            match p.extension().and_then(|e| e.to_str()) {
                Some("mcap") => files.push(p),
                Some("db3") => db3 = true,
                _ => {}
            }
        }
        if files.is_empty() {
            if db3 {
                bail!(
                    "{}: a rosbag2 in sqlite3 storage (.db3); cutpose reads MCAP storage: convert it with \
                     `ros2 bag convert -i {} -o out.yaml` (storage_id: mcap) or `rosbags-convert`",
                    path.display(),
                    path.display()
                );
            }
            bail!("{}: a rosbag2 folder without .mcap files", path.display());
        }
        files.sort();
        Ok(Some(Self { path: path.to_path_buf(), files }))
    }

    /// Calls `f` on every message in file order; stops early when it breaks.
    fn for_each(&self, mut f: impl FnMut(Msg<'_>) -> anyhow::Result<ControlFlow<()>>) -> anyhow::Result<()> {
        for file in &self.files {
            let reader = BufReader::with_capacity(
                1 << 20,
                File::open(file).with_context(|| format!("opening {}", file.display()))?,
            );
            let options =
                mcap::sans_io::LinearReaderOptions::default().with_record_length_limit(MAX_RECORD_BYTES);
            for message in mcap::io::MessageReader::new_with_options(reader, options) {
                let m = message.with_context(|| format!("reading {}", file.display()))?;
                let schema = m.channel.schema.as_ref().map_or("", |s| s.name.as_str());
                let msg = Msg {
                    topic: &m.channel.topic,
                    kind: MessageKind::of_schema(schema).filter(|_| m.channel.message_encoding == "cdr"),
                    schema,
                    log_time_ns: m.log_time,
                    data: &m.data,
                };
                if f(msg)?.is_break() {
                    return Ok(());
                }
            }
        }
        Ok(())
    }

    /// Every topic with its schema and message count (for messages that name the topics).
    pub fn topics(&self) -> anyhow::Result<BTreeMap<String, (String, usize)>> {
        let mut out: BTreeMap<String, (String, usize)> = BTreeMap::new();
        self.for_each(|m| {
            out.entry(m.topic.to_string()).or_insert_with(|| (m.schema.to_string(), 0)).1 += 1;
            Ok(ControlFlow::Continue(()))
        })?;
        Ok(out)
    }

    /// The first pass: stamps, pairs and cameras (see the module doc).
    pub fn plan(&self, topics: &Topics, default_camera: Option<CameraIntrinsics>) -> anyhow::Result<Plan> {
        let mut rgb: Vec<(i128, String)> = Vec::new();
        let mut depth: Vec<i128> = Vec::new();
        let mut cameras: Vec<(i128, CameraIntrinsics)> = Vec::new();
        let mut kinds: HashMap<String, MessageKind> = HashMap::new();
        self.for_each(|m| {
            let role = Role::of(m.topic, topics);
            let Some(role) = role else { return Ok(ControlFlow::Continue(())) };
            let kind = m.kind.with_context(|| {
                format!(
                    "topic {} is {} (not CDR sensor_msgs Image, CompressedImage or CameraInfo)",
                    m.topic, m.schema
                )
            })?;
            match (role, kind) {
                (Role::Rgb | Role::Depth, MessageKind::CameraInfo) => {
                    bail!(
                        "topic {} is sensor_msgs/CameraInfo, not an image: give it as --camera-info-topic",
                        m.topic
                    )
                }
                (Role::CameraInfo, MessageKind::Image | MessageKind::Compressed) => {
                    bail!("topic {} is an image ({}), not sensor_msgs/CameraInfo", m.topic, m.schema)
                }
                _ => {}
            }
            kinds.insert(m.topic.to_string(), kind);
            let at = |stamp: i128| if stamp == 0 { i128::from(m.log_time_ns) } else { stamp };
            match role {
                Role::Rgb | Role::Depth => {
                    let h = ros::read_header(m.data).with_context(|| format!("a message on {}", m.topic))?;
                    if role == Role::Rgb {
                        rgb.push((at(h.stamp_ns), h.frame_id));
                    } else {
                        depth.push(at(h.stamp_ns));
                    }
                }
                Role::CameraInfo => {
                    let h = ros::read_header(m.data)?;
                    let c = ros::read_camera_info(m.data, ros::MM)
                        .with_context(|| format!("a message on {}", m.topic))?;
                    cameras.push((at(h.stamp_ns), c));
                }
            }
            Ok(ControlFlow::Continue(()))
        })?;
        if rgb.is_empty() {
            let listing = self.topics()?;
            let list: Vec<String> =
                listing.iter().map(|(t, (s, n))| format!("{t} ({s}, {n} messages)")).collect();
            bail!(
                "no messages on the colour topic {} in {}; its topics: {}",
                topics.rgb,
                self.path.display(),
                if list.is_empty() { "none".to_string() } else { list.join(", ") }
            );
        }
        Ok(Plan::new(topics, rgb, depth, cameras, default_camera, kinds))
    }

    /// The second pass: every planned frame whose key `skip` does not hold, in file order,
    /// handed to `emit` undecoded (decoding is the caller's, on its own threads); `emit`
    /// returns `false` to stop.
    pub fn frames(
        &self,
        plan: &Plan,
        skip: &HashSet<String>,
        mut emit: impl FnMut(RawFrame) -> bool,
    ) -> anyhow::Result<()> {
        let wanted: Vec<bool> = plan.frames.iter().map(|f| !skip.contains(&f.key)).collect();
        let mut needed = vec![0usize; plan.depth_count];
        for (f, _) in plan.frames.iter().zip(&wanted).filter(|(_, w)| **w) {
            if let Some(j) = f.depth {
                needed[j] += 1;
            }
        }
        let mut depth_store: HashMap<usize, Arc<Vec<u8>>> = HashMap::new();
        let mut waiting: HashMap<usize, Vec<(usize, Vec<u8>)>> = HashMap::new();
        let (mut i_rgb, mut i_depth) = (0usize, 0usize);
        let topics = &plan.topics;
        self.for_each(|m| {
            match Role::of(m.topic, topics) {
                Some(Role::Rgb) => {
                    let i = i_rgb;
                    i_rgb += 1;
                    if !wanted.get(i).copied().unwrap_or(false) {
                        return Ok(ControlFlow::Continue(()));
                    }
                    let rgb = m.data.to_vec();
                    match plan.frames[i].depth {
                        Some(j) => match depth_store.get(&j).cloned() {
                            Some(d) => {
                                release(&mut needed, &mut depth_store, j);
                                if !emit(plan.raw(i, rgb, Some(d))) {
                                    return Ok(ControlFlow::Break(()));
                                }
                            }
                            None => waiting.entry(j).or_default().push((i, rgb)),
                        },
                        None => {
                            if !emit(plan.raw(i, rgb, None)) {
                                return Ok(ControlFlow::Break(()));
                            }
                        }
                    }
                }
                Some(Role::Depth) => {
                    let j = i_depth;
                    i_depth += 1;
                    if needed.get(j).copied().unwrap_or(0) == 0 {
                        return Ok(ControlFlow::Continue(()));
                    }
                    let d = Arc::new(m.data.to_vec());
                    depth_store.insert(j, Arc::clone(&d));
                    for (i, rgb) in waiting.remove(&j).unwrap_or_default() {
                        release(&mut needed, &mut depth_store, j);
                        if !emit(plan.raw(i, rgb, Some(Arc::clone(&d)))) {
                            return Ok(ControlFlow::Break(()));
                        }
                    }
                }
                _ => {}
            }
            Ok(ControlFlow::Continue(()))
        })
    }
}

/// One use of a depth frame done; dropped when no colour frame needs it any more.
fn release(needed: &mut [usize], store: &mut HashMap<usize, Arc<Vec<u8>>>, j: usize) {
    if let Some(n) = needed.get_mut(j) {
        *n = n.saturating_sub(1);
        if *n == 0 {
            store.remove(&j);
        }
    }
}

/// What a topic is to the frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    Rgb,
    Depth,
    CameraInfo,
}

impl Role {
    fn of(topic: &str, t: &Topics) -> Option<Self> {
        if topic == t.rgb {
            Some(Self::Rgb)
        } else if t.depth.as_deref() == Some(topic) {
            Some(Self::Depth)
        } else if t.camera_info.as_deref() == Some(topic) {
            Some(Self::CameraInfo)
        } else {
            None
        }
    }
}

/// One planned frame.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedFrame {
    /// Key: the colour stamp, `SSSSSSSSSS_NNNNNNNNN` (a `#n` suffix for repeated stamps).
    pub key: String,
    /// Colour stamp, nanoseconds.
    pub stamp_ns: i128,
    /// The colour image's coordinate frame.
    pub frame_id: String,
    /// Index of the paired depth message on its topic.
    pub depth: Option<usize>,
    /// Its stamp, nanoseconds.
    pub depth_stamp_ns: Option<i128>,
    /// The intrinsics.
    pub camera: Option<CameraIntrinsics>,
    /// Why the frame has no 3D results, when it cannot have them.
    pub missing_3d: Option<String>,
}

/// The frames of a recording and how to build them.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The topics.
    pub topics: Topics,
    /// One per colour message, in file order.
    pub frames: Vec<PlannedFrame>,
    depth_count: usize,
    kinds: HashMap<String, MessageKind>,
    shared_topics: Arc<Topics>,
}

/// `SSSSSSSSSS_NNNNNNNNN`: sorts in time, and has no `.` that a file extension would replace.
pub fn stamp_key(ns: i128) -> String {
    let (sec, nsec) = (ns.div_euclid(1_000_000_000), ns.rem_euclid(1_000_000_000));
    format!("{sec:010}_{nsec:09}")
}

impl Plan {
    fn new(
        topics: &Topics,
        rgb: Vec<(i128, String)>,
        depth_stamps: Vec<i128>,
        cameras: Vec<(i128, CameraIntrinsics)>,
        default_camera: Option<CameraIntrinsics>,
        kinds: HashMap<String, MessageKind>,
    ) -> Self {
        let mut by_stamp: Vec<usize> = (0..depth_stamps.len()).collect();
        by_stamp.sort_by_key(|&j| depth_stamps[j]);
        let nearest = |t: i128| -> Option<usize> {
            let at = by_stamp.partition_point(|&j| depth_stamps[j] < t);
            [at.checked_sub(1), Some(at)]
                .into_iter()
                .flatten()
                .filter_map(|k| by_stamp.get(k).copied())
                .min_by_key(|&j| (depth_stamps[j] - t).abs())
        };
        let mut seen: HashMap<String, usize> = HashMap::new();
        let frames = rgb
            .into_iter()
            .map(|(stamp_ns, frame_id)| {
                let mut key = stamp_key(stamp_ns);
                let n = seen.entry(key.clone()).or_insert(0);
                *n += 1;
                if *n > 1 {
                    key = format!("{key}#{n}");
                }
                let near = nearest(stamp_ns);
                let depth = near.filter(|&j| (depth_stamps[j] - stamp_ns).abs() <= topics.tolerance_ns);
                let camera = cameras
                    .iter()
                    .min_by_key(|(t, _)| (t - stamp_ns).abs())
                    .map(|(_, c)| *c)
                    .or(default_camera);
                let missing_3d = missing_3d(topics, near.map(|j| depth_stamps[j] - stamp_ns), depth, camera);
                PlannedFrame {
                    key,
                    stamp_ns,
                    frame_id,
                    depth_stamp_ns: depth.map(|j| depth_stamps[j]),
                    depth,
                    camera,
                    missing_3d,
                }
            })
            .collect();
        Self {
            topics: topics.clone(),
            frames,
            depth_count: depth_stamps.len(),
            kinds,
            shared_topics: Arc::new(topics.clone()),
        }
    }

    /// The frame `i` with its messages' bytes.
    fn raw(&self, i: usize, rgb: Vec<u8>, depth: Option<Arc<Vec<u8>>>) -> RawFrame {
        let kind =
            |t: Option<&String>| t.and_then(|t| self.kinds.get(t)).copied().unwrap_or(MessageKind::Image);
        RawFrame {
            planned: self.frames[i].clone(),
            topics: Arc::clone(&self.shared_topics),
            rgb_kind: kind(Some(&self.topics.rgb)),
            rgb,
            depth_kind: kind(self.topics.depth.as_ref()),
            depth,
        }
    }
}

/// Why a frame cannot have 3D results, naming what is missing (`offset_ns`: the nearest
/// depth stamp's distance, when there is one).
fn missing_3d(
    topics: &Topics,
    offset_ns: Option<i128>,
    depth: Option<usize>,
    camera: Option<CameraIntrinsics>,
) -> Option<String> {
    let tol_ms = topics.tolerance_ns as f64 / 1e6;
    match (&topics.depth, depth, camera) {
        (None, _, _) => Some("no depth topic given (--depth-topic)".to_string()),
        (Some(t), None, _) => Some(match offset_ns {
            Some(d) => format!(
                "no depth message on {t} within {tol_ms} ms of this frame's stamp (the nearest is {:.1} ms away)",
                d.abs() as f64 / 1e6
            ),
            None => format!("no depth messages on {t}"),
        }),
        (Some(_), Some(_), None) => {
            Some("no camera intrinsics (no message on --camera-info-topic, and no --camera file)".to_string())
        }
        _ => None,
    }
}

/// A planned frame with its undecoded messages.
pub struct RawFrame {
    /// The plan of the frame.
    pub planned: PlannedFrame,
    topics: Arc<Topics>,
    rgb_kind: MessageKind,
    rgb: Vec<u8>,
    depth_kind: MessageKind,
    depth: Option<Arc<Vec<u8>>>,
}

impl RawFrame {
    /// The colour topic.
    pub fn rgb_topic(&self) -> &str {
        &self.topics.rgb
    }

    /// The depth topic, when there is one.
    pub fn depth_topic(&self) -> Option<&str> {
        self.topics.depth.as_deref()
    }

    /// Decodes colour and depth and builds the frame (the timestamp is the colour stamp).
    pub fn decode(&self) -> Result<Frame, String> {
        let (_, rgb) = ros::colour(self.rgb_kind, &self.rgb).map_err(|e| format!("colour: {e}"))?;
        let camera = self.planned.camera;
        let depth = match (&self.depth, camera) {
            (Some(bytes), Some(cam)) => Some(
                ros::depth(self.depth_kind, bytes, cam.depth_scale).map_err(|e| format!("depth: {e}"))?.1,
            ),
            _ => None,
        };
        let camera = camera.map(input::check_camera).transpose().map_err(|e| format!("camera info: {e}"))?;
        let frame = input::frame(rgb, depth, camera).map_err(|e| e.to_string())?;
        Ok(frame.with_timestamp(Some(self.planned.stamp_ns as f64 / 1e9)))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn topics(tolerance_ms: i128) -> Topics {
        Topics {
            rgb: "/c".into(),
            depth: Some("/d".into()),
            camera_info: Some("/i".into()),
            tolerance_ns: tolerance_ms * 1_000_000,
        }
    }

    const CAM: CameraIntrinsics =
        CameraIntrinsics { fx: 600.0, fy: 600.0, cx: 320.0, cy: 240.0, depth_scale: 0.001 };

    #[test]
    fn colour_pairs_with_the_nearest_depth_within_the_tolerance() {
        let ms = |v: i128| v * 1_000_000;
        let rgb = vec![
            (ms(1000), "cam".to_string()),
            (ms(1100), "cam".into()),
            (ms(1200), "cam".into()),
            (ms(1200), "cam".into()),
        ];
        // Depth out of order in the file; 1100 has depth 25 ms away (beyond 20 ms).
        let depth = vec![ms(1205), ms(1003), ms(1125)];
        let plan = Plan::new(&topics(20), rgb, depth, vec![(ms(900), CAM)], None, HashMap::new());
        let f = &plan.frames;
        assert_eq!(f[0].depth, Some(1));
        assert_eq!(f[0].key, "0000000001_000000000");
        assert_eq!(f[1].depth, None);
        let why = f[1].missing_3d.as_deref().unwrap();
        assert!(why.contains("within 20 ms") && why.contains("25.0 ms away"), "{why}");
        assert_eq!((f[2].depth, f[2].depth_stamp_ns), (Some(0), Some(ms(1205))));
        // A repeated stamp gets its own key.
        assert_eq!(f[3].key, "0000000001_200000000#2");
        assert!(f.iter().all(|f| f.camera == Some(CAM)));
        assert!(f[0].missing_3d.is_none());
    }

    #[test]
    fn missing_camera_and_depth_topic_are_named() {
        let plan = Plan::new(&topics(20), vec![(5, "cam".into())], vec![5], vec![], None, HashMap::new());
        assert!(plan.frames[0].missing_3d.as_deref().unwrap().starts_with("no camera intrinsics"));
        let no_depth = Topics { depth: None, ..topics(20) };
        let plan = Plan::new(&no_depth, vec![(5, "cam".into())], vec![], vec![], Some(CAM), HashMap::new());
        assert!(plan.frames[0].missing_3d.as_deref().unwrap().contains("--depth-topic"));
        assert_eq!(stamp_key(-1), "-000000001_999999999");
    }
}

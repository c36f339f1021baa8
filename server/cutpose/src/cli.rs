//! The command line: one clap parser, every flag also an environment variable
//! `CUTPOSE_…`, converted to plain configs before it goes inward.

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};
use cutpose_core::pipeline::PipelineKind;
use cutpose_engine::{EngineOptions, Provider};

/// cutpose — 6D cut poses for fruit-harvesting robots, from RGB-D frames and ONNX models.
#[derive(Debug, Parser)]
#[command(name = "cutpose", version, about)]
pub struct Cli {
    /// Path to libonnxruntime.so (else ORT_DYLIB_PATH, then the project's .venv, then the system).
    #[arg(long, env = "CUTPOSE_ORT_LIB", global = true)]
    pub ort_lib: Option<PathBuf>,
    /// Log filter (tracing-subscriber syntax), e.g. `info` or `cutpose=debug`.
    #[arg(long, env = "CUTPOSE_LOG", default_value = "info", global = true)]
    pub log: String,
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Serve HTTP (and gRPC) on a model repository.
    Serve(ServeArgs),
    /// Score a folder of images (batch pipeline, optional ground truth); `score merge` joins shards.
    Score(ScoreCommand),
    /// Train P4's colour classifier (linear SVM) from labelled samples.
    TrainSvm(crate::train_svm::TrainSvmArgs),
    /// Phenotype a greenhouse row (pipeline P5): fruit, trusses, plots from a row's images;
    /// `--rows` a folder of rows, `--shard I/N` a share of them, `phenotype merge` joins shards.
    Phenotype(PhenotypeCommand),
    /// Inspect a model repository.
    Models {
        /// list | check
        #[command(subcommand)]
        command: ModelsCommand,
    },
}

/// Engine settings shared by `serve` and `score`.
#[derive(Debug, Clone, Args)]
pub struct EngineArgs {
    /// Intra-op threads per ONNX Runtime session. 0 with `--workers` 0 (the default): adaptive,
    /// per model one session on every core for a request that runs alone and one
    /// one-thread session per core for requests side by side; 0 with `--workers` set: ONNX
    /// Runtime's default (one per core).
    #[arg(long, env = "CUTPOSE_INTRA_THREADS", default_value_t = 0)]
    pub intra_threads: usize,
    /// Session workers per model; setting it (or `--intra-threads`) fixes the sessions
    /// instead of the adaptive default (0).
    #[arg(long, env = "CUTPOSE_WORKERS", default_value_t = 0)]
    pub workers: usize,
    /// Execution provider: cpu or cuda (falls back to cpu, and says so, when unavailable).
    #[arg(long, env = "CUTPOSE_PROVIDER", default_value = "cpu", value_parser = str::parse::<Provider>)]
    pub provider: Provider,
    /// Largest batch the engine assembles from queued requests of one model.
    #[arg(long, env = "CUTPOSE_MAX_BATCH", default_value_t = 16)]
    pub max_batch: usize,
    /// How long a worker waits for more requests to batch, microseconds (0 = take what is queued).
    #[arg(long, env = "CUTPOSE_MAX_QUEUE_DELAY_US", default_value_t = 0)]
    pub max_queue_delay_us: u64,
    /// Requests queued per model before the engine refuses more.
    #[arg(long, env = "CUTPOSE_QUEUE_CAPACITY", default_value_t = 64)]
    pub queue_capacity: usize,
    /// ONNX Runtime's CPU memory arena and memory patterns (`true`|`false`): on, each session
    /// keeps the peak memory of every batch shape it has run; off (the default), tensors come
    /// from the process allocator (jemalloc) per run, which measured both faster and smaller.
    #[arg(long, env = "CUTPOSE_ORT_ARENA", default_value_t = EngineOptions::default().cpu_arena, action = clap::ArgAction::Set)]
    pub ort_arena: bool,
}

/// `cutpose serve`.
#[derive(Debug, Clone, Args)]
pub struct ServeArgs {
    /// HTTP listen address.
    #[arg(long, env = "CUTPOSE_HTTP", default_value = "127.0.0.1:8080")]
    pub http: SocketAddr,
    /// gRPC listen address.
    #[arg(long, env = "CUTPOSE_GRPC", default_value = "127.0.0.1:50051")]
    pub grpc: SocketAddr,
    /// Model repository folder (holding manifest.toml).
    #[arg(long, env = "CUTPOSE_MODELS", default_value = "models")]
    pub models: PathBuf,
    /// Requests processed at once; more are answered 429.
    #[arg(long, env = "CUTPOSE_MAX_IN_FLIGHT", default_value_t = 8)]
    pub max_in_flight: usize,
    /// Deadline of one request, seconds.
    #[arg(long, env = "CUTPOSE_REQUEST_TIMEOUT_S", default_value_t = 30.0)]
    pub request_timeout_s: f64,
    /// Largest request body, MiB.
    #[arg(long, env = "CUTPOSE_MAX_BODY_MIB", default_value_t = 32)]
    pub max_body_mib: usize,
    /// Largest colour or depth image, pixels: larger ones are refused (413) from their
    /// header, before decoding. The default, 4096×2048, keeps 8 decoded frames under ~1 GiB.
    #[arg(long, env = "CUTPOSE_MAX_IMAGE_PIXELS", default_value_t = crate::budget::DEFAULT_MAX_IMAGE_PIXELS)]
    pub max_image_pixels: u64,
    /// Longest pause while a request body arrives, seconds: then the request is dropped (408).
    #[arg(long, env = "CUTPOSE_BODY_IDLE_TIMEOUT_S", default_value_t = 10.0)]
    pub body_idle_timeout_s: f64,
    /// Time a connection has to send a request's headers, seconds, counted from when it
    /// opens or its previous response went out (so also the keep-alive idle timeout); on
    /// the gRPC port, the time to its first byte.
    #[arg(long, env = "CUTPOSE_HEADER_READ_TIMEOUT_S", default_value_t = 10.0)]
    pub header_read_timeout_s: f64,
    /// Open connections, HTTP and gRPC together (lowered to the file-descriptor limit less
    /// 64). At the cap a new connection closes the oldest one with no request in progress.
    #[arg(long, env = "CUTPOSE_MAX_CONNECTIONS", default_value_t = 1024)]
    pub max_connections: usize,
    /// On SIGTERM or Ctrl-C, how long requests in flight may take to finish, seconds; what
    /// is left then is closed and the server exits 0. A second signal exits at once.
    #[arg(long, env = "CUTPOSE_SHUTDOWN_GRACE_S", default_value_t = 10.0)]
    pub shutdown_grace_s: f64,
    /// Engine settings.
    #[command(flatten)]
    pub engine: EngineArgs,
}

/// `cutpose score …` (a scoring run) or `cutpose score merge …`.
#[derive(Debug, Clone, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct ScoreCommand {
    /// `merge`; without it, a scoring run.
    #[command(subcommand)]
    pub action: Option<ScoreAction>,
    /// The scoring run.
    #[command(flatten)]
    pub run: ScoreArgs,
}

/// What `cutpose score` does besides scoring.
#[derive(Debug, Clone, Subcommand)]
pub enum ScoreAction {
    /// Merge the output folders of `score --shard 0/N … N-1/N` into one, as an unsharded run.
    Merge(MergeArgs),
}

/// `cutpose score merge`.
#[derive(Debug, Clone, Args)]
pub struct MergeArgs {
    /// The shards' output folders, one for each of 0..N.
    #[arg(required = true, num_args = 1..)]
    pub shards: Vec<PathBuf>,
    /// Output folder of the merged run.
    #[arg(long, env = "CUTPOSE_OUT")]
    pub out: PathBuf,
    /// Ground truth, as for `score --gt`: metrics over the union of the shards.
    #[arg(long, env = "CUTPOSE_GT")]
    pub gt: Option<PathBuf>,
    /// Write Ultralytics-style labels/<stem>.txt.
    #[arg(long)]
    pub save_txt: bool,
    /// TrueType font for plot text.
    #[arg(long, env = "CUTPOSE_FONT")]
    pub font: Option<PathBuf>,
    /// Frame rate of the sequence, Hz, as for `score --fps`.
    #[arg(long, env = "CUTPOSE_FPS", default_value_t = 30.0)]
    pub fps: f64,
}

/// `cutpose score`.
#[derive(Debug, Clone, Args)]
pub struct ScoreArgs {
    /// Images: a folder (searched recursively), a glob, or a text file listing paths
    /// (required unless the command is `merge`).
    pub source: Option<String>,
    /// Output folder (re-running with the same folder resumes).
    #[arg(long, env = "CUTPOSE_OUT", default_value = "runs/score")]
    pub out: PathBuf,
    /// Model repository folder.
    #[arg(long, env = "CUTPOSE_MODELS", default_value = "models")]
    pub models: PathBuf,
    /// Pipeline: tomato or grape.
    #[arg(long, env = "CUTPOSE_PIPELINE", default_value = "tomato", value_parser = str::parse::<PipelineKind>)]
    pub pipeline: PipelineKind,
    /// Camera intrinsics JSON for every frame (a `<stem>_camera.json` beside a frame wins).
    #[arg(long, env = "CUTPOSE_CAMERA")]
    pub camera: Option<PathBuf>,
    /// Ground truth: a folder of YOLO txt / Labelme JSON files, or a COCO JSON file.
    #[arg(long, env = "CUTPOSE_GT")]
    pub gt: Option<PathBuf>,
    /// Detection confidence threshold.
    #[arg(long, env = "CUTPOSE_CONF")]
    pub conf: Option<f32>,
    /// Write Ultralytics-style labels/<stem>.txt.
    #[arg(long)]
    pub save_txt: bool,
    /// Write annotated images to images/<key>.jpg (boxes, keypoints, skeleton, cut-pose axes).
    #[arg(long)]
    pub save_images: bool,
    /// TrueType font for plot and image text (default: DejaVu Sans where installed; without
    /// a font, plots and images are drawn without text).
    #[arg(long, env = "CUTPOSE_FONT")]
    pub font: Option<PathBuf>,
    /// Images per batch; 0 (the default): 1 on the CPU provider, 8 on an accelerator. On a
    /// CPU a batch of 8 frames ran no faster than single frames side by side and held about
    /// 350 MB more activations (docs/benchmarks.md, "cutpose score vs a Python loop").
    #[arg(long, env = "CUTPOSE_BATCH", default_value_t = 0)]
    pub batch: usize,
    /// Batches in the pipeline at once; 0 (the default): as many as the engine runs side by
    /// side (`--workers`; without engine flags `score` opens one one-thread session per core
    /// and keeps a batch on each).
    #[arg(long, env = "CUTPOSE_BATCHES_IN_FLIGHT", default_value_t = 0)]
    pub batches_in_flight: usize,
    /// Frame rate of the sequence, Hz: frames in key order are taken 1/fps apart when
    /// `tracks.csv` follows targets across frames (tracking, grape selection, low-pass).
    #[arg(long, env = "CUTPOSE_FPS", default_value_t = 30.0)]
    pub fps: f64,
    /// Recordings (an .mcap file or a rosbag2 folder in MCAP storage): the colour topic,
    /// sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8, mono8) or CompressedImage.
    #[arg(long, env = "CUTPOSE_RGB_TOPIC")]
    pub rgb_topic: Option<String>,
    /// Recordings: the aligned depth topic, sensor_msgs/Image (16UC1 mm, 32FC1 m) or
    /// compressed depth.
    #[arg(long, env = "CUTPOSE_DEPTH_TOPIC")]
    pub depth_topic: Option<String>,
    /// Recordings: the sensor_msgs/CameraInfo topic of the colour camera (else --camera).
    #[arg(long, env = "CUTPOSE_CAMERA_INFO_TOPIC")]
    pub camera_info_topic: Option<String>,
    /// Recordings: colour and depth pair when their stamps are at most this far apart, ms.
    #[arg(long, env = "CUTPOSE_SYNC_TOLERANCE_MS", default_value_t = 20.0)]
    pub sync_tolerance_ms: f64,
    /// Score only shard I of N (`0/3`, `1/3`, `2/3`): the frames whose key's FNV-1a hash is
    /// I mod N. Each shard gets its own --out; `score merge` joins them.
    #[arg(long, env = "CUTPOSE_SHARD", value_parser = str::parse::<crate::shard::Shard>)]
    pub shard: Option<crate::shard::Shard>,
    /// Engine settings.
    #[command(flatten)]
    pub engine: EngineArgs,
}

/// `cutpose phenotype …` (a run) or `cutpose phenotype merge …`.
#[derive(Debug, Clone, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct PhenotypeCommand {
    /// `merge`; without it, a run.
    #[command(subcommand)]
    pub action: Option<PhenotypeAction>,
    /// The run.
    #[command(flatten)]
    pub run: PhenotypeArgs,
}

/// What `cutpose phenotype` does besides phenotyping.
#[derive(Debug, Clone, Subcommand)]
pub enum PhenotypeAction {
    /// Merge the output folders of `phenotype --rows --shard 0/N … N-1/N` into one, as an
    /// unsharded run.
    Merge(PhenotypeMergeArgs),
}

/// `cutpose phenotype merge`.
#[derive(Debug, Clone, Args)]
pub struct PhenotypeMergeArgs {
    /// The shards' output folders, one for each of 0..N.
    #[arg(required = true, num_args = 1..)]
    pub shards: Vec<PathBuf>,
    /// Output folder of the merged run.
    #[arg(long, env = "CUTPOSE_OUT")]
    pub out: PathBuf,
}

/// `cutpose phenotype`.
#[derive(Debug, Clone, Args)]
pub struct PhenotypeArgs {
    /// The row's folder: RGB images named by --pattern, `<stem>_depth.png` beside each; with
    /// `--rows`, a folder of such row folders (required unless the command is `merge`).
    pub rowdir: Option<PathBuf>,
    /// Output folder (re-running with the same folder resumes); with `--rows`, each row's
    /// outputs go to OUT/<row>/ and the summary over the rows to OUT/.
    #[arg(long, env = "CUTPOSE_OUT", default_value = "runs/phenotype")]
    pub out: PathBuf,
    /// Model repository folder (with a [pipelines.phenotype] table).
    #[arg(long, env = "CUTPOSE_MODELS", default_value = "models")]
    pub models: PathBuf,
    /// ROWDIR is a folder of rows: each subfolder is one row, keyed by its name.
    #[arg(long)]
    pub rows: bool,
    /// With `--rows`: phenotype only shard I of N (`0/3`, `1/3`, `2/3`), the rows whose
    /// name's FNV-1a hash is I mod N. Each shard gets its own --out; `phenotype merge` joins them.
    #[arg(long, env = "CUTPOSE_SHARD", value_parser = str::parse::<crate::shard::Shard>, requires = "rows")]
    pub shard: Option<crate::shard::Shard>,
    /// The same row after harvest: trusses missing there are harvested. With `--rows`, a
    /// folder of post-harvest rows named as the rows (a row without one has no harvest).
    #[arg(long)]
    pub post: Option<PathBuf>,
    /// Plot weights, CSV `plot,weight` (with `--rows`: `row,plot,weight`): Pearson's r
    /// against the plot mean radius.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// File-name pattern with {time}, {camera}, {odometer} (mm), {skip}.
    #[arg(long, default_value = cutpose_core::phenotype::names::DEFAULT_PATTERN)]
    pub pattern: String,
    /// Height of each camera index, mm (seed 002: 930, 1630, 2300, 3000).
    #[arg(long, value_delimiter = ',', default_value = "930,1630,2300,3000")]
    pub camera_heights: Vec<f64>,
    /// Camera indices kept (seed 002 discards the top camera).
    #[arg(long, value_delimiter = ',', default_value = "0,1,2")]
    pub cameras: Vec<u32>,
    /// Camera intrinsics JSON for every image (a `<stem>_camera.json` or `camera.json` beside it wins).
    #[arg(long, env = "CUTPOSE_CAMERA")]
    pub camera: Option<PathBuf>,
    /// Distance from the cameras to the plants, metres (for the registration predictions).
    #[arg(long, default_value_t = 0.5)]
    pub plant_distance_m: f64,
    /// Front-row gate: nearest fruit depth kept, metres.
    #[arg(long, default_value_t = 0.2)]
    pub depth_min_m: f64,
    /// Front-row gate: farthest fruit depth kept, metres.
    #[arg(long, default_value_t = 0.9)]
    pub depth_max_m: f64,
    /// Registration search half-window around the prediction, mm at the plants.
    #[arg(long, default_value_t = 50.0)]
    pub search_mm: f64,
    /// Stops used for the vertical registration (median applied to all).
    #[arg(long, default_value_t = 16)]
    pub vertical_subset: usize,
    /// Longest side of the registration images, pixels.
    #[arg(long, default_value_t = 640)]
    pub registration_max_side: u32,
    /// Images of one stop have odometer readings within this, mm.
    #[arg(long, default_value_t = 100.0)]
    pub stop_tolerance_mm: f64,
    /// Ribbon sightings closer than this along the row are one ribbon, mm.
    #[arg(long, default_value_t = 150.0)]
    pub ribbon_merge_mm: f64,
    /// TrueType font for chart text.
    #[arg(long, env = "CUTPOSE_FONT")]
    pub font: Option<PathBuf>,
    /// Images per engine run.
    #[arg(long, env = "CUTPOSE_BATCH", default_value_t = 8)]
    pub batch: usize,
    /// Engine settings.
    #[command(flatten)]
    pub engine: EngineArgs,
}

/// `cutpose models …`.
#[derive(Debug, Subcommand)]
pub enum ModelsCommand {
    /// List every model: name, role, format, inputs and outputs, provider.
    List {
        /// Model repository folder.
        #[arg(default_value = "models")]
        repo: PathBuf,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Exit 0 when every model loads and matches its declared contract (one line per model).
    Check {
        /// Model repository folder.
        #[arg(default_value = "models")]
        repo: PathBuf,
    },
}

/// Whether log lines carry ANSI colour: only when stderr is a terminal, and never when
/// `NO_COLOR` is set to a non-empty value (<https://no-color.org>).
pub fn log_colour(stderr_is_terminal: bool, no_color: Option<&std::ffi::OsStr>) -> bool {
    stderr_is_terminal && no_color.is_none_or(|v| v.is_empty())
}

#[cfg(test)]
mod colour_tests {
    use super::log_colour;
    use std::ffi::OsStr;

    #[test]
    fn colour_only_on_a_terminal_without_no_color() {
        assert!(log_colour(true, None));
        assert!(log_colour(true, Some(OsStr::new(""))));
        assert!(!log_colour(true, Some(OsStr::new("1"))));
        assert!(!log_colour(false, None));
    }
}

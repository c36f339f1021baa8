//! `cutpose score`: run a pipeline over a folder of images, resumably, with every core busy,
//! and write per-frame JSON Lines, a per-target CSV, COCO predictions and (optionally)
//! Ultralytics labels and metrics against ground truth.
//!
//! # Layout
//! - [`cloud`] — the tomato-cloud pipeline over point clouds or RGB-D frames.
//! - [`source`] — which files, the depth pairing rule, the camera of each frame.
//! - [`frames`] — the run's frames, from files or a robot recording, decoded on every core.
//! - [`batches`] — the decode pool, batches through the engine and the progress bar
//!   (`phenotype` takes its images the same way).
//! - [`journal`] — the resumable JSON Lines journal and atomic writes.
//! - [`outputs`] — CSV, labels, COCO predictions, tracks across the frame sequence, all
//!   derived from the journal.
//! - [`gt`] — ground truth (COCO, YOLO, Labelme) paired with the frames, for `--gt`.
//! - [`plots`] — `plots/*.png` after `--gt`: precision–recall curves, cut-pose error
//!   histograms.
//! - [`annotate`] — `images/*.jpg` for `--save-images`, drawn during the run.
//! - [`fonts`] — the font both draw their text with (or none).
//! - [`shard`] — `--shard I/N` (which frames) and `score merge` (the union of the shards).
//!
//! Decoding runs on one thread per core feeding a bounded queue; the pipeline takes up to
//! `--batch` decoded frames at a time so each model runs once per batch, with as many
//! batches in flight as the engine runs side by side (one per core by default), so that
//! its one-thread sessions all have work.

pub mod annotate;
pub mod batches;
pub mod cloud;
pub mod fonts;
pub mod frames;
pub mod gt;
pub mod journal;
pub mod outputs;
pub mod plots;
pub mod shard;
pub mod source;

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use cutpose_core::apple::{AppleParams, Obstacle};
use cutpose_core::boxes::NmsParams;
use cutpose_core::frame::Frame;
use cutpose_core::grape::GrapeConfig;
use cutpose_core::pipeline::apple::{AppleModels, AppleRunParams, run_apple};
use cutpose_core::pipeline::grape::{GrapeModels, run_grape};
use cutpose_core::pipeline::tomato::{TomatoModels, TomatoParams, run_tomato_batch};
use cutpose_core::pipeline::{ModelChoice, PipelineKind, PipelineModels, Timings};
use cutpose_core::target::Target;
use cutpose_engine::OrtEngine;
use indicatif::ProgressBar;

use crate::cli::{MergeArgs, ScoreAction, ScoreArgs, ScoreCommand};
use crate::input;
use crate::service::Catalog;
use journal::{FrameRecord, Journal};
use source::FrameSource;

use frames::{FrameMeta, Input};

/// What a pipeline returns for one frame: its targets and (apple) its obstacle boxes.
type Scored = (Vec<Target>, Vec<Obstacle>);

pub(crate) fn read_frame(src: &FrameSource) -> Result<Frame, String> {
    let rgb_bytes = std::fs::read(&src.rgb).map_err(|e| format!("{}: {e}", src.rgb.display()))?;
    let rgb = input::decode_rgb(&rgb_bytes).map_err(|e| format!("{}: {e}", src.rgb.display()))?;
    let camera = match &src.camera {
        Some(p) => {
            let bytes = std::fs::read(p).map_err(|e| format!("{}: {e}", p.display()))?;
            Some(input::parse_camera(&bytes).map_err(|e| format!("{}: {e}", p.display()))?)
        }
        None => None,
    };
    let depth = match (&src.depth, camera) {
        (Some(p), Some(cam)) => {
            let bytes = std::fs::read(p).map_err(|e| format!("{}: {e}", p.display()))?;
            Some(
                input::decode_depth(&bytes, None, cam.depth_scale)
                    .map_err(|e| format!("{}: {e}", p.display()))?,
            )
        }
        _ => None,
    };
    input::frame(rgb, depth, camera).map_err(|e| e.to_string())
}

/// The pipeline a scoring run uses, with its models and parameters.
enum Pipeline<'a> {
    /// P1: all frames of a batch share one detector run and one keypoint run.
    Tomato(TomatoModels<'a>, TomatoParams),
    /// P2: frame by frame (one detector run, one segmentation run over all clusters).
    Grape(GrapeModels<'a>, NmsParams, GrapeConfig),
    /// P3: frame by frame (detector, frame-wide branch segmentation, fruit models, octree).
    Apple(AppleModels<'a>, AppleRunParams),
}

impl Pipeline<'_> {
    fn run(
        &self,
        frames: &[&Frame],
        engine: &OrtEngine,
        timings: &mut Timings,
    ) -> anyhow::Result<Vec<Scored>> {
        let no_obstacles = |t: Vec<Vec<Target>>| t.into_iter().map(|t| (t, Vec::new())).collect();
        let result = match self {
            Pipeline::Tomato(models, params) => {
                run_tomato_batch(frames, models, params, engine, timings).map(no_obstacles)
            }
            Pipeline::Grape(models, nms, params) => frames
                .iter()
                .map(|f| run_grape(f, models, *nms, params, None, engine, timings))
                .collect::<Result<Vec<_>, _>>()
                .map(no_obstacles),
            Pipeline::Apple(models, params) => frames
                .iter()
                .map(|f| run_apple(f, models, params, engine, timings).map(|o| (o.targets, o.obstacles)))
                .collect(),
        };
        result.map_err(|e| anyhow::anyhow!("pipeline failed: {e}"))
    }

    /// Class names and keypoint names of the predictions.
    fn names(&self) -> (&[String], &[String]) {
        match self {
            Pipeline::Tomato(m, _) => (
                &m.detector.class_names,
                m.keypoints.map_or(&m.detector.keypoint_names, |k| &k.keypoint_names),
            ),
            Pipeline::Grape(m, _, _) => (&m.detector.class_names, &[]),
            Pipeline::Apple(m, _) => (&m.detector.class_names, &[]),
        }
    }
}

impl<'a> Pipeline<'a> {
    /// The run's pipeline from the one resolver the service uses, with `--conf` on top.
    fn resolve(catalog: &'a Catalog, kind: PipelineKind, conf: Option<f32>) -> anyhow::Result<Self> {
        let models = catalog.resolve(kind, &ModelChoice::default()).map_err(|e| anyhow::anyhow!("{e}"))?;
        Ok(match models {
            PipelineModels::Tomato(models) => {
                let mut params = TomatoParams::for_models(&models);
                if let Some(c) = conf {
                    params.nms.conf = c;
                }
                Pipeline::Tomato(models, params)
            }
            PipelineModels::Grape(models) => {
                let mut nms = models.detector.nms;
                if let Some(c) = conf {
                    nms.conf = c;
                }
                Pipeline::Grape(models, nms, GrapeConfig::default())
            }
            PipelineModels::Apple(models) => {
                let mut nms = models.detector.nms;
                if let Some(c) = conf {
                    nms.conf = c;
                }
                Pipeline::Apple(
                    models,
                    AppleRunParams { nms, apple: AppleParams::default(), base_from_camera: None },
                )
            }
            PipelineModels::Phenotype(_) => {
                anyhow::bail!("the phenotype pipeline scores whole rows: run `cutpose phenotype ROWDIR`")
            }
            PipelineModels::TomatoCloud(_) => {
                anyhow::bail!("the tomato-cloud pipeline is scored by `score::cloud`, not frame batches")
            }
        })
    }
}

/// The default camera of a recording's frames: `--camera`, read once.
fn default_camera(args: &ScoreArgs) -> anyhow::Result<Option<cutpose_core::camera::CameraIntrinsics>> {
    args.camera
        .as_ref()
        .map(|p| -> anyhow::Result<_> {
            let bytes = std::fs::read(p).with_context(|| format!("reading {}", p.display()))?;
            input::parse_camera(&bytes).with_context(|| format!("{}", p.display()))
        })
        .transpose()
}

/// Runs `cutpose score …` or `cutpose score merge …`.
pub fn dispatch(cmd: ScoreCommand, ort_lib: Option<PathBuf>) -> anyhow::Result<ExitCode> {
    match cmd.action {
        Some(ScoreAction::Merge(args)) => merge(&args),
        None => run(cmd.run, ort_lib),
    }
}

/// Runs `cutpose score`.
pub fn run(args: ScoreArgs, ort_lib: Option<PathBuf>) -> anyhow::Result<ExitCode> {
    if args.pipeline == PipelineKind::TomatoCloud {
        return cloud::run(&args, ort_lib);
    }
    let started = Instant::now();
    let (frames, source_frames) = open_source(&args)?;
    let keys = frames.keys();
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    if args.save_images || args.gt.is_some() {
        fonts::init(args.font.as_deref());
    }
    let images_dir = args.save_images.then(|| args.out.join("images"));
    let journal_path = args.out.join("frames.jsonl");
    let (mut journal, done) = Journal::<FrameRecord>::open(&journal_path)?;
    let done_keys: HashSet<String> = done.iter().map(|r| r.frame.clone()).collect();
    let todo = keys.iter().filter(|k| !done_keys.contains(**k)).count();

    // Batches side by side keep every session busy: one one-thread session per core.
    let opts = crate::serve::engine_options(&args.engine, ort_lib)?.for_throughput();
    let (engine, catalog) = crate::serve::load_for(&args.models, &opts, args.pipeline)?;
    let pipeline = Pipeline::resolve(&catalog, args.pipeline, args.conf)?;
    if let Some(s) = args.shard {
        let info = shard::ShardInfo::new(s, source_frames, keys.len(), args.pipeline, pipeline.names());
        shard::write_info(&args.out, &info)?;
    }

    let bar = batches::progress_bar(keys.len(), None);
    bar.set_position((keys.len() - todo) as u64);
    // As many batches in flight as the engine runs side by side (one per core by default).
    let lanes = match args.batches_in_flight {
        0 => opts.session_plan().side_by_side(),
        n => n,
    };
    let scoring =
        Scoring { pipeline: &pipeline, engine: &engine, lanes, images_dir: images_dir.as_deref(), bar: &bar };
    let batch = match args.batch {
        0 => opts.frames_per_batch(),
        n => n,
    };
    let counts = scoring.score(&frames, &done_keys, &mut journal, batch)?;
    bar.finish_and_clear();

    write_run_outputs(&args, &frames, &journal_path, pipeline.names(), images_dir.as_deref())?;
    let scored = todo;
    let elapsed = started.elapsed().as_secs_f64();
    println!(
        "scored {scored} new frames ({} already done, {} skipped), {} targets in {elapsed:.1}s \
         ({:.1} images/s); results in {}",
        done_keys.len(),
        counts.failed,
        counts.targets,
        scored as f64 / elapsed.max(1e-9),
        args.out.display()
    );
    engine.shutdown();
    Ok(ExitCode::SUCCESS)
}

/// The run's frames (`SOURCE`, then `--shard`) and how many the source holds.
fn open_source(args: &ScoreArgs) -> anyhow::Result<(Input, usize)> {
    let src = args.source.as_deref().context("score needs a SOURCE (see `cutpose score --help`)")?;
    let mut frames =
        Input::open(src, args, default_camera(args)?).with_context(|| format!("reading source {src}"))?;
    let source_frames = frames.keys().len();
    if source_frames == 0 {
        anyhow::bail!("no images found in {src}");
    }
    if let Some(s) = args.shard {
        frames.shard(s)?;
    }
    Ok((frames, source_frames))
}

/// The scoring pass: the pipeline and engine every batch runs on, where annotated images
/// go (`--save-images`), the bar that counts frames.
struct Scoring<'a> {
    pipeline: &'a Pipeline<'a>,
    engine: &'a OrtEngine,
    /// Batches in flight at once ([`batches::for_each_batch_in_lanes`]).
    lanes: usize,
    images_dir: Option<&'a Path>,
    bar: &'a ProgressBar,
}

/// What the scoring pass counted.
#[derive(Debug, Default)]
struct PassCounts {
    /// Frames that could not be read.
    failed: usize,
    /// Targets found.
    targets: usize,
}

impl Scoring<'_> {
    /// Scores every frame of `frames` not in `done`, decoded on every core and `batch` at a
    /// time through the pipeline (`lanes` batches side by side), each appended to `journal`
    /// as it is done.
    fn score(
        &self,
        frames: &Input,
        done: &HashSet<String>,
        journal: &mut Journal<FrameRecord>,
        batch: usize,
    ) -> anyhow::Result<PassCounts> {
        let (tx, rx) = batches::decoded_queue::<FrameMeta>(batch, self.lanes);
        let mut counts = PassCounts::default();
        std::thread::scope(|scope| -> anyhow::Result<()> {
            let reader = frames.spawn(scope, done, batches::decoders(), tx);
            batches::for_each_batch_in_lanes(
                rx,
                batch,
                self.lanes,
                |ok| self.pipeline.run(ok, self.engine, &mut Timings::default()),
                |meta, frame| {
                    journal.append(&self.record(meta, frame, &mut counts)?)?;
                    self.bar.inc(1);
                    Ok(())
                },
            )?;
            match reader.map(|h| h.join()) {
                Some(Ok(result)) => result.context("reading the recording"),
                Some(Err(_)) => anyhow::bail!("the recording reader panicked"),
                None => Ok(()),
            }
        })?;
        Ok(counts)
    }

    /// One frame's journal line: its results (its annotated image drawn first, so a
    /// journaled frame always has its image), or why it was skipped.
    fn record(
        &self,
        meta: FrameMeta,
        frame: Result<(Frame, Option<Scored>), String>,
        counts: &mut PassCounts,
    ) -> anyhow::Result<FrameRecord> {
        Ok(match frame {
            Ok((f, scored)) => {
                let (mut t, obstacles) = scored.unwrap_or_default();
                if let Some(why) = &meta.missing_3d {
                    for target in t.iter_mut().filter(|t| t.cut_pose.is_none() && t.grasp_pose.is_none()) {
                        target.reason = Some(format!("{why}: 2D results only"));
                    }
                }
                counts.targets += t.len();
                if let Some(dir) = self.images_dir {
                    annotate::write_annotated(dir, &meta.key, &f, &t, &obstacles)?;
                }
                record_of(meta, f.width(), f.height(), t, obstacles, None)
            }
            Err(e) => {
                counts.failed += 1;
                batches::say(self.bar, format!("skipped {}: {e}", meta.key));
                record_of(meta, 0, 0, Vec::new(), Vec::new(), Some(e))
            }
        })
    }
}

/// Every output of the run from its whole journal at `journal_path` (this run's frames and
/// earlier runs'): the derived files, `results.mcap` of a recording, the annotated images
/// an earlier run did not draw, and with `--gt` the evaluation. `names`: the predictions'
/// class and keypoint names.
fn write_run_outputs(
    args: &ScoreArgs,
    frames: &Input,
    journal_path: &Path,
    names: (&[String], &[String]),
    images_dir: Option<&Path>,
) -> anyhow::Result<()> {
    let (_, mut records) = Journal::<FrameRecord>::open(journal_path)?;
    records.sort_by(|a, b| a.frame.cmp(&b.frame));
    let coco_gt = coco_ground_truth(args.gt.as_deref(), names.0)?;
    write_outputs(&records, &args.out, args.save_txt, args.fps, coco_gt.as_ref().map(|(d, i)| (d, i)))?;
    if let Input::Recording(..) = frames {
        let path = args.out.join("results.mcap");
        write_results_mcap(&records, &path)?;
        println!("results for Foxglove in {} (open it beside the recording)", path.display());
    }
    if let Some(dir) = images_dir {
        let drawn = annotate::write_missing(dir, &records, frames.files(), &read_frame)?;
        if drawn > 0 {
            println!("drew {drawn} images of frames scored by an earlier run");
        }
    }
    if let Some(gt_path) = &args.gt {
        evaluate(&records, gt_path, names, &args.out)?;
    }
    Ok(())
}

/// The COCO ground truth at `gt` (when it is a COCO file, not a folder of labels) with the
/// ids of `class_names` in it, for `predictions.json`.
fn coco_ground_truth(
    gt: Option<&Path>,
    class_names: &[String],
) -> anyhow::Result<Option<(cutpose_core::eval::CocoDataset, gt::CocoIds)>> {
    match gt {
        Some(p) if p.is_file() => {
            let dataset = gt::read_coco(p)?;
            let ids = gt::CocoIds::new(&dataset, class_names);
            Ok(Some((dataset, ids)))
        }
        _ => Ok(None),
    }
}

/// A journal line.
fn record_of(
    meta: FrameMeta,
    width: u32,
    height: u32,
    targets: Vec<Target>,
    obstacles: Vec<Obstacle>,
    error: Option<String>,
) -> FrameRecord {
    FrameRecord {
        frame: meta.key,
        rgb: meta.rgb,
        depth: meta.depth,
        width,
        height,
        targets,
        obstacles,
        error,
        stamp_ns: meta.stamp_ns,
        frame_id: meta.frame_id,
    }
}

/// `results.mcap` (Foxglove schemas) of a recording's frames, replaced atomically.
fn write_results_mcap(records: &[FrameRecord], path: &Path) -> anyhow::Result<()> {
    use crate::recording::foxglove::{FrameResult, write_results};
    let mut frames: Vec<FrameResult<'_>> = records
        .iter()
        .filter(|r| r.error.is_none())
        .filter_map(|r| {
            Some(FrameResult {
                stamp_ns: r.stamp_ns?,
                frame_id: r.frame_id.as_deref().unwrap_or(""),
                targets: &r.targets,
            })
        })
        .collect();
    frames.sort_by_key(|f| f.stamp_ns);
    let mut buf = std::io::Cursor::new(Vec::new());
    write_results(&mut buf, &frames)?;
    journal::write_atomic(path, &buf.into_inner())
}

/// `metrics.json`, the table and `plots/` of `records` against the ground truth at `gt_path`.
fn evaluate(
    records: &[FrameRecord],
    gt_path: &Path,
    (class_names, kp_names): (&[String], &[String]),
    out: &Path,
) -> anyhow::Result<()> {
    let (images, classes) = gt::load(gt_path, records, class_names, kp_names)?;
    let config = cutpose_core::eval::EvalConfig::default();
    let report = cutpose_core::eval::evaluate(&images, &classes, kp_names, &config)
        .map_err(|e| anyhow::anyhow!("evaluation failed: {e}"))?;
    println!("{}", report.render_table());
    journal::write_atomic(&out.join("metrics.json"), &serde_json::to_vec_pretty(&report)?)?;
    plots::write_score_plots(&out.join("plots"), &images, &report, &config)?;
    Ok(())
}

/// Runs `cutpose score merge`: the shards' journals as one run's, every output derived
/// from the union (see [`shard`]).
fn merge(args: &MergeArgs) -> anyhow::Result<ExitCode> {
    if args.shards.iter().any(|s| s == &args.out) {
        anyhow::bail!("--out {} is one of the shards: merge into a new folder", args.out.display());
    }
    let (records, info) = shard::gather(&args.shards)?;
    // A tomato-cloud run's truth is a peduncle file (cloud::eval), not detections.
    let cloud = info.pipeline == PipelineKind::TomatoCloud;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    if args.gt.is_some() && !cloud {
        fonts::init(args.font.as_deref());
    }
    let mut lines = Vec::new();
    for r in &records {
        lines.extend(serde_json::to_vec(r)?);
        lines.push(b'\n');
    }
    journal::write_atomic(&args.out.join("frames.jsonl"), &lines)?;
    let coco_gt = if cloud { None } else { coco_ground_truth(args.gt.as_deref(), &info.class_names)? };
    write_outputs(&records, &args.out, args.save_txt, args.fps, coco_gt.as_ref().map(|(d, i)| (d, i)))?;
    match &args.gt {
        Some(gt_path) if cloud => cloud::evaluate_run(&records, gt_path, &args.out)?,
        Some(gt_path) => evaluate(&records, gt_path, (&info.class_names, &info.keypoint_names), &args.out)?,
        None => {}
    }
    let skipped = records.iter().filter(|r| r.error.is_some()).count();
    let targets: usize = records.iter().map(|r| r.targets.len()).sum();
    println!(
        "merged {} shards: {} frames ({skipped} skipped), {targets} targets; results in {}",
        args.shards.len(),
        records.len(),
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// Every derived output, replaced atomically; `coco_gt`: the COCO ground truth whose ids
/// `predictions.json` takes.
pub(crate) fn write_outputs(
    records: &[FrameRecord],
    out: &Path,
    save_txt: bool,
    fps: f64,
    coco_gt: Option<(&cutpose_core::eval::CocoDataset, &gt::CocoIds)>,
) -> anyhow::Result<()> {
    outputs::write_csv(records, &out.join("targets.csv"))?;
    if records.iter().any(|r| !r.obstacles.is_empty()) {
        outputs::write_obstacles(records, &out.join("obstacles.csv"))?;
    }
    outputs::write_tracks(records, fps, &out.join("tracks.csv"))?;
    let left_out = outputs::write_coco_predictions(records, coco_gt, &out.join("predictions.json"))?;
    if left_out > 0 {
        println!(
            "predictions.json: {left_out} targets left out (their frame is not in the COCO ground truth, \
             or their class has no category there)"
        );
    }
    if save_txt {
        outputs::write_labels(records, &out.join("labels"))?;
    }
    Ok(())
}

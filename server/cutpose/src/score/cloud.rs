//! `cutpose score --pipeline tomato-cloud`: P4 over a folder of point clouds (`.ply`,
//! `.pcd`) or of RGB-D frames (the usual pairing rules of [`super::source`]), or both, with
//! the same journal and outputs as the other pipelines. `--gt FILE` scores the cut points
//! against known peduncle axes ([`cutpose_core::cloud::eval`]: hit rate within 5 mm,
//! distance statistics, bunch order) into `metrics.json`; `score merge --gt` of its shards
//! scores the union the same way ([`evaluate_run`]).

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::Context;
use cutpose_core::cloud::eval::{CloudEvalConfig, CloudTruth, ScoredFrame, evaluate};
use cutpose_core::cloud::{CloudParams, ColorClassifier, read_cloud};
use cutpose_core::pipeline::cloud::{frame_points, run_cloud};
use cutpose_core::pipeline::{ModelChoice, PipelineKind, PipelineModels, Timings};
use cutpose_core::target::Target;

use super::journal::{self, FrameRecord, Journal};
use super::shard::{self, ShardInfo};
use super::source::{self, FrameSource};
use crate::cli::ScoreArgs;
use crate::cloud::MAX_CLOUD_POINTS;

/// Extensions read as point clouds.
const CLOUD_EXTENSIONS: [&str; 2] = ["ply", "pcd"];

/// One input of the run.
#[derive(Debug, Clone)]
enum Input {
    /// A point-cloud file and its key.
    Cloud(String, PathBuf),
    /// An RGB-D frame.
    Frame(FrameSource),
}

impl Input {
    fn key(&self) -> &str {
        match self {
            Input::Cloud(key, _) => key,
            Input::Frame(f) => &f.key,
        }
    }
}

fn is_cloud(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| CLOUD_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
}

fn walk_clouds(dir: &Path, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
    let mut entries: Vec<_> = std::fs::read_dir(dir)?.collect::<Result<_, _>>()?;
    entries.sort_by_key(|e| e.file_name());
    for e in entries {
        let p = e.path();
        if e.file_type()?.is_dir() {
            walk_clouds(&p, out)?;
        } else if is_cloud(&p) {
            out.push(p);
        }
    }
    Ok(())
}

/// The clouds under a folder (or the one cloud file named) and the RGB-D frames the other
/// pipelines would score, sorted by key.
fn discover(source: &str, camera: Option<&Path>) -> anyhow::Result<Vec<Input>> {
    let path = Path::new(source);
    let mut inputs = Vec::new();
    if path.is_file() && is_cloud(path) {
        let key = path.file_name().map_or_else(|| source.to_string(), |n| n.to_string_lossy().into_owned());
        inputs.push(Input::Cloud(key, path.to_path_buf()));
        return Ok(inputs);
    }
    if path.is_dir() {
        let mut files = Vec::new();
        walk_clouds(path, &mut files)?;
        for f in files {
            let key = f.strip_prefix(path).unwrap_or(&f).to_string_lossy().replace('\\', "/");
            inputs.push(Input::Cloud(key, f));
        }
    }
    inputs.extend(source::discover(source, camera)?.into_iter().map(Input::Frame));
    inputs.sort_by(|a, b| a.key().cmp(b.key()));
    Ok(inputs)
}

/// P4 on one input: its targets and (frames) its image size.
fn score_one(
    input: &Input,
    classifier: &ColorClassifier,
    params: &CloudParams,
) -> Result<(Vec<Target>, [u32; 2]), String> {
    let mut timings = Timings::default();
    match input {
        Input::Cloud(_, path) => {
            let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
            let points =
                read_cloud(&bytes, MAX_CLOUD_POINTS).map_err(|e| format!("{}: {e}", path.display()))?;
            let targets = run_cloud(&points, classifier, params, None, None, &mut timings)
                .map_err(|e| e.to_string())?;
            Ok((targets, [0, 0]))
        }
        Input::Frame(src) => {
            let frame = super::read_frame(src)?;
            let points = frame_points(&frame, params).map_err(|e| format!("{}: {e}", src.rgb.display()))?;
            let targets = run_cloud(&points, classifier, params, frame.camera(), None, &mut timings)
                .map_err(|e| e.to_string())?;
            Ok((targets, [frame.width(), frame.height()]))
        }
    }
}

fn record(input: &Input, result: Result<(Vec<Target>, [u32; 2]), String>) -> FrameRecord {
    let (rgb, depth) = match input {
        Input::Cloud(_, p) => (p.display().to_string(), None),
        Input::Frame(f) => (f.rgb.display().to_string(), f.depth.as_ref().map(|p| p.display().to_string())),
    };
    let (targets, [width, height], error) = match result {
        Ok((t, size)) => (t, size, None),
        Err(e) => (Vec::new(), [0, 0], Some(e)),
    };
    FrameRecord {
        frame: input.key().to_string(),
        rgb,
        depth,
        width,
        height,
        targets,
        obstacles: Vec::new(),
        error,
        stamp_ns: None,
        frame_id: None,
    }
}

/// Runs the tomato-cloud scoring.
pub fn run(args: &ScoreArgs, ort_lib: Option<PathBuf>) -> anyhow::Result<ExitCode> {
    let started = Instant::now();
    let src = args.source.as_deref().context("score needs a SOURCE (see `cutpose score --help`)")?;
    let mut inputs =
        discover(src, args.camera.as_deref()).with_context(|| format!("reading source {src}"))?;
    if inputs.is_empty() {
        anyhow::bail!("no point clouds (.ply, .pcd) or images found in {src}");
    }
    let source_frames = inputs.len();
    if let Some(s) = args.shard {
        inputs.retain(|i| s.holds(i.key()));
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let journal_path = args.out.join("frames.jsonl");
    if let Some(s) = args.shard {
        let names = [cutpose_core::cloud::TARGET_CLASS.to_string()];
        let info = ShardInfo::new(s, source_frames, inputs.len(), PipelineKind::TomatoCloud, (&names, &[]));
        shard::write_info(&args.out, &info)?;
    }
    let (mut journal, done) = Journal::<FrameRecord>::open(&journal_path)?;
    let done_keys: HashSet<String> = done.iter().map(|r| r.frame.clone()).collect();
    let todo: Vec<&Input> = inputs.iter().filter(|i| !done_keys.contains(i.key())).collect();

    let opts = crate::serve::engine_options(&args.engine, ort_lib)?;
    // The cloud pipeline runs no graph: its engine opens no sessions.
    let (engine, catalog) = crate::serve::load_for(&args.models, &opts, PipelineKind::TomatoCloud)?;
    let models = catalog
        .resolve(PipelineKind::TomatoCloud, &ModelChoice::default())
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let PipelineModels::TomatoCloud(cm) = models else {
        anyhow::bail!("the resolver gave {} for tomato-cloud", models.kind());
    };
    let classifier = catalog
        .classifiers
        .get(&cm.classifier.name)
        .with_context(|| format!("colour classifier '{}' not loaded", cm.classifier.name))?;
    let params = CloudParams::default();

    let (mut failed, mut targets) = (0usize, 0usize);
    let next = AtomicUsize::new(0);
    let workers = std::thread::available_parallelism().map_or(2, |n| n.get());
    let (tx, rx) = crossbeam_channel::bounded::<FrameRecord>(workers * 2);
    std::thread::scope(|scope| -> anyhow::Result<()> {
        for _ in 0..workers {
            let (tx, todo, next, params) = (tx.clone(), &todo, &next, &params);
            scope.spawn(move || {
                while let Some(input) = todo.get(next.fetch_add(1, Ordering::Relaxed)) {
                    if tx.send(record(input, score_one(input, classifier, params))).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        for r in rx {
            if let Some(e) = &r.error {
                failed += 1;
                eprintln!("skipped {}: {e}", r.frame);
            }
            targets += r.targets.len();
            journal.append(&r)?;
        }
        Ok(())
    })?;

    let (_, mut records) = Journal::<FrameRecord>::open(&journal_path)?;
    records.sort_by(|a, b| a.frame.cmp(&b.frame));
    super::write_outputs(&records, &args.out, args.save_txt, args.fps, None)?;
    if let Some(gt) = &args.gt {
        evaluate_run(&records, gt, &args.out)?;
    }
    let elapsed = started.elapsed().as_secs_f64();
    println!(
        "scored {} new frames ({} already done, {failed} skipped), {targets} targets in {elapsed:.1}s; results in {}",
        todo.len(),
        done_keys.len(),
        args.out.display()
    );
    engine.shutdown();
    Ok(ExitCode::SUCCESS)
}

/// `metrics.json` and the table of `records` (sorted by key) against the truth file `gt`:
/// after `score --gt` and after `score merge --gt` of a tomato-cloud run alike.
pub(super) fn evaluate_run(records: &[FrameRecord], gt: &Path, out: &Path) -> anyhow::Result<()> {
    let truth: CloudTruth = serde_json::from_slice(
        &std::fs::read(gt).with_context(|| format!("reading ground truth {}", gt.display()))?,
    )
    .with_context(|| format!("ground truth {}", gt.display()))?;
    let report = score_against(&truth, records);
    println!("{}", report.render_table());
    journal::write_atomic(&out.join("metrics.json"), &serde_json::to_vec_pretty(&report)?)
}

/// The frames with truth, each with its cut points in target order.
fn score_against(truth: &CloudTruth, records: &[FrameRecord]) -> cutpose_core::cloud::eval::CloudReport {
    let no_targets = Vec::new();
    let frames: Vec<ScoredFrame<'_>> = truth
        .frames
        .iter()
        .map(|(key, bunches)| {
            let targets = records.iter().find(|r| &r.frame == key).map_or(&no_targets, |r| &r.targets);
            let cuts = targets.iter().map(|t| t.cut_pose.as_ref().map(|c| c.position)).collect();
            (bunches.as_slice(), cuts)
        })
        .collect();
    evaluate(&frames, &CloudEvalConfig::default())
}

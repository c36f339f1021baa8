//! `cutpose phenotype`: pipeline P5 (seed 002) over the image folders of a row-scanning
//! robot, up to plot-level statistics.
//!
//! # Layout
//! - [`source`] — file names (time, camera, odometer), stops, kept cameras.
//! - [`analyse`] — pass 1: every image through the fruit model, journaled, with its
//!   registration image cached.
//! - [`rowrun`] — passes 2–3: vertical offsets, columns chained (journaled), the row.
//! - [`records`] — the journal lines.
//! - [`outputs`] — CSV files and `metrics.json`.
//! - [`draw`] — the row mosaic and the per-plot chart.
//! - [`field`] — `--rows` (a folder of rows), `--shard I/N`, `phenotype merge`.
//! - [`summary`] — `rows.csv`, `plots.csv`, `field.json` over the rows of a `--rows` run.
//!
//! Under `--out`: `images.jsonl` and `columns.jsonl` (the journals: re-running resumes),
//! `cache/` (registration images), and with `--post` the same under `post/`. With `--rows`,
//! all of that under `OUT/<row>/`.

pub mod analyse;
pub mod draw;
pub mod field;
pub mod outputs;
pub mod records;
pub mod rowrun;
pub mod source;
pub mod summary;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use cutpose_core::phenotype::assemble::{RowParams, apply_harvest, correlate_weights};
use cutpose_core::phenotype::chain::ChainParams;
use cutpose_core::phenotype::fruit::FruitParams;
use cutpose_core::phenotype::image::{ImageParams, RowModels};
use cutpose_core::phenotype::names::FileNamePattern;
use cutpose_core::pipeline::{ModelChoice, PipelineKind, PipelineModels};
use cutpose_engine::OrtEngine;

use crate::cli::{PhenotypeAction, PhenotypeArgs, PhenotypeCommand};
use crate::score::journal::Journal;
use outputs::{HarvestSummary, ImageCounts};
use records::ImageRecord;
use rowrun::{RowConfig, RowRun};

struct Ctx<'a> {
    args: &'a PhenotypeArgs,
    pattern: FileNamePattern,
    slots: Vec<(u32, f64)>,
    engine: &'a OrtEngine,
    models: RowModels<'a>,
    params: ImageParams,
    config: RowConfig,
}

/// One row: discover, analyse, register, assemble.
fn process_row(
    ctx: &Ctx<'_>,
    dir: &Path,
    out: &Path,
    label: &str,
) -> anyhow::Result<(RowRun, ImageCounts, usize)> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let src = source::discover(
        dir,
        &ctx.pattern,
        &ctx.slots,
        ctx.args.camera.as_deref(),
        ctx.args.stop_tolerance_mm,
    )
    .with_context(|| format!("reading row {}", dir.display()))?;
    if src.files.is_empty() {
        anyhow::bail!(
            "no images of the kept cameras in {} match the pattern '{}' ({} unmatched, {} of other cameras)",
            dir.display(),
            ctx.pattern,
            src.unmatched.len(),
            src.discarded
        );
    }
    for u in src.unmatched.iter().take(5) {
        eprintln!("{label}: ignored {u} (the file-name pattern '{}' does not read it)", ctx.pattern);
    }
    let bar = crate::score::batches::progress_bar(src.files.len(), Some(label));
    let journal = out.join("images.jsonl");
    let cache = out.join("cache");
    let stats = analyse::run_pass(
        &src.files,
        &journal,
        &cache,
        &ctx.models,
        &ctx.params,
        ctx.engine,
        ctx.args.batch,
        &bar,
    )?;
    bar.finish_and_clear();
    let (_, records) = Journal::<ImageRecord>::open(&journal)?;
    let keys: std::collections::HashSet<&str> = src.files.iter().map(|f| f.frame.key.as_str()).collect();
    let records: Vec<ImageRecord> = records.into_iter().filter(|r| keys.contains(r.image.as_str())).collect();
    let run = rowrun::register_row(records, &src.stops_mm, out, &cache, &ctx.config)?;
    let counts = ImageCounts {
        analysed: run.images.len(),
        skipped: run.skipped.len(),
        discarded: src.discarded,
        unmatched: src.unmatched.len(),
        stops: src.stops_mm.len(),
    };
    Ok((run, counts, stats.analysed + stats.failed))
}

fn config(args: &PhenotypeArgs, slots: &[(u32, f64)]) -> anyhow::Result<(ImageParams, RowConfig)> {
    let positive = |name: &str, v: f64| -> anyhow::Result<f64> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            anyhow::bail!("--{name} must be a positive number, got {v}")
        }
    };
    positive("plant-distance-m", args.plant_distance_m)?;
    positive("search-mm", args.search_mm)?;
    if !(args.depth_min_m >= 0.0 && args.depth_max_m > args.depth_min_m) {
        anyhow::bail!("--depth-min-m must be ≥ 0 and below --depth-max-m");
    }
    let fruit = FruitParams {
        depth_min_m: args.depth_min_m,
        depth_max_m: args.depth_max_m,
        ..FruitParams::default()
    };
    let params = ImageParams {
        fruit,
        registration_max_side: args.registration_max_side.max(32),
        ..ImageParams::default()
    };
    let chain = ChainParams {
        search_mm: args.search_mm,
        vertical_subset: args.vertical_subset.max(1),
        ..ChainParams::default()
    };
    Ok((
        params,
        RowConfig {
            heights_mm: slots.iter().map(|s| s.1).collect(),
            plant_distance_m: args.plant_distance_m,
            chain,
            ribbon_merge_mm: args.ribbon_merge_mm,
            row: RowParams::default(),
        },
    ))
}

/// Runs `cutpose phenotype …` or `cutpose phenotype merge …`.
pub fn dispatch(cmd: PhenotypeCommand, ort_lib: Option<PathBuf>) -> anyhow::Result<ExitCode> {
    match cmd.action {
        Some(PhenotypeAction::Merge(args)) => field::merge(&args),
        None => run(cmd.run, ort_lib),
    }
}

/// What a run covers: one row, or the rows of a field (`--rows`), each with the plot
/// weights of `--weights`.
enum Job {
    Row(Option<BTreeMap<usize, f64>>),
    Field(field::Plan, BTreeMap<String, BTreeMap<usize, f64>>),
}

impl Job {
    /// The job of `args`, its folder read and its weights parsed (before any model loads).
    fn new(args: &PhenotypeArgs, dir: &Path) -> anyhow::Result<Self> {
        Ok(if args.rows {
            let weights = args.weights.as_deref().map(field::read_weights).transpose()?;
            Job::Field(field::plan(dir, args.shard)?, weights.unwrap_or_default())
        } else {
            Job::Row(args.weights.as_deref().map(outputs::read_weights).transpose()?)
        })
    }
}

/// Runs `cutpose phenotype`.
pub fn run(args: PhenotypeArgs, ort_lib: Option<PathBuf>) -> anyhow::Result<ExitCode> {
    let since = Instant::now();
    let dir = args.rowdir.clone().context("phenotype needs a ROWDIR (see `cutpose phenotype --help`)")?;
    let pattern = FileNamePattern::parse(&args.pattern).map_err(|e| anyhow::anyhow!("--pattern: {e}"))?;
    let slots = source::slots(&args.cameras, &args.camera_heights)?;
    let (params, row_config) = config(&args, &slots)?;
    let job = Job::new(&args, &dir)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    crate::score::fonts::init(args.font.as_deref());

    let opts = crate::serve::engine_options(&args.engine, ort_lib)?;
    let (engine, catalog) = crate::serve::load_for(&args.models, &opts, PipelineKind::Phenotype)?;
    let models = match catalog.resolve(PipelineKind::Phenotype, &ModelChoice::default()) {
        Ok(PipelineModels::Phenotype(m)) => m,
        Ok(_) => anyhow::bail!("the resolver gave another pipeline's models"),
        Err(e) => anyhow::bail!("{e}"),
    };
    let ctx = Ctx { args: &args, pattern, slots, engine: &engine, models, params, config: row_config };
    let result = match job {
        Job::Field(plan, weights) => field::run(&ctx, &plan, &weights),
        Job::Row(weights) => {
            let row = RowPaths { dir: &dir, post: args.post.as_deref(), out: &args.out, label: "", since };
            phenotype_row(&ctx, &row, weights.as_ref()).map(|m| println!("row: {}", m.line(&args.out)))
        }
    };
    engine.shutdown();
    result.map(|()| ExitCode::SUCCESS)
}

/// Where one row's images and outputs are.
struct RowPaths<'a> {
    /// The row's images.
    dir: &'a Path,
    /// The same row after harvest.
    post: Option<&'a Path>,
    /// Its output folder.
    out: &'a Path,
    /// Its name on the progress bars (empty for a lone row).
    label: &'a str,
    /// Where its `elapsed_s` counts from.
    since: Instant,
}

/// One row, pre- (and post-) harvest, into its output folder; `metrics.json` is written
/// last, so a row with one is complete.
fn phenotype_row(
    ctx: &Ctx<'_>,
    row: &RowPaths<'_>,
    weights: Option<&BTreeMap<usize, f64>>,
) -> anyhow::Result<outputs::Metrics> {
    let label =
        |part: &str| if row.label.is_empty() { part.to_string() } else { format!("{} {part}", row.label) };
    let (mut pre, counts, mut analysed_now) = process_row(ctx, row.dir, row.out, &label("pre"))?;
    let harvest = match row.post {
        Some(dir) => {
            let (post, _, n) = process_row(ctx, dir, &row.out.join("post"), &label("post"))?;
            analysed_now += n;
            Some(harvest(&mut pre, &post, &ctx.config.row))
        }
        None => None,
    };
    let corr = weights.and_then(|w| correlate_weights(&mut pre.result.plots, w));
    outputs::write_csvs(row.out, &pre)?;
    draw::write_mosaic(&row.out.join("row.png"), &pre, &row.out.join("cache"))?;
    draw::write_plot_chart(&row.out.join("plots.png"), &pre)?;
    let m = outputs::metrics(&pre, counts, harvest, corr, row.since.elapsed().as_secs_f64(), analysed_now);
    outputs::write_metrics(row.out, &m)?;
    Ok(m)
}

/// Marks the harvested trusses of `pre` from `post`.
fn harvest(pre: &mut RowRun, post: &RowRun, params: &RowParams) -> HarvestSummary {
    let alignment = apply_harvest(&mut pre.result, &post.result, params);
    if !alignment.by_ribbons {
        eprintln!(
            "warning: {} ribbons before and {} after harvest: rows compared without ribbon alignment",
            pre.result.ribbons.len(),
            post.result.ribbons.len()
        );
    }
    HarvestSummary {
        alignment,
        harvested_trusses: pre.result.trusses.iter().filter(|t| t.harvested == Some(true)).count(),
        harvested_fruit: pre.result.plots.iter().filter_map(|p| p.harvested_fruit).sum(),
        post_fruit: post.result.fruit.len(),
        post_trusses: post.result.trusses.len(),
    }
}

//! Pass 1: every image through the fruit model, streamed (decoding on every core, a
//! bounded queue, batches of `--batch` per engine run), each journaled with its
//! registration image cached as an 8-bit PNG (`cache/`), so later passes never decode the
//! camera images again and the row is never held in memory.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use anyhow::Context;
use cutpose_core::frame::Frame;
use cutpose_core::phenotype::image::{ImageAnalysis, ImageParams, RowModels, analyse_batch};
use cutpose_core::phenotype::register::GrayF32;
use cutpose_core::pipeline::Timings;
use cutpose_engine::OrtEngine;
use indicatif::ProgressBar;

use super::records::ImageRecord;
use super::source::RowFile;
use crate::score::batches;
use crate::score::journal::{Journal, write_atomic};

/// The cached registration image of an image key.
pub fn cache_path(dir: &Path, key: &str) -> PathBuf {
    dir.join(format!("{}.png", key.replace(['/', '\\'], "__")))
}

/// Reads a cached registration image.
pub fn read_cached(dir: &Path, key: &str) -> anyhow::Result<GrayF32> {
    let path = cache_path(dir, key);
    let img = image::open(&path).with_context(|| format!("reading {}", path.display()))?.to_luma8();
    Ok(GrayF32::from_gray8(&img))
}

fn decode(file: &RowFile) -> Result<Frame, String> {
    let frame = crate::score::read_frame(&file.frame)?;
    if frame.camera().is_none() {
        return Err("no camera intrinsics (camera.json beside it or --camera)".to_string());
    }
    if frame.depth().is_none() {
        return Err("no depth image (<stem>_depth.png beside it)".to_string());
    }
    Ok(frame)
}

fn record(
    file: &RowFile,
    frame: Option<&Frame>,
    a: Option<ImageAnalysis>,
    scale: f64,
    error: Option<String>,
) -> ImageRecord {
    let (fruit, ribbons, rejected) = a.map_or_else(Default::default, |a| (a.fruit, a.ribbons, a.rejected));
    ImageRecord {
        image: file.frame.key.clone(),
        stop: file.stop,
        camera: file.name.camera,
        slot: file.slot,
        odometer_mm: file.name.odometer_mm,
        time: file.name.time.clone(),
        width: frame.map_or(0, Frame::width),
        height: frame.map_or(0, Frame::height),
        focal_px: frame.and_then(|f| f.camera()).map_or(0.0, |c| 0.5 * (c.fx + c.fy)),
        registration_scale: scale,
        fruit,
        ribbons,
        rejected,
        error,
    }
}

/// What pass 1 did.
#[derive(Debug, Default)]
pub struct PassStats {
    /// Images analysed now.
    pub analysed: usize,
    /// Images skipped now.
    pub failed: usize,
    /// Stage timings.
    pub timings: Timings,
}

/// Analyses every image of `files` not yet in the journal at `journal_path`.
#[allow(clippy::too_many_arguments)]
pub fn run_pass(
    files: &[RowFile],
    journal_path: &Path,
    cache_dir: &Path,
    models: &RowModels<'_>,
    params: &ImageParams,
    engine: &OrtEngine,
    batch: usize,
    bar: &ProgressBar,
) -> anyhow::Result<PassStats> {
    std::fs::create_dir_all(cache_dir).with_context(|| format!("creating {}", cache_dir.display()))?;
    let (mut journal, done) = Journal::<ImageRecord>::open(journal_path)?;
    let done: HashSet<String> = done.into_iter().map(|r| r.image).collect();
    let todo: Vec<&RowFile> = files.iter().filter(|f| !done.contains(&f.frame.key)).collect();
    bar.inc((files.len() - todo.len()) as u64);
    let (tx, rx) = batches::decoded_queue::<RowFile>(batch, 1);
    let mut stats = PassStats::default();
    let mut timings = Timings::default();
    std::thread::scope(|scope| -> anyhow::Result<()> {
        batches::spawn_decoders(
            scope,
            batches::work_queue(todo),
            batches::decoders(),
            tx,
            |file: &RowFile| (file.clone(), decode(file)),
        );
        batches::for_each_batch(
            rx,
            batch,
            |ok| {
                analyse_batch(ok, models, params, engine, &mut timings)
                    .map_err(|e| anyhow::anyhow!("fruit model failed: {e}"))
            },
            |file, frame| {
                let rec = match frame {
                    Ok((f, a)) => {
                        let scale = params.registration_scale(f.width(), f.height());
                        if let Some(a) = &a {
                            // Before the journal line, so a journaled image always has its cache.
                            write_cached(cache_dir, &file.frame.key, a)?;
                        }
                        stats.analysed += 1;
                        record(&file, Some(&f), a, scale, None)
                    }
                    Err(e) => {
                        stats.failed += 1;
                        batches::say(bar, format!("skipped {}: {e}", file.frame.key));
                        record(&file, None, None, 0.0, Some(e))
                    }
                };
                journal.append(&rec)?;
                bar.inc(1);
                Ok(())
            },
        )
    })?;
    stats.timings = timings;
    Ok(stats)
}

/// Caches the registration image of `analysis` as an 8-bit PNG.
fn write_cached(dir: &Path, key: &str, analysis: &ImageAnalysis) -> anyhow::Result<()> {
    let mut png = Vec::new();
    analysis
        .mix
        .to_gray8()
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .context("encoding a registration image")?;
    write_atomic(&cache_path(dir, key), &png)
}

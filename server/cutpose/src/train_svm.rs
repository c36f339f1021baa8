//! `cutpose train-svm SAMPLES --out FILE`: the colour classifier of pipeline P4 from
//! labelled samples.
//!
//! SAMPLES is either a CSV of `r,g,b,label` rows (8-bit channels; label `1`/`tomato`/`true`
//! or `0`/`other`/`false`; a header row is skipped) or a folder of images, each with a label
//! mask `<stem>_mask.png` beside it (non-zero = tomato). Pixels are taken at an even stride
//! so at most `--max-samples` are used. The solver is the pure core's
//! ([`cutpose_core::cloud::svm`]).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::Args;
use cutpose_core::cloud::{ColorSample, TrainParams, train_linear_svm};

/// `cutpose train-svm`.
#[derive(Debug, Clone, Args)]
pub struct TrainSvmArgs {
    /// A CSV of r,g,b,label rows, or a folder of images with `<stem>_mask.png` label masks.
    pub samples: PathBuf,
    /// Where to write the classifier JSON (list it in the manifest as `role = "color_classifier"`).
    #[arg(long)]
    pub out: PathBuf,
    /// The SVM cost C.
    #[arg(long, default_value_t = 1.0)]
    pub c: f64,
    /// Most samples used (an even stride over all labelled pixels).
    #[arg(long, default_value_t = 200_000)]
    pub max_samples: usize,
}

/// Runs the command.
pub fn run(args: &TrainSvmArgs) -> anyhow::Result<ExitCode> {
    let samples = if args.samples.is_dir() { from_folder(&args.samples)? } else { from_csv(&args.samples)? };
    let stride = samples.len().div_ceil(args.max_samples.max(1)).max(1);
    let used: Vec<ColorSample> = samples.iter().step_by(stride).copied().collect();
    let params = TrainParams { c: args.c, ..TrainParams::default() };
    let (classifier, report) = train_linear_svm(&used, &params)?;
    std::fs::write(&args.out, classifier.to_json() + "\n")
        .with_context(|| format!("writing {}", args.out.display()))?;
    let tomato = used.iter().filter(|s| s.tomato).count();
    println!(
        "trained on {} samples ({tomato} tomato, {} other): training accuracy {:.2} %, {} passes, {} support vectors → {}",
        used.len(),
        used.len() - tomato,
        100.0 * report.accuracy,
        report.epochs,
        report.support_vectors,
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

fn label(word: &str) -> Option<bool> {
    match word.trim().to_ascii_lowercase().as_str() {
        "1" | "tomato" | "true" => Some(true),
        "0" | "other" | "false" | "-1" => Some(false),
        _ => None,
    }
}

fn from_csv(path: &Path) -> anyhow::Result<Vec<ColorSample>> {
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .trim(csv::Trim::All)
        .from_path(path)
        .with_context(|| format!("reading {}", path.display()))?;
    let mut out = Vec::new();
    for (i, row) in reader.records().enumerate() {
        let row = row.with_context(|| format!("{}: row {}", path.display(), i + 1))?;
        let channel = |k: usize| row.get(k).and_then(|v| v.parse::<u8>().ok());
        match (channel(0), channel(1), channel(2), row.get(3).and_then(label)) {
            (Some(r), Some(g), Some(b), Some(tomato)) if row.len() == 4 => {
                out.push(ColorSample { rgb: [r, g, b], tomato })
            }
            // A header row.
            _ if i == 0 => {}
            _ => bail!("{}: row {} is not r,g,b,label with 8-bit channels: {:?}", path.display(), i + 1, row),
        }
    }
    Ok(out)
}

fn from_folder(dir: &Path) -> anyhow::Result<Vec<ColorSample>> {
    let mut images: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let stem = p.file_stem().and_then(|s| s.to_str()).unwrap_or("");
            let ext = p.extension().and_then(|s| s.to_str()).unwrap_or("").to_ascii_lowercase();
            matches!(ext.as_str(), "png" | "jpg" | "jpeg") && !stem.ends_with("_mask")
        })
        .collect();
    images.sort();
    let mut out = Vec::new();
    for image_path in &images {
        let stem = image_path.file_stem().and_then(|s| s.to_str()).unwrap_or("");
        let mask_path = image_path.with_file_name(format!("{stem}_mask.png"));
        if !mask_path.exists() {
            continue;
        }
        let rgb =
            image::open(image_path).with_context(|| format!("decoding {}", image_path.display()))?.to_rgb8();
        let mask =
            image::open(&mask_path).with_context(|| format!("decoding {}", mask_path.display()))?.to_luma8();
        if rgb.dimensions() != mask.dimensions() {
            bail!("{}: mask is {:?}, image {:?}", mask_path.display(), mask.dimensions(), rgb.dimensions());
        }
        out.extend(
            rgb.pixels().zip(mask.pixels()).map(|(p, m)| ColorSample { rgb: p.0, tomato: m.0[0] > 0 }),
        );
    }
    if out.is_empty() {
        bail!("{}: no image with a <stem>_mask.png label mask beside it", dir.display());
    }
    Ok(out)
}

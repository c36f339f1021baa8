//! Which images to score and what goes with each: depth by a pairing rule, and a camera.
//!
//! Pairing rules, tried in order for a colour image `DIR/x.EXT`:
//! 1. `DIR/x_depth.png` beside it;
//! 2. parallel folders: a path component named `rgb` (or `color`) replaced by `depth`,
//!    same stem, `.png`.
//!
//! Files whose stem ends in `_depth`, and files under a `depth/` folder, are never colour
//! images. The camera of a frame: `DIR/x_camera.json`, else `DIR/camera.json`, else the
//! `--camera` file.

use std::path::{Path, PathBuf};

/// Extensions read as colour images.
const IMAGE_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

/// One frame to score.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameSource {
    /// Key of the frame in the outputs: its path relative to the source root, `/`-separated.
    pub key: String,
    /// The colour image.
    pub rgb: PathBuf,
    /// Its aligned depth, when the pairing rule finds one.
    pub depth: Option<PathBuf>,
    /// Its camera JSON, when one is found.
    pub camera: Option<PathBuf>,
}

fn is_image(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
}

fn is_depth_path(p: &Path) -> bool {
    p.file_stem().and_then(|s| s.to_str()).is_some_and(|s| s.ends_with("_depth"))
        || p.components().any(|c| c.as_os_str() == "depth")
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
    let mut entries: Vec<_> = std::fs::read_dir(dir)?.collect::<Result<_, _>>()?;
    entries.sort_by_key(|e| e.file_name());
    for e in entries {
        let p = e.path();
        if e.file_type()?.is_dir() {
            walk(&p, out)?;
        } else if is_image(&p) {
            out.push(p);
        }
    }
    Ok(())
}

/// The depth paired with a colour image, by the rules in the module doc.
pub fn depth_for(rgb: &Path) -> Option<PathBuf> {
    let stem = rgb.file_stem()?.to_str()?;
    let beside = rgb.with_file_name(format!("{stem}_depth.png"));
    if beside.is_file() {
        return Some(beside);
    }
    let mut parallel = PathBuf::new();
    let mut swapped = false;
    for c in rgb.parent()?.components() {
        if !swapped && (c.as_os_str() == "rgb" || c.as_os_str() == "color") {
            parallel.push("depth");
            swapped = true;
        } else {
            parallel.push(c);
        }
    }
    let candidate = parallel.join(format!("{stem}.png"));
    (swapped && candidate.is_file()).then_some(candidate)
}

/// The camera JSON of a colour image, by the rules in the module doc.
pub fn camera_for(rgb: &Path, default: Option<&Path>) -> Option<PathBuf> {
    let stem = rgb.file_stem()?.to_str()?;
    let own = rgb.with_file_name(format!("{stem}_camera.json"));
    if own.is_file() {
        return Some(own);
    }
    let folder = rgb.with_file_name("camera.json");
    if folder.is_file() {
        return Some(folder);
    }
    default.map(Path::to_path_buf)
}

/// Resolves a source (folder, glob, or a text file with one path per line) to frames,
/// sorted by key.
pub fn discover(source: &str, default_camera: Option<&Path>) -> anyhow::Result<Vec<FrameSource>> {
    let path = Path::new(source);
    let (root, files): (PathBuf, Vec<PathBuf>) = if path.is_dir() {
        let mut files = Vec::new();
        walk(path, &mut files)?;
        (path.to_path_buf(), files)
    } else if path.is_file() && !is_image(path) {
        let text = std::fs::read_to_string(path)?;
        let base = path.parent().unwrap_or(Path::new("."));
        let files = text
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty() && !l.starts_with('#'))
            .map(|l| if Path::new(l).is_absolute() { PathBuf::from(l) } else { base.join(l) })
            .collect();
        (base.to_path_buf(), files)
    } else {
        let files: Vec<PathBuf> =
            glob::glob(source)?.filter_map(Result::ok).filter(|p| is_image(p)).collect();
        let root = Path::new(source.split(['*', '?', '[']).next().unwrap_or(""));
        let root = if root.is_dir() {
            root.to_path_buf()
        } else {
            root.parent().unwrap_or(Path::new("")).to_path_buf()
        };
        (root, files)
    };
    let mut frames: Vec<FrameSource> = files
        .into_iter()
        .filter(|p| !is_depth_path(p.strip_prefix(&root).unwrap_or(p)))
        .map(|rgb| {
            let key = rgb.strip_prefix(&root).unwrap_or(&rgb).to_string_lossy().replace('\\', "/");
            FrameSource { key, depth: depth_for(&rgb), camera: camera_for(&rgb, default_camera), rgb }
        })
        .collect();
    frames.sort_by(|a, b| a.key.cmp(&b.key));
    frames.dedup_by(|a, b| a.key == b.key);
    Ok(frames)
}

//! The images of a row: file names read by the pattern, grouped into stops by odometer,
//! cameras kept and ordered by height; depth and intrinsics paired as `score` pairs them.

use std::path::{Path, PathBuf};

use cutpose_core::phenotype::names::{FileNamePattern, ImageName};

use crate::score::source::{FrameSource, discover as discover_frames};

/// One image of the row.
#[derive(Debug, Clone)]
pub struct RowFile {
    /// The frame (colour, depth, camera) as `score` pairs it.
    pub frame: FrameSource,
    /// What the name says.
    pub name: ImageName,
    /// Stop index along the row.
    pub stop: usize,
    /// Camera slot (0 = the lowest kept camera).
    pub slot: usize,
}

/// The images of a row.
#[derive(Debug, Clone)]
pub struct RowSource {
    /// Kept images, by stop then slot.
    pub files: Vec<RowFile>,
    /// Odometer reading of each stop (median of its images), millimetres.
    pub stops_mm: Vec<f64>,
    /// Names the pattern does not read.
    pub unmatched: Vec<String>,
    /// Images of cameras not kept.
    pub discarded: usize,
}

/// The kept cameras ordered by height (lowest first) with their heights.
pub fn slots(kept: &[u32], heights_mm: &[f64]) -> anyhow::Result<Vec<(u32, f64)>> {
    let mut slots = Vec::new();
    for &c in kept {
        let h = heights_mm.get(c as usize).copied().ok_or_else(|| {
            anyhow::anyhow!("camera {c} is kept but --camera-heights lists {} cameras", heights_mm.len())
        })?;
        if !h.is_finite() {
            anyhow::bail!("camera {c}: height must be a finite number");
        }
        slots.push((c, h));
    }
    slots.sort_by(|a, b| a.1.total_cmp(&b.1));
    slots.dedup_by_key(|s| s.0);
    if slots.is_empty() {
        anyhow::bail!("no cameras kept (--cameras)");
    }
    Ok(slots)
}

/// Reads a row folder. Images of one stop share their odometer reading within
/// `stop_tolerance_mm`.
pub fn discover(
    dir: &Path,
    pattern: &FileNamePattern,
    slots: &[(u32, f64)],
    camera: Option<&Path>,
    stop_tolerance_mm: f64,
) -> anyhow::Result<RowSource> {
    let source = dir.to_str().ok_or_else(|| anyhow::anyhow!("{} is not valid UTF-8", dir.display()))?;
    let mut unmatched = Vec::new();
    let mut discarded = 0;
    let mut named: Vec<(FrameSource, ImageName, usize)> = Vec::new();
    for frame in discover_frames(source, camera)? {
        let stem = PathBuf::from(&frame.key).file_stem().and_then(|s| s.to_str()).map(str::to_string);
        match stem.as_deref().and_then(|s| pattern.read(s)) {
            Some(name) => match slots.iter().position(|(c, _)| *c == name.camera) {
                Some(slot) => named.push((frame, name, slot)),
                None => discarded += 1,
            },
            None => unmatched.push(frame.key.clone()),
        }
    }
    named.sort_by(|a, b| a.1.odometer_mm.total_cmp(&b.1.odometer_mm).then(a.2.cmp(&b.2)));
    let mut stops_mm: Vec<Vec<f64>> = Vec::new();
    let mut files = Vec::with_capacity(named.len());
    for (frame, name, slot) in named {
        let same = stops_mm
            .last()
            .and_then(|s| s.last())
            .is_some_and(|last| name.odometer_mm - last <= stop_tolerance_mm);
        if !same {
            stops_mm.push(Vec::new());
        }
        if let Some(s) = stops_mm.last_mut() {
            s.push(name.odometer_mm);
        }
        files.push(RowFile { frame, name, stop: stops_mm.len() - 1, slot });
    }
    let stops_mm = stops_mm
        .into_iter()
        .map(|mut v| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        })
        .collect();
    Ok(RowSource { files, stops_mm, unmatched, discarded })
}

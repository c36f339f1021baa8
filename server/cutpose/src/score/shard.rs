//! Sharded scoring: `score --shard I/N` and `score merge`.
//!
//! A frame belongs to shard `fnv1a64(key) mod N` of its key (its path relative to the
//! source root, `/`-separated): the rule of every batch command, in [`crate::shard`].
//!
//! Each shard is an ordinary scoring run into its own `--out` (its own resumable
//! `frames.jsonl`) plus a `shard.json` saying which share it holds. Its `tracks.csv` follows
//! only its own frames, which are not a sequence; the sequence is the union. So `merge`
//! reads every shard's journal, checks that the shards are `0..N` of one source and that
//! each is complete, and derives every output from the union in key order, exactly as an
//! unsharded run derives them from its journal: `merge`'s outputs equal an unsharded run's.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};

use super::journal::{self, FrameRecord};
use super::source::FrameSource;

pub use crate::shard::{SHARD_FILE, Shard};

/// What a shard's `shard.json` records, written when the shard starts.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ShardInfo {
    /// Which share of the source.
    pub shard: Shard,
    /// Frames of the whole source when the shard started.
    pub source_frames: usize,
    /// Frames of this shard.
    pub frames: usize,
    /// The pipeline.
    pub pipeline: cutpose_core::pipeline::PipelineKind,
    /// The detector's class names (for `merge --gt`).
    pub class_names: Vec<String>,
    /// The keypoint names (for `merge --gt`).
    pub keypoint_names: Vec<String>,
}

/// Keeps this shard's frames.
pub fn select(frames: &mut Vec<FrameSource>, shard: Shard) {
    frames.retain(|f| shard.holds(&f.key));
}

impl ShardInfo {
    /// The description of `shard`, which holds `frames` of the source's `source_frames`.
    pub fn new(
        shard: Shard,
        source_frames: usize,
        frames: usize,
        pipeline: cutpose_core::pipeline::PipelineKind,
        (class_names, keypoint_names): (&[String], &[String]),
    ) -> Self {
        ShardInfo {
            shard,
            source_frames,
            frames,
            pipeline,
            class_names: class_names.to_vec(),
            keypoint_names: keypoint_names.to_vec(),
        }
    }
}

/// Writes `shard.json` into the shard's output folder; a folder holding another shard is
/// refused (resuming must use the same `--shard`).
pub fn write_info(out: &Path, info: &ShardInfo) -> anyhow::Result<()> {
    crate::shard::write_info(out, info.shard, info)
}

/// The shards' records, checked to be the whole source exactly once, in key order, and the
/// class and keypoint names they were scored with.
pub fn gather(dirs: &[PathBuf]) -> anyhow::Result<(Vec<FrameRecord>, ShardInfo)> {
    let mut infos: Vec<ShardInfo> = Vec::with_capacity(dirs.len());
    let mut records = Vec::new();
    for dir in dirs {
        let path = dir.join(SHARD_FILE);
        let text = std::fs::read(&path)
            .with_context(|| format!("{}: not a shard's output (run `score --shard I/N`)", path.display()))?;
        let info: ShardInfo =
            serde_json::from_slice(&text).with_context(|| format!("reading {}", path.display()))?;
        let shard_records = journal::read::<FrameRecord>(&dir.join("frames.jsonl"))?;
        if let Some(r) = shard_records.iter().find(|r| !info.shard.holds(&r.frame)) {
            anyhow::bail!("{}: frame {} does not belong to shard {}", dir.display(), r.frame, info.shard);
        }
        if shard_records.len() != info.frames {
            anyhow::bail!(
                "shard {} ({}) is incomplete: {} of its {} frames are scored; re-run it to resume",
                info.shard,
                dir.display(),
                shard_records.len(),
                info.frames
            );
        }
        records.extend(shard_records);
        infos.push(info);
    }
    let first = infos.first().cloned().context("no shard folders given")?;
    check_shards(&infos, &first)?;
    records.sort_by(|a, b| a.frame.cmp(&b.frame));
    let mut seen = HashSet::new();
    if let Some(r) = records.iter().find(|r| !seen.insert(r.frame.as_str())) {
        anyhow::bail!("frame {} is in two shards", r.frame);
    }
    Ok((records, first))
}

/// The shards are `0..N` of one source, scored with one pipeline.
fn check_shards(infos: &[ShardInfo], first: &ShardInfo) -> anyhow::Result<()> {
    let count = first.shard.count;
    for info in infos {
        if info.shard.count != count {
            anyhow::bail!("shards {} and {} split the source differently", first.shard, info.shard);
        }
        if info.source_frames != first.source_frames {
            anyhow::bail!(
                "shard {} saw {} source frames, shard {} saw {}: the source changed between them; \
                 re-run the shards on one source",
                first.shard,
                first.source_frames,
                info.shard,
                info.source_frames
            );
        }
        if info.pipeline != first.pipeline || info.class_names != first.class_names {
            anyhow::bail!(
                "shards {} and {} were scored with different pipelines or models",
                first.shard,
                info.shard
            );
        }
    }
    crate::shard::check_all(&infos.iter().map(|i| i.shard).collect::<Vec<_>>())
}

//! `cutpose phenotype --rows FIELD`: a folder of rows, each of its subfolders one row keyed
//! by its name, each row's outputs under `OUT/<row>/` exactly as a lone row's, and the
//! summary over the rows in `OUT/` ([`summary`](super::summary)).
//!
//! Registration chains a row's stops, so the unit of work — and of a shard — is a whole
//! row: `--shard I/N` keeps the rows whose name hashes to `I` mod `N` (the rule of
//! [`crate::shard`], the one `score` uses for frames). A row is complete once its
//! `metrics.json` exists (written last, atomically); a re-run skips complete rows and
//! resumes the others from their journals. `phenotype merge` checks that the shards are
//! `0..N` of one field, each complete, gathers their row folders (hard links where the file
//! system allows, else copies) and writes the summary over the union with the same code an
//! unsharded run uses, so its outputs equal an unsharded run's.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use serde::{Deserialize, Serialize};

use super::summary::{self, SUMMARY_FILES};
use super::{Ctx, RowPaths, phenotype_row};
use crate::cli::PhenotypeMergeArgs;
use crate::shard::{SHARD_FILE, Shard};

/// The rows a run covers.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The folder of rows.
    pub field: PathBuf,
    /// The rows of this run (its shard's, with `--shard`), by name.
    pub rows: Vec<String>,
    /// Rows of the whole field.
    pub source_rows: usize,
    /// `--shard`.
    pub shard: Option<Shard>,
}

/// What a shard's `shard.json` records, written when the shard starts.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FieldShardInfo {
    /// Which share of the field.
    pub shard: Shard,
    /// Rows of the whole field when the shard started.
    pub source_rows: usize,
    /// The rows of this shard.
    pub rows: Vec<String>,
}

/// The row folders of `field`, by name (hidden folders left out).
pub fn discover(field: &Path) -> anyhow::Result<Vec<String>> {
    let mut rows = Vec::new();
    for e in std::fs::read_dir(field).with_context(|| format!("reading {}", field.display()))? {
        let e = e.with_context(|| format!("reading {}", field.display()))?;
        if !e.path().is_dir() {
            continue;
        }
        let name = e.file_name();
        let name = name
            .to_str()
            .with_context(|| format!("row folder {} is not valid UTF-8", e.path().display()))?
            .to_string();
        if name.starts_with('.') {
            continue;
        }
        if SUMMARY_FILES.contains(&name.as_str()) || name == SHARD_FILE {
            anyhow::bail!(
                "row folder '{name}' in {} would clash with a summary file: rename it",
                field.display()
            );
        }
        rows.push(name);
    }
    rows.sort();
    if rows.is_empty() {
        anyhow::bail!("--rows: no row folders in {}", field.display());
    }
    Ok(rows)
}

/// The rows of `field` this run covers.
pub fn plan(field: &Path, shard: Option<Shard>) -> anyhow::Result<Plan> {
    let mut rows = discover(field)?;
    let source_rows = rows.len();
    if let Some(s) = shard {
        rows.retain(|r| s.holds(r));
    }
    Ok(Plan { field: field.to_path_buf(), rows, source_rows, shard })
}

/// A row's outputs are complete: its `metrics.json`, written last, exists.
pub fn complete(row_out: &Path) -> bool {
    row_out.join("metrics.json").is_file()
}

/// Phenotypes the plan's rows not yet complete, then writes the summary over them.
pub(super) fn run(
    ctx: &Ctx<'_>,
    plan: &Plan,
    weights: &BTreeMap<String, BTreeMap<usize, f64>>,
) -> anyhow::Result<()> {
    let args = ctx.args;
    if let Some(s) = plan.shard {
        let info = FieldShardInfo { shard: s, source_rows: plan.source_rows, rows: plan.rows.clone() };
        crate::shard::write_info(&args.out, s, &info)?;
    }
    let (mut done, mut failed) = (0, Vec::new());
    for row in &plan.rows {
        let out = args.out.join(row);
        if complete(&out) {
            done += 1;
            continue;
        }
        let post = args.post.as_ref().map(|p| p.join(row)).filter(|p| {
            let there = p.is_dir();
            if !there {
                eprintln!("{row}: no post-harvest row {}: phenotyped without harvest", p.display());
            }
            there
        });
        let dir = plan.field.join(row);
        let paths =
            RowPaths { dir: &dir, post: post.as_deref(), out: &out, label: row, since: Instant::now() };
        match phenotype_row(ctx, &paths, weights.get(row)) {
            Ok(m) => println!("{row}: {}", m.line(&out)),
            Err(e) => {
                eprintln!("{row}: failed: {e:#}");
                failed.push(row.as_str());
            }
        }
    }
    if !failed.is_empty() {
        anyhow::bail!(
            "{} of {} rows failed ({}); the others are done: re-run to resume",
            failed.len(),
            plan.rows.len(),
            failed.join(", ")
        );
    }
    let s = summary::write(&args.out, &plan.rows)?;
    println!(
        "field: {} rows ({done} already done), {}; results in {}",
        plan.rows.len(),
        s.line(),
        args.out.display()
    );
    Ok(())
}

/// Reads `row,plot,weight` lines (a header line is skipped when its weight is not a number).
pub fn read_weights(path: &Path) -> anyhow::Result<BTreeMap<String, BTreeMap<usize, f64>>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut out: BTreeMap<String, BTreeMap<usize, f64>> = BTreeMap::new();
    for (i, line) in text.lines().enumerate() {
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.iter().all(|f| f.is_empty()) || line.trim_start().starts_with('#') {
            continue;
        }
        let parsed = match fields.as_slice() {
            [row, plot, weight] if !row.is_empty() => plot
                .parse::<usize>()
                .ok()
                .zip(weight.parse::<f64>().ok().filter(|w| w.is_finite()))
                .map(|pw| (row.to_string(), pw)),
            _ => None,
        };
        match parsed {
            Some((row, (p, w))) => {
                out.entry(row).or_default().insert(p, w);
            }
            None if i == 0 => {}
            None => anyhow::bail!("{}:{}: expected `row,plot,weight`, got '{line}'", path.display(), i + 1),
        }
    }
    Ok(out)
}

/// A shard's description and folder, checked to be complete.
fn read_shard(dir: &Path) -> anyhow::Result<FieldShardInfo> {
    let path = dir.join(SHARD_FILE);
    let text = std::fs::read(&path).with_context(|| {
        format!("{}: not a shard's output (run `phenotype --rows --shard I/N`)", path.display())
    })?;
    let info: FieldShardInfo = serde_json::from_slice(&text)
        .with_context(|| format!("reading {} (a `phenotype --rows --shard` description)", path.display()))?;
    if let Some(r) = info.rows.iter().find(|r| !info.shard.holds(r)) {
        anyhow::bail!("{}: row {r} does not belong to shard {}", dir.display(), info.shard);
    }
    let missing = info.rows.iter().filter(|r| !complete(&dir.join(r))).count();
    if missing > 0 {
        anyhow::bail!(
            "shard {} ({}) is incomplete: {} of its {} rows are done; re-run it to resume",
            info.shard,
            dir.display(),
            info.rows.len() - missing,
            info.rows.len()
        );
    }
    Ok(info)
}

/// Runs `cutpose phenotype merge`.
pub fn merge(args: &PhenotypeMergeArgs) -> anyhow::Result<ExitCode> {
    if args.shards.iter().any(|s| s == &args.out) {
        anyhow::bail!("--out {} is one of the shards: merge into a new folder", args.out.display());
    }
    let infos: Vec<FieldShardInfo> =
        args.shards.iter().map(|d| read_shard(d)).collect::<anyhow::Result<_>>()?;
    crate::shard::check_all(&infos.iter().map(|i| i.shard).collect::<Vec<_>>())?;
    if let Some((a, b)) = infos.iter().zip(infos.iter().skip(1)).find(|(a, b)| a.source_rows != b.source_rows)
    {
        anyhow::bail!(
            "shard {} saw {} rows, shard {} saw {}: the field changed between them; re-run the shards on one field",
            a.shard,
            a.source_rows,
            b.shard,
            b.source_rows
        );
    }
    let mut rows: Vec<(&str, &Path)> = infos
        .iter()
        .zip(&args.shards)
        .flat_map(|(info, dir)| info.rows.iter().map(move |r| (r.as_str(), dir.as_path())))
        .collect();
    rows.sort_by(|a, b| a.0.cmp(b.0));
    if let Some(w) = rows.windows(2).find(|w| w[0].0 == w[1].0) {
        anyhow::bail!("row {} is in two shards", w[0].0);
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    for (row, dir) in &rows {
        link_tree(&dir.join(row), &args.out.join(row))?;
    }
    let names: Vec<String> = rows.iter().map(|r| r.0.to_string()).collect();
    let s = summary::write(&args.out, &names)?;
    println!(
        "merged {} shards: {} rows, {}; results in {}",
        args.shards.len(),
        names.len(),
        s.line(),
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// Recreates the files under `from` under `to`: hard links (the outputs are only ever
/// replaced by renames, so a link never sees a later write), else copies.
fn link_tree(from: &Path, to: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(to).with_context(|| format!("creating {}", to.display()))?;
    for e in std::fs::read_dir(from).with_context(|| format!("reading {}", from.display()))? {
        let e = e.with_context(|| format!("reading {}", from.display()))?;
        let (src, dst) = (e.path(), to.join(e.file_name()));
        if src.is_dir() {
            link_tree(&src, &dst)?;
            continue;
        }
        if dst.exists() {
            std::fs::remove_file(&dst).with_context(|| format!("replacing {}", dst.display()))?;
        }
        if std::fs::hard_link(&src, &dst).is_err() {
            std::fs::copy(&src, &dst)
                .with_context(|| format!("copying {} to {}", src.display(), dst.display()))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_by_row() {
        let dir = std::env::temp_dir().join(format!("cutpose-field-weights-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("w.csv");
        std::fs::write(&path, "row,plot,weight\nr1,0,10.5\nr1,2,12\n\nr2,0,9\n").expect("write");
        let w = read_weights(&path).expect("reads");
        assert_eq!(w["r1"], BTreeMap::from([(0, 10.5), (2, 12.0)]));
        assert_eq!(w["r2"], BTreeMap::from([(0, 9.0)]));
        std::fs::write(&path, "r1,0,10\n0,11\n").expect("write");
        let err = read_weights(&path).expect_err("a plot,weight line");
        assert!(err.to_string().contains(":2: expected `row,plot,weight`"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn rows_are_the_subfolders_by_name_and_shard_by_name() {
        let dir = std::env::temp_dir().join(format!("cutpose-field-rows-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        for r in ["row-b", "row-a", ".hidden", "row-c"] {
            std::fs::create_dir_all(dir.join(r)).expect("dir");
        }
        std::fs::write(dir.join("notes.txt"), "not a row").expect("write");
        assert_eq!(discover(&dir).expect("rows"), ["row-a", "row-b", "row-c"]);
        let shards: Vec<Plan> =
            (0..2).map(|index| plan(&dir, Some(Shard { index, count: 2 })).expect("plan")).collect();
        let mut union: Vec<String> = shards.iter().flat_map(|p| p.rows.clone()).collect();
        union.sort();
        assert_eq!(union, ["row-a", "row-b", "row-c"]);
        assert!(shards.iter().all(|p| p.source_rows == 3));
        std::fs::create_dir_all(dir.join("rows.csv")).expect("dir");
        assert!(discover(&dir).expect_err("clash").to_string().contains("clash"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}

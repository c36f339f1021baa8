//! Sharded scoring through the real binary: `score --shard I/N` on three shards, one of them
//! killed mid-run and resumed, then `score merge`, equals one unsharded run: the journal's
//! rows, `targets.csv`, `tracks.csv`, `predictions.json` and `metrics.json` (to 1e-12).

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{assert_json_close, binary, fresh_dir, root, run_cli};

/// Twelve frames (the demo frame, its depth moved 5 mm farther each frame, so cut points
/// differ and tracks filter a moving point) and one broken file; YOLO labels for even frames.
fn source(dir: &Path, gt: &Path) {
    let frame = root().join("examples/frame");
    let depth = image::open(frame.join("depth.png")).expect("depth").to_luma16();
    for i in 0..12u16 {
        std::fs::copy(frame.join("rgb.png"), dir.join(format!("f{i:02}.png"))).expect("copy");
        let mut d = depth.clone();
        d.pixels_mut().filter(|p| p.0[0] > 0).for_each(|p| p.0[0] += 5 * i);
        d.save(dir.join(format!("f{i:02}_depth.png"))).expect("save");
        if i % 2 == 0 {
            std::fs::write(gt.join(format!("f{i:02}.txt")), "0 0.5 0.458333 0.1875 0.5\n").expect("label");
        }
    }
    std::fs::copy(frame.join("camera.json"), dir.join("camera.json")).expect("camera");
    std::fs::write(dir.join("f99.png"), b"\x89PNG\r\n\x1a\n truncated").expect("broken");
}

fn journal_rows(dir: &Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(dir.join("frames.jsonl")).expect("journal");
    let mut rows: Vec<serde_json::Value> =
        text.lines().map(|l| serde_json::from_str(l).expect("whole lines")).collect();
    rows.sort_by(|a, b| a["frame"].as_str().cmp(&b["frame"].as_str()));
    rows
}

fn read(dir: &Path, name: &str) -> String {
    std::fs::read_to_string(dir.join(name)).unwrap_or_else(|e| panic!("{}/{name}: {e}", dir.display()))
}

/// Runs shard `i`/3 and kills it once its journal has a line; leaves the journal as a
/// kill mid-write would (one whole line, then part of the next).
fn kill_mid_run(src: &Path, out: &Path, i: usize) {
    let shard = format!("{i}/3");
    let mut child = Command::new(binary())
        .args(["--log", "warn", "score", src.to_str().expect("utf-8"), "--out"])
        .args([out.to_str().expect("utf-8"), "--shard", &shard, "--batch", "1"])
        .current_dir(root())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawns");
    let journal = out.join("frames.jsonl");
    let deadline = Instant::now() + Duration::from_secs(120);
    while std::fs::read_to_string(&journal).map_or(true, |t| t.lines().count() == 0) {
        assert!(Instant::now() < deadline, "shard {shard} wrote no journal line");
        std::thread::sleep(Duration::from_millis(5));
    }
    let _ = child.kill();
    let _ = child.wait();
    // Whatever it had reached: one whole line, then a torn one.
    let text = read(out, "frames.jsonl");
    let first = text.lines().next().expect("a line");
    std::fs::write(&journal, format!("{first}\n{{\"frame\": \"f0")).expect("write");
}

#[test]
fn three_shards_merged_equal_one_unsharded_run() {
    let (src, gt) = (fresh_dir("shard-src"), fresh_dir("shard-gt"));
    source(&src, &gt);
    let runs = fresh_dir("shard-runs");
    let (s, g) = (src.to_str().expect("utf-8"), gt.to_str().expect("utf-8"));
    let whole = runs.join("whole");
    let (code, stdout, err) =
        run_cli(&["score", s, "--out", whole.to_str().expect("utf-8"), "--gt", g, "--save-txt"], &root());
    assert_eq!(code, 0, "{stdout}{err}");

    let shards: Vec<_> = (0..3).map(|i| runs.join(format!("shard{i}"))).collect();
    let shard_args = |i: usize| {
        let shard = format!("{i}/3");
        let out = shards[i].to_str().expect("utf-8").to_string();
        run_cli(&["score", s, "--out", &out, "--shard", &shard], &root())
    };
    kill_mid_run(&src, &shards[1], 1);
    for i in [0, 2] {
        let (code, stdout, err) = shard_args(i);
        assert_eq!(code, 0, "{stdout}{err}");
    }
    let merged = runs.join("merged");
    let mut merge = vec!["score", "merge"];
    merge.extend(shards.iter().map(|p| p.to_str().expect("utf-8")));
    merge.extend(["--out", merged.to_str().expect("utf-8"), "--gt", g, "--save-txt"]);
    // The killed shard is not complete yet: merge says so and writes nothing.
    let (code, _, err) = run_cli(&merge, &root());
    assert_ne!(code, 0);
    assert!(err.contains("shard 1/3") && err.contains("incomplete"), "{err}");
    assert!(!merged.join("targets.csv").exists());
    // Resumed, it scores only what it had not journaled.
    let (code, stdout, err) = shard_args(1);
    assert_eq!(code, 0, "{stdout}{err}");
    assert!(stdout.contains("1 already done"), "{stdout}");

    let (code, stdout, err) = run_cli(&merge, &root());
    assert_eq!(code, 0, "{stdout}{err}");
    assert!(stdout.contains("merged 3 shards: 13 frames (1 skipped)"), "{stdout}");
    let sizes: Vec<usize> = shards.iter().map(|d| journal_rows(d).len()).collect();
    assert!(sizes.iter().all(|&n| n > 0) && sizes.iter().sum::<usize>() == 13, "{sizes:?}");

    assert_eq!(journal_rows(&merged), journal_rows(&whole));
    for name in ["targets.csv", "tracks.csv", "predictions.json", "labels/f00.txt", "labels/f01.txt"] {
        assert_eq!(read(&merged, name), read(&whole, name), "{name}");
    }
    let depths: std::collections::HashSet<String> = read(&whole, "targets.csv")
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(10).unwrap_or("").into())
        .collect();
    assert_eq!(depths.len(), 12, "one cut depth per frame: {depths:?}");
    let metrics =
        |d: &Path| serde_json::from_str::<serde_json::Value>(&read(d, "metrics.json")).expect("json");
    let (m, w) = (metrics(&merged), metrics(&whole));
    assert_eq!(w["instances"], 6, "{w}");
    assert_json_close(&m, &w, "metrics");
}

#[test]
fn shard_flags_are_checked() {
    let (src, gt) = (fresh_dir("shard-bad-src"), fresh_dir("shard-bad-gt"));
    source(&src, &gt);
    let out = fresh_dir("shard-bad-out");
    let (s, o) = (src.to_str().expect("utf-8"), out.to_str().expect("utf-8"));
    let (code, _, err) = run_cli(&["score", s, "--out", o, "--shard", "3/3"], &root());
    assert_eq!(code, 2, "a usage error: {err}");
    assert!(err.contains("0 <= I < N"), "{err}");
    let (code, _, err) = run_cli(&["score", s, "--out", o, "--shard", "0/2"], &root());
    assert_eq!(code, 0, "{err}");
    // Resuming into a folder of another shard is refused.
    let (code, _, err) = run_cli(&["score", s, "--out", o, "--shard", "1/2"], &root());
    assert_ne!(code, 0);
    assert!(err.contains("holds shard 0/2"), "{err}");
    // Merge needs every shard.
    let merged = out.join("m");
    let (code, _, err) = run_cli(&["score", "merge", o, "--out", merged.to_str().expect("utf-8")], &root());
    assert_ne!(code, 0);
    assert!(err.contains("0..2"), "{err}");
}
